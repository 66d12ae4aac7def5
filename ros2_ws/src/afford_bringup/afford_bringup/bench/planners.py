"""`afford bench planners`: the paper's Table 4 experiments on the grid world.

Four experiments (robots x targets):
  agent_scale     15 x {5, 10, 15}
  equal           N x N, N in {3, 5, 6, 10, 12}
  generalization  10 x {5, 7, 10, 12, 15}   (the paper's text also calls it Proportional-Scale)
  target_scale    5 x {5, 7, 10, 12, 15}
x the five target patterns, each planner on the same seeded scenarios, batched per
configuration. As in the paper the grids are large for the step budget, so the measure is
throughput: the fraction of targets completed within max_steps (and the makespan of the
episodes that finish). The default run is short (32 x 32, 10% obstacles, 2 seeds, 40 steps);
--full uses 64 x 64, 10 seeds and 100 steps.
Prints a table, writes --json and, when asked (--png), a Figure-7-like bar chart.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

EXPERIMENTS = {
    "agent_scale": [(15, m) for m in (5, 10, 15)],
    "equal": [(n, n) for n in (3, 5, 6, 10, 12)],
    "generalization": [(10, m) for m in (5, 7, 10, 12, 15)],
    "target_scale": [(5, m) for m in (5, 7, 10, 12, 15)],
}
DEFAULT_PLANNERS = ("greedy", "affordance", "cbba")


def add_options(parser) -> None:
    from afford_bringup.argtypes import count, fraction
    from sim_node.choices import GRID_PATTERNS as PATTERNS

    g = parser
    g.add_argument("--experiments", nargs="+", choices=sorted(EXPERIMENTS), help="default: all four")
    g.add_argument("--patterns", nargs="+", choices=PATTERNS, help="default: all five")
    g.add_argument("--planners", nargs="+", help=f"default: {' '.join(DEFAULT_PLANNERS)} (also sga, exact, module:Class)")
    g.add_argument("--seeds", type=count, help="scenarios per configuration (default 2; --full 10)")
    g.add_argument("--grid", type=count, nargs=2, metavar=("W", "H"), help="grid size (default 32 32; --full 64 64)")
    g.add_argument("--obstacle-fraction", type=fraction, default=0.1, help="random obstacles (default 0.1)")
    g.add_argument("--steps", type=count, help="max_steps per episode (default 40; --full 100)")
    g.add_argument("--full", action="store_true", help="the larger sizes: 64 x 64, 10 seeds, 100 steps")
    g.add_argument("--png", metavar="PATH", help="also draw the Figure-7-like bar chart here")


def _settings(args) -> dict:
    from sim_node.choices import GRID_PATTERNS as PATTERNS

    full = bool(getattr(args, "full", False))
    return {
        "experiments": args.experiments or list(EXPERIMENTS),
        "patterns": args.patterns or list(PATTERNS),
        "planners": args.planners or list(DEFAULT_PLANNERS),
        "seeds": args.seeds or (10 if full else 2),
        "grid": list(args.grid or ((64, 64) if full else (32, 32))),
        "obstacles": args.obstacle_fraction,
        "steps": args.steps or (100 if full else 40),
    }


def measure(settings: dict, progress=print) -> dict:
    """Every (experiment, configuration, pattern, planner): target rate over the seeds."""
    import numpy as np

    from policies.registry import check_policy_name, make_policy
    from sim_node.episode import EpisodeResult, play
    from sim_node.errors import ConfigError
    from sim_node.grid import to_movingai
    from sim_node.grid_patterns import PATTERNS, generate_grid, random_obstacles
    from sim_node.world import make_world

    for name in settings["planners"]:
        check_policy_name(name)
    for p in settings["patterns"]:
        if p not in PATTERNS:
            raise ConfigError(f"--patterns: unknown pattern {p!r}; patterns: {', '.join(PATTERNS)}")
    w, h = settings["grid"]
    # One map for the whole run, so every configuration's seeds run as one batch.
    grid = random_obstacles(w, h, settings["obstacles"], np.random.default_rng(12345))
    with tempfile.TemporaryDirectory(prefix="afford_bench_") as folder:
        tmp = Path(folder) / "bench.map"
        tmp.write_text(to_movingai(grid))
        scenarios = {
            (n, m, pattern): [
                generate_grid(pattern, n, m, map_file=tmp, seed=1000 * s + 7, max_steps=settings["steps"])
                for s in range(settings["seeds"])
            ]
            for exp in settings["experiments"]
            for n, m in EXPERIMENTS[exp]
            for pattern in settings["patterns"]
        }
    rows = []
    start = time.perf_counter()
    total = sum(len(EXPERIMENTS[e]) for e in settings["experiments"]) * len(settings["patterns"])
    done = 0
    for exp in settings["experiments"]:
        for n, m in EXPERIMENTS[exp]:
            for pattern in settings["patterns"]:
                batch = scenarios[(n, m, pattern)]
                for name in settings["planners"]:
                    policy = make_policy(name)
                    policy.reset()
                    world = make_world(batch)
                    t0 = time.perf_counter()
                    play(world, policy.act)
                    wall = time.perf_counter() - t0
                    results = [EpisodeResult.from_world(world, s, env=k) for k, s in enumerate(batch)]
                    finished = [r.makespan for r in results if r.targets_completed == r.targets_total]
                    rows.append(
                        {
                            "experiment": exp,
                            "robots": n,
                            "targets": m,
                            "pattern": pattern,
                            "planner": name,
                            "completion": sum(r.targets_completed for r in results) / sum(r.targets_total for r in results),
                            "finished_episodes": len(finished),
                            "mean_makespan_finished": float(np.mean(finished)) if finished else None,
                            "travel": float(world.travel.sum() / len(batch)),
                            "wall_s": wall,
                        }
                    )
                done += 1
                progress(f"[{done}/{total}] {exp} {n}x{m} {pattern}: " + ", ".join(
                    f"{r['planner']} {100 * r['completion']:.1f}%" for r in rows[-len(settings['planners']):]
                ))  # fmt: skip
    return {"settings": settings, "rows": rows, "wall_s": time.perf_counter() - start}


def summary(data: dict) -> dict:
    """Mean completion per (experiment, planner) and overall, plus the affordance gap."""
    out: dict = {}
    for r in data["rows"]:
        for key in ((r["experiment"], r["planner"]), ("overall", r["planner"])):
            out.setdefault(key, []).append(r["completion"])
    return {f"{e}/{p}": sum(v) / len(v) for (e, p), v in out.items()}


def table(data: dict) -> str:
    planners = data["settings"]["planners"]
    means = summary(data)
    lines = [f"{'experiment':<16}" + "".join(f"{p:>12}" for p in planners)]
    for exp in data["settings"]["experiments"] + ["overall"]:
        lines.append(f"{exp:<16}" + "".join(f"{100 * means[f'{exp}/{p}']:>11.1f}%" for p in planners))
    by_pattern: dict = {}
    for r in data["rows"]:
        by_pattern.setdefault((r["pattern"], r["planner"]), []).append(r["completion"])
    lines.append("")
    lines.append(f"{'pattern':<16}" + "".join(f"{p:>12}" for p in planners))
    for pattern in data["settings"]["patterns"]:
        vals = [sum(by_pattern[(pattern, p)]) / len(by_pattern[(pattern, p)]) for p in planners]
        lines.append(f"{pattern:<16}" + "".join(f"{100 * v:>11.1f}%" for v in vals))
    return "\n".join(lines)


def chart(data: dict, path: str | Path) -> None:
    """Figure 7's layout: completion per configuration for each experiment, the overall
    summary, and the affordance heuristic's gap to the other planners."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    s = data["settings"]
    planners = s["planners"]
    exps = s["experiments"]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    axes = axes.ravel()
    colours = plt.cm.tab10(np.arange(len(planners)))
    width = 0.8 / len(planners)
    for ax, exp in zip(axes, exps):
        configs = EXPERIMENTS[exp]
        for k, p in enumerate(planners):
            vals = [
                np.mean([r["completion"] for r in data["rows"] if r["experiment"] == exp and (r["robots"], r["targets"]) == c and r["planner"] == p])
                for c in configs
            ]  # fmt: skip
            ax.bar(np.arange(len(configs)) + k * width, 100 * np.array(vals), width, label=p, color=colours[k])
        ax.set_xticks(np.arange(len(configs)) + 0.4 - width / 2, [f"{n}x{m}" for n, m in configs])
        ax.set_title(exp.replace("_", " "))
        ax.set_ylabel("targets completed (%)")
        ax.set_ylim(0, 105)
    means = summary(data)
    ax = axes[4]
    for k, p in enumerate(planners):
        vals = [means[f"{e}/{p}"] for e in exps + ["overall"]]
        ax.bar(np.arange(len(vals)) + k * width, 100 * np.array(vals), width, label=p, color=colours[k])
    ax.set_xticks(np.arange(len(exps) + 1) + 0.4 - width / 2, [e.replace("_", "\n") for e in exps] + ["overall"])
    ax.set_title("completion summary")
    ax.set_ylim(0, 105)
    ax = axes[5]
    others = [p for p in planners if p != "affordance"]
    if "affordance" in planners and others:
        for k, p in enumerate(others):
            vals = [100 * (means[f"{e}/affordance"] - means[f"{e}/{p}"]) for e in exps + ["overall"]]
            ax.bar(np.arange(len(vals)) + k * 0.8 / len(others), vals, 0.8 / len(others), label=f"affordance - {p}")
        ax.axhline(0, color="black", lw=0.8)
        ax.set_xticks(np.arange(len(exps) + 1) + 0.4 - 0.4 / len(others), [e.replace("_", "\n") for e in exps] + ["overall"])
        ax.set_ylabel("completion gap (points)")
        ax.legend(fontsize=8)
    ax.set_title("affordance heuristic vs baselines")
    axes[4].legend(fontsize=8, loc="lower right")
    w, h = s["grid"]
    fig.suptitle(f"afford bench planners: {w}x{h} grid, {s['obstacles']:.0%} obstacles, {s['seeds']} seeds, {s['steps']} steps")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run(args) -> dict:
    from afford_bringup.report import check_out

    check_out(args.png, "--png")
    settings = _settings(args)
    data = measure(settings)
    print(table(data))
    if args.png:
        chart(data, args.png)
        print(f"chart {args.png}")
    else:
        print("(--png FILE draws the Figure-7-like chart)")
    print(f"{data['wall_s']:.0f} s")
    data["summary"] = summary(data)
    return data
