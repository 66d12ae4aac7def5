"""Episode results (the JSON both `afford team` and `afford solve` write) and the one
in-process episode loop (play), with the two ways it is used: one scenario (rollout)
and a batch of same-sized scenarios (rollout_batch). No ROS.

Result fields: targets_completed, targets_total, steps (ticks played), makespan (tick of
the last visit, 0 if none), credit (targets completed per robot name), visits as
[tick, target, robot index] sorted by tick then target, robots (names, in index order).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch

from .rewards import RewardConfig
from .scenario import Scenario
from .world import TeamView, World, make_world


@dataclass
class EpisodeResult:
    robots: list[str]
    targets_total: int
    targets_completed: int
    steps: int
    makespan: int
    credit: dict[str, int]
    visits: list[list[int]]
    missed_deadlines: dict[str, int] = field(default_factory=dict)
    missed_by_tick: list[list[int]] = field(default_factory=list)  # [tick, robots that missed it] (ROS runs)
    # ROS runs: [tick, robot, "lost" | "back" | "joined"], and [tick, robot, "fell_back", why]
    robot_events: list[list] = field(default_factory=list)
    ignored_commands: dict[str, int] = field(default_factory=dict)  # from a publisher not the robot's (ROS runs)
    wall_time_s: float = 0.0
    travel: float = 0.0  # distance moved by all robots (grid: moves)
    # ROS runs: wall ms from a tick's publication to each command for it (p50, p99, count);
    # DDS deliveries a tick (the simulator's messages times their readers, plus commands);
    # time.monotonic() at tick 0 (one clock for every process of the machine)
    latency_ms: dict = field(default_factory=dict)
    messages_per_tick: float = 0.0
    started_monotonic_s: float = 0.0

    @classmethod
    def from_world(cls, world: World, scenario: Scenario, env: int = 0, **extra) -> EpisodeResult:
        names = scenario.robot_names
        by, ticks = world.visited_by[env].tolist(), world.visit_tick[env].tolist()
        visits = sorted([t, j, r] for j, (r, t) in enumerate(zip(by, ticks)) if r >= 0)
        credit = world.credit[env].tolist()
        return cls(
            robots=names,
            targets_total=len(scenario.targets),
            targets_completed=len(visits),
            steps=int(world.t[env]),
            makespan=max((v[0] for v in visits), default=0),
            credit={n: int(c) for n, c in zip(names, credit)},
            visits=visits,
            travel=round(float(world.travel[env].sum()), 6),
            **extra,
        )

    def to_dict(self) -> dict:
        return asdict(self)


def summarize(episodes: list[dict]) -> dict:
    """The result JSON: one episode's fields, or totals plus the list for several."""
    if len(episodes) == 1:
        return dict(episodes[0])
    total = lambda key: sum(e[key] for e in episodes)  # noqa: E731
    credit: dict[str, int] = {}
    for e in episodes:
        for name, c in e["credit"].items():
            credit[name] = credit.get(name, 0) + c
    return {
        "targets_completed": total("targets_completed"),
        "targets_total": total("targets_total"),
        "steps": total("steps"),
        "makespan": max(e["makespan"] for e in episodes),
        "credit": credit,
        "wall_time_s": total("wall_time_s"),
        "episodes": episodes,
    }


def play(
    world: World,
    act: Callable[[TeamView], torch.Tensor],
    on_tick: Callable[[World, TeamView], None] | None = None,
    compact: bool = False,
) -> torch.Tensor:
    """Step `world` until every episode of its batch is done, `act` deciding each tick from
    the world's view; `on_tick(world, view)` sees every tick, the final one included.
    compact: `act` is asked only about the unfinished environments (for a policy with no
    state per environment; the world ignores a finished one's actions anyway), so a batch
    waiting on a few long episodes costs what they cost.
    Returns each environment's total reward (summed over robots) [B]."""
    total = torch.zeros(world.batch, dtype=torch.float64)
    while True:
        view = world.view()
        if on_tick is not None:
            on_tick(world, view)
        done = world.done
        if bool(done.all()):
            return total
        if compact and bool(done.any()):
            running = (~done).nonzero().squeeze(-1)
            part = act(view.rows(running))
            actions = part.new_zeros((world.batch, *part.shape[1:]))
            actions[running] = part
        else:
            actions = act(view)
        total += world.step(actions).rewards.sum(-1).double()


def rollout(
    scenario: Scenario,
    act: Callable[[TeamView], torch.Tensor],
    rewards: RewardConfig | None = None,
) -> tuple[EpisodeResult, float]:
    """Play one episode in the batched world (batch 1); returns (result, total reward)."""
    world = make_world([scenario], rewards)
    start = time.perf_counter()
    total = play(world, act)
    return EpisodeResult.from_world(world, scenario, wall_time_s=time.perf_counter() - start), float(total[0])


def rollout_batch(
    scenarios: list[Scenario],
    act: Callable[[TeamView], torch.Tensor],
    rewards: RewardConfig | None = None,
    compact: bool = False,
) -> dict:
    """Play many same-sized scenarios at once (compact: as in play); returns target_rate,
    avg_steps, avg_reward (summed over robots, per episode) and the per-episode tensors."""
    world = make_world(scenarios, rewards)
    total = play(world, act, compact=compact)
    return {
        "target_rate": float(world.visited.float().mean()),
        "avg_steps": float(world.t.float().mean()),
        "avg_reward": float(total.mean()),
        "steps": world.t.clone(),
        "completed": world.visited.sum(-1),
    }
