"""Seeded grid scenarios with the five target patterns of the paper's Figure 6.

The grid is empty, has a fraction of random obstacles, or is a MovingAI map. Robots and
targets are placed only in the largest connected free region, on distinct cells, so
every target is reachable by every robot; capabilities are U(0.3, 1.0) and requirements
U(0.3, max_i b_i) as in the continuous world, so every target is affordable by the most
capable robot. Target cells by pattern (weights over the free cells, sampled without
replacement, no loop over cells):

- uniform:   every free cell alike;
- clustered: around k = max(2, round(sqrt(M) / 1.5)) random centres, Gaussian weights of
             width max(1.5, min(W, H) / 12);
- quadrant:  in the four quadrants;
- perimeter: in the band of the outer max(1, min(W, H) // 16) rows and columns;
- corridor:  in a band of max(1, min(W, H) // 10) rows (or columns, by the seed) through
             the middle of the grid;
  either band widens by a row at a time until it holds twice as many free cells as targets.

The paper: "within the clustered and quadrant configurations, targets with requirements
beyond a specific threshold could be bundled together ... or randomly placed". With
bundle (the default) targets whose requirement is in the top third of the requirement
range [0.3, max_i b_i] go to one cluster (clustered) or one quadrant (quadrant), the others elsewhere; with
bundle=False every target picks its cluster or quadrant at random. Robots are uniform.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .choices import GRID_PATTERNS as PATTERNS
from .errors import ScenarioError
from .grid import GridMap, from_obstacles, load_movingai
from .scenario import CAPABILITY_RANGE, DEFAULT_MAX_STEPS, Scenario, validate

BUNDLE_FRACTION = 1.0 / 3.0  # the top third of the requirement range is "high"
_DECIMALS = 4


def random_obstacles(width: int, height: int, fraction: float, rng: np.random.Generator) -> GridMap:
    if not 0.0 <= fraction < 1.0:
        raise ScenarioError(f"obstacles: expected a fraction in [0, 1), got {fraction}")
    blocked = np.zeros(width * height, dtype=bool)
    blocked[rng.choice(width * height, size=int(round(fraction * width * height)), replace=False)] = True
    return GridMap(blocked.reshape(height, width), "random obstacles")


def largest_region(grid: GridMap) -> np.ndarray:
    """Mask [H * W] of the largest connected free region."""
    label = grid.components()
    counts = np.bincount(label[label >= 0])
    if len(counts) == 0:
        raise ScenarioError(f"{grid.source}: the grid has no free cell")
    return label == counts.argmax()


def _sample(weights: np.ndarray, k: int, rng: np.random.Generator, what: str) -> np.ndarray:
    if int((weights > 0).sum()) < k:
        raise ScenarioError(f"not enough free cells for {k} {what} (only {int((weights > 0).sum())})")
    return rng.choice(len(weights), size=k, replace=False, p=weights / weights.sum())


def _group_of(requirements: np.ndarray, top: float, groups: int, bundle: bool, rng: np.random.Generator) -> np.ndarray:
    """The cluster / quadrant of each target: high-requirement ones share group 0 when
    bundled, the rest spread over the others (all groups if there are only high ones)."""
    if not bundle:
        return rng.integers(0, groups, size=len(requirements))
    lo, hi = CAPABILITY_RANGE[0], top  # requirements are drawn from U(lo, top)
    high = requirements >= hi - BUNDLE_FRACTION * (hi - lo) if hi > lo else np.zeros(len(requirements), bool)
    rest = rng.integers(1, groups, size=len(requirements)) if groups > 1 else np.zeros(len(requirements), int)
    return np.where(high, 0, rest)


def target_cells(
    pattern: str,
    grid: GridMap,
    region: np.ndarray,
    requirements: np.ndarray,
    rng: np.random.Generator,
    bundle: bool,
    top: float,
) -> np.ndarray:
    """Cell indices (y * W + x) of the targets, distinct, inside `region`; `top` is the
    largest capability (requirements are drawn up to it)."""
    h, w = grid.height, grid.width
    ys, xs = np.divmod(np.arange(h * w), w)
    m = len(requirements)
    base = region.astype(np.float64)
    if pattern == "uniform":
        return _sample(base, m, rng, "targets")
    if pattern == "perimeter":
        band = max(1, min(w, h) // 16)
        while True:  # widen the band until it holds twice the targets (a few rounds)
            edge = (xs < band) | (xs >= w - band) | (ys < band) | (ys >= h - band)
            if (base * edge).sum() >= 2 * m or band >= min(w, h):
                return _sample(base * edge, m, rng, "targets on the perimeter")
            band += 1
    if pattern == "corridor":
        band = max(1, min(w, h) // 10)
        rows = rng.random() < 0.5
        coord, size = (ys, h) if rows else (xs, w)
        while True:
            start = (size - band) // 2
            inside = (coord >= start) & (coord < start + band)
            if (base * inside).sum() >= 2 * m or band >= size:
                return _sample(base * inside, m, rng, "targets in the corridor")
            band += 1
    if pattern in ("clustered", "quadrant"):
        if pattern == "clustered":
            k = max(2, round(math.sqrt(m) / 1.5))
            centres = _sample(base, k, rng, "cluster centres")
            cy, cx = np.divmod(centres, w)
            width = max(1.5, min(w, h) / 12.0)
            d2 = (xs[None, :] - cx[:, None]) ** 2 + (ys[None, :] - cy[:, None]) ** 2
            masks = np.exp(-d2 / (2 * width**2)) * base[None, :]
        else:
            k = 4
            qx, qy = xs >= w // 2, ys >= h // 2
            masks = np.stack([(qx == bool(a)) & (qy == bool(b)) for a, b in ((0, 0), (1, 0), (0, 1), (1, 1))]) * base
            order = rng.permutation(k)  # which quadrant gets the bundle
            masks = masks[order]
        group = _group_of(requirements, top, k, bundle, rng)
        chosen = np.zeros(h * w, dtype=bool)
        cells = np.empty(m, dtype=np.int64)
        for g in range(k):  # a few groups, not cells
            members = np.nonzero(group == g)[0]
            if len(members) == 0:
                continue
            weights = masks[g] * ~chosen
            if int((weights > 0).sum()) < len(members):
                weights = base * ~chosen  # a tiny group region: spill over the free cells
            picked = _sample(weights, len(members), rng, f"targets of {pattern} group {g}")
            cells[members] = picked
            chosen[picked] = True
        return cells
    raise ScenarioError(f"unknown pattern {pattern!r}; patterns: {', '.join(PATTERNS)}")


def generate_grid(
    pattern: str = "uniform",
    n_robots: int = 5,
    n_targets: int = 5,
    width: int = 32,
    height: int = 32,
    obstacles: float = 0.0,
    map_file: str | Path | None = None,
    seed: int = 0,
    max_steps: int = DEFAULT_MAX_STEPS,
    bundle: bool = True,
    exclusive_cells: bool = False,
    grid: GridMap | None = None,
) -> Scenario:
    """One seeded grid scenario. With map_file the map's size replaces width/height; a
    given `grid` (a benchmark's one map for many scenarios) replaces both."""
    if pattern not in PATTERNS:
        raise ScenarioError(f"unknown pattern {pattern!r}; patterns: {', '.join(PATTERNS)}")
    if n_robots < 1 or n_targets < 1:
        raise ScenarioError(f"need at least one robot and one target, got {n_robots} and {n_targets}")
    if max_steps < 1:
        raise ScenarioError(f"max_steps must be at least 1, got {max_steps}")
    rng = np.random.default_rng(int(seed))
    if grid is not None:
        grid_obj: dict = {"width": grid.width, "height": grid.height, "obstacles": grid.obstacles()}
    elif map_file is not None:
        grid = load_movingai(map_file)
        grid_obj: dict = {"map_file": str(Path(map_file).resolve())}
    else:
        if width < 1 or height < 1:
            raise ScenarioError(f"size: expected positive width and height, got {width} x {height}")
        grid = random_obstacles(width, height, obstacles, rng) if obstacles > 0 else from_obstacles(width, height, [])
        grid_obj = {"width": width, "height": height, "obstacles": grid.obstacles()}
    if exclusive_cells:
        grid_obj["exclusive_cells"] = True
    region = largest_region(grid)
    lo, hi = CAPABILITY_RANGE
    caps = np.round(lo + (hi - lo) * rng.random(n_robots), _DECIMALS)
    top = caps.max()
    q = 10**_DECIMALS
    reqs = np.minimum(np.floor((lo + (top - lo) * rng.random(n_targets)) * q) / q, top)
    t_cells = target_cells(pattern, grid, region, reqs, rng, bundle, float(top))
    free_for_robots = region.astype(np.float64)
    free_for_robots[t_cells] = 0.0
    r_cells = _sample(free_for_robots, n_robots, rng, "robots")
    w = grid.width
    data = {
        "world": "grid",
        "grid": grid_obj,
        "robots": [
            {"name": f"robot_{i}", "x": int(c % w), "y": int(c // w), "capability": float(caps[i])}
            for i, c in enumerate(r_cells)
        ],
        "targets": [{"x": int(c % w), "y": int(c // w), "requirement": float(reqs[j])} for j, c in enumerate(t_cells)],
        "max_steps": int(max_steps),
        "seed": int(seed),
    }
    return validate(data, source=f"generated {pattern} grid scenario (seed {seed})")


def save_grid(scenario: Scenario, path: str | Path) -> None:
    """Save a scenario; a map_file is written relative to the scenario file's folder."""
    import json

    data = scenario.to_dict()
    grid = dict(data["grid"])
    if grid.get("map_file"):
        grid["map_file"] = os.path.relpath(grid["map_file"], Path(path).resolve().parent)
    obstacles = grid.pop("obstacles", None)
    data["grid"] = grid
    text = json.dumps(data, indent=2)
    if obstacles is not None:  # one line of cells, not four lines per cell
        head, _, tail = text.partition('"grid": {')
        text = head + '"grid": {\n    "obstacles": ' + json.dumps(obstacles) + "," + tail
    Path(path).write_text(text + "\n")
