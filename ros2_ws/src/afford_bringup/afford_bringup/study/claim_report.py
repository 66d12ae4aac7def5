"""The claim study's analysis and report: per cell and threshold, the env steps, PPO
updates and seconds each run took, and the baseline / affordance ratio with a bootstrap
95% confidence interval; one plot per threshold; the verdict.

Thresholds: the paper's three (4.75 targets, 100-step episodes, reward 20), and the same
scaled to each cell's final level: the paper's thresholds stand in a proportion to its
final level (Table 2's affordance row: 98.2% of 5 targets, 40.6 steps, reward 49.75), and
the scaled threshold keeps that proportion to the cell's own final level (the mean of
the last 5 evaluations of all its runs, both observations), so that a world where
episodes end in 16 steps is not judged at 6 times its final length (a cell whose final
reward is 0 or less has no scaled reward threshold: a proportion of it would lie above it). A threshold counts
at its first crossing, and held: at the first evaluation from which 5 in a row meet it.

A run that never meets a threshold enters the ratio with its whole training (a lower bound
of its crossing), and the ratio is then marked censored; where no run of either
observation meets it, there is no ratio (never met).
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from .claim import CELL, CELLS, OBSERVATIONS, ClaimRun, ClaimSettings
from .plan import THRESHOLDS

PAPER_FINAL = {"targets": 0.982 * 5, "steps": 40.6, "reward": 49.75}  # Table 2, affordance MAPPO
PAPER_RATIO = (1.6, 1.9)
HOLD = 5
LAST = 5  # evaluations that make a cell's final level
RULES = {"first": 1, "held": HOLD}
NAMES = {"targets": "4.75 targets", "steps": "100 steps", "reward": "reward 20"}
AXES = ("env_steps", "updates", "wall_s")


def crossing(rows: list[dict], key: str, threshold: float, side: str, hold: int) -> dict | None:
    """The first row from which `hold` evaluations in a row meet the threshold, or None."""
    ok = [(r[key] >= threshold) if side == "above" else (r[key] <= threshold) for r in rows]
    for i in range(len(rows) - hold + 1):
        if all(ok[i : i + hold]):
            return rows[i]
    return None


def final_level(logs: list[list[dict]], metric: str) -> float:
    return statistics.fmean(statistics.fmean(r[f"sample_{metric}"] for r in rows[-LAST:]) for rows in logs)


def bootstrap_ratio(base: list[float], aff: list[float], draws: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """mean(base) / mean(aff) and its 95% interval, the seeds of each resampled with replacement."""
    import numpy as np

    rng = np.random.default_rng(seed)
    b, a = np.asarray(base, float), np.asarray(aff, float)
    rb = b[rng.integers(0, len(b), (draws, len(b)))].mean(1)
    ra = a[rng.integers(0, len(a), (draws, len(a)))].mean(1)
    lo, hi = np.percentile(rb / ra, [2.5, 97.5])
    return float(b.mean() / a.mean()), float(lo), float(hi)


def analyse(folder: Path, settings: ClaimSettings, plan: list[ClaimRun]) -> dict:
    logs: dict[str, dict[str, list[list[dict]]]] = {}
    for r in plan:
        rows = json.loads((folder / "runs" / f"{r.name}.json").read_text())
        logs.setdefault(r.cell.key, {}).setdefault(r.observation, []).append(rows)
    cells = {}
    for key in [c.key for c in CELLS if c.key in logs]:
        by_obs = logs[key]
        both = [rows for obs in OBSERVATIONS for rows in by_obs.get(obs, [])]
        final = {m: final_level(both, m) for m in THRESHOLDS}
        thresholds = {}
        for metric, (value, side) in THRESHOLDS.items():
            scaled = final[metric] * value / PAPER_FINAL[metric]
            for name, t in ((metric, value), (f"{metric}_scaled", scaled)):
                # a proportion of a final reward of 0 or less is no level on the way up to it
                undefined = name == "reward_scaled" and final[metric] <= 0
                thresholds[name] = {rule: _undefined() if undefined else _cell_threshold(by_obs, metric, t, side, hold)
                                    for rule, hold in RULES.items()}  # fmt: skip
                for entry in thresholds[name].values():
                    entry["threshold"] = t
        cells[key] = {"label": CELL[key].label, "group": CELL[key].group, "final": final, "thresholds": thresholds,
                      "seeds": {obs: len(by_obs.get(obs, [])) for obs in OBSERVATIONS}}  # fmt: skip
    return {"settings": settings.to_dict(), "runs": [r.name for r in plan], "cells": cells, "paper_ratio": PAPER_RATIO}


def _undefined() -> dict:
    empty = {"reached": 0, **{x: [] for x in AXES}, **{f"{x}_or_total": [] for x in AXES}}
    return {**{obs: dict(empty) for obs in OBSERVATIONS}, "ratio": {x: {"undefined": True} for x in AXES}}


def _cell_threshold(by_obs: dict, metric: str, t: float, side: str, hold: int) -> dict:
    out: dict = {}
    for obs in OBSERVATIONS:
        hits = [crossing(rows, f"sample_{metric}", t, side, hold) for rows in by_obs.get(obs, [])]
        out[obs] = {
            "reached": sum(h is not None for h in hits),
            **{x: [h[x] if h else None for h in hits] for x in AXES},
            # the lower bound a run that never met it enters the ratio with: its whole training
            **{f"{x}_or_total": [(h or rows[-1])[x] for h, rows in zip(hits, by_obs.get(obs, []))] for x in AXES},
        }
    ratio = {}
    b, a = out["baseline"], out["affordance"]
    for x in AXES:
        if not b[f"{x}_or_total"] or not a[f"{x}_or_total"]:
            ratio[x] = None
            continue
        if 0 in b["env_steps"] or 0 in a["env_steps"]:  # the untrained actor meets it: not a crossing
            ratio[x] = {"before_training": True}
            continue
        if b["reached"] == 0 and a["reached"] == 0:  # a ratio of the two trainings' lengths says nothing
            ratio[x] = {"never": True}
            continue
        mean, lo, hi = bootstrap_ratio(b[f"{x}_or_total"], a[f"{x}_or_total"])
        censored = b["reached"] < len(b[x]) or a["reached"] < len(a[x])
        ratio[x] = {"mean": mean, "ci": [lo, hi], "censored": censored}
    out["ratio"] = ratio
    return out


def verdict_of(ratio: dict | None) -> str:
    if ratio is None:
        return "not measurable"
    if ratio.get("before_training"):
        return "met before training"
    if ratio.get("never"):
        return "never met (either observation)"
    if ratio.get("undefined"):
        return "not defined (a final reward of 0 or less)"
    lo, hi = ratio["ci"]
    if ratio["censored"]:
        return "censored (a run never met it)"
    if hi < 1.0:
        return "slower with affordances"
    if lo <= 1.0:
        return "no clear speed-up"
    if hi < PAPER_RATIO[0]:
        return "a speed-up, below the paper's"
    if lo > PAPER_RATIO[1]:
        return "a speed-up, above the paper's"
    return "the paper's speed-up"


def _fmt_runs(entry: dict, x: str) -> str:
    got = [v for v in entry[x] if v is not None]
    if not entry[x]:
        return "-"
    if not got:
        return "never"
    text = f"{statistics.fmean(got):,.0f}" if x != "wall_s" else f"{statistics.fmean(got):,.1f}"
    return text + ("" if len(got) == len(entry[x]) else f" ({len(got)}/{len(entry[x])})")


def _fmt_ratio(r: dict | None) -> str:
    if r is None or r.get("before_training") or r.get("never") or r.get("undefined"):
        return "-"
    return f"{r['mean']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}]" + (" (c)" if r["censored"] else "")


def markdown_tables(res: dict, heading: str = "##") -> list[str]:
    lines = []
    for kind, title in (("", "the paper's thresholds"), ("_scaled", "the thresholds scaled to each cell's final level")):
        lines += [
            f"{heading} Env steps to {title}",
            "",
            "Mean env steps of the runs that met it (how many, when not all), and baseline / affordance ratios with"
            " their bootstrap 95% interval, of env steps, PPO updates and seconds; (c): censored.",
            "",
            "| cell | threshold | rule | baseline | affordance | ratio (env steps) | ratio (updates) | ratio (seconds) | verdict |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for cell in res["cells"].values():
            for metric in THRESHOLDS:
                name = metric + kind
                for rule in RULES:
                    e = cell["thresholds"][name][rule]
                    shown = f"{NAMES[metric]}" if not kind else f"{metric} {e['threshold']:.3g}"
                    r = e["ratio"]
                    lines.append(
                        f"| {cell['label']} | {shown} | {rule} | {_fmt_runs(e['baseline'], 'env_steps')}"
                        f" | {_fmt_runs(e['affordance'], 'env_steps')} | {_fmt_ratio(r['env_steps'])}"
                        f" | {_fmt_ratio(r['updates'])} | {_fmt_ratio(r['wall_s'])} | {verdict_of(r['env_steps'])} |"
                    )
        lines.append("")
    return lines


def _majority(cell: dict, kind: str, rule: str) -> str:
    votes = [verdict_of(cell["thresholds"][m + kind][rule]["ratio"]["env_steps"]) for m in THRESHOLDS]
    return max(votes, key=votes.count)


def verdict(res: dict) -> str:
    """Where the paper's 1.6-1.9x holds and where not, in words: per cell, the verdict most
    of its three thresholds get, for the paper's and the scaled thresholds, first and held."""
    speedup = ("the paper's speed-up", "a speed-up, above the paper's")
    holds, lines = [], []
    for cell in res["cells"].values():
        said = {(kind, rule): _majority(cell, kind, rule) for kind in ("", "_scaled") for rule in RULES}
        if any(v in speedup for v in said.values()):
            holds.append(cell["label"])
        ratios = ", ".join(
            f"{NAMES[m]} {_fmt_ratio(cell['thresholds'][m]['first']['ratio']['env_steps'])}" for m in THRESHOLDS
        )
        lines.append(
            f"- {cell['label']}: at the paper's thresholds {said[('', 'first')]} (first crossing),"
            f" {said[('', 'held')]} (held); at the scaled ones {said[('_scaled', 'first')]} and"
            f" {said[('_scaled', 'held')]}. Baseline / affordance env steps at first crossing: {ratios}."
        )
    head = (
        "The paper's 1.6-1.9x fewer env steps (or more) holds, for most of the three thresholds under at least one"
        f" counting, in: {'; '.join(holds)}; it does not in the other cells."
        if holds else "The paper's 1.6-1.9x fewer env steps holds in none of the cells, under either counting."
    )  # fmt: skip
    return head + " Per cell (the verdict most of its three thresholds get; ratios with their 95% interval):\n\n" + "\n".join(lines)


