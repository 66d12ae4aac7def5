"""`afford scenario` (write a seeded scenario file, continuous or grid) and `afford solve`
(play one scenario in-process, no ROS, with any policy or a team config's policies).

`afford solve` reports, besides the result JSON, the figures planners give: completed,
total, travel, plan_time_s, CBBA's messages/rounds/converged, and the exact planner's
optimal/bound/gap with the planned longest path (in moves on a grid, where it is the
makespan in ticks; in arena units in the continuous world, where it is not).
"""

from __future__ import annotations

from afford_bringup.argtypes import count, fraction
from afford_bringup.report import check_out, result_table, write_json
from sim_node.errors import ConfigError

from .policy_flags import add_policy_flags, policy_values, refuse_flags

GRID_DEFAULTS = {"pattern": "uniform", "size": [32, 32], "obstacles": 0.0}


def _scenario(args) -> int:
    from sim_node.scenario import generate_continuous, save

    check_out(args.out, "--out")
    if args.world == "grid":
        scenario = _grid_scenario(args)
    else:
        given = [flag for flag, value in (("--pattern", args.pattern), ("--size", args.size), ("--obstacles", args.obstacles),
                 ("--map", args.map), ("--png", args.png)) if value is not None]  # fmt: skip
        given += [f for f, on in (("--no-bundle", args.no_bundle), ("--exclusive-cells", args.exclusive_cells)) if on]
        if given:
            raise ConfigError(f"{given[0]}: a grid-world option; add --world grid ({args.world} scenarios take none)")
        scenario = generate_continuous(args.robots, args.targets, seed=args.seed, max_steps=args.max_steps, world=args.world)
        save(scenario, args.out)
        print(f"wrote {args.out}: {args.robots} robots, {args.targets} targets, seed {args.seed}")
    return 0


def _grid_scenario(args):
    from sim_node.grid_patterns import generate_grid, save_grid

    if args.map and (args.size is not None or args.obstacles is not None):
        flag = "--size" if args.size is not None else "--obstacles"
        raise ConfigError(f"{flag}: the map gives the grid; use either --map or --size/--obstacles")
    check_out(args.png, "--png")
    pattern = args.pattern or GRID_DEFAULTS["pattern"]
    width, height = args.size or GRID_DEFAULTS["size"]
    scenario = generate_grid(
        pattern, args.robots, args.targets, width=width, height=height,
        obstacles=GRID_DEFAULTS["obstacles"] if args.obstacles is None else args.obstacles, map_file=args.map,
        seed=args.seed, max_steps=args.max_steps, bundle=not args.no_bundle, exclusive_cells=args.exclusive_cells,
    )  # fmt: skip
    save_grid(scenario, args.out)
    if args.png:
        from afford_bringup.viz.grid_pictures import draw_scenario

        draw_scenario(scenario, args.png, f"{pattern}: {args.robots} robots, {args.targets} targets, seed {args.seed}")
    g = scenario.grid_map
    print(
        f"wrote {args.out}: {g.width} x {g.height} grid ({int(g.blocked.sum())} blocked), {pattern} targets,"
        f" {args.robots} robots, {args.targets} targets, seed {args.seed}"
    )
    return scenario


def solve_policy(args, scenario, source: str):
    """The policy of `afford solve`/`afford render`: a team config's, or --planner with
    its option flags; checked against the scenario's world."""
    from afford_bringup.launch.team_config import in_process_policy
    from policies.registry import check_plays

    if args.team:
        refuse_flags(args, "policy options go with --planner; with --team each robot's come from the team config")
        policy = in_process_policy(scenario, team=args.team)
    else:
        policy = in_process_policy(scenario, args.planner, values=policy_values(args, args.planner))
    team = (len(scenario.robots), len(scenario.targets))
    check_plays(policy, scenario.world, f"{source}: {args.team or '--planner ' + args.planner}", team)
    return policy


