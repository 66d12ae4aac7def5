"""Every verb, given what a newcomer types wrong: a wrong type, a missing file, an
unwritable output, an out-of-range number, and the cases users reported. Each must exit
2 with one `afford: error:` line and no traceback, and leave nothing behind: no output
file, no temporary folder."""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, afford, afford_here, one_error

from sim_node.grid_patterns import generate_grid, save_grid
from sim_node.scenario import generate_continuous, save

CKPT = str(REPO / "policies" / "checkpoints" / "affordance_mappo.pt")


def _read_only(folder: Path) -> bool:
    """Make `folder` read-only for this user (root too: the immutable attribute); whether
    it took."""
    folder.chmod(0o555)
    if os.geteuid() == 0:
        subprocess.run(["chattr", "+i", str(folder)], capture_output=True, check=False)
    try:
        (folder / "probe").touch()
    except OSError:
        return True
    (folder / "probe").unlink()
    return False


RAISES = """
from policies import GoalPolicy


class Raises(GoalPolicy):
    def goals(self, view, egos=None):
        raise ZeroDivisionError("no targets to divide by")
"""


@pytest.fixture
def inputs(tmp_path):
    """A continuous and a grid scenario, a team config, a training log, a file that is
    not a folder, a grid world's bag, a read-only folder `ro` and a read-only bag `robag`
    (a recorder's unclosed one), for the invocations below to point at."""
    from nav_msgs.msg import OccupancyGrid
    from rclpy.serialization import serialize_message

    from afford_bringup.bags.format import TopicInfo
    from afford_bringup.bags.journal import BagWriter

    save(generate_continuous(3, 3, seed=1), tmp_path / "s.json")
    save_grid(generate_grid("uniform", 3, 4, 8, 8, seed=1), tmp_path / "g.json")
    (tmp_path / "team.yaml").write_text(yaml.safe_dump({"scenario": "s.json"}))
    (tmp_path / "big.yaml").write_text(yaml.safe_dump({"scenario": {"robots": 20 * (os.cpu_count() or 1)}}))
    (tmp_path / "rate.yaml").write_text(yaml.safe_dump({"scenario": "s.json", "stepping": {"mode": "realtime", "rate_hz": -5}}))
    (tmp_path / "table_policies").mkdir()
    (tmp_path / "table_policies" / "__init__.py").write_text("")
    (tmp_path / "table_policies" / "raises.py").write_text(RAISES)
    (tmp_path / "raises.yaml").write_text(yaml.safe_dump({"scenario": "s.json", "robots": {"robot_1": {"policy": "table_policies.raises:Raises"}}}))
    (tmp_path / "log.csv").write_text("env_steps,wall_s,sample_targets\n0,0,1\n")
    (tmp_path / "file").write_text("a file, not a folder")
    for name, close in (("gridbag", True), ("robag", False)):
        writer = BagWriter(tmp_path / name)
        writer.add_topic(TopicInfo("/world/map", "nav_msgs/msg/OccupancyGrid"))
        writer.write("/world/map", serialize_message(OccupancyGrid()), 1_000_000_000)
        writer.close() if close else writer.flush()
    (tmp_path / "ro").mkdir()
    made = [_read_only(tmp_path / "ro"), _read_only(tmp_path / "robag")]
    yield tmp_path if all(made) else None
    for folder in ("ro", "robag"):
        if os.geteuid() == 0:
            subprocess.run(["chattr", "-i", str(tmp_path / folder)], capture_output=True, check=False)
        (tmp_path / folder).chmod(0o755)


