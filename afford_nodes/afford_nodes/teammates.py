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


@dataclass(eq=False)  # one object per teammate and table: equal is the same (and `in` a C loop)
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

    @property
    def believed(self) -> float | None:
        return None if self.capability is None else min(self.capability, self.bound)


class Members(tuple):
    """members() of a robot whose team table the other robots of its process share: the
    table's members in team order without the robot's own entry, which is row `row` of
    `shared` (view.team_views then builds the rows of all of them once)."""

    shared: tuple
    row: int

    def __new__(cls, shared: tuple, row: int):
        self = super().__new__(cls, shared[:row] + shared[row + 1 :])
        self.shared, self.row = shared, row
        return self


class TeamTable:
    """The teammates' poses, capabilities and evidence as one process hears them: one for
    each robot on its own, and one that the robot nodes of a container share when they hear
    alike (team_hub.TeamHub.team_table): a pose is set once, the evidence weighed once per
    targets message and what changed, the team listed once, not once per robot.
    Every robot still sees only the teammates it discovered (TeamModel), never itself."""

    def __init__(self):
        self.mates: dict[str, Teammate] = {}
        self._holders: dict[str, int] = {}  # how many models hold each teammate
        self.version = 0  # bumped when a teammate comes or goes, or an episode starts
        self.poses = 0  # poses set
        self.runs = 0  # poses set whose tick differs from the pose set before
        self.run_tick: int | None = None
        self.capabilities = 0  # capabilities changed
        self._order: tuple[int, tuple] | None = None  # (version, the mates as waits() scans them)
        self._sorted: tuple[int, tuple] | None = None  # (version, the mates in team order)
        self._members: tuple | None = None  # (what they were listed for, the members)
        self._weighed: tuple | None = None  # (targets, what else they were weighed with)
        self.lowered: list[tuple[str, float]] = []  # every belief evidence lowered, in order

    def hold(self, name: str, tick: int) -> None:
        if name not in self.mates:
            self.mates[name] = Teammate(name, seen_at=max(tick, 0))
            self._holders[name] = 0
            self.version += 1
        self._holders[name] += 1

    def release(self, name: str) -> None:
        self._holders[name] -= 1
        if not self._holders[name]:
            del self.mates[name], self._holders[name]
            self.version += 1

    def set_capability(self, name: str, value: float) -> None:
        mate = self.mates.get(name)
        if mate is not None and mate.capability != value:
            mate.capability = value
            self.capabilities += 1

    def set_pose(self, name: str, tick: int, x: float, y: float) -> None:
        # Messages of one publisher arrive in order, so the last one received is the latest,
        # also across an episode boundary where ticks restart.
        mate = self.mates.get(name)
        if mate is not None:
            self.poses += 1
            if tick != self.run_tick:
                self.runs += 1
                self.run_tick = tick
            mate.pose_tick, mate.x, mate.y = tick, x, y

    def order(self) -> tuple[Teammate, ...]:
        if self._order is None or self._order[0] != self.version:  # not a copy per message: N of them a tick
            self._order = (self.version, tuple(self.mates.values()))
        return self._order[1]

    def sorted(self) -> tuple[Teammate, ...]:
        if self._sorted is None or self._sorted[0] != self.version:  # (sorted once, not at every decision)
            self._sorted = (self.version, tuple(sorted(self.mates.values(), key=lambda m: m.key)))
        return self._sorted[1]

    def members(self, tick: int, stale_ticks: int) -> tuple[Teammate, ...]:
        """Teammates with a capability and a pose of `tick` or before, at most stale_ticks
        old, in team order: listed once for what has come."""
        key = (tick, stale_ticks, self.poses, self.capabilities, self.version)
        if self._members is None or self._members[0] != key:
            listed = tuple(
                m
                for m in self.sorted()
                if m.capability is not None and m.pose_tick is not None and m.pose_tick <= tick and tick - m.pose_tick <= stale_ticks
            )
            self._members = (key, listed)
        return self._members[1]

    def weigh(self, targets, visit_radius: float) -> None:
        """The evidence of one tick's targets (messages.Targets) against teammates' poses of
        that tick (module docstring): beliefs lowered are appended to `lowered`. Weighed
        again only when poses, capabilities or teammates changed since."""
        rest = (visit_radius, self.poses, self.capabilities, self.version)
        if self._weighed is not None and self._weighed[0] is targets and self._weighed[1] == rest:
            return
        self._weighed = (targets, rest)  # (held here, so the message's id cannot be reused)
        tick = targets.tick
        mates = [m for m in self.mates.values() if m.pose_tick == tick and m.capability is not None]  # believed known
        if not mates:
            return
        closest = _closest_targets(targets, [(m.x, m.y) for m in mates])
        for m, (j, dist) in zip(mates, closest):
            if dist < visit_radius and not targets.visited[j]:  # (rare: checked on, not vectorized)
                requirement = np.float32(targets.requirements[j])
                if np.float32(m.believed) >= requirement:
                    m.bound = float(np.nextafter(requirement, np.float32(0)))
                    self.lowered.append((m.name, m.bound))

    def new_episode(self, tick: int) -> None:
        """Ticks restarted: forget poses of the old episode (those after `tick`), keep who
        is there and what they can do. Poses of the new episode that came first are kept.
        (Each robot sharing the table says so when its own episode restarts; the second
        time, only poses after `tick` are forgotten again: in a container the robots' own
        tick-0 poses come with the teammates' ones, so none is a tick behind.)"""
        for mate in self.mates.values():
            if mate.pose_tick is not None and mate.pose_tick > tick:
                mate.pose_tick = None
            mate.seen_at = tick
        self.version += 1


