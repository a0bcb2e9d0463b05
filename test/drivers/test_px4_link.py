"""The ground-station PX4 link against a scripted fake autopilot on loopback UDP: frames, rates,
NaN guards, link loss, the offboard hand-shake and its refusals, MOCAP forwarding, signing and
configuration. Timing is asserted loosely only.

The fake is pymavlink too (udpout to the link's udpin port, system 1 component 1): it sends
HEARTBEATs as a PX4 hexarotor with its custom_mode encoded, records what it receives and answers
COMMAND_LONG with the COMMAND_ACKs a test scripts (or none). It is no PX4 emulator.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.rotations import quat_enu_flu_to_ned_frd
from aerial_manip_ros.core.thrust_model import ThrustModel
from aerial_manip_ros.drivers.mavlink_util import (
    MAVLINK2_MAGIC,
    accept_unsigned,
    load_signing_key,
    mavlink,
    mavutil,
    parse_url,
    px4_mode_decode,
    px4_mode_encode,
    px4_mode_name,
)
from aerial_manip_ros.drivers.px4_link import (
    Px4Aborted,
    Px4CommandError,
    Px4CommandTimeout,
    Px4Link,
    Px4LinkConfig,
    Px4LinkError,
    Px4OpenError,
)
from aerial_manip_ros.drivers.timing import next_deadline

# Real time on a shared 2-core machine: a reply can miss its window when the host stalls (up to
# ~150 ms seen here); such a test is retried, never loosened.
pytestmark = pytest.mark.flaky(reruns=2)

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED

# Test defaults: short timeouts so that refusal paths take fractions of a second.
FAST_LINK = {"command_timeout_s": 0.3, "command_retries": 2, "confirm_timeout_s": 1.0,
             "link_timeout_s": 1.5, "setpoint_timeout_s": 1.0}


def free_udp_port() -> int:
    """A loopback UDP port nobody holds right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.005) -> bool:
    """Poll ``predicate`` until it holds or ``timeout_s`` passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def loopback_udpout(port: int, system_id: int, component_id: int):
    """pymavlink udpout to 127.0.0.1:``port``, its own socket bound to loopback (not 0.0.0.0)."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system_id,
                                      source_component=component_id)
    conn.port.bind(("127.0.0.1", 0))
    return conn


