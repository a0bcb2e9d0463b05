"""The sweep engine: the grid, where overrides land, failed cells, the JSON file and the plot.

The flights are faked by a module-level function (the worker processes must unpickle it); one
real 2-second cell is marked slow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.twin import sweep as sw
from aerial_manip_ros.twin.runner import CaseDiverged
from aerial_manip_ros.twin.scenario import read_scenario_yaml, scenario_from_dict

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"
EXAMPLE2 = SCENARIOS / "example2_oa.yaml"


def fake_fly(scenario: dict, duration_s: float | None) -> dict:
    """A flight whose EE RMSE is the mass scale / 100; it diverges at mass scale 2 and fails at
    3; it appends its case name to the file named by the scenario's description."""
    with open(scenario["description"], "a", encoding="utf-8") as calls:
        calls.write(scenario["cases"][0]["name"] + "\n")
    scale = scenario["cases"][0]["set"]["plant"].get("mass_scale", 1.0)
    if scale == 2.0:
        raise CaseDiverged("case diverged at t = 1.00 s")
    if scale == 3.0:
        raise ConfigError("plant.mass_scale", scale, "refused by the fake")
    return {"ee_rmse_after_takeoff_m": scale / 100, "uav_rmse_m": scale / 50,
            "duration_s": duration_s}


def mass_sweep(name: str, values: tuple[float, ...], scenario: Path = EXAMPLE2,
               key: str = "plant.mass_scale", **kwargs) -> sw.Sweep:
    controllers = {n: sw.CONTROLLERS[n] for n in ("paper", "subtasks_off")}
    return sw.Sweep(name, scenario, "with_oa", (key,), values, controllers, **kwargs)


def test_nested_builds_the_mapping_of_a_dotted_key() -> None:
    assert sw.nested("plant.wind.force_N", [1, 0, 0]) == {"plant": {"wind": {"force_N": [1, 0,
                                                                                         0]}}}
    assert sw.nested("name", 3) == {"name": 3}


def test_grid_is_controllers_times_values_and_validates() -> None:
    grid = sw.cells(mass_sweep("m", (0.7, 1.0, 1.3)))
    assert [(c.controller, c.value) for c in grid] == [
        ("paper", 0.7), ("paper", 1.0), ("paper", 1.3),
        ("subtasks_off", 0.7), ("subtasks_off", 1.0), ("subtasks_off", 1.3)]
    for cell in grid:
        (case,) = scenario_from_dict(cell.scenario).cases
        assert case.config.plant.mass_scale == cell.value
        oa = case.config.controller.nsb.subtasks.obstacle_avoidance
        # the base case's set (with_oa: gain 1) stays unless the controller overrides it
        assert oa.gain == (1.0 if cell.controller == "paper" else 0.0)
        assert case.config.controller.nsb.subtasks.joint_limits.gain == (
            0.0 if cell.controller == "subtasks_off" else
            scenario_from_dict(read_scenario_yaml(EXAMPLE2)).cases[1].config.controller.nsb
            .subtasks.joint_limits.gain)
    assert len({c.key for c in grid}) == len(grid)


def test_settings_keys_and_override_order() -> None:
    """Several keys take the same setting; the swept value beats the controller, which beats
    the sweep's fixed overrides, which beat the base case."""
    controllers = {"soft": {"controller": {"uav": {"gamma_Fq": [0.01, 0.01, 0.0],
                                                   "k2": [9.0, 9.0, 9.0]}}}}
    fixed = {"controller": {"uav": {"gamma_Fq": [5.0, 5.0, 5.0], "gamma_m": 0.5}},
             "plant": {"mass_scale": 1.2}}
    sweep = sw.Sweep("gains", EXAMPLE2, "with_oa", ("controller.uav.k1", "controller.uav.k2"),
                     (1.0, 2.0), controllers, settings=([1.0] * 3, [2.0] * 3), fixed=fixed)
    for cell in sw.cells(sweep):
        uav = scenario_from_dict(cell.scenario).cases[0].config.controller.uav
        assert uav.k1 == uav.k2 == (cell.value,) * 3
        assert uav.gamma_Fq == (0.01, 0.01, 0.0)
        assert uav.gamma_m == 0.5
        plant = scenario_from_dict(cell.scenario).cases[0].config.plant
        assert plant.mass_scale == 1.2


def test_ablation_overrides_land_on_the_fixed_keys() -> None:
    c = sw.CONTROLLERS
    assert c["baseline"]["controller"]["scheme"] == "baseline"
    assert {k: v["adaptation"] for k, v in c["adaptation_off"]["controller"].items()} == {
        "uav": False, "attitude": False, "arm": False}
    subtasks = c["subtasks_off"]["controller"]["nsb"]["subtasks"]
    assert subtasks["joint_limits"]["gain"] == subtasks["obstacle_avoidance"]["gain"] == 0.0
    assert (c["oa_hard"]["controller"]["nsb"]["subtasks"]["obstacle_avoidance"]["activation"]
            == "hard")
    assert c["paper"] == {}


