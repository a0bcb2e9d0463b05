"""Graceful degradation of the controller core (issue 12): in each degraded case the output is
finite and within its stated bounds, ``degradations()`` names the case exactly while it lasts
and clears after, and nominal operation is untouched.

Oracles: SVDs and closed forms computed here (singular values of the arm Jacobian, the damped
pseudo-inverse's gain, the OA gradient on the clamp shell, the steady-state sag of the position
loop with m̂ on its bound), and plain integrators for the plants (a point mass under the UAV
loop, decoupled joints under the arm loop).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from aerial_manip_ros.core.arm_control import ArmControlConfig, ArmController
from aerial_manip_ros.core.nsb import (
    NsbConfig,
    NsbGenerator,
    SubtasksConfig,
    task_projector,
    weighted_dls_pinv,
)
from aerial_manip_ros.core.rig import RigConfig, RigModel
from aerial_manip_ros.core.rotations import euler_zxy_to_R, thrust_axis
from aerial_manip_ros.core.subtasks import (
    JointLimitsConfig,
    ObstacleAvoidanceConfig,
    ObstacleAvoidanceSubtask,
    ObstacleConfig,
)
from aerial_manip_ros.core.trajectory import MissionTrajectory
from aerial_manip_ros.core.uav_control import UavControlConfig, UavPositionController
from aerial_manip_ros.twin.scenario import load_scenario

DT_S = 0.005
G = 9.81
RIG = RigModel(RigConfig())
Q0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.3, 0.2, 0.6, 0.8])
SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


def flagged(flags: tuple[str, ...], prefix: str) -> bool:
    return any(f.startswith(prefix) for f in flags)


def nsb_config(jal_gain: float = 0.0, oa_gain: float = 0.0, obstacles=(), **kwargs) -> NsbConfig:
    return NsbConfig(subtasks=SubtasksConfig(
        joint_limits=JointLimitsConfig(gain=jal_gain),
        obstacle_avoidance=ObstacleAvoidanceConfig(gain=oa_gain, obstacles=obstacles)), **kwargs)


def arm_sigma_min(q_d: np.ndarray) -> float:
    return float(np.linalg.svd(RIG.fk_jacobian(q_d)[1][:, 6:], compute_uv=False)[-1])


def xi_rates(ref) -> tuple[float, float]:
    """(‖ṗ_d‖, the largest of |ψ̇_d| and |η̇_d|) of a reference."""
    return (float(np.linalg.norm(ref.v_W_Bd)),
            max(abs(ref.psi_dot_d), float(np.max(np.abs(ref.eta_dot_d)))))


def assert_bounded(ref, cfg: NsbConfig) -> None:
    for value in (ref.p_W_Bd, ref.v_W_Bd, ref.a_W_Bd, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d):
        assert np.isfinite(value).all()
    assert all(math.isfinite(x) for x in (ref.psi_d, ref.psi_dot_d, ref.psi_ddot_d))
    speed, rate = xi_rates(ref)
    assert speed <= cfg.max_speed_m_s * (1 + 1e-9)
    assert rate <= cfg.max_rate_rad_s * (1 + 1e-9)


class KinematicLoop:
    """The generator with perfect tracking (q ← q_d after every step), recording what the
    degradation flags must agree with: q_d before each step (where the step evaluates J)."""

    def __init__(self, config: NsbConfig, q0: np.ndarray) -> None:
        self.config = config
        self.gen = NsbGenerator(config, RIG)
        self.gen.reset(q0)
        self.q = q0.copy()

    def step(self, p_ed: np.ndarray, v_ed: np.ndarray):
        q_d_before = self.gen.q_d(self.q[3:5])
        ref = self.gen.step(DT_S, self.q, p_ed, v_ed)
        self.q = self.gen.q_d(self.q[3:5])
        return q_d_before, ref, self.gen.degradations()


# --- the null-space projector and the damped pseudo-inverse ------------------------------------

def with_singular_values(rng: np.random.Generator, w_inv: np.ndarray,
                         sigmas: tuple[float, float, float]) -> np.ndarray:
    """A 3×n J whose J·W^(-1/2) has the singular values ``sigmas``."""
    U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(w_inv.shape[0], 3)))
    return (U @ np.diag(sigmas) @ V.T) / np.sqrt(w_inv)


@pytest.mark.parametrize("s_min", [0.0, 1e-13, 1e-7, 1e-3, 0.03, 0.5])
def test_task_projector_is_a_projector_at_and_around_a_singularity(s_min):
    rng = np.random.default_rng(1200)
    for _ in range(20):
        w_inv = np.exp(rng.uniform(-2.0, 2.0, 7))
        J = with_singular_values(rng, w_inv, (1.0, 0.4, s_min))
        N = np.eye(7) - task_projector(J, w_inv)
        assert np.isfinite(N).all()
        tol = max(1e-9, 1e-15 / s_min) if s_min > 1e-9 else 1e-9  # ε·σ_max/σ_kept
        np.testing.assert_allclose(N @ N, N, atol=tol)
        np.testing.assert_allclose(J @ N, 0.0, atol=max(1e-9, 2 * s_min * np.abs(J).max()))
        NW = N * w_inv  # N·W⁻¹: symmetric PSD, so N·σ descends the subtask costs
        np.testing.assert_allclose(NW, NW.T, atol=tol)
        assert np.linalg.eigvalsh(0.5 * (NW + NW.T)).min() >= -tol
        rank = 3 if s_min > 1e-9 else 2
        assert np.linalg.matrix_rank(N, tol=1e-6) == 7 - rank
        if s_min >= 1e-3:  # well conditioned: I − J⁺J of the undamped weighted J⁺
            W_inv = np.diag(w_inv)
            J_pinv = W_inv @ J.T @ np.linalg.inv(J @ W_inv @ J.T)
            np.testing.assert_allclose(N, np.eye(7) - J_pinv @ J, atol=1e-7)


def test_the_damped_complement_is_no_projector_which_is_why_it_is_replaced():
    """The oracle behind the change: with ρ > 0, I − J⁺J leaks into the task."""
    rng = np.random.default_rng(1201)
    w_inv = np.ones(7)
    J = with_singular_values(rng, w_inv, (1.0, 0.4, 0.01))
    J_pinv, rho2 = weighted_dls_pinv(J, w_inv, 0.05, 0.05)
    assert rho2 > 0.0
    leaky = np.eye(7) - J_pinv @ J
    assert np.abs(J @ leaky).max() > 1e-3
    assert np.abs(leaky @ leaky - leaky).max() > 1e-3


@pytest.mark.parametrize("ratio", [1.0, 1.0 / math.sqrt(2.0), 2.0])
def test_damped_pinv_gain_never_exceeds_its_value_at_the_threshold(ratio):
    """‖W^(1/2)J⁺‖ ≤ 1/ε for ρ_max ≥ ε/√2 (ε = dls_threshold), at and around σ_min = 0."""
    rng = np.random.default_rng(1202)
    threshold = 0.05
    seed = rng.bit_generator.state
    for s in [0.0, *np.linspace(1e-4, 2 * threshold, 200)]:
        rng.bit_generator.state = seed
        w_inv = np.exp(rng.uniform(-1.0, 1.0, 7))
        J = with_singular_values(rng, w_inv, (1.0, 0.4, s))
        J_pinv, _ = weighted_dls_pinv(J, w_inv, threshold, ratio * threshold)
        gain = np.linalg.norm(J_pinv / np.sqrt(w_inv)[:, None], 2)
        assert gain <= (1.0 + 1e-9) / threshold
    defaults = NsbConfig()  # and the defaults are on the bounded side
    assert defaults.dls_max_damping >= defaults.dls_threshold / math.sqrt(2.0)


def test_damped_pinv_gain_peaks_above_one_over_the_threshold_for_little_damping():
    """Below ρ_max = ε/√2 the bound fails: the closed-form peak 1/(2ρ_max·√(1 − ρ_max²/ε²))."""
    threshold, rho_max = 0.05, 0.01
    c = 1.0 - rho_max ** 2 / threshold ** 2
    s_peak = rho_max / math.sqrt(c)
    rng = np.random.default_rng(1203)
    J = with_singular_values(rng, np.ones(7), (1.0, 0.4, s_peak))
    J_pinv, _ = weighted_dls_pinv(J, np.ones(7), threshold, rho_max)
    assert np.linalg.norm(J_pinv, 2) == pytest.approx(1.0 / (2.0 * rho_max * math.sqrt(c)),
                                                      rel=1e-9)
    assert np.linalg.norm(J_pinv, 2) > 1.0 / threshold


# --- the arm at and around its singular configurations -----------------------------------------

SINGULAR_SWEEP = [np.array([e1, e2, e3]) for e1 in (0.0, 1.3) for e2 in (-0.4, 0.0, 0.7, 1.57)
                  for e3 in (-0.2, -0.01, 0.0, 1e-6, 0.05, 0.3)]


@pytest.mark.parametrize("weights", [{}, {"weight_translation": 1000.0}])
def test_arm_singular_flag_matches_the_svd_and_outputs_stay_bounded(weights):
    """One step from every posture of a sweep across the elbow-straight and the on-axis
    singularities, with the EE asked to move: finite, within the rate limits; the flag set
    exactly when σ_min(∂p_e/∂η) < the threshold; "J⁺ damped" exactly when σ_min(J·W^(-1/2)) is
    below dls_threshold (only possible with the UAV made expensive)."""
    cfg = nsb_config(jal_gain=10.0, **weights)
    w_inv = 1.0 / np.array([cfg.weight_translation] * 3 + [cfg.weight_yaw]
                           + [cfg.weight_joints] * 3)
    seen = {"singular": 0, "damped": 0}
    for eta in SINGULAR_SWEEP:
        q = np.concatenate([[0.1, -0.2, 1.4, 0.05, -0.02, 0.4], eta])
        loop = KinematicLoop(cfg, q)
        q_d, ref, flags = loop.step(RIG.fk(q) + np.array([0.1, -0.2, 0.3]), np.zeros(3))
        assert_bounded(ref, cfg)
        singular = arm_sigma_min(q_d) < cfg.arm_singular_threshold
        assert flagged(flags, "arm near singular") == singular, (eta, flags)
        J_free = RIG.fk_jacobian(q_d)[1][:, loop.gen.free]
        damped = np.linalg.svd(J_free * np.sqrt(w_inv), compute_uv=False)[-1] < cfg.dls_threshold
        assert flagged(flags, "J⁺ damped") == damped
        seen["singular"] += singular
        seen["damped"] += damped
    assert seen["singular"] >= 12
    assert (seen["damped"] > 0) == bool(weights)


def test_arm_driven_through_its_singular_extension_flags_then_clears():
    """The UAV expensive (w_p = 1000): the EE goes 0.25 m down and back over 6 s, beyond the
    arm's straight extension; the arm passes through it. Rates bounded, the subtask (OA, an
    obstacle beside the UAV) stays off the task while damped, the flags follow σ_min step by
    step and clear once out."""
    obstacle = ObstacleConfig((0.4, 0.0, 1.5), 0.6, 0.2)
    cfg = nsb_config(oa_gain=1.0, obstacles=(obstacle,), weight_translation=1000.0)
    q0 = np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.3, 0.8])
    loop = KinematicLoop(cfg, q0)
    bare = NsbGenerator(nsb_config(weight_translation=1000.0), RIG)
    p0 = RIG.fk(q0)
    w_inv_sqrt = np.sqrt(1.0 / np.array([1000.0] * 3 + [1.0] * 4))
    history = []
    for k in range(int(7.0 / DT_S)):
        t = k * DT_S
        s, s_dot = math.sin(math.pi * t / 6.0), math.cos(math.pi * t / 6.0) * math.pi / 6.0
        p_ed, v_ed = p0 - np.array([0.0, 0.0, 0.25 * s]), -np.array([0.0, 0.0, 0.25 * s_dot])
        q_before = loop.q.copy()
        r0 = bare.with_state(loop.gen.state()).step(DT_S, q_before, p_ed, v_ed)
        q_d, ref, flags = loop.step(p_ed, v_ed)
        assert_bounded(ref, cfg)
        J_free = RIG.fk_jacobian(q_d)[1][:, loop.gen.free]
        null = np.concatenate([ref.v_W_Bd - r0.v_W_Bd, [ref.psi_dot_d - r0.psi_dot_d],
                               ref.eta_dot_d - r0.eta_dot_d])
        np.testing.assert_allclose(J_free @ null, 0.0, atol=1e-9)  # damped or not
        singular = arm_sigma_min(q_d) < cfg.arm_singular_threshold
        assert flagged(flags, "arm near singular") == singular
        damped = np.linalg.svd(J_free * w_inv_sqrt, compute_uv=False)[-1] < cfg.dls_threshold
        assert flagged(flags, "J⁺ damped") == damped
        history.append((t, singular, damped))
    singular_t = [t for t, s, _ in history if s]
    assert singular_t and any(d for _, _, d in history)  # it did go through
    assert 0.2 < singular_t[0] and singular_t[-1] < 5.5  # and came out again: cleared after


# --- the UAV inside r, and at the obstacle's centre --------------------------------------------

OBSTACLE = ObstacleConfig((0.0, 0.0, 1.5), 0.5, 0.2)


def shell_gradient_bound(o: ObstacleConfig, margin: float = 0.01) -> float:
    """‖∇f‖ on the clamp shell D_c = r² + ε(R² − r²): 2|s|·u'(D_c)·2√D_c (eq. 13, closed form)."""
    R2, r2 = o.activation_distance_m ** 2, o.safety_distance_m ** 2
    D_c = r2 + margin * (R2 - r2)
    s = (D_c - R2) / (D_c - r2)
    return 2.0 * abs(s) * (R2 - r2) / (D_c - r2) ** 2 * 2.0 * math.sqrt(D_c)