def _solve(args) -> int:
    from sim_node.episode import rollout
    from sim_node.scenario import load

    check_out(args.json)
    scenario = load(args.scenario)
    policy = solve_policy(args, scenario, args.scenario)
    policy.reset()
    result, reward = rollout(scenario, policy.act)
    data = result.to_dict()
    data["total_reward"] = reward
    data.update(planner_figures(policy, data, scenario.world))
    label = f"team {args.team}" if args.team else f"planner {args.planner}"
    print(result_table(data, f"{args.scenario}: {label}, in-process"))
    print(figures_table(data))
    write_json(args.json, data)
    return 0


def planner_figures(policy, result: dict, world: str) -> dict:
    """completed, total, travel, plan_time_s, and per planner messages and rounds (CBBA),
    optimal, bound, gap and the planned longest path (exact)."""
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
        out["planned_length"] = first.makespan
        out["plan_units"] = "moves" if world == "grid" else "arena units"
        if world == "grid":  # a move per tick: the plan's length is its makespan in ticks
            out["predicted_makespan"] = first.makespan
        out["solver_status"] = first.status
    return out


def figures_table(data: dict) -> str:
    """The planner lines under `afford solve`'s result table."""
    lines = [f"travel             {data['travel']:g}", f"plan time          {data['plan_time_s']:.3f} s ({data['plans']} plans)"]
    if "messages" in data:
        lines.append(f"cbba               {data['messages']} messages, {data['rounds']} rounds, converged {data['converged']}")
    if "optimal" in data:
        verdict = "optimal plan" if data["optimal"] else f"incumbent plan (gap {100 * data['gap']:.1f}%)"
        units = data["plan_units"]
        lines.append(
            f"exact              {verdict}: longest path {data['planned_length']:g} {units},"
            f" bound {data['bound']:g} {units}"
        )
    return "\n".join(lines)


def add_verbs(verbs) -> None:
    from sim_node.choices import GRID_PATTERNS as PATTERNS
    from sim_node.choices import WORLD_NAMES

    p = verbs.add_parser("scenario", help="write a scenario file", description="Write a seeded scenario file.")
    p.add_argument("--world", default="continuous", choices=WORLD_NAMES, help="which world (default continuous)")
    p.add_argument("--robots", type=count, default=5, help="number of robots (default 5)")
    p.add_argument("--targets", type=count, default=5, help="number of targets (default 5)")
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed writes the same file (default 0)")
    p.add_argument("--max-steps", type=count, default=200, help="episode step limit (default 200)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="the scenario file to write")
    g = p.add_argument_group("grid world (--world grid only)")
    g.add_argument("--pattern", choices=PATTERNS, help="target pattern, Figure 6 of the paper (default uniform)")
    g.add_argument("--size", type=count, nargs=2, metavar=("W", "H"), help="grid width and height (default 32 32)")
    g.add_argument("--obstacles", type=fraction, metavar="P", help="fraction of random blocked cells (default 0)")
    g.add_argument("--map", metavar="FILE.map", help="a MovingAI map instead of --size/--obstacles")
    g.add_argument("--no-bundle", action="store_true", help="clustered/quadrant: do not bundle high requirements")
    g.add_argument("--exclusive-cells", action="store_true", help="robots may not share a cell")
    g.add_argument("--png", metavar="FILE.png", help="also draw the scenario (Figure 6 style)")
    p.set_defaults(func=_scenario)

    p = verbs.add_parser(
        "solve", help="play a scenario in-process (no ROS)", description="Play one scenario in the batched world."
    )
    p.add_argument("scenario", help="scenario JSON file")
    p.add_argument(
        "--planner", default="affordance",
        help="policy for every robot: greedy, affordance, cbba, sga, exact, lns, mappo, or module:Class (default affordance)",
    )  # fmt: skip
    p.add_argument("--team", metavar="CONFIG", help="take each robot's policy from a team config instead")
    p.add_argument("--json", metavar="PATH", help="write the result JSON here")
    add_policy_flags(p, "--planner")
    p.set_defaults(func=_solve)
