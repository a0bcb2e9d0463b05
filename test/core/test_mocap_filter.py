"""The MOCAP state estimator: frames, Kalman filters, gates, rejections, timing, covariances."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.mocap_filter import (
    INIT_CLOCK_STEP,
    INIT_FIRST,
    INIT_GAP,
    INIT_REASONS,
    INIT_TIME_BASE,
    INIT_UNFROZEN,
    REASON_ATTITUDE_JUMP,
    REASON_BACKWARDS,
    REASON_DUPLICATE,
    REASON_FROZEN,
    REASON_MALFORMED,
    REASON_NON_FINITE,
    REASON_POSITION_JUMP,
    REASON_ZERO_QUATERNION,
    REJECT_REASONS,
    MocapEstimate,
    MocapFilter,
    MocapFilterConfig,
    MocapFrameConfig,
    MocapFrameTransform,
    quat_exp,
    quat_log,
)
from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.rotations import (
    quat_multiply,
    quat_ned_frd_to_enu_flu,
    quat_to_R,
    rot_x,
    rot_z,
    vec_enu_to_ned,
)

RATE_HZ = 120.0
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _enu(**kwargs: float) -> MocapFilterConfig:
    """A filter config whose MOCAP frame is already W (so the test speaks W directly)."""
    return MocapFilterConfig(transform=MocapFrameConfig(frame="enu"), **kwargs)


def _stamps(rng: np.random.Generator, n: int, t0: float = 10.0) -> np.ndarray:
    """n stamps at 120 Hz with ±30 % jitter on every interval, s."""
    return t0 + np.cumsum(rng.uniform(0.7, 1.3, n) / RATE_HZ)


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _angle_between(q_a: np.ndarray, q_b: np.ndarray) -> float:
    return float(np.linalg.norm(quat_log(quat_multiply(_conj(q_a), q_b))))


def _random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _warm(f: MocapFilter, n: int = 30, v: np.ndarray | None = None) -> float:
    """Feed n noise-free samples of a body moving at v (m/s) with identity attitude; the last
    stamp (s)."""
    v = np.zeros(3) if v is None else v
    t = 0.0
    for k in range(n):
        t = 1.0 + k / RATE_HZ
        assert f.update(t, v * t, IDENTITY).accepted
    return t


def _same_estimate(a: MocapEstimate, b: MocapEstimate) -> None:
    assert a.stamp_s == b.stamp_s
    for name in ("p_W_B", "v_W_B", "quat_W_B_wxyz", "omega_B", "pose_covariance",
                 "twist_covariance"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# --- helpers -------------------------------------------------------------------------------

def test_quat_exp_and_log_are_inverse_and_sign_blind():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rotvec = rng.normal(size=3)
        rotvec *= rng.uniform(0.0, 3.1) / np.linalg.norm(rotvec)
        q = quat_exp(rotvec)
        np.testing.assert_allclose(quat_log(q), rotvec, atol=1e-12)
        np.testing.assert_allclose(quat_log(-q), rotvec, atol=1e-12)
        angle = np.linalg.norm(rotvec)
        np.testing.assert_allclose(quat_to_R(q), _axis_angle_R(rotvec / angle, angle), atol=1e-12)
    np.testing.assert_allclose(quat_log(quat_exp(np.array([1e-10, 0.0, -2e-10]))),
                               [1e-10, 0.0, -2e-10], atol=1e-20)


def _axis_angle_R(axis: np.ndarray, angle: float) -> np.ndarray:
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.identity(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


# --- frames --------------------------------------------------------------------------------

def test_motive_y_up_level_vehicle_facing_motive_x_is_identity_attitude():
    tf = MocapFrameTransform(MocapFrameConfig(frame="motive_y_up"))
    p_W, q_W = tf.apply(np.array([1.0, 2.0, 3.0]), IDENTITY)  # (x, y up, z) in Motive
    np.testing.assert_allclose(p_W, [1.0, -3.0, 2.0], atol=1e-15)  # (x_M, −z_M, y_M)
    np.testing.assert_allclose(quat_to_R(q_W), np.identity(3), atol=1e-15)


@pytest.mark.parametrize("yaw", [0.3, -1.2, 2.5])
def test_motive_y_up_heading_about_up_axis_is_yaw_in_enu(yaw):
    tf = MocapFrameTransform(MocapFrameConfig(frame="motive_y_up"))
    q_M = np.array([math.cos(yaw / 2), 0.0, math.sin(yaw / 2), 0.0])  # about Motive +y (up)
    _, q_W = tf.apply(np.zeros(3), q_M)
    np.testing.assert_allclose(quat_to_R(q_W), rot_z(yaw), atol=1e-14)
    # the nose (Motive body +x) points along (cos ψ, sin ψ, 0) in W
    np.testing.assert_allclose(quat_to_R(q_W)[:, 0], [math.cos(yaw), math.sin(yaw), 0.0],
                               atol=1e-14)


def test_motive_y_up_general_attitude_is_the_change_of_basis_on_both_sides():
    rng = np.random.default_rng(1)
    C = rot_x(math.pi / 2)
    tf = MocapFrameTransform(MocapFrameConfig(frame="motive_y_up"))
    for _ in range(20):
        q_M = _random_quat(rng)
        _, q_W = tf.apply(np.zeros(3), q_M)
        np.testing.assert_allclose(quat_to_R(q_W), C @ quat_to_R(q_M) @ C.T, atol=1e-13)
        # the body's up axis is the rigid body's +y, its left axis the rigid body's −z
        R_M = quat_to_R(q_M)
        np.testing.assert_allclose(quat_to_R(q_W)[:, 2], C @ R_M[:, 1], atol=1e-13)
        np.testing.assert_allclose(quat_to_R(q_W)[:, 1], -C @ R_M[:, 2], atol=1e-13)


def test_motive_z_up_and_enu_are_identity_transforms():
    rng = np.random.default_rng(2)
    p, q = rng.normal(size=3), _random_quat(rng)
    for frame in ("enu", "motive_z_up"):
        p_W, q_W = MocapFrameTransform(MocapFrameConfig(frame=frame)).apply(p, q)
        np.testing.assert_allclose(p_W, p, atol=1e-15)
        np.testing.assert_allclose(quat_to_R(q_W), quat_to_R(q), atol=1e-15)


def test_ned_frd_matches_the_px4_conversion():
    rng = np.random.default_rng(3)
    tf = MocapFrameTransform(MocapFrameConfig(frame="ned"))
    for _ in range(10):
        p, q = rng.normal(size=3), _random_quat(rng)
        p_W, q_W = tf.apply(p, q)
        np.testing.assert_allclose(p_W, vec_enu_to_ned(p), atol=1e-15)
        np.testing.assert_allclose(quat_to_R(q_W), quat_to_R(quat_ned_frd_to_enu_flu(q)),
                                   atol=1e-14)
    _, q_W = tf.apply(np.zeros(3), IDENTITY)  # level, nose north → yaw +π/2 in ENU
    np.testing.assert_allclose(quat_to_R(q_W), rot_z(math.pi / 2), atol=1e-15)


def test_yaw_offset_and_offset_are_applied_after_the_change_of_axes():
    yaw, offset = 0.7, (1.0, -2.0, 0.5)
    tf = MocapFrameTransform(MocapFrameConfig(frame="motive_y_up", yaw_offset_rad=yaw,
                                              offset_m=offset))
    p_W, q_W = tf.apply(np.array([1.0, 2.0, 3.0]), IDENTITY)
    np.testing.assert_allclose(p_W, rot_z(yaw) @ [1.0, -3.0, 2.0] + np.array(offset), atol=1e-14)
    np.testing.assert_allclose(quat_to_R(q_W), rot_z(yaw), atol=1e-14)


def test_filter_outputs_in_world_frame():
    f = MocapFilter(MocapFilterConfig(transform=MocapFrameConfig(frame="motive_y_up")))
    for k in range(60):  # moving along Motive +z at 0.3 m/s, 1 m up (Motive y)
        t = k / RATE_HZ
        assert f.update(t, np.array([0.0, 1.0, 0.3 * t]), IDENTITY).accepted
    est = f.estimate()
    np.testing.assert_allclose(est.p_W_B, [0.0, -0.3 * t, 1.0], atol=1e-9)
    np.testing.assert_allclose(est.v_W_B, [0.0, -0.3, 0.0], atol=1e-3)
    np.testing.assert_allclose(quat_to_R(est.quat_W_B_wxyz), np.identity(3), atol=1e-12)


# --- convergence ---------------------------------------------------------------------------

def test_constant_velocity_with_irregular_stamps_converges():
    rng = np.random.default_rng(10)
    cfg = _enu()
    f = MocapFilter(cfg)
    p0, v = np.array([0.5, -1.0, 1.2]), np.array([0.8, -0.4, 0.2])
    stamps = _stamps(rng, 360)
    v_est = []
    for t in stamps:
        z = p0 + v * (t - stamps[0]) + cfg.position_std_m * rng.normal(size=3)
        assert f.update(t, z, IDENTITY).accepted
        v_est.append(f.estimate().v_W_B)
    est = f.estimate()
    std_v = math.sqrt(est.twist_covariance[0, 0])
    assert np.all(np.abs(est.v_W_B - v) < 4.0 * std_v)
    np.testing.assert_allclose(np.mean(v_est[-120:], axis=0), v, atol=0.03)  # last second
    np.testing.assert_allclose(est.p_W_B, p0 + v * (stamps[-1] - stamps[0]), atol=0.004)
    assert est.stamp_s == stamps[-1]


def test_constant_body_rate_is_estimated():
    rng = np.random.default_rng(11)
    sigma = 0.002
    f = MocapFilter(_enu(attitude_std_rad=sigma))
    q0, omega_B = _random_quat(rng), np.array([0.4, -0.7, 1.5])
    stamps = _stamps(rng, 360)
    w_est = []
    for t in stamps:
        q_true = quat_multiply(q0, quat_exp(omega_B * (t - stamps[0])))
        z = quat_multiply(q_true, quat_exp(sigma * rng.normal(size=3)))
        assert f.update(t, np.zeros(3), z).accepted
        w_est.append(f.estimate().omega_B)
    est = f.estimate()
    np.testing.assert_allclose(np.mean(w_est[-120:], axis=0), omega_B, atol=0.1)
    assert _angle_between(est.quat_W_B_wxyz, q_true) < 3.0 * sigma
    assert np.all(np.abs(est.omega_B - omega_B) < 4.0 * np.sqrt(np.diag(est.twist_covariance)[3:]))


def test_noise_free_rotation_tracks_exactly_after_convergence():
    f = MocapFilter(_enu())
    omega_B = np.array([2.0, 0.0, -3.0])  # fast, to exercise the rotating error frame
    for k in range(240):
        t = k / RATE_HZ
        assert f.update(t, np.zeros(3), quat_exp(omega_B * t)).accepted
    np.testing.assert_allclose(f.estimate().omega_B, omega_B, atol=1e-3)


def test_sign_flipped_quaternions_do_not_spike_omega():
    rng = np.random.default_rng(12)
    q0, omega_B = _random_quat(rng), np.array([0.3, 0.2, -0.8])
    stamps = _stamps(rng, 240)
    plain, flipped = MocapFilter(_enu()), MocapFilter(_enu())
    for k, t in enumerate(stamps):
        q = quat_multiply(q0, quat_exp(omega_B * (t - stamps[0])))
        q = q if q[0] >= 0 else -q  # a source that canonicalizes w ≥ 0 flips when w crosses 0
        assert plain.update(t, np.zeros(3), q).accepted
        u = flipped.update(t, np.zeros(3), -q if k % 2 else q)
        assert u.accepted and (u.reinitialized or u.innovation_rad < 0.05)
        a, b = plain.estimate(), flipped.estimate()
        np.testing.assert_allclose(b.omega_B, a.omega_B, atol=1e-9)
        assert _angle_between(a.quat_W_B_wxyz, b.quat_W_B_wxyz) < 1e-9
        if k > 60:
            assert np.linalg.norm(b.omega_B - omega_B) < 0.05


# --- rejections ----------------------------------------------------------------------------

@pytest.mark.parametrize(("p", "q", "reason"), [
    ((math.nan, 0.0, 0.0), IDENTITY, REASON_NON_FINITE),
    ((0.0, math.inf, 0.0), IDENTITY, REASON_NON_FINITE),
    ((0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), REASON_NON_FINITE),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), REASON_ZERO_QUATERNION),
    ((0.0, 0.0, 0.0), (1e-9, 0.0, 0.0, 0.0), REASON_ZERO_QUATERNION),
    ((0.0, 0.0), IDENTITY, REASON_MALFORMED),
    ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), REASON_MALFORMED),
    (("a", 0.0, 0.0), IDENTITY, REASON_MALFORMED),
])
def test_invalid_samples_are_rejected_with_reason_and_state_unchanged(p, q, reason):
    f = MocapFilter(_enu())
    t = _warm(f, v=np.array([0.2, 0.0, 0.0]))
    before, counts = f.estimate(), f.counters()
    u = f.update(t + 1.0 / RATE_HZ, p, q)
    assert (u.accepted, u.reason) == (False, reason)
    _same_estimate(f.estimate(), before)
    assert f.rejected[reason] == 1 and f.accepted == counts["accepted"]
    assert f.update(t + 1.0 / RATE_HZ, np.array([0.2 * t + 0.2 / RATE_HZ, 0, 0]),
                    IDENTITY).accepted  # and the stream goes on


def test_non_finite_stamp_and_first_sample_rejected():
    f = MocapFilter(_enu())
    assert f.update(math.nan, np.zeros(3), IDENTITY).reason == REASON_NON_FINITE
    assert f.update(0.0, np.zeros(3), np.zeros(4)).reason == REASON_ZERO_QUATERNION
    assert f.estimate() is None and f.predict(1.0) is None and not f.initialized
    assert f.update(0.0, np.zeros(3), 2.0 * IDENTITY).accepted  # normalized, not rejected
    np.testing.assert_allclose(f.estimate().quat_W_B_wxyz, IDENTITY)


def test_stamp_backwards_and_duplicate_are_rejected():
    f = MocapFilter(_enu())
    t = _warm(f)
    before = f.estimate()
    u = f.update(t - 0.001, np.zeros(3), IDENTITY)
    assert (u.accepted, u.reason) == (False, REASON_BACKWARDS)
    u = f.update(t, np.zeros(3), IDENTITY)
    assert (u.accepted, u.reason) == (False, REASON_DUPLICATE)
    u = f.update(t - 10.0, np.zeros(3), IDENTITY)  # far in the past: no re-initialization
    assert u.reason == REASON_BACKWARDS
    _same_estimate(f.estimate(), before)
    assert f.rejected[REASON_BACKWARDS] == 2 and f.rejected[REASON_DUPLICATE] == 1


def test_position_jump_is_rejected_by_the_gate():
    f = MocapFilter(_enu())
    t = _warm(f)
    before = f.estimate()
    u = f.update(t + 1.0 / RATE_HZ, np.array([0.5, 0.0, 0.0]), IDENTITY)
    assert (u.accepted, u.reason) == (False, REASON_POSITION_JUMP)
    assert u.innovation_m == pytest.approx(0.5, abs=1e-6)
    _same_estimate(f.estimate(), before)
    u = f.update(t + 2.0 / RATE_HZ, np.array([0.01, 0.0, 0.0]), IDENTITY)  # within the gate
    assert u.accepted and u.innovation_m == pytest.approx(0.01, abs=1e-6)


def test_attitude_jump_is_rejected_by_the_gate():
    f = MocapFilter(_enu())
    t = _warm(f)
    before = f.estimate()
    u = f.update(t + 1.0 / RATE_HZ, np.zeros(3), quat_exp(np.array([0.0, 0.0, 0.8])))
    assert (u.accepted, u.reason) == (False, REASON_ATTITUDE_JUMP)
    assert u.innovation_rad == pytest.approx(0.8, abs=1e-9)
    _same_estimate(f.estimate(), before)
    # a 180° flip of the quaternion's sign is no jump at all
    assert f.update(t + 2.0 / RATE_HZ, np.zeros(3), -IDENTITY).accepted


def test_gap_longer_than_max_dt_reinitializes_even_far_away():
    cfg = _enu()
    f = MocapFilter(cfg)
    t = _warm(f, v=np.array([0.5, 0.0, 0.0]))
    assert f.initializations == 1
    far, q_far = np.array([5.0, 3.0, 1.0]), quat_exp(np.array([0.0, 0.0, 2.0]))
    assert f.update(t + 0.9 * cfg.max_dt_s, far, q_far).reason == REASON_POSITION_JUMP
    u = f.update(t + 1.1 * cfg.max_dt_s, far, q_far)
    assert u.accepted and u.reinitialized and f.initializations == 2
    est = f.estimate()
    np.testing.assert_allclose(est.p_W_B, far)
    np.testing.assert_allclose(est.v_W_B, 0.0)
    np.testing.assert_allclose(est.omega_B, 0.0)
    assert _angle_between(est.quat_W_B_wxyz, q_far) < 1e-12
    assert est.twist_covariance[0, 0] == pytest.approx(cfg.init_speed_std_m_s ** 2)


def test_after_a_dropout_the_attitude_gate_widens_with_the_prediction():
    """A body that turned at 2 rad/s stops during a 0.3 s dropout: the prediction, carried on
    by the estimated rate, is 0.6 rad off — past gate_rad — but well inside the spread the
    model gives a 0.3 s prediction: the pose is taken (not rejected until max_dt_s). The same
    0.6 rad at the next sample of an uninterrupted stream is still a jump."""
    omega = np.array([0.0, 0.0, 2.0])

    def turning(f: MocapFilter) -> float:
        t = 0.0
        for k in range(120):
            t = 1.0 + k / RATE_HZ
            assert f.update(t, np.zeros(3), quat_exp(omega * (t - 1.0))).accepted
        return t

    f = MocapFilter(_enu(frozen_after_s=0.0))  # noise-free poses
    t = turning(f)
    stopped = quat_exp(omega * (t - 1.0))  # where it stopped, seen again 0.3 s later
    u = f.update(t + 0.3, np.zeros(3), stopped)
    assert u.accepted and u.reinitialized is None
    assert u.innovation_rad == pytest.approx(0.6, abs=0.02) and u.innovation_rad > 0.5
    f = MocapFilter(_enu(frozen_after_s=0.0))  # noise-free poses
    t = turning(f)
    u = f.update(t + 1.0 / RATE_HZ, np.zeros(3), quat_exp(omega * (t - 1.0) - 0.6 * omega / 2))
    assert (u.accepted, u.reason) == (False, REASON_ATTITUDE_JUMP)


def test_a_real_jump_is_rejected_until_max_dt_then_accepted():
    """If the body really moved (e.g. the MOCAP re-identified it), the filter recovers."""
    rng = np.random.default_rng(15)
    cfg = _enu()
    f = MocapFilter(cfg)
    t = _warm(f)
    jumped = np.array([0.0, 0.0, 0.6])  # with the MOCAP's noise: a real pose, not a frozen one
    results = [f.update(t + k / RATE_HZ, jumped + cfg.position_std_m * rng.normal(size=3),
                        IDENTITY) for k in range(1, 80)]
    assert {u.reason for u in results if not u.accepted} == {REASON_POSITION_JUMP}
    accepted = [k for k, u in enumerate(results, start=1) if u.accepted]
    assert accepted[0] == math.floor(cfg.max_dt_s * RATE_HZ) + 1  # first sample past max_dt_s
    assert results[accepted[0] - 1].reinitialized == INIT_GAP
    assert all(u.accepted for u in results[accepted[0] - 1:])
    np.testing.assert_allclose(f.estimate().p_W_B, jumped, atol=4.0 * cfg.position_std_m)


def test_counters_cover_every_reason():
    f = MocapFilter(_enu())
    t = _warm(f, n=5)
    f.update(t, np.zeros(3), IDENTITY)
    c = f.counters()
    assert c["accepted"] == 5 and c["initializations"] == 1
    assert c[f"rejected: {REASON_DUPLICATE}"] == 1
    assert {f"rejected: {r}" for r in REJECT_REASONS} <= set(c)
    assert {f"initialized: {r}" for r in INIT_REASONS} <= set(c)
    assert c[f"initialized: {INIT_FIRST}"] == 1
    f.reset()
    assert not f.initialized and f.counters()["accepted"] == 5


# --- MOCAP faults: gaps, frozen streams, stamps going back --------------------------------

V_BODY = np.array([0.5, 0.0, 0.0])  # m/s, along x_W


def _assert_velocity(est: MocapEstimate, v: np.ndarray) -> None:
    """The estimate's velocity within 4 of its reported σ of ``v``, per axis."""
    std = np.sqrt(np.diag(est.twist_covariance)[:3])
    assert np.all(np.abs(est.v_W_B - v) < 4.0 * std), (est.v_W_B, std)


