"""The robot node: one decentralized robot.

Subscribes to its own /<r>/pose, to /world/targets, and to the pose and capability of
every teammate it finds in the ROS graph (any namespace publishing `capability`; composed
with other robot nodes in one process, all of these through the process's team hub, which
also has the robots a message makes ready decide together: team_hub.py); to each
world kind's description topic (a grid's /world/map: it waits for it when the simulator
publishes one), and, when its policy talks, to that policy's exchange topic
(exchange_link); nothing else. Each tick it builds its view of the team (view.team_view),
computes its affordance vector (Algorithm 1), asks its policy for an action, and
publishes /<r>/affordance and /<r>/cmd_vel stamped with the tick it answers. It
publishes its own capability, latched.

Parameters come from one schema (settings.robot_options): the node's own settings and
every built-in policy's options (plus the starting policy's, for a user's class). The
`policy` parameter and the options marked live can be changed while it runs, through the
standard parameter services (`afford policy ROBOT NAME` sets policy and checkpoint in one
atomic request); the new policy is built before it replaces the old one, so a name that
does not resolve, an unknown option or a bad checkpoint is refused with the reason and
the old policy keeps running.
"""

from __future__ import annotations

import array
import os
import sys
import time

import torch
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32, Float32MultiArray

from policies.base import team_affordance
from policies.exchange import exchange_topic
from policies.registry import POLICY_NAMES, check_plays, make_policy, options_of
from sim_node import messages, ros_io, topics
from sim_node.dynamics import ACTIONS, ContinuousDynamics
from sim_node.errors import AffordError, ConfigError
from sim_node.links import Links
from sim_node.rewards import VISIT_RADIUS
from sim_node.world_kinds import KINDS

from .dead_reckoning import OwnMotion
from .exchange_link import ExchangeLink
from .graph import discovery_server_warning, published_descriptions, publishing_robots
from .settings import robot_options, roster
from .team_hub import TeamHub
from .teammates import TeamModel
from .view import Heard, team_view


