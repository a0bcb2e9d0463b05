"""JAL and OA subtasks: values against closed forms, gradients and curvatures against FD."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.subtasks import (
    JointLimitsConfig,
    JointLimitsSubtask,
    ObstacleAvoidanceConfig,
    ObstacleAvoidanceSubtask,
    ObstacleConfig,
)

N_Q = 10  # p, Θ and four joints
LIMITS = np.array([[-0.5, 2.0], [np.nan, np.nan], [-2.0, -1.0], [0.1, 0.3]])
LIMITED = [0, 2, 3]
CENTRE = np.array([0.75, 0.0, -1.5, 0.2])  # of each limited joint; 0 for the unlimited one


def jal() -> JointLimitsSubtask:
    return JointLimitsSubtask(JointLimitsConfig(gain=2.0), LIMITS)


def q_with_eta(eta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.normal(size=6), eta])


def random_eta(rng: np.random.Generator, spread: float = 1.5) -> np.ndarray:
    """Joint angles about each limited joint's range, ``spread`` half-ranges either side."""
    lo = np.nan_to_num(LIMITS[:, 0], nan=-3.0)
    hi = np.nan_to_num(LIMITS[:, 1], nan=3.0)
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return c + spread * h * rng.uniform(-1.0, 1.0, len(LIMITS))


# --- JAL ---------------------------------------------------------------------------------------

def test_jal_value_is_the_normalized_sum():
    rng = np.random.default_rng(30)
    for _ in range(50):
        eta = random_eta(rng)
        lo, hi = LIMITS[LIMITED, 0], LIMITS[LIMITED, 1]
        h = 0.5 * (hi - lo)
        expected = -np.sum((hi - eta[LIMITED]) * (eta[LIMITED] - lo) / h ** 2)
        assert jal().terms(q_with_eta(eta, rng)).value == pytest.approx(expected, rel=1e-12)


def test_jal_gradient_and_curvature_match_finite_differences(fd_jacobian):
    subtask = jal()
    rng = np.random.default_rng(31)
    for _ in range(50):
        q = q_with_eta(random_eta(rng), rng)
        t = subtask.terms(q)
        np.testing.assert_allclose(t.gradient, fd_jacobian(lambda x: subtask.terms(x).value, q),
                                   atol=1e-6)
        hessian = fd_jacobian(lambda x: subtask.terms(x).gradient, q)
        np.testing.assert_allclose(t.curvature, hessian, atol=1e-6)
        assert np.linalg.eigvalsh(t.curvature).min() >= 0.0


def test_jal_is_minimal_at_the_centre_of_the_limits():
    rng = np.random.default_rng(32)
    centre = CENTRE.copy()
    centre[1] = 0.7  # unlimited joint: any angle
    q0 = q_with_eta(centre, rng)
    t = jal().terms(q0)
    assert t.value == pytest.approx(-len(LIMITED), abs=1e-12)
    np.testing.assert_allclose(t.gradient, 0.0, atol=1e-12)
    for _ in range(50):
        assert jal().terms(q_with_eta(random_eta(rng), rng)).value > t.value


def test_jal_is_zero_at_each_limit():
    """g_i = 0 at a limit: with the other limited joints at their centre, f = −(n_limited − 1)."""
    rng = np.random.default_rng(33)
    for i in LIMITED:
        for bound in LIMITS[i]:
            eta = CENTRE.copy()
            eta[i] = bound
            value = jal().terms(q_with_eta(eta, rng)).value
            assert value == pytest.approx(-(len(LIMITED) - 1), abs=1e-12)


def test_jal_ignores_joints_without_limits_and_the_uav():
    rng = np.random.default_rng(34)
    eta = random_eta(rng)
    base = jal().terms(q_with_eta(eta, rng))
    moved = eta.copy()
    moved[1] += 5.0
    other = jal().terms(q_with_eta(moved, np.random.default_rng(99)))  # different p, Θ too
    assert other.value == pytest.approx(base.value, rel=1e-15)
    assert np.all(base.gradient[:6] == 0.0) and base.gradient[6 + 1] == 0.0
    assert np.all(base.curvature[:, [0, 1, 2, 3, 4, 5, 7]] == 0.0)


