"""Team configs (a contract): which scenario, how to step, and each robot's policy.

    scenario: demo_scenario.json            # relative to this YAML, or generated:
    # scenario: {world: continuous, robots: 5, targets: 5, seed: 3}
    stepping: {mode: lockstep, deadline_s: 1.0}   # or {mode: realtime, rate_hz: 10}
    episodes: 1
    default: {policy: affordance}
    robots:
      robot_3: {policy: greedy}
      robot_4: {policy: my_pkg.my_policy:MyPolicy, my_option: 2.0}
    composition: {robots_per_process: 10}   # robot nodes per container process (default 1)

With a scenario file every episode replays it; a generated scenario uses seed, seed + 1, ...
for successive episodes, keeping the first episode's robot capabilities (the robots are the
same nodes throughout). Several files can be listed, one per episode, if their robots agree.

Robot keys are `policy` and the robot's settings (afford_nodes.settings.robot_options: the
node's own, every built-in policy's options, and the robot's policy's own). A file option
(checkpoint) is relative to this YAML and must exist; every distinct policy is built once
here, so a bad checkpoint or a user's class that does not load fails before anything starts.
A user's policy module is imported from the current directory or this YAML's folder.
Every error names the file and the key. No ROS here.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from afford_nodes.settings import robot_options
from policies.registry import check_plays, make_policy, options_of
from policies.team import TeamPolicy
from sim_node.errors import AffordError, ConfigError, ScenarioError
from sim_node.scenario import DEFAULT_MAX_STEPS, Scenario, generate_continuous, load

DEFAULT_POLICY = "affordance"
_GENERATED_KEYS = {"world", "robots", "targets", "seed", "max_steps"}
_TOP_KEYS = {"scenario", "stepping", "episodes", "default", "robots", "links", "composition"}
_LINK_KEYS = {"drop": "link_drop", "delay_ticks": "link_delay_ticks", "seed": "link_seed", "pose": "pose_reliability"}


@dataclass(frozen=True)
class RobotConfig:
    policy: str = DEFAULT_POLICY
    values: dict = field(default_factory=dict)  # settings given in the file (default + own)

    def settings(self) -> dict:
        """Every setting of this robot's node, defaults filled in (its ROS parameters)."""
        return {name: self.values.get(name, opt.default) for name, opt in robot_options(self.policy).items()}

    def options(self) -> dict:
        """The values its policy takes, as given (the rest are the policy's defaults)."""
        return {o.name: self.values[o.name] for o in options_of(self.policy) if o.name in self.values}

    def key(self) -> tuple:
        return (self.policy, tuple(sorted(self.options().items())))


@dataclass(frozen=True)
class TeamConfig:
    scenarios: tuple[Scenario, ...]  # one per episode
    stepping: str = "lockstep"
    deadline_s: float = 1.0
    rate_hz: float = 10.0
    robots: dict[str, RobotConfig] = field(default_factory=dict)  # every scenario robot
    source: str = "team config"
    python_path: tuple[str, ...] = ()  # where users' policy modules are looked up
    links: dict = field(default_factory=dict)  # the injected link of every node: link_drop, ...
    robots_per_process: int = 1  # robot nodes composed in one container process (team_hub)

    def process_groups(self, names: list[str] | None = None) -> list[list[str]]:
        """The robots (of `names`, default all) of each robot process, in team order."""
        names = list(self.scenario.robot_names if names is None else names)
        k = self.robots_per_process
        return [names[i : i + k] for i in range(0, len(names), k)]

    @property
    def scenario(self) -> Scenario:
        return self.scenarios[0]

    def team_policy(self, names: list[str]) -> TeamPolicy:
        """The in-process twin of this team for robots `names` (one policy object per
        distinct policy and options, as one robot node each would run)."""
        missing = [n for n in names if n not in self.robots]
        if missing:
            raise ConfigError(f"{self.source}: the scenario has robots the team config does not: {missing}")
        built: dict[tuple, Any] = {}
        for n in names:
            rc = self.robots[n]
            if rc.key() not in built:
                built[rc.key()] = make_policy(rc.policy, rc.options())
        return TeamPolicy([built[self.robots[n].key()] for n in names])


def _fail(where: str, message: str):
    raise ConfigError(f"{where}: {message}")


def _check_type(value: Any, kind: type, where: str):
    ok = isinstance(value, kind) and not isinstance(value, bool)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value, ok = float(value), True
    if not ok:
        _fail(where, f"expected {kind.__name__}, got {value!r}")
    if kind is float and not math.isfinite(value):
        _fail(where, f"must be finite, got {value!r}")
    return value


