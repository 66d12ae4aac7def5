"""`afford study generalization`: actors against greedy and the affordance heuristic on
teams and target sets of every size, on the same unseen scenarios, each policy's steps
beside the makespan bounds of the scenarios (policies.bounds).

Per size: target rate and mean steps of every policy, the steps' ratio to the lower bound
(mean and worst), the paired difference of each actor's steps from the heuristic's with
its 95% interval, and the best makespan known for each scenario (the bound's plan
executed in the world, or any policy's episode that completed every target, whichever is
shorter). An actor that cannot take a size (the paper network's fixed-width input) is
reported so, with its reason, not played. Writes OUT/results.json, OUT/report.md and
OUT/generalization.png; the bounds are kept in OUT/bounds/ and each size's results in
OUT/sizes/ (a rerun reads them: a stopped study goes on where it was).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from . import episodes as ep

SIZES = ((3, 3), (5, 5), (5, 10), (10, 10), (15, 15), (20, 40))
HEURISTICS = ("greedy", "affordance")
# the planners (and rollout, the distillation teacher) and the largest team (robots x targets) each
# plays: their plans grow fast
PLANNERS = {"sga": 25, "cbba": 25, "exact": 25, "lns": 100, "rollout": 100}
REFERENCE = "affordance"  # what each actor is compared with, episode by episode
SHIPPED = "affordance MAPPO"


@dataclass(frozen=True)
class Settings:
    sizes: tuple[tuple[int, int], ...] = SIZES
    episodes: int = 500
    bound_time_limit: float = 2.0  # seconds per MILP of a bound (policies.bounds.lower_bound)
    workers: int = 2  # processes solving bounds
    actors: tuple[tuple[str, str], ...] = ()  # (label, checkpoint); empty: the shipped actor
    planners: tuple[tuple[str, int], ...] = tuple(PLANNERS.items())  # (planner, most robots x targets it plays)

    def to_dict(self) -> dict:
        return asdict(self)


FULL = Settings()
QUICK = Settings(sizes=((3, 3), (5, 5), (4, 8)), episodes=6, bound_time_limit=0.5, workers=1, planners=(("exact", 9),))


def shipped_checkpoint() -> str:
    import policies

    return str(Path(policies.__file__).resolve().parents[1] / "checkpoints" / "affordance_mappo.pt")


def actor_list(settings: Settings) -> list[tuple[str, str]]:
    return list(settings.actors) or [(SHIPPED, shipped_checkpoint())]


def windowed_twins(built: list) -> list:
    """A fixed-size actor (the paper network) also plays every size through a window of
    its own size (policies.windowed): how a team it cannot take is given to it."""
    from policies.windowed import Windowed

    twins = []
    for label, policy in built:
        config = getattr(policy, "config", None)
        if getattr(config, "net", "entity") == "paper":
            twins.append((f"{label}, windowed", Windowed(policy, config.robots, config.targets)))
    return twins


def refusal(policy, size: tuple[int, int]) -> str | None:
    """Why `policy` cannot play a team of this size (None: it can)."""
    import inspect

    from policies.registry import check_plays
    from sim_node.errors import ConfigError

    try:
        if "team" in inspect.signature(check_plays).parameters:
            check_plays(policy, "continuous", team=size)
        else:
            check_plays(policy, "continuous")
    except ConfigError as exc:
        return str(exc)
    return None


@dataclass
class SizeResult:
    size: str
    episodes: int
    lower: list = field(default_factory=list)
    upper: list = field(default_factory=list)  # the bound's plan executed
    exact: int = 0  # scenarios whose relaxation was solved whole
    policies: dict = field(default_factory=dict)  # label -> summary row (+ episodes), or {"refused": why}


def run(out: Path, settings: Settings, progress: bool = True) -> dict:
    from policies.registry import make_policy

    out.mkdir(parents=True, exist_ok=True)
    players = [(name, name, {}) for name in HEURISTICS]
    players += [(label, "mappo", {"checkpoint": path}) for label, path in actor_list(settings)]
    players += [(name, name, {"time_limit": 2.0} if name == "exact" else {}) for name, _ in settings.planners]
    most = dict(settings.planners)
    built = [(label, make_policy(name, values)) for label, name, values in players]  # a bad checkpoint fails first
    built += windowed_twins(built)
    bar = _bar(progress, len(settings.sizes) * settings.episodes)
    key = _players_key(players, settings)
    sizes = []
    for size in settings.sizes:
        kept = _kept_size(out, size, key)
        if kept is not None:  # this size was played to its end by the same players before
            sizes.append(kept)
            if bar:
                bar.update(settings.episodes)
            continue
        group = ep.scenarios(size, settings.episodes)
        found = ep.bounds(group, out / "bounds" / f"{ep.size_name(size)}.json", settings.bound_time_limit,
                          settings.workers, bar.update if bar else None)  # fmt: skip
        result = SizeResult(ep.size_name(size), len(group), found["lower"], found["upper"], sum(found["exact"]))
        for label, policy in built:
            if label in most and size[0] * size[1] > most[label]:
                continue
            why = refusal(policy, size)
            if why:
                result.policies[label] = {"refused": why}
                continue
            played = ep.play(policy, group)
            result.policies[label] = {**ep.summary(played, size[1], found["lower"]), **played}
        _compare(result, size[1])
        sizes.append(result)
        _keep_size(out, size, key, result)
    if bar:
        bar.close()
    results = {"settings": settings.to_dict(), "sizes": [asdict(s) for s in sizes]}
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    (out / "report.md").write_text(report(results))
    plot(results, out / "generalization.png")
    return results


def _players_key(players: list, settings: Settings) -> dict:
    """What a size's results depend on: the players (a checkpoint by its content), the
    scenarios and the bounds' time limit."""
    import hashlib

    def who(label, name, values):
        path = values.get("checkpoint")
        return [label, name, {**values, "checkpoint": hashlib.sha1(Path(path).read_bytes()).hexdigest()} if path else values]

    return {"players": [who(*p) for p in players], "planners": [list(p) for p in settings.planners],
            "episodes": settings.episodes, "bound_time_limit": settings.bound_time_limit}  # fmt: skip


