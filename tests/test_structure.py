"""The house rules that keep the wiring in one place: every policy option reaches every
surface from its one schema, README's topic table is the contract table, no import
cycles, and the ROS-free parts import without rclpy."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import REPO

CKPT = str(REPO / "policies" / "checkpoints" / "affordance_mappo.pt")


def _options():
    from policies.registry import builtin_options

    return list(builtin_options().values())


def _valid(opt):
    """A value of the option that is not its default and passes its checks."""
    if opt.path:
        return CKPT
    if opt.type is bool:
        return not opt.default
    if opt.choices:
        return next(c for c in opt.choices if c != opt.default)
    if opt.type is int:
        return opt.default + 2
    return opt.default * 0.5 if opt.default else 0.5


def _invalid(opt):
    """A value its checks refuse (None: only its type can be wrong)."""
    if opt.path:
        return "no/such/file.pt"
    if opt.choices:
        return "bogus"
    if opt.check is not None:
        return -1 if opt.type is int else -1.0
    return None


def _policy_taking(name: str) -> str:
    from policies.registry import POLICY_NAMES, options_of

    return next(p for p in POLICY_NAMES if any(o.name == name for o in options_of(p)))


@pytest.mark.parametrize("opt", _options(), ids=lambda o: o.name)
def test_every_option_reaches_yaml_params_and_cli(opt, tmp_path):
    from afford_bringup.cli import build_parser
    from afford_bringup.cli.policy_flags import policy_values
    from afford_bringup.launch.launcher import node_parameters
    from afford_bringup.launch.team_config import load_team
    from sim_node.errors import ConfigError

    value = _valid(opt)
    policy = _policy_taking(opt.name)
    team = tmp_path / "team.yaml"
    needs = {"checkpoint": CKPT} if policy == "mappo" and opt.name != "checkpoint" else {}
    team.write_text(yaml.safe_dump({"scenario": {"robots": 2}, "default": {"policy": policy, opt.name: value, **needs}}))
    config = load_team(team)
    assert config.robots["robot_0"].options()[opt.name] == value  # YAML key -> the policy's options
    params = node_parameters(config, tmp_path, 5.0)
    assert params["/robot_0/robot_node"][opt.name] == value  # -> the robot node's ROS parameters
    # the CLI flag, typed as a user types it
    text = [] if opt.type is bool else [str(value)]
    args = build_parser().parse_args(["solve", "s.json", "--planner", policy, opt.flag, *text])
    assert policy_values(args, policy)[opt.name] == value, opt.name
    bad = _invalid(opt)
    if bad is not None:
        team.write_text(yaml.safe_dump({"scenario": {"robots": 2}, "default": {"policy": policy, opt.name: bad, **needs}}))
        with pytest.raises(ConfigError, match=f"default.{opt.name}"):
            load_team(team)
        args = build_parser().parse_args(["solve", "s.json", "--planner", policy, opt.flag, str(bad)])
        with pytest.raises(ConfigError, match=opt.flag):
            policy_values(args, policy)


def test_every_option_is_a_parameter_of_the_robot_node(ros_env):
    """Declared with its help as description, read-only unless live; a value set at start
    arrives; a bad value is refused at start and when set live (old policy kept)."""
    import rclpy
    from rclpy.parameter import Parameter

    from afford_nodes.robot_node import RobotNode
    from afford_nodes.settings import NODE_SETTINGS
    from sim_node.errors import AffordError

    rclpy.init(args=[])
    try:
        values = {o.name: _valid(o) for o in _options()}
        node = RobotNode(namespace="/robot_0", parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        try:
            for opt in [*_options(), *NODE_SETTINGS]:
                d = node.describe_parameter(opt.name)
                assert d.description == opt.help and d.read_only == (not opt.live), opt.name
            for name, value in values.items():
                assert node.get_parameter(name).value == value, name
            for opt in _options():
                bad = _invalid(opt)
                if bad is None or not opt.live:
                    continue
                result = node.set_parameters([Parameter(opt.name, value=bad)])[0]
                assert not result.successful and opt.name in result.reason, (opt.name, result.reason)
                assert node.get_parameter(opt.name).value == values[opt.name]
        finally:
            node.destroy_node()
        with pytest.raises(AffordError, match="parameter rho"):
            RobotNode(namespace="/robot_1", parameter_overrides=[Parameter("rho", value=-1.0)])
    finally:
        rclpy.shutdown()


def test_readme_topic_table_is_the_contract():
    from sim_node.topics import readme_table

    text = (REPO / "README.md").read_text()
    start = text.index("| topic | type |")
    assert text[start:].split("\n\n")[0].strip() == readme_table()


def test_no_import_cycles_among_the_project_modules():
    hook = REPO.parent / "shared" / "hooks" / "import_cycles.py"
    script = hook if hook.exists() else None
    modules = _project_modules()
    edges = {m: set() for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(p for p in (".".join(up), base) if p)
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            for t in targets:
                while t and t not in modules:
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges[name].add(t)
    cycle = _find_cycle(edges)
    assert cycle is None, " -> ".join(cycle)
    if script is not None:  # the same walk as the house hook, when it is at hand
        out = subprocess.run([sys.executable, str(script), str(REPO)], capture_output=True, text=True)
        assert " 0 import cycles" in out.stdout, out.stdout


def _project_modules() -> dict[str, Path]:
    roots = [REPO / "sim_node", REPO / "policies", REPO / "afford_nodes", REPO / "ros2_ws" / "src" / "afford_bringup"]
    out = {}
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            if path.name == "setup.py":
                continue
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(edges[v]):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(edges):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


ROS_FREE = [
    "sim_node.world", "sim_node.scenario", "sim_node.episode", "sim_node.topics", "sim_node.messages",
    "sim_node.world_kinds", "sim_node.grid_patterns", "sim_node.stepping", "sim_node.start_gate", "sim_node.command_gate",
    "sim_node.diagnostics", "sim_node.options", "sim_node.settings", "afford_bringup.settings_table",
    "policies.registry", "policies.cbba", "policies.mappo_train",
    "policies.pettingzoo_env", "afford_nodes.view", "afford_nodes.settings", "afford_nodes.teammates",
    "afford_nodes.brain", "afford_nodes.decisions", "afford_nodes.dead_reckoning", "afford_nodes.shared_policies",
    "afford_bringup.cli", "afford_bringup.launch.team_config", "afford_bringup.launch.processes",
    "afford_bringup.bags.format", "afford_bringup.bags.counterfactual", "afford_bringup.bags.foxglove",
    "afford_bringup.viz.render", "afford_bringup.viz.curves", "afford_bringup.viz.grid_pictures",
    "afford_bringup.bench.planners", "afford_bringup.bench.env", "afford_bringup.report",
]  # fmt: skip


def test_ros_free_parts_import_and_work_without_rclpy(tmp_path):
    """With rclpy made unimportable: the ROS-free modules import, and solving, rendering
    and counterfactual-free verbs run."""
    code = f"""
