"""The study's report: tables with the paper's numbers beside ours, a sentence on each,
the figures, and results.json (per-seed values, mean and std)."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from afford_bringup.viz.curves import first_reaching

from .plan import BY_KEY, MODELS, THRESHOLDS, Run, Settings

# The paper's figures (Section 6, Appendix D). Threshold crossings are in its "training
# steps" (Figure 2's text; Figure 4's text calls the same numbers iterations); None: never.
PAPER_CROSSINGS = {
    "affordance": {"targets": 12_000, "steps": 12_000, "reward": 17_000},
    "baseline": {"targets": 18_700, "steps": 22_900, "reward": 29_900},
    "global": {"targets": 20_300, "steps": 32_600, "reward": 400},
    "global_affordance": {"targets": None, "steps": None, "reward": 400},
}
PAPER_HOURS = {"affordance": {"steps": 8.7, "targets": 7.9, "reward": 9.0}, "baseline": {"steps": 26.5, "targets": 26.1, "reward": 26.5}}
PAPER_TABLE2 = {
    "affordance": {"target_rate": (98.2, 1.4), "avg_steps": (40.6, 2.7), "avg_reward": (49.75, 1.19), "exec_time_s": (0.072, 0.005)},
    "baseline": {"target_rate": (98.8, 0.4), "avg_steps": (39.9, 0.5), "avg_reward": (50.30, 0.31), "exec_time_s": (0.067, 0.001)},
}
PAPER_TABLE3 = {
    "affordance": PAPER_TABLE2["affordance"],
    "baseline": PAPER_TABLE2["baseline"],
    "global_affordance": {"target_rate": (91.4, 2.0), "avg_steps": (57.3, 5.9), "exec_time_s": (0.097, 0.009)},
    "global": {"target_rate": (71.7, 3.8), "avg_steps": (85.7, 3.6), "exec_time_s": (0.129, 0.005)},
}
METRIC_NAMES = {"targets": "4.75 targets", "steps": "100 steps", "reward": "reward 20"}


def _stats(values: list) -> dict:
    got = [v for v in values if v is not None]
    return {
        "per_seed": values,
        "mean": statistics.fmean(got) if got else None,
        "std": statistics.pstdev(got) if len(got) > 1 else (0.0 if got else None),
        "reached": len(got),
        "seeds": len(values),
    }


def _fmt(s: dict, digits: int = 0, scale: float = 1.0) -> str:
    if s["mean"] is None:
        return "not reached"
    text = f"{s['mean'] * scale:,.{digits}f} +- {s['std'] * scale:,.{digits}f}"
    return text + (f" ({s['reached']}/{s['seeds']} seeds)" if s["reached"] < s["seeds"] else "")


def _before_training(s: dict) -> bool:
    """Every seed met the threshold at the evaluation before any training (env steps 0)."""
    return bool(s["per_seed"]) and all(v == 0 for v in s["per_seed"])


def _said(s: dict, max_steps: int, metric: str) -> str:
    """A crossing's env steps in words: met before training is not a crossing."""
    if _before_training(s):
        capped = metric == "steps" and max_steps <= THRESHOLDS["steps"][0]
        return f"met before training (episodes are capped at {max_steps} steps)" if capped else "met before training"
    return _fmt(s)


def _logs(folder: Path, plan: list[Run]) -> dict[str, list[list[dict]]]:
    logs: dict[str, list[list[dict]]] = {}
    for r in plan:
        logs.setdefault(r.model.key, []).append(json.loads((folder / "runs" / f"{r.name}.json").read_text()))
    return logs


def table1(logs: dict) -> dict:
    """Env steps, PPO updates and wall seconds at which each run first reached each threshold."""
    out = {}
    for key, runs in logs.items():
        out[key] = {
            metric: {
                x: _stats([first_reaching(rows, f"sample_{metric}", t, side, x) for rows in runs])
                for x in ("env_steps", "updates", "wall_s")
            }
            for metric, (t, side) in THRESHOLDS.items()
        }
    for metric in THRESHOLDS:
        for x in ("env_steps", "updates", "wall_s"):
            a, b = out.get("affordance", {}).get(metric, {}).get(x), out.get("baseline", {}).get(metric, {}).get(x)
            if a and b and a["mean"] and b["mean"] is not None:
                out.setdefault("speedup", {}).setdefault(metric, {})[x] = b["mean"] / a["mean"]
    return out


