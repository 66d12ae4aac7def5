"""rosbag2 bags (metadata.yaml + one MCAP file) without rosbag2: message types, and
reading a bag that was closed, with the rosbags library.

Message definitions and type hashes come from rosbags' Jazzy type store; a type it does
not know (a user's message) is registered from this install's .msg files. Messages
decode with rosbags too, so reading a bag needs no rclpy. A bag is written through a
journal that a killed recorder cannot lose (journal.py); a bag that was never closed
(no metadata.yaml) is read only by `afford bag repair` (journal.repair), which makes it
one. The MCAP file is named BAG/BAG_0.mcap, as `ros2 bag record` names it.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import TypesysError

from sim_node.errors import AffordError


class BagError(AffordError):
    """A path that is not a bag, a damaged bag, or a bag this install cannot play."""


class NotClosedError(BagError):
    """A bag whose recorder did not close it: `afford bag repair` makes it one."""


# --------------------------------------------------------------------------- message types


def _share_dirs() -> list[Path]:
    dirs = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return dirs + [Path(sys.prefix) / "share"]


def _interface_file(msg_type: str, suffix: str) -> Path:
    pkg, _, name = split_type(msg_type)
    for share in _share_dirs():
        path = share / pkg / "msg" / f"{name}{suffix}"
        if path.exists():
            return path
    raise BagError(f"message type {msg_type}: no {name}{suffix} in any ROS share directory of this install")


def split_type(msg_type: str) -> tuple[str, str, str]:
    parts = msg_type.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagError(f"{msg_type!r} is not a message type name (package/msg/Name)")
    return parts[0], parts[1], parts[2]


def full_type(msg_type: str) -> str:
    return "/".join(split_type(msg_type))


def message_class(msg_type: str):
    """The rclpy-side Python class of `pkg/msg/Name`; a BagError when this install lacks it."""
    from sim_node.messages import message_class as lookup

    pkg, sub, name = split_type(msg_type)
    try:
        return lookup(f"{pkg}/{sub}/{name}")
    except LookupError:
        raise BagError(f"unknown message type {msg_type}: this ROS install has no {pkg}.{sub}.{name}") from None


@functools.lru_cache(maxsize=1)
def typestore():
    return get_typestore(Stores.ROS2_JAZZY)


def _known(msg_type: str) -> str:
    """The type's full name, registered in the type store (from the .msg files if need be)."""
    store, name = typestore(), full_type(msg_type)
    for _ in range(64):  # one registration per missing dependency
        try:
            store.generate_msgdef(name, ros_version=2)
            return name
        except (TypesysError, KeyError) as exc:
            missing = re.search(r"[\w]+/msg/[\w]+", str(exc))
            dep = missing.group(0) if missing else name
            store.register(get_types_from_msg(_interface_file(dep, ".msg").read_text(), dep))
    raise BagError(f"message type {msg_type}: its definition does not resolve")


def definition(msg_type: str) -> tuple[str, str]:
    """(ros2msg definition text as rosbag2 stores it, RIHS01 type hash)."""
    name = _known(msg_type)
    return typestore().generate_msgdef(name, ros_version=2)[0], typestore().hash_rihs01(name)


def message_definition(msg_type: str) -> str:
    return definition(msg_type)[0]


def deserialize(data: bytes, msg_type: str):
    """A message from its CDR bytes (rosbags' classes: the same field names as rclpy's)."""
    return typestore().deserialize_cdr(data, _known(msg_type))


# --------------------------------------------------------------------------- topics


@dataclass
class TopicInfo:
    name: str
    type: str
    qos: list[dict] = field(default_factory=list)  # offered_qos_profiles, version 9 form
    type_hash: str = ""
    definition: str = ""
    count: int = 0


def mcap_path(bag: Path) -> Path:
    return bag / f"{bag.name}_0.mcap"


# --------------------------------------------------------------------------- reading


@dataclass
class BagMessage:
    topic: str
    type: str
    data: bytes
    log_time_ns: int


