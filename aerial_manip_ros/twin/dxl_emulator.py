"""A bus of DYNAMIXEL XM430-W350-T servos behind an OpenCR, on a pseudo-terminal, driving the twin.

The host opens :attr:`DxlBusEmulator.port_path` as it opens ``/dev/ttyACM0`` (the OpenCR's
usb_to_dxl firmware is a CDC-ACM device whose line speed sets the bus speed), with the real
``dynamixel_sdk``. What is emulated, from ROBOTIS's e-manual (Protocol 2.0 and the XM430-W350
page; framing in :mod:`.dxl_protocol`, the control table and its write rules in
:mod:`.xm430_table`):

- Instructions: PING (broadcast too: every servo answers, in order of id), READ, WRITE, SYNC READ
  (a status packet per listed id, in the order of the list), SYNC WRITE, FAST SYNC READ (one
  combined, unstuffed status packet; firmware ≥ v45), REBOOT and FACTORY RESET (0xFF all, 0x01 all
  but ID, 0x02 all but ID and Baud Rate; not executed for broadcast with 0xFF). Other
  instructions answer Instruction Error.
- Broadcast (0xFE): PING and the sync reads answer; everything else is executed without a status
  packet. Status Return Level(68): 0 answers PING only, 1 also READ, 2 everything.
- Status errors: Alert (bit 7) in every status packet while Hardware Error Status(70) is not 0; CRC
  Error for an instruction whose CRC does not match; the write rules of the control table.
- Hardware errors latch until REBOOT (or a power cycle); one in Shutdown(63) (default 0x34:
  overheating, electrical shock, overload) turns the torque off, and Torque Enable cannot be set
  again before a REBOOT ("REBOOT is the only method to reset Torque Enable(64) to '1' after the
  shutdown"); one outside it (input voltage, motor encoder) only sets the Alert bit: the torque
  stays on and the servo keeps following Goal Current.
- Power: a servo without power (:meth:`DxlBusEmulator.lose_power`) hears and answers nothing and
  its motor is limp; when power returns it has restarted — RAM at its power-on values (Torque
  Enable 0, Bus Watchdog 0, Goal Current at Current Limit, Hardware Error Status 0, …), the
  EEPROM kept, Realtime Tick(120) counting again from 0 (as after a REBOOT), Present Position
  folded into one turn.
- Switching Operating Mode(11) resets Goal PWM/Goal Current to PWM Limit/Current Limit and the
  profile to 0.
- Bus Watchdog(98), unit 20 ms, watched while the torque is on: no instruction for the servo
  within it → the servo stops, Bus Watchdog reads -1 and the goal values are read-only (writes
  answer Data Range Error) until Bus Watchdog is written 0.
- Timing: each servo answers Return Delay Time(9) × 2 µs after the end of the instruction (after
  the previous servo's answer in a sync read), and bytes take 10 bits each on the wire at the bus
  speed, which is the speed the host set on the pty (read with termios). A servo whose Baud
  Rate(8) differs from it does not hear the host.
- Physics: in Current Control Mode with the torque on, Present Current is the Goal Current and the
  joint torque is a TRUE torque–current curve τ(I) = sign(I)·min(max(k·|I| − τ0, 0), τ_stall),
  with k, τ0 differing on purpose from the vendor-graph fit the host assumes (1.769 N·m/A,
  0.221 N·m). Present Position/Velocity come from the joint angle η and rate η̇:
  ticks = zero_offset + s·η·4096/2π + turns + Homing Offset, velocity = s·η̇ / 0.229 rpm, with
  s = direction × (−1 if Drive Mode bit 0); ``turns`` (a multiple of 4096) folds the position
  into one turn at power-on, at REBOOT, on a switch to Position Control Mode and at torque-on in
  it, as the e-manual says; in between the count is multi-turn. With a twin the torques go to
  the MuJoCo joints in a twin loop (the loop owns every joint torque: unmapped joints get 0);
  without one, a first-order joint model (η̇ relaxes to τ/b with time constant T) runs in the
  emulator's thread.

Threads: the emulator's thread owns the pty and the servos' logic; the physics loop runs in the
twin's thread and touches the plant there only, applying the torques of the applied currents
(taken under one lock, and computed again only when a setting of a servo changes: the TRUE curve
does not depend on the joint's state). The emulator's thread reads the joints from the twin's
snapshot when a read asks for the present values. Faults (thread-safe):
:meth:`DxlBusEmulator.drop_replies`, :meth:`~DxlBusEmulator.corrupt_replies`,
:meth:`~DxlBusEmulator.corrupt_fraction`, :meth:`~DxlBusEmulator.raise_hardware_error`,
:meth:`~DxlBusEmulator.set_present` (off the bus, powered), :meth:`~DxlBusEmulator.lose_power`,
:meth:`~DxlBusEmulator.plug`, :meth:`~DxlBusEmulator.clear_faults`; by name, as the twin's
parameter gives them, :meth:`~DxlBusEmulator.inject` (``no_reply:<id>``,
``crc:<id|all>:<fraction>``, ``overload:<id>``, ``input_voltage:<id>``,
``power_loss:<id>:<seconds>``, ``unplug:<id>``, ``replug:<id>``, ``clear``; see
:data:`INJECTIONS`). :meth:`~DxlBusEmulator.status` is a snapshot for tests, with every Goal
Current each servo received summed up (:class:`DxlGoalCurrents`: count, extremes, how many beyond
the Current Limit); :meth:`~DxlBusEmulator.any_torque_enabled` is cheap.

Deviations, chosen for this project:

- Only Current Control Mode produces torque; in the other modes the servo accepts the settings but
  its motor stays limp (no position/velocity/PWM controller is emulated). Present PWM, Moving
  Status and the trajectories read 0.
- REG WRITE/ACTION, BULK READ/WRITE, FAST BULK READ, CLEAR and the backup instruction answer
  Instruction Error. Indirect Address/Data are not emulated. Protocol Type(13) accepts only 2.
- Drive Mode bit 0 reverses position, velocity and current alike (the XM430 page names only the
  positions).
- Not given by the e-manual, so chosen here: a status packet for an ID write carries the old ID;
  Torque Enable = 1 refused after a shutdown answers Result Fail; a Bus Watchdog Error also zeroes
  Goal Current(102); a SYNC WRITE is checked and applied servo by servo; in a Fast Sync Read
  every servo listed after a silent one is silent too (the packet is cut short), and one corrupted
  reply corrupts the packet's final CRC. A reboot takes ``reboot_time_s``, during which the servo
  does not listen. Status packets nobody reads are dropped once the pty's buffer is full.
- Byte-to-byte time: a packet whose bytes pause for more than ``byte_timeout_s`` is dropped.
"""

