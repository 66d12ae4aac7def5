"""`afford study mixed-teams`: 5-robot teams of k affordance-MAPPO robots (robot_0 ..
robot_{k-1}) and 5 - k robots of another policy (greedy, the affordance heuristic,
baseline MAPPO), k = 0..5, on the same unseen scenarios in-process; and for a sample, the
same teams as ROS nodes in lockstep, whose visits must equal the in-process episodes.

Per partner and k: target rate, mean steps and their ratio to the makespan lower bound;
for every mixed team (0 < k < 5), its steps minus the better pure team's (k = 0 or 5) on
the same episodes with a 95% interval, and the share of episodes in which it is slower
than both pure teams. Writes OUT/results.json, OUT/report.md and OUT/mixed_teams.png; the
bounds are kept in OUT/bounds/.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from . import episodes as ep

TEAM = (5, 5)
PARTNERS = ("greedy", "affordance", "baseline MAPPO")


@dataclass(frozen=True)
class Settings:
    episodes: int = 500
    partners: tuple[str, ...] = PARTNERS
    ros_ks: tuple[int, ...] = (1, 2, 3, 4)  # the mixes run as ROS teams, for every partner of ros_partners
    ros_partners: tuple[str, ...] = PARTNERS
    ros_episodes: int = 3  # episodes per ROS team run (the first is scenario seed 1,000,000 + offset)
    ros_offset: int = 0
    bound_time_limit: float = 2.0
    workers: int = 2
    checkpoint: str = ""  # the affordance actor (empty: the shipped one)

    def to_dict(self) -> dict:
        return asdict(self)


FULL = Settings()
QUICK = Settings(
    episodes=8, partners=("greedy", "baseline MAPPO"), ros_ks=(2,), ros_partners=("baseline MAPPO",), ros_episodes=1,
    bound_time_limit=0.5, workers=1,
)  # fmt: skip


def _checkpoints(settings: Settings) -> dict[str, str]:
    folder = Path(__import__("policies").__file__).resolve().parents[1] / "checkpoints"
    return {"mappo": settings.checkpoint or str(folder / "affordance_mappo.pt"), "baseline": str(folder / "baseline_mappo.pt")}


def _robot(policy: str, checkpoints: dict) -> dict:
    """A robot's team-config entry for a partner name or the affordance actor."""
    if policy == "affordance MAPPO":
        return {"policy": "mappo", "checkpoint": checkpoints["mappo"]}
    if policy == "baseline MAPPO":
        return {"policy": "mappo", "checkpoint": checkpoints["baseline"]}
    return {"policy": policy}


def team_config(partner: str, k: int, seed: int, episodes: int, checkpoints: dict) -> dict:
    """The team YAML (as data) of k affordance-MAPPO robots and 5 - k `partner` robots."""
    return {
        "scenario": {"world": "continuous", "robots": TEAM[0], "targets": TEAM[1], "seed": seed},
        "stepping": {"mode": "lockstep", "deadline_s": 5.0},
        "episodes": episodes,
        "default": {**_robot(partner, checkpoints), "teammate_wait_s": 4.0},
        "robots": {f"robot_{i}": _robot("affordance MAPPO", checkpoints) for i in range(k)},
    }


def run(out: Path, settings: Settings, progress: bool = True, ros: bool = True) -> dict:
    from afford_bringup.launch.team_config import parse

    out.mkdir(parents=True, exist_ok=True)
    checkpoints = _checkpoints(settings)
    group = ep.scenarios(TEAM, settings.episodes)
    found = ep.bounds(group, out / "bounds" / f"{ep.size_name(TEAM)}.json", settings.bound_time_limit, settings.workers)
    teams = {}
    for partner in settings.partners:
        rows = []
        for k in range(TEAM[0] + 1):
            config = parse(team_config(partner, k, group[0].seed, 1, checkpoints), f"{partner}, k={k}")
            played = ep.play(config.team_policy(group[0].robot_names), group)
            rows.append({"k": k, **ep.summary(played, TEAM[1], found["lower"]), **played})
        _compare(rows)
        teams[partner] = rows
    results = {"settings": settings.to_dict(), "bounds": found, "teams": teams}
    if ros:
        results["ros"] = ros_sample(settings, checkpoints, progress)
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    (out / "report.md").write_text(report(results))
    plot(results, out / "mixed_teams.png")
    return results


def _compare(rows: list[dict]) -> None:
    """Each mixed team against its better pure team, episode by episode."""
    pure = (rows[0], rows[-1])
    better = min(pure, key=lambda r: r["avg_steps"])
    for row in rows[1:-1]:
        row["minus_better_pure"] = ep.paired(row["steps"], better["steps"])
        slower = [s > max(p["steps"][e] for p in pure) for e, s in enumerate(row["steps"])]
        row["slower_than_both_share"] = sum(slower) / len(slower)
        row["worse_than_both"] = row["avg_steps"] > max(p["avg_steps"] for p in pure)


