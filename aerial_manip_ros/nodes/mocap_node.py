"""The MOCAP node: a MOCAP driver's poses in, the vehicle's odometry out.

Subscribes to ``mocap/pose`` (geometry_msgs/PoseStamped, as vrpn_mocap or natnet_ros2 publish
it), maps it from the MOCAP frame to the world (ENU) and the body (FLU), filters it on the
message stamps (:class:`~aerial_manip_ros.core.mocap_filter.MocapFilter`: constant-velocity
Kalman filter, gates, stamps that go backwards rejected) and publishes ``odom``
(nav_msgs/Odometry, ``world`` → ``base_link``, twist in the body, the filter's covariance) once
per accepted pose (both handled as CDR bytes, :mod:`.cdr`, never as Python messages), stamped
with that pose: never a prediction, so odometry stops when the accepted poses stop and each
consumer judges its age on its own clock (the UAV controller lands on ``odometry_timeout_s``).

MOCAP faults (the ``odometry`` diagnostics status says which; see the filter for the rules):

* a dropout: no odometry; ERROR ``stale: no MOCAP pose for X s`` once no pose has been
  accepted for ``filter.stale_after_s`` (by this node's clock, at arrival). On return the
  odometry resumes; after a gap longer than ``filter.max_dt_s`` the filter re-initializes, the
  first odometry at rest with the init σ (never a velocity differenced across the gap);
* a jump beyond the gate, a NaN, a zero quaternion, a late frame: rejected and counted, the
  odometry goes on without it; WARN ``poses rejected in the last 2 s: <reason> ×n``;
* a frozen stream (one pose repeated bit for bit with new stamps for longer than
  ``filter.frozen_after_s``): rejected, so no odometry; ERROR ``MOCAP frozen: the same pose
  for X s``; the first new pose re-initializes;
* stamps going back: rejected, WARN (above); if they keep going back for longer than
  ``filter.max_dt_s`` (a MOCAP server restarted) the filter takes them as a new time base and
  the odometry resumes, stamped as the poses are: ERROR ``MOCAP stamps X s behind this clock``
  while they disagree with this node's clock by more than ``filter.stale_after_s`` (so does
  every consumer's age check: the fault is the clocks');
* a frame rate off ``expected_rate_hz`` by more than 20 %: the odometry follows at the rate
  the poses come (the filter runs on their stamps); WARN ``MOCAP at 60 Hz, expected 120 Hz``
  (the rate is 1/median of the stamps' intervals: a lost frame or delivery jitter do not move
  it).

TF: with ``tf.broadcast`` (default true) the same estimate goes out as the transform
``world_frame_id`` → ``body_frame_id`` on ``/tf`` (tf2_msgs/TFMessage, the topic and QoS of
tf2_ros's TransformBroadcaster), the root of the TF tree that robot_state_publisher hangs the
arm on and RViz draws. It costs a Python message conversion per broadcast, so one TFMessage is
reused and ``tf.every_n_poses`` thins it out (1: every accepted pose, 120 Hz with OptiTrack; 4:
30 Hz, plenty for a display). tf2_msgs is imported only when wanted: an install without it (the
PyPI wheels) logs one warning at start-up and says so in the ``tf`` diagnostics status; the
odometry is not affected.
"""

from __future__ import annotations

import collections
import math
import statistics
from dataclasses import dataclass
from typing import Any, NamedTuple

from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.mocap_filter import (
    INIT_FIRST,
    INIT_GAP,
    REASON_MALFORMED,
    MocapEstimate,
    MocapFilter,
    MocapFilterConfig,
)
from ..core.params import param, section
from ..drivers.timing import ThrottledLog
from .cdr import decode_pose_stamped, encode_odometry
from .common import (
    ERROR,
    OK,
    SENSOR_PUB_QOS,
    SENSOR_QOS,
    WARN,
    Diagnostics,
    RateMeter,
    ros_now_s,
    run_node,
    s_to_stamp,
    status,
)
from .msgs import BASE_FRAME, WORLD_FRAME, OdometrySample
from .ros_params import ParamBinding

