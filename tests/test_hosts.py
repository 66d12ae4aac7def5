"""Simulated hosts (network namespaces on a bridge, launch/hosts.py): what they are, that
they go away, and that a team across them plays as on one host."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO
from test_ros_team import in_process_episodes, run_team, write_config


def _netns() -> list[str]:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()


def _hosts_refused():
    from afford_bringup.launch.hosts import hosts_refused

    return hosts_refused()


needs_hosts = pytest.mark.skipif(_hosts_refused() is not None, reason=f"simulated hosts: {_hosts_refused()}")
HOSTS_TEAM = {
    "scenario": {"world": "continuous", "robots": 5, "targets": 8, "seed": 21},
    "stepping": {"mode": "lockstep", "deadline_s": 2.0},
    "robots": {"robot_3": {"policy": "greedy"}},
}


@needs_hosts
def test_hosts_are_namespaces_on_an_addressless_bridge_and_go_away(tmp_path):
    import json as _json

    from afford_bringup.launch.hosts import DATA_GROUP, SimulatedHosts

    hosts = SimulatedHosts(3, tmp_path)
    try:
        assert set(hosts.namespaces) <= set(_netns())
        bridge = _json.loads(subprocess.run(["ip", "-j", "addr", "show", "dev", hosts.bridge], capture_output=True, text=True).stdout)
        assert bridge[0]["addr_info"] == []  # nothing of it is reachable from this machine's own namespace
        ports = subprocess.run(["ip", "-o", "link", "show", "master", hosts.bridge], capture_output=True, text=True).stdout
        assert len(ports.splitlines()) == 3 and all(f"afv{os.getpid()}_" in line for line in ports.splitlines())
        for ns, address in zip(hosts.namespaces, hosts.addresses):
            links = subprocess.run(["ip", "-n", ns, "-o", "link"], capture_output=True, text=True).stdout
            assert [line.split(":")[1].strip().split("@")[0] for line in links.splitlines()] == ["lo", "eth0"]
            routes = subprocess.run(["ip", "-n", ns, "route"], capture_output=True, text=True).stdout
            assert "default" not in routes and address in subprocess.run(["ip", "-n", ns, "addr"], capture_output=True, text=True).stdout
        # where the link has multicast, a sample for several hosts is sent once, to the readers' group
        assert all(DATA_GROUP in profile.read_text() for profile in hosts.profiles)
        # but not what only the simulator reads (the robots' commands): sent to it alone
        simulator = hosts.environment(0, {}, "simulator")["FASTRTPS_DEFAULT_PROFILES_FILE"]
        assert DATA_GROUP not in Path(simulator).read_text() and hosts.addresses[0] in Path(simulator).read_text()
        with pytest.raises(ValueError, match="simulator on host 0"):
            hosts.environment(1, {}, "simulator")
    finally:
        hosts.close()
    assert not set(hosts.namespaces) & set(_netns())
    assert subprocess.run(["ip", "link", "show", hosts.bridge], capture_output=True).returncode != 0
    (tmp_path / "peers").mkdir()
    peers = SimulatedHosts(2, tmp_path / "peers", discovery="peers")  # no multicast route: unicast only
    try:
        assert not any(DATA_GROUP in profile.read_text() for profile in peers.profiles)
    finally:
        peers.close()


@needs_hosts
def test_the_hosts_of_a_killed_launcher_go_with_the_next_one(tmp_path):
    """A launcher killed outright (SIGKILL: no finally runs) leaves its namespaces and
    bridge; the next one to make hosts removes them (their names carry the dead pid)."""
    import signal
    import sys

    from afford_bringup.launch.hosts import SimulatedHosts

    code = (
        "import sys, time\nfrom pathlib import Path\nfrom afford_bringup.launch.hosts import SimulatedHosts\n"
        f"h = SimulatedHosts(2, Path({str(tmp_path / 'killed')!r}))\nprint(h.bridge, *h.namespaces, flush=True)\ntime.sleep(120)\n"
    )
    (tmp_path / "killed").mkdir()
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        bridge, *namespaces = child.stdout.readline().split()
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    assert namespaces and set(namespaces) <= set(_netns())  # left behind
    hosts = SimulatedHosts(1, tmp_path)  # the next run
    try:
        assert not set(namespaces) & set(_netns())
        assert subprocess.run(["ip", "link", "show", bridge], capture_output=True).returncode != 0
    finally:
        hosts.close()


@needs_hosts
@pytest.mark.parametrize("discovery", ["multicast", "peers", "server"])
def test_a_lockstep_episode_across_hosts_equals_the_single_host_one(discovery, tmp_path, ros_env):
    config = write_config(tmp_path, HOSTS_TEAM)
    run = tmp_path / "run"
    result = run_team(config, tmp_path / "result.json", ros_env, "--hosts", "3", "--discovery", discovery, "--run-dir", str(run))
    ref = in_process_episodes(config)[0]
    assert (result["visits"], result["steps"], result["credit"]) == (ref["visits"], ref["steps"], ref["credit"])
    assert sum(result["missed_deadlines"].values()) == 0
    assert not [ns for ns in _netns() if ns.startswith("afh")]
    if discovery == "server":  # on host 0, the only way between hosts (no multicast route, no peers)
        assert "Server Addresses:   UDPv4:[10." in (run / "discovery_server.log").read_text()


@needs_hosts
def test_ctrl_c_takes_the_hosts_down(tmp_path, ros_env):
    config = write_config(tmp_path, {**HOSTS_TEAM, "stepping": {"mode": "realtime", "rate_hz": 2.0}, "episodes": 3})
    proc = subprocess.Popen([sys.executable, "-m", "afford_bringup.cli", "team", str(config), "--hosts", "2"], env=ros_env,
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 60
    while not [ns for ns in _netns() if ns.startswith(f"afh{proc.pid}_")] and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(4)  # the team is up and playing
    proc.send_signal(subprocess.signal.SIGINT)
    proc.communicate(timeout=60)
    assert not [ns for ns in _netns() if ns.startswith(f"afh{proc.pid}_")]
    assert subprocess.run(["ip", "link", "show", f"afbr{proc.pid}"], capture_output=True).returncode != 0


@needs_hosts
def test_a_cut_host_drops_out_and_its_robots_come_back_when_the_link_returns(tmp_path, ros_env):
    config = write_config(tmp_path, {
        "scenario": {"world": "continuous", "robots": 6, "targets": 40, "seed": 5, "max_steps": 70},
        "stepping": {"mode": "realtime", "rate_hz": 5.0},
    })  # fmt: skip
    result = run_team(
        config, tmp_path / "result.json", ros_env, "--hosts", "2", "--partition", "1:10:30", "--run-dir", str(tmp_path / "run")
    )  # fmt: skip
    assert [(do, host) for _, do, host in result["partitions"]] == [("cut", 1), ("restore", 1)]
    cut, restored = result["partitions"][0][0], result["partitions"][1][0]
    assert 10 <= cut <= 13 and 30 <= restored <= 33
    far, near = ["robot_3", "robot_4", "robot_5"], ["robot_0", "robot_1", "robot_2"]
    events = {(robot, what): tick for tick, robot, what in result["robot_events"]}
    for robot in far:  # lost while cut off, back once the link returns
        assert cut <= events[(robot, "lost")] <= cut + 6
        assert restored <= events[(robot, "back")] <= restored + 15
    lost_at: dict[int, list[str]] = {}
    for robot in far:
        lost_at.setdefault(events[(robot, "lost")], []).append(robot)
    said = (tmp_path / "run" / "sim.log").read_text()
    for tick, robots in lost_at.items():  # one log line for the robots lost at a tick
        assert f"{', '.join(robots)} lost at tick {tick}: no command for" in said
    assert not any(robot in near for _, robot, _ in result["robot_events"])  # the simulator's side played on
    assert sum(result["missed_deadlines"][r] for r in near) <= 3
    assert min(result["missed_deadlines"][r] for r in far) >= restored - cut - 5
