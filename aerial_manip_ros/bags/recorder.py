"""The recorder node: the graph's topics into a rosbag2 bag, as ``ros2 bag record`` would.

Each configured topic (relative names follow the node's namespace) is subscribed as soon as the
ROS graph shows its type (polled every ``discovery_period_s``), as a raw subscription: the CDR
bytes go into the bag unchanged, stamped with the receive time (the node's clock, ns). The
subscriptions take any publisher (best effort, volatile, depth 100), except ``mission/start``,
which is subscribed reliable + transient local so the latched start is recorded even when it
was published before the recorder came up. Stored topic names are the fully resolved names
(``/odom``, ``/rig1/odom``).

Messages are handed from the subscription callbacks to a writer thread: Ctrl-C and SIGTERM
(delivered to the main thread, which runs the executor) can never interrupt a write half-way.
``close()`` (called by :func:`~aerial_manip_ros.nodes.common.run_node` on the way out) drains
that queue and finishes the bag (index, ``metadata.yaml``); an interpreter that exits without
it closes the bag from an ``atexit`` handler.

No half-written bag is ever left at ``bag_path``: the bag is written in a hidden directory
beside it (``.<name>.<random>.recording/<name>``) and moved to ``bag_path`` (a rename on the same
file system) once it is finished. A recorder killed outright (SIGKILL, power loss) leaves that
hidden directory — its MCAP data can still be recovered with ``ros2 bag reindex`` — never a bag
that looks complete and is not.

Where bags go (:func:`bag_location`): with ``bag_folder`` set, ``bag_path`` is a name inside it
(``flight1``, ``2024-05/flight1``); an absolute path, a ``..`` leading out of it or a symbolic
link inside it that points out is refused at start-up, naming ``bag_path``. With ``bag_folder``
empty (the default) an absolute ``bag_path`` is taken as given — the operator named the place —
and a relative one is a name inside the working directory, under the same rule.

Run: ``aerial-manip-record --ros-args -p bag_path:=bags/flight1 -p topics:="['odom']"``.
"""

from __future__ import annotations

import atexit
import importlib
import os
import queue
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.errors import ConfigError
from ..core.params import param
from ..nodes.common import (
    ERROR,
    LATCHED_QOS,
    OK,
    WARN,
    Diagnostics,
    NodeStartupError,
    run_node,
    status,
)
from ..nodes.ros_params import ParamBinding
from .bagio import STORAGES, BagError, BagWriter, typestore

GRAPH_TOPICS = (
    "odom", "mocap/pose", "joint_states", "reference/uav", "reference/arm",
    "reference/ee_desired", "setpoint/attitude", "setpoint/thrust", "estimates",
    "mission/start", "flight_state", "/diagnostics", "markers", "twin/odom_truth",
    "twin/ee_truth",
)
"""The topics the nodes of the graph publish (relative: they follow a namespace; the
diagnostics are on /diagnostics whatever the namespace)."""

RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
"""Matches every publisher (best effort and reliable, volatile and transient local)."""


def is_latched_topic(topic: str) -> bool:
    """The mission start (``mission/start`` under any namespace) is published latched."""
    return topic == "mission/start" or topic.endswith("/mission/start")


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Type``; BagError when it cannot be imported."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise BagError(f"message type {msgtype!r}: expected 'package/msg/Type'")
    module_name = ".".join(parts[:2])
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        raise BagError(f"unknown message type {msgtype!r}: no Python message package "
                       f"{module_name!r} installed") from None
    cls = getattr(module, parts[2], None)
    if cls is None or not hasattr(cls, "_TYPE_SUPPORT"):
        raise BagError(f"unknown message type {msgtype!r}: {module_name} has no message "
                       f"{parts[2]!r}")
    return cls


def default_bag_path() -> Path:
    return Path("bags") / time.strftime("%Y%m%d-%H%M%S")


def bag_location(bag_folder: str, bag_path: str, key: str = "bag_path") -> Path:
    """Where the bag ``bag_path`` is, under the rule of the module's docstring: inside
    ``bag_folder`` (or, when it is "", absolute as given or inside the working directory).

    Symbolic links of the parts that exist are followed: the result is the resolved path (an
    absolute ``bag_path`` without ``bag_folder``: as given). ConfigError naming ``key`` when the
    bag would be outside its folder, or be the folder itself."""
    name = Path(bag_path)
    if not bag_folder:
        if name.is_absolute():
            return name
        base, where = Path.cwd(), "the working directory"
    else:
        if name.is_absolute():
            raise ConfigError(key, bag_path, f"must be a name inside bag_folder {bag_folder!r}, "
                                             "not an absolute path")
        base, where = Path(bag_folder).absolute(), f"bag_folder {bag_folder!r}"
    root = base.resolve()
    target = (base / name).resolve()
    if target == root:
        raise ConfigError(key, bag_path, f"names {where} itself, not a bag inside it")
    if root not in target.parents:
        shown = where if str(root) == bag_folder else f"{where} ({root})"
        raise ConfigError(key, bag_path, f"resolves to {target}, outside {shown}: a bag stays "
                                         "inside its folder (no '..' out of it, no symbolic "
                                         "link pointing out)")
    return target