TF_TOPIC = "/tf"
"""Absolute, as tf2_ros's TransformBroadcaster publishes: TF is one tree, whatever the
namespace."""
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
"""tf2_ros's DynamicBroadcasterQoS (what every TF listener subscribes with)."""
TF_MISSING = "tf2_msgs not installed: world → base_link not broadcast"

REJECTIONS_WINDOW_S = 2.0
"""Rejected poses are reported (WARN) for this long after they arrived."""
RATE_TOLERANCE = 0.2
"""A measured MOCAP rate off ``expected_rate_hz`` by more than this fraction is a WARN."""


@dataclass(frozen=True)
class TfConfig:
    """The TF broadcast of the odometry's pose."""

    broadcast: bool = param(True, read_only=True, description=(
        "broadcast world_frame_id → body_frame_id on /tf (tf2_msgs/TFMessage) from the "
        "accepted poses"))
    every_n_poses: int = param(1, min=1, max=1000, read_only=True, description=(
        "broadcast from every n-th accepted pose only (1: each; the odometry is unaffected)"))


@dataclass(frozen=True)
class MocapNodeConfig:
    world_frame_id: str = param(WORLD_FRAME, read_only=True,
                                description="header.frame_id of the odometry and the TF parent")
    body_frame_id: str = param(BASE_FRAME, read_only=True,
                               description="child_frame_id of the odometry and the TF child")
    expected_rate_hz: float = param(120.0, units="Hz", min=0.0, max=10000.0, read_only=True,
                                    description="the MOCAP frame rate: a measured rate off by "
                                                "more than 20 % is a warning; 0: no check")
    filter: MocapFilterConfig = section(MocapFilterConfig)
    tf: TfConfig = section(TfConfig)


class BodyTransform(NamedTuple):
    """The transform world → base_link as a geometry_msgs/Transform holds it."""

    sec: int
    nanosec: int
    translation: tuple[float, float, float]  # p_W_B, m
    rotation_xyzw: tuple[float, float, float, float]  # q_W_B in message order (x, y, z, w)


def body_transform(est: MocapEstimate | OdometrySample) -> BodyTransform:
    """The TF transform parent W → child B of an estimate: the pose of B in W, stamped with the
    estimate (as the odometry), so that p_W = R(q_W_B)·p_B + p_W_B.

    Pure: the same numbers as the odometry's pose (test/nodes/test_mocap_tf.py checks it against
    the Odometry bytes the node publishes)."""
    stamp = s_to_stamp(est.stamp_s)
    p = est.p_W_B
    w, x, y, z = (float(c) for c in est.quat_W_B_wxyz)
    return BodyTransform(stamp.sec, stamp.nanosec, (float(p[0]), float(p[1]), float(p[2])),
                         (x, y, z, w))


