"""Scale: what lets a team of 50 play in one process (one robot's decision, raw poses, the
team hub), component containers, and `afford bench scale`."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import REPO, afford, stack_views
from test_ros_team import in_process_episodes, run_team, write_config

from policies.affordance import affordance
from policies.registry import make_policy
from sim_node import messages
from sim_node.dynamics import ContinuousDynamics
from sim_node.world import TeamView

CKPT = str(REPO / "policies" / "checkpoints" / "affordance_mappo.pt")


def random_view(n: int, m: int, seed: int) -> TeamView:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(1, n, 2, generator=g) * 2 - 1
    return TeamView(
        positions=pos,
        prev_positions=pos - 0.05 * torch.rand(1, n, 2, generator=g),
        capabilities=torch.rand(1, n, generator=g),
        target_positions=torch.rand(1, m, 2, generator=g) * 2 - 1,
        requirements=torch.rand(1, m, generator=g) * 0.9 + 0.05,
        visited=torch.rand(1, m, generator=g) < 0.3,
        dynamics=ContinuousDynamics,
    )


@pytest.mark.parametrize("seed", range(5))
def test_one_robots_affordance_is_its_row_of_the_teams(seed):
    v = random_view(9, 14, seed)
    full = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited)
    for ego in range(9):
        one = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited, egos=torch.tensor([ego]))
        assert torch.equal(one[:, 0], full[:, ego])
    some = affordance(v.positions, v.capabilities, v.target_positions, v.requirements, v.visited, egos=torch.tensor([7, 2]))
    assert torch.equal(some, full[:, [7, 2]])


@pytest.mark.parametrize("policy", ["greedy", "affordance", "mappo"])
def test_a_robots_action_is_its_row_of_the_teams(policy):
    p = make_policy(policy, {"checkpoint": CKPT} if policy == "mappo" else {})
    for seed in range(6):
        v = random_view(7, 12, 100 + seed)
        team = p.act(v)[0].tolist()
        mine = [int(p.act(random_view(7, 12, 100 + seed), torch.tensor([ego]))[0]) for ego in range(7)]
        assert mine == team


def _assert_stacked_is_each_ones_own(p, views, egos, policy):
    """A container's decision for its robots' views stacked (act with egos, one row each):
    the same actions, published affordances and actor inputs as each robot's batch-1 one."""
    from policies.base import team_affordance
    from policies.observations import observe

    alone = [int(p.act(v, torch.tensor([e]))[0]) for v, e in zip(views, egos)]
    alone_aff = torch.cat([team_affordance(v, egos=torch.tensor([e])) for v, e in zip(views, egos)])
    stacked, rows = stack_views(views), torch.tensor(egos)
    assert p.act(stacked, rows).tolist() == alone
    assert torch.equal(team_affordance(stacked, egos=rows), alone_aff)
    if policy == "mappo":
        one = [observe(v, "affordance", egos=torch.tensor([e])) for v, e in zip(views, egos)]
        both = observe(stacked, "affordance", egos=rows)
        for part in ("ego", "targets", "mates"):
            assert torch.equal(getattr(both, part), torch.cat([getattr(o, part) for o in one]))


@pytest.mark.parametrize("policy", ["greedy", "affordance", "mappo"])
def test_decisions_taken_together_are_each_robots_own_bit_for_bit(policy):
    """Views of different teams, of one team (a container in lockstep: base._one_team,
    the teammates' tensors once), and of one team but each robot's own row and visited
    flags (robots answering from a predicted pose: dead_reckoning.py)."""
    from policies.base import _one_team

    p = make_policy(policy, {"checkpoint": CKPT} if policy == "mappo" else {})
    assert p.stateless
    for seed in range(12):
        egos = [(5 * k + seed) % 9 for k in range(6)]
        _assert_stacked_is_each_ones_own(p, [random_view(9, 14, 1000 * seed + k) for k in range(6)], egos, policy)
        same = [random_view(9, 14, seed) for _ in egos]
        assert _one_team(stack_views(same), torch.tensor(egos)) is not None
        _assert_stacked_is_each_ones_own(p, same, egos, policy)
        own = [_with_own_row(random_view(9, 14, seed), e, 100 * seed + k) for k, e in enumerate(egos)]
        assert _one_team(stack_views(own), torch.tensor(egos)) is not None
        _assert_stacked_is_each_ones_own(p, own, egos, policy)
    assert _one_team(stack_views([random_view(9, 14, 1), random_view(9, 14, 2)]), torch.tensor([0, 1])) is None
    # a teammate's row that differs in another robot's view is not one team
    other = [random_view(9, 14, 1), random_view(9, 14, 1)]
    other[1] = _with_own_row(other[1], 4, 0)
    assert _one_team(stack_views(other), torch.tensor([0, 1])) is None
    assert _one_team(stack_views(other), torch.tensor([0, 4])) is not None