import sys
sys.modules["rclpy"] = None  # any `import rclpy` now fails
import importlib
for name in {ROS_FREE!r}:
    importlib.import_module(name)
from afford_bringup.cli import main
assert main(["scenario", "--out", {str(tmp_path / "s.json")!r}, "--seed", "3"]) == 0
assert main(["solve", {str(tmp_path / "s.json")!r}, "--planner", "cbba"]) == 0
assert main(["render", {str(tmp_path / "s.json")!r}, "--out", {str(tmp_path / "r.png")!r}]) == 0
print("fine")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0 and "fine" in out.stdout, out.stderr[-3000:]


def test_verbs_register_themselves_without_back_imports():
    """No verb module imports the cli package that assembles them."""
    for path in (REPO / "ros2_ws" / "src" / "afford_bringup" / "afford_bringup").rglob("*.py"):
        if path.parent.name == "cli" and path.name in ("__init__.py", "__main__.py"):
            continue
        text = path.read_text()
        assert "from afford_bringup.cli import" not in text and "from . import cli" not in text, path
        assert "sys.modules" not in text, path


# How an imported module is named as a dependency in package.xml (rosdep keys; "-pip" for
# those rosdep installs with pip). The peers of `afford bench env` (vmas, mpe2) and of
# `afford bench train --peer benchmarl` (benchmarl) are
# benchmark-only (requirements-bench.txt) and not dependencies of the package.
ROSDEP = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "torch": "python3-torch", "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib", "imageio": "python3-imageio", "imageio_ffmpeg": "python3-imageio-ffmpeg-pip",
    "tqdm": "python3-tqdm", "gymnasium": "python3-gymnasium-pip", "pettingzoo": "python3-pettingzoo-pip",
    "mcap": "python3-mcap-pip", "rosbags": "python3-rosbags-pip", "foxglove": "python3-foxglove-sdk-pip",
    "setproctitle": "python3-setproctitle",
}  # fmt: skip
BENCH_ONLY = {"vmas", "mpe2", "benchmarl"}


@pytest.mark.parametrize(
    "package, folder",
    [("sim_node", "sim_node"), ("policies", "policies"), ("afford_nodes", "afford_nodes"),
     ("afford_bringup", "ros2_ws/src/afford_bringup")],
)  # fmt: skip
def test_package_xml_lists_every_import(package, folder):
    import xml.etree.ElementTree as ET

    root = REPO / folder
    declared = {e.text for e in ET.parse(root / "package.xml").getroot() if e.tag in ("exec_depend", "depend")}
    imported = set()
    for path in (root / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                imported.add(node.module.split(".")[0])
    needed = {ROSDEP.get(m, m) for m in imported - set(sys.stdlib_module_names) - BENCH_ONLY - {package}}
    assert needed <= declared, sorted(needed - declared)
    assert declared <= needed, f"declared but not imported: {sorted(declared - needed)}"


def test_the_command_line_parses_without_torch_or_rclpy():
    """`afford --help` and every verb's flags (policy options, fault names, world and
    pattern names) come from modules that import neither torch, scipy nor rclpy, so a
    wrong flag or `--help` answers at once instead of after seconds of imports."""
    code = """
import contextlib, io, sys
from afford_bringup.cli import build_parser
ap = build_parser()
for verb in ("team", "solve", "replay", "eval", "train", "faults", "scenario", "policy", "bench"):
    with contextlib.redirect_stdout(io.StringIO()) as text, contextlib.suppress(SystemExit):
        ap.parse_args([verb, "--help"])
    assert "usage: afford " + verb in text.getvalue(), verb
heavy = sorted(m for m in ("torch", "scipy", "rclpy", "matplotlib") if m in sys.modules)
print("heavy:", heavy)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "heavy: []" in out.stdout, out.stdout


def test_tick_breakdown_times_methods_that_exist():
    """bench/tick_breakdown.py patches methods by name: each must still be there."""
    import importlib

    from afford_bringup.bench.tick_breakdown import TIMED

    for module, cls, attr in TIMED:
        owner = importlib.import_module(module)
        owner = getattr(owner, cls) if cls else owner
        assert callable(getattr(owner, attr, None)), (module, cls, attr)