def write_transform(msg: TransformStamped, transform: BodyTransform) -> None:
    """``transform`` into ``msg`` in place (its frame ids are left as they are)."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = transform.sec, transform.nanosec
    t, r = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = transform.translation
    r.x, r.y, r.z, r.w = transform.rotation_xyzw


class TfBroadcaster:
    """Publishes every ``every_n``-th offered estimate as ``world → body`` on ``publisher``,
    through the one reused ``message`` (a tf2_msgs/TFMessage, or any object with a
    ``transforms`` list: the caller imports tf2_msgs)."""

    def __init__(self, publisher: Any, message: Any, every_n: int, world_frame_id: str,
                 body_frame_id: str) -> None:
        self._pub = publisher
        self._msg = message
        self._every_n = every_n
        self._transform = TransformStamped()
        self._transform.header.frame_id = world_frame_id
        self._transform.child_frame_id = body_frame_id
        message.transforms = [self._transform]
        self._offered = 0
        self.sent = 0

    def offer(self, est: MocapEstimate | OdometrySample) -> bool:
        """Broadcast ``est`` if it is the n-th since the last broadcast (the first one is)."""
        self._offered += 1
        if (self._offered - 1) % self._every_n:
            return False
        write_transform(self._transform, body_transform(est))
        self._pub.publish(self._msg)
        self.sent += 1
        return True


class StampRate:
    """The MOCAP frame rate from its stamps: 1/median of the last ``n`` intervals between
    consecutive accepted poses (Hz). Arrival times would move with the host's load; a lost
    frame or a burst does not move a median."""

    MIN_INTERVALS = 8

    def __init__(self, n: int = 48) -> None:
        self._dt_s: collections.deque[float] = collections.deque(maxlen=n)

    def add(self, dt_s: float) -> None:
        self._dt_s.append(dt_s)

    def rate_hz(self) -> float:
        """0 until :attr:`MIN_INTERVALS` intervals have been seen."""
        if len(self._dt_s) < self.MIN_INTERVALS:
            return 0.0
        return 1.0 / statistics.median(self._dt_s)


def _tf_message_type() -> type | None:
    """tf2_msgs/TFMessage, or None where tf2_msgs is not installed (the PyPI wheels)."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


