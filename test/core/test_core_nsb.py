"""NSB reference generator: the weighted damped pseudo-inverse against closed forms, and the
generator in a kinematic loop (q ← q_d after every step: perfect tracking)."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.nsb import NsbConfig, NsbGenerator, SubtasksConfig, weighted_dls_pinv
from aerial_manip_ros.core.rig import RigConfig, RigModel
from aerial_manip_ros.core.subtasks import (
    JointLimitsConfig,
    ObstacleAvoidanceConfig,
    ObstacleConfig,
)

DT_S = 0.005
RIG = RigModel(RigConfig())
Q0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.3, 0.2, 0.6, 0.8])
Q_NEAR_LIMITS = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.3, 2.5, 1.8, 1.7])  # joint 2, 3 limit 2.0
Target = Callable[[float], tuple[np.ndarray, np.ndarray]]


def random_weights(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.exp(rng.uniform(-2.0, 2.0, n))


def weighted_pinv_oracle(J: np.ndarray, w_inv: np.ndarray, rho2: float = 0.0) -> np.ndarray:
    W_inv = np.diag(w_inv)
    return W_inv @ J.T @ np.linalg.inv(J @ W_inv @ J.T + rho2 * np.eye(J.shape[0]))


def with_sigma_min(rng: np.random.Generator, w_inv: np.ndarray, s_min: float) -> np.ndarray:
    """A 3×n J whose J·W^(-1/2) has singular values (1.0, 0.5, s_min)."""
    n = w_inv.shape[0]
    U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(n, 3)))
    return (U @ np.diag([1.0, 0.5, s_min]) @ V.T) / np.sqrt(w_inv)


# --- weighted_dls_pinv -------------------------------------------------------------------------

def test_undamped_pinv_is_the_weighted_right_inverse():
    rng = np.random.default_rng(50)
    for _ in range(50):
        J = rng.normal(size=(3, 7))
        w_inv = random_weights(rng, 7)
        J_pinv, rho2 = weighted_dls_pinv(J, w_inv, threshold=1e-6, max_damping=0.05)
        assert rho2 == 0.0
        np.testing.assert_allclose(J @ J_pinv, np.eye(3), atol=1e-10)
        np.testing.assert_allclose(J_pinv, weighted_pinv_oracle(J, w_inv), atol=1e-10)


def test_weighted_pinv_gives_the_least_weighted_norm_solution():
    """x = J⁺b solves Jx = b with the smallest xᵀWx: adding a null-space vector costs more."""
    rng = np.random.default_rng(51)
    J = rng.normal(size=(3, 7))
    w_inv = random_weights(rng, 7)
    J_pinv, _ = weighted_dls_pinv(J, w_inv, threshold=1e-6, max_damping=0.05)
    null_basis = np.linalg.svd(J)[2][3:].T
    for _ in range(50):
        b = rng.normal(size=3)
        x = J_pinv @ b
        other = x + null_basis @ rng.normal(size=4)
        np.testing.assert_allclose(J @ other, b, atol=1e-10)
        assert other @ (other / w_inv) > x @ (x / w_inv)


def test_unweighted_pinv_is_moore_penrose():
    rng = np.random.default_rng(52)
    for _ in range(50):
        J = rng.normal(size=(3, 7))
        J_pinv, _ = weighted_dls_pinv(J, np.ones(7), threshold=1e-6, max_damping=0.05)
        np.testing.assert_allclose(J_pinv, np.linalg.pinv(J), atol=1e-10)


def assert_null_space_projector(J: np.ndarray, J_pinv: np.ndarray) -> None:
    N = np.eye(J.shape[1]) - J_pinv @ J
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-10)
    np.testing.assert_allclose(N @ N, N, atol=1e-10)
    assert np.linalg.matrix_rank(N, tol=1e-8) == J.shape[1] - J.shape[0]


def test_null_space_projector_of_random_jacobians():
    rng = np.random.default_rng(53)
    for _ in range(50):
        J = rng.normal(size=(3, 7))
        J_pinv, _ = weighted_dls_pinv(J, random_weights(rng, 7), 1e-6, 0.05)
        assert_null_space_projector(J, J_pinv)


def test_null_space_projector_of_the_rig(random_q):
    """The rig's J on the free coordinates [p, ψ, η]; translation is free, so σ_min ≥ 1/√w_p
    and the default threshold never damps."""
    cfg = NsbConfig()
    free = NsbGenerator(cfg, RIG).free
    rng = np.random.default_rng(54)
    for _ in range(50):
        J = RIG.fk_jacobian(random_q(RIG, rng))[1][:, free]
        J_pinv, rho2 = weighted_dls_pinv(J, np.ones(free.shape[0]), cfg.dls_threshold,
                                         cfg.dls_max_damping)
        assert rho2 == 0.0
        assert_null_space_projector(J, J_pinv)


def test_damping_engages_only_below_the_threshold_and_is_continuous():
    rng = np.random.default_rng(55)
    w_inv = random_weights(rng, 7)
    threshold, max_damping = 0.05, 0.08
    seed_state = rng.bit_generator.state

    def pinv_at(s_min: float) -> tuple[np.ndarray, float, np.ndarray]:
        rng.bit_generator.state = seed_state  # the same U, V for every s_min
        J = with_sigma_min(rng, w_inv, s_min)
        J_pinv, rho2 = weighted_dls_pinv(J, w_inv, threshold, max_damping)
        return J_pinv, rho2, J

    for s in (threshold * (1 + 1e-6), 0.1, 0.5):
        assert pinv_at(s)[1] == 0.0
    rhos = [pinv_at(s)[1] for s in np.linspace(threshold * (1 - 1e-6), 0.0, 20)]
    assert all(r > 0.0 for r in rhos)
    assert all(b > a for a, b in zip(rhos, rhos[1:], strict=False))  # more damping nearer 0
    assert rhos[-1] == pytest.approx(max_damping ** 2, rel=1e-9)
    above, below = pinv_at(threshold * (1 + 1e-7))[0], pinv_at(threshold * (1 - 1e-7))[0]
    np.testing.assert_allclose(above, below, atol=1e-4 * np.abs(above).max())


def test_damped_pinv_is_the_damped_formula_and_finite_at_a_singularity():
    rng = np.random.default_rng(56)
    w_inv = random_weights(rng, 7)
    for s_min in (0.0, 1e-4, 0.03):
        J = with_sigma_min(rng, w_inv, s_min)
        J_pinv, rho2 = weighted_dls_pinv(J, w_inv, 0.05, 0.05)
        assert rho2 > 0.0 and np.isfinite(J_pinv).all()
        np.testing.assert_allclose(J_pinv, weighted_pinv_oracle(J, w_inv, rho2), atol=1e-9)


# --- The generator in a kinematic loop ---------------------------------------------------------

def nsb_config(jal_gain: float = 0.0, oa_gain: float = 0.0, obstacles=(), **kwargs) -> NsbConfig:
    return NsbConfig(subtasks=SubtasksConfig(
        joint_limits=JointLimitsConfig(gain=jal_gain),
        obstacle_avoidance=ObstacleAvoidanceConfig(gain=oa_gain, obstacles=obstacles)), **kwargs)


def fly(config: NsbConfig, q0: np.ndarray, target: Target, duration_s: float,
        roll_pitch=(0.0, 0.0)) -> tuple[NsbGenerator, list[np.ndarray], list]:
    """Run the generator with perfect tracking; q after each step, and the references."""
    gen = NsbGenerator(config, RIG)
    gen.reset(q0)
    q, qs, refs = q0.copy(), [], []
    for k in range(round(duration_s / DT_S)):
        p_ed, v_ed = target(k * DT_S)
        refs.append(gen.step(DT_S, q, p_ed, v_ed))
        q = gen.q_d(np.array(roll_pitch))
        qs.append(q)
    return gen, qs, refs


def hold(p: np.ndarray) -> Target:
    return lambda t: (p, np.zeros(3))


def moving_from(p0: np.ndarray) -> Target:
    w = 0.5

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return (p0 + np.array([0.3 * np.sin(w * t), 0.2 * (1 - np.cos(w * t)), 0.1 * t]),
                np.array([0.3 * w * np.cos(w * t), 0.2 * w * np.sin(w * t), 0.1]))
    return target


def test_ee_error_decays_exponentially_at_rate_lambda():
    """Constant p_ed: e_e(t) = e_e(0)·exp(−λt) per axis (discrete (1 − λΔt)^k, within 3 %)."""
    lam = np.array([0.5, 1.0, 2.0])
    offset = np.array([0.08, -0.05, 0.06])
    roll_pitch = (0.1, -0.05)  # J is evaluated with the measured roll and pitch
    q0 = Q0.copy()
    q0[3:5] = roll_pitch
    p_ed = RIG.fk(q0) + offset
    _, qs, refs = fly(NsbConfig(lambda_task=tuple(lam)), q0, hold(p_ed), 2.0, roll_pitch)
    np.testing.assert_allclose(refs[0].e_e, -offset, atol=1e-15)
    for k in range(0, len(qs), 20):
        t = (k + 1) * DT_S
        e = RIG.fk(qs[k]) - p_ed
        np.testing.assert_allclose(e, -offset * np.exp(-lam * t), rtol=0.03, atol=1e-5)


def test_reference_state_is_consistent():
    """ξ_d integrates its rate: p_d(k+1) − p_d(k) = Δt·ṗ_d(k+1) (and likewise ψ_d, η_d)."""
    _, _, refs = fly(nsb_config(jal_gain=5.0), Q_NEAR_LIMITS, moving_from(RIG.fk(Q_NEAR_LIMITS)),
                     0.5)
    for a, b in zip(refs, refs[1:], strict=False):
        np.testing.assert_allclose(b.p_W_Bd - a.p_W_Bd, DT_S * b.v_W_Bd, atol=1e-14)
        np.testing.assert_allclose(b.eta_d - a.eta_d, DT_S * b.eta_dot_d, atol=1e-14)
        assert b.psi_d - a.psi_d == pytest.approx(DT_S * b.psi_dot_d, abs=1e-14)


OBSTACLE_NEAR_Q0 = ObstacleConfig((0.3, 0.1, 1.6), 0.6, 0.2)
SUBTASK_CASES = {
    "jal": (nsb_config(jal_gain=1000.0), Q_NEAR_LIMITS),
    "oa": (nsb_config(oa_gain=1000.0, obstacles=(OBSTACLE_NEAR_Q0,)), Q0),
}


@pytest.mark.parametrize("case", sorted(SUBTASK_CASES))
def test_subtasks_do_not_disturb_the_ee_path(case):
    config, q0 = SUBTASK_CASES[case]
    target = moving_from(RIG.fk(q0))
    _, plain, _ = fly(NsbConfig(), q0, target, 3.0)
    _, busy, refs = fly(config, q0, target, 3.0)
    assert np.abs(busy[-1] - plain[-1]).max() > 0.05  # the subtask did move the rig
    worst = max(np.linalg.norm(RIG.fk(a) - RIG.fk(b)) for a, b in zip(plain, busy, strict=True))
    assert worst < 1e-3
    assert refs[-1].subtask_values  # and reported its cost


def test_jal_cost_decreases_at_a_fixed_ee_target():
    config = nsb_config(jal_gain=5.0)
    p_ed = RIG.fk(Q_NEAR_LIMITS)
    gen, qs, refs = fly(config, Q_NEAR_LIMITS, hold(p_ed), 3.0)
    values = [r.subtask_values["joint_limits"] for r in refs]
    assert all(b <= a + 1e-12 for a, b in zip(values, values[1:], strict=False))
    final = gen.subtasks[0].terms(qs[-1]).value
    assert values[0] > -1.0 and final < -2.9  # from near the limits to near the centre (−3)
    assert np.linalg.norm(RIG.fk(qs[-1]) - p_ed) < 1e-3  # second-order drift, fed back by λ


def test_oa_keeps_the_reference_uav_outside_r():
    """The EE flies a line that takes the UAV (0.45 m above it) through an obstacle."""
    obstacle = ObstacleConfig((0.5, 0.05, 1.5), 0.5, 0.2)
    p0 = RIG.fk(Q0)

    def line(t: float) -> tuple[np.ndarray, np.ndarray]:
        s = min(t, 5.0)
        return p0 + np.array([0.2 * s, 0.0, 0.0]), np.array([0.2 if t < 5.0 else 0.0, 0.0, 0.0])

    def closest(config: NsbConfig) -> tuple[float, float]:
        _, qs, _ = fly(config, Q0, line, 6.0)
        d = min(np.linalg.norm(q[:3] - obstacle.center_m) for q in qs)
        ee = max(np.linalg.norm(RIG.fk(q) - line((k + 1) * DT_S)[0]) for k, q in enumerate(qs))
        return d, ee

    d_without, _ = closest(NsbConfig())
    assert d_without < obstacle.safety_distance_m
    d_with, ee_error = closest(nsb_config(oa_gain=1000.0, obstacles=(obstacle,)))
    assert d_with > obstacle.safety_distance_m
    assert ee_error < 2e-3  # the EE still follows its line (one step of lag at 0.2 m/s)


def test_stiff_subtasks_stay_bounded():
    """k_sub = 1000 (the paper's) for JAL and OA together at Δt = 5 ms: finite and bounded."""
    cfg = nsb_config(jal_gain=1000.0, oa_gain=1000.0, obstacles=(OBSTACLE_NEAR_Q0,))
    _, qs, refs = fly(cfg, Q_NEAR_LIMITS, moving_from(RIG.fk(Q_NEAR_LIMITS)), 3.0)
    assert np.isfinite(np.array(qs)).all()
    for r in refs[1:]:
        assert np.linalg.norm(r.v_W_Bd) < 2.0
        assert np.abs(r.eta_dot_d).max() < 5.0 and abs(r.psi_dot_d) < 5.0
        assert np.isfinite(r.a_W_Bd).all() and np.isfinite(r.eta_ddot_d).all()


def test_stiff_subtasks_settle_at_a_fixed_ee_target():
    """k_sub = 1000 with Δt = 5 ms is past explicit Euler's stability (Δt·k·2/h² > 2 for JAL):
    the semi-implicit step must still descend to the minimum and come to rest, not chatter at
    the null-space rate limit."""
    cfg = nsb_config(jal_gain=1000.0, oa_gain=1000.0, obstacles=(OBSTACLE_NEAR_Q0,))
    gen, qs, refs = fly(cfg, Q_NEAR_LIMITS, hold(RIG.fk(Q_NEAR_LIMITS)), 3.0)

    def cost(q: np.ndarray) -> float:
        return sum(s.gain * s.terms(q).value for s in gen.subtasks)

    costs = np.array([cost(q) for q in qs])
    assert np.all(np.diff(costs) <= 1e-9 * np.abs(costs[:-1]))
    assert costs[-1] == pytest.approx(-3000.0, abs=1e-6)  # JAL at its minimum, OA inactive
    last = refs[-1]
    rates = np.concatenate([last.v_W_Bd, [last.psi_dot_d], last.eta_dot_d])
    assert np.abs(rates).max() < 1e-2


def null_space_rates(gen: NsbGenerator, q: np.ndarray, p_ed, v_ed) -> tuple[np.ndarray, object]:
    """ξ̇ with subtasks minus ξ̇ without them, from the same state; then steps ``gen``."""
    bare = copy.deepcopy(gen)
    bare.subtasks = []
    r0 = bare.step(DT_S, q, p_ed, v_ed)
    r = gen.step(DT_S, q, p_ed, v_ed)
    return np.concatenate([r.v_W_Bd - r0.v_W_Bd, [r.psi_dot_d - r0.psi_dot_d],
                           r.eta_dot_d - r0.eta_dot_d]), r


def test_subtask_motion_respects_the_null_space_rate_limits():
    cfg = nsb_config(jal_gain=1000.0, oa_gain=1000.0, obstacles=(OBSTACLE_NEAR_Q0,),
                     null_space_speed_m_s=0.2, null_space_rate_rad_s=0.5)
    gen = NsbGenerator(cfg, RIG)
    gen.reset(Q_NEAR_LIMITS)
    target = moving_from(RIG.fk(Q_NEAR_LIMITS))
    q, saturated = Q_NEAR_LIMITS.copy(), 0
    for k in range(200):
        rates, _ = null_space_rates(gen, q, *target(k * DT_S))
        assert np.abs(rates[:3]).max() <= 0.2 * (1 + 1e-9)
        assert np.abs(rates[3:]).max() <= 0.5 * (1 + 1e-9)
        saturated += np.isclose(np.abs(rates[:3]).max(), 0.2) or \
            np.isclose(np.abs(rates[3:]).max(), 0.5)
        q = gen.q_d(np.zeros(2))
    assert saturated > 10  # the limits were actually reached


def test_subtask_uav_speed_is_bounded_as_a_norm():
    q0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.34, -0.95, 1.38, 0.81])
    obstacle = ObstacleConfig((-0.06, -0.19, 1.69), 0.6, 0.1)
    gen = NsbGenerator(nsb_config(oa_gain=1000.0, obstacles=(obstacle,)), RIG)
    gen.reset(q0)
    rates, _ = null_space_rates(gen, q0, RIG.fk(q0), np.zeros(3))
    assert np.linalg.norm(rates[:3]) <= gen.config.null_space_speed_m_s * (1 + 1e-9)