from __future__ import annotations

import logging
import math
import os
import random
import select
import termios
import threading
import time
import tty
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..core.params import param, require
from ..drivers.timing import make_thread_realtime
from . import dxl_protocol as dxl
from .plant import TwinPlant
from .realtime import RealtimeTwin
from .xm430_table import (
    BAUD_RATES_BPS,
    BUS_WATCHDOG_LSB_S,
    CURRENT_LSB_A,
    GOAL_ITEMS,
    HARDWARE_ERROR_BITS,
    MODE_CURRENT,
    MODE_POSITION,
    OPERATING_MODES,
    REALTIME_TICK_MODULUS,
    RETURN_DELAY_LSB_S,
    TICKS_PER_REV,
    VELOCITY_LSB_RPM,
    ControlTable,
)

_log = logging.getLogger(__name__)

INJECTIONS = {
    "no_reply": "no_reply:<id> — the servo answers nothing (it still executes) until clear",
    "crc": "crc:<id|all>:<fraction> — that fraction (0..1) of the replies with a bad CRC, at "
           "random, until clear",
    "overload": "overload:<id> — Hardware Error Status bit 5 (overload; in the default "
                "Shutdown 0x34): torque off, latched until REBOOT",
    "input_voltage": "input_voltage:<id> — Hardware Error Status bit 0 (not in the default "
                     "Shutdown): reported by the Alert bit, torque stays on, latched until "
                     "REBOOT",
    "power_loss": "power_loss:<id>:<seconds> — no power for that long (silent, limp), then "
                  "back restarted: torque off, RAM at the defaults, Realtime Tick from 0",
    "unplug": "unplug:<id> — no power (silent, limp) until replug",
    "replug": "replug:<id> — power back after unplug: restarted as after power_loss",
    "clear": "clear — every fault above undone (unplugged servos powered again); hardware "
             "errors stay latched until REBOOT",
}
"""The faults :meth:`DxlBusEmulator.inject` knows, by name, with their usage."""

VELOCITY_LSB_RAD_S = VELOCITY_LSB_RPM * 2.0 * math.pi / 60.0
_TICKS_PER_RAD = TICKS_PER_REV / (2.0 * math.pi)
_IDLE_POLL_S = 0.05  # how soon the emulator's thread sees stop() when the bus is quiet
_GOAL_CURRENT_ADDRESS = 102
_OVERLOAD, _INPUT_VOLTAGE = 0x20, 0x01
_BAUD_CODES = {getattr(termios, f"B{bps}"): bps for bps in (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000, 1152000,
    1500000, 2000000, 2500000, 3000000, 3500000, 4000000) if hasattr(termios, f"B{bps}")}


@dataclass(frozen=True)
class DxlBusEmulatorConfig:
    """The emulated bus: the servos' EEPROM at boot, timing, the TRUE torque curve, the joint
    model used without a twin."""

    firmware_version: int = param(46, min=38, max=255,
                                  description="Firmware Version(6); Fast Sync Read needs v45+")
    baud_rate: int = param(3, min=0, max=7,
                           description="Baud Rate(8) of every servo at boot (3: 1 Mbps)")
    return_delay_time: int = param(250, min=0, max=254, units="2 µs",
                                   description="Return Delay Time(9) at boot (factory 250)")
    operating_mode: int = param(3, min=0, max=16,
                                description="Operating Mode(11) at boot (factory 3: position)")
    current_limit: int = param(1193, min=0, max=1193, units="2.69 mA",
                               description="Current Limit(38) at boot")
    emulate_timing: bool = param(True, description="wait the Return Delay Time and the wire time "
                                                   "of each packet (10 bits a byte) before "
                                                   "answering")
    fallback_baud_bps: int = param(1_000_000, units="bit/s", positive=True,
                                   description="bus speed when the pty's speed cannot be read "
                                               "(a custom baud rate set with termios2)")
    byte_timeout_s: float = param(0.0015, units="s", positive=True,
                                  description="byte-to-byte time after which a partial packet "
                                              "is dropped")
    reboot_time_s: float = param(0.0, units="s", min=0.0,
                                 description="time a servo does not listen after REBOOT or "
                                             "FACTORY RESET")
    serve_realtime_priority: int = param(0, min=0, max=99,
                                         description="SCHED_FIFO priority of the thread that "
                                                     "answers the host (0: normal)")
    physics_loop_hz: float = param(1000.0, units="Hz", positive=True,
                                   description="rate of the twin loop that applies the torques")
    torque_constant_Nm_A: float = param(1.80, units="N·m/A", positive=True,
                                        description="TRUE slope of the torque–current curve (the "
                                                    "host's vendor-graph fit: 1.769)")
    torque_offset_Nm: float = param(0.20, units="N·m", min=0.0,
                                    description="TRUE offset of the curve (fit: 0.221)")
    stall_torque_Nm: float = param(4.1, units="N·m", positive=True,
                                   description="TRUE torque saturation (stall at 12 V)")
    supply_voltage_V: float = param(12.0, units="V", positive=True,
                                    description="Present Input Voltage(144)")
    temperature_C: float = param(36.0, units="°C", min=-5.0, max=80.0,
                                 description="Present Temperature(146)")
    model_damping_Nms_rad: float = param(0.5, units="N·m·s/rad", positive=True,
                                         description="joint model without a twin: η̇ → τ/b")
    model_time_constant_s: float = param(0.05, units="s", positive=True,
                                         description="joint model without a twin: time "
                                                     "constant of η̇")
    write_log_length: int = param(10000, min=1,
                                  description="writes kept in status().writes (newest)")
    fault_seed: int = param(12, description="seed of the random faults (inject crc:…)")

    def __post_init__(self) -> None:
        require(self.operating_mode in OPERATING_MODES, "operating_mode", self.operating_mode,
                f"must be one of {sorted(OPERATING_MODES)}")

    def true_torque_Nm(self, current_A: float) -> float:
        """The servo's TRUE output torque (N·m) at ``current_A`` (A)."""
        magnitude = min(max(self.torque_constant_Nm_A * abs(current_A) - self.torque_offset_Nm,
                            0.0), self.stall_torque_Nm)
        return math.copysign(magnitude, current_A)


