"""A MAVLink peer that behaves like PX4 where this project depends on it, flying the twin's plant.

What it emulates (checked against PX4's sources: ``px4_custom_mode.h``, ``HEARTBEAT.hpp``,
``Commander.cpp``, ``failsafe.cpp``, ``mavlink_sign_control.cpp``, the mc_att_control and
mc_rate_control modules, and the Offboard-mode documentation; deviations at the end). The MAVLink
helpers — MAVLink 2 dialect, PX4 mode encoding, signing-key rules, the unsigned allow-list — are
the ground-station link's (:mod:`aerial_manip_ros.drivers.mavlink_util`), so both ends of the
wire agree by construction:

- HEARTBEAT (``heartbeat_hz``): MAV_TYPE_HEXAROTOR, MAV_AUTOPILOT_PX4, base_mode as PX4's
  HEARTBEAT stream builds it (CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed, STABILIZE_ENABLED in
  attitude-controlled modes, AUTO|GUIDED|STABILIZE in AUTO modes), custom_mode =
  main_mode << 16 | sub_mode << 24 (``px4_custom_mode.h``), system_status STANDBY when disarmed,
  ACTIVE when armed, CRITICAL when armed in a failsafe.
- ATTITUDE and ATTITUDE_TARGET (``attitude_hz``), NED/FRD; SYS_STATUS (``sys_status_hz``) with a
  simulated battery whose current follows the thrust.
- STATUSTEXT as PX4's ``streams/STATUSTEXT.hpp`` sends it: up to 126 bytes, in 50-byte chunks
  with one ``id`` (a counter) and ``chunk_seq`` 0, 1, …, the last chunk NUL-padded unless the
  text fills it (:func:`~aerial_manip_ros.drivers.mavlink_util.statustext_chunks`).
- COMMAND_LONG / COMMAND_INT → COMMAND_ACK to the sender: DO_SET_MODE (OFFBOARD only with an
  established setpoint stream, AUTO.LOITER, AUTO.LAND), COMPONENT_ARM_DISARM (disarm refused in
  flight unless forced with param2 = 21196, the kill switch), NAV_LAND; refusals answer
  MAV_RESULT_TEMPORARILY_REJECTED (as PX4's commander does) after a STATUSTEXT with the reason;
  other commands answer UNSUPPORTED.
- SET_ATTITUDE_TARGET (q NED→FRD, normalized thrust; body rates ignored): tracked in OFFBOARD
  when armed by PX4's attitude and rate controllers (:mod:`aerial_manip_ros.core.px4_control`);
  the normalized thrust becomes newtons through the TRUE thrust curve of this vehicle, which
  differs on purpose from the ground station's default
  :class:`~aerial_manip_ros.core.thrust_model.ThrustModelConfig`.
  In any other mode a setpoint only keeps the offboard signal alive (PX4's mavlink_receiver
  publishes it as offboard_control_mode, the attitude setpoint only in OFFBOARD): counted as
  ``setpoints_ignored``, never flown. Per sender, :meth:`Px4Emulator.status` counts the
  setpoints taken (``setpoint_sources``) and the frames refused by signing
  (``rejected_sources``); a setpoint with a non-finite value is refused and counted
  (``non_finite_setpoints``).
- Manual modes POSCTL and ALTCTL, entered only by a pilot's RC switch (:meth:`Px4Emulator.inject`
  ``rc_mode``), with the sticks centred: POSCTL holds position and altitude, ALTCTL altitude
  with the attitude level (it drifts with what momentum it had).
- Offboard loss: no setpoint for ``offboard_loss_timeout_s`` (COM_OF_LOSS_T) in OFFBOARD →
  AUTO.LOITER (hold position and heading), STATUSTEXT "Failsafe enabled: no offboard"; after
  ``failsafe_hold_s`` → AUTO.LAND (descend at MPC_LAND_SPEED), auto-disarm
  ``disarm_land_s`` (COM_DISARM_LAND) after touchdown. Auto-disarm also ``disarm_preflight_s``
  (COM_DISARM_PRFLT) after arming if the vehicle never took off.
- Signing (``signing_key_file``, the link's key-file rules): outgoing messages signed; unsigned,
  wrongly signed and replayed incoming messages (a timestamp not after the last of its stream:
  link id, system, component) rejected and counted, except the ones PX4 accepts unsigned
  (RADIO_STATUS, ADSB_VEHICLE, COLLISION; ``mavlink_sign_control.cpp``); the signature is checked
  before the timestamp, as by PX4's MAVLink C library
  (:func:`~aerial_manip_ros.drivers.mavlink_util.install_signature_check`). With signing on, a
  second ground station without the key cannot take over the setpoint stream.
- Faults of a real flight, injected by :meth:`Px4Emulator.inject` (the twin node calls it from a
  ROS parameter): a pilot's RC mode switch, a dead downlink, a refused OFFBOARD, PX4's own
  failsafe, a low battery, any (long) STATUSTEXT; see :data:`FAULTS`.
- ODOMETRY is consumed: counted and kept in :meth:`Px4Emulator.status`. This emulator's estimator
  is the plant's ground truth, so the odometry is used for nothing else; a wrong frame in the
  ground station's ODOMETRY does not show in the flight here (check it against the status).

Threads and clocks: the flight logic and every plant access run in the twin's physics thread (a
loop at ``attitude_loop_hz`` registered with :meth:`RealtimeTwin.add_loop`); a receive thread and
a telemetry thread own the socket and exchange data with that loop only through a lock. Link
timing (stream rate, COM_OF_LOSS_T) is measured on the wall clock (``time.monotonic``), flight
phases (hold, touchdown, auto-disarm) on simulated time, which the twin keeps on the wall clock.

Deviations from PX4, chosen for this project:

- A ground station's DO_SET_MODE may select OFFBOARD, AUTO.LOITER and AUTO.LAND only; POSCTL
  and ALTCTL are the pilot's (``rc_mode``); other modes are refused. The emulator boots in
  AUTO.LOITER (Hold) and may be armed there or in OFFBOARD.
- PX4 ≥ 1.14 says why a failsafe engaged or a mode is unavailable through its events protocol,
  which a plain MAVLink link does not decode; its STATUSTEXTs say "Failsafe activated" and
  "Switching to Offboard is currently not available" (with PX4's trailing tab). The emulator
  sends those, and an injected reason as a STATUSTEXT of its own.
- PX4's first STATUSTEXT after boot has id 0, which MAVLink reserves for single-chunk texts; the
  emulator's ids start at 1 and skip 0.
- Offboard loss holds, then lands (``failsafe_hold_s``), and stays in the failsafe when the
  stream resumes (the ground station must re-engage OFFBOARD; :meth:`status` reports the
  resumption). PX4 ≥ 1.14 runs COM_OBL_RC_ACT at once and returns to OFFBOARD by itself when
  the stream resumes (mode fallback with ClearCondition::WhenConditionClears).
- Engaging OFFBOARD requires setpoints at ≥ ``offboard_min_rate_hz`` for more than
  ``offboard_min_stream_s`` (PX4's documented rule); PX4's code only requires a setpoint younger
  than COM_OF_LOSS_T, so this is stricter.
- Hold and landing use the true state and mass (no EKF, no hover-thrust estimator); the land
  detector is geometric (feet on the floor, low speed).
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ConfigError
from ..core.params import param, require, section
from ..core.px4_control import (
    Px4AttitudeController,
    Px4AttitudeGains,
    Px4PositionController,
    Px4PositionGains,
    yaw_of,
)
from ..core.rotations import (
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    quat_normalize,
    vec_flu_to_frd,
)
from ..core.thrust_model import ThrustModel, ThrustModelConfig
from ..drivers.mavlink_util import (
    PX4_AUTO_SUB_MODES,
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD,
    PX4_MAIN_MODES,
    SigningKeyError,
    accept_unsigned,
    install_signature_check,
    load_signing_key,
    mavutil,
    parse_url,
    px4_mode_encode,
    px4_mode_name,
    statustext_chunks,
)
from ..drivers.mavlink_util import mavlink as mav
from .plant import PlantState, TwinPlant
from .realtime import RealtimeTwin

_AUTO_SUB = {name: sub for sub, name in PX4_AUTO_SUB_MODES.items()}
_MAIN = {name: main for main, name in PX4_MAIN_MODES.items()}
MODE_OFFBOARD = (PX4_MAIN_MODE_OFFBOARD, 0)
MODE_LOITER = (PX4_MAIN_MODE_AUTO, _AUTO_SUB["LOITER"])
MODE_LAND = (PX4_MAIN_MODE_AUTO, _AUTO_SUB["LAND"])
MODE_POSCTL = (_MAIN["POSCTL"], 0)
MODE_ALTCTL = (_MAIN["ALTCTL"], 0)
COMMANDED_MODES = (MODE_OFFBOARD, MODE_LOITER, MODE_LAND)
"""The modes a ground station's DO_SET_MODE may select here."""
HOLD_MODES = (MODE_LOITER, MODE_LAND, MODE_POSCTL, MODE_ALTCTL)
"""The modes flown by the emulator's own position controller (the sticks centred)."""
RC_MODES = {px4_mode_name(*m): m for m in (MODE_POSCTL, MODE_ALTCTL, MODE_LOITER, MODE_LAND)}
"""Modes a pilot's RC switch may select (``inject("rc_mode:<name>")``)."""
FAILSAFE_ACTIONS = {"land": MODE_LAND, "hold": MODE_LOITER}

