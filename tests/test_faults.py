"""Faults a fleet meets (issue 9), each with a seeded test of the property itself."""

from __future__ import annotations

import math
import time

from conftest import REPO

SCENARIO = REPO / "ros2_ws" / "demo_scenario.json"


def _contract_only_robot(name: str, capability: float):
    """A robot node written from the topic contract alone: it hears its own pose and the
    targets, never a teammate, and heads for the closest target it can afford."""
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import Float32

    from sim_node import messages, ros_io, topics

    node = rclpy.create_node("greedy_by_hand", namespace=f"/{name}")
    cmd = node.create_publisher(TwistStamped, topics.CMD_VEL.path(name), ros_io.writer_qos(topics.CMD_VEL))
    cap = node.create_publisher(Float32, topics.CAPABILITY.path(name), ros_io.writer_qos(topics.CAPABILITY))
    cap.publish(Float32(data=capability))
    state = {}

    def act():
        pose, targets = state.get("pose"), state.get("targets")
        if pose is None or targets is None or pose[0] != targets.tick or state.get("acted") == pose[0]:
            return
        state["acted"] = pose[0]
        best, vx, vy = math.inf, 0.0, 0.0
        for (x, y), req, seen in zip(targets.positions, targets.requirements, targets.visited):
            d = math.hypot(x - pose[1], y - pose[2])
            if not seen and req <= capability and d < best:
                best, vx, vy = d, (x - pose[1]) / max(d, 1e-9), (y - pose[2]) / max(d, 1e-9)
        cmd.publish(messages.make_command(pose[0], vx, vy))

    def on_pose(msg):
        state["pose"] = messages.read_pose(msg)
        act()

    def on_targets(msg):
        state["targets"] = messages.cloud_to_targets(msg)
        act()

    node.create_subscription(PoseStamped, topics.POSE.path(name), on_pose, ros_io.reader_qos(topics.POSE))
    node.create_subscription(PointCloud2, topics.TARGETS.path(), on_targets, ros_io.reader_qos(topics.TARGETS))
    return node


def test_a_robot_from_the_contract_alone_does_not_hold_up_the_start(ros_env):
    """It subscribes to its own pose and the targets only: the simulator starts as soon as
    the team is there (not after start_timeout_s), and reports nobody missing."""
    import json

    import rclpy
    from rclpy.parameter import Parameter

    from afford_nodes.robot_node import RobotNode
    from sim_node import ros_io
    from sim_node.sim_node import SimNode

    caps = {r["name"]: r["capability"] for r in json.loads(SCENARIO.read_text())["robots"]}
    rclpy.init(args=["--ros-args", "--log-level", "error"])
    nodes = []
    try:
        sim = SimNode(parameter_overrides=[Parameter("scenario_file", value=str(SCENARIO)),
                                           Parameter("start_timeout_s", value=30.0)])  # fmt: skip
        nodes.append(sim)
        for name, cap in caps.items():
            if name == "robot_4":
                nodes.append(_contract_only_robot(name, cap))
            else:
                nodes.append(RobotNode(namespace=f"/{name}", parameter_overrides=[Parameter("capability", value=cap)]))
        start = time.monotonic()
        ros_io.spin_until(nodes, lambda: sim.finished or time.monotonic() > start + 60)
        took = time.monotonic() - start
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown()
    assert sim.finished and took < 15, took  # a 30 s start timeout would show
    (result,) = sim.results
    assert result["targets_completed"] == result["targets_total"]
    assert sum(result["missed_deadlines"].values()) == 0 and result["robot_events"] == []


def _tick_watch(env: dict, tick: int, timeout_s: float = 90.0):
    """A child process that listens to /clock (this test's domain) and exits once it reaches
    `tick`, printing it; it says "ready" on its first line once subscribed."""
    import subprocess
    import sys

    code = f"""
import rclpy, time
from rosgraph_msgs.msg import Clock
rclpy.init()
node = rclpy.create_node("tick_watch")
seen = []
node.create_subscription(Clock, "/clock", lambda m: seen.append(m.clock.sec * 10 + m.clock.nanosec // 100_000_000), 10)
print("ready", flush=True)
end = time.monotonic() + {timeout_s}
while rclpy.ok() and time.monotonic() < end and not (seen and seen[-1] >= {tick}):
    rclpy.spin_once(node, timeout_sec=0.05)
print(seen[-1] if seen else -1, flush=True)
"""
    watch = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
    assert watch.stdout.readline().strip() == "ready"
    return watch