def _robot_values(raw: Any, policy: str, where: str, relative_to: Path) -> dict:
    """One mapping of robot settings, checked against what a robot of `policy` takes."""
    if not isinstance(raw, dict):
        _fail(where, f"expected a mapping of robot settings, got {raw!r}")
    known = robot_options(policy)
    values = {}
    for key, value in raw.items():
        if key == "policy":
            continue
        if key not in known:
            _fail(f"{where}.{key}", f"unknown key (allowed: policy, {', '.join(known)})")
        opt = known[key]
        if opt.path and isinstance(value, str) and value:
            value = str((relative_to / value).resolve())
        values[key] = opt.validate(value, f"{where}.{key}")
    return values


def _policy_name(raw: Any, inherited: str, where: str) -> str:
    if not isinstance(raw, dict) or "policy" not in raw:
        return inherited
    name = raw["policy"]
    if not isinstance(name, str):
        _fail(f"{where}.policy", f"expected a policy name, got {name!r}")
    try:
        options_of(name)
    except ConfigError as exc:
        _fail(f"{where}.policy", str(exc))
    return name


def _scenarios(raw: Any, episodes: int, where: str, relative_to: Path) -> tuple[Scenario, ...]:
    try:
        if isinstance(raw, str):
            return (load(relative_to / raw),) * episodes
        if isinstance(raw, list) and raw and all(isinstance(r, str) for r in raw):
            if episodes not in (1, len(raw)):
                _fail(where, f"a list of {len(raw)} scenario files plays {len(raw)} episodes; episodes says {episodes}")
            scenarios = tuple(load(relative_to / r) for r in raw)
            _check_same_team(scenarios, raw, where)
            return scenarios
        if isinstance(raw, dict):
            unknown = set(raw) - _GENERATED_KEYS
            if unknown:
                _fail(f"{where}.{sorted(unknown)[0]}", f"unknown key (allowed: {', '.join(sorted(_GENERATED_KEYS))})")
            world = raw.get("world", "continuous")
            if world not in ("continuous", "mpe"):
                _fail(f"{where}.world", f"generated scenarios are 'continuous' or 'mpe', got {world!r}")
            n, m = raw.get("robots", 5), raw.get("targets", 5)
            seed, max_steps = raw.get("seed", 0), raw.get("max_steps", DEFAULT_MAX_STEPS)
            for key, value in (("robots", n), ("targets", m), ("seed", seed), ("max_steps", max_steps)):
                _check_type(value, int, f"{where}.{key}")
            # A team keeps its robots: later episodes draw new starts and targets for the
            # capabilities of the first (a robot node's capability is fixed when it starts).
            first = generate_continuous(n, m, seed=seed, max_steps=max_steps, world=world)
            caps = [r.capability for r in first.robots]
            rest = (generate_continuous(n, m, seed=seed + k, max_steps=max_steps, capabilities=caps, world=world) for k in range(1, episodes))
            return (first, *rest)
    except ScenarioError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    _fail(where, f"expected a scenario file name, a list of them, or a mapping, got {raw!r}")


def _check_same_team(scenarios: tuple[Scenario, ...], files: list[str], where: str) -> None:
    first = [(r.name, r.capability) for r in scenarios[0].robots]
    for scenario, name in zip(scenarios[1:], files[1:]):
        if [(r.name, r.capability) for r in scenario.robots] != first:
            _fail(where, f"{name} has other robots (names or capabilities) than {files[0]}; one team plays all episodes")


def _links(raw: Any, where: str) -> dict:
    """`links: {drop: 0.1, delay_ticks: 2, seed: 0}`: loss and delay injected into every
    node's receive path (sim_node/links.py), as their link_* parameters."""
    from sim_node.links import PARAMETERS, problem
    from sim_node.topics import RELIABILITY

    if not isinstance(raw, dict):
        _fail(where, f"expected a mapping like {{drop: 0.1, delay_ticks: 2}}, got {raw!r}")
    out = {}
    for key, value in raw.items():
        if key not in _LINK_KEYS:
            _fail(f"{where}.{key}", f"unknown key (allowed: {', '.join(_LINK_KEYS)})")
        name = _LINK_KEYS[key]
        if key == "pose":
            if value not in RELIABILITY:
                _fail(f"{where}.pose", f"expected reliable or best_effort, got {value!r}")
            out[name] = value
            continue
        kind = type(PARAMETERS[name][0])
        value = _check_type(value, kind, f"{where}.{key}")
        wrong = problem(name, value)
        if wrong:
            _fail(f"{where}.{key}", f"{wrong}, got {value!r}")
        out[name] = value
    return out


def _with_python_path(dirs: tuple[str, ...]) -> None:
    for d in dirs:
        if d not in sys.path:
            sys.path.append(d)


