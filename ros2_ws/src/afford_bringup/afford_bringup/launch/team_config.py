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

from afford_nodes.settings import POLICY, robot_options
from policies.options import Option, at_least_one
from policies.registry import check_plays, make_policy, options_of
from policies.team import TeamPolicy
from sim_node.errors import AffordError, ConfigError, ScenarioError
from sim_node.scenario import DEFAULT_MAX_STEPS, Scenario, generate_continuous, load
from sim_node.settings import SIM_SETTINGS

DEFAULT_POLICY = POLICY.default
_GENERATED_KEYS = {"world", "robots", "targets", "seed", "max_steps"}
ROBOTS_PER_PROCESS = Option(
    "robots_per_process", int, 1, "robot nodes composed in one container process (a team hub: afford_nodes.team_hub)",
    check=at_least_one, team="composition.robots_per_process",
)  # fmt: skip
# The team YAML's keys that are settings of the one schema, by section: episodes,
# stepping.{mode, deadline_s, rate_hz}, links.{drop, delay_ticks, seed, pose}, composition.
TEAM_OPTIONS: tuple[Option, ...] = tuple(o for o in (*SIM_SETTINGS, ROBOTS_PER_PROCESS) if o.team)
SECTIONS: dict[str, dict[str, Option]] = {}
for _o in TEAM_OPTIONS:
    _section, _, _key = _o.team.rpartition(".")
    SECTIONS.setdefault(_section, {})[_key] = _o
_TOP_KEYS = {"scenario", "default", "robots", *SECTIONS, *SECTIONS[""]} - {""}
_STEPPING_FOR = {"deadline_s": "lockstep", "rate_hz": "realtime"}  # a stepping key belongs to its mode
_SIM = {o.name: o for o in SIM_SETTINGS}


@dataclass(frozen=True)
class RobotConfig:
    policy: str = DEFAULT_POLICY
    values: dict = field(default_factory=dict)  # settings given in the file (default + own)

    def settings(self) -> dict:
        """Every setting of this robot's node, defaults filled in (its ROS parameters)."""
        return {**{name: self.values.get(name, opt.default) for name, opt in robot_options(self.policy).items()}, "policy": self.policy}

    def options(self) -> dict:
        """The values its policy takes, as given (the rest are the policy's defaults)."""
        return {o.name: self.values[o.name] for o in options_of(self.policy) if o.name in self.values}

    def key(self) -> tuple:
        return (self.policy, tuple(sorted(self.options().items())))


@dataclass(frozen=True)
class TeamConfig:
    scenarios: tuple[Scenario, ...]  # one per episode
    stepping: str = _SIM["stepping"].default
    deadline_s: float = _SIM["deadline_s"].default
    rate_hz: float = _SIM["rate_hz"].default
    robots: dict[str, RobotConfig] = field(default_factory=dict)  # every scenario robot
    source: str = "team config"
    python_path: tuple[str, ...] = ()  # where users' policy modules are looked up
    links: dict = field(default_factory=dict)  # the injected link of every node: link_drop, ...
    robots_per_process: int = ROBOTS_PER_PROCESS.default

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
            _fail(f"{where}.{key}", f"unknown key (allowed: {', '.join(known)})")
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


def _section(data: dict, name: str, source: str) -> dict:
    """The values a section of the team YAML gives (`name`: "stepping", ...; "" for the top
    level's), by option name, each checked by its Option."""
    options = SECTIONS[name]
    raw = (data.get(name) or {}) if name else {k: v for k, v in data.items() if k in options}
    where = f"{source}: {name}" if name else f"{source}:"
    if not isinstance(raw, dict):
        example = ", ".join(f"{k}: {o.default!r}" for k, o in options.items())
        _fail(where, f"expected a mapping like {{{example}}}, got {raw!r}")
    out = {}
    for key, value in raw.items():
        at = f"{where}.{key}" if name else f"{where} {key}"
        if key not in options:
            _fail(at, f"unknown key (allowed: {', '.join(options)})")
        out[options[key].name] = options[key].validate(value, at)
    return out


def _with_python_path(dirs: tuple[str, ...]) -> None:
    for d in dirs:
        if d not in sys.path:
            sys.path.append(d)


def parse(data: Any, source: str = "team config", relative_to: Path = Path(".")) -> TeamConfig:
    if not isinstance(data, dict):
        _fail(source, "expected a mapping at the top level")
    for key in data:
        if key not in _TOP_KEYS:
            _fail(f"{source}: {key}", f"unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
    if "scenario" not in data:
        _fail(source, "missing key 'scenario'")
    episodes = _section(data, "", source).get("episodes", _SIM["episodes"].default)
    stepping = _section(data, "stepping", source)
    mode = stepping.get("stepping", _SIM["stepping"].default)
    for key, belongs in _STEPPING_FOR.items():
        if _SIM[key].name in stepping and belongs != mode:
            allowed = ", ".join(k for k in SECTIONS["stepping"] if _STEPPING_FOR.get(k, mode) == mode)
            _fail(f"{source}: stepping.{key}", f"unknown key for {mode} (allowed: {allowed})")
    deadline = stepping.get("deadline_s", _SIM["deadline_s"].default)
    rate = stepping.get("rate_hz", _SIM["rate_hz"].default)
    link_values = _section(data, "links", source)
    per_process = _section(data, "composition", source).get("robots_per_process", ROBOTS_PER_PROCESS.default)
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
