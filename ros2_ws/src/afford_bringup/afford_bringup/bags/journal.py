"""Writing bags so that a killed recorder loses at most a second: the journal.

While recording, BagWriter appends to BAG/BAG_0.mcap with the mcap library, unchunked:
the header at once, each schema and channel when its topic is added, then every
message as its own record, handed to the OS once a second (flush). A recorder killed
at any moment leaves a file that every MCAP reader can stream up to its last complete
record. close() turns the journal into the bag rosbag2 reads: rosbags' Writer writes it
anew (chunked and indexed MCAP, metadata.yaml) and it replaces the journal. repair()
does the same for the journal of a recorder that never closed it.
"""

from __future__ import annotations

import shutil
import struct
from collections.abc import Iterator
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos

from .format import BagError, TopicInfo, definition, full_type, mcap_path

LIBRARY = "afford_bringup"


class BagWriter:
    """One bag directory being recorded: add_topic once per topic, write() each message,
    flush() at least once a second, close() to make it a rosbag2 bag."""

    def __init__(self, bag: str | Path, overwrite: bool = False):
        self.path = Path(bag)
        if self.path.exists():
            if not overwrite:
                raise BagError(f"{self.path} already exists; choose a new --out path")
            shutil.rmtree(self.path)
        self.path.mkdir(parents=True)
        self.file = mcap_path(self.path)
        self._stream = open(self.file, "xb")  # noqa: SIM115  (the journal, open while recording)
        self._mcap = McapWriter(self._stream, use_chunking=False, compression=CompressionType.NONE)
        self._mcap.start(profile=Profile.ROS2, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.topics: dict[str, TopicInfo] = {}
        self.closed = False
        self.flush()  # the header is on disk before the first message

    def add_topic(self, info: TopicInfo) -> None:
        if info.name in self._channels:
            return
        if not (info.definition and info.type_hash):
            text, digest = definition(info.type)
            info.definition, info.type_hash = info.definition or text, info.type_hash or digest
        info.count = 0
        name = full_type(info.type)
        if name not in self._schemas:
            self._schemas[name] = self._mcap.register_schema(name, SchemaEncoding.ROS2, info.definition.encode())
        self._channels[info.name] = self._mcap.register_channel(
            info.name, MessageEncoding.CDR, self._schemas[name],
            metadata={"offered_qos_profiles": yaml.safe_dump(info.qos), "topic_type_hash": info.type_hash},
        )  # fmt: skip
        self.topics[info.name] = info
        self.flush()

    def update_qos(self, name: str, qos: list[dict], type_hash_value: str = "") -> None:
        """Offered QoS learnt after the topic was added (it goes to metadata.yaml)."""
        if qos:
            self.topics[name].qos = qos

    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self._mcap.add_message(self._channels[topic], log_time=log_time_ns, data=data, publish_time=log_time_ns)
        self.topics[topic].count += 1

    def flush(self) -> None:
        """Hand what is written to the OS: a SIGKILL loses nothing before it."""
        self._stream.flush()

    def close(self) -> Path:
        if not self.closed:
            self.closed = True
            self._mcap.finish()
            self._stream.close()
            _close_into_bag(self.path, self.topics, read_journal(self.file)[1])
        return self.path


def read_journal(file: Path) -> tuple[dict[str, TopicInfo], Iterator[tuple[str, bytes, int]]]:
    """The topics of an MCAP file (by name) and its messages (topic, data, log time) in
    file order, up to its last complete record: a torn file is read as far as it goes. A
    journal adds a topic's channel when the topic is added, so the topics fill in as the
    messages are read; once they are all read, every topic is there."""
    if file.stat().st_size == 0:
        raise BagError(f"{file} is empty: its recorder was stopped before it wrote anything")
    f = open(file, "rb")  # noqa: SIM115  (closed when the messages are used up)
    records = StreamReader(f, record_size_limit=None).records
    try:
        first = next(records, None)
    except _TORN as exc:
        f.close()
        raise BagError(f"{file} is not an MCAP bag ({exc or type(exc).__name__})") from None
    schemas: dict[int, Schema] = {}
    channels: dict[int, TopicInfo] = {}
    topics: dict[str, TopicInfo] = {}

    def messages():
        with f:
            record = first
            try:
                while record is not None:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel) and record.id not in channels:
                        channels[record.id] = topics[record.topic] = _topic(record, schemas, file)
                    elif isinstance(record, Message) and record.channel_id in channels:
                        yield channels[record.channel_id].name, bytes(record.data), record.log_time
                    record = next(records, None)
            except _TORN:
                return  # the torn end of a killed recorder's file

    return topics, messages()


