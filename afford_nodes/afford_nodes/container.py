"""A component container of robot nodes: several robots in one process, as `ros2 run
rclcpp_components component_container` hosts composable nodes.

    python -m afford_nodes.container robot_0 robot_1 robot_2 --ros-args --params-file team.yaml

Each robot is the usual robot node in its namespace (/robot_0/robot_node, its parameters
from the file by that name); they share one executor and one TeamHub, through which they
hear their teammates (one subscription per teammate topic for the whole process instead
of one per robot). The team YAML chooses it: `composition: {robots_per_process: K}`.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    names, ros_args = argv[:cut], argv[cut:]
    from sim_node.scenario import ROBOT_NAME

    bad = [n for n in names if not ROBOT_NAME.match(n)]
    if not names or bad:
        print(f"robot_container: error: name the robots it hosts (robot names, got {bad or 'none'})", file=sys.stderr)
        return 2

    def make_nodes():
        from .robot_node import RobotNode
        from .team_hub import TeamHub

        hub = TeamHub()
        nodes = [hub.node]
        for name in names:
            nodes.append(RobotNode(hub=hub, namespace=f"/{name}"))
        return nodes

    from sim_node import ros_io

    return ros_io.run_nodes("robot_container", make_nodes, args=["container", *ros_args])


if __name__ == "__main__":
    sys.exit(main())
