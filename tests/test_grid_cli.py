"""The grid world and planners from the command line, as a user runs them."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from conftest import REPO, afford, afford_here

ENV = dict(os.environ)


def write_scenario(tmp_path, *extra: str) -> str:
    out = tmp_path / "s.json"
    proc = afford(
        "scenario", "--world", "grid", "--pattern", "quadrant", "--robots", "3", "--targets", "5", "--size", "10", "8",
        "--obstacles", "0.1", "--seed", "4", "--out", str(out), *extra, env=ENV,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "10 x 8 grid" in proc.stdout and "quadrant targets" in proc.stdout
    return str(out)


def test_scenario_then_every_planner_solves_it(tmp_path):
    scenario = write_scenario(tmp_path)
    data = json.loads(Path(scenario).read_text())
    assert data["world"] == "grid" and data["grid"]["width"] == 10 and len(data["targets"]) == 5
    results = {}
    for planner in ("greedy", "affordance", "cbba", "sga", "exact"):
        out = tmp_path / f"{planner}.json"
        proc = afford_here("solve", scenario, "--planner", planner, "--time-limit", "20", "--json", str(out))
        assert proc.returncode == 0, proc.stderr
        r = json.loads(out.read_text())
        for key in ("targets_completed", "targets_total", "steps", "makespan", "credit", "visits", "completed", "total", "travel", "plan_time_s"):
            assert key in r, (planner, key)
        assert r["completed"] == r["targets_completed"] == 5 and r["total"] == 5
        assert r["travel"] >= r["makespan"]  # some robot moved at every tick up to the last visit
        results[planner] = r
    assert results["cbba"]["messages"] == 3 * results["cbba"]["rounds"] > 0
    exact = results["exact"]
    assert exact["optimal"] is True and exact["gap"] == 0.0 and exact["bound"] == exact["makespan"]
    assert exact["predicted_makespan"] == exact["makespan"]
    assert all(r["makespan"] >= exact["makespan"] for r in results.values())
    assert "plan time" in proc.stdout


def test_team_config_mixes_planners_in_solve(tmp_path):
    scenario = write_scenario(tmp_path)
    team = tmp_path / "team.yaml"
    team.write_text(
        f"scenario: {scenario}\ndefault: {{policy: cbba}}\nrobots:\n  robot_1: {{policy: greedy}}\n  robot_2: {{policy: affordance}}\n"
    )
    out = tmp_path / "r.json"
    proc = afford_here("solve", scenario, "--team", str(team), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    assert r["completed"] == 5 and r["messages"] == r["rounds"]  # one CBBA agent: one message a round


@pytest.mark.parametrize(
    "args, message",
    [
        (["--map", "nowhere.map"], "nowhere.map: cannot read map file"),
        (["--obstacles", "1.5"], "obstacles: expected a fraction in [0, 1)"),
        (["--targets", "90", "--size", "5", "5"], "not enough free cells for 90"),
    ],
)
def test_scenario_errors_are_one_line(tmp_path, args, message):
    proc = afford_here("scenario", "--world", "grid", "--out", str(tmp_path / "x.json"), *args)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr


def test_solve_rejects_a_bad_grid_scenario(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({
        "world": "grid", "grid": {"width": 3, "height": 3, "obstacles": [[1, 1]]},
        "robots": [{"name": "robot_0", "x": 1, "y": 1, "capability": 0.5}],
        "targets": [{"x": 0, "y": 0, "requirement": 0.4}],
    }))  # fmt: skip
    proc = afford_here("solve", str(bad), "--planner", "greedy")
    assert proc.returncode == 2 and "robots[0]: robot on blocked cell (1, 1)" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_scenario_on_a_map_is_relative_and_loads_elsewhere(tmp_path):
    out = tmp_path / "sub" / "s.json"
    out.parent.mkdir()
    proc = afford(
        "scenario", "--world", "grid", "--map", str(REPO / "ros2_ws" / "maps" / "room-32-32-4.map"),
        "--robots", "2", "--targets", "3", "--out", str(out), env=ENV,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert not os.path.isabs(json.loads(out.read_text())["grid"]["map_file"])
    proc = afford("solve", str(out), "--planner", "greedy", env=ENV)
    assert proc.returncode == 0 and "targets completed  3/3" in proc.stdout


def test_bench_planners_quick_suite_writes_results_summary_figures_and_resumes(tmp_path):
    """`--suite quick` end to end: a row per world, experiment, size, pattern, seed and
    planner with its figures; means with confidence intervals; Figure 7's panels; the
    gap to the proven optimum on the small instances (lns at it); a second call resumes
    (nothing left to do) and a call with other settings in the same folder is refused."""
    import csv

    out = tmp_path / "bench"
    proc = afford("bench", "planners", "--suite", "quick", "--out", str(out), "--no-progress", env=ENV)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "results.csv").open()))
    planners = {"greedy", "affordance", "cbba", "sga", "lns"}
    table4 = [r for r in rows if r["experiment"] == "equal"]
    assert len(table4) == 5 * 2 * 5  # sizes x patterns x planners, one seed
    assert {r["planner"] for r in rows} == planners
    for r in rows:
        assert 0.0 <= float(r["completion"]) <= 1.0 and int(r["completed"]) <= int(r["total"])
        assert float(r["throughput"]) == pytest.approx(int(r["completed"]) / int(r["steps"]))
        assert (r["makespan"] != "") == (r["finished"] == "1")
    assert all(int(r["messages"]) > 0 for r in rows if r["planner"] == "cbba")
    small = [r for r in rows if r["experiment"] == "optimality"]
    assert small and all(r["finished"] == "1" and r["gap_to"] == "optimum" and float(r["gap"]) >= -1e-9 for r in small)
    assert all(float(r["gap"]) == 0.0 for r in small if r["planner"] == "lns")
    summary = json.loads((out / "summary.json").read_text())
    overall = summary["completion"]["small_scale"]["overall"]
    assert set(overall) == planners and all(v["n"] == 10 and v["ci95"] is not None for v in overall.values())
    assert summary["optimality"]["lns"]["mean"] == 0.0
    assert (out / "fig7_small_scale.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "small instances" in proc.stdout and "overall" in proc.stdout
    assert 0.0 < summary["path_vs_straight"]["small_scale"]["disagree"] < 0.5 and "order two targets" in proc.stdout
    again = afford("bench", "planners", "--suite", "quick", "--out", str(out), "--no-progress", env=ENV)
    assert again.returncode == 0 and list(csv.DictReader((out / "results.csv").open())) == rows
    other = afford("bench", "planners", "--suite", "quick", "--seeds", "2", "--out", str(out), env=ENV)
    assert other.returncode == 2 and "holds a run with other settings" in other.stderr