def test_robots_share_a_policy_object_only_where_it_keeps_nothing_per_robot(tmp_path):
    from afford_nodes.shared_policies import SharedPolicies

    shared = SharedPolicies()
    assert shared.get("affordance", {"rho": 1.0}) is shared.get("affordance", {"rho": 1.0})
    assert shared.get("affordance", {"rho": 1.0}) is not shared.get("affordance", {"rho": 2.0})
    assert shared.get("cbba", {}) is not shared.get("cbba", {})  # its plan is its robot's
    ckpt = tmp_path / "actor.pt"
    ckpt.write_bytes(Path(CKPT).read_bytes())
    first = shared.get("mappo", {"checkpoint": str(ckpt)})
    assert shared.get("mappo", {"checkpoint": str(ckpt)}) is first
    os.utime(ckpt, ns=(0, 10**9))  # rewritten since: loaded anew
    assert shared.get("mappo", {"checkpoint": str(ckpt)}) is not first


def _with_own_row(view: TeamView, ego: int, seed: int) -> TeamView:
    """The view as robot `ego` has it when it answers from a predicted pose: its own row
    moved, and a target it will have visited on the way marked."""
    g = torch.Generator().manual_seed(seed)
    positions, visited = view.positions.clone(), view.visited.clone()
    positions[0, ego] += 0.05 * torch.randn(2, generator=g)
    visited[0, int(torch.randint(visited.shape[1], (1,), generator=g))] = True
    return dataclasses.replace(view, positions=positions, visited=visited)


def test_poses_read_in_place_equal_the_deserialized_ones():
    from rclpy.serialization import serialize_message

    from sim_node import ros_io

    for tick, x, y in [(0, 0.0, 0.0), (1234, 0.25, -0.75), (10**7, -1.0, 1e-9)]:
        data = serialize_message(messages.make_pose(tick, x, y))
        assert messages.read_pose_cdr(data) == (tick, x, y) == ros_io.read_raw_pose(data)
    # Another frame is not read in place; the deserialized message then fails read_pose's check.
    other = messages.make_pose(3, 0.1, 0.2)
    other.header.frame_id = "map"
    data = serialize_message(other)
    assert messages.read_pose_cdr(data) is None
    with pytest.raises(messages.MessageError, match="frame_id is 'map'"):
        ros_io.read_raw_pose(data)
    for junk in (b"", b"\x00\x01\x00\x00garbage", b"\x07" * 90):
        with pytest.raises(messages.MessageError):
            ros_io.read_raw_pose(junk)


def test_poses_serialized_in_place_and_commands_read_in_place_equal_rclpys():
    """The simulator's poses and the robots' commands are serialized without the message
    (messages.pose_cdr, command_cdr), the simulator's commands read without it
    (read_command_cdr): the same bytes as serialize_message (all
    but the CDR padding, which it leaves uninitialized) and the same values as read_command,
    errors included."""
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.serialization import deserialize_message, serialize_message

    from sim_node import ros_io

    for tick, x, y in [(0, 0.0, 0.0), (1234, 0.25, -0.75), (10**7, -1.0, 1e-9), (3, 2.5, -3.0)]:
        mine, rclpys = messages.pose_cdr(tick, x, y), serialize_message(messages.make_pose(tick, x, y))
        assert len(mine) == len(rclpys) == 84 and mine[:22] == rclpys[:22] and mine[28:] == rclpys[28:]
        assert deserialize_message(mine, PoseStamped) == messages.make_pose(tick, x, y)
        data = serialize_message(messages.make_command(tick, x, y))
        mine = messages.command_cdr(tick, x, y)
        assert len(mine) == len(data) == 76 and mine[:22] == data[:22] and mine[28:] == data[28:]
        assert deserialize_message(mine, TwistStamped) == messages.make_command(tick, x, y)
        assert messages.read_command_cdr(data) == messages.read_command(messages.make_command(tick, x, y))
        assert ros_io.read_raw_command(data) == (tick, max(-1.0, min(1.0, x)), max(-1.0, min(1.0, y)))
    other = messages.make_command(5, 0.5, 0.5)
    other.header.frame_id = "a_much_longer_frame_name"  # read_command does not check the frame: read in place
    assert messages.read_command_cdr(serialize_message(other)) == (5, 0.5, 0.5)
    bad = messages.make_command(5, 0.5, 0.5)
    bad.twist.linear.x = float("nan")
    assert messages.read_command_cdr(serialize_message(bad)) is None
    with pytest.raises(messages.MessageError, match="non-finite command"):
        ros_io.read_raw_command(serialize_message(bad))
    bad = messages.make_command(5, 0.5, 0.5)
    bad.header.stamp.nanosec = 1  # not a tick
    with pytest.raises(messages.MessageError, match="is not a tick"):
        ros_io.read_raw_command(serialize_message(bad))
    for junk in (b"", b"\x00\x01\x00\x00garbage", b"\x07" * 90):
        with pytest.raises(messages.MessageError):
            ros_io.read_raw_command(junk)


