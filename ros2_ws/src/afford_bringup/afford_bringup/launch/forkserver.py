"""Node processes forked from one parent that has imported their modules already, as
multiprocessing's forkserver with preload does: a robot node process started by
`python -m` imports rclpy, numpy and torch for itself (about 3 s of CPU, 160 to 200 MB
of private memory each), while a forked one starts in milliseconds and shares those
pages with its siblings until it writes them (measured: 10 idle robot processes 1,618 MB
PSS by exec, 352 MB forked, `docs/scale.md`).

The server (`python -m afford_bringup.launch.forkserver REQUEST_FD REPLY_FD MODULE...`)
imports the modules, freezes the garbage collector's view of them (a collection would
write to every object's header and so unshare its page), then serves one request per
line on REQUEST_FD: `{"id", "module", "args", "env", "cwd", "log"}`, forks, and the child
runs `module` as `python -m module args` would (runpy), in its own process group, with
the request's environment, its output in `log` (or the server's), SIGTERM when the server
dies. The server answers `{"id", "pid"}` on REPLY_FD, reaps its children and reports each
exit as `{"exit": pid, "rc": rc}` (rc as subprocess has it: -N for signal N). It must never
start ROS or a thread before forking: a child would inherit a DDS participant or a lock
held by a thread that does not exist in it.

`ForkServer` is the launcher's side (no rclpy here), and `ForkedProcess` the handle of a
child, with the part of subprocess.Popen the launcher uses (pid, poll, wait, returncode).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from sim_node.errors import AffordError

# What the project's node processes import; the policies are imported by name when a
# robot makes its policy (policies.registry), so the built-in ones are named here.
PRELOAD = (
    "afford_nodes.container",
    "afford_nodes.robot_node",
    "sim_node.sim_node",
    "policies.heuristics",
    "policies.mappo_policy",
    "policies.sga",
    "policies.cbba",
    "policies.exact",
)
_PR_SET_PDEATHSIG = 1


class ForkServerError(AffordError):
    """The server could not start a child (it failed to import, or died)."""


class ForkedProcess:
    """A child of a ForkServer, as the launcher sees it (the server is its parent)."""

    def __init__(self, server: ForkServer, pid: int):
        self.server, self.pid = server, pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.server.exit_code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self.server.changed:
            while self.poll() is None:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise subprocess.TimeoutExpired(f"forked pid {self.pid}", timeout)
                self.server.changed.wait(left)
        return self.returncode


class ForkServer:
    """Starts the server process (`popen(argv, pass_fds)` starts it: the caller's way of
    starting a child, e.g. on a simulated host) and forks node processes from it."""

    def __init__(self, popen, env: dict[str, str], modules=PRELOAD):
        req_r, self._req_w = os.pipe()
        self._rep_r, rep_w = os.pipe()
        argv = [sys.executable, "-m", __name__, str(req_r), str(rep_w), *modules]
        try:
            self.proc = popen(argv, (req_r, rep_w))
        finally:
            os.close(req_r)
            os.close(rep_w)
        self.env = env
        self.changed = threading.Condition()
        self._exits: dict[int, int] = {}
        self._pids: dict[int, int] = {}  # request id -> pid, until spawn() takes it
        self._forked: set[int] = set()
        self._errors: dict[int, str] = {}
        self._alive = True
        self._next = 0
        self._reader = threading.Thread(target=self._read, name="forkserver-replies", daemon=True)
        self._reader.start()

    def spawn(self, module: str, args: list[str], log: Path | None, env: dict | None = None, timeout_s: float = 120.0):
        """Fork a child that runs `python -m module args`; its ForkedProcess. The first
        waits for the server's imports."""
        with self.changed:
            self._next += 1
            rid = self._next
        line = json.dumps({"id": rid, "module": module, "args": args, "env": env or self.env, "cwd": os.getcwd(),
                           "log": None if log is None else str(log)})  # fmt: skip
        try:
            os.write(self._req_w, (line + "\n").encode())
        except OSError as exc:
            raise ForkServerError(f"the fork server is gone ({exc})") from None
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while rid not in self._pids:
                if rid in self._errors:
                    raise ForkServerError(self._errors.pop(rid))
                if not self._alive:
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        self.proc.wait(timeout=5)
                    raise ForkServerError(f"the fork server exited with code {self.proc.poll()} before starting {module}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ForkServerError(f"the fork server did not start {module} within {timeout_s:.0f} s")
                self.changed.wait(left)
            return ForkedProcess(self, self._pids.pop(rid))

    def exit_code(self, pid: int) -> int | None:
        with self.changed:
            return self._exits.get(pid)

    def close(self, grace_s: float = 5.0) -> None:
        """End of requests: the server exits (its children, stopped before, are gone)."""
        with contextlib.suppress(OSError):
            os.close(self._req_w)
        try:
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self._reader.join(timeout=grace_s)

    def _read(self) -> None:
        with os.fdopen(self._rep_r, "rb") as replies:
            for raw in replies:
                msg = json.loads(raw)
                with self.changed:
                    if "exit" in msg:
                        self._exits[msg["exit"]] = msg["rc"]
                    elif "pid" in msg:
                        self._pids[msg["id"]] = msg["pid"]
                        self._forked.add(msg["pid"])
                    else:
                        self._errors[msg["id"]] = msg["error"]
                    self.changed.notify_all()
        with self.changed:  # the server is gone, and its children with it (SIGTERM on its death)
            self._alive = False
            for pid in self._forked:
                self._exits.setdefault(pid, -signal.SIGTERM)
            self.changed.notify_all()


# The server and its children: no threads, no ROS, before fork().


def _serve(req_fd: int, rep_fd: int) -> int:
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # a handler, so that SIGCHLD wakes select
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops the children, then closes the pipe
    children: set[int] = set()
    pending = b""
    server = os.getpid()
    import select

    def reply(msg: dict) -> None:
        os.write(rep_fd, (json.dumps(msg) + "\n").encode())

    def reap() -> None:
        for pid in list(children):
            with contextlib.suppress(ChildProcessError):
                got, status = os.waitpid(pid, os.WNOHANG)
                if got:
                    children.discard(pid)
                    reply({"exit": pid, "rc": -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)})

    open_ = True
    while open_ or children:
        ready, _, _ = select.select([req_fd, wake_r] if open_ else [wake_r], [], [], 1.0)
        if wake_r in ready:
            with contextlib.suppress(BlockingIOError):
                os.read(wake_r, 4096)
        if req_fd in ready:
            chunk = os.read(req_fd, 1 << 16)
            if not chunk:
                open_ = False  # the launcher is done: exit once the last child has
            pending += chunk
            *lines, pending = pending.split(b"\n")
            for line in lines:
                req = json.loads(line)
                sys.stdout.flush()
                sys.stderr.flush()
                try:
                    pid = os.fork()
                except OSError as exc:
                    reply({"id": req["id"], "error": f"fork failed: {exc}"})
                    continue
                if pid == 0:
                    os.close(wake_r)
                    os.close(wake_w)
                    os.close(req_fd)
                    os.close(rep_fd)
                    _child(req, server)  # does not return
                children.add(pid)
                reply({"id": req["id"], "pid": pid})
        reap()
    return 0