def test_oa_gradient_is_finite_and_bounded_at_and_inside_r_and_at_the_centre():
    subtask = ObstacleAvoidanceSubtask(ObstacleAvoidanceConfig(gain=1.0, obstacles=(OBSTACLE,)))
    rng = np.random.default_rng(1210)
    bound = shell_gradient_bound(OBSTACLE)
    r, R = OBSTACLE.safety_distance_m, OBSTACLE.activation_distance_m
    centre = np.array(OBSTACLE.center_m)
    for d in [0.0, 1e-300, 1e-12, 1e-6, *rng.uniform(0.0, r, 100), r, *rng.uniform(r, R, 100)]:
        u = rng.normal(size=3)
        q = np.concatenate([centre + d * u / np.linalg.norm(u), np.zeros(6)])
        t = subtask.terms(q)
        assert np.isfinite(t.gradient).all() and np.isfinite(t.curvature).all()
        assert math.isfinite(t.value)
        assert np.linalg.norm(t.gradient) <= bound * (1 + 1e-12)
    at_centre = subtask.terms(np.concatenate([centre, np.zeros(6)]))
    push = -at_centre.gradient[:3]  # σ's direction: straight up, at the shell's strength
    np.testing.assert_allclose(push / np.linalg.norm(push), [0.0, 0.0, 1.0], atol=1e-15)
    assert np.linalg.norm(push) == pytest.approx(bound, rel=1e-12)


