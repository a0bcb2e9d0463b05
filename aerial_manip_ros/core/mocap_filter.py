"""MOCAP state estimator: pose samples of a rigid body → filtered pose, twist and covariances.

Frames. The MOCAP system reports the pose of its rigid body Bm in its own frame M. A fixed
transform (:class:`MocapFrameConfig`) maps both to the world W (ENU, z up) and the body B (FLU):

    R_W_M = Rz(yaw_offset_rad)·C_W_M,        p_W_B = R_W_M·p_M + offset_m,
    R_W_B = R_W_M·R_M_Bm·C_Bm_B,             q_W_B = q_W_M ⊗ q_M_Bm ⊗ q_Bm_B,

where (C_W_M, C_Bm_B) is a fixed change of axes chosen by ``frame``:

* ``enu``: M is ENU and the rigid body's axes are FLU: C_W_M = C_Bm_B = I.
* ``motive_z_up``: OptiTrack Motive streaming with "Up Axis: Z". Motive frames are right-handed,
  so M is (x, y horizontal, z up) and the rigid body's axes, created with the vehicle level and
  its nose along Motive +x, are FLU: the same as ``enu`` (heading alignment: ``yaw_offset_rad``).
* ``motive_y_up``: Motive's default "Up Axis: Y": x horizontal, y up, z = x × y horizontal.
  C_W_M = Rx(+π/2), i.e. (x_W, y_W, z_W) = (x_M, −z_M, y_M). A Motive rigid body uses the same
  Y-up axes for itself (identity orientation = its axes along Motive's when it was created), so
  the body side gets the same relabelling: C_Bm_B = C_W_Mᵀ, R_W_B = C_W_M·R_M_Bm·C_W_Mᵀ
  (yaw offset aside). Body forward x_B is the rigid body's +x, up z_B its +y, left y_B its −z;
  a vehicle level with its nose along Motive +x and identity Motive orientation comes out with
  identity attitude in W.
* ``ned``: M is NED and the rigid body's axes are FRD (PX4, some Vicon setups):
  C_W_M = [[0, 1, 0], [1, 0, 0], [0, 0, −1]] and C_Bm_B = diag(1, −1, −1), the same conversion
  as :func:`~aerial_manip_ros.core.rotations.quat_ned_frd_to_enu_flu`.

``offset_m`` is the origin of M in W (m, in W); the rigid body's pivot is taken to be the body
origin B.

Filter (all times are the samples' stamps, in s; arrival time plays no part):

* position: per axis, a constant-velocity Kalman filter on (p, v) with continuous white
  acceleration noise of density ``accel_noise_m_s2_rtHz`` = √q, discretized exactly for the
  sample's Δt: Q = q·[[Δt³/3, Δt²/2], [Δt²/2, Δt]]. The three axes share one 2×2 covariance;
* attitude: an error-state Kalman filter on (δθ, ω_B), q_true = q̂ ⊗ exp(δθ) with δθ in B, and
  the constant-body-rate model q_{k+1} = q_k ⊗ exp(ω_B·Δt), with white angular acceleration
  noise of density ``angular_accel_noise_rad_s2_rtHz``. The innovation is the rotation vector
  log(q̂⁻¹ ⊗ q_meas) taken along the shorter arc, so q and −q are the same measurement.

Rejections (a rejected sample never changes the state; :meth:`MocapFilter.update` never
raises): malformed input, non-finite values, a zero quaternion, a stamp not after the last
accepted one, a frozen pose (below), a position innovation |p_meas − p_pred| > ``gate_m`` and an
attitude innovation angle beyond the attitude gate: ``gate_rad`` or, where the prediction is
less certain than that (after a dropout: the model's spread grows with Δt³), 5 σ of the
predicted innovation (√ of the largest diagonal entry of S = P_δθ + R). A body rate estimated
from noisy poses may turn the prediction by 0.4 rad over a 0.2 s dropout, where the model
(``angular_accel_noise_rad_s2_rtHz`` = 20) allows about 1 rad (σ): a fixed gate rejected the
poses after such a dropout until ``max_dt_s``. The position gate stays fixed (a marker swap is a
real jump, however long the gap).

(Re-)initialization (the sample is taken as it is, without gating; velocity and body rate start
at zero with the ``init_*_std`` σ, so the first estimate after a gap never carries a velocity
differenced across it; :attr:`MocapUpdate.reinitialized` says why):

* the first sample, and a sample more than ``max_dt_s`` after the last accepted one: a dropout
  that long forgets the state. This is also how the filter recovers after rejecting a real,
  sustained jump (the rigid body re-identified) for that long;
* a new time base: stamps that keep going back (each after the one before, all before the last
  accepted one, e.g. a MOCAP server restarted or its host's clock stepped back) are rejected
  until they span more than ``max_dt_s`` of their own; that sample then initializes on them. A
  stamp before the last accepted one is never fused: the filter would run backwards;
* a clock that stepped back by less than ``max_dt_s`` and caught up: after two or more
  consecutive backwards stamps, the first one after the last accepted re-initializes, because
  the stamps of the overlap understate the time that passed (a velocity estimated across it
  would be too large by the step over one frame). A single late frame (delivered out of order)
  is only rejected;
* the end of a frozen stream. A MOCAP that has lost its rigid body can keep sending its last
  pose with new stamps (VRPN has no tracking-valid flag): poses bit-identical in position and
  quaternion for longer than ``frozen_after_s`` (of their stamps) are rejected as frozen; the
  first one that differs initializes again (the frozen samples fused before the threshold have
  pulled the velocity towards zero). A real MOCAP has sensor noise in every digit of its
  output, so two consecutive poses are never equal bit for bit; a noise-free source (a
  simulation with its MOCAP noise at zero, a test publishing a fixed pose) is not a MOCAP and
  needs ``frozen_after_s = 0`` (off).

Covariances follow nav_msgs/Odometry ordering (x, y, z, rotation about x, y, z): the pose
covariance is [p_W_B (W), attitude error about the axes of W]; the twist covariance is
[v_W_B (W), ω_B (B)]. Position and attitude are filtered independently, so the off-diagonal
3×3 blocks are zero. :meth:`MocapEstimate.twist_in_body` gives the twist in B for an Odometry
whose child frame is the body.

The filter's state is a value (:class:`MocapFilterState`: the means, covariances and the
bookkeeping of the rejections): :meth:`MocapFilter.state` gives it, :meth:`MocapFilter.with_state`
returns a new filter with it (counters carried over, the original unchanged), so that an offline
replay can start the filter from a recorded estimate.
"""

