"""rosbag2 bags (metadata.yaml + one MCAP file) written and read without rosbag2.

Layout of a bag directory BAG/:

    BAG/metadata.yaml   rosbag2 version 9, storage_identifier mcap, one entry per topic
                        (name, type, serialization_format cdr, offered_qos_profiles,
                        type_description_hash) with its message count; written on close
    BAG/BAG_0.mcap      MCAP, profile "ros2": one ros2msg schema per type (the .msg text
                        with its dependencies, as rosbag2 writes it), one channel per topic
                        (channel metadata: offered_qos_profiles, topic_type_hash), CDR
                        messages with log_time = receive time (ns, system clock)

The MCAP file is chunked and every chunk is flushed to the OS as soon as it is written
(when it reaches CHUNK_BYTES or when the recorder's timer says so, once a second), so a
recorder killed outright leaves a file whose complete chunks are readable; schemas and
channels live inside the chunks before their first message. `repair` rewrites such a
file with a summary and writes metadata.yaml; `BagReader` reads it directly too.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from sim_node.errors import AffordError

ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"
CHUNK_BYTES = 256 * 1024
_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}  # fmt: skip
_INFINITE_NS = 0x7FFFFFFFFFFFFFFF


class BagError(AffordError):
    """A path that is not a bag, a damaged bag, or a bag this install cannot play."""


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


def message_class(msg_type: str):
    """The Python class of `pkg/msg/Name`; a BagError when this install lacks it."""
    pkg, sub, name = split_type(msg_type)
    try:
        return getattr(importlib.import_module(f"{pkg}.{sub}"), name)
    except (ImportError, AttributeError):
        raise BagError(f"unknown message type {msg_type}: this ROS install has no {pkg}.{sub}.{name}") from None


def _field_types(text: str, pkg: str) -> list[str]:
    """The non-primitive types (as pkg/Name) that a .msg text uses."""
    found = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        kind = line.split()[0]  # constants are of primitive types, so they drop out below
        base = re.sub(r"\[.*\]$", "", kind)
        base = base.split("<=")[0]
        if base in _PRIMITIVES:
            continue
        if "/" not in base:
            base = "std_msgs/Header" if base == "Header" else f"{pkg}/{base}"
        found.append(base.replace("/msg/", "/"))
    return found


def message_definition(msg_type: str) -> str:
    """The ros2msg schema text of a type: its .msg file, then each dependency once after a
    line of 80 '=' and `MSG: pkg/Name`, the concatenation rosbag2 stores."""
    pkg, _, name = split_type(msg_type)
    main = _interface_file(msg_type, ".msg").read_text()
    parts, seen, todo = [main], {f"{pkg}/{name}"}, list(_field_types(main, pkg))
    while todo:
        dep = todo.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_pkg, dep_name = dep.split("/")
        text = _interface_file(f"{dep_pkg}/msg/{dep_name}", ".msg").read_text()
        parts.append(f"{'=' * 80}\nMSG: {dep}\n{text}")
        todo.extend(_field_types(text, dep_pkg))
    return "\n".join(p.rstrip("\n") for p in parts) + "\n"


def type_hash(msg_type: str) -> str:
    """The RIHS01 type description hash from the type's generated .json (what the graph
    reports for a publisher of this type)."""
    data = json.loads(_interface_file(msg_type, ".json").read_text())
    return data["type_hashes"][0]["hash_string"]


# --------------------------------------------------------------------------- QoS


def _duration(ns: int) -> dict:
    return {"sec": int(ns) // 1_000_000_000, "nsec": int(ns) % 1_000_000_000}


def qos_to_dict(qos) -> dict:
    """An rclpy QoSProfile as a rosbag2 version 9 offered_qos_profiles entry."""

    def ns(value) -> int:
        return int(getattr(value, "nanoseconds", 0))

    return {
        "history": qos.history.name.lower(),
        "depth": int(qos.depth),
        "reliability": qos.reliability.name.lower(),
        "durability": qos.durability.name.lower(),
        "deadline": _duration(ns(qos.deadline)),
        "lifespan": _duration(ns(qos.lifespan)),
        "liveliness": qos.liveliness.name.lower(),
        "liveliness_lease_duration": _duration(ns(qos.liveliness_lease_duration)),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def qos_from_dicts(profiles: list[dict], depth_floor: int = 1):
    """One QoSProfile that matches every offered profile: reliable only if all are,
    transient_local only if all are (a latched topic stays latched), the largest depth."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if not profiles:
        return QoSProfile(depth=max(10, depth_floor))
    reliable = all(str(p.get("reliability", "reliable")).lower() == "reliable" for p in profiles)
    latched = all(str(p.get("durability", "volatile")).lower() == "transient_local" for p in profiles)
    depth = max([int(p.get("depth", 1) or 1) for p in profiles] + [depth_floor])
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


# --------------------------------------------------------------------------- writing


