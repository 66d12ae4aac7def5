"""A robot's settings through its node's parameter services: a change is checked by the
brain (a new policy built and tried first) and refused with the reason, or applied."""

from __future__ import annotations

from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter


class LiveSettings:
    def __init__(self, node, brain, applied):
        """`applied()`: called after a change the brain took (the node re-wires its links)."""
        self._node, self._brain, self._applied = node, brain, applied
        self._following = False
        node.add_on_set_parameters_callback(self._check)
        node.add_post_set_parameters_callback(self._apply)

    def follow(self, name: str, value) -> None:
        """Set a parameter to what the brain already holds (after a fallback): nothing to
        check or apply."""
        self._following = True
        try:
            self._node.set_parameters([Parameter(name, value=value)])
        finally:
            self._following = False

    def _check(self, params) -> SetParametersResult:
        reason = None if self._following else self._brain.check({p.name: p.value for p in params})
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _apply(self, params) -> None:
        if self._following:
            return
        if said := self._brain.apply({p.name: p.value for p in params}):
            self._applied()
            self._node.get_logger().info(said)
