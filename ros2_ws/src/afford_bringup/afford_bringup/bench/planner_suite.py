"""What `afford bench planners` runs: the suites, their tasks, and the work of one task.

A suite is a list of worlds (a congestion level of random-obstacle grids, or a standard
map), each with the paper's Table 4 experiments, the five target patterns, the planners
and a number of seeds; the paper and quick suites add the optimality experiment (small
instances, a loose step budget, every planner's makespan against the MILP's proven
optimum). A task is one (world, experiment, size, pattern, planner) with all its seeds
played as one batch; a reference task is one scenario's optimum (or the MILP's bound).

Congestion levels: the paper names small_scale, medium_scale and large_scale and gives no
sizes. Read here as the grid's scale under the same teams and target counts: 16 x 16,
32 x 32 and 64 x 64 cells (10% random obstacles), each with a step budget of 1.25 times
its side (20, 40, 80), tight as the paper describes ("all algorithms maxed out on the
experiment steps"); the small grid is the most congested.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

EXPERIMENTS = {
    "agent_scale": [(15, m) for m in (5, 10, 15)],
    "equal": [(n, n) for n in (3, 5, 6, 10, 12)],
    "generalization": [(10, m) for m in (5, 7, 10, 12, 15)],
    "target_scale": [(5, m) for m in (5, 7, 10, 12, 15)],
}
OPTIMALITY = [(n, m) for n in (3, 4, 5, 6) for m in (4, 6, 8)]  # "small instances"
OPTIMALITY_STEPS = 200  # loose: every planner finishes, the makespan is what counts
LEVELS = {"small_scale": (16, 20), "medium_scale": (32, 40), "large_scale": (64, 80)}  # side, step budget
OBSTACLES = 0.1
MAP_SEED = 12345  # one random-obstacle map per level, so a configuration's seeds batch
MAPS = ("random-32-32-10", "maze-32-32-2", "room-32-32-4", "warehouse", "den312d")
PAPER_PLANNERS = ("greedy", "affordance", "affordance/euclidean=true", "cbba", "sga", "lns")
EXACT_LIMIT_S = 2.0  # the MILP's time limit for a reference optimum past subset_dp's sizes
DP_TASKS = 10  # references up to this many targets come from subset_dp (exact, milliseconds)


@dataclass(frozen=True)
class World:
    """A grid the suite plays on: a congestion level (random obstacles) or a map file."""

    name: str
    side: tuple[int, int] = (0, 0)  # width, height of a random-obstacle grid
    map_file: str = ""  # or a MovingAI map
    steps: int = 0

    def grid(self):
        import numpy as np

        from sim_node.grid import load_movingai
        from sim_node.grid_patterns import random_obstacles

        if self.map_file:
            return load_movingai(self.map_file)
        return random_obstacles(self.side[0], self.side[1], OBSTACLES, np.random.default_rng(MAP_SEED))


def maps_folder() -> Path:
    """The project's standard maps: ros2_ws/maps of the checkout (this file's, or the
    current directory's)."""
    for base in (*Path(__file__).resolve().parents, Path.cwd()):
        if (base / "ros2_ws" / "maps").is_dir():
            return base / "ros2_ws" / "maps"
    return Path.cwd() / "ros2_ws" / "maps"


def map_world(name: str) -> World:
    """A standard map by name (ros2_ws/maps/NAME.map), or a .map file's path; its step
    budget is 1.25 times its longer side, as the levels'."""
    from sim_node.grid import load_movingai

    path = Path(name) if name.endswith(".map") else maps_folder() / f"{name}.map"
    grid = load_movingai(path)
    return World(path.stem if name.endswith(".map") else name, map_file=str(path.resolve()), steps=int(round(1.25 * max(grid.width, grid.height))))


