"""The `afford` command line: one entry point, a verb per task, `--help` on each."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import signal
import sys
from pathlib import Path

from sim_node.errors import AffordError, ConfigError

from .report import result_table, write_json


def _team(args) -> int:
    from .launcher import run_team
    from .team_config import load_team

    config = load_team(args.config)
    if args.foxglove is not None:
        print(f"serving the run to Foxglove: connect the app to ws://127.0.0.1:{args.foxglove}", flush=True)
    result = run_team(
        config, single_process=args.single_process, run_dir=args.run_dir, verbose=args.verbose, record=args.record,
        foxglove=args.foxglove, await_nodes=tuple(args.await_node or ()),
    )
    mode = "single process" if args.single_process else "one process per node"
    print(result_table(result, f"{args.config}: {len(config.scenario.robots)} robots, {mode}"))
    if args.record:
        print(f"recorded into {args.record} (afford bag info {args.record})")
    write_json(args.json, result)
    return 0


def _scenario(args) -> int:
    from sim_node.scenario import generate_continuous, save

    if args.world == "grid":
        from .cli_grid import grid_scenario

        grid_scenario(args)
        return 0
    scenario = generate_continuous(args.robots, args.targets, seed=args.seed, max_steps=args.max_steps)
    save(scenario, args.out)
    print(f"wrote {args.out}: {args.robots} robots, {args.targets} targets, seed {args.seed}")
    return 0


def solve_policy(scenario, planner: str | None, team: str | None, rho: float | None, options=None):
    """The in-process twin of a team: one planner for all, or a team config's policies.
    `options` (a PolicyOptions) configures the one planner; rho then is ignored."""
    from policies.registry import PolicyOptions, make_policy
    from policies.team import TeamPolicy

    from .team_config import load_team

    if team:
        config = load_team(team)
        missing = set(scenario.robot_names) - set(config.robots)
        if missing:
            raise ConfigError(f"{team}: the scenario has robots the team config does not: {sorted(missing)}")
        built: dict = {}
        policies = []
        for name in scenario.robot_names:
            rc = config.robots[name]
            key = (rc.policy, rc.options())
            if key not in built:
                built[key] = make_policy(rc.policy, rc.options())
            policies.append(built[key])
        return TeamPolicy(policies)
    if options is None:
        options = PolicyOptions() if rho is None else PolicyOptions(rho=rho)
    return make_policy(planner or "affordance", options)


def _solve(args) -> int:
    from sim_node.episode import rollout
    from sim_node.scenario import load

    from .cli_grid import figures_table, planner_figures, planner_options

    scenario = load(args.scenario)
    options = dataclasses.replace(planner_options(args), checkpoint=args.checkpoint or "")
    policy = solve_policy(scenario, args.planner, args.team, args.rho, options)
    policy.reset()
    result, reward = rollout(scenario, policy.act)
    data = result.to_dict()
    data["total_reward"] = reward
    data.update(planner_figures(policy, data))
    label = f"team {args.team}" if args.team else f"planner {args.planner}"
    print(result_table(data, f"{args.scenario}: {label}, in-process"))
    print(figures_table(data))
    write_json(args.json, data)
    return 0


def _policy(args) -> int:
    from .live import set_policy

    print(set_policy(args.robot, args.name, timeout_s=args.timeout, checkpoint=args.checkpoint))
    return 0


def _bench_ros(args) -> dict:
    from .bench_ros import bench_ros

    return bench_ros(args.robots, episodes=args.episodes)


# `afford bench WHAT`: name -> function(args) returning the figures for --json. Modules in
# VERB_MODULES may add entries (and their own options through add_bench_options).
BENCHMARKS = {"ros": _bench_ros}


def _bench(args) -> int:
    write_json(args.json, BENCHMARKS[args.what](args))
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="afford", description="Affordance-based heterogeneous multi-robot task allocation.")
    verbs = ap.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = verbs.add_parser("team", help="run a team config as ROS nodes", description="Run a team config as ROS nodes.")
    p.add_argument("config", help="team config YAML (see ros2_ws/demo.yaml)")
    p.add_argument("--single-process", action="store_true", help="compose every node in this process")
    p.add_argument("--json", metavar="PATH", help="write the result JSON here")
    p.add_argument("--run-dir", metavar="DIR", help="keep parameters, scenarios and node logs here")
    p.add_argument("--verbose", action="store_true", help="show the nodes' own output")
    p.add_argument(
        "--await", dest="await_node", action="append", metavar="NODE",
        help="start tick 0 only once your node NODE subscribes to /clock, /world/targets and every pose (repeatable)",
    )
    p.add_argument("--record", metavar="BAG", help="record the run from its first message into this rosbag2 bag")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, metavar="PORT",
                   help="serve the run live to the Foxglove app on ws://127.0.0.1:PORT (default 8765)")
    p.set_defaults(func=_team)

    p = verbs.add_parser("scenario", help="write a scenario file", description="Write a seeded scenario file.")
    p.add_argument("--world", default="continuous", choices=["continuous", "grid"])
    p.add_argument("--robots", type=int, default=5)
    p.add_argument("--targets", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--out", required=True, metavar="FILE.json")
    p.set_defaults(func=_scenario)

    p = verbs.add_parser(
        "solve", help="play a scenario in-process (no ROS)", description="Play one scenario in the batched world."
    )
    p.add_argument("scenario", help="scenario JSON file")
    p.add_argument(
        "--planner", default="affordance", help="policy for every robot (greedy, affordance, cbba, sga, exact, mappo)"
    )
    p.add_argument("--team", metavar="CONFIG", help="take each robot's policy from a team config instead")
    p.add_argument("--rho", type=float, help="Algorithm 1 neighbour radius")
    p.add_argument("--checkpoint", metavar="PATH", help="mappo: the actor's checkpoint")
    p.add_argument("--json", metavar="PATH", help="write the result JSON here")
    p.set_defaults(func=_solve)

    p = verbs.add_parser(
        "policy", help="swap a running robot's policy", description="Set a running robot's `policy` parameter."
    )
    p.add_argument("robot", help="robot name (its namespace), e.g. robot_0")
    p.add_argument("name", help="new policy name")
    p.add_argument("--checkpoint", metavar="PATH", help="also set the robot's checkpoint (for mappo)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the robot")
    p.set_defaults(func=_policy)

    modules = [importlib.import_module(name) for name in VERB_MODULES]
    for module in modules:
        module.add_verbs(verbs)

    p = verbs.add_parser("bench", help="benchmarks that print figures", description="Benchmarks that print figures.")
    p.add_argument("what", choices=sorted(BENCHMARKS), help="ros: lockstep ticks per second of ROS teams")
    p.add_argument("--robots", type=int, nargs="+", default=[5, 15], help="team sizes")
    p.add_argument("--episodes", type=int, default=3, help="episodes per measurement")
    p.add_argument("--json", metavar="PATH", help="write the figures here")
    for module in modules:
        getattr(module, "add_bench_options", lambda parser: None)(p)
    p.set_defaults(func=_bench)
    return ap


# Modules that add verbs: each has add_verbs(subparsers) and may have add_bench_options(parser)
# and register entries in BENCHMARKS. Keeps each area's command line beside its code.
VERB_MODULES: tuple[str, ...] = ("afford_bringup.bag_cli", "afford_bringup.cli_grid", "afford_bringup.cli_learning")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        return args.func(args)
    except AffordError as exc:
        print(f"afford: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("afford: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # `python -m afford_bringup.cli`: let verb modules' `from .cli import BENCHMARKS` see this module
    sys.modules.setdefault("afford_bringup.cli", sys.modules[__name__])
    sys.exit(main())