# (argv with {d} for the inputs' folder, fragments the error must name)
BAD = [
    # team
    (["team", "{d}/missing.yaml"], ["missing.yaml", "cannot read"]),
    (["team", "{d}/team.yaml", "--json", "{d}/file/out.json"], ["--json", "does not exist"]),
    (["team", "{d}/team.yaml", "--json", "{d}"], ["--json", "is a directory"]),
    (["team", "{d}/team.yaml", "--start-timeout", "0"], ["--start-timeout", "positive"]),
    (["team", "{d}/team.yaml", "--start-timeout", "soon"], ["--start-timeout", "expected a number"]),
    (["team", "{d}/team.yaml", "--foxglove", "70000"], ["--foxglove", "65535"]),
    (["team", "{d}/team.yaml", "--record", "{d}/ro/bag"], ["--record", "folder {d}/ro is not writable"]),
    (["team", "{d}/team.yaml", "--record", "{d}/gridbag"], ["--record", "already exists"]),
    (["team", "{d}/team.yaml", "--run-dir", "{d}/ro/run"], ["--run-dir", "folder {d}/ro is not writable"]),
    (["team", "{d}/team.yaml", "--run-dir", "{d}/file"], ["--run-dir", "is a file"]),
    (["team", "{d}/team.yaml", "--hosts", "50"], ["--hosts 50", "3 robots", "at most 3 hosts"]),
    (["team", "{d}/rate.yaml"], ["rate.yaml", "stepping.rate_hz: must be positive, got -5"]),
    (["team", "{d}/big.yaml", "--discovery", "multicast"], ["--discovery multicast", "do not start under simple discovery",
                                                            "--discovery server", "composition"]),
    (["faults", "{d}/big.yaml", "--faults", "die"], ["do not start under simple discovery", "faults need"]),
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
    (["solve", "{d}/s.json", "--team", "{d}/raises.yaml"],  # a user's policy that raises: what, and where in the module
     ["policy table_policies.raises:Raises raised ZeroDivisionError: no targets to divide by", "raises.py:", "in goals"]),
    # train
    (["train", "--steps", "many"], ["--steps", "expected an integer, got 'many'"]),
    (["train", "--steps", "0"], ["argument --steps", "must be at least 1"]),
    (["train", "--lr", "0", "--out", "{d}/m.pt"], ["argument --lr", "must be positive"]),
    (["eval", "--checkpoint", "{d}/log.csv"], ["log.csv", "not a readable checkpoint", "a training log"]),
    (["train", "--resume", "{d}/missing.pt", "--out", "{d}/m.pt"], ["missing.pt", "no such checkpoint"]),
    (["train", "--out", "{d}/file/m.pt"], ["--out", "does not exist"]),
    (["train", "--resume", CKPT, "--robots", "3", "--out", "{d}/m.pt"],  # a resumed run keeps its team, world, network
     ["trained with --robots 5 (given 3)", "a resumed run keeps them"]),
    (["train", "--resume", CKPT, "--net", "paper", "--out", "{d}/m.pt"], ["trained with --net entity (given paper)"]),
    (["study", "paper", "--quick", "--out", "{d}/ro/study"], ["--out", "folder {d}/ro is not writable"]),
    (["study", "claim", "--quick", "--out", "{d}/ro/study"], ["--out", "folder {d}/ro is not writable"]),
    (["study", "paper", "--quick", "--out", "{d}/file"], ["--out", "is a file"]),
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
    (["record", "--out", "{d}/ro/bag"], ["--out", "folder {d}/ro is not writable"]),
    (["bag", "repair", "{d}/robag"], ["bag repair {d}/robag", "not writable"]),
    (["bag", "info", "{d}/missing"], ["missing", "no such file"]),
    (["bag", "info", "{d}/s.json"], ["s.json"]),
    (["bag", "repair", "{d}/missing"], ["missing", "no such file"]),
    (["bag"], ["bag", "WHAT"]),
    (["replay", "{d}/missing"], ["missing", "no such file"]),
    (["replay", "{d}/missing", "--rate", "0"], ["--rate", "positive"]),
    (["replay", "{d}/missing", "--rate", "fast"], ["--rate", "expected a number"]),
    (["replay", "{d}/missing", "--policy", "greedy"], ["--policy", "--as ROBOT"]),
    (["replay", "{d}/gridbag", "--as", "robot_0", "--policy", "mappo", "--checkpoint", CKPT],
     ["--policy mappo", "mappo plays continuous or mpe worlds only, not grid"]),
    (["replay", "{d}/robag"], ["not closed", "afford bag repair {d}/robag"]),
    (["render", "{d}/gridbag", "--out", "{d}/r.png", "--team", "ros2_ws/grid_team.yaml"], ["--team", "is a bag"]),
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
    (["bench", "planners", "--out", "{d}/file/o"], ["--out", "is a file, not a folder"]),
    (["bench", "planners", "--worlds", "atlantis"], ["--worlds atlantis", "not a level"]),
    (["bench", "planners", "--planners", "affordance/euclid=yes"], ["--planners affordance/euclid=yes", "euclidean"]),
    (["bench", "record", "--robots", "x"], ["--robots", "whole number"]),
    (["bench", "nothing"], ["bench", "invalid choice"]),
    (["fly"], ["invalid choice"]),
]


