"""The quintic time law and the mission (take-off, hold, C, hold) against FD and geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.trajectory import (
    CPathConfig,
    MissionConfig,
    MissionTrajectory,
    TakeoffConfig,
    quintic,
)

P_E0 = np.array([0.1, -0.2, 0.05])
CONFIGS = {
    "default": MissionConfig(),
    "clockwise": MissionConfig(TakeoffConfig(3.0, 0.0), CPathConfig((-1.0, 2.0, 0.8), 0.7, -1.0,
                                                                     -math.pi, 8.0), 0.5),
}
H = 1e-5


def fd(f, t: float, h: float = H) -> np.ndarray:
    return (np.asarray(f(t + h)) - np.asarray(f(t - h))) / (2 * h)


def test_quintic_endpoints_and_clamping():
    assert quintic(0.0) == (0.0, 0.0, 0.0)
    assert quintic(1.0) == (1.0, 0.0, 0.0)
    assert quintic(-0.5) == (0.0, 0.0, 0.0) and quintic(1.5) == (1.0, 0.0, 0.0)
    assert quintic(0.5)[0] == pytest.approx(0.5, abs=1e-15)  # symmetric
    for tau in (1e-9, 1 - 1e-9):  # continuous into the clamps
        s, ds, dds = quintic(tau)
        assert min(abs(s), abs(1 - s)) < 1e-8 and abs(ds) < 1e-8 and abs(dds) < 1e-6


def test_quintic_derivatives_match_finite_differences():
    for tau in np.linspace(0.01, 0.99, 50):
        s, ds, dds = quintic(tau)
        assert ds == pytest.approx(fd(lambda x: quintic(x)[0], tau), abs=1e-8)
        assert dds == pytest.approx(fd(lambda x: quintic(x)[1], tau), abs=1e-7)
        assert 0.0 <= s <= 1.0 and ds >= 0.0


def test_quintic_jerk_is_the_minimum_jerk_polynomial():
    """d³s/dτ³ = 60 − 360τ + 360τ² (from the FD of the returned acceleration)."""
    for tau in np.linspace(0.05, 0.95, 19):
        assert fd(lambda x: quintic(x)[2], tau) == pytest.approx(
            60 - 360 * tau + 360 * tau ** 2, abs=1e-5)


def assert_derivatives(traj: MissionTrajectory, t0: float, t1: float, which: int) -> None:
    """sample(t)[which] is the FD of sample(t)[which − 1] on (t0, t1)."""
    for t in np.linspace(t0 + 0.013, t1 - 0.013, 100):
        np.testing.assert_allclose(traj.sample(t)[which],
                                   fd(lambda x: traj.sample(x)[which - 1], t), atol=1e-6)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_mission_velocity_is_the_derivative_of_position(name):
    traj = MissionTrajectory(CONFIGS[name], P_E0)
    assert_derivatives(traj, 0.0, traj.duration_s, 1)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_takeoff_and_holds_acceleration_is_the_derivative_of_velocity(name):
    traj = MissionTrajectory(CONFIGS[name], P_E0)
    assert_derivatives(traj, 0.0, traj.path_start_s, 2)
    assert_derivatives(traj, traj.path_end_s, traj.duration_s, 2)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_c_acceleration_is_the_derivative_of_velocity(name):
    traj = MissionTrajectory(CONFIGS[name], P_E0)
    assert_derivatives(traj, traj.path_start_s, traj.path_end_s, 2)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_mission_is_continuous_in_p_v_a_at_the_junctions(name):
    traj = MissionTrajectory(CONFIGS[name], P_E0)
    for t in (traj.takeoff_end_s, traj.path_start_s, traj.path_end_s):
        before, after = traj.sample(t - 1e-9), traj.sample(t + 1e-9)
        for x, y in zip(before, after, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-6)
        np.testing.assert_allclose(traj.sample(t)[1], 0.0, atol=1e-12)  # at rest
        np.testing.assert_allclose(traj.sample(t)[2], 0.0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_takeoff_starts_at_the_initial_ee_and_ends_at_the_start_of_the_c(name):
    cfg = CONFIGS[name]
    traj = MissionTrajectory(cfg, P_E0)
    c = cfg.c_path
    expected_start = np.array(c.center_m) + c.radius_m * np.array(
        [math.cos(c.start_angle_rad), math.sin(c.start_angle_rad), 0.0])
    np.testing.assert_allclose(traj.path_start_m, expected_start, atol=1e-15)
    np.testing.assert_allclose(traj.sample(0.0)[0], P_E0, atol=1e-15)
    np.testing.assert_allclose(traj.sample(-1.0)[0], P_E0, atol=1e-15)
    np.testing.assert_allclose(traj.sample(traj.takeoff_end_s)[0], expected_start, atol=1e-12)
    for t in np.linspace(0.0, traj.takeoff_end_s, 20):  # a straight line
        p = traj.sample(t)[0]
        along = np.cross(p - P_E0, expected_start - P_E0)
        np.testing.assert_allclose(along, 0.0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_the_c_is_the_configured_horizontal_arc(name):
    cfg = CONFIGS[name]
    c = cfg.c_path
    traj = MissionTrajectory(cfg, P_E0)
    center = np.array(c.center_m)
    angles = []
    for t in np.linspace(traj.path_start_s, traj.path_end_s, 101):
        p, v, _ = traj.sample(t)
        assert p[2] == pytest.approx(center[2], abs=1e-15) and v[2] == 0.0
        assert np.linalg.norm(p[:2] - center[:2]) == pytest.approx(c.radius_m, abs=1e-12)
        angles.append(math.atan2(p[1] - center[1], p[0] - center[0]))
    swept = np.unwrap(angles)
    assert swept[0] == pytest.approx(math.remainder(c.start_angle_rad, 2 * math.pi), abs=1e-12)
    assert swept[-1] - swept[0] == pytest.approx(c.sweep_rad, abs=1e-9)
    assert np.all(np.sign(np.diff(swept)) == np.sign(c.sweep_rad))  # monotone, as configured
    end = traj.sample(traj.path_end_s)[0]
    np.testing.assert_allclose(traj.sample(traj.duration_s + 5.0)[0], end, atol=1e-15)


def test_mission_duration_is_the_sum_of_the_segments():
    cfg = load(MissionConfig, {"takeoff": {"duration_s": 4.0, "hold_s": 1.5},
                               "c_path": {"duration_s": 12.0}, "final_hold_s": 3.0}, "mission")
    assert cfg.duration_s == pytest.approx(20.5)
    traj = MissionTrajectory(cfg, P_E0)
    assert (traj.takeoff_end_s, traj.path_start_s, traj.path_end_s, traj.duration_s) == \
        pytest.approx((4.0, 5.5, 17.5, 20.5))
    assert MissionConfig().duration_s == pytest.approx(6.0 + 1.0 + 20.0 + 2.0)


def test_mission_does_not_alias_the_initial_position():
    p0 = P_E0.copy()
    traj = MissionTrajectory(MissionConfig(), p0)
    p0[:] = 99.0
    np.testing.assert_allclose(traj.sample(0.0)[0], P_E0)


def test_rest_to_rest_is_a_quintic_at_rest_at_both_ends_and_its_rates_match_finite_differences():
    from aerial_manip_ros.core.trajectory import rest_to_rest

    start, end, T = np.array([0.0, 0.5, -1.0]), np.array([0.3, 0.9, 1.0]), 1.5
    p0, v0, a0 = rest_to_rest(0.0, T, start, end)
    p1, v1, a1 = rest_to_rest(T, T, start, end)
    np.testing.assert_allclose(p0, start)
    np.testing.assert_allclose(p1, end)
    for v in (v0, a0, v1, a1):
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    h = 1e-6
    for t in np.linspace(0.05, T - 0.05, 13):
        p, v, a = rest_to_rest(t, T, start, end)
        pp, vp, _ = rest_to_rest(t + h, T, start, end)
        pm, vm, _ = rest_to_rest(t - h, T, start, end)
        np.testing.assert_allclose(v, (pp - pm) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=1e-5)
        assert np.all((p - start) * (end - start) >= 0)  # never behind the start
    np.testing.assert_allclose(rest_to_rest(2 * T, T, start, end)[0], end)  # held after
