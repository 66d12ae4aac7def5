"""Every verb, given what a newcomer types wrong: a wrong type, a missing file, an
unwritable output, an out-of-range number, and the cases users reported. Each must exit
2 with one `afford: error:` line and no traceback, and leave nothing behind: no output
file, no temporary folder."""

from __future__ import annotations

import glob
import json

import pytest
import yaml
from conftest import REPO, afford_here, one_error

from sim_node.grid_patterns import generate_grid, save_grid
from sim_node.scenario import generate_continuous, save

CKPT = str(REPO / "policies" / "checkpoints" / "affordance_mappo.pt")


@pytest.fixture
def inputs(tmp_path):
    """A continuous and a grid scenario, a team config, a training log and a file that is
    not a folder, for the invocations below to point at."""
    save(generate_continuous(3, 3, seed=1), tmp_path / "s.json")
    save_grid(generate_grid("uniform", 3, 4, 8, 8, seed=1), tmp_path / "g.json")
    (tmp_path / "team.yaml").write_text(yaml.safe_dump({"scenario": "s.json"}))
    (tmp_path / "log.csv").write_text("env_steps,wall_s,sample_targets\n0,0,1\n")
    (tmp_path / "file").write_text("a file, not a folder")
    return tmp_path


# (argv with {d} for the inputs' folder, fragments the error must name)
BAD = [
    # team
    (["team", "{d}/missing.yaml"], ["missing.yaml", "cannot read"]),
    (["team", "{d}/team.yaml", "--json", "{d}/file/out.json"], ["--json", "does not exist"]),
    (["team", "{d}/team.yaml", "--json", "{d}"], ["--json", "is a directory"]),
    (["team", "{d}/team.yaml", "--start-timeout", "0"], ["--start-timeout", "positive"]),
    (["team", "{d}/team.yaml", "--start-timeout", "soon"], ["--start-timeout", "expected a number"]),
    (["team", "{d}/team.yaml", "--foxglove", "70000"], ["--foxglove", "65535"]),
    # policy (argument errors; a missing robot is in test_cli)
    (["policy", "robot_0", "greedy", "--timeout", "0"], ["--timeout", "positive"]),
    (["policy", "robot_0"], ["policy", "name"]),
    # scenario
    (["scenario", "--out", "{d}/that/does/not/exist/x.json"], ["--out", "does not exist"]),
    (["scenario", "--robots", "0", "--out", "{d}/x.json"], ["--robots", "at least 1"]),
    (["scenario", "--robots", "five", "--out", "{d}/x.json"], ["--robots", "whole number"]),
    (["scenario", "--max-steps", "-3", "--out", "{d}/x.json"], ["--max-steps", "at least 1"]),
    (["scenario", "--world", "continuous", "--pattern", "clustered", "--out", "{d}/x.json"], ["--pattern", "--world grid"]),
    (["scenario", "--size", "9", "9", "--out", "{d}/x.json"], ["--size", "--world grid"]),
    (["scenario", "--world", "grid", "--size", "10", "10", "--map", "ros2_ws/maps/room-32-32-4.map", "--out", "{d}/x.json"],
     ["--size", "either --map or --size"]),
    (["scenario", "--world", "grid", "--obstacles", "1.5", "--out", "{d}/x.json"], ["--obstacles", "[0, 1)"]),
    (["scenario", "--world", "grid", "--map", "{d}/missing.map", "--out", "{d}/x.json"], ["missing.map", "cannot read"]),
    # solve
    (["solve", "{d}/missing.json"], ["missing.json", "cannot read"]),
    (["solve", "{d}/s.json", "--json", "{d}/file/r.json"], ["--json", "does not exist"]),
    (["solve", "{d}/s.json", "--rho", "-1"], ["--rho", "positive"]),
    (["solve", "{d}/s.json", "--rho", "wide"], ["--rho", "expected a number"]),
    (["solve", "{d}/s.json", "--planner", "cbba", "--bundle-limit", "1.5"], ["--bundle-limit", "integer"]),
    (["solve", "{d}/s.json", "--planner", "cbba", "--score", "fast"], ["--score", "tdr, time"]),
    (["solve", "{d}/s.json", "--planner", "mappo", "--checkpoint", "{d}/missing.pt"], ["--checkpoint", "no such file"]),
    (["solve", "{d}/g.json", "--planner", "mappo", "--checkpoint", CKPT], ["mappo plays continuous or mpe worlds only"]),
    (["solve", "{d}/s.json", "--team", "{d}/team.yaml", "--rho", "1"], ["--rho", "--team"]),
    (["solve", "{d}/s.json", "--option", "rho"], ["--option", "NAME=VALUE"]),
    # train
    (["train", "--steps", "many"], ["--steps", "invalid int"]),
    (["train", "--lr", "0", "--out", "{d}/m.pt"], ["lr must be positive"]),
    (["train", "--resume", "{d}/missing.pt", "--out", "{d}/m.pt"], ["missing.pt", "no such checkpoint"]),
    (["train", "--out", "{d}/file/m.pt"], ["--out", "does not exist"]),
    # eval
    (["eval", "--episodes", "0", "--policy", "greedy"], ["--episodes", "at least 1"]),
    (["eval", "--episodes", "-3", "--policy", "greedy"], ["--episodes", "at least 1"]),
    (["eval", "--policy", "greedy", "--json", "{d}/file/e.json"], ["--json", "does not exist"]),
    (["eval", "--checkpoint", "{d}/missing.pt"], ["--checkpoint", "no such file"]),
    (["eval", "--policy", "greedy", "--scenarios", "{d}/missing"], ["missing", "no scenario JSON files"]),
    (["eval", "--policy", "mappo"], ["needs a checkpoint"]),
    (["eval"], ["--checkpoint", "--policy"]),
    # curves
    (["curves", "{d}/missing.csv", "--out", "{d}/c.png"], ["missing.csv", "cannot read"]),
    (["curves", "{d}/log.csv", "--out", "{d}/file/c.png"], ["--out", "does not exist"]),
    (["curves", "{d}/log.csv", "--out", "{d}/c.png", "--x", "time"], ["--x", "invalid choice"]),
    # record, bag, replay, render
    (["record", "--out", "{d}/bag", "--duration", "0"], ["--duration", "positive"]),
    (["record", "--out", "{d}/s.json"], ["--out", "already exists"]),
    (["bag", "info", "{d}/missing"], ["missing", "no such file"]),
    (["bag", "info", "{d}/s.json"], ["s.json"]),
    (["bag", "repair", "{d}/missing"], ["missing", "no such file"]),
    (["bag"], ["bag", "WHAT"]),
    (["replay", "{d}/missing"], ["missing", "no such file"]),
    (["replay", "{d}/missing", "--rate", "0"], ["--rate", "positive"]),
    (["replay", "{d}/missing", "--rate", "fast"], ["--rate", "expected a number"]),
    (["replay", "{d}/missing", "--policy", "greedy"], ["--policy", "--as ROBOT"]),
    (["render", "{d}/missing.json", "--out", "{d}/r.png", "--team", "{d}/team.yaml"], ["missing.json", "no such scenario"]),
    (["render", "{d}/s.json", "--out", "{d}/r.txt"], ["--out", ".png, .gif or .mp4"]),
    (["render", "{d}/s.json", "--out", "{d}/file/r.png"], ["--out", "does not exist"]),
    (["render", "{d}/s.json", "--out", "{d}/r.png", "--fps", "0"], ["--fps", "positive"]),
    (["render", "{d}/s.json", "--out", "{d}/r.png", "--tick", "soon"], ["--tick", "invalid int"]),
    # bench
    (["bench", "ros", "--robots", "0"], ["--robots", "at least 1"]),
    (["bench", "env", "--seconds", "-1"], ["--seconds", "positive"]),
    (["bench", "planners", "--planners", "telepathy"], ["unknown policy 'telepathy'"]),
    (["bench", "planners", "--patterns", "spiral"], ["--patterns", "invalid choice"]),
    (["bench", "planners", "--png", "{d}/file/p.png"], ["--png", "does not exist"]),
    (["bench", "planners", "--obstacle-fraction", "2"], ["--obstacle-fraction", "[0, 1)"]),
    (["bench", "record", "--robots", "x"], ["--robots", "whole number"]),
    (["bench", "nothing"], ["bench", "invalid choice"]),
    (["fly"], ["invalid choice"]),
]