def _composition(raw: Any, where: str) -> int:
    if not isinstance(raw, dict):
        _fail(where, f"expected a mapping like {{robots_per_process: 10}}, got {raw!r}")
    for key in raw:
        if key != "robots_per_process":
            _fail(f"{where}.{key}", "unknown key (allowed: robots_per_process)")
    k = _check_type(raw.get("robots_per_process", 1), int, f"{where}.robots_per_process")
    if k < 1:
        _fail(f"{where}.robots_per_process", f"must be at least 1, got {k}")
    return k


def parse(data: Any, source: str = "team config", relative_to: Path = Path(".")) -> TeamConfig:
    if not isinstance(data, dict):
        _fail(source, "expected a mapping at the top level")
    for key in data:
        if key not in _TOP_KEYS:
            _fail(f"{source}: {key}", f"unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
    if "scenario" not in data:
        _fail(source, "missing key 'scenario'")
    episodes = _check_type(data.get("episodes", 1), int, f"{source}: episodes")
    if episodes < 1:
        _fail(f"{source}: episodes", f"must be at least 1, got {episodes}")

    stepping = data.get("stepping", {}) or {}
    if not isinstance(stepping, dict):
        _fail(f"{source}: stepping", f"expected a mapping, got {stepping!r}")
    mode = stepping.get("mode", "lockstep")
    allowed_step = {"lockstep": {"mode", "deadline_s"}, "realtime": {"mode", "rate_hz"}}
    if mode not in allowed_step:
        _fail(f"{source}: stepping.mode", f"expected lockstep or realtime, got {mode!r}")
    for key in stepping:
        if key not in allowed_step[mode]:
            _fail(f"{source}: stepping.{key}", f"unknown key for {mode} (allowed: {', '.join(sorted(allowed_step[mode]))})")
    deadline = _check_type(stepping.get("deadline_s", 1.0), float, f"{source}: stepping.deadline_s")
    rate = _check_type(stepping.get("rate_hz", 10.0), float, f"{source}: stepping.rate_hz")
    for key, value in (("deadline_s", deadline), ("rate_hz", rate)):
        if not value > 0:
            _fail(f"{source}: stepping.{key}", f"must be positive, got {value:g}")

    link_values = _links(data.get("links", {}) or {}, f"{source}: links")
    per_process = _composition(data.get("composition", {}) or {}, f"{source}: composition")
    python_path = tuple(dict.fromkeys([str(Path.cwd()), str(relative_to.resolve())]))
    _with_python_path(python_path)
    scenarios = _scenarios(data["scenario"], episodes, f"{source}: scenario", relative_to)
    default_raw = data.get("default", {}) or {}
    default_policy = _policy_name(default_raw, DEFAULT_POLICY, f"{source}: default")
    default_values = _robot_values(default_raw, default_policy, f"{source}: default", relative_to)
    overrides = data.get("robots", {}) or {}
    if not isinstance(overrides, dict):
        _fail(f"{source}: robots", f"expected a mapping from robot name to settings, got {overrides!r}")
    names = scenarios[0].robot_names
    for name in overrides:
        if name not in names:
            _fail(f"{source}: robots.{name}", f"no robot of that name in the scenario (robots: {', '.join(names)})")
    robots = {}
    for n in names:
        where = f"{source}: robots.{n}"
        policy = _policy_name(overrides.get(n), default_policy, where)
        own = _robot_values(overrides[n], policy, where, relative_to) if n in overrides else {}
        known = robot_options(policy)
        inherited = {k: v for k, v in default_values.items() if k in known}  # a user policy's own stay with it
        robots[n] = RobotConfig(policy, {**link_values, **inherited, **own})
    config = TeamConfig(scenarios, mode, deadline, rate, robots, source, python_path, link_values, per_process)
    _check_policies_build(config)
    return config


def _check_policies_build(config: TeamConfig) -> None:
    """Build every distinct policy once: a checkpoint that is not one, or a user's class
    that fails to build, is an error now rather than in five robot processes later."""
    seen = set()
    for name, rc in config.robots.items():
        if rc.key() in seen:
            continue
        seen.add(rc.key())
        try:
            policy = make_policy(rc.policy, rc.options())
            for team in sorted({(len(s.robots), len(s.targets)) for s in config.scenarios}):
                check_plays(policy, config.scenario.world, team=team)
        except AffordError as exc:
            raise ConfigError(f"{config.source}: robots.{name}: {exc}") from None


def load_team(path: str | Path) -> TeamConfig:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read team config ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML{at}") from None
    return parse(data, source=str(path), relative_to=path.parent)


def in_process_policy(scenario: Scenario, planner: str | None = None, team: str | Path | None = None, values=None):
    """The policy that plays `scenario` in-process: a team config's policies per robot
    (`team`), or one policy for every robot (`planner` with option `values`)."""
    if team:
        return load_team(team).team_policy(scenario.robot_names)
    return make_policy(planner or DEFAULT_POLICY, values or {})