@pytest.mark.parametrize("weights", [dict(weight_translation=100.0), dict(weight_joints=0.01)])
@pytest.mark.parametrize("subtask", ["jal", "oa"])
def test_a_single_subtask_descends_with_unequal_weights(weights, subtask):
    """Each subtask's gradient lives on one block of W (OA on p, JAL on η), where N·σ descends."""
    q0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, -0.9, -1.56, 1.74, -1.77])
    obstacle = ObstacleConfig((0.04, 0.09, 2.04), 0.6, 0.1)
    kwargs = dict(jal_gain=10.0) if subtask == "jal" else dict(oa_gain=10.0, obstacles=(obstacle,))
    gen, qs, refs = fly(nsb_config(**kwargs, **weights), q0, hold(RIG.fk(q0)), 0.1)
    cost = gen.subtasks[0].terms
    assert cost(qs[-1]).value < cost(q0).value


def test_combined_subtasks_descend_with_unequal_weights():
    q0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, -0.9, -1.56, 1.74, -1.77])
    obstacle = ObstacleConfig((0.04, 0.09, 2.04), 0.6, 0.1)
    cfg = nsb_config(jal_gain=10.0, oa_gain=10.0, obstacles=(obstacle,), weight_translation=100.0)
    gen, qs, _ = fly(cfg, q0, hold(RIG.fk(q0)), 0.1)

    def cost(q: np.ndarray) -> float:
        return sum(s.gain * s.terms(q).value for s in gen.subtasks)

    assert cost(qs[-1]) < cost(q0)


