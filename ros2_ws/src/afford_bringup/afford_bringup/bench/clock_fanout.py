"""What /clock costs a container: 25 nodes on sim time each with its own /clock
subscription (rclpy's time source), against a team hub that takes their clocks
(team_hub.TeamHub._take_clock: one subscription, the 25 clocks set from it). CPU of the
process per clock message, published from a node of the same process and spun 20 ms after
each (the idle spin, and the hub's own timers, are counted).

    python -m afford_bringup.bench.clock_fanout [--nodes 25] [--messages 400]

The figure of docs/scale.md; set ROS_DOMAIN_ID to a domain of its own.
"""

from __future__ import annotations

import argparse
import time


def measure(shared: bool, nodes: int, messages: int) -> float:
    """CPU milliseconds of this process per clock message."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.time import Time
    from rosgraph_msgs.msg import Clock

    from afford_nodes.team_hub import TeamHub

    rclpy.init()
    try:
        sim_time = [Parameter("use_sim_time", value=True)]
        robots = [Node(f"clock_fanout_{k}", parameter_overrides=sim_time) for k in range(nodes)]
        hub = TeamHub()
        if shared:
            for robot in robots:
                hub._take_clock(robot)  # what TeamHub.join does for a robot node on sim time
        clocks = [r.get_clock() for r in robots]
        pub = hub.node.create_publisher(Clock, "/clock", 1)
        executor = EventsExecutor()
        for node in [*robots, hub.node]:
            executor.add_node(node)
        deadline = time.monotonic() + 5
        while pub.get_subscription_count() < (1 if shared else nodes) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        start = time.process_time()
        for k in range(messages):
            pub.publish(Clock(clock=Time(seconds=k).to_msg()))
            until = time.monotonic() + 0.02
            while time.monotonic() < until:
                executor.spin_once(timeout_sec=0.005)
        took = time.process_time() - start
        if any(c.now().nanoseconds != (messages - 1) * 10**9 for c in clocks):
            raise RuntimeError("a clock did not take the last message")
        for node in [*robots, hub.node]:
            node.destroy_node()
        return 1000 * took / messages
    finally:
        rclpy.shutdown()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=25)
    parser.add_argument("--messages", type=int, default=400)
    args = parser.parse_args(argv)
    for shared in (False, True, False, True):  # interleaved
        ms = measure(shared, args.nodes, args.messages)
        print(f"{'one subscription, every clock set' if shared else 'a subscription a node':>34}: {ms:.3f} ms CPU a clock message")


if __name__ == "__main__":
    main()
