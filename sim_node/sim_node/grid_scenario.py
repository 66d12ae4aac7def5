"""Validation of grid scenarios (world "grid"), for world_kinds.Grid.check.

The grid object is either {"width": W, "height": H, "obstacles": [[x, y], ...]} or
{"map_file": "x.map"} (a MovingAI map, relative to the scenario file), each optionally
with "exclusive_cells": true (robots may not share a cell). Positions are integer cells
inside the grid, on free cells; several targets may share a cell (rewards.visitors
says who can complete each); every target must be reachable by a robot that can
complete it. One ScenarioError (or MapError) per problem.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .errors import MapError, ScenarioError
from .grid import GridMap, from_obstacles, load_movingai
from .rewards import visitors


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
        raise ScenarioError(f"{where}: expected an integer cell coordinate, got {value!r}")
    return int(value)


def _grid_map(raw: Any, source: str, base_dir) -> tuple[dict, GridMap]:
    where = f"{source}: grid"
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: expected an object, got {type(raw).__name__}")
    allowed = {"width", "height", "obstacles", "map_file", "exclusive_cells"}
    unknown = set(raw) - allowed
    if unknown:
        raise ScenarioError(f"{where}: unknown key {sorted(unknown)[0]!r} (allowed: {', '.join(sorted(allowed))})")
    exclusive = raw.get("exclusive_cells", False)
    if not isinstance(exclusive, bool):
        raise ScenarioError(f"{where}.exclusive_cells: expected true or false, got {exclusive!r}")
    if "map_file" in raw:
        extra = set(raw) & {"width", "height", "obstacles"}
        if extra:
            raise ScenarioError(f"{where}: give either map_file or width/height/obstacles, not both ({sorted(extra)[0]})")
        name = raw["map_file"]
        if not isinstance(name, str) or not name:
            raise ScenarioError(f"{where}.map_file: expected a file name, got {name!r}")
        path = Path(name)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        path = path.resolve()
        grid = load_movingai(path)
        return {"map_file": str(path), **({"exclusive_cells": True} if exclusive else {})}, grid
    for key in ("width", "height"):
        if key not in raw:
            raise ScenarioError(f"{where}: missing key {key!r} (or give map_file)")
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ScenarioError(f"{where}.{key}: expected a positive integer, got {v!r}")
    w, h = raw["width"], raw["height"]
    obstacles = raw.get("obstacles", [])
    if not isinstance(obstacles, list):
        raise ScenarioError(f"{where}.obstacles: expected a list of [x, y] cells")
    cells = []
    for k, cell in enumerate(obstacles):
        at = f"{where}.obstacles[{k}]"
        if not isinstance(cell, list) or len(cell) != 2:
            raise ScenarioError(f"{at}: expected [x, y], got {cell!r}")
        x, y = _int(cell[0], f"{at}[0]"), _int(cell[1], f"{at}[1]")
        if not (0 <= x < w and 0 <= y < h):
            raise ScenarioError(f"{at}: cell ({x}, {y}) is outside the {w} x {h} grid")
        cells.append((x, y))
    grid = from_obstacles(w, h, cells, source=f"{source} grid")
    out = {"width": w, "height": h, "obstacles": [list(c) for c in cells]}
    if exclusive:
        out["exclusive_cells"] = True
    return out, grid


def _cell(entry, grid: GridMap, where: str, what: str) -> tuple[int, int]:
    x, y = _int(entry.x, f"{where}.x"), _int(entry.y, f"{where}.y")
    if not grid.inside(x, y):
        raise ScenarioError(f"{where}: cell ({x}, {y}) is outside the {grid.width} x {grid.height} grid")
    if not grid.free(x, y):
        raise ScenarioError(f"{where}: {what} on blocked cell ({x}, {y})")
    return x, y


def check_grid(data, robots, targets, source: str, base_dir) -> tuple[dict, GridMap]:
    """Validate the grid-specific parts of a scenario (its grid object `data`, the robots'
    and targets' specs); returns (grid object, GridMap)."""
    try:
        grid_obj, grid = _grid_map(data, source, base_dir)
    except MapError as exc:
        raise MapError(f"{source}: grid.map_file: {exc}") from None
    r_cells = [_cell(r, grid, f"{source}: robots[{i}]", "robot") for i, r in enumerate(robots)]
    t_cells = [_cell(t, grid, f"{source}: targets[{j}]", "target") for j, t in enumerate(targets)]
    if grid_obj.get("exclusive_cells"):
        taken: dict[tuple[int, int], int] = {}
        for i, c in enumerate(r_cells):
            if c in taken:
                raise ScenarioError(
                    f"{source}: robots[{i}]: cell {c} already holds robots[{taken[c]}] (exclusive_cells forbids sharing)"
                )
            taken[c] = i
    label = grid.components()
    w = grid.width
    r_label = np.array([label[y * w + x] for x, y in r_cells])
    can = visitors(robots, targets).numpy()  # [N, M]: affords it, and no lower-index target of its cell
    for j, ((x, y), t) in enumerate(zip(t_cells, targets)):
        able = can[:, j]
        if not (able & (r_label == label[y * w + x])).any():
            raise ScenarioError(
                f"{source}: targets[{j}]: cell ({x}, {y}) cannot be reached by any robot that can afford it"
                f" (requirement {t.requirement}; capable robots: {int(able.sum())})"
            )
    return grid_obj, grid
