"""What the controllers see of the lockstep plant: MOCAP samples and the attitude estimate.

- MOCAP (the position loop and the NSB reference): the base pose sampled at ``state_hz``, with
  white noise (σ ``noise_position_m`` per axis on the position; a small body rotation of σ
  ``noise_attitude_rad`` per axis on the attitude) and delivered ``latency_s`` after capture (a
  pure delay, rounded to whole physics steps). Without ``filter`` the base's velocity and
  Euler rates are the true ones at capture (noise reaches the loops through the pose only); with
  it, the rig's MOCAP filter (:class:`~aerial_manip_ros.core.mocap_filter.MocapFilter`) fuses
  each sample as it arrives and the loops see its pose, velocity and rates, as on the rig. The
  joint angles and rates are the encoders' at delivery.
- Attitude estimate (the inner attitude loop, read at its own rate as PX4 reads its IMU and EKF):
  the true attitude with a constant roll/pitch bias ``attitude_bias_rad`` on (φ, θ), as PX4's
  EKF holds one; the rates are the true ones.
With every value 0 the controllers see the plant's state exactly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..core.mocap_filter import MocapFilter, MocapFilterConfig
from ..core.params import param, require
from ..core.rotations import (
    R_to_euler_zxy,
    R_to_quat,
    euler_zxy_rates_from_body,
    euler_zxy_to_R,
    quat_to_R,
)
from .plant import PlantState


@dataclass(frozen=True)
class MeasurementConfig:
    """Imperfections of what the controllers see (all 0: the true state)."""

    noise_position_m: float = param(0.0, units="m", min=0.0,
                                    description="σ of the MOCAP position noise, per axis")
    noise_attitude_rad: float = param(0.0, units="rad", min=0.0,
                                      description="σ per body axis of the MOCAP attitude noise")
    latency_s: float = param(0.0, units="s", min=0.0, max=0.5,
                             description="MOCAP capture to the controllers (whole physics "
                                         "steps)")
    attitude_bias_rad: tuple[float, ...] = param((0.0, 0.0), length=2, units="rad",
                                                 description="(roll, pitch) bias of the "
                                                             "attitude estimate of the inner "
                                                             "loop")
    seed: int = param(0, min=0, description="seed of the MOCAP noise")
    filter: MocapFilterConfig | None = param(None, description=(
        "the rig's MOCAP filter run on the samples (transform.frame enu: the twin reports in "
        "W); null: no filter, true velocities"))

    def __post_init__(self) -> None:
        if self.filter is not None:
            transform = self.filter.transform
            require(transform.frame == "enu" and transform.yaw_offset_rad == 0.0
                    and not any(transform.offset_m), "filter.transform", transform,
                    "the twin's MOCAP reports in W: use frame enu, no yaw offset, no offset")


@dataclass(frozen=True)
class Measured:
    """What the position loop and the NSB reference see: q = [p, Θ, η], its rate, and v, of
    the MOCAP sample captured at ``stamp_s`` (s, simulated time), with its attitude also as the
    quaternion of B in W (w first). It is the odometry the core's :func:`~aerial_manip_ros.
    core.loops.uav_tick` takes."""

    q: np.ndarray
    v_W_B: np.ndarray
    euler_rate: np.ndarray
    eta_dot: np.ndarray
    stamp_s: float
    quat_W_B_wxyz: np.ndarray

    @property
    def p_W_B(self) -> np.ndarray:
        return self.q[:3]


@dataclass(frozen=True)
class AttitudeEstimate:
    """What the inner attitude loop sees: Θ (z-x-y), Θ̇, the same attitude as a quaternion of B
    in W (w first), and ω_B (rad/s, in B)."""

    euler_zxy_rad: np.ndarray
    euler_rate_rad_s: np.ndarray
    quat_W_B_wxyz: np.ndarray
    omega_B_rad_s: np.ndarray


def measure(state: PlantState, stamp_s: float = 0.0) -> Measured:
    """The true generalized coordinates of a plant state (Euler z-x-y, Θ̇ from ω_B), stamped
    ``stamp_s``."""
    euler = R_to_euler_zxy(quat_to_R(state.quat_W_B_wxyz))
    euler_rate = euler_zxy_rates_from_body(euler[0], euler[1], state.omega_B)
    return Measured(np.concatenate([state.p_W_B, euler, state.eta_rad]), state.v_W_B,
                    euler_rate, state.eta_dot_rad_s, stamp_s, state.quat_W_B_wxyz)


def rotation_of(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([rotvec]×) of a rotation vector (rad), Rodrigues' formula."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = (rotvec / angle).tolist()
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


class LockstepSensors:
    """MOCAP samples (noisy, delayed) and the biased attitude estimate of one case.

    :meth:`capture` takes a MOCAP sample at physics step k; :meth:`deliver` returns the latest
    sample due at step k (captured ``delay_steps`` earlier) or None.
    """

    def __init__(self, config: MeasurementConfig, dt_s: float) -> None:
        self.config = config
        self.delay_steps = round(config.latency_s / dt_s)
        self._dt_s = dt_s
        self._rng = np.random.default_rng(config.seed)
        self._queue: deque[tuple[int, int, np.ndarray, np.ndarray, PlantState]] = deque()
        self._filter = None if config.filter is None else MocapFilter(config.filter)
        self._bias = np.array([*config.attitude_bias_rad, 0.0])
        self._biased = bool(np.any(self._bias))

    def capture(self, k: int, state: PlantState) -> None:
        """Take a MOCAP sample of ``state`` at physics step ``k``."""
        cfg = self.config
        p = state.p_W_B
        if cfg.noise_position_m > 0.0:
            p = p + self._rng.normal(0.0, cfg.noise_position_m, 3)
        R = quat_to_R(state.quat_W_B_wxyz)
        if cfg.noise_attitude_rad > 0.0:
            R = R @ rotation_of(self._rng.normal(0.0, cfg.noise_attitude_rad, 3))
        self._queue.append((k + self.delay_steps, k, p, R, state))

    def next_delivery(self) -> int | None:
        """Physics step at which the oldest pending sample is due, None if none is pending."""
        return self._queue[0][0] if self._queue else None

    def deliver(self, k: int, encoders: PlantState) -> Measured | None:
        """The latest MOCAP sample due at step ``k`` (through the filter, if any), with the
        joints of ``encoders``; None when no sample is due."""
        due = []
        while self._queue and self._queue[0][0] <= k:
            due.append(self._queue.popleft())
        if not due:
            return None
        if self._filter is None:
            _, k_capture, p, R, truth = due[-1]
            euler_true = R_to_euler_zxy(quat_to_R(truth.quat_W_B_wxyz))
            euler_rate = euler_zxy_rates_from_body(euler_true[0], euler_true[1], truth.omega_B)
            pose, v = np.concatenate([p, R_to_euler_zxy(R)]), truth.v_W_B
            stamp_s = k_capture * self._dt_s
            quat = truth.quat_W_B_wxyz if self.config.noise_attitude_rad == 0.0 else R_to_quat(R)
        else:
            for _, k_capture, p, R, _ in due:
                self._filter.update(k_capture * self._dt_s, p, R_to_quat(R))
            estimate = self._filter.estimate()
            euler = R_to_euler_zxy(quat_to_R(estimate.quat_W_B_wxyz))
            euler_rate = euler_zxy_rates_from_body(euler[0], euler[1], estimate.omega_B)
            pose, v = np.concatenate([estimate.p_W_B, euler]), estimate.v_W_B
            stamp_s, quat = estimate.stamp_s, estimate.quat_W_B_wxyz
        return Measured(np.concatenate([pose, encoders.eta_rad]), v, euler_rate,
                        encoders.eta_dot_rad_s, stamp_s, quat)

    def attitude(self, state: PlantState) -> AttitudeEstimate:
        """The inner loop's attitude estimate of ``state``: truth plus the roll/pitch bias."""
        euler = R_to_euler_zxy(quat_to_R(state.quat_W_B_wxyz))
        euler_rate = euler_zxy_rates_from_body(euler[0], euler[1], state.omega_B)
        quat = state.quat_W_B_wxyz
        if self._biased:
            euler = euler + self._bias
            quat = R_to_quat(euler_zxy_to_R(*euler))
        return AttitudeEstimate(euler, euler_rate, quat, state.omega_B)
