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
* the null-space limiter: the part of Δξ that the subtasks add, Δξ_N = Δt·ν_N (it lies in the
  null space: J·N = 0), is saturated smoothly with its direction kept,

      ν_N ← ν_N·tanh(e)/e,   e = max(‖ν_N,p‖/v̄, max_i |ν_N,i|/ω̄)   (i over ψ and the joints),

  with v̄ = ``null_space_speed_m_s`` and ω̄ = ``null_space_rate_rad_s``: the UAV's part never
  exceeds v̄ (as a norm) nor yaw or a joint ω̄, and for e ≪ 1 the factor is 1 − e²/3 + …, so
  below the caps the subtask velocity is k_sub·N·W⁻¹∇f as in eq. (11) and k_sub keeps its
  meaning (a clip would make every k_sub above the cap alike; tanh does too, but only
  asymptotically). A barrier such as OA would otherwise move the reference faster than the
  vehicle can follow. Scaling a null-space vector keeps it in the null space;
* joint limits, by saturation in the null space (SNS; Flacco, De Luca & Khatib, "Control of
  redundant robots under hard joint constraints: saturation in the null space", IEEE T-RO
  31(3), 2015): no subtask gain and no end-effector path makes the reference η_d leave the
  rig's joint limits (``RigModel.joint_limits_rad``). When the step Δξ (task, subtasks and
  limiter as above) would take a limited joint i past its limit, η_i + Δξ_i ∉ [η_min,i, η_max,i]
  (for a joint outside its limits, as at a start there: past where it is), the joint with the
  largest overshoot is held: Δξ_i := b_i − η_i, b_i the bound it crosses, and the step is solved
  again for the other free coordinates. With S the held set, Δξ_S their held motion and W_S⁻¹
  the W⁻¹ with the entries of S set to 0,

      Δξ = Δξ_S + J_S⁺(Δt·v − J·Δξ_S) + Δξ_N,   J_S⁺ = W_S⁻¹Jᵀ(J W_S⁻¹Jᵀ + ρ²I)⁻¹,

  Δξ_N as above with W_S⁻¹ in place of W⁻¹ (so σ_S = 0 and the rows S of N_S·H vanish:
  Δξ_N,S = 0). J_S⁺ has zero rows on S and J·J_S⁺ = I undamped, so J·Δξ = Δt·v: the
  end-effector task is met by the remaining coordinates, which always span it because the
  UAV's translation is among them (∂p_e/∂p = I), i.e. the UAV takes up the motion the held
  joints cannot. This repeats until no other joint crosses a limit (at most once per limited
  joint). A held joint is never pushed outward (η̇_d,i = 0 at its limit, or toward it) and
  leaves its limit as soon as the unconstrained step points inward. With no limit crossed
  nothing of this runs: the step is the one above, to the bit;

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
  needs nothing of its own while p is free: J⁺ moves the UAV in the arm's lost direction;
* a joint held at its limit (above): the task is still met by the reference, but by the UAV,
  which follows it more slowly than the arm would, so the measured e_e grows and is fed back.