def _moving(f: MocapFilter, rng: np.random.Generator, t0: float, t1: float, *,
            offset_s: float = 0.0, v: np.ndarray = V_BODY) -> list[tuple[float, object]]:
    """Feed the samples of a body moving at ``v`` with the MOCAP's noise, captured at 120 Hz
    from ``t0`` to ``t1`` (s) and stamped ``offset_s`` early; [(capture time, update)]."""
    out = []
    for k in range(round((t1 - t0) * RATE_HZ)):
        t = t0 + k / RATE_HZ
        z = v * t + f.config.position_std_m * rng.normal(size=3)
        out.append((t, f.update(t - offset_s, z, IDENTITY)))
    return out


@pytest.mark.parametrize("gap_s", [0.2, 1.0, 5.0])
def test_after_a_dropout_the_velocity_is_not_differenced_across_the_gap(gap_s):
    """Shorter than max_dt_s: predicted across and fused; longer: re-initialized at rest with
    the init σ; either way no velocity larger than the body's."""
    rng = np.random.default_rng(20)
    cfg = _enu()
    f = MocapFilter(cfg)
    _moving(f, rng, 0.0, 1.0)
    after = _moving(f, rng, 1.0 + gap_s, 2.0 + gap_s)
    (t_first, first), *_ = after
    assert first.accepted
    est = f.estimate()
    if gap_s <= cfg.max_dt_s:
        assert first.reinitialized is None
    else:
        assert first.reinitialized == INIT_GAP
    f2 = MocapFilter(cfg)  # the first estimate after the gap, replayed
    _moving(f2, np.random.default_rng(20), 0.0, 1.0)
    assert f2.update(t_first, V_BODY * t_first, IDENTITY).accepted
    first_est = f2.estimate()
    if gap_s > cfg.max_dt_s:
        np.testing.assert_array_equal(first_est.v_W_B, 0.0)
        assert first_est.twist_covariance[0, 0] == cfg.init_speed_std_m_s ** 2
    else:
        _assert_velocity(first_est, V_BODY)
    _assert_velocity(est, V_BODY)  # a second later: converged


