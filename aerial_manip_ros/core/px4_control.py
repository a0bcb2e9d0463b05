"""PX4's multicopter flight controllers, in the plant's frames: no I/O, no clock.

- :class:`Px4AttitudeController`: PX4's ``mc_att_control`` (quaternion attitude P with
  reduced-attitude/yaw weighting, AttitudeControl.cpp) feeding ``mc_rate_control`` (rate PID with
  the integrator shaping and limits of RateControl.cpp). PX4's rate loop outputs a normalized
  torque in [−1, 1] per axis for its mixer; here that output is scaled to N·m by
  ``torque_per_unit_Nm``, which stands in for the mixer and motors.
- :class:`Px4PositionControl`: PX4's ``mc_pos_control`` (PositionControl.cpp) as a ground
  station would fly it: P on position with velocity feed-forward and PX4's velocity limits, PID
  on velocity (D on the measured, low-pass filtered acceleration) with PX4's anti-windup (the
  vertical integrator frozen while the thrust saturates in the error's direction and bounded to
  ±g, tracking anti-windup horizontally), acceleration feed-forward, the tilt limit and the
  thrust saturation with vertical priority. The baseline controller of :mod:`.baseline` uses it.
- :class:`Px4PositionController`: the position hold and landing descent of the PX4 emulator's
  AUTO.LOITER, AUTO.LAND and, with the sticks centred, POSCTL (position hold) and ALTCTL
  (altitude hold, attitude level), a cascade P (position) → P (velocity) → acceleration → thrust
  vector, as PX4's ``mc_pos_control`` without its velocity integrators (it uses the true mass, so
  there is no hover-thrust error to integrate out).

Hover-thrust normalization: PX4 turns an acceleration into a normalized thrust with the hover
thrust T_h (MPC_THR_HOVER, or its estimate): u = T_h·(a_z + g)/g. Here thrust is in newtons, so
the hover thrust is the weight m·g of the vehicle's mass ``mass_kg`` and the scale T_h/g is m: a
wrong m is a wrong T_h, which PX4's vertical integrator absorbs (within its ±g bound).

Everything is in W = ENU and B = FLU; PX4 works in NED/FRD. The control laws are invariant under
that change of frames (the per-axis gains are symmetric in sign; PX4's "up" and "down" limits
are named here for what they limit), so they act as PX4's do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import param, require
from .rotations import R_to_quat, cross, quat_multiply, quat_to_R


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
class _Px4CascadeGains:
    """The P gains and tilt limit that every PX4 position cascade here shares (PX4's defaults)."""

    pos_p_xy: float = param(0.95, units="1/s", positive=True, description="MPC_XY_P")
    vel_p_xy: float = param(1.8, units="1/s", positive=True, description="MPC_XY_VEL_P_ACC")
    pos_p_z: float = param(1.0, units="1/s", positive=True, description="MPC_Z_P")
    vel_p_z: float = param(4.0, units="1/s", positive=True, description="MPC_Z_VEL_P_ACC")
    tilt_max_deg: float = param(45.0, units="deg", min=1.0, max=89.0,
                                description="MPC_TILTMAX_AIR: largest tilt of the thrust")


@dataclass(frozen=True)
class Px4PositionGains(_Px4CascadeGains):
    """Gains of the emulator's hold and landing (defaults: PX4's mc_pos_control)."""

    land_speed_m_s: float = param(0.7, units="m/s", positive=True,
                                  description="MPC_LAND_SPEED: descent speed of AUTO.LAND")


@dataclass(frozen=True)
class Px4PositionControlGains(_Px4CascadeGains):
    """PX4 PositionControl: velocity PID, limits and thrust saturation (defaults: PX4's; the
    thrust limits in newtons for the rig, PX4's MPC_THR_MIN 0.12 and MPC_THR_XY_MARG 0.3 of the
    rig's ≈ 74 N full thrust)."""

    vel_i_xy: float = param(0.4, units="1/s²", min=0.0, description="MPC_XY_VEL_I_ACC")
    vel_d_xy: float = param(0.2, min=0.0, description="MPC_XY_VEL_D_ACC (on the measured "
                                                      "acceleration, m/s² per m/s²)")
    vel_i_z: float = param(2.0, units="1/s²", min=0.0, description="MPC_Z_VEL_I_ACC")
    vel_d_z: float = param(0.0, min=0.0, description="MPC_Z_VEL_D_ACC (on the measured "
                                                     "acceleration, m/s² per m/s²)")
    vel_deriv_lp_hz: float = param(5.0, units="Hz", min=0.0,
                                   description="MPC_VELD_LP: low-pass cutoff of the velocity "
                                               "derivative of the D term (0: unfiltered)")
    vel_max_xy_m_s: float = param(12.0, units="m/s", positive=True,
                                  description="MPC_XY_VEL_MAX: horizontal velocity setpoint "
                                              "limit (the position term has priority over the "
                                              "feed-forward)")
    vel_max_up_m_s: float = param(3.0, units="m/s", positive=True,
                                  description="MPC_Z_VEL_MAX_UP: climb rate limit")
    vel_max_down_m_s: float = param(1.5, units="m/s", positive=True,
                                    description="MPC_Z_VEL_MAX_DN: descent rate limit")
    thrust_range_N: tuple[float, ...] = param((6.5, 70.0), length=2, units="N", min=0.0,
                                              description="MPC_THR_MIN, MPC_THR_MAX as forces: "
                                                          "collective thrust limits")
    thrust_xy_margin_N: float = param(22.0, units="N", min=0.0,
                                      description="MPC_THR_XY_MARG as a force: horizontal "
                                                  "thrust kept when the vertical saturates")
    decouple_acceleration: bool = param(True, description="MPC_ACC_DECOUPLE: tilt from the "
                                                          "horizontal acceleration and g only")

    def __post_init__(self) -> None:
        require(self.thrust_range_N[0] < self.thrust_range_N[1], "thrust_range_N",
                self.thrust_range_N, "lower bound must be below the upper bound")
        require(self.thrust_xy_margin_N < self.thrust_range_N[1], "thrust_xy_margin_N",
                self.thrust_xy_margin_N, f"must be below the upper thrust limit "
                                         f"({self.thrust_range_N[1]} N)")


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


def limit_tilt(b3_W: np.ndarray, tilt_max_rad: float) -> np.ndarray:
    """The unit vector ``b3_W`` tilted back toward +z_W to at most ``tilt_max_rad`` from it,
    keeping its horizontal direction (PX4 ControlMath::limitTilt)."""
    if b3_W[2] >= math.cos(tilt_max_rad):
        return b3_W
    h = math.hypot(b3_W[0], b3_W[1])
    cx, cy = (b3_W[0] / h, b3_W[1] / h) if h > 1e-9 else (1.0, 0.0)
    s = math.sin(tilt_max_rad)
    return np.array([s * cx, s * cy, math.cos(tilt_max_rad)])


def constrain_xy(v0: np.ndarray, v1: np.ndarray, max_norm: float) -> np.ndarray:
    """v0 + s·v1 with the largest s ∈ [0, 1] whose norm is within ``max_norm``; v0 alone
    scaled to ``max_norm`` if it is already longer (PX4 ControlMath::constrainXY: the first
    vector has priority)."""
    total = v0 + v1
    if float(total @ total) <= max_norm * max_norm:
        return total
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= max_norm:
        return v0 * (max_norm / n0)
    a, b, c = float(v1 @ v1), 2.0 * float(v0 @ v1), n0 * n0 - max_norm * max_norm
    s = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)  # |v0 + s·v1| = max_norm, s > 0
    return v0 + s * v1


