"""The robot node: one decentralized robot.

Subscribes to its own /<r>/pose, to /world/targets, and to the pose and capability of
every teammate it finds in the ROS graph (any namespace publishing `capability`); in a grid
world also to /world/map (path lengths; it waits for the map when the simulator publishes
one), and a robot running CBBA to /cbba/bids (cbba_link); nothing else. Each tick it builds a TeamView from those topics, computes its affordance vector
(Algorithm 1), asks its policy for an action, and publishes /<r>/affordance and
/<r>/cmd_vel stamped with the tick it answers. It publishes its own capability, latched.

The `policy` parameter (and rho, delta, checkpoint) can be changed while it runs, through
the standard parameter services (`afford policy ROBOT NAME` does that); an unknown policy
name is refused with a reason and the old policy keeps running.
"""

from __future__ import annotations

import dataclasses
import re
import sys

import torch
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32, Float32MultiArray

from policies.affordance import DELTA, RHO
from policies.base import team_affordance
from policies.registry import POLICY_NAMES, PolicyOptions, check_policy_name, make_policy
from sim_node import ros_io
from sim_node.errors import AffordError, ConfigError
from sim_node.world import ACTIONS, ContinuousDynamics, TeamView

from .teammates import TeamModel, natural_key

_CAPABILITY_TOPIC = re.compile(r"^/([A-Za-z][A-Za-z0-9_]*)/capability$")
_LIVE_PARAMETERS = ("policy", "checkpoint", "rho", "delta")


