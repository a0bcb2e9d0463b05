"""rosbag2 files: write serialized messages, read them back, with errors that say what is wrong.

Bags are rosbag2 directories (``metadata.yaml`` + one MCAP or sqlite3 file, format version 9)
as ``ros2 bag record`` writes them, so ``ros2 bag info`` / ``ros2 bag play`` on a Jazzy install
read them. The file format is the ``rosbags`` library's; message definitions come from its ROS 2
Jazzy type store (they are stored in the bag, as MCAP schemas or in the metadata). No rclpy
here: messages go in as CDR bytes (what an rclpy ``raw=True`` subscription receives) and come
out as rosbags message objects.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import (
    CompressionFormat,
    CompressionMode,
    ReaderError,
    StoragePlugin,
    Writer,
    WriterError,
)
from rosbags.typesys import Stores, get_typestore

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
BAG_VERSION = 9  # rosbag2 metadata version of ROS 2 Jazzy

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagError(RuntimeError):
    """A bag cannot be written or read as asked; the message names the bag and the reason."""


def typestore():
    """The ROS 2 Jazzy message definitions used to write and read bags."""
    return _TYPESTORE


class BagWriter:
    """Writes a new bag at ``path`` (which must not exist). Calls are serialized by a lock, but
    with sqlite3 storage every call must come from the thread that made the writer (sqlite's
    rule): a recorder gives the writer a thread of its own.

    ``add_topic`` before the first ``write`` of a topic; ``write`` takes the topic, the receive
    time (ns, ROS time) and the CDR bytes. ``close`` writes the index and ``metadata.yaml``;
    until then the bag is not readable, so a recorder closes it on every way out.
    """

    def __init__(self, path: str | Path, storage: str = "mcap", compress: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f"storage {storage!r}: expected one of {sorted(STORAGES)}")
        if compress and storage != "mcap":
            raise BagError("compress: zstd chunk compression needs the mcap storage")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag {self.path}: already exists (a bag is never overwritten)")
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        if compress:  # zstd inside the MCAP chunks, as `ros2 bag record --compression-mode
            # storage` would: the mcap plugin reads it natively
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._lock = threading.Lock()
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        # a map, never null: rosbag2's metadata parser expects one
        self._writer.set_custom_data("recorded_by", "aerial_manip_ros")
        try:
            self._writer.open()
        except WriterError as err:
            raise BagError(f"bag {self.path}: cannot open for writing: {err}") from None
        self._open = True

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare ``topic`` with its type (e.g. ``nav_msgs/msg/Odometry``)."""
        if msgtype not in _TYPESTORE.types:
            raise BagError(f"bag {self.path}: topic {topic}: unknown message type {msgtype!r}")
        with self._lock:
            if topic in self._connections:
                return
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=_TYPESTORE)
            self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        with self._lock:
            if not self._open:
                raise BagError(f"bag {self.path}: closed")
            connection = self._connections.get(topic)
            if connection is None:
                raise BagError(f"bag {self.path}: topic {topic} was not added")
            self._writer.write(connection, int(t_ns), bytes(data))
            self.counts[topic] += 1

    @property
    def is_open(self) -> bool:
        return self._open

    def close(self) -> None:
        """Finish the bag (index, metadata.yaml); idempotent."""
        with self._lock:
            if not self._open:
                return
            self._open = False
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    t_ns: int  # receive time recorded in the bag
    msg: Any  # rosbags message object (fields as in the .msg)


@dataclass(frozen=True)
class TopicInfo:
    msgtype: str
    count: int


def _open_reader(path: Path) -> AnyReader:
    if not path.exists():
        raise BagError(f"bag {path}: no such file or directory")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise BagError(f"bag {path}: no metadata.yaml (a recorder that did not close, or not a "
                       "rosbag2 directory)")
    reader = AnyReader([path], default_typestore=_TYPESTORE)
    try:
        reader.open()
    except (AnyReaderError, ReaderError, OSError, ValueError, KeyError) as err:
        raise BagError(f"bag {path}: cannot be read ({err}); truncated or not a rosbag2 bag"
                       ) from None
    return reader


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """The topics of a bag with their types and message counts."""
    reader = _open_reader(Path(path))
    try:
        topics: dict[str, TopicInfo] = {}
        for c in reader.connections:
            old = topics.get(c.topic)
            topics[c.topic] = TopicInfo(c.msgtype, c.msgcount + (old.count if old else 0))
        return topics
    finally:
        reader.close()


def read_bag_raw(path: str | Path, topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, t_ns, CDR bytes) of ``topics`` (all if None) in receive-time order."""
    path = Path(path)
    reader = _open_reader(path)
    try:
        wanted = None if topics is None else set(topics)
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        try:
            for connection, t_ns, raw in reader.messages(connections=connections):
                yield connection.topic, connection.msgtype, t_ns, bytes(raw)
        except (ReaderError, AnyReaderError, ValueError, EOFError) as err:
            raise BagError(f"bag {path}: cannot be read past some point ({err}); truncated?"
                           ) from None
    finally:
        reader.close()


def trim_bag(src: str | Path, dst: str | Path, topics: Iterable[str] | None = None,
             start_ns: int | None = None, end_ns: int | None = None,
             compress: bool = True) -> dict[str, int]:
    """Copy the messages of ``topics`` received in [start_ns, end_ns] to a new MCAP bag
    ``dst`` (zstd-compressed by default: for test fixtures); the counts per topic."""
    with BagWriter(dst, "mcap", compress) as writer:
        for topic, msgtype, t_ns, raw in read_bag_raw(src, topics):
            if (start_ns is not None and t_ns < start_ns) or (end_ns is not None
                                                             and t_ns > end_ns):
                continue
            writer.add_topic(topic, msgtype)
            writer.write(topic, t_ns, raw)
        return dict(writer.counts)


def read_bag(path: str | Path, topics: Iterable[str] | None = None,
             require: Iterable[str] = ()) -> Iterator[BagMessage]:
    """The messages of ``topics`` (all if None) in receive-time order, deserialized.

    Raises BagError for a missing bag, a truncated or foreign file, a topic of ``require``
    that the bag does not have, and a message type without a definition.
    """
    path = Path(path)
    reader = _open_reader(path)
    try:
        available = {c.topic: c.msgtype for c in reader.connections}
        missing = sorted(set(require) - set(available))
        if missing:
            raise BagError(f"bag {path}: no topic {', '.join(missing)} (it has "
                           f"{', '.join(sorted(available)) or 'none'})")
        wanted = None if topics is None else set(topics)
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in connections:
            if c.msgtype not in reader.typestore.types:
                raise BagError(f"bag {path}: topic {c.topic}: unknown message type "
                               f"{c.msgtype!r} (no definition in the bag or in ROS 2 Jazzy)")
        try:
            for connection, t_ns, raw in reader.messages(connections=connections):
                yield BagMessage(connection.topic, connection.msgtype, t_ns,
                                 reader.deserialize(raw, connection.msgtype))
        except (ReaderError, AnyReaderError, ValueError, EOFError) as err:
            raise BagError(f"bag {path}: cannot be read past some point ({err}); truncated?"
                           ) from None
    finally:
        reader.close()