def test_unknown_case_and_bad_settings_raise_config_errors() -> None:
    with pytest.raises(ConfigError, match="no such case"):
        sw.cells(sw.Sweep("x", EXAMPLE2, "nope", ("plant.mass_scale",), (1.0,),
                          {"paper": {}}))
    with pytest.raises(ConfigError, match="one per value"):
        mass_sweep("x", (1.0, 2.0), settings=(1.0,))


def _with_call_log(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of Example 2 whose description names the fake's call log."""
    calls = tmp_path / "calls.log"
    data = {**read_scenario_yaml(EXAMPLE2), "description": str(calls)}
    scenario = tmp_path / "example2.yaml"
    scenario.write_text(yaml.safe_dump(data), encoding="utf-8")
    return scenario, calls


def test_run_sweeps_records_failures_writes_json_and_flies_shared_cells_once(
        tmp_path: Path) -> None:
    scenario, calls = _with_call_log(tmp_path)
    sweeps = [mass_sweep("a", (1.0, 2.0, 3.0), scenario, duration_s=4.0),
              mass_sweep("b", (1.0, 1.5), scenario, "plant.inertia_scale", duration_s=4.0),
              mass_sweep("broken", (1.0,), tmp_path / "missing.yaml")]
    results = sw.run_sweeps(sweeps, tmp_path / "out", fly=fake_fly, workers=2, progress=False)
    # a: 2 controllers × 3 values; b: 2 × 2, of which the 2 at inertia scale 1 are a's cells
    # at mass scale 1 (written differently, the same configuration)
    assert len(calls.read_text().splitlines()) == 6 + 2
    a = sw.load_result(tmp_path / "out" / "a.json")
    assert a["complete"] and a["sweep"] == "a" and a["keys"] == ["plant.mass_scale"]
    by_cell = {(c["controller"], c["value"]): c for c in a["cases"]}
    assert len(by_cell) == 6
    assert by_cell[("paper", 1.0)]["status"] == sw.STATUS_OK
    assert by_cell[("paper", 1.0)]["metrics"] == {"ee_rmse_after_takeoff_m": 0.01,
                                                  "uav_rmse_m": 0.02, "duration_s": 4.0}
    assert by_cell[("paper", 2.0)]["status"] == sw.STATUS_DIVERGED
    assert "diverged" in by_cell[("paper", 2.0)]["error"]
    assert by_cell[("subtasks_off", 3.0)]["status"] == sw.STATUS_FAILED
    assert "plant.mass_scale" in by_cell[("subtasks_off", 3.0)]["error"]
    assert a["cases"] == results[0].cells  # the file round-trips what the run returned
    broken = sw.load_result(tmp_path / "out" / "broken.json")
    assert broken["cases"] == [] and "missing.yaml" in broken["error"]
    assert results[2].error is not None

    ee = sw.series(a, "ee_rmse_after_takeoff_m")
    np.testing.assert_allclose(ee["paper"][1], [0.01, np.nan, np.nan])
    np.testing.assert_array_equal(ee["paper"][0], [1.0, 2.0, 3.0])
    png = sw.write_plot(a, tmp_path / "plots" / "a.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_saved_partial_result_says_incomplete(tmp_path: Path) -> None:
    result = sw.SweepResult(mass_sweep("p", (1.0, 2.0)), tmp_path / "p.json",
                            cells=[{"controller": "paper", "value": 1.0, "status": "ok",
                                    "metrics": {"uav_rmse_m": 0.1}, "error": None}])
    sw.save_result(result, complete=False)
    saved = sw.load_result(tmp_path / "p.json")
    assert not saved["complete"] and saved["cases"] == result.cells
    assert saved["values"] == [1.0, 2.0] and saved["controllers"] == ["paper", "subtasks_off"]


@pytest.mark.slow
@pytest.mark.twin
def test_one_real_cell_flies(tmp_path: Path) -> None:
    short = {"mission": {"takeoff": {"duration_s": 1.0, "hold_s": 0.5}}}
    sweep = sw.Sweep("real", EXAMPLE2, "with_oa", ("plant.mass_scale",), (1.0,),
                     {"paper": {}}, fixed=short, duration_s=2.0)
    (result,) = sw.run_sweeps([sweep], tmp_path, workers=1, progress=False)
    (cell,) = result.cells
    assert cell["status"] == sw.STATUS_OK, cell["error"]
    assert cell["metrics"]["sim_time_s"] == pytest.approx(2.0)