# What a record cut off anywhere raises inside the mcap library's parsers.
_TORN = (McapError, ValueError, EOFError, IndexError, KeyError, struct.error)


def _topic(channel: Channel, schemas: dict[int, Schema], file: Path) -> TopicInfo:
    schema = schemas.get(channel.schema_id)
    if schema is None or channel.message_encoding != MessageEncoding.CDR:
        raise BagError(f"{file}: topic {channel.topic} is not a ROS 2 (cdr, ros2msg) channel")
    qos = yaml.safe_load(channel.metadata.get("offered_qos_profiles", "") or "[]") or []
    return TopicInfo(
        name=channel.topic, type=schema.name, qos=qos if isinstance(qos, list) else [],
        type_hash=channel.metadata.get("topic_type_hash", ""), definition=schema.data.decode(errors="replace"),
    )  # fmt: skip


def _close_into_bag(bag: Path, topics: dict[str, TopicInfo], messages: Iterator[tuple[str, bytes, int]]) -> int:
    """Write `messages` as the bag BAG (rosbags: BAG/BAG_0.mcap and metadata.yaml) in
    place of what is there; returns how many were written. `topics` may fill in while
    `messages` is read (read_journal)."""
    staging = bag / mcap_path(bag).stem  # rosbags names its file after its folder: BAG/BAG_0/BAG_0.mcap
    shutil.rmtree(staging, ignore_errors=True)
    writer = Writer(staging, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_custom_data("written_by", LIBRARY)
    writer.open()
    connections = {}

    def connection(name: str):
        if name not in connections:
            info = topics[name]
            if not (info.definition and info.type_hash):
                text, digest = definition(info.type)
                info.definition, info.type_hash = info.definition or text, info.type_hash or digest
            connections[name] = writer.add_connection(
                name, full_type(info.type), msgdef=info.definition, rihs01=info.type_hash,
                offered_qos_profiles=parse_qos(info.qos),
            )  # fmt: skip
        return connections[name]

    kept = 0
    try:
        for name in list(topics):
            connection(name)
        for topic, data, log_time in messages:
            writer.write(connection(topic), log_time, data)
            kept += 1
        for name in list(topics):  # topics without a message, added after the last one
            connection(name)
    finally:
        writer.close()
    (staging / mcap_path(bag).name).replace(mcap_path(bag))
    (staging / "metadata.yaml").replace(bag / "metadata.yaml")
    shutil.rmtree(staging)
    return kept


def repair(bag: str | Path) -> tuple[Path, int, bool]:
    """Make the MCAP file of a recorder that was killed (or any MCAP file without
    metadata.yaml) a rosbag2 bag, with every message up to its last complete record.
    Returns (bag dir, messages kept, whether it was a closed bag already)."""
    path = Path(bag)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    bag_dir = path.parent if path.is_file() else path
    closed = (bag_dir / "metadata.yaml").exists()
    file = path if path.is_file() else _journal_file(bag_dir)
    topics, messages = read_journal(file)
    if file != mcap_path(bag_dir):  # a file named otherwise: it becomes BAG_0.mcap
        messages = list(messages)
        file.unlink()
    kept = _close_into_bag(bag_dir, topics, messages)
    return bag_dir, kept, closed


def _journal_file(bag_dir: Path) -> Path:
    if mcap_path(bag_dir).exists():
        return mcap_path(bag_dir)
    found = sorted(bag_dir.glob("*.mcap"))
    if not found:
        raise BagError(f"{bag_dir} is not a bag: no metadata.yaml or .mcap file in it")
    return found[0]


def scan(bag: str | Path) -> dict:
    """What repair() would keep of a bag that was not closed: its file, topics (with
    counts), message count and first and last log times, without changing anything."""
    path = Path(bag)
    file = path if path.is_file() else _journal_file(path)
    topics, messages = read_journal(file)
    first = last = None
    count = 0
    for topic, _, log_time in messages:
        topics[topic].count += 1
        count += 1
        first = log_time if first is None else min(first, log_time)
        last = log_time if last is None else max(last, log_time)
    return {"file": file, "topics": topics, "messages": count, "start_ns": first or 0, "end_ns": last or 0}