@pytest.mark.parametrize("start", [0.0, 0.05, 0.15, 0.199])
def test_a_reference_inside_r_is_pushed_out_at_bounded_rates_and_the_flag_clears(start):
    """The UAV's reference placed at ``start`` from the centre (0: the centre itself), the EE
    held: every step finite within the null-space and reference rate limits; the distance
    grows until beyond r; "inside r" is flagged exactly while the (measured) UAV is inside."""
    cfg = nsb_config(oa_gain=1.0, obstacles=(OBSTACLE,))
    q0 = Q0.copy()
    q0[:3] = np.array(OBSTACLE.center_m) + start * np.array([0.6, 0.0, 0.8])
    loop = KinematicLoop(cfg, q0)
    p_ed = RIG.fk(q0)
    r = OBSTACLE.safety_distance_m
    distances, inside_flags = [], []
    for _ in range(int(2.0 / DT_S)):
        d_measured = float(np.linalg.norm(loop.q[:3] - OBSTACLE.center_m))
        _, ref, flags = loop.step(p_ed, np.zeros(3))
        assert_bounded(ref, cfg)
        assert np.linalg.norm(ref.v_W_Bd) <= cfg.null_space_speed_m_s + 0.5 + 1e-9
        distances.append(float(np.linalg.norm(ref.p_W_Bd - OBSTACLE.center_m)))
        inside = flagged(flags, "UAV inside obstacle 1's r")
        assert inside == (d_measured < r)
        inside_flags.append(inside)
    assert inside_flags[0] and not inside_flags[-1]
    exit_step = next(i for i, d in enumerate(distances) if d > r)
    assert all(b >= a - 1e-12 for a, b in zip(distances[:exit_step], distances[1:exit_step + 1],
                                              strict=True))
    assert exit_step * DT_S < 1.0