def ros_sample(settings: Settings, checkpoints: dict, progress: bool = True) -> list[dict]:
    """The sampled mixes as ROS teams (one process per node, lockstep), each against the
    in-process episodes of the same scenarios."""
    from afford_bringup.launch.launcher import run_team
    from afford_bringup.launch.team_config import parse
    from sim_node.episode import rollout

    runs = [(p, k) for p in settings.ros_partners for k in settings.ros_ks]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(runs), desc="ROS teams", unit="team", dynamic_ncols=True)
    seed = ep.EVAL_SEED_BASE + settings.ros_offset
    sample = []
    for partner, k in runs:
        config = parse(team_config(partner, k, seed, settings.ros_episodes, checkpoints), f"{partner}, k={k}")
        result = run_team(config)
        got = result.get("episodes", [result])
        expected = []
        for scenario in config.scenarios:
            policy = config.team_policy(scenario.robot_names)
            policy.reset()
            expected.append(rollout(scenario, policy.act)[0].to_dict())
        equal = [g["visits"] == e["visits"] and g["steps"] == e["steps"] for g, e in zip(got, expected)]
        sample.append({
            "partner": partner, "k": k, "seed": seed, "episodes": len(got), "equal": sum(equal),
            "steps": [g["steps"] for g in got], "missed_deadlines": sum(sum(g["missed_deadlines"].values()) for g in got),
        })  # fmt: skip
        if bar:
            bar.update(1)
    if bar:
        bar.close()
    return sample


def report(results: dict) -> str:
    s = results["settings"]
    lower = results["bounds"]["lower"]
    lines = [
        "# Mixed teams: k affordance-MAPPO robots and 5 - k of another policy",
        "",
        f"{s['episodes']} scenarios of 5 robots x 5 targets (seeds from 1,000,000); robots robot_0 .. robot_(k-1) run"
        f" the affordance actor. Mean makespan lower bound {sum(lower) / len(lower):.2f}. Cells: target rate, mean"
        " steps (mean ratio to the lower bound); for a mixed team, its steps minus the better pure team's on the same"
        " episodes, mean [95% interval], and the share of episodes slower than both pure teams.",
        "",
        "| partner | " + " | ".join(f"k = {k}" for k in range(TEAM[0] + 1)) + " |",
        "|---|" + "---|" * (TEAM[0] + 1),
    ]
    for partner, rows in results["teams"].items():
        cells = []
        for row in rows:
            cell = f"{100 * row['target_rate']:.2f}%, {row['avg_steps']:.2f} ({row['bound_ratio_mean']:.2f})"
            if "minus_better_pure" in row:
                d = row["minus_better_pure"]
                cell += f"; {d['mean']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}], {100 * row['slower_than_both_share']:.0f}%"
                if row["worse_than_both"]:
                    cell = f"**{cell}**"
            cells.append(cell)
        lines.append(f"| {partner} | " + " | ".join(cells) + " |")
    worse = [(p, r["k"]) for p, rows in results["teams"].items() for r in rows if r.get("worse_than_both")]
    lines += ["", "Mixed teams slower on average than both of their pure teams (bold): "
              + (", ".join(f"{p} with k = {k}" for p, k in worse) if worse else "none") + "."]  # fmt: skip
    if results.get("ros"):
        lines += ["", "ROS teams (one process per node, lockstep) against the in-process episodes of the same scenarios:", "",
                  "| partner | k | episodes | equal to in-process | steps | missed deadlines |", "|---|---|---|---|---|---|"]  # fmt: skip
        for r in results["ros"]:
            lines.append(f"| {r['partner']} | {r['k']} | {r['episodes']} | {r['equal']} | {r['steps']} | {r['missed_deadlines']} |")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for partner, rows in results["teams"].items():
        ks = [r["k"] for r in rows]
        left.plot(ks, [r["avg_steps"] for r in rows], marker="o", label=f"with {partner}")
        right.plot(ks, [100 * r["target_rate"] for r in rows], marker="o", label=f"with {partner}")
    lower = results["bounds"]["lower"]
    left.axhline(sum(lower) / len(lower), color="grey", linestyle="--", linewidth=0.8, label="makespan lower bound")
    for ax, title in ((left, "mean steps"), (right, "targets completed (%)")):
        ax.set_xlabel("affordance-MAPPO robots of 5 (k)")
        ax.set_xticks(range(TEAM[0] + 1))
        ax.set_title(title)
        ax.grid(alpha=0.3)
    left.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