class FakeAutopilot:
    """A scripted PX4 stand-in (see the module docstring).

    ``responses[command]`` is what COMMAND_LONG ``command`` gets: a MAV_RESULT, None (no answer),
    or a list of (delay_s, MAV_RESULT) sent in turn. Default: ACCEPTED, after which a mode or
    arming command takes effect (unless ``apply_commands`` is False) and a HEARTBEAT follows.
    """

    def __init__(self, port: int, *, key: bytes | None = None, sign_acks: bool = True,
                 heartbeat_hz: float = 10.0, system_id: int = 1, component_id: int = 1) -> None:
        self.conn = loopback_udpout(port, system_id, component_id)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=2)
        self.sign_acks = sign_acks
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self.main_mode, self.sub_mode = 4, 3  # AUTO.LOITER, as PX4 on the ground
        self.armed = False
        self.responses: dict[int, Any] = {}
        self.apply_commands = True
        self.refusal_text: str | None = None  # STATUSTEXT sent before a refusing ACK, in
        self.text_id = 0  # 50-byte chunks with one id as PX4 sends a long one
        self.heartbeats = threading.Event()
        self.heartbeats.set()
        self._io = threading.Lock()
        self._lock = threading.Lock()
        self._received: list[tuple[float, Any]] = []
        self._scheduled: list[tuple[float, Callable[[], None]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="fake_px4")

    def start(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()

    # --- what the test reads ---

    def received(self, mtype: str, since: float = -1.0) -> list[tuple[float, Any]]:
        """(arrival time, message) of every ``mtype`` received after ``since``."""
        with self._lock:
            return [(t, m) for t, m in self._received if m.get_type() == mtype and t > since]

    def last(self, mtype: str) -> Any:
        got = self.received(mtype)
        return got[-1][1] if got else None

    # --- what the test makes the fake do ---

    def set_mode(self, main: int, sub: int = 0, armed: bool | None = None) -> None:
        with self._lock:
            self.main_mode, self.sub_mode = main, sub
            if armed is not None:
                self.armed = armed
        self.send_heartbeat()

    def send_heartbeat(self) -> None:
        with self._lock:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            custom = px4_mode_encode(self.main_mode, self.sub_mode)
        with self._io:
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         base, custom, mavlink.MAV_STATE_STANDBY)

    def send(self, send: Callable[[Any], None]) -> None:
        """Send one message: ``send(mav)`` calls a ``*_send`` method of the MAVLink object."""
        with self._io:
            send(self.conn.mav)

    # --- the loop ---

    def _loop(self) -> None:
        next_heartbeat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                if self.heartbeats.is_set():
                    self.send_heartbeat()
                next_heartbeat += self.heartbeat_period_s
            with self._lock:
                due = [a for t, a in self._scheduled if t <= now]
                self._scheduled = [(t, a) for t, a in self._scheduled if t > now]
            for action in due:
                action()
            while True:
                with self._io:
                    msg = self.conn.recv_msg()
                if msg is None:
                    break
                if msg.get_type() == "BAD_DATA":
                    continue
                with self._lock:
                    self._received.append((time.monotonic(), msg))
                if msg.get_type() == "COMMAND_LONG":
                    self._on_command(msg)
            self.conn.select(0.002)

    def _on_command(self, msg: Any) -> None:
        response = self.responses.get(msg.command, ACCEPTED)
        if response is None:
            return
        steps = response if isinstance(response, list) else [(0.0, response)]
        now = time.monotonic()
        with self._lock:
            for delay, result in steps:
                self._scheduled.append(
                    (now + delay, lambda r=result: self._acknowledge(msg, r)))

    def _acknowledge(self, msg: Any, result: int) -> None:
        if result not in (ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS) and self.refusal_text:
            text = self.refusal_text.encode()
            self.text_id += 1
            for seq in range(0, len(text), 50):
                self.send(lambda mav, seq=seq: mav.statustext_send(
                    mavlink.MAV_SEVERITY_CRITICAL, text[seq:seq + 50], self.text_id, seq // 50))
        with self._io:
            signing = self.conn.mav.signing.sign_outgoing
            self.conn.mav.signing.sign_outgoing = signing and self.sign_acks
            self.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                           msg.get_srcComponent())
            self.conn.mav.signing.sign_outgoing = signing
        if result != ACCEPTED or not self.apply_commands:
            return
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            with self._lock:
                self.main_mode, self.sub_mode = int(msg.param2), int(msg.param3)
            self.send_heartbeat()
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            with self._lock:
                self.armed = msg.param1 == 1.0
            self.send_heartbeat()


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture
def make_link(udp_port: int) -> Iterator[Callable[..., Px4Link]]:
    """``make_link(**overrides)``: a started link listening on ``udp_port`` (FAST_LINK defaults)."""
    links: list[Px4Link] = []

    def make(start: bool = True, on_link_change: Callable[[bool, str], None] | None = None,
             caller_sends: bool = False, **overrides: Any) -> Px4Link:
        data = {"url": f"udpin:127.0.0.1:{udp_port}", **FAST_LINK, **overrides}
        link = Px4Link(load(Px4LinkConfig, data, "px4_link"), on_link_change=on_link_change,
                       caller_sends=caller_sends)
        links.append(link)
        if start:
            link.start()
        return link

    yield make
    for link in links:
        link.stop()


@pytest.fixture
def make_fake(udp_port: int) -> Iterator[Callable[..., FakeAutopilot]]:
    """``make_fake(**kwargs)``: a started FakeAutopilot sending to ``udp_port``."""
    fakes: list[FakeAutopilot] = []

    def make(**kwargs: Any) -> FakeAutopilot:
        fake = FakeAutopilot(udp_port, **kwargs).start()
        fakes.append(fake)
        return fake

    yield make
    for fake in fakes:
        fake.stop()


@pytest.fixture
def linked(make_link: Callable[..., Px4Link],
           make_fake: Callable[..., FakeAutopilot]) -> tuple[Px4Link, FakeAutopilot]:
    """A started link and a fake autopilot it has discovered."""
    link = make_link()
    fake = make_fake()
    assert link.wait_for_autopilot(2.0) == (1, 1)
    return link, fake


# --- oracles and helpers -----------------------------------------------------------------------

T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_FLU_FRD = np.diag([1.0, -1.0, -1.0])
LEVEL = (1.0, 0.0, 0.0, 0.0)
F32_TOL = 2e-6  # float32 rounding of unit-quaternion components


def rodrigues(q_wxyz) -> np.ndarray:
    """Rotation matrix of a unit quaternion through its axis and angle (an independent route)."""
    q = np.asarray(q_wxyz, dtype=float)
    q = q / np.linalg.norm(q)
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return np.eye(3)
    angle = 2.0 * math.atan2(s, q[0])
    n = q[1:] / s
    K = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@contextlib.contextmanager
def feeding(link: Px4Link, q=LEVEL, thrust_N: float = 31.4, hz: float = 100.0) -> Iterator[None]:
    """A controller stand-in: sets the same setpoint at ``hz`` while the block runs."""
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            link.set_attitude_setpoint(q, thrust_N)
            stop.wait(1.0 / hz)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        assert wait_until(lambda: link.stream_started_s is not None, 1.0)
        yield
    finally:
        stop.set()
        thread.join()


def setpoints(fake: FakeAutopilot, since: float = -1.0) -> list:
    return [m for _, m in fake.received("SET_ATTITUDE_TARGET", since)]


def commands(fake: FakeAutopilot) -> list:
    return [m for _, m in fake.received("COMMAND_LONG")]


def assert_link_still_up(link: Px4Link, fake: FakeAutopilot) -> None:
    """Threads running, link alive, setpoints still reaching the autopilot."""
    assert link.is_running
    assert link.state().link_alive
    n = len(setpoints(fake))
    assert wait_until(lambda: len(setpoints(fake)) >= n + 20, 1.0)


# --- configuration -----------------------------------------------------------------------------

@pytest.mark.parametrize("url, kind, device, baud", [
    ("/dev/ttyACM0:921600", "serial", "/dev/ttyACM0", 921600),
    ("/dev/ttyUSB0:57600", "serial", "/dev/ttyUSB0", 57600),
    ("/dev/serial/by-id/usb-PX4_FMU_v5.x_0-if00:921600", "serial",
     "/dev/serial/by-id/usb-PX4_FMU_v5.x_0-if00", 921600),
    ("/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0:115200", "serial",
     "/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0", 115200),
    ("udpin:0.0.0.0:14550", "udpin", "udpin:0.0.0.0:14550", 0),
    ("udpout:127.0.0.1:14540", "udpout", "udpout:127.0.0.1:14540", 0),
    ("tcp:127.0.0.1:5760", "tcp", "tcp:127.0.0.1:5760", 0),
])
def test_connection_strings_parse_into_pymavlink_device_and_baud(url, kind, device, baud):
    endpoint = parse_url(url)
    assert (endpoint.kind, endpoint.device, endpoint.baud) == (kind, device, baud)
    assert load(Px4LinkConfig, {"url": url}, "px4_link").url == url


@pytest.mark.parametrize("url", [
    "", "/dev/ttyACM0", "/dev/ttyACM0:", "/dev/ttyACM0:fast", "/dev/ttyACM0:92160",
    "ttyACM0:57600", "udpin:0.0.0.0", "udpin:0.0.0.0:70000", "udpin::14550", "udp:1.2.3.4:14550",
    "udpout:127.0.0.1:14540:1", "COM3:57600",
])
def test_malformed_url_is_refused_naming_url(url):
    with pytest.raises(ConfigError) as info:
        load(Px4LinkConfig, {"url": url}, "px4_link")
    assert info.value.key == "px4_link.url"


@pytest.mark.parametrize("key, value", [
    ("setpoint_rate_hz", 0.0), ("setpoint_rate_hz", 1000.0), ("odometry_rate_hz", 60.0),
    ("odometry_rate_hz", 20.0), ("heartbeat_rate_hz", 0.0), ("link_timeout_s", 3.5),
    ("command_timeout_s", -1.0), ("confirm_timeout_s", -0.5), ("setpoint_timeout_s", -0.1),
    ("mocap_timeout_s", 0.0), ("offboard_stream_s", 1.0), ("command_retries", -1),
    ("mocap_position_std_m", -0.001), ("source_system", 0),
])
def test_out_of_range_values_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfigError) as info:
        load(Px4LinkConfig, {key: value}, "px4_link")
    assert info.value.key == f"px4_link.{key}"


def test_defaults_and_a_hand_built_config_is_validated_too():
    cfg = load(Px4LinkConfig, {}, "px4_link")
    assert (cfg.source_system, cfg.source_component) == (255, 190)
    assert (cfg.setpoint_rate_hz, cfg.heartbeat_rate_hz, cfg.odometry_rate_hz) == (200, 1, 50)
    assert cfg.link_timeout_s <= 3.0 and cfg.offboard_stream_s > 1.0
    with pytest.raises(ConfigError) as info:
        Px4Link(Px4LinkConfig(setpoint_rate_hz=0.0))
    assert info.value.key == "px4_link.setpoint_rate_hz"


def test_px4_custom_mode_decoding_follows_px4_custom_mode_h():
    names = {(1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 1): "AUTO.READY",
             (4, 2): "AUTO.TAKEOFF", (4, 3): "AUTO.LOITER", (4, 4): "AUTO.MISSION",
             (4, 5): "AUTO.RTL", (4, 6): "AUTO.LAND", (5, 0): "ACRO", (6, 0): "OFFBOARD",
             (7, 0): "STABILIZED"}
    for (main, sub), name in names.items():
        custom_mode = (sub << 24) | (main << 16)
        assert px4_mode_encode(main, sub) == custom_mode
        assert px4_mode_decode(custom_mode) == (main, sub)
        assert px4_mode_name(main, sub) == name
    assert px4_mode_decode(0x06030000 | 0xBEEF) == (3, 6)  # the low 16 bits are reserved
    assert px4_mode_name(42, 0).startswith("UNKNOWN")


def test_deadlines_are_absolute_late_ticks_catch_up_and_a_stall_skips_ahead():
    assert next_deadline(1.0, 0.005, 1.001) == (1.005, 0)  # on time: next += period
    assert next_deadline(1.0, 0.005, 1.009) == (1.005, 0)  # < 1 period late: catch up
    assert next_deadline(1.0, 0.005, 1.030) == (1.005, 0)  # 25 ms late: still catching up
    deadline, skipped = next_deadline(1.0, 0.005, 1.0731)  # a 73 ms stall
    assert skipped == 13 and deadline == pytest.approx(1.070)  # skip ahead, phase kept
    assert next_deadline(deadline, 0.005, 1.0732) == (pytest.approx(1.075), 0)


def test_a_serial_url_opens_that_device_at_that_baud():
    master, slave = os.openpty()  # a pseudo-terminal stands in for /dev/ttyACM0
    path = os.ttyname(slave)
    link = Px4Link(load(Px4LinkConfig, {"url": f"{path}:57600", **FAST_LINK}, "px4_link"))
    try:
        link.start()
        assert link._conn.port.port == path and link._conn.port.baudrate == 57600  # pyserial
        px4 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        heartbeat = px4.heartbeat_encode(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         0, px4_mode_encode(4, 3), 3)
        os.write(master, heartbeat.pack(px4))
        assert link.wait_for_autopilot(1.0) == (1, 1)
        assert link.state().mode == "AUTO.LOITER"
        os.set_blocking(master, False)

        def link_wrote_mavlink2() -> bool:
            try:
                return MAVLINK2_MAGIC in os.read(master, 4096)
            except BlockingIOError:
                return False

        assert wait_until(link_wrote_mavlink2, 2.0, poll_s=0.1)
    finally:
        link.stop()
        os.close(master)
        os.close(slave)


def test_mavlink2_even_when_pymavlink_was_imported_first_as_mavlink1():
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    code = ("from pymavlink import mavutil\n"
            "assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == '1.0'\n"
            "from aerial_manip_ros.drivers import mavlink_util\n"
            "print(mavlink_util.mavlink.WIRE_PROTOCOL_VERSION, "
            "mavutil.mavlink.WIRE_PROTOCOL_VERSION)\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.split() == ["2.0", "2.0"]


# --- heartbeat, discovery, state ---------------------------------------------------------------

def test_gcs_heartbeat_identity_and_rate(linked):
    link, fake = linked
    t0 = time.monotonic()
    time.sleep(2.3)
    beats = fake.received("HEARTBEAT", t0)
    assert 2 <= len(beats) <= 3
    for _, m in beats:
        assert (m.type, m.autopilot) == (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
        assert (m.base_mode, m.custom_mode) == (0, 0)
        assert m.system_status == mavlink.MAV_STATE_ACTIVE
        assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
        assert m.get_msgbuf()[0] == MAVLINK2_MAGIC
    intervals = np.diff([t for t, _ in beats])
    assert np.all(np.abs(intervals - 1.0) < 0.2)


def test_autopilot_discovery_ignores_non_autopilots_and_decodes_its_state(make_link, make_fake,
                                                                          udp_port):
    link = make_link(autopilot_system_id=0, autopilot_component_id=0)  # the first one heard
    camera = loopback_udpout(udp_port, 2, 154)
    try:
        for _ in range(3):  # a GCS-typed component without autopilot: not the vehicle
            camera.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            time.sleep(0.05)
        with pytest.raises(Px4LinkError, match="non-autopilots: sys 2 comp 154"):
            link.wait_for_autopilot(0.3)
    finally:
        camera.close()
    fake = make_fake()
    assert link.wait_for_autopilot(2.0) == (1, 1)
    fake.set_mode(4, 3, armed=True)
    assert wait_until(lambda: link.state().mode == "AUTO.LOITER" and link.state().armed, 1.0)
    fake.set_mode(6, 0, armed=False)
    assert wait_until(lambda: link.state().mode == "OFFBOARD" and not link.state().armed, 1.0)
    fake.send(lambda mav: mav.sys_status_send(0, 0, 0, 500, 16800, 1234, 76, 0, 0, 0, 0, 0, 0))
    fake.send(lambda mav: mav.statustext_send(mavlink.MAV_SEVERITY_WARNING, b"Preflight Fail: x"))
    assert wait_until(lambda: link.state().battery.remaining_pct == 76.0
                      and len(link.state().statustexts) == 1, 1.0)
    state = link.state()
    assert state.battery.voltage_V == pytest.approx(16.8)
    assert state.battery.current_A == pytest.approx(12.34)
    assert (state.statustexts[0].severity, state.statustexts[0].text) == (4, "Preflight Fail: x")
    assert state.autopilot == (1, 1) and state.link_alive and state.running


def test_wait_for_autopilot_says_why_it_failed(make_link):
    link = make_link()
    with pytest.raises(Px4LinkError, match="nothing received"):
        link.wait_for_autopilot(0.3)


def test_heartbeat_loss_is_detected_within_3_s_and_resumption_reported(make_link, make_fake):
    events: list[tuple[float, bool, str]] = []
    link = make_link(on_link_change=lambda alive, reason: events.append(
        (time.monotonic(), alive, reason)))
    fake = make_fake()
    link.wait_for_autopilot(2.0)
    assert wait_until(lambda: events and events[-1][1], 1.0)
    fake.heartbeats.clear()
    t_stop = time.monotonic()
    assert wait_until(lambda: not events[-1][1], 3.0)
    t_lost, _, reason = events[-1]
    assert t_lost - t_stop < 3.0
    assert "no autopilot HEARTBEAT" in reason
    state = link.state()
    assert not state.link_alive and state.link_reason == reason and state.heartbeat_age_s > 1.5
    assert link.is_running
    fake.heartbeats.set()
    assert wait_until(lambda: events[-1][1], 1.0)
    assert "back after" in events[-1][2]
    assert link.state().link_alive


# --- setpoints ---------------------------------------------------------------------------------

def test_setpoint_frames_type_mask_and_thrust_on_the_wire(linked):
    link, fake = linked
    model = ThrustModel(link.config.thrust)
    rng = np.random.default_rng(20240817)
    for _ in range(25):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        force_N = float(rng.uniform(0.0, 60.0))
        R_expected = T_NED_ENU @ rodrigues(q) @ T_FLU_FRD  # R_NED_FRD = T·R_W_B·T
        assert link.set_attitude_setpoint(q, force_N)
        t = time.monotonic()

        def arrived(R=R_expected, t=t):
            got = setpoints(fake, t)
            return bool(got) and np.allclose(rodrigues(got[-1].q), R, atol=1e-5)

        assert wait_until(arrived, 1.0)
        m = setpoints(fake, t)[-1]
        assert np.linalg.norm(m.q) == pytest.approx(1.0, abs=F32_TOL)
        assert np.allclose(rodrigues(m.q), R_expected, atol=1e-5)
        assert m.type_mask == 7
        assert m.thrust == pytest.approx(model.normalized(force_N), abs=1e-6)
        assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == (0.0, 0.0, 0.0)
        assert (m.target_system, m.target_component) == (1, 1)
        assert m.get_msgbuf()[0] == MAVLINK2_MAGIC
    assert link.setpoints_rejected == 0


def test_hover_with_enu_yaw_psi_is_level_with_ned_yaw_half_pi_minus_psi(linked):
    link, fake = linked
    for psi in np.linspace(-math.pi, math.pi, 9):
        assert link.set_attitude_setpoint((math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)), 31.4)
        t = time.monotonic()
        assert wait_until(lambda t=t: len(setpoints(fake, t)) >= 3, 1.0)
        w, x, y, z = setpoints(fake, t)[-1].q
        R = rodrigues((w, x, y, z))
        assert R[2, 2] == pytest.approx(1.0, abs=1e-6)  # body z (down) along NED z: level
        yaw_ned = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        assert abs(wrap(yaw_ned - (math.pi / 2 - psi))) < 1e-5


def test_nothing_is_streamed_before_a_first_setpoint(linked):
    link, fake = linked
    time.sleep(0.3)
    assert setpoints(fake) == []
    assert link.setpoints_sent == 0 and link.stream_started_s is None


def test_setpoints_stream_at_about_200_hz_on_absolute_deadlines(linked):
    link, fake = linked
    with feeding(link):
        t0 = time.monotonic()
        time.sleep(2.2)
        got = [m for t, m in fake.received("SET_ATTITUDE_TARGET", t0 + 0.2)]
    assert len(got) / 2.0 > 150.0
    dt_ms = np.diff([m.time_boot_ms for m in got])
    assert 4.0 <= np.median(dt_ms) <= 6.0  # sender-side spacing: 5 ms
    assert np.mean(dt_ms <= 1) < 0.05  # no bursts


def test_a_caller_that_sends_sends_each_setpoint_once_at_once_and_can_go_offboard(make_link,
                                                                                make_fake):
    link = make_link(caller_sends=True)
    fake = make_fake()
    assert link.wait_for_autopilot(2.0) == (1, 1)
    assert "px4_link.setpoints" not in [t.name for t in threading.enumerate()]
    t0 = time.monotonic()
    for i in range(20):
        assert link.set_attitude_setpoint(LEVEL, 10.0 + i)
        time.sleep(0.01)
    time.sleep(0.2)  # a sender thread would have repeated the last one 40 times by now
    thrust = ThrustModel(link.config.thrust)
    got = [m.thrust for m in setpoints(fake, t0)]
    assert got == pytest.approx([thrust.normalized(10.0 + i) for i in range(20)], abs=F32_TOL)
    assert link.state().setpoints_sent == 20
    with feeding(link):
        link.start_offboard()  # the stream of the calls, long enough for PX4
        assert link.state().armed and link.state().mode == "OFFBOARD"


def test_a_caller_that_sends_restarts_the_stream_after_a_pause(make_link, make_fake):
    link = make_link(caller_sends=True)
    fake = make_fake()
    assert link.wait_for_autopilot(2.0) == (1, 1)
    with feeding(link):
        time.sleep(link.config.offboard_stream_s)
    time.sleep(link.config.setpoint_timeout_s + 0.1)  # the calls stop: so does the stream
    assert link.stream_started_s is None and link.state().stream_started_s is None
    with feeding(link):
        t0 = time.monotonic()
        link.start_offboard()
        requested = [t for t, m in fake.received("COMMAND_LONG") if m.command == 176][0]
    assert requested - t0 > link.config.offboard_stream_s - 0.05  # the new stream, not the old


def test_non_finite_or_unnormalizable_setpoints_are_never_sent(linked):
    link, fake = linked
    model = ThrustModel(link.config.thrust)
    safe_q = np.array([0.96, 0.1, -0.2, 0.15])
    safe_q /= np.linalg.norm(safe_q)
    expected_q = quat_enu_flu_to_ned_frd(safe_q)
    expected_thrust = model.normalized(28.0)
    assert link.set_attitude_setpoint(safe_q, 28.0)
    assert wait_until(lambda: bool(setpoints(fake)), 1.0)
    t_safe = fake.received("SET_ATTITUDE_TARGET")[0][0]
    nan, inf = math.nan, math.inf
    bad = [((nan, 0, 0, 0), 30.0), ((1.0, inf, 0, 0), 30.0), ((0, 0, 0, 0), 30.0),
           ((1e-12, 0, 0, 0), 30.0), (safe_q, nan), (safe_q, inf), (safe_q, -inf)]
    for q, f in bad:
        assert link.set_attitude_setpoint(q, f) is False
        time.sleep(0.02)
    assert link.setpoints_rejected == len(bad)
    time.sleep(0.1)
    got = setpoints(fake, t_safe - 1e-9)
    assert len(got) > 20
    for m in got:
        assert all(math.isfinite(v) for v in (*m.q, m.thrust))
        assert np.allclose(m.q, expected_q, atol=F32_TOL)
        assert m.thrust == pytest.approx(expected_thrust, abs=1e-6)
    assert link.set_attitude_setpoint(LEVEL, 28.0)  # a valid one replaces it again
    t = time.monotonic()
    assert wait_until(lambda: bool(setpoints(fake, t)) and np.allclose(
        setpoints(fake, t)[-1].q, quat_enu_flu_to_ned_frd(np.array(LEVEL)), atol=F32_TOL), 1.0)


def test_a_setpoint_the_controller_stops_refreshing_stops_the_stream(make_link, make_fake):
    link = make_link(setpoint_timeout_s=0.2)
    fake = make_fake()
    link.wait_for_autopilot(2.0)
    assert link.set_attitude_setpoint(LEVEL, 31.4)
    assert wait_until(lambda: link.stream_started_s is not None, 1.0)
    time.sleep(0.35)
    t = time.monotonic()
    time.sleep(0.2)
    assert setpoints(fake, t) == []
    assert link.stream_started_s is None
    with pytest.raises(Px4LinkError, match="no setpoint stream"):
        link.start_offboard()
    assert link.set_attitude_setpoint(LEVEL, 31.4)
    assert wait_until(lambda: len(setpoints(fake, t)) > 5, 1.0)


# --- the offboard hand-shake and commands ------------------------------------------------------

def test_offboard_handshake_streams_first_then_switches_mode_then_arms(linked):
    link, fake = linked
    with feeding(link):
        link.start_offboard()
        state = link.state()
        assert state.mode == "OFFBOARD" and state.armed
        assert (fake.main_mode, fake.armed) == (6, True)
        got = fake.received("COMMAND_LONG")
        assert [(m.command, m.param1, m.param2, m.param3, m.confirmation) for _, m in got] == [
            (176, 1.0, 6.0, 0.0, 0), (400, 1.0, 0.0, 0.0, 0)]
        assert all((m.target_system, m.target_component) == (1, 1) for _, m in got)
        first_setpoint = fake.received("SET_ATTITUDE_TARGET")[0][0]
        assert got[0][0] - first_setpoint > link.config.offboard_stream_s - 0.05
        assert_link_still_up(link, fake)


def test_offboard_is_refused_without_a_setpoint_stream(linked):
    link, fake = linked
    t0 = time.monotonic()
    with pytest.raises(Px4LinkError, match="no setpoint stream"):
        link.start_offboard()
    assert time.monotonic() - t0 < 0.1
    assert commands(fake) == []


@pytest.mark.parametrize("responses, command_name, result_name", [
    ({176: mavlink.MAV_RESULT_DENIED}, "MAV_CMD_DO_SET_MODE", "DENIED"),
    ({400: mavlink.MAV_RESULT_TEMPORARILY_REJECTED}, "MAV_CMD_COMPONENT_ARM_DISARM",
     "TEMPORARILY_REJECTED"),
    ({176: None}, "MAV_CMD_DO_SET_MODE", "NO_ACK"),
], ids=["mode-denied", "arming-rejected", "no-ack"])
def test_offboard_refusals_raise_clearly_and_leave_the_link_running(linked, responses,
                                                                    command_name, result_name):
    link, fake = linked
    fake.responses.update(responses)
    fake.refusal_text = "Arming denied: test reason"
    with feeding(link):
        with pytest.raises(Px4CommandError) as info:
            link.start_offboard()
        err = info.value
        assert (err.command_name, err.result_name) == (command_name, result_name)
        assert command_name in str(err) and result_name in str(err)
        if result_name == "NO_ACK":
            assert isinstance(err, Px4CommandTimeout)
            assert "3 attempts" in str(err)
            assert [m.confirmation for m in commands(fake)] == [0, 1, 2]  # resends, incremented
        else:
            assert "Arming denied: test reason" in str(err)  # PX4's STATUSTEXT, with the ACK
        assert not link.state().armed
        assert_link_still_up(link, fake)


def test_an_acknowledged_mode_the_heartbeat_never_shows_names_the_mode_seen(linked):
    link, fake = linked
    fake.apply_commands = False
    with feeding(link):
        with pytest.raises(Px4LinkError, match="mode OFFBOARD not shown.*mode AUTO.LOITER"):
            link.start_offboard()
        assert_link_still_up(link, fake)


def test_in_progress_keeps_waiting_without_resending(linked):
    link, fake = linked
    in_progress = mavlink.MAV_RESULT_IN_PROGRESS
    fake.responses[400] = [(0.0, in_progress), (0.2, in_progress), (0.4, ACCEPTED)]
    t0 = time.monotonic()
    link.arm()  # 0.4 s > one 0.3 s attempt: IN_PROGRESS extended the wait
    assert time.monotonic() - t0 >= 0.35
    assert link.state().armed
    assert len(commands(fake)) == 1


def test_land_disarm_and_kill_send_what_px4_expects(linked):
    link, fake = linked
    fake.set_mode(6, 0, armed=True)
    link.land()
    assert link.state().mode == "AUTO.LAND"
    link.disarm()
    assert not link.state().armed
    fake.set_mode(6, 0, armed=True)
    t0 = time.monotonic()
    link.kill()
    assert time.monotonic() - t0 < 0.2
    assert wait_until(lambda: not link.state().armed, 1.0)
    got = [(m.command, m.param1, m.param2, m.param3) for m in commands(fake)]
    assert got == [(176, 1.0, 4.0, 6.0), (400, 0.0, 0.0, 0.0), (400, 0.0, 21196.0, 0.0)]


def in_thread(call: Callable[[], None]) -> tuple[threading.Thread, list[Exception]]:
    """``call()`` started in a thread; the list receives the Px4LinkError it raises."""
    errors: list[Exception] = []

    def run() -> None:
        try:
            call()
        except Px4LinkError as err:
            errors.append(err)

    thread = threading.Thread(target=run)
    thread.start()
    return thread, errors


def test_kill_is_not_queued_behind_a_command_waiting_for_its_ack_and_aborts_it(linked):
    link, fake = linked
    fake.set_mode(6, 0, armed=True)
    fake.responses[176] = None  # land() would wait through all its attempts
    thread, errors = in_thread(link.land)
    assert wait_until(lambda: bool(commands(fake)), 1.0)
    t0 = time.monotonic()
    link.kill()
    assert time.monotonic() - t0 < 0.2
    thread.join()
    assert time.monotonic() - t0 < link.config.command_timeout_s  # no attempt waited out
    assert len(errors) == 1 and isinstance(errors[0], Px4Aborted), errors
    assert [m.command for m in commands(fake)] == [176, 400]  # land not resent after the kill
    assert not fake.armed


@pytest.mark.parametrize("stage", ["mode-ack", "mode-heartbeat"])
def test_a_kill_during_the_offboard_handshake_aborts_it_before_the_arm_command(linked, stage):
    link, fake = linked
    if stage == "mode-ack":
        fake.responses[176] = [(0.5, ACCEPTED)]  # the answer comes after the kill
    else:
        fake.apply_commands = False  # accepted, but the HEARTBEAT never shows OFFBOARD
    with feeding(link):
        thread, errors = in_thread(link.start_offboard)
        assert wait_until(lambda: bool(commands(fake)), link.config.offboard_stream_s + 1.0)
        if stage == "mode-heartbeat":
            time.sleep(0.1)  # the ACK is in: the link waits for the HEARTBEAT now
        link.kill()
        t0 = time.monotonic()
        thread.join()
        assert time.monotonic() - t0 < 0.2
        assert len(errors) == 1 and isinstance(errors[0], Px4Aborted), errors
        time.sleep(0.6)  # past the late answer of the mode-ack stage
        got = [(m.command, m.param1, m.param2) for m in commands(fake)]
        assert got == [(176, 1.0, 6.0), (400, 0.0, 21196.0)]  # no arm command
        assert not fake.armed and not link.state().armed


def test_a_kill_before_a_sequence_starts_aborts_it_when_its_count_was_read_before(linked):
    link, fake = linked
    kills = link.kills
    link.kill()
    with pytest.raises(Px4Aborted, match="aborted by a kill"):
        link.arm(kills)
    assert [m.param1 for m in commands(fake)] == [0.0]  # the kill only
    link.arm()  # a new sequence, after the kill: arms
    assert link.state().armed


# --- MOCAP -------------------------------------------------------------------------------------

def test_mocap_is_forwarded_as_vision_odometry_in_ned_frd_and_stops_when_stale(linked):
    link, fake = linked
    rng = np.random.default_rng(3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    p, v, w = np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, 0.03])
    stop = threading.Event()

    def mocap() -> None:  # OptiTrack at 120 Hz
        while not stop.is_set():
            assert link.set_mocap_pose(p, q, time.monotonic(), v_W_B=v, omega_B=w)
            stop.wait(1.0 / 120.0)

    thread = threading.Thread(target=mocap)
    thread.start()
    t0 = time.monotonic()
    time.sleep(1.3)
    stop.set()
    thread.join()
    t_stop = time.monotonic()
    got = fake.received("ODOMETRY", t0 + 0.3)
    rate = len([t for t, _ in got if t <= t0 + 1.3]) / 1.0
    assert 40.0 <= rate <= 55.0
    m = got[-1][1]
    assert m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
    assert (m.frame_id, m.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED,
                                              mavlink.MAV_FRAME_BODY_FRD)
    assert (m.x, m.y, m.z) == pytest.approx((2.0, 1.0, -3.0))  # (y, x, −z)
    R_ned_frd = T_NED_ENU @ rodrigues(q) @ T_FLU_FRD
    assert np.allclose(rodrigues(m.q), R_ned_frd, atol=1e-5)
    v_frd = R_ned_frd.T @ (T_NED_ENU @ v)
    assert (m.vx, m.vy, m.vz) == pytest.approx(tuple(v_frd), abs=1e-6)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((0.01, -0.02, -0.03))
    assert [m.pose_covariance[i] for i in (0, 6, 11)] == pytest.approx([1e-6] * 3)
    assert [m.pose_covariance[i] for i in (15, 18, 20)] == pytest.approx([1e-4] * 3)
    assert m.velocity_covariance[0] == pytest.approx(0.05 ** 2)
    assert m.quality == 100 and m.reset_counter == 0
    stamps = [o.time_usec for _, o in got]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))  # each pose once
    time.sleep(0.5)
    assert fake.received("ODOMETRY", t_stop + 0.05) == []  # nothing re-sent once stale
    assert link.state().mocap_age_s > link.config.mocap_timeout_s
    n = link.state().odometry_sent
    assert link.set_mocap_pose(p, q, time.monotonic() - 0.3) is False  # already stale
    assert link.set_mocap_pose(p, q, time.monotonic() + 1.0) is False  # wrong clock
    assert link.set_mocap_pose((math.nan, 0, 0), q, time.monotonic()) is False
    assert link.set_mocap_pose(p, q, time.monotonic())  # no velocity given: NaN, unknown
    assert wait_until(lambda: link.state().odometry_sent == n + 1, 1.0)
    last = fake.received("ODOMETRY")[-1][1]
    assert math.isnan(last.vx) and math.isnan(last.velocity_covariance[0])
    assert math.isnan(last.rollspeed)
    assert link.state().mocap_rejected == 3


