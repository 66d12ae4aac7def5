"""rosbag2 bags (metadata.yaml + one MCAP file) without rosbag2, on the rosbags library.

Writing is rosbags' rosbag2 Writer (version 9, MCAP storage): metadata.yaml, ros2msg
schemas, channels with their offered QoS, CDR messages stamped with their receive time.
Message definitions and type hashes come from rosbags' Jazzy type store; a type it does
not know (a user's message) is registered from this install's .msg files. Two things
stay by hand here, because rosbags cannot do them:

- crash safety: rosbags' MCAP storage keeps the open chunk in memory until it reaches
  1 MiB, so a recorder killed outright would lose everything since; flush_chunk() ends
  the chunk (the storage's close_chunk) and hands it to the OS once a second. Schemas and
  channels live inside the chunk before their first message, so every complete chunk of
  a torn file is readable;
- reading a torn file: rosbags' Reader needs metadata.yaml and the MCAP summary, which a
  killed recorder never wrote; BagReader streams the file with the mcap library up to its
  last complete chunk instead, and repair() rewrites it whole.

The MCAP file is named BAG/BAG_0.mcap, as `ros2 bag record` names it (rosbags would name
it BAG/BAG.mcap). Messages decode with rosbags too, so reading a bag needs no rclpy.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import shutil
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import TypesysError

from sim_node.errors import AffordError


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


def _full(msg_type: str) -> str:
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
    store, name = typestore(), _full(msg_type)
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


# --------------------------------------------------------------------------- writing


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


class _Rosbag2Mcap(McapWriter):
    """rosbags' MCAP storage, its file named as rosbag2 names it (renamed once created;
    the open file follows the rename)."""

    def __init__(self, path: Path, compression):
        super().__init__(path, compression)
        target = mcap_path(path)
        self.path.rename(target)
        self.path = target


class BagWriter:
    """Writes one bag directory: add_topic once per topic, then write(); close() writes
    the MCAP summary and metadata.yaml. flush_chunk() ends the current chunk now."""

    def __init__(self, bag: str | Path, overwrite: bool = False):
        self.path = Path(bag)
        if self.path.exists():
            if not overwrite:
                raise BagError(f"{self.path} already exists; choose a new --out path")
            shutil.rmtree(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.STORAGE_PLUGINS = {StoragePlugin.MCAP: _Rosbag2Mcap}
        self._writer.set_custom_data("written_by", "afford_bringup")
        self._writer.open()
        self.file = self._writer.storage.path
        self.topics: dict[str, TopicInfo] = {}
        self._connections = {}
        self._chunks = 0
        self.closed = False

    def add_topic(self, info: TopicInfo) -> None:
        if info.name in self._connections:
            return
        if not (info.definition and info.type_hash):
            text, digest = definition(info.type)
            info.definition, info.type_hash = info.definition or text, info.type_hash or digest
        info.count = 0
        self.topics[info.name] = info
        self._connections[info.name] = self._writer.add_connection(
            info.name, _full(info.type), msgdef=info.definition, rihs01=info.type_hash,
            offered_qos_profiles=parse_qos(info.qos),
        )  # fmt: skip

    def update_qos(self, name: str, qos: list[dict], type_hash_value: str = "") -> None:
        """Offered QoS learnt after the topic was added (it goes to metadata.yaml)."""
        if qos:
            self.topics[name].qos = qos
            self._connections[name].ext.offered_qos_profiles[:] = parse_qos(qos)

    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self._writer.write(self._connections[topic], log_time_ns, data)
        self.topics[topic].count += 1
        storage = self._writer.storage
        if len(storage.chunks) != self._chunks:  # the storage just ended a full chunk
            self._chunks = len(storage.chunks)
            storage.bio.flush()

    def flush_chunk(self) -> None:
        """End the open chunk and hand it to the OS, so a SIGKILL loses nothing before it."""
        storage = self._writer.storage
        if storage is not None and storage.chunk.bio.tell():
            storage.close_chunk()
            self._chunks = len(storage.chunks)
            storage.bio.flush()

    def close(self) -> Path:
        if not self.closed:
            self.closed = True
            self._writer.close()
        return self.path


# --------------------------------------------------------------------------- reading


@dataclass
class BagMessage:
    topic: str
    type: str
    data: bytes
    log_time_ns: int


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
                            BagMessage(channel.topic, self.topics[channel.topic].type, bytes(record.data), record.log_time)
                        )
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
        if not self.topics[channel.topic].type_hash:  # rosbags keeps it in metadata.yaml only
            with contextlib.suppress(AffordError, TypesysError):
                self.topics[channel.topic].type_hash = definition(schema.name)[1]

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
        """(log_time_ns, message) of one topic, deserialised (rosbags; no rclpy)."""
        msg_type = self.topics[topic].type
        try:
            return [(m.log_time_ns, deserialize(m.data, msg_type)) for m in self.iter([topic])]
        except (TypesysError, KeyError, ValueError, IndexError) as exc:
            raise BagError(f"{self.path}: {topic}: cannot decode its {msg_type} messages ({exc})") from None

    def check_types(self, topics: list[str]) -> None:
        for name in topics:
            message_class(self.topics[name].type)


def repair(bag: str | Path) -> tuple[Path, int, bool]:
    """Rewrite a bag's MCAP file with every message of its complete chunks plus a summary,
    and write metadata.yaml. Returns (bag dir, messages kept, whether it was complete)."""
    reader = BagReader(bag)
    bag_dir = reader.file.parent if reader.path.is_file() else reader.path
    tmp_dir = bag_dir.parent / f".{bag_dir.name}.repair"
    shutil.rmtree(tmp_dir, ignore_errors=True)
    writer = BagWriter(tmp_dir)
    for info in reader.topics.values():
        writer.add_topic(TopicInfo(info.name, info.type, info.qos, info.type_hash, info.definition))
    for m in reader.messages:
        writer.write(m.topic, m.data, m.log_time_ns)
    writer.close()
    target = mcap_path(bag_dir)
    mcap_path(tmp_dir).replace(target)
    if reader.file != target and reader.file.exists():
        reader.file.unlink()
    meta = yaml.safe_load((tmp_dir / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = [target.name]
    meta["rosbag2_bagfile_information"]["files"][0]["path"] = target.name
    tmp = bag_dir / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump(meta, sort_keys=False))
    tmp.replace(bag_dir / "metadata.yaml")
    shutil.rmtree(tmp_dir)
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