def _listing(folder) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize("argv, fragments", BAD, ids=[" ".join(a[:3]) for a, _ in BAD])
def test_bad_invocation_is_one_line_and_leaves_nothing(inputs, argv, fragments, tmp_path_factory, monkeypatch):
    if inputs is None:
        pytest.skip("cannot make a read-only folder here")
    temp = tmp_path_factory.mktemp("temp")  # this run's temporary folders, apart from other tests' runs
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    before = _listing(inputs)
    args = [a.replace("{d}", str(inputs)) for a in argv]
    one_error(afford_here(*args), *[f.replace("{d}", str(inputs)) for f in fragments])
    assert _listing(inputs) == before
    assert not list(temp.iterdir())


@pytest.mark.parametrize("argv", [["team", "{d}/team.yaml"], ["policy", "robot_0", "greedy"], ["record", "--out", "{d}/b"],
                                  ["bench", "ros", "--robots", "2"]], ids=lambda a: a[0])  # fmt: skip
@pytest.mark.parametrize("domain", ["250", "-1", "five"])
def test_a_domain_id_ros_refuses_is_refused_at_once(inputs, argv, domain, monkeypatch):
    if inputs is None:
        pytest.skip("cannot make a read-only folder here")
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    started = time.monotonic()
    one_error(afford_here(*[a.replace("{d}", str(inputs)) for a in argv]), f"ROS_DOMAIN_ID={domain}", "0 to 232")
    assert time.monotonic() - started < 5 and not (inputs / "b").exists()


def test_a_team_too_large_for_simple_discovery_gets_a_discovery_server(capsys):
    from afford_bringup.launch.launcher import SIMPLE_DISCOVERY_PROCESSES_PER_CORE, choose_discovery
    from afford_bringup.launch.team_config import parse

    limit = SIMPLE_DISCOVERY_PROCESSES_PER_CORE * (os.cpu_count() or 1)

    def team(robots, per_process=1):
        return parse({"scenario": {"robots": robots}, "composition": {"robots_per_process": per_process}}, source="t")

    assert choose_discovery(team(limit), "auto") == "multicast" and not capsys.readouterr().err
    assert choose_discovery(team(limit + 1), "auto") == "server"
    assert "running them under a discovery server" in capsys.readouterr().err
    assert choose_discovery(team(limit + 1, per_process=2), "auto") == "multicast"  # composed: fewer processes
    assert choose_discovery(team(limit + 1), "auto", single_process=True) == "multicast"
    assert choose_discovery(team(limit + 1), "auto", hosts=4) == "multicast"
    assert choose_discovery(team(limit + 1), "server") == "server"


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


def test_bench_planners_writes_files_only_when_asked(inputs):
    docs = {p: p.read_bytes() for p in (REPO / "docs").rglob("*.png")}
    ran = afford_here(
        "bench", "planners", "--experiments", "equal", "--patterns", "uniform", "--planners", "greedy", "--seeds", "1",
        "--no-optimality", "--no-progress", "--json", str(inputs / "b.json"),
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    assert {p: p.read_bytes() for p in (REPO / "docs").rglob("*.png")} == docs and not list(inputs.rglob("*.png"))
    assert "--out DIR" in ran.stdout and json.loads((inputs / "b.json").read_text())["completion"]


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

    from afford_bringup.cli import HelpFormatter

    shown = HelpFormatter("afford")
    for path, action in walk(parser, "afford"):
        assert action.help, f"{path}: {action.option_strings or action.dest} has no help"
        text = shown._get_help_string(action)
        where = f"{path} {action.option_strings}: {text!r}"
        assert "default: None" not in text and "(default )" not in text and text.count("default") <= 1, where
        if action.option_strings and action.default not in (None, False, [], ()) and action.nargs != 0:
            assert "default" in text, where  # every flag with a value says its default


def test_version():
    from importlib.metadata import version

    ran = afford("--version", env=dict(os.environ))
    assert ran.returncode == 0 and ran.stdout.strip() == f"afford {version('afford_bringup')}", ran.stdout + ran.stderr
