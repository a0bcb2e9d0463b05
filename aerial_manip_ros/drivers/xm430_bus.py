"""The arm's DYNAMIXEL bus: XM430-W350 servos in current control, through dynamixel_sdk; no ROS.

:class:`Xm430Bus` is a plain object whose methods are all called from one thread: the SDK's
port and packet handlers are not thread-safe. :class:`Xm430BusRunner` owns that thread (at
SCHED_FIFO ``realtime_priority`` where the OS allows; refused: one warning): it opens the bus,
runs :meth:`Xm430Bus.cycle` at ``rate_hz`` on absolute deadlines with the newest torque
command, and shuts the bus down safely on any exit. Register facts are in :mod:`.xm430_table`,
the torque–current model and the units in :mod:`aerial_manip_ros.core.servo_model`.

Start-up (:meth:`Xm430Bus.open`), every failure an :class:`Xm430BusError` naming the servo and
the register: open the port at ``baud``; per servo PING (no reply: missing id) and Model Number
(0) = 1020, Firmware Version (6) ≥ 38 when the Bus Watchdog is used, Shutdown (63) (which
Hardware Error Status bits turn its torque off); Hardware Error Status (70) must have no bit of
the Shutdown set (or the servo is rebooted when ``reboot_on_error``; a bit outside it is
reported and tolerated); then, with the torque off: Torque Enable (64) = 0, Return Delay Time
(9) = 0, Operating Mode (11) = 0 (current), Current Limit (38), Bus Watchdog (98) = 0 (clears a
trip) then its value, Goal Current (102) = 0 (the mode switch has set it to Current Limit), each
read back. A first sync read seeds the positions (the multi-turn count restarts within one turn
at power-on: the zero's turn nearest the reading is taken, so each joint must be within ±π of
its zero) and checks the safety limits. The fast sync read is probed if configured. Torque
Enable = 1 on every servo comes last, read back — or, with ``open(torque=False)``, later:
:meth:`Xm430Bus.enable_torque` configures again a servo that restarted or whose watchdog
tripped, refuses one with a latched shutdown error, reads the joints again (they may have moved
while limp), checks the safety limits and enables the torque; :meth:`Xm430Bus.disable_torque`
turns it off again with the port left open (a managed node's configure, activate and
deactivate).

A cycle (:meth:`Xm430Bus.cycle`): one sync read (0x82) or fast sync read (0x8A) of addresses
120–135 of every servo — Realtime Tick, Moving, Moving Status, Present PWM, Present Current,
Velocity and Position; the tick and the three bytes after it cost 6 bytes a servo (0.18 ms a
cycle for 3 servos at 1 Mbit/s) and are what shows a restarted servo at once — then one sync
write (0x83) of Goal Current (102) computed by the servo model from the joint torques
(direction applied, clamped to the Current Limit in LSB, a non-finite torque written as 0 and
counted). The status packets are received with the SDK's packet handler (``syncReadTx`` +
``rxPacket``: its framing, CRC check and byte unstuffing; every read of the port — PING, READ
and WRITE replies too — sleeps in select() for the next byte, as the SDK's own wait spins
holding the GIL) rather than ``GroupSyncRead``,
because ``GroupSyncRead.rxPacket`` stops at the first servo that does not answer and then
reports every servo unavailable, and drops the error byte of each status packet.

Faults, each reported in the reading, in :meth:`Xm430Bus.state` (``problems``: one line per
joint that is not healthy, ``severe`` when the joint is not under control; ``events``: the
recent actions taken) and in the log:

- *No valid reply* (silence, a CRC error — counted in ``corrupt_replies`` —, a status error):
  the servos that gave none are asked again once, with a sync read of only them; still
  missing, the joint is *stale* in the reading (last values kept) and its consecutive failures
  counted; ``max_consecutive_failures`` in a row stop the bus (torque off on every servo,
  :class:`Xm430BusError`). A fresh position outside ``limits_rad`` does the same.
- *Hardware errors*: a status packet with the Alert bit (0x80) from a servo with no known error,
  and every 1/``error_poll_hz`` s, trigger a poll — sync reads of Torque Enable (64), Hardware
  Error Status (70) and Bus Watchdog (98). A bit in the servo's Shutdown (63) is a latched
  shutdown: the torque is off (the servo did it), reported until REBOOT, which the driver sends
  only with ``reboot_on_error`` (every Goal Current to 0, REBOOT, start-up configuration again,
  torque on). A bit outside the Shutdown set (input voltage, with the default 0x34) is reported
  as a warning only: the torque stays on, the servo keeps being commanded, no REBOOT.
- *A restarted servo* (its power lost and back; its RAM, Torque Enable and Bus Watchdog
  included, at the defaults, its position count folded into one turn): its Realtime Tick did
  not advance with the host's clock (by more than 50 ms, modulo its wrap) — confirmed by reading
  Torque Enable and Bus Watchdog, a false alarm only re-references the tick — or the poll finds
  the torque off without a shutdown error or the Bus Watchdog at 0: the joint is reported
  "torque off: servo restarted" in that cycle, its position re-seeded, and with
  ``recover_power_loss`` (default) configured again (start-up configuration, seed) and its
  torque enabled within the same cycle; without, it stays limp and reported until the next
  :meth:`~Xm430Bus.enable_torque`. A limp joint is never reported healthy.
- *A tripped Bus Watchdog* (the host silent longer than ``bus_watchdog_ms``: the servo stopped,
  Goal Current read-only): a gap of more than half the watchdog between two of the cycle's
  instructions triggers the poll at once, which re-arms the watchdog (0, then its value: no
  REBOOT) and says so, with the length of the gap.
- *Saturation*: a joint whose commanded current sits at its Current Limit for more than
  ``saturation_report_s`` is reported (a warning; the bus keeps running).

Shutdown (:meth:`Xm430Bus.close`, the context manager, or a fatal error): Goal Current 0 to every
servo (one sync write, then an acknowledged write each), then Torque Enable 0 to every servo,
then the port is closed; each step is attempted whatever failed before.
"""

