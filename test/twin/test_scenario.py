"""Scenario files are validated whole before anything runs; errors name the offending key."""

import copy
import json
import math
from pathlib import Path

import pytest
import yaml

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.twin import cli
from aerial_manip_ros.twin.scenario import load_scenario, scenario_from_dict

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"
EXAMPLE2 = yaml.safe_load((SCENARIOS / "example2_oa.yaml").read_text())


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_scenario_is_valid(path):
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    assert len(scenario.cases) >= 2


def test_cases_override_only_what_they_set():
    scenario = scenario_from_dict(EXAMPLE2)
    without, with_oa = scenario.cases
    assert without.config.controller.nsb.subtasks.obstacle_avoidance.gain == 0.0
    assert with_oa.config.controller.nsb.subtasks.obstacle_avoidance.gain == 1.0
    assert without.config.controller.uav == with_oa.config.controller.uav
    assert len(without.config.controller.nsb.subtasks.obstacle_avoidance.obstacles) == 1


def edit(path: str, value):
    """EXAMPLE2 with the value at a dotted path (list indices as integers) replaced."""
    data = copy.deepcopy(EXAMPLE2)
    keys = path.split(".")
    node = data
    for key in keys[:-1]:
        node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
    last = keys[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return data


OBSTACLE = "controller.nsb.subtasks.obstacle_avoidance.obstacles"
BAD = [
    # (dotted path to edit, new value, key named in the error)
    ("controller.uav.k1_typo", [1, 1, 1], "controller.uav.k1_typo"),
    ("mission.c_path.center_m", [0.0, 1.0], "mission.c_path.center_m"),
    (f"{OBSTACLE}.0.safety_distance_m", 0.95, f"{OBSTACLE}[0].safety_distance_m"),
    ("controller.uav.k2", [1.0, -1.0, 1.0], "controller.uav.k2[1]"),
    ("controller.attitude.k8", -2.0, "controller.attitude.k8"),
    ("controller.nsb.lambda_task", [1.0, math.nan, 1.0], "controller.nsb.lambda_task[1]"),
    ("controller.uav.m_hat0_kg", math.inf, "controller.uav.m_hat0_kg"),
    ("controller.arm.k9", [1.0, 1.0], "controller.arm.k10"),
    ("plant.initial_eta_rad", [0.0, 0.5], "plant.initial_eta_rad"),
    ("rates.uav_hz", 300.0, "rates.uav_hz"),
    ("controller.uav.gamma_m", "fast", "controller.uav.gamma_m"),
    ("cases.1.set.controller.nsb.subtasks.obstacle_avoidance.gain", -1.0,
     "cases[1].set.controller.nsb.subtasks.obstacle_avoidance.gain"),
    ("cases.0.set.plant.mass_scale", 0.0, "cases[0].set.plant.mass_scale"),
    ("name", "has space", "name"),
    ("surprise", 1, "surprise"),
]


@pytest.mark.parametrize(("path", "value", "key"), BAD, ids=[b[2] for b in BAD])
def test_bad_values_are_refused_with_the_key_named(path, value, key):
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(edit(path, value))
    assert err.value.key == key
    assert key in str(err.value)


def test_r_not_below_R_is_refused_with_both_named():
    with pytest.raises(ConfigError, match="activation_distance_m") as err:
        scenario_from_dict(edit(f"{OBSTACLE}.0.safety_distance_m", 0.9))
    assert err.value.key.endswith("safety_distance_m")


def test_unknown_case_key_and_empty_cases_are_refused():
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(edit("cases", []))
    assert err.value.key == "cases"
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(edit("cases.0.sett", {}))
    assert err.value.key == "cases[0].sett"


def test_the_cli_refuses_a_bad_file_before_running_anything(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(edit("controller.attitude.k8", -2.0)))
    out = tmp_path / "out"
    assert cli.main([str(bad), "--out", str(out)]) == 2
    assert "controller.attitude.k8" in capsys.readouterr().err
    assert not out.exists()


def test_the_cli_refuses_a_duration_that_ends_before_take_off(tmp_path, capsys):
    assert cli.main([str(SCENARIOS / "example2_oa.yaml"), "--out", str(tmp_path),
                     "--duration", "3"]) == 2
    assert "--duration" in capsys.readouterr().err
    assert not (tmp_path / "example2_oa").exists()


def test_the_cli_reports_unreadable_and_non_yaml_files(tmp_path, capsys):
    assert cli.main([str(tmp_path / "missing.yaml"), "--out", str(tmp_path)]) == 2
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: [unclosed\n")
    assert cli.main([str(broken), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cannot read scenario" in err and "not valid YAML" in err


@pytest.mark.twin
def test_the_cli_writes_metrics_and_figures(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main([str(SCENARIOS / "example2_oa.yaml"), "--out", str(out),
                     "--duration", "7"]) == 0
    folder = out / "example2_oa"
    metrics = json.loads((folder / "metrics.json").read_text())
    assert [c["name"] for c in metrics["cases"]] == ["without_oa", "with_oa"]
    required = {"name", "ee_rmse_m", "ee_rmse_after_takeoff_m", "ee_max_error_m", "uav_rmse_m",
                "min_obstacle_distance_m", "joints_within_limits_fraction", "estimates_final",
                "sim_time_s", "wall_time_s"}
    for case in metrics["cases"]:
        assert required <= set(case)
        assert case["sim_time_s"] == pytest.approx(7.0)
    for name in ("ee_trajectory", "joint_angles", "obstacle_distance", "ee_error", "rmse"):
        assert (folder / f"{name}.png").stat().st_size > 10_000
    out_text = capsys.readouterr().out
    assert str(folder) in out_text
    assert out_text.splitlines()[-1].startswith("PASS: example2_oa: 2 cases")


def test_the_cli_verdict_names_each_broken_gate():
    ok = {"name": "a", "ee_rmse_after_takeoff_m": 0.012, "min_obstacle_clearance_m": 0.1}
    assert cli.verdict_failures(ok, 3.0) == []
    assert cli.verdict_failures({**ok, "min_obstacle_clearance_m": None}, 3.0) == []
    bad = {"name": "b", "ee_rmse_after_takeoff_m": 0.041, "min_obstacle_clearance_m": -0.02}
    assert cli.verdict_failures(bad, 3.0) == ["EE RMSE after take-off 4.10 cm > 3 cm",
                                              "UAV 2.0 cm inside an obstacle's r"]
    assert cli.verdict_failures({**ok, "ee_rmse_after_takeoff_m": float("nan")}, 3.0)


@pytest.mark.twin
def test_the_cli_fails_loudly_when_a_case_breaks_its_gate(tmp_path, capsys):
    assert cli.main([str(SCENARIOS / "example2_oa.yaml"), "--out", str(tmp_path), "--case",
                     "with_oa", "--duration", "7", "--no-figures",
                     "--max-ee-rmse-cm", "0.01"]) == 1
    last = capsys.readouterr().out.splitlines()[-1]
    assert last.startswith("FAIL: example2_oa: with_oa: EE RMSE after take-off")
