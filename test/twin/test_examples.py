"""The paper's numerical examples flown in the MuJoCo twin (lockstep, no ROS).

Each case is flown once per module; the assertions are the figures the issue asks for.
"""

from pathlib import Path

import numpy as np
import pytest

from aerial_manip_ros.core.params import merge
from aerial_manip_ros.twin.metrics import case_metrics
from aerial_manip_ros.twin.runner import run_case
from aerial_manip_ros.twin.scenario import load_scenario, scenario_from_dict

pytestmark = [pytest.mark.slow, pytest.mark.twin]

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


def fly(scenario: str, case: str, override: dict | None = None):
    import yaml

    data = yaml.safe_load((SCENARIOS / f"{scenario}.yaml").read_text())
    sc = scenario_from_dict(merge(data, override or {}))
    (c,) = [c for c in sc.cases if c.name == case]
    log = run_case(c)
    return log, case_metrics(log)


@pytest.fixture(scope="module")
def example1():
    return {name: fly("example1_jal", name) for name in ("without_jal", "with_jal")}


@pytest.fixture(scope="module")
def example2():
    return {name: fly("example2_oa", name) for name in ("without_oa", "with_oa")}


def test_example1_tracks_the_end_effector_within_2_cm(example1):
    for name, (_, m) in example1.items():
        assert m["ee_rmse_after_takeoff_m"] <= 0.02, name


def test_example1_jal_keeps_eta2_eta3_inside_their_limits(example1):
    log, m = example1["with_jal"]
    after = log.after_takeoff
    lo, hi = log.joint_limits_rad[1:, 0], log.joint_limits_rad[1:, 1]
    eta = log.eta_rad[after][:, 1:]
    assert np.all((eta >= lo) & (eta <= hi))
    assert m["joints_within_limits_fraction"] == 1.0


def test_example1_without_jal_the_references_ride_on_the_limits_and_jal_keeps_a_margin(
        example1):
    """Without JAL the paper's η₂, η₃ would leave their limits; the NSB holds their references
    at the limits instead (never past), for a good share of the flight. JAL keeps them (and the
    measured joints) well inside."""
    def reference_margin(log):
        lo, hi = log.joint_limits_rad[1:, 0], log.joint_limits_rad[1:, 1]
        eta_d = log.eta_d_rad[log.after_takeoff][:, 1:]
        return np.minimum(eta_d - lo, hi - eta_d).min(axis=1)

    log, without = example1["without_jal"]
    margin = reference_margin(log)
    assert margin.min() >= -1e-9  # never past a limit
    assert np.mean(margin < 1e-6) > 0.1  # held on one for a good share of the flight
    log_jal, with_jal = example1["with_jal"]
    assert reference_margin(log_jal).min() > 0.05
    for i in (1, 2):
        assert with_jal["joint_margin_min_rad"][i] > 5 * without["joint_margin_min_rad"][i]


def test_example2_oa_keeps_the_uav_outside_r_and_without_it_enters_R(example2):
    _, with_oa = example2["with_oa"]
    _, without = example2["without_oa"]
    assert with_oa["min_obstacle_clearance_m"] > 0.0  # d > r at every sample
    assert without["min_obstacle_distance_m"] < 0.9  # inside R
    assert with_oa["min_obstacle_distance_m"] > without["min_obstacle_distance_m"]


def test_example2_oa_costs_at_most_10_percent_of_ee_rmse(example2):
    with_oa = example2["with_oa"][1]["ee_rmse_after_takeoff_m"]
    without = example2["without_oa"][1]["ee_rmse_after_takeoff_m"]
    assert with_oa <= 1.1 * without


def test_adaptation_converges_with_the_plant_20_percent_off_the_estimates():
    """True mass 1.2·m̂(0) and base inertia 1.2·Î(0): tracking converges, estimates stay bounded."""
    scenario = load_scenario(SCENARIOS / "example2_oa.yaml")
    cfg = scenario.cases[1].config
    m_true = 1.2 * cfg.controller.uav.m_hat0_kg
    mass_scale = m_true / (cfg.rig.uav.mass_kg + sum(j.link_mass_kg for j in cfg.rig.arm.joints))
    inertia_scale = 1.2 * cfg.controller.attitude.I_hat0_kgm2[0] / cfg.rig.uav.inertia_kgm2[0]
    log, m = fly("example2_oa", "with_oa",
                 {"plant": {"mass_scale": mass_scale, "inertia_scale": inertia_scale}})
    assert m["ee_rmse_after_takeoff_m"] <= 0.03
    final = log.after_takeoff & (log.t_s > log.t_s[-1] - 2.0)
    assert np.max(np.linalg.norm(log.p_W_E[final] - log.p_W_Ed[final], axis=1)) < 0.02
    bounds = {"m_hat_kg": cfg.controller.uav.mass_bounds_kg,
              "I_hat_kgm2": cfg.controller.attitude.inertia_bounds_kgm2,
              "I_eta_hat_diag_kgm2": cfg.controller.arm.inertia_diag_bounds_kgm2}
    for key, series in log.estimates.items():
        assert np.all(np.isfinite(series)), key
        if key in bounds:
            lo, hi = bounds[key]
            assert np.all((series >= lo) & (series <= hi)), key
    # the mass estimate moved toward the truth
    m_hat = log.estimates["m_hat_kg"]
    assert abs(m_hat[-1] - m_true) < abs(m_hat[0] - m_true)