FAULTS = {
    "rc_mode": "rc_mode:<MODE> (MODE: POSCTL, ALTCTL, AUTO.LOITER, AUTO.LAND): the pilot's RC "
               "mode switch; OFFBOARD is left, setpoints are ignored, the vehicle holds where it "
               "is (POSCTL, AUTO.LOITER: position; ALTCTL: altitude) or lands. Not undone by "
               "clear: the ground station re-engages OFFBOARD when asked",
    "heartbeat_loss": "heartbeat_loss:<seconds> (0 < s ≤ 600): the downlink dies for that long: "
                      "nothing is sent (HEARTBEAT, telemetry, STATUSTEXT, COMMAND_ACK: lost), "
                      "everything is still received and acted upon, so OFFBOARD flies on with "
                      "the setpoints",
    "refuse_offboard": "refuse_offboard[:<reason>]: the next DO_SET_MODE OFFBOARD is refused: "
                       "STATUSTEXT 'Switching to Offboard is currently not available', the "
                       "reason as a second STATUSTEXT, COMMAND_ACK TEMPORARILY_REJECTED",
    "failsafe": "failsafe[:<action>] (action: land (default), hold): PX4's own failsafe: "
                "STATUSTEXT 'Failsafe activated', mode AUTO.LAND or AUTO.LOITER, MAV_STATE "
                "CRITICAL while armed",
    "battery_low": "battery_low[:<percent>] (default 15): the battery is drawn down to that "
                   "charge (SYS_STATUS battery_remaining) and PX4 warns 'Low battery level! "
                   "Return advised'",
    "long_text": "long_text:<text>: a STATUSTEXT (WARNING) with that text, in chunks if over 50 "
                 "bytes (at most 126, as PX4)",
    "clear": "clear: ends a downlink loss, drops a pending OFFBOARD refusal, gives the battery "
             "its charge back and ends an injected failsafe (the mode stays: PX4 does not "
             "return to OFFBOARD by itself)",
}
"""The faults :meth:`Px4Emulator.inject` knows: name → usage and effect."""

