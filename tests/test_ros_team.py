"""ROS integration: whole teams of nodes, run the way a user runs them (`afford team`).

Each test has its own ROS_DOMAIN_ID (the ros_env fixture) and leaves no process behind."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, afford

from afford_bringup.launch.team_config import in_process_policy, load_team
from sim_node.episode import rollout

MIXED_TEAM = {
    # Three generated episodes: three seeds in one run, the team keeping its capabilities.
    "scenario": {"world": "continuous", "robots": 5, "targets": 8, "seed": 21},
    "stepping": {"mode": "lockstep", "deadline_s": 5.0},
    "episodes": 3,
    # Lockstep equals the in-process rollout when every teammate's pose comes within
    # teammate_wait_s and every command within the deadline. The garbage test's failures
    # (a robot a tick late) came from two races, now fixed (docs/foundation.md, "Two
    # races"); the wait and the deadline leave room for a robot starved of CPU under the
    # whole suite's load, and cost nothing when no message is late.
    "default": {"policy": "affordance", "teammate_wait_s": 4.0},
    "robots": {"robot_1": {"policy": "greedy"}, "robot_3": {"policy": "greedy"}},
}


def write_config(tmp_path: Path, config: dict, name: str = "team.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(config))
    return path


def in_process_episodes(config_path: Path) -> list[dict]:
    config = load_team(config_path)
    results = []
    for scenario in config.scenarios:
        policy = in_process_policy(scenario, team=str(config_path))
        policy.reset()
        result, _ = rollout(scenario, policy.act)
        results.append(result.to_dict())
    return results


def run_team(config_path: Path, out: Path, env: dict, *extra: str) -> dict:
    proc = afford("team", str(config_path), "--json", str(out), *extra, env=env)
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text())


@pytest.mark.parametrize("mode", ["processes", "single-process"])
def test_lockstep_team_equals_in_process_rollout(mode, tmp_path, ros_env):
    config = write_config(tmp_path, MIXED_TEAM)
    extra = ("--single-process",) if mode == "single-process" else ()
    result = run_team(config, tmp_path / "result.json", ros_env, *extra)
    expected = in_process_episodes(config)
    assert len(result["episodes"]) == 3
    for ros, ref in zip(result["episodes"], expected):
        assert ros["visits"] == ref["visits"]
        assert (ros["steps"], ros["makespan"], ros["credit"]) == (ref["steps"], ref["makespan"], ref["credit"])
        assert sum(ros["missed_deadlines"].values()) == 0
    # The three episodes are genuinely different scenarios.
    assert len({json.dumps(e["visits"]) for e in expected}) == 3


def test_a_rollout_robot_in_a_lockstep_team_equals_in_process(tmp_path, ros_env):
    """rollout simulates the whole team from its own view (positions, velocities, visits)
    each tick: its node, given what the simulator publishes, makes the in-process choices."""
    config = write_config(tmp_path, {
        "scenario": {"world": "continuous", "robots": 4, "targets": 6, "seed": 9},
        "stepping": {"mode": "lockstep", "deadline_s": 5.0},
        "default": {"policy": "affordance", "teammate_wait_s": 4.0},
        "robots": {"robot_0": {"policy": "rollout", "candidates": 2}, "robot_2": {"policy": "rollout"}},
    })  # fmt: skip
    result = run_team(config, tmp_path / "result.json", ros_env)
    (ref,) = in_process_episodes(config)
    ros = result  # one episode: the result is the episode
    assert ros["visits"] == ref["visits"]
    assert (ros["steps"], ros["makespan"]) == (ref["steps"], ref["makespan"])
    assert sum(ros["missed_deadlines"].values()) == 0
    # The rollout robots chose otherwise than the heuristic would have (a shorter episode),
    # so the test sees their choices.
    plain = write_config(tmp_path, {**yaml.safe_load(config.read_text()), "robots": {}}, "plain.yaml")
    assert in_process_episodes(plain)[0]["steps"] > ref["steps"]


def test_demo_prints_table_and_matches_solve(tmp_path, ros_env):
    team = afford("team", "ros2_ws/demo.yaml", "--json", str(tmp_path / "team.json"), env=ros_env)
    assert team.returncode == 0, team.stderr
    for line in ("targets completed  5/5", "makespan", "robot_4", "wall time"):
        assert line in team.stdout
    solve = afford(
        "solve", "ros2_ws/demo_scenario.json", "--team", "ros2_ws/demo.yaml", "--json", str(tmp_path / "solve.json"),
        env=ros_env,
    )
    assert solve.returncode == 0, solve.stderr
    ros, ref = (json.loads((tmp_path / f).read_text()) for f in ("team.json", "solve.json"))
    for key in ("targets_completed", "targets_total", "steps", "makespan", "credit", "visits"):
        assert ros[key] == ref[key], key


def test_stale_fast_dds_ports_are_cleaned_and_live_ones_kept(ros_env):
    """clean_stale_shm removes a port segment nobody maps or holds open (and its mutex),
    and leaves those of two live processes talking over shared memory, which go on."""
    import os
    import select

    from afford_bringup.launch.processes import SHM, _shm_in_use, clean_stale_shm

    stale = ["fastrtps_port65001", "sem.fastrtps_port65001_mutex", "sem.fastrtps_port65003_mutex"]
    for name in stale:
        (SHM / name).write_bytes(bytes(64))
        os.utime(SHM / name, (0, 0))
    code = """