def test_timesync_requests_are_answered_on_the_link_clock(linked):
    link, fake = linked
    fake.send(lambda mav: mav.timesync_send(0, 123456789))
    assert wait_until(lambda: fake.last("TIMESYNC") is not None, 1.0)
    reply = fake.last("TIMESYNC")
    assert reply.ts1 == 123456789 and reply.tc1 > 0


# --- signing -----------------------------------------------------------------------------------

def write_key(path, data: bytes, mode: int = 0o600) -> str:
    path.write_bytes(data)
    os.chmod(path, mode)
    return str(path)


def test_signed_traffic_flows_both_ways(make_link, make_fake, tmp_path):
    key = os.urandom(32)
    link = make_link(signing_key_file=write_key(tmp_path / "key.bin", key))
    fake = make_fake(key=key)
    assert link.wait_for_autopilot(2.0) == (1, 1)
    with feeding(link):
        link.start_offboard()  # commands and ACKs, signed
        assert wait_until(lambda: len(setpoints(fake)) > 10, 1.0)
    assert all(m.get_signed() for m in setpoints(fake))
    assert all(m.get_signed() for _, m in fake.received("HEARTBEAT"))
    assert all(m.get_msgbuf()[0] == MAVLINK2_MAGIC for m in setpoints(fake))
    state = link.state()
    assert state.signing and state.armed and state.signing_rejected == 0