from __future__ import annotations

import atexit
import fcntl
import inspect
import logging
import math
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np
from dynamixel_sdk import GroupSyncWrite, PacketHandler, PortHandler
from dynamixel_sdk.protocol2_packet_handler import PKT_ERROR, PKT_ID, PKT_LENGTH_H, PKT_LENGTH_L
from dynamixel_sdk.robotis_def import BROADCAST_ID, COMM_RX_CORRUPT, COMM_SUCCESS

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
from .timing import ThrottledLog, make_thread_realtime, next_deadline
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
    REALTIME_TICK,
    REALTIME_TICK_MODULUS,
    RETURN_DELAY_TIME,
    SHUTDOWN,
    SHUTDOWN_DEFAULT,
    STATUS_ALERT,
    SUPPORTED_BAUDS,
    TORQUE_ENABLE,
    Register,
    decode_feedback,
    describe_hardware_error,
    describe_status_error,
)

_ATTEMPTS = 3  # of a PING, READ or WRITE before its communication failure is an error
_REBOOT_TIMEOUT_S = 2.0  # wait for a rebooted servo to answer PING again
_WARN_INTERVAL_S = 1.0
_START_TIMEOUT_S = 10.0
_STOP_TIMEOUT_S = 5.0
_TICK_TOLERANCE_MS = 50.0
"""Realtime Tick may differ this much from the host's clock between two replies before the
servo is suspected of a restart (the reply's and the host's stamps are a few ms apart, more in
a host stall; a false alarm costs two reads and re-references the tick)."""
_RECOVERY_RETRY_S = 0.5  # a failed recovery of a restarted servo is tried again after this
_EVENTS_KEPT = 32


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
    recover_power_loss: bool = param(True, description=(
        "a servo that restarted (power lost and back: torque off, RAM at its defaults) is "
        "configured again and its torque enabled at once; false: it stays limp, reported as an "
        "error, until the next torque-on (activate)"))
    saturation_report_s: float = param(1.0, units="s", positive=True, max=60.0, description=(
        "a joint whose Goal Current sits at its Current Limit longer than this is reported "
        "(warning; the bus keeps running)"))
    realtime_priority: int = param(0, min=0, max=99, read_only=True, description=(
        "SCHED_FIFO priority of the bus thread (0: normal scheduling; refused by the OS: one "
        "warning, normal scheduling)"))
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
    torque_enabled: tuple[bool, ...] = ()  # as the driver knows it after this cycle's read
    restarted: tuple[bool, ...] = ()  # restarted (power lost), limp until recovered
    saturated_s: np.ndarray | None = None  # how long each Goal Current has sat at the limit

    @property
    def ok(self) -> bool:
        """No joint stale, no hardware error, no tripped watchdog, no restarted servo, the
        torque on everywhere."""
        return not (any(self.stale) or any(self.hardware_error) or any(self.watchdog_tripped)
                    or any(self.restarted) or not all(self.torque_enabled))


@dataclass(frozen=True)
class JointProblem:
    """Why one joint is not healthy: ``severe`` when it is not under control (torque off, a
    latched shutdown, a tripped watchdog), else a warning (stale, saturated, an error bit
    outside the Shutdown set). ``text`` names the joint and the servo."""

    name: str
    servo_id: int
    severe: bool
    text: str


