"""/viz/markers for RViz and Foxglove, coloured like the paper's figures: robots on a blue
scale by capability, targets on a red scale by requirement, visited targets grey."""

from __future__ import annotations

from builtin_interfaces.msg import Duration, Time
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .messages import FRAME
from .scenario import CAPABILITY_RANGE


def _shade(value: float, rgb_dark: tuple[float, float, float]) -> ColorRGBA:
    """Light (low value) to dark (high value) version of a colour."""
    lo, hi = CAPABILITY_RANGE
    k = min(max((value - lo) / (hi - lo), 0.0), 1.0)
    r, g, b = (1.0 - (1.0 - c) * (0.3 + 0.7 * k) for c in rgb_dark)
    return ColorRGBA(r=r, g=g, b=b, a=1.0)


def _marker(ns: str, ident: int, kind: int, stamp: Time, x: float, y: float, size: float, color) -> Marker:
    m = Marker()
    m.header.frame_id, m.header.stamp = FRAME, stamp
    m.ns, m.id, m.type, m.action = ns, ident, kind, Marker.ADD
    m.pose.position.x, m.pose.position.y = float(x), float(y)
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = size
    m.scale.z = 0.02
    m.color = color
    m.lifetime = Duration(sec=0)
    return m


def world_markers(world, names: list[str], stamp: Time, env: int = 0) -> MarkerArray:
    out = MarkerArray()
    for i, ((x, y), cap) in enumerate(zip(world.positions[env].tolist(), world.capabilities[env].tolist())):
        out.markers.append(_marker("robots", i, Marker.SPHERE, stamp, x, y, 0.08, _shade(cap, (0.05, 0.2, 0.7))))
        label = _marker("robot_names", i, Marker.TEXT_VIEW_FACING, stamp, x, y + 0.08, 0.0, ColorRGBA(a=1.0))
        label.scale.z, label.text = 0.06, names[i]
        out.markers.append(label)
    grey = ColorRGBA(r=0.6, g=0.6, b=0.6, a=0.6)
    rows = zip(world.target_positions[env].tolist(), world.requirements[env].tolist(), world.visited[env].tolist())
    for j, ((x, y), req, seen) in enumerate(rows):
        color = grey if seen else _shade(req, (0.7, 0.05, 0.05))
        out.markers.append(_marker("targets", j, Marker.CYLINDER, stamp, x, y, 0.2, color))  # visit radius 0.1
    return out
