"""Team configs (a contract): which scenario, how to step, and each robot's policy.

    scenario: demo_scenario.json            # relative to this YAML, or generated:
    # scenario: {world: continuous, robots: 5, targets: 5, seed: 3}
    stepping: {mode: lockstep, deadline_s: 1.0}   # or {mode: realtime, rate_hz: 10}
    episodes: 1
    default: {policy: affordance}
    robots:
      robot_3: {policy: greedy}

With a scenario file every episode replays it; a generated scenario uses seed, seed + 1, ...
for successive episodes, keeping the first episode's robot capabilities (the robots are the
same nodes throughout). Several files can be listed, one per episode, if their robots agree. Every error names the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from policies.affordance import DELTA, RHO
from policies.registry import PolicyOptions, check_policy_name
from sim_node.errors import ConfigError, ScenarioError
from sim_node.scenario import DEFAULT_MAX_STEPS, Scenario, generate_continuous, load

ROBOT_KEYS = {"policy": str, "checkpoint": str, "rho": float, "delta": float, "stale_ticks": int, "teammate_wait_s": float}
# Planner settings (cbba, sga: score, lam, bundle_limit; cbba: comm_range; exact: time_limit).
ROBOT_KEYS.update({"score": str, "lam": float, "bundle_limit": int, "comm_range": float, "time_limit": float})
_GENERATED_KEYS = {"world", "robots", "targets", "seed", "max_steps"}


@dataclass(frozen=True)
class RobotConfig:
    policy: str = "affordance"
    checkpoint: str = ""
    rho: float = RHO
    delta: float = DELTA
    stale_ticks: int = 3
    teammate_wait_s: float = 0.3
    score: str = "tdr"
    lam: float = 0.95
    bundle_limit: int = 0
    comm_range: float = 0.0
    time_limit: float = 10.0

    def options(self) -> PolicyOptions:
        return PolicyOptions(
            rho=self.rho, delta=self.delta, checkpoint=self.checkpoint, score=self.score, lam=self.lam,
            bundle_limit=self.bundle_limit, comm_range=self.comm_range, time_limit=self.time_limit,
        )  # fmt: skip


@dataclass(frozen=True)
class TeamConfig:
    scenarios: tuple[Scenario, ...]  # one per episode
    stepping: str = "lockstep"
    deadline_s: float = 1.0
    rate_hz: float = 10.0
    robots: dict[str, RobotConfig] = field(default_factory=dict)  # every scenario robot
    source: str = "team config"

    @property
    def scenario(self) -> Scenario:
        return self.scenarios[0]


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


def _robot_config(raw: Any, base: RobotConfig, where: str, relative_to: Path) -> RobotConfig:
    if not isinstance(raw, dict):
        _fail(where, f"expected a mapping of robot settings, got {raw!r}")
    values = {}
    for key, value in raw.items():
        if key not in ROBOT_KEYS:
            _fail(f"{where}.{key}", f"unknown key (allowed: {', '.join(ROBOT_KEYS)})")
        values[key] = _check_type(value, ROBOT_KEYS[key], f"{where}.{key}")
    if "policy" in values:
        try:
            check_policy_name(values["policy"])
        except ConfigError as exc:
            _fail(f"{where}.policy", str(exc))
    for key in ("rho", "delta", "teammate_wait_s", "time_limit"):
        if key in values and values[key] <= 0:
            _fail(f"{where}.{key}", f"must be positive, got {values[key]}")
    if values.get("score", "tdr") not in ("tdr", "time"):
        _fail(f"{where}.score", f"expected tdr or time, got {values['score']!r}")
    if not 0.0 < values.get("lam", 0.5) < 1.0:
        _fail(f"{where}.lam", f"expected a discount in (0, 1), got {values['lam']}")
    for key in ("bundle_limit", "comm_range"):
        if values.get(key, 0) < 0:
            _fail(f"{where}.{key}", f"must be >= 0, got {values[key]}")
    if values.get("checkpoint"):
        values["checkpoint"] = str((relative_to / values["checkpoint"]).resolve())
    return replace(base, **values)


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
            if world != "continuous":
                _fail(f"{where}.world", f"generated scenarios support 'continuous', got {world!r}")
            n, m = raw.get("robots", 5), raw.get("targets", 5)
            seed, max_steps = raw.get("seed", 0), raw.get("max_steps", DEFAULT_MAX_STEPS)
            for key, value in (("robots", n), ("targets", m), ("seed", seed), ("max_steps", max_steps)):
                _check_type(value, int, f"{where}.{key}")
            # A team keeps its robots: later episodes draw new starts and targets for the
            # capabilities of the first (a robot node's capability is fixed when it starts).
            first = generate_continuous(n, m, seed=seed, max_steps=max_steps)
            caps = [r.capability for r in first.robots]
            rest = (generate_continuous(n, m, seed=seed + k, max_steps=max_steps, capabilities=caps) for k in range(1, episodes))
            return (first, *rest)
    except ScenarioError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    _fail(where, f"expected a scenario file name, a list of them, or a mapping, got {raw!r}")


def _check_same_team(scenarios: tuple[Scenario, ...], files: list[str], where: str) -> None:
    first = [(r.name, r.capability) for r in scenarios[0].robots]
    for scenario, name in zip(scenarios[1:], files[1:]):
        if [(r.name, r.capability) for r in scenario.robots] != first:
            _fail(where, f"{name} has other robots (names or capabilities) than {files[0]}; one team plays all episodes")


def parse(data: Any, source: str = "team config", relative_to: Path = Path(".")) -> TeamConfig:
    if not isinstance(data, dict):
        _fail(source, "expected a mapping at the top level")
    allowed = {"scenario", "stepping", "episodes", "default", "robots"}
    for key in data:
        if key not in allowed:
            _fail(f"{source}: {key}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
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
    if deadline <= 0 or rate <= 0:
        _fail(f"{source}: stepping", "deadline_s and rate_hz must be positive")

    scenarios = _scenarios(data["scenario"], episodes, f"{source}: scenario", relative_to)
    base = _robot_config(data.get("default", {}) or {}, RobotConfig(), f"{source}: default", relative_to)
    overrides = data.get("robots", {}) or {}
    if not isinstance(overrides, dict):
        _fail(f"{source}: robots", f"expected a mapping from robot name to settings, got {overrides!r}")
    names = scenarios[0].robot_names
    for name in overrides:
        if name not in names:
            _fail(f"{source}: robots.{name}", f"no robot of that name in the scenario (robots: {', '.join(names)})")
    robots = {
        n: _robot_config(overrides[n], base, f"{source}: robots.{n}", relative_to) if n in overrides else base
        for n in names
    }
    return TeamConfig(scenarios, mode, deadline, rate, robots, source)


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