def test_obstacle_names_default_to_their_number():
    cfg = nsb_config(oa_gain=1.0, obstacles=(ObstacleConfig((5.0, 5.0, 5.0), 1.0, 0.5),
                                             OBSTACLE))
    gen = NsbGenerator(cfg, RIG)
    q = Q0.copy()
    q[:3] = OBSTACLE.center_m
    gen.reset(q)
    gen.step(DT_S, q, RIG.fk(q), np.zeros(3))
    assert flagged(gen.degradations(), "UAV inside obstacle 2's r (0.000 m < 0.2 m)")
    assert flagged(gen.degradations(("tree", "post")), "UAV inside obstacle post's r")


# --- an end-effector reference out of reach -----------------------------------------------------

def test_a_step_of_metres_gives_bounded_rates_then_converges_and_the_flag_clears():
    cfg = NsbConfig()
    loop = KinematicLoop(cfg, Q0)
    p_ed = RIG.fk(Q0) + np.array([4.0, -3.0, 1.0])
    errors, clipped = [], []
    for _ in range(int(20.0 / DT_S)):
        _, ref, flags = loop.step(p_ed, np.zeros(3))
        assert_bounded(ref, cfg)
        errors.append(float(np.linalg.norm(RIG.fk(loop.q) - p_ed)))
        clipped.append(flagged(flags, "end-effector reference out of reach: error clipped"))
    errors = np.array(errors)
    assert np.all(np.diff(errors) <= 1e-12)  # the error never grows
    before = np.concatenate([[np.linalg.norm([4.0, -3.0, 1.0])], errors[:-1]])
    np.testing.assert_array_equal(clipped, before > cfg.max_error_m)  # exactly while e_e > max
    assert errors[-1] < 1e-3


