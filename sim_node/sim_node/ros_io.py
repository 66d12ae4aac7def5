"""What every node of the project does with rclpy: QoS profiles of the topic contract
(sim_node.topics), parameters declared with one-line errors, the executor, rate-limited
warnings for dropped messages, and the main() of a node process. Message conversions are
in sim_node.messages (no rclpy there).
"""

from __future__ import annotations

import math
import os
import time

import rclpy
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from . import messages
from .errors import AffordError
from .heap import freeze_startup_objects, keep_freed_memory
from .topics import QoS, Topic


def qos_profile(qos: QoS) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=qos.depth,
        reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.latched else DurabilityPolicy.VOLATILE,
    )


def writer_qos(topic: Topic) -> QoSProfile:
    return qos_profile(topic.writer)


def reader_qos(topic: Topic) -> QoSProfile:
    return qos_profile(topic.reader_qos)


def read_once_per_message(read):
    """read(msg), remembered for the last message object read (not when it raised): a
    container's team hub hands one message object to each of its robots, so a pose or a
    targets cloud is read once per process instead of once per robot. The value is shared:
    its readers must not change it."""
    last: list = [None, None]

    def reader(msg):
        if msg is last[0]:  # the same object (held here, so its id cannot be reused)
            return last[1]
        value = read(msg)
        last[:] = msg, value
        return value

    return reader


def _read_raw(data: bytes, in_place, msg_type, read):
    """in_place(data) when it reads the usual layout, else the deserialized message read
    by read(msg); MessageError when it breaks the contract or is no msg_type."""
    value = in_place(data)
    if value is not None:
        return value
    try:
        msg = deserialize_message(bytes(data), msg_type)
    except Exception as exc:  # rclpy's own error types for bytes that are not the type
        raise messages.MessageError(f"not a serialized {msg_type.__name__} ({exc})") from None
    return read(msg)


def read_raw_pose(data: bytes) -> tuple[int, float, float]:
    """(tick, x, y) of a raw subscription's serialized PoseStamped: read in place when it
    has the usual layout (messages.read_pose_cdr), else deserialized and read_pose'd.
    MessageError when it breaks the contract or is no PoseStamped."""
    return _read_raw(data, messages.read_pose_cdr, PoseStamped, messages.read_pose)


def read_raw_command(data: bytes) -> tuple[int, float, float]:
    """(tick, vx, vy) of a serialized TwistStamped, as read_raw_pose reads a pose
    (messages.read_command_cdr, else read_command)."""
    return _read_raw(data, messages.read_command_cdr, TwistStamped, messages.read_command)


read_targets = read_once_per_message(messages.cloud_to_targets)
read_raw_pose_once = read_once_per_message(read_raw_pose)  # a hub hands one pose's bytes to each of its robots


class RateLimitedWarnings:
    """Warn about dropped messages at most once per `period_s` per topic, with a count."""

    def __init__(self, logger, period_s: float = 5.0):
        self._logger, self._period = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.dropped = 0

    def drop(self, topic: str, reason: str) -> None:
        self.dropped += 1
        now = time.monotonic()
        if now - self._last.get(topic, -math.inf) >= self._period:
            extra = self._suppressed.pop(topic, 0)
            more = f" ({extra} more dropped since the last warning)" if extra else ""
            self._logger.warning(f"dropped a message on {topic}: {reason}{more}")
            self._last[topic] = now
        else:
            self._suppressed[topic] = self._suppressed.get(topic, 0) + 1


_TYPE_NAMES = {bool: "a boolean", int: "an integer", float: "a number with a decimal point (1.0, not 1)", str: "a string"}


class Alarm:
    """A steady-clock timer that calls `callback` once, `period_s` after start(); start()
    while it runs changes nothing. (`running` is a flag: rclpy's own check costs more, and
    it is asked on every message.)"""

    def __init__(self, node, period_s: float, callback):
        from rclpy.clock import Clock, ClockType

        self.running = False
        self._callback = callback
        self._timer = node.create_timer(period_s, self._ring, clock=Clock(clock_type=ClockType.STEADY_TIME), autostart=False)

    def start(self) -> None:
        if not self.running:
            self.running = True
            self._timer.reset()

    def stop(self) -> None:
        if self.running:
            self.running = False
            self._timer.cancel()

    def _ring(self) -> None:
        self.stop()
        self._callback()

    def destroy(self, node) -> None:
        node.destroy_timer(self._timer)


def count_publishers(node, topic: str) -> int:
    """Publishers of a fully qualified topic name; linear in the graph's writers: what can
    ask its own subscription's matched count instead should."""
    return node.count_publishers(topic)


class Graph:
    """What the DDS graph says, as start_gate.Graph asks it (rclpy's answers as Endpoints)."""

    def __init__(self, node):
        self._node = node

    def publishers(self, topic: str):
        return self._endpoints(self._node.get_publishers_info_by_topic(topic))

    def subscribers(self, topic: str):
        return self._endpoints(self._node.get_subscriptions_info_by_topic(topic))

    def subscriptions_of(self, node: str, namespace: str) -> set[str] | None:
        try:
            return {t for t, _ in self._node.get_subscriber_names_and_types_by_node(node, namespace)}
        except RuntimeError:  # rclpy's NodeNameNonExistentError: not in the graph cache yet
            return None

    @staticmethod
    def _endpoints(infos):
        from .start_gate import Endpoint

        return [Endpoint(i.node_name, i.node_namespace, bytes(i.endpoint_gid[:16])) for i in infos]