def test_reset_checks_the_shape_of_q():
    gen = NsbGenerator(NsbConfig(), RIG)
    with pytest.raises(ConfigError) as info:
        gen.reset(np.zeros(8))
    assert info.value.key == "q"


# --- the null-space limiter (smooth saturation) ------------------------------------------------

def test_null_space_limiter_is_the_tanh_saturation_with_its_direction_kept():
    """ν_N(capped) = ν_N(uncapped)·tanh(e)/e, e = max(‖ν_p‖/v̄, ‖ν_ψη‖_∞/ω̄), along flights
    into OA's activation sphere (JAL on too, the limits never reached) for OA gains that put e
    below and far above 1."""
    no_step_limit = dict(max_speed_m_s=1e9, max_rate_rad_s=1e9)
    obstacles = (ObstacleConfig((0.8, 0.0, 1.5), 0.9, 0.3),)  # the UAV enters R from outside
    target = moving_from(RIG.fk(Q0))
    seen = []
    for oa_gain in (0.1, 3.0, 100.0):
        cfg = nsb_config(jal_gain=0.3, oa_gain=oa_gain, obstacles=obstacles,
                         null_space_speed_m_s=0.2, null_space_rate_rad_s=0.5, **no_step_limit)
        free_cfg = dataclasses.replace(cfg, null_space_speed_m_s=1e9, null_space_rate_rad_s=1e9)
        gen = NsbGenerator(cfg, RIG)
        gen.reset(Q0)
        q = Q0.copy()
        for k in range(100):
            p_ed, v_ed = target(k * DT_S)
            raw, _ = null_space_rates(NsbGenerator(free_cfg, RIG).with_state(gen.state()), q,
                                      p_ed, v_ed)
            capped, _ = null_space_rates(gen, q, p_ed, v_ed)
            e = max(np.linalg.norm(raw[:3]) / 0.2, np.abs(raw[3:]).max() / 0.5)
            np.testing.assert_allclose(capped, raw * np.tanh(e) / e, rtol=1e-7, atol=1e-12)
            assert np.linalg.norm(capped[:3]) <= 0.2 + 1e-12
            assert np.abs(capped[3:]).max() <= 0.5 + 1e-12
            seen.append(e)
            q = gen.q_d(np.zeros(2))
    assert min(seen) < 0.3 and max(seen) > 3.0  # below and above the caps