def _size_file(out: Path, size: tuple[int, int]) -> Path:
    return out / "sizes" / f"{ep.size_name(size)}.json"


def _kept_size(out: Path, size: tuple[int, int], key: dict) -> SizeResult | None:
    path = _size_file(out, size)
    if not path.exists():
        return None
    kept = json.loads(path.read_text())
    return SizeResult(**kept["result"]) if kept.get("key") == json.loads(json.dumps(key)) else None


def _keep_size(out: Path, size: tuple[int, int], key: dict, result: SizeResult) -> None:
    path = _size_file(out, size)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"key": key, "result": asdict(result)}) + "\n")
    tmp.replace(path)


def _compare(result: SizeResult, targets: int) -> None:
    """Each actor against the heuristic episode by episode, and the best makespan known."""
    reference = result.policies.get(REFERENCE, {})
    best = list(result.upper)
    for label, row in result.policies.items():
        if "steps" not in row:
            continue
        for k, (steps, done) in enumerate(zip(row["steps"], row["completed"])):
            if done == targets:
                best[k] = min(best[k], steps)
        if label not in HEURISTICS and label not in PLANNERS and "steps" in reference:
            row["minus_reference"] = ep.paired(row["steps"], reference["steps"])
    result.policies["best known"] = {"steps": best, **ep.summary({"steps": best, "completed": [targets] * len(best)}, targets, result.lower)}


def _bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="bounds", unit="scenario", dynamic_ncols=True)


def report(results: dict) -> str:
    s = results["settings"]
    labels = list(dict.fromkeys(k for r in results["sizes"] for k in r["policies"] if k != "best known"))
    lines = [
        "# Generalization: every team size, the same unseen scenarios",
        "",
        f"{s['episodes']} scenarios per size (seeds from 1,000,000); steps to the end of each episode (the"
        " 200-step cap for an unfinished one); `/LB`: the mean and worst ratio of steps to the scenario's makespan"
        " lower bound; `best known`: the shorter of the bound's plan executed in the world and every policy's"
        " episode that completed all targets.",
        "",
        "| size | lower bound | best known | " + " | ".join(labels) + " |",
        "|---|---|---|" + "---|" * len(labels),
    ]
    for r in results["sizes"]:
        p = r["policies"]
        best = p["best known"]
        cells = []
        for label in labels:
            row = p.get(label)
            if row is None:
                cells.append("")
                continue
            if "refused" in row:
                cells.append("cannot take this size")
                continue
            cell = f"{100 * row['target_rate']:.2f}%, {row['avg_steps']:.2f} ({row['bound_ratio_mean']:.2f} / {row['bound_ratio_worst']:.2f})"
            if "minus_reference" in row:
                d = row["minus_reference"]
                cell += f"; {d['mean']:+.2f} [{d['low']:+.2f}, {d['high']:+.2f}]"
            cells.append(cell)
        lines.append(
            f"| {r['size']} | {best['bound_mean']:.2f} ({r['exact']}/{r['episodes']} exact) | {best['avg_steps']:.2f}"
            f" ({best['bound_ratio_mean']:.2f}) | " + " | ".join(cells) + " |"
        )
    lines += [
        "",
        "Cells: target rate, mean steps (mean / worst ratio to the lower bound); for an actor, its steps minus the"
        f" {REFERENCE} heuristic's on the same episodes, mean [95% interval].",
    ]
    refused = {label: row["refused"] for r in results["sizes"] for label, row in r["policies"].items() if "refused" in row}
    for label, why in refused.items():
        lines.append(f"\n{label}: {why}")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = [r["size"] for r in results["sizes"]]
    labels = list(dict.fromkeys(k for r in results["sizes"] for k in r["policies"]))
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.get_cmap("tab20").colors
    for n, label in enumerate(labels):
        rows = [r["policies"].get(label, {}) for r in results["sizes"]]
        xs = [k for k, row in enumerate(rows) if "steps" in row]
        style = {"linestyle": "--", "color": "black"} if label == "best known" else {"marker": "o", "color": colors[n % 20]}
        left.plot(xs, [rows[k]["bound_ratio_mean"] for k in xs], label=label, **style)
        if label != "best known":
            right.plot(xs, [100 * rows[k]["target_rate"] for k in xs], label=label, marker="o", color=colors[n % 20])
    for ax, title in ((left, "steps / makespan lower bound (mean, up to 3)"), (right, "targets completed (%)")):
        ax.set_xticks(range(len(sizes)), sizes)
        ax.set_xlabel("robots x targets")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    left.axhline(1.0, color="grey", linewidth=0.8)
    left.set_ylim(0.9, 3.0)  # a policy that leaves targets undone (ratios of 10 and more) runs off the top
    left.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
