"""Child processes of the launcher and recorder: the environment a ROS node process gets,
process groups that die with their parent, orderly stops (SIGINT, then SIGKILL after a
grace period), log tails for error messages, and the cleaning of the shared-memory files
Fast DDS leaves in /dev/shm when a process is killed. No rclpy here.

Fast DDS holds a lock (flock) on `<segment>_el` for as long as a segment is in use, so a
segment whose lock can be taken belongs to nobody alive: the same test `fastdds shm clean`
makes. Segments still in use by any process, ours or not, are left alone.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from .forkserver import PRELOAD, ForkedProcess, ForkServer, ForkServerError

SHM = Path("/dev/shm")
FASTDDS_PROFILE = Path(__file__).with_name("fastdds.xml")  # a 5 s participant lease
GRACE_S = 5.0
_PR_SET_PDEATHSIG = 1


def ros_environment(python_path: list[str] | None = None, processes: int = 1) -> dict[str, str]:
    """The environment of a node process: DDS discovery on this host unless set, Fast DDS
    with the project's participant profile (a dead process is noticed in 5 s) unless one is
    named, unbuffered output, and `python_path` (users' policy modules) ahead of PYTHONPATH.
    `processes` share this machine's cores: each gets its share as torch's (OMP's) thread
    count unless OMP_NUM_THREADS is set. A container's batched decisions are tensors large
    enough for torch to split over threads; processes that share the cores should not each
    start a thread per core. (Measured: no difference at 100 robots on 4 simulated hosts,
    where both cores are busy either way.)"""
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // max(1, processes))))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    env.setdefault("PYTHONUNBUFFERED", "1")
    if python_path:
        parts = [*python_path, *filter(None, env.get("PYTHONPATH", "").split(os.pathsep))]
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(parts))
    return env


# ROS 2 takes domain ids 0 to 232 with Fast DDS on Linux: its ports are 7400 + 250 D + ...
MAX_DOMAIN_ID = 232


def prepare_ros_process() -> None:
    """This process is about to use ROS: a ROS_DOMAIN_ID that rcl would refuse after a
    timeout is refused now, and the DDS settings of ros_environment() apply to it as to
    the node processes (unless set)."""
    from sim_node.errors import ConfigError

    domain = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if domain and not (domain.isdigit() and int(domain) <= MAX_DOMAIN_ID):
        raise ConfigError(
            f"ROS_DOMAIN_ID={domain}: expected a whole number from 0 to {MAX_DOMAIN_ID}"
            " (0 to 101 keep clear of Linux's ephemeral ports)"
        )
    node_env = ros_environment()
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE"):
        os.environ.setdefault(key, node_env[key])


def die_with_parent() -> None:
    """preexec_fn of a child: its own process group, SIGTERM when the parent dies, and
    SIGINT at its default, which is how the launcher stops it. A launcher started in the
    background by a script ignores SIGINT (POSIX shells do that to background jobs), and
    its children would inherit that: every stop would wait out the grace and SIGKILL."""
    os.setpgrp()
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def stop_group(proc: subprocess.Popen | ForkedProcess, grace_s: float = GRACE_S) -> int:
    """SIGINT to the child's process group, SIGKILL if it is not gone after grace_s."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


class NodeProcesses:
    """Named child processes, each logging into `log_dir/<name>.log` (or the terminal).

    `python -m` nodes are forked from a server that has imported their modules already
    (forkserver.py: one per simulated host), unless `fork` is false or AFFORD_FORK=0 is
    set: each then is a fresh interpreter, as `ros2 run` starts it."""

    def __init__(self, log_dir: Path, verbose: bool = False, env: dict | None = None, fork: bool | None = None, preload=PRELOAD):
        self.log_dir, self.verbose, self.preload = Path(log_dir), verbose, preload
        self.env = env or ros_environment()
        self.fork = os.environ.get("AFFORD_FORK", "1") != "0" if fork is None else fork
        self.procs: dict[str, subprocess.Popen | ForkedProcess] = {}
        self._servers: dict[int | None, ForkServer] = {}  # by simulated host (None: this one)
        self._logs = []

    def _log(self, name: str):
        log = None if self.verbose else open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115  (closed in stop())
        if log is not None:
            self._logs.append(log)
        return log

    def start(self, name: str, argv: list[str], env: dict | None = None, pass_fds=()) -> subprocess.Popen:
        log = self._log(name)
        self.procs[name] = subprocess.Popen(
            argv, env=env or self.env, stdout=log, stderr=subprocess.STDOUT if log else None, stdin=subprocess.DEVNULL,
            preexec_fn=die_with_parent, pass_fds=pass_fds,
        )  # fmt: skip
        return self.procs[name]

    def start_module(
        self, name: str, module: str, args: list[str], host=None, env: dict | None = None,
    ) -> subprocess.Popen | ForkedProcess:  # fmt: skip
        """`python -m module args`, in `env` (default: the processes'); on a simulated host,
        `host` = (SimulatedHosts, k) or (SimulatedHosts, k, role) (SimulatedHosts.environment)."""
        env = env or self.env
        env = env if host is None else host[0].environment(host[1], env, *host[2:])
        if self.fork:
            log = None if self.verbose else self.log_dir / f"{name}.log"
            try:
                self.procs[name] = self._server(host, env).spawn(module, args, log, env)
            except ForkServerError as exc:  # its imports failed, most likely: say what it said
                raise ForkServerError(f"{exc}:\n{self.log_tail(_server_log(host))}") from None
            return self.procs[name]
        argv = [sys.executable, "-m", module, *args]
        return self.start(name, argv if host is None else host[0].command(host[1], argv), env=env)

    def _server(self, host, env: dict) -> ForkServer:
        k = None if host is None else host[1]
        if k not in self._servers:
            label = _server_log(host)

            def popen(argv, fds):
                return self.start(label, argv if host is None else host[0].command(k, argv), env=env, pass_fds=fds)

            self._servers[k] = ForkServer(popen, env, self.preload)
            del self.procs[label]  # not a node: stopped after them, in stop()
        return self._servers[k]

    def log_tail(self, name: str, lines: int = 15) -> str:
        path = self.log_dir / f"{name}.log"
        if not path.exists():
            return ""
        for log in self._logs:
            log.flush()
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])

    def stop(self) -> None:
        """Stop every child: all interrupted at once, and whatever is left after one
        GRACE_S in all killed (a wait per child could add up to GRACE_S each); then the
        fork servers, whose children are gone."""
        for p in self.procs.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGINT)
        deadline = time.monotonic() + GRACE_S
        for p in self.procs.values():
            stop_group(p, grace_s=max(0.0, deadline - time.monotonic()))
        for server in self._servers.values():
            server.close()
        self._servers = {}
        for log in self._logs:
            log.close()
        self._logs = []