class MocapNode(Node):
    def __init__(self, **node_options) -> None:
        """``node_options``: rclpy Node keyword arguments (namespace, …)."""
        super().__init__("mocap", **node_options)
        self.params = ParamBinding(self, MocapNodeConfig)
        self.params.check_undeclared()
        cfg: MocapNodeConfig = self.params.config
        self.filter = MocapFilter(cfg.filter)
        self._pub = self.create_publisher(Odometry, "odom", SENSOR_PUB_QOS)
        self.create_subscription(PoseStamped, "mocap/pose", self._on_pose, SENSOR_QOS, raw=True)
        self._rate = RateMeter()
        self._stamp_rate = StampRate()
        self._throttle = ThrottledLog(None, 1.0)
        self._last_reason = ""
        self._rejections: collections.deque[tuple[float, str]] = collections.deque()
        self._last_accepted_s = self._last_sample_s = -math.inf  # arrival, node clock (s)
        self._was_frozen = False
        self.tf: TfBroadcaster | None = None
        self._tf_state = "off (tf.broadcast: false)"
        if cfg.tf.broadcast:
            tf_type = _tf_message_type()
            if tf_type is None:
                self._tf_state = TF_MISSING
                self.get_logger().warning(TF_MISSING)
            else:
                self.tf = TfBroadcaster(
                    self.create_publisher(tf_type, TF_TOPIC, TF_QOS), tf_type(),
                    cfg.tf.every_n_poses, cfg.world_frame_id, cfg.body_frame_id)
                self._tf_state = (f"broadcasting {cfg.world_frame_id} → {cfg.body_frame_id} "
                                  f"every {cfg.tf.every_n_poses} accepted pose(s)")
        Diagnostics(self, self._diagnostics)

    def _on_pose(self, raw: bytes) -> None:
        now = ros_now_s(self)
        self._last_sample_s = now
        pose = decode_pose_stamped(raw)
        if pose is None:  # not the CDR of a PoseStamped: never reaches the filter
            self._rejected(REASON_MALFORMED, now)
            return
        previous_s = self.filter.last_stamp_s
        update = self.filter.update(pose.stamp_s, pose.p_M, pose.quat_M_wxyz)
        self._log_frozen()
        if not update.accepted:
            self._rejected(update.reason, now)
            return
        est = self.filter.estimate()
        self._last_accepted_s = now
        if update.reinitialized is None:
            self._stamp_rate.add(est.stamp_s - previous_s)
        elif update.reinitialized == INIT_GAP:
            self.get_logger().info(f"MOCAP back after {est.stamp_s - previous_s:.2f} s: filter "
                                   f"re-initialized")
        elif update.reinitialized != INIT_FIRST:
            self.get_logger().warning(f"filter re-initialized: {update.reinitialized}")
        _, _, twist_cov_B = est.twist_in_body()
        cfg = self.params.config
        self._pub.publish(encode_odometry(
            OdometrySample(est.stamp_s, est.p_W_B, est.quat_W_B_wxyz, est.v_W_B, est.omega_B,
                           est.pose_covariance, twist_cov_B),
            cfg.world_frame_id, cfg.body_frame_id))
        if self.tf is not None:
            self.tf.offer(est)
        self._rate.tick()

    def _rejected(self, reason: str, now_s: float) -> None:
        self._last_reason = reason
        self._rejections.append((now_s, reason))
        self._recent_rejections(now_s)  # bounded, whether diagnostics run or not
        if self._throttle.may(reason):
            self.get_logger().warning(f"MOCAP pose rejected: {reason}")

    def _log_frozen(self) -> None:
        frozen = self.filter.frozen
        if frozen != self._was_frozen:
            self._was_frozen = frozen
            if frozen:
                self.get_logger().error(f"MOCAP frozen: the same pose for "
                                        f"{self.filter.frozen_for_s:.2f} s: no odometry")
            else:
                self.get_logger().info("MOCAP no longer frozen")

    def _recent_rejections(self, now_s: float) -> collections.Counter[str]:
        while self._rejections and now_s - self._rejections[0][0] > REJECTIONS_WINDOW_S:
            self._rejections.popleft()
        return collections.Counter(reason for _, reason in self._rejections)

    def _health(self, now_s: float, est: MocapEstimate) -> list[tuple[int, str]]:
        """(level, text) of each fault of the stream now; empty while it streams."""
        cfg = self.params.config
        stale_after = cfg.filter.stale_after_s
        faults = []
        silent_s = now_s - self._last_accepted_s
        if self.filter.frozen and now_s - self._last_sample_s <= stale_after:
            faults.append((ERROR, f"MOCAP frozen: the same pose for "
                                  f"{self.filter.frozen_for_s:.2f} s"))
        elif silent_s > stale_after:
            faults.append((ERROR, f"stale: no MOCAP pose for {silent_s:.2f} s"))
        elif abs(est.age_s) > stale_after:
            side = "behind" if est.age_s > 0 else "ahead of"
            faults.append((ERROR, f"MOCAP stamps {abs(est.age_s):.2f} s {side} this clock"))
        rejected = self._recent_rejections(now_s)
        if rejected:
            counts = ", ".join(f"{reason} ×{n}" for reason, n in rejected.most_common())
            faults.append((WARN, f"poses rejected in the last {REJECTIONS_WINDOW_S:g} s: "
                                 f"{counts}"))
        rate = self._stamp_rate.rate_hz()
        expected = cfg.expected_rate_hz
        if expected > 0.0 and rate > 0.0 and silent_s <= stale_after and \
                abs(rate - expected) > RATE_TOLERANCE * expected:
            faults.append((WARN, f"MOCAP at {rate:.0f} Hz, expected {expected:.0f} Hz"))
        return faults

    def _diagnostics(self):
        now = ros_now_s(self)
        est = self.filter.estimate(now)
        counters = self.filter.counters()
        tf = status("tf", WARN if self._tf_state == TF_MISSING else OK, self._tf_state,
                    broadcasts=self.tf.sent if self.tf is not None else 0)
        if est is None:
            return [status("odometry", WARN, "no MOCAP pose yet", **counters), tf]
        faults = sorted(self._health(now, est), key=lambda f: -f[0])
        level = faults[0][0] if faults else OK
        message = "; ".join(text for _, text in faults) or "streaming"
        return [status("odometry", level, message, rate_hz=self._rate.rate_hz(),
                       mocap_rate_hz=self._stamp_rate.rate_hz(),
                       age_s=float(est.age_s), no_pose_for_s=float(now - self._last_accepted_s),
                       frozen_for_s=self.filter.frozen_for_s,
                       last_rejection=self._last_reason or "none", **counters), tf]


def main(args=None) -> int:
    return run_node("mocap", MocapNode, args)


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
