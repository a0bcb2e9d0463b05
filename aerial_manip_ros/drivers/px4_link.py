"""Ground-station link to a PX4 autopilot over MAVLink 2 (pymavlink); no ROS inside.

PX4 closes the attitude loop; this link streams it the controller's attitude + thrust setpoint,
forwards MOCAP poses to EKF2, watches the autopilot's HEARTBEAT and runs the offboard hand-shake.

Frames: the controller speaks ENU/FLU (world W, body B) and newtons; PX4 speaks NED/FRD and
normalized thrust. The conversion happens here and only here, with
:func:`~aerial_manip_ros.core.rotations.quat_enu_flu_to_ned_frd`,
:func:`~aerial_manip_ros.core.rotations.vec_enu_to_ned`,
:func:`~aerial_manip_ros.core.rotations.vec_flu_to_frd` and
:class:`~aerial_manip_ros.core.thrust_model.ThrustModel`.

What goes on the wire (checked against PX4's ``mavlink_receiver.cpp`` and the PX4 guide):

* HEARTBEAT at ``heartbeat_rate_hz`` as a GCS: type MAV_TYPE_GCS, autopilot MAV_AUTOPILOT_INVALID,
  base_mode 0, custom_mode 0, system_status MAV_STATE_ACTIVE.
* SET_ATTITUDE_TARGET at ``setpoint_rate_hz`` on absolute deadlines, once a first setpoint exists
  and while the controller keeps refreshing it (``setpoint_timeout_s``), or, for a caller that
  sends (``caller_sends``: a control loop at the stream rate), each setpoint once, from the
  caller's thread as it is set: q = NED→FRD attitude, type_mask 7 (body roll, pitch and yaw
  rates ignored; attitude and ``thrust`` used), body rates 0, ``thrust`` normalized, targeted at
  the discovered autopilot. PX4 maps ``thrust`` to thrust_body[2] = −thrust for multirotor
  MAV_TYPEs (HEXAROTOR included) and reads the ``thrust_body`` extension only with
  ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET (32), not set here. pymavlink 2.4.50 has no
  ``thrust_body`` field, so the extension is left out of the frame and a MAVLink 2 receiver
  reads it as [0, 0, 0].
* ODOMETRY at up to ``odometry_rate_hz`` (each MOCAP pose at most once): frame_id
  MAV_FRAME_LOCAL_NED, child_frame_id MAV_FRAME_BODY_FRD, estimator_type MAV_ESTIMATOR_TYPE_VISION
  (PX4 publishes it as vehicle_visual_odometry, EKF2's external-vision input;
  MAV_ESTIMATOR_TYPE_MOCAP would go to mocap_odometry instead), q NED→FRD (PX4 copies it as
  given), velocity in the body
  FRD frame or NaN, pose covariance with the variances at the indices PX4 reads (0, 6, 11 for
  x, y, z; 15, 18, 20 for roll, pitch, yaw), velocity covariance NaN-first when unknown,
  quality 100. time_usec is the pose stamp on this link's clock; the link answers PX4's TIMESYNC
  requests on the same clock so that PX4 can translate it.
* COMMAND_LONG with COMMAND_ACK handling (MAVLink command protocol): resend with the
  confirmation field incremented on timeout; IN_PROGRESS stops the resending and waits on.

What is obeyed: only the configured autopilot, ``autopilot_system_id`` /
``autopilot_component_id`` (PX4's defaults MAV_SYS_ID = 1, MAV_COMP_ID_AUTOPILOT1 = 1; 0 for
either: the first autopilot HEARTBEAT heard, MAV_TYPE not GCS, fixes it). HEARTBEATs, ACKs,
STATUSTEXTs, SYS_STATUS and TIMESYNC requests from any other system or component are ignored,
counted (``foreign_messages``) and named in a throttled warning: another vehicle or ground
station on the same radio cannot change the mode, arming state or battery the link reports.
On a ``udpin`` link, once the autopilot is known, our frames go only to the addresses whose
datagrams come from it (pymavlink 2.4.50 sends every frame to every address it has ever heard
from: any datagram to our port would earn its sender a copy of the stream).

What is read from the autopilot:

* HEARTBEAT: link liveness, armed, PX4 mode (``px4_custom_mode.h``). :meth:`Px4Link.flight_mode`
  gives (armed, mode, link alive) without a lock or a snapshot, for a 200 Hz loop;
  ``mode_changes`` counts every change of armed or mode the HEARTBEATs show (after the first).
* STATUSTEXT: PX4 sends a text longer than 50 bytes in chunks with one ``id`` and increasing
  ``chunk_seq`` (``streams/STATUSTEXT.hpp``); they are joined into one :class:`StatusText` and
  one log line (:class:`~.mavlink_util.StatusTextAssembler`). A text whose last chunk does not
  come is recorded, ``complete`` False, after ``statustext_chunk_timeout_s`` or when the next
  text starts. A trailing tab (PX4's mark of a text it also sends as an event) is dropped.
* SYS_STATUS: the battery; ``battery_low`` once the remaining charge is at or below
  ``battery_low_pct`` or PX4 has warned about its battery in a STATUSTEXT ("Low battery level!
  Return advised", "Critical battery level, land now", …; kept until the link stops).

Signing (``signing_key_file``): every frame sent is signed; unsigned or wrongly signed frames are
refused except PX4's unsigned allow-list; a signature is checked signature-first
(:func:`~.mavlink_util.install_signature_check`). The key file must be a private regular file
(no symlink, nothing for group/others). The signing timestamp persists across runs as the
MAVLink guide asks: read at start from ``signing_timestamp_file`` (default
``<key file>.timestamp``), the first timestamp = max(stored + 1, clock), written back atomically
(mode 0600) at once, every 10 s by the service thread (which also advances the timestamp to the
clock if it lags, so that an autopilot that rebooted accepts the stream as new) and at the stop.

Threads: a receiver (the only reader), a setpoint sender on absolute deadlines (none for a
caller that sends), and a service thread (HEARTBEAT, ODOMETRY, link watchdog, STATUSTEXT chunk
timeout, signing timestamp). Every read and
write of the pymavlink connection holds one lock: its sequence numbers and signing timestamps
are not thread-safe. A :meth:`Px4Link.kill` aborts a running command sequence
(:class:`Px4Aborted`): nothing of it is sent after the kill.
``on_link_change`` is called from the receiver (link regained) or the service thread (link
lost); keep it short.

Clock: the link clock is :func:`time.monotonic`; ``stamp_s`` arguments are on it, and
time_boot_ms, time_usec and TIMESYNC count from the construction of the link.
"""

from __future__ import annotations

import collections
import errno
import fcntl
import logging
import math
import os
import queue
import re
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..core.params import load, param, require, section, to_dict
from ..core.rotations import (
    quat_enu_flu_to_ned_frd,
    quat_normalize,
    quat_to_R,
    vec_enu_to_ned,
    vec_flu_to_frd,
)
from ..core.thrust_model import ThrustModel, ThrustModelConfig
from .mavlink_util import (
    PX4_AUTO_SUB_MODE_LAND,
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD,
    SigningKeyError,
    SigningTimestampError,
    StatusTextAssembler,
    accept_unsigned,
    initial_signing_timestamp,
    install_signature_check,
    load_signing_key,
    mav_cmd_name,
    mav_result_name,
    mavlink,
    mavutil,
    parse_url,
    px4_mode_decode,
    px4_mode_name,
    read_signing_timestamp,
    signing_timestamp_now,
    signing_timestamp_path,
    write_signing_timestamp,
)
from .timing import ThrottledLog, make_thread_realtime, next_deadline

ATTITUDE_TYPE_MASK = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                      | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                      | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
"""type_mask of SET_ATTITUDE_TARGET: 7, attitude + thrust, body rates ignored."""

