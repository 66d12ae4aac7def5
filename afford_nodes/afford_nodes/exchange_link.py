"""How a robot node carries the Exchange of a policy that talks (policies.exchange.Exchange;
CBBA's consensus is one): the same for every such policy, on the topic the policy names.

Messages are std_msgs/String holding one JSON object per robot and round: the envelope
`robot`, `tick`, `round`, then the policy's payload keys (for CBBA: agents, tasks, y, z,
s, changed, see README's topic table). QoS: reliable, volatile, depth 100
(topics.EXCHANGE_QOS). The participants are the team's robots whose nodes publish on the
topic; robots of other policies never see these messages.

When the policy starts an exchange at tick t, the link sends this robot's round-r payload,
waits for the round-r payloads of every other participant, hands them to the exchange,
and repeats until the exchange is over; then the node answers tick t. A malformed message
is dropped on arrival (the policy's check_payload). An exchange that hears from nobody for
`wait_s` ends with what this robot has (logged).
"""

from __future__ import annotations

import json
from collections.abc import Callable

from rclpy.clock import Clock, ClockType
from std_msgs.msg import String

from policies.exchange import Exchange, exchange_topic
from sim_node import ros_io
from sim_node.topics import EXCHANGE_QOS, Topic

ENVELOPE = ("robot", "tick", "round")


def envelope_of(msg: String) -> tuple[str, int, int, dict]:
    """(robot, tick, round, payload) of a message; ValueError names what is wrong."""
    try:
        d = json.loads(msg.data)
    except (json.JSONDecodeError, TypeError):
        raise ValueError("not a JSON object") from None
    if not isinstance(d, dict) or not all(k in d for k in ENVELOPE):
        raise ValueError(f"expected a JSON object with {', '.join(ENVELOPE)} and the policy's keys")
    robot, tick, round_ = d["robot"], d["tick"], d["round"]
    if not isinstance(robot, str) or not robot:
        raise ValueError("robot must be a name")
    if not (isinstance(tick, int) and isinstance(round_, int) and tick >= 0 and round_ >= 1):
        raise ValueError("tick and round must be integers (tick >= 0, round >= 1)")
    return robot, tick, round_, {k: v for k, v in d.items() if k not in ENVELOPE}


def envelope(robot: str, tick: int, round_: int, payload: dict) -> String:
    return String(data=json.dumps({"robot": robot, "tick": int(tick), "round": int(round_), **payload}))


class ExchangeLink:
    def __init__(self, node, robot: str, topic: str, check: Callable[[str, dict], object], wait_s: float = 2.0):
        """`check(sender, payload)`: the policy's payload check (ValueError when malformed)."""
        self.node, self.robot, self.topic, self.check = node, robot, topic, check
        entry = Topic(topic, "std_msgs/msg/String", EXCHANGE_QOS, "robots that talk")
        qos = ros_io.writer_qos(entry)
        self.pub = node.create_publisher(String, topic, qos)
        self.sub = node.create_subscription(String, topic, self._on_message, qos)
        self.inbox: dict[tuple[int, int], dict[str, dict]] = {}
        self.exchange: Exchange | None = None
        self.tick = -1
        self._then: Callable[[], None] | None = None
        self._warn = ros_io.RateLimitedWarnings(node.get_logger())
        self._timer = node.create_timer(wait_s, self._on_timeout, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer.cancel()

    def talking(self) -> list[str]:
        """Robots whose nodes publish on the topic (this one among them)."""
        return sorted({i.node_namespace.strip("/") for i in self.node.get_publishers_info_by_topic(self.topic)})

    def run(self, tick: int, exchange: Exchange, then: Callable[[], None]) -> None:
        """Carry `exchange` to its end, then call `then` (which answers tick `tick`)."""
        self.tick, self.exchange, self._then = tick, exchange, then
        self.inbox = {k: v for k, v in self.inbox.items() if k[0] >= tick}
        self._timer.reset()
        self._send()
        self._progress()

    def _send(self) -> None:
        payload = self.exchange.outgoing()
        self.pub.publish(envelope(self.robot, self.tick, self.exchange.round, payload))

    def _on_message(self, msg: String) -> None:
        try:
            robot, tick, round_, payload = envelope_of(msg)
            self.check(robot, payload)
        except ValueError as exc:
            self._warn.drop(self.topic, str(exc))
            return
        if robot == self.robot or tick < self.tick:
            return
        self.inbox.setdefault((tick, round_), {})[robot] = payload
        self._progress()

    def _progress(self) -> None:
        while self.exchange is not None:
            ex = self.exchange
            got = self.inbox.get((self.tick, ex.round), {})
            others = [a for a in ex.participants if a != self.robot]
            if not all(a in got for a in others):
                return
            self.inbox.pop((self.tick, ex.round), None)
            try:
                over = ex.incoming({a: got[a] for a in others})
            except ValueError as exc:
                self._warn.drop(self.topic, str(exc))
                return  # a malformed round: the exchange ends at the timeout with what it has
            for note in ex.take_notes():
                self._warn.drop(self.topic, note)
            self._timer.reset()
            if over:
                self._end(heard_everyone=True)
                return
            self._send()

    def _on_timeout(self) -> None:
        if self.exchange is None:
            self._timer.cancel()
            return
        self.node.get_logger().warning(
            f"{self.topic} at tick {self.tick}: no payload from every teammate in time (round {self.exchange.round});"
            " going on with what I have"
        )
        self._end(heard_everyone=False)

    def _end(self, heard_everyone: bool) -> None:
        ex, then = self.exchange, self._then
        self.exchange = self._then = None
        self._timer.cancel()
        ex.finish(heard_everyone)
        then()

    def reset(self) -> None:
        """A new episode: ticks restart at 0."""
        self.exchange, self._then, self.tick, self.inbox = None, None, -1, {}
        self._timer.cancel()



class ExchangeLinks:
    """A robot node's links, one per topic its policies have talked on (kept for a swap back)."""

    def __init__(self, node, robot: str):
        self.node, self.robot = node, robot
        self.links: dict[str, ExchangeLink] = {}

    def of(self, policy) -> ExchangeLink | None:
        return self.links.get(exchange_topic(policy) or "")

    def ensure(self, brain) -> None:
        """The link of `brain`'s policy, if it talks; it restarts with each episode."""
        topic = exchange_topic(brain.policy)
        if topic and topic not in self.links:
            link = self.links[topic] = ExchangeLink(self.node, self.robot, topic, type(brain.policy).check_payload)
            brain.on_new_episode.append(link.reset)