def test_a_frozen_pose_is_rejected_after_frozen_after_s_and_the_next_new_one_reinitializes():
    rng = np.random.default_rng(21)
    cfg = _enu()
    f = MocapFilter(cfg)
    _moving(f, rng, 0.0, 1.0)
    p_frozen = V_BODY * 1.0 + 0.001 * rng.normal(size=3)
    q_frozen = quat_exp(0.01 * rng.normal(size=3))
    results = [(1.0 + k / RATE_HZ, f.update(1.0 + k / RATE_HZ, p_frozen, q_frozen))
               for k in range(120)]  # 1 s of the same pose, new stamps
    accepted = [t for t, u in results if u.accepted]
    frozen = [t for t, u in results if u.reason == REASON_FROZEN]
    assert len(accepted) + len(frozen) == len(results)
    assert max(accepted) - 1.0 <= cfg.frozen_after_s < min(frozen) - 1.0
    assert min(frozen) - 1.0 == pytest.approx(cfg.frozen_after_s, abs=1.0 / RATE_HZ)
    assert f.frozen and f.frozen_for_s == pytest.approx(119 / RATE_HZ)
    assert f.last_stamp_s == max(accepted)  # frozen samples never reach the state
    assert f.rejected[REASON_FROZEN] == len(frozen)
    # frozen past max_dt_s: still rejected, never taken as a re-initialization
    assert f.update(2.5, p_frozen, q_frozen).reason == REASON_FROZEN
    u = f.update(2.5 + 1.0 / RATE_HZ, V_BODY * 2.5, IDENTITY)  # the MOCAP found it again
    assert u.reinitialized == INIT_GAP and not f.frozen and f.frozen_for_s == 0.0