from __future__ import annotations

import copy
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .adaptive import frozen_copy
from .params import param, require, section
from .rotations import R_to_quat, quat_multiply, quat_to_R, rot_x, rot_z

REASON_MALFORMED = "malformed input"
REASON_NON_FINITE = "non-finite value"
REASON_ZERO_QUATERNION = "zero quaternion"
REASON_BACKWARDS = "stamp went backwards"
REASON_DUPLICATE = "duplicate stamp"
REASON_FROZEN = "frozen pose"
REASON_POSITION_JUMP = "position jump"
REASON_ATTITUDE_JUMP = "attitude jump"
REJECT_REASONS = (REASON_MALFORMED, REASON_NON_FINITE, REASON_ZERO_QUATERNION, REASON_BACKWARDS,
                  REASON_DUPLICATE, REASON_FROZEN, REASON_POSITION_JUMP, REASON_ATTITUDE_JUMP)

INIT_FIRST = "first sample"
INIT_GAP = "gap longer than max_dt_s"
INIT_TIME_BASE = "new time base"
INIT_CLOCK_STEP = "stamps went back"
INIT_UNFROZEN = "end of a frozen stream"
INIT_REASONS = (INIT_FIRST, INIT_GAP, INIT_TIME_BASE, INIT_CLOCK_STEP, INIT_UNFROZEN)
"""Why a sample (re-)initialized the filter (:attr:`MocapUpdate.reinitialized`)."""

