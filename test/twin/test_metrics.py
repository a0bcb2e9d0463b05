"""Metrics of synthetic cases with closed-form answers, and the atomic JSON writer."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from aerial_manip_ros.twin.log import CaseLog, ObstacleLog
from aerial_manip_ros.twin.metrics import case_metrics, write_metrics

DT_S = 0.25  # exact in binary, so t_s >= takeoff_end_s splits the samples exactly
TAKEOFF_SAMPLES = 20
TAKEOFF_END_S = TAKEOFF_SAMPLES * DT_S


def make_log(name: str = "case", n: int = 120, n_joints: int = 3, **overrides: Any) -> CaseLog:
    """A case of ``n`` samples every DT_S with perfect tracking of a helix; ``overrides`` replace
    any CaseLog field. Take-off ends at sample TAKEOFF_SAMPLES."""
    t_s = np.arange(n) * DT_S
    p_W_Ed = np.column_stack([np.cos(0.2 * t_s), np.sin(0.2 * t_s), 1.0 + 0.01 * t_s])
    p_W_B = p_W_Ed + np.array([0.0, 0.0, 0.3])
    fields: dict[str, Any] = {
        "name": name,
        "t_s": t_s,
        "p_W_E": p_W_Ed.copy(),
        "p_W_Ed": p_W_Ed,
        "p_W_B": p_W_B,
        "p_W_Bd": p_W_B.copy(),
        "euler_zxy_rad": np.zeros((n, 3)),
        "eta_rad": np.zeros((n, n_joints)),
        "eta_d_rad": np.zeros((n, n_joints)),
        "thrust_N": np.full(n, 31.4),
        "tau_eta_Nm": np.zeros((n, n_joints)),
        "joint_limits_rad": np.full((n_joints, 2), np.nan),
        "takeoff_end_s": TAKEOFF_END_S,
    }
    fields.update(overrides)
    return CaseLog(**fields)


def _assert_plain_json(value: Any) -> None:
    """Fail unless ``value`` is built only from str, float, list, dict and None."""
    if isinstance(value, dict):
        for key, item in value.items():
            assert type(key) is str
            _assert_plain_json(item)
    elif isinstance(value, list):
        for item in value:
            _assert_plain_json(item)
    else:
        assert value is None or type(value) in (str, float), f"{value!r} is a {type(value)}"


def test_constant_ee_offset_gives_its_norm_as_rmse() -> None:
    base = make_log()
    log = make_log(p_W_E=base.p_W_Ed + np.array([0.018, 0.024, 0.0]))  # |offset| = 0.03 m
    m = case_metrics(log)
    assert m["ee_rmse_m"] == pytest.approx(0.03, rel=1e-12)
    assert m["ee_rmse_after_takeoff_m"] == pytest.approx(0.03, rel=1e-12)
    assert m["ee_max_error_m"] == pytest.approx(0.03, rel=1e-12)
    assert m["ee_rmse_axis_m"] == pytest.approx([0.018, 0.024, 0.0], abs=1e-12)
    assert m["uav_rmse_m"] == 0.0


def test_take_off_samples_count_only_in_the_whole_case_rmse() -> None:
    base = make_log()
    offset_z_m = np.where(np.arange(120) < TAKEOFF_SAMPLES, 0.1, 0.03)
    m = case_metrics(make_log(p_W_E=base.p_W_Ed + np.outer(offset_z_m, [0.0, 0.0, 1.0])))
    assert m["ee_rmse_m"] == pytest.approx(math.sqrt((20 * 0.1**2 + 100 * 0.03**2) / 120))
    assert m["ee_rmse_after_takeoff_m"] == pytest.approx(0.03)
    assert m["ee_max_error_m"] == pytest.approx(0.03)
    assert m["ee_rmse_axis_m"] == pytest.approx([0.0, 0.0, 0.03])


def test_uav_rmse_over_the_whole_case() -> None:
    base = make_log()
    offset_x_m = np.where(np.arange(120) % 2 == 0, 0.05, 0.0)  # half the samples off by 5 cm
    log = make_log(p_W_B=base.p_W_Bd + np.outer(offset_x_m, [1.0, 0.0, 0.0]))
    assert case_metrics(log)["uav_rmse_m"] == pytest.approx(0.05 * math.sqrt(0.5))


def test_uav_passing_obstacles_at_known_distances() -> None:
    n = 121
    x_m = np.linspace(-3.0, 3.0, n)  # passes x = 0, the closest point, at sample 60
    p_W_B = np.column_stack([x_m, np.full(n, 0.7), np.full(n, 1.0)])
    near = ObstacleLog(center_W_m=(0.0, 0.0, 1.0), activation_distance_m=0.9,
                       safety_distance_m=0.6)  # closest 0.7 m, clearance +0.1 m
    far = ObstacleLog(center_W_m=(0.0, 3.0, 1.0), activation_distance_m=3.0,
                      safety_distance_m=2.5)  # closest 2.3 m, clearance -0.2 m
    m = case_metrics(make_log(n=n, p_W_B=p_W_B, p_W_Bd=p_W_B, obstacles=[near, far]))
    assert m["min_obstacle_distance_m"] == pytest.approx(0.7)
    assert m["min_obstacle_clearance_m"] == pytest.approx(-0.2)


def test_no_obstacles_gives_none() -> None:
    m = case_metrics(make_log())
    assert m["min_obstacle_distance_m"] is None
    assert m["min_obstacle_clearance_m"] is None


def test_joint_limits_fraction_and_excursion_after_take_off() -> None:
    n_after = 100
    eta_rad = np.full((TAKEOFF_SAMPLES + n_after, 3), 5.0)  # far outside during take-off
    after_rad = np.zeros((n_after, 3))
    after_rad[:74, 0] = -3.0  # no lower limit
    after_rad[74, 0] = 0.5  # exactly on the upper limit: inside
    after_rad[75:, 0] = 0.8  # 25 samples 0.3 rad above the upper limit
    after_rad[:, 1] = np.where(np.arange(n_after) % 2 == 0, 10.0, -10.0)  # no limits at all
    after_rad[:10, 2] = -2.1  # 10 samples 0.1 rad below the lower limit
    eta_rad[TAKEOFF_SAMPLES:] = after_rad
    limits_rad = np.array([[np.nan, 0.5], [np.nan, np.nan], [-2.0, 2.0]])
    m = case_metrics(make_log(eta_rad=eta_rad, joint_limits_rad=limits_rad))
    assert m["joints_within_limits_fraction"] == pytest.approx(0.65)
    assert m["joint_excursion_rad"] == pytest.approx([0.3, 0.0, 0.1])
    # nearer limit after take-off: joint 1 0.3 rad above its upper, joint 3 0.1 below its lower
    assert m["joint_margin_min_rad"][0] == pytest.approx(-0.3)
    assert m["joint_margin_min_rad"][1] is None
    assert m["joint_margin_min_rad"][2] == pytest.approx(-0.1)


def test_joint_margin_is_the_distance_to_the_nearer_limit() -> None:
    eta_rad = np.zeros((120, 3))
    eta_rad[:, 0] = np.linspace(-0.5, 0.5, 120)  # reaches 0.1 from its upper limit 0.6
    eta_rad[:, 1] = 1.0  # 0.2 from its lower limit 0.8
    limits_rad = np.array([[-2.0, 0.6], [0.8, 3.0], [-1.0, np.nan]])
    m = case_metrics(make_log(eta_rad=eta_rad, joint_limits_rad=limits_rad))
    assert m["joint_margin_min_rad"] == pytest.approx([0.1, 0.2, 1.0])


def test_joints_without_limits_are_always_within() -> None:
    log = make_log(eta_rad=np.full((120, 3), 7.0))
    m = case_metrics(log)
    assert m["joints_within_limits_fraction"] == 1.0
    assert m["joint_excursion_rad"] == [0.0, 0.0, 0.0]
    assert m["joint_margin_min_rad"] == [None, None, None]


def test_estimates_final_sample_and_plain_json_types() -> None:
    ramp = np.linspace(1.0, 2.0, 120)[:, None]
    estimates = {"m_hat_kg": np.linspace(3.1, 3.3, 120),
                 "I_hat_kgm2": ramp * np.array([0.05, 0.06, 0.07])}
    obstacle = ObstacleLog(center_W_m=(5.0, 5.0, 1.0), activation_distance_m=0.9,
                           safety_distance_m=0.6)
    m = case_metrics(make_log(name="with OA", estimates=estimates, obstacles=[obstacle],
                              sim_time_s=30.0, wall_time_s=3.0))
    assert m["estimates_final"]["m_hat_kg"] == pytest.approx(3.3)
    assert m["estimates_final"]["I_hat_kgm2"] == pytest.approx([0.10, 0.12, 0.14])
    assert m["name"] == "with OA"
    assert m["real_time_factor"] == pytest.approx(10.0)
    _assert_plain_json(m)
    json.dumps(m, allow_nan=False)
    assert set(m) == {
        "name", "ee_rmse_m", "ee_rmse_after_takeoff_m", "ee_max_error_m", "ee_rmse_axis_m",
        "uav_rmse_m", "min_obstacle_distance_m", "min_obstacle_clearance_m",
        "joints_within_limits_fraction", "joint_excursion_rad", "joint_margin_min_rad",
        "peak_thrust_N",
        "peak_joint_torque_Nm", "peak_body_torque_Nm", "estimates_final",
        "sim_time_s", "wall_time_s", "real_time_factor"}


def test_real_time_factor_none_without_wall_time() -> None:
    m = case_metrics(make_log(sim_time_s=30.0, wall_time_s=0.0))
    assert m["real_time_factor"] is None
    assert m["sim_time_s"] == 30.0


def test_empty_log_is_rejected() -> None:
    with pytest.raises(ValueError, match="no samples"):
        case_metrics(make_log(n=0))


def test_log_ending_before_take_off_is_rejected() -> None:
    with pytest.raises(ValueError, match="takeoff_end_s"):
        case_metrics(make_log(n=TAKEOFF_SAMPLES))


def test_write_metrics_writes_indented_json_with_extra(tmp_path) -> None:
    path = tmp_path / "metrics.json"
    cases = [case_metrics(make_log("a")), case_metrics(make_log("b"))]
    write_metrics(path, "JAL", cases, extra={"seed": 3})
    text = path.read_text()
    assert json.loads(text) == {"scenario": "JAL", "cases": cases, "seed": 3}
    assert "\n  " in text
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_write_metrics_replaces_an_existing_file(tmp_path) -> None:
    path = tmp_path / "metrics.json"
    write_metrics(path, "old", [])
    write_metrics(path, "new", [])
    assert json.loads(path.read_text()) == {"scenario": "new", "cases": []}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_write_metrics_failure_leaves_old_file_and_no_temp(tmp_path) -> None:
    path = tmp_path / "metrics.json"
    write_metrics(path, "old", [])
    before = path.read_text()
    with pytest.raises(TypeError):
        write_metrics(path, "new", [], extra={"not_json": object()})
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_write_metrics_interrupted_before_replace_leaves_old_file_and_no_temp(
        tmp_path, monkeypatch) -> None:
    path = tmp_path / "metrics.json"
    write_metrics(path, "old", [])
    before = path.read_text()

    def crash(src, dst) -> None:
        raise OSError("simulated crash between write and rename")

    monkeypatch.setattr("aerial_manip_ros.twin.metrics.os.replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        write_metrics(path, "new", [case_metrics(make_log())])
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_write_metrics_rejects_reserved_extra_keys(tmp_path) -> None:
    with pytest.raises(ValueError, match="reserved"):
        write_metrics(tmp_path / "metrics.json", "JAL", [], extra={"cases": []})


def test_peaks_of_the_commands_are_their_largest_magnitudes() -> None:
    n = 120
    thrust_N = np.full(n, 31.4)
    thrust_N[7] = 44.0  # during take-off: peaks count the whole case
    tau_eta_Nm = np.zeros((n, 3))
    tau_eta_Nm[50] = [0.1, -0.9, 0.3]
    tau_eta_Nm[60] = [-0.4, 0.2, 0.0]
    tau_B_Nm = np.zeros((n, 3))
    tau_B_Nm[90] = [0.0, 0.0, -0.05]
    m = case_metrics(make_log(thrust_N=thrust_N, tau_eta_Nm=tau_eta_Nm, tau_B_Nm=tau_B_Nm))
    assert m["peak_thrust_N"] == 44.0
    assert m["peak_joint_torque_Nm"] == [0.4, 0.9, 0.3]
    assert m["peak_body_torque_Nm"] == [0.0, 0.0, 0.05]
    assert case_metrics(make_log())["peak_body_torque_Nm"] is None