def test_k_sub_keeps_its_meaning_below_and_across_the_cap():
    """Inside R with the default caps, the subtask's UAV speed grows strictly with k_sub over
    0.1 … 10 and stays below the cap; for small gains it is proportional to k_sub."""
    o = ObstacleConfig((0.85, 0.0, 1.5), 0.9, 0.6)  # the UAV 5 cm inside R (Example 2's R, r)
    speeds = []
    for k_sub in (0.01, 0.1, 0.3, 1.0, 3.0, 10.0):
        gen = NsbGenerator(nsb_config(oa_gain=k_sub, obstacles=(o,)), RIG)
        gen.reset(Q0)
        rates, _ = null_space_rates(gen, Q0, RIG.fk(Q0), np.zeros(3))
        speeds.append(float(np.linalg.norm(rates[:3])))
    cap = NsbConfig().null_space_speed_m_s
    assert all(b > a for a, b in zip(speeds, speeds[1:], strict=False))
    assert speeds[-1] < cap
    assert speeds[1] / speeds[0] == pytest.approx(10.0, rel=1e-2)


# --- the joint-limit guarantee (SNS) -----------------------------------------------------------

def rig_with_limits(limits) -> RigModel:
    """The default rig with ``limits`` ((lo, hi) or None per joint)."""
    cfg = RigConfig()
    joints = tuple(dataclasses.replace(j, limits_rad=None if lim is None else tuple(lim))
                   for j, lim in zip(cfg.arm.joints, limits, strict=True))
    return RigModel(dataclasses.replace(cfg, arm=dataclasses.replace(cfg.arm, joints=joints)))