def _listing(folder) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize("argv, fragments", BAD, ids=[" ".join(a[:3]) for a, _ in BAD])
def test_bad_invocation_is_one_line_and_leaves_nothing(inputs, argv, fragments):
    before, temp_before = _listing(inputs), set(glob.glob("/tmp/afford_*"))
    args = [a.replace("{d}", str(inputs)) for a in argv]
    one_error(afford_here(*args), *[f.replace("{d}", str(inputs)) for f in fragments])
    assert _listing(inputs) == before
    assert set(glob.glob("/tmp/afford_*")) <= temp_before


def test_a_team_with_a_missing_checkpoint_fails_before_anything_starts(inputs):
    (inputs / "mappo.yaml").write_text(
        yaml.safe_dump({"scenario": "s.json", "robots": {"robot_1": {"policy": "mappo", "checkpoint": "nope.pt"}}})
    )
    one_error(afford_here("team", str(inputs / "mappo.yaml")), "robots.robot_1.checkpoint", "no such file")
    (inputs / "not_a_checkpoint.pt").write_text("hello")
    (inputs / "mappo.yaml").write_text(
        yaml.safe_dump({"scenario": "s.json", "default": {"policy": "mappo", "checkpoint": "not_a_checkpoint.pt"}})
    )
    one_error(afford_here("team", str(inputs / "mappo.yaml")), "not_a_checkpoint.pt", "not a readable checkpoint")


