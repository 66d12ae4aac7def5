"""`afford bench ros`: lockstep ticks per second of ROS teams, one process per node and
composed in one process, for several team sizes. Ticks per second is the simulator's own
count of ticks over the wall time of its episodes (start-up and discovery excluded)."""

from __future__ import annotations

BENCH_TARGETS = 20  # enough targets that episodes last tens of ticks


def add_options(parser) -> None:
    from afford_bringup.argtypes import count

    parser.add_argument("--robots", type=count, nargs="+", default=[5, 15], help="team sizes (default 5 15)")
    parser.add_argument("--episodes", type=count, default=3, help="episodes per measurement (default 3)")


def run(args) -> dict:
    return bench_ros(args.robots, episodes=args.episodes)


def bench_ros(team_sizes: list[int], episodes: int = 3) -> dict:
    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.team_config import parse

    rows = []
    print(f"{'robots':>6} {'mode':>16} {'ticks':>6} {'ticks/s':>8}")
    for n in team_sizes:
        config = parse(
            {"scenario": {"robots": n, "targets": BENCH_TARGETS, "seed": 1000}, "episodes": episodes},
            source="bench",
        )
        for single in (False, True):
            result = run_team(config, single_process=single)
            eps = result.get("episodes", [result])
            ticks = sum(e["steps"] for e in eps)
            seconds = sum(e["wall_time_s"] for e in eps)
            mode = "single-process" if single else "processes"
            rows.append({"robots": n, "mode": mode, "ticks": ticks, "ticks_per_s": ticks / seconds})
            print(f"{n:>6} {mode:>16} {ticks:>6} {ticks / seconds:>8.1f}", flush=True)
    return {"lockstep_ticks_per_s": rows}
