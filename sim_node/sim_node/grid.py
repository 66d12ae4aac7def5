"""The grid world of the paper's Appendix E, in the same batched world core.

Cells are integers, x to the right, y down, (0, 0) the top-left cell as in MovingAI maps.
Positions stay float tensors [B, N, 2] holding whole numbers, so TeamView, Algorithm 1,
the visit rule (rewards.visit_and_reward) and every policy take grid worlds unchanged.

- GridMap: the occupancy grid (blocked [H, W] bool), loaded from a scenario's grid object
  or a MovingAI `.map` file (`.`, `G`, `S` free; `@`, `O`, `T`, `W` blocked).
- grid_graph / distance_fields: the 4-connected grid graph as a scipy sparse matrix and
  one breadth-first shortest-path field per source cell (scipy.sparse.csgraph), no Python
  loop over cells.
- GridDynamics: what ContinuousDynamics is for the continuous world, as an object that
  holds the map and caches distance fields: integrate (a command becomes the move along
  its larger component, none under 0.5; a move into a blocked cell or off the grid is no
  move), distances (shortest-path lengths, inf when unreachable) and steer (the move that
  follows the goal's distance field downhill).
A grid world is the one batched World (sim_node.world) with GridDynamics. A robot visits
a target on arrival at its cell (path distance 0 < delta in Algorithm 2's rule), so a
robot that needs L moves to reach its last target finishes at tick L, and a target under
a start cell is visited at 0.

By default robots may share cells (the paper models no collisions). With
`exclusive_cells` a move is refused when its cell is taken; see GridDynamics.integrate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, shortest_path

from .dynamics import ACTIONS
from .errors import MapError

FREE_CHARS = ".GS"
BLOCKED_CHARS = "@OTW"
# Tie-break of steer: moves in ACTIONS order (stay, +x, -x, +y, -y), first minimum wins.
_MOVES = ACTIONS.round().long()  # [5, 2] (dx, dy)


@dataclass(frozen=True, eq=False)
class GridMap:
    blocked: np.ndarray  # [H, W] bool
    source: str = "grid"

    @property
    def height(self) -> int:
        return int(self.blocked.shape[0])

    @property
    def width(self) -> int:
        return int(self.blocked.shape[1])

    def same_as(self, other: GridMap) -> bool:
        return self.blocked.shape == other.blocked.shape and bool((self.blocked == other.blocked).all())

    def inside(self, x: int, y: int) -> bool:
        return 0 <= x < self.width and 0 <= y < self.height

    def free(self, x: int, y: int) -> bool:
        return self.inside(x, y) and not bool(self.blocked[y, x])

    def obstacles(self) -> list[list[int]]:
        ys, xs = np.nonzero(self.blocked)
        return [[int(x), int(y)] for x, y in zip(xs, ys)]

    def components(self) -> np.ndarray:
        """Connected-component label per cell [H * W]; blocked cells get -1."""
        _, labels = connected_components(grid_graph(self), directed=False)
        return np.where(self.blocked.ravel(), -1, labels)


def from_obstacles(width: int, height: int, obstacles, source: str = "grid") -> GridMap:
    blocked = np.zeros((height, width), dtype=bool)
    if len(obstacles):
        xy = np.asarray(obstacles, dtype=np.int64).reshape(-1, 2)
        blocked[xy[:, 1], xy[:, 0]] = True
    return GridMap(blocked, source)


def parse_movingai(text: str, source: str = "map") -> GridMap:
    """A MovingAI `.map` text: `type octile` (optional), `height H`, `width W`, `map`, then
    H rows of W characters. Each problem is one MapError naming the file and line."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    header: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].strip() != "map":
        line = lines[k].strip()
        if line:
            key, _, value = line.partition(" ")
            if key not in ("type", "height", "width"):
                raise MapError(f"{source}: line {k + 1}: expected 'type', 'height', 'width' or 'map', got {line[:40]!r}")
            header[key] = value.strip()
        k += 1
    if k == len(lines):
        raise MapError(f"{source}: no 'map' line (a MovingAI map has a header, then 'map', then the rows)")
    size = {}
    for key in ("height", "width"):
        if key not in header:
            raise MapError(f"{source}: header has no '{key}' line")
        if not header[key].isdigit() or int(header[key]) < 1:
            raise MapError(f"{source}: {key}: expected a positive integer, got {header[key]!r}")
        size[key] = int(header[key])
    if header.get("type", "octile") != "octile":
        raise MapError(f"{source}: type: expected 'octile', got {header['type']!r}")
    h, w = size["height"], size["width"]
    rows = lines[k + 1 :]
    while rows and rows[-1] == "":
        rows.pop()
    if len(rows) != h:
        raise MapError(f"{source}: header says height {h}, but the map has {len(rows)} rows")
    bad_len = next((r for r, row in enumerate(rows) if len(row) != w), None)
    if bad_len is not None:
        raise MapError(
            f"{source}: line {k + 2 + bad_len}: row has {len(rows[bad_len])} characters, header says width {w}"
        )
    chars = np.frombuffer("".join(rows).encode("latin-1", errors="replace"), dtype=np.uint8).reshape(h, w)
    free = np.isin(chars, np.frombuffer(FREE_CHARS.encode(), dtype=np.uint8))
    blocked = np.isin(chars, np.frombuffer(BLOCKED_CHARS.encode(), dtype=np.uint8))
    unknown = ~(free | blocked)
    if unknown.any():
        y, x = (int(v[0]) for v in np.nonzero(unknown))
        raise MapError(
            f"{source}: line {k + 2 + y}, column {x + 1}: unknown map character {chr(chars[y, x])!r}"
            f" (free: {FREE_CHARS}, blocked: {BLOCKED_CHARS})"
        )
    return GridMap(blocked, source)


