"""The baseline "what people fly today": PX4's cascaded position controller for the UAV and plain
resolved-rate inverse kinematics for the arm, with no NSB coordination and no adaptation.

- :class:`CascadedPositionController` stands where the paper's adaptive position loop
  (:class:`~aerial_manip_ros.core.uav_control.UavPositionController`) does: PX4's mc_pos_control
  (:class:`~aerial_manip_ros.core.px4_control.Px4PositionControl`: P on position, PID on
  velocity, feed-forward of the reference velocity and acceleration, tilt limit and thrust
  saturation) with the model's nominal mass as its hover thrust; the thrust vector F_W gives the
  attitude setpoint (its direction, with ψ_d) and the collective thrust ‖F_W‖, as PX4 commands
  it, whatever the present attitude.
- :class:`ResolvedRateReference` stands where the NSB generator
  (:class:`~aerial_manip_ros.core.nsb.NsbGenerator`) does and returns the same
  :class:`~aerial_manip_ros.core.nsb.NsbReference`. The UAV flies the end-effector path
  shifted by the arm's nominal reach, p_d = p_Ed − R_z(ψ_d)·p_B_E(η₀), so that the arm in its
  nominal pose η₀ with the UAV level on its reference puts the end-effector on the path; ψ_d
  holds the heading of :meth:`ResolvedRateReference.reset`. The arm holds the end-effector on
  the path from the MEASURED UAV pose by resolved-rate inverse kinematics with damped least
  squares, J_η⁺ = J_ηᵀ(J_ηJ_ηᵀ + ρ²I)⁻¹, J_η = ∂p_W_E/∂η at (measured p, Θ; η_d):

      η̇_d = J_η⁺·((ṗ_Ed − ṗ_d) + K·(p_Ed − p_W_E(p, Θ, η_d))),

  η_d integrated, each joint rate limited to ``max_rate_rad_s`` and η_d clamped to the rig's
  joint limits. The feed-forward is the end-effector path's velocity relative to the UAV
  reference, which carries the path's motion itself: with the shift constant ṗ_Ed − ṗ_d = 0, and
  the arm corrects only what the UAV misses (feeding ṗ_Ed to the arm as well would move the
  end-effector twice). No subtasks, no redundancy resolution.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .nsb import NsbReference
from .params import param, require, section
from .px4_control import (
    Px4PositionControl,
    Px4PositionControlGains,
    Px4PositionControlState,
)
from .rig import RigModel
from .rotations import rot_z, thrust_direction_to_euler_zxy
from .uav_control import UavCommand


@dataclass(frozen=True)
class BaselineConfig:
    """The baseline: PX4's position cascade for the UAV, resolved-rate IK for the arm."""

    position: Px4PositionControlGains = section(Px4PositionControlGains,
                                                "PX4 mc_pos_control cascade of the UAV")
    ik_gain: tuple[float, ...] = param((1.0, 1.0, 1.0), length=3, units="1/s", min=0.0,
                                       description="K: end-effector error feedback of the "
                                                   "resolved-rate IK (the NSB's λ by default)")
    ik_damping_m: float = param(0.05, units="m/rad", positive=True,
                                description="ρ of the damped least squares "
                                            "J_η⁺ = J_ηᵀ(J_ηJ_ηᵀ + ρ²I)⁻¹")
    eta_nominal_rad: tuple[float, ...] = param((0.0, 0.5, 1.0), units="rad",
                                               description="η₀: the arm's nominal pose, one "
                                                           "per joint; the UAV flies the "
                                                           "end-effector path shifted by "
                                                           "−R_z(ψ_d)·p_B_E(η₀)")
    max_rate_rad_s: float = param(3.0, units="rad/s", positive=True,
                                  description="largest rate of each joint reference η_d")
    accel_filter_tau_s: float = param(0.05, units="s", positive=True,
                                      description="time constant of the derivative filters "
                                                  "of p̈_d and η̈_d")


