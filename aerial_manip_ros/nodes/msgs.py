"""Standard messages <-> the core's arrays, in one place (ENU world ``world``, FLU body
``base_link``, SI units).

- Odometry (nav_msgs): pose of B in W; twist in the child frame B (REP-105), so the linear
  velocity is R_W_B^T v_W_B; covariances in the message's (x, y, z, rot x, rot y, rot z) order.
- UAV reference (trajectory_msgs/MultiDOFJointTrajectory, joint ``base_link``, one point):
  p_W_Bd, yaw-only rotation ψ_d; velocities/accelerations: linear in W, angular.z = ψ̇_d, ψ̈_d.
- EE reference (the same type, joint ``ee``): p_W_Ed and its rates (rotation unused).
- Arm reference (trajectory_msgs/JointTrajectory, one point): η_d, η̇_d, η̈_d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Quaternion, Transform, Twist, Vector3
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import (
    JointTrajectory,
    JointTrajectoryPoint,
    MultiDOFJointTrajectory,
    MultiDOFJointTrajectoryPoint,
)

from ..core.rotations import quat_normalize, quat_to_R
from .common import s_to_stamp, stamp_to_s

WORLD_FRAME = "world"
BASE_FRAME = "base_link"


def vec3(v: np.ndarray) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def from_vec3(v: Vector3) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def quat_msg(q_wxyz: np.ndarray) -> Quaternion:
    return Quaternion(w=float(q_wxyz[0]), x=float(q_wxyz[1]), y=float(q_wxyz[2]),
                      z=float(q_wxyz[3]))


def from_quat_msg(q: Quaternion) -> np.ndarray:
    return np.array([q.w, q.x, q.y, q.z])


def yaw_quat(psi_rad: float) -> np.ndarray:
    return np.array([math.cos(psi_rad / 2), 0.0, 0.0, math.sin(psi_rad / 2)])


def all_finite(*arrays: np.ndarray) -> bool:
    return all(math.isfinite(x) for a in arrays for x in np.ravel(a).tolist())


@dataclass(frozen=True)
class OdometrySample:
    stamp_s: float  # ROS time of the MOCAP sample
    p_W_B: np.ndarray
    quat_W_B_wxyz: np.ndarray
    v_W_B: np.ndarray
    omega_B: np.ndarray
    pose_covariance: np.ndarray  # (6, 6)
    twist_covariance: np.ndarray  # (6, 6), in B


def _set_vec3(field, v: np.ndarray) -> None:
    field.x, field.y, field.z = np.asarray(v, dtype=float).tolist()


def odometry_msg(sample: OdometrySample, frame_id: str = WORLD_FRAME,
                 child_frame_id: str = BASE_FRAME, *, out: Odometry | None = None) -> Odometry:
    """The Odometry of ``sample``; written into ``out`` (and returned) when given, so that a
    publisher can reuse one message."""
    msg = Odometry() if out is None else out
    msg.header.stamp = s_to_stamp(sample.stamp_s)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    pose, twist = msg.pose.pose, msg.twist.twist
    _set_vec3(pose.position, sample.p_W_B)
    rot = pose.orientation
    rot.w, rot.x, rot.y, rot.z = np.asarray(sample.quat_W_B_wxyz, dtype=float).tolist()
    msg.pose.covariance = np.array(sample.pose_covariance, dtype=float).ravel()
    R = quat_to_R(sample.quat_W_B_wxyz)
    _set_vec3(twist.linear, R.T @ sample.v_W_B)
    _set_vec3(twist.angular, sample.omega_B)
    msg.twist.covariance = np.array(sample.twist_covariance, dtype=float).ravel()
    return msg


def from_odometry(msg: Odometry) -> OdometrySample | None:
    """The sample, or None when it is not finite or its quaternion is not a rotation."""
    pose = msg.pose.pose
    p = np.array([pose.position.x, pose.position.y, pose.position.z])
    q = from_quat_msg(pose.orientation)
    v_B = from_vec3(msg.twist.twist.linear)
    w_B = from_vec3(msg.twist.twist.angular)
    if not all_finite(p, q, v_B, w_B) or abs(math.sqrt(float(q @ q)) - 1.0) > 1e-3:
        return None
    q = quat_normalize(q)
    R = quat_to_R(q)
    return OdometrySample(stamp_to_s(msg.header.stamp), p, q, R @ v_B, w_B,
                          np.array(msg.pose.covariance).reshape(6, 6),
                          np.array(msg.twist.covariance).reshape(6, 6))


@dataclass(frozen=True)
class PointReference:
    """A reference point of a MultiDOFJointTrajectory: position, rates and yaw (rad)."""

    stamp_s: float
    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray
    psi: float = 0.0
    psi_dot: float = 0.0
    psi_ddot: float = 0.0


def point_reference_msg(ref: PointReference, joint: str, frame_id: str = WORLD_FRAME, *,
                        out: MultiDOFJointTrajectory | None = None) -> MultiDOFJointTrajectory:
    """The one-point trajectory of ``ref``; written into ``out`` (a message this function
    returned before) and returned when given, so that a publisher can reuse one message."""
    if out is None:
        out = MultiDOFJointTrajectory(points=[MultiDOFJointTrajectoryPoint(
            transforms=[Transform()], velocities=[Twist()], accelerations=[Twist()],
            time_from_start=Duration())])
    out.header.stamp = s_to_stamp(ref.stamp_s)
    out.header.frame_id = frame_id
    out.joint_names = [joint]
    point = out.points[0]
    tf, vel, acc = point.transforms[0], point.velocities[0], point.accelerations[0]
    _set_vec3(tf.translation, ref.p_W)
    rot = tf.rotation
    rot.w, rot.x, rot.y, rot.z = yaw_quat(ref.psi).tolist()
    _set_vec3(vel.linear, ref.v_W)
    vel.angular.z = float(ref.psi_dot)
    _set_vec3(acc.linear, ref.a_W)
    acc.angular.z = float(ref.psi_ddot)
    return out


def from_point_reference(msg: MultiDOFJointTrajectory) -> PointReference | None:
    """The first point, or None when it is incomplete or not finite."""
    if not msg.points or not msg.points[0].transforms:
        return None
    point = msg.points[0]
    tf = point.transforms[0]
    p = from_vec3(tf.translation)
    q = from_quat_msg(tf.rotation)
    v = from_vec3(point.velocities[0].linear) if point.velocities else np.zeros(3)
    a = from_vec3(point.accelerations[0].linear) if point.accelerations else np.zeros(3)
    psi_dot = point.velocities[0].angular.z if point.velocities else 0.0
    psi_ddot = point.accelerations[0].angular.z if point.accelerations else 0.0
    if not all_finite(p, q, v, a, np.array([psi_dot, psi_ddot])) or np.linalg.norm(q) < 0.5:
        return None
    psi = 2.0 * math.atan2(q[3], q[0])  # yaw of a yaw-only rotation
    return PointReference(stamp_to_s(msg.header.stamp), p, v, a,
                          math.atan2(math.sin(psi), math.cos(psi)), psi_dot, psi_ddot)


@dataclass(frozen=True)
class JointReference:
    stamp_s: float
    names: tuple[str, ...]
    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray


def joint_reference_msg(ref: JointReference, *, out: JointTrajectory | None = None
                        ) -> JointTrajectory:
    """The one-point trajectory of ``ref``; written into ``out`` (a message this function
    returned before) and returned when given, so that a publisher can reuse one message."""
    if out is None:
        out = JointTrajectory(points=[JointTrajectoryPoint(time_from_start=Duration())])
    out.header.stamp = s_to_stamp(ref.stamp_s)
    out.joint_names = list(ref.names)
    point = out.points[0]
    point.positions = np.asarray(ref.eta, dtype=float).tolist()
    point.velocities = np.asarray(ref.eta_dot, dtype=float).tolist()
    point.accelerations = np.asarray(ref.eta_ddot, dtype=float).tolist()
    return out


def from_joint_reference(msg: JointTrajectory, names: tuple[str, ...]) -> JointReference | None:
    """The first point reordered to ``names``; None if a joint is missing or not finite."""
    if not msg.points:
        return None
    point = msg.points[0]
    n = len(msg.joint_names)
    if len(point.positions) != n:
        return None
    try:
        order = [list(msg.joint_names).index(name) for name in names]
    except ValueError:
        return None

    def column(values, default: float) -> np.ndarray:
        values = np.array(values, dtype=float) if len(values) == n else np.full(n, default)
        return values[order]

    eta = column(point.positions, math.nan)
    eta_dot, eta_ddot = column(point.velocities, 0.0), column(point.accelerations, 0.0)
    if not all_finite(eta, eta_dot, eta_ddot):
        return None
    return JointReference(stamp_to_s(msg.header.stamp), names, eta, eta_dot, eta_ddot)


def joint_state_msg(stamp_s: float, names: tuple[str, ...], eta: np.ndarray,
                    eta_dot: np.ndarray, effort_Nm: np.ndarray, *,
                    out: JointState | None = None) -> JointState:
    """The JointState; written into ``out`` (and returned) when given, so that a publisher can
    reuse one message."""
    msg = JointState() if out is None else out
    msg.header.stamp = s_to_stamp(stamp_s)
    msg.name = list(names)
    msg.position = np.asarray(eta, dtype=float).tolist()
    msg.velocity = np.asarray(eta_dot, dtype=float).tolist()
    msg.effort = np.asarray(effort_Nm, dtype=float).tolist()
    return msg


def from_joint_state(msg: JointState, names: tuple[str, ...]
                     ) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(stamp, η, η̇) reordered to ``names``; None if a joint is missing or not finite."""
    try:
        order = [list(msg.name).index(name) for name in names]
    except ValueError:
        return None
    if len(msg.position) != len(msg.name):
        return None
    eta = np.array(msg.position, dtype=float)[order]
    eta_dot = (np.array(msg.velocity, dtype=float)[order] if len(msg.velocity) == len(msg.name)
               else np.zeros(len(names)))
    if not all_finite(eta, eta_dot):
        return None
    return stamp_to_s(msg.header.stamp), eta, eta_dot
