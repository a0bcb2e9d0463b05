"""The arm's DYNAMIXEL bus: XM430-W350 servos in current control, through dynamixel_sdk; no ROS.

:class:`Xm430Bus` is a plain object whose methods are all called from one thread: the SDK's
port and packet handlers are not thread-safe. :class:`Xm430BusRunner` owns that thread: it opens
the bus, runs :meth:`Xm430Bus.cycle` at ``rate_hz`` on absolute deadlines with the newest torque
command, and shuts the bus down safely on any exit. Register facts are in :mod:`.xm430_table`,
the torque–current model and the units in :mod:`aerial_manip_ros.core.servo_model`.

Start-up (:meth:`Xm430Bus.open`), every failure an :class:`Xm430BusError` naming the servo and
the register: open the port at ``baud``; per servo PING (no reply: missing id) and Model Number
(0) = 1020, Firmware Version (6) ≥ 38 when the Bus Watchdog is used; Hardware Error Status (70)
must be 0 (or the servo is rebooted when ``reboot_on_error``); then, with the torque off:
Torque Enable (64) = 0, Return Delay Time (9) = 0, Operating Mode (11) = 0 (current), Current
Limit (38), Bus Watchdog (98) = 0 (clears a trip) then its value, Goal Current (102) = 0 (the mode
switch has set it to Current Limit), each read back. A first sync read seeds the positions (the
multi-turn count restarts within one turn at power-on: the zero's turn nearest the reading is
taken, so each joint must be within ±π of its zero) and checks the safety limits. The fast sync
read is probed if configured. Torque Enable = 1 on every servo comes last, read back —
or, with ``open(torque=False)``, later: :meth:`Xm430Bus.enable_torque` reads the joints again
(they may have moved while limp), checks the safety limits and enables the torque;
:meth:`Xm430Bus.disable_torque` turns it off again with the port left open (a managed node's
configure, activate and deactivate).

A cycle (:meth:`Xm430Bus.cycle`): one sync read (0x82) or fast sync read (0x8A) of Present
Current, Velocity and Position (126–135) of every servo, then one sync write (0x83) of Goal
Current (102) computed by the servo model from the joint torques (direction applied, clamped to
the Current Limit in LSB, a non-finite torque written as 0 and counted). The status packets are
received with the SDK's packet handler (``syncReadTx`` + ``rxPacket``: its framing, CRC check and
byte unstuffing; each wait for a packet sleeps in select() first, as the SDK's own wait spins
holding the GIL) rather than ``GroupSyncRead``, because ``GroupSyncRead.rxPacket`` stops at the
first servo that does not answer and then reports every servo unavailable, and drops the error
byte of each status packet. Servos that gave no valid status packet are asked again once, with a
sync read of only them; still missing, the joint is *stale* in the reading (last values kept) and
its consecutive failures counted; ``max_consecutive_failures`` in a row stop the bus (torque off
on every servo, :class:`Xm430BusError`). A fresh position outside ``limits_rad`` does the same.

Errors: a status packet with the Alert bit (0x80), and every 1/``error_poll_hz`` s, trigger a
sync read of Hardware Error Status (70) and one of Bus Watchdog (98): the error bits are decoded
and a latched error reported (reading, state, a warning); a tripped Bus Watchdog (−1) likewise.
Only with ``reboot_on_error`` is the servo recovered: every Goal Current to 0, REBOOT (0x08) for
a hardware error, then the start-up configuration re-applied and the torque enabled again.

Shutdown (:meth:`Xm430Bus.close`, the context manager, or a fatal error): Goal Current 0 to every
servo (one sync write, then an acknowledged write each), then Torque Enable 0 to every servo,
then the port is closed; each step is attempted whatever failed before.
"""

from __future__ import annotations

import atexit
import inspect
import logging
import math
import select
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np
from dynamixel_sdk import GroupSyncWrite, PacketHandler, PortHandler
from dynamixel_sdk.protocol2_packet_handler import PKT_ERROR, PKT_ID, PKT_LENGTH_H, PKT_LENGTH_L
from dynamixel_sdk.robotis_def import BROADCAST_ID, COMM_SUCCESS

from ..core.params import load, param, require, section, to_dict
from ..core.servo_model import (
    CURRENT_A_PER_LSB,
    ServoModel,
    ServoModelConfig,
    current_from_lsb,
    current_limit_lsb,
    current_to_lsb,
    nearest_turn_zero,
    ticks_to_rad,
    to_signed,
    to_unsigned,
    unwrap_ticks,
    velocity_rad_s,
)
from .timing import ThrottledLog, next_deadline
from .xm430_table import (
    BUS_WATCHDOG,
    BUS_WATCHDOG_MAX,
    BUS_WATCHDOG_MIN_FIRMWARE,
    BUS_WATCHDOG_TRIPPED,
    BUS_WATCHDOG_UNIT_MS,
    CURRENT_LIMIT,
    CURRENT_LIMIT_MAX_LSB,
    FEEDBACK_LENGTH,
    FEEDBACK_START,
    FIRMWARE_VERSION,
    GOAL_CURRENT,
    HARDWARE_ERROR_STATUS,
    MODEL_NUMBER,
    MODEL_NUMBER_XM430_W350,
    OPERATING_MODE,
    OPERATING_MODE_CURRENT,
    RETURN_DELAY_TIME,
    STATUS_ALERT,
    SUPPORTED_BAUDS,
    TORQUE_ENABLE,
    Register,
    describe_hardware_error,
    describe_status_error,
)

_ATTEMPTS = 3  # of a PING, READ or WRITE before its communication failure is an error
_REBOOT_TIMEOUT_S = 2.0  # wait for a rebooted servo to answer PING again
_WARN_INTERVAL_S = 1.0
_START_TIMEOUT_S = 10.0
_STOP_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Xm430JointConfig:
    """One arm joint and its servo."""

    name: str = param(description="joint name (as in the rig's arm.joints)")
    servo_id: int = param(min=0, max=252, read_only=True, description="DYNAMIXEL ID")
    limits_rad: tuple[float, ...] = param(length=2, units="rad",
                                          description="[lower, upper] safety limits of η: a "
                                                      "reading outside stops the bus (torque "
                                                      "off, error)")
    zero_offset_ticks: int = param(2048, units="tick",
                                   description="Present Position count at η = 0")
    direction: int = param(1, min=-1, max=1,
                           description="+1: η grows with the servo's count (CCW seen from the "
                                       "horn); −1: the opposite")
    current_limit_A: float = param(1.8, units="A", positive=True,
                                   max=CURRENT_LIMIT_MAX_LSB * CURRENT_A_PER_LSB,
                                   description="Current Limit (38), rounded down to 2.69 mA; "
                                               "also the clamp of every Goal Current")

    def __post_init__(self) -> None:
        require(self.direction in (-1, 1), "direction", self.direction, "must be +1 or -1")
        require(self.limits_rad[0] < self.limits_rad[1], "limits_rad", self.limits_rad,
                "lower limit must be below the upper limit")
        require(current_limit_lsb(self.current_limit_A) >= 1, "current_limit_A",
                self.current_limit_A, f"must be at least one LSB ({CURRENT_A_PER_LSB} A)")