UNLIMITED_RIG = rig_with_limits([None, None, None])


def xi_dot_of(ref) -> np.ndarray:
    return np.concatenate([ref.v_W_Bd, [ref.psi_dot_d], ref.eta_dot_d])


def test_far_from_the_limits_the_step_is_bit_identical_to_a_rig_without_limits():
    """Eqs. (10)–(14) untouched while no limit is crossed: the same references, to the bit
    (OA on; JAL would read the limits)."""
    cfg = nsb_config(oa_gain=1.0, obstacles=(OBSTACLE_NEAR_Q0,))
    a, b = NsbGenerator(cfg, RIG), NsbGenerator(cfg, UNLIMITED_RIG)
    a.reset(Q0)
    b.reset(Q0)
    target = moving_from(RIG.fk(Q0))
    q = Q0.copy()
    for k in range(250):  # η₂ reaches its upper limit 2.0 at step 275
        ra, rb = a.step(DT_S, q, *target(k * DT_S)), b.step(DT_S, q, *target(k * DT_S))
        for name in ("p_W_Bd", "v_W_Bd", "a_W_Bd", "eta_d", "eta_dot_d", "eta_ddot_d"):
            np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name))
        assert (ra.psi_d, ra.psi_dot_d, ra.psi_ddot_d) == (rb.psi_d, rb.psi_dot_d, rb.psi_ddot_d)
        assert not any(f.startswith("joint reference held") for f in a.degradations())
        q = a.q_d(np.array([0.02, -0.01]))