FORCE_DISARM_MAGIC = 21196.0
"""param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces the (dis)arm, in flight too."""

_WATCHDOG_PERIOD_S = 0.05
_RECEIVE_SELECT_S = 0.05
_WARN_INTERVAL_S = 1.0
_KILL_ATTEMPT_TIMEOUT_S = 0.25
_MOCAP_FUTURE_TOLERANCE_S = 0.01
_AGE_HISTORY = 100_000  # setpoint ages kept: over 8 min at 200 Hz
_SIGNING_SAVE_PERIOD_S = 10.0  # the MAVLink guide asks for at least once a minute
_FOREIGN_WARN_INTERVAL_S = 10.0  # per foreign source

BATTERY_WARNING = re.compile(
    r"\b(low|critical|dangerous|emergency) battery\b|\bbattery (level )?(low|critical)\b",
    re.IGNORECASE)
"""A STATUSTEXT of PX4 about its battery: "Low battery level! Return advised" (PX4 ≤ 1.13),
"Low battery level, return advised", "Critical battery level, land now", "Emergency battery
level, land immediately" (PX4 ≥ 1.14's failsafe texts), …"""


@dataclass(frozen=True)
class Px4LinkConfig:
    """The ground-station side of the MAVLink link to PX4."""

    url: str = param("udpin:0.0.0.0:14550", read_only=True,
                     description="connection: '/dev/ttyACM0:921600' (USB), '/dev/ttyUSB0:57600' "
                                 "(telemetry radio), 'udpin:<host>:<port>' (listen), "
                                 "'udpout:<host>:<port>' (send to), 'tcp:<host>:<port>'")
    source_system: int = param(255, min=1, max=255, read_only=True,
                               description="our MAVLink system id (255: ground station)")
    source_component: int = param(190, min=1, max=255, read_only=True,
                                  description="our component id (190: MAV_COMP_ID_MISSIONPLANNER)")
    autopilot_system_id: int = param(1, min=0, max=255, read_only=True,
                                     description="system id of the autopilot obeyed (PX4's "
                                                 "MAV_SYS_ID); messages of any other are "
                                                 "ignored and counted; 0: the first autopilot "
                                                 "heard")
    autopilot_component_id: int = param(1, min=0, max=255, read_only=True,
                                        description="its component id (1: "
                                                    "MAV_COMP_ID_AUTOPILOT1, PX4's); 0: the "
                                                    "first autopilot heard")
    setpoint_rate_hz: float = param(200.0, units="Hz", min=10.0, max=500.0,
                                    description="SET_ATTITUDE_TARGET stream rate (of the sender "
                                                "thread; a caller that sends sets its own)")
    sender_realtime_priority: int = param(0, min=0, max=99, read_only=True,
                                          description="SCHED_FIFO priority of the setpoint "
                                                      "sender thread (0: normal scheduling)")
    setpoint_timeout_s: float = param(0.5, units="s", positive=True, max=1.0,
                                      description="stop streaming when the controller has given "
                                                  "no new setpoint for this long (PX4 then fails "
                                                  "safe after COM_OF_LOSS_T)")
    heartbeat_rate_hz: float = param(1.0, units="Hz", min=1.0, max=5.0,
                                     description="GCS HEARTBEAT rate")
    link_timeout_s: float = param(2.5, units="s", min=1.5, max=3.0,
                                  description="link lost after no autopilot HEARTBEAT for this "
                                              "long (PX4 sends 1 Hz)")
    odometry_rate_hz: float = param(50.0, units="Hz", min=30.0, max=50.0,
                                    description="highest ODOMETRY (MOCAP → EKF2) rate")
    mocap_timeout_s: float = param(0.2, units="s", positive=True, max=1.0,
                                   description="a MOCAP pose older than this is not forwarded")
    mocap_position_std_m: float = param(0.001, units="m", positive=True,
                                        description="MOCAP position standard deviation")
    mocap_attitude_std_rad: float = param(0.01, units="rad", positive=True,
                                          description="MOCAP attitude standard deviation")
    mocap_velocity_std_m_s: float = param(0.05, units="m/s", positive=True,
                                          description="standard deviation of a given velocity")
    command_timeout_s: float = param(1.0, units="s", positive=True, max=10.0,
                                     description="COMMAND_ACK wait per attempt")
    command_retries: int = param(3, min=0, max=10,
                                 description="resends of an unacknowledged command")
    confirm_timeout_s: float = param(3.0, units="s", positive=True, max=30.0,
                                     description="wait for the HEARTBEAT to show an acknowledged "
                                                 "mode or arming change")
    offboard_stream_s: float = param(1.2, units="s", max=10.0,
                                     description="setpoints streamed for this long (> 1 s) before "
                                                 "OFFBOARD is requested")
    signing_key_file: str | None = param(None, read_only=True,
                                         description="MAVLink 2 signing key file: 32 raw bytes or "
                                                     "64 hex characters, mode 0600; null: none")
    signing_timestamp_file: str | None = param(None, read_only=True,
                                               description="where the signing timestamp is "
                                                           "kept across runs (written mode "
                                                           "0600); null: '<signing_key_file>"
                                                           ".timestamp'")
    signing_link_id: int = param(1, min=1, max=255, read_only=True,
                                 description="link id in our signatures")
    statustext_history: int = param(32, min=1, max=1000,
                                    description="STATUSTEXT messages kept")
    statustext_chunk_timeout_s: float = param(0.5, units="s", positive=True, max=5.0,
                                              description="a multi-part STATUSTEXT whose last "
                                                          "chunk has not come this long after "
                                                          "the previous one is recorded "
                                                          "incomplete")
    battery_low_pct: float = param(20.0, units="%", min=0.0, max=100.0,
                                   description="battery_low at or below this remaining charge "
                                               "(SYS_STATUS battery_remaining)")
    thrust: ThrustModelConfig = section(ThrustModelConfig, "newtons → PX4 normalized thrust")

    def __post_init__(self) -> None:
        try:
            parse_url(self.url)
        except ValueError as err:
            raise ConfigError("url", self.url, str(err)) from None
        require(self.offboard_stream_s > 1.0, "offboard_stream_s", self.offboard_stream_s,
                "must be > 1 s (PX4 wants the stream before the switch)")


class Px4LinkError(RuntimeError):
    """The link cannot do what was asked; the message says why."""


class Px4OpenError(Px4LinkError):
    """The connection ``url`` cannot be opened; ``detail`` says why (e.g. "no such device")."""

    def __init__(self, url: str, detail: str) -> None:
        self.url = url
        self.detail = detail
        super().__init__(f"{url!r}: {detail}")


class Px4CommandError(Px4LinkError):
    """The autopilot refused a command (or never answered it)."""

    def __init__(self, command_name: str, result_name: str, reason: str) -> None:
        self.command_name = command_name
        self.result_name = result_name
        self.reason = reason
        super().__init__(f"{command_name}: {result_name}: {reason}")


class Px4Aborted(Px4LinkError):
    """A :meth:`Px4Link.kill` overtook a command sequence: nothing of it is sent after the kill."""


class Px4CommandTimeout(Px4CommandError):
    """No COMMAND_ACK after all attempts; ``result_name`` is 'NO_ACK'."""

    def __init__(self, command_name: str, reason: str) -> None:
        super().__init__(command_name, "NO_ACK", reason)


@dataclass(frozen=True)
class BatteryState:
    """From SYS_STATUS; None where the autopilot reports 'unknown'."""

    voltage_V: float | None = None
    current_A: float | None = None
    remaining_pct: float | None = None