class TeamModel:
    """What one robot believes of its team: the teammates it discovered, in its team table
    (its own, or one the robots of its process share), seen through its own stale_ticks."""

    def __init__(self, ego: str, stale_ticks: int = 3, table: TeamTable | None = None):
        self.ego = ego
        self.stale_ticks = stale_ticks
        self.table = TeamTable() if table is None else table
        self._held: set[str] = set()  # the teammates it discovered
        self._scan: tuple | None = None  # (tick, k, version, poses, runs): waits(tick) found mates before the k-th done
        self._told = 0  # the table's lowered beliefs it was told of

    @property
    def held(self) -> frozenset[str]:
        """The teammates it discovered."""
        return frozenset(self._held)

    @property
    def mates(self) -> dict[str, Teammate]:
        return {n: m for n, m in self.table.mates.items() if n in self._held}

    def discover(self, name: str, tick: int) -> None:
        if name != self.ego and name not in self._held:
            self._held.add(name)
            self.table.hold(name, tick)

    def forget(self, name: str) -> None:
        if name in self._held:
            self._held.discard(name)
            self.table.release(name)

    def set_capability(self, name: str, value: float) -> None:
        if name in self._held:
            self.table.set_capability(name, value)

    def set_pose(self, name: str, tick: int, x: float, y: float) -> None:
        if name in self._held:
            self.table.set_pose(name, tick, x, y)

    def observe(self, targets, visit_radius: float) -> list[tuple[str, float]]:
        """Weigh the evidence of one tick's targets (messages.Targets) against teammates'
        poses of that tick; returns (name, new belief) for every teammate believed less
        since it last asked (by its table, weighed for it or for a robot sharing it)."""
        table = self.table
        table.weigh(targets, visit_radius)
        if self._told == len(table.lowered):
            return []
        told, self._told = table.lowered[self._told :], len(table.lowered)
        return [(name, belief) for name, belief in told if name in self._held]

    def new_episode(self, tick: int = 0) -> None:
        """Ticks restarted: forget poses of the old episode (those after `tick`), keep who
        is there and what they can do. Poses of the new episode that came first are kept."""
        self.table.new_episode(tick)
        self._scan = None

    def _holds_all(self) -> bool:
        """It holds every teammate of its table (the table holds at most itself besides)."""
        return len(self._held) + (self.ego in self.table.mates) == len(self.table.mates)

    def _awaited(self, mate: Teammate, tick: int) -> bool:
        """Not stale, and its capability or its pose of `tick` is missing (a pose of a later
        tick too: across an episode boundary it is the old episode's, come late). (Written
        out: N^2 calls a tick.)"""
        last = mate.pose_tick
        if last == tick:
            return mate.capability is None
        return tick - (mate.seen_at if last is None else last) <= self.stale_ticks

    def waits(self, tick: int) -> bool:
        """waiting_for(tick) is not empty. Called on every message, so it resumes where it
        stopped: a mate that is done at a tick stays done until a pose of another tick comes
        (or a teammate comes or goes, or an episode starts), and a robot scans its teammates
        about once a tick instead of once per message (N^2 a tick, which made 50 robots O(N^3))."""
        t = self.table
        mates = t.order()
        s = self._scan
        resume = s is not None and s[0] == tick and s[2] == t.version and (s[3] == t.poses or (s[4] == t.runs and t.run_tick == tick))
        k = s[1] if resume else 0
        me = t.mates.get(self.ego)
        held = None if self._holds_all() else self._held
        while k < len(mates):
            m = mates[k]
            if m is not me and (held is None or m.name in held) and self._awaited(m, tick):
                break
            k += 1
        self._scan = (tick, k, t.version, t.poses, t.runs)
        return k < len(mates)

    def waiting_for(self, tick: int) -> list[str]:
        return [m.name for m in self.table.mates.values() if m.name in self._held and self._awaited(m, tick)]

    def members(self, tick: int) -> list[Teammate] | Members:
        """Teammates in the team at `tick`, in team order (without the ego)."""
        shared = self.table.members(tick, self.stale_ticks)
        if not self._holds_all():
            return [m for m in shared if m.name in self._held]
        me = self.table.mates.get(self.ego)
        if me is not None and me in shared:
            return Members(shared, shared.index(me))
        return list(shared)


_closest_of: list = [None, {}]  # [the targets message, {(x, y): (closest target, its distance)}]


def _closest_targets(targets, positions: list[tuple[float, float]]) -> list[tuple[int, float]]:
    """(index, distance) of the closest target of each position, remembered for the last
    targets message: a table weighs one message again as more poses of its tick come, and
    a container's tables (its robots with a link fault keep their own) ask for the same
    teammates' poses. float32 distances, as the targets' positions are."""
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