def random_flight(rng: np.random.Generator):
    """Random limits about a random start posture, an obstacle beside the UAV, a random OA
    gain and a random EE path from the start (a drift and an oscillation)."""
    eta0 = np.array([rng.uniform(-1.0, 1.0), rng.uniform(0.2, 1.2), rng.uniform(0.3, 1.5)])
    limits = [(e - rng.uniform(0.05, 0.4), e + rng.uniform(0.05, 0.4)) for e in eta0]
    limits[0] = (-math.pi, math.pi) if rng.uniform() < 0.5 else limits[0]
    rig = rig_with_limits(limits)
    q0 = np.concatenate([[0.0, 0.0, 1.5, 0.0, 0.0, rng.uniform(-1.0, 1.0)], eta0])
    side = rng.normal(size=3)
    side[2] *= 0.3
    centre = q0[:3] + rng.uniform(0.2, 0.5) * side / np.linalg.norm(side)
    obstacle = ObstacleConfig(tuple(centre), rng.uniform(0.6, 0.9), 0.15)
    cfg = nsb_config(oa_gain=float(np.exp(rng.uniform(np.log(0.1), np.log(1000.0)))),
                     obstacles=(obstacle,))
    p0, drift = rig.fk(q0), rng.uniform(-0.1, 0.1, 3)
    amp, w = rng.uniform(-0.2, 0.2, 3), rng.uniform(0.5, 2.0)

    def target(t: float) -> tuple[np.ndarray, np.ndarray]:
        return p0 + drift * t + amp * np.sin(w * t), drift + amp * w * np.cos(w * t)
    return rig, cfg, q0, target


