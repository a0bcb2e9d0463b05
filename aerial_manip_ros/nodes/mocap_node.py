"""The MOCAP node: a MOCAP driver's poses in, the vehicle's odometry out.

Subscribes to ``mocap/pose`` (geometry_msgs/PoseStamped, as vrpn_mocap or natnet_ros2 publish
it), maps it from the MOCAP frame to the world (ENU) and the body (FLU), filters it on the
message stamps (:class:`~aerial_manip_ros.core.mocap_filter.MocapFilter`: constant-velocity
Kalman filter, gates, stamps that go backwards rejected) and publishes ``odom``
(nav_msgs/Odometry, ``world`` → ``base_link``, twist in the body, the filter's covariance) once
per accepted pose (both handled as CDR bytes, :mod:`.cdr`, never as Python messages). The
stream is reported stale in ``diagnostics`` once the newest accepted pose is older than
``filter.stale_after_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from ..core.mocap_filter import REASON_MALFORMED, MocapFilter, MocapFilterConfig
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
    status,
)
from .msgs import BASE_FRAME, WORLD_FRAME, OdometrySample
from .ros_params import ParamBinding


@dataclass(frozen=True)
class MocapNodeConfig:
    world_frame_id: str = param(WORLD_FRAME, read_only=True,
                                description="header.frame_id of the odometry")
    body_frame_id: str = param(BASE_FRAME, read_only=True,
                               description="child_frame_id of the odometry")
    filter: MocapFilterConfig = section(MocapFilterConfig)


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
        self._rate.tick()

    def _rejected(self, reason: str) -> None:
        self._last_reason = reason
        if self._throttle.may(reason):
            self.get_logger().warning(f"MOCAP pose rejected: {reason}")

    def _diagnostics(self):
        est = self.filter.estimate(ros_now_s(self))
        counters = self.filter.counters()
        if est is None:
            return [status("odometry", WARN, "no MOCAP pose yet", **counters)]
        level = ERROR if est.stale else OK
        message = f"stale: newest pose {est.age_s:.2f} s old" if est.stale else "streaming"
        return [status("odometry", level, message, rate_hz=self._rate.rate_hz(),
                       age_s=float(est.age_s), last_rejection=self._last_reason or "none",
                       **counters)]


def main(args=None) -> int:
    return run_node("mocap", MocapNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