State: everything a step carries to the next is :class:`NsbState` (ξ_d, ξ̇_d and ξ̈_d, the
derivative filter's state): :meth:`NsbGenerator.state` reads it and
:meth:`NsbGenerator.with_state` returns a new generator that continues from it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .params import param, require, section
from .rig import RigModel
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


class NsbReference(NamedTuple):
    """The reference handed to the controllers (free coordinates only). Immutable; a NamedTuple
    rather than a frozen dataclass because it is built at every step (5 µs less)."""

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


def _adjugate3(A: np.ndarray) -> tuple[list[list[float]], float]:
    """(adj(A), det(A)) of a 3×3 matrix, in floats (numpy's calls cost more at this size)."""
    (a, b, c), (d, e, f), (g, h, i) = A.tolist()
    adj = [[e * i - f * h, c * h - b * i, b * f - c * e],
           [f * g - d * i, a * i - c * g, c * d - a * f],
           [d * h - e * g, b * g - a * h, a * e - b * d]]
    return adj, a * adj[0][0] + b * adj[1][0] + c * adj[2][0]


def _solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A⁻¹b; Cramer's rule for a 3×3 A (used where det(A) ≥ 1), else LU."""
    if A.shape[0] != 3:
        return np.linalg.solve(A, b)
    adj, det = _adjugate3(A)
    return (np.array(adj) @ b) / det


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
        adj, det = _adjugate3(A)
        if det >= t2 * (0.5 * (A[0, 0] + A[1, 1] + A[2, 2])) ** 2:
            return (np.array(adj) @ JWinv).T / det, rho2  # A⁻¹ = adj(A)/det(A), A symmetric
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


@dataclass(frozen=True)
class NsbState:
    """What :meth:`NsbGenerator.step` carries from one step to the next (read-only arrays)."""

    xi: np.ndarray  # (4 + n,) ξ_d = [p_d, ψ_d, η_d], m and rad
    xi_dot: np.ndarray  # (4 + n,) ξ̇_d of the last step (the derivative filter's input), m/s, rad/s
    xi_ddot: np.ndarray  # (4 + n,) ξ̈_d (the derivative filter's output), m/s², rad/s²


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _index(ids: list[int]) -> slice | np.ndarray:
    """``ids`` as a slice when they are contiguous (numpy slices cheaper than index arrays)."""
    if ids and ids == list(range(ids[0], ids[-1] + 1)):
        return slice(ids[0], ids[-1] + 1)
    return np.array(ids, dtype=int)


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
    held: tuple[tuple[int, float], ...]  # (joint index, η_d held at), for each held joint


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
        # (index in ξ, lower, upper) of each joint with limits
        self._limits = [(4 + j, float(lo), float(hi))
                        for j, (lo, hi) in enumerate(rig.joint_limits_rad)
                        if math.isfinite(lo) and math.isfinite(hi)]
        # the coordinates of ξ the subtasks act on (c), and the same in q
        xi_of_q = {int(i): k for k, i in enumerate(self.free)}
        c = sorted({xi_of_q[i] for s in self.subtasks for i in s.support if i in xi_of_q})
        c_q = [int(self.free[k]) for k in c]
        self._c, self._c_q = _index(c), _index(c_q)
        self._c_grid = (self._c_q, self._c_q) if isinstance(self._c_q, slice) else np.ix_(c_q, c_q)
        self._eye_c = np.identity(4 + n)[:, self._c]
        self._eye_cc = np.identity(len(c))
        self._w_inv_c = self._w_inv[self._c]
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

    def state(self) -> NsbState:
        """The reference state (copies): stepping :meth:`with_state` of it continues exactly."""
        return NsbState(_read_only(self._xi), _read_only(self._xi_dot),
                        _read_only(self._xi_ddot))

    def with_state(self, state: NsbState) -> NsbGenerator:
        """A new generator with this one's configuration and rig that continues from ``state``
        (this one is left unchanged). Its :meth:`degradations` are empty until its first step."""
        shape = self._xi.shape
        for key in ("xi", "xi_dot", "xi_ddot"):
            value = np.shape(getattr(state, key))
            require(value == shape, f"state.{key}", value, f"expected shape {shape}")
        new = copy.copy(self)
        new._xi = np.array(state.xi, dtype=float)
        new._xi_dot = np.array(state.xi_dot, dtype=float)
        new._xi_ddot = np.array(state.xi_ddot, dtype=float)
        new.last_damping = 0.0
        new._status = None
        return new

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
        J_f = J.take(self.free, axis=1)
        values: dict[str, float] = {}
        terms = []
        for s in self.subtasks:
            t = s.terms(q_d)
            values[s.name] = t.value
            if t.gradient.any():  # e.g. OA with every obstacle beyond R
                terms.append((s.gain, t))
        delta, self.last_damping = self._solve(dt_s, J_f, v, terms, self._w_inv, None)
        delta, held = self._hold_joint_limits(dt_s, J_f, v, terms, delta)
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
                                   excess > 1.0, floor_held,
                                   tuple((i - 4, b) for i, b in held.items()))
        xi_dot = delta / dt_s
        alpha = dt_s / (cfg.accel_filter_tau_s + dt_s)
        self._xi_ddot += alpha * ((xi_dot - self._xi_dot) / dt_s - self._xi_ddot)
        self._xi_dot = xi_dot
        xi = self._xi + delta
        for i, b in held.items():  # exactly at the bound or inside, whatever the rounding
            x = float(self._xi[i])
            xi[i] = min(max(xi[i], min(b, x)), max(b, x))
        self._xi = xi
        # ξ_d and ξ̇_d are rebound, never written in place, so views of them stay valid
        xd, xdd = self._xi_dot, self._xi_ddot.copy()
        return NsbReference(
            p_W_Bd=xi[:3], v_W_Bd=xd[:3], a_W_Bd=xdd[:3],
            psi_d=float(xi[3]), psi_dot_d=float(xd[3]), psi_ddot_d=float(xdd[3]),
            eta_d=xi[4:], eta_dot_d=xd[4:], eta_ddot_d=xdd[4:], e_e=e_e, subtask_values=values)

    def _solve(self, dt_s: float, J_f: np.ndarray, v: np.ndarray, terms: list,
               w_inv: np.ndarray, held_step: np.ndarray | None) -> tuple[np.ndarray, float]:
        """The step Δξ of eq. (10) with the semi-implicit subtask term and the null-space
        limiter, and ρ² of its J⁺; ``w_inv`` is W⁻¹ with 0 for the held joints, whose motion
        ``held_step`` is (None: none held)."""
        cfg = self.config
        J_pinv, damping = weighted_dls_pinv(J_f, w_inv, cfg.dls_threshold, cfg.dls_max_damping)
        if held_step is None:
            delta = dt_s * (J_pinv @ v)
        else:
            delta = held_step + dt_s * (J_pinv @ (v - J_f @ held_step / dt_s))
        sigma = H = None
        c = self._c
        w_c = self._w_inv_c if held_step is None else w_inv[c]
        for gain, t in terms:
            g = gain * w_c * t.gradient[self._c_q]
            h = gain * w_c[:, None] * t.curvature[self._c_grid]
            sigma, H = (-g, h) if sigma is None else (sigma - g, H + h)
        if sigma is not None:
            # σ and H live on c, so with N_c = N[:, c] the step (I + Δt·N·H)·x = Δξ + Δt·N·σ
            # reduces to (I + Δt·N_cc·H_cc)·x_c = Δξ_c + Δt·N_cc·σ_c, and the subtask part is
            # Δξ_N = x − Δξ = Δt·N_c·(σ_c − H_cc·x_c). Damped, J⁺J is no projector: the exact
            # one keeps the subtasks off the task.
            P_c = (J_pinv @ J_f[:, c] if damping == 0.0
                   else task_projector(J_f, w_inv)[:, c])
            N_c = self._eye_c - P_c
            N_cc = N_c[c]
            x_c = _solve_small(self._eye_cc + dt_s * (N_cc @ H), delta[c] + dt_s * (N_cc @ sigma))
            null = dt_s * (N_c @ (sigma - H @ x_c))
            x, y, z, *rest = null.tolist()
            e = max(math.sqrt(x * x + y * y + z * z) / (dt_s * cfg.null_space_speed_m_s),
                    max(map(abs, rest)) / (dt_s * cfg.null_space_rate_rad_s))
            delta = delta + (null * (math.tanh(e) / e) if e > 0.0 else null)
        return delta, damping

    def _hold_joint_limits(self, dt_s: float, J_f: np.ndarray, v: np.ndarray, terms: list,
                           delta: np.ndarray) -> tuple[np.ndarray, dict[int, float]]:
        """SNS (module docstring): hold each joint that ``delta`` takes past a limit, worst
        first, re-solving with the others; the step and {index in ξ: bound held at}."""
        held: dict[int, float] = {}
        held_step = w_inv = None
        xi = self._xi.tolist()
        while True:
            worst, over, bound = -1, 0.0, 0.0
            d = delta.tolist()
            for i, lo, hi in self._limits:
                if i in held:
                    continue
                x = xi[i]
                new = x + d[i]
                lo, hi = min(lo, x), max(hi, x)  # from outside a limit: no further out
                if new - hi > over:
                    worst, over, bound = i, new - hi, hi
                elif lo - new > over:
                    worst, over, bound = i, lo - new, lo
            if worst < 0:
                return delta, held
            if held_step is None:
                held_step, w_inv = np.zeros_like(delta), self._w_inv.copy()
            held[worst] = bound
            held_step[worst] = bound - xi[worst]
            w_inv[worst] = 0.0
            delta, self.last_damping = self._solve(dt_s, J_f, v, terms, w_inv, held_step)

    def degradations(self, obstacle_names: Sequence[str] = ()) -> tuple[str, ...]:
        """What is degraded at the last step, one line each for the diagnostics (empty: nothing):
        the arm near singular, J⁺ damped, the measured UAV inside an obstacle's r (named by
        ``obstacle_names`` in the configured order, else numbered from 1), the end-effector
        reference out of reach (e_e clipped, the reference rate-limited or held at the floor),
        a joint reference held at its limit (one line per joint, named by the rig's joint
        name in the parentheses, as the baseline's ResolvedRateReference does).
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
        limits = self.rig.joint_limits_rad
        for j, b in st.held:
            lo, hi = limits[j]
            side = "upper" if abs(b - hi) <= abs(b - lo) else "lower"
            out.append(f"joint reference held at its limit, the UAV takes up its motion "
                       f"({self.rig.joint_names[j]} {side} {b:.3f} rad, limits [{lo:g}, {hi:g}])")
        return tuple(out)