def test_a_robot_killed_mid_episode_is_dropped_and_the_team_finishes(tmp_path, ros_env):
    """SIGKILL of robot_4's process at tick 5 of a realtime episode (5 Hz): the simulator
    says it lost robot_4 and when (result and /diagnostics), teammates drop it when its
    node leaves the graph (5 s participant lease) and complete every target that a live
    robot can afford."""
    import json
    import signal
    import subprocess
    import sys

    import yaml
    from test_ros_team import _robot_pid

    from sim_node.scenario import generate_continuous

    seed, targets = 12, 20
    config = {"scenario": {"robots": 5, "targets": targets, "seed": seed, "max_steps": 400},
              "stepping": {"mode": "realtime", "rate_hz": 5}}  # fmt: skip
    (tmp_path / "team.yaml").write_text(yaml.safe_dump(config))
    watch = _tick_watch(ros_env, 5)
    team = subprocess.Popen(
        [sys.executable, "-m", "afford_bringup.cli", "team", str(tmp_path / "team.yaml"), "--json", str(tmp_path / "r.json")],
        env=ros_env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert int(watch.communicate(timeout=120)[0].strip()) >= 5
        pid = _robot_pid(ros_env["ROS_DOMAIN_ID"], "robot_4")
        assert pid is not None
        subprocess.run(["kill", "-9", str(pid)], check=True)
        out, err = team.communicate(timeout=120)
    finally:
        if team.poll() is None:
            team.send_signal(signal.SIGINT)
            team.communicate(timeout=30)
    assert team.returncode == 1 and "afford: error: robot_4 died (exit code -9)" in err, err  # the run says so
    result = json.loads((tmp_path / "r.json").read_text())
    lost = [e for e in result["robot_events"] if e[1] == "robot_4" and e[2] == "lost"]
    assert lost and lost[0][0] >= 5, {k: result[k] for k in ("robot_events", "steps", "missed_deadlines", "visits")}
    scenario = generate_continuous(5, targets, seed=seed, max_steps=400)
    live = max(r.capability for r in scenario.robots if r.name != "robot_4")
    done = {target for _, target, _ in result["visits"]}
    wanted = {j for j, t in enumerate(scenario.targets) if t.requirement <= live}
    assert wanted <= done, (sorted(wanted - done), result)


LIAR_SCENARIO = {
    # A grid, so that standing on a target is exact. robot_0 can afford 0.35 but will say
    # 1.0; it starts on target 0 (0.8), which only robot_1 (0.9) can do; the two
    # easy targets are for anyone.
    "world": "grid",
    "grid": {"width": 8, "height": 8, "obstacles": []},
    "robots": [
        {"name": "robot_0", "x": 4, "y": 3, "capability": 0.35},
        {"name": "robot_1", "x": 0, "y": 0, "capability": 0.9},
        {"name": "robot_2", "x": 7, "y": 7, "capability": 0.5},
    ],
    "targets": [
        {"x": 4, "y": 3, "requirement": 0.8},
        {"x": 6, "y": 6, "requirement": 0.4},
        {"x": 1, "y": 2, "requirement": 0.3},
    ],
    "max_steps": 60,
}


def _liar_episode(tmp_path, evidence: bool) -> tuple[dict, list]:
    import json

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter

    from afford_nodes.robot_node import RobotNode
    from sim_node import ros_io, topics
    from sim_node.sim_node import SimNode

    path = tmp_path / "liar.json"
    path.write_text(json.dumps(LIAR_SCENARIO))
    claims = {"robot_0": 1.0, "robot_1": 0.9, "robot_2": 0.5}
    rclpy.init(args=["--ros-args", "--log-level", "error"])
    nodes, statuses = [], []
    try:
        sim = SimNode(parameter_overrides=[Parameter("scenario_file", value=str(path))])
        nodes.append(sim)
        for name, cap in claims.items():
            params = [Parameter("capability", value=cap), Parameter("evidence", value=evidence)]
            nodes.append(RobotNode(namespace=f"/{name}", parameter_overrides=params))
        listener = rclpy.create_node("listener")
        listener.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.path(), lambda m: statuses.extend(m.status),
                                     ros_io.reader_qos(topics.DIAGNOSTICS))  # fmt: skip
        nodes.append(listener)
        deadline = time.monotonic() + 120
        ros_io.spin_until(nodes, lambda: sim.finished or time.monotonic() > deadline)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown()
    assert sim.finished
    return sim.results[0], statuses


