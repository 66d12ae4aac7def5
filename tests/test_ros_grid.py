"""ROS grid teams: the simulator runs grid scenarios (map latched on /world/map), robot
nodes plan on path lengths, CBBA robots agree over /cbba/bids, and a lockstep episode gives
exactly the visits of the in-process rollout of the same team."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import afford

from policies.cbba import CBBASession, cbba
from policies.plans import PathScore, instance_of
from sim_node.grid_patterns import generate_grid, save_grid
from sim_node.world import make_world


def write_team(tmp_path: Path, scenario_name: str, robots: dict, **extra) -> Path:
    config = {
        "scenario": scenario_name,
        "stepping": {"mode": "lockstep", "deadline_s": 3.0},
        "default": {"policy": "cbba"},
        "robots": robots,
        **extra,
    }  # extra may replace the default
    path = tmp_path / "team.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def solve_team(tmp_path: Path, scenario: Path, team: Path, env) -> dict:
    out = tmp_path / "solve.json"
    proc = afford("solve", str(scenario), "--team", str(team), "--json", str(out), env=env)
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text())


@pytest.mark.parametrize("mode", ["processes", "single-process"])
def test_lockstep_grid_team_with_mixed_planners_equals_in_process(mode, tmp_path, ros_env):
    scenario = generate_grid("clustered", 5, 8, 14, 12, obstacles=0.12, seed=11, max_steps=60)
    save_grid(scenario, tmp_path / "grid.json")
    # lns robots plan the whole team from their own views and predict the greedy and
    # affordance robots; single-process: two of them (they agree without a word), and
    # CBBA over a range-limited graph with another discount (parameters from the team
    # YAML reach the robot nodes)
    robots = {"robot_1": {"policy": "greedy"}, "robot_3": {"policy": "affordance"}, "robot_4": {"policy": "lns"}}
    default = {"policy": "cbba"} if mode == "processes" else {"policy": "cbba", "comm_range": 6.0, "lam": 0.9}
    if mode == "single-process":
        robots["robot_0"] = {"policy": "lns", "effort": 5000}
        robots["robot_4"] = {"policy": "lns", "effort": 5000}
    team = write_team(tmp_path, "grid.json", robots, default=default)
    run_dir = tmp_path / "run"
    extra = ["--single-process"] if mode == "single-process" else []
    proc = afford("team", str(team), "--json", str(tmp_path / "team.json"), "--run-dir", str(run_dir), *extra, env=ros_env)
    assert proc.returncode == 0, proc.stderr
    ros = json.loads((tmp_path / "team.json").read_text())
    ref = solve_team(tmp_path, tmp_path / "grid.json", team, ros_env)
    assert ref["targets_completed"] == 8 and ref["messages"] > 0  # the CBBA robots did talk
    for key in ("visits", "steps", "makespan", "credit", "travel"):
        assert ros[key] == ref[key], key
    assert sum(ros["missed_deadlines"].values()) == 0
    if mode == "processes":
        logs = "".join(p.read_text() for p in run_dir.glob("*.log"))
        assert "Traceback" not in logs and "no bids from every teammate" not in logs


def test_cbba_sessions_reproduce_the_batched_consensus():
    """What each robot node runs (one CBBASession per robot, messages between them) ends
    in the same paths, rounds and convergence as cbba() simulating all agents at once."""
    for seed in range(6):
        s = generate_grid("quadrant", 5, 9, 14, 14, obstacles=0.1, seed=seed)
        inst = instance_of(make_world([s]).view(), 0)
        for kind, comm in (("tdr", None), ("time", None), ("tdr", 5.0)):
            ref = cbba(inst, PathScore(kind), comm_range=comm)
            sessions = [CBBASession(inst, i, PathScore(kind), comm_range=comm) for i in range(inst.n)]
            while not all(x.done for x in sessions):
                sent = {x.agent.i: x.next_message() for x in sessions}
                for x in sessions:
                    x.finish_round({k: m for k, m in sent.items() if k != x.agent.i})
            assert [x.agent.path for x in sessions] == ref.paths
            assert {x.rounds for x in sessions} == {ref.rounds}
            assert {x.converged for x in sessions} == {ref.converged}
            if comm is None and ref.converged:  # one component: everyone holds the same winners
                assert all((x.winners() == sessions[0].winners()).all() for x in sessions)


def test_map_and_bids_topics_round_trip():
    from afford_nodes.exchange_link import envelope, envelope_of
    from policies.cbba import Message, bids_payload, parse_bids
    from sim_node.grid import from_obstacles
    from sim_node.messages import MessageError, map_to_msg, msg_to_map

    grid = from_obstacles(4, 3, [(1, 0), (3, 2)])
    msg = map_to_msg(grid)
    assert msg.data[1] == 100 and msg.data[2 * 4 + 3] == 100 and sum(msg.data) == 200
    assert msg_to_map(msg).same_as(grid)
    msg.data[0] = 50
    with pytest.raises(MessageError, match="0 \\(free\\) or 100"):
        msg_to_map(msg)
    agents = ["robot_0", "robot_2"]
    payload = bids_payload(agents, [1, 4], Message(1, [0.5, 0.0], [1, -1], [3.0, 3.0], True))
    bids = envelope("robot_2", 7, 3, payload)
    robot, tick, round_, got = envelope_of(bids)
    back = parse_bids(robot, got)
    assert (robot, tick, round_) == ("robot_2", 7, 3)
    assert back["agents"].index(robot) == 1 and back["z"].tolist() == [1, -1] and back["y"].tolist() == [0.5, 0.0]
    bids.data = bids.data.replace('"robot_2"]', '"robot_9"]')
    with pytest.raises(ValueError, match="winner that is not an agent|sender among them"):
        parse_bids(*envelope_of(bids)[::3])


def test_team_yaml_carries_planner_settings(tmp_path):
    from afford_bringup.launch.team_config import load_team
    from sim_node.errors import ConfigError

    scenario = generate_grid("uniform", 3, 4, 8, 8, seed=1)
    save_grid(scenario, tmp_path / "grid.json")
    team = write_team(tmp_path, "grid.json", {"robot_2": {"policy": "exact", "time_limit": 3.0}},
                      default={"policy": "cbba", "score": "time", "comm_range": 4.0, "bundle_limit": 2, "lam": 0.8})
    config = load_team(team)
    o = config.robots["robot_0"].options()
    assert (o["score"], o["comm_range"], o["bundle_limit"], o["lam"]) == ("time", 4.0, 2, 0.8)
    assert config.robots["robot_2"].options()["time_limit"] == 3.0
    from afford_bringup.launch.launcher import node_parameters

    params = node_parameters(config, tmp_path, 10.0)
    assert params["/robot_0/robot_node"]["comm_range"] == 4.0 and params["/robot_2/robot_node"]["time_limit"] == 3.0
    for bad, message in (({"score": "fast"}, "score: expected one of tdr, time"), ({"lam": 1.5}, r"lam: expected a value in \(0, 1\)"),
                         ({"bundle_limit": -1}, "bundle_limit: must be >= 0"), ({"time_limit": 0.0}, "time_limit: must be positive")):
        path = write_team(tmp_path, "grid.json", {}, default={"policy": "cbba", **bad})
        with pytest.raises(ConfigError, match=message):
            load_team(path)