@dataclass(frozen=True)
class StatusText:
    """One text of the autopilot, joined from its STATUSTEXT chunks: MAV_SEVERITY (0 emergency …
    7 debug), the text, and ``complete`` (False: a chunk is missing, or the last chunk never
    came; see :class:`~.mavlink_util.AssembledText`). ``stamp_s``: when it was complete (link
    clock)."""

    stamp_s: float
    severity: int
    text: str
    complete: bool = True


@dataclass(frozen=True)
class Px4LinkState:
    """A snapshot of the link, taken under its lock."""

    running: bool  # started, not stopped, all threads alive
    link_alive: bool  # autopilot HEARTBEAT seen within link_timeout_s
    link_reason: str
    autopilot: tuple[int, int] | None  # (system id, component id) once discovered
    heartbeat_age_s: float | None
    armed: bool
    main_mode: int
    sub_mode: int
    mode: str  # 'OFFBOARD', 'AUTO.LAND', …
    system_status: int  # MAV_STATE
    mode_changes: int  # changes of armed or mode seen in HEARTBEATs (the first one excluded)
    battery: BatteryState
    battery_low: bool  # remaining ≤ battery_low_pct, or PX4 warned about its battery
    setpoints_sent: int
    setpoints_rejected: int
    setpoint_late_ticks: int  # sender periods skipped because the thread ran late
    stream_started_s: float | None  # link clock; None while not streaming
    odometry_sent: int
    mocap_rejected: int
    mocap_age_s: float | None  # age of the newest MOCAP pose; forwarded while < mocap_timeout_s
    signing: bool
    signing_rejected: int  # incoming messages refused for a missing or bad signature
    foreign_messages: int  # messages from a system/component other than the autopilot's
    statustexts: tuple[StatusText, ...]  # the newest statustext_history, oldest first


@dataclass(frozen=True)
class _Setpoint:
    q_ned_frd: tuple[float, float, float, float]
    thrust: float  # normalized
    stamp_s: float
    source_stamp_s: float | None  # time.monotonic() of the measurement behind it


@dataclass(frozen=True)
class _MocapPose:
    """A validated pose as given (ENU/FLU): converted only when sent, at most
    ``odometry_rate_hz``, however fast the poses come."""

    seq: int
    stamp_s: float
    p_W_B: np.ndarray
    quat_W_B_wxyz: np.ndarray  # unit
    v_W_B: np.ndarray | None
    omega_B: np.ndarray | None


@dataclass
class _AckWaiter:
    command: int
    acks: queue.Queue


def _frame_source(data: bytes) -> tuple[int, int] | None:
    """(system, component) in the header of the MAVLink frame ``data`` starts with, or None."""
    if len(data) >= 10 and data[0] == 0xFD:  # MAVLink 2
        return data[5], data[6]
    if len(data) >= 6 and data[0] == 0xFE:  # MAVLink 1
        return data[3], data[4]
    return None


def _require_free_udp_port(url: str, device: str) -> None:
    """Px4OpenError unless the port of ``udpin:<host>:<port>`` is free: pymavlink binds it with
    SO_REUSEADDR, which lets a second ground station bind it too (and both stream setpoints);
    a bind without it fails while another socket holds the port."""
    _kind, host, port = device.split(":")
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host, int(port)))
    except OSError as err:
        raise Px4OpenError(url, f"in use by another process (another uav_controller?): "
                                f"{err.strerror}") from None
    finally:
        probe.close()


def _finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _vector(value: Any, n: int, name: str) -> np.ndarray:
    """A float copy of ``value``, of shape (n,)."""
    v = np.array(value, dtype=float)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    return v