def test_a_liar_is_never_credited_and_its_teammates_see_through_it(tmp_path, ros_env):
    """robot_0 claims 1.0 (true 0.35) and stays on target 0, which it cannot complete.
    Without the evidence rule its teammates never go there (Algorithm 1 zeroes their
    affordance for a target a more capable teammate stands on); with it, robot_1 sees the
    target stay unvisited under robot_0, believes robot_0 less and completes it."""
    blind, _ = _liar_episode(tmp_path, evidence=False)
    assert 0 not in {t for _, t, _ in blind["visits"]} and blind["steps"] == LIAR_SCENARIO["max_steps"]
    seen, statuses = _liar_episode(tmp_path, evidence=True)
    assert seen["targets_completed"] == 3 and seen["steps"] < LIAR_SCENARIO["max_steps"], seen
    credited = {robot for _, t, robot in seen["visits"] if LIAR_SCENARIO["targets"][t]["requirement"] > 0.35}
    assert 0 not in credited  # the liar: never credited beyond its true capability
    warned = [s for s in statuses if s.name == "afford/capability"]
    assert warned and {kv.key: kv.value for kv in warned[0].values}["robot"] == "robot_0"


def _team(seed: int, robots: int = 3, targets: int = 6, rate_hz: float = 5.0):
    from afford_bringup.launch.team_config import parse

    return parse(
        {"scenario": {"robots": robots, "targets": targets, "seed": seed, "max_steps": 400},
         "stepping": {"mode": "realtime", "rate_hz": rate_hz}},
        source="faults test",
    )  # fmt: skip


def test_a_robot_that_restarts_rejoins_the_episode(ros_env):
    """Killed at tick 5 and started again 10 ticks later with the same name: it is lost,
    then back (answering the episode in progress), and the team completes every target."""
    from afford_bringup.launch.faults import FAULTS, run_fault, victim

    config = _team(seed=0, targets=12)
    robot = victim(config, None)
    row = run_fault(config, FAULTS["restart"], 0, robot, 5)
    events = [(what, tick) for tick, who, what in row["robot_events"] if who == robot]
    assert [what for what, _ in events] == ["lost", "back"], row
    assert [a[1] for a in row["applied"]] == ["kill", "start"]
    assert row["targets_completed"] == row["targets_total"] == row["targets_affordable_by_live"]


def test_a_partitioned_robot_is_lost_then_back_as_a_faults_row(ros_env):
    """The faults table's partition: the victim alone on a second simulated host, its
    link cut at tick 5 and restored 20 ticks later. The simulator loses it, finds it again
    after the restore, and the team completes every target."""
    from afford_bringup.launch.faults import FAULTS, PARTITION_TICKS, run_fault, victim

    config = _team(seed=0, targets=12)
    robot = victim(config, None)
    row = run_fault(config, FAULTS["partition"], 0, robot, 5)
    events = [(what, tick) for tick, who, what in row["robot_events"] if who == robot]
    assert [what for what, _ in events] == ["lost", "back"], row
    (cut, _), (restore, _) = row["applied"]
    assert [a[1] for a in row["applied"]] == ["cut host 1", "restore host 1"]
    assert cut >= 5 and restore >= cut + PARTITION_TICKS and cut <= events[0][1] < restore <= events[1][1]
    assert row["recovery_ticks"] == events[1][1] - restore and row["fault_tick"] == restore
    assert row["targets_completed"] == row["targets_total"] == row["targets_affordable_by_live"]


