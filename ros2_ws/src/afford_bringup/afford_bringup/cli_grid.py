"""The grid world and planners on the command line.

- `afford scenario --world grid --pattern P --robots N --targets M --size W H
  [--obstacles F | --map FILE.map] --seed S --out FILE.json`: a grid scenario file;
- `afford solve SCENARIO --planner {greedy,affordance,cbba,sga,exact} [--time-limit S]`:
  the planner's options and the figures planners report (completed, total, travel,
  plan_time_s, messages, rounds, optimal, bound, gap);
- `afford bench planners`: the paper's Table 4 experiments (afford_bringup.bench_planners).

add_verbs adds these options to the `scenario` and `solve` verbs of cli.py.
"""

from __future__ import annotations

from sim_node.errors import ConfigError

PLANNERS = ("greedy", "affordance", "cbba", "sga", "exact")


def add_verbs(verbs) -> None:
    from sim_node.grid_patterns import PATTERNS

    p = verbs.choices["scenario"]
    g = p.add_argument_group("grid world (--world grid)")
    g.add_argument("--pattern", default="uniform", choices=PATTERNS, help="target pattern (Figure 6 of the paper)")
    g.add_argument("--size", type=int, nargs=2, default=[32, 32], metavar=("W", "H"), help="grid width and height")
    g.add_argument("--obstacles", type=float, default=0.0, metavar="P", help="fraction of random blocked cells")
    g.add_argument("--map", metavar="FILE.map", help="a MovingAI map instead of --size/--obstacles")
    g.add_argument("--no-bundle", action="store_true", help="clustered/quadrant: do not bundle high requirements")
    g.add_argument("--exclusive-cells", action="store_true", help="robots may not share a cell")
    g.add_argument("--png", metavar="FILE.png", help="also draw the scenario (Figure 6 style)")

    p = verbs.choices["solve"]
    g = p.add_argument_group("planners (cbba, sga, exact) and the affordance heuristic")
    g.add_argument("--time-limit", type=float, default=10.0, metavar="S", help="exact: seconds per MILP solve")
    g.add_argument("--score", default="tdr", choices=["tdr", "time"], help="cbba/sga: time-discounted reward or marginal path time")
    g.add_argument("--lam", type=float, default=0.95, help="cbba/sga: discount of the time-discounted reward")
    g.add_argument("--bundle-limit", type=int, default=0, metavar="L", help="cbba/sga: most tasks per robot (0: none)")
    g.add_argument("--comm-range", type=float, default=0.0, metavar="R", help="cbba: neighbour range (0: complete graph)")
    g.add_argument("--warp", action="store_true", help="cbba/sga: bid warping (bids never rise along a bundle)")
    g.add_argument("--euclidean", action="store_true", help="affordance: straight-line distances on a grid")

    from . import cli
    from .bench_planners import bench_planners

    cli.BENCHMARKS["planners"] = bench_planners


def add_bench_options(parser) -> None:
    from .bench_planners import add_bench_options as options

    options(parser)


def grid_scenario(args):
    from sim_node.grid_patterns import generate_grid, save_grid

    width, height = args.size
    scenario = generate_grid(
        args.pattern,
        args.robots,
        args.targets,
        width=width,
        height=height,
        obstacles=args.obstacles,
        map_file=args.map,
        seed=args.seed,
        max_steps=args.max_steps,
        bundle=not args.no_bundle,
        exclusive_cells=args.exclusive_cells,
    )
    save_grid(scenario, args.out)
    if args.png:
        from .grid_pictures import draw_scenario

        draw_scenario(scenario, args.png, f"{args.pattern}: {args.robots} robots, {args.targets} targets, seed {args.seed}")
    g = scenario.grid_map
    print(
        f"wrote {args.out}: {g.width} x {g.height} grid ({int(g.blocked.sum())} blocked), {args.pattern} targets,"
        f" {args.robots} robots, {args.targets} targets, seed {args.seed}"
    )
    return scenario


def planner_options(args):
    from policies.affordance import RHO
    from policies.registry import PolicyOptions

    if args.time_limit <= 0:
        raise ConfigError(f"--time-limit: must be positive, got {args.time_limit}")
    return PolicyOptions(
        rho=RHO if args.rho is None else args.rho,
        euclidean=args.euclidean,
        score=args.score,
        lam=args.lam,
        bundle_limit=args.bundle_limit,
        comm_range=args.comm_range,
        warp=args.warp,
        time_limit=args.time_limit,
    )


def planner_figures(policy, result: dict) -> dict:
    """The issue's result keys: completed, total, travel, plan_time_s, and per planner
    messages and rounds (CBBA), optimal, bound, gap and predicted makespan (exact)."""
    from policies.team import TeamPolicy

    out = {"completed": result["targets_completed"], "total": result["targets_total"], "travel": result["travel"]}
    parts = policy.policies if isinstance(policy, TeamPolicy) else [policy]
    stats = [p.stats for p in dict.fromkeys(parts) if hasattr(p, "stats")]
    out["plan_time_s"] = round(sum(s.plan_time_s for s in stats), 6)
    out["plans"] = sum(s.plans for s in stats)
    names = {getattr(p, "name", "") for p in parts}
    if "cbba" in names:
        out["messages"] = sum(s.messages for s in stats)
        out["rounds"] = sum(s.rounds for s in stats)
        out["converged"] = all(s.extra.get("converged", True) for s in stats)
    exact = [p for p in dict.fromkeys(parts) if getattr(p, "name", "") == "exact"]
    if exact and exact[0].results:
        first = exact[0].results[0]  # the plan of tick 0: what the run is measured against
        out["optimal"] = first.optimal
        out["bound"] = first.bound
        out["gap"] = round(first.gap, 6)
        out["predicted_makespan"] = first.makespan
        out["solver_status"] = first.status
    return out


def figures_table(data: dict) -> str:
    """The planner lines under `afford solve`'s result table."""
    lines = [f"travel             {data['travel']:g}", f"plan time          {data['plan_time_s']:.3f} s ({data['plans']} plans)"]
    if "messages" in data:
        lines.append(f"cbba               {data['messages']} messages, {data['rounds']} rounds, converged {data['converged']}")
    if "optimal" in data:
        verdict = "optimal" if data["optimal"] else f"incumbent, gap {100 * data['gap']:.1f}%"
        lines.append(f"exact              {verdict}: makespan {data['predicted_makespan']:g}, bound {data['bound']:g}")
    return "\n".join(lines)
