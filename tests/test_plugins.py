"""Users' own policies (`module:Class`), with the example under examples/my_policies:
in-process, on the command line, in a team YAML, as a ROS robot of a team, and every way
a plugin can be wrong as one `afford: error:` line."""

from __future__ import annotations

import json
import re

import pytest
import torch
import yaml
from conftest import REPO, afford, afford_here, one_error

from sim_node.scenario import generate_continuous, save
from sim_node.world import make_world

EXAMPLES = REPO / "examples"
STICKY = "my_policies.sticky:StickyAffordance"
# Seed 7: robot_0 sticking to its goal (margin 3) changes the episode (found by a search over seeds).
TEAM = {
    "scenario": {"robots": 5, "targets": 8, "seed": 7},
    "default": {"policy": "affordance"},
    "robots": {"robot_0": {"policy": STICKY, "margin": 3.0}},
}


def test_builtin_options_known_without_import_are_the_classes_own():
    """The registry lists each built-in policy's options without importing it (the CLI's
    flags); they are the very options its class declares."""
    from policies.registry import BUILTIN, options_of, policy_class

    for name in BUILTIN:
        assert options_of(name) == policy_class(name).options, name


def test_a_class_written_for_the_whole_team_answers_for_one_robot_too():
    """A user's act(view) or goals(view) without `egos` (the interface as it was): asked for
    robot egos[b] of each environment, it answers with that robot's row of its own answer."""
    from policies import GoalPolicy, Policy
    from sim_node.episode import rollout

    class Still(Policy):
        name = "still"

        def act(self, view):
            return torch.arange(view.capabilities.numel()).view(view.capabilities.shape) % 5

    class Nearest(GoalPolicy):
        name = "nearest"

        def goals(self, view):
            return view.distances().argmin(-1)

    s = generate_continuous(4, 6, seed=3)
    view = make_world([s, generate_continuous(4, 6, seed=4)]).view()
    egos = torch.tensor([2, 1])
    for p in (Still(), Nearest()):
        team = p.act(view)
        assert p.act(view, egos).tolist() == [int(team[0, 2]), int(team[1, 1])]
    assert rollout(s, Nearest().act)[0].targets_completed > 0


@pytest.fixture
def examples_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))


def test_plugin_builds_with_its_options_and_plays(examples_on_path):
    from policies.registry import make_policy, options_of
    from sim_node.episode import rollout

    assert [o.name for o in options_of(STICKY)] == ["rho", "delta", "margin"]
    same = different = 0
    for seed in range(6):
        s = generate_continuous(5, 8, seed=seed)
        plain = rollout(s, make_policy("affordance").act)[0]
        # margin 1: switch to any better target, which is the affordance heuristic itself
        assert rollout(s, make_policy(STICKY, {"margin": 1.0}).act)[0].visits == plain.visits
        sticky = rollout(s, make_policy(STICKY, {"margin": 4.0}).act)[0]
        same += sticky.visits == plain.visits
        different += sticky.visits != plain.visits
    assert different > 0  # the option reaches the policy


def test_plugin_on_the_command_line_and_in_a_team_yaml(tmp_path, examples_on_path):
    path = tmp_path / "s.json"
    save(generate_continuous(5, 8, seed=7), path)
    out = {}
    for label, args in (
        ("plugin", ["--planner", STICKY, "--option", "margin=1"]),
        ("affordance", ["--planner", "affordance"]),
    ):
        proc = afford_here("solve", str(path), *args, "--json", str(tmp_path / f"{label}.json"))
        assert proc.returncode == 0, proc.stderr
        out[label] = json.loads((tmp_path / f"{label}.json").read_text())
    assert out["plugin"]["visits"] == out["affordance"]["visits"]
    team = tmp_path / "team.yaml"
    team.write_text(yaml.safe_dump({**TEAM, "scenario": "s.json"}))
    proc = afford_here("solve", str(path), "--team", str(team), "--json", str(tmp_path / "team.json"))
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "team.json").read_text())["visits"] != out["affordance"]["visits"]
    ev = afford_here("eval", "--policy", STICKY, "--episodes", "20", "--json", str(tmp_path / "eval.json"))
    assert ev.returncode == 0, ev.stderr
    assert json.loads((tmp_path / "eval.json").read_text())["target_rate"] > 0.9