def suite(name: str) -> dict:
    """The settings of a suite (every one may be overridden on the command line)."""
    if name == "quick":
        return {
            "worlds": ["small_scale"], "experiments": ["equal"], "patterns": ["uniform", "clustered"],
            "planners": ["greedy", "affordance", "cbba", "sga", "lns"], "seeds": 1, "optimality": True,
            "optimality_sizes": [[3, 4], [4, 6]],
        }  # fmt: skip
    if name == "paper":
        return {
            "worlds": list(LEVELS), "experiments": list(EXPERIMENTS), "patterns": None, "planners": list(PAPER_PLANNERS),
            "seeds": 3, "optimality": True, "optimality_sizes": [list(s) for s in OPTIMALITY],
        }  # fmt: skip
    if name == "maps":
        return {
            "worlds": list(MAPS), "experiments": list(EXPERIMENTS), "patterns": None, "planners": list(PAPER_PLANNERS),
            "seeds": 3, "optimality": False, "optimality_sizes": [],
        }  # fmt: skip
    raise ValueError(name)


def world_of(name: str) -> World:
    if name in LEVELS:
        side, steps = LEVELS[name]
        return World(name, side=(side, side), steps=steps)
    return map_world(name)


# --------------------------------------------------------------------------- tasks


@dataclass(frozen=True)
class Task:
    world: str
    experiment: str  # a Table 4 experiment, or "optimality"
    robots: int
    targets: int
    pattern: str
    planner: str  # a planner label: name, or name/option=value,...

    @property
    def key(self) -> tuple:
        return (self.world, self.experiment, self.robots, self.targets, self.pattern, self.planner)


def tasks(settings: dict) -> list[Task]:
    out = []
    for w in settings["worlds"]:
        for exp in settings["experiments"]:
            for n, m in EXPERIMENTS[exp]:
                for pattern in settings["patterns"]:
                    out += [Task(w, exp, n, m, pattern, p) for p in settings["planners"]]
    if settings["optimality"]:
        w = settings["worlds"][0]
        for n, m in settings["optimality_sizes"]:
            for pattern in settings["patterns"]:
                out += [Task(w, "optimality", n, m, pattern, p) for p in settings["planners"]]
    return out


def scenario_seed(seed: int) -> int:
    return 1000 * seed + 7


def scenarios(task: Task, seeds) -> list:
    """The task's scenarios, one per seed index in `seeds` (an int: 0..seeds-1)."""
    from sim_node.grid_patterns import generate_grid

    world = world_of(task.world)
    where = {"map_file": world.map_file} if world.map_file else {"grid": world.grid()}
    steps = OPTIMALITY_STEPS if task.experiment == "optimality" else world.steps
    indices = range(seeds) if isinstance(seeds, int) else seeds
    return [
        generate_grid(task.pattern, task.robots, task.targets, seed=scenario_seed(s), max_steps=steps, **where)
        for s in indices
    ]


def parse_planner(label: str) -> tuple[str, dict]:
    """A planner label: `name` or `name/option=value,option=value` (values parsed by the
    option's type), e.g. affordance/euclidean=true, lns/effort=5000."""
    from policies.registry import check_options, options_of
    from sim_node.errors import ConfigError

    name, _, rest = label.partition("/")
    values = {}
    if rest:
        known = {o.name: o for o in options_of(name)}
        for part in rest.split(","):
            key, eq, text = part.partition("=")
            if not eq or key not in known:
                allowed = ", ".join(known) or "none"
                raise ConfigError(f"--planners {label}: expected name/option=value with an option of {name} ({allowed})")
            values[key] = known[key].parse(text, f"--planners {label}")
    return name, check_options(name, values, f"--planners {label}: ")