def test_a_reference_faster_than_the_limits_is_followed_at_them_gracefully():
    """The EE asked to move at 6 m/s for 1 s, then hold: the UAV reference moves at exactly
    max_speed_m_s while flagged, the error grows at most by the excess speed, then decays; the
    flags clear."""
    cfg = NsbConfig()
    loop = KinematicLoop(cfg, Q0)
    p0 = RIG.fk(Q0)
    speed = 6.0
    history = []
    for k in range(int(18.0 / DT_S)):
        t = k * DT_S
        moving = t < 1.0
        p_ed = p0 + np.array([speed * min(t, 1.0), 0.0, 0.0])
        _, ref, flags = loop.step(p_ed, np.array([speed if moving else 0.0, 0.0, 0.0]))
        assert_bounded(ref, cfg)
        limited = flagged(flags, "end-effector reference out of reach: reference rate limited")
        if limited:
            assert xi_rates(ref)[0] == pytest.approx(cfg.max_speed_m_s, rel=1e-9) \
                or xi_rates(ref)[1] == pytest.approx(cfg.max_rate_rad_s, rel=1e-9)
        history.append((t, limited, float(np.linalg.norm(RIG.fk(loop.q) - p_ed)), flags))
    e_at_stop = next(e for t, _, e, _ in history if t >= 1.0)
    assert e_at_stop <= (speed - cfg.max_speed_m_s) * 1.0 + 0.05
    assert all(lim for t, lim, _, _ in history if 0.02 < t < 1.0)
    after = [e for t, _, e, _ in history if t >= 1.0]
    assert np.all(np.diff(after) <= 1e-12)
    assert after[-1] < 1e-3 and history[-1][3] == ()


@pytest.mark.parametrize("start_z", [1.0, 0.3])
def test_the_floor_holds_the_uav_reference_and_the_arm_reaches_down(start_z):
    """An EE target 0.2 m under the floor, out of the arm's reach from the lowest UAV altitude
    (and from 0.3 m, below that altitude, where the reference starts on the ground): the UAV
    reference descends to min_altitude_m and no lower (from below it, not at all), the error
    never grows and stays above the geometric residual, the flag says so; a target back up
    clears it."""
    cfg = NsbConfig()
    q0 = np.array([0.0, 0.0, start_z, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0])
    loop = KinematicLoop(cfg, q0)
    target = np.array([0.3, 0.0, -0.2])
    floor = cfg.min_altitude_m
    reach = 0.45  # p_B_E of the straight arm: 0.06 + 3 × 0.13 m
    z_prev, errors, held = start_z, [], []
    for _ in range(int(6.0 / DT_S)):
        _, ref, flags = loop.step(target, np.zeros(3))
        assert_bounded(ref, cfg)
        z = float(ref.p_W_Bd[2])
        assert z >= min(floor, z_prev) - 1e-12
        z_prev = z
        e = float(np.linalg.norm(RIG.fk(loop.q) - target))
        assert e >= np.linalg.norm(target - loop.q[:3]) - reach - 1e-9
        errors.append(e)
        held.append(flagged(flags, "end-effector reference out of reach: UAV reference held"))
    assert held[-1] and abs(z_prev - min(floor, start_z)) < 1e-12
    assert np.all(np.diff(errors) <= 1e-9)
    for _ in range(int(1.0 / DT_S)):  # a reachable target again
        _, _, flags = loop.step(RIG.fk(loop.q) + np.array([0.0, 0.0, 0.3]), np.zeros(3))
    assert not flagged(flags, "end-effector reference out of reach")


def test_a_target_out_of_reach_inside_the_joint_limits_degrades_gracefully_and_says_so():
    """Narrow limits on joints 2 and 3 (the arm cannot straighten) and an EE target under the
    floor: η_d stays inside its limits, the UAV reference stops at the floor, the error never
    grows and stays above what the limited arm can reach; both flags say so, the joint by
    name, and clear when the target comes back within reach."""
    cfg = NsbConfig()
    base = RigConfig()
    limits = [None, (0.2, 0.6), (0.8, 1.1)]
    joints = tuple(dataclasses.replace(j, limits_rad=lim) for j, lim in
                   zip(base.arm.joints, limits, strict=True))
    rig = RigModel(dataclasses.replace(base, arm=dataclasses.replace(base.arm, joints=joints)))
    q0 = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.4, 1.0])
    gen = NsbGenerator(cfg, rig)
    gen.reset(q0)
    q, target, errors = q0.copy(), np.array([0.2, 0.0, -0.2]), []
    lo, hi = rig.joint_limits_rad[1:, 0], rig.joint_limits_rad[1:, 1]
    for _ in range(int(6.0 / DT_S)):
        ref = gen.step(DT_S, q, target, np.zeros(3))
        assert_bounded(ref, cfg)
        assert np.all(lo <= ref.eta_d[1:]) and np.all(ref.eta_d[1:] <= hi)
        q = gen.q_d(np.zeros(2))
        errors.append(float(np.linalg.norm(rig.fk(q) - target)))
    flags = gen.degradations()
    assert flagged(flags, "end-effector reference out of reach: UAV reference held at the floor")
    held = [f for f in flags if f.startswith("joint reference held at its limit")]
    assert any("(joint2 lower" in f or "(joint3 lower" in f for f in held)
    assert np.all(np.diff(errors) <= 1e-9)
    reach = float(np.linalg.norm(rig.fk(np.array([0, 0, 0, 0, 0, 0, 0, 0.2, 0.8]))))
    assert errors[-1] >= target[2] * -1.0 + cfg.min_altitude_m - reach - 1e-9
    for _ in range(int(1.0 / DT_S)):  # a reachable target again
        gen.step(DT_S, q, rig.fk(q) + np.array([0.0, 0.0, 0.3]), np.zeros(3))
        q = gen.q_d(np.zeros(2))
    assert not any(f.startswith(("joint reference", "end-effector")) for f in gen.degradations())


