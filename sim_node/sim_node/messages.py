"""Messages of the topic contract <-> arrays, with validation. No rclpy here (the message
packages import without it), so bag tools, tests and renders use the same code as the
nodes.

A message that fails validation raises MessageError; nodes log a rate-limited warning,
drop the message and keep their last valid state.
"""

from __future__ import annotations

import array
import importlib
import math
import struct
from typing import NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Float32, Float32MultiArray

from .dynamics import TICK_NS
from .grid import GridMap

FRAME = "world"


class MessageError(ValueError):
    """A message on a topic does not satisfy the contract."""


def message_class(type_name: str):
    """The Python class of `pkg/msg/Name` (the contract's types; LookupError if absent)."""
    pkg, sub, name = type_name.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{sub}"), name)
    except (ImportError, AttributeError):
        raise LookupError(f"no message type {type_name} in this install") from None


# --------------------------------------------------------------------------- time


def tick_stamp(tick: int) -> Time:
    ns = int(tick) * TICK_NS
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_tick(stamp) -> int:
    return _tick(stamp.sec, stamp.nanosec)


def _tick(sec: int, nanosec: int) -> int:
    tick, rest = divmod(sec * 1_000_000_000 + nanosec, TICK_NS)
    if rest or tick < 0:
        raise MessageError(f"stamp {sec}.{nanosec:09d} is not a tick of {TICK_NS} ns")
    return tick


def _check_frame(header) -> None:
    if header.frame_id != FRAME:
        raise MessageError(f"frame_id is {header.frame_id!r}, expected {FRAME!r}")


# --------------------------------------------------------------------------- targets

_TARGET_FIELDS = ("x", "y", "z", "requirement", "visited", "visited_by")
_TARGET_DTYPE = np.dtype([(name, "<f4") for name in _TARGET_FIELDS])


class Targets(NamedTuple):
    """/world/targets at one tick: positions [M, 2] float32, requirements [M] float32,
    visited [M] bool, visited_by [M] int64 (robot index, -1 while unvisited)."""

    tick: int
    positions: np.ndarray
    requirements: np.ndarray
    visited: np.ndarray
    visited_by: np.ndarray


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


def episode_problem(last: Targets | None, targets: Targets) -> str | None:
    """Why `targets` cannot follow `last` (None if it can): within an episode targets stay
    put and ticks do not go back; a tick 0 after a later one starts a new episode."""
    if last is None or targets.tick == 0 < last.tick:
        return None
    if targets.tick < last.tick:
        return f"tick {targets.tick} is older than tick {last.tick} of this episode"
    if len(targets.requirements) != len(last.requirements):
        return f"{len(targets.requirements)} targets, but this episode has {len(last.requirements)}"
    if not ((targets.positions == last.positions).all() and (targets.requirements == last.requirements).all()):
        return "target positions or requirements changed within the episode"
    return None


def cloud_to_targets(msg) -> Targets:
    """Validate a targets cloud (an rclpy message or a bag's decoded one)."""
    tick = stamp_tick(msg.header.stamp)
    _check_frame(msg.header)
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
    visited = data["visited"] > 0.5
    by = data["visited_by"]
    if (by != np.round(by)).any() or ((by >= 0) != visited).any() or (by < -1).any():
        raise MessageError("visited_by must be a robot index for visited targets and -1 for the others")
    positions = np.stack([data["x"], data["y"]], axis=-1)
    return Targets(tick, positions, data["requirement"].copy(), visited, by.astype(np.int64))


# --------------------------------------------------------------------------- pose, capability, command