def _child(req: dict, server: int) -> None:
    """Become `python -m module args` in a process group of its own; never returns."""
    import runpy
    import shlex
    import traceback
    import warnings

    import setproctitle

    code = 1
    try:
        os.setpgrp()
        with contextlib.suppress(OSError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != server:  # the server died before the prctl
            os._exit(1)
        # ps, top and /proc/PID/cmdline show what the process is, not the server's command
        setproctitle.setproctitle(shlex.join([sys.executable, "-m", req["module"], *req["args"]]))
        signal.set_wakeup_fd(-1)
        for sig in (signal.SIGCHLD, signal.SIGTERM):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if req["log"] is not None:
            fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.close(fd)
        before = os.environ.get("PYTHONPATH", "")
        os.environ.clear()
        os.environ.update(req["env"])
        if os.environ.get("PYTHONPATH", "") != before:  # the paths a fresh interpreter would put first
            sys.path[1:1] = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p not in sys.path]
        os.chdir(req["cwd"])
        sys.argv = [req["module"], *req["args"]]
        # runpy warns that the module was imported before it runs as __main__: the server
        # imported it on purpose, and `python -m` has the same two copies once anything
        # imports the module by name.
        warnings.filterwarnings("ignore", message=".*found in sys[.]modules after import of package", category=RuntimeWarning)
        runpy.run_module(req["module"], run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        if exc.code is None:
            code = 0
        elif isinstance(exc.code, int):
            code = exc.code
        else:
            print(exc.code, file=sys.stderr)
    except KeyboardInterrupt:
        code = 128 + signal.SIGINT
    except BaseException:
        # Exit from here: leaving the handler would free the traceback's frames, and the
        # ROS objects in them, while DDS threads may hold their locks (seen: a child that
        # never exited after its context was shut down under it).
        traceback.print_exc()
        _exit(1)
    import atexit

    with contextlib.suppress(BaseException):
        atexit._run_exitfuncs()
    _exit(code)


def _exit(code: int) -> None:
    with contextlib.suppress(BaseException):
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(code)


def main(argv: list[str]) -> int:
    import gc
    import importlib

    req_fd, rep_fd, *modules = argv
    # setproctitle finds the command line's memory from the C environ, so a child sets its
    # title before it replaces its environment; SPT_NOENV (read then) keeps the title within
    # the server's command line's length, so /proc/PID/environ stays readable.
    os.environ["SPT_NOENV"] = "1"
    import setproctitle  # noqa: F401  (imported here once, used by the children)
    for module in modules:
        importlib.import_module(module)
    gc.collect()
    gc.freeze()
    return _serve(int(req_fd), int(rep_fd))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
