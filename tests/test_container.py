"""Component containers (several robot nodes in one process, afford_nodes.container and
team_hub), discovery, and `afford bench scale`."""

from __future__ import annotations

import json
import time

import pytest
from conftest import REPO, afford
from test_hosts import HOSTS_TEAM
from test_ros_team import in_process_episodes, run_team, write_config

CKPT = str(REPO / "policies" / "checkpoints" / "affordance_mappo.pt")


def test_composition_is_checked():
    from afford_bringup.launch.team_config import parse
    from sim_node.errors import ConfigError

    base = {"scenario": {"robots": 3, "targets": 3, "seed": 1}}
    assert parse({**base, "composition": {"robots_per_process": 2}}).process_groups() == [["robot_0", "robot_1"], ["robot_2"]]
    for bad, text in [({"robots_per_process": 0}, "at least 1"), ({"per": 2}, "unknown key"), (3, "expected a mapping")]:
        with pytest.raises(ConfigError, match=text):
            parse({**base, "composition": bad})


def test_containers_play_the_in_process_episodes(tmp_path, ros_env):
    config = write_config(tmp_path, {
        "scenario": {"world": "continuous", "robots": 5, "targets": 8, "seed": 21}, "episodes": 2,
        "stepping": {"mode": "lockstep", "deadline_s": 2.0}, "composition": {"robots_per_process": 3},
        "robots": {"robot_0": {"policy": "mappo", "checkpoint": CKPT}, "robot_1": {"policy": "greedy"},
                   "robot_2": {"policy": "mappo", "checkpoint": CKPT}},
    })  # fmt: skip
    result = run_team(config, tmp_path / "result.json", ros_env, "--run-dir", str(tmp_path / "run"))
    for ros, ref in zip(result["episodes"], in_process_episodes(config)):  # two actors decide together, a greedy alone
        assert (ros["visits"], ros["steps"]) == (ref["visits"], ref["steps"])
        assert sum(ros["missed_deadlines"].values()) == 0
    logs = sorted(p.name for p in (tmp_path / "run").glob("*.log"))
    assert logs == ["container_robot_0-robot_2.log", "container_robot_3-robot_4.log", "sim.log"]  # containers are not forked


