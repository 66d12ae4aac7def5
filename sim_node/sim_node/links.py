"""A lossy, late radio link in software: this machine's kernel has no netem, so loss and
delay are injected in the receive path of the nodes (the simulator's commands, the robot
nodes' poses and capabilities), seeded, through the team YAML (`links:`) or the nodes'
parameters `link_drop`, `link_delay_ticks`, `link_seed`. No ROS here.

A message is dropped with probability `drop`; one that is kept is handed on once the
receiver's tick has passed its own stamp's tick by `delay_ticks` (a capability, which has
no stamp, counts from the tick it arrived at). Each stream (topic) draws from its own
generator seeded by `seed` and the topic name, so a run replays.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np

from .options import Option, non_negative


def _fraction(value) -> str | None:
    return None if 0.0 <= value < 1.0 else "expected a fraction in [0, 1)"


# The injected link of every node's receive path: the nodes' parameters and the team YAML's `links:`.
LINK_SETTINGS = (
    Option("link_drop", float, 0.0, "injected loss: fraction of received pose, capability and command messages dropped",
           check=_fraction, team="links.drop"),
    Option("link_delay_ticks", int, 0, "injected delay: ticks a received message is held", check=non_negative,
           team="links.delay_ticks"),
    Option("link_seed", int, 0, "seed of the injected loss", team="links.seed"),
)  # fmt: skip


class Link:
    def __init__(self, stream: str, drop: float = 0.0, delay_ticks: int = 0, seed: int = 0):
        self.drop, self.delay = float(drop), int(delay_ticks)
        self._rng = np.random.default_rng([int(seed), zlib.crc32(stream.encode())])
        self._held: list[tuple[int, int, Callable[[], None]]] = []  # (due tick, order, deliver)
        self._order = 0
        self.dropped = self.delayed = 0

    @property
    def active(self) -> bool:
        return self.drop > 0 or self.delay > 0

    def send(self, tick: int, deliver: Callable[[], None], now: int) -> None:
        """A message stamped `tick` arrives at the receiver's tick `now`."""
        if self.drop > 0 and self._rng.random() < self.drop:
            self.dropped += 1
            return
        due = tick + self.delay
        if due <= now:
            deliver()
            return
        self.delayed += 1
        self._order += 1
        self._held.append((due, self._order, deliver))

    def release(self, now: int) -> None:
        """Hand on every held message whose time has come, in the order they arrived."""
        if not self._held:
            return
        due = sorted(h for h in self._held if h[0] <= now)
        self._held = [h for h in self._held if h[0] > now]
        for _, _, deliver in due:
            deliver()

    def reset(self) -> None:
        """A new episode: ticks start again, what was held belongs to the old one."""
        self._held.clear()


class Links:
    """One Link per stream, made on first use with the same settings."""

    def __init__(self, drop: float = 0.0, delay_ticks: int = 0, seed: int = 0, receiver: str = ""):
        """`receiver` names the receiving node: each receiver draws its own losses."""
        self.drop, self.delay_ticks, self.seed, self.receiver = drop, delay_ticks, seed, receiver
        self._links: dict[str, Link] = {}

    @property
    def active(self) -> bool:
        return self.drop > 0 or self.delay_ticks > 0

    def __getitem__(self, stream: str) -> Link:
        if stream not in self._links:
            self._links[stream] = Link(f"{self.receiver}:{stream}", self.drop, self.delay_ticks, self.seed)
        return self._links[stream]

    def release(self, now: int) -> None:
        for link in self._links.values():
            link.release(now)

    def reset(self) -> None:
        for link in self._links.values():
            link.reset()

    def counts(self) -> dict[str, int]:
        return {"dropped": sum(x.dropped for x in self._links.values()), "delayed": sum(x.delayed for x in self._links.values())}
