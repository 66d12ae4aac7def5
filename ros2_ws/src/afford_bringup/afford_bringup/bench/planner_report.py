"""The figures of `afford bench planners` from its rows: means with 95% confidence
intervals (summary.json), the console tables, and Figure 7's panels per world (PNG)."""

from __future__ import annotations

import math
from pathlib import Path

from .planner_suite import EXPERIMENTS, OPTIMALITY


def mean_ci(values: list[float]) -> dict:
    """Mean, the half-width of its 95% confidence interval (Student's t; None under two
    values) and the count."""
    vals = [float(v) for v in values]
    n = len(vals)
    if n == 0:
        return {"mean": None, "ci95": None, "n": 0}
    mean = sum(vals) / n
    if n < 2:
        return {"mean": mean, "ci95": None, "n": n}
    from scipy.stats import t

    sd = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1))
    return {"mean": mean, "ci95": float(t.ppf(0.975, n - 1)) * sd / math.sqrt(n), "n": n}


def _group(rows: list[dict], keys: tuple[str, ...], field: str) -> dict:
    out: dict = {}
    for r in rows:
        value = r.get(field)
        if value in ("", None):
            continue
        node = out
        for k in keys[:-1]:
            node = node.setdefault(r[k], {})
        node.setdefault(r[keys[-1]], []).append(float(value))
    return out


def _ci_tree(tree):
    if isinstance(tree, list):
        return mean_ci(tree)
    return {k: _ci_tree(v) for k, v in tree.items()}


def summary(rows: list[dict], settings: dict) -> dict:
    """Means with 95% CIs: completion, throughput, makespan (finished episodes), gap to the
    optimum, per world x experiment x planner, per world x pattern x planner, overall per
    world; the optimality experiment per planner (gap, share at the optimum)."""
    table4 = [r for r in rows if r["experiment"] != "optimality"]
    out: dict = {"settings": settings}
    for field in ("completion", "throughput", "makespan", "travel", "plan_ms_per_decision", "plan_ms_peak", "gap"):
        out[field] = _ci_tree(_group(table4, ("world", "experiment", "planner"), field))
        overall = _ci_tree(_group(table4, ("world", "planner"), field))
        for world, by_planner in overall.items():
            out[field].setdefault(world, {})["overall"] = by_planner
    out["completion_by_pattern"] = _ci_tree(_group(table4, ("world", "pattern", "planner"), "completion"))
    out["gap_common"] = _common_gaps(table4, settings["planners"])
    out["timing"] = {
        p: {
            "ms_per_decision": sum(float(r["plan_ms_per_decision"]) for r in mine) / len(mine),
            "peak_ms": max(float(r.get("plan_ms_peak") or 0.0) for r in mine),
        }
        for p in settings["planners"]
        if (mine := [r for r in rows if r["planner"] == p])
    }
    talk = [r for r in table4 if r.get("messages") not in ("", None)]
    if talk:
        out["messages"] = _ci_tree(_group(talk, ("world", "planner"), "messages"))
        out["rounds"] = _ci_tree(_group(talk, ("world", "planner"), "rounds"))
    small = [r for r in rows if r["experiment"] == "optimality"]
    if small:
        opt = {}
        for planner, gaps in _group(small, ("planner",), "gap").items():
            opt[planner] = {
                **mean_ci(gaps),
                "max": max(gaps),
                "at_optimum": sum(g <= 1e-9 for g in gaps) / len(gaps),
                "plan_ms_per_decision": mean_ci([float(r["plan_ms_per_decision"]) for r in small if r["planner"] == planner])["mean"],
            }
        out["optimality"] = opt
    return out


def _common_gaps(rows: list[dict], planners: list[str]) -> dict:
    """Per world and planner, the makespan gap to the optimum (or bound) over the Table 4
    episodes that every planner finished: the same scenarios for all, so a planner that
    finishes harder episodes is not charged for them."""
    by_scenario: dict = {}
    for r in rows:
        if r.get("gap") not in ("", None):
            key = (r["world"], r["experiment"], r["robots"], r["targets"], r["pattern"], r["seed"])
            by_scenario.setdefault(key, {})[r["planner"]] = float(r["gap"])
    out: dict = {}
    for key, gaps in by_scenario.items():
        if all(p in gaps for p in planners):
            for p in planners:
                out.setdefault(key[0], {}).setdefault(p, []).append(gaps[p])
    return _ci_tree(out)


