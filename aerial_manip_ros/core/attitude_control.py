"""Adaptive backstepping attitude (torque) loop: eqs. (15), (17), (20), (22)–(25).

Used by the twin in the paper's numerical examples, where no PX4 closes the attitude loop. Per
axis (φ, θ, ψ) with errors e₃ = φ − φ_d, e₄ = ė₃ + k₃e₃ (and e₅, e₆ for θ; e₇, e₈ for ψ):

τ̄_x = −e₃ − k₄e₄ + φ̈_d − k₃ė₃ − Θ̂_φ·θ̇ψ̇      (eq. 20, row 1 as the proof needs it: the paper
τ̄_y = −e₅ − k₆e₆ + θ̈_d − k₅ė₅ − Θ̂_θ·φ̇ψ̇       prints φ_d and Θ_φ φψ there)
τ̄_z = −e₇ − k₈e₈ + ψ̈_d − k₇ė₇ − Θ̂_ψ·φ̇θ̇
τ = Î·τ̄ + τ̂_q,  τ̂_q = (τ̂_xq, τ̂_yq, 0)                                   (eq. 15)
Î̇_x = −γ_Ix·e₄τ̄_x, Î̇_y = −γ_Iy·e₆τ̄_y, Î̇_z = −γ_Iz·e₈τ̄_z               (eqs. 22–23)
Θ̂̇_φ = γ_φ·e₄θ̇ψ̇, Θ̂̇_θ = γ_θ·e₆φ̇ψ̇, Θ̂̇_ψ = γ_ψ·e₈φ̇θ̇   (eq. 24, with e₆, e₈ where the paper
τ̂̇_xq = −γ_xq·e₄, τ̂̇_yq = −γ_yq·e₆                       prints e₄)                (eq. 25)

The model behind it (eq. 8) takes Ω ≈ Θ̇ (small angles); τ is applied as the body torque.
φ_d and θ_d come from the position loop with no analytic derivatives, so they pass through a
critically damped second-order command filter (natural frequency ``command_filter_rad_s``) that
yields φ_d, φ̇_d, φ̈_d; this is the usual command-filtered backstepping.

The loop's state (:class:`AttitudeControlState`) is its estimates and the command filter's state
(:meth:`AttitudeController.state`, :meth:`AttitudeController.with_state`); with ``adaptation``
false the estimates stay at their initial values (the ablation).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from .adaptive import frozen_copy, projected_step
from .params import param, require_bounds
from .rotations import floats, wrap_angle


@dataclass(frozen=True)
class AttitudeControlConfig:
    """Gains, adaptation rates, initial estimates and limits of the torque loop."""

    k3: float = param(10.0, units="1/s", positive=True, description="k₃ (roll)")
    k4: float = param(10.0, units="1/s", positive=True, description="k₄ (roll)")
    k5: float = param(10.0, units="1/s", positive=True, description="k₅ (pitch)")
    k6: float = param(10.0, units="1/s", positive=True, description="k₆ (pitch)")
    k7: float = param(6.0, units="1/s", positive=True, description="k₇ (yaw)")
    k8: float = param(2.0, units="1/s", positive=True, description="k₈ (yaw)")
    gamma_I: tuple[float, ...] = param((1e4, 1e4, 1e4), length=3, min=0.0,
                                       description="γ_Ix, γ_Iy, γ_Iz (eqs. 22–23)")
    I_hat0_kgm2: tuple[float, ...] = param((0.05, 0.05, 0.05), length=3, units="kg·m²",
                                           positive=True, description="Î(0)")
    inertia_bounds_kgm2: tuple[float, ...] = param((0.01, 0.3), length=2, units="kg·m²",
                                                   positive=True,
                                                   description="projection bounds of Î")
    gamma_Theta: tuple[float, ...] = param((0.1, 0.1, 0.1), length=3, min=0.0,
                                           description="γ_φ, γ_θ, γ_ψ (eq. 24)")
    Theta_hat0: tuple[float, ...] = param((1.0, 1.0, 1.0), length=3,
                                          description="Θ̂_φ(0), Θ̂_θ(0), Θ̂_ψ(0)")
    Theta_bound: float = param(2.0, positive=True,
                               description="|Θ̂| bound (|Θ_φ| ≤ 1 for any rigid body)")
    gamma_tauq: tuple[float, ...] = param((0.1, 0.1), length=2, min=0.0,
                                          description="γ_xq, γ_yq (eq. 25)")
    tauq_bound_Nm: float = param(1.0, units="N·m", min=0.0, description="|τ̂_q| bound")
    torque_limit_Nm: tuple[float, ...] = param((5.0, 5.0, 2.0), length=3, units="N·m",
                                               positive=True, description="body torque clamp")
    command_filter_rad_s: float = param(40.0, units="rad/s", positive=True,
                                        description="bandwidth of the φ_d, θ_d command filter")
    adaptation: bool = param(True, description=(
        "run the adaptive laws (eqs. 22–25); false: Î, Θ̂, τ̂_q frozen at Î(0), Θ̂(0), 0, the "
        "ablation"))

    def __post_init__(self) -> None:
        require_bounds("inertia_bounds_kgm2", self.inertia_bounds_kgm2, "I_hat0_kgm2",
                       self.I_hat0_kgm2)
        require_bounds("Theta_bound", (-self.Theta_bound, self.Theta_bound), "Theta_hat0",
                       self.Theta_hat0)


@dataclass(frozen=True, eq=False)
class CommandFilterState:
    """The state of a :class:`CommandFilter` (read-only arrays, one entry per component)."""

    x: np.ndarray
    x_dot: np.ndarray
    x_ddot: np.ndarray


class CommandFilter:
    """Critically damped second-order filter: x, ẋ, ẍ following u (per component)."""

    def __init__(self, omega_rad_s: float, size: int) -> None:
        self.omega = omega_rad_s
        self.x = np.zeros(size)
        self.x_dot = np.zeros(size)
        self.x_ddot = np.zeros(size)

    def reset(self, x: np.ndarray) -> None:
        """At rest at ``x``."""
        self.x = np.array(x, dtype=float)
        self.x_dot = np.zeros_like(self.x)
        self.x_ddot = np.zeros_like(self.x)

    def state(self) -> CommandFilterState:
        return CommandFilterState(frozen_copy(self.x), frozen_copy(self.x_dot),
                                  frozen_copy(self.x_ddot))

    def with_state(self, state: CommandFilterState) -> CommandFilter:
        """A new filter of this bandwidth with ``state``; this one is unchanged."""
        new = copy.copy(self)
        new.x = np.array(state.x, dtype=float)
        new.x_dot = np.array(state.x_dot, dtype=float)
        new.x_ddot = np.array(state.x_ddot, dtype=float)
        return new

    def step(self, dt_s: float, u: np.ndarray) -> tuple[list[float], list[float], list[float]]:
        """Advance by ``dt_s`` exactly for a held input (sub-stepped semi-implicit Euler);
        returns the new x, ẋ, ẍ as floats."""
        w = self.omega
        n = max(1, math.ceil(dt_s * w / 0.2))
        h = dt_s / n
        x, x_dot, x_ddot = self.x.tolist(), self.x_dot.tolist(), self.x_ddot.tolist()
        u = floats(u)
        for _ in range(n):  # in floats: vectors of two
            x_ddot = [w * w * (u_i - x_i) - 2.0 * w * v_i
                      for u_i, x_i, v_i in zip(u, x, x_dot, strict=True)]
            x_dot = [v_i + h * a_i for v_i, a_i in zip(x_dot, x_ddot, strict=True)]
            x = [x_i + h * v_i for x_i, v_i in zip(x, x_dot, strict=True)]
        self.x, self.x_dot, self.x_ddot = np.array(x), np.array(x_dot), np.array(x_ddot)
        return x, x_dot, x_ddot


@dataclass(frozen=True, eq=False)
class AttitudeControlState:
    """The state of the torque loop: its estimates (read-only arrays) and its command filter."""

    I_hat_kgm2: np.ndarray  # (3,) Î_x, Î_y, Î_z
    Theta_hat: np.ndarray  # (3,) Θ̂_φ, Θ̂_θ, Θ̂_ψ
    tauq_hat_Nm: np.ndarray  # (2,) τ̂_xq, τ̂_yq
    filter: CommandFilterState  # of (φ_d, θ_d)


class AttitudeController:
    """The adaptive torque loop; holds Î, Θ̂, τ̂_q and the command filter (its state)."""

    def __init__(self, config: AttitudeControlConfig) -> None:
        self.config = config
        # per axis (φ, θ, ψ) as floats, the step works axis by axis: k_a, k_b, torque limit,
        # γ_I, γ_Θ, γ_q
        self._axes = list(zip((config.k3, config.k5, config.k7), (config.k4, config.k6, config.k8),
                              config.torque_limit_Nm, config.gamma_I, config.gamma_Theta,
                              (*config.gamma_tauq, 0.0), strict=True))
        self.I_hat = np.array(config.I_hat0_kgm2)
        self.Theta_hat = np.array(config.Theta_hat0)
        self.tauq_hat = np.zeros(3)
        self.filter = CommandFilter(config.command_filter_rad_s, 2)

    def estimates(self) -> dict[str, np.ndarray]:
        return {"I_hat_kgm2": self.I_hat.copy(), "Theta_hat": self.Theta_hat.copy(),
                "tauq_hat_Nm": self.tauq_hat[:2].copy()}

    def state(self) -> AttitudeControlState:
        """The estimates and the command filter's state, as a value (copies)."""
        return AttitudeControlState(frozen_copy(self.I_hat), frozen_copy(self.Theta_hat),
                                    frozen_copy(self.tauq_hat[:2]), self.filter.state())

    def with_state(self, state: AttitudeControlState) -> AttitudeController:
        """A new controller with this one's configuration and ``state`` (taken as given);
        this one is unchanged."""
        new = copy.copy(self)
        new.I_hat = np.array(state.I_hat_kgm2, dtype=float)
        new.Theta_hat = np.array(state.Theta_hat, dtype=float)
        new.tauq_hat = np.array([*state.tauq_hat_Nm, 0.0])
        new.filter = self.filter.with_state(state.filter)
        return new

    def reset(self, euler_zxy: np.ndarray) -> None:
        """The command filter at rest at the attitude (φ, θ) of ``euler_zxy``; the estimates
        stay."""
        self.filter.reset(euler_zxy[:2])

    def torque(self, dt_s: float, euler: np.ndarray, euler_rate: np.ndarray,
               euler_d: np.ndarray, euler_rate_d: np.ndarray,
               euler_acc_d: np.ndarray) -> np.ndarray:
        """τ (N·m) from Θ, Θ̇ and the reference Θ_d, Θ̇_d, Θ̈_d; updates the estimates."""
        return self._torque(dt_s, floats(euler), floats(euler_rate), floats(euler_d),
                            floats(euler_rate_d), floats(euler_acc_d))

    def _torque(self, dt_s: float, euler: list[float], rate: list[float], euler_d: list[float],
                rate_d: list[float], acc_d: list[float]) -> np.ndarray:
        """:meth:`torque` on floats, axis by axis (3-vectors: numpy's per-call cost would be
        most of the step)."""
        cfg = self.config
        adapt = cfg.adaptation
        e_a = [euler[0] - euler_d[0], euler[1] - euler_d[1], wrap_angle(euler[2] - euler_d[2])]
        phi_dot, theta_dot, psi_dot = rate
        coupling = (theta_dot * psi_dot, phi_dot * psi_dot, phi_dot * theta_dot)
        I_hat, Theta_hat, tauq_hat = (self.I_hat.tolist(), self.Theta_hat.tolist(),
                                      self.tauq_hat.tolist())
        lo, hi = cfg.inertia_bounds_kgm2
        T_lim, q_lim = cfg.Theta_bound, cfg.tauq_bound_Nm
        tau = []
        for i, (k_a, k_b, limit, g_I, g_T, g_q) in enumerate(self._axes):
            e_a_i, e_a_dot = e_a[i], rate[i] - rate_d[i]
            e_b = e_a_dot + k_a * e_a_i  # e₄, e₆, e₈
            tau_bar = (-e_a_i - k_b * e_b + acc_d[i] - k_a * e_a_dot
                       - Theta_hat[i] * coupling[i])
            tau.append(min(max(I_hat[i] * tau_bar + tauq_hat[i], -limit), limit))
            if adapt:  # axis i's estimates enter only axis i's torque, computed above
                I_hat[i] = projected_step(I_hat[i], -g_I * e_b * tau_bar, dt_s, lo, hi)
                Theta_hat[i] = projected_step(Theta_hat[i], g_T * e_b * coupling[i], dt_s,
                                              -T_lim, T_lim)
                tauq_hat[i] = projected_step(tauq_hat[i], -g_q * e_b, dt_s, -q_lim, q_lim)
        if adapt:
            self.I_hat, self.Theta_hat = np.array(I_hat), np.array(Theta_hat)
            self.tauq_hat = np.array(tauq_hat)
        return np.array(tau)

    def step(self, dt_s: float, euler: np.ndarray, euler_rate: np.ndarray, roll_pitch_d: np.ndarray,
             yaw_d: float, yaw_rate_d: float, yaw_acc_d: float) -> np.ndarray:
        """Filter (φ_d, θ_d), then :meth:`torque` with ψ_d and its derivatives from the NSB."""
        x, x_dot, x_ddot = self.filter.step(dt_s, roll_pitch_d)
        return self._torque(dt_s, floats(euler), floats(euler_rate), [*x, float(yaw_d)],
                            [*x_dot, float(yaw_rate_d)], [*x_ddot, float(yaw_acc_d)])
