"""What the project takes from below rclpy's public API (docs/architecture.md lists each
and why): a subscription kept out of the executor and read through rcl with ctypes, for
the sender's GID (the simulator's command gate) and for what has reached a process ahead
of its executor (newest_tick). If rclpy or rmw changes under it, these fail, loudly."""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

TYPES_H = Path(sys.prefix) / "include" / "rmw" / "rmw" / "types.h"


def test_the_message_info_layout_read_with_ctypes_is_rmws():
    from sim_node import private_reader

    assert TYPES_H.is_file(), f"rmw's types.h not found at {TYPES_H}: check private_reader.py's structs by hand"
    text = TYPES_H.read_text()
    assert re.search(r"#define RMW_GID_STORAGE_SIZE (\d+)u", text).group(1) == str(private_reader._GID_SIZE)
    body = re.search(r"typedef struct RMW_PUBLIC_TYPE rmw_message_info_s\s*\{(.*?)\}\s*rmw_message_info_t;", text, re.S).group(1)
    body = re.sub(r"/\*.*?\*/|//[^\n]*", "", body, flags=re.S)
    fields = [line.split()[-1].rstrip(";") for line in body.splitlines() if line.strip().endswith(";")]
    assert fields == [name for name, _ in private_reader._MessageInfo._fields_], fields
    gid = re.search(r"typedef struct RMW_PUBLIC_TYPE rmw_gid_s\s*\{(.*?)\}\s*rmw_gid_t;", text, re.S).group(1)
    gid = re.sub(r"/\*.*?\*/|//[^\n]*", "", gid, flags=re.S)
    assert [line.split()[-1].split("[")[0].rstrip(";") for line in gid.splitlines() if line.strip().endswith(";")] == [
        name for name, _ in private_reader._Gid._fields_
    ]


def test_a_private_reader_gets_each_message_with_its_publishers_gid(ros_env):
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.serialization import deserialize_message

    from sim_node import messages, ros_io, topics
    from sim_node.private_reader import PrivateReader

    rclpy.init(args=[])
    try:
        node, other = rclpy.create_node("reader"), rclpy.create_node("writer", namespace="/robot_0")
        reader = PrivateReader(node, TwistStamped, "/robot_0/cmd_vel", ros_io.reader_qos(topics.CMD_VEL))
        pub = other.create_publisher(TwistStamped, "/robot_0/cmd_vel", ros_io.writer_qos(topics.CMD_VEL))
        try:
            deadline = time.monotonic() + 10
            while not pub.get_subscription_count() and time.monotonic() < deadline:
                time.sleep(0.05)
            pub.publish(messages.make_command(7, 0.5, 0.0))
            taken = None
            while taken is None and time.monotonic() < deadline:
                taken = reader.take()
                time.sleep(0.01)
            assert taken is not None, "the private reader got nothing"
            data, gid = taken
            assert messages.read_command(deserialize_message(data, TwistStamped)) == (7, 0.5, 0.0)
            graph = ros_io.Graph(node).publishers("/robot_0/cmd_vel")
            assert [e.gid for e in graph] == [gid] and graph[0].namespace == "/robot_0"
            assert reader.take() is None
        finally:
            reader.destroy()
            other.destroy_node()
            node.destroy_node()
    finally:
        rclpy.shutdown()


def test_only_the_private_reader_imports_below_rclpys_public_api():
    """No module but private_reader.py imports a private module of rclpy or rosbags (a
    name with a leading underscore, or rclpy.impl): a new one must be listed in
    docs/architecture.md with its reason and get a test here."""
    repo = Path(__file__).resolve().parents[1]
    private = re.compile(r"^\s*(?:from|import)\s+((?:rclpy|rosbags)(?:\.\w+)*)", re.M)
    found = {}
    for package in ("sim_node", "policies", "afford_nodes", "ros2_ws/src/afford_bringup"):
        for path in (repo / package).rglob("*.py"):
            for module in private.findall(path.read_text()):
                if module.startswith("rclpy.impl") or any(part.startswith("_") for part in module.split(".")):
                    found.setdefault(str(path.relative_to(repo)), set()).add(module)
    assert found == {"sim_node/sim_node/private_reader.py": {"rclpy.impl.implementation_singleton"}}, found
