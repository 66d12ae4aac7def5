"""Scenarios: the paper's random instances, and the JSON file format (a contract).

A scenario fixes one episode: the robots (name, start, capability b_i), the targets
(position, requirement a_j) and the step limit. Generation follows Section 5 of the
paper: capabilities b_i ~ U(0.3, 1.0); requirements "from a similar distribution"
constrained so that a feasible allocation exists. We read that as U(0.3, 1.0)
conditioned on a_j <= max_i b_i, i.e. a_j ~ U(0.3, max_i b_i), so every target is
affordable by at least the most capable robot and nothing else is constrained.
Positions: robots U(-1, 1)^2; targets 0.95 * U(-1, 1)^2 in the `continuous` world (inside
its clamped arena, off the walls) and U(-1, 1)^2 in the `mpe` world, as PettingZoo's
simple_spread draws landmarks.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .dynamics import ARENA
from .errors import ScenarioError
from .world_kinds import KINDS, WORLDS

CAPABILITY_RANGE = (0.3, 1.0)
DEFAULT_MAX_STEPS = 200
ROBOT_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")  # a ROS name token: a robot's namespace
_DECIMALS = 4  # generated files are for people to read and edit


@dataclass(frozen=True)
class RobotSpec:
    name: str
    x: float
    y: float
    capability: float


@dataclass(frozen=True)
class TargetSpec:
    x: float
    y: float
    requirement: float


@dataclass(frozen=True)
class Scenario:
    world: str
    robots: tuple[RobotSpec, ...]
    targets: tuple[TargetSpec, ...]
    max_steps: int = DEFAULT_MAX_STEPS
    seed: int | None = None
    grid: dict[str, Any] | None = field(default=None)  # the world's own data (world_kinds: data_key)
    grid_map: Any = field(default=None, compare=False, repr=False)  # its parsed form (grid.GridMap)

    @property
    def robot_names(self) -> list[str]:
        return [r.name for r in self.robots]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"world": self.world}
        key = KINDS[self.world].data_key
        if key is not None:
            out[key] = self.grid
        cell = int if KINDS[self.world].integer_positions else float
        out["robots"] = [
            {"name": r.name, "x": cell(r.x), "y": cell(r.y), "capability": r.capability} for r in self.robots
        ]
        out["targets"] = [{"x": cell(t.x), "y": cell(t.y), "requirement": t.requirement} for t in self.targets]
        out["max_steps"] = self.max_steps
        out["seed"] = self.seed
        return out


# --------------------------------------------------------------------------- sampling


TARGET_SPREAD = {"continuous": 0.95, "mpe": 1.0}  # targets from spread * U(-1, 1)^2


def sample_continuous(
    batch: int,
    n_robots: int,
    n_targets: int,
    generator: torch.Generator,
    capabilities: torch.Tensor | None = None,
    world: str = "continuous",
):
    """Draw `batch` random continuous instances as tensors (the one sampling rule).

    Returns positions [B, N, 2], capabilities [B, N], target positions [B, M, 2] and
    requirements [B, M], all float32. Training samples batches with this directly.
    `capabilities` [N] fixes the team (new starts and targets for the same robots).
    `world` is continuous or mpe (they differ in the targets' spread, TARGET_SPREAD).
    """
    if world not in TARGET_SPREAD:
        raise ScenarioError(f"world: generated scenarios are {' or '.join(TARGET_SPREAD)}, got {world!r}")
    if n_robots < 1 or n_targets < 1:
        raise ScenarioError(f"need at least one robot and one target, got {n_robots} and {n_targets}")
    lo, hi = CAPABILITY_RANGE
    pos = (torch.rand(batch, n_robots, 2, generator=generator) * 2 - 1) * ARENA
    cap = lo + (hi - lo) * torch.rand(batch, n_robots, generator=generator)
    if capabilities is not None:
        if capabilities.shape != (n_robots,):
            raise ScenarioError(f"capabilities: expected {n_robots} values, got {tuple(capabilities.shape)}")
        cap = capabilities.to(torch.float32).expand(batch, n_robots).clone()
    tpos = (torch.rand(batch, n_targets, 2, generator=generator) * 2 - 1) * (TARGET_SPREAD[world] * ARENA)
    top = cap.max(dim=1, keepdim=True).values
    req = lo + (top - lo) * torch.rand(batch, n_targets, generator=generator)
    return pos, cap, tpos, torch.minimum(req, top)


def generate_continuous(
    n_robots: int = 5,
    n_targets: int = 5,
    seed: int = 0,
    max_steps: int = DEFAULT_MAX_STEPS,
    capabilities: list[float] | None = None,
    world: str = "continuous",
) -> Scenario:
    """One seeded continuous scenario, values rounded for a readable file.

    With `capabilities` the robots keep those (a team playing a new episode)."""
    if max_steps < 1:
        raise ScenarioError(f"max_steps must be at least 1, got {max_steps}")
    gen = torch.Generator().manual_seed(int(seed))
    fixed = None if capabilities is None else torch.tensor(capabilities, dtype=torch.float64)
    pos, cap, tpos, req = (t[0].tolist() for t in sample_continuous(1, n_robots, n_targets, gen, fixed, world))
    q = 10**_DECIMALS
    caps = list(capabilities) if capabilities is not None else [round(c, _DECIMALS) for c in cap]
    top = max(caps)
    robots = tuple(
        RobotSpec(f"robot_{i}", round(p[0], _DECIMALS), round(p[1], _DECIMALS), caps[i])
        for i, p in enumerate(pos)
    )
    # Round requirements down so rounding can never make a target unaffordable.
    targets = tuple(
        TargetSpec(round(p[0], _DECIMALS), round(p[1], _DECIMALS), min(math.floor(a * q) / q, top))
        for p, a in zip(tpos, req)
    )
    return validate(
        Scenario(world, robots, targets, max_steps=max_steps, seed=int(seed)).to_dict(),
        source=f"generated scenario (seed {seed})",
    )


# --------------------------------------------------------------------------- validation


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{where}: must be finite, got {value!r}")
    return float(value)


def _keys(obj: Any, where: str, required: set[str], optional: set[str] = frozenset()) -> dict:
    if not isinstance(obj, dict):
        raise ScenarioError(f"{where}: expected an object, got {type(obj).__name__}")
    unknown = set(obj) - required - set(optional)
    if unknown:
        raise ScenarioError(
            f"{where}: unknown key {sorted(unknown)[0]!r} (allowed: {', '.join(sorted(required | set(optional)))})"
        )
    missing = required - set(obj)
    if missing:
        raise ScenarioError(f"{where}: missing key {sorted(missing)[0]!r}")
    return obj


def validate(data: Any, source: str = "scenario", base_dir: str | Path | None = None) -> Scenario:
    """Check a parsed scenario object and build a Scenario; errors name the field.

    base_dir: where a grid's relative map_file is looked up (the scenario file's folder).
    What differs between worlds is checked by the world's kind (world_kinds)."""
    data_keys = {k.data_key for k in KINDS.values() if k.data_key}
    obj = _keys(data, source, {"world", "robots", "targets"}, {"max_steps", "seed", *data_keys})
    world = obj["world"]
    if world not in WORLDS:
        raise ScenarioError(f"{source}: world: expected one of {', '.join(WORLDS)}, got {world!r}")
    kind = KINDS[world]
    if kind.data_key and kind.data_key not in obj:
        raise ScenarioError(f"{source}: {kind.data_key}: missing (a {world} world needs its {kind.data_key} object)")
    for key in data_keys - {kind.data_key}:
        if key in obj:
            owner = next(k.name for k in KINDS.values() if k.data_key == key)
            raise ScenarioError(f"{source}: {key}: only allowed when world is {owner!r}")

    robots_raw = obj["robots"]
    if not isinstance(robots_raw, list) or not robots_raw:
        raise ScenarioError(f"{source}: robots: expected a non-empty list")
    robots = []
    for i, r in enumerate(robots_raw):
        where = f"{source}: robots[{i}]"
        _keys(r, where, {"name", "x", "y", "capability"})
        name = r["name"]
        if not isinstance(name, str) or not ROBOT_NAME.match(name):
            raise ScenarioError(f"{where}.name: expected a ROS name token like 'robot_0', got {name!r}")
        x, y = _number(r["x"], f"{where}.x"), _number(r["y"], f"{where}.y")
        cap = _number(r["capability"], f"{where}.capability")
        if cap < 0:
            raise ScenarioError(f"{where}.capability: must be >= 0, got {cap}")
        robots.append(RobotSpec(name, x, y, cap))
    names = [r.name for r in robots]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise ScenarioError(f"{source}: robots: name {dup!r} is used twice")

    targets_raw = obj["targets"]
    if not isinstance(targets_raw, list) or not targets_raw:
        raise ScenarioError(f"{source}: targets: expected a non-empty list")
    top = max(r.capability for r in robots)
    targets = []
    for j, t in enumerate(targets_raw):
        where = f"{source}: targets[{j}]"
        _keys(t, where, {"x", "y", "requirement"})
        x, y = _number(t["x"], f"{where}.x"), _number(t["y"], f"{where}.y")
        req = _number(t["requirement"], f"{where}.requirement")
        if req <= 0:
            raise ScenarioError(f"{where}.requirement: must be > 0 (capability ratios divide by it), got {req}")
        # Compare as the world does (float32), so a file that validates is feasible there.
        if torch.tensor(req, dtype=torch.float32) > torch.tensor(top, dtype=torch.float32):
            raise ScenarioError(
                f"{where}.requirement: {req} exceeds every robot's capability (max {top}); "
                "no robot can afford this target"
            )
        targets.append(TargetSpec(x, y, req))

    _check_visitable(robots, targets, source)

    max_steps = obj.get("max_steps", DEFAULT_MAX_STEPS)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ScenarioError(f"{source}: max_steps: expected a positive integer, got {max_steps!r}")
    seed = obj.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ScenarioError(f"{source}: seed: expected an integer or null, got {seed!r}")
    extra, parsed = kind.check(obj.get(kind.data_key), robots, targets, source, base_dir)
    return Scenario(world, tuple(robots), tuple(targets), max_steps=max_steps, seed=seed, grid=extra, grid_map=parsed)


def _check_visitable(robots, targets, source: str) -> None:
    """Targets at one position are visited lowest index first by a robot that affords
    several: one that every robot affording it would leave to a lower-index one can never
    be visited (list the more demanding target first)."""
    from .rewards import visitors

    able = visitors(robots, targets).any(0)
    for j in (~able).nonzero().flatten().tolist():
        t = targets[j]
        lower = [k for k, o in enumerate(targets[:j]) if (o.x, o.y) == (t.x, t.y)]
        raise ScenarioError(
            f"{source}: targets[{j}]: can never be visited: every robot that affords it also affords"
            f" {' or '.join(f'targets[{k}]' for k in lower)} at the same position, and the visit rule looks at the lower"
            f" index first (list the more demanding target first)"
        )


def load(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file ({exc.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    return validate(data, source=str(path), base_dir=path.parent)


def save(scenario: Scenario, path: str | Path) -> None:
    Path(path).write_text(json.dumps(scenario.to_dict(), indent=2) + "\n")