def test_jal_sigma_points_to_the_centre_for_every_joint():
    """σ = −k∇f moves each limited joint toward its centre, i.e. away from its nearer limit."""
    subtask = jal()
    rng = np.random.default_rng(35)
    centre = CENTRE
    for _ in range(100):
        eta = random_eta(rng, spread=0.999)
        sigma = -subtask.gain * subtask.terms(q_with_eta(eta, rng)).gradient[6:]
        for i in LIMITED:
            assert np.sign(sigma[i]) == np.sign(centre[i] - eta[i])
            nearer = LIMITS[i, 0] if eta[i] < centre[i] else LIMITS[i, 1]
            assert abs(eta[i] + 1e-3 * sigma[i] - nearer) > abs(eta[i] - nearer)


# --- OA ----------------------------------------------------------------------------------------

OBSTACLES = (
    ObstacleConfig((0.0, 0.0, 1.0), 0.8, 0.3),
    ObstacleConfig((0.9, 0.2, 1.1), 0.6, 0.2),  # overlaps the first one's activation sphere
    ObstacleConfig((-2.0, 1.0, 0.5), 0.5, 0.4),
)


def oa(obstacles=OBSTACLES, margin: float = 0.01) -> ObstacleAvoidanceSubtask:
    return ObstacleAvoidanceSubtask(ObstacleAvoidanceConfig(gain=3.0, obstacles=obstacles,
                                                            inner_margin=margin))


def clamp_radius(o: ObstacleConfig, margin: float = 0.01) -> float:
    """Below this distance the core clamps D (a documented deviation): f is flat there."""
    R2, r2 = o.activation_distance_m ** 2, o.safety_distance_m ** 2
    return math.sqrt(r2 + margin * (R2 - r2))