_DEFAULT_JOINTS = (
    Xm430JointConfig("joint1", 1, (-math.pi, math.pi)),
    Xm430JointConfig("joint2", 2, (-0.7, 2.2)),
    Xm430JointConfig("joint3", 3, (-2.2, 2.2)),
)


@dataclass(frozen=True)
class Xm430BusConfig:
    """The host side of the arm's DYNAMIXEL bus (OpenCR usb_to_dxl)."""

    port: str = param("/dev/ttyACM0", read_only=True, description="serial device of the bus")
    baud: int = param(1_000_000, units="bit/s", read_only=True,
                      description="bus rate: 1, 2, 3 or 4 Mbit/s (the servos' Baud Rate (8) must "
                                  "match; the Python SDK has no 4.5 Mbit/s)")
    protocol: float = param(2.0, read_only=True, description="DYNAMIXEL protocol (2.0 only)")
    joints: tuple[Xm430JointConfig, ...] = param(_DEFAULT_JOINTS,
                                                 description="joints in the controller's order")
    bus_watchdog_ms: int = param(100, units="ms", min=0,
                                 max=BUS_WATCHDOG_MAX * BUS_WATCHDOG_UNIT_MS,
                                 description="Bus Watchdog (98): a servo stops after this long "
                                             "without an instruction packet; multiple of 20 ms, "
                                             "0 disables")
    max_consecutive_failures: int = param(5, min=1, max=1000,
                                          description="cycles in a row without a valid reply "
                                                      "from one servo before the bus stops")
    error_poll_hz: float = param(2.0, units="Hz", positive=True, max=50.0,
                                 description="rate of the Hardware Error Status (70) poll")
    reboot_on_error: bool = param(False, description="REBOOT a servo with a latched hardware "
                                                     "error (and re-arm a tripped watchdog), then "
                                                     "re-apply the start-up configuration")
    use_fast_sync_read: bool = param(True, description="use fast sync read (0x8A) if the servos "
                                                       "answer it at start-up, else sync read")
    reply_timeout_ms: float = param(5.0, units="ms", min=0.5, max=100.0,
                                    description="wait for the status packets of a cycle's read")
    servo_model: ServoModelConfig = section(ServoModelConfig, "torque ↔ current of the servos")

    def __post_init__(self) -> None:
        require(self.baud in SUPPORTED_BAUDS, "baud", self.baud,
                f"must be one of {list(SUPPORTED_BAUDS)}")
        require(self.protocol == 2.0, "protocol", self.protocol,
                "must be 2.0 (sync read is a Protocol 2.0 instruction)")
        require(self.bus_watchdog_ms % BUS_WATCHDOG_UNIT_MS == 0, "bus_watchdog_ms",
                self.bus_watchdog_ms, f"must be a multiple of {BUS_WATCHDOG_UNIT_MS} ms")
        require(len(self.joints) >= 1, "joints", self.joints, "needs at least one joint")
        ids = [j.servo_id for j in self.joints]
        require(len(set(ids)) == len(ids), "joints", ids, "servo ids must be unique")
        names = [j.name for j in self.joints]
        require(len(set(names)) == len(names), "joints", names, "joint names must be unique")


class Xm430BusError(RuntimeError):
    """The bus cannot run; ``servo_id`` and ``register`` say where, when known."""

    def __init__(self, message: str, *, servo_id: int | None = None,
                 register: Register | None = None) -> None:
        super().__init__(message)
        self.servo_id = servo_id
        self.register = register


@dataclass(frozen=True, eq=False)
class JointReading:
    """One cycle, per joint in the configured order; joint-side SI units.

    A *stale* joint gave no valid status packet this cycle: its values are those of its last
    fresh reply, ``age_s`` old. ``hardware_error`` is the Hardware Error Status (70) of the last
    poll (0: none; :func:`~.xm430_table.decode_hardware_error` names the bits)."""

    stamp_s: float  # time.monotonic() after the read
    names: tuple[str, ...]
    eta_rad: np.ndarray
    eta_dot_rad_s: np.ndarray
    current_A: np.ndarray
    tau_est_Nm: np.ndarray  # servo model of current_A
    current_cmd_A: np.ndarray  # Goal Current written this cycle (after the clamp)
    stale: tuple[bool, ...]
    age_s: np.ndarray
    hardware_error: tuple[int, ...]
    watchdog_tripped: tuple[bool, ...]

    @property
    def ok(self) -> bool:
        """No joint stale, no hardware error, no tripped watchdog."""
        return not (any(self.stale) or any(self.hardware_error) or any(self.watchdog_tripped))


@dataclass(frozen=True)
class Xm430BusState:
    """Counters and health of the bus, per joint where a tuple."""

    open: bool
    fast_sync_read: bool
    cycles: int
    read_retries: int  # cycles whose read was repeated for servos that had not answered
    failures: tuple[int, ...]  # cycles without a valid reply, after the retry
    consecutive_failures: tuple[int, ...]
    last_failure: tuple[str | None, ...]
    nonfinite_commands: int  # torques written as 0 because they were not finite
    clamped_commands: int  # torques whose current was clamped to the limit
    write_failures: int  # Goal Current sync writes the port refused
    alerts: int  # status packets with the Alert bit
    error_polls: int
    poll_failures: int  # servos that did not answer an error poll
    hardware_error: tuple[int, ...]
    watchdog_tripped: tuple[bool, ...]
    torque_enabled: tuple[bool, ...]  # as last written; off once a hardware error is seen
    reboots: int
    recoveries: int
    last_error: str | None


@dataclass
class _Joint:
    cfg: Xm430JointConfig
    limit_lsb: int
    zero_ticks: int = 0  # zero_offset_ticks in the current turn
    ticks: int = 0  # unwrapped Present Position
    eta_rad: float = 0.0
    eta_dot_rad_s: float = 0.0
    current_A: float = 0.0
    fresh_s: float = 0.0
    consecutive: int = 0
    failures: int = 0
    last_failure: str | None = None
    hardware_error: int = 0
    watchdog_tripped: bool = False
    torque_enabled: bool = False

    @property
    def id(self) -> int:
        return self.cfg.servo_id

    @property
    def label(self) -> str:
        return f"servo {self.cfg.servo_id} ({self.cfg.name})"


@dataclass
class _Replies:
    """Valid status packets of one sync read by servo id, and why the others are missing."""

    data: dict[int, bytes] = field(default_factory=dict)
    errors: dict[int, int] = field(default_factory=dict)  # error byte of each valid packet
    missing: dict[int, str] = field(default_factory=dict)


