"""A bag of the graph read into time-indexed streams, each message converted as its node does.

Shared by the evaluator (:mod:`.evaluator`) and the flight report (:mod:`.report`): one
conversion per graph topic (:func:`converters`, the nodes' own functions of :mod:`..nodes.msgs`),
and :class:`Stream`, a topic's converted messages in stamp order with their receive times.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .bagio import BagError, bag_topics, read_bag

NS = 1_000_000_000


def topic_name(relative: str, namespace: str = "") -> str:
    """The recorded (fully resolved) name of a graph topic under ``namespace``."""
    ns = namespace.strip("/")
    return f"/{ns}/{relative}" if ns else f"/{relative}"


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def stamp_s(stamp: Any) -> float:
    """As :func:`~aerial_manip_ros.nodes.common.stamp_to_s` (the nodes' conversion)."""
    return stamp.sec + 1e-9 * stamp.nanosec


@dataclass
class Stream:
    """The converted messages of one topic in stamp order (a topic's messages come from one
    publisher, so that is also their receive order): receive times (ns), header stamps (ns; the
    receive time for stamp-less messages) and the converted values."""

    topic: str
    recv_ns: list[int] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    invalid: int = 0  # messages the node's conversion rejects (non-finite, missing joint, …)

    def __len__(self) -> int:
        return len(self.values)

    def sort(self) -> None:
        """Put the messages in stamp order (stable) and make the receive times monotonic for
        the look-ups by receive time."""
        order = sorted(range(len(self.values)), key=lambda i: self.stamp_ns[i])
        self.stamp_ns = [self.stamp_ns[i] for i in order]
        self.values = [self.values[i] for i in order]
        recv, newest = [], -(1 << 62)
        for i in order:
            newest = max(newest, self.recv_ns[i])
            recv.append(newest)
        self.recv_ns = recv

    def received_by(self, t_ns: int) -> int | None:
        """Index of the newest message received (by the recorder) at or before ``t_ns``."""
        i = bisect.bisect_right(self.recv_ns, t_ns) - 1
        return i if i >= 0 else None

    def stamped_by(self, t_ns: int) -> int | None:
        """Index of the newest message stamped at or before ``t_ns``."""
        i = bisect.bisect_right(self.stamp_ns, t_ns) - 1
        return i if i >= 0 else None

    def in_window(self, start_ns: int, end_ns: int) -> int:
        """Messages received in [start_ns, end_ns]."""
        return bisect.bisect_right(self.recv_ns, end_ns) - bisect.bisect_left(self.recv_ns,
                                                                               start_ns)




def converters(joint_names: tuple[str, ...]) -> dict[str, Callable[[Any], Any]]:
    """Per graph topic: the node's own conversion of the message (None: rejected)."""
    from ..nodes.msgs import (
        from_joint_reference,
        from_joint_state,
        from_odometry,
        from_point_reference,
    )

    def pose(m):
        p, q = m.pose.position, m.pose.orientation
        return (stamp_s(m.header.stamp), np.array([p.x, p.y, p.z]),
                np.array([q.w, q.x, q.y, q.z]))

    def joints(m):
        state = from_joint_state(m, joint_names)
        if state is None:
            return None
        order = [list(m.name).index(n) for n in joint_names]
        effort = (np.asarray(m.effort, dtype=float)[order] if len(m.effort) == len(m.name)
                  else np.zeros(len(joint_names)))
        return state[0], state[1], state[2], effort

    def point(m):
        return np.array([m.point.x, m.point.y, m.point.z])

    def quaternion(m):
        q = m.quaternion
        return np.array([q.w, q.x, q.y, q.z])

    def estimates(m):
        labels = m.layout.dim[0].label.split(",") if len(m.layout.dim) else []
        if len(labels) != len(m.data):
            return None
        return dict(zip(labels, (float(x) for x in m.data), strict=True))

    return {
        "mocap/pose": pose,
        "odom": from_odometry,
        "twin/odom_truth": from_odometry,
        "joint_states": joints,
        "reference/uav": from_point_reference,
        "reference/ee": from_point_reference,
        "reference/arm": lambda m: from_joint_reference(m, joint_names),
        "reference/ee_desired": point,
        "twin/ee_truth": point,
        "setpoint/attitude": quaternion,
        "setpoint/thrust": lambda m: float(m.wrench.force.z),
        "estimates": estimates,
        "mission/start": lambda m: stamp_s(m.stamp),
    }


def read_streams(bag: str | Path, namespace: str, topics: Iterable[str],
                 require: Iterable[str], joint_names: tuple[str, ...],
                 progress: bool | None = None, label: str = "reading bag"
                 ) -> dict[str, Stream]:
    """The graph topics ``topics`` (relative names) of ``bag`` as :class:`Stream` s, converted
    as the nodes convert them; BagError when a topic of ``require`` is missing. ``progress``:
    a progress bar on stderr (None: when it is a terminal)."""
    from ..twin.progress import Progress

    topics = list(dict.fromkeys(topics))
    names = {topic_name(t, namespace): t for t in topics}
    required = [topic_name(t, namespace) for t in require]
    available = bag_topics(bag)
    missing = sorted(set(required) - set(available))
    if missing:
        elsewhere = sorted(t for t in available for r in require
                           if t.endswith("/" + r) and t != topic_name(r, namespace))
        hint = (f"; the bag has {', '.join(elsewhere)}: another --namespace?" if elsewhere
                else "")
        raise BagError(f"bag {bag}: no topic {', '.join(missing)} (it has "
                       f"{', '.join(sorted(available)) or 'none'}){hint}")
    total = sum(available[n].count for n in names if n in available)
    convert = converters(joint_names)
    streams = {t: Stream(t) for t in topics}
    done = 0
    with Progress(max(total, 1), label, enabled=progress) as bar:
        for m in read_bag(bag, topics=list(names), require=required):
            rel = names[m.topic]
            stream = streams[rel]
            value = convert[rel](m.msg)
            done += 1
            if done % 500 == 0:
                bar.update(done, f"{done}/{total} messages")
            if value is None:
                stream.invalid += 1
                continue
            header = getattr(m.msg, "header", None)
            if rel == "mission/start":
                stamp = stamp_ns(m.msg.stamp)
            else:
                stamp = stamp_ns(header.stamp) if header is not None else m.t_ns
            stream.recv_ns.append(int(m.t_ns))
            stream.stamp_ns.append(stamp)
            stream.values.append(value)
        bar.update(done)
    for stream in streams.values():
        stream.sort()
    return streams
