"""Adaptive backstepping position loop of the UAV: eqs. (15), (16), (19), (22), (23).

e₁ = p − p_d, e₂ = ė₁ + k₁e₁ (eq. 16). The nominal acceleration vector of eq. (19),
a = F̄·R_μ = −e₁ − k₂e₂ + gμ₃ + p̈_d − k₁ė₁, is realized as the force vector
F_W = m̂·a − F̂_q (eq. 15). A multirotor cannot apply F_W directly: its direction fixes the
desired roll and pitch (with ψ_d from the NSB generator) and the thrust is F = R_μᵀ·F_W, reading
the paper's "R_μ⁻¹" of a 3-vector as the left inverse R_μᵀ of the unit vector R_μ. With the
attitude tracked, R_μ F = F_W and the proof of eq. (29) applies unchanged.

Adaptive laws (projected onto physical bounds, see :mod:`.adaptive`):
m̂̇ = −γ_m·e₂ᵀa (eq. 22), F̂̇_q = γ_Fq ⊙ e₂ (eq. 23); with ``adaptation`` false both stay at
their values (the ablation). The estimates are the loop's state (:class:`UavControlState`,
:meth:`UavPositionController.state`, :meth:`UavPositionController.with_state`).

Safety limits outside the paper: the tilt of F_W is limited to ``max_tilt_rad`` (its horizontal
part is scaled down; a force asked downward keeps an upward F_z of 1 mN) and the thrust is
clamped to ``thrust_range_N``. :meth:`UavPositionController.degradations` names, for the
diagnostics, a limit that bound the last command and an estimate held at its projection bound.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from .adaptive import bound_message, frozen_copy, projected_step
from .params import param, require, require_bounds
from .rotations import euler_zxy_to_R_entries, floats, thrust_direction_to_euler_zxy


@dataclass(frozen=True)
class UavControlConfig:
    """Gains, adaptation rates, initial estimates and limits of the position loop."""

    k1: tuple[float, ...] = param((1.0, 1.0, 1.0), length=3, units="1/s", positive=True,
                                  description="k₁ (eq. 16)")
    k2: tuple[float, ...] = param((1.0, 1.0, 1.0), length=3, units="1/s", positive=True,
                                  description="k₂ (eq. 19)")
    gamma_m: float = param(1.0, min=0.0, description="γ_m, mass adaptation rate (eq. 22)")
    gamma_Fq: tuple[float, ...] = param((0.001, 0.001, 0.0), length=3, min=0.0,
                                        description="γ_Fq, disturbance adaptation (eq. 23)")
    m_hat0_kg: float = param(3.1, units="kg", positive=True, description="m̂(0)")
    mass_bounds_kg: tuple[float, ...] = param((1.0, 8.0), length=2, units="kg", positive=True,
                                              description="projection bounds of m̂")
    Fq_bound_N: float = param(10.0, units="N", min=0.0,
                              description="projection bound of each component of F̂_q")
    thrust_range_N: tuple[float, ...] = param((0.0, 70.0), length=2, units="N", min=0.0,
                                              description="thrust clamp")
    max_tilt_rad: float = param(0.6, units="rad", positive=True, max=1.4,
                                description="largest tilt of the commanded force")
    adaptation: bool = param(True, description=(
        "run the adaptive laws (eqs. 22, 23); false: m̂ and F̂_q frozen at their values (m̂(0), "
        "0 from the start), the ablation"))

    def __post_init__(self) -> None:
        require_bounds("mass_bounds_kg", self.mass_bounds_kg, "m_hat0_kg", self.m_hat0_kg)
        require(self.thrust_range_N[0] < self.thrust_range_N[1], "thrust_range_N",
                self.thrust_range_N, "lower bound must be below upper")


@dataclass(frozen=True)
class UavCommand:
    """Output of the position loop: thrust and attitude setpoint (ENU/FLU, Euler z-x-y)."""

    thrust_N: float
    roll_d: float
    pitch_d: float
    yaw_d: float
    force_W_N: np.ndarray  # (3,) the force vector F_W before the thrust projection
    e1: np.ndarray
    e2: np.ndarray


@dataclass(frozen=True, eq=False)
class UavControlState:
    """The state of the position loop: its estimates."""

    m_hat_kg: float  # m̂
    Fq_hat_N: np.ndarray  # (3,) F̂_q in W, read-only


class UavPositionController:
    """The adaptive position loop; holds the estimates m̂ and F̂_q (its state)."""

    def __init__(self, config: UavControlConfig, gravity_m_s2: float) -> None:
        self.g = gravity_m_s2
        self.m_hat = config.m_hat0_kg
        self.Fq_hat = np.zeros(3)
        self._last: tuple[float, float, float, bool] | None = None  # see degradations()
        self.reconfigure(config)

    def reconfigure(self, config: UavControlConfig) -> None:
        """New gains and bounds; the estimates carry over, projected into the new bounds."""
        self.config = config
        self._k1 = tuple(map(float, config.k1))
        self._k2 = tuple(map(float, config.k2))
        self._gamma_Fq = tuple(map(float, config.gamma_Fq))
        self._m_lo, self._m_hi = config.mass_bounds_kg
        self._tan_tilt = math.tan(config.max_tilt_rad)
        self.m_hat = min(max(self.m_hat, self._m_lo), self._m_hi)
        self.Fq_hat = np.clip(self.Fq_hat, -config.Fq_bound_N, config.Fq_bound_N)

    def estimates(self) -> dict[str, float | np.ndarray]:
        return {"m_hat_kg": self.m_hat, "Fq_hat_N": self.Fq_hat.copy()}

    def state(self) -> UavControlState:
        """The estimates, as a value (copies)."""
        return UavControlState(float(self.m_hat), frozen_copy(self.Fq_hat))

    def with_state(self, state: UavControlState) -> UavPositionController:
        """A new controller with this one's configuration and ``state`` (taken as given, not
        projected); this one is unchanged."""
        new = copy.copy(self)
        new.m_hat = float(state.m_hat_kg)
        new.Fq_hat = np.array(state.Fq_hat_N, dtype=float)
        return new

    def nominal_acceleration(self, p: np.ndarray, v: np.ndarray, p_d: np.ndarray,
                             v_d: np.ndarray, a_d: np.ndarray) -> tuple[np.ndarray, ...]:
        """(a, e₁, e₂): eq. (19)'s F̄R_μ and the errors of eq. (16)."""
        return tuple(np.array(x) for x in self._nominal(p, v, p_d, v_d, a_d))

    def _nominal(self, p: np.ndarray, v: np.ndarray, p_d: np.ndarray, v_d: np.ndarray,
                 a_d: np.ndarray) -> tuple[list[float], list[float], list[float]]:
        """:meth:`nominal_acceleration` in floats (3-vectors: numpy's per-call cost would be
        most of the step)."""
        (px, py, pz), (vx, vy, vz) = floats(p), floats(v)
        (pdx, pdy, pdz), (vdx, vdy, vdz), (adx, ady, adz) = floats(p_d), floats(v_d), floats(a_d)
        (k1x, k1y, k1z), (k2x, k2y, k2z) = self._k1, self._k2
        e1x, e1y, e1z = px - pdx, py - pdy, pz - pdz
        dx, dy, dz = vx - vdx, vy - vdy, vz - vdz  # ė₁
        e2x, e2y, e2z = dx + k1x * e1x, dy + k1y * e1y, dz + k1z * e1z
        a = [-e1x - k2x * e2x + adx - k1x * dx, -e1y - k2y * e2y + ady - k1y * dy,
             -e1z - k2z * e2z + adz - k1z * dz + self.g]
        return a, [e1x, e1y, e1z], [e2x, e2y, e2z]

    def step(self, dt_s: float, p: np.ndarray, v: np.ndarray, euler_zxy: np.ndarray,
             p_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray, yaw_d: float) -> UavCommand:
        """One control step: measured p (m), v (m/s), Θ (rad); reference p_d, ṗ_d, p̈_d, ψ_d."""
        cfg = self.config
        a, e1, e2 = self._nominal(p, v, p_d, v_d, a_d)
        ax, ay, az = a
        m_hat, (qx, qy, qz) = self.m_hat, self.Fq_hat.tolist()
        fx, fy, Fz_asked = m_hat * ax - qx, m_hat * ay - qy, m_hat * az - qz
        fz = max(Fz_asked, 1e-3)
        horizontal = math.hypot(fx, fy)
        tilt_limited = horizontal > fz * self._tan_tilt
        if tilt_limited:
            scale = fz * self._tan_tilt / horizontal
            fx, fy = fx * scale, fy * scale
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        roll_d, pitch_d = thrust_direction_to_euler_zxy((fx / norm, fy / norm, fz / norm), yaw_d)
        lo, hi = cfg.thrust_range_N
        R = euler_zxy_to_R_entries(*floats(euler_zxy))
        thrust_asked = R[2] * fx + R[5] * fy + R[8] * fz  # R_μᵀ·F_W, R_μ the last column
        thrust = min(max(thrust_asked, lo), hi)
        self._last = (thrust_asked, horizontal, Fz_asked, tilt_limited)
        if cfg.adaptation:
            e2x, e2y, e2z = e2
            self.m_hat = projected_step(m_hat, -cfg.gamma_m * (e2x * ax + e2y * ay + e2z * az),
                                        dt_s, self._m_lo, self._m_hi)
            b = cfg.Fq_bound_N
            gx, gy, gz = self._gamma_Fq
            self.Fq_hat = np.array([projected_step(qx, gx * e2x, dt_s, -b, b),
                                    projected_step(qy, gy * e2y, dt_s, -b, b),
                                    projected_step(qz, gz * e2z, dt_s, -b, b)])
        return UavCommand(thrust, roll_d, pitch_d, yaw_d, np.array([fx, fy, fz]), np.array(e1),
                          np.array(e2))

    def degradations(self) -> tuple[str, ...]:
        """What bounded the last command or is held at a bound, one line each for the
        diagnostics (empty: nothing): the thrust clamp, the tilt limit, m̂ and each adapting
        component of F̂_q on its projection bound. Each line reads "<what> (<numbers>)". Cheap;
        reads values the step stored."""
        cfg = self.config
        out = []
        if self._last is not None:
            thrust_asked, horizontal, Fz_asked, tilt_limited = self._last
            lo, hi = cfg.thrust_range_N
            if thrust_asked > hi or thrust_asked < lo:
                limit, which = (hi, "upper") if thrust_asked > hi else (lo, "lower")
                out.append(f"thrust saturated at its {which} limit (asked {thrust_asked:.1f} N, "
                           f"limit {limit:g} N)")
            if tilt_limited:
                out.append(f"force tilt limited (asked "
                           f"{math.degrees(math.atan2(horizontal, Fz_asked)):.0f}°, max "
                           f"{math.degrees(cfg.max_tilt_rad):.0f}°)")
        if cfg.gamma_m > 0.0:
            out.append(bound_message("m̂", self.m_hat, self._m_lo, self._m_hi, "kg"))
        if cfg.Fq_bound_N > 0.0:
            out += [bound_message(f"F̂_q {axis}", float(value), -cfg.Fq_bound_N, cfg.Fq_bound_N, "N")
                    for axis, value, gamma in zip("xyz", self.Fq_hat, cfg.gamma_Fq, strict=True)
                    if gamma > 0.0]
        return tuple(m for m in out if m)