def test_the_end_of_a_short_freeze_reinitializes_rather_than_trusting_its_velocity():
    rng = np.random.default_rng(22)
    cfg = _enu()
    f = MocapFilter(cfg)
    _moving(f, rng, 0.0, 1.0)
    p_frozen = V_BODY * 1.0
    for k in range(int(0.35 * RATE_HZ)):  # frozen 0.35 s: past frozen_after_s, under max_dt_s
        f.update(1.0 + k / RATE_HZ, p_frozen, IDENTITY)
    assert f.frozen
    u = f.update(1.35, V_BODY * 1.35, IDENTITY)
    assert u.reinitialized == INIT_UNFROZEN and not f.frozen
    np.testing.assert_array_equal(f.estimate().v_W_B, 0.0)
    _moving(f, rng, 1.35 + 1.0 / RATE_HZ, 2.0)
    _assert_velocity(f.estimate(), V_BODY)


def test_frozen_needs_both_position_and_quaternion_repeated_and_zero_turns_it_off():
    f, off = MocapFilter(_enu()), MocapFilter(_enu(frozen_after_s=0.0))
    position_only = MocapFilter(_enu())
    for k in range(120):
        t = k / RATE_HZ
        assert off.update(t, np.zeros(3), IDENTITY).accepted
        assert position_only.update(t, np.zeros(3), quat_exp(np.array([0.0, 0.0, 1e-6 * k])))\
            .accepted  # a turning body at a fixed point
        assert f.update(t, np.array([1e-7 * k, 0.0, 0.0]), IDENTITY).accepted  # creeping
    assert not (f.frozen or off.frozen or position_only.frozen)
    assert off.rejected[REASON_FROZEN] == 0


