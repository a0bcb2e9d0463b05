"""The XM430 bus driver (the real dynamixel_sdk) against the twin's Protocol 2.0 bus emulator on
a pseudo-terminal, with the MuJoCo arm behind it, in real time. No ROS."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from aerial_manip_ros.core.arm_control import ArmControlConfig, ArmController
from aerial_manip_ros.drivers.xm430_bus import (
    Xm430Bus,
    Xm430BusConfig,
    Xm430BusError,
    Xm430BusRunner,
    Xm430JointConfig,
)
from aerial_manip_ros.drivers.xm430_table import decode_hardware_error
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.realtime import RealtimeTwin

# Real time on a shared 2-core machine: a reply can miss its window when the host stalls (up to
# ~150 ms seen here); such a test is retried, never loosened.
pytestmark = [pytest.mark.twin, pytest.mark.flaky(reruns=2)]

ETA0 = np.array([0.0, 0.5, 1.0])
# servo id -> (joint index, Present Position at η = 0, direction): joint 3's servo is mounted
# the other way round, so the mapping's sign is exercised
MAPPING = {1: (0, 2048, 1), 2: (1, 1024, 1), 3: (2, 3072, -1)}
# tuned arm gains: the paper's k9 = k10 = 1, γ_N = 1 are too soft for ≤ 2° (about 7–8° RMSE on
# this arm); stiffer ones (5, γ_N 40) ring through the 100 Hz bus loop
ARM_GAINS = ArmControlConfig(k9=(4.0, 3.0, 3.0), k10=(4.0, 3.0, 3.0), gamma_N=20.0,
                             gamma_I_eta=1.0)


def bus_config(port: str, **options) -> Xm430BusConfig:
    joints = tuple(Xm430JointConfig(name=f"joint{i}", servo_id=sid, limits_rad=(-3.0, 3.0),
                                    zero_offset_ticks=offset, direction=direction)
                   for sid, (i, offset, direction) in ((s, m) for s, m in MAPPING.items()))
    return Xm430BusConfig(port=port, joints=tuple(sorted(joints, key=lambda j: j.servo_id)),
                          **options)


@contextlib.contextmanager
def arm_twin() -> Iterator[tuple[RealtimeTwin, DxlBusEmulator]]:
    plant = TwinPlant()
    plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
    twin = RealtimeTwin(plant)
    emulator = DxlBusEmulator(DxlBusEmulatorConfig(), twin, MAPPING)
    twin.start()
    emulator.start()
    try:
        yield twin, emulator
    finally:
        emulator.stop()
        twin.stop()


def reference(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth joint trajectory about ETA0 (rad, rad/s, rad/s²), ramped in over 1 s."""
    amp, w = np.array([0.4, 0.3, 0.3]), 2 * np.pi * np.array([0.2, 0.25, 0.3])
    ramp = min(t, 1.0) ** 2 * (3 - 2 * min(t, 1.0))  # smoothstep: starts at rest
    return ETA0 + ramp * amp * np.sin(w * t), ramp * amp * w * np.cos(w * t), \
        -ramp * amp * w * w * np.sin(w * t)


@pytest.mark.slow
def test_the_core_arm_controller_tracks_a_joint_trajectory_within_2_degrees():
    errors = []
    with arm_twin() as (twin, emulator):
        # this shared machine stalls processes for up to ~150 ms: a watchdog that long on the
        # rig would be too slow, here a shorter one trips on the host's stalls, not on a bug
        bus = Xm430Bus(bus_config(emulator.port_path, bus_watchdog_ms=1000))
        bus.open()
        try:
            ctl = ArmController(ARM_GAINS)
            t0 = time.monotonic()
            deadline = t0
            while (t := time.monotonic() - t0) < 12.0:
                eta_d, eta_dot_d, eta_ddot_d = reference(t)
                # the controller runs inside the cycle: read, τ, write, one 10 ms period
                reading = bus.cycle(lambda r, ref=(eta_d, eta_dot_d, eta_ddot_d):
                                    ctl.step(0.01, r.eta_rad, r.eta_dot_rad_s, *ref))
                if t > 2.0:
                    errors.append(reading.eta_rad - eta_d)
                deadline += 0.01
                time.sleep(max(0.0, deadline - time.monotonic()))
            state = bus.state()
            # a stalled host misses a reply now and then: retried, else the joint is stale
            assert max(state.failures) <= 0.02 * state.cycles, state
        finally:
            bus.close()
        twin.check()
    rmse_deg = np.degrees(np.sqrt(np.mean(np.array(errors) ** 2, axis=0)))
    print(f"joint RMSE {np.round(rmse_deg, 2)} deg")
    assert np.all(rmse_deg <= 2.0), f"joint RMSE {rmse_deg} deg"


