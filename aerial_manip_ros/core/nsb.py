"""The null-space-based behavioral (NSB) reference generator, eqs. (10)–(11).

q̇_d = J⁺(ṗ_ed − λ·e_e) + (I − J⁺J)·σ,   σ = −Σ_j k_j W⁻¹∂f_j/∂q,   e_e = p_e − p_ed.

Differences from the paper (see doc/derivation.md):

* sign: with e_e = p_e − p_ed the correction must be −λ·e_e (the paper prints +λ·e_e);
* free coordinates: a multirotor is underactuated, so roll and pitch are outputs of the position
  loop, not references. The generator integrates ξ_d = [p_d, ψ_d, η_d] only, with J restricted
  to those columns and evaluated with the measured roll and pitch;
* e_e is measured (the actual end-effector against the mission), so the arm also corrects the
  UAV's tracking lag: this is the "closed-loop correction";
* J⁺ is a weighted, damped pseudo-inverse: W⁻¹Jᵀ(JW⁻¹Jᵀ + ρ²I)⁻¹, where ρ² grows smoothly from 0
  as the smallest singular value of JW^(-1/2) falls below ``dls_threshold``. With the UAV's
  translation among the free coordinates that value is ≥ 1/√w_p, so the damping only engages
  when W makes the UAV expensive and the arm nears a singular configuration. In the W-metric,
  ‖W^(1/2)J⁺‖ ≤ 1/``dls_threshold`` everywhere when ``dls_max_damping`` ≥ ``dls_threshold``/√2
  (the defaults: equal): the gain at the threshold is never exceeded, even at a singular J.
  The subtask gradient is taken in the same metric (σ = −k·W⁻¹∇f, the paper's σ for W = I), so that
  N·W⁻¹ is symmetric positive semi-definite and N·σ descends every subtask cost together;
* the subtask term is integrated semi-implicitly, (I + Δt·N·H)·Δξ = Δt·(J⁺v + N·σ), with H the
  subtasks' PSD curvature weighted by their gains; J·N = 0 keeps the task part exact, and stiff
  gains such as the paper's k_sub = 1000 stay stable at the controller's sample rate;
* the part of Δξ that the subtasks add (it lies in the null space: J·N = 0) is scaled down so it
  moves the UAV no faster than ``null_space_speed_m_s`` (the norm of its velocity) and yaw and
  each joint no faster than ``null_space_rate_rad_s``: a barrier such as OA would otherwise
  move the reference faster than the vehicle can follow. Scaling a null-space vector keeps it
  in the null space.

Graceful degradation (each case bounds the output, and :meth:`NsbGenerator.degradations` names
it for the diagnostics):

* while J⁺ is damped, I − J⁺J is no projector (J·(I − J⁺J) = ρ²(JW⁻¹Jᵀ + ρ²I)⁻¹J ≠ 0: the
  subtasks would leak into the task); there the null-space projector is built from the SVD of
  J·W^(-1/2), N = I − W^(-1/2)V_rV_rᵀW^(1/2) over the singular directions above a relative
  rank tolerance (:func:`task_projector`): idempotent, N·W⁻¹ symmetric PSD, J·N = 0 up to the
  dropped singular values, bounded at and around a singular configuration;
* an end-effector reference out of reach (far away, a step, or faster than the vehicle): e_e
  is clipped to ``max_error_m`` for the feedback, and the whole step Δξ (task and subtasks) is
  scaled down so the UAV reference moves no faster than ``max_speed_m_s`` and ψ_d and each η_d
  no faster than ``max_rate_rad_s``; the direction of the end-effector's motion is kept, so
  the error grows with the excess speed and is fed back once the reference can follow;
* the UAV reference never descends below ``min_altitude_m`` (from below it, as on the ground
  before take-off, it may only rise): the step's z is clipped there. The arm keeps its share
  of the minimum-norm step, so it reaches down slowly toward full extension with the gain of
  the undamped J⁺ (the UAV's columns keep σ_min ≥ 1/√w_p); recomputing the step with the
  UAV's z frozen instead hands the whole vertical error to the arm at the damped pseudo-
  inverse's peak gain 1/(2ρ) near its singular extension, and in the twin that drove the arm
  and the UAV into a growing oscillation;
* an arm near a singular configuration (σ_min of ∂p_e/∂η below ``arm_singular_threshold``)
  needs nothing of its own while p is free: J⁺ moves the UAV in the arm's lost direction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .params import param, require, section
from .rig import RigModel
from .rotations import cross
from .subtasks import (
    JointLimitsConfig,
    JointLimitsSubtask,
    ObstacleAvoidanceConfig,
    ObstacleAvoidanceSubtask,
    Subtask,
)


@dataclass(frozen=True)
class SubtasksConfig:
    """The subtasks of eq. (11)."""

    joint_limits: JointLimitsConfig = section(JointLimitsConfig)
    obstacle_avoidance: ObstacleAvoidanceConfig = section(ObstacleAvoidanceConfig)


@dataclass(frozen=True)
class NsbConfig:
    """Reference generator, eqs. (10)–(14)."""

    lambda_task: tuple[float, ...] = param((1.0, 1.0, 1.0), length=3, units="1/s", min=0.0,
                                           description="λ: end-effector error feedback (eq. 10)")
    weight_translation: float = param(1.0, positive=True,
                                      description="W entry of the UAV position p_d")
    weight_yaw: float = param(1.0, positive=True, description="W entry of the UAV yaw ψ_d")
    weight_joints: float = param(1.0, positive=True, description="W entry of each joint η_d")
    dls_threshold: float = param(0.05, positive=True,
                                 description="σ_min of J·W^(-1/2) below which damping engages")
    dls_max_damping: float = param(0.05, positive=True,
                                   description="ρ at σ_min = 0 (J⁺ stays bounded at a singular "
                                               "J; ‖J⁺‖ ≤ 1/dls_threshold for ρ ≥ "
                                               "dls_threshold/√2)")
    accel_filter_tau_s: float = param(0.05, units="s", positive=True,
                                      description="time constant of the q̈_d derivative filter")
    null_space_speed_m_s: float = param(0.3, units="m/s", positive=True,
                                        description="largest UAV speed the subtasks may add")
    null_space_rate_rad_s: float = param(1.0, units="rad/s", positive=True,
                                         description="largest yaw/joint rate the subtasks may add")
    max_error_m: float = param(0.5, units="m", positive=True,
                               description="e_e is clipped to this norm before the feedback")
    max_speed_m_s: float = param(2.0, units="m/s", positive=True,
                                 description="largest speed of the UAV reference p_d (task "
                                             "and subtasks together)")
    max_rate_rad_s: float = param(3.0, units="rad/s", positive=True,
                                  description="largest rate of ψ_d and of each joint reference "
                                              "η_d (task and subtasks together)")
    min_altitude_m: float = param(0.5, units="m", min=0.0,
                                  description="the UAV reference p_d never descends below this "
                                              "z (below it, as on the ground, it may only rise)")
    arm_singular_threshold: float = param(0.01, units="m/rad", positive=True,
                                          description="σ_min of the arm's ∂p_e/∂η below which "
                                                      "the diagnostics report it near singular")
    subtasks: SubtasksConfig = section(SubtasksConfig)


@dataclass(frozen=True)
class NsbReference:
    """The reference handed to the controllers (free coordinates only)."""

    p_W_Bd: np.ndarray  # (3,) m
    v_W_Bd: np.ndarray  # (3,) m/s
    a_W_Bd: np.ndarray  # (3,) m/s²
    psi_d: float  # rad
    psi_dot_d: float  # rad/s
    psi_ddot_d: float  # rad/s²
    eta_d: np.ndarray  # (n,) rad
    eta_dot_d: np.ndarray  # (n,) rad/s
    eta_ddot_d: np.ndarray  # (n,) rad/s²
    e_e: np.ndarray  # (3,) end-effector error p_e − p_ed used, m
    subtask_values: dict[str, float]


def weighted_dls_pinv(J: np.ndarray, w_inv: np.ndarray, threshold: float,
                      max_damping: float) -> tuple[np.ndarray, float]:
    """(W⁻¹Jᵀ(JW⁻¹Jᵀ + ρ²I)⁻¹, ρ²) for J (m×n), diagonal W⁻¹ given as ``w_inv`` (n,)."""
    JWinv = J * w_inv
    A = JWinv @ J.T
    rho2 = 0.0
    t2 = threshold * threshold
    # For a 3×3 task, λ_min(A) ≥ det(A)/(tr(A)/2)² (AM–GM on the two larger eigenvalues): when
    # that bound clears the threshold, no damping is due and the closed-form inverse is used.
    m = A.shape[0]
    if m == 3:
        adj = np.array([cross(A[1], A[2]), cross(A[2], A[0]), cross(A[0], A[1])])
        det = float(A[0] @ adj[0])
        if det >= t2 * (0.5 * (A[0, 0] + A[1, 1] + A[2, 2])) ** 2:
            return (adj @ JWinv).T / det, rho2  # A⁻¹ = adj(A)/det(A), A symmetric
    sigma_min2 = float(np.linalg.eigvalsh(A)[0])
    if sigma_min2 < t2:
        rho2 = (1.0 - max(sigma_min2, 0.0) / t2) * max_damping ** 2
        A = A + rho2 * np.identity(m)
    return np.linalg.solve(A, JWinv).T, rho2


def task_projector(J: np.ndarray, w_inv: np.ndarray, rank_tol: float = 1e-9) -> np.ndarray:
    """P = W^(-1/2)V_rΣ_r⁻¹U_rᵀJ (n×n) from the SVD J·W^(-1/2) = UΣVᵀ, keeping the singular
    values above ``rank_tol``·σ_max: the W-orthogonal projector onto the coordinates' task part,
    J⁺J of the undamped J⁺ wherever that exists. I − P is the null-space projector: idempotent,
    with (I − P)·W⁻¹ symmetric PSD and J·(I − P) = 0 up to the dropped singular values, also at a
    singular J. A zero entry of ``w_inv`` (a frozen coordinate) gives a zero row of P."""
    s = np.sqrt(w_inv)
    U, sig, Vt = np.linalg.svd(J * s, full_matrices=False)
    keep = sig > rank_tol * sig[0]
    return (s[:, None] * Vt[keep].T) @ ((U[:, keep] / sig[keep]).T @ J)


class _StepStatus(NamedTuple):
    """What :meth:`NsbGenerator.degradations` reads of the last step: values the step has at
    hand anyway, so that it pays one tuple for them."""

    J_f: np.ndarray  # J on the free coordinates at q_d
    p_W_B: np.ndarray  # measured UAV position, m
    error_m: float  # ‖e_e‖ before the clip
    damping: float  # ρ² of J⁺
    speed_m_s: float  # UAV reference speed asked (before the rate limit)
    rate_rad_s: float  # largest yaw/joint rate asked
    rate_limited: bool
    floor_held: bool


class NsbGenerator:
    """Integrates ξ_d = [p_d, ψ_d, η_d] by eq. (10) at a fixed step; holds the reference state."""

    def __init__(self, config: NsbConfig, rig: RigModel) -> None:
        self.config = config
        self.rig = rig
        n = rig.n_joints
        self.free = np.array([0, 1, 2, 5, *range(6, 6 + n)])
        self._w_inv = 1.0 / np.array([config.weight_translation] * 3 + [config.weight_yaw]
                                     + [config.weight_joints] * n)
        self._lambda = np.array(config.lambda_task)
        self.subtasks: list[Subtask] = [
            s for s in (JointLimitsSubtask(config.subtasks.joint_limits, rig.joint_limits_rad),
                        ObstacleAvoidanceSubtask(config.subtasks.obstacle_avoidance))
            if s.gain > 0.0]
        self._eye = np.identity(4 + n)
        self._free_grid = np.ix_(self.free, self.free)
        self._xi = np.zeros(4 + n)
        self._xi_dot = np.zeros(4 + n)
        self._xi_ddot = np.zeros(4 + n)
        self.last_damping = 0.0
        self._status: _StepStatus | None = None

    def reset(self, q: np.ndarray) -> None:
        """Start the reference at the generalized coordinates ``q`` (at rest)."""
        require(q.shape == (self.rig.n_q,), "q", q.shape, f"expected shape ({self.rig.n_q},)")
        self._xi = q[self.free].astype(float)
        self._xi_dot = np.zeros_like(self._xi)
        self._xi_ddot = np.zeros_like(self._xi)

    def q_d(self, roll_pitch: np.ndarray) -> np.ndarray:
        """The full q_d, with the given (φ, θ) in place of the roll and pitch."""
        q = np.empty(self.rig.n_q)
        q[self.free] = self._xi
        q[3:5] = roll_pitch
        return q

    def step(self, dt_s: float, q: np.ndarray, p_W_Ed: np.ndarray,
             v_W_Ed: np.ndarray) -> NsbReference:
        """Advance the reference by ``dt_s`` given the measured q and the mission (p_ed, ṗ_ed)."""
        cfg = self.config
        q_d = self.q_d(q[3:5])
        _, J = self.rig.fk_jacobian(q_d)
        p_e = self.rig.fk(q)
        e_e = p_e - p_W_Ed
        norm = math.sqrt(float(e_e @ e_e))
        if norm > cfg.max_error_m:
            e_e = e_e * (cfg.max_error_m / norm)
        v = v_W_Ed - self._lambda * e_e
        J_f = J[:, self.free]
        J_pinv, self.last_damping = weighted_dls_pinv(J_f, self._w_inv, cfg.dls_threshold,
                                                      cfg.dls_max_damping)
        delta = dt_s * (J_pinv @ v)
        values: dict[str, float] = {}
        sigma = H = None
        for s in self.subtasks:
            t = s.terms(q_d)
            values[s.name] = t.value
            if not t.gradient.any():  # e.g. OA with every obstacle beyond R
                continue
            g = s.gain * self._w_inv * t.gradient[self.free]
            h = s.gain * self._w_inv[:, None] * t.curvature[self._free_grid]
            sigma, H = (-g, h) if sigma is None else (sigma - g, H + h)
        if sigma is not None:
            # damped, J⁺J is no projector: the exact one keeps the subtasks off the task
            N = self._eye - (J_pinv @ J_f if self.last_damping == 0.0
                             else task_projector(J_f, self._w_inv))
            null = np.linalg.solve(self._eye + dt_s * (N @ H), delta + dt_s * (N @ sigma)) - delta
            excess = max(math.sqrt(float(null[:3] @ null[:3])) / (dt_s * cfg.null_space_speed_m_s),
                         float(np.max(np.abs(null[3:]))) / (dt_s * cfg.null_space_rate_rad_s))
            delta = delta + (null / excess if excess > 1.0 else null)
        d = delta.tolist()
        z_d = float(self._xi[2])
        floor_held = d[2] < 0.0 and z_d + d[2] < cfg.min_altitude_m
        if floor_held:  # down to the floor, or from below it not at all
            d[2] = delta[2] = max(d[2], min(0.0, cfg.min_altitude_m - z_d))
        speed = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) / dt_s
        rate = max(map(abs, d[3:])) / dt_s
        excess = max(speed / cfg.max_speed_m_s, rate / cfg.max_rate_rad_s)
        if excess > 1.0:
            delta = delta / excess
        self._status = _StepStatus(J_f, q[:3].copy(), norm, self.last_damping, speed, rate,
                                   excess > 1.0, floor_held)
        xi_dot = delta / dt_s
        alpha = dt_s / (cfg.accel_filter_tau_s + dt_s)
        self._xi_ddot += alpha * ((xi_dot - self._xi_dot) / dt_s - self._xi_ddot)
        self._xi_dot = xi_dot
        self._xi = self._xi + delta
        # ξ_d and ξ̇_d are rebound, never written in place, so views of them stay valid
        xi, xd, xdd = self._xi, self._xi_dot, self._xi_ddot.copy()
        return NsbReference(
            p_W_Bd=xi[:3], v_W_Bd=xd[:3], a_W_Bd=xdd[:3],
            psi_d=float(xi[3]), psi_dot_d=float(xd[3]), psi_ddot_d=float(xdd[3]),
            eta_d=xi[4:], eta_dot_d=xd[4:], eta_ddot_d=xdd[4:], e_e=e_e, subtask_values=values)

    def degradations(self, obstacle_names: Sequence[str] = ()) -> tuple[str, ...]:
        """What is degraded at the last step, one line each for the diagnostics (empty: nothing):
        the arm near singular, J⁺ damped, the measured UAV inside an obstacle's r (named by
        ``obstacle_names`` in the configured order, else numbered from 1), the end-effector
        reference out of reach (e_e clipped, the reference rate-limited or held at the floor).
        Each line reads "<what> (<numbers>)": the part before " (" is fixed, a key for it.
        Cheap (one 3×n SVD); reads one snapshot of the last step, so any thread may call it."""
        st = self._status
        if st is None:
            return ()
        cfg = self.config
        out = []
        sigma_arm = float(np.linalg.svd(st.J_f[:, 4:], compute_uv=False)[-1])
        if sigma_arm < cfg.arm_singular_threshold:
            out.append(f"arm near singular (σ_min {sigma_arm:.2g} m/rad < "
                       f"{cfg.arm_singular_threshold:g})")
        if st.damping > 0.0:
            out.append(f"J⁺ damped, end-effector task not exact (ρ {math.sqrt(st.damping):.3f})")
        for i, o in enumerate(cfg.subtasks.obstacle_avoidance.obstacles):
            d = float(np.linalg.norm(st.p_W_B - o.center_m))
            if d < o.safety_distance_m:
                name = obstacle_names[i] if i < len(obstacle_names) else str(i + 1)
                out.append(f"UAV inside obstacle {name}'s r ({d:.3f} m < "
                           f"{o.safety_distance_m:g} m)")
        if st.error_m > cfg.max_error_m:
            out.append(f"end-effector reference out of reach: error clipped for the feedback "
                       f"({st.error_m:.2f} m > max_error_m {cfg.max_error_m:g})")
        if st.rate_limited:
            out.append(f"end-effector reference out of reach: reference rate limited (UAV "
                       f"{st.speed_m_s:.2f} m/s asked, max {cfg.max_speed_m_s:g}; yaw/joints "
                       f"{st.rate_rad_s:.2f} rad/s asked, max {cfg.max_rate_rad_s:g})")
        if st.floor_held:
            out.append(f"end-effector reference out of reach: UAV reference held at the floor "
                       f"(min_altitude_m {cfg.min_altitude_m:g})")
        return tuple(out)
