"""The baseline (core/baseline.py) and PX4's position cascade it flies (core/px4_control.py),
against closed forms: the thrust vector and its attitude, the P-only steady state under a force
disturbance and a mass error, PX4's anti-windup, the IK's fixed point and the joint limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aerial_manip_ros.core.baseline import (
    BaselineConfig,
    CascadedPositionController,
    ResolvedRateReference,
)
from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.px4_control import (
    Px4PositionControl,
    Px4PositionControlGains,
    constrain_xy,
)
from aerial_manip_ros.core.rig import RigConfig, RigModel
from aerial_manip_ros.core.rotations import thrust_axis

G = 9.81
M_NOMINAL = 3.2


def _config(**position) -> BaselineConfig:
    return BaselineConfig(position=Px4PositionControlGains(**position))


def test_defaults_are_px4s() -> None:
    g = Px4PositionControlGains()
    assert (g.pos_p_xy, g.pos_p_z, g.vel_p_xy, g.vel_p_z) == (0.95, 1.0, 1.8, 4.0)
    assert (g.vel_i_xy, g.vel_d_xy, g.vel_i_z, g.vel_d_z) == (0.4, 0.2, 2.0, 0.0)
    assert (g.tilt_max_deg, g.vel_max_xy_m_s, g.vel_max_up_m_s, g.vel_max_down_m_s) == (
        45.0, 12.0, 3.0, 1.5)
    assert g.decouple_acceleration and g.vel_deriv_lp_hz == 5.0


@pytest.mark.parametrize("decouple", [True, False])
def test_thrust_vector_closed_form(decouple: bool) -> None:
    ctl = Px4PositionControl(Px4PositionControlGains(decouple_acceleration=decouple), M_NOMINAL, G)
    a = np.array([0.7, -0.4, 0.5])
    F, tilted, asked = ctl.thrust_vector(a)
    axis = np.array([a[0], a[1], G + (0.0 if decouple else a[2])])
    assert not tilted
    np.testing.assert_allclose(F / np.linalg.norm(F), axis / np.linalg.norm(axis), atol=1e-12)
    assert F[2] == pytest.approx(M_NOMINAL * (a[2] + G))  # hover-thrust scaling: m·(a_z + g)
    assert asked == pytest.approx(np.linalg.norm(F))


def test_thrust_vector_tilt_limit() -> None:
    ctl = Px4PositionControl(Px4PositionControlGains(tilt_max_deg=30.0), M_NOMINAL, G)
    F, tilted, _ = ctl.thrust_vector(np.array([30.0, 10.0, 0.0]))
    assert tilted
    assert math.degrees(math.atan2(math.hypot(F[0], F[1]), F[2])) == pytest.approx(30.0)
    assert F[1] / F[0] == pytest.approx(10.0 / 30.0)  # horizontal direction kept
    assert F[2] == pytest.approx(M_NOMINAL * G)


@pytest.mark.parametrize("psi", [0.0, 0.9, -2.5])
def test_command_attitude_closed_form(psi: float) -> None:
    """First step at the setpoint: a_sp = p̈_d, so F is the thrust vector of the feed-forward,
    the thrust ‖F‖ and the Euler angles put the body z on F; in the heading frame a forward
    acceleration is a pitch atan2(a, g) and no roll."""
    ctl = CascadedPositionController(BaselineConfig(), M_NOMINAL, G)
    c, s = math.cos(psi), math.sin(psi)
    a_fwd = 1.3
    a_d = np.array([a_fwd * c, a_fwd * s, 0.4])
    p = np.array([1.0, 2.0, 1.5])
    cmd = ctl.step(0.01, p, np.zeros(3), np.zeros(3), p, np.zeros(3), a_d, psi)
    assert cmd.pitch_d == pytest.approx(math.atan2(a_fwd, G))
    assert cmd.roll_d == pytest.approx(0.0, abs=1e-12)
    assert cmd.thrust_N == pytest.approx(M_NOMINAL * (0.4 + G) / math.cos(cmd.pitch_d))
    np.testing.assert_allclose(cmd.thrust_N * thrust_axis(cmd.roll_d, cmd.pitch_d, psi),
                               cmd.force_W_N, atol=1e-9)
    assert ctl.estimates() == {}


def _fly(ctl: CascadedPositionController, p_d: np.ndarray, mass_true: float,
         force_W: np.ndarray, duration_s: float, dt: float = 0.02) -> tuple[np.ndarray, ...]:
    """A point mass flown by the command as an ideal attitude loop realizes it: the thrust
    along thrust_axis(φ_d, θ_d, ψ_d), plus a constant force, with the TRUE mass."""
    p = np.array([0.4, -0.3, 0.7])
    v = np.zeros(3)
    for _ in range(int(round(duration_s / dt))):
        cmd = ctl.step(dt, p, v, np.zeros(3), p_d, np.zeros(3), np.zeros(3), 0.3)
        f = cmd.thrust_N * thrust_axis(cmd.roll_d, cmd.pitch_d, cmd.yaw_d) + force_W
        v = v + dt * (f / mass_true - np.array([0.0, 0.0, G]))
        p = p + dt * v
    return p, v


MASS_TRUE = 2.9
DISTURBANCE_N = np.array([0.8, -0.5, 0.0])


def test_hover_converges_and_integrator_removes_a_force_disturbance() -> None:
    p_d = np.array([0.0, 0.0, 1.0])
    ctl = CascadedPositionController(BaselineConfig(), MASS_TRUE, G)
    p, v = _fly(ctl, p_d, MASS_TRUE, DISTURBANCE_N + np.array([0.0, 0.0, -2.0]), 60.0)
    np.testing.assert_allclose(p, p_d, atol=2e-3)
    np.testing.assert_allclose(v, 0.0, atol=2e-3)
    assert ctl.degradations() == ()


def test_vertical_integrator_removes_a_mass_error() -> None:
    p_d = np.array([0.0, 0.0, 1.0])
    ctl = CascadedPositionController(BaselineConfig(), M_NOMINAL, G)
    p, _ = _fly(ctl, p_d, MASS_TRUE, np.zeros(3), 60.0)
    np.testing.assert_allclose(p, p_d, atol=2e-3)


def test_mass_error_leaks_through_the_tracking_anti_windup() -> None:
    """PX4's behaviour with a wrong hover thrust and MPC_ACC_DECOUPLE: the thrust produces
    a_xy·(a_z + g)/g = a_xy·m_true/m_nom, less than asked, so the tracking anti-windup runs at
    the equilibrium and holds e_v = (2/K_v)·a_xy·(1 − m_true/m_nom) ≠ 0, with a_xy = −F_d/m_true:
    a steady horizontal offset (PX4's hover-thrust estimator removes its cause)."""
    p_d = np.array([0.0, 0.0, 1.0])
    ctl = CascadedPositionController(BaselineConfig(), M_NOMINAL, G)
    p, _ = _fly(ctl, p_d, MASS_TRUE, DISTURBANCE_N, 60.0)
    a_xy = -DISTURBANCE_N[:2] / MASS_TRUE
    e_xy = (2.0 / 1.8) * a_xy * (1.0 - MASS_TRUE / M_NOMINAL) / 0.95
    np.testing.assert_allclose(p_d[:2] - p[:2], e_xy, atol=1e-3)
    assert abs(e_xy[0]) > 0.02


def test_without_integrator_the_steady_offset_is_the_p_cascades() -> None:
    """P-only steady state: F_z = m_true·g fixes a_z = g·(m_true/m_nom − 1) = K_vz·K_pz·e_z,
    and the horizontal force balance a_xy = −F_d/m_true = K_v·K_p·e_xy (e = p_d − p)."""
    gains = Px4PositionControlGains(vel_i_xy=0.0, vel_i_z=0.0)
    ctl = CascadedPositionController(BaselineConfig(position=gains), M_NOMINAL, G)
    p_d = np.array([0.0, 0.0, 1.0])
    p, _ = _fly(ctl, p_d, MASS_TRUE, DISTURBANCE_N, 40.0)
    e = p_d - p
    np.testing.assert_allclose(e[:2], -DISTURBANCE_N[:2] / (MASS_TRUE * 1.8 * 0.95), atol=1e-3)
    assert e[2] == pytest.approx(G * (MASS_TRUE / M_NOMINAL - 1.0) / (4.0 * 1.0), abs=1e-3)


def test_vertical_anti_windup_freezes_the_integrator_at_the_thrust_limit() -> None:
    p_d = np.array([0.0, 0.0, 10.0])
    dt = 0.01
    saturated = Px4PositionControl(Px4PositionControlGains(thrust_range_N=(6.5, 40.0)),
                                   M_NOMINAL, G)
    free = Px4PositionControl(Px4PositionControlGains(thrust_range_N=(6.5, 100.0)), M_NOMINAL, G)
    for ctl in (saturated, free):
        ctl.update(dt, np.zeros(3), np.zeros(3), p_d, np.zeros(3), np.zeros(3))
    assert saturated.status.thrust_N == pytest.approx(40.0)
    assert saturated.state().vel_int_m_s2[2] == 0.0
    # e_v,z is the climb-rate limit 3 m/s (MPC_Z_VEL_MAX_UP), integrated with MPC_Z_VEL_I_ACC
    assert free.state().vel_int_m_s2[2] == pytest.approx(2.0 * 3.0 * dt)


def test_horizontal_tracking_anti_windup_closed_form() -> None:
    """A far setpoint: v_sp = 12 m/s (MPC_XY_VEL_MAX), a_sp = 1.8·12 is tilt limited to
    g·tan 45° = g; the integrator sees e_v − (2/K_v)(a_sp − a_produced)."""
    dt = 0.01
    ctl = Px4PositionControl(Px4PositionControlGains(), M_NOMINAL, G)
    F, v_sp = ctl.update(dt, np.zeros(3), np.zeros(3), np.array([100.0, 0.0, 0.0]), np.zeros(3),
                         np.zeros(3))
    assert v_sp[0] == pytest.approx(12.0)
    assert ctl.status.tilt_limited and ctl.status.velocity_limited
    assert F[0] / M_NOMINAL == pytest.approx(G)
    e_aw = 12.0 - (2.0 / 1.8) * (1.8 * 12.0 - G)
    assert ctl.state().vel_int_m_s2[0] == pytest.approx(0.4 * e_aw * dt)


def test_constrain_xy_gives_the_first_vector_priority() -> None:
    v0, v1 = np.array([3.0, 0.0]), np.array([0.0, 10.0])
    np.testing.assert_allclose(constrain_xy(v0, 0.1 * v1, 5.0), [3.0, 1.0])
    out = constrain_xy(v0, v1, 5.0)
    np.testing.assert_allclose(out, [3.0, 4.0])  # |v0 + s·v1| = 5 at s = 0.4
    np.testing.assert_allclose(constrain_xy(np.array([6.0, 8.0]), v1, 5.0), [3.0, 4.0])


def test_controller_state_round_trip() -> None:
    ctl = CascadedPositionController(BaselineConfig(), M_NOMINAL, G)
    p_d = np.array([0.5, 0.0, 1.0])
    args = (np.array([0.1, 0.2, 0.9]), np.array([0.3, -0.1, 0.2]), np.zeros(3), p_d,
            np.zeros(3), np.zeros(3), 0.0)
    for _ in range(5):
        ctl.step(0.01, *args)
    copy = ctl.with_state(ctl.state())
    a, b = ctl.step(0.01, *args), copy.step(0.01, *args)
    np.testing.assert_array_equal(a.force_W_N, b.force_W_N)


@pytest.fixture
def rig() -> RigModel:
    return RigModel(RigConfig())


def test_uav_reference_puts_the_nominal_arm_on_the_path(rig: RigModel) -> None:
    cfg = BaselineConfig()
    ref = ResolvedRateReference(cfg, rig)
    rng = np.random.default_rng(4)
    for _ in range(5):
        p_ed, psi = rng.uniform(-2.0, 2.0, 3), rng.uniform(-math.pi, math.pi)
        q = np.concatenate([ref.uav_position(p_ed, psi), [0.0, 0.0, psi], cfg.eta_nominal_rad])
        np.testing.assert_allclose(rig.fk(q), p_ed, atol=1e-12)


def test_ik_converges_onto_a_static_target_from_a_fixed_uav_pose(rig: RigModel) -> None:
    """The fixed point of η̇_d = J_η⁺·K·e with ρ > 0 and a regular J_η is e = 0."""
    q = np.array([0.1, -0.2, 1.5, 0.05, -0.03, 0.4, 0.0, 0.5, 1.0])
    target = rig.fk(np.concatenate([q[:6], [0.3, 0.8, 0.6]]))
    ref = ResolvedRateReference(BaselineConfig(), rig)
    ref.reset(q)
    v0 = np.zeros(3)
    eta_prev = q[6:].copy()
    dt = 0.02
    for _ in range(1500):
        out = ref.step(dt, q, target, v0)
        assert np.max(np.abs(out.eta_dot_d - (out.eta_d - eta_prev) / dt)) < 1e-9
        eta_prev = out.eta_d.copy()
    np.testing.assert_allclose(rig.fk(np.concatenate([q[:6], out.eta_d])), target, atol=1e-4)
    assert out.psi_d == pytest.approx(0.4) and out.subtask_values == {}
    np.testing.assert_allclose(out.v_W_Bd, v0)
    assert ref.degradations() == ()


def test_ik_holds_the_joint_limits_for_a_target_out_of_reach(rig: RigModel) -> None:
    q = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0])
    target = np.array([-1.5, 0.0, 0.6])  # behind and below: joint 2 pushed past −0.5 rad
    ref = ResolvedRateReference(BaselineConfig(), rig)
    ref.reset(q)
    lo, hi = rig.joint_limits_rad[:, 0], rig.joint_limits_rad[:, 1]
    held = False
    for _ in range(300):
        out = ref.step(0.02, q, target, np.zeros(3))
        assert np.all(out.eta_d >= lo) and np.all(out.eta_d <= hi)
        assert np.all(np.isfinite(out.eta_dot_d))
        held = held or any(d.startswith("joint reference held at its limit")
                           for d in ref.degradations())
    assert held
    assert np.linalg.norm(out.e_e) > 0.5  # the task is not met: the error stays, bounded