def test_an_unsigned_autopilot_is_ignored(make_link, make_fake, tmp_path):
    link = make_link(signing_key_file=write_key(tmp_path / "key.bin", os.urandom(32)))
    make_fake()  # no key: unsigned HEARTBEATs
    with pytest.raises(Px4LinkError, match="signature"):
        link.wait_for_autopilot(0.5)
    assert link.state().autopilot is None and link.state().signing_rejected > 0


def test_an_unsigned_command_ack_is_ignored(make_link, make_fake, tmp_path):
    key = os.urandom(32)
    link = make_link(signing_key_file=write_key(tmp_path / "key.bin", key))
    fake = make_fake(key=key, sign_acks=False)
    link.wait_for_autopilot(2.0)
    with pytest.raises(Px4CommandTimeout, match="NO_ACK"):
        link.arm()
    assert len(commands(fake)) == 3  # the signed commands arrived; the 3 unsigned ACKs did not
    assert link.state().signing_rejected == 3


def test_a_hex_key_file_is_accepted(tmp_path):
    key = os.urandom(32)
    path = write_key(tmp_path / "key.hex", (key.hex() + "\n").encode())
    assert load_signing_key(path) == key


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620])
def test_a_key_file_open_to_group_or_others_is_refused(make_link, tmp_path, mode):
    path = write_key(tmp_path / "key.bin", os.urandom(32), mode)
    link = make_link(start=False, signing_key_file=path)
    with pytest.raises(Px4LinkError, match=f"{path}.*mode {mode:04o}"):
        link.start()
    assert not link.is_running
    link.stop()  # safe after a failed start