_MIN_QUAT_NORM = 1e-6
_I2, _I3, _I6 = np.identity(2), np.identity(3), np.identity(6)
# Q of the attitude model is q·(Δt³/3·_Q_DT3 + Δt²/2·_Q_DT2 + Δt·_Q_DT1)
_Q_DT3 = np.zeros((6, 6))
_Q_DT3[:3, :3] = _I3
_Q_DT2 = np.zeros((6, 6))
_Q_DT2[:3, 3:] = _Q_DT2[3:, :3] = _I3
_Q_DT1 = np.zeros((6, 6))
_Q_DT1[3:, 3:] = _I3
_UPPER_RIGHT_DIAGONAL = ((0, 1, 2), (3, 4, 5))  # F[:3, 3:] = Δt·I
_GATE_SIGMAS = 5.0  # a gate closer than this many measurement σ would reject good samples

# (C_W_M, C_Bm_B) per ``frame``; see the module docstring
_AXES = {
    "enu": (np.identity(3), np.identity(3)),
    "motive_z_up": (np.identity(3), np.identity(3)),
    "motive_y_up": (rot_x(0.5 * math.pi), rot_x(-0.5 * math.pi)),
    "ned": (np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
            np.diag([1.0, -1.0, -1.0])),
}


@dataclass(frozen=True)
class MocapFrameConfig:
    """The fixed transform from the MOCAP frame M (and rigid body Bm) to W (ENU) and B (FLU)."""

    frame: str = param("motive_y_up", choices=tuple(_AXES),
                       description="axes of M and of the rigid body (see mocap_filter)")
    yaw_offset_rad: float = param(0.0, units="rad", min=-math.pi, max=math.pi,
                                  description="rotation of M about z_W, after the change of axes")
    offset_m: tuple[float, ...] = param((0.0, 0.0, 0.0), length=3, units="m",
                                        description="origin of M in W, in W")


@dataclass(frozen=True)
class MocapFilterConfig:
    """Noise model, gates and timing of the MOCAP state estimator."""

    transform: MocapFrameConfig = section(MocapFrameConfig, "MOCAP frame M → world W")
    position_std_m: float = param(0.001, units="m", positive=True,
                                  description="MOCAP position noise σ, per axis")
    attitude_std_rad: float = param(0.01, units="rad", positive=True,
                                    description="MOCAP attitude noise σ, per axis")
    accel_noise_m_s2_rtHz: float = param(2.0, units="m/s²/√Hz", positive=True,
                                         description="white acceleration noise density")
    angular_accel_noise_rad_s2_rtHz: float = param(
        20.0, units="rad/s²/√Hz", positive=True,
        description="white angular acceleration noise density (body frame)")
    init_speed_std_m_s: float = param(1.0, units="m/s", positive=True,
                                      description="velocity σ at (re-)initialization, per axis")
    init_rate_std_rad_s: float = param(1.0, units="rad/s", positive=True,
                                       description="body rate σ at (re-)initialization, per axis")
    gate_m: float = param(0.2, units="m", positive=True,
                          description="largest accepted |position innovation|")
    gate_rad: float = param(0.5, units="rad", positive=True, max=math.pi,
                            description="largest accepted attitude innovation angle")
    stale_after_s: float = param(0.1, units="s", positive=True,
                                 description="an estimate older than this is stale")
    max_dt_s: float = param(0.5, units="s", positive=True, description=(
        "a longer gap re-initializes on the next sample; stamps going back for longer start a "
        "new time base"))
    frozen_after_s: float = param(0.25, units="s", min=0.0, description=(
        "the same pose, bit for bit, with new stamps for longer than this is a frozen MOCAP: "
        "rejected until it changes; 0: off (noise-free sources)"))

    def __post_init__(self) -> None:
        require(self.gate_m >= _GATE_SIGMAS * self.position_std_m, "gate_m", self.gate_m,
                f"must be at least {_GATE_SIGMAS:g} position_std_m")
        require(self.gate_rad >= _GATE_SIGMAS * self.attitude_std_rad, "gate_rad", self.gate_rad,
                f"must be at least {_GATE_SIGMAS:g} attitude_std_rad")


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation vector ``rotvec`` (rad)."""
    x, y, z = np.asarray(rotvec, dtype=float).tolist()
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-8:
        q = np.array([1.0, 0.5 * x, 0.5 * y, 0.5 * z])
        return q / math.sqrt(float(q @ q))
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), s * x, s * y, s * z])


def quat_log(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation vector (rad, angle in [0, π]) of a unit quaternion; q and −q give the same."""
    w = float(q_wxyz[0])
    v = np.asarray(q_wxyz[1:], dtype=float)
    if w < 0.0:
        w, v = -w, -v
    s = math.sqrt(float(v @ v))
    if s < 1e-12:
        return 2.0 * v / max(w, 1e-12)
    return (2.0 * math.atan2(s, w) / s) * v