def make_pose(tick: int, x: float, y: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = tick_stamp(tick)
    msg.header.frame_id = FRAME
    msg.pose.position.x, msg.pose.position.y = float(x), float(y)
    msg.pose.orientation.w = 1.0
    return msg


def read_pose(msg) -> tuple[int, float, float]:
    tick = stamp_tick(msg.header.stamp)
    _check_frame(msg.header)
    p = msg.pose.position
    if not (math.isfinite(p.x) and math.isfinite(p.y) and math.isfinite(p.z)):
        raise MessageError(f"non-finite position ({p.x}, {p.y}, {p.z})")
    return tick, p.x, p.y


_CDR_LE = b"\x00\x01"  # encapsulation: plain CDR, little endian
_HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id length (with its NUL)
_POSITION = struct.Struct("<3d")
_FRAME_BYTES = FRAME.encode() + b"\x00"


def read_pose_cdr(data: bytes) -> tuple[int, float, float] | None:
    """read_pose of a serialized PoseStamped (a raw subscription's bytes) without building
    the message: a robot of a large team reads N poses a tick, and an rclpy message object
    costs more than the read. Reads the usual layout (little-endian plain CDR, frame
    "world"); None for anything else, which the caller deserializes and gives read_pose
    (so every error is read_pose's)."""
    if data[:2] != _CDR_LE or len(data) < 16:
        return None
    sec, nanosec, length = _HEAD.unpack_from(data, 4)
    end = 16 + length
    position = 4 + (end - 4 + 7) // 8 * 8  # the pose is 8-aligned after the frame's chars
    if data[16:end] != _FRAME_BYTES or len(data) < position + _POSITION.size:
        return None
    x, y, z = _POSITION.unpack_from(data, position)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return None
    try:
        return _tick(sec, nanosec), x, y
    except MessageError:
        return None


_CDR_HEAD = _CDR_LE + b"\x00\x00"  # (options: none)
_POSE_BODY = struct.Struct(f"<iII{len(_FRAME_BYTES)}s{(-(12 + len(_FRAME_BYTES))) % 8}x7d")  # header, pose 8-aligned


def pose_cdr(tick: int, x: float, y: float) -> bytes:
    """make_pose(tick, x, y) serialized (little-endian plain CDR), built without the
    message: the simulator publishes N of them a tick (tested: serialize_message's bytes but
    for the CDR padding, which rclpy leaves uninitialized)."""
    sec, nanosec = divmod(int(tick) * TICK_NS, 1_000_000_000)
    return _CDR_HEAD + _POSE_BODY.pack(sec, nanosec, len(_FRAME_BYTES), _FRAME_BYTES, x, y, 0.0, 0.0, 0.0, 0.0, 1.0)


_LINEAR = struct.Struct("<2d")
_COMMAND_BODY = struct.Struct(f"<iII{len(_FRAME_BYTES)}s{(-(12 + len(_FRAME_BYTES))) % 8}x6d")  # header, twist 8-aligned


def command_cdr(tick: int, vx: float, vy: float) -> bytes:
    """make_command(tick, vx, vy) serialized, as pose_cdr (a container's robots publish
    one each a tick)."""
    sec, nanosec = divmod(int(tick) * TICK_NS, 1_000_000_000)
    return _CDR_HEAD + _COMMAND_BODY.pack(sec, nanosec, len(_FRAME_BYTES), _FRAME_BYTES, vx, vy, 0.0, 0.0, 0.0, 0.0)


def read_command_cdr(data: bytes) -> tuple[int, float, float] | None:
    """read_command of a serialized TwistStamped (the simulator takes N a tick) without
    building the message, as read_pose_cdr; None for anything but the usual layout or for
    what read_command would refuse, which the caller deserializes and gives read_command."""
    if data[:2] != _CDR_LE or len(data) < 16:
        return None
    sec, nanosec, length = _HEAD.unpack_from(data, 4)
    linear = 4 + (12 + length + 7) // 8 * 8  # the twist is 8-aligned after the frame's chars
    if length == 0 or len(data) < linear + 6 * 8:
        return None
    vx, vy = _LINEAR.unpack_from(data, linear)
    if not (math.isfinite(vx) and math.isfinite(vy)):
        return None
    try:
        return _tick(sec, nanosec), min(max(vx, -1.0), 1.0), min(max(vy, -1.0), 1.0)
    except MessageError:
        return None


def make_capability(value: float) -> Float32:
    return Float32(data=float(value))


def make_affordance(values: np.ndarray) -> Float32MultiArray:
    """One value per target; given as float32 bytes (the message's list check costs more)."""
    return Float32MultiArray(data=array.array("f", np.asarray(values, np.float32).tobytes()))


def read_capability(msg) -> float:
    if not math.isfinite(msg.data) or msg.data < 0:
        raise MessageError(f"capability must be finite and >= 0, got {msg.data}")
    return float(msg.data)


def make_command(tick: int, vx: float, vy: float) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = tick_stamp(tick)
    msg.header.frame_id = FRAME
    msg.twist.linear.x, msg.twist.linear.y = float(vx), float(vy)
    return msg


def read_command(msg) -> tuple[int, float, float]:
    tick = stamp_tick(msg.header.stamp)
    v = msg.twist.linear
    if not (math.isfinite(v.x) and math.isfinite(v.y)):
        raise MessageError(f"non-finite command ({v.x}, {v.y})")
    return tick, min(max(v.x, -1.0), 1.0), min(max(v.y, -1.0), 1.0)


# --------------------------------------------------------------------------- grid map


def map_to_msg(grid: GridMap, tick: int = 0) -> OccupancyGrid:
    """/world/map: frame `world`, resolution 1, origin (-0.5, -0.5) so that cell (x, y) is
    centred on (x, y); row major with row y = grid row y (y points down the map, as in
    MovingAI files); 100 = blocked, 0 = free."""
    msg = OccupancyGrid()
    msg.header.stamp = tick_stamp(tick)
    msg.header.frame_id = FRAME
    msg.info.resolution = 1.0
    msg.info.width, msg.info.height = grid.width, grid.height
    msg.info.origin.position.x = msg.info.origin.position.y = -0.5
    msg.info.origin.orientation.w = 1.0
    msg.data = np.where(grid.blocked, 100, 0).astype(np.int8).ravel().tolist()
    return msg


def msg_to_map(msg) -> GridMap:
    """Validate a /world/map message."""
    _check_frame(msg.header)
    w, h = msg.info.width, msg.info.height
    if w < 1 or h < 1 or len(msg.data) != w * h:
        raise MessageError(f"a {w} x {h} map needs {w * h} cells, got {len(msg.data)}")
    if msg.info.resolution != 1.0 or (msg.info.origin.position.x, msg.info.origin.position.y) != (-0.5, -0.5):
        raise MessageError("grid maps have resolution 1 and origin (-0.5, -0.5)")
    data = np.asarray(msg.data, dtype=np.int16).reshape(h, w)
    if not np.isin(data, (0, 100)).all():
        raise MessageError("map cells must be 0 (free) or 100 (blocked)")
    return GridMap(data == 100, "/world/map")
