"""Talk to running robots through standard ROS interfaces (parameter services)."""

from __future__ import annotations

import os
from pathlib import Path

from sim_node.errors import ConfigError

ROBOT_NODE = "robot_node"


def set_policy(robot: str, policy: str, timeout_s: float = 10.0, checkpoint: str | None = None) -> str:
    """Set /<robot>/robot_node's `policy` parameter (and `checkpoint`, in the same atomic
    request, when given); returns a line saying what happened."""
    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    service = f"/{robot.strip('/')}/{ROBOT_NODE}/set_parameters"
    rclpy.init(args=[])
    node = rclpy.create_node("afford_policy_client")
    try:
        client = node.create_client(SetParameters, service)
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise ConfigError(f"no robot answers on {service} within {timeout_s:.0f} s (is {robot} running?)")
        def string(name, text):
            return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=text))

        params = [string("policy", policy)]
        if checkpoint is not None:
            params.append(string("checkpoint", str(Path(checkpoint).resolve())))
        future = client.call_async(SetParameters.Request(parameters=params))
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout_s)
        if future.result() is None:
            raise ConfigError(f"{service} did not reply within {timeout_s:.0f} s")
        outcome = future.result().results[0]
        if not outcome.successful:
            raise ConfigError(f"{robot} refused policy {policy!r}: {outcome.reason}")
        return f"{robot}: policy is now {policy}"
    finally:
        node.destroy_node()
        rclpy.shutdown()