def test_process_sampler_counts_a_childs_cpu():
    from afford_bringup.launch.process_sampler import ProcessSampler

    with ProcessSampler(period_s=0.05, pss_every=1) as sampler:
        start = time.monotonic()
        subprocess.run([sys.executable, "-c", "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass"])
        end = time.monotonic()
        time.sleep(0.1)
    assert 0.4 < sampler.cpu_between(start, end) < 0.6 + (end - start)
    assert sampler.peak_processes >= 2 and sampler.peak_pss_mb > 5


def test_composition_is_checked():
    from afford_bringup.launch.team_config import parse
    from sim_node.errors import ConfigError

    base = {"scenario": {"robots": 3, "targets": 3, "seed": 1}}
    assert parse({**base, "composition": {"robots_per_process": 2}}).process_groups() == [["robot_0", "robot_1"], ["robot_2"]]
    for bad, text in [({"robots_per_process": 0}, "at least 1"), ({"per": 2}, "unknown key"), (3, "expected a mapping")]:
        with pytest.raises(ConfigError, match=text):
            parse({**base, "composition": bad})


def test_a_container_does_not_decide_for_a_tick_that_is_over(ros_env):
    """The hub's private targets reader (newest_tick.py) has tick 5 while its executor
    still hands its robots tick 3: their decision for tick 3 would come after the tick, and
    is not taken; tick 5 is answered. Across an episode boundary ticks are compared only
    once both readers have the new episode."""
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2

    from afford_nodes.robot_node import RobotNode
    from afford_nodes.team_hub import TeamHub
    from sim_node import ros_io, topics

    def cloud(tick):
        return messages.targets_to_cloud(tick, [[0.5, 0.5], [-0.5, 0.2]], [0.3, 0.4], [False, False], [-1, -1])

    rclpy.init(args=[])
    try:
        hub = TeamHub()
        robot = RobotNode(hub=hub, namespace="/robot_0", parameter_overrides=[Parameter("capability", value=0.8)])
        answered = []
        robot._pub_cmd = type("Pub", (), {"publish": lambda _, msg: answered.append(ros_io.read_raw_command(msg)[0])})()
        sim = rclpy.create_node("fake_sim")
        pub = sim.create_publisher(PointCloud2, topics.TARGETS.path(), ros_io.writer_qos(topics.TARGETS))
        try:
            robot._on_targets(cloud(0))
            robot._take_own_pose((0, 0.0, 0.0))
            assert answered == [0] and hub.over == 0
            pub.publish(cloud(5))  # the simulator is at tick 5; nobody spins: only the private reader has it
            deadline = time.monotonic() + 10
            hub._newest.poll()
            while not hub._newest.over(3) and time.monotonic() < deadline:
                time.sleep(0.05)
                hub._newest.poll()
            assert hub._newest.tick == 5
            robot._on_targets(cloud(3))
            robot._take_own_pose((3, 0.1, 0.0))
            assert answered == [0] and hub.over == 1
            robot._on_targets(cloud(5))
            robot._take_own_pose((5, 0.2, 0.0))
            assert answered == [0, 5] and hub.over == 1
            # An episode boundary: the executor hands the robots the next episode's tick 0
            # before the private reader has it; tick 0 is not taken for one behind tick 5.
            newest = hub._newest
            for tick in [*range(6), 0]:
                newest.heard(cloud(tick))
            assert not newest.over(0)
            pub.publish(cloud(0))
            pub.publish(cloud(1))
            newest.poll()
            while newest.tick != 1 and time.monotonic() < deadline + 10:
                time.sleep(0.05)
                newest.poll()
            assert newest.over(0) and not newest.over(1)
        finally:
            sim.destroy_node()
            robot.destroy_node()
            hub.node.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_containers_robots_on_sim_time_share_one_clock_subscription(ros_env):
    """Robot nodes on sim time in a container take /clock through the hub: one subscription
    for the process (not one a robot), and every robot's clock reads the simulator's
    time; a robot that leaves is no longer set."""
    import rclpy
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock as ClockMsg

    import afford_nodes.team_hub as team_hub
    from afford_nodes.robot_node import RobotNode
    from sim_node import topics

    rclpy.init(args=[])
    try:
        hub = team_hub.TeamHub()
        overrides = [Parameter("capability", value=0.5), Parameter("use_sim_time", value=True)]
        robots = [RobotNode(hub=hub, namespace=f"/robot_{k}", parameter_overrides=overrides) for k in range(3)]
        on_wall = RobotNode(hub=hub, namespace="/robot_3", parameter_overrides=overrides[:1])
        subs = [s for node in [hub.node, *robots, on_wall] for s in node.subscriptions if s.topic_name == topics.CLOCK.path()]
        assert len(subs) == 1 and subs[0] in hub.node.subscriptions
        hub._on_clock(ClockMsg(clock=messages.tick_stamp(42)))
        stamp = messages.tick_stamp(42)
        assert all(r.get_clock().now().nanoseconds == stamp.sec * 10**9 + stamp.nanosec for r in robots)
        assert on_wall.get_clock().now().nanoseconds > 10**18  # its own, the wall clock's
        robots[0].destroy_node()
        assert hub._on_sim_time == set(robots[1:])
        later = messages.tick_stamp(43)
        hub._on_clock(ClockMsg(clock=later))
        assert all(r.get_clock().now().nanoseconds == later.sec * 10**9 + later.nanosec for r in robots[1:])
        for node in [*robots[1:], on_wall, hub.node]:
            node.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_containers_robots_take_teammates_poses_once_and_decide_together(ros_env, monkeypatch):
    """In a container the hub reads a teammate's pose once and sets it into each robot's
    model; whether the robots are ready is asked once the burst is in (the settle timer),
    and those it makes ready decide in one batch, with a robot its own pose made ready
    meanwhile (one made ready at two ticks meanwhile acts once, for the newer). A robot
    with an injected link fault takes its own copies (its radio delays or drops them one
    by one); a malformed pose is each taker's dropped message."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    import afford_nodes.team_hub as team_hub
    from afford_nodes.robot_node import RobotNode
    from sim_node import topics

    batches = []
    real_decide = team_hub.decide_together
    monkeypatch.setattr(team_hub, "decide_together", lambda due: (batches.append(len(due)), real_decide(due)))
    targets = messages.targets_to_cloud(0, [[0.5, 0.5], [-0.5, 0.2]], [0.3, 0.4], [False, False], [-1, -1])
    start = {"robot_0": (0.0, 0.0), "robot_1": (0.4, 0.1), "robot_2": (-0.3, 0.2), "robot_3": (0.1, -0.6)}
    rclpy.init(args=[])
    try:
        hub = team_hub.TeamHub()
        robots = [
            RobotNode(hub=hub, namespace=f"/{name}", parameter_overrides=[
                Parameter("capability", value=0.5), *([Parameter("link_delay_ticks", value=1)] if name == "robot_3" else [])])
            for name in start
        ]  # fmt: skip
        answered = []
        for robot in robots:
            robot._pub_cmd = type("Pub", (), {"publish": lambda _, msg, r=robot.robot: answered.append(r)})()
        deadline = time.monotonic() + 10
        while any(len(r.model.mates) < 3 for r in robots) and time.monotonic() < deadline:
            time.sleep(0.05)
            hub.refresh()
        assert all(len(r.model.mates) == 3 for r in robots)
        for robot in robots:
            for name in start:
                if name != robot.robot:
                    robot._on_mate_capability(name, messages.make_capability(0.5))
        takers = {key[0]: [r.robot for r in t.robots] for key, t in hub._poses.items()}
        assert takers == {topics.POSE.path(n): [r for r in ("robot_0", "robot_1", "robot_2") if r != n] for n in start}
        for robot in robots:
            robot._on_targets(targets)

        def poses_of(tick: int) -> None:
            """Every robot's pose of `tick`, handed to the hub as its executor would; robot_2's
            last, which makes it ready at once (its teammates' poses are in)."""
            for name in ("robot_3", "robot_0", "robot_1", "robot_2"):
                pose = serialize_message(messages.make_pose(tick, *start[name]))
                for callback in hub._topics[next(k for k in hub._topics if k[0] == topics.POSE.path(name))][1]:
                    hub._together(lambda c=callback, p=pose: c(p))

        poses_of(0)  # robot_2, ready at once, waits for the others' check all the same
        # the poses are in every taker's model, and nobody has been asked yet
        assert answered == [] and hub._settling
        assert [r.model.mates["robot_3"].pose_tick for r in robots[:3]] == [0, 0, 0]
        assert robots[3].model.mates["robot_0"].pose_tick is None  # its radio holds its copy a tick
        # the three share one team table, into which each pose was set once; robot_3 has its own
        table = robots[0].model.table
        assert robots[1].model.table is table and robots[2].model.table is table and robots[3].model.table is not table
        assert table.poses == 4 and robots[3].model.table.poses == 0
        hub._settle()
        assert sorted(answered) == ["robot_0", "robot_1", "robot_2"] and batches == [3]
        assert not hub._settling
        # two ticks in before the check runs (an executor behind): robot_2, made ready by its
        # own pose at both, acts once, with the others, for the newer tick
        answered.clear()
        batches.clear()
        for tick in (1, 2):
            cloud = messages.targets_to_cloud(tick, [[0.5, 0.5], [-0.5, 0.2]], [0.3, 0.4], [False, False], [-1, -1])
            hub._fan_out(next(k for k in hub._topics if k[0] == topics.TARGETS.path()), cloud, False)  # as the executor would
            poses_of(tick)
        shared = lambda: sorted(r for r in answered if r != "robot_3")  # noqa: E731 (robot_3's radio answers on its own)
        assert shared() == [] and [t for r, t in hub._acting if r is robots[2]] == [1, 2]
        hub._settle()
        assert shared() == ["robot_0", "robot_1", "robot_2"]  # robot_2 once
        dropped = [r._warn.dropped for r in robots]
        hub._poses[(topics.POSE.path("robot_3"), next(iter(hub._poses))[1])](b"not a pose")
        assert [r._warn.dropped - d for r, d in zip(robots, dropped)] == [1, 1, 1, 0]
        for robot in robots:
            robot.destroy_node()
        assert not hub._poses  # the last taker of each topic took its subscription with it
        assert not table.mates  # and the shared table let go of the teammates they held
        hub.node.destroy_node()
    finally:
        rclpy.shutdown()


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


class _GraphOf:
    """A fake node's graph: `publishers` by topic, counted as ros_io.count_publishers asks."""

    publishers: dict = {}

    @property
    def handle(self):
        node = self

        class Handle:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                return False

            def get_count_publishers(self, topic):
                return node.publishers.get(topic, 0)

        return Handle()


def test_listed_teammates_are_looked_up_by_name():
    from afford_nodes import graph

    class Node(_GraphOf):  # what publishing_robots asks of a node
        context = object()
        publishers = {"/robot_1/capability": 1, "/robot_2/capability": 0, "/robot_9/capability": 1}

        def get_topic_names_and_types(self):
            raise AssertionError("a listed team is not looked for in the graph")

    listed = frozenset({"robot_0", "robot_1", "robot_2"})
    assert graph.publishing_robots(Node(), 0.2, 1.0, listed) == {"robot_1"}  # robot_9 publishes but is not listed


def test_a_discovery_server_that_cannot_start_is_said(tmp_path, monkeypatch):
    from afford_bringup.launch import discovery_server
    from sim_node.errors import AffordError

    monkeypatch.setattr(discovery_server, "server_command", lambda address, port: (["sh", "-c", "echo port 11811 in use; exit 3"], {}))
    with pytest.raises(AffordError, match="exited with code 3(.|\n)*port 11811 in use"), discovery_server.running(tmp_path):
        pass


def test_a_hubs_round_gives_every_robot_the_same_graph_answer():
    """The robots of a container look for teammates in one round of the hub, at one `now`:
    a cached answer that would expire between two of them by the clock does not, so none
    takes a new teammate a round after the others (the simulator, which sees the hub
    subscribe, once started before one of them had: a flaky lockstep episode)."""
    from afford_nodes import graph

    class Node(_GraphOf):
        context = object()
        publishers = {"/robot_1/capability": 1}

    listed, t = frozenset({"robot_0", "robot_1", "robot_2"}), 1000.0
    first = graph.publishing_robots(Node(), 0.2, 1.0, listed, now=t)
    assert first == {"robot_1"}
    Node.publishers["/robot_2/capability"] = 1  # robot_2 comes while the round goes on
    assert graph.publishing_robots(Node(), 0.2, 1.0, listed, now=t) == first  # the round's answer
    assert graph.publishing_robots(Node(), 0.2, 1.0, listed, now=t + 0.1) == {"robot_1", "robot_2"}  # the next round


def test_quiet_graph_looks_are_spread_so_that_processes_do_not_look_together():
    """While the answer does not change the wait grows to the quiet period, and from there
    each wait is drawn from [1, 1 + QUIET_SPREAD] quiet periods: the containers of a team,
    started together, no longer look in the same tick every second."""
    from afford_nodes import graph

    class Node(_GraphOf):
        context = object()
        publishers = {"/robot_1/capability": 1}

    node, listed, t, waits = Node(), frozenset({"robot_1"}), 5000.0, []
    for _ in range(40):
        graph.publishing_robots(node, 0.2, 1.0, listed, now=t)
        look = graph._looked[(id(node.context), listed)]
        waits.append(look.wait_s)
        t = look.when + look.wait_s + 0.001
    quiet = waits[5:]
    assert waits[:4] == [0.1, 0.2, 0.4, 0.8] and all(1.0 <= w <= 1.0 + graph.QUIET_SPREAD for w in quiet)
    assert max(quiet) - min(quiet) > 0.1  # drawn, not one fixed period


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


def test_a_process_keeps_its_freed_tensors_memory():
    """After keep_freed_memory five 2 MB tensors allocated again and again reuse the heap:
    without it glibc gives the freed memory back and faults its pages in anew each round
    (sim_node/heap.py); a process it starts has the same thresholds."""
    from sim_node.heap import KEEP_BYTES

    script = (
        "import resource, sys, torch\n"
        "from sim_node.heap import keep_freed_memory\n"
        "def faults():\n"
        "    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "    for _ in range(50):\n"
        "        kept = [torch.zeros(512, 1024) for _ in range(5)]\n"
        "    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before\n"
        "plain = faults()\n"
        "assert keep_freed_memory()\n"
        "faults()\n"
        "import os, subprocess\n"  # what it starts gets the same thresholds through the environment
        "child = subprocess.run([sys.executable, '-c', 'import os; print(os.environ[\"MALLOC_TRIM_THRESHOLD_\"])'],\n"
        "                       capture_output=True, text=True).stdout.strip()\n"
        "print(plain, min(faults() for _ in range(3)), child)\n"  # the best of three: once in `make
        # test` a round had 2,048 (4 tensors' pages; likeliest the kernel's reclaim, DAMON runs here)
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    plain, kept, child = (int(v) for v in done.stdout.split())
    assert plain > 50 * 100 and kept < 50 * 10, (plain, kept)  # (measured: 11,317 and 0)
    assert child == KEEP_BYTES


def test_the_objects_of_a_started_process_are_out_of_the_collectors_reach():
    """A full collection scans every object the collector tracks (torch's and rclpy's: a
    100-robot process stalled 172 ms in one mid-episode); once the nodes are built they
    are frozen, and what a later collection scans is only what came after."""
    script = (
        "import gc, rclpy, torch\n"
        "from sim_node.heap import freeze_startup_objects\n"
        "before = len(gc.get_objects())\n"
        "freeze_startup_objects()\n"
        "print(before, len(gc.get_objects()), gc.get_freeze_count())\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    before, after, frozen = (int(v) for v in done.stdout.split())
    assert before > 50_000 and after < before // 100 and frozen >= before // 2, (before, after, frozen)