def short(label: str) -> str:
    """A planner label for a table's column (affordance/euclidean=true: affordance-eucl)."""
    return label.replace("/euclidean=true", "-eucl")


def _pct(x) -> str:
    return "   -  " if x is None else f"{100 * x:5.1f}%"


def tables(data: dict) -> str:
    s = data["settings"]
    planners = s["planners"]
    width = max(12, max(len(short(p)) for p in planners) + 2)
    lines = []
    for world in s["worlds"]:
        comp = data["completion"].get(world)
        if not comp:
            continue
        lines.append(f"{world}: target completion within the step budget (mean over seeds and sizes)")
        far = data.get("path_vs_straight", {}).get(world)
        if far:
            lines.append(
                f"  path and straight-line distance order two targets differently {100 * far['disagree']:.1f}% of the"
                f" time; paths are {far['detour']:.2f} x the straight line"
            )
        lines.append(f"{'experiment':<16}" + "".join(f"{short(p):>{width}}" for p in planners))
        for exp in [e for e in s["experiments"] if e in comp] + ["overall"]:
            cells = [comp[exp].get(p, {}).get("mean") for p in planners]
            lines.append(f"{exp:<16}" + "".join(f"{_pct(c):>{width}}" for c in cells))
        common = data.get("gap_common", {}).get(world)
        if common:
            n = next(iter(common.values()))["n"]
            lines.append(
                f"{'gap (common)':<16}" + "".join(f"{_pct(common.get(p, {}).get('mean')):>{width}}" for p in planners)
                + f"   makespan over the optimum, the {n} episodes every planner finished"
            )  # fmt: skip
        by_pattern = data["completion_by_pattern"].get(world, {})
        lines.append(f"{'pattern':<16}" + "".join(f"{short(p):>{width}}" for p in planners))
        for pattern in s["patterns"]:
            cells = [by_pattern.get(pattern, {}).get(p, {}).get("mean") for p in planners]
            lines.append(f"{pattern:<16}" + "".join(f"{_pct(c):>{width}}" for c in cells))
        lines.append("")
    if data.get("timing"):
        lines.append("planning time: mean per decision (robot-tick), and the longest tick per environment")
        lines.append(f"{'planner':<{width}}{'ms/decision':>13}{'peak ms':>10}")
        for p in planners:
            t = data["timing"].get(p)
            if t is not None:
                lines.append(f"{short(p):<{width}}{t['ms_per_decision']:>13.3f}{t['peak_ms']:>10.1f}")
        lines.append("")
    if "optimality" in data:
        lines.append("small instances: executed makespan against the proven optimum")
        lines.append(f"{'planner':<{width}}{'mean gap':>10}{'95% CI':>10}{'max':>8}{'at optimum':>12}{'ms/decision':>13}")
        for p in planners:
            o = data["optimality"].get(p)
            if o is None:
                continue
            ci = "" if o["ci95"] is None else f"+-{100 * o['ci95']:.1f}"
            lines.append(
                f"{short(p):<{width}}{100 * o['mean']:>9.2f}%{ci:>10}{100 * o['max']:>7.1f}%{100 * o['at_optimum']:>11.0f}%"
                f"{o['plan_ms_per_decision']:>13.3f}"
            )
    return "\n".join(lines).rstrip()


def _size(row: dict) -> tuple[int, int]:
    return int(row["robots"]), int(row["targets"])