def load_movingai(path: str | Path) -> GridMap:
    path = Path(path)
    try:
        text = path.read_text(encoding="latin-1")
    except OSError as exc:
        raise MapError(f"{path}: cannot read map file ({exc.strerror})") from None
    return parse_movingai(text, str(path))


def to_movingai(grid: GridMap) -> str:
    rows = np.where(grid.blocked, "@", ".")
    body = "\n".join("".join(r) for r in rows)
    return f"type octile\nheight {grid.height}\nwidth {grid.width}\nmap\n{body}\n"


# --------------------------------------------------------------------------- paths


def grid_graph(grid: GridMap) -> csr_matrix:
    """The 4-connected graph over cells (index y * W + x), edges between free neighbours."""
    h, w = grid.blocked.shape
    free = ~grid.blocked
    idx = np.arange(h * w).reshape(h, w)
    horizontal = free[:, :-1] & free[:, 1:]
    vertical = free[:-1, :] & free[1:, :]
    a = np.concatenate([idx[:, :-1][horizontal], idx[:-1, :][vertical]])
    b = np.concatenate([idx[:, 1:][horizontal], idx[1:, :][vertical]])
    rows, cols = np.concatenate([a, b]), np.concatenate([b, a])
    return csr_matrix((np.ones(len(rows), dtype=np.float32), (rows, cols)), shape=(h * w, h * w))


def distance_fields(graph: csr_matrix, cells: np.ndarray) -> np.ndarray:
    """Shortest-path lengths (moves) from each cell in `cells` to every cell: [K, H * W]
    float32, inf where unreachable (blocked cells are unreachable from a free one)."""
    cells = np.asarray(cells, dtype=np.int64)
    if len(cells) == 0:
        return np.zeros((0, graph.shape[0]), dtype=np.float32)
    return shortest_path(graph, method="D", unweighted=True, directed=False, indices=cells).astype(np.float32)


