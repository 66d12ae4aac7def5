"""The simulator's episodes, tick by tick, without ROS: what it waits for, what it steps
with, whom it counts as lost, and the result. The simulator node (sim_node.py) publishes
each tick, hands the commands in and runs the timers.

Lockstep: after tick t is out, every awaited robot's command stamped t is taken (or
`deadline_s` passes: a missing command counts as "stay" and a missed deadline), then the
world steps. A robot that misses `max_missed` deadlines in a row is lost: no longer
awaited until it answers again (back); a late robot is awaited only once it answers
(joined). Over an injected delay of K ticks (links.py) the answer to tick t arrives at
t + K and the first K ticks await nobody. Realtime: the world steps at the rate with
whatever commands came since the tick before.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from . import topics
from .episode import EpisodeResult
from .links import Links
from .scenario import Scenario
from .world import make_world


class Stepping:
    def __init__(self, names: list[str], lockstep: bool, max_missed: int, late=(), links: Links | None = None):
        self.names, self.lockstep, self.max_missed = list(names), lockstep, max_missed
        self.late = set(late)
        self.radio = links or Links(receiver="sim")
        self.episode = -1
        self.unsaid: list[tuple[int, str, str]] = []  # robot events (tick, robot, what) not told yet
        self.deliveries = 0  # DDS deliveries: the simulator's messages times their readers, and commands

    def start(self, scenario: Scenario) -> None:
        self.episode += 1
        self.radio.reset()
        self.scenario = scenario
        self.world = make_world([scenario])
        n = len(self.names)
        # a tick's commands, in numpy: a torch element write costs far more, once per robot
        self.commands = np.zeros((1, n, 2), dtype=np.float32)
        self.answered = [False] * n
        self.awaited = [True] * n
        late = self.episode == 0 and self.late
        self.missed = [self.max_missed if late and name in self.late else 0 for name in self.names]  # in a row
        self.missed_total = [0] * n
        self.missed_at: dict[int, int] = {}  # tick -> robots that gave no command for it
        self.events: list[list] = []  # [tick, robot, what]
        self.ignored = dict.fromkeys(self.names, 0)  # commands from a publisher not the robot's
        self.started, self.started_monotonic = time.perf_counter(), time.monotonic()
        self.sent_at: dict[int, float] = {}  # tick -> when it was published (perf_counter)
        self.latencies: list[float] = []
        self.deliveries = 0
        self._completed = False

    @property
    def tick(self) -> int:
        return int(self.world.t[0])

    @property
    def done(self) -> bool:
        return bool(self.world.done[0])

    def lost(self, i: int) -> bool:
        return self.missed[i] >= self.max_missed

    def published(self) -> bool:
        """Tick `tick` is out. True when it may step at once (lockstep, and nobody to wait
        for, or commands the injected delay held complete it)."""
        tick = self.tick
        self.sent_at[tick] = time.perf_counter()
        self.sent_at.pop(tick - 64, None)
        self._completed = False
        if self.lockstep and not self.done:
            first = tick >= self.radio.delay_ticks  # no answer can have come through the delay yet
            self.awaited = [first and not self.lost(i) for i in range(len(self.names))]
            self.answered = [False] * len(self.names)
            self.commands.fill(0.0)
            self._completed = not any(self.awaited)
        self.radio.release(tick)  # commands held by the injected delay whose tick has come
        return self._completed

    def command(self, i: int, tick: int, vx: float, vy: float) -> bool:
        """Robot i's command answering `tick`, as it arrives (through the injected link).
        True when it completes a lockstep tick: step now."""
        self._completed = False
        if self.radio.active:
            self.radio[topics.CMD_VEL.path(self.names[i])].send(tick, lambda: self._take(i, tick, vx, vy), self.tick)
        else:
            self._take(i, tick, vx, vy)
        return self._completed

    def _take(self, i: int, tick: int, vx: float, vy: float) -> None:
        if self.done:
            return
        # Lockstep over an injected delay of K ticks: the answer at tick t is the one to
        # tick t - K, which the link hands on at t (commands act K ticks late, as in realtime).
        if self.lockstep and (tick != self.tick - self.radio.delay_ticks or self.answered[i]):
            return  # a late answer to an earlier tick, or a second answer
        if tick in self.sent_at:
            self.latencies.append(time.perf_counter() - self.sent_at[tick])
        if self.lost(i):
            self._event(i, "joined" if self.names[i] in self.late and not self._has_events(i) else "back")
        self.missed[i] = 0
        self.commands[0, i] = vx, vy
        self.answered[i] = True
        if self.lockstep and all(got or not wait for got, wait in zip(self.answered, self.awaited)):
            self._completed = True

    def deadline(self) -> None:
        """Lockstep: the deadline passed; every awaited robot that did not answer missed it."""
        for i, (got, wait) in enumerate(zip(self.answered, self.awaited)):
            if wait and not got:
                self._missed_one(i)

    def rate(self) -> None:
        """Realtime: the tick's time is up; every robot that did not answer missed it."""
        for i, got in enumerate(self.answered):
            if not got:
                self._missed_one(i)

    def step(self) -> None:
        self.world.step(torch.from_numpy(self.commands.copy()))
        if not self.lockstep:  # before publishing: that releases commands an injected delay held
            self.answered = [False] * len(self.names)
            self.commands.fill(0.0)

    def fell_back(self, robot: str, tick: int, why: str) -> None:
        """A robot's policy raised and it fell back (its /diagnostics report)."""
        if robot in self.names and not self.done:
            self.events.append([tick, robot, "fell_back", why])

    def _has_events(self, i: int) -> bool:
        return any(e[1] == self.names[i] for e in self.events)

    def _missed_one(self, i: int) -> None:
        self.missed[i] += 1
        self.missed_total[i] += 1
        self.missed_at[self.tick] = self.missed_at.get(self.tick, 0) + 1
        if self.missed[i] == self.max_missed:
            self._event(i, "lost")

    def _event(self, i: int, what: str) -> None:
        """A robot lost (max_missed ticks without a command in a row), back, or joined (a late
        robot's first answer): kept for the result, and to be told (unsaid)."""
        self.events.append([self.tick, self.names[i], what])
        self.unsaid.append((self.tick, self.names[i], what))

    def result(self) -> dict:
        return EpisodeResult.from_world(
            self.world,
            self.scenario,
            missed_deadlines=dict(zip(self.names, self.missed_total)),
            missed_by_tick=[[t, c] for t, c in sorted(self.missed_at.items())],
            robot_events=list(self.events),
            ignored_commands={n: c for n, c in self.ignored.items() if c},
            wall_time_s=time.perf_counter() - self.started,
            latency_ms=_percentiles(self.latencies),
            messages_per_tick=round(self.deliveries / max(1, self.tick), 1),
            started_monotonic_s=self.started_monotonic,
        ).to_dict()


def event_text(names: list[str], what: str, tick: int, max_missed: int) -> str:
    one = len(names) == 1
    if what == "lost":
        return (f"{', '.join(names)} lost at tick {tick}: no command for {max_missed} ticks in a row;"
                f" not waiting for {'it' if one else 'them'}")  # fmt: skip
    again = " again" if what == "back" else ""
    return f"{', '.join(names)} {what} at tick {tick}: {'it answers' if one else 'they answer'}{again}"


def _percentiles(seconds: list[float]) -> dict:
    if not seconds:
        return {}
    p50, p99 = np.percentile(np.asarray(seconds) * 1e3, [50, 99]).tolist()
    return {"p50": round(p50, 3), "p99": round(p99, 3), "n": len(seconds)}