def charts(data: dict, rows: list[dict], folder: Path) -> list[Path]:
    """Figure 7 per world: completion per configuration of each experiment, the summary,
    the affordance heuristic's and lns's gaps to the other planners, and (where the
    optimality experiment ran) every planner's makespan gap to the optimum."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    s = data["settings"]
    planners = s["planners"]
    colours = plt.cm.tab10(np.arange(len(planners)))
    width = 0.8 / len(planners)
    written = []
    for world in s["worlds"]:
        comp = data["completion"].get(world)
        if not comp:
            continue
        exps = [e for e in s["experiments"] if e in comp]
        gaps = [a for a in ("affordance", "lns") if a in planners and len(planners) > 1]
        common = data.get("gap_common", {}).get(world)
        extra = ["summary", *gaps] + (["optimality"] if "optimality" in data and world == s["worlds"][0] else [])
        if "optimality" not in extra and common:
            extra.append("common")
        panels = len(exps) + len(extra)
        cols = min(4, panels)
        nrows = math.ceil(panels / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.6 * nrows), squeeze=False)
        axes = list(axes.ravel())
        for ax in axes[panels:]:
            ax.set_visible(False)
        mine = [r for r in rows if r["world"] == world and r["experiment"] != "optimality"]
        for ax, exp in zip(axes, exps):
            configs = EXPERIMENTS[exp]
            for k, p in enumerate(planners):
                vals = []
                for n, m in configs:
                    v = [float(r["completion"]) for r in mine if r["experiment"] == exp and r["planner"] == p and _size(r) == (n, m)]
                    vals.append(100 * sum(v) / len(v) if v else np.nan)
                ax.bar(np.arange(len(configs)) + k * width, vals, width, label=short(p), color=colours[k])
            ax.set_xticks(np.arange(len(configs)) + 0.4 - width / 2, [f"{n}x{m}" for n, m in configs])
            ax.set_title(exp.replace("_", " "))
            ax.set_ylabel("targets completed (%)")
            ax.set_ylim(0, 105)
        k0 = len(exps)
        ax = axes[k0]
        groups = exps + ["overall"]
        for k, p in enumerate(planners):
            means = [comp[g].get(p, {}) for g in groups]
            ax.bar(
                np.arange(len(groups)) + k * width, [100 * (c.get("mean") or np.nan) for c in means], width,
                yerr=[100 * (c.get("ci95") or 0.0) for c in means], label=short(p), color=colours[k], capsize=2,
            )  # fmt: skip
        ax.set_xticks(np.arange(len(groups)) + 0.4 - width / 2, [g.replace("_", "\n") for g in groups], fontsize=7)
        ax.set_title("completion summary (95% CI)")
        ax.set_ylim(0, 105)
        handles, labels = ax.get_legend_handles_labels()
        for slot, a in enumerate(gaps):
            # the paper's panel (f): the affordance heuristic against greedy and CBBA; lns against every other
            others = [b for b in (("greedy", "cbba") if a == "affordance" else planners) if b in planners and b != a]
            ax = axes[k0 + 1 + slot]
            for k, b in enumerate(others):
                vals = [100 * ((comp[g].get(a, {}).get("mean") or np.nan) - (comp[g].get(b, {}).get("mean") or np.nan)) for g in groups]
                step = 0.8 / len(others)
                ax.bar(np.arange(len(groups)) + k * step, vals, step, label=f"{a} - {short(b)}", color=colours[planners.index(b)])
            ax.axhline(0, color="black", lw=0.8)
            ax.set_xticks(np.arange(len(groups)) + 0.4 - 0.4 / len(others), [g.replace("_", "\n") for g in groups], fontsize=7)
            ax.set_ylabel("completion gap (points)")
            ax.legend(fontsize=6)
            ax.set_title(f"{a} against the others")
        def gap_panel(ax, gaps_of: dict) -> list[dict]:
            present = [p for p in planners if p in gaps_of]
            o = [gaps_of[p] for p in present]
            ax.bar(
                np.arange(len(present)), [100 * x["mean"] for x in o], 0.6, yerr=[100 * (x["ci95"] or 0.0) for x in o],
                color=[colours[planners.index(p)] for p in present], capsize=3,
            )  # fmt: skip
            ax.set_xticks(np.arange(len(present)), [short(p) for p in present], fontsize=7, rotation=20)
            ax.set_ylabel("makespan over the optimum (%)")
            return o

        if "optimality" in extra:
            ax = axes[k0 + 1 + len(gaps)]
            gap_panel(ax, data["optimality"])
            sizes = s.get("optimality_sizes") or OPTIMALITY
            ax.set_title(f"gap to the optimum ({len(sizes)} sizes, {min(n for n, _ in sizes)}-{max(n for n, _ in sizes)} robots)")
        if "common" in extra:
            ax = axes[k0 + 1 + len(gaps)]
            o = gap_panel(ax, common)
            ax.set_title(f"gap to the optimum ({o[0]['n']} episodes all finished)")
        seeds = s["seeds"]
        fig.suptitle(f"afford bench planners: {world}, {seeds} seed{'s' if seeds != 1 else ''} per configuration")
        fig.tight_layout(rect=(0, 0, 1, 0.93))
        fig.legend(handles, labels, loc="upper center", ncol=len(planners), fontsize=8, bbox_to_anchor=(0.5, 0.955), frameon=False)
        path = folder / f"fig7_{world}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        written.append(path)
    return written