@dataclass(frozen=True)
class BusEvent:
    """An action the driver took or a change it saw (``stamp_s``: time.monotonic())."""

    stamp_s: float
    text: str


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
    torque_enabled: tuple[bool, ...]  # as last written; off once a shutdown or restart is seen
    reboots: int
    recoveries: int  # servos brought back (REBOOT after an error, or after a restart)
    last_error: str | None
    corrupt_replies: int = 0  # status packets whose CRC failed
    restarts: int = 0  # servos seen restarted (power lost and back)
    restarted: tuple[bool, ...] = ()  # restarted and not (yet) recovered: limp
    tick_false_alarms: int = 0  # Realtime Tick jumps that a read showed were no restart
    watchdog_rearms: int = 0
    saturated_s: tuple[float, ...] = ()  # how long each Goal Current has sat at the limit
    problems: tuple[JointProblem, ...] = ()  # every joint that is not healthy, and why
    events: tuple[BusEvent, ...] = ()  # the newest actions and changes, oldest first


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
    shutdown_mask: int = SHUTDOWN_DEFAULT  # Shutdown (63): the error bits that turn the torque off
    watchdog_tripped: bool = False
    torque_enabled: bool = False
    tick: int | None = None  # Realtime Tick of the last fresh reply, and its host time
    tick_s: float = 0.0
    restarted: bool = False  # restarted (power lost and back), not recovered yet
    restart_reason: str = ""
    reseed: bool = False  # the position count restarted: seed the zero's turn again
    recover_after_s: float = 0.0
    recovery_failure: str | None = None
    saturated_since_s: float | None = None
    saturation_reported: bool = False

    @property
    def latched(self) -> int:
        """The bits of the hardware error that shut the servo down."""
        return self.hardware_error & self.shutdown_mask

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


