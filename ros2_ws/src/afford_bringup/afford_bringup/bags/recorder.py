"""The recorder: a ROS node that writes every topic it discovers (or the ones named) into a
rosbag2 bag (bags.format), with each topic's type, type hash and offered QoS.

Topics are found from the ROS graph every `DISCOVERY_PERIOD_S`; each is subscribed with
a QoS every publisher is compatible with (transient_local when all publishers are, so a
latched message published before the recorder joined is still recorded). Messages are
written as they arrive, as serialized CDR, stamped with their receive time. A team run
(`afford team --record`) also passes the contract's topics up front (sim_node.topics:
team_topics), so they are subscribed before the simulator publishes tick 0.

Run alone: `python -m afford_bringup.bags.recorder --out BAG [--topics ...]`; SIGINT or
SIGTERM closes the bag (journal.BagWriter.close: metadata.yaml and the indexed MCAP file).
What it has written is handed to the OS every FLUSH_PERIOD_S, so a SIGKILL loses at
most that much.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from fnmatch import fnmatchcase
from pathlib import Path

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile

from afford_bringup.launch.processes import cpu_seconds, die_with_parent, ros_environment, stop_group
from sim_node import ros_io, topics
from sim_node.errors import AffordError

from .format import TopicInfo, message_class
from .journal import BagWriter
from .qos import qos_from_dicts, qos_to_dict

DISCOVERY_PERIOD_S = 0.1
FLUSH_PERIOD_S = 1.0
READER_DEPTH = 100
HOLD_TIMEOUT_S = 30.0
MATCH_SETTLE_S = 0.5
LINGER_S = 0.3
SETTLE_QUIET_S = 0.5
SETTLE_MAX_S = 2.0
NODE_NAME = "recorder"
# Every node publishes these; recorded only when named with --topics.
NOISE_TOPICS = ("/rosout", "/parameter_events")


def known_topics(robot_names: list[str], world: str = "continuous") -> dict[str, tuple[str, QoSProfile]]:
    """The contract's topics of a team (sim_node.topics): name -> (type, writer QoS)."""
    return {name: (t.type, ros_io.writer_qos(t)) for name, t in topics.team_topics(robot_names, world).items()}


def exchange_topics(names: list[str]) -> dict[str, tuple[str, QoSProfile]]:
    """Topics some teams have, subscribed up front but not waited for: the exchanges of
    policies that talk (their robots create the publisher when they first plan)."""
    qos = ros_io.qos_profile(topics.EXCHANGE_QOS)
    return {name: (topics.EXCHANGE_TYPE, qos) for name in names}


def _reader_qos(writer_qos: QoSProfile) -> QoSProfile:
    return QoSProfile(
        history=writer_qos.history,
        depth=max(READER_DEPTH, writer_qos.depth),
        reliability=writer_qos.reliability,
        durability=writer_qos.durability,
    )


def _hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/"))


def _is_episode_summary(data: bytes) -> bool:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    return any(s.name == "afford/episode" for s in deserialize_message(data, DiagnosticArray).status)


