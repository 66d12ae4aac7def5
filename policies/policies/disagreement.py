"""Robots that plan alone from views that differ: what a decentralized team of planners
does when its robots do not see the same thing, measured in-process.

Each robot runs its own policy object on its own view, as robot nodes do, and a view can
be off in the two ways a ROS team's are:
- stale: each teammate's pose in a robot's view is the one of the tick before, with
  probability `stale` per robot, teammate and tick (a pose message that came late);
- hidden: robot `hidden` is missing from the others' views for its first `hidden_ticks`
  ticks (a teammate that one robot sees and the others do not yet: discovery);
- lost: robot `lost` stops at tick `lost_at` and leaves every view (a robot that died).
A robot's own pose is always its true one, and teammates' velocities are not in its view
(previous positions equal current ones, as a robot node builds them). The result counts
the ticks at which the planners' plans differ (each robot's routes for every robot, where
the policy keeps them) and the episode's figures, to set beside the same episode with
shared views.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from sim_node.episode import EpisodeResult
from sim_node.world import TeamView, make_world


@dataclass
class Disagreement:
    result: EpisodeResult
    ticks: int  # ticks played
    differ: int  # ticks at which two planners' plans differed
    stale_views: int  # teammate rows shown stale, over all robots and ticks
    undone: int  # targets the team could still complete (a lost robot's excepted) left undone


def _undone(scenario, result: EpisodeResult, lost: int | None) -> int:
    """Targets left undone that some robot still in the team can complete, or that were done
    (by the lost robot before it went): a target only the lost robot affords is nobody's fault."""
    from sim_node.rewards import visitors

    can = visitors(scenario.robots, scenario.targets)
    if lost is not None:
        can[lost] = False
    done = {j for _, j, _ in result.visits}
    return sum(1 for j in range(len(scenario.targets)) if j not in done and bool(can[:, j].any()))


def _view_of(world, robot: int, rng: np.random.Generator, stale: float, prev: torch.Tensor, hidden_from: set[int]):
    """Robot `robot`'s view (batch 1) and its row in it."""
    v = world.view()
    n = v.positions.shape[1]
    pos = v.positions.clone()
    shown = 0
    if stale > 0:
        late = torch.from_numpy(rng.random(n) < stale)
        late[robot] = False
        pos[0, late] = prev[0, late]
        shown = int(late.sum())
    prev_pos = pos.clone()
    prev_pos[0, robot] = v.prev_positions[0, robot]
    rows = [r for r in range(n) if r == robot or r not in hidden_from]
    idx = torch.tensor(rows)
    view = TeamView(
        pos[:, idx], prev_pos[:, idx], v.capabilities[:, idx], v.target_positions, v.requirements, v.visited, v.dynamics
    )
    return view, rows.index(robot), shown


def play_apart(
    scenario, make, stale: float = 0.0, hidden: int | None = None, hidden_ticks: int = 0, seed: int = 0,
    lost: int | None = None, lost_at: int = 0,
) -> Disagreement:  # fmt: skip
    """One episode of `scenario` where robot i acts by its own policy make() on its own
    view (see the module's docstring); robot `lost` stops at tick `lost_at` and is gone
    from every view from then on (a teammate lost)."""
    world = make_world([scenario])
    n = world.positions.shape[1]
    policies = [make() for _ in range(n)]
    for p in policies:
        p.reset()
    rng = np.random.default_rng(seed)
    prev = world.positions.clone()
    differ = shown_total = 0
    while not bool(world.done[0]):
        t = int(world.t[0])
        hide = {hidden} if hidden is not None and t < hidden_ticks else set()
        gone = {lost} if lost is not None and t >= lost_at else set()
        actions = torch.zeros((1, n), dtype=torch.long)
        plans = []
        for r in range(n):
            if r in gone:
                plans.append(None)
                continue
            view, ego, shown = _view_of(world, r, rng, stale, prev, (hide | gone) - {r})
            shown_total += shown
            actions[0, r] = int(policies[r].act(view, torch.tensor([ego]))[0])  # as a robot node asks
            plans.append(_plan_of(policies[r], view, r, (hide | gone) - {r}))
        known = [p for p in plans if p is not None]
        if len(known) > 1 and any(p != known[0] for p in known[1:]):
            differ += 1
        prev = world.positions.clone()
        world.step(actions)
    result = EpisodeResult.from_world(world, scenario)
    return Disagreement(result, int(world.t[0]), differ, shown_total, _undone(scenario, result, lost))