@pytest.mark.parametrize(
    "spec, fragments",
    [
        ("no_such_module.anything:Policy", ["cannot import no_such_module.anything", "ModuleNotFoundError"]),
        ("my_policies.sticky:Missing", ["module my_policies.sticky has no Missing"]),
        ("my_policies.sticky:torch", ["torch is not a Policy"]),
        ("my_policies.sticky:GoalPolicy", ["GoalPolicy does not implement goals"]),
        ("my policies:X", ["expected module:Class"]),
        ("nonsense", ["unknown policy 'nonsense'", "module:Class"]),
    ],
)
def test_a_bad_plugin_is_one_line_everywhere(tmp_path, spec, fragments, examples_on_path):
    path = tmp_path / "s.json"
    save(generate_continuous(3, 3, seed=1), path)
    one_error(afford_here("solve", str(path), "--planner", spec), *fragments)
    one_error(afford_here("eval", "--policy", spec, "--episodes", "2"), *fragments)
    team = tmp_path / "team.yaml"
    team.write_text(yaml.safe_dump({"scenario": "s.json", "robots": {"robot_1": {"policy": spec}}}))
    one_error(afford_here("team", str(team)), "robots.robot_1.policy", *fragments)


def test_a_plugin_option_is_checked_like_a_built_in_one(tmp_path, examples_on_path):
    path = tmp_path / "s.json"
    save(generate_continuous(3, 3, seed=1), path)
    one_error(afford_here("solve", str(path), "--planner", STICKY, "--option", "gain=2"), "has no option gain")
    one_error(afford_here("solve", str(path), "--planner", STICKY, "--option", "margin=0.5"), "margin", "must be >= 1")
    one_error(afford_here("solve", str(path), "--planner", STICKY, "--option", "margin=lots"), "expected a number")
    team = tmp_path / "team.yaml"
    for robot, fragments in (
        ({"policy": STICKY, "gain": 2}, ["robots.robot_0.gain", "unknown key"]),
        ({"policy": STICKY, "margin": 0.5}, ["robots.robot_0.margin", "must be >= 1"]),
        ({"policy": "greedy", "margin": 2.0}, ["robots.robot_0.margin", "unknown key"]),  # greedy has no margin
    ):
        team.write_text(yaml.safe_dump({"scenario": "s.json", "robots": {"robot_0": robot}}))
        one_error(afford_here("team", str(team)), *fragments)


def test_plugin_robot_in_a_lockstep_team_equals_in_process(tmp_path, ros_env):
    """robot_0's node imports the user's class from the team YAML's folder (no PYTHONPATH)."""
    folder = tmp_path / "project"
    (folder / "my_policies").mkdir(parents=True)
    for f in ("__init__.py", "sticky.py"):
        (folder / "my_policies" / f).write_text((EXAMPLES / "my_policies" / f).read_text())
    team = folder / "team.yaml"
    team.write_text(yaml.safe_dump(TEAM))
    env = {k: v for k, v in ros_env.items() if k != "PYTHONPATH"}
    ros = afford("team", str(team), "--json", str(tmp_path / "ros.json"), env=env)
    assert ros.returncode == 0, ros.stderr
    save(generate_continuous(5, 8, seed=7), tmp_path / "s.json")
    ref = afford("solve", str(tmp_path / "s.json"), "--team", str(team), "--json", str(tmp_path / "ref.json"), env=env)
    assert ref.returncode == 0, ref.stderr
    got, want = (json.loads((tmp_path / f).read_text()) for f in ("ros.json", "ref.json"))
    for key in ("visits", "steps", "makespan", "credit"):
        assert got[key] == want[key], key
    assert sum(got["missed_deadlines"].values()) == 0


EXPLODING = '''
from policies import GoalPolicy


class ExplodesLater(GoalPolicy):
    """Heads nowhere; from its third decision on, raises."""

    name = "explodes_later"

    def reset(self):
        self.calls = 0

    def goals(self, view, egos=None):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls >= 3:
            raise ZeroDivisionError("no targets to divide by")
        return view.capabilities.new_full(view.capabilities.shape if egos is None else egos.shape, -1).long()


class Explodes(ExplodesLater):
    def goals(self, view, egos=None):
        raise ValueError("not today")
'''


