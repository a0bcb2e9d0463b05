"""Fault cases: arm_bus — the real bus driver against the emulated servos, the MuJoCo arm behind.

Every case runs the real :class:`~aerial_manip_ros.drivers.xm430_bus.Xm430BusRunner`
(dynamixel_sdk, 100 Hz) against a :class:`~aerial_manip_ros.twin.dxl_emulator.DxlBusEmulator`
on its pseudo-terminal, whose currents drive the joints of the MuJoCo plant (the vehicle on the
ground, the arm at ``ETA0``). The core arm controller holds the arm at ``ETA0`` inside each
cycle (read, control, write), the last torque again while a joint is stale, as the arm
controller node does. The fault is injected by name with :meth:`DxlBusEmulator.inject` (what
the twin's parameter calls); the case reads the driver's reaction from its readings, its
state (``problems``, ``events``) and the runner, and the outcome from the emulator.

Nothing lost means: after the runner stopped no servo has its torque on; no Goal Current the
servos received lay beyond ±Current Limit (the emulator logs every one); the controller gave no
non-finite torque (the driver would have written 0 and counted it). Each case cleans up its
runner, emulator and twin whatever happens.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from ..core.arm_control import ArmControlConfig, ArmController
from ..drivers.xm430_bus import (
    JointReading,
    Xm430Bus,
    Xm430BusConfig,
    Xm430BusError,
    Xm430BusRunner,
    Xm430BusState,
    Xm430JointConfig,
)
from ..twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig, DxlBusEmulatorStatus
from ..twin.plant import TwinPlant
from ..twin.realtime import RealtimeTwin
from .base import CaseContext, FaultCase, Outcome, expect

ETA0 = np.array([0.0, 0.5, 1.0])
"""The pose held (rad)."""
MAPPING = {1: (0, 2048, 1), 2: (1, 1024, 1), 3: (2, 3072, -1)}
"""servo id → (joint index, Present Position at η = 0, direction); joint 3's servo mounted the
other way round."""
GAINS = ArmControlConfig(k9=(4.0, 3.0, 3.0), k10=(4.0, 3.0, 3.0), gamma_N=20.0, gamma_I_eta=1.0)
"""The arm gains tuned on the twin (README, "The arm bus")."""
RATE_HZ = 100.0
SETTLE_S = 0.3  # held before the fault


@dataclass
class _Run:
    """One rig: the twin, the emulator, the runner and what the bus thread saw."""

    twin: RealtimeTwin
    emulator: DxlBusEmulator
    controller: ArmController
    readings: list[JointReading] = field(default_factory=list)
    stall_s: float = 0.0  # the next cycle's controller sleeps this long (once)
    watch: int | None = None  # servo whose reports the bus thread checks against the emulator
    watch_from_s: float = float("inf")
    healthy_but_limp: int = 0  # readings of ``watch`` fresh and ok while its torque was off
    runner: Xm430BusRunner | None = None
    final: DxlBusEmulatorStatus | None = None  # after the runner stopped
    torque_left_on: list[int] = field(default_factory=list)
    _tau: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def control(self, reading: JointReading) -> np.ndarray:
        if self.stall_s:
            stall, self.stall_s = self.stall_s, 0.0
            time.sleep(stall)
        if any(reading.stale):
            return self._tau
        zero = np.zeros(3)
        self._tau = self.controller.step(1.0 / RATE_HZ, reading.eta_rad, reading.eta_dot_rad_s,
                                         ETA0, zero, zero)
        return self._tau

    def on_cycle(self, reading: JointReading) -> None:
        self.readings.append(reading)
        sid = self.watch
        if sid is not None and reading.stamp_s > self.watch_from_s:
            k = list(MAPPING).index(sid)
            if not reading.stale[k] and reading.ok and not self.emulator.torque_enabled(sid):
                self.healthy_but_limp += 1

    def state(self) -> Xm430BusState:
        return self.runner.state().bus

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Until ``predicate()`` holds (generous deadlines: a shared machine stalls)."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def hold(self, seconds: float) -> None:
        time.sleep(seconds)

    def events(self) -> list[str]:
        return [e.text for e in self.state().events]

    def after(self, t_s: float) -> list[JointReading]:
        return [r for r in list(self.readings) if r.stamp_s > t_s]


def _bus_config(port: str, current_limits_A: dict[int, float] | None = None,
                **options) -> Xm430BusConfig:
    limits = current_limits_A or {}
    joints = tuple(Xm430JointConfig(name=f"joint{i + 1}", servo_id=sid, limits_rad=(-3.0, 3.0),
                                    zero_offset_ticks=offset, direction=direction,
                                    current_limit_A=limits.get(sid, 1.8))
                   for sid, (i, offset, direction) in MAPPING.items())
    return Xm430BusConfig(port=port, joints=joints, **options)


@contextlib.contextmanager
def _rig(**bus_options) -> Iterator[_Run]:
    """The twin, the emulator and the runner holding ``ETA0`` (cycling when entered); on exit
    the runner stopped first, then what the servos were left with recorded, then the rest."""
    plant = TwinPlant()
    plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
    twin = RealtimeTwin(plant)
    emulator = DxlBusEmulator(DxlBusEmulatorConfig(), twin, MAPPING)
    run = _Run(twin, emulator, ArmController(GAINS))
    twin.start()
    try:
        emulator.start()
        try:
            run.runner = Xm430BusRunner(
                Xm430Bus(_bus_config(emulator.port_path, **bus_options)), RATE_HZ,
                command_timeout_s=None, control=run.control, on_cycle=run.on_cycle)
            try:
                run.runner.start()
                run.hold(SETTLE_S)
                yield run
            finally:
                run.runner.stop()
                run.final = emulator.status()
                run.torque_left_on = [sid for sid, s in run.final.servos.items()
                                      if s.torque_enabled]
        finally:
            emulator.stop()  # raises if its thread failed
    finally:
        twin.stop()
    twin.check()


def _lost(run: _Run) -> list[str]:
    """What was lost: a servo left with torque on, a Goal Current beyond ±Current Limit, a
    non-finite torque."""
    lost = [f"servo {sid} left with its torque on after the stop" for sid in run.torque_left_on]
    for sid, servo in run.final.servos.items():
        goals = servo.goal_currents
        if goals.beyond_limit:
            lost.append(f"servo {sid}: {goals.beyond_limit} Goal Current(s) beyond ±Current "
                        f"Limit (lowest {goals.lowest}, highest {goals.highest})")
    state = run.runner.state().bus
    if state is not None and state.nonfinite_commands:
        lost.append(f"{state.nonfinite_commands} non-finite torques (written as 0)")
    return lost


def _details(run: _Run, **extra) -> dict:
    state = run.runner.state()
    bus = state.bus
    return {"cycles": state.cycles, "late_ticks": state.late_ticks,
            "max_cycle_ms": 1e3 * state.max_cycle_s,
            "events": [e.text for e in bus.events] if bus else [],
            "goal_currents": {sid: s.goal_currents._asdict()
                              for sid, s in run.final.servos.items()},
            **extra}


def _max_stale_run(readings: list[JointReading], k: int) -> int:
    """The longest run of consecutive readings in which joint ``k`` was stale."""
    longest = current = 0
    for r in readings:
        current = current + 1 if r.stale[k] else 0
        longest = max(longest, current)
    return longest


def _held(readings: list[JointReading], joints: list[int]) -> float:
    """The largest |η − ETA0| (rad) of ``joints`` over fresh ``readings``."""
    errors = [abs(r.eta_rad[k] - ETA0[k]) for r in readings for k in joints if not r.stale[k]]
    return max(errors, default=float("nan"))


def _stop_case(what: str, inject: str, sid: int) -> Callable[[CaseContext], Outcome]:
    """A servo that stays silent: stale, then the bus stops with every torque off."""

    def run_case(ctx: CaseContext) -> Outcome:
        k = list(MAPPING).index(sid)
        with _rig() as run:
            budget = run.runner.bus.config.max_consecutive_failures
            t0 = time.monotonic()
            run.emulator.inject(inject)
            stopped = run.wait(lambda: not run.runner.running, 3.0)
            stop_s = time.monotonic() - t0
        err = run.runner.last_error
        stale = _max_stale_run(run.after(t0), k)
        named = isinstance(err, Xm430BusError) and err.servo_id == sid
        observed = (f"joint{k + 1} stale {stale} cycles, then the bus stopped ({stop_s:.2f} s "
                    f"after the fault) naming servo {sid}; torque off on "
                    f"{3 - len(run.torque_left_on)} of 3 servos" if stopped and named
                    else f"bus {'stopped' if stopped else 'still running'}: {err}")
        return expect(observed, [
            (stopped, "the bus stopped"),
            (named, f"the error names servo {sid}"),
            (stale == budget - 1, f"stale for {budget - 1} cycles before the stop at the "
                                  f"{budget}th (saw {stale})"),
            (not run.torque_left_on, "torque off on every servo")],
            lost=_lost(run), **_details(run, error=str(err), stop_s=stop_s, what=what))

    return run_case


def _crc(ctx: CaseContext) -> Outcome:
    with _rig() as run:
        before = run.state()
        t0 = time.monotonic()
        run.emulator.inject("crc:all:0.05")
        run.hold(2.0)
        running = run.runner.running
        state = run.state()
        readings = run.after(t0)
    corrupt = state.corrupt_replies - before.corrupt_replies
    retries = state.read_retries - before.read_retries
    stale = sum(sum(r.stale) for r in readings)
    error = _held([r for r in readings if r.stamp_s > t0 + 1.0], [0, 1, 2])  # settled
    observed = (f"{corrupt} CRC errors in {len(readings)} cycles: {retries} reads repeated in "
                f"their cycle, {stale} stale joint-cycles; the bus kept running, the arm held "
                f"within {error:.3f} rad")
    return expect(observed, [
        (running, "the bus kept running"),
        (corrupt >= 10, "CRC errors counted in the state"),
        (retries >= 10, "the reads repeated within their cycle"),
        (stale <= 0.05 * 3 * len(readings), "few stale joint-cycles (≤ 5 %)"),
        (error < 0.03, "the arm held within 0.03 rad (its last second)")],
        lost=_lost(run), **_details(run, corrupt_replies=corrupt, read_retries=retries,
                                    stale_joint_cycles=stale, max_error_rad=error))


def _overload(ctx: CaseContext, reboot: bool) -> Outcome:
    with _rig(reboot_on_error=reboot) as run:
        run.emulator.inject("overload:2")
        if reboot:
            seen = run.wait(lambda: run.state().recoveries >= 1, 3.0)
        else:
            seen = run.wait(lambda: run.state().hardware_error[1] & 0x20, 2.0)
        run.hold(0.3)
        state = run.state()
        running = run.runner.running
        servos = run.emulator.status().servos
        last = run.readings[-1]
    reboots = run.final.instructions.get("reboot", 0)
    problems = [p for p in state.problems if p.name == "joint2"]
    if reboot:
        observed = (f"servo 2 rebooted ({reboots} REBOOT), configured again, torque "
                    f"{'on' if servos[2].torque_enabled else 'off'}, error "
                    f"0x{state.hardware_error[1]:02X}; the bus kept running")
        checks = [(seen, "recovered"), (reboots == 1, "one REBOOT"),
                  (servos[2].torque_enabled and state.hardware_error[1] == 0,
                   "servo 2 torque on again, its error cleared"), (last.ok, "healthy again")]
    else:
        observed = (f"servo 2's torque off by the servo, reported: "
                    f"{problems[0].text if problems else 'nothing'}; {reboots} REBOOT; the "
                    f"others held, the bus kept running")
        checks = [(seen, "the overload seen"),
                  (bool(problems) and problems[0].severe and "latched until REBOOT"
                   in problems[0].text, "reported as a latched error (severe)"),
                  (not servos[2].torque_enabled and not last.torque_enabled[1],
                   "servo 2 torque off, and the reading says so"),
                  (reboots == 0, "no REBOOT (reboot_on_error is false)"),
                  (servos[1].torque_enabled and servos[3].torque_enabled,
                   "servos 1 and 3 still on")]
    return expect(observed, [*checks, (running, "the bus kept running")], lost=_lost(run),
                  **_details(run, reboots=reboots))


def _power_loss(ctx: CaseContext, recover: bool) -> Outcome:
    with _rig(max_consecutive_failures=100, recover_power_loss=recover) as run:
        run.watch, run.watch_from_s = 2, time.monotonic() + 0.5
        t0 = time.monotonic()
        run.emulator.inject("power_loss:2:0.5")
        seen = run.wait(lambda: run.state().restarts >= 1, 3.0)
        run.hold(0.5)
        state = run.state()
        running = run.runner.running
        servo2 = run.emulator.status().servos[2]
        readings = run.after(t0)
    stale = _max_stale_run(readings, 1)
    event = next((e for e in state.events if "servo restarted" in e.text), None)
    # the cycles in which servo 2 answered again before the driver said "restarted"
    answered = [r for r in readings if not r.stale[1] and r.stamp_s > t0 + 0.4]
    late = sum(1 for r in answered if event is not None and r.stamp_s <= event.stamp_s)
    problems = [p for p in state.problems if p.name == "joint2"]
    if recover:
        outcome = (f"configured again, torque {'on' if servo2.torque_enabled else 'off'} "
                   f"({state.recoveries} recovery)")
        checks = [(state.recoveries == 1 and servo2.torque_enabled and readings[-1].ok,
                   "recovered: configured again, torque on")]
    else:
        outcome = (f"left limp ({problems[0].text if problems else 'not reported'})")
        checks = [(bool(problems) and problems[0].severe and not servo2.torque_enabled
                   and all(r.restarted[1] for r in readings[-10:]),
                   "left limp, reported (severe) until the next torque-on")]
    observed = (f"joint2 stale {stale} cycles, then 'torque off: servo restarted' in the "
                f"{'first' if late == 1 else f'{late}th'} cycle it answered; {outcome}; "
                f"{run.healthy_but_limp} reading(s) called it healthy while limp; the bus kept "
                f"running")
    return expect(observed, [
        (seen and event is not None, "the restart seen"),
        (stale >= 20, "stale while without power"),
        (late <= 2, "seen within two cycles of its first answer"),
        (run.healthy_but_limp == 0, "never reported healthy while limp"),
        (running, "the bus kept running"), *checks],
        lost=_lost(run), **_details(run, stale_cycles=stale, cycles_to_detect=late,
                                    healthy_but_limp=run.healthy_but_limp))


def _input_voltage(ctx: CaseContext) -> Outcome:
    with _rig(reboot_on_error=True) as run:
        run.emulator.inject("input_voltage:1")
        seen = run.wait(lambda: run.state().hardware_error[0] == 0x01, 2.0)
        received = run.emulator.status().servos[1].goal_currents.received
        run.hold(0.5)
        state = run.state()
        running = run.runner.running
        servo1 = run.emulator.status().servos[1]
        readings = list(run.readings)
    reboots = run.final.instructions.get("reboot", 0)
    commanded = servo1.goal_currents.received - received
    problems = [p for p in state.problems if p.name == "joint1"]
    observed = (f"reported: {problems[0].text if problems else 'nothing'}; torque "
                f"{'on' if servo1.torque_enabled else 'off'}, {commanded} Goal Currents "
                f"written to it since, {reboots} REBOOT (reboot_on_error: true)")
    return expect(observed, [
        (seen, "the error bit seen"),
        (bool(problems) and not problems[0].severe, "reported as a warning, not severe"),
        (servo1.torque_enabled and readings[-1].torque_enabled[0], "its torque stays on"),
        (commanded >= 20, "the servo kept being commanded"),
        (reboots == 0, "not rebooted"),
        (running, "the bus kept running")],
        lost=_lost(run), **_details(run, reboots=reboots))


def _replug(ctx: CaseContext) -> Outcome:
    with _rig(max_consecutive_failures=10) as run:
        t0 = time.monotonic()
        run.emulator.inject("unplug:3")
        time.sleep(0.03)
        run.emulator.inject("replug:3")
        seen = run.wait(lambda: run.state().restarts >= 1, 2.0)
        run.hold(0.3)
        state = run.state()
        running = run.runner.running
        servo3 = run.emulator.status().servos[3]
        readings = run.after(t0)
    stale = _max_stale_run(readings, 2)
    observed = (f"joint3 stale {stale} cycles (budget 10), the restart seen "
                f"({'; '.join(e for e in (e.text for e in state.events) if 'servo 3' in e)}); "
                f"torque {'on' if servo3.torque_enabled else 'off'}, the bus kept running")
    return expect(observed, [
        (seen, "the restart seen"),
        (state.recoveries == 1 and servo3.torque_enabled and readings[-1].ok,
         "configured again, torque on"),
        (running, "the bus kept running")], lost=_lost(run), **_details(run, stale_cycles=stale))


def _saturation(ctx: CaseContext) -> Outcome:
    # a Current Limit of 0.15 A on joint 2 cannot hold the arm against gravity
    with _rig(current_limits_A={2: 0.15}) as run:
        seen = run.wait(lambda: any("saturated" in p.text for p in run.state().problems), 3.0)
        run.hold(0.3)
        state = run.state()
        running = run.runner.running
        last = run.readings[-1]
    problems = [p for p in state.problems if "saturated" in p.text]
    observed = (f"reported: {problems[0].text if problems else 'nothing'}; the bus kept "
                f"running (joint2 at {last.eta_rad[1]:.2f} rad)")
    return expect(observed, [
        (seen and problems[0].name == "joint2" and not problems[0].severe,
         "joint2 reported saturated (a warning)"),
        (last.saturated_s[1] > 1.0, "saturated for more than 1 s"),
        (running, "the bus kept running")], lost=_lost(run),
        **_details(run, saturated_s=float(last.saturated_s[1])))


def _host_stall(ctx: CaseContext) -> Outcome:
    with _rig(bus_watchdog_ms=100) as run:
        tripped: set[int] = set()
        done = threading.Event()
        run.stall_s = 0.3

        def look() -> None:  # what the servos do while the host is stopped
            deadline = time.monotonic() + 1.0
            while not done.is_set() and time.monotonic() < deadline:
                tripped.update(s for s, v in run.emulator.status().servos.items()
                               if v.bus_watchdog == -1 and v.applied_current_A == 0.0)
                time.sleep(0.02)

        watcher = threading.Thread(target=look, name="stall-watch")
        watcher.start()
        seen = run.wait(lambda: run.state().watchdog_rearms >= 3, 3.0)
        done.set()
        watcher.join()
        run.hold(0.3)
        state = run.state()
        running = run.runner.running
        servos = run.emulator.status().servos
        last = run.readings[-1]
    reboots = run.final.instructions.get("reboot", 0)
    rearmed = [e for e in state.events if "re-armed" in e.text]
    observed = (f"servos {sorted(tripped)} stopped by their watchdog during the stall; the "
                f"driver re-armed {state.watchdog_rearms} ({rearmed[0].text if rearmed else '-'})"
                f", {reboots} REBOOT; the bus kept running")
    return expect(observed, [
        (tripped == {1, 2, 3}, "every servo stopped by its watchdog during the stall"),
        (seen and len(rearmed) >= 3, "re-armed and said so"),
        (reboots == 0, "no REBOOT"),
        (all(s.bus_watchdog == 5 and s.torque_enabled for s in servos.values()) and last.ok,
         "watchdogs armed again, torque on, healthy"),
        (running, "the bus kept running")], lost=_lost(run), **_details(run, reboots=reboots))


CASES: tuple[FaultCase, ...] = (
    FaultCase("arm_bus.no_reply", "servo 2 answers nothing (no_reply:2)",
              "joint2 stale, then after max_consecutive_failures (5) the bus stops: torque off "
              "on every servo, the error names servo 2",
              _stop_case("no reply", "no_reply:2", 2)),
    FaultCase("arm_bus.crc_5pct", "5 % of every servo's replies with a bad CRC, sustained "
                                  "(crc:all:0.05)",
              "each lost reply read again in its cycle; the bus keeps running, the arm held; "
              "CRC errors counted in the state", _crc),
    FaultCase("arm_bus.overload", "servo 2 overload: Hardware Error Status bit 5, in its "
                                  "Shutdown set (overload:2)",
              "torque off by the servo; reported as a latched error (ERROR), no REBOOT "
              "(reboot_on_error: false); the others held", lambda ctx: _overload(ctx, False)),
    FaultCase("arm_bus.overload_reboot", "servo 2 overload with reboot_on_error: true",
              "Goal Currents 0, REBOOT, start-up configuration again, torque on",
              lambda ctx: _overload(ctx, True)),
    FaultCase("arm_bus.power_loss", "servo 2 without power for 0.5 s, back with its torque off "
                                    "and its RAM at the defaults (power_loss:2:0.5)",
              "stale while silent; 'torque off: servo restarted' in the cycle it answers "
              "(Realtime Tick); configured again, torque on (recover_power_loss: true)",
              lambda ctx: _power_loss(ctx, True)),
    FaultCase("arm_bus.power_loss_limp", "servo 2 without power for 0.5 s, "
                                         "recover_power_loss: false",
              "'torque off: servo restarted' reported (ERROR) and left limp until the next "
              "activate; never reported healthy", lambda ctx: _power_loss(ctx, False)),
    FaultCase("arm_bus.input_voltage", "servo 1 input voltage error: Hardware Error Status bit "
                                       "0, not in its Shutdown set 0x34 (input_voltage:1)",
              "reported (WARN), not a shutdown: torque stays on, still commanded, not rebooted "
              "(even with reboot_on_error: true)", _input_voltage),
    FaultCase("arm_bus.unplug", "servo 3 unplugged for good (unplug:3)",
              "joint3 stale, then after 5 cycles the bus stops: torque off on every servo",
              _stop_case("unplugged", "unplug:3", 3)),
    FaultCase("arm_bus.replug", "servo 3 unplugged and plugged in again 30 ms later, within "
                                "the failure budget (unplug:3, replug:3)",
              "stale, then its restart seen at once: reported, configured again, torque on",
              _replug),
    FaultCase("arm_bus.saturation", "joint2's Current Limit (0.15 A) too small to hold the arm: "
                                    "the command saturated for more than 1 s",
              "reported (WARN): 'joint2: current limit saturated for 1.x s'; the bus keeps "
              "running", _saturation),
    FaultCase("arm_bus.host_stall", "the bus thread stopped 0.3 s, bus_watchdog_ms 100",
              "the servos stop (watchdog); after the stall the driver re-arms the watchdogs "
              "(no REBOOT) and says so; the bus keeps running", _host_stall),
)
