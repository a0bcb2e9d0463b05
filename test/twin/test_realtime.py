"""The twin's clock: loop rates, real-time pacing, overruns, failures surfacing, joint hold."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.realtime import RealtimeTwin, TwinFailure, hold_joints

# Real time on a shared 2-core machine: a reply can miss its window when the host stalls (up to
# ~150 ms seen here); such a test is retried, never loosened.
pytestmark = [pytest.mark.twin, pytest.mark.flaky(reruns=2)]

ETA_FOLDED = np.array([0.0, 0.5, 1.0])


def grounded_plant() -> TwinPlant:
    plant = TwinPlant()
    plant.place(np.zeros(3), 0.0, ETA_FOLDED, on_ground=True)
    return plant


def run_until(twin: RealtimeTwin, t_s: float, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while twin.time_s < t_s:
        twin.check()
        assert time.monotonic() < deadline, f"twin did not reach t = {t_s} s"
        time.sleep(0.002)


def test_loops_run_at_their_rates_before_the_step():
    twin = RealtimeTwin(grounded_plant(), realtime=False)
    calls: dict[str, list[float]] = {"a": [], "b": [], "c": []}
    mismatches = []

    def make(name):
        def loop(t_s, plant):
            calls[name].append(t_s)
            if abs(plant.data.time - t_s) > 1e-12 or abs(twin.snapshot().t_s - t_s) > 1e-12:
                mismatches.append((name, t_s))
        return loop

    twin.add_loop(250.0, make("a"), name="a")
    twin.add_loop(120.0, make("b"), name="b")  # not a divisor of 1 kHz
    twin.add_loop(1000.0, make("c"), name="c")
    with twin:
        run_until(twin, 2.0)
    t_end = twin.time_s
    assert mismatches == []  # called with the plant's time, before the step, snapshot current
    for name, rate in (("a", 250.0), ("b", 120.0), ("c", 1000.0)):
        assert abs(len(calls[name]) - rate * t_end) <= 2, name
        assert calls[name][0] == 0.0
        intervals = np.diff(calls[name])
        assert abs(intervals.mean() - 1.0 / rate) < 1e-5, name
        assert intervals.max() - intervals.min() <= 1.0e-3 + 1e-9  # jitter: one physics step
    assert twin.loop_calls() == {n: len(c) for n, c in calls.items()}
    assert twin.steps == round(t_end * 1000.0)


def test_a_loop_that_returns_true_has_ended_and_the_snapshot_is_the_plant_state():
    plant = grounded_plant()
    twin = RealtimeTwin(plant, realtime=False)
    ended_at, differences = [], []

    def ends_at_its_third_call(t_s, plant):
        ended_at.append(t_s)
        return len(ended_at) == 3

    def compare(t_s, plant):
        snap, truth = twin.snapshot(), plant.state()
        differences.append(max(float(np.max(np.abs(getattr(snap, f) - getattr(truth, f))))
                               for f in ("p_W_B", "quat_W_B_wxyz", "v_W_B", "omega_B",
                                         "eta_rad", "eta_dot_rad_s", "p_W_E")))

    twin.add_loop(100.0, ends_at_its_third_call, name="ends")
    twin.add_loop(50.0, compare, name="compare")
    plant.set_joint_torques([0.5, -0.5, 0.5])  # the arm swings: the state changes every step
    with twin:
        run_until(twin, 0.5)
    assert ended_at == pytest.approx([0.0, 0.01, 0.02])
    calls = twin.loop_calls()
    assert calls["ends"] == 3 and calls["compare"] >= 25
    assert max(differences) == 0.0  # in a loop: the state at t_s, built from the record


def test_simulated_time_tracks_wall_time_in_realtime_mode():
    # a generous max_lag_s: scheduler hiccups of a shared machine are caught up, not dropped
    twin = RealtimeTwin(grounded_plant(), realtime=True, max_lag_s=0.5)
    with twin:
        time.sleep(0.2)
        wall0, sim0 = time.perf_counter(), twin.time_s
        time.sleep(1.5)
        wall1, sim1 = time.perf_counter(), twin.time_s
    assert twin.overruns == 0
    assert (sim1 - sim0) == pytest.approx(wall1 - wall0, rel=0.03)


def test_a_late_thread_counts_an_overrun_and_resynchronizes():
    twin = RealtimeTwin(grounded_plant(), realtime=True, max_lag_s=0.05)
    stalled = threading.Event()

    def stall(t_s, plant):
        if t_s >= 0.1 and not stalled.is_set():
            stalled.set()
            time.sleep(0.3)

    twin.add_loop(100.0, stall)
    with twin:
        time.sleep(0.8)
    assert twin.overruns >= 1
    # the stall is lost, not caught up: simulated time lags the wall clock by about its length
    assert 0.2 < 0.8 - twin.time_s < 0.6


def test_an_exception_in_a_loop_stops_the_thread_and_surfaces_from_stop():
    twin = RealtimeTwin(grounded_plant(), realtime=False)

    def broken(t_s, plant):
        if t_s >= 0.05:
            raise ValueError("controller exploded")

    twin.add_loop(100.0, broken, name="broken_loop")
    twin.start()
    deadline = time.monotonic() + 5.0
    while twin.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not twin.running
    with pytest.raises(TwinFailure, match="broken_loop") as info:
        twin.check()
    assert isinstance(info.value.__cause__, ValueError)
    assert "t = 0.05" in str(info.value)
    with pytest.raises(TwinFailure, match="controller exploded"):
        twin.stop()
    with pytest.raises(TwinFailure):  # never silent, however often asked
        twin.stop()


def test_a_mujoco_warning_stops_the_thread_with_context(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends the warning to ./MUJOCO_LOG.TXT
    twin = RealtimeTwin(grounded_plant(), realtime=False)

    def kick(t_s, plant):
        if t_s >= 0.01:
            plant.data.qvel[:] = 1e30  # diverges: MuJoCo warns and would reset silently

    twin.add_loop(1000.0, kick)
    twin.start()
    deadline = time.monotonic() + 5.0
    while twin.running and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(TwinFailure, match="in step: RuntimeError"):
        twin.stop()


def test_stop_is_idempotent_and_the_twin_is_a_context_manager():
    twin = RealtimeTwin(grounded_plant(), realtime=True)
    with twin:
        assert twin.running
        time.sleep(0.05)
    assert not twin.running
    twin.stop()
    twin.stop()
    with pytest.raises(RuntimeError, match="already started"):
        twin.start()


def test_snapshot_is_a_consistent_copy():
    plant = grounded_plant()
    twin = RealtimeTwin(plant, realtime=False)
    with twin:
        run_until(twin, 0.1)
        snap = twin.snapshot()
        p = snap.p_W_B.copy()
        time.sleep(0.05)
        assert snap.t_s < twin.time_s
        np.testing.assert_array_equal(snap.p_W_B, p)  # never written after publication
        assert snap.p_W_B is not plant.data.qpos


def test_validation():
    plant = TwinPlant()
    with pytest.raises(ValueError, match="physics_hz"):
        RealtimeTwin(plant, physics_hz=500.0)
    twin = RealtimeTwin(plant)
    with pytest.raises(ValueError, match="rate_hz"):
        twin.add_loop(2000.0, lambda t, p: None)
    with pytest.raises(ValueError, match="rate_hz"):
        twin.add_loop(0.0, lambda t, p: None)
    with pytest.raises(ValueError, match="eta_rad"):
        hold_joints(twin, [0.0, 0.5], kp=10.0, kd=1.0)


def test_hold_joints_holds_the_arm_against_gravity():
    plant = TwinPlant()
    plant.place(np.array([0.0, 0.0, 1.0]), 0.0, ETA_FOLDED)

    def hover(t_s, p):  # keep the base up so only the joints move
        p.data.qvel[:6] = 0.0
        p.data.qpos[:3] = (0.0, 0.0, 1.0)

    twin = RealtimeTwin(plant, realtime=False)
    twin.add_loop(1000.0, hover)
    hold_joints(twin, ETA_FOLDED, kp=30.0, kd=1.0)
    with twin:
        run_until(twin, 1.5)
    # gravity torque on joint 2 is about 0.33 N·m: a 30 N·m/rad PD sags by about 0.01 rad
    np.testing.assert_allclose(twin.snapshot().eta_rad, ETA_FOLDED, atol=0.03)