def test_a_single_late_frame_is_rejected_and_the_stream_goes_on_unchanged():
    rng = np.random.default_rng(23)
    f = MocapFilter(_enu())
    _moving(f, rng, 0.0, 1.0)
    before = f.estimate()
    late = f.update(before.stamp_s - 2.0 / RATE_HZ, V_BODY * 0.98, IDENTITY)
    assert late.reason == REASON_BACKWARDS
    _same_estimate(f.estimate(), before)
    after = _moving(f, rng, 1.0, 1.2)
    assert all(u.accepted and u.reinitialized is None for _, u in after)
    _assert_velocity(f.estimate(), V_BODY)


@pytest.mark.parametrize("step_s", [0.05, 0.2, 0.4])
def test_a_clock_step_back_under_max_dt_reinitializes_when_the_stamps_catch_up(step_s):
    """Fused across the step, the overlap's stamps would give the body a speed of its own plus
    its displacement over one frame (9.9 m/s for 0.4 s at 0.5 m/s, measured without this rule):
    re-initialized instead, the velocity is never off by more than the body's own speed."""
    rng = np.random.default_rng(24)
    cfg = _enu()
    f = MocapFilter(cfg)
    _moving(f, rng, 0.0, 1.0)
    last = f.last_stamp_s
    after = _moving(f, rng, 1.0, 2.0, offset_s=step_s)
    rejected = [t for t, u in after if not u.accepted]
    assert {u.reason for _, u in after if not u.accepted} <= {REASON_BACKWARDS,
                                                                REASON_DUPLICATE}
    assert len(rejected) == pytest.approx(step_s * RATE_HZ, abs=1.5)
    (t_first, first), = [(t, u) for t, u in after if u.accepted][:1]
    assert first.reinitialized == INIT_CLOCK_STEP and t_first - step_s > last
    errors = [np.linalg.norm(v - V_BODY) for v in _velocities_across_a_step(cfg, step_s)]
    assert max(errors) <= np.linalg.norm(V_BODY) + 0.3
    _assert_velocity(f.estimate(), V_BODY)


