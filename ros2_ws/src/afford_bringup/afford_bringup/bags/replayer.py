"""The replayer: republishes a bag's messages (the recorded CDR bytes, unchanged) with the
recorded timing, scaled by `rate`, on publishers with each topic's recorded QoS (a topic
that was latched is latched again: transient_local, its recorded depth). The recorded
/clock is one of those topics, so nodes with use_sim_time run on the bag's sim time.

Timing follows the receive times the recorder stamped (log_time): message k is published
(log_time_k - log_time_0) / rate wall seconds after the first.
"""

from __future__ import annotations

import time

import rclpy
from rclpy.node import Node

from .format import BagReader, message_class
from .qos import qos_from_dicts

SETTLE_S = 0.5  # after creating publishers, let subscribers discover them
ACK_TIMEOUT_S = 5.0


class Replayer(Node):
    def __init__(self, reader: BagReader, topics: list[str], **kwargs):
        super().__init__("replayer", **kwargs)
        self.reader = reader
        self.topics = topics
        self.publishers_by_topic = {}
        for name in topics:
            info = reader.topics[name]
            qos = qos_from_dicts(info.qos)
            if all(int(p.get("depth", 0) or 0) == 0 for p in info.qos):
                qos.depth = 1 if qos.durability.name.lower() == "transient_local" else 10
            self.publishers_by_topic[name] = self.create_publisher(message_class(info.type), name, qos)

    def wait_for_subscribers(self, timeout_s: float) -> list[str]:
        """Wait until every topic has a matched subscriber; returns the topics without one."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [t for t, p in self.publishers_by_topic.items() if p.get_subscription_count() == 0]
            if not missing or time.monotonic() > deadline:
                return missing
            time.sleep(0.05)

    def play(self, rate: float = 1.0) -> int:
        """Publish every selected message once; returns how many were published."""
        messages = list(self.reader.iter(self.topics))
        if not messages:
            return 0
        first = messages[0].log_time_ns
        start = time.monotonic()
        for k, m in enumerate(messages):
            due = start + (m.log_time_ns - first) / 1e9 / rate
            while True:
                if not rclpy.ok():
                    return k
                wait = due - time.monotonic()
                if wait <= 0:
                    break
                time.sleep(min(wait, 0.1))
            try:
                self.publishers_by_topic[m.topic].publish(m.data)
            except RuntimeError:  # rclpy's RCLError, raised by a context shut down
                if rclpy.ok():
                    raise
                return k  # SIGINT shut the context down between the check and the publish
        return len(messages)

    def wait_acked(self) -> None:
        from rclpy.duration import Duration

        for pub in self.publishers_by_topic.values():
            if not rclpy.ok():
                return
            try:
                pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
            except RuntimeError:  # rclpy's RCLError, raised by a context shut down
                if rclpy.ok():
                    raise
                return


def replay(
    bag: str,
    topics: list[str] | None = None,
    rate: float = 1.0,
    loop: bool = False,
    wait_subscribers_s: float = 0.0,
    progress=None,
) -> dict:
    """Replay a bag (selected topics) once, or until Ctrl-C (SIGINT or SIGTERM) with `loop`;
    `interrupted` in the result says whether a signal ended it."""
    from sim_node.errors import ConfigError

    if not rate > 0:
        raise ConfigError(f"--rate must be positive, got {rate}")
    reader = BagReader(bag)
    chosen = reader.select(topics)
    reader.check_types(chosen)
    rclpy.init(args=["--ros-args", "--log-level", "warn"])
    node = None
    published, rounds, interrupted = 0, 0, False
    started = time.monotonic()
    try:
        node = Replayer(reader, chosen)
        time.sleep(SETTLE_S)
        missing = []
        if wait_subscribers_s > 0:
            missing = node.wait_for_subscribers(wait_subscribers_s)
            time.sleep(SETTLE_S)  # this side has matched them; give their side the same time
        if missing and progress:
            progress(f"warning: no subscriber on {', '.join(missing)}; publishing anyway")
        if progress:
            stop = "until Ctrl-C" if loop else "Ctrl-C stops it"
            progress(f"replaying {sum(reader.topics[t].count for t in chosen)} messages on {len(chosen)} topics, {stop}")
        try:
            while rclpy.ok():
                published += node.play(rate)
                if not rclpy.ok():
                    break
                rounds += 1
                if progress:
                    progress(f"round {rounds}: {published} messages published")
                if not loop:
                    break
            node.wait_acked()
        except KeyboardInterrupt:
            interrupted = True
        interrupted = interrupted or not rclpy.ok()
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return {
        "bag": str(reader.path),
        "topics": chosen,
        "published": published,
        "rounds": rounds,
        "rate": rate,
        "wall_time_s": time.monotonic() - started,
        "bag_duration_s": reader.duration_ns / 1e9,
        "interrupted": interrupted,
    }