def run_task(task: Task, seeds: int) -> list[dict]:
    """Play one task's seeds as one batch: a row per seed."""
    from policies.registry import make_policy
    from sim_node.episode import EpisodeResult, play
    from sim_node.world import make_world

    batch = scenarios(task, seeds)
    name, values = parse_planner(task.planner)
    policy = make_policy(name, values)
    policy.reset()
    world = make_world(batch)
    spent = [0.0, 0.0]  # total, the longest tick's per environment still playing

    def act(view):
        start = time.perf_counter()
        out = policy.act(view)
        took = time.perf_counter() - start
        spent[0] += took
        spent[1] = max(spent[1], took / max(1, int((~world.done).sum())))
        return out

    play(world, act)
    decisions = max(1, int(world.t.sum()) * task.robots)
    stats = getattr(policy, "stats", None)
    rows = []
    for k, s in enumerate(batch):
        r = EpisodeResult.from_world(world, s, env=k)
        finished = r.targets_completed == r.targets_total
        row = {
            "world": task.world, "experiment": task.experiment, "robots": task.robots, "targets": task.targets,
            "pattern": task.pattern, "seed": k, "planner": task.planner,
            "completed": r.targets_completed, "total": r.targets_total,
            "completion": r.targets_completed / r.targets_total,
            "steps": r.steps, "throughput": r.targets_completed / max(1, r.steps),
            "finished": int(finished), "makespan": r.makespan if finished else "",
            "travel": r.travel, "plan_ms_per_decision": 1000.0 * spent[0] / decisions,
            "plan_ms_peak": 1000.0 * spent[1],
        }  # fmt: skip
        per_env = getattr(stats, "per_env", None) if stats is not None else None
        if per_env is not None and name == "cbba":
            row["messages"] = per_env.get(k, {}).get("messages", 0)
            row["rounds"] = per_env.get(k, {}).get("rounds", 0)
        rows.append(row)
    return rows


def reference(world: str, experiment: str, n: int, m: int, pattern: str, seed: int, limit_s: float = EXACT_LIMIT_S) -> dict:
    """The optimum makespan of a scenario's start (subset_dp up to DP_TASKS targets, else
    the MILP within its limit): kind "optimum", or "bound" (the MILP's proven lower bound)."""
    from policies.exact import solve_exact
    from policies.plans import instance_of
    from policies.subset_dp import solve as dp_solve
    from sim_node.world import make_world

    task = Task(world, experiment, n, m, pattern, "")
    s = scenarios(task, [seed])[0]
    inst = instance_of(make_world([s]).view(), 0)
    key = {"world": world, "experiment": experiment, "robots": n, "targets": m, "pattern": pattern, "seed": seed}
    if inst.m <= DP_TASKS:
        value, _ = dp_solve(inst.d_rt, inst.d_tt, inst.eligible)
        return {**key, "reference": value, "kind": "optimum"}
    result = solve_exact(inst, limit_s)
    if result.optimal:
        return {**key, "reference": result.makespan, "kind": "optimum"}
    return {**key, "reference": result.bound, "kind": "bound"}


def path_vs_straight(world: str, sources: int = 200, pairs: int = 25, seed: int = 0) -> dict:
    """How far a world's path lengths are from straight-line distances, over random free
    cells of its largest connected part: `disagree`, the share of (robot cell, target a,
    target b) where the two distances order a and b differently (ties left out), which is
    when a nearest-first rule on straight lines heads for the other target; `detour`, the
    mean path length over the straight-line distance."""
    import numpy as np

    from sim_node.grid import distance_fields, grid_graph

    grid = world_of(world).grid()
    labels = grid.components()
    big = np.bincount(labels[labels >= 0]).argmax()
    cells = np.nonzero(labels == big)[0]
    rng = np.random.default_rng(seed)
    src = rng.choice(cells, size=min(sources, len(cells)), replace=False)
    field = distance_fields(grid_graph(grid), src)  # [S, H * W]
    xy = np.stack([cells % grid.width, cells // grid.width], 1).astype(float)
    a, b = rng.choice(len(cells), (2, len(src), pairs))
    sxy = np.stack([src % grid.width, src // grid.width], 1).astype(float)[:, None]
    straight_a, straight_b = np.linalg.norm(xy[a] - sxy, axis=-1), np.linalg.norm(xy[b] - sxy, axis=-1)
    rows = np.arange(len(src))[:, None]
    path_a, path_b = field[rows, cells[a]], field[rows, cells[b]]
    order_s, order_p = np.sign(straight_a - straight_b), np.sign(path_a - path_b)
    counted = (order_s != 0) & (order_p != 0)
    apart = straight_a > 0
    return {
        "disagree": float((order_s != order_p)[counted].mean()),
        "detour": float((path_a[apart] / straight_a[apart]).mean()),
    }
