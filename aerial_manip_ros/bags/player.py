"""The player node: a rosbag2 bag republished with its recorded timing, as ``ros2 bag play``.

The bag is checked when the node starts: a missing, unclosed or truncated bag, a selected topic
it does not have, or a message type without an installed Python message package stop the node
with the reason (exit status 1). Each topic gets a publisher under its recorded (fully
resolved) name, which ``--ros-args -r /odom:=/rig2/odom`` remaps as usual; reliable, volatile,
depth 100, except ``mission/start``: reliable + transient local (latched), as it was published.
The serialized messages go out unchanged.

A thread of the node (not an executor timer) waits ``start_delay_s`` for subscribers to match,
then publishes each message at ``t0 + (t − t_first) / rate`` on the monotonic clock, ``t`` being
its receive time in the bag. With ``loop`` it starts over; otherwise it reports ``done`` in
``diagnostics`` and, with ``exit_when_done``, the process exits (status 0, 1 when the bag
could not be read to its end). In-process (no ``main``) the node stays up when done.

With ``clock_hz`` > 0 it also publishes ``/clock`` (rosgraph_msgs/Clock: the bag's receive time
of the newest message played), so that nodes started with ``use_sim_time`` judge the ages of the
recorded messages against the recorded time, not the wall clock.

The bag is found as the recorder places it (:func:`~.recorder.bag_location`: with
``bag_folder`` set, ``bag_path`` is a name inside it, and nothing that leads out of it is
accepted), and the player reads no file outside the bag's own directory: a storage file of the
bag that is a symbolic link pointing out of it (a bag copied from elsewhere, or made to read
another file) is refused before anything is read.

Run: ``aerial-manip-play --ros-args -p bag_path:=bags/flight1 -p rate:=2.0``.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import yaml
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import ReaderError
from rosgraph_msgs.msg import Clock

from ..core.errors import ConfigError
from ..core.params import param
from ..nodes.common import (
    ERROR,
    LATCHED_QOS,
    OK,
    Diagnostics,
    NodeStartupError,
    run_node,
    status,
)
from ..nodes.ros_params import ParamBinding
from .bagio import BagError, bag_topics, typestore
from .recorder import bag_location, is_latched_topic, message_class

CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
"""/clock as rclpy's TimeSource subscribes to it (best effort: only the newest counts)."""

PLAY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class PlayerNodeConfig:
    bag_path: str = param("", read_only=True, description=(
        "the bag directory to play, required: a name inside bag_folder, or (bag_folder \"\") "
        "an absolute path or a name inside the working directory"))
    bag_folder: str = param("", read_only=True, description=(
        "the folder bags are played from: bag_path may not leave it ('..', an absolute path, a "
        "symbolic link pointing out are refused); \"\": none (see bag_path)"))
    rate: float = param(1.0, positive=True, read_only=True,
                        description="time factor: 2.0 plays twice as fast as recorded")
    topics: tuple[str, ...] = param((), read_only=True, description=(
        "topics to play, as recorded (a name without a leading '/' is taken as absolute); "
        "[] for all"))
    loop: bool = param(False, read_only=True, description="start over at the end of the bag")
    start_delay_s: float = param(0.5, units="s", min=0.0, read_only=True,
                                 description="wait before the first message, for "
                                             "subscribers to match")
    exit_when_done: bool = param(True, read_only=True, description=(
        "the process exits once the bag has been played (not with loop)"))
    clock_hz: float = param(0.0, units="Hz", min=0.0, max=1000.0, read_only=True, description=(
        "publish /clock (the bag's receive times) at this rate while playing, as `ros2 bag "
        "play --clock`: nodes run with use_sim_time see the recorded messages as fresh; 0: no "
        "/clock"))


def check_bag_files(path: Path) -> None:
    """BagError when a storage file listed in the bag's ``metadata.yaml`` is not inside the
    bag's directory once symbolic links are followed (rosbags reads ``<bag>/<file name>``
    of each, whatever directory the metadata gives). A missing metadata.yaml is left to the
    reader, which says so."""
    try:
        text = (path / "metadata.yaml").read_text(encoding="utf-8")
    except OSError:
        return
    try:
        info = (yaml.safe_load(text) or {}).get("rosbag2_bagfile_information") or {}
        files = [str(f) for f in info.get("relative_file_paths") or []]
    except (yaml.YAMLError, AttributeError):
        return  # the reader refuses it, saying why
    root = path.resolve()
    for name in files:
        target = (path / PurePath(name).name).resolve()
        if root not in target.parents:
            raise BagError(f"bag {path}: storage file {name!r} resolves to {target}, outside "
                           "the bag's directory: not read")