def test_reference_state_round_trip(rig: RigModel) -> None:
    q = np.array([0.1, -0.2, 1.5, 0.05, -0.03, 0.4, 0.0, 0.5, 1.0])
    ref = ResolvedRateReference(BaselineConfig(), rig)
    ref.reset(q)
    target, v = rig.fk(q) + np.array([0.05, 0.02, -0.03]), np.array([0.1, 0.0, 0.0])
    for _ in range(3):
        ref.step(0.01, q, target, v)
    copy = ref.with_state(ref.state())
    np.testing.assert_array_equal(ref.step(0.01, q, target, v).eta_d,
                                  copy.step(0.01, q, target, v).eta_d)


@pytest.mark.parametrize(("data", "key"), [
    ({"position": {"vel_i_xy": -0.1}}, "controller.baseline.position.vel_i_xy"),
    ({"position": {"thrust_range_N": [50.0, 40.0]}}, "controller.baseline.position.thrust_range_N"),
    ({"position": {"tilt_max_deg": 95.0}}, "controller.baseline.position.tilt_max_deg"),
    ({"position": {"thrust_xy_margin_N": 80.0}},
     "controller.baseline.position.thrust_xy_margin_N"),
    ({"ik_gain": [1.0, 1.0]}, "controller.baseline.ik_gain"),
    ({"ik_damping_m": 0.0}, "controller.baseline.ik_damping_m"),
    ({"ik_gains": [1.0, 1.0, 1.0]}, "controller.baseline.ik_gains"),
])
def test_config_errors_name_the_key(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        load(BaselineConfig, data, "controller.baseline")
    assert err.value.key == key


@pytest.mark.parametrize(("eta0", "key"), [((0.0, 0.5), "eta_nominal_rad"),
                                           ((0.0, 2.5, 1.0), "eta_nominal_rad[1]")])
def test_nominal_pose_checked_against_the_rig(rig: RigModel, eta0: tuple, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        ResolvedRateReference(BaselineConfig(eta_nominal_rad=eta0), rig)
    assert err.value.key == key


def test_mass_is_validated() -> None:
    with pytest.raises(ConfigError) as err:
        CascadedPositionController(_config(), 0.0, G)
    assert err.value.key == "mass_kg"