@pytest.mark.parametrize("example", ["example1_jal", "example2_oa"])
def test_the_examples_raise_no_flag_and_the_new_limits_do_not_engage(example):
    """The examples' NSB (with its subtask) on their missions, in a kinematic loop from the
    twin's start posture: no flag at any step, and the references equal, to the bit, those with
    the rate limits and the floor out of the way (the twin's flights are unchanged likewise)."""
    case = load_scenario(SCENARIOS / f"{example}.yaml").cases[1]
    rig = RigModel(case.config.rig)
    cfg = case.config.controller.nsb
    off = dataclasses.replace(cfg, max_speed_m_s=1e9, max_rate_rad_s=1e9, min_altitude_m=0.0)
    q0 = np.array([0.0, 0.0, 0.365, 0.0, 0.0, 0.0, *case.config.plant.initial_eta_rad])
    mission = MissionTrajectory(case.config.mission, rig.fk(q0))
    a, b = NsbGenerator(cfg, rig), NsbGenerator(off, rig)
    a.reset(q0)
    b.reset(q0)
    assert a.degradations() == ()
    q = q0
    for k in range(int(8.0 / DT_S)):  # take-off and hold: the mission's fastest part
        p_ed, v_ed, _ = mission.sample(k * DT_S)
        ra, rb = a.step(DT_S, q, p_ed, v_ed), b.step(DT_S, q, p_ed, v_ed)
        assert a.degradations() == ()
        np.testing.assert_array_equal(ra.p_W_Bd, rb.p_W_Bd)
        np.testing.assert_array_equal(ra.eta_d, rb.eta_d)
        q = a.q_d(np.zeros(2))


# --- the UAV position loop: thrust and tilt limits, m̂ and F̂_q at their bounds --------------

class PointMass:
    """p̈ = (F + F_q)/m − g·e_z, the force F = thrust along the commanded thrust direction (the
    attitude loop assumed perfect), semi-implicit Euler at DT_S."""

    def __init__(self, mass_kg: float, p: np.ndarray) -> None:
        self.mass_kg = mass_kg
        self.p, self.v = p.astype(float), np.zeros(3)
        self.F_q = np.zeros(3)
        self.euler = np.zeros(3)

    def fly(self, ctl: UavPositionController, p_d: np.ndarray):
        cmd = ctl.step(DT_S, self.p, self.v, self.euler, p_d, np.zeros(3), np.zeros(3), 0.0)
        self.euler = np.array([cmd.roll_d, cmd.pitch_d, cmd.yaw_d])
        force = cmd.thrust_N * euler_zxy_to_R(*self.euler)[:, 2]
        self.v = self.v + DT_S * ((force + self.F_q) / self.mass_kg - np.array([0.0, 0.0, G]))
        self.p = self.p + DT_S * self.v
        return cmd


def test_m_hat_is_held_at_its_bound_flagged_and_released_at_once():
    """A plant 20 % over m̂'s upper bound: m̂ reaches the bound and stays exactly on it (flagged
    exactly then); the altitude settles at the closed-form sag e₁ = g(1 − m/m̂)/(1 + k₁k₂); the
    plant made light, m̂ leaves the bound on the first step whose rate points inside."""
    cfg = UavControlConfig(gamma_m=2.0, gamma_Fq=(0.0, 0.0, 0.0), m_hat0_kg=3.0,
                           mass_bounds_kg=(1.0, 3.4))
    ctl = UavPositionController(cfg, G)
    plant = PointMass(1.2 * 3.4, np.array([0.0, 0.0, 1.5]))
    p_d = np.array([0.0, 0.0, 1.5])
    at_bound = []
    for _ in range(int(40.0 / DT_S)):
        cmd = plant.fly(ctl, p_d)
        assert cfg.thrust_range_N[0] <= cmd.thrust_N <= cfg.thrust_range_N[1]
        assert ctl.m_hat <= 3.4
        flags = ctl.degradations()
        assert flagged(flags, "m̂ at its upper bound (3.4 kg)") == (ctl.m_hat == 3.4)
        at_bound.append(ctl.m_hat == 3.4)
    assert sum(at_bound) > 0.9 * len(at_bound)
    sag = G * (1.0 - plant.mass_kg / 3.4) / (1.0 + 1.0 * 1.0)
    assert plant.p[2] - p_d[2] == pytest.approx(sag, abs=2e-3)
    plant.mass_kg = 2.5
    for _ in range(int(5.0 / DT_S)):
        p, v = plant.p.copy(), plant.v.copy()
        a, _, e2 = ctl.nominal_acceleration(p, v, p_d, np.zeros(3), np.zeros(3))
        inward = -cfg.gamma_m * float(e2 @ a) < 0.0
        before = ctl.m_hat
        plant.fly(ctl, p_d)
        if before == 3.4 and inward:
            assert ctl.m_hat < 3.4  # no wind-up: it leaves the bound at once
            assert not flagged(ctl.degradations(), "m̂")
            break
    else:
        pytest.fail("m̂ never left its bound")