class Recorder(Node):
    """`writer`: a BagWriter, or another sink with the same add_topic, update_qos, write
    and flush (bags.foxglove.FoxgloveSink serves the messages live instead)."""

    def __init__(
        self,
        writer: BagWriter,
        patterns: list[str] | None = None,
        known: dict[str, tuple[str, QoSProfile]] | None = None,
        status_file: str | None = None,
        node_name: str = NODE_NAME,
        optional: dict[str, tuple[str, QoSProfile]] | None = None,
        **kwargs,
    ):
        super().__init__(node_name, **kwargs)
        self.writer = writer
        self._patterns = list(patterns or [])
        self._status_file = Path(status_file) if status_file else None
        self._subs: dict[str, object] = {}
        self.diagnostics = 0
        self._warned: set[str] = set()
        self._known_depth = {name: qos.depth for name, (_, qos) in {**(optional or {}), **(known or {})}.items()}
        # /clock of a known team is subscribed last, once every other contract topic has a
        # matched publisher: the simulator awaits this node on /clock before tick 0, so no
        # robot's first answer is missed by a late match.
        self._held = {n: v for n, v in (known or {}).items() if n == "/clock" and self._wanted(n)}
        for name, (msg_type, qos) in (known or {}).items():
            if self._wanted(name) and name not in self._held:
                self._subscribe(name, msg_type, _reader_qos(qos), [qos_to_dict(qos)])
        self._awaited = list(self._subs)  # what must have a publisher before /clock
        for name, (msg_type, qos) in (optional or {}).items():
            if self._wanted(name) and name not in self._subs:
                self._subscribe(name, msg_type, _reader_qos(qos), [qos_to_dict(qos)])
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._held_since = time.monotonic()
        self._matched_at = None
        if self._held:
            self._match_timer = self.create_timer(0.02, self._release_held, clock=steady)
        self.create_timer(DISCOVERY_PERIOD_S, self.discover, clock=steady)
        self.create_timer(FLUSH_PERIOD_S, self.writer.flush, clock=steady)
        self._write_status(ready=True)

    def _release_held(self) -> None:
        # This node seeing a publisher does not mean that publisher has seen this node yet
        # (each side matches on its own discovery data), so wait a little more after.
        now = time.monotonic()
        if self._matched_at is None and all(self._subs[t].get_publisher_count() > 0 for t in self._awaited):
            self._matched_at = now
        settled = self._matched_at is not None and now - self._matched_at >= MATCH_SETTLE_S
        if not settled and now - self._held_since < HOLD_TIMEOUT_S:
            return
        self._match_timer.cancel()
        for name, (msg_type, qos) in self._held.items():
            self._subscribe(name, msg_type, _reader_qos(qos), [qos_to_dict(qos)])
        self._held = {}

    def _wanted(self, topic: str) -> bool:
        if self._patterns:
            return any(topic == p or fnmatchcase(topic, p) for p in self._patterns)
        return topic not in NOISE_TOPICS and not _hidden(topic)

    def _offered(self, topic: str) -> tuple[list[dict], str]:
        infos = self.get_publishers_info_by_topic(topic)
        qos = [qos_to_dict(i.qos_profile) for i in infos]
        for q in qos:  # the graph reports no history depth; the contract knows it
            if q["depth"] == 0 and topic in self._known_depth:
                q["depth"] = self._known_depth[topic]
        hashes = [str(i.topic_type_hash) for i in infos if str(i.topic_type_hash).startswith("RIHS01_")]
        return qos, hashes[0] if hashes else ""

    def discover(self) -> None:
        """Subscribe to the wanted topics that have a publisher now."""
        for topic, types in self.get_topic_names_and_types():
            if not self._wanted(topic) or topic in self._held:
                continue
            if topic in self._subs:
                qos, digest = self._offered(topic)
                if qos:
                    self.writer.update_qos(topic, qos, digest)
                continue
            qos, digest = self._offered(topic)
            if not qos:
                continue  # nobody publishes it (yet)
            if len(types) > 1 and topic not in self._warned:
                self._warned.add(topic)
                self.get_logger().warning(f"{topic} has several types {types}; recording {types[0]}")
            try:
                message_class(types[0])
            except AffordError as exc:
                if topic not in self._warned:
                    self._warned.add(topic)
                    self.get_logger().warning(f"not recording {topic}: {exc}")
                continue
            self._subscribe(topic, types[0], qos_from_dicts(qos, READER_DEPTH), qos, digest)

    def _subscribe(self, topic: str, msg_type: str, qos: QoSProfile, offered: list[dict], digest: str = "") -> None:
        self.writer.add_topic(TopicInfo(topic, msg_type, offered, digest))
        cls = message_class(msg_type)
        self._subs[topic] = self.create_subscription(
            cls, topic, lambda data, t=topic: self._on_message(t, data), qos, raw=True
        )

    def _on_message(self, topic: str, data: bytes) -> None:
        # Receive time on this node's system clock, as `ros2 bag record` stamps. (rclpy's
        # EventsExecutor cannot pass MessageInfo to a callback, hence no source time.)
        self.writer.write(topic, data, time.time_ns())
        if topic == topics.DIAGNOSTICS.name and _is_episode_summary(data):
            self.diagnostics += 1
            self._write_status(ready=True)

    def _write_status(self, ready: bool) -> None:
        if self._status_file is None:
            return
        tmp = self._status_file.with_suffix(".tmp")
        tmp.write_text(json.dumps({"ready": ready, "diagnostics": self.diagnostics, "topics": sorted(self._subs)}))
        tmp.replace(self._status_file)

    @property
    def topics(self) -> list[str]:
        return sorted(self._subs)


def _settled(node: Recorder, end: float | None):
    """A predicate: true once the node's topics have stayed the same SETTLE_QUIET_S after
    it found the first, or SETTLE_MAX_S passed (or the recording's end)."""
    start = time.monotonic()
    last = {"count": len(node.topics), "at": start}

    def done() -> bool:
        now = time.monotonic()
        if len(node.topics) != last["count"]:
            last.update(count=len(node.topics), at=now)
        quiet = last["count"] > 0 and now - last["at"] >= SETTLE_QUIET_S
        return quiet or now - start >= SETTLE_MAX_S or (end is not None and now >= end)

    return done