def _server_log(host) -> str:
    """The log name of the fork server of `host` ((SimulatedHosts, k), or None: this one)."""
    return "forkserver" if host is None else f"forkserver_host{host[1]}"


def proc_stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, user + system CPU seconds used so far) of a live process (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return int(fields[1]), (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds a process has used so far."""
    stat = proc_stat(pid)
    return None if stat is None else stat[1]


def _unused(lock_file: Path) -> bool:
    try:
        fd = os.open(lock_file, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


def clean_stale_shm(root: Path = SHM, settle_s: float = 10.0) -> list[str]:
    """Delete unused Fast DDS segments; returns the names removed. A participant's
    segment has a lock file (`_el`) its owner holds. A port segment (`fastrtps_port<N>`,
    one per locator, shared by the participants that send to it) has none: it is unused
    when no process maps it or holds it open, and older than `settle_s` (not one being
    made); a killed team left about 130 of them (7 MB) here before they were cleaned."""
    removed = []

    def unlink(*names: str) -> None:
        for name in names:
            try:
                (root / name).unlink()
                removed.append(name)
            except FileNotFoundError:
                pass

    for lock in sorted(root.glob("fastrtps_*_el")):
        if _unused(lock):
            base = lock.name[: -len("_el")]
            unlink(base, lock.name, f"sem.{base}_mutex")
    in_use = _shm_in_use(root)
    now = time.time()
    for port in sorted(root.glob("fastrtps_port*")):
        name = port.name
        if name.endswith("_el") or name in in_use or (root / f"{name}_el").exists() or not _older(port, now, settle_s):
            continue
        unlink(name, f"sem.{name}_mutex")
    for mutex in sorted(root.glob("sem.fastrtps_*_mutex")):  # of a segment gone
        base = mutex.name[len("sem.") : -len("_mutex")]
        if mutex.name not in in_use and not (root / base).exists() and _older(mutex, now, settle_s):
            unlink(mutex.name)
    return removed


def _older(path: Path, now: float, seconds: float) -> bool:
    try:
        return now - path.stat().st_mtime >= seconds
    except FileNotFoundError:
        return False


def _shm_in_use(root: Path, pids=None) -> set[str]:
    """Names of the files under `root` that some process (of `pids`, if given) maps or
    holds open."""
    prefix = f"{root}/"
    names: set[str] = set()
    procs = Path("/proc").iterdir() if pids is None else (Path(f"/proc/{pid}") for pid in pids)
    for proc in procs:
        if not proc.name.isdigit():
            continue
        try:
            for line in (proc / "maps").read_text().splitlines():
                at = line.find(prefix)
                if at >= 0:
                    names.add(line[at + len(prefix) :].removesuffix(" (deleted)"))
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith(prefix):
                    names.add(target[len(prefix) :])
        except OSError:  # gone, or not ours to read
            continue
    return names