def test_a_keyboard_interrupt_mid_cycle_leaves_goal_current_0_and_torque_off():
    with arm_twin() as (_twin, emulator):
        runner = Xm430BusRunner(Xm430Bus(bus_config(emulator.port_path)), 100.0)
        runner.start()
        runner.set_torque([0.3, 0.5, -0.4])
        time.sleep(0.3)
        assert all(s.torque_enabled for s in emulator.status().servos.values())
        # Ctrl-C lands in the bus thread while it is inside a cycle
        thread = next(t for t in threading.enumerate() if t is runner._thread)
        import ctypes

        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread.ident),
                                                   ctypes.py_object(KeyboardInterrupt))
        thread.join(5.0)
        runner.stop()
        status = emulator.status()
        for sid, servo in status.servos.items():
            assert not servo.torque_enabled, sid
            assert servo.goal_current == 0, sid


# --- the driver against the emulator (no controller): start-up, faults ------------------------


@contextlib.contextmanager
def bus_only(**options) -> Iterator[tuple[DxlBusEmulator, Xm430Bus]]:
    """The emulator without MuJoCo (its internal joint model) and an opened bus."""
    with DxlBusEmulator(DxlBusEmulatorConfig(), None, MAPPING) as emulator:
        bus = Xm430Bus(bus_config(emulator.port_path, **options))
        try:
            yield emulator, bus
        finally:
            bus.close()


def test_start_up_configures_every_register_in_a_legal_order():
    with bus_only() as (emulator, bus):
        bus.open()
        status = emulator.status()
    for sid in MAPPING:
        writes = [(w.address, w.value) for w in status.writes if w.dxl_id == sid]
        addresses = [a for a, _ in writes]
        for register in (9, 11, 38, 98, 102, 64):
            assert register in addresses, (sid, register)
        torque_on = max(i for i, (a, v) in enumerate(writes) if a == 64 and v == 1)
        # EEPROM (Return Delay 9, Operating Mode 11, Current Limit 38) only with the torque off,
        # and Goal Current 0 after the mode switch, before the torque goes on
        for register in (9, 11, 38):
            assert max(i for i, (a, _) in enumerate(writes) if a == register) < torque_on
        assert (9, 0) in writes and (11, 0) in writes
        goal_zero = max(i for i, (a, v) in enumerate(writes) if a == 102 and v == 0)
        assert max(i for i, (a, _) in enumerate(writes) if a == 11) < goal_zero < torque_on
        servo = status.servos[sid]
        assert servo.torque_enabled and servo.operating_mode == 0 and servo.return_delay_time == 0


def test_a_missing_id_is_refused_naming_it():
    with bus_only() as (emulator, bus):
        emulator.set_present(2, False)
        with pytest.raises(Xm430BusError, match="2") as err:
            bus.open()
        assert err.value.servo_id == 2


def test_a_lost_reply_is_retried_then_stale_then_torque_off_after_n():
    with bus_only(max_consecutive_failures=3) as (emulator, bus):
        bus.open()
        emulator.drop_replies(3, count=1)  # one lost reply: the retry in the same cycle gets it
        reading = bus.cycle([0.0, 0.0, 0.0])
        assert not any(reading.stale) and bus.state().read_retries >= 1
        emulator.drop_replies(3, count=None)  # servo 3 answers nothing any more
        reading = bus.cycle([0.0, 0.0, 0.0])
        assert reading.stale == (False, False, True)
        with pytest.raises(Xm430BusError) as err:
            for _ in range(5):
                bus.cycle([0.0, 0.0, 0.0])
        assert err.value.servo_id == 3
        emulator.clear_faults()
        status = emulator.status()
        assert not any(s.torque_enabled for s in status.servos.values())


def test_a_corrupt_reply_is_retried_and_a_hardware_error_is_decoded():
    with bus_only(error_poll_hz=50.0) as (emulator, bus):
        bus.open()
        emulator.corrupt_replies(1, count=1)
        assert not any(bus.cycle([0.0, 0.0, 0.0]).stale)
        emulator.raise_hardware_error(2, 0b100000)  # overload
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and not bus.state().hardware_error[1]:
            bus.cycle([0.0, 0.0, 0.0])
            time.sleep(0.01)
        assert bus.state().hardware_error[1] & 0b100000
        assert "overload" in " ".join(decode_hardware_error(bus.state().hardware_error[1])).lower()


def test_a_servo_restarted_while_limp_is_configured_again_before_its_torque_goes_on():
    # after a power-on the XM430's Goal Current is its Current Limit: torque on without the
    # start-up configuration would give the joint full current
    with bus_only() as (emulator, bus):
        runner = Xm430BusRunner(bus, 100.0)
        runner.open()  # configured, torque off (a managed node's configure)
        try:
            emulator.lose_power(2, 0.05)
            time.sleep(0.2)
            # power-on value: Current Limit (38), 669 for the 1.8 A configured (EEPROM, kept)
            assert emulator.status().servos[2].goal_current == 669
            n = len(emulator.status().writes)
            runner.activate()
            writes = [(w.address, w.value) for w in emulator.status().writes[n:]
                      if w.dxl_id == 2]
            torque_on = writes.index((64, 1))
            assert (102, 0) in writes[:torque_on] and (98, 5) in writes[:torque_on]
            assert all(a != 102 or v == 0 for a, v in writes[:torque_on])
            time.sleep(0.1)
            assert runner.latest().ok and emulator.torque_enabled(2)
        finally:
            runner.stop()
        assert not emulator.any_torque_enabled()
