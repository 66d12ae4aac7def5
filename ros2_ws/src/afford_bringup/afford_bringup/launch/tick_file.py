"""A node that writes the simulator's tick (from /clock) into a file, for the launcher to
read the time of a team on simulated hosts (it is not on their network).

    python -m afford_bringup.launch.tick_file PATH
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("tick_file: error: give the file to write the tick into", file=sys.stderr)
        return 2
    path = argv[0]

    def make_node():
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock

        from sim_node import messages, ros_io, topics

        node = Node("afford_tick_file")

        def write(msg) -> None:
            with open(path + ".tmp", "w") as f:
                f.write(str(messages.stamp_tick(msg.clock)))
            os.replace(path + ".tmp", path)  # a reader never sees half a number

        node.create_subscription(Clock, topics.CLOCK.path(), write, ros_io.reader_qos(topics.CLOCK))
        return node

    from sim_node import ros_io

    return ros_io.run_node("tick_file", make_node, args=["tick_file", "--ros-args", "--log-level", "warn"])


def read_tick(path) -> int:
    """The tick the file holds, -1 before the first."""
    try:
        return int(Path(path).read_text() or -1)
    except (OSError, ValueError):
        return -1


if __name__ == "__main__":
    sys.exit(main())
