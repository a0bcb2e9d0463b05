"""The MOCAP node: a MOCAP driver's poses in, the vehicle's odometry out.

Subscribes to ``mocap/pose`` (geometry_msgs/PoseStamped, as vrpn_mocap or natnet_ros2 publish
it), maps it from the MOCAP frame to the world (ENU) and the body (FLU), filters it on the
message stamps (:class:`~aerial_manip_ros.core.mocap_filter.MocapFilter`: constant-velocity
Kalman filter, gates, stamps that go backwards rejected) and publishes ``odom``
(nav_msgs/Odometry, ``world`` → ``base_link``, twist in the body, the filter's covariance) once
per accepted pose (both handled as CDR bytes, :mod:`.cdr`, never as Python messages). The
stream is reported stale in ``diagnostics`` once the newest accepted pose is older than
``filter.stale_after_s``.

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

from dataclasses import dataclass
from typing import Any, NamedTuple

from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.mocap_filter import REASON_MALFORMED, MocapEstimate, MocapFilter, MocapFilterConfig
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
        self._throttle = ThrottledLog(None, 1.0)
        self._last_reason = ""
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
        pose = decode_pose_stamped(raw)
        if pose is None:  # not the CDR of a PoseStamped: never reaches the filter
            self._rejected(REASON_MALFORMED)
            return
        update = self.filter.update(pose.stamp_s, pose.p_M, pose.quat_M_wxyz)
        if not update.accepted:
            self._rejected(update.reason)
            return
        est = self.filter.estimate()
        _, _, twist_cov_B = est.twist_in_body()
        cfg = self.params.config
        self._pub.publish(encode_odometry(
            OdometrySample(est.stamp_s, est.p_W_B, est.quat_W_B_wxyz, est.v_W_B, est.omega_B,
                           est.pose_covariance, twist_cov_B),
            cfg.world_frame_id, cfg.body_frame_id))
        if self.tf is not None:
            self.tf.offer(est)
        self._rate.tick()

    def _rejected(self, reason: str) -> None:
        self._last_reason = reason
        if self._throttle.may(reason):
            self.get_logger().warning(f"MOCAP pose rejected: {reason}")

    def _diagnostics(self):
        est = self.filter.estimate(ros_now_s(self))
        counters = self.filter.counters()
        tf = status("tf", WARN if self._tf_state == TF_MISSING else OK, self._tf_state,
                    broadcasts=self.tf.sent if self.tf is not None else 0)
        if est is None:
            return [status("odometry", WARN, "no MOCAP pose yet", **counters), tf]
        level = ERROR if est.stale else OK
        message = f"stale: newest pose {est.age_s:.2f} s old" if est.stale else "streaming"
        return [status("odometry", level, message, rate_hz=self._rate.rate_hz(),
                       age_s=float(est.age_s), last_rejection=self._last_reason or "none",
                       **counters), tf]


def main(args=None) -> int:
    return run_node("mocap", MocapNode, args)


if __name__ == "__main__":  # python -m: the stop signals recorded from here (see ..entry)
    from ..entry import run_main

    raise SystemExit(run_main(main))