def test_a_plugin_that_raises_takes_no_robot_down_and_the_run_says_so(tmp_path, ros_env):
    """robot_0's policy raises from its third decision: the robot says so on /diagnostics,
    falls back to standing still and keeps answering; the simulator puts it in the
    result's robot_events and `afford team` exits 1 naming the robot and why. (A live swap
    to a policy that raises is refused: tests/test_brain.py.)"""
    folder = tmp_path / "project"
    (folder / "bad_policies").mkdir(parents=True)
    (folder / "bad_policies" / "__init__.py").write_text("")
    (folder / "bad_policies" / "explodes.py").write_text(EXPLODING)
    team = folder / "team.yaml"
    team.write_text(yaml.safe_dump({
        "scenario": {"robots": 3, "targets": 6, "seed": 2, "max_steps": 60},
        "robots": {"robot_0": {"policy": "bad_policies.explodes:ExplodesLater"}},
    }))  # fmt: skip
    run = afford("team", str(team), "--json", str(tmp_path / "r.json"), "--run-dir", str(tmp_path / "run"), env=ros_env)
    assert run.returncode == 1, run.stderr
    said = [line for line in run.stderr.splitlines() if line.startswith("afford: error: ")]
    assert len(said) == 1 and re.fullmatch(
        r"afford: error: robot_0 fell back at tick 2 \(episode 0\): policy bad_policies.explodes:ExplodesLater raised"
        r" ZeroDivisionError: no targets to divide by \(explodes.py:\d+, in goals\) at tick 2; falling back to stay", said[0]
    ), run.stderr  # fmt: skip
    result = json.loads((tmp_path / "r.json").read_text())
    assert [e[:3] for e in result["robot_events"]] == [[2, "robot_0", "fell_back"]]
    assert sum(result["missed_deadlines"].values()) == 0  # it kept answering, in lockstep
    assert "exited" not in result and "Traceback" not in (tmp_path / "run" / "robot_0.log").read_text()


def test_a_robots_policy_parameter_names_the_policy_it_fell_back_to(ros_env):
    """After a fallback the node's `policy` parameter says what the robot runs (what
    `afford policy` and a parameter client read), and a later live swap still works."""
    import rclpy
    from rclpy.parameter import Parameter

    from afford_nodes.robot_node import RobotNode

    rclpy.init(args=[])
    try:
        node = RobotNode(namespace="/robot_0", parameter_overrides=[Parameter("policy", value="greedy")])
        try:
            assert node.set_parameters([Parameter("policy", value="affordance")])[0].successful
            for fallback in ("greedy", "stay"):  # the one before it, then standing still
                node.brain.policy_failed(ZeroDivisionError("no targets"), 4)
                assert (node.brain.policy_name, node.get_parameter("policy").value) == (fallback, fallback)
            assert node.set_parameters([Parameter("policy", value="affordance")])[0].successful
            assert (node.brain.policy_name, node.get_parameter("policy").value) == ("affordance", "affordance")
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_plugin_that_raises_in_process_is_one_line_saying_what_and_where(tmp_path, examples_on_path):
    """`afford solve` and `afford eval` with a user's policy that raises: one line naming the
    policy, the exception and the line of the user's module (no traceback), exit 2."""
    (tmp_path / "bad_policies").mkdir()
    (tmp_path / "bad_policies" / "__init__.py").write_text("")
    (tmp_path / "bad_policies" / "explodes.py").write_text(EXPLODING)
    save(generate_continuous(3, 3, seed=1), tmp_path / "s.json")
    team = tmp_path / "team.yaml"
    team.write_text(yaml.safe_dump({"scenario": "s.json", "robots": {"robot_1": {"policy": "bad_policies.explodes:ExplodesLater"}}}))
    said = one_error(afford_here("solve", str(tmp_path / "s.json"), "--team", str(team)),
                     "policy bad_policies.explodes:ExplodesLater raised ZeroDivisionError: no targets to divide by")  # fmt: skip
    assert re.search(r"\(explodes.py:\d+, in goals\)", said)
