"""Talk to running robots through standard ROS interfaces (parameter services)."""

from __future__ import annotations

import os
from pathlib import Path

from sim_node.errors import ConfigError

ROBOT_NODE = "robot_node"


def set_policy(robot: str, policy: str, timeout_s: float = 30.0, checkpoint: str | None = None) -> str:
    """Set /<robot>/robot_node's `policy` parameter, and `checkpoint` with it, in one
    atomic request (rcl_interfaces/srv/SetParametersAtomically): the robot builds the new
    policy from both before it swaps, or refuses both and keeps the old one. Returns a
    line saying what happened; a refusal is a ConfigError with the robot's reason."""
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParametersAtomically

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    service = f"/{robot.strip('/')}/{ROBOT_NODE}/set_parameters_atomically"

    def string(name, text):
        return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=text))

    params = [string("policy", policy)]
    if checkpoint is not None:
        checkpoint = str(Path(checkpoint).resolve())  # the robot may run elsewhere: no relative paths
        params.append(string("checkpoint", checkpoint))
    rclpy.init(args=[])
    node = rclpy.create_node("afford_policy_client")
    try:
        client = node.create_client(SetParametersAtomically, service)
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise ConfigError(f"no robot answers on {service} within {timeout_s:.0f} s (is {robot} running?)")
        future = client.call_async(SetParametersAtomically.Request(parameters=params))
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_s)
        if future.result() is None:
            raise ConfigError(f"{service} did not reply within {timeout_s:.0f} s")
        outcome = future.result().result
        if not outcome.successful:
            what = f"policy {policy!r}" + (f" with checkpoint {checkpoint}" if checkpoint else "")
            raise ConfigError(f"{robot} refused {what}: {outcome.reason}; it keeps its old policy")
        return f"{robot}: policy is now {policy}" + (f" (checkpoint {checkpoint})" if checkpoint else "")
    finally:
        node.destroy_node()
        rclpy.shutdown()