def iter_raw(path: Path, topics: set[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
    """(topic, receive time ns, CDR bytes) of ``topics`` (all if None) in receive-time order;
    BagError when the bag cannot be read."""
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
    except (AnyReaderError, ReaderError, OSError, ValueError, KeyError) as err:
        raise BagError(f"bag {path}: cannot be read ({err}); truncated or not a rosbag2 bag"
                       ) from None
    try:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        try:
            for connection, t_ns, raw in reader.messages(connections=connections):
                yield connection.topic, t_ns, bytes(raw)
        except (ReaderError, AnyReaderError, ValueError, EOFError, OSError) as err:
            raise BagError(f"bag {path}: cannot be read past some point ({err}); truncated?"
                           ) from None
    finally:
        reader.close()


class PlayerNode(Node):
    def __init__(self, on_done: Callable[[PlayerNode], None] | None = None,
                 **node_options) -> None:
        """``on_done(node)``: called from the player thread when the bag has been played (not
        with loop) and ``exit_when_done`` is set, or when playing failed; ``main`` stops the
        process with it. ``node_options``: rclpy Node keyword arguments (namespace, …)."""
        super().__init__("player", **node_options)
        self.params = ParamBinding(self, PlayerNodeConfig)
        self.params.check_undeclared()
        cfg: PlayerNodeConfig = self.params.config
        if not cfg.bag_path:
            raise ConfigError("bag_path", "", "required parameter is missing")
        self.bag_path = bag_location(cfg.bag_folder, cfg.bag_path)
        try:
            self.topic_types = self._check_bag(cfg)
        except BagError as err:
            raise NodeStartupError(str(err)) from None
        self._publishers_by_topic = {
            topic: self.create_publisher(
                message_class(msgtype), topic,
                LATCHED_QOS if is_latched_topic(topic) else PLAY_QOS)
            for topic, msgtype in self.topic_types.items()}
        self._on_done = on_done
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(self.topic_types, 0)
        self.state = "waiting"
        self.loops = 0
        self.error = ""
        self.finished = threading.Event()  # set when done (or failed), never with loop
        self._stop = threading.Event()
        self.get_logger().info(
            f"playing {self.bag_path}: {', '.join(self.topic_types) or 'no topics'} at "
            f"rate {cfg.rate:g}{' (loop)' if cfg.loop else ''}")
        Diagnostics(self, self._diagnostics)
        self._clock_pub = (self.create_publisher(Clock, "/clock", CLOCK_QOS)
                           if cfg.clock_hz > 0 else None)
        self._thread = threading.Thread(target=self._run, name="bag-player", daemon=True)
        self._thread.start()

    def _check_bag(self, cfg: PlayerNodeConfig) -> dict[str, str]:
        """The topics to play with their types; BagError naming what is wrong."""
        check_bag_files(self.bag_path)
        available = bag_topics(self.bag_path)  # BagError: missing, unclosed, truncated
        wanted = [t if t.startswith("/") else "/" + t for t in cfg.topics]
        missing = sorted(set(wanted) - set(available))
        if missing:
            raise BagError(f"bag {self.bag_path}: no topic {', '.join(missing)} (it has "
                           f"{', '.join(sorted(available)) or 'none'})")
        selected = {t: available[t].msgtype for t in (wanted or available)}
        for topic, msgtype in selected.items():
            try:
                message_class(msgtype)
            except BagError as err:
                raise BagError(f"bag {self.bag_path}: topic {topic}: {err}") from None
        return selected

    # -- playing ---------------------------------------------------------------------------------

    def message_counts(self) -> dict[str, int]:
        """Messages published so far (all loops), per topic."""
        with self._lock:
            return dict(self._counts)

    def _run(self) -> None:
        cfg: PlayerNodeConfig = self.params.config
        if self._stop.wait(cfg.start_delay_s):
            return
        try:
            while not self._stop.is_set():
                self.state = "playing"
                self._play_once(cfg.rate)
                if not cfg.loop or self._stop.is_set():
                    break
                self.loops += 1
        except BagError as err:
            self.error = str(err)
            self.state = "error"
            self.get_logger().error(f"playing stopped: {err}")
        except Exception as err:  # e.g. the context shut down under the thread
            if self._stop.is_set():
                return
            self.error = repr(err)
            self.state = "error"
            self.get_logger().error(f"playing stopped: {err!r}")
        if self._stop.is_set():
            return
        if not self.error:
            self.state = "done"
            self.loops += 1
            for pub in self._publishers_by_topic.values():
                pub.wait_for_all_acked(Duration(seconds=1.0))
            self.get_logger().info(f"done: {sum(self.message_counts().values())} messages "
                                   "published")
        self.finished.set()
        if self._on_done is not None and (self.error or cfg.exit_when_done):
            self._on_done(self)

    def _play_once(self, rate: float) -> None:
        t0 = time.monotonic()
        t_first = None
        clock_period_ns = int(1e9 / self.params.config.clock_hz) if self._clock_pub else 0
        next_clock_ns = 0
        for topic, t_ns, data in iter_raw(self.bag_path, set(self.topic_types)):
            if t_first is None:
                t_first = t_ns
            delay = t0 + (t_ns - t_first) * 1e-9 / rate - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            if self._stop.is_set():
                return
            if self._clock_pub is not None and t_ns >= next_clock_ns:
                # the time first, then the message it makes fresh
                self._clock_pub.publish(Clock(clock=Time(sec=t_ns // 1_000_000_000,
                                                         nanosec=t_ns % 1_000_000_000)))
                next_clock_ns = t_ns + clock_period_ns
            self._publishers_by_topic[topic].publish(data)
            with self._lock:
                self._counts[topic] += 1

    # -- diagnostics and shutdown ----------------------------------------------------------------

    def _diagnostics(self):
        counts = self.message_counts()
        level = ERROR if self.error else OK
        message = f"error: {self.error}" if self.error else self.state
        values: dict[str, Any] = {"bag_path": str(self.bag_path), "loops": self.loops,
                                  "messages": sum(counts.values())}
        values.update(counts)
        return [status("player", level, message, **values)]

    def close(self) -> None:
        """Stop playing; idempotent."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)


def main(args=None) -> int:
    nodes: list[PlayerNode] = []

    def stop(node: PlayerNode) -> None:
        node.context.try_shutdown()  # the executor in run_node returns

    def factory() -> PlayerNode:
        node = PlayerNode(on_done=stop)
        nodes.append(node)
        return node

    code = run_node("player", factory, args)
    if code == 0 and nodes and nodes[0].error:
        print(f"[player] {nodes[0].error}", file=sys.stderr, flush=True)
        return 1
    return code


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