def test_bench_scale_reports_every_size_and_mode(tmp_path, ros_env):
    out = tmp_path / "scale.json"
    ran = afford(
        "bench", "scale", "--robots", "2", "4", "--modes", "single-process", "processes", "--policies", "affordance",
        "--steps", "15", "--json", str(out), env=ros_env, timeout=600,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    rows = json.loads(out.read_text())["scale"]
    assert [(r["robots"], r["mode"]) for r in rows] == [(2, "single-process"), (2, "processes"), (4, "single-process"), (4, "processes")]
    for r in rows:
        assert r["discovery"] == "multicast"
        assert r["lockstep_ticks_per_s"] > 0 and 0 <= r["missed_share"] <= 1
        assert 0 < r["latency_ms_p50"] <= r["latency_ms_p99"]
        assert r["cpu_s_per_tick"] > 0 and r["pss_mb"] > 50 and r["startup_s"] > 0 and r["machine_ms"] > 0
        # every pose goes at least to its robot and to each process that hosts a teammate
        assert r["messages_per_tick"] >= 2 * r["robots"]
    by = {(r["robots"], r["mode"]): r for r in rows}
    assert by[(4, "processes")]["processes"] >= 6  # the launcher, the simulator and four robots
    assert by[(4, "processes")]["messages_per_tick"] > by[(4, "single-process")]["messages_per_tick"]


@pytest.mark.parametrize("per_process", [1, 3])
def test_a_team_under_a_discovery_server_plays_the_in_process_episode(per_process, tmp_path, ros_env):
    """Robots that are plain clients of a discovery server are told only of the endpoints
    they match, so they subscribe to their listed teammates by name (one process each, or
    through a container's hub); the episode is the one of simple discovery."""
    team = {**HOSTS_TEAM, "composition": {"robots_per_process": per_process}, "default": {"teammate_wait_s": 1.5}}
    config = write_config(tmp_path, team)  # a wait that no load runs out (lockstep equality: docs/foundation.md)
    run = tmp_path / "run"
    result = run_team(config, tmp_path / "result.json", ros_env, "--discovery", "server", "--run-dir", str(run))
    ref = in_process_episodes(config)[0]
    assert (result["visits"], result["steps"], result["credit"]) == (ref["visits"], ref["steps"], ref["credit"])
    assert sum(result["missed_deadlines"].values()) == 0
    served = (run / "discovery_server.log").read_text()
    assert "Server is running" in served and "Server shut down" in served  # started for the run, stopped after it
    params = (run / "params.yaml").read_text()
    assert params.count("teammates: robot_0,robot_1,robot_2,robot_3,robot_4") == 5
    assert not any("ROS_SUPER_CLIENT" in log.read_text() for log in run.glob("*robot_*.log"))  # no robot warned


def test_a_discovery_server_that_cannot_start_is_said(tmp_path, monkeypatch):
    from afford_bringup.launch import discovery_server
    from sim_node.errors import AffordError

    monkeypatch.setattr(discovery_server, "server_command", lambda address, port: (["sh", "-c", "echo port 11811 in use; exit 3"], {}))
    with pytest.raises(AffordError, match="exited with code 3(.|\n)*port 11811 in use"), discovery_server.running(tmp_path):
        pass


def test_teammates_and_discovery_are_checked(tmp_path):
    from afford_bringup.launch.launcher import run_team as launch
    from afford_bringup.launch.team_config import parse
    from afford_nodes.settings import roster
    from sim_node.errors import AffordError, ConfigError

    assert roster(" robot_0, robot_1  robot_2,") == {"robot_0", "robot_1", "robot_2"} and roster(" ") is None
    base = {"scenario": {"robots": 3, "targets": 3, "seed": 1}}
    with pytest.raises(ConfigError, match="teammates.*not a robot name: 'robot-1'"):
        parse({**base, "default": {"teammates": "robot_0, robot-1"}})
    config = parse(base)
    for kwargs, text in [
        ({"discovery": "peers"}, "--discovery peers .* give --hosts"),
        ({"discovery": "server", "single_process": True}, "not with --single-process"),
        ({"discovery": "gossip"}, "expected one of auto, multicast, peers, server"),
    ]:
        with pytest.raises(AffordError, match=text):
            launch(config, run_dir=tmp_path / "run", **kwargs)
    assert not list((tmp_path / "run").glob("*.log"))  # refused before anything started


def test_a_containers_robots_on_sim_time_share_one_clock_reader(ros_env):
    """Robots of one container on sim time follow /clock through their hub's one
    subscription (not one a robot: a delivery each a tick); one turned off sim time is on
    wall time again, the others keep /clock."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from afford_nodes.robot_node import RobotNode
    from afford_nodes.team_hub import TeamHub

    rclpy.init(args=[])
    try:
        hub = TeamHub()
        sim_time = [Parameter("use_sim_time", value=True)]
        robots = [RobotNode(hub=hub, namespace=f"/robot_{k}", parameter_overrides=sim_time) for k in range(3)]
        sim = rclpy.create_node("fake_sim")
        pub = sim.create_publisher(Clock, "/clock", 10)
        executor = SingleThreadedExecutor()
        for node in [hub.node, *robots, sim]:
            executor.add_node(node)

        def clock_reaches(sec, who):
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                pub.publish(Clock(clock=Time(sec=sec)))
                executor.spin_once(timeout_sec=0.05)
                if all(r.get_clock().now().nanoseconds == sec * 10**9 for r in who):
                    return True
            return False

        try:
            readers = [n for n in [hub.node, *robots] for s in n.subscriptions if s.topic_name == "/clock"]
            assert readers == [hub.node]
            assert clock_reaches(42, robots)
            robots[0].set_parameters([Parameter("use_sim_time", value=False)])
            assert clock_reaches(43, robots[1:])
            assert robots[0].get_clock().now().nanoseconds > 10**18  # wall time (2001 on)
        finally:
            for node in [sim, *robots, hub.node]:
                node.destroy_node()
    finally:
        rclpy.shutdown()


def test_the_newest_tick_is_what_reached_the_process_ahead_of_its_executor(ros_env):
    """A container's private targets reader (newest_tick.py) has tick 5 while nobody spins
    (its executor would still hand the robots tick 3): tick 3 is over, tick 5 is not.
    Across an episode boundary ticks are compared only once both have the new episode."""
    import rclpy
    from sensor_msgs.msg import PointCloud2

    from afford_nodes.newest_tick import NewestTick
    from sim_node import messages, ros_io, topics

    def cloud(tick):
        return messages.targets_to_cloud(tick, [[0.5, 0.5], [-0.5, 0.2]], [0.3, 0.4], [False, False], [-1, -1])

    def poll_until(newest, tick):
        deadline = time.monotonic() + 10
        newest.poll()
        while newest.tick != tick and time.monotonic() < deadline:
            time.sleep(0.05)
            newest.poll()

    rclpy.init(args=[])
    try:
        node, sim = rclpy.create_node("hub_like"), rclpy.create_node("fake_sim")
        newest = NewestTick(node)
        pub = sim.create_publisher(PointCloud2, topics.TARGETS.path(), ros_io.writer_qos(topics.TARGETS))
        try:
            for tick in range(4):
                newest.heard(cloud(tick))
            pub.publish(cloud(5))
            poll_until(newest, 5)
            assert newest.tick == 5 and newest.over(3) and not newest.over(5)
            for tick in (4, 5, 0):  # the executor hands the next episode's tick 0 first
                newest.heard(cloud(tick))
            assert not newest.over(0)  # not taken for a tick behind tick 5
            pub.publish(cloud(0))
            pub.publish(cloud(1))
            poll_until(newest, 1)
            assert newest.over(0) and not newest.over(1)
        finally:
            newest.destroy()
            sim.destroy_node()
            node.destroy_node()
    finally:
        rclpy.shutdown()


def test_the_newest_tick_is_not_told_the_time_by_a_cloud_the_robots_drop():
    """The garbage saboteur's one-target cloud stamped with the last episode's tick 16,
    arriving after the simulator's tick 0 of the next episode, must not make tick 0 look
    over (it did: two robots skipped tick 0 of a lockstep episode and missed it)."""
    import numpy as np

    from afford_nodes.newest_tick import Run
    from sim_node import messages

    def targets(tick, m=3, x=0.5):
        return messages.Targets(tick, np.full((m, 2), x, np.float32), np.full(m, 0.4, np.float32), np.zeros(m, bool), np.full(m, -1))

    run = Run()
    for tick in range(17):
        run.add(targets(tick))
    run.add(targets(16, m=1))  # a saboteur's, within the episode: dropped
    assert (run.tick, run.episodes) == (16, 0)
    run.add(targets(0, x=-0.5))  # the next episode
    run.add(targets(16, m=1))  # the saboteur's, stamped with the old episode's tick
    run.add(targets(16))  # the old episode's last cloud, come late
    assert (run.tick, run.episodes) == (0, 1)
    run.add(targets(1, x=-0.5))
    assert (run.tick, run.episodes) == (1, 1)
