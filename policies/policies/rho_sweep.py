"""Measure the affordance heuristic against greedy over a range of neighbour radii rho.

    python -m policies.rho_sweep [--robots 5] [--targets 5] [--episodes 500]

Scenarios are seeds 10000.. (disjoint from the small seeds used in tests and demos); all
episodes run batched in the continuous world. Prints target rate and mean steps.
"""

from __future__ import annotations

import argparse

from sim_node.episode import rollout_batch
from sim_node.scenario import generate_continuous

from .heuristics import AffordanceHeuristic, Greedy

RADII = (0.1, 0.25, 0.5, 1.0, 1.5, 2.0, 2.83, 4.0)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=5)
    ap.add_argument("--targets", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=500)
    args = ap.parse_args(argv)
    scenarios = [generate_continuous(args.robots, args.targets, seed=10_000 + s) for s in range(args.episodes)]
    print(f"{args.robots} robots x {args.targets} targets, {args.episodes} episodes")
    print(f"{'policy':>16} {'target rate':>12} {'mean steps':>11}")
    for label, policy in [("greedy", Greedy())] + [(f"affordance {r}", AffordanceHeuristic(rho=r)) for r in RADII]:
        stats = rollout_batch(scenarios, policy.act)
        print(f"{label:>16} {stats['target_rate']:>12.4f} {stats['avg_steps']:>11.2f}")


if __name__ == "__main__":
    main()
