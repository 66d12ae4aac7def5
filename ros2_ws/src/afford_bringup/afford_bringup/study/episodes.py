"""What the generalization and mixed-team studies share: the unseen scenarios of each team
size, one policy's episodes on them (per episode, for paired comparisons), the makespan
bounds of each scenario kept in the study's folder (they cost seconds each at the large
sizes, so a rerun reads them), and the statistics of a table row."""

from __future__ import annotations

import json
import math
from pathlib import Path

from afford_bringup.evaluation import EVAL_SEED_BASE


def size_name(size: tuple[int, int]) -> str:
    return f"{size[0]}x{size[1]}"


def scenarios(size: tuple[int, int], count: int, seed: int = EVAL_SEED_BASE) -> list:
    """The unseen scenarios of a team size: `afford eval`'s seeds (never drawn in training)."""
    from sim_node.scenario import generate_continuous

    return [generate_continuous(size[0], size[1], seed=seed + k) for k in range(count)]


def play(policy, group: list) -> dict:
    """Steps and targets completed of each episode of `group` (one team size), batched."""
    from sim_node.episode import rollout_batch

    policy.reset()
    stats = rollout_batch(group, policy.act, compact=policy.stateless)
    return {"steps": stats["steps"].tolist(), "completed": stats["completed"].tolist()}


def bounds(group: list, path: Path, time_limit: float, workers: int = 1, progress=None, every: int = 50) -> dict:
    """Makespan bounds of each scenario of `group`: lower (policies.bounds.lower_bound),
    whether the relaxation was solved whole (exact), and upper (its plan executed in the
    world). Kept in `path` by seed, written every `every` new ones, so that a stopped study
    solves only the scenarios it had not."""
    from policies.bounds import lower_bounds, upper_bound

    kept = json.loads(path.read_text()) if path.exists() else {}
    if kept.get("time_limit") != time_limit:
        kept = {"time_limit": time_limit, "by_seed": {}}
    by_seed = kept["by_seed"]
    missing = [s for s in group if str(s.seed) not in by_seed or "upper" not in by_seed[str(s.seed)]]
    if progress:
        progress(len(group) - len(missing))

    def save() -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(kept) + "\n")
        tmp.replace(path)

    new = [0]

    def done(k: int, bound) -> None:
        by_seed[str(missing[k].seed)] = {"lower": bound.lower, "exact": bound.exact, "routes": bound.routes}
        new[0] += 1
        if new[0] % every == 0:
            save()

    if missing:
        todo = [s for s in missing if str(s.seed) not in by_seed]
        index = {id(s): k for k, s in enumerate(missing)}
        lower_bounds(todo, time_limit, workers, progress, done=lambda k, b: done(index[id(todo[k])], b))
        upper = upper_bound(missing, [by_seed[str(s.seed)]["routes"] for s in missing])
        for s, u in zip(missing, upper.tolist()):
            row = by_seed[str(s.seed)]
            row["upper"] = int(u)
            del row["routes"]
        save()
    rows = [by_seed[str(s.seed)] for s in group]
    return {k: [r[k] for r in rows] for k in ("lower", "exact", "upper")}


def summary(episodes: dict, targets: int, lower: list | None = None) -> dict:
    """A table row: target rate, mean steps, and with bounds the steps' ratio to them."""
    steps, done = episodes["steps"], episodes["completed"]
    row = {"target_rate": sum(done) / (targets * len(done)), "avg_steps": sum(steps) / len(steps)}
    if lower is not None:
        from policies.bounds import ratios

        row.update(ratios(steps, lower))
    return row


def paired(a: list, b: list) -> dict:
    """The mean of a - b over the same episodes and its 95% interval (normal approximation
    of the paired differences; the studies have hundreds of episodes)."""
    d = [x - y for x, y in zip(a, b)]
    n = len(d)
    mean = sum(d) / n
    sd = math.sqrt(sum((x - mean) ** 2 for x in d) / (n - 1)) if n > 1 else 0.0
    half = 1.96 * sd / math.sqrt(n) if n > 1 else math.inf
    return {"mean": mean, "low": mean - half, "high": mean + half, "episodes": n}