def declare_options(node, options) -> dict:
    """Every Option (sim_node.options) as a parameter of `node`, its help as description,
    read-only unless live; the values given, checked: one line naming the parameter when
    one is wrong (a ConfigError)."""
    values = {}
    for o in options:
        if o.type is list:  # (a parameter's type comes from its default: a list of one empty string)
            given = declare(node, o.name, list(o.default) or [""], o.help, read_only=not o.live)
            values[o.name] = o.validate([v for v in given if v], f"parameter {o.name}")
        else:
            values[o.name] = o.validate(declare(node, o.name, o.default, o.help, read_only=not o.live), f"parameter {o.name}")
    return values


def declare(node, name: str, default, text: str, read_only: bool = False):
    """Declare a node parameter; a value of the wrong type from a params file or the
    command line fails with one message naming the parameter, not an rclpy traceback."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import ParameterException

    try:
        return node.declare_parameter(name, default, ParameterDescriptor(description=text, read_only=read_only)).value
    except ParameterException:
        kind = type(default[0]) if isinstance(default, list) and default else type(default)
        expected = _TYPE_NAMES.get(kind, kind.__name__)
        if isinstance(default, list):
            expected = f"a list of {expected.split(' (')[0].removeprefix('a ').removeprefix('an ')}s"
        # what was given, read back by declaring the name without a type (public API only)
        given = node.declare_parameter(name, None, ParameterDescriptor(dynamic_typing=True)).value
        got = f", got {given!r}" if given is not None else ""
        raise AffordError(f"{node.get_fully_qualified_name()}: parameter {name}: expected {expected}{got}") from None


def limit_torch_threads() -> None:
    """One torch thread per node process (AFFORD_TORCH_THREADS to change): a node's tensors
    are tiny, and a team of processes each with a full thread pool oversubscribes the CPU
    (measured: 0.5 s per lockstep tick with 5 MAPPO robots beside a training run)."""
    import torch

    torch.set_num_threads(max(1, int(os.environ.get("AFFORD_TORCH_THREADS", "1"))))


def make_executor():
    """rclpy's EventsExecutor: about twice the lockstep tick rate of SingleThreadedExecutor
    here (`afford bench ros`), since it does not rebuild a wait set over every subscription
    for each message. AFFORD_EXECUTOR=single selects SingleThreadedExecutor instead."""
    choice = os.environ.get("AFFORD_EXECUTOR", "events")
    if choice == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    if choice == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    raise AffordError(f"AFFORD_EXECUTOR={choice!r}: expected 'events' or 'single'")


def wait_acked(node, timeout_s: float = 2.0) -> None:
    """Before a node goes away: wait until its subscribers (a recorder) have acknowledged
    what it published, so the last messages (the episode summary) are not lost with it."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s  # one budget for all: a dead subscriber never acks
    for pub in node.publishers:
        left = deadline - time.monotonic()
        if left <= 0 or not pub.wait_for_all_acked(Duration(seconds=left)):
            return


SHUTDOWN_GRACE_S = 3  # the launcher SIGKILLs after 5 s (launch/processes.py GRACE_S)


def run_node(label: str, make_node, done=lambda node: False, args=None) -> int:
    """The main() of a node process: init, build, spin until done(node) or a signal, then
    (once done) wait for subscribers' acks and shut down. A configuration error, or a node
    that stops with its `error` set, is one line `<label>: error: ...` and exit code 2."""
    return run_nodes(label, lambda: [make_node()], lambda nodes: done(nodes[0]), args)


def run_nodes(label: str, make_nodes, done=lambda nodes: False, args=None) -> int:
    """run_node for several nodes on one executor (a container); they are destroyed in
    the reverse order of the list make_nodes() returns."""
    import signal
    import sys

    limit_torch_threads()
    keep_freed_memory()
    # rclpy's handler shuts the context down (spin_until then returns) and chains to
    # Python's, whose KeyboardInterrupt would be raised inside whatever callback runs;
    # from the events executor's C++ loop that aborts the process instead of a clean stop.
    signal.signal(signal.SIGINT, lambda *_: None)
    rclpy.init(args=args)
    nodes = []
    try:
        nodes = make_nodes()
        freeze_startup_objects()
        spin_until(nodes, lambda: done(nodes))
        for node in nodes:
            if getattr(node, "error", None):
                raise AffordError(node.error)
        if done(nodes):
            for node in nodes:
                wait_acked(node)
    except AffordError as exc:
        print(f"{label}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    finally:
        if not rclpy.ok():
            # A signal stopped the node (the launcher's SIGINT, or SIGTERM when the launcher
            # died). Destroying its entities can block for good on one still in use by an
            # executor thread; the default SIGALRM ends the process then.
            signal.alarm(SHUTDOWN_GRACE_S)
        for node in reversed(nodes):
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def spin_until(nodes, done, executor=None) -> None:
    """Spin `nodes` on one executor until done() is true or ROS shuts down (SIGINT and
    SIGTERM shut the context down through rclpy's signal handler: a normal stop)."""
    from rclpy.executors import ExternalShutdownException

    executor = executor or make_executor()
    for node in nodes:
        executor.add_node(node)
    try:
        while rclpy.ok() and not done():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    except Exception:
        # A signal shut the context down while a callback ran: its next rcl call fails
        # ("context is invalid") and the error comes out here. That is a stop, not a fault.
        if rclpy.ok():
            raise
    finally:
        for node in nodes:
            executor.remove_node(node)