def _quat_conj(q_wxyz: np.ndarray) -> np.ndarray:
    return np.array([q_wxyz[0], -q_wxyz[1], -q_wxyz[2], -q_wxyz[3]])


class MocapFrameTransform:
    """Applies :class:`MocapFrameConfig`: (p_M, q_M_Bm) → (p_W_B, q_W_B)."""

    def __init__(self, config: MocapFrameConfig) -> None:
        self.config = config
        C_W_M, C_Bm_B = _AXES[config.frame]
        self.R_W_M = rot_z(config.yaw_offset_rad) @ C_W_M
        self.quat_W_M_wxyz = R_to_quat(self.R_W_M)
        self.quat_Bm_B_wxyz = R_to_quat(C_Bm_B)
        self.offset_m = np.array(config.offset_m, dtype=float)

    def apply(self, p_M: np.ndarray, quat_M_Bm_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_W_B in m, q_W_B (w, x, y, z)) of a MOCAP pose; the quaternion's norm is kept."""
        p_W_B = self.R_W_M @ p_M + self.offset_m
        quat_W_B = quat_multiply(quat_multiply(self.quat_W_M_wxyz, quat_M_Bm_wxyz),
                                 self.quat_Bm_B_wxyz)
        return p_W_B, quat_W_B


@dataclass(frozen=True, eq=False)
class MocapFilterState:
    """Everything the filter's next outputs depend on (arrays read-only)."""

    stamp_s: float | None  # of the last accepted sample; None: not initialized
    p_W_B: np.ndarray  # (3,) m, in W
    v_W_B: np.ndarray  # (3,) m/s, in W
    P_pos: np.ndarray  # (2, 2) covariance of (p, v), shared by the three axes
    quat_W_B_wxyz: np.ndarray  # (4,) unit quaternion
    omega_B: np.ndarray  # (3,) rad/s, in B
    P_att: np.ndarray  # (6, 6) covariance of (δθ_B, ω_B)
    back_run: tuple[float, float, int] | None  # backwards stamps in a row: first, newest, count
    back_pending: bool  # a run of ≥ 2 seen: the next forward sample re-initializes
    run_pose: tuple[np.ndarray, np.ndarray] | None  # newest forward pose as given (p_M, q_M)
    run_first_s: float  # stamps of the first and newest sample of that pose
    run_last_s: float
    frozen: bool  # a sample of the current run was rejected as frozen


@dataclass(frozen=True)
class MocapUpdate:
    """Outcome of one MOCAP sample."""

    accepted: bool
    reason: str | None  # one of REJECT_REASONS when rejected, else None
    reinitialized: str | None = None  # why the sample (re-)initialized (INIT_REASONS), else None
    innovation_m: float = math.nan  # |p_meas − p_pred| in m, when computed
    innovation_rad: float = math.nan  # attitude innovation angle in rad, when computed