import sys, rclpy
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node(sys.argv[1])
if sys.argv[1] == "talker":
    pub = node.create_publisher(Int32, "/shm_check", 10)
    node.create_timer(0.02, lambda: pub.publish(Int32(data=1)))
else:
    node.create_subscription(Int32, "/shm_check", lambda m: print("heard", flush=True), 10)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""
    procs = [subprocess.Popen([sys.executable, "-c", code, who], env=ros_env, stdout=subprocess.PIPE, text=True)
             for who in ("talker", "listener")]  # fmt: skip
    def heard() -> bool:
        ready, _, _ = select.select([procs[1].stdout], [], [], 10)
        return bool(ready) and procs[1].stdout.readline().strip() == "heard"

    try:
        assert heard()
        # the two processes' own segments (other jobs' on the machine come and go by themselves)
        live = {n for n in _shm_in_use(SHM, [p.pid for p in procs]) if n.startswith(("fastrtps_", "sem.fastrtps_"))}
        assert any(n.startswith("fastrtps_port") for n in live), live  # they talk through a port segment
        removed = clean_stale_shm(settle_s=0.0)
        # Gone, whoever removed them: another pytest worker's clean may come first.
        assert not [n for n in stale if (SHM / n).exists()] and not live & set(removed), (removed, live)
        assert all((SHM / n).exists() for n in live), live
        assert all(heard() for _ in range(20))  # still heard after the clean
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGINT)
        for proc in procs:
            proc.communicate(timeout=10)


