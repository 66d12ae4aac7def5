"""Measure the planners on random grid instances: how often CBBA reaches SGA's assignment
and converges (per score, with and without bid warping), and the exact MILP's solve time.

    python -m policies.planner_stats [--instances 100] [--time-limit 30]

Instances: 16 x 16 grids with 10% obstacles, the five patterns in turn, seeds 0...
"""

from __future__ import annotations

import argparse
import statistics

from sim_node.grid_patterns import PATTERNS, generate_grid
from sim_node.world import make_world

from .cbba import cbba
from .exact import solve_exact
from .plans import PathScore, instance_of
from .sga import sga


def _instance(seed: int, n: int, m: int):
    scenario = generate_grid(PATTERNS[seed % len(PATTERNS)], n, m, 16, 16, obstacles=0.1, seed=seed)
    return instance_of(make_world([scenario]).view(), 0)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=100)
    ap.add_argument("--time-limit", type=float, default=30.0)
    args = ap.parse_args(argv)
    instances = [_instance(seed, 5, 10) for seed in range(args.instances)]
    print(f"CBBA vs SGA, 5 robots x 10 targets, {args.instances} instances")
    print(f"{'score':>6} {'warp':>5} {'same as SGA':>12} {'converged':>10} {'mean rounds':>12}")
    for kind in ("tdr", "time"):
        for warp in (False, True):
            same = conv = rounds = 0
            for inst in instances:
                result = cbba(inst, PathScore(kind), warp=warp)
                same += result.paths == sga(inst, PathScore(kind), warp=warp)
                conv += result.converged
                rounds += result.rounds
            n = len(instances)
            print(f"{kind:>6} {str(warp):>5} {same:>8}/{n:<3} {conv:>6}/{n:<3} {rounds / n:>12.1f}")
    print(f"\nexact MILP (HiGHS), time limit {args.time_limit:g} s, 5 instances per size")
    print(f"{'size':>6} {'median s':>9} {'max s':>7} {'optimal':>8} {'max gap':>8}")
    for n, m in ((3, 5), (4, 8), (5, 10), (6, 12), (8, 15)):
        results = [solve_exact(_instance(seed, n, m), args.time_limit) for seed in range(5)]
        times = [r.solve_time_s for r in results]
        print(
            f"{n}x{m:<4} {statistics.median(times):>9.2f} {max(times):>7.2f} {sum(r.optimal for r in results):>6}/5"
            f" {max(r.gap for r in results):>8.2f}"
        )


if __name__ == "__main__":
    main()