@dataclass(frozen=True)
class MocapEstimate:
    """Filtered state at ``stamp_s``: W is ENU, B is FLU; covariances in Odometry order."""

    stamp_s: float  # s, the time the state refers to (stamp base)
    p_W_B: np.ndarray  # (3,) m, in W
    v_W_B: np.ndarray  # (3,) m/s, in W
    quat_W_B_wxyz: np.ndarray  # (4,) unit quaternion
    omega_B: np.ndarray  # (3,) rad/s, in B
    pose_covariance: np.ndarray  # (6, 6) [p (m²), attitude error about W's axes (rad²)]
    twist_covariance: np.ndarray  # (6, 6) [v_W_B (m²/s², W), ω_B (rad²/s², B)]
    age_s: float  # now_s − time of the last accepted sample; 0 when now_s is not given
    stale: bool  # |age_s| > stale_after_s (a future stamp means the clocks disagree)

    def twist_in_body(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(v_B in m/s, ω_B in rad/s, 6×6 covariance) all in B, for an Odometry whose
        child_frame_id is the body."""
        R_B_W = quat_to_R(self.quat_W_B_wxyz).T
        cov = self.twist_covariance.copy()
        cov[:3, :3] = R_B_W @ cov[:3, :3] @ R_B_W.T
        return R_B_W @ self.v_W_B, self.omega_B.copy(), cov


class MocapFilter:
    """Filters MOCAP pose samples (in M) into pose and twist (in W/B), stamp-timed."""

    def __init__(self, config: MocapFilterConfig) -> None:
        self.config = config
        self.transform = MocapFrameTransform(config.transform)
        self._r_pos = config.position_std_m ** 2
        self._r_att = config.attitude_std_rad ** 2
        self._q_pos = config.accel_noise_m_s2_rtHz ** 2
        self._q_att = config.angular_accel_noise_rad_s2_rtHz ** 2
        self.accepted = 0
        self.initializations = 0
        self.initialized_by: Counter[str] = Counter()  # per INIT_REASONS
        self.rejected: Counter[str] = Counter()
        self.reset()

    # --- state ------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the state (the next valid sample initializes); counters are kept."""
        self._stamp_s: float | None = None
        self._x_pos = np.zeros((2, 3))  # rows p, v; columns x, y, z (W)
        self._P_pos = np.zeros((2, 2))  # shared by the three axes
        self._quat = np.array([1.0, 0.0, 0.0, 0.0])  # q_W_B
        self._omega_B = np.zeros(3)
        self._P_att = np.zeros((6, 6))  # (δθ_B, ω_B)
        # consecutive backwards stamps, each after the one before: (first, newest, count)
        self._back_run: tuple[float, float, int] | None = None
        self._back_pending = False  # a run of ≥ 2 seen: the next forward sample re-initializes
        # the newest forward pose as given (p, q), the stamps of its first and newest sample
        self._run_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._run_first_s = self._run_last_s = math.nan
        self._frozen = False  # a sample of the current run was rejected as frozen

    def state(self) -> MocapFilterState:
        """The filter's state, as a value (copies)."""
        run = self._run_pose
        return MocapFilterState(
            self._stamp_s, frozen_copy(self._x_pos[0]), frozen_copy(self._x_pos[1]),
            frozen_copy(self._P_pos), frozen_copy(self._quat), frozen_copy(self._omega_B),
            frozen_copy(self._P_att), self._back_run, self._back_pending,
            None if run is None else (frozen_copy(run[0]), frozen_copy(run[1])),
            self._run_first_s, self._run_last_s, self._frozen)

    def with_state(self, state: MocapFilterState) -> MocapFilter:
        """A new filter with this one's configuration and counters (copies) and ``state``
        (taken as given); this one is unchanged."""
        new = copy.copy(self)
        new.initialized_by = Counter(self.initialized_by)
        new.rejected = Counter(self.rejected)
        new._stamp_s = None if state.stamp_s is None else float(state.stamp_s)
        new._x_pos = np.array([state.p_W_B, state.v_W_B], dtype=float)
        new._P_pos = np.array(state.P_pos, dtype=float)
        new._quat = np.array(state.quat_W_B_wxyz, dtype=float)
        new._omega_B = np.array(state.omega_B, dtype=float)
        new._P_att = np.array(state.P_att, dtype=float)
        new._back_run, new._back_pending = state.back_run, state.back_pending
        run = state.run_pose
        new._run_pose = None if run is None else (np.array(run[0]), np.array(run[1]))
        new._run_first_s, new._run_last_s = state.run_first_s, state.run_last_s
        new._frozen = state.frozen
        return new

    @property
    def initialized(self) -> bool:
        return self._stamp_s is not None

    @property
    def frozen(self) -> bool:
        """The newest samples repeat one pose bit for bit for longer than ``frozen_after_s``."""
        return self._frozen

    @property
    def frozen_for_s(self) -> float:
        """How long (s, of the stamps) the frozen pose has been repeated; 0 when not
        frozen."""
        return self._run_last_s - self._run_first_s if self._frozen else 0.0

    @property
    def last_stamp_s(self) -> float | None:
        """Stamp of the last accepted sample (s), None before the first."""
        return self._stamp_s

    def counters(self) -> dict[str, int]:
        """Accepted, initializations (in all and per reason) and rejections per reason, for
        diagnostics."""
        out = {"accepted": self.accepted, "initializations": self.initializations}
        out.update({f"initialized: {r}": self.initialized_by[r] for r in INIT_REASONS})
        out.update({f"rejected: {r}": self.rejected[r] for r in REJECT_REASONS})
        return out

    # --- models -----------------------------------------------------------------------------

    def _predict_pos(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self._q_pos * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
        return F @ self._x_pos, F @ self._P_pos @ F.T + Q

    def _predict_att(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        dq = quat_exp(self._omega_B * dt)
        quat = quat_multiply(self._quat, dq)
        quat /= math.sqrt(float(quat @ quat))
        F = _I6.copy()
        F[:3, :3] = quat_to_R(dq).T  # δθ is in B, which turns by ω·Δt
        F[_UPPER_RIGHT_DIAGONAL] = dt
        Q = (self._q_att * dt ** 3 / 3.0) * _Q_DT3 + (self._q_att * dt ** 2 / 2.0) * _Q_DT2 \
            + (self._q_att * dt) * _Q_DT1
        return quat, F @ self._P_att @ F.T + Q

    # --- update -----------------------------------------------------------------------------

    def _reject(self, reason: str, innovation_m: float = math.nan,
                innovation_rad: float = math.nan) -> MocapUpdate:
        self.rejected[reason] += 1
        return MocapUpdate(False, reason, innovation_m=innovation_m,
                           innovation_rad=innovation_rad)

    def update(self, stamp_s: float, p_M: np.ndarray, quat_M_wxyz: np.ndarray) -> MocapUpdate:
        """Fuse one MOCAP sample: stamp (s, message time), position in M (m) and the rigid
        body's orientation in M (w, x, y, z; normalized here). Never raises; a rejected sample
        leaves the state as it was."""
        try:
            stamp = float(stamp_s)
            p_in = np.asarray(p_M, dtype=float).reshape(3)
            q_in = np.asarray(quat_M_wxyz, dtype=float).reshape(4)
        except (TypeError, ValueError):
            return self._reject(REASON_MALFORMED)
        if not (math.isfinite(stamp) and np.isfinite(p_in).all() and np.isfinite(q_in).all()):
            return self._reject(REASON_NON_FINITE)
        norm = math.sqrt(float(q_in @ q_in))
        if norm < _MIN_QUAT_NORM:
            return self._reject(REASON_ZERO_QUATERNION)
        p_W, quat_W = self.transform.apply(p_in, q_in / norm)
        quat_W /= math.sqrt(float(quat_W @ quat_W))

        if self._stamp_s is not None and stamp <= self._stamp_s:
            if stamp == self._stamp_s:
                return self._reject(REASON_DUPLICATE)
            if not self._went_back(stamp):
                return self._reject(REASON_BACKWARDS)
            self._start_run(stamp, p_in, q_in)
            return self._initialize(stamp, p_W, quat_W, INIT_TIME_BASE)
        self._back_run = None
        if self._repeated_for(stamp, p_in, q_in) > self.config.frozen_after_s > 0.0:
            self._frozen = True
            return self._reject(REASON_FROZEN)
        if self._stamp_s is None:
            return self._initialize(stamp, p_W, quat_W, INIT_FIRST)
        if stamp - self._stamp_s > self.config.max_dt_s:
            return self._initialize(stamp, p_W, quat_W, INIT_GAP)
        if self._back_pending:
            return self._initialize(stamp, p_W, quat_W, INIT_CLOCK_STEP)
        if self._frozen:
            return self._initialize(stamp, p_W, quat_W, INIT_UNFROZEN)

        dt = stamp - self._stamp_s
        x_pos, P_pos = self._predict_pos(dt)
        quat_pred, P_att = self._predict_att(dt)
        innov_p = p_W - x_pos[0]
        innov_m = math.sqrt(float(innov_p @ innov_p))
        innov_att = quat_log(quat_multiply(_quat_conj(quat_pred), quat_W))
        innov_rad = math.sqrt(float(innov_att @ innov_att))
        cfg = self.config
        if innov_m > cfg.gate_m:
            return self._reject(REASON_POSITION_JUMP, innov_m, innov_rad)
        s_att = max(P_att[0, 0], P_att[1, 1], P_att[2, 2]) + self._r_att
        if innov_rad > max(cfg.gate_rad, _GATE_SIGMAS * math.sqrt(s_att)):
            return self._reject(REASON_ATTITUDE_JUMP, innov_m, innov_rad)

        # position: scalar measurement per axis, H = [1, 0], Joseph form
        K = P_pos[:, 0] / (P_pos[0, 0] + self._r_pos)
        K_col = K[:, None]
        self._x_pos = x_pos + K_col * innov_p
        A = _I2.copy()
        A[:, 0] -= K
        P = A @ P_pos @ A.T + self._r_pos * (K_col * K)
        self._P_pos = 0.5 * (P + P.T)

        # attitude: H = [I, 0], R = σ²I
        S = P_att[:3, :3] + self._r_att * _I3
        K6 = np.linalg.solve(S, P_att[:3, :]).T  # P Hᵀ S⁻¹ (S and P symmetric)
        dx = K6 @ innov_att
        quat = quat_multiply(quat_pred, quat_exp(dx[:3]))
        self._quat = quat / math.sqrt(float(quat @ quat))
        self._omega_B = self._omega_B + dx[3:]
        A6 = _I6.copy()
        A6[:, :3] -= K6
        P6 = A6 @ P_att @ A6.T + self._r_att * (K6 @ K6.T)
        self._P_att = 0.5 * (P6 + P6.T)

        self._stamp_s = stamp
        self.accepted += 1
        return MocapUpdate(True, None, innovation_m=innov_m, innovation_rad=innov_rad)

    def _went_back(self, stamp: float) -> bool:
        """Track a backwards ``stamp`` in the run of consecutive ones; True once the run spans
        more than ``max_dt_s`` (a new time base)."""
        run = self._back_run
        if run is not None and stamp > run[1]:
            run = (run[0], stamp, run[2] + 1)
        else:
            run = (stamp, stamp, 1)
        self._back_run = run
        self._back_pending = self._back_pending or run[2] >= 2
        return run[1] - run[0] > self.config.max_dt_s

    def _start_run(self, stamp: float, p_in: np.ndarray, q_in: np.ndarray) -> None:
        self._run_pose = (p_in.copy(), q_in.copy())
        self._run_first_s = self._run_last_s = stamp

    def _repeated_for(self, stamp: float, p_in: np.ndarray, q_in: np.ndarray) -> float:
        """Track the pose of a forward sample; how long (s, of the stamps) it has been given
        bit for bit (0 for a new pose)."""
        run = self._run_pose
        if run is None or not (np.array_equal(run[0], p_in) and np.array_equal(run[1], q_in)):
            self._start_run(stamp, p_in, q_in)  # (a frozen flag is cleared by the
            return 0.0  # initialization that the new pose causes)
        self._run_last_s = stamp
        return stamp - self._run_first_s

    def _initialize(self, stamp: float, p_W: np.ndarray, quat_W: np.ndarray,
                    why: str) -> MocapUpdate:
        cfg = self.config
        self._x_pos = np.vstack([p_W, np.zeros(3)])
        self._P_pos = np.diag([self._r_pos, cfg.init_speed_std_m_s ** 2])
        self._quat = quat_W.copy()
        self._omega_B = np.zeros(3)
        self._P_att = np.diag([self._r_att] * 3 + [cfg.init_rate_std_rad_s ** 2] * 3)
        self._stamp_s = stamp
        self._back_run, self._back_pending, self._frozen = None, False, False
        self.accepted += 1
        self.initializations += 1
        self.initialized_by[why] += 1
        return MocapUpdate(True, None, reinitialized=why)

    # --- output -----------------------------------------------------------------------------

    def _make_estimate(self, stamp: float, x_pos: np.ndarray, P_pos: np.ndarray,
                       quat: np.ndarray, omega_B: np.ndarray, P_att: np.ndarray,
                       now_s: float | None) -> MocapEstimate:
        assert self._stamp_s is not None
        R_W_B = quat_to_R(quat)
        pose = np.zeros((6, 6))
        pose[:3, :3] = P_pos[0, 0] * _I3
        pose[3:, 3:] = R_W_B @ P_att[:3, :3] @ R_W_B.T  # δθ_W = R_W_B·δθ_B
        twist = np.zeros((6, 6))
        twist[:3, :3] = P_pos[1, 1] * _I3
        twist[3:, 3:] = P_att[3:, 3:]
        age = 0.0 if now_s is None else float(now_s) - self._stamp_s
        stale = now_s is not None and not abs(age) <= self.config.stale_after_s
        return MocapEstimate(stamp_s=stamp, p_W_B=x_pos[0].copy(), v_W_B=x_pos[1].copy(),
                             quat_W_B_wxyz=quat.copy(), omega_B=omega_B.copy(),
                             pose_covariance=pose, twist_covariance=twist, age_s=age,
                             stale=stale)

    def estimate(self, now_s: float | None = None) -> MocapEstimate | None:
        """The filtered state at the last accepted stamp, None before the first sample.
        ``now_s`` (s, same clock as the stamps) only sets ``age_s`` and ``stale``."""
        if self._stamp_s is None:
            return None
        return self._make_estimate(self._stamp_s, self._x_pos, self._P_pos, self._quat,
                                   self._omega_B, self._P_att, now_s)

    def predict(self, now_s: float) -> MocapEstimate | None:
        """The state extrapolated to ``now_s`` (s, stamp clock) by the filter's models:
        p + v·Δt, q ⊗ exp(ω_B·Δt), covariances grown by the process noise; None before the first
        sample. Δt is clipped to [0, stale_after_s]: a stale estimate (see ``stale``) is not
        extrapolated any further, and a sample from the future is not extrapolated back."""
        if self._stamp_s is None:
            return None
        dt = min(max(float(now_s) - self._stamp_s, 0.0), self.config.stale_after_s)
        x_pos, P_pos = self._predict_pos(dt)
        quat, P_att = self._predict_att(dt)
        return self._make_estimate(self._stamp_s + dt, x_pos, P_pos, quat, self._omega_B,
                                   P_att, now_s)
