"""The simulator node: publishes the world, collects commands, steps, scores. A ROS shell
around ROS-free classes: the episode's ticks (stepping.py), when to start (start_gate.py),
whose commands count (command_gate.py) and what to say (diagnostics.py).

Each tick it publishes /clock, /world/targets and every /<r>/pose (and /viz/markers for
someone who looks); lockstep (default) then waits until every live robot's cmd_vel
stamped with the tick has come or `deadline_s` has passed, realtime steps at `rate_hz`.
The world is the batched World with batch 1, of the scenarios' kind (world_kinds; a kind
with a description, the grid's map, has it published latched before the first tick),
scored with the scenario's own capabilities, never what robots claim: a robot whose
published capability differs from the scenario's is reported in the log and on
/diagnostics (afford/capability). Each episode ends with a summary on /diagnostics and,
when `result_file` is set, the result JSON of all episodes so far; a robot's report that
its policy fell back (afford/policy) goes into the result's robot_events.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32
from visualization_msgs.msg import MarkerArray

from . import diagnostics, messages, ros_io, topics
from .command_gate import CommandGate
from .episode import summarize
from .errors import AffordError
from .links import Links
from .markers import world_markers
from .scenario import load
from .sender_subscription import SenderSubscription
from .settings import SIM_SETTINGS
from .start_gate import StartGate
from .stepping import Stepping
from .world_kinds import kind_of

COMMANDERS_PERIOD_S, COMMANDERS_SLICES = 1.0, 10  # each robot's cmd_vel publishers checked once a period


class SimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sim", **kwargs)
        p = self._declare_parameters()
        self._scenarios = [load(path) for path in p["scenario_files"]]
        self._lockstep = p["stepping"] == "lockstep"
        self._result_file, self._markers_on = p["result_file"], p["markers"]
        self.finished = False
        self.error: str | None = None  # why the run stopped early (the node then exits with it)
        self.results: list[dict] = []
        names = self._scenarios[0].robot_names
        if any(s.robot_names != names for s in self._scenarios):
            raise AffordError("every scenario of a run must have the same robot names")
        try:
            kind = kind_of(self._scenarios)
            description = kind.description(self._scenarios)
        except ValueError as exc:
            raise AffordError(f"the scenarios of one run must share one world: {exc}") from None
        self._names, self._index = names, {n: i for i, n in enumerate(names)}
        self._capabilities = {r.name: r.capability for r in self._scenarios[0].robots}
        self._claims: dict[str, float] = {}
        radio = Links(p["link_drop"], p["link_delay_ticks"], p["link_seed"], "sim")
        self.stepping = Stepping(names, self._lockstep, p["max_missed"], p["late_robots"], radio)
        self._start = StartGate(names, p["late_robots"], p["await_subscribers"], p["start_timeout_s"])
        self._gate = CommandGate(names)
        self._graph = ros_io.Graph(self)
        self._warn = ros_io.RateLimitedWarnings(self.get_logger())

        self._pub_clock = self._publisher(ClockMsg, topics.CLOCK)
        self._pub_targets = self._publisher(PointCloud2, topics.TARGETS)
        self._pub_diag = self._publisher(DiagnosticArray, topics.DIAGNOSTICS)
        self._pub_markers = self._publisher(MarkerArray, topics.MARKERS)
        if description is not None:
            entry = topics.find(kind.description_topic)
            self._publisher(messages.message_class(entry.type), entry).publish(description)
        self._pub_pose = [self._publisher(PoseStamped, topics.pose_topic(p["pose_reliability"]), n) for n in names]
        # Commands are read with their sender's GID: a robot is commanded only by the
        # publisher its node owns (command_gate.py).
        self._cmd_subs = [
            SenderSubscription(
                self, TwistStamped, topics.CMD_VEL.path(n), ros_io.reader_qos(topics.CMD_VEL),
                lambda data, gid, i=i: self._on_command(i, data, gid), raw=True,
            )  # fmt: skip
            for i, n in enumerate(names)
        ]
        for n in names:
            self.create_subscription(Float32, topics.CAPABILITY.path(n), lambda msg, n=n: self._on_capability(n, msg),
                                     ros_io.reader_qos(topics.CAPABILITY))  # fmt: skip
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.path(), self._on_diagnostics, ros_io.reader_qos(topics.DIAGNOSTICS))
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._start_timer = self.create_timer(0.05, self._check_team_ready, clock=steady)
        # Every robot's cmd_vel publishers are checked once a second, a tenth of them every
        # 0.1 s, so that no one tick carries the whole check.
        self._checking = 0  # the tenth of the robots checked next
        self.create_timer(COMMANDERS_PERIOD_S / COMMANDERS_SLICES, self._check_commanders, clock=steady)
        period = p["deadline_s"] if self._lockstep else 1.0 / p["rate_hz"]
        self._tick_timer = self.create_timer(period, self._on_deadline if self._lockstep else self._on_rate, clock=steady,
                                             autostart=False)  # fmt: skip
        # Lockstep with nobody to wait for: the next tick comes from this timer, so ticks
        # follow one another through the executor (no recursion, commands still heard).
        self._step_soon = self.create_timer(0.0, self._on_step_soon, clock=steady, autostart=False)

    def destroy_node(self) -> None:
        for sub in self._cmd_subs:
            sub.destroy()
        super().destroy_node()

    def _publisher(self, msg_type, topic: topics.Topic, robot: str | None = None):
        return self.create_publisher(msg_type, topic.path(robot), ros_io.writer_qos(topic))

    def _declare_parameters(self) -> dict:
        values = ros_io.declare_options(self, SIM_SETTINGS)
        files = values["scenario_files"] + [values["scenario_file"]] * values["episodes"] * bool(values["scenario_file"])
        if not files:
            raise AffordError("set parameter scenario_file (or scenario_files) to a scenario JSON file")
        return {**values, "scenario_files": files}

    # ------------------------------------------------------------------ start

    def _check_team_ready(self) -> None:
        start, said = self._start.check(self._graph, time.monotonic())
        if said:
            (self.get_logger().warning if start else self.get_logger().info)(said)
        if self._start.error is not None:
            self._start_timer.cancel()
            self.error = self._start.error
        elif start:
            self._start_timer.cancel()
            self._start_episode()

    def _start_episode(self) -> None:
        s = self.stepping
        s.start(self._scenarios[s.episode + 1])
        self.get_logger().info(f"episode {s.episode}: {len(self._names)} robots, {len(s.scenario.targets)} targets")
        if not self._lockstep:
            self._tick_timer.reset()
        self._publish_tick()

    # ------------------------------------------------------------------ ticks

    def _publish_tick(self) -> None:
        s, w = self.stepping, self.stepping.world
        tick = s.tick
        stamp = messages.tick_stamp(tick)
        self._pub_clock.publish(ClockMsg(clock=stamp))
        self._pub_targets.publish(
            messages.targets_to_cloud(tick, w.target_positions[0], w.requirements[0], w.visited[0], w.visited_by[0])
        )
        for i, (x, y) in enumerate(w.positions[0].tolist()):
            self._pub_pose[i].publish(messages.pose_cdr(tick, x, y))  # (serialized in place: cheaper than a message object)
        viewers = self._pub_markers.get_subscription_count() if self._markers_on else 0
        if viewers:  # only for someone who looks (costly in a large team)
            self._pub_markers.publish(world_markers(w, self._names, stamp))
        s.deliveries += viewers + sum(p.get_subscription_count() for p in (self._pub_clock, self._pub_targets, *self._pub_pose))
        if s.published():
            self._step_soon.reset()  # (not from here: no recursion, tick after tick)
        elif self._lockstep and not s.done:
            self._tick_timer.reset()
        self._say_robot_events()  # those of the tick before, once this tick is out (logging is slow)

    def _on_command(self, i: int, data: bytes, sender: bytes) -> None:
        s, name = self.stepping, self._names[i]
        if s.episode < 0 or self.finished or s.done:
            return
        s.deliveries += 1
        if not self._gate.accepts(self._graph, name, sender, s.lost(i), time.monotonic()):
            s.ignored[name] += 1
            self._say_gate()
            return
        try:
            tick, vx, vy = ros_io.read_raw_command(data)
        except messages.MessageError as exc:
            self._warn.drop(topics.CMD_VEL.path(name), str(exc))
            return
        if s.command(i, tick, vx, vy):
            self._tick_timer.cancel()
            self._advance()

    def _on_step_soon(self) -> None:
        self._step_soon.cancel()
        if not self.finished and not self.stepping.done:
            self._advance()

    def _on_deadline(self) -> None:
        self._tick_timer.cancel()
        if self.finished or self.stepping.done:
            return
        self.stepping.deadline()
        self._advance()

    def _on_rate(self) -> None:
        if self.finished or self.stepping.episode < 0 or self.stepping.done:
            return
        self.stepping.rate()
        self._advance()

    def _advance(self) -> None:
        """Step once and publish the new tick (the final state too, for viewers and
        recorders); the next step waits for its commands (lockstep) or the rate timer."""
        self.stepping.step()
        self._publish_tick()
        if self.stepping.done:
            self._finish_episode()

    # ------------------------------------------------------------------ what it says

    def _say_robot_events(self) -> None:
        s = self.stepping
        if not s.unsaid:
            return
        unsaid, s.unsaid = s.unsaid, []
        msg, lines = diagnostics.robot_events(unsaid, s.max_missed)
        for level, text in lines:  # (two call sites: rclpy's logger takes one severity per call site)
            if level == "warning":
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
        self._pub_diag.publish(msg)

    def _check_commanders(self) -> None:
        if self.stepping.episode < 0:
            return  # the team is still coming up
        k, self._checking = self._checking, (self._checking + 1) % COMMANDERS_SLICES
        for n in self._names[k::COMMANDERS_SLICES]:
            i = self._index[n]
            lost = self.stepping.lost(i)
            if self._gate.owners.get(n) is not None and not lost and self._cmd_subs[i].publisher_count() <= 1:
                continue  # its owner, alone: no intruder (a publisher whose QoS does not match cannot command)
            self._gate.check(self._graph, n, lost)
        self._say_gate()

    def _say_gate(self) -> None:
        for note in self._gate.notes:
            self.get_logger().info(note)
        for robot, who, text in self._gate.reports:
            self.get_logger().warning(text)
            self._pub_diag.publish(DiagnosticArray(status=[diagnostics.status("afford/intruder", diagnostics.WARN, text,
                                                                              robot=robot, node=who)]))  # fmt: skip
        self._gate.notes, self._gate.reports = [], []

    def _on_capability(self, name: str, msg: Float32) -> None:
        try:
            claimed = messages.read_capability(msg)
        except messages.MessageError as exc:
            self._warn.drop(topics.CAPABILITY.path(name), str(exc))
            return
        truth = self._capabilities[name]
        if np.float32(claimed) == np.float32(truth) or self._claims.get(name) == claimed:
            return
        self._claims[name] = claimed
        text = f"{name} publishes capability {claimed:.4g}, but the scenario gives it {truth:.4g}; scored with {truth:.4g}"
        self.get_logger().warning(text)
        status = diagnostics.status("afford/capability", diagnostics.WARN, text, robot=name, published=claimed, scenario=truth)
        self._pub_diag.publish(DiagnosticArray(status=[status]))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        if self.stepping.episode < 0:
            return
        for robot, tick, text in diagnostics.policy_failures(msg):
            self.get_logger().warning(f"{robot} fell back at tick {tick}: {text}")
            self.stepping.fell_back(robot, tick, text)

    # ------------------------------------------------------------------ episodes

    def _finish_episode(self) -> None:
        self._tick_timer.cancel()
        self._say_robot_events()
        s = self.stepping
        result = s.result()
        self.results.append(result)
        self._pub_diag.publish(diagnostics.episode_summary(result, s.episode))
        if self._result_file:
            with open(self._result_file, "w") as f:
                json.dump(summarize(self.results), f, indent=2)
        self.get_logger().info(
            f"episode {s.episode} done: {result['targets_completed']}/{result['targets_total']} targets in {result['steps']} steps"
        )
        if s.episode + 1 < len(self._scenarios):
            self._start_episode()
        else:
            self.finished = True


def main(args=None) -> int:
    def done(node: SimNode) -> bool:
        return node.error is not None or (node.finished and node.get_parameter("exit_when_done").value)

    return ros_io.run_node("sim_node", SimNode, done, args=args)


if __name__ == "__main__":
    sys.exit(main())
