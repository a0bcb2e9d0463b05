"""Adaptive backstepping arm loop: eqs. (15), (18), (21), (23), (25).

e₉ = η − η_d, e₁₀ = ė₉ + k₉e₉ (eq. 18);
τ̄_η = −e₉ − k₁₀e₁₀ + η̈_d − k₉ė₉ − N̂ (eq. 21);  τ_η = Î_η·τ̄_η (eq. 15);
Î̇_η = −γ_Iη·e₁₀τ̄_ηᵀ (eq. 23, a full n×n matrix), N̂̇ = γ_N·e₁₀ (eq. 25).

With the matrix Lyapunov term tr(Ĩ_ηᵀI_η⁻¹Ĩ_η)/(2γ_Iη) (the matrix form of eq. 28) these laws
give eq. (38) for a symmetric positive-definite I_η. Projection keeps each diagonal entry of
Î_η within ``inertia_diag_bounds_kgm2`` and each off-diagonal entry within ±``offdiag_bound``
times the smaller diagonal bound, with (n − 1)·``offdiag_bound`` < 1 enforced (so Î_η stays
strictly diagonally dominant, hence invertible), and each
N̂ within ±``N_bound_rad_s2``. With ``adaptation`` false Î_η and N̂ stay at their values
(Î_η(0), 0 from the start: the ablation). The estimates are the loop's state
(:class:`ArmControlState`, :meth:`ArmController.state`, :meth:`ArmController.with_state`).
Torques are clamped to ±``torque_limit_Nm`` (the servos' stall).
:meth:`ArmController.degradations` names, for the diagnostics, a clamped torque and an estimate
held at its projection bound.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .adaptive import bound_message, frozen_copy, projected_step
from .errors import ConfigError
from .params import param, require, require_bounds
from .rotations import floats


@dataclass(frozen=True)
class ArmControlConfig:
    """Gains, adaptation rates, initial estimates and limits of the arm loop (per joint)."""

    k9: tuple[float, ...] = param((1.0, 1.0, 1.0), units="1/s", positive=True,
                                  description="k₉ per joint (eq. 18)")
    k10: tuple[float, ...] = param((1.0, 1.0, 1.0), units="1/s", positive=True,
                                   description="k₁₀ per joint (eq. 21)")
    gamma_I_eta: float = param(1.0, min=0.0, description="γ_Iη (the paper's γ_M, eq. 23)")
    gamma_N: float = param(1.0, min=0.0, description="γ_N (eq. 25)")
    I_eta_hat0_kgm2: tuple[float, ...] = param((0.02, 0.02, 0.01), units="kg·m²", positive=True,
                                               description="diagonal of Î_η(0)")
    inertia_diag_bounds_kgm2: tuple[float, ...] = param(
        (0.002, 0.2), length=2, units="kg·m²", positive=True,
        description="projection bounds of the diagonal of Î_η")
    offdiag_bound: float = param(0.3, min=0.0, max=0.99,
                                 description="|off-diagonal| bound as a fraction of the lower "
                                             "diagonal bound")
    N_bound_rad_s2: float = param(200.0, units="rad/s²", min=0.0, description="|N̂| bound")
    torque_limit_Nm: float = param(3.0, units="N·m", positive=True, description="joint clamp")
    adaptation: bool = param(True, description=(
        "run the adaptive laws (eqs. 23, 25); false: Î_η and N̂ frozen at their values (Î_η(0), "
        "0 from the start), the ablation"))

    def __post_init__(self) -> None:
        n = len(self.k9)
        for key in ("k10", "I_eta_hat0_kgm2"):
            value = getattr(self, key)
            require(len(value) == n, key, value, f"expected {n} elements (one per joint, as k9)")
        require((n - 1) * self.offdiag_bound < 1.0, "offdiag_bound", self.offdiag_bound,
                f"must be below 1/(n − 1) = {1.0 / max(n - 1, 1):.3g} for {n} joints, so that "
                f"the projected Î_η stays strictly diagonally dominant")
        require_bounds("inertia_diag_bounds_kgm2", self.inertia_diag_bounds_kgm2,
                       "I_eta_hat0_kgm2", self.I_eta_hat0_kgm2)


@dataclass(frozen=True, eq=False)
class ArmControlState:
    """The state of the arm loop: its estimates (read-only arrays)."""

    I_eta_hat_kgm2: np.ndarray  # (n, n) Î_η
    N_hat_rad_s2: np.ndarray  # (n,) N̂


class ArmController:
    """The adaptive arm loop; holds Î_η (n×n) and N̂ (n,) (its state)."""

    def __init__(self, config: ArmControlConfig) -> None:
        n = len(config.k9)
        self.n_joints = n
        self.I_eta_hat = np.diag(config.I_eta_hat0_kgm2)
        self.N_hat = np.zeros(n)
        self._tau_asked: list[float] | None = None  # Î_η·τ̄_η before the clamp, last step
        self.reconfigure(config)

    def reconfigure(self, config: ArmControlConfig) -> None:
        """New gains and bounds for the same joints; the estimates carry over, projected into
        the new bounds."""
        n = self.n_joints
        if len(config.k9) != n:
            raise ConfigError("k9", config.k9, f"expected {n} elements, one per joint")
        self.config = config
        self._k9 = tuple(map(float, config.k9))
        self._k10 = tuple(map(float, config.k10))
        lo, hi = config.inertia_diag_bounds_kgm2
        off = config.offdiag_bound * lo
        self._I_lo = np.where(np.eye(n, dtype=bool), lo, -off)
        self._I_hi = np.where(np.eye(n, dtype=bool), hi, off)
        self._I_lo_rows, self._I_hi_rows = self._I_lo.tolist(), self._I_hi.tolist()  # for step
        self.I_eta_hat = np.clip(self.I_eta_hat, self._I_lo, self._I_hi)
        self.N_hat = np.clip(self.N_hat, -config.N_bound_rad_s2, config.N_bound_rad_s2)

    def estimates(self) -> dict[str, np.ndarray]:
        return {"I_eta_hat_diag_kgm2": np.diag(self.I_eta_hat).copy(), "N_hat_rad_s2":
                self.N_hat.copy()}

    def state(self) -> ArmControlState:
        """The estimates, as a value (copies)."""
        return ArmControlState(frozen_copy(self.I_eta_hat), frozen_copy(self.N_hat))

    def with_state(self, state: ArmControlState) -> ArmController:
        """A new controller with this one's configuration and ``state`` (taken as given, not
        projected); this one is unchanged."""
        n = self.n_joints
        if np.shape(state.I_eta_hat_kgm2) != (n, n) or np.shape(state.N_hat_rad_s2) != (n,):
            raise ValueError(f"a state of shapes {np.shape(state.I_eta_hat_kgm2)}, "
                             f"{np.shape(state.N_hat_rad_s2)} for an arm of {n} joints")
        new = copy.copy(self)
        new.I_eta_hat = np.array(state.I_eta_hat_kgm2, dtype=float)
        new.N_hat = np.array(state.N_hat_rad_s2, dtype=float)
        return new

    def step(self, dt_s: float, eta: np.ndarray, eta_dot: np.ndarray, eta_d: np.ndarray,
             eta_dot_d: np.ndarray, eta_ddot_d: np.ndarray, adapt: bool = True) -> np.ndarray:
        """Joint torques τ_η (N·m) from η, η̇ (rad, rad/s) and the reference; updates the
        estimates, unless ``adapt`` is false (this step: a limp joint, whose error no torque
        reaches) or the configuration's ``adaptation`` is."""
        # in floats (vectors of a few joints: numpy's per-call cost would be most of it)
        cfg = self.config
        e10, tau_bar = [], []
        N_hat = self.N_hat.tolist()
        for x, x_dot, x_d, x_dot_d, x_ddot_d, k9, k10, N in zip(
                floats(eta), floats(eta_dot), floats(eta_d), floats(eta_dot_d),
                floats(eta_ddot_d), self._k9, self._k10, N_hat, strict=True):
            e9, e9_dot = x - x_d, x_dot - x_dot_d
            e10.append(e10_i := e9_dot + k9 * e9)
            tau_bar.append(-e9 - k10 * e10_i + x_ddot_d - k9 * e9_dot - N)
        adapting = adapt and cfg.adaptation
        g, g_N, N_lim = -cfg.gamma_I_eta, cfg.gamma_N, cfg.N_bound_rad_s2
        limit = cfg.torque_limit_Nm
        tau_asked, tau, I_new, N_new = [], [], [], []
        for row, e, lo_row, hi_row, N in zip(self.I_eta_hat.tolist(), e10, self._I_lo_rows,
                                             self._I_hi_rows, N_hat, strict=True):
            t, row_new, g_e = 0.0, [], g * e
            for I_ij, tau_bar_j, lo, hi in zip(row, tau_bar, lo_row, hi_row, strict=True):
                t += I_ij * tau_bar_j  # row i of Î_η·τ̄_η
                row_new.append(projected_step(I_ij, g_e * tau_bar_j, dt_s, lo, hi))
            tau_asked.append(t)
            tau.append(min(max(t, -limit), limit))
            I_new.append(row_new)
            N_new.append(projected_step(N, g_N * e, dt_s, -N_lim, N_lim))
        self._tau_asked = tau_asked
        if adapting:
            self.I_eta_hat, self.N_hat = np.array(I_new), np.array(N_new)
        return np.array(tau)

    def degradations(self, joint_names: Sequence[str] = ()) -> tuple[str, ...]:
        """What bounded the last torques or is held at a bound, one line each for the
        diagnostics (empty: nothing): a torque clamped to ±``torque_limit_Nm``, a diagonal entry
        of Î_η or an N̂ on its projection bound, and one line for the off-diagonal entries of Î_η
        on theirs. Joints are named by ``joint_names``, else numbered from 1. Each line reads
        "<what> (<numbers>)". Cheap; reads values the step stored. (With the examples' gains,
        Î_η of joints 2 and 3 rides its upper bound within a second of every flight: the loop
        then runs at its largest inertia gain.)"""
        cfg = self.config
        n = self.n_joints
        names = [joint_names[i] if i < len(joint_names) else f"joint {i + 1}" for i in range(n)]
        out = []
        tau_asked = self._tau_asked
        if tau_asked is not None:
            out += [f"{name} torque saturated (asked {float(t):+.2f} N·m, limit "
                    f"{cfg.torque_limit_Nm:g} N·m)" for name, t in zip(names, tau_asked,
                                                                        strict=True)
                    if abs(t) > cfg.torque_limit_Nm]
        I_hat, lo, hi = self.I_eta_hat, self._I_lo, self._I_hi
        if cfg.gamma_I_eta > 0.0:
            out += [bound_message(f"Î_η of {names[i]}", float(I_hat[i, i]), float(lo[i, i]),
                                  float(hi[i, i]), "kg·m²") for i in range(n)]
            off = ~np.eye(n, dtype=bool)
            held = int(np.count_nonzero(off & ((I_hat <= lo) | (I_hat >= hi))))
            if held and cfg.offdiag_bound > 0.0:
                out.append(f"Î_η off-diagonal at its bound ({held} of {n * (n - 1)} entries at "
                           f"±{float(hi[off].max()):.4g} kg·m²)")
        if cfg.gamma_N > 0.0 and cfg.N_bound_rad_s2 > 0.0:
            out += [bound_message(f"N̂ of {name}", float(v), -cfg.N_bound_rad_s2,
                                  cfg.N_bound_rad_s2, "rad/s²")
                    for name, v in zip(names, self.N_hat, strict=True)]
        return tuple(m for m in out if m)
