"""PX4's multicopter flight controllers as the PX4 emulator runs them: no I/O, no clock.

- :class:`Px4AttitudeController`: PX4's ``mc_att_control`` (quaternion attitude P with
  reduced-attitude/yaw weighting, AttitudeControl.cpp) feeding ``mc_rate_control`` (rate PID with
  the integrator shaping and limits of RateControl.cpp). PX4's rate loop outputs a normalized
  torque in [−1, 1] per axis for its mixer; here that output is scaled to N·m by
  ``torque_per_unit_Nm``, which stands in for the mixer and motors.
- :class:`Px4PositionController`: the position hold and landing descent used by the emulator's
  AUTO.LOITER, AUTO.LAND and, with the sticks centred, POSCTL (position hold) and ALTCTL
  (altitude hold, attitude level), a cascade P (position) → P (velocity) → acceleration → thrust
  vector, as PX4's ``mc_pos_control`` without its velocity integrators (it uses the true mass, so
  there is no hover-thrust error to integrate out).

Everything is in the plant's frames, W = ENU and B = FLU; the setpoint conversion from PX4's
NED/FRD happens at the MAVLink boundary. The control laws are invariant under that change of
frames (the per-axis gains are symmetric in sign), so they act as PX4's do in NED/FRD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.params import param, require
from ..core.rotations import R_to_quat, cross, quat_multiply, quat_to_R


@dataclass(frozen=True)
class Px4AttitudeGains:
    """PX4 attitude and rate controller parameters (defaults: PX4's), per axis roll, pitch, yaw."""

    attitude_p: tuple[float, ...] = param((6.5, 6.5, 2.8), length=3, units="1/s", min=0.0,
                                          description="MC_ROLL_P, MC_PITCH_P, MC_YAW_P")
    yaw_weight: float = param(0.4, min=0.0, max=1.0,
                              description="MC_YAW_WEIGHT: yaw share of the attitude error")
    rate_max_deg_s: tuple[float, ...] = param((220.0, 220.0, 200.0), length=3, units="deg/s",
                                              positive=True,
                                              description="MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, "
                                                          "MC_YAWRATE_MAX")
    rate_p: tuple[float, ...] = param((0.15, 0.15, 0.2), length=3, units="1/(rad/s)", min=0.0,
                                      description="MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P")
    rate_i: tuple[float, ...] = param((0.2, 0.2, 0.1), length=3, units="1/rad", min=0.0,
                                      description="MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I")
    rate_d: tuple[float, ...] = param((0.003, 0.003, 0.0), length=3, units="1/(rad/s²)",
                                      min=0.0,
                                      description="MC_ROLLRATE_D, MC_PITCHRATE_D, MC_YAWRATE_D")
    rate_int_lim: tuple[float, ...] = param((0.3, 0.3, 0.3), length=3, min=0.0,
                                            description="MC_RR_INT_LIM, MC_PR_INT_LIM, "
                                                        "MC_YR_INT_LIM (normalized torque)")
    torque_per_unit_Nm: tuple[float, ...] = param((10.0, 10.0, 3.0), length=3, units="N·m",
                                                  positive=True,
                                                  description="body torque of a normalized "
                                                              "rate-controller output of 1 "
                                                              "(mixer and motors)")


@dataclass(frozen=True)
class Px4PositionGains:
    """Gains of the emulator's hold and landing (defaults: PX4's mc_pos_control)."""

    pos_p_xy: float = param(0.95, units="1/s", positive=True, description="MPC_XY_P")
    vel_p_xy: float = param(1.8, units="1/s", positive=True, description="MPC_XY_VEL_P_ACC")
    pos_p_z: float = param(1.0, units="1/s", positive=True, description="MPC_Z_P")
    vel_p_z: float = param(4.0, units="1/s", positive=True, description="MPC_Z_VEL_P_ACC")
    tilt_max_deg: float = param(45.0, units="deg", min=1.0, max=89.0,
                                description="MPC_TILTMAX_AIR: largest tilt of the thrust")
    land_speed_m_s: float = param(0.7, units="m/s", positive=True,
                                  description="MPC_LAND_SPEED: descent speed of AUTO.LAND")


def _unit(q) -> list[float]:
    """``q`` divided by its norm, as floats."""
    w, x, y, z = np.asarray(q, dtype=float).tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return [w / n, x / n, y / n, z / n]


def _body_z(q: list[float]) -> tuple[float, float, float]:
    """The body z axis in W of the unit quaternion ``q`` (w, x, y, z): the third column of its
    rotation matrix."""
    w, x, y, z = q
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)


