"""The grid world on ROS topics: the occupancy grid on /world/map and CBBA's bids.

/world/map is nav_msgs/OccupancyGrid, reliable, transient_local, depth 1, published by the
simulator for grid scenarios (once per episode whose map differs). Frame `world`,
resolution 1, origin (-0.5, -0.5) so that cell (x, y) is centred on (x, y); data is row
major with row y = grid row y (the world frame's y axis points down the map, as in
MovingAI files); 100 = blocked, 0 = free. Robots in a grid world need it for path lengths.

/cbba/bids is std_msgs/String holding one JSON object per CBBA agent and round:
  {"robot": name, "tick": t, "round": r, "agents": [names in team order],
   "tasks": [target indices], "y": [winning bids], "z": [winner name or ""],
   "s": [timestamp per agent], "changed": bool (state changed in round r - 1)}
reliable, volatile, depth 100. Only robots running CBBA publish or subscribe to it.
"""

from __future__ import annotations

import json

import numpy as np
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import String

from . import ros_io
from .grid import GridMap

QOS_MAP = ros_io._qos(1, latched=True)
QOS_MAP_READER = ros_io._qos(10, latched=True)
QOS_BIDS = ros_io._qos(100)
MAP_TOPIC = "/world/map"
BIDS_TOPIC = "/cbba/bids"


def map_to_msg(grid: GridMap, tick: int = 0) -> OccupancyGrid:
    msg = OccupancyGrid()
    msg.header.stamp = ros_io.tick_stamp(tick)
    msg.header.frame_id = ros_io.FRAME
    msg.info.resolution = 1.0
    msg.info.width, msg.info.height = grid.width, grid.height
    msg.info.origin.position.x = msg.info.origin.position.y = -0.5
    msg.info.origin.orientation.w = 1.0
    msg.data = np.where(grid.blocked, 100, 0).astype(np.int8).ravel().tolist()
    return msg


def msg_to_map(msg: OccupancyGrid) -> GridMap:
    """Validate a /world/map message; raises ros_io.MessageError."""
    if msg.header.frame_id != ros_io.FRAME:
        raise ros_io.MessageError(f"frame_id is {msg.header.frame_id!r}, expected {ros_io.FRAME!r}")
    w, h = msg.info.width, msg.info.height
    if w < 1 or h < 1 or len(msg.data) != w * h:
        raise ros_io.MessageError(f"a {w} x {h} map needs {w * h} cells, got {len(msg.data)}")
    if msg.info.resolution != 1.0 or (msg.info.origin.position.x, msg.info.origin.position.y) != (-0.5, -0.5):
        raise ros_io.MessageError("grid maps have resolution 1 and origin (-0.5, -0.5)")
    data = np.asarray(msg.data, dtype=np.int16).reshape(h, w)
    if not np.isin(data, (0, 100)).all():
        raise ros_io.MessageError("map cells must be 0 (free) or 100 (blocked)")
    return GridMap(data == 100, "/world/map")


def bids_to_msg(robot: str, tick: int, round_: int, agents: list[str], tasks, y, z, s, changed: bool) -> String:
    names = [agents[k] if k >= 0 else "" for k in np.asarray(z).tolist()]
    return String(
        data=json.dumps(
            {
                "robot": robot,
                "tick": int(tick),
                "round": int(round_),
                "agents": list(agents),
                "tasks": [int(t) for t in tasks],
                "y": [float(v) for v in y],
                "z": names,
                "s": [float(v) for v in s],
                "changed": bool(changed),
            }
        )
    )


def msg_to_bids(msg: String) -> dict:
    """Parse and check a /cbba/bids message; z becomes agent indices (-1 for none)."""
    try:
        d = json.loads(msg.data)
    except (json.JSONDecodeError, TypeError):
        raise ros_io.MessageError("not a JSON object") from None
    keys = {"robot", "tick", "round", "agents", "tasks", "y", "z", "s", "changed"}
    if not isinstance(d, dict) or set(d) != keys:
        raise ros_io.MessageError(f"expected the keys {sorted(keys)}")
    agents, tasks = d["agents"], d["tasks"]
    if not (isinstance(agents, list) and all(isinstance(a, str) for a in agents) and d["robot"] in agents):
        raise ros_io.MessageError("agents must list names, the sender among them")
    if not (isinstance(d["tick"], int) and isinstance(d["round"], int) and d["round"] >= 1):
        raise ros_io.MessageError("tick and round must be integers (round >= 1)")
    m = len(tasks)
    if not (isinstance(d["y"], list) and len(d["y"]) == m and isinstance(d["z"], list) and len(d["z"]) == m):
        raise ros_io.MessageError("y and z need one entry per task")
    if not (isinstance(d["s"], list) and len(d["s"]) == len(agents)):
        raise ros_io.MessageError("s needs one timestamp per agent")
    try:
        y = np.array(d["y"], dtype=float)
        s = np.array(d["s"], dtype=float)
        z = np.array([agents.index(n) if n else -1 for n in d["z"]], dtype=np.int64)
    except (ValueError, TypeError):
        raise ros_io.MessageError("bad bid values or a winner that is not an agent") from None
    if not (np.isfinite(y).all() and np.isfinite(s).all()):
        raise ros_io.MessageError("non-finite bid or timestamp")
    return {**d, "y": y, "z": z, "s": s, "sender": agents.index(d["robot"])}