class CascadedPositionController:
    """PX4's cascade as the UAV position loop: the interface of
    :class:`~aerial_manip_ros.core.uav_control.UavPositionController` (no estimates)."""

    def __init__(self, config: BaselineConfig, mass_kg: float, gravity_m_s2: float) -> None:
        self.config = config
        self._control = Px4PositionControl(config.position, mass_kg, gravity_m_s2)

    def state(self) -> Px4PositionControlState:
        return self._control.state()

    def with_state(self, state: Px4PositionControlState) -> CascadedPositionController:
        """A copy of this controller carrying ``state``."""
        other = CascadedPositionController(self.config, self._control.mass_kg,
                                           self._control.gravity_m_s2)
        other._control = self._control.with_state(state)
        return other

    def estimates(self) -> dict[str, float | np.ndarray]:
        return {}

    def step(self, dt_s: float, p: np.ndarray, v: np.ndarray, euler_zxy: np.ndarray,
             p_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray, yaw_d: float) -> UavCommand:
        """One control step: measured p (m), v (m/s), Θ (rad; unused: PX4 commands the
        collective thrust ‖F_W‖ at any attitude); reference p_d, ṗ_d, p̈_d, ψ_d. The command's
        e1 is p − p_d, its e2 the velocity error v − v_sp of the velocity PID."""
        F, v_sp = self._control.update(dt_s, p, v, p_d, v_d, a_d)
        thrust = float(np.linalg.norm(F))
        roll_d, pitch_d = thrust_direction_to_euler_zxy(F / thrust, yaw_d)
        return UavCommand(thrust, roll_d, pitch_d, yaw_d, F, p - p_d, v - v_sp)

    def degradations(self) -> tuple[str, ...]:
        """What bounded the last command, one line each for the diagnostics (empty: nothing):
        the thrust limits, the tilt limit, the velocity limits, the vertical integrator at its
        ±g bound. Each line reads "<what> (<numbers>)"."""
        c = self._control
        st = c.status
        if st is None:
            return ()
        gains = self.config.position
        lo, hi = gains.thrust_range_N
        out = []
        if st.thrust_asked_N > hi or st.thrust_asked_N < lo:
            limit, which = (hi, "upper") if st.thrust_asked_N > hi else (lo, "lower")
            out.append(f"thrust saturated at its {which} limit (asked {st.thrust_asked_N:.1f} N, "
                       f"limit {limit:g} N)")
        if st.tilt_limited:
            out.append(f"force tilt limited (max {gains.tilt_max_deg:g}°)")
        if st.velocity_limited:
            out.append(f"velocity setpoint limited (max {gains.vel_max_xy_m_s:g} m/s horizontal, "
                       f"{gains.vel_max_up_m_s:g} up, {gains.vel_max_down_m_s:g} down)")
        vel_int_z = float(c.state().vel_int_m_s2[2])
        if abs(vel_int_z) >= c.gravity_m_s2:
            out.append(f"vertical velocity integrator at its bound ({vel_int_z:.2f} m/s², "
                       f"±g)")
        return tuple(out)


@dataclass(frozen=True)
class ResolvedRateState:
    """What :class:`ResolvedRateReference` carries between steps."""

    psi_d: float  # rad, held
    v_W_Bd: np.ndarray  # (3,) m/s, last UAV reference velocity
    a_W_Bd: np.ndarray  # (3,) m/s², filtered
    eta_d: np.ndarray  # (n,) rad
    eta_dot_d: np.ndarray  # (n,) rad/s
    eta_ddot_d: np.ndarray  # (n,) rad/s², filtered