def plots(folder: Path, res: dict) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    keys = list(res["cells"])
    for kind in ("", "_scaled"):
        for metric in THRESHOLDS:
            name = metric + kind
            fig, ax = plt.subplots(figsize=(9, 4))
            ax.axhspan(*PAPER_RATIO, color="tab:green", alpha=0.15, label="the paper's 1.6-1.9x")
            ax.axhline(1.0, color="grey", linewidth=1)
            for shift, (rule, marker) in zip((-0.12, 0.12), (("first", "o"), ("held", "s"))):
                for i, key in enumerate(keys):
                    r = res["cells"][key]["thresholds"][name][rule]["ratio"]["env_steps"]
                    if r is None or r.get("before_training") or r.get("never") or r.get("undefined"):
                        continue
                    lo, hi = r["ci"]
                    ax.errorbar(i + shift, r["mean"], yerr=[[r["mean"] - lo], [hi - r["mean"]]], fmt=marker,
                                color="tab:blue" if rule == "first" else "tab:orange", mfc="none" if r["censored"] else None,
                                label=f"{rule} crossing" if i == 0 else None, capsize=3)  # fmt: skip
            ax.set_xticks(range(len(keys)), keys, fontsize=8)
            ax.set_xlim(-0.6, len(keys) - 0.4)
            ax.set_ylabel("baseline / affordance env steps")
            title = NAMES[metric] if not kind else f"{metric}, scaled to each cell's final level"
            ax.set_title(f"Affordance speed-up to {title}\n(95% bootstrap interval; open: censored; missing: met"
                         " before training or never met)", fontsize=10)  # fmt: skip
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3, axis="y")
            fig.tight_layout()
            fig.savefig(folder / f"claim_{name}.png", dpi=100)
            plt.close(fig)
            files[name] = f"claim_{name}.png"
    return files


