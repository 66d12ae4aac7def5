"""The simulator node: publishes the world, collects commands, steps, scores.

Lockstep (default): publish tick t (/clock, /world/targets, every /<r>/pose), wait until
every live robot's cmd_vel stamped t has arrived or `deadline_s` has passed (a missing
command counts as "stay" and a missed deadline), step, repeat. A robot that misses
`max_missed` deadlines in a row is no longer waited for until it sends a command again,
so a robot that dies costs a few deadlines, not one per tick. Realtime: step at
`rate_hz` with whatever command arrived since the last tick.

The world is the batched ContinuousWorld (or GridWorld for grid scenarios, whose map is
published latched on /world/map before the first tick) with batch 1, scored with the scenario's own
capabilities (never what robots claim). Each episode ends with a summary on /diagnostics
and, when `result_file` is set, the result JSON of all episodes so far.
"""

from __future__ import annotations

import json
import sys
import time

import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from . import ros_io
from .episode import EpisodeResult, summarize
from .errors import AffordError
from .markers import world_markers
from .scenario import load
from .world import make_world

STEPPING_MODES = ("lockstep", "realtime")


class SimNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sim", **kwargs)
        p = self._declare_parameters()
        self._scenarios = [load(path) for path in p["scenario_files"]]
        self._mode = p["stepping"]
        if self._mode not in STEPPING_MODES:
            raise AffordError(f"parameter stepping: expected one of {STEPPING_MODES}, got {self._mode!r}")
        self._deadline_s, self._rate_hz = p["deadline_s"], p["rate_hz"]
        self._max_missed, self._start_timeout_s = p["max_missed"], p["start_timeout_s"]
        self._result_file, self._markers_on = p["result_file"], p["markers"]
        self._await_subscribers = set(p["await_subscribers"])
        self.finished = False
        self.results: list[dict] = []

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._steady = steady
        self._pub_clock = self.create_publisher(ClockMsg, "/clock", ros_io.QOS_CLOCK)
        self._pub_targets = self.create_publisher(PointCloud2, "/world/targets", ros_io.QOS_TARGETS)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", ros_io.QOS_DIAGNOSTICS)
        self._pub_markers = self.create_publisher(MarkerArray, "/viz/markers", ros_io.QOS_MARKERS)
        self._warn = ros_io.RateLimitedWarnings(self.get_logger())
        names = self._scenarios[0].robot_names
        if any(s.robot_names != names for s in self._scenarios):
            raise AffordError("every scenario of a run must have the same robot names")
        self._names = names
        self._publish_map()
        self._pub_pose = [self.create_publisher(PoseStamped, f"/{n}/pose", ros_io.QOS_POSE) for n in names]
        for i, n in enumerate(names):
            self.create_subscription(
                TwistStamped, f"/{n}/cmd_vel", lambda msg, i=i: self._on_command(i, msg), ros_io.QOS_CMD
            )
        self._episode = -1
        self._waiting_since = time.monotonic()
        self._start_timer = self.create_timer(0.05, self._check_team_ready, clock=steady)
        self._deadline_timer = None
        self._rate_timer = None

    def _declare_parameters(self) -> dict:
        def declare(name, default, text):
            return ros_io.declare(self, name, default, text)

        files = declare("scenario_files", [""], "scenario JSON files, one per episode")
        single = declare("scenario_file", "", "one scenario JSON file (played `episodes` times)")
        episodes = declare("episodes", 1, "episodes to play when scenario_file is given")
        values = {
            "stepping": declare("stepping", "lockstep", "lockstep or realtime"),
            "deadline_s": declare("deadline_s", 1.0, "lockstep: wall seconds to wait for commands"),
            "rate_hz": declare("rate_hz", 10.0, "realtime: ticks per wall second"),
            "max_missed": declare("max_missed", 3, "deadlines missed in a row before a robot is not awaited"),
            "start_timeout_s": declare("start_timeout_s", 60.0, "wait this long for the team before starting"),
            "result_file": declare("result_file", "", "write the result JSON here after each episode"),
            "markers": declare("markers", True, "publish /viz/markers"),
            "exit_when_done": declare("exit_when_done", True, "shut down after the last episode"),
            "await_subscribers": [
                n for n in declare("await_subscribers", [""], "nodes (a recorder) to subscribe to the world first") if n
            ],
        }
        files = [f for f in files if f]
        if single:
            files += [single] * max(1, int(episodes))
        if not files:
            raise AffordError("set parameter scenario_file (or scenario_files) to a scenario JSON file")
        values["scenario_files"] = files
        return values

    def _publish_map(self) -> None:
        """Grid runs: one map for every episode, on /world/map (latched) from the start."""
        worlds = {s.world for s in self._scenarios}
        if len(worlds) > 1:
            raise AffordError("every scenario of a run must be of one world (continuous or grid)")
        if worlds != {"grid"}:
            return
        from .grid_ros import MAP_TOPIC, QOS_MAP, map_to_msg
        from nav_msgs.msg import OccupancyGrid

        grid = self._scenarios[0].grid_map
        if any(not grid.same_as(s.grid_map) for s in self._scenarios[1:]):
            raise AffordError("every grid scenario of a run must have the same map")
        self._pub_map = self.create_publisher(OccupancyGrid, MAP_TOPIC, QOS_MAP)
        self._pub_map.publish(map_to_msg(grid))

    # ------------------------------------------------------------------ start

    def _team_ready(self) -> bool:
        """Every robot sends commands and has subscribed to every teammate's topics."""
        names = set(self._names)
        for n in self._names:
            if self.count_publishers(f"/{n}/cmd_vel") == 0:
                return False
            for topic in (f"/{n}/pose", f"/{n}/capability"):
                subs = {i.node_namespace.strip("/") for i in self.get_subscriptions_info_by_topic(topic)}
                if not (names - {n}) <= subs:
                    return False
        # Nodes named in await_subscribers (`afford team --record`'s recorder) must see tick 0.
        awaited = ("/clock", "/world/targets", *(f"/{n}/pose" for n in self._names)) if self._await_subscribers else ()
        for topic in awaited:
            subs = {i.node_name for i in self.get_subscriptions_info_by_topic(topic)}
            if not self._await_subscribers <= subs:
                return False
        return True

    def _check_team_ready(self) -> None:
        waited = time.monotonic() - self._waiting_since
        if not self._team_ready():
            if waited < self._start_timeout_s:
                return
            self.get_logger().warning(f"team incomplete after {waited:.0f} s; starting with whoever is there")
        self._start_timer.cancel()
        self._start_episode()

    def _start_episode(self) -> None:
        self._episode += 1
        self._scenario = self._scenarios[self._episode]
        self._world = make_world([self._scenario])
        n = len(self._names)
        self._commands = torch.zeros(1, n, 2)
        self._answered = [False] * n
        self._awaited = [True] * n
        self._missed = [0] * n  # in a row
        self._missed_total = [0] * n
        self._started = time.perf_counter()
        self.get_logger().info(f"episode {self._episode}: {n} robots, {len(self._scenario.targets)} targets")
        if self._mode == "lockstep":
            self._deadline_timer = self._deadline_timer or self.create_timer(
                self._deadline_s, self._on_deadline, clock=self._steady
            )
        else:
            self._rate_timer = self._rate_timer or self.create_timer(
                1.0 / self._rate_hz, self._on_rate, clock=self._steady
            )
        self._publish_tick()

    # ------------------------------------------------------------------ ticks

    def _publish_tick(self) -> None:
        w = self._world
        tick = int(w.t[0])
        stamp = ros_io.tick_stamp(tick)
        self._pub_clock.publish(ClockMsg(clock=stamp))
        self._pub_targets.publish(
            ros_io.targets_to_cloud(tick, w.target_positions[0], w.requirements[0], w.visited[0], w.visited_by[0])
        )
        for i, (x, y) in enumerate(w.positions[0].tolist()):
            self._pub_pose[i].publish(ros_io.make_pose(tick, x, y))
        if self._markers_on:
            self._pub_markers.publish(world_markers(w, self._names, stamp))
        if self._mode == "lockstep":
            n = len(self._names)
            self._awaited = [self._missed[i] < self._max_missed for i in range(n)]
            self._answered = [False] * n
            self._commands.zero_()
            self._deadline_timer.reset()
            self._maybe_step()

    def _on_command(self, i: int, msg: TwistStamped) -> None:
        try:
            tick, vx, vy = ros_io.read_command(msg)
        except ros_io.MessageError as exc:
            self._warn.drop(f"/{self._names[i]}/cmd_vel", str(exc))
            return
        if self._episode < 0 or self.finished or bool(self._world.done[0]):
            return
        if self._mode == "lockstep" and (tick != int(self._world.t[0]) or self._answered[i]):
            return  # a late answer to an earlier tick, or a second answer
        if self._missed[i] >= self._max_missed:
            self.get_logger().info(f"{self._names[i]} answers again")
        self._missed[i] = 0
        self._commands[0, i, 0], self._commands[0, i, 1] = vx, vy
        self._answered[i] = True
        if self._mode == "lockstep":
            self._maybe_step()

    def _maybe_step(self) -> None:
        if all(got or not wait for got, wait in zip(self._answered, self._awaited)):
            self._deadline_timer.cancel()
            self._advance()

    def _on_deadline(self) -> None:
        self._deadline_timer.cancel()
        if self.finished or bool(self._world.done[0]):
            return
        for i, (got, wait) in enumerate(zip(self._answered, self._awaited)):
            if wait and not got:
                self._missed[i] += 1
                self._missed_total[i] += 1
                if self._missed[i] == self._max_missed:
                    self.get_logger().warning(
                        f"{self._names[i]} missed {self._max_missed} deadlines in a row; not waiting for it"
                    )
        self._advance()

    def _on_rate(self) -> None:
        if self.finished or self._episode < 0 or bool(self._world.done[0]):
            return
        for i, got in enumerate(self._answered):
            if not got:
                self._missed_total[i] += 1
        self._advance()
        self._answered = [False] * len(self._names)
        self._commands.zero_()

    def _advance(self) -> None:
        self._world.step(self._commands.clone())
        if bool(self._world.done[0]):
            self._publish_tick()  # the final state, for viewers and recorders
            self._finish_episode()
        else:
            self._publish_tick()

    # ------------------------------------------------------------------ episodes

    def _finish_episode(self) -> None:
        if self._deadline_timer is not None:
            self._deadline_timer.cancel()
        result = EpisodeResult.from_world(
            self._world,
            self._scenario,
            missed_deadlines=dict(zip(self._names, self._missed_total)),
            wall_time_s=time.perf_counter() - self._started,
        ).to_dict()
        self.results.append(result)
        self._publish_summary(result)
        if self._result_file:
            with open(self._result_file, "w") as f:
                json.dump(summarize(self.results), f, indent=2)
        self.get_logger().info(
            f"episode {self._episode} done: {result['targets_completed']}/{result['targets_total']} targets"
            f" in {result['steps']} steps"
        )
        if self._episode + 1 < len(self._scenarios):
            self._start_episode()
        else:
            self.finished = True
            if self._rate_timer is not None:
                self._rate_timer.cancel()

    def _publish_summary(self, result: dict) -> None:
        values = {
            "episode": self._episode,
            "targets_completed": result["targets_completed"],
            "targets_total": result["targets_total"],
            "steps": result["steps"],
            "makespan": result["makespan"],
            "wall_time_s": round(result["wall_time_s"], 6),
            "visits": json.dumps(result["visits"]),
        }
        values.update({f"credit/{n}": c for n, c in result["credit"].items()})
        values.update({f"missed_deadlines/{n}": c for n, c in result["missed_deadlines"].items()})
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if result["targets_completed"] == result["targets_total"] else DiagnosticStatus.WARN,
            name="afford/episode",
            message=f"{result['targets_completed']}/{result['targets_total']} targets in {result['steps']} steps",
            hardware_id="sim",
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = ros_io.tick_stamp(result["steps"])
        self._pub_diag.publish(msg)


def main(args=None) -> int:
    def done(node: SimNode) -> bool:
        return node.finished and node.get_parameter("exit_when_done").value

    return ros_io.run_node("sim_node", SimNode, done, args=args)


if __name__ == "__main__":
    sys.exit(main())