def _velocities_across_a_step(cfg: MocapFilterConfig, step_s: float) -> list[np.ndarray]:
    """v_W_B after each accepted sample of a body at V_BODY whose stamps step back by
    ``step_s`` at 1 s."""
    f = MocapFilter(cfg)
    rng = np.random.default_rng(24)
    _moving(f, rng, 0.0, 1.0)
    out = []
    for k in range(120):
        t = 1.0 + k / RATE_HZ
        z = V_BODY * t + cfg.position_std_m * rng.normal(size=3)
        if f.update(t - step_s, z, IDENTITY).accepted:
            out.append(f.estimate().v_W_B)
    return out


def test_stamps_that_stay_far_back_start_a_new_time_base_after_max_dt_s():
    """A MOCAP server restarted: its stamps jump 100 s back and run on from there."""
    rng = np.random.default_rng(25)
    cfg = _enu()
    f = MocapFilter(cfg)
    _moving(f, rng, 0.0, 1.0)
    after = _moving(f, rng, 1.0, 2.0, offset_s=100.0)
    first = next(i for i, (_, u) in enumerate(after) if u.accepted)
    assert all(u.reason == REASON_BACKWARDS for _, u in after[:first])
    assert first == math.floor(cfg.max_dt_s * RATE_HZ) + 1  # the run spans > max_dt_s
    assert after[first][1].reinitialized == INIT_TIME_BASE
    assert all(u.accepted and u.reinitialized is None for _, u in after[first + 1:])
    est = f.estimate()
    assert est.stamp_s == pytest.approx(after[-1][0] - 100.0)
    _assert_velocity(est, V_BODY)
    assert f.initialized_by[INIT_TIME_BASE] == 1


def test_old_stamps_out_of_order_never_make_a_time_base():
    """Replayed old frames (not one clock running on) are rejected however long they come."""
    rng = np.random.default_rng(26)
    f = MocapFilter(_enu())
    _moving(f, rng, 0.0, 1.0)
    before = f.estimate()
    for k in range(240):  # 2 s of old stamps, going back and forth
        t = 0.5 - 0.3 * (k % 2) + 0.001 * k
        assert f.update(t, V_BODY * t, IDENTITY).reason == REASON_BACKWARDS
    _same_estimate(f.estimate(), before)
    assert f.initialized_by[INIT_TIME_BASE] == 0


def test_a_stamp_from_the_future_is_recovered_from_as_a_new_time_base():
    """One glitched stamp far ahead is taken as a gap; the real stamps, now all behind it,
    become the time base again after max_dt_s."""
    rng = np.random.default_rng(27)
    cfg = _enu()
    f = MocapFilter(cfg)
    _moving(f, rng, 0.0, 1.0)
    assert f.update(1000.0, V_BODY, IDENTITY).reinitialized == INIT_GAP
    after = _moving(f, rng, 1.0, 2.0)
    assert after[math.floor(cfg.max_dt_s * RATE_HZ) + 1][1].reinitialized == INIT_TIME_BASE
    assert f.estimate().stamp_s == pytest.approx(after[-1][0])
    _assert_velocity(f.estimate(), V_BODY)


# --- timing --------------------------------------------------------------------------------

def test_predict_extrapolates_linearly_and_grows_covariance():
    cfg = _enu()
    f = MocapFilter(cfg)
    v, omega_B = np.array([0.4, -0.2, 0.1]), np.array([0.0, 0.5, 1.0])
    for k in range(240):
        t = k / RATE_HZ
        assert f.update(t, v * t, quat_exp(omega_B * t)).accepted
    est = f.estimate()
    for dt in (0.0, 0.02, 0.05):
        pred = f.predict(t + dt)
        assert pred.stamp_s == pytest.approx(t + dt)
        np.testing.assert_allclose(pred.p_W_B, est.p_W_B + est.v_W_B * dt, atol=1e-12)
        np.testing.assert_allclose(pred.quat_W_B_wxyz, quat_multiply(
            est.quat_W_B_wxyz, quat_exp(est.omega_B * dt)), atol=1e-12)
        np.testing.assert_allclose(pred.p_W_B, v * (t + dt), atol=1e-4)
        np.testing.assert_array_equal(pred.v_W_B, est.v_W_B)
        assert np.all(np.diag(pred.pose_covariance) >= np.diag(est.pose_covariance))
        assert not pred.stale and pred.age_s == pytest.approx(dt)
    assert f.predict(t + 0.06).pose_covariance[0, 0] > f.predict(t + 0.05).pose_covariance[0, 0]
    far = f.predict(t + 5.0)  # not extrapolated beyond stale_after_s
    assert far.stale and far.stamp_s == pytest.approx(t + cfg.stale_after_s)
    np.testing.assert_allclose(far.p_W_B, est.p_W_B + est.v_W_B * cfg.stale_after_s)
    past = f.predict(t - 0.05)  # now before the last stamp: no extrapolation back
    np.testing.assert_allclose(past.p_W_B, est.p_W_B)
    assert past.age_s == pytest.approx(-0.05) and not past.stale


def test_estimate_age_and_stale_use_the_given_clock():
    cfg = _enu()
    f = MocapFilter(cfg)
    t = _warm(f)
    e = f.estimate()
    assert (e.age_s, e.stale) == (0.0, False)
    assert not f.estimate(t + 0.9 * cfg.stale_after_s).stale
    e = f.estimate(t + 1.1 * cfg.stale_after_s)
    assert e.stale and e.age_s == pytest.approx(1.1 * cfg.stale_after_s)
    assert f.estimate(t - 1.0).stale  # stamps from the future: the clocks disagree