def _quat_from_two_vectors(src: tuple[float, float, float],
                           dst: tuple[float, float, float]) -> list[float]:
    """Shortest rotation (w, x, y, z) taking unit vector ``src`` onto unit vector ``dst``."""
    c = cross(src, dst).tolist()
    d = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    if d < -1.0 + 1e-9:  # opposite: any axis orthogonal to src
        axis = cross(src, (1.0, 0.0, 0.0)).tolist()
        if math.hypot(*axis) < 1e-6:
            axis = cross(src, (0.0, 1.0, 0.0)).tolist()
        return [0.0, *_unit([0.0, *axis])[1:]]
    return _unit([1.0 + d, *c])


def _conj(q: list[float]) -> list[float]:
    return [q[0], -q[1], -q[2], -q[3]]


def _canonical(q: list[float]) -> list[float]:
    return [-c for c in q] if q[0] < 0.0 else q


class Px4AttitudeController:
    """Attitude setpoint → rate setpoint → body torque, one call per control period (3-vectors
    and quaternions as Python floats inside: this runs on the twin's physics thread)."""

    def __init__(self, gains: Px4AttitudeGains) -> None:
        self.gains = gains
        yaw_w = gains.yaw_weight
        p = [float(k) for k in gains.attitude_p]
        if yaw_w > 1e-4:  # PX4 compensates the yaw-weight rescaling of the error
            p[2] /= yaw_w
        self._p = p
        self._rate_max = [math.radians(r) for r in gains.rate_max_deg_s]
        self._kp = [float(k) for k in gains.rate_p]
        self._ki = [float(k) for k in gains.rate_i]
        self._kd = [float(k) for k in gains.rate_d]
        self._int_lim = [float(k) for k in gains.rate_int_lim]
        self._torque_per_unit = [float(k) for k in gains.torque_per_unit_Nm]
        self._integral = [0.0, 0.0, 0.0]
        self._last_rate: list[float] | None = None

    def reset(self) -> None:
        """Clear the rate integrator and the derivative memory."""
        self._integral = [0.0, 0.0, 0.0]
        self._last_rate = None

    def rate_setpoint(self, q_W_B: np.ndarray, q_sp_W_B: np.ndarray) -> np.ndarray:
        """Body rate setpoint (rad/s, B) for attitude ``q_W_B`` and setpoint ``q_sp_W_B``
        (unit quaternions, w first): PX4 AttitudeControl::update."""
        q = _unit(q_W_B)
        qd = _unit(q_sp_W_B)
        qd_red = _quat_from_two_vectors(_body_z(q), _body_z(qd))
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd  # thrust axes opposite: full attitude control
        else:
            qd_red = quat_multiply(qd_red, q).tolist()  # world-frame tilt applied to the attitude
        q_dyaw = _canonical(quat_multiply(_conj(qd_red), qd).tolist())
        w = min(max(q_dyaw[0], -1.0), 1.0)
        z = min(max(q_dyaw[3], -1.0), 1.0)
        yaw_w = self.gains.yaw_weight
        qd = quat_multiply(qd_red, (math.cos(yaw_w * math.acos(w)), 0.0, 0.0,
                                    math.sin(yaw_w * math.asin(z))))
        qe = _canonical(quat_multiply(_conj(q), qd).tolist())
        return np.array([min(max(2.0 * e * k, -m), m)
                         for e, k, m in zip(qe[1:], self._p, self._rate_max, strict=True)])

    def torque(self, rate_sp: np.ndarray, omega_B: np.ndarray, dt_s: float, *,
               integrate: bool) -> np.ndarray:
        """Body torque (N·m, B) from the rate PID (PX4 RateControl::update), D on the measured
        angular acceleration; the integrator runs only when ``integrate`` (PX4 freezes it while
        landed) and not into a saturated output."""
        rate = np.asarray(rate_sp, dtype=float).tolist()
        omega = np.asarray(omega_B, dtype=float).tolist()
        last, self._last_rate = self._last_rate, omega
        out = []
        for i in range(3):
            error = rate[i] - omega[i]
            accel = 0.0 if last is None or dt_s <= 0.0 else (omega[i] - last[i]) / dt_s
            raw = self._kp[i] * error + self._integral[i] - self._kd[i] * accel
            out.append(min(max(raw, -1.0), 1.0) * self._torque_per_unit[i])
            if not integrate or dt_s <= 0.0:
                continue
            if (raw > 1.0 and error > 0.0) or (raw < -1.0 and error < 0.0):
                continue  # anti-windup: do not integrate further into saturation
            shaping = max(0.0, 1.0 - (error / math.radians(400.0)) ** 2)
            value = self._integral[i] + shaping * self._ki[i] * error * dt_s
            self._integral[i] = min(max(value, -self._int_lim[i]), self._int_lim[i])
        return np.array(out)

    def update(self, q_W_B: np.ndarray, omega_B: np.ndarray, q_sp_W_B: np.ndarray, dt_s: float,
               *, integrate: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(body torque N·m, body rate setpoint rad/s) for one control period of ``dt_s`` s."""
        rate_sp = self.rate_setpoint(q_W_B, q_sp_W_B)
        return self.torque(rate_sp, omega_B, dt_s, integrate=integrate), rate_sp


def attitude_from_thrust_axis(b3_W: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of B in W whose z axis is the unit vector ``b3_W`` and whose x axis
    points along ``yaw_rad`` (rad, about +z_W) as far as the tilt allows (PX4 bodyzToAttitude)."""
    y_c = np.array([-math.sin(yaw_rad), math.cos(yaw_rad), 0.0])
    b1 = cross(y_c, b3_W)
    n = np.linalg.norm(b1)
    b1 = b1 / n if n > 1e-6 else np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    b2 = cross(b3_W, b1)
    return R_to_quat(np.column_stack([b1, b2, b3_W]))


def yaw_of(q_W_B: np.ndarray) -> float:
    """Heading (rad, about +z_W) of the body x axis."""
    R = quat_to_R(q_W_B)
    return math.atan2(R[1, 0], R[0, 0])


class Px4PositionController:
    """Position (and descent) setpoint → attitude setpoint and thrust, for a vehicle of known
    mass: v_sp = P_pos·(p_sp − p) (v_sp,z replaced in a descent), a = P_vel·(v_sp − v),
    F = m·(a + g·e_z) with its tilt limited."""

    def __init__(self, gains: Px4PositionGains, mass_kg: float, gravity_m_s2: float = 9.81) -> None:
        require(mass_kg > 0.0, "mass_kg", mass_kg, "must be > 0")
        self.gains = gains
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2
        self._tan_tilt_max = math.tan(math.radians(gains.tilt_max_deg))

    def update(self, p_W_B: np.ndarray, v_W_B: np.ndarray, p_sp_W: np.ndarray, yaw_sp_rad: float,
               *, descend: bool = False, hold_horizontal: bool = True
               ) -> tuple[np.ndarray, float]:
        """(attitude setpoint quaternion of B in W, thrust N) to hold ``p_sp_W`` (m, W) with
        heading ``yaw_sp_rad``; ``descend`` replaces the vertical hold by a descent at the
        landing speed; ``hold_horizontal`` False holds the altitude only, with no horizontal
        acceleration (ALTCTL with the sticks centred: level, drifting)."""
        g = self.gains
        e = p_sp_W - p_W_B
        v_sp = np.array([g.pos_p_xy * e[0], g.pos_p_xy * e[1], g.pos_p_z * e[2]])
        if descend:
            v_sp[2] = -g.land_speed_m_s
        a = np.array([g.vel_p_xy, g.vel_p_xy, g.vel_p_z]) * (v_sp - v_W_B)
        if not hold_horizontal:
            a[:2] = 0.0
        force = self.mass_kg * (a + np.array([0.0, 0.0, self.gravity_m_s2]))
        force[2] = max(force[2], 0.1 * self.mass_kg * self.gravity_m_s2)
        horizontal = math.hypot(force[0], force[1])
        limit = force[2] * self._tan_tilt_max
        if horizontal > limit:
            force[:2] *= limit / horizontal
        thrust_N = float(np.linalg.norm(force))
        return attitude_from_thrust_axis(force / thrust_N, yaw_sp_rad), thrust_N