def q_at(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([p, rng.normal(size=N_Q - 3)])


def point_at_distance(center, d: float, rng: np.random.Generator) -> np.ndarray:
    u = rng.normal(size=3)
    return np.asarray(center) + d * u / np.linalg.norm(u)


def test_oa_is_zero_outside_every_activation_distance():
    subtask = oa()
    rng = np.random.default_rng(40)
    for _ in range(200):
        p = rng.uniform(-4.0, 4.0, 3)
        if any(np.linalg.norm(p - o.center_m) < o.activation_distance_m for o in OBSTACLES):
            continue
        t = subtask.terms(q_at(p, rng))
        assert t.value == 0.0
        assert np.all(t.gradient == 0.0) and np.all(t.curvature == 0.0)
    o = OBSTACLES[0]
    d = o.activation_distance_m * (1.0 + 1e-12)  # at R (up to rounding of the point)
    t = subtask.terms(q_at(point_at_distance(o.center_m, d, rng), rng))
    assert t.value == 0.0 and np.all(t.gradient == 0.0)


def test_oa_value_is_the_closed_form_of_eq_13():
    o = OBSTACLES[0]
    subtask = oa((o,))
    rng = np.random.default_rng(41)
    R, r = o.activation_distance_m, o.safety_distance_m
    for d in rng.uniform(clamp_radius(o), R, 50):
        D = d * d
        expected = ((D - R * R) / (D - r * r)) ** 2
        value = subtask.terms(q_at(point_at_distance(o.center_m, d, rng), rng)).value
        assert value == pytest.approx(expected, rel=1e-10)


def test_oa_gradient_matches_finite_differences_with_several_obstacles(fd_jacobian):
    subtask = oa()
    rng = np.random.default_rng(42)
    checked = 0
    while checked < 60:
        o = OBSTACLES[rng.integers(len(OBSTACLES))]
        d = rng.uniform(o.safety_distance_m, o.activation_distance_m)
        p = point_at_distance(o.center_m, d, rng)
        dists = [np.linalg.norm(p - c.center_m) for c in OBSTACLES]
        if any(di < clamp_radius(c) + 1e-4 for di, c in zip(dists, OBSTACLES, strict=True)):
            continue  # the clamped shell, where f is flat by design
        q = q_at(p, rng)
        t = subtask.terms(q)
        fd = fd_jacobian(lambda x: subtask.terms(x).value, q, h=1e-7)
        np.testing.assert_allclose(t.gradient, fd, rtol=1e-5, atol=1e-6 * (1 + abs(t.value)))
        assert np.all(t.gradient[3:] == 0.0)
        checked += 1


def test_oa_switches_on_with_continuous_value_and_gradient():
    """f and ∇f → 0 as d → R⁻ (C¹ at the activation distance), ∇f ∝ (R − d)."""
    o = OBSTACLES[0]
    subtask = oa((o,))
    rng = np.random.default_rng(43)
    direction = point_at_distance((0, 0, 0), 1.0, rng)
    R = o.activation_distance_m
    ratios = []
    for delta in (1e-2, 1e-3, 1e-4, 1e-5):
        t = subtask.terms(q_at(np.array(o.center_m) + (R - delta) * direction, rng))
        assert 0.0 < t.value < 10.0 * delta ** 2
        ratios.append(np.linalg.norm(t.gradient) / delta)
    assert ratios[-1] == pytest.approx(ratios[-2], rel=1e-2)  # linear in R − d: C¹, not C²


def test_oa_descent_points_away_from_the_obstacle_even_inside_r():
    o = OBSTACLES[0]
    subtask = oa((o,))
    rng = np.random.default_rng(44)
    R, r = o.activation_distance_m, o.safety_distance_m
    for d in [*rng.uniform(r, R, 30), *rng.uniform(1e-3, r, 30)]:
        p = point_at_distance(o.center_m, d, rng)
        away = (p - o.center_m) / d
        push = -subtask.terms(q_at(p, rng)).gradient[:3]
        assert np.linalg.norm(push) > 0.0
        np.testing.assert_allclose(push / np.linalg.norm(push), away, atol=1e-12)


def test_oa_push_inside_r_is_the_strongest():
    o = OBSTACLES[0]
    subtask = oa((o,))
    rng = np.random.default_rng(45)
    direction = point_at_distance((0, 0, 0), 1.0, rng)

    def push(d: float) -> float:
        p = np.array(o.center_m) + d * direction
        return float(np.linalg.norm(subtask.terms(q_at(p, rng)).gradient) / d)

    # per unit distance, ‖∇f‖/d grows as the UAV approaches r and saturates at the clamp
    ds = np.linspace(o.activation_distance_m - 1e-3, clamp_radius(o) + 1e-6, 50)
    pushes = [push(d) for d in ds]
    assert all(b > a for a, b in zip(pushes, pushes[1:], strict=False))
    inside = push(0.5 * o.safety_distance_m)
    assert inside > pushes[-1]
    assert inside == pytest.approx(push(clamp_radius(o) * (1 - 1e-9)), rel=1e-12)


def test_oa_curvature_is_psd_and_lives_on_p():
    subtask = oa()
    rng = np.random.default_rng(46)
    for _ in range(100):
        o = OBSTACLES[rng.integers(len(OBSTACLES))]
        p = point_at_distance(o.center_m, rng.uniform(0.0, o.activation_distance_m), rng)
        curv = subtask.terms(q_at(p, rng)).curvature
        np.testing.assert_allclose(curv, curv.T, atol=0)
        assert np.linalg.eigvalsh(curv).min() >= -1e-9 * max(1.0, np.abs(curv).max())
        assert np.all(curv[3:, :] == 0.0) and np.all(curv[:, 3:] == 0.0)


def test_obstacle_safety_distance_must_be_below_activation():
    for r in (0.5, 0.6):
        with pytest.raises(ConfigError) as info:
            ObstacleConfig((0.0, 0.0, 0.0), 0.5, r)
        assert info.value.key == "safety_distance_m"
    data = {"gain": 1.0, "obstacles": [
        {"center_m": [0, 0, 1], "activation_distance_m": 1.0, "safety_distance_m": 0.5},
        {"center_m": [0, 0, 1], "activation_distance_m": 0.5, "safety_distance_m": 0.5}]}
    with pytest.raises(ConfigError) as info:
        load(ObstacleAvoidanceConfig, data, "oa")
    assert info.value.key == "oa.obstacles[1].safety_distance_m"
    assert "oa.obstacles[1].safety_distance_m" in str(info.value)


# --- OA with the hard activation (ablation) ----------------------------------------------------

def hard_oa(obstacles=OBSTACLES) -> ObstacleAvoidanceSubtask:
    return ObstacleAvoidanceSubtask(ObstacleAvoidanceConfig(gain=3.0, obstacles=obstacles,
                                                            activation="hard"))


def test_hard_oa_is_the_unsquared_barrier_and_equals_smooth_outside_r():
    """f = −min{0, u} inside R (closed form), and the same zeros as the smooth one outside."""
    rng = np.random.default_rng(47)
    o = OBSTACLES[0]
    R, r = o.activation_distance_m, o.safety_distance_m
    for d in rng.uniform(clamp_radius(o), R, 50):
        D = d * d
        t = hard_oa((o,)).terms(q_at(point_at_distance(o.center_m, d, rng), rng))
        assert t.value == pytest.approx(-(D - R * R) / (D - r * r), rel=1e-10)
    for _ in range(100):
        p = rng.uniform(-4.0, 4.0, 3)
        if any(np.linalg.norm(p - c.center_m) < c.activation_distance_m for c in OBSTACLES):
            continue
        q = q_at(p, rng)
        hard, smooth = hard_oa().terms(q), oa().terms(q)
        assert hard.value == smooth.value == 0.0
        assert np.all(hard.gradient == 0.0) and np.all(hard.curvature == 0.0)


def test_hard_oa_gradient_matches_finite_differences_and_jumps_at_r(fd_jacobian):
    subtask = hard_oa()
    rng = np.random.default_rng(48)
    checked = 0
    while checked < 40:
        o = OBSTACLES[rng.integers(len(OBSTACLES))]
        p = point_at_distance(o.center_m, rng.uniform(o.safety_distance_m,
                                                      o.activation_distance_m), rng)
        if any(np.linalg.norm(p - c.center_m) < clamp_radius(c) + 1e-4 for c in OBSTACLES):
            continue
        q = q_at(p, rng)
        fd = fd_jacobian(lambda x: subtask.terms(x).value, q, h=1e-7)
        np.testing.assert_allclose(subtask.terms(q).gradient, fd, rtol=1e-5, atol=1e-6)
        checked += 1
    o = OBSTACLES[0]
    R, r = o.activation_distance_m, o.safety_distance_m
    just_inside = point_at_distance(o.center_m, R * (1 - 1e-9), rng)
    push = -hard_oa((o,)).terms(q_at(just_inside, rng)).gradient[:3]
    away = (just_inside - o.center_m) / np.linalg.norm(just_inside - o.center_m)
    np.testing.assert_allclose(push, 2.0 * R / (R * R - r * r) * away, rtol=1e-6)  # full on


def test_hard_oa_curvature_is_its_radial_hessian_and_psd(fd_jacobian):
    """The curvature is the Hessian minus its tangential part −2u'(D)·I on p (FD oracle)."""
    o = OBSTACLES[0]
    subtask = hard_oa((o,))
    rng = np.random.default_rng(49)
    R2, r2 = o.activation_distance_m ** 2, o.safety_distance_m ** 2
    for d in rng.uniform(clamp_radius(o) + 1e-3, o.activation_distance_m - 1e-3, 30):
        q = q_at(point_at_distance(o.center_m, d, rng), rng)
        curv = subtask.terms(q).curvature
        hessian = fd_jacobian(lambda x: subtask.terms(x).gradient, q, h=1e-7)
        u_prime = (R2 - r2) / (d * d - r2) ** 2
        hessian[:3, :3] += 2.0 * u_prime * np.eye(3)
        np.testing.assert_allclose(curv, hessian, rtol=1e-5, atol=1e-5)
        assert np.linalg.eigvalsh(curv).min() >= -1e-9 * np.abs(curv).max()


def test_oa_activation_must_be_one_of_its_choices():
    with pytest.raises(ConfigError) as info:
        load(ObstacleAvoidanceConfig, {"activation": "sharp"}, "oa")
    assert info.value.key == "oa.activation"