def test_tables(folder: Path, plan: list[Run]) -> dict:
    by_model: dict[str, list[dict]] = {}
    for r in plan:
        by_model.setdefault(r.model.key, []).append(json.loads((folder / "tests" / f"{r.name}.json").read_text()))
    out = {}
    for key, results in by_model.items():
        out[key] = {
            m: _stats([res[m] * (100 if m == "target_rate" else 1) for res in results])
            for m in ("target_rate", "avg_steps", "avg_reward", "exec_time_s")
        }
    return out


def _agreement(ours: float, paper: float, std: float) -> str:
    gap = ours - paper
    if abs(gap) <= max(2 * std, 1e-9):
        return "within two of the paper's standard deviations"
    return f"{'above' if gap > 0 else 'below'} the paper's by {abs(gap):.3g}"


def write_report(folder: Path, settings: Settings, plan: list[Run]) -> dict:
    logs = _logs(folder, plan)
    t1, tests = table1(logs), test_tables(folder, plan)
    figures = _figures(folder, logs)
    t2 = {k: tests[k] for k in ("affordance", "baseline") if k in tests}
    t3 = {k: v for k, v in tests.items() if BY_KEY[k].group in ("main", "global_step")}
    results = {
        "settings": settings.to_dict(),
        "runs": [r.name for r in plan],
        "table1": t1,
        "table2": t2,
        "table3": t3,
        "other_tests": {k: v for k, v in tests.items() if k not in t3},
        "figures": figures,
        "paper": {"crossings": PAPER_CROSSINGS, "hours": PAPER_HOURS, "table2": PAPER_TABLE2, "table3": PAPER_TABLE3},
    }
    (folder / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    rewrite_report(folder, settings, results)
    return results


def rewrite_report(folder: Path, settings: Settings, results: dict) -> None:
    """report.md from the results, with the claim study's tables when FOLDER/claim has them."""
    (folder / "report.md").write_text(_markdown(settings, results) + _claim_section(folder))


def _claim_section(folder: Path) -> str:
    """The claim study's verdict and tables, when `afford study claim --out FOLDER/claim` ran."""
    from .claim_report import markdown_tables

    try:
        claim = json.loads((folder / "claim" / "results.json").read_text())
    except (OSError, ValueError):
        return (
            "\n## The claim on the paper's own terms\n\n`afford study claim --out "
            f"{folder.name}/claim` tests the speed-up on the paper's network and readings; its tables appear here"
            " once it has run.\n"
        )
    lines = ["", "## The claim on the paper's own terms (`afford study claim`, [claim/report.md](claim/report.md))", "",
             claim["verdict"], ""]  # fmt: skip
    return "\n".join(lines + markdown_tables(claim, heading="###"))


def _markdown(settings: Settings, res: dict) -> str:
    t1, t2, t3 = res["table1"], res["table2"], res["table3"]
    lines = [
        "# The paper's results, reproduced",
        "",
        f"Written by `afford study paper`: {settings.seeds} seeds per model, {settings.steps:,} env steps per run of the"
        f" main variants ({settings.side_steps:,} for the mpe world, the ablation and the step-bonus model), the paper's"
        f" hyperparameters (lr 3e-4, 10 epochs, 128 environments, two 64-unit layers), an evaluation of"
        f" {settings.eval_episodes} sampled episodes every {settings.envs * settings.rollout:,} env steps (one PPO update),"
        f" and {settings.test_episodes} unseen scenarios for Tables 2 and 3. Values are mean +- std over seeds.",
        "",
        "## Table 1 and Figures 2 and 4: when each threshold is first reached",
        "",
        "| model | threshold | env steps | PPO updates | wall-clock s (one core) | paper: training steps | paper: hours |",
        "|---|---|---|---|---|---|---|",
    ]
    for key in ("affordance", "baseline", "global", "global_affordance", "global_step", "global_affordance_step",
                "mpe_affordance", "mpe_baseline", "ablation_affordance", "ablation_baseline"):  # fmt: skip
        if key not in t1:
            continue
        for metric in THRESHOLDS:
            row = t1[key][metric]
            same = BY_KEY[key].variant if BY_KEY[key].group in ("main", "global_step") else key
            paper = PAPER_CROSSINGS.get(same, {}).get(metric, "")
            paper = "never" if paper is None else (f"{paper:,}" if paper != "" else "")
            hours = PAPER_HOURS.get(key, {}).get(metric, "")
            lines.append(
                f"| {BY_KEY[key].label} | {METRIC_NAMES[metric]} | {_said(row['env_steps'], settings.max_steps, metric)}"
                f" | {_fmt(row['updates'])}"
                f" | {_fmt(row['wall_s'], 1)} | {paper} | {hours} |"
            )
    lines += ["", "Speed-up of the affordance observation (baseline / affordance, means):", ""]
    paper_speedup = {m: PAPER_CROSSINGS["baseline"][m] / PAPER_CROSSINGS["affordance"][m] for m in THRESHOLDS}
    paper_hours = {m: PAPER_HOURS["baseline"][m] / PAPER_HOURS["affordance"][m] for m in THRESHOLDS}
    for metric in THRESHOLDS:
        s = t1.get("speedup", {}).get(metric)
        pair = [t1.get(k, {}).get(metric, {}).get("env_steps") for k in ("affordance", "baseline")]
        if any(p and _before_training(p) for p in pair):
            cap = f" (episodes are capped at {settings.max_steps} steps)" if metric == "steps" else ""
            lines.append(f"- {METRIC_NAMES[metric]}: met before any training{cap}, so there is no speed-up to measure.")
            continue
        if not s:
            lines.append(f"- {METRIC_NAMES[metric]}: not computable (a model never reached it).")
            continue
        verdict = (
            "agrees with the paper's direction" if s["env_steps"] > 1.1
            else "does not reproduce the paper's speed-up" if s["env_steps"] < 0.9 else "shows no clear speed-up, unlike the paper"
        )  # fmt: skip
        lines.append(
            f"- {METRIC_NAMES[metric]}: {s['env_steps']:.2f}x in env steps, {s['updates']:.2f}x in updates,"
            f" {s['wall_s']:.2f}x in wall-clock (the paper: {paper_speedup[metric]:.1f}x in training steps,"
            f" {paper_hours[metric]:.1f}x in hours): {verdict}."
        )
    lines += [
        "",
        "Our wall-clock seconds are those of one run on one CPU core (the paper's hours: an RTX 3090 workstation).",
        "",
        "![Figure 2](fig2.png)",
        "",
        "![Figure 4](fig4.png)",
        "",
        _figure4_sentence(t1, settings.max_steps),
        "",
        "## Table 2: the two main models on unseen scenarios",
        "",
        "| model | target rate % | avg steps | reward | exec time s | paper |",
        "|---|---|---|---|---|---|",
    ]
    for key, row in t2.items():
        p = PAPER_TABLE2[key]
        lines.append(
            f"| {BY_KEY[key].label} | {_fmt(row['target_rate'], 1)} | {_fmt(row['avg_steps'], 1)} | {_fmt(row['avg_reward'], 2)}"
            f" | {_fmt(row['exec_time_s'], 4)} | {p['target_rate'][0]}% +- {p['target_rate'][1]}, {p['avg_steps'][0]} +-"
            f" {p['avg_steps'][1]}, {p['avg_reward'][0]} +- {p['avg_reward'][1]}, {p['exec_time_s'][0]} +- {p['exec_time_s'][1]} |"
        )
    lines.append("")
    for key, row in t2.items():
        p = PAPER_TABLE2[key]
        if row["target_rate"]["mean"] is None:
            continue
        lines.append(
            f"- {BY_KEY[key].label}: target rate {_agreement(row['target_rate']['mean'], *p['target_rate'])}; avg steps"
            f" {_agreement(row['avg_steps']['mean'], *p['avg_steps'])}; the reward is the team's episode sum, which the"
            " paper does not define."
        )
    lines += [
        "",
        "## Table 3: every variant, both readings of the global reward",
        "",
        "| model | target rate % | avg steps | exec time s | paper |",
        "|---|---|---|---|---|",
    ]
    for key, row in t3.items():
        base = BY_KEY[key].variant
        p = PAPER_TABLE3.get(base)
        paper = f"{p['target_rate'][0]} +- {p['target_rate'][1]}, {p['avg_steps'][0]} +- {p['avg_steps'][1]}" if p else ""
        lines.append(
            f"| {BY_KEY[key].label} | {_fmt(row['target_rate'], 1)} | {_fmt(row['avg_steps'], 1)} | {_fmt(row['exec_time_s'], 4)}"
            f" | {paper} |"
        )
    lines += ["", _reading_sentence(t3), "", _table3_claims(t3), ""]
    lines += [
        "## Figure 5: the step-bonus models",
        "",
        "![Figure 5](fig5.png)",
        "",
        _figure5_sentence(res),
        "",
        "## The world faithful to MPE's simple_spread (`--world mpe`)",
        "",
        "![mpe world](mpe.png)",
        "",
        _pair_sentence(res, "mpe_affordance", "mpe_baseline"),
        "",
        "## Ablation: the critic without its derived features",
        "",
        "![ablation](ablation.png)",
        "",
        _ablation_sentence(res),
        "",
    ]
    return "\n".join(lines)


def _ablation_sentence(res: dict) -> str:
    """With and without the critic's derived features, per observation; and whether the
    gap between the observations grows without them (the features could narrow it)."""
    t1 = res["table1"]
    parts, gaps = [], {}
    for obs in ("affordance", "baseline"):
        ab = f"ablation_{obs}"
        if ab not in t1 or obs not in t1:
            return ""
        with_f, without = t1[obs]["targets"]["env_steps"]["mean"], t1[ab]["targets"]["env_steps"]["mean"]
        s_with, s_without = _test_value(res, obs, "avg_steps"), _test_value(res, ab, "avg_steps")
        gaps[obs] = (s_with, s_without)

        def said(v):
            return "not reached" if v is None else f"{v:,.0f}"

        parts.append(
            f"{obs}: 4.75 targets at {said(with_f)} env steps with the derived features, {said(without)} without; unseen"
            f" scenarios in {s_with:.1f} against {s_without:.1f} steps"
        )
    (aw, awo), (bw, bwo) = gaps["affordance"], gaps["baseline"]
    widens = (bwo - awo) > (bw - aw)
    return (
        "; ".join(parts) + f". The baseline's lag behind the affordance observation on unseen scenarios is"
        f" {bw - aw:.1f} steps with the features and {bwo - awo:.1f} without: the features"
        f" {'narrow' if widens else 'do not narrow'} the gap between the observations."
    )


def _test_value(res: dict, key: str, metric: str):
    row = res["table3"].get(key) or res["other_tests"].get(key)
    return None if row is None else row[metric]["mean"]


def _reading_sentence(t3: dict) -> str:
    def rate(k):
        return t3.get(k, {}).get("target_rate", {}).get("mean")

    pairs = [("global", "global_step", 71.7), ("global_affordance", "global_affordance_step", 91.4)]
    parts = []
    for alone, step, paper in pairs:
        a, b = rate(alone), rate(step)
        if a is None or b is None:
            continue
        closer = "bonus plus step bonus" if abs(b - paper) < abs(a - paper) else "bonus alone"
        far = min(abs(a - paper), abs(b - paper)) > 5.0
        parts.append(f"{BY_KEY[alone].variant}: {a:.1f}% with the bonus alone, {b:.1f}% with the step bonus too"
                     f" (the paper: {paper}%): {'neither reproduces it; closer is' if far else 'reproduced by'} {closer}")  # fmt: skip
    return "Which reading reproduces the paper's global variants: " + "; ".join(parts) + "." if parts else ""


def _figure4_sentence(t1: dict, max_steps: int) -> str:
    """The paper's Figure 4 claims: Aff+GlobalBonus never holds 4.75 targets or 100 steps;
    GlobalBonus is slower than the baseline to both."""
    def at(key, metric):
        row = t1.get(key, {}).get(metric, {}).get("env_steps")
        return None if row is None else row["mean"]

    parts = []
    for metric in ("targets", "steps"):
        rows = [t1.get(k, {}).get(metric, {}).get("env_steps") for k in ("global_affordance", "global", "baseline")]
        if any(r and _before_training(r) for r in rows):
            parts.append(f"{METRIC_NAMES[metric]}: met before any training (episodes are capped at {max_steps} steps)"
                         if metric == "steps" and max_steps <= THRESHOLDS["steps"][0]
                         else f"{METRIC_NAMES[metric]}: met before any training")  # fmt: skip
            continue
        ga, g, b = at("global_affordance", metric), at("global", metric), at("baseline", metric)
        never = "never reaches it, as in the paper" if ga is None else f"reaches it at {ga:,.0f} env steps (the paper: never)"
        slower = (
            "not reached by one of them" if g is None or b is None
            else f"GlobalBonus at {g:,.0f} against the baseline's {b:,.0f} ("
            + ("slower, as the paper" if g > 1.1 * b else "about the same or faster, unlike the paper") + ")"
        )  # fmt: skip
        parts.append(f"{METRIC_NAMES[metric]}: Aff+GlobalBonus (bonus alone) {never}; {slower}")
    return "Figure 4's claims: " + "; ".join(parts) + "."


def _table3_claims(t3: dict) -> str:
    """The paper's Table 3 claims: the standard-reward models complete more targets in
    fewer steps than the global ones; with the global bonus, affordances help."""
    def m(key, metric):
        return t3.get(key, {}).get(metric, {}).get("mean")

    out = []
    for suffix, reading in (("", "bonus alone"), ("_step", "bonus + step bonus")):
        std = [m(k, "target_rate") for k in ("affordance", "baseline")]
        glob = [m(k + suffix, "target_rate") for k in ("global_affordance", "global")]
        if None in std or None in glob:
            continue
        holds = min(std) > max(glob)
        helps = glob[0] > glob[1]
        out.append(
            f"With the global reward read as {reading}: the standard-reward models complete"
            f" {'more' if holds else 'not more'} targets than the global ones ({min(std):.2f}% at least, against"
            f" {max(glob):.2f}% at most; the paper: more), and the affordance observation"
            f" {'raises' if helps else 'does not raise'} the global variant's target rate ({glob[0]:.2f}% against"
            f" {glob[1]:.2f}%; the paper: 91.4% against 71.7%)."
        )
    return " ".join(out)


def _figure5_sentence(res: dict) -> str:
    parts = []
    for key in ("global_step", "step_bonus"):
        curve = res["figures"].get("curves", {}).get(key)
        if not curve:
            continue
        rewards = curve["sample_reward"]
        peak = max(range(len(rewards)), key=rewards.__getitem__)
        parts.append(
            f"{BY_KEY[key].label}: reward peaks at {rewards[peak]:.1f} ({curve['env_steps'][peak]:,.0f} env steps) and ends"
            f" at {rewards[-1]:.1f}, while episodes go from {curve['sample_steps'][0]:.0f} to {curve['sample_steps'][-1]:.0f}"
            f" steps and targets from {curve['sample_targets'][0]:.2f} to {curve['sample_targets'][-1]:.2f}"
        )
    def falls_while_improving(c: dict) -> bool:
        peak = max(range(len(c["sample_reward"])), key=c["sample_reward"].__getitem__)
        return c["sample_reward"][-1] < c["sample_reward"][peak] - 1.0 and c["sample_steps"][-1] < c["sample_steps"][peak] - 5

    shown = [c for k, c in res["figures"].get("curves", {}).items() if k in ("global_step", "step_bonus")]
    falls = bool(shown) and all(falls_while_improving(c) for c in shown)
    verdict = "Rewards fall as the agents improve, as the paper's Figure 5 shows." if falls else (
        "The paper's Figure 5 (rewards falling while episodes get shorter) is not seen within this training.")  # fmt: skip
    return ("; ".join(parts) + ". " + verdict) if parts else ""


def _pair_sentence(res: dict, aff: str, base: str) -> str:
    t1 = res["table1"]
    if aff not in t1 or base not in t1:
        return ""
    parts = []
    for metric in THRESHOLDS:
        if _before_training(t1[aff][metric]["env_steps"]) or _before_training(t1[base][metric]["env_steps"]):
            parts.append(f"{METRIC_NAMES[metric]}: {_said(t1[aff][metric]['env_steps'], res['settings']['max_steps'], metric)}")
            continue
        a, b = t1[aff][metric]["env_steps"]["mean"], t1[base][metric]["env_steps"]["mean"]
        parts.append(
            f"{METRIC_NAMES[metric]}: {'not reached' if a is None else f'{a:,.0f}'} against"
            f" {'not reached' if b is None else f'{b:,.0f}'} env steps"
        )
    ra, rb = _test_value(res, aff, "avg_steps"), _test_value(res, base, "avg_steps")
    ta, tb = _test_value(res, aff, "target_rate"), _test_value(res, base, "target_rate")
    return (
        f"{BY_KEY[aff].label} against {BY_KEY[base].label}: " + "; ".join(parts)
        + f". On the unseen scenarios: {ta:.1f}% and {tb:.1f}% of targets in {ra:.1f} and {rb:.1f} steps."
    )


def _curve(runs: list[list[dict]], key: str) -> dict:
    """Mean over seeds at each evaluation (runs of one model share their evaluation points)."""
    length = min(len(r) for r in runs)
    out = {"key": key, "env_steps": [runs[0][i]["env_steps"] for i in range(length)]}
    for m in ("sample_targets", "sample_steps", "sample_reward"):
        out[m] = [statistics.fmean(r[i][m] for r in runs) for i in range(length)]
        out[m + "_std"] = [statistics.pstdev([r[i][m] for r in runs]) for i in range(length)]
    return out


def _figures(folder: Path, logs: dict) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {key: _curve(runs, key) for key, runs in logs.items()}
    files = {}
    groups = {
        "fig2.png": (["affordance", "baseline"], "Figure 2: affordance vs baseline MAPPO"),
        "fig4.png": (["affordance", "baseline", "global", "global_affordance", "global_step", "global_affordance_step"],
                     "Figure 4: the four variants (dashed: global reward read as bonus + step bonus)"),
        "fig5.png": (["global_step", "step_bonus"], "Figure 5: the step-bonus models"),
        "mpe.png": (["mpe_affordance", "mpe_baseline"], "The mpe world (MPE's simple_spread physics)"),
        "ablation.png": (["ablation_affordance", "ablation_baseline", "affordance", "baseline"],
                         "Ablation: critic without derived features (solid) vs with (dotted)"),
    }  # fmt: skip
    panels = (("sample_targets", "targets visited", 4.75), ("sample_steps", "episode length (steps)", 100.0),
              ("sample_reward", "episode reward (team)", 20.0))  # fmt: skip
    for name, (keys, title) in groups.items():
        keys = [k for k in keys if k in curves]
        if not keys:
            continue
        fig, axes = plt.subplots(1, 3, figsize=(15, 4))
        for ax, (metric, label, threshold) in zip(axes, panels):
            for k in keys:
                c = curves[k]
                with_features = name == "ablation.png" and k in ("affordance", "baseline")
                style = "--" if k.endswith("_step") else (":" if with_features else "-")
                lo = [m - s for m, s in zip(c[metric], c[metric + "_std"])]
                hi = [m + s for m, s in zip(c[metric], c[metric + "_std"])]
                line = ax.plot(c["env_steps"], c[metric], style, label=BY_KEY[k].label, linewidth=1.5)[0]
                ax.fill_between(c["env_steps"], lo, hi, color=line.get_color(), alpha=0.15)
            if name != "fig5.png":
                ax.axhline(threshold, color="grey", linestyle="--", linewidth=1)
            ax.set_xlabel("environment steps")
            ax.set_title(label)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.suptitle(title + " (mean +- std over seeds, sampled actions)")
        fig.tight_layout()
        fig.savefig(folder / name, dpi=110)
        plt.close(fig)
        files[name.removesuffix(".png")] = name
    return {"files": files, "curves": curves}


__all__ = ["write_report", "MODELS"]