class ResolvedRateReference:
    """The baseline's reference: the UAV on the shifted end-effector path, the arm on
    resolved-rate IK from the measured UAV pose. The interface of
    :class:`~aerial_manip_ros.core.nsb.NsbGenerator` (``reset``, ``step``, ``degradations``)."""

    def __init__(self, config: BaselineConfig, rig: RigModel) -> None:
        n = rig.n_joints
        require(len(config.eta_nominal_rad) == n, "eta_nominal_rad", config.eta_nominal_rad,
                f"expected {n} elements, one per joint")
        limits = rig.joint_limits_rad
        self._lo = np.where(np.isnan(limits[:, 0]), -np.inf, limits[:, 0])
        self._hi = np.where(np.isnan(limits[:, 1]), np.inf, limits[:, 1])
        eta0 = np.array(config.eta_nominal_rad)
        for i, (e, lo, hi) in enumerate(zip(eta0, self._lo, self._hi, strict=True)):
            require(lo <= e <= hi, f"eta_nominal_rad[{i}]", float(e),
                    f"must lie within the joint limits of {rig.joint_names[i]} [{lo}, {hi}]")
        self.config = config
        self.rig = rig
        self.r0_B = rig.ee_position_B(eta0)  # p_B_E(η₀), m
        self._K = np.array(config.ik_gain)
        self._rho2 = config.ik_damping_m ** 2
        self.last_damping = self._rho2  # ρ² of J_η⁺, always on
        self._state = ResolvedRateState(0.0, np.zeros(3), np.zeros(3), eta0.copy(), np.zeros(n),
                                        np.zeros(n))
        self._held: tuple[tuple[int, str], ...] = ()  # joints clamped at a limit by the last step
        self._rate_asked = 0.0

    def state(self) -> ResolvedRateState:
        return self._state

    def with_state(self, state: ResolvedRateState) -> ResolvedRateReference:
        """A copy of this reference carrying ``state``."""
        other = ResolvedRateReference(self.config, self.rig)
        other._state = state
        return other

    def reset(self, q: np.ndarray) -> None:
        """Start at the generalized coordinates ``q`` (at rest): η_d = η (clamped to the joint
        limits), ψ_d = ψ."""
        require(q.shape == (self.rig.n_q,), "q", q.shape, f"expected shape ({self.rig.n_q},)")
        n = self.rig.n_joints
        self._state = ResolvedRateState(float(q[5]), np.zeros(3), np.zeros(3),
                                        np.clip(q[6:], self._lo, self._hi), np.zeros(n),
                                        np.zeros(n))

    def uav_position(self, p_W_Ed: np.ndarray, psi_d: float) -> np.ndarray:
        """p_d = p_Ed − R_z(ψ_d)·p_B_E(η₀), m: the UAV reference for the end-effector at
        ``p_W_Ed``."""
        return p_W_Ed - rot_z(psi_d) @ self.r0_B

    def step(self, dt_s: float, q: np.ndarray, p_W_Ed: np.ndarray,
             v_W_Ed: np.ndarray) -> NsbReference:
        """Advance the reference by ``dt_s`` given the measured q and the mission (p_ed, ṗ_ed)."""
        cfg = self.config
        st = self._state
        alpha = dt_s / (cfg.accel_filter_tau_s + dt_s)
        a_Bd = st.a_W_Bd + alpha * ((v_W_Ed - st.v_W_Bd) / dt_s - st.a_W_Bd)
        q_b = q.astype(float)
        q_b[6:] = st.eta_d
        p_E, J = self.rig.fk_jacobian(q_b)
        J_eta = J[:, 6:]
        v = self._K * (p_W_Ed - p_E)  # the feed-forward ṗ_Ed − ṗ_d is zero (module docstring)
        A = J_eta @ J_eta.T + self._rho2 * np.identity(3)
        eta_dot = J_eta.T @ np.linalg.solve(A, v)
        self._rate_asked = float(np.max(np.abs(eta_dot)))
        if self._rate_asked > cfg.max_rate_rad_s:
            eta_dot = eta_dot * (cfg.max_rate_rad_s / self._rate_asked)
        eta_free = st.eta_d + dt_s * eta_dot
        eta_d = np.clip(eta_free, self._lo, self._hi)
        self._held = tuple((i, "lower" if eta_free[i] < self._lo[i] else "upper")
                           for i in np.flatnonzero(eta_d != eta_free))
        eta_dot = (eta_d - st.eta_d) / dt_s
        eta_ddot = st.eta_ddot_d + alpha * ((eta_dot - st.eta_dot_d) / dt_s - st.eta_ddot_d)
        v_Bd = v_W_Ed.astype(float)
        self._state = ResolvedRateState(st.psi_d, v_Bd, a_Bd, eta_d, eta_dot, eta_ddot)
        return NsbReference(
            p_W_Bd=self.uav_position(p_W_Ed, st.psi_d), v_W_Bd=v_Bd, a_W_Bd=a_Bd.copy(),
            psi_d=st.psi_d, psi_dot_d=0.0, psi_ddot_d=0.0, eta_d=eta_d, eta_dot_d=eta_dot,
            eta_ddot_d=eta_ddot.copy(), e_e=self.rig.fk(q) - p_W_Ed, subtask_values={})

    def degradations(self, obstacle_names: Sequence[str] = ()) -> tuple[str, ...]:
        """What bounded the last step, one line each for the diagnostics (empty: nothing): a
        joint reference held at its limit, the joint rates limited. ``obstacle_names`` is
        accepted for the NSB generator's interface; the baseline avoids no obstacle."""
        cfg = self.config
        eta_d = self._state.eta_d
        out = [f"joint reference held at its limit ({self.rig.joint_names[i]} {which} "
               f"{eta_d[i]:.3f} rad)" for i, which in self._held]
        if self._rate_asked > cfg.max_rate_rad_s:
            out.append(f"joint reference rate limited ({self._rate_asked:.2f} rad/s asked, max "
                       f"{cfg.max_rate_rad_s:g})")
        return tuple(out)

