"""The simulator node: publishes the world, collects commands, steps, scores.

Lockstep (default): publish tick t (/clock, /world/targets, every /<r>/pose), wait until
every live robot's cmd_vel stamped t has arrived or `deadline_s` has passed (a missing
command counts as "stay" and a missed deadline), step, repeat. A robot that misses
`max_missed` deadlines in a row is no longer waited for until it sends a command again,
so a robot that dies costs a few deadlines, not one per tick; with nobody left to wait
for, ticks follow each other as fast as the node spins. Realtime: step at `rate_hz` with
whatever command arrived since the last tick.

The world is the batched World with batch 1, of the scenarios' kind (world_kinds; a kind
with a description, the grid's map, has it published latched before the first tick),
scored with the scenario's own capabilities, never what robots claim: a robot whose
published capability differs from the scenario's is reported in the log and on
/diagnostics (status `afford/capability`). Each episode ends with a summary on
/diagnostics and, when `result_file` is set, the result JSON of all episodes so far.

Before tick 0 the simulator waits up to `start_timeout_s` for the whole team, logging whom
it waits for; then it starts with whoever is there. A robot is there when the contract's
minimum holds: a node publishes its cmd_vel and subscribes to its own pose and to
/world/targets. A robot node that listens to teammates (subscribes to any teammate's pose
or capability) must listen to all of them first, so that it knows the whole team at
tick 0 (what makes a lockstep episode deterministic); one that needs no teammates, like a
greedy robot written from the contract alone, is waited for beyond the minimum only
LISTEN_GRACE_S (a robot node that has not looked for its teammates yet hears none
either). Nodes named in `await_subscribers` (a recorder, a user's node, the launcher's
tick watch) must subscribe to /clock, /world/targets and every pose first; if one never
does, the simulator stops with an error instead of starting without it.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32
from visualization_msgs.msg import MarkerArray

from . import links, messages, ros_io, topics
from .episode import EpisodeResult, summarize
from .errors import AffordError
from .links import Links
from .markers import world_markers
from .scenario import load
from .sender_subscription import SenderSubscription
from .world import make_world
from .world_kinds import kind_of

STEPPING_MODES = ("lockstep", "realtime")
COMMANDERS_PERIOD_S, COMMANDERS_SLICES = 1.0, 10  # each robot's cmd_vel publishers checked once a period
LISTEN_GRACE_S = 1.0  # how long a robot node that hears no teammate may take to start hearing them
_HEARS_NONE = "-"
WAIT_REPORT_S = 5.0  # how often to log whom the start still waits for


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
        self._late = set(p["late_robots"])
        self._radio = Links(p["link_drop"], p["link_delay_ticks"], p["link_seed"], "sim")
        self._unsaid: list[tuple] = []  # robot events (tick, robot, what) to log and publish
        self.finished = False
        self.error: str | None = None  # why the run stopped early (the node then exits with it)
        self.results: list[dict] = []

        names = self._scenarios[0].robot_names
        if any(s.robot_names != names for s in self._scenarios):
            raise AffordError("every scenario of a run must have the same robot names")
        try:
            self._kind = kind_of(self._scenarios)
            description = self._kind.description(self._scenarios)
        except ValueError as exc:
            raise AffordError(f"the scenarios of one run must share one world: {exc}") from None
        self._names = names
        self._index = {n: i for i, n in enumerate(names)}
        self._capabilities = {r.name: r.capability for r in self._scenarios[0].robots}
        self._claims: dict[str, float] = {}

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        pub = self._publisher
        self._pub_clock = pub(ClockMsg, topics.CLOCK)
        self._pub_targets = pub(PointCloud2, topics.TARGETS)
        self._pub_diag = pub(DiagnosticArray, topics.DIAGNOSTICS)
        self._pub_markers = pub(MarkerArray, topics.MARKERS)
        self._warn = ros_io.RateLimitedWarnings(self.get_logger())
        if description is not None:
            entry = topics.find(self._kind.description_topic)
            self._pub_description = pub(messages.message_class(entry.type), entry)
            self._pub_description.publish(description)
        self._pub_pose = [pub(PoseStamped, topics.pose_topic(p["pose_reliability"]), n) for n in names]
        # Commands are read with their sender's GID: a robot is commanded only by the
        # publisher its node owns (_commander); node names are not authentication (docs/faults.md).
        self._owners: dict[str, bytes] = {}  # robot -> GID of its cmd_vel publisher
        self._ignored: dict[str, int] = {n: 0 for n in names}  # commands from anyone else
        self._intruders: set[tuple[str, str, str]] = set()
        self._refused: dict[bytes, float] = {}  # sender -> when it was last refused
        self._participants_of_topic: dict[str, set[bytes]] = {}
        self._quiet_since: float | None = None  # since when only robots hearing no teammate are missing
        self._missed = [0] * len(names)  # ticks in a row without a command, per robot
        self._cmd_subs = [
            SenderSubscription(
                self, TwistStamped, topics.CMD_VEL.path(n), ros_io.reader_qos(topics.CMD_VEL),
                lambda data, gid, i=i: self._on_command(i, data, gid), raw=True,
            )  # fmt: skip
            for i, n in enumerate(names)
        ]
        for n in names:
            self.create_subscription(
                Float32, topics.CAPABILITY.path(n), lambda msg, n=n: self._on_capability(n, msg),
                ros_io.reader_qos(topics.CAPABILITY),
            )  # fmt: skip
        self._episode = -1
        self._waiting_since = time.monotonic()
        self._last_wait_report = self._waiting_since
        self._start_timer = self.create_timer(0.05, self._check_team_ready, clock=self._steady)
        # Every robot's cmd_vel publishers are checked once a second, a tenth of them every
        # 0.1 s: all of them in one callback was a burst in one tick every second, where a
        # 100-robot realtime team has little room (docs/scale.md).
        self._checking = 0  # the tenth of the robots checked next
        self.create_timer(COMMANDERS_PERIOD_S / COMMANDERS_SLICES, self._check_commanders, clock=self._steady)
        self._deadline_timer = None
        self._rate_timer = None
        # Lockstep with nobody to wait for: the next tick comes from this timer, so ticks
        # follow one another through the executor (no recursion, commands still heard).
        self._step_soon = self.create_timer(0.0, self._on_step_soon, clock=self._steady, autostart=False)
        self._releasing = False

    def destroy_node(self) -> None:
        for sub in self._cmd_subs:
            sub.destroy()
        super().destroy_node()

    def _publisher(self, msg_type, topic: topics.Topic, robot: str | None = None):
        return self.create_publisher(msg_type, topic.path(robot), ros_io.writer_qos(topic))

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
            "late_robots": [n for n in declare("late_robots", [""], "robots that join later: not waited for at the start") if n],
        }
        values["pose_reliability"] = declare("pose_reliability", "reliable", "poses: reliable or best_effort")
        if values["pose_reliability"] not in topics.RELIABILITY:
            raise AffordError(f"parameter pose_reliability: expected reliable or best_effort, got {values['pose_reliability']!r}")
        for name, (default, text) in links.PARAMETERS.items():
            values[name] = declare(name, default, text)
            wrong = links.problem(name, values[name])
            if wrong:
                raise AffordError(f"parameter {name}: {wrong}, got {values[name]!r}")
        files = [f for f in files if f]
        if single:
            files += [single] * max(1, int(episodes))
        if not files:
            raise AffordError("set parameter scenario_file (or scenario_files) to a scenario JSON file")
        values["scenario_files"] = files
        return values

    # ------------------------------------------------------------------ start

    @staticmethod
    def _nodes(infos) -> set[tuple[str, str]]:
        """(name, namespace) of endpoints' nodes, leaving out those whose node is not known
        yet (an endpoint can be discovered before its node's name, "_NODE_NAME_UNKNOWN_")."""
        return {(i.node_name, i.node_namespace) for i in infos if i.node_namespace.startswith("/")}

    def _subscribers(self, topic: str) -> set[tuple[str, str]]:
        return self._nodes(self.get_subscriptions_info_by_topic(topic))

    def _missing(self) -> tuple[list[str], list[str]]:
        """What the start still waits for: (robots, awaited nodes), each with the reason.
        About 3 graph queries per robot, so that a team of 100 checks cheaply."""
        robots, nodes, quiet = [], [], []
        hear_targets = self._subscribers(topics.TARGETS.path())
        self._participants_of_topic = {}  # this check's cache (_participants)
        for n in self._names:
            if n in self._late:
                continue
            infos = self.get_publishers_info_by_topic(topics.CMD_VEL.path(n))
            commanders = self._nodes(infos)
            if not commanders:
                robots.append(f"{n} (no cmd_vel publisher)")
                continue
            process_of = {(i.node_name, i.node_namespace): _participant(i.endpoint_gid) for i in infos}
            hear_pose = self._subscribers(topics.POSE.path(n))

            def hears(node, topic, subscribers, process_of=process_of):  # through its node or its process's team hub
                return node in subscribers or process_of.get(node) in self._participants(topic)

            ready = {
                c for c in commanders
                if hears(c, topics.POSE.path(n), hear_pose) and hears(c, topics.TARGETS.path(), hear_targets)
            }  # fmt: skip
            if not ready:
                robots.append(f"{n} (its node does not subscribe to {topics.POSE.path(n)} and {topics.TARGETS.path()} yet)")
                continue
            processes = {process_of[c] for c in ready}
            lacking = self._teammates_unheard(n, ready, processes)
            if lacking is _HEARS_NONE:
                quiet.append(n)
            elif lacking:
                robots.append(f"{n} (listens to teammates, not yet to {lacking})")
        # A node that hears no teammate may need none (a robot from the contract alone), or
        # not have looked yet (its graph refresh comes every 0.2 s): give it LISTEN_GRACE_S
        # once all else is there, then take it as one that needs none.
        if quiet and not robots:
            self._quiet_since = self._quiet_since or time.monotonic()
            if time.monotonic() - self._quiet_since < LISTEN_GRACE_S:
                robots += [f"{n} (hears no teammate yet)" for n in quiet]
        else:
            self._quiet_since = None
        if self._await_subscribers:
            world = (topics.CLOCK.path(), topics.TARGETS.path(), *(topics.POSE.path(n) for n in self._names))
            for topic in world:
                subs = {i.node_name for i in self.get_subscriptions_info_by_topic(topic)}
                for node in sorted(self._await_subscribers - subs):
                    nodes.append(f"node {node} (not subscribed to {topic})")
                if nodes:
                    break
        return robots, nodes

    def _commander(self, n: str, infos=None, sender: bytes | None = None) -> bytes | None:
        """GID of the publisher that commands robot n (None while undecided). First: the
        publisher of its cmd_vel whose node lives in the robot's namespace (else the only
        publisher). It keeps the robot while it answers; once the robot is lost (it
        stopped answering: killed, restarting), a publisher in the robot's namespace that
        speaks takes over (the restarted node), and any publisher once the owner has left
        the graph."""
        owner = self._owners.get(n)
        i = self._index[n]
        if owner is not None and self._missed[i] < self._max_missed:
            return owner
        infos = self.get_publishers_info_by_topic(topics.CMD_VEL.path(n)) if infos is None else infos
        known = {bytes(e.endpoint_gid[:16]): e.node_namespace for e in infos}
        own = [g for g, ns in known.items() if ns == f"/{n}"]
        # "the only publisher" only once every publisher's node is known (an endpoint can be
        # discovered before its node: "_NODE_NAMESPACE_UNKNOWN_")
        alone = len(known) == 1 and all(ns.startswith("/") for ns in known.values())
        if owner is None:
            chosen = own[0] if len(own) == 1 else next(iter(known)) if alone else None
        elif sender is not None and sender != owner and (sender in own or (owner not in known and alone)):
            chosen = sender
        else:
            chosen = owner
        if chosen is not None and chosen != owner:
            if owner is not None:
                self.get_logger().info(f"{n}: taking its commands from a new publisher in {known.get(chosen, '?')} (its node restarted?)")
            self._owners[n] = chosen
            self._intruders = {x for x in self._intruders if x[0] != n}  # a new owner: report the others again
        return chosen

    def _may_take_over(self, n: str, sender: bytes) -> bool:
        """A command not from robot n's owner: does its sender now own n? (A graph query,
        so a flood from one sender asks at most every half second.)"""
        now = time.monotonic()
        if now - self._refused.get(sender, -1.0) < 0.5 and n in self._owners:
            return False
        if self._commander(n, sender=sender) == sender:
            return True
        self._refused[sender] = now
        self._report_intruders(n)
        return False

    def _check_commanders(self) -> None:
        if self._episode < 0:
            return  # the team is still coming up
        k, self._checking = self._checking, (self._checking + 1) % COMMANDERS_SLICES
        for n in self._names[k::COMMANDERS_SLICES]:
            self._report_intruders(n)

    def _report_intruders(self, n: str) -> None:
        """Report, once each, every publisher of robot n's cmd_vel other than its own
        (afford/intruder on /diagnostics): its commands are ignored."""
        topic = topics.CMD_VEL.path(n)
        i = self._index[n]
        if self._owners.get(n) is not None and self._missed[i] < self._max_missed and self._cmd_subs[i].publisher_count() <= 1:
            return  # its owner, alone: no intruder (this runs for every robot each second; a publisher
            # whose QoS does not match cannot command, and is looked for once it matches)
        infos = self.get_publishers_info_by_topic(topic)
        owner = self._commander(n, infos)
        if owner is None:
            return
        node_of = {bytes(i.endpoint_gid[:16]): f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos}
        for gid, who in node_of.items():
            if gid == owner or not who.startswith("/") or (n, who, gid.hex()) in self._intruders:
                continue  # (who: "_NODE_NAME_UNKNOWN_/..." until its node is discovered)
            self._intruders.add((n, who, gid.hex()))
            text = (
                f"{who} publishes on {topics.CMD_VEL.path(n)}, which {n}'s node {node_of.get(owner, '(gone)')} commands:"
                " its commands are ignored"
            )
            self.get_logger().warning(text)
            status = DiagnosticStatus(
                level=DiagnosticStatus.WARN, name="afford/intruder", message=text, hardware_id="sim",
                values=[KeyValue(key="robot", value=n), KeyValue(key="node", value=who)],
            )  # fmt: skip
            self._pub_diag.publish(DiagnosticArray(status=[status]))

    def _teammates_unheard(self, robot: str, its_nodes: set[tuple[str, str]], processes: set[bytes]) -> str | None:
        """A teammate topic the robot does not hear although it hears some (None: it hears
        them all or has none; _HEARS_NONE: it hears none of them). It hears a topic its
        node subscribes to, or the team hub of its process (its DDS participant: a
        container's shared subscriptions, team_hub)."""
        mates = {t.path(m) for m in self._names if m != robot and m not in self._late for t in (topics.POSE, topics.CAPABILITY)}
        heard = set()
        for name, namespace in its_nodes:
            try:
                subscribed = {t for t, _ in self.get_subscriber_names_and_types_by_node(name, namespace)}
            except (_rclpy.NodeNameNonExistentError, _rclpy.RCLError):  # not in the graph cache yet
                return "its own topics (not discovered yet)"
            heard |= subscribed & mates
        if not heard and mates:
            heard = {t for t in mates if processes & self._participants(t)}
        if not heard and mates:
            return _HEARS_NONE
        if heard != mates:
            return sorted(mates - heard)[0]
        return None

    def _participants(self, topic: str) -> set[bytes]:
        """DDS participants (processes) whose team hub subscribes to `topic`, once per check."""
        if topic not in self._participants_of_topic:
            self._participants_of_topic[topic] = {
                _participant(i.endpoint_gid) for i in self.get_subscriptions_info_by_topic(topic)
                if i.node_namespace == topics.HUB_NAMESPACE and i.node_name.startswith(topics.HUB_PREFIX)
            }  # fmt: skip
        return self._participants_of_topic[topic]

    def _check_team_ready(self) -> None:
        now = time.monotonic()
        robots, nodes = self._missing()
        if robots or nodes:
            waited = now - self._waiting_since
            if waited < self._start_timeout_s:
                if now - self._last_wait_report >= WAIT_REPORT_S:
                    self._last_wait_report = now
                    self.get_logger().info(f"waiting {waited:.0f} s for: {', '.join(robots + nodes)}")
                return
            self._start_timer.cancel()
            if nodes:
                self.error = f"{', '.join(nodes)}: still missing after start_timeout_s = {self._start_timeout_s:g} s; not starting"
                return
            self.get_logger().warning(
                f"team incomplete after {waited:.0f} s ({', '.join(robots)}); starting with whoever is there"
            )
        self._start_timer.cancel()
        self._start_episode()

    def _start_episode(self) -> None:
        self._episode += 1
        self._radio.reset()
        self._scenario = self._scenarios[self._episode]
        self._world = make_world([self._scenario])
        n = len(self._names)
        # a tick's commands, in numpy: a torch element write costs 10 us, 200 a tick at 100
        # robots (a tenth of the simulator)
        self._commands = np.zeros((1, n, 2), dtype=np.float32)
        self._answered = [False] * n
        self._awaited = [True] * n
        # in a row; a robot that joins later is not awaited until it answers
        late = self._episode == 0 and self._late
        self._ignored = dict.fromkeys(self._names, 0)
        self._missed = [self._max_missed if late and name in self._late else 0 for name in self._names]
        self._missed_total = [0] * n
        self._missed_at: dict[int, int] = {}  # tick -> robots that gave no command for it
        self._events: list[list] = []  # [tick, robot, "lost" | "back"]
        self._started = time.perf_counter()
        self._started_monotonic = time.monotonic()
        self._sent_at: dict[int, float] = {}  # tick -> when it was published (perf_counter)
        self._latencies: list[float] = []
        self._deliveries = 0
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
        stamp = messages.tick_stamp(tick)
        self._sent_at[tick] = time.perf_counter()
        self._sent_at.pop(tick - 64, None)
        self._pub_clock.publish(ClockMsg(clock=stamp))
        self._pub_targets.publish(
            messages.targets_to_cloud(tick, w.target_positions[0], w.requirements[0], w.visited[0], w.visited_by[0])
        )
        for i, (x, y) in enumerate(w.positions[0].tolist()):
            self._pub_pose[i].publish(messages.pose_cdr(tick, x, y))  # (serialized here: 16 us less each)
        viewers = self._pub_markers.get_subscription_count() if self._markers_on else 0
        if viewers:  # 16 ms a tick at 50 robots: only for someone who looks
            self._pub_markers.publish(world_markers(w, self._names, stamp))
        self._deliveries += viewers + sum(p.get_subscription_count() for p in (self._pub_clock, self._pub_targets, *self._pub_pose))
        if self._mode == "lockstep" and not bool(w.done[0]):
            n = len(self._names)
            first = tick >= self._radio.delay_ticks  # no answer can have come through the delay yet
            self._awaited = [first and self._missed[i] < self._max_missed for i in range(n)]
            self._answered = [False] * n
            self._commands.fill(0.0)
            if any(self._awaited):
                self._deadline_timer.reset()
            else:
                self._step_soon.reset()
        self._releasing = True  # commands held by the injected delay whose tick has come
        self._radio.release(tick)
        self._releasing = False
        self._say_robot_events()  # those of the tick before, once this tick is out (a log line is 0.4 ms)

    def _on_command(self, i: int, data: bytes, sender: bytes) -> None:
        name = self._names[i]
        if self._episode < 0 or self.finished or bool(self._world.done[0]):
            return
        self._deliveries += 1
        if sender != self._owners.get(name) and not self._may_take_over(name, sender):
            self._ignored[name] += 1
            return
        topic = topics.CMD_VEL.path(name)
        try:
            tick, vx, vy = ros_io.read_raw_command(data)
        except messages.MessageError as exc:
            self._warn.drop(topic, str(exc))
            return
        if self._radio.active:
            self._radio[topic].send(tick, lambda: self._take_command(i, tick, vx, vy), int(self._world.t[0]))
        else:
            self._take_command(i, tick, vx, vy)

    def _take_command(self, i: int, tick: int, vx: float, vy: float) -> None:
        if self.finished or bool(self._world.done[0]):
            return
        # Lockstep over an injected delay of K ticks: the answer at tick t is the one to
        # tick t - K, which the link hands on at t (so commands act K ticks late, as in realtime).
        if self._mode == "lockstep" and (tick != int(self._world.t[0]) - self._radio.delay_ticks or self._answered[i]):
            return  # a late answer to an earlier tick, or a second answer
        if tick in self._sent_at:
            self._latencies.append(time.perf_counter() - self._sent_at[tick])
        if self._missed[i] >= self._max_missed:
            self._robot_event(i, "joined" if self._names[i] in self._late and not self._has_events(i) else "back")
        self._missed[i] = 0
        self._commands[0, i] = vx, vy
        self._answered[i] = True
        if self._mode == "lockstep" and all(got or not wait for got, wait in zip(self._answered, self._awaited)):
            self._deadline_timer.cancel()
            if self._releasing:
                self._step_soon.reset()  # not from inside _publish_tick: no recursion, tick after tick
            else:
                self._advance()

    def _has_events(self, i: int) -> bool:
        return any(e[1] == self._names[i] for e in self._events)

    def _missed_one(self, i: int) -> None:
        """Robot i gave no command for this tick; after max_missed in a row it is lost."""
        self._missed[i] += 1
        self._missed_total[i] += 1
        tick = int(self._world.t[0])
        self._missed_at[tick] = self._missed_at.get(tick, 0) + 1
        if self._missed[i] == self._max_missed:
            self._robot_event(i, "lost")

    def _robot_event(self, i: int, what: str) -> None:
        """A robot lost (max_missed ticks without a command in a row), back, or joined (a
        late robot's first answer): kept for the result (robot_events), then logged and said
        on /diagnostics (status `afford/robot`) with the others of its tick (_say_robot_events)."""
        tick, name = int(self._world.t[0]), self._names[i]
        self._events.append([tick, name, what])
        self._unsaid.append((tick, name, what))

    def _say_robot_events(self) -> None:
        """The robot events not said yet: one log line for each kind and tick, one
        DiagnosticArray with a status for each robot. (Under load a 100-robot team loses and
        gets back dozens of robots a tick; a log call each was a tenth of the simulator.)"""
        if not self._unsaid:
            return
        unsaid, self._unsaid = self._unsaid, []
        statuses, lines = [], {}
        for tick, name, what in unsaid:
            lines.setdefault((tick, what), []).append(name)
            statuses.append(DiagnosticStatus(
                level=DiagnosticStatus.WARN if what == "lost" else DiagnosticStatus.OK, name="afford/robot",
                message=self._event_text([name], what, tick), hardware_id="sim",
                values=[KeyValue(key="robot", value=name), KeyValue(key="event", value=what),
                        KeyValue(key="tick", value=str(tick))],
            ))  # fmt: skip
        for (tick, what), names in lines.items():
            text = self._event_text(names, what, tick)
            if what == "lost":  # (two call sites: rclpy's logger takes one severity per call site)
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
        self._pub_diag.publish(DiagnosticArray(status=statuses))

    def _event_text(self, names: list[str], what: str, tick: int) -> str:
        one = len(names) == 1
        if what == "lost":
            return (f"{', '.join(names)} lost at tick {tick}: no command for {self._max_missed} ticks in a row;"
                    f" not waiting for {'it' if one else 'them'}")  # fmt: skip
        again = " again" if what == "back" else ""
        return f"{', '.join(names)} {what} at tick {tick}: {'it answers' if one else 'they answer'}{again}"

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
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN, name="afford/capability", message=text, hardware_id="sim",
            values=[KeyValue(key="robot", value=name), KeyValue(key="published", value=str(claimed)),
                    KeyValue(key="scenario", value=str(truth))],
        )  # fmt: skip
        self._pub_diag.publish(DiagnosticArray(status=[status]))

    def _on_step_soon(self) -> None:
        self._step_soon.cancel()
        if not self.finished and not bool(self._world.done[0]):
            self._advance()

    def _on_deadline(self) -> None:
        self._deadline_timer.cancel()
        if self.finished or bool(self._world.done[0]):
            return
        for i, (got, wait) in enumerate(zip(self._answered, self._awaited)):
            if wait and not got:
                self._missed_one(i)
        self._advance()

    def _on_rate(self) -> None:
        if self.finished or self._episode < 0 or bool(self._world.done[0]):
            return
        for i, got in enumerate(self._answered):
            if not got:
                self._missed_one(i)
        self._advance()

    def _advance(self) -> None:
        """Step once and publish the new tick (the final state too, for viewers and
        recorders); the next step waits for its commands (lockstep) or the rate timer."""
        self._world.step(torch.from_numpy(self._commands.copy()))
        if self._mode != "lockstep":  # before publishing: that releases commands an injected delay held
            self._answered = [False] * len(self._names)
            self._commands.fill(0.0)
        self._publish_tick()
        if bool(self._world.done[0]):
            self._finish_episode()

    # ------------------------------------------------------------------ episodes

    def _finish_episode(self) -> None:
        if self._deadline_timer is not None:
            self._deadline_timer.cancel()
        self._say_robot_events()
        result = EpisodeResult.from_world(
            self._world,
            self._scenario,
            missed_deadlines=dict(zip(self._names, self._missed_total)),
            missed_by_tick=[[t, c] for t, c in sorted(self._missed_at.items())],
            robot_events=list(self._events),
            ignored_commands={n: c for n, c in self._ignored.items() if c},
            wall_time_s=time.perf_counter() - self._started,
            latency_ms=_percentiles(self._latencies),
            messages_per_tick=round(self._deliveries / max(1, int(self._world.t[0])), 1),
            started_monotonic_s=self._started_monotonic,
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
            "robot_events": json.dumps(result["robot_events"]),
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
        msg.header.stamp = messages.tick_stamp(result["steps"])
        self._pub_diag.publish(msg)


def _percentiles(seconds: list[float]) -> dict:
    if not seconds:
        return {}
    p50, p99 = np.percentile(np.asarray(seconds) * 1e3, [50, 99]).tolist()
    return {"p50": round(p50, 3), "p99": round(p99, 3), "n": len(seconds)}


def _participant(gid) -> bytes:
    """The DDS participant of an endpoint: the GUID prefix, its GID's first 12 bytes (Fast
    DDS: one participant per process and context)."""
    return bytes(gid[:12])


def main(args=None) -> int:
    def done(node: SimNode) -> bool:
        return node.error is not None or (node.finished and node.get_parameter("exit_when_done").value)

    return ros_io.run_node("sim_node", SimNode, done, args=args)


if __name__ == "__main__":
    sys.exit(main())