def test_garbage_on_topics_changes_nothing(tmp_path, ros_env):
    # Ten episodes: the garbage node answers /clock, and its discovery of a simulator that
    # starts after it may take longer than a whole lockstep episode of 0.1 s.
    config = write_config(tmp_path, {**MIXED_TEAM, "episodes": 10})
    garbage = subprocess.Popen(
        [sys.executable, "-m", "afford_bringup.launch.saboteurs", "garbage", "robot_0", "robot_2",
         ",".join(f"robot_{i}" for i in range(5))],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        time.sleep(1.0)  # let it join the graph before the first tick
        run_dir = tmp_path / "run"
        result = run_team(config, tmp_path / "result.json", ros_env, "--run-dir", str(run_dir), "--await", "garbage")
    finally:
        garbage.send_signal(signal.SIGINT)
        said = garbage.communicate(timeout=10)[0]
    assert "answered" in said and "answered 0 ticks" not in said, said
    assert [e["visits"] for e in result["episodes"]] == [e["visits"] for e in in_process_episodes(config)]
    assert sum(e for ep in result["episodes"] for e in ep["missed_deadlines"].values()) == 0
    logs = {p.stem: p.read_text() for p in run_dir.glob("*.log")}
    robot_logs = "".join(v for k, v in logs.items() if k.startswith("robot_"))
    for topic in ("/world/targets", "/robot_0/pose", "/robot_2/capability"):
        assert f"dropped a message on {topic}" in robot_logs, topic
    # its commands are not robot_0's node's: ignored unread, and reported
    assert "/garbage publishes on /robot_0/cmd_vel, which robot_0's node /robot_0/robot_node commands" in logs["sim"]
    assert sum(ep["ignored_commands"].get("robot_0", 0) for ep in result["episodes"]) > 0
    assert "Traceback" not in "".join(logs.values())


def _robot_pid(domain: str, robot: str) -> int | None:
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").split()  # a forked node's title is one string
            env = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"ROS_DOMAIN_ID={domain}".encode() in env and f"__ns:=/{robot}".encode() in cmd:
            return int(proc.name)
    return None


def test_live_policy_swap_and_a_robot_dying(tmp_path, ros_env):
    """While a realtime team runs: robot_4 is killed outright, and `afford policy` swaps
    robot_0's policy through its parameter service (and refuses an unknown name); the run
    still ends cleanly, robot_4's silence counted as missed ticks. robot_4 is the most
    capable robot of seed 5 and two targets need it, so once it is dead the episode plays
    all its ticks: the calls cannot come after its end on a loaded machine."""
    from test_faults import _tick_watch

    config = write_config(
        tmp_path,
        {
            "scenario": {"robots": 5, "targets": 40, "seed": 5, "max_steps": 150},
            "stepping": {"mode": "realtime", "rate_hz": 5},
        },
    )
    run_dir = tmp_path / "run"
    watch = _tick_watch(ros_env, 1)
    team = subprocess.Popen(
        [sys.executable, "-m", "afford_bringup.cli", "team", str(config), "--json", str(tmp_path / "r.json"),
         "--run-dir", str(run_dir)],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )
    try:
        assert int(watch.communicate(timeout=120)[0].strip()) >= 1
        pid = _robot_pid(ros_env["ROS_DOMAIN_ID"], "robot_4")
        assert pid is not None
        subprocess.run(["kill", "-9", str(pid)], check=True)
        swap = afford("policy", "robot_0", "greedy", "--timeout", "30", env=ros_env, timeout=60)
        assert swap.returncode == 0, swap.stderr
        assert "robot_0: policy is now greedy" in swap.stdout
        refused = afford("policy", "robot_0", "nonsense", "--timeout", "30", env=ros_env, timeout=60)
        assert refused.returncode == 2
        assert "unknown policy 'nonsense'" in refused.stderr and "Traceback" not in refused.stderr
        refused = afford("policy", "robot_0", "no_such_module:Planner", "--timeout", "30", env=ros_env, timeout=60)
        assert refused.returncode == 2 and "cannot import no_such_module" in refused.stderr
        out, err = team.communicate(timeout=120)
    finally:
        if team.poll() is None:
            team.kill()
            team.wait()
    assert team.returncode == 1, err  # a robot died: the run says which, and why
    assert "robot_4 exited" in err and "afford: error: robot_4 died (exit code -9)" in err
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["missed_deadlines"]["robot_4"] > 0
    assert sum(c for _, c in result["missed_by_tick"]) == sum(result["missed_deadlines"].values())
    assert "policy is now greedy" in (run_dir / "robot_0.log").read_text()
    assert "policy is now" not in (run_dir / "robot_1.log").read_text()


def test_mappo_team_in_processes_equals_in_process_over_ten_seeds(tmp_path, ros_env):
    """Five robot nodes running the shipped affordance MAPPO actor, ten generated episodes."""
    checkpoint = REPO / "policies" / "checkpoints" / "affordance_mappo.pt"
    config = write_config(
        tmp_path,
        {
            "scenario": {"robots": 5, "targets": 5, "seed": 3_000_000},
            "episodes": 10,
            "default": {"policy": "mappo", "checkpoint": str(checkpoint)},
        },
    )
    result = run_team(config, tmp_path / "result.json", ros_env)
    expected = in_process_episodes(config)
    assert [e["visits"] for e in result["episodes"]] == [e["visits"] for e in expected]
    assert result["targets_completed"] / result["targets_total"] >= 0.95
