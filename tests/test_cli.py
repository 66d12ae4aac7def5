"""The command line as a user meets it: the verbs' outputs, and one clear error (exit 2,
no traceback) for each kind of bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import REPO, afford, afford_here, one_error

from sim_node.scenario import generate_continuous, save

ENV = dict(os.environ)


def test_scenario_then_solve_round_trip(tmp_path):
    out = tmp_path / "s.json"
    made = afford("scenario", "--robots", "4", "--targets", "6", "--seed", "9", "--out", str(out), env=ENV)
    assert made.returncode == 0, made.stderr
    data = json.loads(out.read_text())
    assert (len(data["robots"]), len(data["targets"]), data["seed"]) == (4, 6, 9)
    assert data == generate_continuous(4, 6, seed=9).to_dict()
    results = {}
    for planner in ("greedy", "affordance"):
        solved = afford_here("solve", str(out), "--planner", planner, "--json", str(tmp_path / f"{planner}.json"))
        assert solved.returncode == 0, solved.stderr
        results[planner] = json.loads((tmp_path / f"{planner}.json").read_text())
    for r in results.values():
        assert r["targets_total"] == 6 and len(r["visits"]) == r["targets_completed"]
        assert sum(r["credit"].values()) == r["targets_completed"]
    assert results["greedy"]["visits"] != results["affordance"]["visits"]


def _team_file(tmp_path, config) -> str:
    path = tmp_path / "team.yaml"
    path.write_text(config if isinstance(config, str) else yaml.safe_dump(config))
    return str(path)


@pytest.mark.parametrize(
    "config, fragments",
    [
        ({"scenario": {"robots": 3}, "bogus": 1}, ["bogus", "unknown key"]),
        ({"scenario": {"robots": 3}, "episodes": "three"}, ["episodes", "expected an integer"]),
        ({"scenario": {"robots": 3, "colour": "red"}}, ["scenario.colour", "unknown key"]),
        ({"scenario": {"robots": 3}, "default": {"policy": "nonsense"}}, ["default.policy", "unknown policy 'nonsense'"]),
        ({"scenario": {"robots": 3}, "robots": {"robot_9": {"policy": "greedy"}}}, ["robots.robot_9", "no robot"]),
        ({"scenario": {"robots": 3}, "default": {"rho": -1.0}}, ["default.rho", "positive"]),
        ({"scenario": {"robots": 3}, "stepping": {"mode": "warp"}}, ["stepping.mode"]),
        ({"scenario": {"robots": 3}, "stepping": {"mode": "realtime", "rate_hz": -5}}, ["stepping.rate_hz", "positive, got -5"]),
        ({"scenario": {"robots": 3}, "stepping": {"deadline_s": 0}}, ["stepping.deadline_s", "positive, got 0"]),
        ({"scenario": "missing.json"}, ["missing.json", "cannot read"]),
        ("scenario: [unclosed", ["not valid YAML"]),
    ],
)
def test_bad_team_config(tmp_path, config, fragments):
    one_error(afford_here("team", _team_file(tmp_path, config)), *fragments)


def test_infeasible_scenario_in_a_team_config(tmp_path):
    data = generate_continuous(3, 3, seed=1).to_dict()
    data["targets"][1]["requirement"] = 1.5  # above every capability (<= 1.0)
    (tmp_path / "bad.json").write_text(json.dumps(data))
    one_error(afford_here("team", _team_file(tmp_path, {"scenario": "bad.json"})), "targets[1].requirement", "no robot can afford")


@pytest.mark.parametrize(
    "mutate, fragments",
    [
        (lambda d: d.update(weather="rain"), ["weather", "unknown key"]),
        (lambda d: d["robots"][0].update(x="left"), ["robots[0].x", "expected a number"]),
        (lambda d: d["robots"][1].update(capability=-0.2), ["robots[1].capability"]),
        (lambda d: d["targets"][0].update(x=3.0), ["targets[0]", "arena"]),
        (lambda d: d.update(max_steps=0), ["max_steps"]),
    ],
)
def test_bad_scenario_file(tmp_path, mutate, fragments):
    data = generate_continuous(3, 3, seed=2).to_dict()
    mutate(data)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    one_error(afford_here("solve", str(path)), str(path), *fragments)


def test_scenario_that_is_not_json(tmp_path):
    path = tmp_path / "s.json"
    path.write_text("{robots: oops")
    one_error(afford_here("solve", str(path)), "JSON")


def test_unknown_planner(tmp_path):
    path = tmp_path / "s.json"
    save(generate_continuous(2, 2, seed=0), path)
    one_error(afford_here("solve", str(path), "--planner", "telepathy"), "unknown policy 'telepathy'")


def test_policy_swap_with_nobody_running(ros_env, tmp_path):
    """One line, also when /dev/shm holds another process's Fast DDS port locks with no
    segment behind them, which Fast DDS reports in ANSI colours as it takes other ports:
    those lines are kept from the user unless the user names a profile of their own."""
    import fcntl

    domain = int(ros_env["ROS_DOMAIN_ID"])
    ports = [7400 + 250 * domain + 11 + 2 * k for k in range(8)]  # the user-data ports of its participants
    held = [open(f"/dev/shm/fastrtps_port{p}_el", "w") for p in ports]  # noqa: SIM115
    try:
        for f in held:
            fcntl.flock(f, fcntl.LOCK_SH)  # "in use" by this (other) process
        own = tmp_path / "mine.xml"
        own.write_text('<?xml version="1.0"?><dds xmlns="http://www.eprosima.com"><profiles/></dds>')
        ran = afford("policy", "robot_7", "greedy", "--timeout", "1", env={**ros_env, "FASTRTPS_DEFAULT_PROFILES_FILE": str(own)})
        assert ran.returncode == 2 and "RTPS_TRANSPORT_SHM" in ran.stdout + ran.stderr  # what the project's profile keeps away
        ran = afford("policy", "robot_7", "greedy", "--timeout", "1", env=ros_env)
        one_error(ran, "no robot answers", "robot_7")
        assert not ran.stdout, ran.stdout
    finally:
        for f, p in zip(held, ports):
            f.close()
            for name in (f"fastrtps_port{p}_el", f"sem.fastrtps_port{p}_mutex"):
                Path("/dev/shm", name).unlink(missing_ok=True)


@pytest.mark.parametrize(
    "module, args, fragments",
    [
        ("afford_nodes.robot_node", ["-r", "__ns:=/robot_0", "-p", "capability:=1"], ["parameter capability", "1.0"]),
        ("afford_nodes.robot_node", ["-r", "__ns:=/robot_0", "-p", "policy:=nonsense"], ["unknown policy"]),
        ("afford_nodes.robot_node", ["-r", "__ns:=/robot_0", "-p", "capability:=-0.5"], ["parameter capability", "must be >= 0"]),
        ("sim_node.sim_node", [], ["scenario_file"]),
        ("sim_node.sim_node", ["-p", "scenario_file:=nowhere.json"], ["nowhere.json", "cannot read"]),
    ],
)
def test_node_with_bad_parameters(module, args, fragments, ros_env):
    proc = subprocess.run(
        [sys.executable, "-m", module, "--ros-args", *args], env=ros_env, capture_output=True, text=True, timeout=60, cwd=REPO
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr, (fragment, proc.stderr)


def test_sourcing_the_venv_keeps_dds_discovery_on_this_machine():
    """README: `source .venv/bin/activate`, then hand-started nodes: `make venv` makes the
    activate script set what the Makefile's targets set, unless the shell has its own."""
    activate = REPO / ".venv" / "bin" / "activate"
    if not activate.exists():
        pytest.skip("no .venv made by `make venv` here")
    env = {k: v for k, v in os.environ.items() if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION")}
    said = subprocess.run(["bash", "-c", f". {activate} && echo $ROS_AUTOMATIC_DISCOVERY_RANGE $RMW_IMPLEMENTATION"],
                          env=env, capture_output=True, text=True, check=True).stdout.split()  # fmt: skip
    assert said == ["LOCALHOST", "rmw_fastrtps_cpp"]
    said = subprocess.run(["bash", "-c", f". {activate} && echo $ROS_AUTOMATIC_DISCOVERY_RANGE"],
                          env={**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, capture_output=True, text=True, check=True)  # fmt: skip
    assert said.stdout.split() == ["SUBNET"]


def test_a_resumed_run_already_past_its_steps_says_so(tmp_path):
    """`train --resume` with a --steps total the run has passed trains nothing and says so,
    instead of printing the checkpoint's figures as if it had trained."""
    shipped = REPO / "policies" / "checkpoints" / "affordance_mappo.pt"
    ran = afford_here("train", "--resume", str(shipped), "--steps", "1000", "--out", str(tmp_path / "m.pt"), "--no-progress")
    assert ran.returncode == 0, ran.stderr
    assert "--steps total (1,000) or more; nothing to train" in ran.stderr
    from policies import mappo_checkpoint as ckpt

    assert ckpt.load(tmp_path / "m.pt")["env_steps"] == ckpt.load(shipped)["env_steps"]