@dataclass(frozen=True)
class Px4PositionControlState:
    """What :class:`Px4PositionControl` carries between steps."""

    vel_int_m_s2: np.ndarray  # (3,) the velocity integrator, an acceleration
    v_prev_m_s: np.ndarray | None  # (3,) last measured velocity (None: no step yet)
    accel_m_s2: np.ndarray  # (3,) low-pass filtered velocity derivative


@dataclass(frozen=True)
class Px4PositionControlStatus:
    """The limits that bound the last step (for the diagnostics)."""

    velocity_limited: bool  # by the velocity limits
    tilt_limited: bool  # by the tilt limit
    thrust_asked_N: float  # collective thrust asked, before the thrust limits
    thrust_N: float  # collective thrust commanded


class Px4PositionControl:
    """PX4 PositionControl::update for a vehicle of nominal mass ``mass_kg``: position, velocity
    and acceleration setpoints → thrust vector F_W (N, W). No adaptation: the integrators absorb
    what the nominal mass and the model miss."""

    def __init__(self, gains: Px4PositionControlGains, mass_kg: float,
                 gravity_m_s2: float = 9.81) -> None:
        require(mass_kg > 0.0, "mass_kg", mass_kg, "must be > 0")
        self.gains = gains
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2
        self._kp_pos = np.array([gains.pos_p_xy, gains.pos_p_xy, gains.pos_p_z])
        self._kp = np.array([gains.vel_p_xy, gains.vel_p_xy, gains.vel_p_z])
        self._ki = np.array([gains.vel_i_xy, gains.vel_i_xy, gains.vel_i_z])
        self._kd = np.array([gains.vel_d_xy, gains.vel_d_xy, gains.vel_d_z])
        self._tilt_max = math.radians(gains.tilt_max_deg)
        self._state = Px4PositionControlState(np.zeros(3), None, np.zeros(3))
        self.status: Px4PositionControlStatus | None = None

    def state(self) -> Px4PositionControlState:
        return self._state

    def with_state(self, state: Px4PositionControlState) -> Px4PositionControl:
        """A copy of this controller carrying ``state``."""
        other = Px4PositionControl(self.gains, self.mass_kg, self.gravity_m_s2)
        other._state = state
        return other

    def reset(self) -> None:
        """Clear the integrator and the derivative memory."""
        self._state = Px4PositionControlState(np.zeros(3), None, np.zeros(3))

    def thrust_vector(self, a_W: np.ndarray) -> tuple[np.ndarray, bool, float]:
        """(F_W in N, tilt limited, collective thrust asked in N) for the acceleration setpoint
        ``a_W`` (m/s², W), before the upper thrust limit (PX4 _accelerationControl): the thrust
        axis along (a_x, a_y, g) (with + a_z unless decoupled) limited in tilt, its vertical
        part m·(a_z + g), the collective thrust at least the lower thrust limit."""
        g = self.gravity_m_s2
        z = g if self.gains.decouple_acceleration else g + float(a_W[2])
        axis = np.array([float(a_W[0]), float(a_W[1]), z])
        axis = axis / float(np.linalg.norm(axis))
        b3 = limit_tilt(axis, self._tilt_max)
        asked = self.mass_kg * (float(a_W[2]) + g) / float(b3[2])
        return b3 * max(asked, self.gains.thrust_range_N[0]), b3 is not axis, asked

    def update(self, dt_s: float, p_W_B: np.ndarray, v_W_B: np.ndarray, p_sp_W: np.ndarray,
               v_ff_W: np.ndarray, a_ff_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(thrust vector F_W in N, velocity setpoint in m/s) for one step of ``dt_s`` s from the
        measured position and velocity and the setpoint's position, velocity and acceleration
        (feed-forward), all in W."""
        gn = self.gains
        g = self.gravity_m_s2
        st = self._state
        v_sp_pos = self._kp_pos * (p_sp_W - p_W_B)
        v_sp = v_ff_W + v_sp_pos
        v_sp[:2] = constrain_xy(v_sp_pos[:2], v_ff_W[:2], gn.vel_max_xy_m_s)
        v_sp[2] = min(max(v_sp[2], -gn.vel_max_down_m_s), gn.vel_max_up_m_s)
        velocity_limited = bool(np.any(np.abs(v_sp - v_ff_W - v_sp_pos) > 1e-12))
        accel = st.accel_m_s2
        if st.v_prev_m_s is not None and dt_s > 0.0:
            raw = (v_W_B - st.v_prev_m_s) / dt_s
            alpha = (1.0 if gn.vel_deriv_lp_hz <= 0.0
                     else dt_s / (dt_s + 1.0 / (2.0 * math.pi * gn.vel_deriv_lp_hz)))
            accel = accel + alpha * (raw - accel)
        vel_int = st.vel_int_m_s2.copy()
        vel_int[2] = min(max(vel_int[2], -g), g)
        e_v = v_sp - v_W_B
        a_sp = a_ff_W + self._kp * e_v + vel_int - self._kd * accel
        F, tilt_limited, thrust_asked = self.thrust_vector(a_sp)
        f_min, f_max = gn.thrust_range_N
        if (F[2] <= f_min and e_v[2] <= 0.0) or (F[2] >= f_max and e_v[2] >= 0.0):
            e_v[2] = 0.0  # vertical anti-windup
        f_xy = math.hypot(F[0], F[1])
        F[2] = min(F[2], math.sqrt(f_max * f_max - min(f_xy, gn.thrust_xy_margin_N) ** 2))
        f_xy_max = math.sqrt(max(f_max * f_max - F[2] * F[2], 0.0))
        if f_xy > f_xy_max:
            F[:2] *= f_xy_max / f_xy
        a_xy_produced = F[:2] / self.mass_kg
        if float(a_sp[:2] @ a_sp[:2]) > float(a_xy_produced @ a_xy_produced):
            # tracking anti-windup: the integrator unwinds the saturated part
            e_v[:2] -= (2.0 / gn.vel_p_xy) * (a_sp[:2] - a_xy_produced)
        self._state = Px4PositionControlState(vel_int + self._ki * e_v * dt_s, v_W_B.copy(),
                                              accel)
        self.status = Px4PositionControlStatus(velocity_limited, tilt_limited, thrust_asked,
                                               float(np.linalg.norm(F)))
        return F, v_sp


class Px4PositionController:
    """Position (and descent) setpoint → attitude setpoint and thrust, for a vehicle of known
    mass: v_sp = P_pos·(p_sp − p) (v_sp,z replaced in a descent), a = P_vel·(v_sp − v),
    F = m·(a + g·e_z) with its tilt limited."""

    def __init__(self, gains: Px4PositionGains, mass_kg: float, gravity_m_s2: float = 9.81) -> None:
        require(mass_kg > 0.0, "mass_kg", mass_kg, "must be > 0")
        self.gains = gains
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2
        self._tilt_max = math.radians(gains.tilt_max_deg)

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
        b3 = limit_tilt(force / float(np.linalg.norm(force)), self._tilt_max)
        return attitude_from_thrust_axis(b3, yaw_sp_rad), float(force[2] / b3[2])