def test_joint_references_never_leave_their_limits_with_oa_on_and_jal_off():
    """10 random flights (kinematic loop): η_d inside its limits at every step, η̇_d never
    pointing out at a limit, the EE task still met (the UAV takes up the held joints' motion),
    and a joint is flagged exactly when the unconstrained step (the same generator state on the
    rig without limits) takes it past a limit."""
    rng = np.random.default_rng(1300)
    held_steps = 0
    for _ in range(10):
        rig, cfg, q0, target = random_flight(rng)
        lo, hi = rig.joint_limits_rad[:, 0], rig.joint_limits_rad[:, 1]
        gen = NsbGenerator(cfg, rig)
        gen.reset(q0)
        q, eta_before = q0.copy(), q0[6:]
        for k in range(200):
            p_ed, v_ed = target(k * DT_S)
            free = NsbGenerator(cfg, UNLIMITED_RIG).with_state(gen.state())
            eta_free = free.step(DT_S, q, p_ed, v_ed).eta_d
            ref = gen.step(DT_S, q, p_ed, v_ed)
            assert np.all(ref.eta_d >= lo) and np.all(ref.eta_d <= hi)
            assert np.all(ref.eta_dot_d[eta_before == hi] <= 0.0)  # from a limit: not outward
            assert np.all(ref.eta_dot_d[eta_before == lo] >= 0.0)
            eta_before = ref.eta_d
            over = np.maximum(eta_free - hi, lo - eta_free)
            flagged = {f.split("(")[1].split()[0] for f in gen.degradations()
                       if f.startswith("joint reference held at its limit")}
            assert bool(flagged) == bool(np.any(over > 0.0))
            if flagged:  # the worst first, then any the re-solved step takes past a limit
                assert rig.joint_names[int(np.argmax(over))] in flagged
            held_steps += bool(flagged)
            q = gen.q_d(np.zeros(2))
            assert np.linalg.norm(rig.fk(q) - p_ed) < 5e-3
    assert held_steps > 200  # the limits were reached often


def test_a_held_joint_still_meets_the_task_exactly_in_one_step():
    """J·ξ̇_d = ṗ_ed − λ·e_e with a joint held (undamped, nothing else limiting): the remaining
    coordinates carry the whole end-effector velocity. The limit is put halfway along the
    joint's unconstrained step (from the rig without limits)."""
    cfg = nsb_config(oa_gain=1.0, obstacles=(ObstacleConfig((0.5, 0.0, 1.5), 0.9, 0.3),))
    p_ed, v_ed = RIG.fk(Q0) + np.array([0.01, 0.0, 0.0]), np.array([0.3, 0.0, -0.2])
    free = NsbGenerator(cfg, UNLIMITED_RIG)
    free.reset(Q0)
    eta2_free = float(free.step(DT_S, Q0, p_ed, v_ed).eta_d[1])
    bound = 0.5 * (Q0[7] + eta2_free)
    side = "upper" if eta2_free > Q0[7] else "lower"
    lim = (-0.5, bound) if side == "upper" else (bound, 2.0)
    rig = rig_with_limits([(-math.pi, math.pi), lim, (-2.0, 2.0)])
    gen = NsbGenerator(cfg, rig)
    gen.reset(Q0)
    ref = gen.step(DT_S, Q0, p_ed, v_ed)
    assert ref.eta_d[1] == bound
    assert any(f.startswith("joint reference held at its limit") and f"(joint2 {side} " in f
               for f in gen.degradations())
    J_f = rig.fk_jacobian(Q0)[1][:, gen.free]
    np.testing.assert_allclose(J_f @ xi_dot_of(ref), v_ed - ref.e_e, atol=1e-12)


