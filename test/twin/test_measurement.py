"""What the lockstep controllers see: MOCAP noise (statistics, seeded), a pure delay, a bias."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.mocap_filter import MocapFilterConfig, MocapFrameConfig
from aerial_manip_ros.core.rotations import R_to_euler_zxy, euler_zxy_to_R, quat_to_R
from aerial_manip_ros.twin import runner
from aerial_manip_ros.twin.measurement import (
    LockstepSensors,
    MeasurementConfig,
    measure,
    rotation_of,
)
from aerial_manip_ros.twin.plant import PlantState
from aerial_manip_ros.twin.scenario import load_scenario, scenario_from_dict

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"
DT = 0.001


def state_at(t_s: float) -> PlantState:
    """A moving, tilted state, different at every t."""
    return PlantState(
        t_s=t_s, p_W_B=np.array([0.1 + t_s, -0.2 * t_s, 1.0 + 0.3 * t_s]),
        quat_W_B_wxyz=np.array([np.cos(0.1 + t_s), np.sin(0.1 + t_s), 0.2, 0.1])
        / np.linalg.norm([np.cos(0.1 + t_s), np.sin(0.1 + t_s), 0.2, 0.1]),
        v_W_B=np.array([1.0, -0.2, 0.3 + t_s]), omega_B=np.array([0.1, -0.3 * t_s, 0.2]),
        eta_rad=np.array([t_s, 0.5, 1.0]), eta_dot_rad_s=np.array([1.0, 0.0, -t_s]),
        p_W_E=np.zeros(3))


def test_all_zero_is_the_true_state():
    sensors = LockstepSensors(MeasurementConfig(), DT)
    state = state_at(0.3)
    sensors.capture(7, state)
    seen, truth = sensors.deliver(7, state), measure(state)
    for key in ("q", "v_W_B", "euler_rate", "eta_dot"):
        np.testing.assert_array_equal(getattr(seen, key), getattr(truth, key))
    estimate = sensors.attitude(state)
    np.testing.assert_array_equal(estimate.euler_zxy_rad, truth.q[3:6])
    np.testing.assert_array_equal(estimate.quat_W_B_wxyz, state.quat_W_B_wxyz)


def test_latency_delivers_the_pose_captured_latency_s_earlier_with_fresh_joints():
    sensors = LockstepSensors(MeasurementConfig(latency_s=0.03), DT)
    assert sensors.delay_steps == 30
    for k in range(0, 100, 8):  # a MOCAP tick every 8 steps
        sensors.capture(k, state_at(k * DT))
    encoders = state_at(0.5)
    assert sensors.next_delivery() == 30
    assert sensors.deliver(29, encoders) is None
    seen = sensors.deliver(30, encoders)
    truth = measure(state_at(0.0))
    np.testing.assert_array_equal(seen.q[:6], truth.q[:6])
    np.testing.assert_array_equal(seen.v_W_B, truth.v_W_B)
    np.testing.assert_array_equal(seen.q[6:], encoders.eta_rad)
    seen = sensors.deliver(61, encoders)  # 24 + 30 and 32 + 30 are due by then: the latest
    np.testing.assert_array_equal(seen.q[:6], measure(state_at(0.024)).q[:6])
    assert sensors.next_delivery() == 62


def test_noise_is_white_with_the_configured_sigma_and_reproducible():
    config = MeasurementConfig(noise_position_m=0.003, noise_attitude_rad=0.01, seed=4)
    state = state_at(0.2)
    truth = measure(state)
    R_true = quat_to_R(state.quat_W_B_wxyz)

    def errors(sensors):
        dp, dth = [], []
        for k in range(4000):
            sensors.capture(k, state)
            seen = sensors.deliver(k, state)
            dp.append(seen.q[:3] - truth.q[:3])
            D = R_true.T @ euler_zxy_to_R(*seen.q[3:6])  # the body rotation of the noise
            dth.append(0.5 * np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]]))
        return np.array(dp), np.array(dth)

    dp, dth = errors(LockstepSensors(config, DT))
    n = len(dp)
    np.testing.assert_allclose(dp.std(axis=0), 0.003, rtol=0.05)
    np.testing.assert_allclose(dth.std(axis=0), 0.01, rtol=0.05)
    assert np.all(np.abs(dp.mean(axis=0)) < 4 * 0.003 / np.sqrt(n))
    assert abs(np.corrcoef(dp[1:, 0], dp[:-1, 0])[0, 1]) < 4 / np.sqrt(n)  # white
    np.testing.assert_array_equal(errors(LockstepSensors(config, DT))[0], dp)


def test_rotation_of_is_the_exponential_map():
    rotvec = np.array([0.3, -0.2, 0.5])
    R = rotation_of(rotvec)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ rotvec, rotvec, atol=1e-12)  # the axis is fixed
    assert np.arccos((np.trace(R) - 1) / 2) == pytest.approx(np.linalg.norm(rotvec))


def test_the_attitude_estimate_carries_the_roll_pitch_bias():
    sensors = LockstepSensors(MeasurementConfig(attitude_bias_rad=(0.02, -0.03)), DT)
    state = state_at(0.1)
    truth = measure(state)
    estimate = sensors.attitude(state)
    np.testing.assert_allclose(estimate.euler_zxy_rad - truth.q[3:6], [0.02, -0.03, 0.0],
                               atol=1e-15)
    np.testing.assert_allclose(R_to_euler_zxy(quat_to_R(estimate.quat_W_B_wxyz)),
                               estimate.euler_zxy_rad, atol=1e-12)
    np.testing.assert_array_equal(estimate.euler_rate_rad_s, truth.euler_rate)
    sensors.capture(0, state)  # MOCAP has no bias
    np.testing.assert_array_equal(sensors.deliver(0, state).q, truth.q)


@pytest.mark.twin
def test_the_runner_feeds_the_loops_each_sample_latency_s_after_its_capture(monkeypatch):
    captured, delivered = {}, []

    class Spied(LockstepSensors):
        def capture(self, k, state):
            captured[k] = state.p_W_B
            super().capture(k, state)

        def deliver(self, k, encoders):
            seen = super().deliver(k, encoders)
            delivered.append((k, seen.q[:3]))
            return seen

    monkeypatch.setattr(runner, "LockstepSensors", Spied)
    case = load_scenario(SCENARIOS / "example2_oa.yaml").cases[0]
    config = type(case.config)(**{**vars(case.config),
                                  "measurement": MeasurementConfig(latency_s=0.013)})
    runner.run_case(type(case)(case.name, case.label, config), duration_s=0.5)
    # every sample reaches the loops 13 steps after its capture, none is lost or early
    assert [k for k, _ in delivered] == [k + 13 for k in sorted(captured) if k + 13 < 500]
    for k, p in delivered:
        np.testing.assert_array_equal(p, captured[k - 13])


def test_the_mocap_filter_turns_noisy_poses_into_the_velocity():
    """A constant-velocity flight sampled at 120 Hz with 1 mm noise: the filter's velocity is
    the true one on average over the last second, its pose within the noise."""
    config = MeasurementConfig(noise_position_m=0.001, seed=2,
                               filter=MocapFilterConfig(transform=MocapFrameConfig(frame="enu")))
    sensors = LockstepSensors(config, DT)
    v_W_B = np.array([0.4, -0.2, 0.1])
    quat = np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)])
    velocities = []
    for i in range(360):  # 3 s
        k = round(i * 1000 / 120)
        t = k * DT
        state = PlantState(t, np.array([0.0, 0.0, 1.0]) + v_W_B * t, quat, v_W_B, np.zeros(3),
                           np.zeros(3), np.zeros(3), np.zeros(3))
        sensors.capture(k, state)
        seen = sensors.deliver(k, state)
        velocities.append(seen.v_W_B)
    np.testing.assert_allclose(np.mean(velocities[-120:], axis=0), v_W_B, atol=0.03)
    np.testing.assert_allclose(seen.q[:3], state.p_W_B, atol=0.003)
    np.testing.assert_allclose(seen.q[3:6], [0.0, 0.0, 0.4], atol=0.01)
    assert np.abs(seen.euler_rate).max() < 0.05


def test_a_filter_in_another_frame_is_refused_with_the_key_named():
    data = yaml.safe_load((SCENARIOS / "example2_oa.yaml").read_text())
    data["measurement"] = {"filter": {"transform": {"frame": "motive_y_up"}}}
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data)
    assert err.value.key == "measurement.filter.transform"
    data["measurement"] = {"filter": {"transform": {"frame": "enu"}}}
    (case, *_) = scenario_from_dict(data).cases
    assert case.config.measurement.filter.transform.frame == "enu"
