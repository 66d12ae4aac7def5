"""What a robot believes about its teammates, built only from their pose and capability
topics. No ROS here: the node feeds messages in, asks who to wait for and who is in the team.

A teammate is *in the team* at tick t once its capability is known and its last pose is at
most `stale_ticks` old. The robot *waits* at tick t for every teammate that is not stale
(counting from its last pose, or from when it was discovered if no pose came yet) and whose
pose of tick t or capability is still missing. Team order is natural name order
(robot_2 before robot_10), the same order the in-process rollout uses for generated
scenarios, so both compute bit-identical affordances.

Evidence against a claim: a teammate that stands within the visit radius of its closest
target, which it claims it can afford, while that target stays unvisited at the same
tick, cannot afford it (Algorithm 2 would have had it complete its closest affordable
target). observe() then lowers what this robot believes of it to just below that
requirement, without any message: `believed` is the published capability capped by such
evidence, and it is what the team view uses.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field

import numpy as np


@functools.lru_cache(maxsize=4096)
def natural_key(name: str) -> tuple:
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name))


@dataclass
class Teammate:
    name: str
    seen_at: int  # the ego's tick when this teammate was discovered
    capability: float | None = None  # as it publishes it
    pose_tick: int | None = None
    x: float = 0.0
    y: float = 0.0
    bound: float = math.inf  # evidence: its true capability is below this
    key: tuple = field(init=False, repr=False, compare=False)  # natural_key(name), for team order

    def __post_init__(self) -> None:
        self.key = natural_key(self.name)

    def last_tick(self) -> int:
        return self.pose_tick if self.pose_tick is not None else self.seen_at

    @property
    def believed(self) -> float | None:
        return None if self.capability is None else min(self.capability, self.bound)


class TeamModel:
    def __init__(self, ego: str, stale_ticks: int = 3):
        self.ego = ego
        self.stale_ticks = stale_ticks
        self.mates: dict[str, Teammate] = {}
        self._scan: tuple[int, int] | None = None  # (tick, k): waits(tick) found mates before the k-th done
        self._order: tuple[Teammate, ...] | None = None  # the mates as waits() scans them, kept until one comes or goes
        self._sorted: tuple[Teammate, ...] | None = None  # the mates in team order, kept until one comes or goes

    def discover(self, name: str, tick: int) -> None:
        if name != self.ego and name not in self.mates:
            self.mates[name] = Teammate(name, seen_at=max(tick, 0))
            self._scan = self._order = self._sorted = None

    def forget(self, name: str) -> None:
        self.mates.pop(name, None)
        self._scan = self._order = self._sorted = None

    def set_capability(self, name: str, value: float) -> None:
        if name in self.mates:
            self.mates[name].capability = value

    def set_pose(self, name: str, tick: int, x: float, y: float) -> None:
        # Messages of one publisher arrive in order, so the last one received is the latest,
        # also across an episode boundary where ticks restart.
        mate = self.mates.get(name)
        if mate is not None:
            if self._scan is not None and tick != self._scan[0]:
                self._scan = None  # a pose of another tick: a mate done may be awaited again
            mate.pose_tick, mate.x, mate.y = tick, x, y

    def observe(self, targets, visit_radius: float) -> list[tuple[str, float]]:
        """Weigh the evidence of one tick's targets (messages.Targets) against teammates'
        poses of that tick; returns (name, new belief) for every teammate believed less."""
        tick = targets.tick
        mates = [m for m in self.mates.values() if m.pose_tick == tick and m.capability is not None]  # believed known
        if not mates:
            return []
        closest = _closest_targets(targets, [(m.x, m.y) for m in mates])
        lowered = []
        for m, (j, dist) in zip(mates, closest):
            if dist < visit_radius and not targets.visited[j]:  # (rare: checked on, not vectorized)
                requirement = np.float32(targets.requirements[j])
                if np.float32(m.believed) >= requirement:
                    m.bound = float(np.nextafter(requirement, np.float32(0)))
                    lowered.append((m.name, m.bound))
        return lowered

    def new_episode(self, tick: int = 0) -> None:
        """Ticks restarted: forget poses of the old episode (those after `tick`), keep who
        is there and what they can do. Poses of the new episode that came first are kept."""
        for mate in self.mates.values():
            if mate.pose_tick is not None and mate.pose_tick > tick:
                mate.pose_tick = None
            mate.seen_at = tick
        self._scan = None

    def _fresh(self, mate: Teammate, tick: int) -> bool:
        return tick - mate.last_tick() <= self.stale_ticks

    def _awaited(self, mate: Teammate, tick: int) -> bool:
        """Not stale, and its capability or its pose of `tick` is missing (a pose of a later
        tick too: across an episode boundary it is the old episode's, come late). (Written
        out, not through _fresh: N^2 calls a tick.)"""
        last = mate.pose_tick
        if last == tick:
            return mate.capability is None
        return tick - (mate.seen_at if last is None else last) <= self.stale_ticks

    def waits(self, tick: int) -> bool:
        """waiting_for(tick) is not empty. Called on every message, so it resumes where it
        stopped: a mate that is done at a tick stays done until a pose of another tick comes
        (set_pose then starts the scan again), and a robot scans its teammates about once a
        tick instead of once per message (N^2 a tick, which made 50 robots O(N^3))."""
        if self._order is None:
            self._order = tuple(self.mates.values())  # not a copy per message: N of them a tick
        mates = self._order
        k = self._scan[1] if self._scan is not None and self._scan[0] == tick else 0
        while k < len(mates) and not self._awaited(mates[k], tick):
            k += 1
        self._scan = (tick, k)
        return k < len(mates)

    def waiting_for(self, tick: int) -> list[str]:
        return [m.name for m in self.mates.values() if self._awaited(m, tick)]

    def members(self, tick: int) -> list[Teammate]:
        """Teammates in the team at `tick`, in team order (without the ego)."""
        if self._sorted is None:  # (sorted once, not at every decision)
            self._sorted = tuple(sorted(self.mates.values(), key=lambda m: m.key))
        return [
            m
            for m in self._sorted
            if m.capability is not None and m.pose_tick is not None and m.pose_tick <= tick and self._fresh(m, tick)
        ]


_closest_of: list = [None, {}]  # [the targets message, {(x, y): (closest target, its distance)}]


def _closest_targets(targets, positions: list[tuple[float, float]]) -> list[tuple[int, float]]:
    """(index, distance) of the closest target of each position, remembered for the last
    targets message: a container's robots ask it for the same teammates' poses (N^2 asks a
    tick, N distinct positions). float32 distances, as the targets' positions are."""
    if _closest_of[0] is not targets:  # (held here, so its id cannot be reused)
        _closest_of[:] = targets, {}
    known = _closest_of[1]
    new = list(dict.fromkeys(p for p in positions if p not in known))
    if new:
        xy = np.array(new, dtype=targets.positions.dtype)
        d = np.hypot(targets.positions[None, :, 0] - xy[:, :1], targets.positions[None, :, 1] - xy[:, 1:])  # [K, M]
        j = d.argmin(axis=1)
        known.update(zip(new, zip(j.tolist(), d[np.arange(len(new)), j].tolist())))
    return [known[p] for p in positions]