class JointMap(NamedTuple):
    """Where a servo sits: plant joint index, encoder ticks at η = 0, and +1/−1 when the servo's
    positive direction is the joint's positive/negative one."""

    joint: int
    zero_offset_ticks: int
    direction: int


class DxlGoalCurrents(NamedTuple):
    """Every Goal Current(102) a servo received (WRITE or SYNC WRITE, applied or refused), in
    2.69 mA units: how many, the extremes, and how many lay beyond ±Current Limit(38) at the
    time (a register holds integers: a host's NaN would arrive as some integer — 0 if the host
    replaced it, as the driver does)."""

    received: int
    lowest: int | None
    highest: int | None
    beyond_limit: int


class _GoalLog:
    """The running summary behind :class:`DxlGoalCurrents`."""

    def __init__(self) -> None:
        self.received = self.beyond_limit = 0
        self.lowest: int | None = None
        self.highest: int | None = None

    def add(self, value: int, limit: int) -> None:
        self.received += 1
        self.lowest = value if self.lowest is None else min(self.lowest, value)
        self.highest = value if self.highest is None else max(self.highest, value)
        self.beyond_limit += abs(value) > limit

    def summary(self) -> DxlGoalCurrents:
        return DxlGoalCurrents(self.received, self.lowest, self.highest, self.beyond_limit)


class DxlWrite(NamedTuple):
    """One item written by the host: servo (its id in the joint mapping), address, value."""

    dxl_id: int
    address: int
    value: int


@dataclass(frozen=True)
class DxlServoStatus:
    """One servo, as the emulator sees it."""

    dxl_id: int
    """ID(7) now (the mapping's id unless the host changed it)."""
    present: bool
    powered: bool
    """False between a power loss (inject ``power_loss``, ``unplug``) and its return."""
    torque_enabled: bool
    operating_mode: int
    goal_current: int
    """Goal Current(102), 2.69 mA units."""
    applied_current_A: float
    """The current the motor gets (0 unless in current mode with the torque on)."""
    hardware_error_status: int
    bus_watchdog: int
    baud_rate: int
    return_delay_time: int
    goal_currents: DxlGoalCurrents
    crc_fraction: float
    """Of its replies sent with a bad CRC at random (inject ``crc``)."""


@dataclass(frozen=True)
class DxlBusEmulatorStatus:
    """A snapshot of the bus for tests; servos by their id in the joint mapping."""

    servos: dict[int, DxlServoStatus]
    writes: tuple[DxlWrite, ...]
    """Items written, in order (the newest ``write_log_length``)."""
    packets_received: int
    crc_errors: int
    """Instruction packets whose CRC did not match."""
    instructions: dict[str, int]
    """Instruction packets received, by instruction name."""
    errors: dict[str, int]
    """Errors the servos reported (or would have, without a status packet), by name."""
    replies_sent: int
    replies_dropped: int
    replies_corrupted: int
    host_baud_bps: int | None
    """Speed of the pty as the host last set it (None before the first packet)."""


class _Motors(NamedTuple):
    """The servos' motors: joint torques (N·m, one per plant joint) and whether any servo has
    its torque on."""

    tau_Nm: np.ndarray
    torque_enabled: bool


class DxlEmulatorError(RuntimeError):
    """The emulator's thread stopped on an exception (its ``__cause__``)."""


class _Servo:
    """One XM430: its control table, its place on the arm and its injected faults."""

    def __init__(self, key: int, where: JointMap, cfg: DxlBusEmulatorConfig, now: float) -> None:
        self.key = key
        self.joint = where.joint
        self.zero_offset_ticks = where.zero_offset_ticks
        self.direction = where.direction
        self.table = ControlTable(overrides={
            "id": key, "firmware_version": cfg.firmware_version, "baud_rate": cfg.baud_rate,
            "return_delay_time": cfg.return_delay_time, "operating_mode": cfg.operating_mode,
            "current_limit": cfg.current_limit})
        self.present = True
        self.drop = 0.0  # replies still to lose (inf: all)
        self.corrupt = 0
        self.crc_fraction = 0.0  # of the replies sent with a bad CRC, at random
        self.heard_s = now  # last instruction for this servo (Bus Watchdog)
        self.boot_until_s = now
        self.booted_s = now  # Realtime Tick(120) counts from here
        self.power_back_s: float | None = None  # without power until then (inf: unplugged)
        self.goals = _GoalLog()
        self.turns_ticks = 0
        self.fold_pending = True  # fold Present Position into one turn at the next reading

    @property
    def sign(self) -> int:
        """Joint direction of the servo's positive direction, with Drive Mode's reverse bit."""
        return -self.direction if self.table["drive_mode"] & 1 else self.direction

    @property
    def shutdown(self) -> bool:
        return bool(self.table["hardware_error_status"] & self.table["shutdown"])

    @property
    def applied_current_A(self) -> float:
        t = self.table
        if t["torque_enable"] != 1 or t["operating_mode"] != MODE_CURRENT or t["bus_watchdog"] < 0:
            return 0.0
        return t["goal_current"] * CURRENT_LSB_A

    def powered(self, now: float) -> bool:
        return self.power_back_s is None or now >= self.power_back_s

    def listens(self, baud_bps: int, now: float) -> bool:
        return (self.present and self.powered(now) and now >= self.boot_until_s
                and BAUD_RATES_BPS[self.table["baud_rate"]] == baud_bps)

    def lose_power(self, now: float, back_s: float) -> None:
        """No power from ``now`` to ``back_s``: the motor limp at once, the RAM gone (at its
        defaults when power returns, the EEPROM kept), Realtime Tick from 0 at the return, the
        position folded into one turn at the first reading after it."""
        self.table.reset_ram()
        self.power_back_s = back_s
        self.booted_s = self.heard_s = back_s
        self.fold_pending = True

    def corrupts(self, rng: random.Random) -> bool:
        """Whether the reply about to go out gets a bad CRC (counted faults first)."""
        if self.corrupt > 0:
            self.corrupt -= 1
            return True
        return self.crc_fraction > 0.0 and rng.random() < self.crc_fraction

    def return_delay_s(self) -> float:
        return self.table["return_delay_time"] * RETURN_DELAY_LSB_S

    def reboot(self, now: float, boot_s: float) -> None:
        self.table.reset_ram()
        self.heard_s = now
        self.boot_until_s = self.booted_s = now + boot_s
        self.fold_pending = True