@pytest.mark.parametrize("data", [b"\x01" * 31, b"\x01" * 33, b"ab" * 31, b""])
def test_a_key_of_the_wrong_size_is_refused(make_link, tmp_path, data):
    path = write_key(tmp_path / "key.bin", data)
    with pytest.raises(Px4LinkError, match=f"{path}.*expected 32 raw bytes"):
        make_link(signing_key_file=path)


def test_a_missing_key_file_is_refused(make_link, tmp_path):
    with pytest.raises(Px4LinkError, match="no-such-key"):
        make_link(signing_key_file=str(tmp_path / "no-such-key"))


def test_only_px4s_unsigned_allowlist_passes_unsigned():
    for msg_id in (mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
                   mavlink.MAVLINK_MSG_ID_COLLISION):
        assert accept_unsigned(None, msg_id)
    for msg_id in (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
                   mavlink.MAVLINK_MSG_ID_STATUSTEXT, mavlink.MAVLINK_MSG_ID_TIMESYNC):
        assert not accept_unsigned(None, msg_id)


# --- life cycle --------------------------------------------------------------------------------

def test_context_manager_and_stop_is_idempotent():
    port = free_udp_port()
    with Px4Link(load(Px4LinkConfig, {"url": f"udpin:127.0.0.1:{port}"}, "px4_link")) as link:
        assert link.is_running
    assert not link.is_running
    link.stop()
    with pytest.raises(Px4LinkError, match="already started"):
        link.start()
    with pytest.raises(Px4LinkError, match="not running"):
        link.arm()


def test_a_second_link_on_the_same_udp_port_is_refused(make_link, udp_port) -> None:
    """pymavlink binds udpin with SO_REUSEADDR, which would let a second ground station bind
    the port as well and stream its own setpoints: refused, naming the URL."""
    first = make_link()
    second = make_link(start=False)
    with pytest.raises(Px4OpenError, match="in use by another process"):
        second.start()
    assert first.is_running