class Px4Link:
    """The MAVLink link from the ground station to PX4; see the module docstring."""

    def __init__(self, config: Px4LinkConfig, *, logger: logging.Logger | None = None,
                 on_link_change: Callable[[bool, str], None] | None = None,
                 caller_sends: bool = False) -> None:
        """``caller_sends``: :meth:`set_attitude_setpoint` sends each setpoint itself, so that a
        control loop running at the stream rate needs no second thread waking at that rate
        (``setpoint_rate_hz`` and ``sender_realtime_priority`` then do not apply)."""
        # A hand-built config has not met its declared ranges; load() checks them all.
        self.config: Px4LinkConfig = load(Px4LinkConfig, to_dict(config), "px4_link")
        self._log = logger if logger is not None else logging.getLogger(__name__)
        self._on_link_change = on_link_change
        self._caller_sends = caller_sends
        self._thrust_model = ThrustModel(self.config.thrust)
        self._t0 = time.monotonic()

        self._io = threading.Lock()  # every use of the pymavlink connection
        self._lock = threading.Lock()  # the state below
        self._changed = threading.Condition(self._lock)  # a HEARTBEAT or discovery arrived
        self._command_lock = threading.Lock()  # one command sequence at a time (kill bypasses)
        self._kills = 0  # kill() calls: a sequence started before one aborts
        self._stop = threading.Event()
        self._conn: Any = None
        self._threads: list[threading.Thread] = []
        self._started = False
        self._stopped = False
        self._signing = False
        self._signing_timestamp_file: str | None = None

        self._target: tuple[int, int] | None = None
        self._last_heartbeat_s: float | None = None
        self._link_alive = False
        self._link_reason = "not started"
        self._armed = False
        self._custom_mode = 0
        self._system_status = 0
        self._heard = False  # a first HEARTBEAT of the autopilot: the reference of mode_changes
        self._mode_changes = 0
        self._flight: tuple[bool, str, bool] = (False, px4_mode_name(0, 0), False)
        self._battery = BatteryState()
        self._battery_warned = False
        self._statustexts: collections.deque[StatusText] = collections.deque(
            maxlen=self.config.statustext_history)
        self._statustext_count = 0
        self._chunks = StatusTextAssembler(self.config.statustext_chunk_timeout_s)
        self._ignored_heartbeats: set[tuple[int, int, int, int]] = set()
        self._foreign: dict[tuple[int, int], list] = {}  # source → [count, message types]
        self._udp_sources: dict[Any, tuple[int, int] | None] = {}  # udpin, before discovery
        self._foreign_messages = 0
        self._messages_received = 0
        self._ack_waiters: list[_AckWaiter] = []

        self._setpoint: _Setpoint | None = None
        self._setpoint_ages: collections.deque[float] = collections.deque(maxlen=_AGE_HISTORY)
        self._setpoint_stale = False
        self._stream_started_s: float | None = None
        self._setpoints_sent = 0
        self._setpoints_rejected = 0
        self._late_ticks = 0

        self._mocap: _MocapPose | None = None
        self._mocap_seq = 0
        self._mocap_sent_seq = 0
        self._mocap_stale = False
        self._odometry_sent = 0
        self._mocap_rejected = 0
        self._pose_cov, self._vel_cov, self._vel_cov_unknown = self._odometry_covariances()

        self._throttle = ThrottledLog(self._log, _WARN_INTERVAL_S)
        self._foreign_throttle = ThrottledLog(self._log, _FOREIGN_WARN_INTERVAL_S)

    # --- life cycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Open the connection (and signing) and start the threads; raises Px4LinkError
        (Px4OpenError when the connection cannot be opened: a missing serial device, …)."""
        if self._started:
            raise Px4LinkError("link already started (a stopped link cannot be restarted)")
        self._started = True
        try:
            self._conn = self._open()
        except Px4LinkError:
            self._stopped = True
            raise
        with self._lock:
            self._link_reason = "waiting for the autopilot HEARTBEAT"
        loops = [("rx", self._receive_loop), ("service", self._service_loop)]
        if not self._caller_sends:
            loops.append(("setpoints", self._setpoint_loop))
        self._threads = [
            threading.Thread(target=self._run, args=(loop,), daemon=True, name=f"px4_link.{name}")
            for name, loop in loops]
        for thread in self._threads:
            thread.start()
        self._log.info("PX4 link on %s (MAVLink 2%s)", self.config.url,
                       ", signed" if self._signing else "")

    def _open(self) -> Any:
        """The pymavlink connection, MAVLink 2, signing set up if configured."""
        cfg = self.config
        key = None
        if cfg.signing_key_file is not None:
            try:
                key = load_signing_key(cfg.signing_key_file)
            except SigningKeyError as err:
                raise Px4LinkError(str(err)) from None
        endpoint = parse_url(cfg.url)
        if endpoint.kind == "serial" and not os.path.exists(endpoint.device):
            raise Px4OpenError(cfg.url, "no such device")  # unplugged, or another name
        if endpoint.kind == "udpin":
            _require_free_udp_port(cfg.url, endpoint.device)
        try:
            if endpoint.kind == "serial":
                # mavserial directly: mavlink_connection takes a device name with a ':' for UDP.
                # autoreconnect reopens the port when a write finds it gone (USB re-plug).
                conn = mavutil.mavserial(endpoint.device, baud=endpoint.baud, autoreconnect=True,
                                         source_system=cfg.source_system,
                                         source_component=cfg.source_component)
            else:
                conn = mavutil.mavlink_connection(endpoint.device,
                                                  source_system=cfg.source_system,
                                                  source_component=cfg.source_component)
        except Exception as err:
            raise Px4OpenError(cfg.url, f"cannot open: {err}") from err
        if endpoint.kind == "serial":
            try:  # one ground station per link: a second one would stream setpoints too
                fcntl.flock(conn.port.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                conn.close()
                raise Px4OpenError(cfg.url, "in use by another process (another "
                                            "uav_controller?)") from None
        if getattr(conn, "udp_server", False) and hasattr(conn, "clients"):
            conn.recv = self._udp_recv  # pymavlink's mavudp.recv_msg calls self.recv()
        if conn.WIRE_PROTOCOL_VERSION != "2.0":
            conn.close()
            raise Px4LinkError(f"pymavlink opened {cfg.url!r} as MAVLink "
                               f"{conn.WIRE_PROTOCOL_VERSION}; MAVLink 2 is required")
        if key is not None:
            try:
                initial = self._restore_signing_timestamp()
            except Px4LinkError:
                conn.close()
                raise
            conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=accept_unsigned,
                               initial_timestamp=initial, link_id=cfg.signing_link_id)
            install_signature_check(conn.mav)
            self._signing = True
        return conn

    def _restore_signing_timestamp(self) -> int:
        """The first signing timestamp, max(stored + 1, clock), written back at once (so that an
        unwritable place fails here, at the start, naming the file)."""
        cfg = self.config
        path = signing_timestamp_path(cfg.signing_key_file, cfg.signing_timestamp_file)
        try:
            stored = read_signing_timestamp(path)
            initial = initial_signing_timestamp(stored)
            write_signing_timestamp(path, initial)
        except SigningTimestampError as err:
            raise Px4LinkError(str(err)) from None
        self._signing_timestamp_file = path
        self._log.info("signing timestamp %d (%s)", initial,
                       "from the clock" if stored is None or initial > stored + 1
                       else f"stored in {path}")
        return initial

    def _save_signing_timestamp(self, *, catch_up: bool) -> None:
        """Write the next signing timestamp to its file; ``catch_up``: first advance it to the
        clock if it lags (pymavlink counts it up by one per frame only). A failed write is
        logged, not raised: the link goes on."""
        path = self._signing_timestamp_file
        if path is None:
            return
        with self._io:
            signing = self._conn.mav.signing
            if catch_up:
                signing.timestamp = max(signing.timestamp, signing_timestamp_now())
            timestamp = signing.timestamp
        try:
            write_signing_timestamp(path, timestamp)
        except SigningTimestampError as err:
            if self._throttle.may("signing timestamp"):
                self._log.error("%s: the next run may reuse timestamps", err)

    def stop(self) -> None:
        """Stop streaming, join the threads and close the connection; idempotent."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        with self._lock:
            main_mode = px4_mode_decode(self._custom_mode)[0]
            armed_offboard = self._armed and main_mode == PX4_MAIN_MODE_OFFBOARD
            self._changed.notify_all()
        if armed_offboard:
            self._log.warning("PX4 link stopping while armed in OFFBOARD: PX4 will fail safe "
                              "(COM_OBL_RC_ACT) after COM_OF_LOSS_T")
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
                if thread.is_alive():
                    self._log.error("PX4 link thread %s did not stop", thread.name)
        if self._conn is not None and self._signing:
            self._save_signing_timestamp(catch_up=False)
        self._expire_chunks(math.inf)  # a text still being assembled: recorded, incomplete
        if self._conn is not None:
            with self._io:
                try:
                    self._conn.close()
                except Exception as err:  # closing a dead serial port may raise
                    self._log.warning("closing %s: %s", self.config.url, err)
        with self._lock:
            self._link_alive = False
            self._link_reason = "stopped"
            self._update_flight()

    def __enter__(self) -> Px4Link:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def is_running(self) -> bool:
        """Started, not stopped, and the receiver, sender and service threads all alive."""
        return (self._started and not self._stopped and bool(self._threads)
                and all(t.is_alive() for t in self._threads))

    @staticmethod
    def clock_s() -> float:
        """The link clock (time.monotonic), s: the clock of every ``stamp_s``."""
        return time.monotonic()

    # --- state -------------------------------------------------------------------------------

    def wait_for_autopilot(self, timeout_s: float) -> tuple[int, int]:
        """(system id, component id) of the autopilot, once its HEARTBEAT has been seen."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while self._target is None and not self._stopped:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._changed.wait(remaining)
            if self._target is not None:
                return self._target
            raise Px4LinkError(self._no_autopilot_reason(timeout_s))

    def _no_autopilot_reason(self, timeout_s: float) -> str:
        """(lock held) Why no autopilot was discovered, with what was heard instead."""
        parts = [f"no autopilot HEARTBEAT within {timeout_s:.1f} s on {self.config.url!r}"]
        if self._stopped:
            parts.append("the link is stopped")
        elif not self._started:
            parts.append("the link is not started")
        rejected = self._signing_rejected()
        if rejected:
            parts.append(f"{rejected} messages refused for a missing or wrong signature "
                         f"(same key on both ends?)")
        foreign = sorted((src, kinds) for src, (_, kinds) in self._foreign.items()
                         if "HEARTBEAT" in kinds)
        if foreign:
            cfg = self.config
            seen = ", ".join(f"sys {s} comp {c}" for (s, c), _ in foreign)
            parts.append(f"HEARTBEATs ignored from {seen}: not autopilot_system_id "
                         f"{cfg.autopilot_system_id} / autopilot_component_id "
                         f"{cfg.autopilot_component_id}")
        if self._ignored_heartbeats:
            seen = ", ".join(f"sys {s} comp {c} type {t} autopilot {a}"
                             for s, c, t, a in sorted(self._ignored_heartbeats))
            parts.append(f"HEARTBEATs seen only from non-autopilots: {seen}")
        elif not self._messages_received and not rejected:
            parts.append("nothing received (wrong port, device or baud rate?)")
        return "; ".join(parts)

    def state(self) -> Px4LinkState:
        """A consistent snapshot of the link state."""
        running = self.is_running
        now = time.monotonic()
        with self._lock:
            main, sub = px4_mode_decode(self._custom_mode)
            return Px4LinkState(
                running=running, link_alive=self._link_alive, link_reason=self._link_reason,
                autopilot=self._target,
                heartbeat_age_s=None if self._last_heartbeat_s is None
                else now - self._last_heartbeat_s,
                armed=self._armed, main_mode=main, sub_mode=sub, mode=px4_mode_name(main, sub),
                system_status=self._system_status, mode_changes=self._mode_changes,
                battery=self._battery, battery_low=self._battery_low(),
                setpoints_sent=self._setpoints_sent, setpoints_rejected=self._setpoints_rejected,
                setpoint_late_ticks=self._late_ticks,
                stream_started_s=self._running_stream_start_s(now),
                odometry_sent=self._odometry_sent, mocap_rejected=self._mocap_rejected,
                mocap_age_s=None if self._mocap is None else now - self._mocap.stamp_s,
                signing=self._signing, signing_rejected=self._signing_rejected(),
                foreign_messages=self._foreign_messages,
                statustexts=tuple(self._statustexts))

    def flight_mode(self) -> tuple[bool, str, bool]:
        """(armed, PX4 mode name as in :attr:`Px4LinkState.mode`, link alive), as of the last
        HEARTBEAT and link check: one attribute read, no lock, no snapshot (for the controller's
        200 Hz loop). The three are consistent with each other."""
        return self._flight

    @property
    def mode_changes(self) -> int:
        """Changes of armed or mode the autopilot's HEARTBEATs have shown since the first one:
        compare it with an earlier value to know that PX4 changed something meanwhile."""
        return self._mode_changes

    def _update_flight(self) -> None:
        """(lock held) Publish the (armed, mode, alive) tuple :meth:`flight_mode` returns."""
        self._flight = (self._armed, px4_mode_name(*px4_mode_decode(self._custom_mode)),
                        self._link_alive)

    def _battery_low(self) -> bool:
        """(lock held)"""
        remaining = self._battery.remaining_pct
        return self._battery_warned or (remaining is not None
                                        and remaining <= self.config.battery_low_pct)

    @property
    def setpoints_sent(self) -> int:
        """SET_ATTITUDE_TARGET messages sent."""
        return self._setpoints_sent

    @property
    def setpoints_rejected(self) -> int:
        """Setpoints refused by :meth:`set_attitude_setpoint` (non-finite or not normalizable)."""
        return self._setpoints_rejected

    @property
    def stream_started_s(self) -> float | None:
        """Link-clock time of the first message of the current setpoint stream, or None."""
        now = time.monotonic()
        with self._lock:
            return self._running_stream_start_s(now)

    def _running_stream_start_s(self, now: float) -> float | None:
        """(lock held) The start of the stream, None while none runs (for a caller that sends:
        no call for ``setpoint_timeout_s``; the sender thread resets it itself)."""
        sp = self._setpoint
        if self._caller_sends and (sp is None
                                   or now - sp.stamp_s > self.config.setpoint_timeout_s):
            return None
        return self._stream_started_s

    def _signing_rejected(self) -> int:
        conn = self._conn
        return conn.mav.signing.reject_count if conn is not None and self._signing else 0

    # --- setpoints ---------------------------------------------------------------------------

    def set_attitude_setpoint(self, quat_W_B_wxyz: Sequence[float], thrust_N: float,
                              source_stamp_s: float | None = None) -> bool:
        """The controller's setpoint: attitude of B (FLU) in W (ENU), unit quaternion (w, x, y, z),
        and collective thrust along the body z in N. Converted to NED/FRD and normalized thrust
        (clamped by the thrust model) and streamed until replaced; after ``setpoint_timeout_s``
        without a new one the stream stops, so that a dead controller trips PX4's offboard-loss
        failsafe instead of holding its last attitude forever.

        Returns False, and keeps the last accepted setpoint in force, for a quaternion that cannot
        be normalized (zero, NaN, inf) or a non-finite thrust.

        ``source_stamp_s`` (``time.monotonic()``): when the measurement the setpoint was computed
        from was taken; :meth:`setpoint_ages` then reports its age each time the setpoint is sent.

        For a caller that sends (``caller_sends``) the setpoint is sent before this returns, and
        the stream stops as soon as the calls do.
        """
        q = _vector(quat_W_B_wxyz, 4, "quat_W_B_wxyz")
        thrust_N = float(thrust_N)
        reason = None
        if not math.isfinite(thrust_N):
            reason = f"thrust {thrust_N} N is not finite"
        else:
            try:
                q = quat_normalize(q)
            except ValueError:
                reason = f"quaternion {q.tolist()} cannot be normalized"
        if reason is None:
            q_ned = tuple(quat_enu_flu_to_ned_frd(q).tolist())
            thrust = float(self._thrust_model.normalized(thrust_N))
            if not _finite((*q_ned, thrust)):  # defence in depth: never stream a non-finite value
                reason = f"conversion gave non-finite q {q_ned} / thrust {thrust}"
        if reason is not None:
            with self._lock:
                self._setpoints_rejected += 1
            self._warn("setpoint", f"attitude setpoint rejected ({reason}); the last valid one "
                                   f"stays in force")
            return False
        now = time.monotonic()
        with self._lock:
            previous = self._setpoint
            if self._caller_sends and previous is not None and \
                    now - previous.stamp_s > self.config.setpoint_timeout_s:
                self._stream_started_s = None  # the calls had stopped: a new stream starts
            self._setpoint = _Setpoint(q_ned, thrust, now, source_stamp_s)
        if self._caller_sends:
            self._send_setpoint()
        return True

    def _setpoint_loop(self) -> None:
        refused = make_thread_realtime(self.config.sender_realtime_priority)
        if refused:
            self._log.warning("setpoint sender: %s", refused)
        period = 1.0 / self.config.setpoint_rate_hz
        deadline = time.monotonic()
        while True:
            delay = deadline - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)  # half the CPU of an Event.wait; stop() waits one period at most
            if self._stop.is_set():
                return
            self._send_setpoint()
            deadline, skipped = next_deadline(deadline, period, time.monotonic())
            if skipped:
                with self._lock:
                    self._late_ticks += skipped

    def _send_setpoint(self) -> None:
        now = time.monotonic()
        with self._lock:
            sp, target = self._setpoint, self._target
            if sp is None or target is None:
                return
            stale = now - sp.stamp_s > self.config.setpoint_timeout_s
            newly_stale = stale and not self._setpoint_stale
            self._setpoint_stale = stale
            if stale:
                self._stream_started_s = None
        if stale:
            if newly_stale:
                self._log.warning("no new attitude setpoint for %.2f s: setpoint stream stopped "
                                  "(PX4 fails safe after COM_OF_LOSS_T)", now - sp.stamp_s)
            return
        if not _finite((*sp.q_ned_frd, sp.thrust)):
            return
        time_boot_ms = int((now - self._t0) * 1000.0) & 0xFFFFFFFF
        with self._io:
            self._conn.mav.set_attitude_target_send(
                time_boot_ms, target[0], target[1], ATTITUDE_TYPE_MASK, sp.q_ned_frd,
                0.0, 0.0, 0.0, sp.thrust)
        sent = time.monotonic()
        with self._lock:
            self._setpoints_sent += 1
            if self._stream_started_s is None:
                self._stream_started_s = now
            if sp.source_stamp_s is not None:
                self._setpoint_ages.append(sent - sp.source_stamp_s)

    def setpoint_ages(self, clear: bool = False) -> list[float]:
        """Age (s) of the measurement behind each setpoint when it was sent (the newest
        ``_AGE_HISTORY``), for setpoints given a ``source_stamp_s``."""
        with self._lock:
            ages = list(self._setpoint_ages)
            if clear:
                self._setpoint_ages.clear()
        return ages

    # --- MOCAP -------------------------------------------------------------------------------

    def set_mocap_pose(self, p_W_B: Sequence[float], quat_W_B_wxyz: Sequence[float],
                       stamp_s: float, v_W_B: Sequence[float] | None = None,
                       omega_B: Sequence[float] | None = None) -> bool:
        """A MOCAP pose for EKF2: position of B in W (ENU, m), attitude of B (FLU) in W, the
        measurement time on the link clock (s), and optionally the velocity of B in W (ENU, m/s)
        and the body rates (FLU, rad/s). Forwarded once as ODOMETRY unless it has gone stale.

        Returns False for non-finite values, a stamp in the future or one already stale.
        """
        p = _vector(p_W_B, 3, "p_W_B")
        q = _vector(quat_W_B_wxyz, 4, "quat_W_B_wxyz")
        v = None if v_W_B is None else _vector(v_W_B, 3, "v_W_B")
        w = None if omega_B is None else _vector(omega_B, 3, "omega_B")
        stamp_s = float(stamp_s)
        now = time.monotonic()
        reason = None
        if not (_finite(p) and math.isfinite(stamp_s)
                and (v is None or _finite(v)) and (w is None or _finite(w))):
            reason = "non-finite value"
        elif stamp_s > now + _MOCAP_FUTURE_TOLERANCE_S:
            reason = (f"stamp {stamp_s - now:.3f} s in the future (stamps are on the link clock, "
                      f"time.monotonic())")
        elif now - stamp_s > self.config.mocap_timeout_s:
            reason = f"pose already {now - stamp_s:.3f} s old"
        else:
            try:
                q = quat_normalize(q)
            except ValueError:
                reason = f"quaternion {q.tolist()} cannot be normalized"
        if reason is not None:
            with self._lock:
                self._mocap_rejected += 1
            self._warn("mocap", f"MOCAP pose rejected ({reason})")
            return False
        with self._lock:
            self._mocap_seq += 1
            self._mocap = _MocapPose(self._mocap_seq, stamp_s, p, q, v, w)
        return True

    def _odometry_covariances(self) -> tuple[list[float], list[float], list[float]]:
        """ODOMETRY's pose_covariance, velocity_covariance, and velocity_covariance of a pose
        without velocity: upper triangles of the 6×6 (x, y, z, roll, pitch, yaw), row-major,
        the variances at the indices PX4 reads; NaN first: unknown."""
        cfg = self.config
        pose_cov = [0.0] * 21
        for i in (0, 6, 11):
            pose_cov[i] = cfg.mocap_position_std_m ** 2
        for i in (15, 18, 20):
            pose_cov[i] = cfg.mocap_attitude_std_rad ** 2
        vel_cov = [0.0] * 21
        for i in (0, 6, 11):
            vel_cov[i] = cfg.mocap_velocity_std_m_s ** 2
        for i in (15, 18, 20):
            vel_cov[i] = math.nan
        return pose_cov, vel_cov, [math.nan] + [0.0] * 20

    def _send_odometry(self, now: float) -> None:
        cfg = self.config
        with self._lock:
            pose, target = self._mocap, self._target
        if pose is None or target is None:
            return
        if now - pose.stamp_s > cfg.mocap_timeout_s:
            if not self._mocap_stale:
                self._mocap_stale = True
                self._log.warning("MOCAP stale (newest pose %.2f s old): ODOMETRY forwarding "
                                  "stopped", now - pose.stamp_s)
            return
        if self._mocap_stale:
            self._mocap_stale = False
            self._log.info("MOCAP fresh again: ODOMETRY forwarding resumed")
        if pose.seq == self._mocap_sent_seq:
            return  # each pose once: EKF2 must not fuse a measurement twice
        nan3 = [math.nan] * 3
        q = pose.quat_W_B_wxyz
        # Velocity in the child frame: v_FRD = T_FLU_FRD·R_W_Bᵀ·v_W.
        v_frd = nan3 if pose.v_W_B is None else \
            vec_flu_to_frd(quat_to_R(q).T @ pose.v_W_B).tolist()
        w_frd = nan3 if pose.omega_B is None else vec_flu_to_frd(pose.omega_B).tolist()
        time_usec = int(max(0.0, pose.stamp_s - self._t0) * 1e6)
        with self._io:
            self._conn.mav.odometry_send(
                time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                *vec_enu_to_ned(pose.p_W_B).tolist(), quat_enu_flu_to_ned_frd(q).tolist(),
                *v_frd, *w_frd, self._pose_cov,
                self._vel_cov_unknown if pose.v_W_B is None else self._vel_cov, 0,
                mavlink.MAV_ESTIMATOR_TYPE_VISION, 100)
        self._mocap_sent_seq = pose.seq
        with self._lock:
            self._odometry_sent += 1

    # --- service thread: HEARTBEAT, ODOMETRY, watchdog ---------------------------------------

    def _service_loop(self) -> None:
        cfg = self.config
        periods = {"heartbeat": 1.0 / cfg.heartbeat_rate_hz,
                   "odometry": 1.0 / cfg.odometry_rate_hz, "watchdog": _WATCHDOG_PERIOD_S}
        if self._signing:
            periods["signing"] = _SIGNING_SAVE_PERIOD_S
        start = time.monotonic()
        deadlines = dict.fromkeys(periods, start)
        if self._signing:
            deadlines["signing"] = start + _SIGNING_SAVE_PERIOD_S  # written at the start
        while not self._stop.is_set():
            delay = min(deadlines.values()) - time.monotonic()
            if delay > 0.0 and self._stop.wait(delay):
                return
            now = time.monotonic()
            for task, deadline in deadlines.items():
                if now < deadline:
                    continue
                if task == "heartbeat":
                    with self._io:
                        self._conn.mav.heartbeat_send(
                            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                            mavlink.MAV_STATE_ACTIVE)
                elif task == "odometry":
                    self._send_odometry(now)
                elif task == "signing":
                    self._save_signing_timestamp(catch_up=True)
                else:
                    self._check_link(now)
                    self._expire_chunks(now)
                deadlines[task] = next_deadline(deadline, periods[task], now)[0]

    def _check_link(self, now: float) -> None:
        with self._lock:
            if not self._link_alive or self._last_heartbeat_s is None:
                return
            age = now - self._last_heartbeat_s
            if age <= self.config.link_timeout_s:
                return
            self._link_alive = False
            self._link_reason = f"no autopilot HEARTBEAT for {age:.1f} s"
            reason = self._link_reason
            self._update_flight()
        self._log.error("PX4 link lost: %s", reason)
        self._notify_link(False, reason)

    def _notify_link(self, alive: bool, reason: str) -> None:
        if self._on_link_change is None:
            return
        try:
            self._on_link_change(alive, reason)
        except Exception:
            self._log.exception("on_link_change callback failed")

    # --- receiver ----------------------------------------------------------------------------

    def _udp_recv(self, n: int | None = None) -> bytes:
        """pymavlink's udpin ``recv`` (I/O lock held), except that once the autopilot is known
        a sender becomes a destination of our frames only if its datagram starts with a frame
        of the autopilot's ids (see the module docstring)."""
        conn = self._conn
        try:
            data, address = conn.port.recvfrom(65535)
        except OSError as err:
            if err.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return b""
            raise
        source = _frame_source(data)
        target = self._target
        if target is None:
            self._udp_sources[address] = source
        if target is None or source == target:
            conn.clients.add(address)
            conn.clients_last_alive[address] = time.time()
        return data

    def _pin_udp_destinations(self, target: tuple[int, int]) -> None:
        """At discovery: keep as destinations only the addresses the autopilot's frames came
        from (udpin only)."""
        conn = self._conn
        if conn is None or conn.recv != self._udp_recv:
            return
        with self._io:
            keep = {a for a, source in self._udp_sources.items() if source == target}
            self._udp_sources.clear()
            for address in conn.clients - keep:
                conn.clients.discard(address)
                conn.clients_last_alive.pop(address, None)

    def _receive_loop(self) -> None:
        conn = self._conn
        while not self._stop.is_set():
            while not self._stop.is_set():
                with self._io:
                    msg = conn.recv_msg()
                if msg is None:
                    break
                self._handle(msg)
            conn.select(_RECEIVE_SELECT_S)

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        self._messages_received += 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "HEARTBEAT":
            self._on_heartbeat(msg, src)
            return
        target = self._target
        if target is None or src != target:
            if target is not None or not self._may_be_autopilot(src):
                self._on_foreign(src, mtype)
            return  # before discovery: the configured autopilot's, early; not obeyed yet
        if mtype == "STATUSTEXT":
            self._on_statustext(msg)
        elif mtype == "COMMAND_ACK":
            self._on_command_ack(msg)
        elif mtype == "SYS_STATUS":
            battery = BatteryState(
                voltage_V=None if msg.voltage_battery == 0xFFFF else msg.voltage_battery / 1000.0,
                current_A=None if msg.current_battery == -1 else msg.current_battery / 100.0,
                remaining_pct=None if msg.battery_remaining == -1 else float(msg.battery_remaining))
            with self._lock:
                self._battery = battery
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            # A TIMESYNC request: answer with our clock (ns) so PX4 can map our stamps to its own.
            with self._io:
                self._conn.mav.timesync_send(int((time.monotonic() - self._t0) * 1e9), msg.ts1)

    def _may_be_autopilot(self, src: tuple[int, int]) -> bool:
        """``src`` matches the configured autopilot ids (0: any)."""
        cfg = self.config
        return (cfg.autopilot_system_id in (0, src[0])
                and cfg.autopilot_component_id in (0, src[1]))

    def _on_foreign(self, src: tuple[int, int], mtype: str) -> None:
        """A message from a source that is not the autopilot: counted, named in a warning at
        most every _FOREIGN_WARN_INTERVAL_S per source."""
        with self._lock:
            self._foreign_messages += 1
            entry = self._foreign.setdefault(src, [0, set()])
            entry[0] += 1
            entry[1].add(mtype)
            count, kinds = entry[0], sorted(entry[1])
        if self._foreign_throttle.may(f"foreign {src}"):
            cfg = self.config
            target = self._target
            obeyed = (f"system {target[0]} component {target[1]}" if target is not None else
                      f"autopilot_system_id {cfg.autopilot_system_id} / autopilot_component_id "
                      f"{cfg.autopilot_component_id}")
            self._log.warning("ignoring MAVLink from system %d component %d (%d so far: %s): "
                              "not the autopilot obeyed (%s)", src[0], src[1], count,
                              ", ".join(kinds), obeyed)

    def _on_heartbeat(self, msg: Any, src: tuple[int, int]) -> None:
        now = time.monotonic()
        regained = None
        discovered = False
        target = self._target
        if target is None and not self._may_be_autopilot(src) or \
                target is not None and src != target:
            self._on_foreign(src, "HEARTBEAT")
            return
        with self._lock:
            if self._target is None:
                if (msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID
                        or msg.type == mavlink.MAV_TYPE_GCS):
                    self._ignored_heartbeats.add((*src, msg.type, msg.autopilot))
                    return
                self._target = src
                discovered = True
                self._log.info("autopilot discovered: system %d component %d (type %d, "
                               "autopilot %d)", src[0], src[1], msg.type, msg.autopilot)
                if msg.autopilot != mavlink.MAV_AUTOPILOT_PX4:
                    self._log.warning("autopilot %d is not PX4: modes are decoded as PX4's",
                                      msg.autopilot)
            if not self._link_alive:
                gap = None if self._last_heartbeat_s is None else now - self._last_heartbeat_s
                self._link_alive = True
                self._link_reason = ("autopilot HEARTBEAT received" if gap is None
                                     else f"autopilot HEARTBEAT back after {gap:.1f} s")
                regained = self._link_reason
            self._last_heartbeat_s = now
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if self._heard and (armed != self._armed or px4_mode_decode(msg.custom_mode)
                                != px4_mode_decode(self._custom_mode)):
                self._mode_changes += 1
            self._heard = True
            self._armed = armed
            self._custom_mode = msg.custom_mode
            self._system_status = msg.system_status
            self._update_flight()
            self._changed.notify_all()
        if discovered:
            self._pin_udp_destinations(src)
        if regained is not None:
            self._log.info("PX4 link alive: %s", regained)
            self._notify_link(True, regained)

    def _on_statustext(self, msg: Any) -> None:
        raw = getattr(msg, "_text_raw", None)  # pymavlink's str is cut per chunk, lossy
        if not isinstance(raw, bytes | bytearray):
            raw = msg.text if isinstance(msg.text, bytes) else msg.text.encode("utf-8")
        now = time.monotonic()
        with self._lock:
            done = self._chunks.add(int(msg.severity), raw, int(getattr(msg, "id", 0)),
                                    int(getattr(msg, "chunk_seq", 0)), now)
            entries = [self._record_text(text, now) for text in done]
        for entry in entries:
            self._log_text(entry)

    def _expire_chunks(self, now: float) -> None:
        """Record the text being assembled if its chunks stopped ``statustext_chunk_timeout_s``
        ago (``now`` = inf: whatever its age)."""
        with self._lock:
            stamp = min(now, time.monotonic())
            entries = [self._record_text(text, stamp) for text in self._chunks.expire(now)]
        for entry in entries:
            self._log_text(entry)

    def _record_text(self, text: Any, now: float) -> StatusText:
        """(lock held) Keep an assembled text; a battery warning of PX4 sets battery_low."""
        entry = StatusText(now, text.severity, text.text.rstrip("\t"), text.complete)
        self._statustexts.append(entry)
        self._statustext_count += 1
        if entry.severity <= mavlink.MAV_SEVERITY_WARNING and BATTERY_WARNING.search(entry.text):
            self._battery_warned = True
        return entry

    def _log_text(self, entry: StatusText) -> None:
        level = logging.WARNING if entry.severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO
        self._log.log(level, "PX4: %s%s", entry.text,
                      "" if entry.complete else " [incomplete: a chunk did not arrive]")

    def _on_command_ack(self, msg: Any) -> None:
        cfg = self.config
        # Extension fields (0 when absent): an ACK addressed to another ground station is not ours.
        if msg.target_system not in (0, cfg.source_system) or \
                msg.target_component not in (0, cfg.source_component):
            return
        with self._lock:
            waiters = [w for w in self._ack_waiters if w.command == msg.command]
        for waiter in waiters:
            waiter.acks.put(msg)

    # --- commands ----------------------------------------------------------------------------

    @property
    def kills(self) -> int:
        """:meth:`kill` calls so far: pass it as ``kills_seen`` to a command sequence to abort it
        also for a kill that comes before the sequence starts."""
        return self._kills

    def start_offboard(self, kills_seen: int | None = None) -> None:
        """The offboard hand-shake: with the setpoint stream running for > offboard_stream_s,
        switch to OFFBOARD, wait for the HEARTBEAT to show it, arm, wait for armed.
        Raises Px4LinkError (Px4CommandError for a refused command) naming the failed step, and
        Px4Aborted at once when a :meth:`kill` comes (after ``kills_seen`` kills; default: the
        count at the call): the arm command is then never sent, or was sent before the kill's
        disarm."""
        cfg = self.config
        kills_seen = self._kills if kills_seen is None else kills_seen
        with self._command_lock:
            self._require_target("start_offboard")
            while True:
                self._check_kills(kills_seen, "start_offboard")
                streamed = self._streamed_s()
                if streamed is None:
                    raise Px4LinkError(
                        "no setpoint stream: call set_attitude_setpoint() (and keep calling it) "
                        "before start_offboard(); PX4 refuses OFFBOARD without one")
                if streamed > cfg.offboard_stream_s:
                    break
                if self._stop.wait(min(cfg.offboard_stream_s - streamed + 0.01, 0.05)):
                    raise Px4LinkError("start_offboard: link stopped")
            self._command(mavlink.MAV_CMD_DO_SET_MODE,
                          (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_OFFBOARD, 0),
                          kills_seen=kills_seen)
            self._wait_heartbeat(lambda: px4_mode_decode(self._custom_mode)[0]
                                 == PX4_MAIN_MODE_OFFBOARD, "mode OFFBOARD", kills_seen)
            self._arm(kills_seen)
        self._log.info("OFFBOARD and armed")

    def arm(self, kills_seen: int | None = None) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1); returns once the HEARTBEAT shows armed. A
        :meth:`kill` aborts it as it does :meth:`start_offboard`."""
        kills_seen = self._kills if kills_seen is None else kills_seen
        with self._command_lock:
            self._arm(kills_seen)

    def _arm(self, kills_seen: int) -> None:
        self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0), kills_seen=kills_seen)
        self._wait_heartbeat(lambda: self._armed, "armed", kills_seen)

    def disarm(self) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(0) (PX4 refuses it in flight); returns once disarmed."""
        with self._command_lock:
            self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0))
            self._wait_heartbeat(lambda: not self._armed, "disarmed")

    def land(self, kills_seen: int | None = None) -> None:
        """Switch to AUTO.LAND (MAV_CMD_DO_SET_MODE, custom main 4 sub 6); returns once the
        HEARTBEAT shows it. PX4 documents both this mode switch and MAV_CMD_NAV_LAND; the mode
        switch is used because the HEARTBEAT confirms it. A :meth:`kill` aborts it as it does
        :meth:`start_offboard`."""
        kills_seen = self._kills if kills_seen is None else kills_seen
        with self._command_lock:
            self._command(mavlink.MAV_CMD_DO_SET_MODE,
                          (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_AUTO,
                           PX4_AUTO_SUB_MODE_LAND), kills_seen=kills_seen)
            self._wait_heartbeat(lambda: px4_mode_decode(self._custom_mode)
                                 == (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LAND),
                                 "mode AUTO.LAND", kills_seen)

    def kill(self) -> None:
        """Forced disarm (COMPONENT_ARM_DISARM param1 0, param2 21196): stops the motors, in
        flight too. Sent at once, not queued behind a running command, which it aborts (see
        :class:`Px4Aborted`); returns on ACCEPTED."""
        with self._changed:
            self._kills += 1
            self._changed.notify_all()
        self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, FORCE_DISARM_MAGIC),
                      attempt_timeout_s=min(self.config.command_timeout_s,
                                            _KILL_ATTEMPT_TIMEOUT_S))

    def _check_kills(self, kills_seen: int | None, what: str) -> None:
        """Raise Px4Aborted if kill() was called since ``kills_seen`` (None: never aborted)."""
        if kills_seen is not None and self._kills != kills_seen:
            raise Px4Aborted(f"{what}: aborted by a kill")

    def _streamed_s(self) -> float | None:
        """How long the setpoint stream has run (0 before its first tick), or None when there is
        no fresh setpoint to stream."""
        now = time.monotonic()
        with self._lock:
            sp, started = self._setpoint, self._stream_started_s
        if not self.is_running or sp is None or now - sp.stamp_s > self.config.setpoint_timeout_s:
            return None
        return 0.0 if started is None else now - started

    def _require_target(self, what: str) -> tuple[int, int]:
        if not self.is_running:
            raise Px4LinkError(f"{what}: the link is not running")
        target = self._target
        if target is None:
            raise Px4LinkError(f"{what}: no autopilot discovered yet (wait_for_autopilot())")
        return target

    def _command(self, command: int, params: Sequence[float], *,
                 attempt_timeout_s: float | None = None, kills_seen: int | None = None) -> None:
        """COMMAND_LONG to the autopilot until ACCEPTED; raises Px4CommandError otherwise, and
        Px4Aborted once kill() is called after ``kills_seen`` kills (nothing is sent after it:
        the kill counts up before it sends, and the check and the send share the I/O lock)."""
        cfg = self.config
        name = mav_cmd_name(command)
        target = self._require_target(name)
        timeout_s = cfg.command_timeout_s if attempt_timeout_s is None else attempt_timeout_s
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        waiter = _AckWaiter(command, queue.Queue())
        with self._lock:
            self._ack_waiters.append(waiter)
            texts_before = self._statustext_count
        try:
            in_progress = False
            for attempt in range(cfg.command_retries + 1):
                if not in_progress:
                    with self._io:
                        self._check_kills(kills_seen, name)
                        self._conn.mav.command_long_send(target[0], target[1], command,
                                                         attempt, *p)
                deadline = time.monotonic() + timeout_s
                while not self._stop.is_set():
                    self._check_kills(kills_seen, name)
                    remaining = deadline - time.monotonic()
                    if remaining <= 0.0:
                        break
                    try:
                        ack = waiter.acks.get(timeout=min(remaining, 0.1))
                    except queue.Empty:
                        continue
                    if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        in_progress = True  # accepted, running: wait on, do not resend
                        deadline = time.monotonic() + timeout_s
                        continue
                    if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                        return
                    result = mav_result_name(ack.result)
                    raise Px4CommandError(name, result, self._refusal(
                        f"refused by the autopilot ({result}, result_param2 "
                        f"{ack.result_param2})", texts_before))
                if self._stop.is_set():
                    raise Px4LinkError(f"{name}: link stopped")
                if in_progress:
                    raise Px4CommandTimeout(name, self._refusal(
                        f"IN_PROGRESS, then no final COMMAND_ACK within {timeout_s:.2f} s",
                        texts_before))
            raise Px4CommandTimeout(name, self._refusal(
                f"no COMMAND_ACK from system {target[0]} component {target[1]} after "
                f"{cfg.command_retries + 1} attempts of {timeout_s:.2f} s", texts_before))
        finally:
            with self._lock:
                self._ack_waiters.remove(waiter)

    def _refusal(self, reason: str, texts_before: int) -> str:
        """``reason``, with the STATUSTEXTs PX4 sent since the command (they say why), the one
        still being assembled from its chunks included."""
        with self._lock:
            new = min(self._statustext_count - texts_before, len(self._statustexts))
            texts = [t.text for t in list(self._statustexts)[len(self._statustexts) - new:]]
            pending = self._chunks.pending_text()
        if pending is not None:
            texts.append(pending + "…")
        return reason + (f"; autopilot said: {' | '.join(texts)}" if texts else "")

    def _wait_heartbeat(self, predicate: Callable[[], bool], what: str,
                        kills_seen: int | None = None) -> None:
        """Wait (confirm_timeout_s) for the HEARTBEAT to satisfy ``predicate`` (under the lock);
        a kill() since ``kills_seen`` raises Px4Aborted at once."""
        timeout_s = self.config.confirm_timeout_s
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate():
                self._check_kills(kills_seen, f"waiting for {what}")
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._stopped:
                    main, sub = px4_mode_decode(self._custom_mode)
                    raise Px4LinkError(
                        f"{what} not shown by the autopilot HEARTBEAT within {timeout_s:.1f} s "
                        f"after an accepted command: mode {px4_mode_name(main, sub)}, "
                        f"{'armed' if self._armed else 'disarmed'}, link "
                        f"{'alive' if self._link_alive else 'lost'}")
                self._changed.wait(remaining)

    # --- helpers -----------------------------------------------------------------------------

    def _run(self, loop: Callable[[], None]) -> None:
        """Run a thread body; an unexpected error is logged and the loop restarted, so that no
        thread dies while the link is up."""
        while not self._stop.is_set():
            try:
                loop()
                return
            except Exception:
                name = threading.current_thread().name
                if self._throttle.may(name):
                    self._log.exception("PX4 link thread %s failed; restarting it", name)
                if self._stop.wait(0.1):
                    return

    def _warn(self, key: str, message: str) -> None:
        self._throttle.warning(key, message)