def test_Fq_hat_is_held_at_its_bound_and_the_error_settles_at_the_residual():
    """A 6 N horizontal push with |F̂_q| ≤ 2 N: F̂_q x sits on +2 N (flagged), the position error
    settles at the closed form (D − b)/(m̂(1 + k₁k₂)) instead of growing."""
    cfg = UavControlConfig(gamma_m=0.0, gamma_Fq=(5.0, 5.0, 0.0), m_hat0_kg=3.2,
                           Fq_bound_N=2.0)
    ctl = UavPositionController(cfg, G)
    plant = PointMass(3.2, np.array([0.0, 0.0, 1.5]))
    plant.F_q = np.array([6.0, 0.0, 0.0])
    for _ in range(int(30.0 / DT_S)):
        plant.fly(ctl, np.array([0.0, 0.0, 1.5]))
        flags = ctl.degradations()
        assert flagged(flags, "F̂_q x at its upper bound (2 N)") == (ctl.Fq_hat[0] == 2.0)
        assert not flagged(flags, "F̂_q z")  # not adapted (γ = 0): never reported
    assert ctl.Fq_hat[0] == 2.0
    assert plant.p[0] == pytest.approx((6.0 - 2.0) / (3.2 * 2.0), abs=2e-3)


def test_thrust_and_tilt_limits_bound_the_command_and_are_flagged_exactly_when_they_bind():
    cfg = UavControlConfig(thrust_range_N=(5.0, 60.0), max_tilt_rad=0.5)
    rng = np.random.default_rng(1220)
    counts = {"thrust": 0, "tilt": 0, "none": 0}
    for _ in range(400):
        ctl = UavPositionController(cfg, G)
        p, v = rng.normal(0.0, 3.0, 3), rng.normal(0.0, 3.0, 3)
        euler = rng.uniform(-0.6, 0.6, 3)
        p_d, a_d = rng.normal(0.0, 3.0, 3), rng.normal(0.0, 8.0, 3)
        a, _, _ = ctl.nominal_acceleration(p, v, p_d, np.zeros(3), a_d)
        F = ctl.m_hat * a - ctl.Fq_hat  # the oracle: eq. (15) and the limits, written out
        tilt_binds = math.hypot(F[0], F[1]) > max(F[2], 1e-3) * math.tan(cfg.max_tilt_rad)
        F_lim = F.copy()
        F_lim[2] = max(F[2], 1e-3)
        if tilt_binds:
            F_lim[:2] *= F_lim[2] * math.tan(cfg.max_tilt_rad) / math.hypot(F[0], F[1])
        thrust = float(thrust_axis(*euler) @ F_lim)
        cmd = ctl.step(DT_S, p, v, euler, p_d, np.zeros(3), a_d, 0.3)
        assert math.isfinite(cmd.thrust_N) and 5.0 <= cmd.thrust_N <= 60.0
        tilt = math.acos(min(1.0, cmd.force_W_N[2] / np.linalg.norm(cmd.force_W_N)))
        assert tilt <= cfg.max_tilt_rad + 1e-9
        flags = ctl.degradations()
        assert flagged(flags, "thrust saturated") == (not 5.0 <= thrust <= 60.0)
        assert flagged(flags, "thrust saturated at its upper limit") == (thrust > 60.0)
        if thrust > 60.0:
            assert f"thrust saturated at its upper limit (asked {thrust:.1f} N, limit 60 N)" \
                in flags
        assert flagged(flags, "force tilt limited") == tilt_binds
        if tilt_binds:
            asked = math.degrees(math.atan2(math.hypot(F[0], F[1]), F[2]))
            assert f"force tilt limited (asked {asked:.0f}°, max 29°)" in flags
        counts["thrust"] += not 5.0 <= thrust <= 60.0
        counts["tilt"] += tilt_binds
        counts["none"] += not tilt_binds and 5.0 <= thrust <= 60.0
    assert min(counts.values()) > 20


# --- the arm loop: torque clamp, Î_η and N̂ at their bounds --------------------------------------

JOINTS = ("joint1", "joint2", "joint3")