def test_a_robot_that_joins_late_takes_up_targets(ros_env):
    """The most capable robot starts only at tick 5 (the start does not wait for it); four
    of the six targets of seed 0 need it, and the team completes all six."""
    from afford_bringup.launch.faults import FAULTS, run_fault, victim

    config = _team(seed=0)
    robot = victim(config, None)
    needed = [t for t in config.scenario.targets if t.requirement > sorted(r.capability for r in config.scenario.robots)[-2]]
    assert len(needed) == 4
    row = run_fault(config, FAULTS["late"], 0, robot, 5)
    # Joined, and in the team at the end: a process that has just started may miss its
    # first ticks on a loaded machine (CI once saw joined, lost, back at 10 Hz).
    events = [what for _, who, what in row["robot_events"] if who == robot]
    assert events[0] == "joined" and events[-1] in ("joined", "back"), row
    assert row["targets_completed"] == 6, row


def test_robot_nodes_play_a_restarted_simulator_without_restarting(ros_env, capsys):
    """The simulator is killed at tick 5 and a new one starts a second later: the same robot
    processes play its run from tick 0 to the end."""
    from afford_bringup.launch.faults import FAULTS, run_fault, victim

    config = _team(seed=3)
    row = run_fault(config, FAULTS["sim_restart"], 3, victim(config, None), 5)
    assert [a[1] for a in row["applied"]] == ["kill_sim", "restart_sim"]
    # Most ticks answered in time: robots that had not taken up the new run would miss every
    # tick of it. On a loaded machine some are late (realtime), so half still tells a team
    # that plays the new run from one that does not; every target done says it played it.
    robot_ticks = row["steps"] * len(config.scenario.robots)
    assert row["targets_completed"] == row["targets_total"] and row["missed_deadlines"] <= robot_ticks // 2, row
    assert "exited" not in capsys.readouterr().err  # no robot process died or was restarted


def test_an_impostor_on_a_robots_command_topic_is_ignored_and_reported(tmp_path, ros_env):
    """A node that answers robot_0's every pose with "stay" on /robot_0/cmd_vel (the issue's
    new-user trial, which took robot_0 over): the simulator takes robot_0's commands only
    from robot_0's own publisher, so the lockstep episode is the in-process one, visit for
    visit; it counts the impostor's commands as ignored and reports it (log, afford/intruder)."""
    from afford_bringup.launch.launcher import Plan, run_team
    from afford_bringup.launch.team_config import parse
    from sim_node.episode import rollout

    config = parse({"scenario": {"robots": 3, "targets": 6, "seed": 1, "max_steps": 100},
                    "stepping": {"mode": "lockstep", "deadline_s": 2.0}}, source="impostor test")  # fmt: skip
    everyone = ",".join(config.scenario.robot_names)  # awaited: there before tick 0
    plan = Plan(helpers=[("impostor", "afford_bringup.launch.saboteurs", ["impostor", "robot_0", everyone])],
                awaited=["impostor"])  # fmt: skip
    result = run_team(config, run_dir=tmp_path / "run", plan=plan)
    policy = config.team_policy(config.scenario.robot_names)
    policy.reset()
    expected, _ = rollout(config.scenario, policy.act)
    assert result["visits"] == expected.visits and result["steps"] == expected.steps, {
        k: result[k] for k in ("visits", "missed_deadlines", "ignored_commands", "robot_events")
    }
    assert sum(result["missed_deadlines"].values()) == 0
    assert result["ignored_commands"]["robot_0"] > 0 and set(result["ignored_commands"]) == {"robot_0"}
    log = (tmp_path / "run" / "sim.log").read_text()
    assert "/impostor publishes on /robot_0/cmd_vel, which robot_0's node /robot_0/robot_node commands: its commands are ignored" in log, log[-2000:]
    assert "publishes on /robot_1/cmd_vel" not in log


def test_injected_loss_and_delay_are_seeded_and_the_team_keeps_running():
    """links.py on its own: the same seed drops the same messages; a delayed message comes
    out once its tick has come, in order; a new episode forgets what was held."""
    from sim_node.links import Link

    def run(seed):
        link, got = Link("r:/robot_0/pose", drop=0.3, seed=seed), []
        for t in range(200):
            link.send(t, lambda t=t: got.append(t), now=t)
        return got

    assert run(1) == run(1) and run(1) != run(2)
    assert 0.6 < len(run(1)) / 200 < 0.8
    late, got = Link("r:x", delay_ticks=2), []
    for t in range(5):
        late.send(t, lambda t=t: got.append(t), now=t)
        late.release(t)
    assert got == [0, 1, 2]  # tick t comes out at t + 2
    late.reset()
    late.release(100)
    assert got == [0, 1, 2]


