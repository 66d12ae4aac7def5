"""The robot node: one decentralized robot, a ROS shell around its brain (brain.py).

It hears its own /<r>/pose, /world/targets, each world kind's description topic (a grid's
/world/map), and the pose and capability of every teammate found in the ROS graph (any
namespace publishing `capability`), all through its process's team hub (team_hub.py: its
own, or a container's); it publishes its capability (latched), and for each tick its
brain decides, /<r>/cmd_vel and /<r>/affordance stamped with that tick. A policy that
talks has its exchange carried on the policy's topic (exchange_link.py).

Parameters come from one schema (settings.robot_options). `policy` and the options marked
live can be changed while it runs, through the standard parameter services (`afford
policy ROBOT NAME`); the brain builds and tries the new policy first, so a name that does
not resolve, a bad checkpoint or a policy that raises is refused with the reason and the
old policy keeps running. A policy that raises while deciding is reported on /diagnostics
(afford/policy, ERROR) and the robot falls back (Brain.policy_failed).
"""

from __future__ import annotations

import array
import os
import sys

import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32, Float32MultiArray

from policies.exchange import exchange_topic
from sim_node import diagnostics, messages, ros_io, topics
from sim_node.errors import ConfigError
from sim_node.world_kinds import KINDS

from .brain import LOOK, WAIT, Brain
from .exchange_link import ExchangeLink
from .graph import discovery_server_warning, published_descriptions
from .settings import IDENTITY, POLICY, robot_options
from .team_hub import TeamHub


