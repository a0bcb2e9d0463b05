"""Standard messages <-> the core's arrays, in one place (ENU world ``world``, FLU body
``base_link``, SI units).

- Odometry (nav_msgs): pose of B in W; twist in the child frame B (REP-105), so the linear
  velocity is R_W_B^T v_W_B; covariances in the message's (x, y, z, rot x, rot y, rot z) order.
- UAV reference (trajectory_msgs/MultiDOFJointTrajectory, joint ``base_link``, one point):
  p_W_Bd, yaw-only rotation ψ_d; velocities/accelerations: linear in W, angular.z = ψ̇_d, ψ̈_d.
- EE reference (the same type, joint ``ee``): p_W_Ed and its rates (rotation unused).
- Arm reference (trajectory_msgs/JointTrajectory, one point): η_d, η̇_d, η̈_d.

Each ``from_*`` takes a message's fields in message order and hands them to a function of
those fields (:func:`odometry_sample`, …), which holds the validation; :mod:`.cdr` reads the
same fields from the serialized message and calls the same function.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import PoseStamped, Quaternion, Transform, Twist, Vector3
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


def quat_msg(q_wxyz: np.ndarray) -> Quaternion:
    return Quaternion(w=float(q_wxyz[0]), x=float(q_wxyz[1]), y=float(q_wxyz[2]),
                      z=float(q_wxyz[3]))


def yaw_quat(psi_rad: float) -> np.ndarray:
    return np.array([math.cos(psi_rad / 2), 0.0, 0.0, math.sin(psi_rad / 2)])


def all_finite(*arrays: np.ndarray) -> bool:
    return all(math.isfinite(x) for a in arrays for x in np.ravel(a).tolist())


def _pose_fields(pose) -> tuple[float, ...]:
    """geometry_msgs/Pose in message order: x, y, z, qx, qy, qz, qw."""
    p, q = pose.position, pose.orientation
    return p.x, p.y, p.z, q.x, q.y, q.z, q.w


def _twist_fields(twist) -> tuple[float, ...]:
    """geometry_msgs/Twist in message order: linear x, y, z, angular x, y, z."""
    v, w = twist.linear, twist.angular
    return v.x, v.y, v.z, w.x, w.y, w.z


@dataclass(frozen=True)
class PoseSample:
    """A geometry_msgs/PoseStamped as it came, in its frame M (a MOCAP driver's: no
    validation, the MOCAP filter has its own)."""

    stamp_s: float
    p_M: tuple[float, float, float]
    quat_M_wxyz: tuple[float, float, float, float]


def pose_sample(stamp_s: float, pose: Sequence[float]) -> PoseSample:
    """The sample of a Pose's fields (x, y, z, qx, qy, qz, qw)."""
    return PoseSample(stamp_s, tuple(pose[0:3]), (pose[6], pose[3], pose[4], pose[5]))


def from_pose_stamped(msg: PoseStamped) -> PoseSample:
    """The sample of the message."""
    return pose_sample(stamp_to_s(msg.header.stamp), _pose_fields(msg.pose))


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
                 child_frame_id: str = BASE_FRAME) -> Odometry:
    """The Odometry of ``sample``."""
    msg = Odometry()
    msg.header.stamp = s_to_stamp(sample.stamp_s)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    pose, twist = msg.pose.pose, msg.twist.twist
    _set_vec3(pose.position, sample.p_W_B)
    rot = pose.orientation
    rot.w, rot.x, rot.y, rot.z = np.asarray(sample.quat_W_B_wxyz, dtype=float).tolist()
    msg.pose.covariance = np.array(sample.pose_covariance, dtype=float).ravel()
    _set_vec3(twist.linear, linear_velocity_B(sample))
    _set_vec3(twist.angular, sample.omega_B)
    msg.twist.covariance = np.array(sample.twist_covariance, dtype=float).ravel()
    return msg


def linear_velocity_B(sample: OdometrySample) -> np.ndarray:
    """R_W_B^T v_W_B (m/s): the Odometry twist's linear velocity."""
    return quat_to_R(sample.quat_W_B_wxyz).T @ sample.v_W_B


def odometry_sample(stamp_s: float, pose: Sequence[float], twist: Sequence[float],
                    pose_covariance: Sequence[float], twist_covariance: Sequence[float]
                    ) -> OdometrySample | None:
    """The sample of an Odometry's fields (pose: x, y, z, qx, qy, qz, qw; twist in B; the
    covariances, 36 each, row-major), or None when the pose or the twist is not finite or the
    quaternion is not a rotation."""
    if not (all(map(math.isfinite, pose)) and all(map(math.isfinite, twist))):
        return None
    q = np.array([pose[6], pose[3], pose[4], pose[5]])
    if abs(math.sqrt(float(q @ q)) - 1.0) > 1e-3:
        return None
    q = quat_normalize(q)
    R = quat_to_R(q)
    return OdometrySample(stamp_s, np.array(pose[0:3]), q, R @ np.array(twist[0:3]),
                          np.array(twist[3:6]), np.array(pose_covariance).reshape(6, 6),
                          np.array(twist_covariance).reshape(6, 6))


def from_odometry(msg: Odometry) -> OdometrySample | None:
    """The sample, or None when it is not finite or its quaternion is not a rotation."""
    return odometry_sample(stamp_to_s(msg.header.stamp), _pose_fields(msg.pose.pose),
                           _twist_fields(msg.twist.twist), msg.pose.covariance,
                           msg.twist.covariance)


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