@dataclass
class TopicInfo:
    name: str
    type: str
    qos: list[dict] = field(default_factory=list)  # offered_qos_profiles, version 9 form
    type_hash: str = ""
    definition: str = ""
    count: int = 0

    def channel_metadata(self) -> dict[str, str]:
        return {"offered_qos_profiles": yaml.safe_dump(self.qos, sort_keys=False), "topic_type_hash": self.type_hash}


def mcap_path(bag: Path) -> Path:
    return bag / f"{bag.name}_0.mcap"


class BagWriter:
    """Writes one bag directory. add_topic once per topic, then write(); close() writes
    the MCAP summary and metadata.yaml. flush_chunk() ends the current chunk now."""

    def __init__(self, bag: str | Path, overwrite: bool = False):
        self.path = Path(bag)
        if self.path.exists():
            if not overwrite:
                raise BagError(f"{self.path} already exists; choose a new --out path")
        self.path.mkdir(parents=True, exist_ok=overwrite)
        self.file = mcap_path(self.path)
        self._stream = open(self.file, "wb")
        self._writer = Writer(self._stream, chunk_size=CHUNK_BYTES, compression=CompressionType.NONE)
        self._writer.start(profile="ros2", library="afford_bringup")
        self.topics: dict[str, TopicInfo] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence = 0
        self.start_ns: int | None = None
        self.end_ns = 0
        self.closed = False

    def add_topic(self, info: TopicInfo) -> None:
        if info.name in self._channels:
            return
        if not info.definition:
            info.definition = message_definition(info.type)
        if not info.type_hash:
            info.type_hash = type_hash(info.type)
        if info.type not in self._schemas:
            self._schemas[info.type] = self._writer.register_schema(
                name=info.type, encoding="ros2msg", data=info.definition.encode()
            )
        info.count = 0
        self.topics[info.name] = info
        self._channels[info.name] = self._writer.register_channel(
            topic=info.name, message_encoding="cdr", schema_id=self._schemas[info.type],
            metadata=info.channel_metadata(),
        )  # fmt: skip

    def update_qos(self, name: str, qos: list[dict], type_hash_value: str = "") -> None:
        """Offered QoS and hash learnt after the topic was added (they go to metadata.yaml)."""
        info = self.topics[name]
        if qos:
            info.qos = qos
        if type_hash_value:
            info.type_hash = type_hash_value

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        before = self._stream.tell()
        self._writer.add_message(
            channel_id=self._channels[topic], log_time=log_time_ns, data=data,
            publish_time=publish_time_ns if publish_time_ns is not None else log_time_ns, sequence=self._sequence,
        )  # fmt: skip
        self._sequence += 1
        self.topics[topic].count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = max(self.end_ns, log_time_ns)
        if self._stream.tell() != before:  # the writer just wrote a full chunk
            self._stream.flush()

    def flush_chunk(self) -> None:
        """End the open chunk and hand it to the OS, so a SIGKILL loses nothing before it.
        mcap's Writer (pinned 1.6.0) ends chunks only by size; this calls its own method."""
        self._writer._Writer__finalize_chunk()
        self._stream.flush()

    def close(self) -> Path:
        if self.closed:
            return self.path
        self.closed = True
        meta = metadata_dict(self.path, list(self.topics.values()), self.start_ns or 0, self.end_ns)
        self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(meta, sort_keys=False)})
        self._writer.finish()
        self._stream.close()
        write_metadata(self.path, meta)
        return self.path


def metadata_dict(bag: Path, topics: list[TopicInfo], start_ns: int, end_ns: int) -> dict:
    count = sum(t.count for t in topics)
    name = mcap_path(bag).name
    duration = max(0, end_ns - start_ns) if count else 0
    return {
        "rosbag2_bagfile_information": {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start_ns},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [name],
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start_ns},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": {"written_by": "afford_bringup"},
            "ros_distro": ROS_DISTRO,
        }
    }


def write_metadata(bag: Path, meta: dict) -> None:
    tmp = bag / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump(meta, sort_keys=False))
    tmp.replace(bag / "metadata.yaml")


# --------------------------------------------------------------------------- reading


@dataclass
class BagMessage:
    topic: str
    type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