class Xm430Bus:
    """The arm's XM430 bus; see the module docstring. Every method is called from one thread
    (the one that called :meth:`open`)."""

    def __init__(self, config: Xm430BusConfig, *, logger: logging.Logger | None = None) -> None:
        # A hand-built config has not met its declared ranges; load() checks them all.
        self.config: Xm430BusConfig = load(Xm430BusConfig, to_dict(config), "xm430_bus")
        self._log = logger if logger is not None else logging.getLogger(__name__)
        self.model = ServoModel(self.config.servo_model)
        self._joints = [_Joint(j, current_limit_lsb(j.current_limit_A))
                        for j in self.config.joints]
        self.names: tuple[str, ...] = tuple(j.name for j in self.config.joints)
        self._port = None
        self._ph = None
        self._goal_writer = None
        self._owner: threading.Thread | None = None
        self._open = False
        self._closed = False
        self._failed: Xm430BusError | None = None
        self._fast = False
        self._sdk_fast = False
        self._next_poll_s = 0.0
        self._cycles = 0
        self._read_retries = 0
        self._nonfinite = 0
        self._clamped = 0
        self._write_failures = 0
        self._alerts = 0
        self._error_polls = 0
        self._poll_failures = 0
        self._reboots = 0
        self._recoveries = 0
        self._last_error: str | None = None
        self._throttle = ThrottledLog(self._log, _WARN_INTERVAL_S)

    # --- life cycle --------------------------------------------------------------------------

    def open(self, torque: bool = True) -> None:
        """Open the port and run the start-up sequence (module docstring); raises
        Xm430BusError, after a best-effort shutdown, when any step fails. The torque is on when
        it returns: the first :meth:`cycle` is due within ``bus_watchdog_ms``. With ``torque``
        False every servo is checked and configured but left with its torque off, until
        :meth:`enable_torque`."""
        if self._port is not None:
            raise Xm430BusError("bus already opened (a closed bus cannot be reopened)")
        cfg = self.config
        self._owner = threading.current_thread()
        self._port = PortHandler(cfg.port)
        self._ph = PacketHandler(cfg.protocol)
        try:
            opened = self._port.setBaudRate(cfg.baud)  # opens the port
        except Exception as err:
            self._port = None
            raise Xm430BusError(f"cannot open {cfg.port!r} at {cfg.baud} bit/s: {err}") from err
        if not opened:
            self._port = None
            raise Xm430BusError(f"dynamixel_sdk refuses {cfg.baud} bit/s on {cfg.port!r}")
        self._goal_writer = GroupSyncWrite(self._port, self._ph, GOAL_CURRENT.address,
                                           GOAL_CURRENT.size)
        self._sdk_fast = "fast_option" in inspect.signature(self._ph.syncReadTx).parameters
        try:
            self._start_up(torque)
        except BaseException as err:
            self._last_error = str(err)
            self.close()
            raise
        self._open = True
        self._log.info("XM430 bus on %s at %d bit/s: %s, %s%s", cfg.port, cfg.baud,
                       ", ".join(j.label for j in self._joints),
                       "fast sync read" if self._fast else "sync read",
                       "" if torque else ", torque off")

    def enable_torque(self) -> None:
        """Torque Enable = 1 on every servo, read back, after a fresh read of every joint
        within its safety limits (a joint may have moved while its torque was off; the sync
        read tried ``max_consecutive_failures`` times, at least 3, while a servo does not
        answer). Raises Xm430BusError, with Goal Current 0 and the torque off again on every
        servo (best effort) and the bus still open, when a step fails. The first :meth:`cycle`
        is then due within ``bus_watchdog_ms``."""
        self._require_running("enable_torque")
        try:
            try:
                # as many tries as the cycle tolerates missed replies in a row: a stalled
                # servo (or emulator) is no fault until then
                for attempt in range(max(_ATTEMPTS, self.config.max_consecutive_failures)):
                    if attempt:
                        self._drain()
                    replies = self._read_feedback(self._joints, fast=False)
                    if not replies.missing:
                        break
                now = time.monotonic()
                for j in self._joints:
                    self._update(j, self._reply_of(j, replies, "before Torque Enable"), now)
                    self._require_within_limits(j, "", "torque left off")
                for j in self._joints:
                    self._enable(j)
            except OSError as err:  # serial.SerialException included
                raise Xm430BusError(f"I/O error on {self.config.port}: {err}") from err
        except Xm430BusError as err:
            self._last_error = str(err)
            self._stop_servos()
            raise
        self._log.info("XM430 bus on %s: torque on", self.config.port)

    def disable_torque(self) -> None:
        """Goal Current 0, then Torque Enable 0, on every servo (each step attempted, failures
        logged); the port stays open. Raises Xm430BusError naming the servos whose Torque
        Enable = 0 was not acknowledged."""
        self._require_running("disable_torque")
        self._stop_servos()
        on = [j.label for j in self._joints if j.torque_enabled]
        if on:
            raise Xm430BusError(f"torque off not acknowledged by {', '.join(on)}")
        self._log.info("XM430 bus on %s: torque off", self.config.port)

    def close(self) -> None:
        """Goal Current 0, then Torque Enable 0, on every servo, then close the port; each step
        is attempted even if an earlier one failed. Idempotent."""
        if self._port is None or self._closed:
            return
        self._check_owner("close")
        self._closed = True
        self._open = False
        try:
            self._stop_servos()
        finally:
            try:
                self._port.closePort()
            except Exception as err:  # a vanished USB device may refuse even this
                self._log.warning("closing %s: %s", self.config.port, err)
        self._log.info("XM430 bus on %s closed", self.config.port)

    def __enter__(self) -> Xm430Bus:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        """Started up, not closed, not stopped by a fault."""
        return self._open and self._failed is None

    def state(self) -> Xm430BusState:
        """A snapshot of the counters (call it from the bus thread)."""
        js = self._joints
        return Xm430BusState(
            open=self.is_open, fast_sync_read=self._fast, cycles=self._cycles,
            read_retries=self._read_retries, failures=tuple(j.failures for j in js),
            consecutive_failures=tuple(j.consecutive for j in js),
            last_failure=tuple(j.last_failure for j in js), nonfinite_commands=self._nonfinite,
            clamped_commands=self._clamped, write_failures=self._write_failures,
            alerts=self._alerts, error_polls=self._error_polls,
            poll_failures=self._poll_failures,
            hardware_error=tuple(j.hardware_error for j in js),
            watchdog_tripped=tuple(j.watchdog_tripped for j in js),
            torque_enabled=tuple(j.torque_enabled for j in js), reboots=self._reboots,
            recoveries=self._recoveries, last_error=self._last_error)

    # --- start-up ----------------------------------------------------------------------------

    def _start_up(self, torque: bool) -> None:
        for j in self._joints:
            self._identify(j)
        for j in self._joints:
            hes = self._read(j, HARDWARE_ERROR_STATUS)
            if hes:
                if not self.config.reboot_on_error:
                    raise Xm430BusError(
                        f"{j.label}: {HARDWARE_ERROR_STATUS} = {describe_hardware_error(hes)}, "
                        f"latched until REBOOT: power-cycle the servo or set reboot_on_error",
                        servo_id=j.id, register=HARDWARE_ERROR_STATUS)
                self._log.warning("%s: %s = %s at start-up: rebooting it", j.label,
                                  HARDWARE_ERROR_STATUS, describe_hardware_error(hes))
                self._reboot(j)
        for j in self._joints:
            self._configure(j)
        self._seed(self._joints)
        self._fast = self.config.use_fast_sync_read and self._probe_fast()
        if torque:
            for j in self._joints:
                self._enable(j)
        self._next_poll_s = time.monotonic() + 1.0 / self.config.error_poll_hz

    def _identify(self, j: _Joint) -> None:
        cfg = self.config
        for _attempt in range(_ATTEMPTS):
            self._port.is_using = False
            model, result, _error = self._ph.ping(self._port, j.id)
            if result == COMM_SUCCESS:
                break
        if result != COMM_SUCCESS:
            raise Xm430BusError(
                f"{j.label}: no reply to PING on {cfg.port} at {cfg.baud} bit/s "
                f"({self._ph.getTxRxResult(result)}): check the ID, the servo's Baud Rate (8), "
                f"power and cabling", servo_id=j.id)
        if model != MODEL_NUMBER_XM430_W350:
            raise Xm430BusError(f"{j.label}: {MODEL_NUMBER} is {model}, expected "
                                f"{MODEL_NUMBER_XM430_W350} (XM430-W350)", servo_id=j.id,
                                register=MODEL_NUMBER)
        firmware = self._read(j, FIRMWARE_VERSION)
        if cfg.bus_watchdog_ms and firmware < BUS_WATCHDOG_MIN_FIRMWARE:
            raise Xm430BusError(f"{j.label}: {FIRMWARE_VERSION} is {firmware}: {BUS_WATCHDOG} "
                                f"needs v{BUS_WATCHDOG_MIN_FIRMWARE} or later (or set "
                                f"bus_watchdog_ms: 0)", servo_id=j.id, register=BUS_WATCHDOG)
        self._log.info("%s: XM430-W350, firmware v%d", j.label, firmware)

    def _configure(self, j: _Joint) -> None:
        """The start-up configuration of one servo, torque off, each register read back."""
        watchdog = self.config.bus_watchdog_ms // BUS_WATCHDOG_UNIT_MS
        self._write(j, TORQUE_ENABLE, 0)
        j.torque_enabled = False
        self._write(j, RETURN_DELAY_TIME, 0)
        self._write(j, OPERATING_MODE, OPERATING_MODE_CURRENT)
        self._write(j, CURRENT_LIMIT, j.limit_lsb)
        self._write(j, BUS_WATCHDOG, 0)  # clears a tripped watchdog
        if watchdog:
            self._write(j, BUS_WATCHDOG, watchdog)
        self._write(j, GOAL_CURRENT, 0)  # the mode switch set it to Current Limit
        for reg, value in ((TORQUE_ENABLE, 0), (RETURN_DELAY_TIME, 0),
                           (OPERATING_MODE, OPERATING_MODE_CURRENT), (CURRENT_LIMIT, j.limit_lsb),
                           (BUS_WATCHDOG, watchdog), (GOAL_CURRENT, 0)):
            self._verify(j, reg, value)
        j.watchdog_tripped = False

    def _enable(self, j: _Joint) -> None:
        self._write(j, TORQUE_ENABLE, 1)
        self._verify(j, TORQUE_ENABLE, 1)
        j.torque_enabled = True

    def _seed(self, joints: Sequence[_Joint]) -> None:
        """First positions after a power-on or reboot: the zero's turn nearest the count."""
        replies = self._read_feedback(joints, fast=False)
        now = time.monotonic()
        for j in joints:
            data = self._reply_of(j, replies, f"({FEEDBACK_START}–"
                                              f"{FEEDBACK_START + FEEDBACK_LENGTH - 1})")
            ticks = to_signed(int.from_bytes(data[6:10], "little"), 32)
            j.ticks = ticks
            j.zero_ticks = nearest_turn_zero(ticks, j.cfg.zero_offset_ticks)
            self._update(j, data, now)
            self._require_within_limits(j, " at start-up", "move the joint into them, or check "
                                                           "zero_offset_ticks and direction")

    @staticmethod
    def _reply_of(j: _Joint, replies, when: str) -> bytes:
        """``j``'s data in a sync read of its feedback; Xm430BusError naming why it has none."""
        data = replies.data.get(j.id)
        if data is None:
            raise Xm430BusError(f"{j.label}: no valid reply to the sync read of Present Current/"
                                f"Velocity/Position {when}: {replies.missing.get(j.id)}",
                                servo_id=j.id)
        return data

    @staticmethod
    def _require_within_limits(j: _Joint, when: str, advice: str) -> None:
        """Xm430BusError unless ``j``'s position is within its safety limits."""
        lo, hi = j.cfg.limits_rad
        if not lo <= j.eta_rad <= hi:
            raise Xm430BusError(f"{j.label}: η = {j.eta_rad:.3f} rad{when}, outside the safety "
                                f"limits [{lo}, {hi}] rad: {advice}", servo_id=j.id)

    def _probe_fast(self) -> bool:
        if not self._sdk_fast:
            self._log.warning("this dynamixel_sdk has no fast sync read; using sync read")
            return False
        replies = self._sync_read(self._joints, FEEDBACK_START, FEEDBACK_LENGTH, fast=True)
        if not replies.missing:
            return True
        reason = "; ".join(f"servo {i}: {why}" for i, why in replies.missing.items())
        self._log.warning("fast sync read (0x8A) not answered (%s): using sync read (0x82)",
                          reason)
        time.sleep(self.config.reply_timeout_ms / 1000.0)  # let late answers arrive, then drop
        self._port.clearPort()
        return False

    # --- the cycle ---------------------------------------------------------------------------

    def cycle(self, tau_Nm: Sequence[float] | Callable[[JointReading], Sequence[float]]
              ) -> JointReading:
        """Read every joint, then write the Goal Currents for the joint torques ``tau_Nm``
        (N·m, one per joint, configured order). ``tau_Nm`` may also be a controller,
        ``tau = control(reading)``, called between the read and the write so its torque goes
        out in the same cycle (its reading's ``current_cmd_A`` is NaN: not written yet).
        Raises Xm430BusError, with the torque off on every servo, after
        ``max_consecutive_failures``, outside the safety limits, or when the port fails (e.g.
        the USB device vanished)."""
        self._require_running("cycle")
        control = tau_Nm if callable(tau_Nm) else None
        tau = None if control is not None else self._torques(tau_Nm)
        try:
            return self._cycle(tau, control)
        except OSError as err:  # serial.SerialException included
            self._fail(Xm430BusError(f"I/O error on {self.config.port}: {err}: torque off on "
                                     f"every servo (best effort)"))

    def _torques(self, tau_Nm: Sequence[float]) -> np.ndarray:
        tau = np.asarray(tau_Nm, dtype=float)
        if tau.shape != (len(self._joints),):
            raise ValueError(f"tau_Nm must have shape ({len(self._joints)},), got {tau.shape}")
        return tau

    def _cycle(self, tau: np.ndarray | None,
               control: Callable[[JointReading], Sequence[float]] | None) -> JointReading:
        js = self._joints
        replies = self._read_feedback(js, fast=self._fast)
        now = time.monotonic()
        alert = False
        for j in js:
            data = replies.data.get(j.id)
            if data is None:
                j.consecutive += 1
                j.failures += 1
                j.last_failure = replies.missing.get(j.id, "no status packet")
                self._warn(f"stale{j.id}", f"{j.label}: no valid status packet "
                                           f"({j.last_failure}); joint stale")
                continue
            j.consecutive = 0
            self._update(j, data, now)
            if replies.errors[j.id] & STATUS_ALERT:
                alert = True
                self._alerts += 1
        stale = tuple(j.fresh_s != now for j in js)
        for j, is_stale in zip(js, stale, strict=True):
            if j.consecutive >= self.config.max_consecutive_failures:
                self._fail(Xm430BusError(
                    f"{j.label}: no valid status packet to the sync read of Present Current/"
                    f"Velocity/Position in {j.consecutive} consecutive cycles (last: "
                    f"{j.last_failure}): torque off on every servo", servo_id=j.id))
            lo, hi = j.cfg.limits_rad
            if not is_stale and not lo <= j.eta_rad <= hi:
                self._fail(Xm430BusError(
                    f"{j.label}: η = {j.eta_rad:.3f} rad outside the safety limits [{lo}, {hi}] "
                    f"rad: torque off on every servo", servo_id=j.id))
        eta = _frozen([j.eta_rad for j in js])
        eta_dot = _frozen([j.eta_dot_rad_s for j in js])
        current = _frozen([j.current_A for j in js])
        age = _frozen([now - j.fresh_s for j in js])
        tau_est = _frozen([self.model.torque_Nm(c) for c in current])
        if control is not None:
            tau = self._torques(control(JointReading(
                stamp_s=now, names=self.names, eta_rad=eta, eta_dot_rad_s=eta_dot,
                current_A=current, tau_est_Nm=tau_est, current_cmd_A=_frozen([math.nan] * len(js)),
                stale=stale, age_s=age, hardware_error=tuple(j.hardware_error for j in js),
                watchdog_tripped=tuple(j.watchdog_tripped for j in js))))
        current_cmd = _frozen(self._write_goal_currents(tau))
        if alert or now >= self._next_poll_s:
            try:
                self._poll_status(now)
            except Xm430BusError as err:
                self._fail(err)
        self._cycles += 1
        return JointReading(
            stamp_s=now, names=self.names, eta_rad=eta, eta_dot_rad_s=eta_dot,
            current_A=current, tau_est_Nm=tau_est, current_cmd_A=current_cmd, stale=stale,
            age_s=age, hardware_error=tuple(j.hardware_error for j in js),  # after the poll
            watchdog_tripped=tuple(j.watchdog_tripped for j in js))

    def _update(self, j: _Joint, data: bytes, now: float) -> None:
        """Joint values from the 10 bytes of Present Current, Velocity and Position."""
        d = j.cfg.direction
        current = to_signed(int.from_bytes(data[0:2], "little"), 16)
        velocity = to_signed(int.from_bytes(data[2:6], "little"), 32)
        j.ticks = unwrap_ticks(j.ticks, int.from_bytes(data[6:10], "little"))
        j.eta_rad = ticks_to_rad(j.ticks, j.zero_ticks, d)
        j.eta_dot_rad_s = velocity_rad_s(velocity, d)
        j.current_A = current_from_lsb(current, d)
        j.fresh_s = now

    def _write_goal_currents(self, tau: np.ndarray) -> list[float]:
        """One sync write of Goal Current for the joint torques; returns the currents written
        (joint side, A)."""
        writer = self._goal_writer
        writer.clearParam()
        written = []
        for j, t in zip(self._joints, tau, strict=True):
            if math.isfinite(t):
                current = self.model.current_A(float(t))
                clamped = self.model.current_A(float(t), j.cfg.current_limit_A)
                if clamped != current:
                    self._clamped += 1
                lsb = min(max(current_to_lsb(clamped, j.cfg.direction), -j.limit_lsb),
                          j.limit_lsb)
            else:
                lsb = 0
                self._nonfinite += 1
                self._warn(f"nonfinite{j.id}", f"{j.label}: torque {t} is not finite: "
                                               f"Goal Current 0 written instead")
            raw = to_unsigned(lsb, 16)
            writer.addParam(j.id, [raw & 0xFF, raw >> 8])
            written.append(current_from_lsb(lsb, j.cfg.direction))
        result = writer.txPacket()
        if result != COMM_SUCCESS:
            self._write_failures += 1
            self._warn("write", f"Goal Current sync write failed: "
                                f"{self._ph.getTxRxResult(result)}")
        return written

    def _write_zero_goals(self, joints: Sequence[_Joint]) -> None:
        """Goal Current 0 to ``joints`` in one sync write (no status packet)."""
        writer = self._goal_writer
        writer.clearParam()
        for j in joints:
            writer.addParam(j.id, [0, 0])
        writer.txPacket()

    # --- reading -----------------------------------------------------------------------------

    def _read_feedback(self, joints: Sequence[_Joint], fast: bool) -> _Replies:
        """The feedback block of ``joints``; servos without a valid reply asked once more."""
        replies = self._sync_read(joints, FEEDBACK_START, FEEDBACK_LENGTH, fast)
        retry = [j for j in joints if j.id in replies.missing]
        if retry:
            self._read_retries += 1
            again = self._sync_read(retry, FEEDBACK_START, FEEDBACK_LENGTH, fast=False)
            for j in retry:
                if j.id in again.data:
                    replies.data[j.id] = again.data[j.id]
                    replies.errors[j.id] = again.errors[j.id]
                    del replies.missing[j.id]
                else:
                    replies.missing[j.id] = again.missing[j.id]
        return replies

    def _sync_read(self, joints: Sequence[_Joint], start: int, length: int,
                   fast: bool) -> _Replies:
        """One (fast) sync read; status packets are taken as they come, by servo id."""
        ids = [j.id for j in joints]
        port, ph = self._port, self._ph
        replies = _Replies()
        port.is_using = False  # an interrupted transaction must not leave the port 'busy'
        extra = (fast,) if self._sdk_fast else ()
        result = ph.syncReadTx(port, start, length, ids, len(ids), *extra)
        if result != COMM_SUCCESS:
            port.is_using = False
            replies.missing = dict.fromkeys(ids, f"sync read not sent: {ph.getTxRxResult(result)}")
            return replies
        port.setPacketTimeoutMillis(self.config.reply_timeout_ms)
        try:
            if fast:
                self._receive_fast(ids, length, replies)
            else:
                self._receive(ids, length, replies)
        finally:
            port.is_using = False
        return replies

    def _receive(self, ids: list[int], length: int, replies: _Replies) -> None:
        """Status packets of a sync read, one per servo, until all came or the timeout."""
        reason = "no status packet"
        for _ in range(len(ids) + 4):  # a few stray packets (late answers) are skipped
            if len(replies.data) + len(replies.missing) == len(ids):
                break
            self._wait_readable()
            packet, result = self._ph.rxPacket(self._port, False)
            if result != COMM_SUCCESS:
                reason = self._ph.getTxRxResult(result)
                if not self._port.isPacketTimeout() and packet:
                    continue  # a corrupt packet: the next servo's may still come
                break
            sid = packet[PKT_ID]
            if sid not in ids or sid in replies.data or sid in replies.missing:
                continue
            error = packet[PKT_ERROR]
            n = (packet[PKT_LENGTH_L] | packet[PKT_LENGTH_H] << 8) - 4
            if error & ~STATUS_ALERT:
                replies.missing[sid] = f"status error {describe_status_error(error)}"
            elif n != length:
                replies.missing[sid] = f"status packet with {n} data bytes, expected {length}"
            else:
                replies.data[sid] = bytes(packet[PKT_ERROR + 1:PKT_ERROR + 1 + length])
                replies.errors[sid] = error
        for sid in ids:
            if sid not in replies.data and sid not in replies.missing:
                replies.missing[sid] = reason

    def _receive_fast(self, ids: list[int], length: int, replies: _Replies) -> None:
        """The one status packet of a fast sync read: per servo Error, ID, Data, CRC (the last
        CRC is the packet's, checked by the SDK); anything else fails every servo."""
        self._wait_readable()
        packet, result = self._ph.rxPacket(self._port, True)
        size = length + 4
        if result != COMM_SUCCESS:
            reason = self._ph.getTxRxResult(result)
        elif packet[PKT_ID] != BROADCAST_ID or \
                (packet[PKT_LENGTH_L] | packet[PKT_LENGTH_H] << 8) != 1 + size * len(ids):
            reason = "fast sync read status packet of the wrong id or length"
        else:
            seen: dict[int, tuple[int, bytes]] = {}
            for k in range(len(ids)):
                base = PKT_ERROR + k * size
                seen[packet[base + 1]] = (packet[base], bytes(packet[base + 2:base + 2 + length]))
            if set(seen) == set(ids):
                for sid, (error, data) in seen.items():
                    if error & ~STATUS_ALERT:
                        replies.missing[sid] = f"status error {describe_status_error(error)}"
                    else:
                        replies.data[sid], replies.errors[sid] = data, error
                return
            reason = f"fast sync read answered by ids {sorted(seen)}, expected {ids}"
        replies.missing = dict.fromkeys(ids, reason)

    def _wait_readable(self) -> None:
        """Sleep in select() until a byte arrives or the packet timeout ends: the SDK's rxPacket
        polls the port in a loop that holds the GIL, which starves every other thread of the
        process (ROS executor, twin) while a servo is slow or silent."""
        port = self._port
        remaining_ms = port.packet_timeout - port.getTimeSinceStart()
        if remaining_ms > 0.0 and not port.getBytesAvailable():
            select.select([port.ser.fileno()], [], [], remaining_ms / 1000.0)

    # --- errors and recovery -----------------------------------------------------------------

    def _poll_status(self, now: float) -> None:
        """Hardware Error Status (70) and Bus Watchdog (98) of every servo: two 1-byte sync
        reads (a block across the undefined addresses between them could earn Access Error)."""
        self._next_poll_s = now + 1.0 / self.config.error_poll_hz
        self._error_polls += 1
        errors = self._sync_read(self._joints, HARDWARE_ERROR_STATUS.address, 1, fast=False)
        watchdogs = self._sync_read(self._joints, BUS_WATCHDOG.address, 1, fast=False)
        for j in self._joints:
            hes_data, wd_data = errors.data.get(j.id), watchdogs.data.get(j.id)
            if hes_data is None or wd_data is None:
                self._poll_failures += 1
                reason = errors.missing.get(j.id) or watchdogs.missing.get(j.id)
                self._warn(f"poll{j.id}", f"{j.label}: no answer to the error poll ({reason})")
                continue
            hes = hes_data[0]
            tripped = to_signed(wd_data[0], 8) == BUS_WATCHDOG_TRIPPED
            if hes != j.hardware_error:
                if hes:
                    j.torque_enabled = False  # a shutdown clears Torque Enable
                    self._log.warning("%s: %s = %s: latched until REBOOT, torque off", j.label,
                                      HARDWARE_ERROR_STATUS, describe_hardware_error(hes))
                else:
                    self._log.info("%s: %s cleared", j.label, HARDWARE_ERROR_STATUS)
            if tripped and not j.watchdog_tripped:
                self._log.warning("%s: %s tripped (no instruction packet for %d ms): the servo "
                                  "stopped and ignores Goal Current", j.label, BUS_WATCHDOG,
                                  self.config.bus_watchdog_ms)
            j.hardware_error, j.watchdog_tripped = hes, tripped
            if (hes or tripped) and self.config.reboot_on_error:
                self._recover(j)

    def _recover(self, j: _Joint) -> None:
        """Every Goal Current to 0, REBOOT for a hardware error, start-up configuration again."""
        what = (describe_hardware_error(j.hardware_error) if j.hardware_error
                else f"{BUS_WATCHDOG} tripped")
        self._log.warning("%s: recovering from %s", j.label, what)
        self._write_zero_goals(self._joints)
        if j.hardware_error:
            self._reboot(j)
        self._configure(j)
        self._seed([j])
        self._enable(j)
        hes = self._read(j, HARDWARE_ERROR_STATUS)
        if hes:
            raise Xm430BusError(f"{j.label}: {HARDWARE_ERROR_STATUS} = "
                                f"{describe_hardware_error(hes)} again after REBOOT",
                                servo_id=j.id, register=HARDWARE_ERROR_STATUS)
        j.hardware_error = 0
        self._recoveries += 1
        self._log.warning("%s: recovered, torque on", j.label)

    def _reboot(self, j: _Joint) -> None:
        """REBOOT (0x08), then PING until the servo answers; the other servos get Goal Current 0
        meanwhile (which also feeds their bus watchdogs)."""
        result, error = self._ph.reboot(self._port, j.id)
        if result != COMM_SUCCESS:
            raise Xm430BusError(f"{j.label}: REBOOT not answered: "
                                f"{self._ph.getTxRxResult(result)}", servo_id=j.id)
        others = [o for o in self._joints if o is not j]
        deadline = time.monotonic() + _REBOOT_TIMEOUT_S
        while True:
            if others:
                self._write_zero_goals(others)
            _model, result, _error = self._ph.ping(self._port, j.id)
            if result == COMM_SUCCESS:
                break
            if time.monotonic() > deadline:
                raise Xm430BusError(f"{j.label}: no reply to PING within {_REBOOT_TIMEOUT_S} s "
                                    f"after REBOOT", servo_id=j.id)
        self._reboots += 1
        j.torque_enabled = False

    def _fail(self, err: Xm430BusError) -> NoReturn:
        """Stop every servo and raise ``err``; the bus refuses further cycles."""
        self._failed = err
        self._last_error = str(err)
        self._log.error("XM430 bus stopped: %s", err)
        self._stop_servos()
        raise err

    def _stop_servos(self) -> None:
        """Goal Current 0, then Torque Enable 0, on every servo; best effort, logged."""
        self._port.is_using = False
        try:
            self._write_zero_goals(self._joints)
        except Exception as err:
            self._log.warning("Goal Current 0 sync write failed: %s", err)
        for reg in (GOAL_CURRENT, TORQUE_ENABLE):
            for j in self._joints:
                try:
                    self._write(j, reg, 0)
                    if reg is TORQUE_ENABLE:
                        j.torque_enabled = False
                except Exception as err:
                    self._log.warning("shutdown: %s", err)

    # --- register access ---------------------------------------------------------------------

    def _write(self, j: _Joint, reg: Register, value: int) -> None:
        """Write ``value`` to ``reg`` of one servo and check its status packet (repeated, up to
        _ATTEMPTS times, on a communication failure)."""
        raw = to_unsigned(value, 8 * reg.size) if reg.signed else value
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx,
              4: self._ph.write4ByteTxRx}[reg.size]
        for attempt in range(_ATTEMPTS):
            if attempt:
                self._drain()
            self._port.is_using = False
            result, error = fn(self._port, j.id, reg.address, raw)
            if result == COMM_SUCCESS:
                break
        self._check(j, reg, f"writing {value} to", result, error)

    def _read(self, j: _Joint, reg: Register) -> int:
        fn = {1: self._ph.read1ByteTxRx, 2: self._ph.read2ByteTxRx,
              4: self._ph.read4ByteTxRx}[reg.size]
        for attempt in range(_ATTEMPTS):
            if attempt:
                self._drain()
            self._port.is_using = False
            data, result, error = fn(self._port, j.id, reg.address)
            if result == COMM_SUCCESS:
                break
        self._check(j, reg, "reading", result, error)
        return to_signed(data, 8 * reg.size) if reg.signed else data

    def _drain(self) -> None:
        """Before a repeated request: let a late status packet of the failed one arrive and
        drop it, so that it is not taken for the answer to the repeat."""
        time.sleep(self.config.reply_timeout_ms / 1000.0)
        self._port.clearPort()

    def _verify(self, j: _Joint, reg: Register, value: int) -> None:
        got = self._read(j, reg)
        if got != value:
            raise Xm430BusError(f"{j.label}: {reg} reads back {got}, {value} was written",
                                servo_id=j.id, register=reg)

    def _check(self, j: _Joint, reg: Register, what: str, result: int, error: int) -> None:
        if result != COMM_SUCCESS:
            raise Xm430BusError(f"{j.label}: {what} {reg}: {self._ph.getTxRxResult(result)}",
                                servo_id=j.id, register=reg)
        if error & ~STATUS_ALERT:
            raise Xm430BusError(f"{j.label}: {what} {reg}: the servo answered "
                                f"{describe_status_error(error)}", servo_id=j.id, register=reg)

    # --- helpers -----------------------------------------------------------------------------

    def _require_running(self, what: str) -> None:
        self._check_owner(what)
        if self._failed is not None:
            raise Xm430BusError(f"{what}: the bus stopped after: {self._failed}")
        if not self._open:
            raise Xm430BusError(f"{what}: the bus is not open")

    def _check_owner(self, what: str) -> None:
        current = threading.current_thread()
        owner = self._owner
        if owner is not None and owner is not current:
            if owner.is_alive():
                raise Xm430BusError(f"{what} called from thread {current.name!r}: the bus "
                                    f"belongs to thread {owner.name!r} (all bus I/O in one "
                                    f"thread)")
            self._owner = current  # the owner died: its successor may shut the bus down

    def _warn(self, key: str, message: str) -> None:
        self._throttle.warning(key, message)