def test_torques_are_clamped_and_flagged_exactly_per_joint():
    cfg = ArmControlConfig(torque_limit_Nm=1.5)
    rng = np.random.default_rng(1230)
    saturated = 0
    for _ in range(300):
        ctl = ArmController(cfg)
        eta, eta_dot = rng.normal(0.0, 2.0, 3), rng.normal(0.0, 3.0, 3)
        eta_d, eta_dot_d, eta_ddot_d = (rng.normal(0.0, 2.0, 3), rng.normal(0.0, 3.0, 3),
                                        rng.normal(0.0, 100.0, 3))
        e9, e9_dot = eta - eta_d, eta_dot - eta_dot_d
        tau_bar = -e9 - (e9_dot + e9) + eta_ddot_d - e9_dot - ctl.N_hat  # eq. (21), k = 1
        asked = ctl.I_eta_hat @ tau_bar
        tau = ctl.step(0.01, eta, eta_dot, eta_d, eta_dot_d, eta_ddot_d)
        assert np.isfinite(tau).all() and np.all(np.abs(tau) <= 1.5)
        flags = ctl.degradations(JOINTS)
        for name, t in zip(JOINTS, asked, strict=True):
            assert flagged(flags, f"{name} torque saturated") == (abs(t) > 1.5)
            if abs(t) > 1.5:
                assert f"{name} torque saturated (asked {t:+.2f} N·m, limit 1.5 N·m)" in flags
        saturated += int(np.count_nonzero(np.abs(asked) > 1.5))
    assert 100 < saturated < 800


def test_N_hat_and_I_hat_are_held_at_their_bounds_flagged_and_released():
    """Decoupled joints η̈ = N + τ/I with N = −25 beyond |N̂| ≤ 20 on joint 2: N̂ of joint 2 sits
    on its bound (flagged exactly then) and the error stays bounded; N back to 0, N̂ leaves at
    once."""
    cfg = ArmControlConfig(k9=(3.0, 3.0, 3.0), k10=(3.0, 3.0, 3.0), gamma_N=50.0,
                           gamma_I_eta=0.0, N_bound_rad_s2=20.0, torque_limit_Nm=50.0)
    ctl = ArmController(cfg)
    inertia = np.array([0.02, 0.02, 0.01])
    N_true = np.array([0.0, -25.0, 0.0])
    eta, eta_dot = np.zeros(3), np.zeros(3)
    dt = 0.01
    held = []
    for _ in range(int(20.0 / dt)):
        tau = ctl.step(dt, eta, eta_dot, np.zeros(3), np.zeros(3), np.zeros(3))
        eta_dot = eta_dot + dt * (N_true + tau / inertia)
        eta = eta + dt * eta_dot
        flags = ctl.degradations(JOINTS)
        assert flagged(flags, "N̂ of joint2 at its lower bound (-20 rad/s²)") == \
            (ctl.N_hat[1] == -20.0)
        assert not flagged(flags, "Î_η")  # not adapted (γ = 0): never reported
        held.append(ctl.N_hat[1] == -20.0)
        assert np.all(np.abs(eta) < 0.8)  # the residual −5 rad/s² settles at e₉ = −0.5
    assert held[-1] and sum(held) > 0.8 * len(held)
    N_true[1] = 0.0
    for _ in range(int(2.0 / dt)):
        before = ctl.N_hat[1]
        e10 = eta_dot[1] + 3.0 * eta[1]
        tau = ctl.step(dt, eta, eta_dot, np.zeros(3), np.zeros(3), np.zeros(3))
        if before == -20.0 and e10 > 0.0:  # the rate γ_N·e₁₀ points inside
            assert ctl.N_hat[1] > -20.0 and not flagged(ctl.degradations(JOINTS), "N̂")
            break
        eta_dot = eta_dot + dt * (N_true + tau / inertia)
        eta = eta + dt * eta_dot
    else:
        pytest.fail("N̂ never left its bound")


def test_inertia_estimate_on_its_bounds_is_one_line_per_joint_and_one_for_the_off_diagonal():
    cfg = ArmControlConfig(inertia_diag_bounds_kgm2=(0.002, 0.2), offdiag_bound=0.3)
    ctl = ArmController(cfg)
    ctl.I_eta_hat = np.array([[0.2, 0.0006, 0.0], [-0.0006, 0.05, 0.0], [0.0, 0.0, 0.002]])
    flags = ctl.degradations()
    assert "Î_η of joint 1 at its upper bound (0.2 kg·m²)" in flags
    assert "Î_η of joint 3 at its lower bound (0.002 kg·m²)" in flags
    assert not flagged(flags, "Î_η of joint 2")
    assert "Î_η off-diagonal at its bound (2 of 6 entries at ±0.0006 kg·m²)" in flags


def test_nothing_is_reported_before_the_first_step():
    assert NsbGenerator(NsbConfig(), RIG).degradations() == ()
    assert UavPositionController(UavControlConfig(), G).degradations() == ()
    assert ArmController(ArmControlConfig()).degradations() == ()