class BagReader:
    """Reads a closed bag (its directory, or the .mcap file in it) with rosbags' Reader:
    topics with their types, counts, QoS and type hashes from metadata.yaml and the MCAP
    summary, messages in log-time order. A NotClosedError for a bag without metadata.yaml
    (its recorder was killed: `afford bag repair BAG` closes it)."""

    complete = True

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such file or directory")
        folder = self.path.parent if self.path.is_file() else self.path
        self.source = folder if (folder / "metadata.yaml").exists() else self.path  # rosbags reads a bare .mcap too
        if self.source.is_dir() and not any(self.source.glob("*.mcap")):
            raise BagError(f"{self.path} is not a bag: no metadata.yaml or .mcap file in it")
        with self._open() as reader:
            self.message_count = reader.message_count
            self.start_ns = reader.start_time if reader.message_count else 0
            self.duration_ns = reader.end_time - 1 - reader.start_time if reader.message_count else 0
            self.topics = {
                c.topic: TopicInfo(c.topic, c.msgtype, dump_qos_v9(c.ext.offered_qos_profiles), c.digest, c.msgdef.data, c.msgcount)
                for c in reader.connections
            }
        self.file = self.source if self.source.is_file() else next(iter(sorted(folder.glob("*.mcap"))), mcap_path(folder))

    @contextlib.contextmanager
    def _open(self) -> Iterator[Reader]:
        if self.source.is_dir() and not (self.source / "metadata.yaml").exists():
            raise NotClosedError(f"{self.path}: not closed (no metadata.yaml: was its recorder killed?); afford bag repair {self.path} recovers it")
        try:
            reader = Reader(self.source)
            reader.open()
        except (ReaderError, ValueError, OSError, KeyError, IndexError) as exc:
            if self.source.is_file() and self.source.suffix == ".mcap":  # no summary: a recorder's torn file
                raise NotClosedError(f"{self.path}: not closed (no MCAP summary); afford bag repair {self.path} recovers it") from None
            raise BagError(f"{self.path} is not a readable rosbag2 bag ({exc})") from None
        try:
            yield reader
        finally:
            reader.close()

    def select(self, patterns: list[str] | None) -> list[str]:
        """Topic names matching any of `patterns` (exact names or fnmatch globs)."""
        from fnmatch import fnmatchcase

        if not patterns:
            return list(self.topics)
        chosen = [t for t in self.topics if any(t == p or fnmatchcase(t, p) for p in patterns)]
        if not chosen:
            raise BagError(f"--topics {' '.join(patterns)} matches no topic of {self.path} (it has {', '.join(sorted(self.topics))})")
        return chosen

    def iter(self, topics: list[str] | None = None) -> Iterator[BagMessage]:
        """The messages (of `topics`, default all) in log-time order."""
        with self._open() as reader:
            wanted = [c for c in reader.connections if topics is None or c.topic in topics]
            if not wanted:
                return
            for connection, log_time, data in reader.messages(connections=wanted):
                yield BagMessage(connection.topic, connection.msgtype, bytes(data), log_time)

    def decoded(self, topic: str):
        """(log_time_ns, message) of one topic, deserialised (rosbags; no rclpy)."""
        msg_type = self.topics[topic].type
        try:
            return [(m.log_time_ns, deserialize(m.data, msg_type)) for m in self.iter([topic])]
        except (TypesysError, KeyError, ValueError, IndexError) as exc:
            raise BagError(f"{self.path}: {topic}: cannot decode its {msg_type} messages ({exc})") from None

    def check_types(self, topics: list[str]) -> None:
        for name in topics:
            message_class(self.topics[name].type)


def episode_summaries(reader: BagReader) -> list[dict]:
    """The simulator's episode summaries on /diagnostics (status `afford/episode`), with
    numbers parsed back: targets_completed, targets_total, steps, makespan, visits, ..."""
    if "/diagnostics" not in reader.topics:
        return []
    out = []
    for _, msg in reader.decoded("/diagnostics"):
        for status in msg.status:
            if status.name != "afford/episode":
                continue
            values: dict = {}
            for kv in status.values:
                try:
                    value = json.loads(kv.value)
                except ValueError:
                    value = kv.value
                if "/" in kv.key:
                    group, name = kv.key.split("/", 1)
                    values.setdefault(group, {})[name] = value
                else:
                    values[kv.key] = value
            out.append(values)
    return out