def record(
    out: str | Path | None,
    patterns: list[str] | None = None,
    known: dict[str, tuple[str, QoSProfile]] | None = None,
    duration_s: float | None = None,
    status_file: str | None = None,
    overwrite: bool = False,
    foxglove_port: int | None = None,
    optional: dict[str, tuple[str, QoSProfile]] | None = None,
    on_recording=None,
) -> tuple[Path | None, dict[str, int]]:
    """Record until SIGINT/SIGTERM (or `duration_s` wall seconds); returns the bag path and
    the message count per topic. Initialises and shuts down rclpy itself. With
    `foxglove_port` (and no `out`) the messages are served to Foxglove instead.
    `on_recording(topics)` is called once the node has subscribed to what it found."""
    if foxglove_port is not None:
        from .foxglove import NODE_NAME as FOXGLOVE_NODE
        from .foxglove import FoxgloveSink

        writer, node_name = FoxgloveSink(foxglove_port), FOXGLOVE_NODE
    else:
        writer, node_name = BagWriter(out, overwrite=overwrite), NODE_NAME
    rclpy.init(args=["--ros-args", "--log-level", "warn"])
    node = None
    try:
        node = Recorder(writer, patterns, known, status_file, node_name=node_name, optional=optional)
        node.discover()
        end = time.monotonic() + duration_s if duration_s else None
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how a recording ends
            if on_recording is not None:
                # Say so once discovery has shown what runs, so the line names what is
                # recorded (DDS discovery takes a moment); messages are written meanwhile.
                ros_io.spin_until([node], _settled(node, end))
                if rclpy.ok():
                    on_recording(node.topics)
            ros_io.spin_until([node], lambda: end is not None and time.monotonic() >= end)
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        writer.close()
    return getattr(writer, "path", None), {name: t.count for name, t in writer.topics.items()}


class TeamRecording:
    """The recorder of `afford team --record BAG`: its own process, started (and ready,
    subscribed to the team's contract topics) before the simulator; the simulator waits
    for it (parameter await_subscribers) before tick 0. finish() waits for the last
    episode summary to be recorded, then stops it with SIGINT so it closes the bag."""

    READY_TIMEOUT_S = 60.0

    def __init__(
        self, bag: str | Path | None, robot_names: list[str], run_dir: Path, foxglove_port: int | None = None,
        world: str = "continuous", exchanges: list[str] = (), python_path: list[str] = (), dds_env: dict | None = None,
    ):  # fmt: skip
        import subprocess

        from .format import BagError

        self.bag = Path(bag) if bag else None
        self.cpu_s: float | None = None
        if self.bag is not None and self.bag.exists():
            raise BagError(f"{self.bag} already exists; choose a new --record path")
        what = "recorder" if self.bag is not None else "foxglove"
        self.status = run_dir / f"{what}.status"
        self.log_path = run_dir / f"{what}.log"
        self._log = open(self.log_path, "wb")  # noqa: SIM115  (the recorder's log, open while it runs)
        sink = ["--out", str(self.bag)] if self.bag is not None else ["--foxglove-port", str(foxglove_port)]
        argv = [sys.executable, "-m", "afford_bringup.bags.recorder", *sink, "--status-file", str(self.status),
                "--world", world, *(["--exchanges", *exchanges] if exchanges else []), "--team-robots", *robot_names]  # fmt: skip
        self.proc = subprocess.Popen(
            argv, env={**ros_environment(list(python_path)), **(dds_env or {})}, stdout=self._log, stderr=subprocess.STDOUT,
            preexec_fn=die_with_parent,
        )  # fmt: skip
        deadline = time.monotonic() + self.READY_TIMEOUT_S
        while not self._read_status().get("ready"):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise AffordError(f"the recorder did not start:\n{self._tail()}")
            time.sleep(0.05)

    def _read_status(self) -> dict:
        try:
            return json.loads(self.status.read_text())
        except (OSError, ValueError):
            return {}

    def _tail(self) -> str:
        self._log.flush()
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-15:])

    def finish(self, episodes: int, wait_s: float = 5.0) -> None:
        deadline = time.monotonic() + wait_s
        while self._read_status().get("diagnostics", 0) < episodes and time.monotonic() < deadline:
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        seen = self._read_status().get("diagnostics", 0)
        time.sleep(LINGER_S)  # robots answer the final tick after the summary
        self.cpu_s = cpu_seconds(self.proc.pid)
        if seen < episodes:
            print(f"warning: the recorder saw {seen} of {episodes} episode summaries", file=sys.stderr)
        code = self.stop()
        if code != 0:
            raise AffordError(f"the recorder exited with code {code}:\n{self._tail()}")

    def stop(self) -> int:
        code = stop_group(self.proc, grace_s=15.0)
        self._log.close()
        return code


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m afford_bringup.bags.recorder")
    where = ap.add_mutually_exclusive_group(required=True)
    where.add_argument("--out")
    where.add_argument("--foxglove-port", type=int)
    ap.add_argument("--topics", nargs="+")
    ap.add_argument("--team-robots", nargs="+", default=[], help="subscribe to a team's contract topics up front")
    ap.add_argument("--world", default="continuous", help="the team's world kind (its contract topics)")
    ap.add_argument("--exchanges", nargs="+", default=[], help="exchange topics of the team's talking policies")
    ap.add_argument("--status-file")
    ap.add_argument("--duration", type=float)
    args = ap.parse_args(argv)
    known = known_topics(args.team_robots, args.world) if args.team_robots else None
    optional = exchange_topics(args.exchanges) if args.exchanges else None
    try:
        path, counts = record(
            args.out, args.topics, known, args.duration, args.status_file, foxglove_port=args.foxglove_port,
            optional=optional,
        )
    except AffordError as exc:
        print(f"recorder: error: {exc}", file=sys.stderr)
        return 2
    where = path if path is not None else f"Foxglove (port {args.foxglove_port})"
    print(f"recorded {sum(counts.values())} messages on {len(counts)} topics into {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
