"""Training curves like the paper's Figure 2: targets visited per episode, episode length
and mean reward against environment steps (or wall seconds), one line per training log,
with the paper's thresholds (4.75 targets, 100 steps, reward 20) and when each run first
reached them."""

from __future__ import annotations

import csv
from pathlib import Path

from sim_node.errors import ConfigError

PANELS = (
    ("targets", "targets visited per episode", 4.75, "above"),
    ("steps", "episode length (steps)", 100.0, "below"),
    ("reward", "mean episode reward (team)", 20.0, "above"),
)


def read_log(path: str | Path) -> list[dict]:
    path = Path(path)
    try:
        rows = list(csv.DictReader(path.open()))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read training log ({exc.strerror})") from None
    if not rows or "env_steps" not in rows[0]:
        raise ConfigError(f"{path}: not a training log (written by afford train; needs env_steps)")
    return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in rows]


def first_reaching(rows: list[dict], key: str, threshold: float, side: str, x: str) -> float | None:
    for r in rows:
        v = r.get(key)
        if v is not None and ((v >= threshold) if side == "above" else (v <= threshold)):
            return r[x]
    return None


def thresholds_table(logs: dict[str, list[dict]], mode: str = "sample") -> dict:
    """{label: {metric: (env steps, wall s) at first reaching the paper's threshold}}."""
    out = {}
    for label, rows in logs.items():
        out[label] = {
            key: (first_reaching(rows, f"{mode}_{key}", t, side, "env_steps"), first_reaching(rows, f"{mode}_{key}", t, side, "wall_s"))
            for key, _, t, side in PANELS
        }
    return out


def plot_curves(logs: dict[str, list[dict]], out: str | Path, x: str = "env_steps", mode: str = "sample") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, (key, title, threshold, _) in zip(axes, PANELS):
        for label, rows in logs.items():
            xs = [r[x] for r in rows if f"{mode}_{key}" in r]
            ys = [r[f"{mode}_{key}"] for r in rows if f"{mode}_{key}" in r]
            ax.plot(xs, ys, marker="o", markersize=3, label=label)
        ax.axhline(threshold, color="grey", linestyle="--", linewidth=1)
        ax.set_title(title)
        ax.set_xlabel("environment steps" if x == "env_steps" else "wall-clock seconds")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"Evaluation during training ({mode}d actions; dashed: the paper's thresholds)")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
