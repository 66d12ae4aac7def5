"""rclpy QoS profiles <-> the offered_qos_profiles entries of a rosbag2 (version 9) bag,
for the recorder and the replayer (the ROS side of bags)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _duration(ns: int) -> dict:
    return {"sec": int(ns) // 1_000_000_000, "nsec": int(ns) % 1_000_000_000}


def qos_to_dict(qos: QoSProfile) -> dict:
    """An rclpy QoSProfile as a rosbag2 version 9 offered_qos_profiles entry."""

    def ns(value) -> int:
        return int(getattr(value, "nanoseconds", 0))

    return {
        "history": qos.history.name.lower(),
        "depth": int(qos.depth),
        "reliability": qos.reliability.name.lower(),
        "durability": qos.durability.name.lower(),
        "deadline": _duration(ns(qos.deadline)),
        "lifespan": _duration(ns(qos.lifespan)),
        "liveliness": qos.liveliness.name.lower(),
        "liveliness_lease_duration": _duration(ns(qos.liveliness_lease_duration)),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_from_dicts(profiles: list[dict], depth_floor: int = 1) -> QoSProfile:
    """One QoSProfile that matches every offered profile: reliable only if all are,
    transient_local only if all are (a latched topic stays latched), the largest depth."""
    if not profiles:
        return QoSProfile(depth=max(10, depth_floor))
    reliable = all(str(p.get("reliability", "reliable")).lower() == "reliable" for p in profiles)
    latched = all(str(p.get("durability", "volatile")).lower() == "transient_local" for p in profiles)
    depth = max([int(p.get("depth", 1) or 1) for p in profiles] + [depth_floor])
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