class RobotNode(Node):
    def __init__(self, hub: TeamHub | None = None, **kwargs):
        """`hub`: the team hub of a container (several robot nodes in one process)."""
        super().__init__("robot_node", **kwargs)
        settings = self._declare_parameters()
        self.hub = hub or TeamHub(self, settings["graph_period_s"])
        self._own_hub = hub is None
        self.robot = name = settings["robot_name"]
        self.brain = Brain(name, settings["capability"], settings, self.hub.policies.get, self.hub.team_table, self.get_logger())
        self._warn = ros_io.RateLimitedWarnings(self.get_logger())
        self._pub_cap = self._publisher(Float32, topics.CAPABILITY)
        self._pub_cmd = self._publisher(TwistStamped, topics.CMD_VEL)
        self._pub_aff = self._publisher(Float32MultiArray, topics.AFFORDANCE)
        self._links: dict[str, ExchangeLink] = {}
        self._said = 0  # brain events said on /diagnostics

        hub, brain = self.hub, self.brain
        pose = topics.POSE.path(name)
        qos = ros_io.reader_qos(topics.pose_topic(settings["pose_reliability"]))
        hub.subscribe(self, PoseStamped, pose, self._heard(pose, lambda d: brain.hear_own_pose(*ros_io.read_raw_pose_once(d))), qos, raw=True)
        targets = topics.TARGETS.path()
        hub.subscribe(self, PointCloud2, targets, self._heard(targets, lambda m: brain.hear_targets(ros_io.read_targets(m))),
                      ros_io.reader_qos(topics.TARGETS))  # fmt: skip
        for kind in KINDS.values():
            if kind.description_topic:
                entry = topics.find(kind.description_topic)
                hub.subscribe(self, messages.message_class(entry.type), entry.path(),
                              self._heard(entry.path(), lambda m, k=kind: brain.hear_description(k, m)), ros_io.reader_qos(entry))  # fmt: skip
        # Listed teammates' capabilities are heard from the start: a discovery-server client
        # learns of a publisher only through a subscription of its own (graph.py).
        for mate in sorted((brain.roster or set()) - {name}):
            hub.subscribe(self, Float32, topics.CAPABILITY.path(mate), lambda msg, n=mate: self.on_mate_capability(n, msg),
                          ros_io.reader_qos(topics.CAPABILITY))  # fmt: skip
        self._pub_cap.publish(messages.make_capability(settings["capability"]))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wait_timer = self.create_timer(settings["teammate_wait_s"], self._on_wait_over, clock=steady, autostart=False)
        self._waiting = False  # (a flag: the timer's own check costs more, on every message)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        if (said := discovery_server_warning(os.environ, listed=self.brain.roster is not None)) is not None:
            self.get_logger().warning(said)
        self._ensure_link()
        hub.join(self)

    def destroy_node(self) -> None:
        self.hub.leave(self)
        if self._own_hub:
            self.hub.close()
        super().destroy_node()

    def _declare_parameters(self) -> dict:
        """Its parameters from the one schema: who it is, its policy, then every setting a
        robot of that policy takes (a user's class: its options too)."""
        values = ros_io.declare_options(self, [*IDENTITY, POLICY])
        values.update(ros_io.declare_options(self, [o for o in robot_options(values["policy"]).values() if o.name != "policy"]))
        values["robot_name"] = self.get_namespace().strip("/") or values["robot_name"]
        if not values["robot_name"]:
            raise ConfigError("run the robot node in a namespace (-r __ns:=/robot_0) or set robot_name")
        return values

    def _publisher(self, msg_type, topic: topics.Topic):
        return self.create_publisher(msg_type, topic.path(self.robot), ros_io.writer_qos(topic))

    # ------------------------------------------------------------------ what it hears

    def _heard(self, topic: str, take):
        """The callback of a subscription: take(msg) into the brain (a message that breaks
        the contract is dropped and said), then decide if that made it ready."""

        def callback(msg) -> None:
            try:
                take(msg)
            except messages.MessageError as exc:
                self.dropped(topic, str(exc))
                return
            self.try_act()

        return callback

    def on_mate_capability(self, name: str, msg: Float32) -> None:
        topic = topics.CAPABILITY.path(name)
        self._heard(topic, lambda m: self.brain.hear_mate_capability(name, messages.read_capability(m)))(msg)

    def on_mate_pose(self, name: str, data: bytes) -> None:
        """A teammate's pose this robot takes on its own (its link has an injected fault)."""
        self._heard(topics.POSE.path(name), lambda d: self.brain.hear_mate_pose(name, *ros_io.read_raw_pose_once(d)))(data)

    def dropped(self, topic: str, reason: str) -> None:
        """A message on `topic` broke the contract (said at most every few seconds)."""
        self._warn.drop(topic, reason)

    # ------------------------------------------------------------------ deciding

    def try_act(self) -> None:
        """Decide (with the others of its hub) if what it has heard makes it ready."""
        tick = self.brain.ready()
        if tick == LOOK:  # tick 0: the graph may have changed; a look made since its targets came
            self.brain.descriptions_looked_up(*published_descriptions(self, since=self.brain.targets_at))
            tick = self.brain.ready()
        if tick == WAIT:
            if not self._waiting:
                self._waiting = True
                self._wait_timer.reset()
        elif tick is not None:
            if self._waiting:
                self._waiting = False
                self._wait_timer.cancel()
            self.hub.due(self)

    def _on_wait_over(self) -> None:
        self._waiting = False
        self._wait_timer.cancel()
        self.brain.wait_over()
        self.try_act()

    def answer(self, answer) -> None:
        """Publish its decision (decisions.Answer): the command, and the affordance vector
        (computed only for someone who listens: a recorder, a viewer)."""
        if self._pub_aff.get_subscription_count():  # (float32 bytes: the message's list check costs more)
            data = array.array("f", answer.affordance().to(torch.float32).numpy().tobytes())
            self._pub_aff.publish(Float32MultiArray(data=data))
        vx, vy = self.brain.command(answer.tick, answer.action)
        self._pub_cmd.publish(messages.command_cdr(answer.tick, vx, vy))  # (serialized here: 16 us less)
        if len(self.brain.events) > self._said:
            self._say_events()

    def _say_events(self) -> None:
        """The brain's events not said yet (a policy that failed), as ERROR statuses."""
        events, self._said = self.brain.events[self._said :], len(self.brain.events)
        self.hub.diagnostics.publish(DiagnosticArray(status=[diagnostics.policy_failed(self.robot, t, text) for t, text in events]))

    def exchange_link(self) -> ExchangeLink | None:
        return self._links.get(exchange_topic(self.brain.policy) or "")

    def _ensure_link(self) -> None:
        """A policy that talks gets the link for its topic (kept for later swaps back)."""
        topic = exchange_topic(self.brain.policy)
        if topic and topic not in self._links:
            link = self._links[topic] = ExchangeLink(self, self.robot, topic, type(self.brain.policy).check_payload)
            self.brain.on_new_episode.append(link.reset)

    # ------------------------------------------------------------------ parameters

    def _check_parameters(self, params) -> SetParametersResult:
        reason = self.brain.check({p.name: p.value for p in params})
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _apply_parameters(self, params) -> None:
        said = self.brain.apply({p.name: p.value for p in params})
        if said:
            self._ensure_link()
            self.get_logger().info(said)


def main(args=None) -> int:
    return ros_io.run_node("robot_node", RobotNode, args=args)


if __name__ == "__main__":
    sys.exit(main())
