"""The robot node: one decentralized robot, a ROS shell around its brain (brain.py). It
hears the world and its teammates through its process's team hub and publishes its
capability (latched), and each tick its brain decides, the command and the affordance."""

from __future__ import annotations

import os
import sys
from functools import partial

from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32, Float32MultiArray

from sim_node import messages, ros_io, topics
from sim_node.world_kinds import KINDS

from . import settings as robot_settings
from .brain import LOOK, WAIT, Brain
from .exchange_link import ExchangeLinks
from .graph import discovery_server_warning, published_descriptions
from .live_settings import LiveSettings
from .team_hub import TeamHub


class RobotNode(Node):
    def __init__(self, hub: TeamHub | None = None, **kwargs):
        """`hub`: the team hub of a container (several robot nodes in one process)."""
        super().__init__("robot_node", **kwargs)
        settings = robot_settings.declare(partial(ros_io.declare_options, self), self.get_namespace())
        self.robot = name = settings["robot_name"]
        self.hub, self._own_hub = hub or TeamHub(self, settings["graph_period_s"]), hub is None
        self.brain = brain = Brain(name, settings["capability"], settings, self.hub.policies.get, self.hub.team_table,
                                   self.get_logger(), report=self._fell_back)  # fmt: skip
        self.links = ExchangeLinks(self, name)
        self._warn = ros_io.RateLimitedWarnings(self.get_logger())
        self._wait = ros_io.Alarm(self, settings["teammate_wait_s"], self._on_wait_over)
        cap, self._cmd, self._aff = (self.create_publisher(t, topic.path(name), ros_io.writer_qos(topic))
                                     for t, topic in ((Float32, topics.CAPABILITY), (TwistStamped, topics.CMD_VEL),
                                                      (Float32MultiArray, topics.AFFORDANCE)))  # fmt: skip

        def listen(msg_type, topic, take, qos, raw=False):
            self.hub.subscribe(self, msg_type, topic, self.heard(topic, take), qos, raw)

        pose_qos = ros_io.reader_qos(topics.pose_topic(settings["pose_reliability"]))
        listen(PoseStamped, topics.POSE.path(name), lambda d: brain.hear_own_pose(*ros_io.read_raw_pose_once(d)), pose_qos, True)
        listen(PointCloud2, topics.TARGETS.path(), lambda m: brain.hear_targets(ros_io.read_targets(m)), ros_io.reader_qos(topics.TARGETS))
        for kind in (k for k in KINDS.values() if k.description_topic):
            entry = topics.find(kind.description_topic)
            listen(messages.message_class(entry.type), entry.path(), lambda m, k=kind: brain.hear_description(k, m), ros_io.reader_qos(entry))
        # Listed teammates' capabilities from the start: a discovery-server client learns of
        # a publisher only through a subscription of its own (graph.py).
        for mate in sorted((brain.roster or set()) - {name}):
            listen(Float32, topics.CAPABILITY.path(mate), lambda m, n=mate: brain.hear_mate_capability(n, messages.read_capability(m)),
                   ros_io.reader_qos(topics.CAPABILITY))  # fmt: skip
        cap.publish(messages.make_capability(settings["capability"]))
        self.live = LiveSettings(self, brain, applied=lambda: self.links.ensure(brain))  # `afford policy ROBOT NAME`
        if (said := discovery_server_warning(os.environ, listed=brain.roster is not None)) is not None:
            self.get_logger().warning(said)
        self.links.ensure(brain)
        self.hub.join(self)

    def destroy_node(self) -> None:
        self.hub.leave(self)
        if self._own_hub:
            self.hub.close()
        super().destroy_node()

    def heard(self, topic: str, take):
        """A subscription's callback: take(msg) into the brain, then act if that made it
        ready; a message that breaks the contract is dropped and said."""

        def callback(msg) -> None:
            try:
                take(msg)
            except messages.MessageError as exc:
                return self.dropped(topic, str(exc))
            self.try_act()

        return callback

    def dropped(self, topic: str, reason: str) -> None:
        self._warn.drop(topic, reason)  # at most every few seconds a topic

    def try_act(self) -> None:
        """Decide, with the others of its hub, if what it has heard makes it ready."""
        tick = self.brain.ready()
        if tick == LOOK:  # tick 0: the graph may have changed since its targets came
            self.brain.descriptions_looked_up(*published_descriptions(self, since=self.brain.targets_at))
            tick = self.brain.ready()
        if tick == WAIT:
            self._wait.start()
        elif tick is not None:
            self._wait.stop()
            self.hub.due(self)

    def _on_wait_over(self) -> None:
        self.brain.wait_over()
        self.try_act()

    def answer(self, answer) -> None:
        """Publish a decision (decisions.Answer); the affordance only for someone who listens."""
        if self._aff.get_subscription_count():
            self._aff.publish(messages.make_affordance(answer.affordance().numpy()))
        self._cmd.publish(messages.command_cdr(answer.tick, *self.brain.command(answer.tick, answer.action)))

    def _fell_back(self, tick: int, text: str) -> None:
        """Its brain fell back from a policy that raised: said on /diagnostics, and the
        `policy` parameter names the policy it runs now."""
        self.hub.say_failed(self.robot, tick, text)
        self.live.follow("policy", self.brain.policy_name)


def main(args=None) -> int:
    return ros_io.run_node("robot_node", RobotNode, args=args)


if __name__ == "__main__":
    sys.exit(main())
