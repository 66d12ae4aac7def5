"""A subscription that tells who sent each message: the DDS publisher GID.

rclpy hands a callback the message and at most its timestamps and sequence numbers;
rmw_message_info_t also carries the sending publisher's GID (for Fast DDS its DDS
GUID, the same 16 bytes the graph reports as TopicEndpointInfo.endpoint_gid), which is
what lets the simulator take a robot's commands only from the publisher it matched
(docs/faults.md). So the messages are read from a reader kept out of the executor
(private_reader.py), then deserialized by rclpy. A plain raw subscription on
the same topic is the doorbell: its callback, in the executor, takes whatever the
reader holds. The middleware fills the two readers one after the other, so a doorbell
can ring before the reader has its copy: the subscription counts the rings it owes a
message and a timer takes until it has them (a single retry can come too early on a
loaded machine). A guard condition rung by rcl's on-new-message callback would be neater,
but rclpy's events executor does not run guard conditions.
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.serialization import deserialize_message

from .private_reader import PrivateReader


class Rings:
    """The count a SenderSubscription keeps of its doorbell's rings against the messages
    taken from its reader (no ROS). Above 0 the reader is behind the doorbell (a timer
    takes until it has them), below 0 ahead (a take got messages whose rings are still to
    come); either for at most GIVE_UP_S: rings that never came (the doorbell's reader's
    history overflowed), or messages this reader never had, are let go of."""

    GIVE_UP_S = 1.0

    def __init__(self):
        self.owed, self._since = 0, 0.0

    def ring(self, now: float) -> None:
        if self.owed < 0 and now - self._since > self.GIVE_UP_S:
            self.owed = 0  # rings that never came
        self.owed += 1

    def took(self, count: int, now: float) -> None:
        was, self.owed = self.owed, self.owed - count
        if self.owed < 0 <= was:
            self._since = now  # ahead from now on

    def behind(self, now: float) -> bool:
        """After a ring's take: True when the reader is behind from now on (start retrying)."""
        if self.owed == 1:
            self._since = now
            return True
        return False

    def retried(self, now: float) -> bool:
        """After a retry's take: True when retrying is over (nothing owed, or owed for longer
        than GIVE_UP_S: messages this reader never had)."""
        if self.owed <= 0 or now - self._since > self.GIVE_UP_S:
            self.owed = min(self.owed, 0)
            return True
        return False


class SenderSubscription:
    """Subscribe `node` to `topic`; callback(msg, gid) with the sender's 16-byte GID (with
    `raw`, the message's serialized bytes instead). Call destroy() before the node goes."""

    RETRY_S = 0.002  # the timer's period while a ring is owed its message

    def __init__(self, node, msg_type, topic: str, qos, callback, raw: bool = False):
        self._reader = PrivateReader(node, msg_type, topic, qos)
        self._node, self._type, self._callback, self._raw = node, msg_type, callback, raw
        self.rings = Rings()
        # a steady clock of its own: the retry is wall time, and the events executor warns
        # of a clock with many timers (one per robot on the simulator's)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._retry = node.create_timer(self.RETRY_S, self._on_retry, clock=steady, autostart=False)
        self._doorbell = node.create_subscription(msg_type, topic, self._on_doorbell, qos, raw=True)

    def _on_doorbell(self, _raw) -> None:
        now = time.monotonic()
        self.rings.ring(now)
        self._take_all(now)
        if self.rings.behind(now):
            self._retry.reset()

    def _on_retry(self) -> None:
        now = time.monotonic()
        self._take_all(now)
        if self.rings.retried(now):
            self._retry.cancel()

    def _take_all(self, now: float) -> None:
        """Hand every message the reader holds to the callback."""
        count = 0
        while self._reader is not None and (taken := self._reader.take()) is not None:  # (one may destroy it)
            count += 1
            data, gid = taken
            self._callback(data if self._raw else deserialize_message(data, self._type), gid)
        self.rings.took(count, now)

    def publisher_count(self) -> int:
        """Publishers matched with it (QoS-compatible ones: those whose messages can come);
        its own count, not a lookup in the graph (which is linear in the graph's writers,
        and asked for every robot each second)."""
        return self._doorbell.get_publisher_count()

    def destroy(self) -> None:
        if self._reader is None:
            return
        self._node.destroy_subscription(self._doorbell)
        self._node.destroy_timer(self._retry)
        self._reader.destroy()
        self._reader = None
