"""Where a tick goes in one process: a lockstep episode of a composed team, with the
robot node's, the team hub's and the simulator's methods timed (exclusive time: a timed
method called inside another is counted once, in itself).

    python -m afford_bringup.bench.tick_breakdown --robots 50

The figures of docs/scale.md's "where the time goes". It patches the classes of this
process, so it runs the team single-process only; every other figure comes from
`afford bench scale`.
"""

from __future__ import annotations

import argparse
import collections
import time

TIMED = {  # (module, class or None, attribute) -> label
    ("afford_nodes.brain", "Brain", "prepare"): "view inputs, evidence, own motion",
    ("afford_nodes.teammates", "TeamModel", "observe"): "evidence check",
    ("afford_nodes.dead_reckoning", "OwnMotion", "pose"): "own pose noted",
    ("afford_nodes.decisions", None, "weigh"): "own motion weighed",
    ("afford_nodes.team_hub", None, "decide"): "decisions (views stacked, policy)",
    ("afford_nodes.robot_node", "RobotNode", "answer"): "publishing the decisions",
    ("afford_nodes.team_hub", "TeamHub", "_fan_out"): "hub fan-out (own poses, targets, capabilities)",
    ("afford_nodes.team_hub", "_PoseTakers", "__call__"): "teammates' poses into the robots' tables",
    ("afford_nodes.team_hub", "TeamHub", "_settle"): "readiness asked once a burst of poses is in",
    ("afford_nodes.brain", "Brain", "hear_targets"): "targets read",
    ("sim_node.sim_node", "SimNode", "_advance"): "simulator: world step and publishing",
    ("sim_node.sim_node", "SimNode", "_on_command"): "simulator: commands taken",
}


def main(argv: list[str] | None = None) -> None:
    import importlib

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=50)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--policy", default="affordance")
    parser.add_argument("--checkpoint", default="policies/checkpoints/affordance_mappo.pt", help="the mappo robots' actor")
    args = parser.parse_args(argv)

    spent: collections.Counter = collections.Counter()
    stack: list[float] = []

    def timed(fn, label):
        def wrapper(*a, **k):
            start = time.perf_counter()
            stack.append(0.0)
            try:
                return fn(*a, **k)
            finally:
                took, inner = time.perf_counter() - start, stack.pop()
                spent[label] += took - inner
                if stack:
                    stack[-1] += took

        return wrapper

    for (module, cls, attr), label in TIMED.items():
        owner = importlib.import_module(module)
        owner = getattr(owner, cls) if cls else owner
        setattr(owner, attr, timed(getattr(owner, attr), label))

    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.team_config import parse

    n = args.robots
    config = parse(
        {"scenario": {"robots": n, "targets": 2 * n, "seed": 1000, "max_steps": args.steps}, "stepping": {"mode": "lockstep"},
         "default": {"policy": args.policy, **({"checkpoint": args.checkpoint} if args.policy == "mappo" else {})},
         "composition": {"robots_per_process": 1}},
        source="tick_breakdown",
    )  # fmt: skip
    result = run_team(config, single_process=True, start_timeout_s=120.0)
    ticks = max(1, result["steps"])
    per_tick = 1000 * result["wall_time_s"] / ticks
    print(f"{n} robots, {ticks} lockstep ticks: {ticks / result['wall_time_s']:.1f} ticks/s, {per_tick:.1f} ms a tick")
    for label, seconds in spent.most_common():
        print(f"  {1000 * seconds / ticks:7.1f} ms  {label}")
    print(f"  {per_tick - 1000 * sum(spent.values()) / ticks:7.1f} ms  the rest (executor, DDS, start and end of the episode)")


if __name__ == "__main__":
    main()