class _SleepingPort(PortHandler):
    """The SDK's port, whose reads sleep in select() until a byte arrives or the packet timeout
    ends: the SDK's receive loop polls the port holding the GIL, which starves every other thread
    of the process (ROS executor, twin) while a servo is slow or silent — and a SCHED_FIFO bus
    thread would starve its whole core."""

    def readPort(self, length: int) -> bytes:  # noqa: N802 (the SDK's name)
        if not self.ser.in_waiting:
            remaining_ms = self.packet_timeout - self.getTimeSinceStart()
            if remaining_ms > 0.0:
                select.select([self.ser.fileno()], [], [], remaining_ms / 1000.0)
        return super().readPort(length)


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
        self._watchdog_s = self.config.bus_watchdog_ms / 1000.0
        self._port = None
        self._ph = None
        self._goal_writer = None
        self._owner: threading.Thread | None = None
        self._open = False
        self._closed = False
        self._failed: Xm430BusError | None = None
        self._fast = False
        self._sdk_fast = False
        self._torque_wanted = False  # between a torque-on and a torque-off of the driver
        self._next_poll_s = 0.0
        self._last_tx_s = 0.0  # the cycle's last instruction packet
        self._max_gap_s = 0.0  # longest silence between two of them since the last poll
        self._cycles = 0
        self._read_retries = 0
        self._nonfinite = 0
        self._clamped = 0
        self._write_failures = 0
        self._alerts = 0
        self._corrupt = 0
        self._error_polls = 0
        self._poll_failures = 0
        self._reboots = 0
        self._recoveries = 0
        self._restarts = 0
        self._tick_false_alarms = 0
        self._watchdog_rearms = 0
        self._last_error: str | None = None
        self._events: deque[BusEvent] = deque(maxlen=_EVENTS_KEPT)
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
        self._port = _SleepingPort(cfg.port)
        self._ph = PacketHandler(cfg.protocol)
        try:
            opened = self._port.setBaudRate(cfg.baud)  # opens the port
        except Exception as err:
            self._port = None
            raise Xm430BusError(f"cannot open {cfg.port!r} at {cfg.baud} bit/s: {err}") from err
        if not opened:
            self._port = None
            raise Xm430BusError(f"dynamixel_sdk refuses {cfg.baud} bit/s on {cfg.port!r}")
        try:  # one driver per bus: a second arm controller would write Goal Currents too
            fcntl.flock(self._port.ser.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._port.closePort()
            self._port = None
            raise Xm430BusError(f"{cfg.port!r} is in use by another process (another "
                                f"arm_controller?)") from None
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
        answer). Every servo is configured again first (one may have restarted while limp: its
        Goal Current would be at Current Limit, its watchdog off) and its position seeded again;
        one with a latched shutdown error is refused (rebooted with ``reboot_on_error``).
        Raises Xm430BusError, with Goal Current 0 and the torque off again on every servo (best
        effort) and the bus still open, when a step fails. The first :meth:`cycle` is then due
        within ``bus_watchdog_ms``."""
        self._require_running("enable_torque")
        try:
            try:
                for j in self._joints:
                    self._check_hardware_error(j, "before Torque Enable")
                    self._configure(j)
                    j.reseed = True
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
                    self._take(j, self._reply_of(j, replies, "before Torque Enable"), now)
                    self._require_within_limits(j, "", "torque left off")
                self._torque_wanted = True
                for j in self._joints:
                    self._enable(j)
                    j.restarted, j.recovery_failure = False, None
            except OSError as err:  # serial.SerialException included
                raise Xm430BusError(f"I/O error on {self.config.port}: {err}") from err
        except Xm430BusError as err:
            self._last_error = str(err)
            self._stop_servos()
            raise
        self._last_tx_s, self._max_gap_s = time.monotonic(), 0.0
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
        now = time.monotonic()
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
            recoveries=self._recoveries, last_error=self._last_error,
            corrupt_replies=self._corrupt, restarts=self._restarts,
            restarted=tuple(j.restarted for j in js),
            tick_false_alarms=self._tick_false_alarms, watchdog_rearms=self._watchdog_rearms,
            saturated_s=tuple(self._saturated_s(j, now) for j in js),
            problems=tuple(p for j in js for p in self._problems(j, now)),
            events=tuple(self._events))

    def _problems(self, j: _Joint, now: float) -> list[JointProblem]:
        """Why ``j`` is not healthy (its torque off counts only while the driver wants it
        on)."""
        out: list[JointProblem] = []

        def add(severe: bool, text: str) -> None:
            out.append(JointProblem(j.cfg.name, j.id, severe, f"{j.cfg.name} (servo {j.id}): "
                                                              f"{text}"))

        if j.latched:
            add(True, f"{HARDWARE_ERROR_STATUS} = {describe_hardware_error(j.hardware_error)}: "
                      f"torque off by the servo, latched until REBOOT"
                      + ("" if self.config.reboot_on_error else " (reboot_on_error is false)"))
        elif j.hardware_error:
            add(False, f"{HARDWARE_ERROR_STATUS} = {describe_hardware_error(j.hardware_error)}, "
                       f"not in its {SHUTDOWN} set 0x{j.shutdown_mask:02X}: torque stays on")
        if j.restarted:
            add(True, f"torque off: servo restarted ({j.restart_reason}); "
                      + (f"recovery failed: {j.recovery_failure}" if j.recovery_failure
                         else "recovering" if self.config.recover_power_loss
                         else "recover_power_loss is false: limp until the next torque-on"))
        if j.watchdog_tripped:
            add(True, f"{BUS_WATCHDOG} tripped: the servo stopped")
        if self._torque_wanted and not j.torque_enabled and not (j.latched or j.restarted):
            add(True, "torque off")
        if j.consecutive:
            add(False, f"stale: no valid reply in {j.consecutive} cycle(s) (last: "
                       f"{j.last_failure}; the bus stops after "
                       f"{self.config.max_consecutive_failures})")
        saturated = self._saturated_s(j, now)
        if saturated > self.config.saturation_report_s:
            add(False, f"current limit saturated for {saturated:.1f} s "
                       f"({j.cfg.current_limit_A} A)")
        return out

    @staticmethod
    def _saturated_s(j: _Joint, now: float) -> float:
        return 0.0 if j.saturated_since_s is None else now - j.saturated_since_s

    # --- start-up ----------------------------------------------------------------------------

    def _start_up(self, torque: bool) -> None:
        for j in self._joints:
            self._identify(j)
        for j in self._joints:
            self._check_hardware_error(j, "at start-up")
        for j in self._joints:
            self._configure(j)
        self._seed(self._joints)
        self._fast = self.config.use_fast_sync_read and self._probe_fast()
        if torque:
            self._torque_wanted = True
            for j in self._joints:
                self._enable(j)
        now = time.monotonic()
        self._next_poll_s = now + 1.0 / self.config.error_poll_hz
        self._last_tx_s, self._max_gap_s = now, 0.0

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
        j.shutdown_mask = self._read(j, SHUTDOWN)
        self._log.info("%s: XM430-W350, firmware v%d, %s 0x%02X", j.label, firmware, SHUTDOWN,
                       j.shutdown_mask)

    def _check_hardware_error(self, j: _Joint, when: str) -> None:
        """Hardware Error Status of ``j`` now: a bit of its Shutdown set refuses (Xm430BusError)
        or, with ``reboot_on_error``, reboots it; another bit is reported and tolerated."""
        j.hardware_error = self._read(j, HARDWARE_ERROR_STATUS)
        if j.hardware_error and not j.latched:
            self._event(f"{j.label}: {HARDWARE_ERROR_STATUS} = "
                        f"{describe_hardware_error(j.hardware_error)} {when}, not in its "
                        f"{SHUTDOWN} set 0x{j.shutdown_mask:02X}: reported, torque allowed")
        if not j.latched:
            return
        if not self.config.reboot_on_error:
            raise Xm430BusError(
                f"{j.label}: {HARDWARE_ERROR_STATUS} = {describe_hardware_error(j.hardware_error)}"
                f" {when}, latched until REBOOT: power-cycle the servo or set reboot_on_error",
                servo_id=j.id, register=HARDWARE_ERROR_STATUS)
        self._log.warning("%s: %s = %s %s: rebooting it", j.label, HARDWARE_ERROR_STATUS,
                          describe_hardware_error(j.hardware_error), when)
        self._reboot(j)
        j.hardware_error = self._read(j, HARDWARE_ERROR_STATUS)
        self._configure(j)  # its RAM is at the defaults
        j.reseed = True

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
            j.reseed = True
            self._take(j, self._reply_of(j, replies, f"({FEEDBACK_START}–"
                                                     f"{FEEDBACK_START + FEEDBACK_LENGTH - 1})"),
                       now)
            self._require_within_limits(j, " at start-up", "move the joint into them, or check "
                                                           "zero_offset_ticks and direction")

    @staticmethod
    def _reply_of(j: _Joint, replies, when: str) -> bytes:
        """``j``'s data in a sync read of its feedback; Xm430BusError naming why it has none."""
        data = replies.data.get(j.id)
        if data is None:
            raise Xm430BusError(f"{j.label}: no valid reply to the sync read of Realtime Tick/"
                                f"Present Current/Velocity/Position {when}: "
                                f"{replies.missing.get(j.id)}", servo_id=j.id)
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
        alert_news = False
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
            if self._tick_jumped(j, data, now):
                self._confirm_restart(j)
            self._take(j, data, now)
            if replies.errors[j.id] & STATUS_ALERT:
                self._alerts += 1
                alert_news = alert_news or not j.hardware_error
        stale = tuple(j.fresh_s != now for j in js)
        for j, is_stale in zip(js, stale, strict=True):
            if j.consecutive >= self.config.max_consecutive_failures:
                self._fail(Xm430BusError(
                    f"{j.label}: no valid status packet to the sync read of Realtime Tick/"
                    f"Present Current/Velocity/Position in {j.consecutive} consecutive cycles "
                    f"(last: {j.last_failure}): torque off on every servo", servo_id=j.id))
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
                watchdog_tripped=tuple(j.watchdog_tripped for j in js),
                torque_enabled=tuple(j.torque_enabled for j in js),
                restarted=tuple(j.restarted for j in js),
                saturated_s=_frozen([self._saturated_s(j, now) for j in js]))))
        current_cmd = _frozen(self._write_goal_currents(tau, now))
        stalled = self._watchdog_s > 0.0 and self._max_gap_s > 0.5 * self._watchdog_s
        if alert_news or stalled or now >= self._next_poll_s:
            try:
                self._poll_status(now)
            except Xm430BusError as err:
                self._fail(err)
        if self.config.recover_power_loss:
            for j, is_stale in zip(js, stale, strict=True):
                if j.restarted and not is_stale and now >= j.recover_after_s:
                    self._recover_restart(j)
        self._cycles += 1
        return JointReading(
            stamp_s=now, names=self.names, eta_rad=eta, eta_dot_rad_s=eta_dot,
            current_A=current, tau_est_Nm=tau_est, current_cmd_A=current_cmd, stale=stale,
            age_s=age, hardware_error=tuple(j.hardware_error for j in js),  # after the poll
            watchdog_tripped=tuple(j.watchdog_tripped for j in js),
            torque_enabled=tuple(j.torque_enabled for j in js),
            restarted=tuple(j.restarted for j in js),
            saturated_s=_frozen([self._saturated_s(j, now) for j in js]))

    def _take(self, j: _Joint, data: bytes, now: float) -> None:
        """Joint values from the cycle's block (addresses 120–135); the zero's turn seeded again
        first when the count restarted."""
        tick, current, velocity, raw = decode_feedback(data)
        if j.reseed:
            j.ticks = raw
            j.zero_ticks = nearest_turn_zero(raw, j.cfg.zero_offset_ticks)
            j.reseed = False
        d = j.cfg.direction
        j.ticks = unwrap_ticks(j.ticks, raw)
        j.eta_rad = ticks_to_rad(j.ticks, j.zero_ticks, d)
        j.eta_dot_rad_s = velocity_rad_s(velocity, d)
        j.current_A = current_from_lsb(current, d)
        j.tick, j.tick_s = tick, now
        j.fresh_s = now

    def _tick_jumped(self, j: _Joint, data: bytes, now: float) -> bool:
        """Realtime Tick in ``data`` did not advance with the host's clock since ``j``'s last
        fresh reply (modulo its wrap at 32768 ms): the servo may have restarted."""
        if j.tick is None:
            return False
        advance_ms = (decode_feedback(data)[0] - j.tick) % REALTIME_TICK_MODULUS
        half = REALTIME_TICK_MODULUS // 2
        error_ms = (advance_ms - 1000.0 * (now - j.tick_s) + half) % REALTIME_TICK_MODULUS - half
        return abs(error_ms) > _TICK_TOLERANCE_MS

    def _confirm_restart(self, j: _Joint) -> None:
        """After a jump of Realtime Tick: Torque Enable and Bus Watchdog of ``j`` say whether
        its RAM is at the defaults (unanswered: taken as restarted)."""
        try:
            torque = self._read(j, TORQUE_ENABLE)
            watchdog = self._read(j, BUS_WATCHDOG)
        except Xm430BusError as err:
            self._restarted(j, f"{REALTIME_TICK} restarted; {err}")
            return
        configured = self.config.bus_watchdog_ms // BUS_WATCHDOG_UNIT_MS
        lost = [f"{TORQUE_ENABLE} reads 0"] if j.torque_enabled and torque == 0 else []
        if configured and watchdog == 0:
            lost.append(f"{BUS_WATCHDOG} reads 0, {configured} was written")
        if lost or j.restarted:
            self._restarted(j, f"{REALTIME_TICK} restarted, {', '.join(lost) or 'limp'}")
        else:
            self._tick_false_alarms += 1
            self._log.debug("%s: %s jumped, but its RAM is as written: no restart", j.label,
                            REALTIME_TICK)

    def _restarted(self, j: _Joint, reason: str) -> None:
        """``j`` restarted (power lost and back): limp, its count to seed again, reported."""
        j.restarted, j.restart_reason, j.recovery_failure = True, reason, None
        j.torque_enabled = j.watchdog_tripped = False
        j.hardware_error = 0  # a power-on clears it (the next poll reads it again)
        j.reseed = True
        j.recover_after_s = 0.0
        self._restarts += 1
        self._event(f"{j.label}: torque off: servo restarted ({reason})"
                    + ("" if self.config.recover_power_loss
                       else "; recover_power_loss is false: left limp"))

    def _recover_restart(self, j: _Joint) -> None:
        """The start-up configuration, seed and torque on for a restarted servo; a failure is
        reported and tried again after _RECOVERY_RETRY_S."""
        try:
            self._restore(j)
        except Xm430BusError as err:
            j.recovery_failure = str(err)
            j.torque_enabled = False
            j.recover_after_s = time.monotonic() + _RECOVERY_RETRY_S
            self._event(f"{j.label}: recovery after the restart failed ({err}): again in "
                        f"{_RECOVERY_RETRY_S} s")
            return
        j.restarted, j.recovery_failure = False, None
        self._recoveries += 1
        self._event(f"{j.label}: recovered after its restart: configured again, torque on")

    def _restore(self, j: _Joint) -> None:
        """Start-up configuration, seed (within the safety limits) and torque on of one servo."""
        self._configure(j)
        self._seed([j])
        self._enable(j)

    def _write_goal_currents(self, tau: np.ndarray, now: float) -> list[float]:
        """One sync write of Goal Current for the joint torques; returns the currents written
        (joint side, A). Tracks how long each one sits at the Current Limit."""
        writer = self._goal_writer
        writer.clearParam()
        written = []
        for j, t in zip(self._joints, tau, strict=True):
            saturated = False
            if math.isfinite(t):
                current = self.model.current_A(float(t))
                clamped = self.model.current_A(float(t), j.cfg.current_limit_A)
                if clamped != current:
                    self._clamped += 1
                    saturated = True
                lsb = min(max(current_to_lsb(clamped, j.cfg.direction), -j.limit_lsb),
                          j.limit_lsb)
            else:
                lsb = 0
                self._nonfinite += 1
                self._warn(f"nonfinite{j.id}", f"{j.label}: torque {t} is not finite: "
                                               f"Goal Current 0 written instead")
            self._track_saturation(j, saturated, now)
            raw = to_unsigned(lsb, 16)
            writer.addParam(j.id, [raw & 0xFF, raw >> 8])
            written.append(current_from_lsb(lsb, j.cfg.direction))
        self._note_tx()
        result = writer.txPacket()
        if result != COMM_SUCCESS:
            self._write_failures += 1
            self._warn("write", f"Goal Current sync write failed: "
                                f"{self._ph.getTxRxResult(result)}")
        return written

    def _track_saturation(self, j: _Joint, saturated: bool, now: float) -> None:
        if not saturated:
            if j.saturation_reported:
                self._event(f"{j.label}: current limit no longer saturated")
            j.saturated_since_s, j.saturation_reported = None, False
            return
        if j.saturated_since_s is None:
            j.saturated_since_s = now
        held = now - j.saturated_since_s
        if held > self.config.saturation_report_s and not j.saturation_reported:
            j.saturation_reported = True
            self._event(f"{j.cfg.name} (servo {j.id}): current limit saturated for {held:.1f} s "
                        f"({j.cfg.current_limit_A} A)")

    def _write_zero_goals(self, joints: Sequence[_Joint]) -> None:
        """Goal Current 0 to ``joints`` in one sync write (no status packet)."""
        writer = self._goal_writer
        writer.clearParam()
        for j in joints:
            writer.addParam(j.id, [0, 0])
        writer.txPacket()

    def _note_tx(self) -> None:
        """An instruction packet of the cycle goes out now: the silence before it counts for
        the Bus Watchdog."""
        now = time.monotonic()
        self._max_gap_s = max(self._max_gap_s, now - self._last_tx_s)
        self._last_tx_s = now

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
        self._note_tx()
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
            packet, result = self._ph.rxPacket(self._port, False)
            if result != COMM_SUCCESS:
                reason = self._ph.getTxRxResult(result)
                if result == COMM_RX_CORRUPT:
                    self._corrupt += 1
                if not self._port.isPacketTimeout() and packet:
                    continue  # a corrupt packet: the next servo's may still come
                break
            sid = packet[PKT_ID]
            if sid not in ids or sid in replies.data or sid in replies.missing:
                continue
            error = packet[PKT_ERROR]
            n = (packet[PKT_LENGTH_L] | packet[PKT_LENGTH_H] << 8) - 4
            if n != length and not error & ~STATUS_ALERT:  # a late answer to an earlier read
                reason = f"status packet with {n} data bytes, expected {length}"
                continue
            if error & ~STATUS_ALERT:
                replies.missing[sid] = f"status error {describe_status_error(error)}"
            else:
                replies.data[sid] = bytes(packet[PKT_ERROR + 1:PKT_ERROR + 1 + length])
                replies.errors[sid] = error
        for sid in ids:
            if sid not in replies.data and sid not in replies.missing:
                replies.missing[sid] = reason

    def _receive_fast(self, ids: list[int], length: int, replies: _Replies) -> None:
        """The one status packet of a fast sync read: per servo Error, ID, Data, CRC (the last
        CRC is the packet's, checked by the SDK); anything else fails every servo."""
        packet, result = self._ph.rxPacket(self._port, True)
        size = length + 4
        if result != COMM_SUCCESS:
            reason = self._ph.getTxRxResult(result)
            if result == COMM_RX_CORRUPT:
                self._corrupt += 1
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

    # --- errors and recovery -----------------------------------------------------------------

    def _poll_status(self, now: float) -> None:
        """Torque Enable (64), Hardware Error Status (70) and Bus Watchdog (98) of every servo:
        three 1-byte sync reads (a block across the undefined addresses between them could earn
        Access Error)."""
        self._next_poll_s = now + 1.0 / self.config.error_poll_hz
        self._error_polls += 1
        gap_s, self._max_gap_s = self._max_gap_s, 0.0
        torques = self._sync_read(self._joints, TORQUE_ENABLE.address, 1, fast=False)
        errors = self._sync_read(self._joints, HARDWARE_ERROR_STATUS.address, 1, fast=False)
        watchdogs = self._sync_read(self._joints, BUS_WATCHDOG.address, 1, fast=False)
        configured = self.config.bus_watchdog_ms // BUS_WATCHDOG_UNIT_MS
        for j in self._joints:
            te_data = torques.data.get(j.id)
            hes_data, wd_data = errors.data.get(j.id), watchdogs.data.get(j.id)
            if te_data is None or hes_data is None or wd_data is None:
                self._poll_failures += 1
                reason = (torques.missing.get(j.id) or errors.missing.get(j.id)
                          or watchdogs.missing.get(j.id))
                self._warn(f"poll{j.id}", f"{j.label}: no answer to the error poll ({reason})")
                continue
            self._hardware_error(j, hes_data[0])
            watchdog = to_signed(wd_data[0], 8)
            if watchdog == BUS_WATCHDOG_TRIPPED:
                self._rearm(j, gap_s)
            elif not j.restarted and (configured and watchdog == 0 or (
                    j.torque_enabled and te_data[0] == 0 and not j.latched)):
                self._restarted(j, f"{BUS_WATCHDOG} reads 0, {configured} was written"
                                   if configured and watchdog == 0
                                   else f"{TORQUE_ENABLE} reads 0 without a shutdown error")
            if j.latched and self.config.reboot_on_error:
                self._recover(j)

    def _hardware_error(self, j: _Joint, hes: int) -> None:
        """A new Hardware Error Status of ``j``: a shutdown (torque off, latched) or a warning."""
        if hes == j.hardware_error:
            return
        j.hardware_error = hes
        what = f"{j.label}: {HARDWARE_ERROR_STATUS} = {describe_hardware_error(hes)}"
        if j.latched:
            j.torque_enabled = False  # the servo cleared Torque Enable
            self._event(f"{what}: in its {SHUTDOWN} set, latched until REBOOT, torque off"
                        + ("" if self.config.reboot_on_error else " (reboot_on_error is false)"))
        elif hes:
            self._event(f"{what}: not in its {SHUTDOWN} set 0x{j.shutdown_mask:02X}: reported, "
                        f"torque stays on")
        else:
            self._event(f"{j.label}: {HARDWARE_ERROR_STATUS} cleared")

    def _rearm(self, j: _Joint, gap_s: float) -> None:
        """A tripped Bus Watchdog: 0 (clears the trip), then its value, read back; no REBOOT."""
        j.watchdog_tripped = True
        watchdog = self.config.bus_watchdog_ms // BUS_WATCHDOG_UNIT_MS
        what = (f"{j.label}: {BUS_WATCHDOG} tripped (the longest silence of the host since the "
                f"last poll: {gap_s:.2f} s; the watchdog: {self.config.bus_watchdog_ms} ms)")
        try:
            self._write(j, BUS_WATCHDOG, 0)
            self._write(j, BUS_WATCHDOG, watchdog)
            self._verify(j, BUS_WATCHDOG, watchdog)
        except Xm430BusError as err:
            self._event(f"{what}: re-arming it failed: {err}")
            return
        j.watchdog_tripped = False
        self._watchdog_rearms += 1
        self._event(f"{what}: re-armed, the servo follows Goal Current again")

    def _recover(self, j: _Joint) -> None:
        """Every Goal Current to 0, REBOOT, start-up configuration again (a latched error)."""
        self._log.warning("%s: recovering from %s", j.label,
                          describe_hardware_error(j.hardware_error))
        self._write_zero_goals(self._joints)
        self._reboot(j)
        self._restore(j)
        hes = self._read(j, HARDWARE_ERROR_STATUS)
        j.hardware_error = hes
        if j.latched:
            raise Xm430BusError(f"{j.label}: {HARDWARE_ERROR_STATUS} = "
                                f"{describe_hardware_error(hes)} again after REBOOT",
                                servo_id=j.id, register=HARDWARE_ERROR_STATUS)
        self._recoveries += 1
        self._event(f"{j.label}: rebooted and recovered, torque on")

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
        j.tick = None  # its Realtime Tick starts again from 0

    def _fail(self, err: Xm430BusError) -> NoReturn:
        """Stop every servo and raise ``err``; the bus refuses further cycles."""
        self._failed = err
        self._last_error = str(err)
        self._log.error("XM430 bus stopped: %s", err)
        self._stop_servos()
        raise err

    def _stop_servos(self) -> None:
        """Goal Current 0, then Torque Enable 0, on every servo; best effort, logged."""
        self._torque_wanted = False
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

    def _event(self, text: str) -> None:
        """An action taken or a change seen: kept for state().events and logged."""
        self._events.append(BusEvent(time.monotonic(), text))
        self._log.warning("%s", text)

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
    realtime_refused: str | None = None  # why the thread runs without SCHED_FIFO, if asked for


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
    — closes the bus (Goal Current 0, Torque Enable 0, port closed). After the bus's start-up
    the thread asks for SCHED_FIFO at the bus's ``realtime_priority`` (refused: one warning, and
    :attr:`Xm430RunnerState.realtime_refused` says why).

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
        self._realtime_refused: str | None = None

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
                last_error=self._error, bus=self._bus_state, cycling=cycling,
                realtime_refused=self._realtime_refused)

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
        # after the start-up, whose PINGs wait in the SDK's busy loop
        refused = make_thread_realtime(bus.config.realtime_priority)
        if refused:
            self._realtime_refused = refused
            self._log.warning("XM430 bus thread: %s", refused)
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
                with self._lock:  # the torque now on: never "cycling" with the old snapshot
                    self._bus_state = bus.state()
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
