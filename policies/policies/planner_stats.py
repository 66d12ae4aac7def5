"""Measure the planners on random grid instances: how often CBBA reaches SGA's assignment
and converges (per score, with and without bid warping), the exact MILP's solve time,
subset DP against the MILP (lns's exact solver), and lns's search against the MILP's
optimum past subset DP's sizes.

    python -m policies.planner_stats [--instances 100] [--time-limit 30] [--only lns]

Instances: 16 x 16 grids with 10% obstacles, the five patterns in turn, seeds 0...
"""

from __future__ import annotations

import argparse
import statistics

from sim_node.grid_patterns import PATTERNS, generate_grid
from sim_node.world import make_world

from .cbba import cbba
from .exact import solve_exact
from .options import EFFORT_OPTION, LATENCY_OPTION
from .plans import PathScore, instance_of
from .sga import sga


def _instance(seed: int, n: int, m: int):
    scenario = generate_grid(PATTERNS[seed % len(PATTERNS)], n, m, 16, 16, obstacles=0.1, seed=seed)
    return instance_of(make_world([scenario]).view(), 0)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=100)
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--only", choices=["cbba", "exact", "lns"], help="one part of the report")
    args = ap.parse_args(argv)
    if args.only in (None, "cbba"):
        _cbba_vs_sga(args)
    if args.only in (None, "exact"):
        _exact_times(args)
    if args.only in (None, "lns"):
        _lns(args)


def _cbba_vs_sga(args) -> None:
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


def _exact_times(args) -> None:
    print(f"\nexact MILP (HiGHS), time limit {args.time_limit:g} s, 5 instances per size")
    print(f"{'size':>6} {'median s':>9} {'max s':>7} {'optimal':>8} {'max gap':>8}")
    for n, m in ((3, 5), (4, 8), (5, 10), (6, 12), (8, 15)):
        results = [solve_exact(_instance(seed, n, m), args.time_limit) for seed in range(5)]
        times = [r.solve_time_s for r in results]
        print(
            f"{n}x{m:<4} {statistics.median(times):>9.2f} {max(times):>7.2f} {sum(r.optimal for r in results):>6}/5"
            f" {max(r.gap for r in results):>8.2f}"
        )


def _lns(args) -> None:
    import time

    from .lns_search import search
    from .subset_dp import solve as dp_solve

    print("\nsubset DP against the MILP, 5 instances per size (the same optimum, and the time)")
    print(f"{'size':>6} {'same':>6} {'DP median ms':>13} {'MILP median ms':>15}")
    for n, m in ((3, 6), (3, 8), (4, 9), (4, 10), (5, 10)):
        same, t_dp, t_milp = 0, [], []
        for seed in range(5):
            inst = _instance(seed, n, m)
            start = time.perf_counter()
            value, _ = dp_solve(inst.d_rt, inst.d_tt, inst.eligible)
            t_dp.append(time.perf_counter() - start)
            exact = solve_exact(inst, args.time_limit)
            t_milp.append(exact.solve_time_s)
            same += exact.optimal and abs(exact.makespan - value) < 1e-9
        print(f"{n}x{m:<4} {same:>4}/5 {1000 * statistics.median(t_dp):>13.1f} {1000 * statistics.median(t_milp):>15.0f}")
    print("\nlns search (default effort) against the MILP's optimum, 5 instances per size")
    print(f"{'size':>6} {'optimal':>8} {'at it':>6} {'mean gap':>9} {'max gap':>8} {'lns median ms':>14}")
    for n, m in ((5, 12), (6, 12), (5, 15), (8, 15), (10, 15), (15, 15)):
        gaps, times, proven = [], [], 0
        for seed in range(5):
            inst = _instance(seed, n, m)
            exact = solve_exact(inst, args.time_limit)
            if not exact.optimal:
                continue
            proven += 1
            start = time.perf_counter()
            found = search(inst, EFFORT_OPTION.default, LATENCY_OPTION.default)
            times.append(time.perf_counter() - start)
            gaps.append(found.makespan / exact.makespan - 1 if exact.makespan else 0.0)
        if gaps:
            print(
                f"{n}x{m:<4} {proven:>6}/5 {sum(g < 1e-9 for g in gaps):>4}/{len(gaps)} {100 * statistics.mean(gaps):>8.1f}%"
                f" {100 * max(gaps):>7.1f}% {1000 * statistics.median(times):>14.0f}"
            )


if __name__ == "__main__":
    main()
