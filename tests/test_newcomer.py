"""What a newcomer copying the README hit: the live swap as written, hand-started nodes
with the right (and a wrong) capability, an awaited node that never comes, a replay
stopped by a signal from a script. Each runs the way a user runs it."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import REPO, afford

README = (REPO / "README.md").read_text()


def _shell_env(env: dict) -> dict:
    """The user's shell: the venv's `afford` on PATH."""
    return {**env, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"}


def test_readme_live_swap_as_written(ros_env, tmp_path):
    block = README.split("<!-- live-swap")[1].split("<!-- /live-swap -->")[0]
    lines = [line.strip() for line in block.split("```sh")[1].split("```")[0].splitlines() if line.strip()]
    team_line, *swaps, last = lines
    assert team_line.endswith("&") and last == "wait" and all(s.startswith("afford policy") for s in swaps)
    env = {**_shell_env(ros_env), "TMPDIR": str(tmp_path)}  # the team's temporary run folder goes here
    # SIGINT at its default, as in the user's interactive shell: pytest run from a script in
    # the background ignores SIGINT, and the launcher would inherit that (the CI rehearsal).
    team = subprocess.Popen(
        ["bash", "-c", team_line.removesuffix("&").strip()], env=env, cwd=REPO, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        for line in swaps:
            command, _, comment = line.partition("#")
            ran = subprocess.run(["bash", "-c", command], env=env, cwd=REPO, capture_output=True, text=True, timeout=90)
            robot = command.split()[2]
            if "refused" in comment:
                assert ran.returncode == 2, (line, ran.stdout, ran.stderr)
                assert ran.stderr.startswith(f"afford: error: {robot} refused") and "keeps its old policy" in ran.stderr
                assert "no such file /nonexistent.pt" in ran.stderr and "Traceback" not in ran.stderr
            else:
                assert ran.returncode == 0, (line, ran.stderr)
                assert ran.stdout.startswith(f"{robot}: policy is now {command.split()[3]}"), ran.stdout
        assert team.poll() is None  # the team is still running: swaps do not stop it
    finally:
        os.killpg(team.pid, signal.SIGINT)  # the user's Ctrl-C instead of waiting out the minute
        try:
            out, err = team.communicate(timeout=60)
        except subprocess.TimeoutExpired:  # once in CI: say where the launcher was (its SIGUSR1 stack dump)
            os.kill(team.pid, signal.SIGUSR1)
            time.sleep(2)
            tree = subprocess.run(["ps", "-eo", "pid,pgid,stat,etime,args"], capture_output=True, text=True).stdout
            os.killpg(team.pid, signal.SIGKILL)
            out, err = team.communicate(timeout=30)
            raise AssertionError(f"the team did not stop within 60 s of Ctrl-C\n{err[-6000:]}\n{tree[-4000:]}") from None
    assert team.returncode == 130 and "afford: interrupted" in err and "Traceback" not in err, err
    assert not list(tmp_path.glob("afford_team_*"))  # its temporary run folder is gone


def test_hand_started_nodes_and_a_robot_claiming_too_much(ros_env):
    """README's hand-started robot_0 has the scenario's capability; a robot node started
    with another one is told on /diagnostics and scored with the scenario's."""
    scenario = json.loads((REPO / "ros2_ws" / "demo_scenario.json").read_text())
    truth = {r["name"]: r["capability"] for r in scenario["robots"]}
    written = re.search(r"__ns:=/robot_0 -p capability:=([0-9.]+)", README)
    assert written and float(written.group(1)) == truth["robot_0"]

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter

    from afford_nodes.robot_node import RobotNode
    from sim_node import ros_io, topics
    from sim_node.sim_node import SimNode

    rclpy.init(args=["--ros-args", "--log-level", "error"])
    nodes, statuses = [], []
    try:
        sim = SimNode(parameter_overrides=[Parameter("scenario_file", value=str(REPO / "ros2_ws" / "demo_scenario.json"))])
        nodes.append(sim)
        claims = {**truth, "robot_0": 1.0}  # robot_0 says it can afford every target
        for name, cap in claims.items():
            nodes.append(RobotNode(namespace=f"/{name}", parameter_overrides=[Parameter("capability", value=cap)]))
        listener = rclpy.create_node("listener")
        listener.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.path(), lambda m: statuses.extend(m.status),
                                     ros_io.reader_qos(topics.DIAGNOSTICS))  # fmt: skip
        nodes.append(listener)
        deadline = time.monotonic() + 90
        summary = lambda: any(s.name == "afford/episode" for s in statuses)  # noqa: E731
        ros_io.spin_until(nodes, lambda: (sim.finished and summary()) or time.monotonic() > deadline)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown()
    assert sim.finished
    warned = [s for s in statuses if s.name == "afford/capability"]
    assert len(warned) == 1 and warned[0].level == warned[0].WARN
    values = {kv.key: kv.value for kv in warned[0].values}
    assert values["robot"] == "robot_0" and float(values["published"]) == 1.0
    assert abs(float(values["scenario"]) - truth["robot_0"]) < 1e-9
    (result,) = sim.results
    requirements = [t["requirement"] for t in scenario["targets"]]
    names = [r["name"] for r in scenario["robots"]]
    for _, target, robot in result["visits"]:  # nobody was credited beyond its true capability
        assert requirements[target] <= truth[names[robot]]