def point_reference_msg(ref: PointReference, joint: str, frame_id: str = WORLD_FRAME
                        ) -> MultiDOFJointTrajectory:
    """The one-point trajectory of ``ref``."""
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


_REST = (0.0,) * 6  # a Twist of zeros


def point_reference(stamp_s: float, transform: Sequence[float],
                    velocity: Sequence[float] | None, acceleration: Sequence[float] | None
                    ) -> PointReference | None:
    """The reference of a trajectory point's first transform (x, y, z, qx, qy, qz, qw),
    velocity and acceleration (Twists: linear, angular; None: the point has none, at rest),
    or None when a value used is not finite or the rotation is far from a unit quaternion."""
    v = _REST if velocity is None else velocity
    a = _REST if acceleration is None else acceleration
    used = (*transform, *v[0:3], *a[0:3], v[5], a[5])
    if not all(map(math.isfinite, used)):
        return None
    q = np.array([transform[6], transform[3], transform[4], transform[5]])
    if np.linalg.norm(q) < 0.5:
        return None
    psi = 2.0 * math.atan2(q[3], q[0])  # yaw of a yaw-only rotation
    return PointReference(stamp_s, np.array(transform[0:3]), np.array(v[0:3]),
                          np.array(a[0:3]), math.atan2(math.sin(psi), math.cos(psi)), v[5],
                          a[5])


def from_point_reference(msg: MultiDOFJointTrajectory) -> PointReference | None:
    """The first point, or None when it is incomplete or not finite."""
    if not msg.points or not msg.points[0].transforms:
        return None
    point = msg.points[0]
    tf = point.transforms[0]
    transform = (tf.translation.x, tf.translation.y, tf.translation.z, tf.rotation.x,
                 tf.rotation.y, tf.rotation.z, tf.rotation.w)
    return point_reference(
        stamp_to_s(msg.header.stamp), transform,
        _twist_fields(point.velocities[0]) if point.velocities else None,
        _twist_fields(point.accelerations[0]) if point.accelerations else None)


@dataclass(frozen=True)
class JointReference:
    stamp_s: float
    names: tuple[str, ...]
    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray


def joint_reference_msg(ref: JointReference) -> JointTrajectory:
    """The one-point trajectory of ``ref``."""
    out = JointTrajectory(points=[JointTrajectoryPoint(time_from_start=Duration())])
    out.header.stamp = s_to_stamp(ref.stamp_s)
    out.joint_names = list(ref.names)
    point = out.points[0]
    point.positions = np.asarray(ref.eta, dtype=float).tolist()
    point.velocities = np.asarray(ref.eta_dot, dtype=float).tolist()
    point.accelerations = np.asarray(ref.eta_ddot, dtype=float).tolist()
    return out


def joint_reference(stamp_s: float, joint_names: Sequence[str], positions: Sequence[float],
                    velocities: Sequence[float], accelerations: Sequence[float],
                    names: tuple[str, ...]) -> JointReference | None:
    """The reference of a JointTrajectory's joint names and first point, reordered to
    ``names``; None if a joint is missing or not finite (rates of another length: zero)."""
    n = len(joint_names)
    if len(positions) != n:
        return None
    try:
        order = [list(joint_names).index(name) for name in names]
    except ValueError:
        return None

    def column(values, default: float) -> np.ndarray:
        values = np.array(values, dtype=float) if len(values) == n else np.full(n, default)
        return values[order]

    eta = column(positions, math.nan)
    eta_dot, eta_ddot = column(velocities, 0.0), column(accelerations, 0.0)
    if not all_finite(eta, eta_dot, eta_ddot):
        return None
    return JointReference(stamp_s, names, eta, eta_dot, eta_ddot)


def from_joint_reference(msg: JointTrajectory, names: tuple[str, ...]) -> JointReference | None:
    """The first point reordered to ``names``; None if there is none, a joint is missing or a
    value is not finite."""
    if not msg.points:
        return None
    point = msg.points[0]
    return joint_reference(stamp_to_s(msg.header.stamp), msg.joint_names, point.positions,
                           point.velocities, point.accelerations, names)


def joint_state_msg(stamp_s: float, names: tuple[str, ...], eta: np.ndarray,
                    eta_dot: np.ndarray, effort_Nm: np.ndarray) -> JointState:
    """The JointState (effort in N·m)."""
    msg = JointState()
    msg.header.stamp = s_to_stamp(stamp_s)
    msg.name = list(names)
    msg.position = np.asarray(eta, dtype=float).tolist()
    msg.velocity = np.asarray(eta_dot, dtype=float).tolist()
    msg.effort = np.asarray(effort_Nm, dtype=float).tolist()
    return msg


def joint_state(stamp_s: float, joint_names: Sequence[str], position: Sequence[float],
                velocity: Sequence[float], names: tuple[str, ...]
                ) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(stamp, η, η̇) of a JointState's fields reordered to ``names``; None if a joint is
    missing or not finite (a velocity of another length: zero)."""
    try:
        order = [list(joint_names).index(name) for name in names]
    except ValueError:
        return None
    if len(position) != len(joint_names):
        return None
    eta = np.array(position, dtype=float)[order]
    eta_dot = (np.array(velocity, dtype=float)[order] if len(velocity) == len(joint_names)
               else np.zeros(len(names)))
    if not all_finite(eta, eta_dot):
        return None
    return stamp_s, eta, eta_dot


def from_joint_state(msg: JointState, names: tuple[str, ...]
                     ) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(stamp, η, η̇) reordered to ``names``; None if a joint is missing or not finite."""
    return joint_state(stamp_to_s(msg.header.stamp), msg.name, msg.position, msg.velocity,
                       names)