class RobotNode(Node):
    def __init__(self, hub: TeamHub | None = None, **kwargs):
        """`hub`: the TeamHub of the process when several robot nodes share it (a
        container): teammates' topics are then heard through it."""
        super().__init__("robot_node", **kwargs)
        self._hub = hub
        robot_name = ros_io.declare(self, "robot_name", "", "robot name when not run in a namespace", True)
        self.robot = self.get_namespace().strip("/") or robot_name
        if not self.robot:
            raise ConfigError("run the robot node in a namespace (-r __ns:=/robot_0) or set robot_name")
        self._capability = ros_io.declare(self, "capability", 0.0, "this robot's capability b_i (>= 0)", True)
        if not self._capability >= 0:
            raise ConfigError(f"parameter capability must be >= 0, got {self._capability}")
        policy = ros_io.declare(
            self, "policy", "affordance", f"decision policy: {', '.join(POLICY_NAMES)}, or your own as module:Class"
        )
        self._settings = robot_options(policy)  # a user's class: its options too
        for opt in self._settings.values():
            ros_io.declare(self, opt.name, opt.default, opt.help, read_only=not opt.live)
        for opt in self._settings.values():
            opt.validate(self._value(opt.name), f"parameter {opt.name}")
        self._policy_name, self._policy = policy, self._build(policy, {})
        self._published_affordance = (self._value("rho"), self._value("delta"))
        self._radio = Links(self._value("link_drop"), self._value("link_delay_ticks"), self._value("link_seed"), self.robot)
        self._now = 0
        self._pose_topic = topics.pose_topic(self._value("pose_reliability"))
        self._world_subs: list = []  # what unsubscribes its own pose and the targets
        self._evidence = self._value("evidence")
        self._warn = ros_io.RateLimitedWarnings(self.get_logger())
        self._roster = roster(self._value("teammates"))  # None: teammates from the graph
        # In a container, robots whose teammates' poses the hub sets (no link fault) share
        # one table of them with the robots that hear alike (team_hub.TeamHub.team_table).
        shared = hub is not None and not self._radio.active
        table = hub.team_table((self._evidence, self._roster, self._pose_topic.reader_qos)) if shared else None
        self.model = TeamModel(self.robot, stale_ticks=self._value("stale_ticks"), table=table)
        if (said := discovery_server_warning(os.environ, listed=self._roster is not None)) is not None:
            self.get_logger().warning(said)

        self._targets: messages.Targets | None = None  # the last valid cloud
        self._targets_at: float | None = None  # when it came (time.monotonic())
        self._pose: tuple[int, float, float] | None = None
        self._prev_pose: tuple[int, float, float] | None = None
        self._acted_tick = -1
        self._wait_tick = -1  # tick whose teammate wait has run out
        self._waiting = False  # the wait timer runs
        self._mate_subs: dict[str, list] = {}
        self._looked: frozenset | None = None  # the graph's answer its team was last refreshed from
        self._capabilities: dict[str, float] = {}  # teammates' last capabilities heard
        self._links: dict[str, ExchangeLink] = {}
        self._pending = None
        self.decisions = 0

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        pub = self._publisher
        self._pub_cap = pub(Float32, topics.CAPABILITY)
        self._pub_cmd = pub(TwistStamped, topics.CMD_VEL)
        self._pub_aff = pub(Float32MultiArray, topics.AFFORDANCE)
        # Poses come raw and are read in place (ros_io.read_raw_pose_once), once a message in a
        # container: N^2 of them per tick.
        self._world_subs = [
            self._subscribe(
                PoseStamped, topics.POSE.path(self.robot), self._on_own_pose, ros_io.reader_qos(self._pose_topic), raw=True
            ),
            self._subscribe(PointCloud2, topics.TARGETS.path(), self._on_targets, ros_io.reader_qos(topics.TARGETS)),
        ]
        # What each world kind tells its robots (a grid's map); continuous until one arrives.
        self._dynamics = ContinuousDynamics
        self._motion = OwnMotion(self._dynamics)  # its own motion over a slow link
        self._described: set[str] = set()  # description topics heard
        self._describing: set[str] = set()  # description topics with a publisher
        for kind in KINDS.values():
            if kind.description_topic:
                entry = topics.find(kind.description_topic)
                self.create_subscription(
                    messages.message_class(entry.type), entry.path(), lambda msg, k=kind: self._on_description(k, msg),
                    ros_io.reader_qos(entry),
                )  # fmt: skip
        self._pub_cap.publish(messages.make_capability(self._capability))
        self._wait_timer = self.create_timer(self._value("teammate_wait_s"), self._on_wait_over, clock=steady, autostart=False)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # Listed teammates' capabilities are heard from the start: a discovery-server client
        # learns of a publisher only through a subscription of its own (graph.py).
        self._world_subs += [self._capability_subscription(name) for name in sorted((self._roster or set()) - {self.robot})]
        if hub is None:
            self.create_timer(self._value("graph_period_s"), self.refresh_team, clock=steady)
            self.refresh_team()
        else:
            hub.join(self)  # the hub looks for teammates for all its robots at once
            hub.refresh()
        self._ensure_link()

    def destroy_node(self) -> None:
        if self._hub is not None:
            self._hub.leave(self)
        for unsubscribers in [*self._mate_subs.values(), self._world_subs]:
            for unsubscribe in unsubscribers:
                unsubscribe()
        for name in self._mate_subs:
            self.model.forget(name)  # (a team table its process's robots share lets go of them)
        self._mate_subs.clear()
        self._world_subs.clear()
        super().destroy_node()

    def _publisher(self, msg_type, topic: topics.Topic):
        return self.create_publisher(msg_type, topic.path(self.robot), ros_io.writer_qos(topic))

    def _value(self, name: str):
        return self.get_parameter(name).value

    # ------------------------------------------------------------------ parameters

    def _build(self, name: str, changed: dict):
        """Policy `name` with its options from this node's parameters, `changed` applied."""
        values = {o.name: changed.get(o.name, self._value(o.name)) for o in options_of(name) if o.name in self._settings}
        return self._hub.policies.get(name, values) if self._hub is not None else make_policy(name, values)

    def _check_parameters(self, params) -> SetParametersResult:
        changed = {p.name: p.value for p in params}
        try:
            for name, value in changed.items():
                if name in self._settings:
                    self._settings[name].validate(value, name)
            policy = changed.get("policy", self._policy_name)
            if "policy" in changed or any(o.name in changed for o in options_of(policy)):
                built = self._build(policy, changed)
                check_plays(built, self._dynamics.name, "this world")
                self._pending = (policy, built)
        except AffordError as exc:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params) -> None:
        self._published_affordance = (self._value("rho"), self._value("delta"))
        if self._pending is not None:
            self._policy_name, self._policy = self._pending
            self._pending = None
            self._ensure_link()
            self.get_logger().info(f"policy is now {self._policy_name}")

    def _ensure_link(self) -> None:
        """A policy that talks gets the link for its topic (kept for later swaps back)."""
        topic = exchange_topic(self._policy)
        if topic and topic not in self._links:
            self._links[topic] = ExchangeLink(self, self.robot, topic, type(self._policy).check_payload)

    # ------------------------------------------------------------------ topics

    def refresh_team(self, now: float | None = None) -> None:
        """Take the robots now publishing into its team and let go of those gone; `now`:
        the team hub's round (graph.publishing_robots)."""
        tick = self._pose[0] if self._pose else 0
        period, quiet = self._value("graph_period_s"), self._value("graph_quiet_period_s")
        looked = publishing_robots(self, period, quiet, self._roster, now)
        if looked is not self._looked:  # (the answer kept from the last round changes nothing)
            self._looked = looked
            self._take_team(looked - {self.robot}, tick)
        self._refresh_world(since=now)  # in a hub's round, one look made since it began

    def _take_team(self, present: frozenset[str], tick: int) -> None:
        """Subscribe to the teammates in `present` it does not hear yet, let go of those gone."""
        for name in present - set(self._mate_subs):
            self.model.discover(name, tick)
            if name in self._capabilities:  # a listed teammate's, heard before it was seen
                self.model.set_capability(name, self._capabilities[name])
            pose = self._hear_mate_pose(name)
            self._mate_subs[name] = [pose] if self._roster is not None else [pose, self._capability_subscription(name)]
        for name in set(self._mate_subs) - present:
            for unsubscribe in self._mate_subs.pop(name):
                unsubscribe()
            if self._roster is None:
                self._capabilities.pop(name, None)
            self.model.forget(name)
            self.get_logger().info(f"teammate {name} left at tick {tick}")

    def _hear_mate_pose(self, name: str):
        """Subscribe to teammate `name`'s pose; returns the function that unsubscribes. In a
        container, with no injected link fault, the hub sets its poses straight into this
        robot's team table and asks it to recheck() once a burst of them is in (team_hub)."""
        qos = ros_io.reader_qos(self._pose_topic)
        if self._hub is not None and not self._radio.active:
            return self._hub.take_poses(self, name, qos)
        return self._subscribe(
            PoseStamped, topics.POSE.path(name), lambda msg, n=name: self._on_mate_pose(n, msg), qos, raw=True
        )  # fmt: skip

    def _capability_subscription(self, name: str):
        return self._subscribe(
            Float32, topics.CAPABILITY.path(name), lambda msg, n=name: self._on_mate_capability(n, msg),
            ros_io.reader_qos(topics.CAPABILITY),
        )  # fmt: skip

    def _subscribe(self, msg_type, topic: str, callback, qos, raw: bool = False):
        """Subscribe to a world or teammate topic, through the process's hub if it has one
        (one subscription a process, and the decisions its messages bring due are taken
        together: team_hub); returns the function that unsubscribes."""
        if self._hub is not None:
            return self._hub.subscribe(msg_type, topic, callback, qos, raw=raw)
        sub = self.create_subscription(msg_type, topic, callback, qos, raw=raw)
        return lambda: self.destroy_subscription(sub)

    def _refresh_world(self, since: float | None = None) -> None:
        """Which world descriptions are published (so: to wait for before deciding); `since`
        (a team hub's round, or when the targets came): a look made since then will do."""
        self._describing = published_descriptions(self, since)

    def _via_radio(self, topic: str, tick: int, deliver) -> None:
        """Hand a valid message on, through the injected loss and delay if any (links.py)."""
        if self._radio.active:
            self._radio[topic].send(tick, deliver, self._now)
        else:
            deliver()

    def _on_mate_capability(self, name: str, msg: Float32) -> None:
        topic = topics.CAPABILITY.path(name)
        try:
            value = messages.read_capability(msg)
        except messages.MessageError as exc:
            self._warn.drop(topic, str(exc))
            return

        def deliver():
            self._capabilities[name] = value
            self.model.set_capability(name, value)
            self._try_act()

        self._via_radio(topic, self._now, deliver)  # no stamp: delayed from its arrival

    def dropped(self, topic: str, reason: str) -> None:
        """A message on `topic` broke the contract (said at most every few seconds)."""
        self._warn.drop(topic, reason)

    def _on_mate_pose(self, name: str, data: bytes) -> None:
        try:
            tick, x, y = ros_io.read_raw_pose_once(data)
        except messages.MessageError as exc:
            self.dropped(topics.POSE.path(name), str(exc))
            return
        if self._radio.active:
            self._via_radio(topics.POSE.path(name), tick, lambda: self._take_mate_pose(name, tick, x, y))
        else:  # N^2 of these a tick: no closure, no topic name
            self._take_mate_pose(name, tick, x, y)

    def _take_mate_pose(self, name: str, tick: int, x: float, y: float) -> None:
        self.model.set_pose(name, tick, x, y)
        self._try_act()

    def _on_own_pose(self, data: bytes) -> None:
        try:
            pose = ros_io.read_raw_pose_once(data)
        except messages.MessageError as exc:
            self._warn.drop(topics.POSE.path(self.robot), str(exc))
            return
        self._via_radio(topics.POSE.path(self.robot), pose[0], lambda: self._take_own_pose(pose))

    def _take_own_pose(self, pose) -> None:
        if self._pose is not None and pose[0] == 0 < self._pose[0]:
            self._new_episode(0)  # every episode starts at tick 0
        if self._pose is None or pose[0] > self._pose[0]:
            self._prev_pose, self._pose = self._pose, pose
            self._motion.pose(*pose)
        self._try_act()

    def _on_targets(self, msg: PointCloud2) -> None:
        try:
            targets = ros_io.read_targets(msg)
            self._check_same_targets(targets)
        except messages.MessageError as exc:
            self._warn.drop(topics.TARGETS.path(), str(exc))
            return
        self._targets = targets
        self._targets_at = time.monotonic()
        if targets.tick < self._now:  # ticks start again: a new episode
            self._radio.reset()
        self._now = targets.tick  # the targets are not delayed: they say what time it is
        self._radio.release(self._now)
        self._try_act()

    def _check_same_targets(self, targets: messages.Targets) -> None:
        """Within an episode the targets stay where they are, and ticks do not go back
        (a new episode starts at tick 0)."""
        last = self._targets
        if last is None or targets.tick == 0 < last.tick:
            return
        if targets.tick < last.tick:
            raise messages.MessageError(f"tick {targets.tick} is older than tick {last.tick} of this episode")
        if len(targets.requirements) != len(last.requirements):
            raise messages.MessageError(f"{len(targets.requirements)} targets, but this episode has {len(last.requirements)}")
        if not ((targets.positions == last.positions).all() and (targets.requirements == last.requirements).all()):
            raise messages.MessageError("target positions or requirements changed within the episode")

    def _on_description(self, kind, msg) -> None:
        try:
            self._dynamics = kind.dynamics_from_description(msg, self._dynamics)
            self._motion.dynamics = self._dynamics
        except messages.MessageError as exc:
            self._warn.drop(kind.description_topic, str(exc))
            return
        self._described.add(kind.description_topic)
        self._try_act()

    def _new_episode(self, tick: int) -> None:
        for link in self._links.values():
            link.reset()
        self._pose = self._prev_pose = None
        if self._targets is not None and self._targets.tick > tick:
            # the old episode's (its tick-0 cloud may come after its poses): answering with
            # them, it would answer the old episode's last tick and never the new tick 0
            self._targets = None
        self._acted_tick = self._wait_tick = -1
        self._motion.reset()
        self.model.new_episode(tick)
        self._policy.reset()

    # ------------------------------------------------------------------ deciding

    def _on_wait_over(self) -> None:
        self._stop_waiting()
        if self._pose is not None:
            self._wait_tick = self._pose[0]
            self._try_act()

    def recheck(self) -> None:
        """Act if what it has heard makes it ready (its team hub asks, after setting
        teammates' poses into its model)."""
        self._try_act()

    def _try_act(self) -> None:
        if self._pose is None or self._targets is None:
            return
        tick = self._pose[0]
        if tick == self._acted_tick or self._targets.tick < tick:  # newer targets: a late own pose
            return
        if self._wait_tick != tick and self.model.waits(tick):
            if not self._waiting:
                self._waiting = True
                self._wait_timer.reset()
            return
        if tick == 0:
            # the graph may have changed since the last refresh: a look since its targets came
            self._refresh_world(since=self._targets_at)
        if self._describing - self._described:
            return  # e.g. a grid world: wait for its map (latched, it comes)
        self._stop_waiting()
        self._acted_tick = tick
        if self._hub is not None:
            self._hub.act(self, tick)  # with the others this message makes ready
        else:
            self.act(tick)

    def _stop_waiting(self) -> None:
        if self._waiting:  # (a flag: the timer's own check costs more, on every message)
            self._waiting = False
            self._wait_timer.cancel()

    def act(self, tick: int, reckoned: tuple | None = None) -> None:
        """Decide for `tick` (ready: its own pose, the targets, its teammates heard or waited
        for); `reckoned`: its motion.reckon of reckoning(), when the hub took them together."""
        for name, belief in self.model.observe(self._targets, VISIT_RADIUS) if self._evidence else ():
            self.get_logger().warning(
                f"{name} stood on a target it claims to afford and left it unvisited: believing its capability"
                f" below {belief:.4g} from tick {tick}"
            )
        pose, prev, targets, now = self._own_pose_now(reckoned)
        heard = Heard(self.robot, self._capability, pose, prev, self.model.members(tick), targets, self._dynamics)
        if self._hub is not None and self._policy.stateless:
            self._hub.decide(self, now, heard)  # its view built and decided with the others this message brought due
            return
        view, ego, names = team_view(*heard)
        link = self._links.get(exchange_topic(self._policy) or "")
        if link is not None:
            exchange = self._policy.start_exchange(view, ego, names, link.talking())
            if exchange is not None:
                link.run(now, exchange, lambda: self._command(now, view, ego))
                return
        self._command(now, view, ego)

    def reckoning(self) -> tuple | None:
        """What its motion must reckon (motion.reckon's arguments) before it answers, or
        None. Its own pose is of the targets' tick and its commands act at once, except over
        a slow link (or a late robot): then it answers the targets' tick from where it will
        be when that command acts, with the targets it will have visited by then
        (dead_reckoning.py)."""
        tick, now = self._pose[0], self._targets.tick
        if now <= tick and self._motion.lag == 0:
            return None
        return tick, now, self._capability, self._targets

    def answers_a_tick_over(self, newest) -> bool:
        """Its decision now would come too late to act: `newest` (newest_tick.NewestTick) has
        a tick of its episode past the one its command acts at. Over an injected delay of
        K ticks the answer to tick t acts at t + K (docs/faults.md: the simulator runs up
        to K ticks ahead in lockstep and waits for it then); a team YAML gives every node
        the same delay, and a robot reads it off its own link settings."""
        return self._targets is not None and newest.over(self._targets.tick + self._radio.delay_ticks)

    def _own_pose_now(self, reckoned: tuple | None = None):
        """(pose, previous pose, targets, tick to answer): reckoning()'s, taken now unless
        `reckoned` has it."""
        asked = self.reckoning()
        if asked is None:
            return self._pose, self._prev_pose, self._targets, self._pose[0]
        pose, prev, targets = reckoned if reckoned is not None else self._motion.reckon(*asked)
        return pose, prev, targets, asked[1]

    def _command(self, tick: int, view, ego: int) -> None:
        egos = torch.tensor([ego])
        self.answer(tick, int(self._policy.act(view, egos)[0]), lambda: team_affordance(view, *self._published_affordance, egos=egos)[0])

    @property
    def policy(self):
        return self._policy

    @property
    def motion(self) -> OwnMotion:
        return self._motion

    @property
    def published_affordance(self) -> tuple[float, float]:
        """(rho, delta) of the affordance it publishes."""
        return self._published_affordance

    def answer(self, tick: int, action: int, affordance) -> None:
        """Publish its decision for `tick`: the command, and the affordance vector
        (affordance(), computed only for someone who listens: a recorder, a viewer)."""
        if self._pub_aff.get_subscription_count():  # (float32 bytes: the message's list check costs more)
            aff = affordance()
            self._pub_aff.publish(Float32MultiArray(data=array.array("f", aff.to(torch.float32).numpy().tobytes())))
        vx, vy = ACTIONS[action].tolist()
        self._motion.command(tick, vx, vy)
        self._pub_cmd.publish(messages.command_cdr(tick, vx, vy))  # (serialized here: 16 us less)
        self.decisions += 1


def main(args=None) -> int:
    return ros_io.run_node("robot_node", RobotNode, args=args)


if __name__ == "__main__":
    sys.exit(main())