def test_time_base_is_the_stamps():
    """The same positions stamped 10× closer together give 10× the velocity."""
    rng = np.random.default_rng(13)
    v = np.array([0.3, -0.1, 0.05])
    stamps = _stamps(rng, 240, t0=0.0)
    positions = [v * t for t in stamps]
    normal, fast = MocapFilter(_enu()), MocapFilter(_enu())
    for t, p in zip(stamps, positions, strict=True):
        assert normal.update(t, p, IDENTITY).accepted
        assert fast.update(t / 10.0, p, IDENTITY).accepted
    np.testing.assert_allclose(normal.estimate().v_W_B, v, atol=1e-4)
    np.testing.assert_allclose(fast.estimate().v_W_B, 10.0 * v, atol=1e-3)
    assert fast.estimate().stamp_s == pytest.approx(stamps[-1] / 10.0)


# --- covariance ----------------------------------------------------------------------------

def _simulate_cwna(cfg: MocapFilterConfig, rng: np.random.Generator, n: int,
                   matched: bool) -> dict[str, tuple[float, float]]:
    """Run the filter on a truth that follows its own model (white acceleration of the
    configured densities, ``matched``) or moves at constant velocity and body rate; per state,
    (empirical RMS error, RMS of the reported σ) after the first second."""
    f = MocapFilter(cfg)
    x = np.array([[0.0, 0.0, 1.0], [0.5, -0.3, 0.1]])
    q, w = _random_quat(rng), np.array([0.3, -0.5, 1.0])
    err = {"p": [], "v": [], "att": [], "omega": []}
    var = {"p": [], "v": [], "att": [], "omega": []}
    t = 0.0
    for k in range(n):
        dt = rng.uniform(0.7, 1.3) / RATE_HZ
        t += dt
        F = np.array([[1.0, dt], [0.0, 1.0]])
        if matched:
            Q1 = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
            L = np.linalg.cholesky(Q1)
            x = F @ x + cfg.accel_noise_m_s2_rtHz * L @ rng.normal(size=(2, 3))
            dw = cfg.angular_accel_noise_rad_s2_rtHz * L @ rng.normal(size=(2, 3))
            q, w = quat_multiply(q, quat_exp(w * dt + dw[0])), w + dw[1]
        else:
            x = F @ x
            q = quat_multiply(q, quat_exp(w * dt))
        z_p = x[0] + cfg.position_std_m * rng.normal(size=3)
        z_q = quat_multiply(q, quat_exp(cfg.attitude_std_rad * rng.normal(size=3)))
        assert f.update(t, z_p, z_q).accepted
        if k < RATE_HZ:
            continue
        e = f.estimate()
        d_pose, d_twist = np.diag(e.pose_covariance), np.diag(e.twist_covariance)
        R_W_B = quat_to_R(e.quat_W_B_wxyz)
        err["p"].append(e.p_W_B - x[0])
        err["v"].append(e.v_W_B - x[1])
        err["att"].append(R_W_B @ quat_log(quat_multiply(_conj(e.quat_W_B_wxyz), q)))  # in W
        err["omega"].append(e.omega_B - w)
        var["p"].append(d_pose[:3])
        var["v"].append(d_twist[:3])
        var["att"].append(d_pose[3:])
        var["omega"].append(d_twist[3:])
    return {k: (float(np.sqrt(np.mean(np.square(err[k])))), float(np.sqrt(np.mean(var[k]))))
            for k in err}


def test_covariance_is_honest_when_the_truth_follows_the_model():
    stats = _simulate_cwna(_enu(), np.random.default_rng(14), 1500, matched=True)
    for name, (rms, reported) in stats.items():
        assert 1.0 / 1.5 < reported / rms < 1.5, (name, rms, reported)
    rms_p, reported_p = stats["p"]
    assert 0.5e-3 < rms_p < 1e-3  # filtered below the 1 mm measurement noise


def test_covariance_is_conservative_at_constant_velocity():
    """With no acceleration at all the white-acceleration model overstates the velocity error
    (about 1.8× at the defaults); it never understates it."""
    stats = _simulate_cwna(_enu(), np.random.default_rng(15), 1500, matched=False)
    for name, (rms, reported) in stats.items():
        assert 1.0 / 1.5 < reported / rms < 2.5, (name, rms, reported)
        if name in ("v", "omega"):
            assert reported > rms


def test_pose_covariance_is_in_world_axes():
    """An attitude σ anisotropic in B shows up rotated in W (Odometry's fixed-axis rotations)."""
    f = MocapFilter(_enu())
    yaw = math.pi / 2
    q = quat_exp(np.array([0.0, 0.0, yaw]))
    assert f.update(0.0, np.zeros(3), q).accepted
    f._P_att[:3, :3] = np.diag([4.0, 1.0, 1.0]) * 1e-4  # σ² about body x only larger
    cov = f.estimate().pose_covariance
    np.testing.assert_allclose(cov[3:, 3:], np.diag([1.0, 4.0, 1.0]) * 1e-4, atol=1e-18)
    assert np.all(cov[:3, 3:] == 0.0) and np.all(cov[3:, :3] == 0.0)
    np.testing.assert_allclose(cov, cov.T)


def test_twist_in_body_rotates_velocity_and_its_covariance():
    f = MocapFilter(_enu())
    yaw = 0.6
    for k in range(120):
        t = k / RATE_HZ
        assert f.update(t, np.array([1.0, 0.0, 0.0]) * t, quat_exp(np.array([0, 0, yaw]))).accepted
    e = f.estimate()
    v_B, omega_B, cov = e.twist_in_body()
    np.testing.assert_allclose(v_B, rot_z(yaw).T @ e.v_W_B, atol=1e-12)
    np.testing.assert_allclose(v_B, [math.cos(yaw), -math.sin(yaw), 0.0], atol=1e-3)
    np.testing.assert_allclose(cov[:3, :3], e.twist_covariance[:3, :3], atol=1e-15)  # isotropic
    np.testing.assert_array_equal(omega_B, e.omega_B)