@dataclass(eq=False)
class GridDynamics:
    """The grid world's motion and metric, shared by the world step and every policy.

    Distance fields are computed once per distinct cell that is asked about (target cells,
    goals) and kept, so a whole episode costs one BFS per target."""

    grid: GridMap
    exclusive: bool = False
    name: str = "grid"
    _rows: dict[int, int] = field(default_factory=dict, repr=False)
    _fields: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        self.graph = grid_graph(self.grid)
        self._free = torch.from_numpy(~self.grid.blocked)
        # Algorithm 1's rho is given in continuous-arena units (half-width 1): a grid's
        # half-size max(W, H) / 2 cells is one unit, so the default rho (the arena
        # diagonal) spans the whole grid here too.
        self.rho_scale = max(self.grid.width, self.grid.height) / 2.0

    # ------------------------------------------------------------- cells and fields

    def cells(self, positions: torch.Tensor) -> torch.Tensor:
        """Cell index y * W + x of positions [..., 2]."""
        xy = positions.round().long()
        return xy[..., 1] * self.grid.width + xy[..., 0]

    def fields(self, cells) -> np.ndarray:
        """Distance fields [K, H * W] for cell indices [K] (cached)."""
        cells = np.asarray(cells, dtype=np.int64).ravel()
        if len(cells) == 0:
            return np.zeros((0, self.grid.height * self.grid.width), dtype=np.float32)
        missing = np.setdiff1d(np.unique(cells), np.fromiter(self._rows, dtype=np.int64, count=len(self._rows)))
        if len(missing):
            new = distance_fields(self.graph, missing)
            start = 0 if self._fields is None else len(self._fields)
            self._fields = new if self._fields is None else np.concatenate([self._fields, new])
            self._rows.update({int(c): start + k for k, c in enumerate(missing)})
        rows = np.fromiter((self._rows[int(c)] for c in cells), dtype=np.int64, count=len(cells))
        return self._fields[rows]

    def _lookup(self, goal_cells: torch.Tensor, at_cells: torch.Tensor) -> torch.Tensor:
        """d(goal_cells[b, m], at_cells[b, n]) as [B, N, M] float32."""
        if goal_cells.numel() == 0:
            return torch.zeros((*at_cells.shape, 0))
        self.fields(goal_cells.reshape(-1).numpy())
        rows = torch.tensor([self._rows[int(c)] for c in goal_cells.reshape(-1).tolist()], dtype=torch.long).view(goal_cells.shape)
        table = torch.from_numpy(self._fields)
        return table[rows.unsqueeze(1), at_cells.unsqueeze(2)]  # [B, N, M]

    def distances(self, positions: torch.Tensor, target_positions: torch.Tensor) -> torch.Tensor:
        """Shortest-path robot-to-target lengths in moves [B, N, M] (inf: unreachable)."""
        return self._lookup(self.cells(target_positions), self.cells(positions))

    # ------------------------------------------------------------- motion

    def integrate(self, pos: torch.Tensor, vel: torch.Tensor, command: torch.Tensor):
        """One tick: the move along the command's larger component (x on a tie), none when
        that component is under 0.5 in magnitude; a move off the grid or into a blocked
        cell is no move. Velocity is always zero (the grid has no inertia)."""
        c = command.clamp(-1.0, 1.0)
        along_x = c[..., 0].abs() >= c[..., 1].abs()
        comp = torch.where(along_x, c[..., 0], c[..., 1])
        step = torch.where(comp.abs() >= 0.5, comp.sign(), torch.zeros_like(comp))
        delta = torch.stack([torch.where(along_x, step, 0.0), torch.where(along_x, 0.0, step)], dim=-1)
        new = pos + delta
        x, y = new[..., 0].long(), new[..., 1].long()
        inside = (x >= 0) & (x < self.grid.width) & (y >= 0) & (y < self.grid.height)
        ok = inside & self._free[y.clamp(0, self.grid.height - 1), x.clamp(0, self.grid.width - 1)]
        new = torch.where(ok.unsqueeze(-1), new, pos)
        if self.exclusive:
            new = self._resolve_conflicts(pos, new)
        return new, torch.zeros_like(vel)

    def _resolve_conflicts(self, pos: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
        """exclusive_cells: refuse a move into a cell that another robot keeps (it stays or
        its own move was refused), into a cell a lower-index robot also moves into, or a
        swap of two robots' cells; repeat until no refusal changes anything (at most N
        rounds). Refusals are conservative: a robot that lost a cell to a lower index robot
        whose move is refused later stays too."""
        cur, want = self.cells(pos), self.cells(new)
        n = cur.shape[-1]
        index = torch.arange(n)
        for _ in range(n):
            moving = want != cur
            same = want.unsqueeze(2) == want.unsqueeze(1)  # [B, i, k]
            other = index.view(1, n, 1) != index.view(1, 1, n)
            wins = (index.view(1, 1, n) < index.view(1, n, 1)) | ~moving.unsqueeze(1)
            taken = (same & other & wins).any(-1)
            swap = ((want.unsqueeze(2) == cur.unsqueeze(1)) & (cur.unsqueeze(2) == want.unsqueeze(1)) & other).any(-1)
            refuse = moving & (taken | swap)
            if not bool(refuse.any()):
                break
            want = torch.where(refuse, cur, want)
        return torch.where((want == cur).unsqueeze(-1), pos, new)

    def steer(self, positions, prev_positions, goals, has_goal) -> torch.Tensor:
        """The action that goes one cell down the goal's distance field (the next move of
        a shortest path; ties in ACTIONS order). Robots without a goal, at the goal or
        unable to reach it stay."""
        moves = _MOVES.to(positions.device)
        nxt = positions.round().long().unsqueeze(2) + moves.view(1, 1, -1, 2)  # [B, N, 5, 2]
        x, y = nxt[..., 0], nxt[..., 1]
        inside = (x >= 0) & (x < self.grid.width) & (y >= 0) & (y < self.grid.height)
        cells = y.clamp(0, self.grid.height - 1) * self.grid.width + x.clamp(0, self.grid.width - 1)
        goal = self.cells(goals)  # [B, N]
        b, n = goal.shape
        d = self._lookup(goal.reshape(b * n, 1), cells.reshape(b * n, 5)).view(b, n, 5)
        d = torch.where(inside, d, torch.inf)
        best = d.argmin(dim=-1)
        return torch.where(has_goal & torch.isfinite(d[..., 0]), best, torch.zeros_like(best))