class RobotNode(Node):
    def __init__(self, **kwargs):
        super().__init__("robot_node", **kwargs)
        p = self._declare_parameters()
        self.robot = self.get_namespace().strip("/") or p["robot_name"]
        if not self.robot:
            raise ConfigError("run the robot node in a namespace (-r __ns:=/robot_0) or set robot_name")
        self._capability = p["capability"]
        if not self._capability >= 0:
            raise ConfigError(f"parameter capability must be >= 0, got {self._capability}")
        self._options = PolicyOptions(
            rho=p["rho"], delta=p["delta"], checkpoint=p["checkpoint"], score=p["score"], lam=p["lam"],
            bundle_limit=p["bundle_limit"], comm_range=p["comm_range"], time_limit=p["time_limit"],
        )  # fmt: skip
        check_policy_name(p["policy"])
        self._policy_name = p["policy"]
        self._policy = make_policy(self._policy_name, self._options)
        self._team_wait_s = p["teammate_wait_s"]
        self.model = TeamModel(self.robot, stale_ticks=p["stale_ticks"])
        self._warn = ros_io.RateLimitedWarnings(self.get_logger())

        self._targets = None  # (tick, positions, requirements, visited) of the last valid cloud
        self._pose: tuple[int, float, float] | None = None
        self._prev_pose: tuple[int, float, float] | None = None
        self._acted_tick = -1
        self._wait_tick = -1  # tick whose teammate wait has run out
        self._mate_subs: dict[str, list] = {}
        self.decisions = 0

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        me = f"/{self.robot}"
        self._pub_cap = self.create_publisher(Float32, f"{me}/capability", ros_io.QOS_CAPABILITY)
        self._pub_cmd = self.create_publisher(TwistStamped, f"{me}/cmd_vel", ros_io.QOS_CMD)
        self._pub_aff = self.create_publisher(Float32MultiArray, f"{me}/affordance", ros_io.QOS_AFFORDANCE)
        self.create_subscription(PoseStamped, f"{me}/pose", self._on_own_pose, ros_io.QOS_POSE)
        self.create_subscription(PointCloud2, "/world/targets", self._on_targets, ros_io.QOS_TARGETS_READER)
        self._pub_cap.publish(Float32(data=float(self._capability)))
        self._wait_timer = self.create_timer(self._team_wait_s, self._on_wait_over, clock=steady, autostart=False)
        self.create_timer(p["graph_period_s"], self._refresh_team, clock=steady)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._refresh_team()
        from sim_node.grid_ros import MAP_TOPIC, QOS_MAP_READER
        from nav_msgs.msg import OccupancyGrid

        self._dynamics = ContinuousDynamics  # GridDynamics once /world/map arrives
        self._map_topic = MAP_TOPIC
        self.create_subscription(OccupancyGrid, MAP_TOPIC, self._on_map, QOS_MAP_READER)
        self._cbba = None
        self._ensure_cbba_link()

    def _declare_parameters(self) -> dict:
        def declare(name, default, text, read_only=False):
            return ros_io.declare(self, name, default, text, read_only)

        return {
            "robot_name": declare("robot_name", "", "robot name when not run in a namespace", True),
            "capability": declare("capability", 0.0, "this robot's capability b_i (>= 0)", True),
            "policy": declare("policy", "affordance", f"decision policy: {', '.join(POLICY_NAMES)}"),
            "checkpoint": declare("checkpoint", "", "policy checkpoint file, for learned policies"),
            "rho": declare("rho", RHO, "Algorithm 1 neighbour radius"),
            "delta": declare("delta", DELTA, "Algorithm 1 distance floor (visit radius)"),
            "stale_ticks": declare("stale_ticks", 3, "drop a teammate whose pose is older than this", True),
            "teammate_wait_s": declare("teammate_wait_s", 0.3, "longest wait for teammates' poses", True),
            "score": declare("score", "tdr", "cbba/sga: tdr (time-discounted reward) or time (marginal path time)", True),
            "lam": declare("lam", 0.95, "cbba/sga: discount of the time-discounted reward", True),
            "bundle_limit": declare("bundle_limit", 0, "cbba/sga: most targets per robot (0: no limit)", True),
            "comm_range": declare("comm_range", 0.0, "cbba: neighbour range of the bids graph (0: complete)", True),
            "time_limit": declare("time_limit", 10.0, "exact: seconds per MILP solve", True),
            "graph_period_s": declare("graph_period_s", 0.2, "how often to look for teammates", True),
        }

    # ------------------------------------------------------------------ parameters

    def _check_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name == "policy":
                try:
                    check_policy_name(p.value)
                except ConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            if p.name in ("rho", "delta") and not (isinstance(p.value, float) and p.value > 0):
                return SetParametersResult(successful=False, reason=f"{p.name} must be a positive number")
        changed = {p.name: p.value for p in params if p.name in _LIVE_PARAMETERS}
        if changed:
            name = changed.get("policy", self._policy_name)
            options = self._options_with(changed)
            try:
                self._pending = (name, make_policy(name, options), options)
            except AffordError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _options_with(self, changed: dict) -> PolicyOptions:
        o = self._options
        return dataclasses.replace(
            o, rho=changed.get("rho", o.rho), delta=changed.get("delta", o.delta), checkpoint=changed.get("checkpoint", o.checkpoint)
        )

    def _apply_parameters(self, params) -> None:
        pending = getattr(self, "_pending", None)
        if pending is not None:
            self._policy_name, self._policy, self._options = pending
            self._ensure_cbba_link()
            self._pending = None
            self.get_logger().info(f"policy is now {self._policy_name}")

    # ------------------------------------------------------------------ topics

    def _refresh_team(self) -> None:
        tick = self._pose[0] if self._pose else 0
        present = set()
        for topic, types in self.get_topic_names_and_types():
            m = _CAPABILITY_TOPIC.match(topic)
            if m and "std_msgs/msg/Float32" in types and m.group(1) != self.robot:
                if self.count_publishers(topic) > 0:
                    present.add(m.group(1))
        for name in present - set(self._mate_subs):
            self.model.discover(name, tick)
            self._mate_subs[name] = [
                self.create_subscription(
                    Float32,
                    f"/{name}/capability",
                    lambda msg, n=name: self._on_mate_capability(n, msg),
                    ros_io.QOS_CAPABILITY_READER,
                ),
                self.create_subscription(
                    PoseStamped, f"/{name}/pose", lambda msg, n=name: self._on_mate_pose(n, msg), ros_io.QOS_POSE
                ),
            ]
        for name in set(self._mate_subs) - present:
            for sub in self._mate_subs.pop(name):
                self.destroy_subscription(sub)
            self.model.forget(name)
            self.get_logger().info(f"teammate {name} left")

    def _on_mate_capability(self, name: str, msg: Float32) -> None:
        try:
            self.model.set_capability(name, ros_io.read_capability(msg))
        except ros_io.MessageError as exc:
            self._warn.drop(f"/{name}/capability", str(exc))
            return
        self._try_act()

    def _on_mate_pose(self, name: str, msg: PoseStamped) -> None:
        try:
            tick, x, y = ros_io.read_pose(msg)
        except ros_io.MessageError as exc:
            self._warn.drop(f"/{name}/pose", str(exc))
            return
        self.model.set_pose(name, tick, x, y)
        self._try_act()

    def _on_own_pose(self, msg: PoseStamped) -> None:
        try:
            pose = ros_io.read_pose(msg)
        except ros_io.MessageError as exc:
            self._warn.drop(f"/{self.robot}/pose", str(exc))
            return
        if self._pose is not None and pose[0] == 0 < self._pose[0]:
            self._new_episode(0)  # every episode starts at tick 0
        if self._pose is None or pose[0] > self._pose[0]:
            self._prev_pose, self._pose = self._pose, pose
        self._try_act()

    def _on_targets(self, msg: PointCloud2) -> None:
        try:
            targets = ros_io.cloud_to_targets(msg)
            self._check_same_targets(targets)
        except ros_io.MessageError as exc:
            self._warn.drop("/world/targets", str(exc))
            return
        self._targets = targets
        self._try_act()

    def _check_same_targets(self, targets) -> None:
        """Within an episode the targets stay where they are, and ticks do not go back
        (a new episode starts at tick 0)."""
        last = self._targets
        if last is None or targets[0] == 0 < last[0]:
            return
        if targets[0] < last[0]:
            raise ros_io.MessageError(f"tick {targets[0]} is older than tick {last[0]} of this episode")
        if len(targets[2]) != len(last[2]):
            raise ros_io.MessageError(f"{len(targets[2])} targets, but this episode has {len(last[2])}")
        if not ((targets[1] == last[1]).all() and (targets[2] == last[2]).all()):
            raise ros_io.MessageError("target positions or requirements changed within the episode")

    def _on_map(self, msg) -> None:
        from sim_node.grid import GridDynamics
        from sim_node.grid_ros import msg_to_map

        try:
            grid = msg_to_map(msg)
        except ros_io.MessageError as exc:
            self._warn.drop(self._map_topic, str(exc))
            return
        if not (isinstance(self._dynamics, GridDynamics) and self._dynamics.grid.same_as(grid)):
            self._dynamics = GridDynamics(grid)
        self._try_act()

    def _ensure_cbba_link(self) -> None:
        """A robot running CBBA talks on /cbba/bids; the link is made when it first does."""
        if self._policy_name == "cbba" and self._cbba is None:
            from .cbba_link import CBBALink

            self._cbba = CBBALink(self, self.robot, self._finish_act)

    def _new_episode(self, tick: int) -> None:
        if self._cbba is not None:
            self._cbba.reset()
        self._pose = self._prev_pose = None
        self._acted_tick = self._wait_tick = -1
        self.model.new_episode(tick)
        self._policy.reset()

    # ------------------------------------------------------------------ deciding

    def _on_wait_over(self) -> None:
        self._wait_timer.cancel()
        if self._pose is not None:
            self._wait_tick = self._pose[0]
            self._try_act()

    def _try_act(self) -> None:
        if self._pose is None or self._targets is None:
            return
        tick = self._pose[0]
        if tick == self._acted_tick or self._targets[0] != tick:
            return
        if self._dynamics is ContinuousDynamics and self.count_publishers(self._map_topic) > 0:
            return  # a grid world: wait for its map (latched, it comes)
        if self.model.waiting_for(tick) and self._wait_tick != tick:
            if self._wait_timer.is_canceled():
                self._wait_timer.reset()
            return
        self._wait_timer.cancel()
        self._acted_tick = tick
        self._act(tick)

    def team_view(self, tick: int) -> tuple[TeamView, int]:
        """The view of the team at `tick` and the ego's row in it."""
        _, tpos, req, visited = self._targets
        mates = self.model.members(tick)
        rows = [(m.name, m.x, m.y, m.capability) for m in mates] + [(self.robot, self._pose[1], self._pose[2], self._capability)]
        rows.sort(key=lambda r: natural_key(r[0]))
        ego = next(i for i, r in enumerate(rows) if r[0] == self.robot)
        self._view_names = [r[0] for r in rows]
        f32 = torch.float32
        positions = torch.tensor([[[r[1], r[2]] for r in rows]], dtype=f32)
        prev = positions.clone()
        if self._prev_pose is not None and self._prev_pose[0] == tick - 1:
            prev[0, ego, 0], prev[0, ego, 1] = self._prev_pose[1], self._prev_pose[2]
        view = TeamView(
            positions=positions,
            prev_positions=prev,
            capabilities=torch.tensor([[r[3] for r in rows]], dtype=f32),
            target_positions=torch.from_numpy(tpos).unsqueeze(0),
            requirements=torch.from_numpy(req).unsqueeze(0),
            visited=torch.from_numpy(visited).unsqueeze(0),
            dynamics=self._dynamics,
        )
        return view, ego

    def _act(self, tick: int) -> None:
        view, ego = self.team_view(tick)
        if self._policy_name == "cbba":
            self._pending_view = (view, ego)
            if self._cbba.start(tick, view, self._view_names, self._policy):
                return  # consensus runs over /cbba/bids; _finish_act answers this tick
        self._command(tick, view, ego)

    def _finish_act(self, tick: int) -> None:
        view, ego = self._pending_view
        self._command(tick, view, ego)

    def _command(self, tick: int, view: TeamView, ego: int) -> None:
        action = int(self._policy.act(view)[0, ego])
        aff = team_affordance(view, self._options.rho, self._options.delta)[0, ego]
        self._pub_aff.publish(Float32MultiArray(data=aff.tolist()))
        vx, vy = ACTIONS[action].tolist()
        self._pub_cmd.publish(ros_io.make_command(tick, vx, vy))
        self.decisions += 1


def main(args=None) -> int:
    return ros_io.run_node("robot_node", RobotNode, args=args)


if __name__ == "__main__":
    sys.exit(main())