# --- configuration -------------------------------------------------------------------------

@pytest.mark.parametrize(("data", "key"), [
    ({"gate_m": -1}, "mocap.gate_m"),
    ({"gate_rad": 4.0}, "mocap.gate_rad"),
    ({"position_std_m": 0.0}, "mocap.position_std_m"),
    ({"stale_after_s": math.nan}, "mocap.stale_after_s"),
    ({"max_dt_s": "1"}, "mocap.max_dt_s"),
    ({"frozen_after_s": -0.1}, "mocap.frozen_after_s"),
    ({"gate_m": 0.004}, "mocap.gate_m"),  # closer than 5 σ of position_std_m
    ({"attitude_std_rad": 0.2}, "mocap.gate_rad"),  # gate 0.5 rad < 5·0.2 rad
    ({"transform": {"frame": "y_up"}}, "mocap.transform.frame"),
    ({"transform": {"offset_m": [0.0, 1.0]}}, "mocap.transform.offset_m"),
    ({"transform": {"yaw_offset_rad": 4.0}}, "mocap.transform.yaw_offset_rad"),
    ({"gate": 0.2}, "mocap.gate"),
])
def test_config_errors_name_the_key(data, key):
    with pytest.raises(ConfigError) as err:
        load(MocapFilterConfig, data, "mocap")
    assert err.value.key == key


def test_config_loads_from_yaml_mapping():
    cfg = load(MocapFilterConfig, {"transform": {"frame": "motive_z_up", "yaw_offset_rad": 0.1,
                                                 "offset_m": [0, 0, 0.05]},
                                   "gate_m": 0.3, "stale_after_s": 0.05}, "mocap")
    assert cfg.transform.frame == "motive_z_up" and cfg.transform.offset_m == (0.0, 0.0, 0.05)
    assert (cfg.gate_m, cfg.stale_after_s, cfg.max_dt_s) == (0.3, 0.05, 0.5)
    assert MocapFilterConfig().transform.frame == "motive_y_up"


# --- explicit state ---------------------------------------------------------------------------


def _eventful_samples(rng: np.random.Generator) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Samples of a moving, turning body with a frozen stretch, a late frame, a jump and a
    clock step back: every part of the filter's state is exercised."""
    out = []
    stamps = _stamps(rng, 200)
    for k, t in enumerate(stamps):
        p = np.array([0.3 * t, -0.1 * t, 1.0]) + rng.normal(0.0, 1e-3, 3)
        q = quat_exp(np.array([0.0, 0.1, 0.4 * t]) + rng.normal(0.0, 1e-3, 3))
        if 60 <= k < 100:  # frozen: the pose of sample 60 repeated with new stamps
            p, q = out[59][1] if k > 60 else p, out[59][2] if k > 60 else q
        if k == 120:
            p = p + 1.0  # a jump, rejected by the gate
        out.append((float(t), p, q))
    out.insert(140, (float(stamps[138]), out[138][1], out[138][2]))  # a late frame
    back = [(float(stamps[150] - 0.05 + k / RATE_HZ), out[150][1], out[150][2])
            for k in range(3)]  # the clock stepped back
    return out[:151] + back + out[151:]


def test_a_filter_restored_from_its_state_filters_as_the_original():
    cfg = _enu(frozen_after_s=0.1)
    samples = _eventful_samples(np.random.default_rng(90))
    for cut in (1, 70, 121, 152, 155):  # fresh, frozen, after a jump, in a clock step back
        original = MocapFilter(cfg)
        for s in samples[:cut]:
            original.update(*s)
        state = original.state()
        restored = MocapFilter(cfg).with_state(state)  # another instance, never fed
        assert restored.frozen == original.frozen
        for s in samples[cut:]:
            a, b = restored.update(*s), original.update(*s)
            assert (a.accepted, a.reason, a.reinitialized) == (b.accepted, b.reason,
                                                               b.reinitialized)
            _same_estimate(restored.estimate(), original.estimate())
            _same_estimate(restored.predict(s[0] + 0.004), original.predict(s[0] + 0.004))
        assert all(not getattr(state, f).flags.writeable
                   for f in ("p_W_B", "v_W_B", "P_pos", "quat_W_B_wxyz", "omega_B", "P_att"))
    counters = original.counters()  # the samples exercised what the state must carry
    assert all(counters[k] for k in (f"rejected: {REASON_FROZEN}", f"rejected: {REASON_BACKWARDS}",
                                     f"rejected: {REASON_POSITION_JUMP}",
                                     f"initialized: {INIT_CLOCK_STEP}",
                                     f"initialized: {INIT_UNFROZEN}")), counters


def test_with_state_leaves_the_original_and_its_counters():
    original = MocapFilter(_enu())
    t = _warm(original)
    counters = original.counters()
    est = original.estimate()
    copy = original.with_state(original.state())
    assert copy.update(t + 1.0 / RATE_HZ, np.array([0.01, 0.0, 0.0]), IDENTITY).accepted
    copy.update(t, np.zeros(3), IDENTITY)  # rejected: backwards
    assert original.counters() == counters
    _same_estimate(original.estimate(), est)
    assert copy.counters()["accepted"] == counters["accepted"] + 1


def test_a_state_with_another_mean_is_the_filter_started_there():
    f = MocapFilter(_enu())
    t = _warm(f)
    p, v = np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.0, -0.1])
    moved = f.with_state(dataclasses.replace(f.state(), p_W_B=p, v_W_B=v))
    est = moved.predict(t + 0.05)
    np.testing.assert_allclose(est.p_W_B, p + 0.05 * v, atol=1e-15)
    np.testing.assert_array_equal(est.pose_covariance, f.predict(t + 0.05).pose_covariance)