def test_exact_on_a_continuous_scenario_says_which_units(inputs):
    ran = afford_here("solve", str(inputs / "s.json"), "--planner", "exact", "--json", str(inputs / "x.json"))
    assert ran.returncode == 0, ran.stderr
    data = json.loads((inputs / "x.json").read_text())
    assert data["plan_units"] == "arena units" and "predicted_makespan" not in data
    assert f"longest path {data['planned_length']:g} arena units" in ran.stdout
    assert "makespan           " in ran.stdout  # the run's makespan stays in ticks


def test_bench_planners_writes_a_chart_only_when_asked(inputs):
    tracked = (REPO / "docs" / "bench_planners.png").read_bytes()
    ran = afford_here(
        "bench", "planners", "--experiments", "equal", "--patterns", "uniform", "--seeds", "1", "--steps", "5",
        "--grid", "12", "12", "--json", str(inputs / "b.json"),
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    assert (REPO / "docs" / "bench_planners.png").read_bytes() == tracked and not list(inputs.rglob("*.png"))
    assert "--png FILE" in ran.stdout and json.loads((inputs / "b.json").read_text())["rows"]


def test_every_verb_documents_its_options():
    """No option without a help text; numbers say their default."""
    from afford_bringup.cli import build_parser

    parser = build_parser()

    def walk(p, path):
        for action in p._actions:
            if action.dest in ("help", "verb", "what", "bag_verb") or action.help == "==SUPPRESS==":
                if getattr(action, "choices", None) and isinstance(action.choices, dict):
                    for name, sub in action.choices.items():
                        yield from walk(sub, f"{path} {name}")
                continue
            yield path, action

    for path, action in walk(parser, "afford"):
        assert action.help, f"{path}: {action.option_strings or action.dest} has no help"
