"""The newest tick the simulator has published that has reached this process.

A process that falls behind (its executor works through messages of ticks that are over)
would decide for each of them in turn, and each of those answers comes after its tick:
in real time at 10 Hz a 100-robot container that fell behind once stayed 4 to 6 ticks
behind (docs/scale.md). The targets cloud of every tick also comes into a private reader
(sim_node.private_reader) that the middleware fills at arrival, ahead of the executor's
queue; a decision for a tick older than the newest one there answers a tick that is
over (in lockstep too: the simulator publishes tick t + 1 only once tick t is closed), so
the team hub does not take it.
"""

from __future__ import annotations

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from sim_node import messages, ros_io, topics
from sim_node.private_reader import PrivateReader


class NewestTick:
    def __init__(self, node):
        self._reader = PrivateReader(node, PointCloud2, topics.TARGETS.path(), ros_io.reader_qos(topics.TARGETS))
        self.tick: int | None = None  # the newest valid cloud's (of any episode)

    def poll(self) -> int | None:
        """Take what has come; the tick of the newest valid targets cloud (None before one)."""
        while (taken := self._reader.take()) is not None:
            try:  # the same checks as a robot's (a saboteur's cloud must not say what time it is)
                self.tick = messages.cloud_to_targets(deserialize_message(taken[0], PointCloud2)).tick
            except Exception:  # noqa: BLE001 (a malformed cloud: the robots drop and report it)
                continue
        return self.tick

    def destroy(self) -> None:
        self._reader.destroy()
