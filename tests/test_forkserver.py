"""Node processes forked from a server that imported their modules already
(afford_bringup.launch.forkserver), as NodeProcesses starts them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from afford_bringup.launch.forkserver import ForkServer
from afford_bringup.launch.processes import NodeProcesses, die_with_parent, stop_group

CHILD = """
import os, signal, sys, time
print("preloaded" if "heavy_mod" in sys.modules else "fresh", sys.argv[1:], os.environ.get("AFFORD_T"), flush=True)
print(open("/proc/self/cmdline").read().replace("\\0", " ").strip(), flush=True)
if sys.argv[1] == "ignore-sigint":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    time.sleep(60)
if sys.argv[1] == "sleep":
    time.sleep(60)
if sys.argv[1] == "raise":
    raise ValueError("boom")
sys.exit(int(sys.argv[1]))
"""


@pytest.fixture
def modules(tmp_path, monkeypatch):
    (tmp_path / "heavy_mod.py").write_text("LOADED = True\n")
    (tmp_path / "child_mod.py").write_text(CHILD)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path[1:]]), "AFFORD_T": "server"}
    monkeypatch.chdir(tmp_path)
    return tmp_path, env


def _server(env, log_dir):
    def popen(argv, fds):
        log = open(log_dir / "server.log", "wb")  # noqa: SIM115
        return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, pass_fds=fds, preexec_fn=die_with_parent)

    return ForkServer(popen, env, modules=("heavy_mod",))


def test_a_forked_child_runs_the_module_with_its_arguments_environment_and_exit_code(modules):
    tmp, env = modules
    server = _server(env, tmp)
    try:
        child = server.spawn("child_mod", ["3"], tmp / "c.log", {**env, "AFFORD_T": "mine"})
        assert child.wait(timeout=30) == 3
        said = (tmp / "c.log").read_text().split("\n")
        assert said[0] == "preloaded ['3'] mine"
        assert said[1] == f"{sys.executable} -m child_mod 3"  # what ps shows: the node's command, not the server's
        crashed = server.spawn("child_mod", ["raise"], tmp / "r.log")
        assert crashed.wait(timeout=30) == 1
        assert "ValueError: boom" in (tmp / "r.log").read_text()
        assert crashed.poll() == 1
    finally:
        server.close()
    assert server.proc.returncode == 0


def test_forked_children_are_stopped_like_popen_ones(modules):
    tmp, env = modules
    server = _server(env, tmp)
    try:
        sleeper = server.spawn("child_mod", ["sleep"], tmp / "s.log")
        stubborn = server.spawn("child_mod", ["ignore-sigint"], tmp / "i.log")
        time.sleep(1.0)
        assert sleeper.poll() is None and os.getpgid(sleeper.pid) == sleeper.pid  # a group of its own
        with pytest.raises(subprocess.TimeoutExpired):
            sleeper.wait(timeout=0.1)
        assert stop_group(sleeper, grace_s=5) == 128 + signal.SIGINT  # KeyboardInterrupt, as python -m has it
        assert stop_group(stubborn, grace_s=0.5) == -signal.SIGKILL
    finally:
        server.close()


def test_the_children_die_with_their_server(modules):
    tmp, env = modules
    server = _server(env, tmp)
    child = server.spawn("child_mod", ["sleep"], tmp / "s.log")
    os.kill(server.proc.pid, signal.SIGKILL)
    assert child.wait(timeout=10) == -signal.SIGTERM
    deadline = time.monotonic() + 10
    while _alive(child.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(child.pid), "the child outlived its server"
    server.proc.wait()


def _alive(pid: int) -> bool:
    """Running or sleeping: neither gone nor a zombie its new parent has yet to reap."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("fork", [True, False])
def test_node_processes_start_modules_forked_or_fresh_alike(modules, fork):
    tmp, env = modules
    procs = NodeProcesses(tmp, env=env, fork=fork, preload=("heavy_mod",))
    try:
        procs.start_module("one", "child_mod", ["0"])
        assert procs.procs["one"].wait(timeout=60) == 0
        first = procs.log_tail("one").split("\n")[0]
        assert first == ("preloaded" if fork else "fresh") + " ['0'] server"
        assert set(procs.procs) == {"one"}  # the fork server is not one of the nodes
    finally:
        procs.stop()


def test_a_server_that_cannot_import_says_why(modules):
    from sim_node.errors import AffordError

    tmp, env = modules
    procs = NodeProcesses(tmp, env=env, preload=("heavy_mod", "no_such_module_here"))
    try:
        with pytest.raises(AffordError, match="(?s)exited with code 1 before starting child_mod.*No module named 'no_such_module_here'"):
            procs.start_module("one", "child_mod", ["0"])
    finally:
        procs.stop()


STUCK = """
import sys, time
from rclpy.node import Node
from sim_node import ros_io

class Stuck(Node):
    def __init__(self):
        super().__init__("stuck")
        print("up", flush=True)

    def destroy_node(self):  # as an entity still in use by an executor thread would
        time.sleep(60)

sys.exit(ros_io.run_node("stuck", Stuck))
"""


def test_a_node_stopped_by_a_signal_cannot_hang_in_its_shutdown(tmp_path, ros_env):
    from sim_node.ros_io import SHUTDOWN_GRACE_S

    (tmp_path / "stuck.py").write_text(STUCK)
    proc = subprocess.Popen([sys.executable, str(tmp_path / "stuck.py")], env=ros_env, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "up"
        started = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=SHUTDOWN_GRACE_S + 10) == -signal.SIGALRM
        assert time.monotonic() - started >= SHUTDOWN_GRACE_S - 0.5
    finally:
        proc.kill()
        proc.wait()
