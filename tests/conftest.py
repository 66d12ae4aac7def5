"""Shared fixtures. ROS tests each get their own ROS_DOMAIN_ID and check afterwards that
no process of theirs is left and no Fast DDS segment of a dead process stays in /dev/shm.

`make test` runs the suite on pytest-xdist workers (one a core): tests go to whichever
worker is free, but those that share a module fixture, or make simulated hosts, one after
another on one (make_scheduler); each worker takes ROS domain ids from a band of its own."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_domains = itertools.count()


def _domain_id() -> int:
    # A band of 1..200 per xdist worker, spread in it by pid so that two suites on one host rarely meet.
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
    band = 200 // max(1, workers)
    return 1 + worker * band + (os.getpid() * 37 + next(_domains)) % band


# What pytest-xdist may run on different workers at once (make_scheduler): any two tests,
# but not two tests of a file whose tests share a module fixture (computed once per
# worker), nor two that make simulated hosts (network namespaces and a bridge; such a
# test has "host" or "partition" in its name), which run one after another.
SHARED_FILES = ("test_bags.py", "test_study.py")


def _scope(nodeid: str) -> str:
    path, _, name = nodeid.partition("::")
    if "host" in name or "partition" in name:
        return "simulated hosts"
    return path if Path(path).name in SHARED_FILES else nodeid


@pytest.hookimpl(optionalhook=True)  # a hook of pytest-xdist: the suite runs without it too
def pytest_xdist_make_scheduler(config, log):
    from xdist.scheduler import LoadScopeScheduling

    class Scheduler(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return _scope(nodeid)

    return Scheduler(config, log)


def processes_in_domain(domain: str) -> list[str]:
    """Command lines of live processes (not this one) whose environment has this domain."""
    found = []
    needle = f"ROS_DOMAIN_ID={domain}".encode()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            env = (proc / "environ").read_bytes().split(b"\0")
            if needle in env:
                status = (proc / "stat").read_text().split()
                if status[2] != "Z":
                    found.append((proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
        except OSError:
            continue
    return found


@pytest.fixture
def ros_env(monkeypatch):
    """Environment for ROS processes of one test; yields it (a dict) for subprocesses."""
    from afford_bringup.launch.processes import clean_stale_shm

    domain = str(_domain_id())
    for key, value in {
        "ROS_DOMAIN_ID": domain,
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
        "PYTHONUNBUFFERED": "1",
    }.items():
        monkeypatch.setenv(key, value)
    yield dict(os.environ)
    deadline = time.monotonic() + 10
    while processes_in_domain(domain) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = processes_in_domain(domain)
    clean_stale_shm()
    assert not left, f"processes left behind: {left}"


def afford(*args: str, env: dict, timeout: float = 240) -> subprocess.CompletedProcess:
    """Run the `afford` command line as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "afford_bringup.cli", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )


class Ran:
    """What a command printed and returned (the fields of subprocess.CompletedProcess)."""

    def __init__(self, returncode: int, stdout: str, stderr: str):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def afford_here(*args: str) -> Ran:
    """Run the `afford` command line in this process (fast: torch is imported already).
    An uncaught exception fails the test, as a traceback would."""
    import contextlib
    import io

    from afford_bringup.cli import main

    out, err = io.StringIO(), io.StringIO()
    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(list(args))
    finally:
        os.chdir(cwd)
    return Ran(code, out.getvalue(), err.getvalue())


def one_error(proc, *fragments: str) -> str:
    """Exit code 2, one line `afford: error: ...` naming every fragment, no traceback."""
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("afford: error: "), proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr, (fragment, proc.stderr)
    return proc.stderr


def stack_views(views):
    """Several batch-1 TeamViews as one batched view, in their order (the reference the
    batched robot-node paths are checked against)."""
    import torch

    from sim_node.world import TeamView

    fields = ("positions", "prev_positions", "capabilities", "target_positions", "requirements", "visited")
    return TeamView(**{f: torch.cat([getattr(v, f) for v in views]) for f in fields}, dynamics=views[0].dynamics)