def write_report(folder: Path, settings: ClaimSettings, plan: list[ClaimRun], wall: dict | None = None) -> dict:
    """wall: the study's wall time so far (runner._Wall.so_far())."""
    res = analyse(folder, settings, plan)
    res["figures"] = plots(folder, res)
    res["verdict"] = verdict(res)
    res["wall"] = wall or {}
    (folder / "results.json").write_text(json.dumps(res, indent=1) + "\n")
    s = settings
    lines = [
        "# Does the affordance observation halve the samples?",
        "",
        f"Written by `afford study claim`: {s.core_seeds} seeds per observation in the core cells, {s.factor_seeds} in"
        f" the one-factor cells, {s.steps:,} env steps per run times its cell's budget ("
        + ", ".join(f"{c.key} {c.budget:g}" for c in CELLS) + "), the paper's hyperparameters (lr 3e-4, 10 epochs,"
        f" {s.envs} environments, two 64-unit layers), {s.rollout}-step rollouts unless the cell says otherwise, and"
        f" {s.eval_episodes} sampled episodes evaluated every {s.eval_every:,} env steps (every update when an update"
        " is longer). Cells: " + "; ".join(f"{c.key}: {c.label}" for c in CELLS) + ".",
        "",
        *([f"The study took {res['wall']['study_wall_s'] / 60:.1f} minutes of wall time in all"
           f" ({res['wall']['calls']} call{'s' if res['wall']['calls'] > 1 else ''} of `afford study claim`, each"
           " resuming the last; calls.json), every run's training and evaluations included.", ""]
          if res["wall"] else []),  # fmt: skip
        "## Verdict",
        "",
        res["verdict"],
        "",
        "Final levels (the last 5 evaluations, both observations): "
        + "; ".join(f"{c['label']} {c['final']['targets']:.2f} targets in {c['final']['steps']:.1f} steps"
                    for c in res["cells"].values()) + ".",  # fmt: skip
        "",
        *markdown_tables(res),
        *[f"![{name}]({file})" for name, file in res["figures"].items()],
        "",
    ]
    (folder / "report.md").write_text("\n".join(lines))
    return res