def _plan_of(policy, view: TeamView, robot: int, hidden: set[int]):
    """The policy's plan for the team in team rows ({row: targets}), or None."""
    n = view.positions.shape[1] + len(hidden)
    rows = [r for r in range(n) if r == robot or r not in hidden]
    envs = getattr(policy, "_envs", None)  # lns
    if envs is not None:
        state = envs.get(0)
        routes = None if state is None else state.routes
    else:  # a PlanPolicy (sga, exact)
        plan = getattr(policy, "_plans", {}).get(0)
        routes = None if plan is None else plan["routes"]
    if routes is None:
        return None
    return {rows[k]: tuple(v) for k, v in sorted(routes.items())}


CONDITIONS = {
    "shared views": {},
    "stale 10%": {"stale": 0.1},
    "stale 30%": {"stale": 0.3},
    "one robot unseen for 5 ticks": {"hidden": 0, "hidden_ticks": 5},
    "stale 10% + unseen": {"stale": 0.1, "hidden": 0, "hidden_ticks": 5},
    "one robot lost at tick 5": {"lost": 0, "lost_at": 5},
}


def _scenarios(count: int, n: int = 5, m: int = 10):
    from sim_node.grid_patterns import PATTERNS, generate_grid

    return [generate_grid(PATTERNS[k % 5], n, m, 24, 24, obstacles=0.1, seed=k, max_steps=300) for k in range(count)]


def views_table(count: int, planners=("lns", "sga")) -> list[dict]:
    """Each planner under each condition: ticks at which plans differed, the makespan
    against its shared-view run (steps and %), targets left undone that the team could do."""
    from .registry import make_policy

    rows = []
    scenarios = _scenarios(count)
    for name in planners:
        make = functools.partial(make_policy, name)
        base = [play_apart(s, make) for s in scenarios]
        for label, kw in CONDITIONS.items():
            runs = [play_apart(s, make, seed=k, **kw) for k, s in enumerate(scenarios)]
            pairs = [(r.result.makespan, b.result.makespan) for r, b in zip(runs, base) if b.result.makespan]
            rows.append({
                "planner": name, "condition": label,
                "differ": sum(r.differ for r in runs) / sum(r.ticks for r in runs),
                "steps_later": float(np.mean([a - b for a, b in pairs])), "worst_steps": int(max(a - b for a, b in pairs)),
                "makespan_rise": float(np.mean([a / b - 1 for a, b in pairs])),
                "undone": sum(r.undone for r in runs),
                "episodes_differing": sum(r.differ > 0 for r in runs),
            })  # fmt: skip
    return rows


def mixed_table(count: int) -> list[dict]:
    """Teams of three planners, a greedy and an affordance robot (rows 1 and 3): the mean
    makespan with the three run by lns, lns without predicting the others, SGA, and the
    affordance heuristic."""
    from sim_node.episode import rollout

    from .lns import LNSPolicy
    from .registry import make_policy
    from .team import TeamPolicy

    kinds = {"lns": LNSPolicy, "lns without prediction": lambda: LNSPolicy(predict=False),
             "sga": lambda: make_policy("sga"), "affordance": lambda: make_policy("affordance")}  # fmt: skip
    out = []
    scenarios = _scenarios(count, 5, 9)
    for label, make in kinds.items():
        spans = []
        for s in scenarios:
            p = make()
            team = TeamPolicy([p, make_policy("greedy"), p, make_policy("affordance"), p])
            team.reset()
            result, _ = rollout(s, team.act)
            spans.append(result.makespan if result.targets_completed == result.targets_total else s.max_steps)
        out.append({"planners": label, "mean_makespan": float(np.mean(spans))})
    return out


def main(argv=None) -> None:
    import argparse
    import json

    ap = argparse.ArgumentParser(description="lns when robots' views differ, and in mixed teams")
    ap.add_argument("--scenarios", type=int, default=20)
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    views = views_table(args.scenarios)
    print(f"{args.scenarios} grid scenarios, 5 robots x 10 targets, 24 x 24, 10% obstacles; each robot its own view")
    print("plans differing: share of ticks, and episodes with any; makespan against shared views: mean steps later,")
    print("the worst, the mean rise; undone: targets the team could complete, left undone (all scenarios)")
    print(f"{'planner':<6} {'condition':<30} {'ticks':>7} {'episodes':>9} {'steps':>7} {'worst':>6} {'rise':>7} {'undone':>7}")
    for r in views:
        print(
            f"{r['planner']:<6} {r['condition']:<30} {100 * r['differ']:>6.1f}% {r['episodes_differing']:>9}"
            f" {r['steps_later']:>+7.2f} {r['worst_steps']:>+6d} {100 * r['makespan_rise']:>+6.1f}% {r['undone']:>7}"
        )
    mixed = mixed_table(args.scenarios)
    print("\nmixed teams: three planners, a greedy and an affordance robot (5 robots x 9 targets)")
    for r in mixed:
        print(f"{r['planners']:<24} mean makespan {r['mean_makespan']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"views": views, "mixed": mixed}, f, indent=1)


if __name__ == "__main__":
    main()
