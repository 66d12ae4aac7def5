"""The newest tick the simulator has published that has reached this process.

A process that falls behind (its executor works through messages of ticks that are over)
would decide for each of them in turn, and each of those answers comes after its tick,
so it would stay behind (docs/scale.md). The targets cloud of every tick also comes into a private reader
(sim_node.private_reader) that the middleware fills at arrival, ahead of the executor's
queue; a decision for a tick older than the newest one there answers a tick that is
over (in lockstep too: the simulator publishes tick t + 1 only once tick t is closed), so
the team hub does not take it.

Episodes restart at tick 0, and the two readers may be an episode apart for a moment at
the boundary (either may have its copy first): ticks are compared only while both have
seen as many episode starts, so a robot at tick 0 of a new episode is never taken for
one behind the old episode's last tick.
"""

from __future__ import annotations

import contextlib

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from sim_node import messages, ros_io, topics
from sim_node.private_reader import PrivateReader


class Run:
    """The last tick of a sequence of targets clouds, and how many episodes it started. A
    cloud that the robots drop (messages.episode_problem: a saboteur's, or one of the last
    episode come late) says nothing of what time it is."""

    def __init__(self):
        self.last: messages.Targets | None = None
        self.episodes = 0

    @property
    def tick(self) -> int | None:
        return None if self.last is None else self.last.tick

    def add(self, targets: messages.Targets) -> None:
        if messages.episode_problem(self.last, targets) is not None:
            return
        if self.last is not None and targets.tick == 0 < self.last.tick:
            self.episodes += 1
        self.last = targets


class NewestTick:
    def __init__(self, node):
        self._reader = PrivateReader(node, PointCloud2, topics.TARGETS.path(), ros_io.reader_qos(topics.TARGETS))
        self._arrived = Run()  # the private reader's: what has reached the process
        self._heard = Run()  # the executor's: what the robots have been handed

    def heard(self, msg: PointCloud2) -> None:
        """A targets cloud the executor hands the robots (read once for all of them)."""
        with contextlib.suppress(messages.MessageError):  # the robots drop it and say so
            self._heard.add(ros_io.read_targets(msg))

    def poll(self) -> None:
        """Take what has reached the process (once per batch of decisions, not per robot)."""
        while (taken := self._reader.take()) is not None:
            try:  # the robots' checks: a saboteur's cloud must not say what time it is
                self._arrived.add(messages.cloud_to_targets(deserialize_message(taken[0], PointCloud2)))
            except Exception:  # noqa: BLE001 (a malformed cloud: the robots drop and report it)
                continue

    def over(self, tick: int) -> bool:
        """Tick `tick` of the robots' episode is over: a later one had reached the process
        at the last poll()."""
        newest = self._arrived.tick
        return newest is not None and self._arrived.episodes == self._heard.episodes and tick < newest

    @property
    def tick(self) -> int | None:
        """The newest tick that has reached the process (None before one)."""
        return self._arrived.tick

    def destroy(self) -> None:
        self._reader.destroy()