def test_a_joint_started_outside_its_limits_never_moves_further_out():
    rig = rig_with_limits([(-math.pi, math.pi), (0.3, 0.5), (-2.0, 2.0)])  # η₂ = 0.6 at Q0
    gen = NsbGenerator(nsb_config(oa_gain=1.0, obstacles=(OBSTACLE_NEAR_Q0,)), rig)
    gen.reset(Q0)
    q, eta2 = Q0.copy(), [0.6]
    target = moving_from(rig.fk(Q0))
    for k in range(200):
        eta2.append(float(gen.step(DT_S, q, *target(k * DT_S)).eta_d[1]))
        q = gen.q_d(np.zeros(2))
    assert all(b <= max(a, 0.5) for a, b in zip(eta2, eta2[1:], strict=False))


# --- the OA activation ablation ----------------------------------------------------------------

def test_hard_oa_activation_changes_the_reference_inside_r_only():
    """Outside R both activations give the subtask-free step (to the bit); inside R they differ."""
    o = ObstacleConfig((0.3, 0.1, 1.6), 0.6, 0.2)
    inside, outside = Q0.copy(), Q0.copy()  # 2 cm inside R, where the smooth σ is still weak
    inside[:3] = np.array(o.center_m) + np.array([0.0, 0.0, 0.58])
    outside[:3] = np.array(o.center_m) + np.array([0.0, 0.0, 0.61])

    def step(activation: str, q: np.ndarray):
        cfg = nsb_config(oa_gain=1.0, obstacles=(o,))
        oa = dataclasses.replace(cfg.subtasks.obstacle_avoidance, activation=activation)
        gen = NsbGenerator(dataclasses.replace(cfg, subtasks=dataclasses.replace(
            cfg.subtasks, obstacle_avoidance=oa)), RIG)
        gen.reset(q)
        return xi_dot_of(gen.step(DT_S, q, RIG.fk(q) + 0.01, np.zeros(3)))

    np.testing.assert_array_equal(step("hard", outside), step("smooth", outside))
    assert np.abs(step("hard", inside) - step("smooth", inside)).max() > 1e-3


# --- the generator's state ---------------------------------------------------------------------

def test_stepping_from_a_restored_state_equals_stepping_the_original():
    cfg = nsb_config(jal_gain=5.0, oa_gain=10.0, obstacles=(OBSTACLE_NEAR_Q0,))
    a = NsbGenerator(cfg, RIG)
    a.reset(Q_NEAR_LIMITS)
    target = moving_from(RIG.fk(Q_NEAR_LIMITS))
    q = Q_NEAR_LIMITS.copy()
    for k in range(50):
        a.step(DT_S, q, *target(k * DT_S))
        q = a.q_d(np.zeros(2))
    saved = a.state()
    b = NsbGenerator(cfg, RIG).with_state(saved)  # a fresh generator: the oracle is `a`
    c = a.with_state(saved)
    assert b.degradations() == ()
    for k in range(50, 100):
        refs = [g.step(DT_S, q, *target(k * DT_S)) for g in (a, b, c)]
        for r in refs[1:]:
            for name in ("p_W_Bd", "v_W_Bd", "a_W_Bd", "eta_d", "eta_dot_d", "eta_ddot_d"):
                np.testing.assert_array_equal(getattr(r, name), getattr(refs[0], name))
        assert b.degradations() == a.degradations()
        q = a.q_d(np.zeros(2))
    # the saved state is a read-only copy, untouched by the steps since
    assert not saved.xi.flags.writeable
    np.testing.assert_array_equal(b.with_state(saved).state().xi, saved.xi)
    assert not np.array_equal(a.state().xi, saved.xi)


def test_with_state_checks_the_shapes():
    gen = NsbGenerator(NsbConfig(), RIG)
    good = gen.state()
    with pytest.raises(ConfigError) as info:
        gen.with_state(dataclasses.replace(good, xi_dot=np.zeros(6)))
    assert info.value.key == "state.xi_dot"
