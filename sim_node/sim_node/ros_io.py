"""The ROS topic contract in code: QoS profiles, tick stamps, and message <-> array
conversions with validation. Shared by the simulator node and the robot nodes.

A message that fails validation raises MessageError; nodes log a rate-limited warning,
drop the message and keep their last valid state.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointField
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32

from .errors import AffordError
from .world import TICK_NS

FRAME = "world"


def _qos(depth: int, latched: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


QOS_CLOCK = _qos(1)
QOS_TARGETS = _qos(1, latched=True)
QOS_POSE = _qos(10)
QOS_CAPABILITY = _qos(1, latched=True)
QOS_CMD = _qos(10)
QOS_AFFORDANCE = _qos(10)
QOS_DIAGNOSTICS = _qos(10)
QOS_MARKERS = _qos(1)
# Readers keep more than the writers' depth 1: a keyless topic's reader history is shared by
# all its writers, so with depth 1 a stray publisher's message arriving just after the
# simulator's (or a teammate's) would overwrite it before it is taken. Late joiners still
# get only the last latched sample, since that is all a depth-1 writer keeps.
QOS_TARGETS_READER = _qos(10, latched=True)
QOS_CAPABILITY_READER = _qos(10, latched=True)


class MessageError(ValueError):
    """A message on a topic does not satisfy the contract."""


# --------------------------------------------------------------------------- time


def tick_stamp(tick: int) -> Time:
    ns = int(tick) * TICK_NS
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_tick(stamp: Time) -> int:
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    tick, rest = divmod(ns, TICK_NS)
    if rest or tick < 0:
        raise MessageError(f"stamp {stamp.sec}.{stamp.nanosec:09d} is not a tick of {TICK_NS} ns")
    return tick


# --------------------------------------------------------------------------- targets

_TARGET_FIELDS = ("x", "y", "z", "requirement", "visited", "visited_by")
_TARGET_DTYPE = np.dtype([(name, "<f4") for name in _TARGET_FIELDS])


def targets_to_cloud(tick: int, positions, requirements, visited, visited_by) -> PointCloud2:
    """positions [M, 2], requirements [M], visited [M] bool, visited_by [M] (index or -1)."""
    m = len(requirements)
    data = np.zeros(m, dtype=_TARGET_DTYPE)
    pos = np.asarray(positions, dtype=np.float32).reshape(m, 2)
    data["x"], data["y"] = pos[:, 0], pos[:, 1]
    data["requirement"] = np.asarray(requirements, dtype=np.float32)
    data["visited"] = np.asarray(visited, dtype=np.float32)
    data["visited_by"] = np.asarray(visited_by, dtype=np.float32)
    msg = PointCloud2()
    msg.header.stamp = tick_stamp(tick)
    msg.header.frame_id = FRAME
    msg.height, msg.width = 1, m
    msg.fields = [
        PointField(name=name, offset=4 * k, datatype=PointField.FLOAT32, count=1)
        for k, name in enumerate(_TARGET_FIELDS)
    ]
    msg.is_bigendian = False
    msg.point_step = _TARGET_DTYPE.itemsize
    msg.row_step = msg.point_step * m
    msg.data = data.tobytes()
    msg.is_dense = True
    return msg


def cloud_to_targets(msg: PointCloud2):
    """Validate a targets cloud; returns (tick, positions [M,2], requirements [M],
    visited [M] bool) as float32 / bool numpy arrays."""
    tick = stamp_tick(msg.header.stamp)
    if msg.header.frame_id != FRAME:
        raise MessageError(f"frame_id is {msg.header.frame_id!r}, expected {FRAME!r}")
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    expected = [(name, 4 * k, PointField.FLOAT32, 1) for k, name in enumerate(_TARGET_FIELDS)]
    if fields != expected:
        raise MessageError(f"fields are {[f[0] for f in fields]}, expected float32 {list(_TARGET_FIELDS)}")
    m = msg.width * msg.height
    if msg.is_bigendian or msg.point_step != _TARGET_DTYPE.itemsize or msg.row_step != msg.point_step * msg.width:
        raise MessageError("point_step/row_step/endianness do not match the targets layout")
    if len(msg.data) != msg.row_step * msg.height or m < 1:
        raise MessageError(f"data holds {len(msg.data)} bytes, expected {msg.row_step * msg.height} for {m} targets")
    data = np.frombuffer(bytes(msg.data), dtype=_TARGET_DTYPE)
    values = np.stack([data[name] for name in _TARGET_FIELDS])
    if not np.isfinite(values).all():
        raise MessageError("non-finite value in targets")
    if (data["requirement"] <= 0).any():
        raise MessageError("a target requirement is not positive")
    if not np.isin(data["visited"], (0.0, 1.0)).all():
        raise MessageError("visited must be 0 or 1")
    positions = np.stack([data["x"], data["y"]], axis=-1)
    return tick, positions, data["requirement"].copy(), data["visited"] > 0.5


# --------------------------------------------------------------------------- pose, capability, command


def make_pose(tick: int, x: float, y: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = tick_stamp(tick)
    msg.header.frame_id = FRAME
    msg.pose.position.x, msg.pose.position.y = float(x), float(y)
    msg.pose.orientation.w = 1.0
    return msg


def read_pose(msg: PoseStamped) -> tuple[int, float, float]:
    tick = stamp_tick(msg.header.stamp)
    if msg.header.frame_id != FRAME:
        raise MessageError(f"frame_id is {msg.header.frame_id!r}, expected {FRAME!r}")
    p = msg.pose.position
    if not (math.isfinite(p.x) and math.isfinite(p.y) and math.isfinite(p.z)):
        raise MessageError(f"non-finite position ({p.x}, {p.y}, {p.z})")
    return tick, p.x, p.y


def read_capability(msg: Float32) -> float:
    if not math.isfinite(msg.data) or msg.data < 0:
        raise MessageError(f"capability must be finite and >= 0, got {msg.data}")
    return msg.data


def make_command(tick: int, vx: float, vy: float) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = tick_stamp(tick)
    msg.header.frame_id = FRAME
    msg.twist.linear.x, msg.twist.linear.y = float(vx), float(vy)
    return msg


def read_command(msg: TwistStamped) -> tuple[int, float, float]:
    tick = stamp_tick(msg.header.stamp)
    v = msg.twist.linear
    if not (math.isfinite(v.x) and math.isfinite(v.y)):
        raise MessageError(f"non-finite command ({v.x}, {v.y})")
    return tick, min(max(v.x, -1.0), 1.0), min(max(v.y, -1.0), 1.0)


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
        given = getattr(node, "_parameter_overrides", {}).get(name)
        got = f", got {given.value!r}" if given is not None else ""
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


def run_node(label: str, make_node, done=lambda node: False, args=None) -> int:
    """The main() of a node process: init, build, spin until done(node) or a signal, then
    (once done) wait for subscribers' acks and shut down. A configuration error is one line
    `<label>: error: ...` and exit code 2."""
    import sys

    limit_torch_threads()
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        spin_until([node], lambda: done(node))
        if done(node):
            wait_acked(node)
    except AffordError as exc:
        print(f"{label}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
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
    finally:
        for node in nodes:
            executor.remove_node(node)