class BagReader:
    """Reads a bag directory (or a bare .mcap file): topics from metadata.yaml when
    present, else from the MCAP channels; messages in log-time order. A file without a
    summary (a recorder that was killed) is read up to its last complete chunk."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such file or directory")
        self.file = self._find_mcap()
        self.meta = self._read_metadata()
        self.complete = False  # True when the MCAP file ended with its footer
        self.topics: dict[str, TopicInfo] = {}
        self.messages: list[BagMessage] = []
        self.loaded_metadata: dict[str, str] = {}
        self._load()

    def _find_mcap(self) -> Path:
        if self.path.is_file():
            return self.path
        meta = self.path / "metadata.yaml"
        if meta.exists():
            try:
                info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
                storage = info.get("storage_identifier")
                files = info.get("relative_file_paths") or []
            except (yaml.YAMLError, KeyError, TypeError, AttributeError):
                raise BagError(f"{meta}: not a rosbag2 metadata file") from None
            if storage != "mcap":
                raise BagError(f"{self.path}: storage {storage!r}; only mcap bags can be read here")
            if files and (self.path / files[0]).exists():
                return self.path / files[0]
        found = sorted(self.path.glob("*.mcap"))
        if not found:
            raise BagError(f"{self.path} is not a bag: no metadata.yaml or .mcap file in it")
        return found[0]

    def _read_metadata(self) -> dict | None:
        meta = self.file.parent / "metadata.yaml"
        if not meta.exists():
            return None
        return yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]

    def _load(self) -> None:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        with open(self.file, "rb") as f:
            reader = StreamReader(f, record_size_limit=None)
            try:
                for record in reader.records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel) and record.id not in channels:
                        channels[record.id] = record
                        self._add_channel(record, schemas)
                    elif isinstance(record, Message):
                        channel = channels.get(record.channel_id)
                        if channel is None:
                            raise BagError(f"{self.file}: message on unknown channel {record.channel_id}")
                        self.messages.append(
                            BagMessage(channel.topic, self.topics[channel.topic].type, bytes(record.data),
                                       record.log_time, record.publish_time)
                        )  # fmt: skip
                        self.topics[channel.topic].count += 1
                    elif isinstance(record, Metadata):
                        self.loaded_metadata.update(record.metadata)
                self.complete = True
            except (McapError, ValueError, EOFError) as exc:
                if not schemas and not channels and not self.messages:
                    raise BagError(f"{self.file} is not an MCAP bag ({exc})") from None
            except Exception as exc:  # a torn record can fail inside any record parser
                if not channels:
                    raise BagError(f"{self.file} is not an MCAP bag ({type(exc).__name__}: {exc})") from None
        self.messages.sort(key=lambda m: m.log_time_ns)
        if self.meta:
            for entry in self.meta.get("topics_with_message_count", []):
                tm = entry["topic_metadata"]
                if tm["name"] in self.topics:
                    info = self.topics[tm["name"]]
                    qos = tm.get("offered_qos_profiles")
                    if isinstance(qos, str):  # version 8 stored a YAML string
                        qos = yaml.safe_load(qos) or []
                    info.qos = qos or info.qos
                    info.type_hash = tm.get("type_description_hash") or info.type_hash

    def _add_channel(self, channel: Channel, schemas: dict[int, Schema]) -> None:
        schema = schemas.get(channel.schema_id)
        if schema is None or channel.message_encoding != "cdr":
            raise BagError(f"{self.file}: topic {channel.topic} is not a ROS 2 (cdr, ros2msg) channel")
        qos = yaml.safe_load(channel.metadata.get("offered_qos_profiles", "") or "[]") or []
        self.topics[channel.topic] = TopicInfo(
            name=channel.topic, type=schema.name, qos=qos if isinstance(qos, list) else [],
            type_hash=channel.metadata.get("topic_type_hash", ""), definition=schema.data.decode(errors="replace"),
        )  # fmt: skip

    # ------------------------------------------------------------------ views

    @property
    def start_ns(self) -> int:
        return self.messages[0].log_time_ns if self.messages else 0

    @property
    def duration_ns(self) -> int:
        return self.messages[-1].log_time_ns - self.messages[0].log_time_ns if self.messages else 0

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
        wanted = set(topics) if topics is not None else None
        for m in self.messages:
            if wanted is None or m.topic in wanted:
                yield m

    def decoded(self, topic: str):
        """(log_time_ns, message) of one topic, deserialised with this install's types."""
        from rclpy.serialization import deserialize_message

        cls = message_class(self.topics[topic].type)
        return [(m.log_time_ns, deserialize_message(m.data, cls)) for m in self.iter([topic])]

    def check_types(self, topics: list[str]) -> None:
        for name in topics:
            message_class(self.topics[name].type)


def repair(bag: str | Path) -> tuple[Path, int, bool]:
    """Rewrite a bag's MCAP file with every message of its complete chunks plus a summary,
    and write metadata.yaml. Returns (bag dir, messages kept, whether it was complete)."""
    reader = BagReader(bag)
    bag_dir = reader.file.parent if reader.path.is_file() else reader.path
    tmp_dir = bag_dir.parent / f".{bag_dir.name}.repair"
    if tmp_dir.exists():
        for p in tmp_dir.iterdir():
            p.unlink()
        tmp_dir.rmdir()
    writer = BagWriter(tmp_dir)
    for info in reader.topics.values():
        writer.add_topic(TopicInfo(info.name, info.type, info.qos, info.type_hash, info.definition))
    for m in reader.messages:
        writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
    writer.close()
    target = mcap_path(bag_dir)
    mcap_path(tmp_dir).replace(target)
    if reader.file != target and reader.file.exists():
        reader.file.unlink()
    meta = yaml.safe_load((tmp_dir / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = [target.name]
    meta["rosbag2_bagfile_information"]["files"][0]["path"] = target.name
    write_metadata(bag_dir, meta)
    (tmp_dir / "metadata.yaml").unlink()
    tmp_dir.rmdir()
    return bag_dir, len(reader.messages), reader.complete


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