def _frozen(values: Sequence[float]) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class Xm430RunnerState:
    """The runner's counters and the bus state of its last cycle."""

    running: bool  # the bus open in its thread, cycling or idle with the torque off
    cycles: int
    late_ticks: int  # periods skipped because a cycle ran late
    max_cycle_s: float  # longest cycle() so far
    command_timeouts: int  # times the torque command went stale and zero torque was sent
    last_error: BaseException | None
    bus: Xm430BusState | None
    cycling: bool = False  # torque on, the cycle running (between activate() and deactivate())


# phases of the bus thread
_OPENING, _IDLE, _ACTIVATING, _CYCLING, _DEACTIVATING, _CLOSED = (
    "opening", "idle", "activating", "cycling", "deactivating", "closed")


class Xm430BusRunner:
    """Owns the bus thread: opens the bus in it, cycles at ``rate_hz`` on absolute deadlines
    with the newest :meth:`set_torque` command (zero torque before the first and once a command
    is older than ``command_timeout_s``; None: never) — or, given ``control``, with the torques
    ``control(reading)`` returns inside each cycle (read, control, write in one period) — calls
    ``on_cycle(reading)`` after each cycle, and on any exit of the loop — stop(),
    an Xm430BusError, KeyboardInterrupt or SystemExit raised in the thread, or interpreter exit
    — closes the bus (Goal Current 0, Torque Enable 0, port closed).

    :meth:`start` does it all at once. A managed node takes the steps one by one: :meth:`open`
    (the bus started up with the torque off; the thread waits), :meth:`activate` (torque on,
    cycling), :meth:`deactivate` (cycle stopped, torque off, the bus still open; activate again
    or stop), :meth:`stop` (from any of them). Every bus access stays in the one thread."""

    def __init__(self, bus: Xm430Bus, rate_hz: float = 100.0, *,
                 command_timeout_s: float | None = 0.1,
                 logger: logging.Logger | None = None,
                 control: Callable[[JointReading], Sequence[float]] | None = None,
                 on_cycle: Callable[[JointReading], None] | None = None) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.bus = bus
        self._control = control
        self._on_cycle = on_cycle
        self.rate_hz = float(rate_hz)
        self.command_timeout_s = command_timeout_s
        self._log = logger if logger is not None else logging.getLogger(__name__)
        self._n = len(bus.names)
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # a phase change, a request, stop()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._phase = _OPENING
        self._want_cycling = False
        self._request_error: Xm430BusError | None = None  # of the last activate()
        self._tau = np.zeros(self._n)
        self._tau_stamp_s: float | None = None
        self._timed_out = False
        self._latest: JointReading | None = None
        self._bus_state: Xm430BusState | None = None
        self._cycles = 0
        self._late_ticks = 0
        self._max_cycle_s = 0.0
        self._command_timeouts = 0
        self._error: BaseException | None = None

    # --- life cycle (caller's thread) ---------------------------------------------------------

    def start(self, timeout_s: float = _START_TIMEOUT_S) -> None:
        """:meth:`open`, then :meth:`activate`: the bus cycling under torque; raises the
        Xm430BusError of either (the runner stopped)."""
        self.open(timeout_s)
        try:
            self.activate(timeout_s)
        except Xm430BusError:
            self.stop()
            raise

    def open(self, timeout_s: float = _START_TIMEOUT_S) -> None:
        """Start the thread and wait for the bus start-up with the torque off; raises its
        Xm430BusError (the runner stopped). The thread then waits for :meth:`activate` or
        :meth:`stop`."""
        if self._thread is not None:
            raise Xm430BusError("runner already started (a stopped runner cannot be restarted)")
        if self.bus.is_open:
            raise Xm430BusError("the runner opens the bus in its own thread: give it an "
                                "unopened Xm430Bus")
        self._thread = threading.Thread(target=self._run, name="xm430_bus", daemon=True)
        self._thread.start()
        atexit.register(self.stop)
        with self._changed:
            opened = self._changed.wait_for(lambda: self._phase != _OPENING, timeout_s)
        if not opened:
            self.stop()
            raise Xm430BusError(f"bus start-up not finished within {timeout_s} s")
        if self._error is not None:
            self.stop()
            if isinstance(self._error, Xm430BusError):
                raise self._error
            raise Xm430BusError(f"bus start-up failed: {self._error!r}") from self._error

    def activate(self, timeout_s: float = _START_TIMEOUT_S) -> None:
        """Torque on (after a fresh read within the safety limits), then the cycle running;
        raises Xm430BusError when that fails — the torque off again, the bus still open — or
        the bus is not open."""
        with self._changed:
            if self._phase == _CYCLING:
                return
            if self._phase != _IDLE or self._stop.is_set():
                raise Xm430BusError(f"activate: the bus is {self._phase}"
                                    + (f" after: {self._error}" if self._error else ""))
            self._want_cycling, self._request_error = True, None
            self._tau, self._tau_stamp_s = np.zeros(self._n), None  # no command from before
            self._changed.notify_all()
            done = self._changed.wait_for(
                lambda: self._phase == _CYCLING or self._request_error is not None
                or self._phase == _CLOSED, timeout_s)
            if self._request_error is not None:
                raise self._request_error
            if self._phase == _CLOSED:
                raise Xm430BusError(f"activate: the bus stopped after: {self._error!r}")
        if not done:
            self.stop()
            raise Xm430BusError(f"torque on not finished within {timeout_s} s: bus stopped")

    def deactivate(self, timeout_s: float = _STOP_TIMEOUT_S) -> None:
        """The cycle stopped, then Goal Current 0 and Torque Enable 0 on every servo; the bus
        stays open for :meth:`activate` or :meth:`stop`. Nothing to do unless cycling. Raises
        Xm430BusError when a servo did not acknowledge its torque off: the thread then closes
        the bus (trying once more) and ends."""
        with self._changed:
            self._want_cycling, self._request_error = False, None
            self._changed.notify_all()
            done = self._changed.wait_for(lambda: self._phase in (_IDLE, _CLOSED, _OPENING),
                                          timeout_s)
            error = self._request_error
        if not done:
            self.stop()
            raise Xm430BusError(f"torque off not finished within {timeout_s} s: bus stopped")
        if error is not None:
            raise error

    def stop(self, timeout_s: float = _STOP_TIMEOUT_S) -> None:
        """Stop the loop, which closes the bus; idempotent, from any phase."""
        self._stop.set()
        with self._changed:
            self._changed.notify_all()
        atexit.unregister(self.stop)
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)
            if thread.is_alive():
                self._log.error("XM430 bus thread did not stop within %.1f s", timeout_s)

    def __enter__(self) -> Xm430BusRunner:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        """The bus is open in the thread (cycling, or idle with the torque off)."""
        thread = self._thread
        return thread is not None and thread.is_alive() and self._error is None \
            and self._phase not in (_OPENING, _CLOSED) and not self._stop.is_set()

    @property
    def cycling(self) -> bool:
        """Torque on and the cycle running."""
        return self.running and self._phase == _CYCLING

    @property
    def last_error(self) -> BaseException | None:
        """What ended the loop (None while it runs or after a plain stop())."""
        return self._error

    def set_torque(self, tau_Nm: Sequence[float]) -> None:
        """The newest joint torques (N·m, configured order); thread-safe."""
        tau = np.array(tau_Nm, dtype=float)
        if tau.shape != (self._n,):
            raise ValueError(f"tau_Nm must have shape ({self._n},), got {tau.shape}")
        with self._lock:
            self._tau = tau
            self._tau_stamp_s = time.monotonic()

    def latest(self) -> JointReading | None:
        """The reading of the last cycle (None before the first); thread-safe."""
        with self._lock:
            return self._latest

    def state(self) -> Xm430RunnerState:
        running, cycling = self.running, self.cycling
        with self._lock:
            return Xm430RunnerState(
                running=running, cycles=self._cycles, late_ticks=self._late_ticks,
                max_cycle_s=self._max_cycle_s, command_timeouts=self._command_timeouts,
                last_error=self._error, bus=self._bus_state, cycling=cycling)

    # --- the bus thread -----------------------------------------------------------------------

    def _command(self, now: float) -> np.ndarray:
        with self._lock:
            tau, stamp = self._tau, self._tau_stamp_s
            timeout = self.command_timeout_s
            if stamp is not None and timeout is not None and now - stamp > timeout:
                if not self._timed_out:
                    self._timed_out = True
                    self._command_timeouts += 1
                    self._log.warning("no torque command for %.3f s: zero torque", now - stamp)
                return np.zeros(self._n)
            self._timed_out = False
            return tau

    def _set_phase(self, phase: str) -> None:
        with self._changed:
            self._phase = phase
            self._changed.notify_all()

    def _run(self) -> None:
        bus = self.bus
        try:
            bus.open(torque=False)
        except BaseException as err:  # open() has shut the bus down already
            self._error = err
            self._set_phase(_CLOSED)
            return
        with self._lock:
            self._bus_state = bus.state()
        self._set_phase(_IDLE)
        try:
            while True:
                with self._changed:
                    self._changed.wait_for(lambda: self._stop.is_set() or self._want_cycling)
                    if self._stop.is_set():
                        break
                    self._phase = _ACTIVATING
                try:
                    bus.enable_torque()
                except Xm430BusError as err:  # the torque is off again; the bus stays open
                    with self._changed:
                        self._want_cycling, self._request_error = False, err
                        self._phase = _IDLE
                        self._bus_state = bus.state()
                        self._changed.notify_all()
                    continue
                self._set_phase(_CYCLING)
                self._cycle_until_deactivated()
                if self._stop.is_set():
                    break  # close() below turns the torque off
                self._set_phase(_DEACTIVATING)
                try:
                    bus.disable_torque()
                except Xm430BusError as err:  # unacknowledged: close() below tries again
                    self._request_error = err
                    raise
                with self._lock:
                    self._bus_state = bus.state()
                self._set_phase(_IDLE)
        except BaseException as err:  # KeyboardInterrupt and SystemExit too: shut down safely
            self._error = err
            if not isinstance(err, Xm430BusError):
                self._log.error("XM430 bus thread ended by %r", err)
        finally:
            try:
                bus.close()
            except BaseException as err:
                self._log.error("XM430 bus shutdown failed: %r", err)
            with self._changed:
                self._bus_state = bus.state()
                self._phase = _CLOSED
                self._changed.notify_all()

    def _cycle_until_deactivated(self) -> None:
        """The cycles on absolute deadlines, until stop() or deactivate()."""
        bus = self.bus
        period = 1.0 / self.rate_hz
        deadline = time.monotonic()
        while not self._stop.is_set() and self._want_cycling:
            t0 = time.monotonic()
            reading = bus.cycle(self._control if self._control is not None
                                else self._command(t0))
            elapsed = time.monotonic() - t0
            if self._on_cycle is not None:
                try:
                    self._on_cycle(reading)
                except Exception as err:  # a consumer's bug must not stop the bus
                    self._log.error("XM430 on_cycle callback failed: %r", err)
            state = bus.state()
            deadline, skipped = next_deadline(deadline, period, time.monotonic())
            with self._lock:
                self._latest, self._bus_state = reading, state
                self._cycles += 1
                self._late_ticks += skipped
                self._max_cycle_s = max(self._max_cycle_s, elapsed)
            delay = deadline - time.monotonic()
            if delay > 0.0:
                self._stop.wait(delay)