class DxlBusEmulator:
    """Servos ``joints`` (id → (joint index, zero offset in ticks, direction ±1)) on a pty, their
    motors in the plant of ``twin`` (or in a joint model when ``twin`` is None).

    The physics loop is registered on ``twin`` at construction; it applies no torque before
    :meth:`start` and after :meth:`stop`.
    """

    def __init__(self, config: DxlBusEmulatorConfig, twin: RealtimeTwin | None,
                 joints: Mapping[int, tuple[int, int, int]]) -> None:
        self.config = config
        self._twin = twin
        n_joints = twin.plant.n_joints if twin is not None else None
        self._maps = self._check_joints(joints, n_joints)
        self._n_joints = n_joints if n_joints is not None else 1 + max(
            m.joint for m in self._maps.values())
        self._lock = threading.Lock()
        self._rng = random.Random(config.fault_seed)
        now = time.perf_counter()
        self._servos = {key: _Servo(key, where, config, now) for key, where in self._maps.items()}
        self._eta = np.zeros(self._n_joints)  # the joint model's (without a twin)
        self._eta_dot = np.zeros(self._n_joints)
        self._measured = twin is None  # a twin's joints are known after its first loop call
        self._model_t = now
        self._writes: deque[DxlWrite] = deque(maxlen=config.write_log_length)
        self._counts = Counter()
        self._instructions = Counter()
        self._errors = Counter()
        self._host_baud: int | None = None
        self._active = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._failure: tuple[str, BaseException] | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._port_path: str | None = None
        self._bus_free_s = 0.0
        self._motors_key: tuple | None = None
        self._motors_cache: _Motors | None = None
        if twin is not None:
            twin.add_loop(config.physics_loop_hz, self._physics, name="dxl_emulator")

    @staticmethod
    def _check_joints(joints: Mapping[int, tuple[int, int, int]],
                      n_joints: int | None) -> dict[int, JointMap]:
        if not joints:
            raise ValueError("joints: at least one servo is needed")
        maps = {}
        for dxl_id, where in joints.items():
            joint, offset, direction = where
            if not (isinstance(dxl_id, int) and 0 <= dxl_id <= dxl.MAX_ID):
                raise ValueError(f"joints: servo id must be 0..252 (got {dxl_id!r})")
            if not (isinstance(joint, int) and joint >= 0
                    and (n_joints is None or joint < n_joints)):
                raise ValueError(f"joints[{dxl_id}]: joint index {joint!r} is not a joint of the "
                                 f"plant ({n_joints} joints)")
            if direction not in (1, -1):
                raise ValueError(f"joints[{dxl_id}]: direction must be +1 or -1 "
                                 f"(got {direction!r})")
            maps[dxl_id] = JointMap(joint, int(offset), int(direction))
        used = [m.joint for m in maps.values()]
        if len(set(used)) != len(used):
            raise ValueError(f"joints: two servos drive the same joint ({used})")
        return maps

    # -- life cycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Open the pty and start the emulator's thread (once)."""
        if self._thread is not None:
            raise RuntimeError("DxlBusEmulator.start(): already started")
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # bytes pass untouched until the host configures the port
        os.set_blocking(self._master, False)
        self._port_path = os.ttyname(self._slave)
        now = time.perf_counter()
        with self._lock:
            for servo in self._servos.values():
                servo.heard_s = now
            self._model_t = now
            self._active = True
        self._thread = threading.Thread(target=self._guard, name="dxl-emu", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread, close the pty, cut the motors; idempotent. Raises
        :class:`DxlEmulatorError` if the thread stopped on an exception."""
        with self._lock:
            self._active = False
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        self.check()

    def check(self) -> None:
        """Raise :class:`DxlEmulatorError` if the emulator's thread has failed."""
        failure = self._failure
        if failure is not None:
            raise DxlEmulatorError(failure[0]) from failure[1]

    def __enter__(self) -> DxlBusEmulator:
        self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()

    def _guard(self) -> None:
        refused = make_thread_realtime(self.config.serve_realtime_priority)
        if refused:
            _log.warning("dxl-emu: %s", refused)
        try:
            self._serve()
        except BaseException as exc:  # re-raised by stop()/check()
            self._failure = (f"dxl-emu stopped: {type(exc).__name__}: {exc}", exc)
            with self._lock:
                self._active = False

    @property
    def port_path(self) -> str:
        """The pty the host opens (like /dev/ttyACM0); after :meth:`start`."""
        if self._port_path is None:
            raise RuntimeError("DxlBusEmulator.port_path: not started")
        return self._port_path

    # -- test hooks ----------------------------------------------------------------------------

    def _servo(self, dxl_id: int) -> _Servo:
        try:
            return self._servos[dxl_id]
        except KeyError:
            raise KeyError(f"no servo {dxl_id} in the joint mapping") from None

    def drop_replies(self, dxl_id: int, count: int | None = 1) -> None:
        """Lose the next ``count`` status packets of servo ``dxl_id`` (None: all, until
        :meth:`clear_faults`); the servo still executes the instructions."""
        if count is not None and count < 0:
            raise ValueError(f"count must be >= 0 or None (got {count})")
        with self._lock:
            self._servo(dxl_id).drop = math.inf if count is None else float(count)

    def corrupt_replies(self, dxl_id: int, count: int = 1) -> None:
        """Send the next ``count`` status packets of servo ``dxl_id`` with a wrong CRC."""
        if count < 0:
            raise ValueError(f"count must be >= 0 (got {count})")
        with self._lock:
            self._servo(dxl_id).corrupt = count

    def raise_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Set ``bits`` of Hardware Error Status(70) of servo ``dxl_id`` (latched until REBOOT;
        bits in Shutdown(63) turn its torque off)."""
        if not 0 < bits <= 0xFF:
            raise ValueError(f"bits must be in 1..255 (got {bits})")
        with self._lock:
            servo = self._servo(dxl_id)
            servo.table["hardware_error_status"] = servo.table["hardware_error_status"] | bits
            if servo.shutdown:
                servo.table["torque_enable"] = 0

    def set_present(self, dxl_id: int, present: bool) -> None:
        """Take servo ``dxl_id`` off the bus (it hears and answers nothing) or put it back."""
        with self._lock:
            self._servo(dxl_id).present = bool(present)

    def corrupt_fraction(self, dxl_id: int | None, fraction: float) -> None:
        """From now on send ``fraction`` (0..1) of the status packets of servo ``dxl_id`` (None:
        every servo) with a wrong CRC, at random (seeded by ``fault_seed``), until
        :meth:`clear_faults`."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"fraction must be in [0, 1] (got {fraction})")
        with self._lock:
            for servo in self._selected(dxl_id):
                servo.crc_fraction = float(fraction)

    def lose_power(self, dxl_id: int, duration_s: float | None) -> None:
        """Cut the power of servo ``dxl_id`` now, for ``duration_s`` (None: until
        :meth:`plug`): its motor limp at once, it hears and answers nothing; back, it has its
        torque off and its RAM at the defaults (Torque Enable 0, Bus Watchdog 0, Goal Current at
        Current Limit, Hardware Error Status 0, …; the EEPROM kept), Realtime Tick counting from
        0 and its position folded into one turn."""
        if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s must be finite and > 0, or None (got {duration_s})")
        with self._lock:
            now = time.perf_counter()
            self._servo(dxl_id).lose_power(
                now, math.inf if duration_s is None else now + duration_s)

    def plug(self, dxl_id: int) -> bool:
        """Power servo ``dxl_id`` again now if it has none (:meth:`lose_power`): it restarts.
        False if it had power."""
        with self._lock:
            servo, now = self._servo(dxl_id), time.perf_counter()
            if servo.powered(now):
                return False
            servo.power_back_s = servo.booted_s = servo.heard_s = now
            return True

    def clear_faults(self) -> None:
        """Undo :meth:`drop_replies`, :meth:`corrupt_replies`, :meth:`corrupt_fraction` and
        :meth:`set_present`; a servo without power gets it back now (and restarts). Hardware
        errors stay latched until REBOOT."""
        with self._lock:
            for servo in self._servos.values():
                servo.drop, servo.corrupt, servo.present = 0.0, 0, True
                servo.crc_fraction = 0.0
        for key in self._servos:
            self.plug(key)

    def _selected(self, dxl_id: int | None) -> list[_Servo]:
        return list(self._servos.values()) if dxl_id is None else [self._servo(dxl_id)]

    # -- faults by name (the twin's parameter) --------------------------------------------------

    def inject(self, name: str, arg: str | None = None) -> str:
        """Inject the fault ``name`` (see :data:`INJECTIONS`), with its arguments after colons in
        ``name`` or in ``arg`` (``inject("crc:all:0.05")`` is ``inject("crc", "all:0.05")``);
        returns what was done, in one line. ValueError naming the fault for an unknown name or
        a bad argument."""
        spec = name if arg is None else f"{name}:{arg}"
        fault, _, rest = spec.strip().partition(":")
        args = rest.split(":") if rest else []
        usage = INJECTIONS.get(fault)
        if usage is None:
            raise ValueError(f"inject {spec!r}: unknown fault {fault!r} (known: "
                             f"{', '.join(sorted(INJECTIONS))})")
        n_args = usage.count("<")
        if len(args) != n_args:
            raise ValueError(f"inject {spec!r}: {fault} takes {n_args} argument(s): {usage}")

        def servo_id(text: str) -> int:
            try:
                key = int(text)
            except ValueError:
                key = None
            if key not in self._servos:
                raise ValueError(f"inject {spec!r}: no servo {text!r} (servos "
                                 f"{', '.join(map(str, sorted(self._servos)))})") from None
            return key

        def number(text: str, what: str, lo: float, hi: float, lo_open: bool = False) -> float:
            try:
                value = float(text)
            except ValueError:
                value = math.nan
            if not (math.isfinite(value) and (value > lo if lo_open else value >= lo)
                    and value <= hi):
                raise ValueError(f"inject {spec!r}: {what} must be in {'(' if lo_open else '['}"
                                 f"{lo:g}, {hi:g}] (got {text!r})")
            return value

        if fault == "clear":
            self.clear_faults()
            return "every fault cleared (hardware errors stay latched until REBOOT)"
        if fault == "crc":
            fraction = number(args[1], "the fraction", 0.0, 1.0)
            key = None if args[0] == "all" else servo_id(args[0])
            self.corrupt_fraction(key, fraction)
            return (f"{'every servo' if key is None else f'servo {key}'}: {100 * fraction:g} % "
                    f"of the replies with a bad CRC, at random, until clear")
        key = servo_id(args[0])
        if fault == "no_reply":
            self.drop_replies(key, None)
            return f"servo {key}: no reply to anything (it still executes), until clear"
        if fault in ("overload", "input_voltage"):
            bit = _OVERLOAD if fault == "overload" else _INPUT_VOLTAGE
            self.raise_hardware_error(key, bit)
            with self._lock:
                shutdown = self._servo(key).table["shutdown"]
            name_ = HARDWARE_ERROR_BITS[bit.bit_length() - 1]
            return (f"servo {key}: Hardware Error Status 0x{bit:02X} ({name_}), "
                    + (f"in Shutdown 0x{shutdown:02X}: torque off, latched until REBOOT"
                       if bit & shutdown else
                       f"not in Shutdown 0x{shutdown:02X}: torque stays on, latched until "
                       f"REBOOT"))
        if fault == "power_loss":
            seconds = number(args[1], "the seconds", 0.0, 60.0, lo_open=True)
            self.lose_power(key, seconds)
            return (f"servo {key}: power lost for {seconds:g} s (silent, limp; back with the "
                    f"torque off and its RAM at the defaults)")
        if fault == "unplug":
            self.lose_power(key, None)
            return f"servo {key}: unplugged (no power, silent, limp) until replug"
        if not self.plug(key):  # replug
            raise ValueError(f"inject {spec!r}: servo {key} is not unplugged")
        return f"servo {key}: plugged in again: restarted, torque off, RAM at the defaults"

    # -- status --------------------------------------------------------------------------------

    def any_torque_enabled(self) -> bool:
        """Some servo has its torque on (cheap: for a loop that runs at the physics rate)."""
        with self._lock:
            return self._motors().torque_enabled

    def torque_enabled(self, dxl_id: int) -> bool:
        """Servo ``dxl_id`` has its torque on (cheap, as :meth:`any_torque_enabled`)."""
        with self._lock:
            return self._servo(dxl_id).table["torque_enable"] == 1

    def status(self) -> DxlBusEmulatorStatus:
        """A snapshot of the bus."""
        with self._lock:
            now = time.perf_counter()
            servos = {key: DxlServoStatus(
                dxl_id=s.table["id"], present=s.present, powered=s.powered(now),
                torque_enabled=s.table["torque_enable"] == 1,
                operating_mode=s.table["operating_mode"], goal_current=s.table["goal_current"],
                applied_current_A=s.applied_current_A,
                hardware_error_status=s.table["hardware_error_status"],
                bus_watchdog=s.table["bus_watchdog"], baud_rate=s.table["baud_rate"],
                return_delay_time=s.table["return_delay_time"],
                goal_currents=s.goals.summary(), crc_fraction=s.crc_fraction)
                for key, s in self._servos.items()}
            return DxlBusEmulatorStatus(
                servos=servos, writes=tuple(self._writes),
                packets_received=self._counts["packets"], crc_errors=self._counts["crc_errors"],
                instructions=dict(self._instructions), errors=dict(self._errors),
                replies_sent=self._counts["replies_sent"],
                replies_dropped=self._counts["replies_dropped"],
                replies_corrupted=self._counts["replies_corrupted"],
                host_baud_bps=self._host_baud)

    # -- physics (twin thread, or the emulator's thread without a twin) -------------------------

    def _motors(self) -> _Motors:
        """What the servos' motors do now (caller holds the lock); recomputed only after a
        setting in a control table (:attr:`ControlTable.version`) or the emulator's activity has
        changed."""
        key = (self._active, *(s.table.version for s in self._servos.values()))
        if key != self._motors_key:
            tau = np.zeros(self._n_joints)
            if self._active:
                for s in self._servos.values():
                    tau[s.joint] = s.sign * self.config.true_torque_Nm(s.applied_current_A)
            tau.flags.writeable = False
            self._motors_cache = _Motors(
                tau, any(s.table["torque_enable"] == 1 for s in self._servos.values()))
            self._motors_key = key
        return self._motors_cache

    def _joint_torques_Nm(self) -> np.ndarray:
        """Joint torques (N·m) from the applied currents, read-only (caller holds the lock)."""
        return self._motors().tau_Nm

    def _physics(self, t_s: float, plant: TwinPlant) -> None:
        with self._lock:
            self._measured = True
            tau = self._joint_torques_Nm()
        plant.set_joint_torques(tau)

    def _joints(self) -> tuple[np.ndarray, np.ndarray]:
        """The joint angles (rad) and rates (rad/s) now: the twin's latest state, else the joint
        model's (caller holds the lock)."""
        if self._twin is None:
            return self._eta, self._eta_dot
        state = self._twin.snapshot()
        return state.eta_rad, state.eta_dot_rad_s

    def _step_model(self, now: float) -> None:
        """Advance the joint model without a twin to ``now`` (caller holds the lock)."""
        dt, self._model_t = now - self._model_t, now
        if dt <= 0.0:
            return
        cfg = self.config
        v_ss = self._joint_torques_Nm() / cfg.model_damping_Nms_rad
        decay = math.exp(-dt / cfg.model_time_constant_s)
        self._eta = self._eta + v_ss * dt + (self._eta_dot - v_ss) * (
            cfg.model_time_constant_s * (1.0 - decay))
        self._eta_dot = v_ss + (self._eta_dot - v_ss) * decay

    # -- the emulator's thread -------------------------------------------------------------------

    def _serve(self) -> None:
        parser = dxl.PacketParser(self.config.byte_timeout_s)
        wait_s = 0.0
        while not self._stop.is_set():
            readable, _, _ = select.select([self._master], [], [], wait_s)
            data = os.read(self._master, 4096) if readable else b""
            now = time.perf_counter()
            with self._lock:
                wait_s = self._tick(now)
            for packet in parser.feed(data, now):
                self._transact(packet, now)
                wait_s = 0.0  # the packet may have armed a Bus Watchdog

    def _tick(self, now: float) -> float:
        """Joint model and Bus Watchdog (caller holds the lock); the time (s) until the next
        Bus Watchdog may expire, at most the idle poll."""
        if self._twin is None:
            self._step_model(now)
        wait_s = _IDLE_POLL_S
        for s in self._servos.values():
            period = s.table["bus_watchdog"] * BUS_WATCHDOG_LSB_S
            if s.table["torque_enable"] == 1 and period > 0:
                if now - s.heard_s > period:
                    s.table["bus_watchdog"] = -1
                    s.table["goal_current"] = 0
                else:
                    wait_s = min(wait_s, s.heard_s + period - now)
        return wait_s

    def _host_baud_bps(self) -> int:
        """The bus speed: what the host set on the pty (termios), else the fallback."""
        code = termios.tcgetattr(self._slave)[5]
        return _BAUD_CODES.get(code, self.config.fallback_baud_bps)

    def _sleep_until(self, t: float) -> None:
        while (left := t - time.perf_counter()) > 0.0:
            time.sleep(left)

    def _transact(self, packet: dxl.Packet, received_s: float) -> None:
        """Wait for the instruction to end on the wire, execute it, answer when each answer is
        due (a half-duplex bus: one thing at a time)."""
        baud = self._host_baud_bps()
        timing = self.config.emulate_timing
        t = max(received_s, self._bus_free_s)
        if timing:
            t += dxl.wire_time_s(len(packet.raw), baud)
            self._sleep_until(t)
        with self._lock:
            self._host_baud = baud
            replies = self._execute(packet, t, baud)
        for delay_s, data in replies:
            if timing:
                t += delay_s + dxl.wire_time_s(len(data), baud)
                self._sleep_until(t)
            self._send(data)
        self._bus_free_s = t

    def _send(self, data: bytes) -> None:
        """Write to the pty; what does not fit in its buffer (nobody reads) is lost."""
        while data:
            try:
                data = data[os.write(self._master, data):]
            except BlockingIOError:
                return

    # -- instructions (caller holds the lock) -----------------------------------------------------

    def _execute(self, packet: dxl.Packet, now: float, baud: int) -> list[tuple[float, bytes]]:
        """The status packets to send, with the return delay before each."""
        self._counts["packets"] += 1
        if self._twin is None:
            self._step_model(now)
        broadcast = packet.dxl_id == dxl.BROADCAST_ID
        hearing = sorted((s for s in self._servos.values() if s.listens(baud, now)),
                         key=lambda s: s.table["id"])
        addressed = hearing if broadcast else [s for s in hearing
                                               if s.table["id"] == packet.dxl_id]
        if not packet.crc_ok:
            self._counts["crc_errors"] += 1
            return self._answer_all(addressed, packet.instruction, dxl.ERR_CRC, broadcast)
        instruction = packet.instruction
        self._instructions[dxl.INSTRUCTION_NAMES.get(instruction, f"0x{instruction:02x}")] += 1
        for s in addressed:
            s.heard_s = now
        params = packet.params
        if instruction == dxl.PING:
            return [r for s in addressed if (r := self._answer(
                s, dxl.PING, dxl.ERR_NONE, self._ping_params(s), always=True))]
        if instruction in (dxl.SYNC_READ, dxl.FAST_SYNC_READ):
            if not broadcast or len(params) < 5:
                return []
            address, length = params[0] | params[1] << 8, params[2] | params[3] << 8
            listed = [next((s for s in hearing if s.table["id"] == i), None)
                      for i in dict.fromkeys(params[4:])]
            if instruction == dxl.SYNC_READ:
                return [r for s in listed if s is not None and (r := self._answer(
                    s, dxl.SYNC_READ, *self._read(s, address, length, now), always=True))]
            return self._fast_sync_read(listed, address, length, now)
        if instruction == dxl.SYNC_WRITE:
            if broadcast and len(params) >= 4:
                self._sync_write(hearing, params, now)
            return []
        if instruction == dxl.READ:
            return [] if broadcast else [r for s in addressed if (r := self._answer(
                s, dxl.READ, *self._read_params(s, params, now)))]
        if instruction == dxl.WRITE:
            errors = [self._write(s, params[0] | params[1] << 8, params[2:])
                      if len(params) >= 3 else dxl.ERR_DATA_LENGTH for s in addressed]
            return [] if broadcast else [r for s, e in zip(addressed, errors, strict=True)
                                         if (r := self._answer(s, dxl.WRITE, e,
                                                               reply_id=packet.dxl_id))]
        if instruction in (dxl.REBOOT, dxl.FACTORY_RESET):
            return self._reboot(addressed, instruction, params, broadcast, now)
        return self._answer_all(addressed, instruction, dxl.ERR_INSTRUCTION, broadcast)

    def _answer_all(self, servos: list[_Servo], instruction: int, error: int, broadcast: bool,
                    params: bytes = b"") -> list[tuple[float, bytes]]:
        if broadcast:
            return []
        return [r for s in servos if (r := self._answer(s, instruction, error, params))]

    def _answer(self, servo: _Servo, instruction: int, error: int, params: bytes = b"", *,
                always: bool = False, reply_id: int | None = None) -> tuple[float, bytes] | None:
        """The status packet of ``servo`` (None if Status Return Level or a fault keeps it
        back); counts the error. ``always``: PING and the sync reads answer at any level;
        ``reply_id``: the id to answer with (default: ID(7) now)."""
        if error:
            self._errors[dxl.ERROR_NAMES[error]] += 1
        level = servo.table["status_return_level"]
        if not (always or instruction == dxl.PING or level == 2
                or (level == 1 and instruction == dxl.READ)):
            return None
        if servo.drop > 0:
            servo.drop -= 1
            self._counts["replies_dropped"] += 1
            return None
        if servo.table["hardware_error_status"]:
            error |= dxl.ALERT
        data = dxl.encode_status(servo.table["id"] if reply_id is None else reply_id, error,
                                 params)
        if servo.corrupts(self._rng):
            self._counts["replies_corrupted"] += 1
            data = data[:-2] + bytes((data[-2] ^ 0xFF, data[-1]))
        self._counts["replies_sent"] += 1
        return servo.return_delay_s(), data

    def _ping_params(self, servo: _Servo) -> bytes:
        model = servo.table["model_number"]
        return bytes((model & 0xFF, model >> 8, servo.table["firmware_version"]))

    def _read_params(self, servo: _Servo, params: bytes, now: float) -> tuple[int, bytes]:
        if len(params) != 4:
            return dxl.ERR_DATA_LENGTH, b""
        return self._read(servo, params[0] | params[1] << 8, params[2] | params[3] << 8, now)

    def _read(self, servo: _Servo, address: int, length: int, now: float) -> tuple[int, bytes]:
        """(error, data) of a read; an Access Error carries no data."""
        self._refresh(servo, now)
        data = servo.table.read(address, length)
        return (dxl.ERR_ACCESS, b"") if data is None else (dxl.ERR_NONE, data)

    def _refresh(self, servo: _Servo, now: float) -> None:
        """Present values from the joint measurements."""
        t = servo.table
        eta_rad, eta_dot_rad_s = self._joints()
        eta, eta_dot = float(eta_rad[servo.joint]), float(eta_dot_rad_s[servo.joint])
        ticks = servo.zero_offset_ticks + servo.sign * eta * _TICKS_PER_RAD
        if servo.fold_pending and self._measured:
            servo.turns_ticks = -TICKS_PER_REV * math.floor(ticks / TICKS_PER_REV)
            servo.fold_pending = False
        velocity = round(servo.sign * eta_dot / VELOCITY_LSB_RAD_S)
        t["present_position"] = round(ticks + servo.turns_ticks) + t["homing_offset"]
        t["present_velocity"] = velocity
        t["present_current"] = round(servo.applied_current_A / CURRENT_LSB_A)
        t["moving"] = int(abs(velocity) > t["moving_threshold"])
        t["realtime_tick"] = int(1e3 * (now - servo.booted_s)) % REALTIME_TICK_MODULUS
        t["present_input_voltage"] = round(10.0 * self.config.supply_voltage_V)
        t["present_temperature"] = round(self.config.temperature_C)

    def _write(self, servo: _Servo, address: int, data: bytes) -> int:
        """Apply a write if the control table accepts it whole; the error number. A Goal
        Current in it is logged whether applied or not."""
        goal = _GOAL_CURRENT_ADDRESS - address
        if 0 <= goal and goal + 2 <= len(data):
            servo.goals.add(int.from_bytes(data[goal:goal + 2], "little", signed=True),
                            servo.table["current_limit"])
        error, items = servo.table.plan_write(address, data)
        if error:
            return error
        names = {item.name: value for item, value in items}
        if servo.table["bus_watchdog"] < 0 and GOAL_ITEMS & names.keys():
            return dxl.ERR_DATA_RANGE
        if names.get("torque_enable") == 1 and servo.shutdown:
            return dxl.ERR_RESULT_FAIL
        for item, value in items:
            servo.table[item.name] = value
            self._writes.append(DxlWrite(servo.key, item.address, value))
        if "operating_mode" in names:
            servo.table.reset_goal_limits()
            servo.table["profile_velocity"] = servo.table["profile_acceleration"] = 0
        if servo.table["operating_mode"] == MODE_POSITION and (
                "operating_mode" in names or names.get("torque_enable") == 1):
            servo.fold_pending = True
        return dxl.ERR_NONE

    def _sync_write(self, hearing: list[_Servo], params: bytes, now: float) -> None:
        address, length = params[0] | params[1] << 8, params[2] | params[3] << 8
        body = params[4:]
        if length == 0 or len(body) % (length + 1):
            return
        by_id = {s.table["id"]: s for s in hearing}
        for k in range(0, len(body), length + 1):
            servo = by_id.get(body[k])
            if servo is not None:
                servo.heard_s = now
                error = self._write(servo, address, body[k + 1:k + 1 + length])
                if error:
                    self._errors[dxl.ERROR_NAMES[error]] += 1

    def _fast_sync_read(self, listed: list[_Servo | None], address: int, length: int,
                        now: float) -> list[tuple[float, bytes]]:
        """One status packet, cut short at the first servo that stays silent."""
        if not listed or listed[0] is None or listed[0].table["firmware_version"] < 45:
            return []
        segments, corrupted, answered = [], False, 0
        for servo in listed:
            if servo is None:
                segments.append((0, 0, bytes(length)))
                continue
            error, data = self._read(servo, address, length, now)
            if error:
                self._errors[dxl.ERROR_NAMES[error]] += 1
            if servo.table["hardware_error_status"]:
                error |= dxl.ALERT
            segments.append((error, servo.table["id"], data or bytes(length)))
            if answered == len(segments) - 1:
                if servo.drop > 0:
                    servo.drop -= 1
                    self._counts["replies_dropped"] += 1
                else:
                    answered += 1
                    if servo.corrupts(self._rng):
                        self._counts["replies_corrupted"] += 1
                        corrupted = True
        if answered == 0:
            return []
        packet = dxl.encode_fast_sync_read_status(segments)
        packet = packet[:8 + answered * (length + 4)]
        if corrupted:
            packet = packet[:-2] + bytes((packet[-2] ^ 0xFF, packet[-1]))
        self._counts["replies_sent"] += 1
        return [(listed[0].return_delay_s(), packet)]

    def _reboot(self, servos: list[_Servo], instruction: int, params: bytes, broadcast: bool,
                now: float) -> list[tuple[float, bytes]]:
        """REBOOT, or FACTORY RESET (option 0xFF all, 0x01 all but ID, 0x02 all but ID and Baud
        Rate), then a reboot; the status packet goes out first."""
        keep: tuple[str, ...] = ()
        if instruction == dxl.FACTORY_RESET:
            option = params[0] if len(params) == 1 else None
            if option not in (0xFF, 0x01, 0x02):
                return self._answer_all(servos, instruction, dxl.ERR_DATA_RANGE, broadcast)
            if broadcast and option == 0xFF:
                return []
            keep = {0xFF: (), 0x01: ("id",), 0x02: ("id", "baud_rate")}[option]
        replies = self._answer_all(servos, instruction, dxl.ERR_NONE, broadcast)
        boot_s = self.config.reboot_time_s
        for s in servos:
            if instruction == dxl.FACTORY_RESET:
                s.table.factory_reset(keep + ("firmware_version",))
            s.reboot(now, boot_s)
        return replies
