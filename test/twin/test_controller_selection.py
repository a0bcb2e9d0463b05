"""controller.scheme and controller.inner_loop pick the loops that fly; each flies a hover."""

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from aerial_manip_ros.core.attitude_control import AttitudeController
from aerial_manip_ros.core.baseline import CascadedPositionController, ResolvedRateReference
from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.nsb import NsbGenerator
from aerial_manip_ros.core.px4_control import Px4AttitudeController
from aerial_manip_ros.core.uav_control import UavPositionController
from aerial_manip_ros.twin.runner import Controllers, run_case
from aerial_manip_ros.twin.scenario import scenario_from_dict

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"
EXAMPLE2 = yaml.safe_load((SCENARIOS / "example2_oa.yaml").read_text())


def scenario(*controllers: dict, **top):
    """Example 2 with one case per controller override (and top-level sections replaced)."""
    data = {**copy.deepcopy(EXAMPLE2), **top}
    data["cases"] = [{"name": f"c{i}", "set": {"controller": c}}
                     for i, c in enumerate(controllers)]
    return scenario_from_dict(data)


@pytest.mark.parametrize("controller, reference, position, attitude", [
    ({}, NsbGenerator, UavPositionController, AttitudeController),
    ({"inner_loop": "px4"}, NsbGenerator, UavPositionController, Px4AttitudeController),
    ({"scheme": "baseline"}, ResolvedRateReference, CascadedPositionController,
     Px4AttitudeController),
    ({"scheme": "baseline", "inner_loop": "paper"}, ResolvedRateReference,
     CascadedPositionController, AttitudeController),
])
def test_the_scheme_and_inner_loop_pick_the_controllers(controller, reference, position,
                                                        attitude):
    (case,) = scenario(controller).cases
    ctl = Controllers(case.config)
    assert (type(ctl.nsb), type(ctl.uav), type(ctl.attitude)) == (reference, position, attitude)
    assert ctl.inner_loop == case.config.controller.attitude_loop
    if attitude is Px4AttitudeController:
        assert ctl.estimates().keys() == {**ctl.uav.estimates(), **ctl.arm.estimates()}.keys()


@pytest.mark.parametrize("key, value", [("scheme", "pid"), ("inner_loop", "betaflight"),
                                        ("px4_attitude", {"rate_p": [0.1, 0.1]}),
                                        ("baseline", {"ik_gain_typo": 1.0})])
def test_bad_selections_are_refused_with_the_key_named(key, value):
    with pytest.raises(ConfigError) as err:
        scenario({key: value})
    assert err.value.key.startswith(f"cases[0].set.controller.{key}")


@pytest.mark.twin
@pytest.mark.parametrize("controller", [{"scheme": "baseline"}, {"inner_loop": "px4"}],
                         ids=["baseline", "paper_with_px4_inner_loop"])
def test_each_selection_takes_off_and_hovers_on_its_reference(controller):
    mission = {"takeoff": {"duration_s": 2.0, "hold_s": 3.0}, "final_hold_s": 0.0,
               "c_path": EXAMPLE2["mission"]["c_path"]}
    (case,) = scenario(controller, mission=mission).cases
    log = run_case(case, duration_s=5.0)
    hover = log.t_s >= 4.0
    assert log.p_W_B[-1, 2] > 0.8  # airborne, 1 m up
    assert np.abs(log.p_W_B - log.p_W_Bd)[hover].max() < 0.05
    assert np.linalg.norm(log.p_W_E - log.p_W_Ed, axis=1)[hover].max() < 0.1
