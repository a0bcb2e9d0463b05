"""The parameter projection of the adaptive laws; the controllers' explicit state
(state() / with_state()) and the adaptation-off ablation."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from aerial_manip_ros.core.adaptive import projected_step
from aerial_manip_ros.core.arm_control import ArmControlConfig, ArmController
from aerial_manip_ros.core.attitude_control import (
    AttitudeControlConfig,
    AttitudeController,
    CommandFilter,
)
from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.uav_control import UavControlConfig, UavPositionController

DT_S = 0.01


def test_projected_step_is_the_euler_step_inside_the_bounds():
    rng = np.random.default_rng(60)
    lower, upper = np.full(5, -1.0), np.full(5, 2.0)
    for _ in range(100):
        value = rng.uniform(-0.5, 1.5, 5)
        rate = rng.uniform(-10.0, 10.0, 5)  # |Δt·rate| ≤ 0.1 keeps the step inside
        np.testing.assert_array_equal(projected_step(value, rate, DT_S, lower, upper),
                                      value + DT_S * rate)


def test_projected_step_never_leaves_the_bounds():
    rng = np.random.default_rng(61)
    lower = rng.uniform(-2.0, 0.0, 6)
    upper = lower + rng.uniform(0.1, 2.0, 6)
    value = rng.uniform(lower, upper)
    for _ in range(500):
        value = projected_step(value, rng.normal(0.0, 300.0, 6), DT_S, lower, upper)
        assert np.all(value >= lower) and np.all(value <= upper)


def test_projected_step_blocks_only_outward_motion_at_a_bound():
    lower, upper = np.array([0.0, 0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0, 1.0])
    value = np.array([0.0, 0.0, 1.0, 1.0])  # at lower, lower, upper, upper
    rate = np.array([-5.0, 5.0, 5.0, -5.0])  # out, in, out, in
    np.testing.assert_allclose(projected_step(value, rate, DT_S, lower, upper),
                               [0.0, 0.05, 1.0, 0.95], atol=1e-15)


def test_projected_step_clips_a_step_that_would_cross_a_bound():
    value = np.array([0.9, 0.1])
    np.testing.assert_array_equal(
        projected_step(value, np.array([100.0, -100.0]), DT_S, np.zeros(2), np.ones(2)),
        [1.0, 0.0])


def test_projected_step_works_on_scalars_matrices_and_does_not_mutate():
    assert float(projected_step(np.array(3.0), np.array(-1.0), 0.5, 1.0, 8.0)) == 2.5
    value = np.array([[0.02, 0.0], [0.0, 0.02]])
    lower = np.array([[0.01, -0.003], [-0.003, 0.01]])
    upper = np.array([[0.2, 0.003], [0.003, 0.2]])
    before = value.copy()
    out = projected_step(value, np.full((2, 2), 1.0), 0.01, lower, upper)
    np.testing.assert_allclose(out, [[0.03, 0.003], [0.003, 0.03]])
    np.testing.assert_array_equal(value, before)


# -- explicit state and the adaptation switch -------------------------------------------------


def _uav(rng: np.random.Generator) -> Callable[[object], np.ndarray]:
    """A step of the position loop on random inputs (with error), its command as one array."""
    p, v, euler = rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.1, 3)
    p_d, v_d, a_d = rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.5, 3)
    yaw_d = float(rng.uniform(-3.0, 3.0))

    def step(ctl: UavPositionController) -> np.ndarray:
        c = ctl.step(DT_S, p, v, euler, p_d, v_d, a_d, yaw_d)
        return np.array([c.thrust_N, c.roll_d, c.pitch_d, c.yaw_d, *c.force_W_N])
    return step


def _attitude(rng: np.random.Generator) -> Callable[[object], np.ndarray]:
    euler, rate = rng.normal(0.0, 0.2, 3), rng.normal(0.0, 1.0, 3)
    roll_pitch_d, yaw = rng.normal(0.0, 0.2, 2), rng.normal(0.0, 0.5, 3)
    return lambda ctl: ctl.step(DT_S, euler, rate, roll_pitch_d, *yaw)


def _arm(rng: np.random.Generator) -> Callable[[object], np.ndarray]:
    eta, eta_dot, eta_d, eta_dot_d, eta_ddot_d = rng.normal(0.0, 0.5, (5, 3))
    return lambda ctl: ctl.step(DT_S, eta, eta_dot, eta_d, eta_dot_d, eta_ddot_d)


CASES = {  # name: (controller of a configuration, a random step, its estimates as arrays)
    "uav": (lambda **kw: UavPositionController(
                UavControlConfig(gamma_Fq=(0.5, 0.5, 0.5), **kw), 9.81), _uav,
            lambda c: np.array([c.m_hat, *c.Fq_hat])),
    "attitude": (lambda **kw: AttitudeController(AttitudeControlConfig(**kw)), _attitude,
                 lambda c: np.concatenate([c.I_hat, c.Theta_hat, c.tauq_hat])),
    "arm": (lambda **kw: ArmController(ArmControlConfig(**kw)), _arm,
            lambda c: np.concatenate([c.I_eta_hat.ravel(), c.N_hat])),
}


def _steps(seed: int, make_step: Callable, n: int) -> Iterator[Callable]:
    rng = np.random.default_rng(seed)
    return (make_step(rng) for _ in range(n))


def _state_arrays(state: object) -> Iterator[np.ndarray]:
    for f in dataclasses.fields(state):
        value = getattr(state, f.name)
        if dataclasses.is_dataclass(value):
            yield from _state_arrays(value)
        elif isinstance(value, np.ndarray):
            yield value


@pytest.mark.parametrize("name", CASES)
def test_a_controller_restored_from_its_state_steps_as_the_original(name):
    make, make_step, estimates = CASES[name]
    original = make()
    if name == "attitude":
        original.reset(np.array([0.1, -0.2, 0.3]))
    for step in _steps(1, make_step, 30):
        step(original)
    state = original.state()
    restored = make().with_state(state)  # another instance, never stepped
    for k, step in enumerate(_steps(2, make_step, 50)):
        np.testing.assert_array_equal(step(restored), step(original), err_msg=f"step {k}")
        np.testing.assert_array_equal(estimates(restored), estimates(original))
    # the state is a value: read-only copies, unchanged by the steps since it was taken
    assert all(not a.flags.writeable for a in _state_arrays(state))
    again = make().with_state(state)
    np.testing.assert_array_equal(estimates(again), estimates(make().with_state(state)))
    assert not np.array_equal(estimates(again), estimates(original))


@pytest.mark.parametrize("name", CASES)
def test_with_state_returns_a_new_controller_and_leaves_the_original(name):
    make, make_step, estimates = CASES[name]
    original = make()
    for step in _steps(3, make_step, 10):
        step(original)
    before = estimates(original)
    copy = original.with_state(original.state())
    assert copy is not original and copy.config is original.config
    for step in _steps(4, make_step, 10):
        step(copy)
    np.testing.assert_array_equal(estimates(original), before)
    assert not np.array_equal(estimates(copy), before)


def test_the_command_filter_restored_from_its_state_steps_as_the_original():
    original = CommandFilter(40.0, 2)
    original.reset(np.array([0.1, -0.2]))
    u = np.array([0.3, 0.1])
    for _ in range(5):
        original.step(0.005, u)
    restored = CommandFilter(40.0, 2).with_state(original.state())
    for _ in range(20):
        original.step(0.005, -u)
        restored.step(0.005, -u)
        for a, b in ((restored.x, original.x), (restored.x_dot, original.x_dot),
                     (restored.x_ddot, original.x_ddot)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", CASES)
def test_adaptation_off_freezes_the_estimates_and_only_them(name):
    make, make_step, estimates = CASES[name]
    on, off = make(), make(adaptation=False)
    initial = estimates(off)
    commands = []
    for step in _steps(5, make_step, 20):
        commands.append((step(on), step(off)))
        np.testing.assert_array_equal(estimates(off), initial)
    # the same law: the first command (from the same initial estimates) is the same ...
    np.testing.assert_array_equal(commands[0][0], commands[0][1])
    # ... and the adapted estimates make the commands differ after a few steps with error
    assert not np.array_equal(estimates(on), initial)
    assert not np.allclose(commands[-1][0], commands[-1][1], rtol=0.0, atol=1e-9)


def test_a_step_without_adaptation_leaves_the_arm_estimates_and_gives_the_same_torque():
    make, make_step, estimates = CASES["arm"]
    adapting, held = make(), make()
    for step in _steps(6, make_step, 5):
        step(adapting)
        step(held)
    before = estimates(held)
    rng = np.random.default_rng(7)
    eta = rng.normal(0.0, 0.5, (5, 3))
    np.testing.assert_array_equal(held.step(DT_S, *eta, adapt=False),
                                  adapting.step(DT_S, *eta))
    np.testing.assert_array_equal(estimates(held), before)
    assert not np.array_equal(estimates(adapting), before)


@pytest.mark.parametrize("section", [UavControlConfig, AttitudeControlConfig, ArmControlConfig])
def test_adaptation_is_a_declared_parameter_defaulting_on(section):
    assert load(section, {}, "controller").adaptation is True
    assert load(section, {"adaptation": False}, "controller").adaptation is False
    with pytest.raises(ConfigError, match="controller.adaptation"):
        load(section, {"adaptation": "no"}, "controller")
