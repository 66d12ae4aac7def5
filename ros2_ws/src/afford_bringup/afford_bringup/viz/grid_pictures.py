"""Pictures of grid scenarios in the style of the paper's Figure 6: blocked cells grey,
robots as circles from light to dark blue by capability, targets as squares from light to
dark red by requirement. `afford scenario --world grid ... --png FILE` draws one."""

from __future__ import annotations

from pathlib import Path


def draw_scenario(scenario, path: str | Path, title: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    grid = scenario.grid_map
    fig, ax = plt.subplots(figsize=(5, 5 * grid.height / grid.width + 0.4))
    ax.imshow(np.where(grid.blocked, 0.55, 1.0), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    req = np.array([t.requirement for t in scenario.targets])
    cap = np.array([r.capability for r in scenario.robots])
    size = max(8.0, 1800.0 / max(grid.width, grid.height))
    ax.scatter(
        [t.x for t in scenario.targets], [t.y for t in scenario.targets], c=req, cmap="Reds", vmin=0.0, vmax=1.0,
        marker="s", s=size, edgecolors="darkred", linewidths=0.5, label="targets (requirement)",
    )  # fmt: skip
    ax.scatter(
        [r.x for r in scenario.robots], [r.y for r in scenario.robots], c=cap, cmap="Blues", vmin=0.0, vmax=1.0,
        marker="o", s=size, edgecolors="navy", linewidths=0.5, label="robots (capability)",
    )  # fmt: skip
    ax.set_xlim(-0.5, grid.width - 0.5)
    ax.set_ylim(grid.height - 0.5, -0.5)  # (0, 0) top-left, y down
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title or f"{len(scenario.robots)} robots, {len(scenario.targets)} targets", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=2, fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