@dataclass(frozen=True)
class RecorderNodeConfig:
    bag_path: str = param("", read_only=True, description=(
        "the bag directory to create (must not exist): a name inside bag_folder, or (bag_folder "
        "\"\") an absolute path or a name inside the working directory; \"\" for "
        "<bag_folder or bags>/<YYYYmmdd-HHMMSS>"))
    bag_folder: str = param("", read_only=True, description=(
        "the folder bags are recorded in: bag_path may not leave it ('..', an absolute path, a "
        "symbolic link pointing out are refused); \"\": none (see bag_path)"))
    storage: str = param("mcap", read_only=True, choices=tuple(sorted(STORAGES)),
                         description="rosbag2 storage plugin of the bag")
    topics: tuple[str, ...] = param(GRAPH_TOPICS, read_only=True, description=(
        "topics to record; relative names follow the node's namespace"))
    discovery_period_s: float = param(0.5, units="s", positive=True, read_only=True,
                                      description="how often the ROS graph is polled for the "
                                                  "types of topics not subscribed yet")


_STOP = object()


class _BagSink:
    """A BagWriter fed from a queue by its own thread, which opens, writes and closes the bag
    (sqlite3 objects belong to the thread that made them); ``close`` drains the queue first."""

    def __init__(self, path: Path, storage: str, logger) -> None:
        self._logger = logger
        self.path = path
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self.error = ""
        self._closed = False
        self._opened = threading.Event()
        self._open_error: BagError | None = None
        self.writer: BagWriter | None = None
        if os.path.lexists(path):
            raise BagError(f"bag {path}: already exists (a bag is never overwritten)")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".recording",
                                                 dir=path.parent))
        except OSError as err:
            raise BagError(f"bag {path}: cannot be made ({err.strerror})") from None
        # a daemon, so an interpreter exit is not held up by it; the atexit handler drains it
        self._thread = threading.Thread(target=self._run,
                                        args=(self.staging / path.name, storage),
                                        name="bag-writer", daemon=True)
        self._thread.start()
        self._opened.wait()
        if self._open_error is not None:
            self._thread.join()
            shutil.rmtree(self.staging, ignore_errors=True)
            raise self._open_error  # it cannot be made
        atexit.register(self.close)

    def put(self, topic: str, msgtype: str, t_ns: int, data: bytes) -> None:
        self._queue.put((topic, msgtype, t_ns, data))

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def _run(self, path: Path, storage: str) -> None:
        try:
            self.writer = writer = BagWriter(path, storage)
        except BagError as err:
            self._open_error = err
            return
        finally:
            self._opened.set()
        try:
            while True:
                item = self._queue.get()
                if item is _STOP:
                    return
                self._write(writer, *item)
        finally:
            try:
                writer.close()
            except Exception as err:  # disk full, …: said, not raised in a dying thread
                self.error = f"closing the bag: {err}"
                self._logger.error(f"bag {self.path}: cannot be closed ({err}); what was "
                                   f"written is left in {path}")
            else:
                self._publish(path)

    def _publish(self, written: Path) -> None:
        """Move the finished bag from its hidden directory to its path."""
        try:
            if os.path.lexists(self.path):
                raise OSError(f"{self.path} appeared meanwhile")
            os.rename(written, self.path)
            self.staging.rmdir()
        except OSError as err:
            self.error = f"moving the bag to {self.path}: {err}"
            self._logger.error(f"bag {self.path}: the finished bag cannot be moved there "
                               f"({err}); it is in {written}")

    def _write(self, writer: BagWriter, topic: str, msgtype: str, t_ns: int,
               data: bytes) -> None:
        try:
            if topic not in writer.counts:
                writer.add_topic(topic, msgtype)
            writer.write(topic, t_ns, data)
        except (BagError, OSError, ValueError) as err:
            if not self.error:
                self._logger.error(f"cannot write {topic}: {err}")
            self.error = f"{topic}: {err}"
            return
        with self._lock:
            self._counts[topic] = self._counts.get(topic, 0) + 1

    def close(self) -> None:
        """Write what is queued, then finish the bag; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        atexit.unregister(self.close)
        self._queue.put(_STOP)
        self._thread.join()


class RecorderNode(Node):
    def __init__(self, **node_options) -> None:
        """``node_options``: rclpy Node keyword arguments (namespace, …)."""
        super().__init__("recorder", **node_options)
        self.params = ParamBinding(self, RecorderNodeConfig)
        self.params.check_undeclared()
        cfg: RecorderNodeConfig = self.params.config
        self.topics: list[str] = []
        for name in cfg.topics:
            try:
                resolved = self.resolve_topic_name(name)
            except Exception as err:  # rclpy's name validation errors
                reason = str(err).split(", at ")[0]  # not rcl's source location
                raise ConfigError("topics", list(cfg.topics),
                                  f"{name!r} is not a valid topic name ({reason})") from None
            if resolved not in self.topics:
                self.topics.append(resolved)
        if cfg.bag_path:
            self.bag_path = bag_location(cfg.bag_folder, cfg.bag_path)
        elif cfg.bag_folder:
            self.bag_path = bag_location(cfg.bag_folder, default_bag_path().name)
        else:
            self.bag_path = default_bag_path()
        try:
            self._sink = _BagSink(self.bag_path, cfg.storage, self.get_logger())
        except BagError as err:
            raise NodeStartupError(str(err)) from None
        self._subscriptions_by_topic: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._refused: dict[str, str] = {}  # topic -> why it cannot be recorded
        self._closed = False
        self.get_logger().info(f"recording {len(self.topics)} topics to {self.bag_path} "
                               f"({cfg.storage}; written in {self._sink.staging} until the bag "
                               "is closed)")
        self._discover()
        self._timer = self.create_timer(cfg.discovery_period_s, self._discover)
        Diagnostics(self, self._diagnostics)

    # -- subscriptions ---------------------------------------------------------------------------

    @property
    def subscribed_topics(self) -> dict[str, str]:
        """The topics subscribed so far, with their types."""
        return dict(self._types)

    def _discover(self) -> None:
        if self._closed:
            return
        pending = [t for t in self.topics
                   if t not in self._subscriptions_by_topic and t not in self._refused]
        if not pending:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic in pending:
            types = graph.get(topic)
            if types:
                self._subscribe(topic, types)

    def _subscribe(self, topic: str, types: list[str]) -> None:
        msgtype = types[0]
        if len(types) > 1:
            self.get_logger().warning(f"{topic} is published with several types {types}; "
                                      f"recording {msgtype}")
        try:
            if msgtype not in typestore().types:
                raise BagError(f"unknown message type {msgtype!r}: no definition in ROS 2 "
                               "Jazzy to store in the bag")
            cls = message_class(msgtype)
        except BagError as err:
            self._refused[topic] = str(err)
            self.get_logger().error(f"not recording {topic}: {err}")
            return
        qos = LATCHED_QOS if is_latched_topic(topic) else RECORD_QOS
        sink = self._sink

        def on_message(data: bytes, topic: str = topic, msgtype: str = msgtype) -> None:
            sink.put(topic, msgtype, self.get_clock().now().nanoseconds, data)

        self._subscriptions_by_topic[topic] = self.create_subscription(
            cls, topic, on_message, qos, raw=True)
        self._types[topic] = msgtype
        self.get_logger().info(f"recording {topic} ({msgtype})")

    # -- diagnostics and shutdown ----------------------------------------------------------------

    def message_counts(self) -> dict[str, int]:
        """Messages written to the bag so far, per topic."""
        return self._sink.counts()

    def _diagnostics(self):
        counts = self.message_counts()
        waiting = [t for t in self.topics
                   if t not in self._subscriptions_by_topic and t not in self._refused]
        if self._sink.error:
            level, message = ERROR, f"write failed: {self._sink.error}"
        elif self._refused:
            level, message = WARN, "cannot record " + ", ".join(sorted(self._refused))
        else:
            level, message = OK, "recording"
        values = {"bag_path": str(self.bag_path), "messages": sum(counts.values()),
                  "waiting_for": ", ".join(waiting) or "none"}
        values.update({topic: counts.get(topic, 0) for topic in self._types})
        return [status("bag", level, message, **values)]

    def close(self) -> None:
        """Stop the subscriptions and finish the bag (metadata.yaml); idempotent."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subscriptions_by_topic.values():
            self.destroy_subscription(sub)
        self._sink.close()
        counts = self.message_counts()
        self.get_logger().info(f"bag {self.bag_path} closed: {sum(counts.values())} messages "
                               f"on {len(counts)} topics")


def main(args=None) -> int:
    return run_node("recorder", RecorderNode, args)


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