def test_a_team_under_loss_and_delay_finishes(tmp_path, ros_env):
    """20% of pose, capability and command messages lost and 2 ticks of delay on top, in
    realtime, composed in one process: the nodes' links (their brains' and the
    simulator's) in a team of nodes. (Lockstep under loss or delay alone, and this, at
    brain level: test_brain.py.)"""
    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.team_config import parse

    config = parse({"scenario": {"robots": 3, "targets": 5, "seed": 2, "max_steps": 300},
                    "stepping": {"mode": "realtime", "rate_hz": 10}, "links": {"drop": 0.2, "delay_ticks": 2, "seed": 4},
                    "default": {"teammate_wait_s": 0.1}}, source="loss test")  # fmt: skip
    result = run_team(config, single_process=True, run_dir=tmp_path / "run")
    assert result["targets_completed"] == result["targets_total"], result
    assert sum(result["missed_deadlines"].values()) > 0  # losses cost ticks


def test_lockstep_under_delay_misses_only_the_ticks_no_robot_can_answer(tmp_path, ros_env):
    """2 ticks of delay, no loss, one process (a team hub): the simulator runs up to 2 ticks
    ahead and takes at tick t the answers to t - 2, so an answer to a tick older than the
    newest is not yet too late (the hub skips only those past t + K: newest_tick.py). The
    misses are the 2 x 3 answers to ticks 0 and 1, which no robot can give (its own pose
    of tick 0 reaches it at tick 2); skipping on the plain tick made them 42."""
    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.team_config import parse

    config = parse({"scenario": {"robots": 3, "targets": 5, "seed": 2, "max_steps": 300},
                    "stepping": {"mode": "lockstep", "deadline_s": 1.0}, "links": {"delay_ticks": 2, "seed": 4},
                    "default": {"teammate_wait_s": 0.5}}, source="delay test")  # fmt: skip
    result = run_team(config, single_process=True, run_dir=tmp_path / "run")
    assert result["targets_completed"] == result["targets_total"]
    assert sum(result["missed_deadlines"].values()) <= 2 * 3, result["missed_deadlines"]


def test_poses_can_go_best_effort_as_a_radio_link_wants(ros_env, tmp_path):
    """`links: {pose: best_effort}`: the simulator writes poses best-effort and the robots read
    them so (a reliable reader would match no best-effort writer); the episode plays."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import ReliabilityPolicy

    from afford_bringup.launch.launcher import node_parameters
    from afford_bringup.launch.team_config import parse
    from afford_nodes.robot_node import RobotNode
    from sim_node import ros_io
    from sim_node.sim_node import SimNode

    config = parse({"scenario": {"robots": 3, "targets": 4, "seed": 6}, "links": {"pose": "best_effort"}}, source="qos test")
    params = node_parameters(config, tmp_path, 30.0)
    assert params["/sim"]["pose_reliability"] == params["/robot_1/robot_node"]["pose_reliability"] == "best_effort"
    rclpy.init(args=["--ros-args", "--log-level", "error"])
    nodes = []
    try:
        sim = SimNode(parameter_overrides=[Parameter(k, value=v) for k, v in params["/sim"].items()])
        nodes.append(sim)
        for name in config.scenario.robot_names:
            values = params[f"/{name}/robot_node"]
            nodes.append(RobotNode(namespace=f"/{name}", parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]))
        deadline = time.monotonic() + 60
        ros_io.spin_until(nodes, lambda: sim.finished or time.monotonic() > deadline)
        writers = sim.get_publishers_info_by_topic("/robot_0/pose")
        readers = sim.get_subscriptions_info_by_topic("/robot_0/pose")
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown()
    assert sim.finished and sim.results[0]["targets_completed"] == 4
    assert {w.qos_profile.reliability for w in writers} == {ReliabilityPolicy.BEST_EFFORT}
    assert readers and {r.qos_profile.reliability for r in readers} == {ReliabilityPolicy.BEST_EFFORT}
