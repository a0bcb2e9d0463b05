"""Payload and wind of the lockstep plant: closed forms of the force, mass and moment applied."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from aerial_manip_ros.twin import runner
from aerial_manip_ros.twin.disturbances import DisturbanceSchedule, PayloadConfig, WindConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.scenario import load_scenario

pytestmark = pytest.mark.twin
DT = 0.001
SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


def test_wind_is_the_configured_world_force_on_the_whole_system():
    """F at the base's centre of mass: generalized force (F, 0) on the free joint; without
    gravity and controls the total momentum is F·t (up to the joints' armature, which is no
    physical mass)."""
    plant = TwinPlant()
    plant.model.opt.gravity[:] = 0.0
    plant.place([0.0, 0.0, 2.0], 0.7, [0.3, 0.6, 0.9])
    force_W_N = np.array([1.5, -0.8, 0.4])
    plant.set_base_force_W(force_W_N)
    plant.step(200)
    mujoco.mj_forward(plant.model, plant.data)  # cvel of the final state
    mujoco.mj_subtreeVel(plant.model, plant.data)
    base = plant.model.body("base").id
    momentum = plant.total_mass_kg() * plant.data.subtree_linvel[base]
    np.testing.assert_allclose(momentum, force_W_N * plant.data.time, rtol=1e-4)
    d = plant.data  # qfrc_smooth holds the Cartesian forces' generalized force besides these
    qfrc_xfrc = d.qfrc_smooth - (d.qfrc_passive - d.qfrc_bias + d.qfrc_applied + d.qfrc_actuator)
    np.testing.assert_allclose(qfrc_xfrc, [*force_W_N, 0, 0, 0, 0, 0, 0], atol=1e-12)
    plant.place([0.0, 0.0, 2.0], 0.0, [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(plant.data.xfrc_applied, 0.0)


def test_payload_adds_its_mass_and_weight_at_the_end_effector():
    """The payload's weight m·g at p_W_E: +m·g on the base's vertical generalized force and
    R_WBᵀ((p_W_E − p_W_B) × m·g·e_z) on its rotational one (MuJoCo's c(q, 0) = −Jᵀ·F_gravity)."""
    plant = TwinPlant()
    plant.place([0.2, -0.1, 1.5], 0.4, [0.3, 0.6, 0.9])
    mujoco.mj_forward(plant.model, plant.data)
    bias0 = plant.data.qfrc_bias.copy()
    m0 = plant.total_mass_kg()
    mass_kg = 0.25
    plant.set_payload_mass(mass_kg)
    mujoco.mj_forward(plant.model, plant.data)
    state = plant.state()
    assert plant.total_mass_kg() == pytest.approx(m0 + mass_kg)
    base = plant.model.body("base").id
    assert plant.model.body_subtreemass[base] == pytest.approx(m0 + mass_kg)
    weight_W_N = np.array([0.0, 0.0, mass_kg * 9.81])
    R_WB = plant.data.xmat[base].reshape(3, 3)
    d_bias = plant.data.qfrc_bias - bias0
    np.testing.assert_allclose(d_bias[:3], weight_W_N, atol=1e-9)
    np.testing.assert_allclose(d_bias[3:6], R_WB.T @ np.cross(state.p_W_E - state.p_W_B,
                                                              weight_W_N), atol=1e-9)
    with pytest.raises(ValueError, match="mass_kg"):
        plant.set_payload_mass(-1.0)


def test_schedule_switches_wind_gust_and_payload_at_their_steps():
    schedule = DisturbanceSchedule(PayloadConfig(mass_kg=0.3, t_s=0.5),
                                   WindConfig(force_N=(1.0, 0.0, 0.0), gust_force_N=(0.0, 2.0, 0.0),
                                              gust_t_s=0.2, gust_duration_s=0.1), DT)
    np.testing.assert_array_equal(schedule.force_W_N(199), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(schedule.force_W_N(200), [1.0, 2.0, 0.0])
    np.testing.assert_array_equal(schedule.force_W_N(299), [1.0, 2.0, 0.0])
    np.testing.assert_array_equal(schedule.force_W_N(300), [1.0, 0.0, 0.0])
    assert (schedule.payload_kg(499), schedule.payload_kg(500)) == (0.0, 0.3)
    assert [schedule.next_event(k) for k in (0, 200, 300, 500)] == [200, 300, 500, None]
    plant = TwinPlant()
    m0 = plant.total_mass_kg()
    for k in range(600):
        schedule.apply(k, plant)
        if k in (0, 250, 450, 599):
            np.testing.assert_array_equal(plant.data.xfrc_applied[plant.model.body("base").id, :3],
                                          schedule.force_W_N(k))
            assert plant.total_mass_kg() == pytest.approx(m0 + schedule.payload_kg(k))


def test_the_runner_applies_them_at_their_times(monkeypatch):
    """The runner treats the disturbances as events: each reaches the plant at its own time."""
    calls = []
    plant_cls = runner.TwinPlant

    class Spied(plant_cls):
        def set_base_force_W(self, force_W_N):
            calls.append(("wind", round(self.data.time, 6), tuple(force_W_N)))
            super().set_base_force_W(force_W_N)

        def set_payload_mass(self, mass_kg):
            calls.append(("payload", round(self.data.time, 6), mass_kg))
            super().set_payload_mass(mass_kg)

    monkeypatch.setattr(runner, "TwinPlant", Spied)
    case = load_scenario(SCENARIOS / "example2_oa.yaml").cases[0]
    plant_cfg = case.config.plant
    config = type(case.config)(**{**vars(case.config), "plant": type(plant_cfg)(**{
        **vars(plant_cfg), "payload": PayloadConfig(0.2, 0.3337),
        "wind": WindConfig((0.5, 0.0, 0.0), (0.0, 1.0, 0.0), 0.1234, 0.05)})})
    runner.run_case(type(case)(case.name, case.label, config), duration_s=0.5)
    assert calls == [("wind", 0.0, (0.5, 0.0, 0.0)), ("wind", 0.124, (0.5, 1.0, 0.0)),
                     ("wind", 0.174, (0.5, 0.0, 0.0)), ("wind", 0.334, (0.5, 0.0, 0.0)),
                     ("payload", 0.334, 0.2)]