def test_awaiting_a_node_that_never_comes_fails_and_says_so(ros_env):
    ran = afford("team", "ros2_ws/demo.yaml", "--await", "ghost", "--start-timeout", "2", env=ros_env, timeout=120)
    assert ran.returncode == 2, ran.stderr
    assert "waiting up to 2 s for node ghost" in ran.stderr and "Traceback" not in ran.stderr
    errors = [line for line in ran.stderr.splitlines() if line.startswith("afford: error:")]
    assert len(errors) == 1 and "node ghost" in errors[0] and "not starting" in errors[0]


def test_replay_stopped_by_a_signal_from_a_script(tmp_path, ros_env):
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from afford_bringup.bags.format import TopicInfo
    from afford_bringup.bags.journal import BagWriter
    from sim_node.messages import tick_stamp

    bag = tmp_path / "clock_bag"
    writer = BagWriter(bag)
    writer.add_topic(TopicInfo("/clock", "rosgraph_msgs/msg/Clock"))
    for t in range(100):  # ten seconds of /clock
        writer.write("/clock", serialize_message(Clock(clock=tick_stamp(t))), 1_000_000_000 + t * 100_000_000)
    writer.close()
    for extra, code in ((["--loop"], 0), ([], 130)):  # Ctrl-C ends a loop; it interrupts a plain replay
        replay = subprocess.Popen(
            [sys.executable, "-m", "afford_bringup.cli", "replay", str(bag), *extra], env=ros_env, cwd=REPO,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        started = replay.stderr.readline()  # said once its publishers are up
        assert started.startswith("replaying "), started
        time.sleep(1.0)
        replay.send_signal(signal.SIGINT)
        out, err = replay.communicate(timeout=30)
        assert replay.returncode == code, (extra, out, err)
        assert "Traceback" not in err and "RCLError" not in err, err
        assert "replayed" in out and "interrupted" in out


def test_a_simulator_whose_robots_all_dropped_out_steps_on(ros_env, tmp_path):
    """No robot ever answers: after max_missed deadlines each is no longer awaited, and the
    episode steps on to its step limit through the executor (it used to recurse per tick
    and die with RecursionError)."""
    import rclpy
    from rclpy.parameter import Parameter

    from sim_node import ros_io
    from sim_node.scenario import generate_continuous, save
    from sim_node.sim_node import SimNode

    save(generate_continuous(3, 3, seed=5, max_steps=3000), tmp_path / "s.json")
    rclpy.init(args=["--ros-args", "--log-level", "error"])
    try:
        sim = SimNode(parameter_overrides=[
            Parameter("scenario_file", value=str(tmp_path / "s.json")), Parameter("start_timeout_s", value=0.2),
            Parameter("deadline_s", value=0.05), Parameter("markers", value=False),
        ])  # fmt: skip
        deadline = time.monotonic() + 120
        ros_io.spin_until([sim], lambda: sim.finished or time.monotonic() > deadline)
        sim.destroy_node()
    finally:
        rclpy.shutdown()
    assert sim.finished and sim.error is None
    (result,) = sim.results
    assert result["steps"] == 3000 and result["targets_completed"] < 3
    assert result["missed_deadlines"] == {f"robot_{i}": 3 for i in range(3)}
    assert result["missed_by_tick"] == [[0, 3], [1, 3], [2, 3]]  # then lost: not awaited any more