FORCE_DISARM_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: disarm even in flight (kill switch)
_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
_IGNORED_RATES = (mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                  | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                  | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
_SUPPORTED_TYPE_MASK = _IGNORED_RATES | mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE


@dataclass(frozen=True)
class Px4EmulatorConfig:
    """The emulated autopilot: link, rates, PX4 parameters, true thrust curve, battery, hooks."""

    url: str = param("udpout:127.0.0.1:6550",
                     description="pymavlink URL; like PX4 SITL, udpout to the ground station's "
                                 "udpin port (the peer's address is learnt from nothing else). "
                                 "6550: off the ports of a PX4 SITL (14540, 14550, 14580, "
                                 "18570) and QGroundControl (14550) on the same machine, and "
                                 "below DDS's (7400 and up)")
    system_id: int = param(1, min=1, max=255, description="MAVLink system id (MAV_SYS_ID)")
    component_id: int = param(1, min=1, max=255,
                              description="MAVLink component id (1: MAV_COMP_ID_AUTOPILOT1)")
    heartbeat_hz: float = param(1.0, units="Hz", positive=True, description="HEARTBEAT rate")
    attitude_hz: float = param(50.0, units="Hz", positive=True,
                               description="ATTITUDE and ATTITUDE_TARGET rate")
    sys_status_hz: float = param(2.0, units="Hz", positive=True, description="SYS_STATUS rate")
    attitude_loop_hz: float = param(250.0, units="Hz", positive=True,
                                    description="attitude and rate control loop (twin loop)")
    offboard_min_rate_hz: float = param(2.0, units="Hz", positive=True,
                                        description="setpoint rate needed to engage OFFBOARD")
    offboard_min_stream_s: float = param(1.0, units="s", min=0.0,
                                         description="for longer than this")
    offboard_loss_timeout_s: float = param(1.0, units="s", positive=True,
                                           description="COM_OF_LOSS_T: setpoint gap that "
                                                       "triggers the offboard-loss failsafe")
    failsafe_hold_s: float = param(2.0, units="s", min=0.0,
                                   description="hold position this long after offboard loss, "
                                               "then land")
    disarm_land_s: float = param(2.0, units="s", min=0.0,
                                 description="COM_DISARM_LAND: auto-disarm after touchdown")
    disarm_preflight_s: float = param(10.0, units="s", min=0.0,
                                      description="COM_DISARM_PRFLT: auto-disarm if no takeoff "
                                                  "after arming (0: never)")
    attitude: Px4AttitudeGains = section(Px4AttitudeGains, "attitude and rate controllers")
    position: Px4PositionGains = section(Px4PositionGains, "hold and landing")
    thrust_hover_normalized: float = param(0.53, min=0.05, max=0.95,
                                           description="TRUE normalized thrust that holds "
                                                       "thrust_hover_force_N (the ground "
                                                       "station's default assumes 0.5)")
    thrust_hover_force_N: float = param(31.392, units="N", positive=True,
                                        description="weight held at thrust_hover_normalized "
                                                    "(3.2 kg rig)")
    thrust_quadratic_factor: float = param(0.45, min=0.0, max=1.0,
                                           description="TRUE THR_MDL_FAC of the motors (the "
                                                       "ground station's default assumes 0.3)")
    battery_cells: int = param(6, min=1, max=14, description="cells in series")
    battery_cell_full_V: float = param(4.2, units="V", positive=True,
                                       description="open-circuit cell voltage when full")
    battery_cell_empty_V: float = param(3.5, units="V", positive=True,
                                        description="open-circuit cell voltage when empty")
    battery_capacity_Ah: float = param(10.0, units="A·h", positive=True,
                                       description="battery capacity")
    battery_resistance_ohm: float = param(0.02, units="Ω", min=0.0,
                                          description="pack internal resistance (voltage sag)")
    current_per_thrust_A_N: float = param(0.8, units="A/N", min=0.0,
                                          description="battery current per newton of thrust")
    current_idle_A: float = param(0.5, units="A", min=0.0,
                                  description="battery current of the avionics (and idling "
                                              "motors when armed)")
    signing_key_file: str | None = param(None,
                                         description="MAVLink 2 key: 32 raw bytes or 64 hex "
                                                     "characters, mode 600; null: no signing")
    deny_mode_change: bool = param(False, description="test hook: refuse every DO_SET_MODE")
    deny_arming: bool = param(False, description="test hook: refuse arming")
    ignore_commands: bool = param(False, description="test hook: no COMMAND_ACK, no action")
    mode_change_delay_s: float = param(0.0, units="s", min=0.0,
                                       description="test hook: act on and acknowledge DO_SET_MODE "
                                                   "this late (other commands are answered "
                                                   "meanwhile)")

    def __post_init__(self) -> None:
        try:
            kind = parse_url(self.url).kind
        except ValueError as err:
            raise ConfigError("url", self.url, str(err)) from None
        require(kind in ("udpin", "udpout"), "url", self.url, "must be a udpout: or udpin: URL")
        require(self.battery_cell_empty_V < self.battery_cell_full_V, "battery_cell_empty_V",
                self.battery_cell_empty_V,
                f"must be below battery_cell_full_V ({self.battery_cell_full_V})")

    def true_thrust_model(self) -> ThrustModel:
        """The vehicle's real thrust curve F(u), u in [0, 1]."""
        return ThrustModel(ThrustModelConfig(
            hover_normalized=self.thrust_hover_normalized,
            hover_force_N=self.thrust_hover_force_N,
            quadratic_factor=self.thrust_quadratic_factor,
            min_normalized=0.0, max_normalized=1.0))


@dataclass(frozen=True)
class AttitudeSetpoint:
    """A SET_ATTITUDE_TARGET as received: q (w, x, y, z) of FRD in NED, thrust in [0, 1]."""

    q_ned_frd: tuple[float, float, float, float]
    thrust: float
    type_mask: int


@dataclass(frozen=True)
class Px4EmulatorStatus:
    """A snapshot of the emulator for tests; ages and rates on the wall clock."""

    mode: str
    custom_mode: int
    armed: bool
    landed: bool
    failsafe: str
    """"none", "hold" (offboard lost or an injected failsafe, holding) or "land" (failsafe
    landing)."""
    stream_resumed: bool
    """Setpoints arrived again after the failsafe started (the mode stays the failsafe's)."""
    offboard_signal: bool
    """The setpoint stream is good enough to engage OFFBOARD now."""
    last_setpoint: AttitudeSetpoint | None
    setpoint_age_s: float | None
    setpoint_rate_hz: float
    """Setpoints received in the last second."""
    setpoints_received: int
    unsupported_setpoints: int
    odometry_received: int
    last_odometry: dict | None
    gcs_heartbeats: int
    commands_received: int
    rejected_unsigned: int
    rejected_bad_signature: int
    rejected_replayed: int
    """Signed frames whose signature was right but whose timestamp was not after the last of
    its stream (or over a minute behind ours for a new stream): replays."""
    rejected_sources: dict[int, int]
    """System id → frames refused for a missing, wrong or replayed signature."""
    signing_streams: dict[tuple[int, int, int], int]
    """(link id, system id, component id) → the newest signing timestamp accepted from it."""
    setpoint_sources: dict[int, int]
    """System id → setpoints taken (the ones flown in OFFBOARD, or ignored in another mode)."""
    setpoints_ignored: int
    """Setpoints received outside OFFBOARD (they keep the offboard signal; nothing flies them)."""
    non_finite_setpoints: int
    """Setpoints received with a non-finite q or thrust (refused)."""
    downlink_lost: bool
    """An injected heartbeat_loss is under way: nothing is sent."""
    downlink_dropped: int
    """STATUSTEXT chunks and COMMAND_ACKs lost to an injected downlink loss (the telemetry
    streams pause)."""
    faults: tuple[str, ...]
    """What :meth:`Px4Emulator.inject` did, one line each, oldest first."""
    battery_voltage_V: float
    battery_current_A: float
    battery_remaining_pct: float
    statustexts: tuple[str, ...]
    """Every STATUSTEXT sent or queued, oldest first (also those a downlink loss dropped)."""


@dataclass
class _Shared:
    """State shared between the MAVLink threads and the control loop (under the lock)."""

    mode: tuple[int, int] = MODE_LOITER
    mode_epoch: int = 0
    armed: bool = False
    armed_t_s: float = 0.0
    has_taken_off: bool = False
    landed: bool = True
    landed_since_t_s: float | None = None
    failsafe: str = "none"
    failsafe_cause: str = ""  # "offboard loss" (escalates hold → land) or "injected"
    failsafe_t_s: float = 0.0
    failsafe_setpoints: int = 0
    setpoint: AttitudeSetpoint | None = None
    setpoint_wall: float = -math.inf
    stream_start_wall: float = -math.inf
    setpoint_times: deque = field(default_factory=deque)
    setpoints_received: int = 0
    unsupported_setpoints: int = 0
    setpoints_ignored: int = 0
    non_finite_setpoints: int = 0
    setpoint_sources: dict = field(default_factory=dict)
    rejected_sources: dict = field(default_factory=dict)
    odometry_received: int = 0
    last_odometry: mav.MAVLink_odometry_message | None = None
    gcs_heartbeats: int = 0
    commands_received: int = 0
    rejected_unsigned: int = 0
    # the controllers' targets as the physics thread leaves them (ENU/FLU, N); converted to
    # NED/FRD and normalized thrust only when ATTITUDE_TARGET is sent
    target_q_W_B: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    target_rates_B: np.ndarray = field(default_factory=lambda: np.zeros(3))
    target_thrust_N: float = 0.0
    battery_used_Ah: float = 0.0
    battery_voltage_V: float = 0.0
    battery_current_A: float = 0.0
    texts_pending: deque = field(default_factory=deque)
    texts_sent: list = field(default_factory=list)
    text_id: int = 0  # id of the last STATUSTEXT sent (chunks of one text share it)
    downlink_dead_until: float = -math.inf  # wall clock
    downlink_dropped: int = 0
    refuse_offboard: str | None = None  # pending refusal of OFFBOARD ("": without a reason)
    battery_used_before_fault_Ah: float | None = None
    faults: list = field(default_factory=list)


def _euler_zyx(q_wxyz: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, aerospace z-y-x convention, of a unit quaternion."""
    w, x, y, z = q_wxyz
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class Px4EmulatorError(RuntimeError):
    """A thread of the emulator stopped on an exception (its ``__cause__``)."""


class Px4Emulator:
    """The emulated PX4 of the twin: MAVLink on ``config.url``, flight control in ``twin``.

    The control loop is registered on ``twin`` at construction and keeps the motors off until
    :meth:`start` and after :meth:`stop`.
    """

    def __init__(self, config: Px4EmulatorConfig, twin: RealtimeTwin) -> None:
        self.config = config
        self._twin = twin
        self._key = None
        if config.signing_key_file is not None:
            try:
                self._key = load_signing_key(config.signing_key_file)
            except SigningKeyError as err:  # the link's rules: raw or hex, 32 bytes, mode 600
                raise ConfigError("signing_key_file", config.signing_key_file, str(err)) from None
        self._thrust = config.true_thrust_model()
        self._attitude = Px4AttitudeController(config.attitude)
        self._position = Px4PositionController(config.position, twin.plant.total_mass_kg())
        self._ground_z_m = twin.plant.ground_height_m()
        self._lock = threading.Lock()  # _Shared
        self._io_lock = threading.Lock()  # the pymavlink connection
        self._sh = _Shared()
        self._sh.battery_voltage_V = config.battery_cells * config.battery_cell_full_V
        self._conn: mavutil.mavfile | None = None
        self._verdicts = None  # the signature checks' counts, with signing on
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._active = False
        self._failure: tuple[str, BaseException] | None = None
        # control-loop private
        self._seen_epoch = -1
        self._converted: tuple[AttitudeSetpoint | None, np.ndarray] = (None, np.zeros(4))
        self._hold_p_W = np.zeros(3)
        self._hold_yaw_rad = 0.0
        self._last_t_s: float | None = None
        twin.add_loop(config.attitude_loop_hz, self._control, name="px4_emulator")

    # -- life cycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Open the link and start the receive and telemetry threads (once)."""
        if self._conn is not None:
            raise RuntimeError("Px4Emulator.start(): already started")
        cfg = self.config
        # importing drivers.mavlink_util made pymavlink speak MAVLink 2, as PX4 does
        self._conn = mavutil.mavlink_connection(cfg.url, source_system=cfg.system_id,
                                                source_component=cfg.component_id)
        if self._key is not None:
            self._conn.setup_signing(self._key, sign_outgoing=True, link_id=0,
                                     allow_unsigned_callback=accept_unsigned)
            self._verdicts = install_signature_check(self._conn.mav)
        self._active = True
        for name, target in (("px4-emu-rx", self._receive), ("px4-emu-tx", self._telemetry)):
            thread = threading.Thread(target=self._guard, args=(target,), name=name, daemon=True)
            self._threads.append(thread)
            thread.start()

    def stop(self) -> None:
        """Stop the threads, close the link, cut the motors; idempotent. Raises
        :class:`Px4EmulatorError` if a thread stopped on an exception."""
        self._active = False
        self._stop.set()
        self._wake.set()
        for thread in self._threads:
            thread.join()
        self._threads = []
        if self._conn is not None:
            self._conn.close()
        self.check()

    def check(self) -> None:
        """Raise :class:`Px4EmulatorError` if a thread of the emulator has failed."""
        failure = self._failure
        if failure is not None:
            raise Px4EmulatorError(failure[0]) from failure[1]

    def __enter__(self) -> Px4Emulator:
        self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()

    def _guard(self, target) -> None:
        try:
            target()
        except BaseException as exc:  # re-raised by stop()/check()
            self._failure = (f"{threading.current_thread().name} stopped: "
                             f"{type(exc).__name__}: {exc}", exc)
            self._active = False
            self._stop.set()
            self._wake.set()

    # -- status ----------------------------------------------------------------------------------

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) of the emulator's own UDP socket, where a ground station's (or an
        intruder's) messages reach it; after :meth:`start`."""
        if self._conn is None:
            raise RuntimeError("Px4Emulator.local_address: not started")
        return self._conn.port.getsockname()[:2]

    def status(self) -> Px4EmulatorStatus:
        """A snapshot of the emulator's state."""
        now = time.monotonic()
        streams = {}
        if self._verdicts is not None:
            with self._io_lock:  # the receive thread updates them while it decodes
                streams = dict(self._conn.mav.signing.stream_timestamps)
        with self._lock:
            sh = self._sh
            self._trim_setpoint_times(now)
            return Px4EmulatorStatus(
                mode=px4_mode_name(*sh.mode),
                custom_mode=px4_mode_encode(*sh.mode),
                armed=sh.armed,
                landed=sh.landed,
                failsafe=sh.failsafe,
                stream_resumed=sh.failsafe != "none"
                and sh.setpoints_received > sh.failsafe_setpoints,
                offboard_signal=self._offboard_signal(now),
                last_setpoint=sh.setpoint,
                setpoint_age_s=None if sh.setpoint is None else now - sh.setpoint_wall,
                setpoint_rate_hz=float(len(sh.setpoint_times)),
                setpoints_received=sh.setpoints_received,
                unsupported_setpoints=sh.unsupported_setpoints,
                odometry_received=sh.odometry_received,
                last_odometry=None if sh.last_odometry is None else sh.last_odometry.to_dict(),
                gcs_heartbeats=sh.gcs_heartbeats,
                commands_received=sh.commands_received,
                rejected_unsigned=sh.rejected_unsigned,
                rejected_bad_signature=0 if self._verdicts is None else self._verdicts.forged,
                rejected_replayed=0 if self._verdicts is None else self._verdicts.replayed,
                rejected_sources=dict(sh.rejected_sources),
                signing_streams=streams,
                setpoint_sources=dict(sh.setpoint_sources),
                setpoints_ignored=sh.setpoints_ignored,
                non_finite_setpoints=sh.non_finite_setpoints,
                downlink_lost=now < sh.downlink_dead_until,
                downlink_dropped=sh.downlink_dropped,
                faults=tuple(sh.faults),
                battery_voltage_V=sh.battery_voltage_V,
                battery_current_A=sh.battery_current_A,
                battery_remaining_pct=self._remaining_pct(sh),
                statustexts=(*sh.texts_sent, *(text for _, text in sh.texts_pending)),
            )

    def _remaining_pct(self, sh: _Shared) -> float:
        """(lock held) Battery charge left, % (SYS_STATUS battery_remaining)."""
        return 100.0 * max(0.0, 1.0 - sh.battery_used_Ah / self.config.battery_capacity_Ah)

    def _trim_setpoint_times(self, now: float) -> None:
        times = self._sh.setpoint_times
        while times and times[0] < now - 1.0:
            times.popleft()

    def _offboard_signal(self, now: float) -> bool:
        """Setpoints at ≥ offboard_min_rate_hz for > offboard_min_stream_s, up to now."""
        sh, cfg = self._sh, self.config
        gap = 1.0 / cfg.offboard_min_rate_hz
        return (now - sh.setpoint_wall <= gap
                and now - sh.stream_start_wall > cfg.offboard_min_stream_s)

    def _text(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (caller holds the lock)."""
        self._sh.texts_pending.append((severity, text))
        self._wake.set()

    # -- fault injection -------------------------------------------------------------------------

    def inject(self, name: str, arg: str | None = None) -> str:
        """Inject the fault ``name`` (one of :data:`FAULTS`; ``"name:arg"`` in one string works
        too) now; returns a one-line description of what was done. Raises ValueError naming the
        fault for an unknown name or a bad argument. Thread-safe; the effect shows in the next
        control period and telemetry message."""
        if arg is None and ":" in name:
            name, arg = name.split(":", 1)
        name = name.strip()
        if name not in FAULTS:
            raise ValueError(f"PX4 emulator fault {name!r} unknown; expected one of "
                             f"{sorted(FAULTS)}")
        arg = None if arg is None or not arg.strip() else arg.strip()
        needs_arg = name in ("rc_mode", "heartbeat_loss", "long_text")
        takes_arg = needs_arg or name in ("refuse_offboard", "failsafe", "battery_low")
        if needs_arg and arg is None:
            raise ValueError(f"PX4 emulator fault {name!r} needs an argument: {FAULTS[name]}")
        if arg is not None and not takes_arg:
            raise ValueError(f"PX4 emulator fault {name!r} takes no argument (got {arg!r})")
        crit, warn = mav.MAV_SEVERITY_CRITICAL, mav.MAV_SEVERITY_WARNING
        now = time.monotonic()
        with self._lock:
            sh = self._sh
            if name == "rc_mode":
                mode = RC_MODES.get(arg.upper())
                if mode is None:
                    raise ValueError(f"PX4 emulator fault 'rc_mode': mode {arg!r} not one of "
                                     f"{sorted(RC_MODES)}")
                was = px4_mode_name(*sh.mode)
                self._set_mode(sh, mode)
                done = f"rc_mode: the pilot switched {was} → {px4_mode_name(*mode)}"
            elif name == "heartbeat_loss":
                seconds = _number(name, arg, 0.0, 600.0)
                sh.downlink_dead_until = now + seconds
                done = f"heartbeat_loss: nothing sent for {seconds:g} s (still receiving)"
            elif name == "refuse_offboard":
                sh.refuse_offboard = arg or ""
                done = "refuse_offboard: the next OFFBOARD request is refused" + (
                    f" ({arg})" if arg else "")
            elif name == "failsafe":
                action = (arg or "land").lower()
                mode = FAILSAFE_ACTIONS.get(action)
                if mode is None:
                    raise ValueError(f"PX4 emulator fault 'failsafe': action {arg!r} not one of "
                                     f"{sorted(FAILSAFE_ACTIONS)}")
                self._set_mode(sh, mode)
                if sh.armed:
                    sh.failsafe, sh.failsafe_cause = action, "injected"
                    sh.failsafe_t_s, sh.failsafe_setpoints = self._twin.time_s, \
                        sh.setpoints_received
                self._text(crit, "Failsafe activated\t")
                done = f"failsafe: PX4's failsafe engaged, {px4_mode_name(*mode)}"
            elif name == "battery_low":
                pct = _number(name, arg, 0.0, 100.0, allow_zero=True) if arg else 15.0
                if sh.battery_used_before_fault_Ah is None:
                    sh.battery_used_before_fault_Ah = sh.battery_used_Ah
                sh.battery_used_Ah = (1.0 - pct / 100.0) * self.config.battery_capacity_Ah
                self._text(warn, "Low battery level! Return advised")
                done = f"battery_low: battery at {pct:g} %, PX4 warned"
            elif name == "long_text":
                self._text(warn, arg)
                chunks = len(statustext_chunks(arg))
                done = f"long_text: a STATUSTEXT of {len(arg.encode())} bytes in {chunks} chunks"
            else:
                done = "clear: " + (self._clear(sh, now) or "nothing to clear")
            sh.faults.append(done)
        self._wake.set()
        return done

    def _clear(self, sh: _Shared, now: float) -> str:
        """(lock held) Undo the faults that last; what was undone, or ''."""
        undone = []
        if now < sh.downlink_dead_until:
            undone.append("downlink back")
        sh.downlink_dead_until = -math.inf
        if sh.refuse_offboard is not None:
            undone.append("OFFBOARD refusal dropped")
        sh.refuse_offboard = None
        if sh.battery_used_before_fault_Ah is not None:
            sh.battery_used_Ah = sh.battery_used_before_fault_Ah
            sh.battery_used_before_fault_Ah = None
            undone.append("battery charge restored")
        if sh.failsafe_cause == "injected" and sh.failsafe != "none":
            sh.failsafe, sh.failsafe_cause = "none", ""
            undone.append(f"failsafe ended (mode stays {px4_mode_name(*sh.mode)})")
        return ", ".join(undone)

    # -- control loop (physics thread) -----------------------------------------------------------

    def _landed(self, state: PlantState) -> bool:
        return (state.p_W_B[2] - self._ground_z_m < 0.05
                and float(np.linalg.norm(state.v_W_B)) < 0.2)

    def _control(self, t_s: float, plant: TwinPlant) -> None:
        cfg = self.config
        state = self._twin.snapshot()
        dt = 1.0 / cfg.attitude_loop_hz if self._last_t_s is None else t_s - self._last_t_s
        self._last_t_s = t_s
        landed = self._landed(state)
        now = time.monotonic()
        with self._lock:
            sh = self._sh
            sh.landed = landed
            if not self._active:
                sh.armed = False
            self._supervise(sh, t_s, now, landed)
            mode, armed, setpoint, epoch = sh.mode, sh.armed, sh.setpoint, sh.mode_epoch
            taken_off = sh.has_taken_off
        if epoch != self._seen_epoch:  # a new mode holds where the vehicle is now
            self._seen_epoch = epoch
            self._hold_p_W = state.p_W_B.copy()
            self._hold_yaw_rad = yaw_of(state.quat_W_B_wxyz)

        q_sp, thrust_N = state.quat_W_B_wxyz, 0.0
        torque = np.zeros(3)
        rate_sp = np.zeros(3)
        if not armed:
            self._attitude.reset()
            if mode == MODE_OFFBOARD and setpoint is not None:
                q_sp = self._setpoint_attitude(setpoint)
        else:
            if mode == MODE_OFFBOARD and setpoint is not None:
                q_sp = self._setpoint_attitude(setpoint)
                thrust_N = self._thrust.force_N(setpoint.thrust)
            elif mode in HOLD_MODES and not (landed and (mode == MODE_LAND or not taken_off)):
                q_sp, thrust_N = self._position.update(
                    state.p_W_B, state.v_W_B, self._hold_p_W, self._hold_yaw_rad,
                    descend=mode == MODE_LAND, hold_horizontal=mode != MODE_ALTCTL)
                thrust_N = min(thrust_N, self._thrust.max_force_N)
            else:  # on the ground in an AUTO mode: motors idle, attitude level
                q_sp = np.array([math.cos(self._hold_yaw_rad / 2), 0.0, 0.0,
                                 math.sin(self._hold_yaw_rad / 2)])
            torque, rate_sp = self._attitude.update(state.quat_W_B_wxyz, state.omega_B, q_sp,
                                                    dt, integrate=not landed)
        plant.set_wrench(thrust_N, torque)
        self._update_battery(thrust_N, armed, dt, q_sp, rate_sp)

    def _setpoint_attitude(self, setpoint: AttitudeSetpoint) -> np.ndarray:
        """The attitude of ``setpoint`` as a quaternion of B (FLU) in W (ENU), converted once per
        setpoint (the loop runs faster than setpoints come)."""
        if setpoint is not self._converted[0]:
            self._converted = (setpoint, quat_ned_frd_to_enu_flu(np.array(setpoint.q_ned_frd)))
        return self._converted[1]

    def _supervise(self, sh: _Shared, t_s: float, now: float, landed: bool) -> None:
        """Land detector, auto-disarm and the offboard-loss failsafe (caller holds the lock)."""
        cfg = self.config
        if not sh.armed:
            return
        if not landed:
            sh.has_taken_off = True
            sh.landed_since_t_s = None
        elif sh.landed_since_t_s is None:
            sh.landed_since_t_s = t_s
        if sh.has_taken_off and landed and t_s - sh.landed_since_t_s >= cfg.disarm_land_s:
            self._disarm(sh, "Disarmed by landing")
            return
        if (not sh.has_taken_off and cfg.disarm_preflight_s > 0
                and t_s - sh.armed_t_s >= cfg.disarm_preflight_s):
            self._disarm(sh, "Disarmed by auto preflight disarming")
            return
        if sh.mode == MODE_OFFBOARD and now - sh.setpoint_wall > cfg.offboard_loss_timeout_s:
            self._set_mode(sh, MODE_LOITER)
            sh.failsafe, sh.failsafe_cause, sh.failsafe_t_s = "hold", "offboard loss", t_s
            sh.failsafe_setpoints = sh.setpoints_received
            self._text(mav.MAV_SEVERITY_CRITICAL, "Failsafe enabled: no offboard")
        elif (sh.failsafe == "hold" and sh.failsafe_cause == "offboard loss"
              and t_s - sh.failsafe_t_s >= cfg.failsafe_hold_s):
            self._set_mode(sh, MODE_LAND)
            sh.failsafe, sh.failsafe_cause = "land", "offboard loss"
            self._text(mav.MAV_SEVERITY_CRITICAL, "Failsafe: landing at current position")

    def _disarm(self, sh: _Shared, text: str) -> None:
        sh.armed = False
        sh.failsafe, sh.failsafe_cause = "none", ""
        self._text(mav.MAV_SEVERITY_INFO, text)

    def _set_mode(self, sh: _Shared, mode: tuple[int, int]) -> None:
        sh.mode = mode
        sh.mode_epoch += 1
        sh.failsafe, sh.failsafe_cause = "none", ""

    def _update_battery(self, thrust_N: float, armed: bool, dt: float, q_sp_W_B: np.ndarray,
                        rate_sp_B: np.ndarray) -> None:
        cfg = self.config
        current = cfg.current_idle_A + (cfg.current_per_thrust_A_N * thrust_N if armed else 0.0)
        with self._lock:
            sh = self._sh
            sh.battery_used_Ah += current * dt / 3600.0
            charge = max(0.0, 1.0 - sh.battery_used_Ah / cfg.battery_capacity_Ah)
            cell = cfg.battery_cell_empty_V + charge * (cfg.battery_cell_full_V
                                                        - cfg.battery_cell_empty_V)
            sh.battery_voltage_V = cfg.battery_cells * cell - cfg.battery_resistance_ohm * current
            sh.battery_current_A = current
            sh.target_q_W_B, sh.target_rates_B, sh.target_thrust_N = q_sp_W_B, rate_sp_B, thrust_N

    # -- receive thread ------------------------------------------------------------------------

    def _receive(self) -> None:
        conn = self._conn
        while not self._stop.is_set():
            readable, _, _ = select.select([conn.fd], [], [], 0.05)
            if not readable:
                continue
            messages = []
            with self._io_lock:
                msg = conn.recv_msg()
                while msg is not None:
                    messages.append(msg)
                    msg = conn.recv_msg()
            for msg in messages:
                self._handle(msg)

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if msg.reason == "Invalid signature":  # forged and replayed: see status()
                data = msg.data
                v2 = len(data) > 5 and data[0] == mav.PROTOCOL_MARKER_V2
                sender = data[5] if v2 else data[3] if len(data) > 3 else -1
                with self._lock:
                    if not (v2 and data[2] & mav.MAVLINK_IFLAG_SIGNED):
                        self._sh.rejected_unsigned += 1
                    sources = self._sh.rejected_sources
                    sources[sender] = sources.get(sender, 0) + 1
            return
        if kind == "SET_ATTITUDE_TARGET":
            self._on_setpoint(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif kind == "ODOMETRY":
            with self._lock:
                self._sh.odometry_received += 1
                self._sh.last_odometry = msg  # as a dict in status(): 120 Hz here
        elif kind == "HEARTBEAT":
            with self._lock:
                self._sh.gcs_heartbeats += 1

    def _for_me(self, target_system: int, target_component: int) -> bool:
        cfg = self.config
        return target_system == cfg.system_id and target_component in (0, cfg.component_id)

    def _on_setpoint(self, msg) -> None:
        if not (msg.target_system in (0, self.config.system_id)
                and msg.target_component in (0, self.config.component_id)):
            return
        now = time.monotonic()
        with self._lock:
            sh = self._sh
            if not all(math.isfinite(v) for v in (*msg.q, msg.thrust)):
                sh.non_finite_setpoints += 1
                sh.unsupported_setpoints += 1
                return
            if msg.type_mask & ~_SUPPORTED_TYPE_MASK:
                sh.unsupported_setpoints += 1
                return
            try:
                q = quat_normalize(np.array(msg.q, dtype=float))
            except ValueError:
                sh.unsupported_setpoints += 1
                return
            if msg.type_mask & mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
                thrust = 0.0 if sh.setpoint is None else sh.setpoint.thrust
            else:
                thrust = min(max(float(msg.thrust), 0.0), 1.0)
            if now - sh.setpoint_wall > 1.0 / self.config.offboard_min_rate_hz:
                sh.stream_start_wall = now
            sh.setpoint = AttitudeSetpoint(tuple(float(v) for v in q), thrust, msg.type_mask)
            sh.setpoint_wall = now
            sh.setpoint_times.append(now)
            self._trim_setpoint_times(now)
            sh.setpoints_received += 1
            sender = msg.get_srcSystem()
            sh.setpoint_sources[sender] = sh.setpoint_sources.get(sender, 0) + 1
            if sh.mode != MODE_OFFBOARD:
                sh.setpoints_ignored += 1

    def _on_command(self, msg) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        with self._lock:
            self._sh.commands_received += 1
        if self.config.ignore_commands:
            return
        if msg.command == mav.MAV_CMD_DO_SET_MODE and self.config.mode_change_delay_s > 0.0:
            timer = threading.Timer(self.config.mode_change_delay_s, self._answer, args=(msg,))
            timer.daemon = True
            timer.start()
            return
        self._answer(msg)

    def _answer(self, msg) -> None:
        """Act on a command and acknowledge it."""
        if not self._active:
            return
        command = msg.command
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        if command == mav.MAV_CMD_DO_SET_MODE:
            result, text = self._cmd_set_mode(*params[:3])
        elif command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            result, text = self._cmd_arm_disarm(*params[:2])
        elif command == mav.MAV_CMD_NAV_LAND:
            result, text = self._cmd_set_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *MODE_LAND)
            if result == mav.MAV_RESULT_ACCEPTED:
                text = (mav.MAV_SEVERITY_INFO, "Landing at current position")
        else:
            result, text = mav.MAV_RESULT_UNSUPPORTED, None
        texts = [] if text is None else [text] if isinstance(text[0], int) else list(text)
        with self._io_lock:
            for severity, line in texts:
                self._send_text(severity, line)
            if self._downlink_up():
                self._conn.mav.command_ack_send(command, result,
                                                target_system=msg.get_srcSystem(),
                                                target_component=msg.get_srcComponent())

    def _downlink_up(self, messages: int = 1) -> bool:
        """False (and ``messages`` counted as dropped) during an injected downlink loss."""
        with self._lock:
            if time.monotonic() < self._sh.downlink_dead_until:
                self._sh.downlink_dropped += messages
                return False
        return True

    def _cmd_set_mode(self, base_mode: float, main_mode: float, sub_mode: float):
        """(MAV_RESULT, STATUSTEXT, a list of them, or None) of DO_SET_MODE."""
        crit = mav.MAV_SEVERITY_CRITICAL
        if self.config.deny_mode_change:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, (crit, "Mode change denied (test hook)")
        if not int(base_mode) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, (crit, "Mode change denied: only PX4 "
                                                               "custom modes are emulated")
        mode = (int(main_mode), int(sub_mode) if int(main_mode) == PX4_MAIN_MODE_AUTO else 0)
        if mode not in COMMANDED_MODES:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, (
                crit, f"Mode {px4_mode_name(*mode)} not emulated")
        with self._lock:
            sh = self._sh
            if mode == MODE_OFFBOARD and sh.refuse_offboard is not None:
                reason, sh.refuse_offboard = sh.refuse_offboard, None
                texts = [(crit, "Switching to Offboard is currently not available\t")]
                return mav.MAV_RESULT_TEMPORARILY_REJECTED, texts + (
                    [(crit, reason)] if reason else [])
            if mode == MODE_OFFBOARD and not self._offboard_signal(time.monotonic()):
                return mav.MAV_RESULT_TEMPORARILY_REJECTED, (
                    crit, "Switching to Offboard denied: no offboard signal")
            if sh.mode != mode or sh.failsafe != "none":
                self._set_mode(sh, mode)
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_arm_disarm(self, action: float, magic: float):
        """(MAV_RESULT, STATUSTEXT or None) of COMPONENT_ARM_DISARM."""
        crit, info = mav.MAV_SEVERITY_CRITICAL, mav.MAV_SEVERITY_INFO
        arm = round(action)
        forced = round(magic) == FORCE_DISARM_MAGIC
        now = time.monotonic()
        with self._lock:
            sh = self._sh
            if arm == 1:
                if sh.armed:
                    return mav.MAV_RESULT_ACCEPTED, None
                if self.config.deny_arming:
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED, (
                        crit, "Arming denied (test hook)")
                if sh.mode == MODE_OFFBOARD and (
                        now - sh.setpoint_wall > self.config.offboard_loss_timeout_s):
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED, (
                        crit, "Arming denied: no offboard signal")
                if sh.mode == MODE_LAND:
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED, (
                        crit, "Arming denied: vehicle is landing")
                sh.armed, sh.armed_t_s = True, self._twin.time_s
                sh.has_taken_off, sh.landed_since_t_s = False, None
                return mav.MAV_RESULT_ACCEPTED, (info, "Armed by external command")
            if arm == 0:
                if not sh.armed:
                    return mav.MAV_RESULT_ACCEPTED, None
                if not (forced or sh.landed):
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED, (crit,
                                                                 "Disarming denied! Not landed")
                sh.armed = False
                sh.failsafe = "none"
                return mav.MAV_RESULT_ACCEPTED, (info, "Disarmed by external command")
        return mav.MAV_RESULT_UNSUPPORTED, (crit, f"Unsupported ARM_DISARM param: {action:.3f}")

    # -- telemetry thread ----------------------------------------------------------------------

    def _send_text(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT now, in PX4's chunks (caller holds the io lock), and log it."""
        chunks = statustext_chunks(text)
        with self._lock:
            sh = self._sh
            sh.texts_sent.append(text)
            sh.text_id = sh.text_id % 0xFFFF + 1  # 1 … 65535: 0 means a single chunk
            text_id = sh.text_id
        if not self._downlink_up(len(chunks)):
            return
        for seq, chunk in enumerate(chunks):
            self._conn.mav.statustext_send(severity, chunk, text_id, seq)

    def _telemetry(self) -> None:
        cfg = self.config
        streams = [(1.0 / cfg.heartbeat_hz, self._send_heartbeat),
                   (1.0 / cfg.attitude_hz, self._send_attitude),
                   (1.0 / cfg.sys_status_hz, self._send_sys_status)]
        due = [time.monotonic()] * len(streams)
        while not self._stop.is_set():
            self._wake.clear()
            with self._lock:
                texts = list(self._sh.texts_pending)
                self._sh.texts_pending.clear()
            with self._io_lock:
                for severity, text in texts:
                    self._send_text(severity, text)
            now = time.monotonic()
            with self._lock:
                dead_until = self._sh.downlink_dead_until
            if now < dead_until:  # streams resume at once when the downlink comes back
                self._wake.wait(dead_until - now)
                continue
            for i, (period, send) in enumerate(streams):
                if now >= due[i]:
                    with self._io_lock:
                        send()
                    due[i] = max(due[i] + period, now - period)
            self._wake.wait(max(0.0, min(due) - time.monotonic()))

    def _time_boot_ms(self) -> int:
        return int(1e3 * self._twin.time_s) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        with self._lock:
            sh = self._sh
            mode, armed, failsafe = sh.mode, sh.armed, sh.failsafe != "none"
        base_mode = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode in (MODE_POSCTL, MODE_ALTCTL):  # PX4 get_mavlink_navigation_mode
            base_mode |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | (
                mav.MAV_MODE_FLAG_GUIDED_ENABLED if mode == MODE_POSCTL else 0)
        elif mode != MODE_OFFBOARD:
            base_mode |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            base_mode |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            system_status = mav.MAV_STATE_CRITICAL if failsafe else mav.MAV_STATE_ACTIVE
        else:
            system_status = mav.MAV_STATE_STANDBY
        self._conn.mav.heartbeat_send(mav.MAV_TYPE_HEXAROTOR, mav.MAV_AUTOPILOT_PX4, base_mode,
                                      px4_mode_encode(*mode), system_status)

    def _send_attitude(self) -> None:
        state = self._twin.snapshot()
        roll, pitch, yaw = _euler_zyx(quat_enu_flu_to_ned_frd(state.quat_W_B_wxyz))
        p, q, r = vec_flu_to_frd(state.omega_B)
        t_ms = self._time_boot_ms()
        self._conn.mav.attitude_send(t_ms, roll, pitch, yaw, p, q, r)
        with self._lock:
            sh = self._sh
            q_sp, rates, thrust_N = sh.target_q_W_B, sh.target_rates_B, sh.target_thrust_N
        self._conn.mav.attitude_target_send(t_ms, 0, quat_enu_flu_to_ned_frd(q_sp).tolist(),
                                            *vec_flu_to_frd(rates).tolist(),
                                            float(self._thrust.normalized(thrust_N)))

    def _send_sys_status(self) -> None:
        with self._lock:
            sh = self._sh
            volts, amps = sh.battery_voltage_V, sh.battery_current_A
            remaining = round(self._remaining_pct(sh))
        self._conn.mav.sys_status_send(_SENSORS, _SENSORS, _SENSORS, 0, round(1e3 * volts),
                                       round(1e2 * amps), remaining, 0, 0, 0, 0, 0, 0)


def _number(fault: str, arg: str, low: float, high: float, *, allow_zero: bool = False) -> float:
    """``arg`` as a number in (low, high] ([low, high] with ``allow_zero``), or ValueError naming
    the fault."""
    try:
        value = float(arg)
    except ValueError:
        value = math.nan
    above_low = value >= low if allow_zero else value > low
    if not (math.isfinite(value) and above_low and value <= high):
        raise ValueError(f"PX4 emulator fault {fault!r}: {arg!r} is not a number in "
                         f"{'[' if allow_zero else '('}{low:g}, {high:g}]")
    return value
