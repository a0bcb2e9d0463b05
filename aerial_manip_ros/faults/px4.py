"""Fault cases: px4 (the link to PX4) and security.mavlink_* (signing, ids, a second station).

Each case runs the ground station's :class:`~aerial_manip_ros.drivers.px4_link.Px4Link` against
the twin's :class:`~aerial_manip_ros.twin.px4_emulator.Px4Emulator` with the MuJoCo plant behind
it in real time (pymavlink on both ends, UDP on 127.0.0.1, a free port), injects one fault
(:meth:`Px4Emulator.inject`, or what an intruder on the radio would do) and checks what the link
reports — the reaction of the UAV controller node to it is the node's own case. "Lost": a
non-finite setpoint that reached the autopilot (the emulator counts every one it receives).

The flying cases take off with the core's position controller through the link, as the UAV
controller node does (:class:`CoreFlight`), and are slow. The harness (:func:`px4_rig`,
:class:`Streamer`, :class:`CoreFlight`) is also what ``test/twin/test_px4_integration.py`` flies
with.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.loops import euler_of, setpoint_quat
from ..core.params import load
from ..core.rotations import quat_to_R
from ..core.thrust_model import ThrustModel
from ..core.trajectory import quintic
from ..core.uav_control import UavControlConfig, UavPositionController
from ..drivers.mavlink_util import mavlink, mavutil, signing_timestamp_now
from ..drivers.px4_link import Px4CommandError, Px4Link, Px4LinkConfig, Px4LinkError
from ..nodes.graph import free_udp_port
from ..twin.plant import TwinPlant
from ..twin.px4_emulator import Px4Emulator, Px4EmulatorConfig
from ..twin.realtime import RealtimeTwin, hold_joints
from .base import CaseContext, FaultCase, Outcome, expect

ETA0 = np.array([0.0, 0.5, 1.0])
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
Z_ON_GROUND_M = 0.365  # height of the body origin with the vehicle on its feet


# --- harness ----------------------------------------------------------------------------------

class UdpTap:
    """A wire between the emulator (udpout to ``port``) and the link (udpin on ``link_port``)
    that forwards both ways and records what the link sends: what an eavesdropper on the radio
    gets, to replay it (:meth:`replay`)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.link_port = free_udp_port()
        self.recorded: list[bytes] = []  # datagrams of the link, in order
        self._emulator: tuple[str, int] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="udp_tap")
        self._thread.start()

    def _run(self) -> None:
        link = ("127.0.0.1", self.link_port)
        while not self._stop.is_set():
            if not select.select([self.sock], [], [], 0.05)[0]:
                continue
            try:
                data, sender = self.sock.recvfrom(65535)
            except OSError:  # the link's port not open yet: ICMP unreachable
                continue
            with contextlib.suppress(OSError):
                if sender == link:
                    with self._lock:
                        self.recorded.append(data)
                        emulator = self._emulator
                    if emulator is not None:
                        self.sock.sendto(data, emulator)
                else:
                    with self._lock:
                        self._emulator = sender
                    self.sock.sendto(data, link)

    def poke(self) -> None:
        """Send the link a datagram that is no MAVLink frame: its udpin learns where to send,
        and nothing it could take a timestamp from arrives."""
        self.sock.sendto(b"\x00", ("127.0.0.1", self.link_port))

    def replay(self, datagrams: list[bytes]) -> None:
        """Send recorded datagrams to the emulator again, as they were."""
        with self._lock:
            emulator = self._emulator
        for data in datagrams:
            self.sock.sendto(data, emulator)
            time.sleep(0.002)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


@dataclass
class Px4Rig:
    plant: TwinPlant
    twin: RealtimeTwin
    emulator: Px4Emulator
    link: Px4Link
    port: int  # the link's udpin port
    tap: UdpTap | None = None


@contextlib.contextmanager
def px4_rig(*, link: dict | None = None, emulator: dict | None = None,
            on_link_change: Callable[[bool, str], None] | None = None,
            logger: logging.Logger | None = None, port: int | None = None,
            tap: bool = False) -> Iterator[Px4Rig]:
    """Twin (on the ground, arm held), PX4 emulator and link (``link``/``emulator``: their
    config keys), started, the autopilot discovered; all stopped on exit, also on an error.
    ``tap``: a :class:`UdpTap` between them."""
    wire = UdpTap() if tap else None
    port = wire.link_port if wire is not None else port or free_udp_port()
    plant = TwinPlant()
    plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
    twin = RealtimeTwin(plant)
    hold_joints(twin, ETA0, kp=8.0, kd=0.4)
    emu_port = wire.port if wire is not None else port
    emu = Px4Emulator(load(Px4EmulatorConfig, {"url": f"udpout:127.0.0.1:{emu_port}",
                                               **(emulator or {})}, "px4"), twin)
    lnk = Px4Link(load(Px4LinkConfig, {"url": f"udpin:127.0.0.1:{port}", **(link or {})},
                       "px4_link"), on_link_change=on_link_change, logger=logger)
    twin.start()
    try:
        lnk.start()
        emu.start()
        lnk.wait_for_autopilot(5.0)
        yield Px4Rig(plant, twin, emu, lnk, port, wire)
    finally:
        try:
            lnk.stop()
        finally:
            try:
                emu.stop()
            finally:
                twin.stop()
                if wire is not None:
                    wire.close()


def wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.01
             ) -> float | None:
    """The time.monotonic() at which ``predicate()`` held, or None after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return time.monotonic()
        if time.monotonic() >= deadline:
            return None
        time.sleep(poll_s)


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Seconds until ``predicate()`` held; AssertionError naming ``what`` after ``timeout_s``."""
    t0 = time.monotonic()
    if wait_for(predicate, timeout_s) is None:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
    return time.monotonic() - t0


class Streamer:
    """Feeds the link ``setpoint() -> (quat_W_B_wxyz, thrust_N)`` at 200 Hz from its own thread,
    as the controller node's loop does; as a context, waits for the stream to run."""

    def __init__(self, link: Px4Link, setpoint: Callable[[], tuple[np.ndarray, float]]) -> None:
        self.link, self.setpoint = link, setpoint
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="streamer")

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.link.set_attitude_setpoint(*self.setpoint())
            next_t += 0.005
            time.sleep(max(0.0, next_t - time.monotonic()))

    def __enter__(self) -> Streamer:
        self._thread.start()
        wait_until(lambda: self.link.stream_started_s is not None, 2.0, "the setpoint stream")
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def idle() -> tuple[np.ndarray, float]:
    """Level, 5 N: a stream that keeps the vehicle on the ground."""
    return LEVEL, 5.0


def climb_and_hold(z_m: float = 1.0, climb_s: float = 3.0
                   ) -> Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """A mission p(t), v(t), a(t) (ENU, m): up from the ground to ``z_m`` along a quintic in
    ``climb_s``, then hold."""
    def mission(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = quintic(t / climb_s)
        h = z_m - Z_ON_GROUND_M
        return (np.array([0.0, 0.0, Z_ON_GROUND_M + h * s]), np.array([0.0, 0.0, h * ds / climb_s]),
                np.array([0.0, 0.0, h * dds / climb_s ** 2]))
    return mission


class CoreFlight:
    """The core's position controller (the paper's Section V gains, the rig's) flying
    ``mission(t)`` through the link from the twin's true state sampled at the MOCAP rate
    (120 Hz), as the UAV controller node does; ``setpoint`` is a :class:`Streamer`'s source.
    Before :meth:`start_mission` it holds the mission's start; ``override`` (quat, thrust_N),
    when set, is sent instead (a controller gone wrong). ``errors``: (t, p − p_d) per call."""

    def __init__(self, twin: RealtimeTwin,
                 mission: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        self.twin, self.mission = twin, mission
        self.controller = UavPositionController(
            UavControlConfig(gamma_m=0.1, gamma_Fq=(0.01, 0.01, 0.0)), 9.81)
        self.override: tuple[np.ndarray, float] | None = None
        self.errors: list[tuple[float, np.ndarray]] = []
        self._t0: float | None = None
        self._sample_t = -math.inf
        self._sample = None

    def start_mission(self) -> None:
        self._t0 = time.monotonic()

    def setpoint(self) -> tuple[np.ndarray, float]:
        now = time.monotonic()
        if now - self._sample_t >= 1.0 / 120.0:
            self._sample_t, self._sample = now, self.twin.snapshot()
        s = self._sample
        t = 0.0 if self._t0 is None else now - self._t0
        p_d, v_d, a_d = self.mission(t)
        euler = euler_of(s)
        cmd = self.controller.step(0.005, s.p_W_B, s.v_W_B, euler, p_d, v_d, a_d, 0.0)
        if self._t0 is not None:
            self.errors.append((t, s.p_W_B - p_d))
        if self.override is not None:
            return self.override
        return setpoint_quat(cmd), cmd.thrust_N


@contextlib.contextmanager
def airborne(rig: Px4Rig, z_m: float = 1.0) -> Iterator[CoreFlight]:
    """Take off to ``z_m`` in OFFBOARD with :class:`CoreFlight` and hold there (the stream runs
    until the block ends); raises AssertionError if the vehicle does not get there."""
    flight = CoreFlight(rig.twin, climb_and_hold(z_m))
    with Streamer(rig.link, flight.setpoint):
        rig.link.start_offboard()
        flight.start_mission()
        wait_until(lambda: (s := rig.twin.snapshot()).p_W_B[2] > z_m - 0.1
                   and float(np.linalg.norm(s.v_W_B)) < 0.3, 10.0, f"a hover at {z_m} m")
        yield flight


def tilt_deg(quat_W_B_wxyz: np.ndarray) -> float:
    """Angle between the body z axis and the vertical, degrees."""
    return math.degrees(math.acos(min(1.0, max(-1.0, quat_to_R(quat_W_B_wxyz)[2, 2]))))


def lost(rig: Px4Rig) -> list[str]:
    """What was lost: non-finite setpoints that reached the autopilot."""
    n = rig.emulator.status().non_finite_setpoints
    return [f"{n} non-finite setpoints reached the autopilot"] if n else []


class LogLines(logging.Handler):
    """A logger for the link that keeps its messages (to count the lines a text made)."""

    def __init__(self, name: str) -> None:
        super().__init__(logging.DEBUG)
        self.lines: list[str] = []
        self.logger = logging.getLogger(f"aerial_manip_ros.faults.{name}")
        self.logger.setLevel(logging.DEBUG)
        self.logger.propagate = False
        self.logger.addHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())

    def close(self) -> None:
        self.logger.removeHandler(self)
        super().close()


def write_key(path: Path, key: bytes, mode: int = 0o600) -> str:
    path.write_bytes(key)
    os.chmod(path, mode)
    return str(path)


# --- px4 cases --------------------------------------------------------------------------------

LINK_TIMEOUT_S = 1.5  # Px4LinkConfig's lowest, to keep the case short
DOWNLINK_LOSS_S = 2.0


def _heartbeat_loss(ctx: CaseContext) -> Outcome:
    events: list[tuple[float, bool]] = []
    with px4_rig(link={"link_timeout_s": LINK_TIMEOUT_S},
                 on_link_change=lambda alive, _: events.append((time.monotonic(), alive))) as r, \
            Streamer(r.link, idle):
        received0 = r.emulator.status().setpoints_received
        t0 = time.monotonic()
        last_heartbeat = t0 - r.link.state().heartbeat_age_s
        r.emulator.inject("heartbeat_loss", str(DOWNLINK_LOSS_S))
        lost_at = wait_for(lambda: not r.link.flight_mode()[2], DOWNLINK_LOSS_S + 1.0)
        received_mid = r.emulator.status().setpoints_received
        back_at = wait_for(lambda: r.link.flight_mode()[2], DOWNLINK_LOSS_S + 2.0)
        # the callback runs after the state it reports has changed: give it its moment
        wait_for(lambda: [a for _, a in events][-2:] == [False, True], 1.0)
        during = received_mid - received0
        detect = math.inf if lost_at is None else lost_at - last_heartbeat
        regain = math.inf if back_at is None else back_at - (t0 + DOWNLINK_LOSS_S)
        return expect(
            f"link lost {detect:.2f} s after the last HEARTBEAT, back {regain:.2f} s after the "
            f"downlink; PX4 got {during} setpoints meanwhile",
            [(lost_at is not None and detect <= LINK_TIMEOUT_S + 0.25,
              f"link_alive False within link_timeout_s ({LINK_TIMEOUT_S} s)"),
             (back_at is not None and regain <= 1.0, "link_alive True again ≤ 1 s after"),
             (during > 100, "setpoints still reaching PX4 during the loss"),
             ([a for _, a in events][-2:] == [False, True], "on_link_change: lost, then back")],
            lost=lost(r), detect_s=detect, regain_s=regain, setpoints_during_loss=during)


OFFBOARD_REASON = "No offboard signal"


def _offboard_refused(ctx: CaseContext) -> Outcome:
    with px4_rig() as r, Streamer(r.link, idle):
        r.emulator.inject("refuse_offboard", OFFBOARD_REASON)
        error = ""
        try:
            r.link.start_offboard()
        except Px4CommandError as err:
            error = str(err)
        sent = r.link.setpoints_sent
        refused = r.emulator.status()
        streaming = wait_for(lambda: r.link.setpoints_sent > sent + 40, 1.0) is not None
        r.link.start_offboard()  # asked again: the refusal was for one request
        state = r.link.state()
        return expect(
            f"start_offboard raised: {error or 'nothing'}; the stream went on; the next "
            f"request engaged {state.mode}",
            [("currently not available" in error and OFFBOARD_REASON in error,
              "PX4's texts in the error"),
             (not refused.armed and refused.mode == "AUTO.LOITER", "PX4 not armed, mode kept"),
             (streaming and state.link_alive, "link alive and streaming"),
             (state.mode == "OFFBOARD" and state.armed, "engaged when asked again")],
            lost=lost(r), error=error)


def _rc_mode_switch(ctx: CaseContext) -> Outcome:
    with px4_rig() as r, airborne(r) as flight:
        changes0 = r.link.mode_changes
        p0 = r.twin.snapshot().p_W_B.copy()
        t0 = time.monotonic()
        r.emulator.inject("rc_mode", "POSCTL")
        seen = wait_for(lambda: r.link.flight_mode()[1] == "POSCTL", 3.0)
        armed, mode, alive = r.link.flight_mode()
        # a controller that did not notice, gone wrong: 20° of roll and a third of the weight
        roll = math.radians(20.0)
        flight.override = (np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]), 10.0)
        ignored0 = r.emulator.status().setpoints_ignored
        drift, tilt = 0.0, 0.0
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            s = r.twin.snapshot()
            drift = max(drift, float(np.linalg.norm(s.p_W_B - p0)))
            tilt = max(tilt, tilt_deg(s.quat_W_B_wxyz))
            time.sleep(0.01)
        status = r.emulator.status()
        delay = math.inf if seen is None else seen - t0
        ignored = status.setpoints_ignored - ignored0
        return expect(
            f"link reported {mode} {delay:.2f} s after the switch (mode_changes "
            f"+{r.link.mode_changes - changes0}); PX4 ignored {ignored} setpoints and held "
            f"(drift {drift:.2f} m, tilt ≤ {tilt:.1f}°)",
            [(delay <= 1.5, "flight_mode shows POSCTL within 1.5 s"),
             (armed and alive, "armed, link alive"),
             (r.link.mode_changes > changes0, "mode_changes counted it"),
             (ignored > 200 and status.mode == "POSCTL", "PX4 ignores the setpoints"),
             (drift < 0.3 and tilt < 8.0, "the vehicle holds its position")],
            lost=lost(r), delay_s=delay, drift_m=drift, tilt_deg=tilt)


def _failsafe_land(ctx: CaseContext) -> Outcome:
    with px4_rig() as r, airborne(r):
        t0 = time.monotonic()
        r.emulator.inject("failsafe", "land")
        seen = wait_for(lambda: r.link.flight_mode()[1] == "AUTO.LAND", 3.0)
        told = wait_for(lambda: any(t.text.startswith("Failsafe activated")
                                    for t in r.link.state().statustexts), 2.0)
        disarmed = wait_for(lambda: not r.link.flight_mode()[0], 10.0)
        status = r.emulator.status()
        delay = math.inf if seen is None else seen - t0
        return expect(
            f"link reported AUTO.LAND {delay:.2f} s after PX4's failsafe, STATUSTEXT "
            f"{'received' if told else 'missing'}; landed and disarmed "
            f"{'%.1f s' % (disarmed - t0) if disarmed else 'never'}",
            [(delay <= 1.5, "flight_mode shows AUTO.LAND within 1.5 s"),
             (told is not None, "'Failsafe activated' among the link's STATUSTEXTs"),
             (disarmed is not None and status.landed, "landed and disarmed (link sees it)"),
             (status.setpoints_ignored > 0, "PX4 ignored the stream")],
            lost=lost(r), delay_s=delay)


def _battery_low(ctx: CaseContext) -> Outcome:
    with px4_rig() as r:
        known = wait_for(lambda: r.link.state().battery.remaining_pct is not None, 2.0)
        before = r.link.state().battery_low
        r.emulator.inject("battery_low")
        low = wait_for(lambda: r.link.state().battery_low
                       and (r.link.state().battery.remaining_pct or 100) <= 20, 2.0)
        state = r.link.state()
        texts = [t for t in state.statustexts if "battery" in t.text.lower()]
        return expect(
            f"battery_low {state.battery_low} at {state.battery.remaining_pct} %, text "
            f"{[t.text for t in texts]}",
            [(known is not None and not before, "battery known and not low before"),
             (low is not None, "battery_low True with remaining ≤ 20 %"),
             ([t.text for t in texts] == ["Low battery level! Return advised"]
              and texts[0].complete, "PX4's warning, one whole text")],
            lost=lost(r))


MULTIPART_TEXT = "Preflight Fail: resolve the reported failures first"  # 51 bytes: "…firs" + "t"


def _statustext_multipart(ctx: CaseContext) -> Outcome:
    log = LogLines("px4_multipart")
    try:
        with px4_rig(logger=log.logger) as r:
            r.emulator.inject("long_text", MULTIPART_TEXT)
            got = wait_for(lambda: any(t.text == MULTIPART_TEXT
                                       for t in r.link.state().statustexts), 2.0)
            time.sleep(r.link.config.statustext_chunk_timeout_s + 0.1)  # no late fragment
            texts = [t for t in r.link.state().statustexts if "Preflight" in t.text
                     or t.text == "t"]
            lines = [line for line in log.lines if "Preflight" in line or line == "PX4: t"]
            return expect(
                f"{len(texts)} StatusText {[t.text for t in texts]}, {len(lines)} log line",
                [(got is not None and len(texts) == 1 and texts[0].complete,
                  "one whole StatusText"),
                 (lines == [f"PX4: {MULTIPART_TEXT}"], "one log line")],
                lost=lost(r))
    finally:
        log.close()


def _non_finite_setpoint(ctx: CaseContext) -> Outcome:
    calls = {"n": 0}

    def sometimes_nan() -> tuple[np.ndarray, float]:
        calls["n"] += 1
        if calls["n"] % 3 == 0:
            return np.array([math.nan, 0.0, 0.0, 0.0]), math.nan
        return LEVEL, 6.0

    with px4_rig() as r, Streamer(r.link, sometimes_nan):
        wait_for(lambda: r.emulator.status().setpoints_received > 150, 3.0)
        status = r.emulator.status()
        last = status.last_setpoint
        finite = last is not None and all(math.isfinite(v) for v in (*last.q_ned_frd,
                                                                     last.thrust))
        return expect(
            f"link refused {r.link.setpoints_rejected} NaN setpoints; PX4 received "
            f"{status.setpoints_received}, {status.non_finite_setpoints} non-finite",
            [(r.link.setpoints_rejected > 20, "the NaNs refused by the link"),
             (finite and status.setpoints_received > 150, "the last good setpoint streamed")],
            lost=lost(r))


# --- security cases ---------------------------------------------------------------------------

def _foreign_autopilot(ctx: CaseContext) -> Outcome:
    log = LogLines("px4_foreign")
    try:
        with px4_rig(logger=log.logger) as r:
            wait_for(lambda: r.link.state().battery.remaining_pct is not None, 2.0)
            other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{r.port}", source_system=2,
                                               source_component=1)
            try:
                other.port.bind(("127.0.0.1", 0))
                armed_offboard = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                  | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                for _ in range(10):  # 1 s at 10 Hz: another vehicle, armed in OFFBOARD, failing
                    other.mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR,
                                             mavlink.MAV_AUTOPILOT_PX4, armed_offboard, 6 << 16,
                                             mavlink.MAV_STATE_CRITICAL)
                    other.mav.statustext_send(mavlink.MAV_SEVERITY_CRITICAL,
                                              b"Critical battery level, land now")
                    other.mav.sys_status_send(0, 0, 0, 0, 14000, 3000, 3, 0, 0, 0, 0, 0, 0)
                    other.mav.command_ack_send(400, 0, 0, 0, 255, 190)
                    time.sleep(0.1)
            finally:
                other.close()
            time.sleep(0.2)
            state = r.link.state()
            warned = [line for line in log.lines if "system 2 component 1" in line]
            return expect(
                f"ignored {state.foreign_messages} messages of system 2; mode {state.mode}, "
                f"armed {state.armed}, battery_low {state.battery_low}; "
                f"{len(warned)} warning naming it",
                [(state.foreign_messages >= 40, "every message of system 2 counted"),
                 (state.mode == "AUTO.LOITER" and not state.armed, "mode and arming kept"),
                 (not state.battery_low and not any("Critical" in t.text
                                                    for t in state.statustexts),
                  "its battery and texts ignored"),
                 (len(warned) == 1, "one throttled warning naming system 2 component 1")],
                lost=lost(r), foreign=state.foreign_messages)
    finally:
        log.close()


def _key_permissions(ctx: CaseContext) -> Outcome:
    key = os.urandom(32)
    private = write_key(ctx.workdir / "private.key", key)
    loose = write_key(ctx.workdir / "loose.key", key, 0o644)
    writable = write_key(ctx.workdir / "writable.key", key, 0o620)
    link_path = ctx.workdir / "link.key"
    if link_path.is_symlink() or link_path.exists():
        link_path.unlink()
    link_path.symlink_to(private)
    refused: dict[str, str] = {}
    for path in (loose, writable, str(link_path)):
        link = Px4Link(load(Px4LinkConfig, {"url": f"udpin:127.0.0.1:{free_udp_port()}",
                                            "signing_key_file": path}, "px4_link"))
        try:
            link.start()
            refused[path] = ""
        except Px4LinkError as err:
            refused[path] = str(err)
        finally:
            link.stop()
    with Px4Link(load(Px4LinkConfig, {"url": f"udpin:127.0.0.1:{free_udp_port()}",
                                      "signing_key_file": private}, "px4_link")) as ok:
        accepted = ok.state().signing
    named = [path for path, err in refused.items() if err and path in err]
    why = [f"{os.path.basename(path)}: {m.group(0) if m else err or 'accepted'}"
           for path, err in refused.items()
           for m in [re.search(r"has mode \d+|is a symbolic link", err)]]
    return expect(
        f"refused {len(named)} of 3 loose key files naming them ({'; '.join(why)}); the 0600 "
        f"one used",
        [(len(named) == 3, "0644, 0620 and a symlink refused, the file named"),
         (accepted, "a private key file accepted")])


def _signing_timestamp(ctx: CaseContext) -> Outcome:
    """Run 1 starts from a stored timestamp 1 h ahead of the clock (a previous run's). Runs 2
    and 3 start while PX4's downlink is silent (the tap tells the link where to send with a
    datagram that is no frame), so that their first frames carry the timestamp they chose, not
    one pulled up by PX4's (a receiver adopts a newer accepted timestamp): run 2 from the file,
    run 3 (file deleted) from the clock, 1 h behind what PX4 saw."""
    key = os.urandom(32)
    link_key = write_key(ctx.workdir / "gcs.key", key)
    stamp_file = Path(link_key + ".timestamp")
    emu_key = write_key(ctx.workdir / "px4.key", key)
    ahead = signing_timestamp_now() + 3600 * 100_000
    stamp_file.write_text(f"{ahead}\n")
    os.chmod(stamp_file, 0o600)
    link_options = {"signing_key_file": link_key, "heartbeat_rate_hz": 5.0}
    with px4_rig(link=link_options, emulator={"signing_key_file": emu_key, "heartbeat_hz": 5.0},
                 tap=True) as r:
        stream = (r.link.config.signing_link_id, 255, 190)
        r.link.stop()
        runs = [{"stored": int(stamp_file.read_text()),
                 "seen": r.emulator.status().signing_streams.get(stream, 0)}]
        for run in (2, 3):
            if run == 3:
                stamp_file.unlink()
            link = Px4Link(load(Px4LinkConfig, {"url": f"udpin:127.0.0.1:{r.port}",
                                                **link_options}, "px4_link"))
            r.emulator.inject("heartbeat_loss", "1.0")
            before = r.emulator.status()
            try:
                link.start()
                r.tap.poke()
                time.sleep(0.7)  # HEARTBEATs go out before the link has heard PX4
                silent = r.emulator.status()
                link.wait_for_autopilot(3.0)
                time.sleep(0.5)
            finally:
                link.stop()
            after = r.emulator.status()
            runs.append({"stored": int(stamp_file.read_text()),
                         "seen": after.signing_streams.get(stream, 0),
                         "accepted_silent": silent.gcs_heartbeats - before.gcs_heartbeats,
                         "replayed_silent": silent.rejected_replayed - before.rejected_replayed,
                         "accepted_later": after.gcs_heartbeats - silent.gcs_heartbeats})
        mode = stamp_file.stat().st_mode & 0o777
        first, second, third = runs
        return expect(
            f"run 1 signed above the stored {ahead}; run 2 above run 1's {first['stored']}, "
            f"accepted; run 3 without the file: {third['replayed_silent']} frames refused as "
            f"replays until PX4's timestamps pulled it up",
            [(ahead < first["seen"] < first["stored"], "run 1 started above the stored value"),
             (second["accepted_silent"] >= 1 and second["replayed_silent"] == 0
              and first["stored"] < second["seen"] < second["stored"],
              "run 2 strictly above run 1, accepted by PX4"),
             (third["accepted_silent"] == 0 and third["replayed_silent"] >= 1,
              "without the file PX4 refuses the stream as replays"),
             (mode == 0o600, "timestamp file mode 0600")],
            lost=lost(r), runs=runs)


def _second_gcs(ctx: CaseContext) -> Outcome:
    key = os.urandom(32)
    options = {"signing_key_file": write_key(ctx.workdir / "px4.key", key)}
    with px4_rig(link=options, emulator=options) as r, Streamer(r.link, idle):
        host, port = r.emulator.local_address
        intruders = []
        for system, wrong_key in ((254, None), (253, os.urandom(32))):
            conn = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=system,
                                              source_component=190)
            conn.port.bind(("127.0.0.1", 0))
            if wrong_key is not None:
                conn.setup_signing(wrong_key, sign_outgoing=True, link_id=1)
            intruders.append(conn)
        try:
            for i in range(100):  # 0.5 s: full thrust, then OFFBOARD and arm
                for conn in intruders:
                    conn.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 1.0)
                    if i % 25 == 0:
                        conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
                        conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                time.sleep(0.005)
        finally:
            for conn in intruders:
                conn.close()
        time.sleep(0.1)
        status = r.emulator.status()
        ours = ThrustModel(r.link.config.thrust).normalized(idle()[1])
        return expect(
            f"PX4 refused {status.rejected_sources.get(254, 0)} unsigned and "
            f"{status.rejected_sources.get(253, 0)} wrongly signed frames; setpoints taken "
            f"from systems {sorted(status.setpoint_sources)}; armed {status.armed}",
            [(status.rejected_sources.get(254, 0) >= 100
              and status.rejected_sources.get(253, 0) >= 100, "both intruders refused"),
             (sorted(status.setpoint_sources) == [255], "setpoints only from our station"),
             (not status.armed and status.mode == "AUTO.LOITER", "not armed, mode kept"),
             (abs(status.last_setpoint.thrust - ours) < 1e-6, "our setpoint in force")],
            lost=lost(r), rejected=status.rejected_sources)


def _replay(ctx: CaseContext) -> Outcome:
    key = os.urandom(32)
    options = {"signing_key_file": write_key(ctx.workdir / "px4.key", key)}
    with px4_rig(link=options, emulator=options, tap=True) as r:
        with Streamer(r.link, idle):
            wait_for(lambda: r.emulator.status().setpoints_received > 100, 2.0)
        r.link.stop()  # what it sent was recorded on the way
        time.sleep(0.1)
        before = r.emulator.status()
        recorded = list(r.tap.recorded)
        sent = recorded[-200:]
        r.tap.replay(sent)
        wait_for(lambda: r.emulator.status().rejected_replayed - before.rejected_replayed
                 >= len(sent), 2.0)
        time.sleep(0.1)
        after = r.emulator.status()
        replayed = after.rejected_replayed - before.rejected_replayed
        taken = after.setpoints_received - before.setpoints_received
        return expect(
            f"{replayed} of {len(sent)} replayed frames refused, {taken} taken",
            [(replayed == len(sent) and replayed > 100,
              "every replayed frame refused"),
             (taken == 0 and after.gcs_heartbeats == before.gcs_heartbeats, "none acted upon")],
            lost=lost(r), replayed=replayed)


CASES: tuple[FaultCase, ...] = (
    FaultCase("px4.heartbeat_loss", f"downlink dead for {DOWNLINK_LOSS_S:g} s (no HEARTBEAT), "
              "then back", "link_alive False within link_timeout_s, True again when HEARTBEATs "
              "return; setpoints keep flowing up", _heartbeat_loss),
    FaultCase("px4.offboard_refused", "PX4 refuses OFFBOARD (its reason in STATUSTEXTs)",
              "start_offboard raises with PX4's reason; link and stream go on; engaged when "
              "asked again", _offboard_refused),
    FaultCase("px4.rc_mode_switch", "pilot's RC switch to POSCTL mid-flight",
              "flight_mode reports POSCTL ≤ 1.5 s, mode_changes counts it; PX4 ignores the "
              "setpoints and holds", _rc_mode_switch, slow=True),
    FaultCase("px4.failsafe_land", "PX4's own failsafe (land) mid-flight",
              "flight_mode reports AUTO.LAND ≤ 1.5 s with 'Failsafe activated'; PX4 lands and "
              "disarms", _failsafe_land, slow=True),
    FaultCase("px4.battery_low", "battery drops to 15 %, PX4 warns",
              "battery_low True; PX4's warning as one StatusText", _battery_low),
    FaultCase("px4.statustext_multipart", "a 51-byte STATUSTEXT in two chunks (…'firs' + 't')",
              "one StatusText, one log line", _statustext_multipart),
    FaultCase("px4.non_finite_setpoint", "the controller gives NaN attitude/thrust",
              "refused by the link; PX4 keeps getting the last finite one",
              _non_finite_setpoint),
    FaultCase("security.mavlink_foreign_autopilot", "another autopilot (system 2) on the link, "
              "armed in OFFBOARD, low battery", "ignored and counted, one warning naming it",
              _foreign_autopilot),
    FaultCase("security.mavlink_key_permissions", "signing key file 0644, 0620, a symlink",
              "link refuses to start, naming the file", _key_permissions),
    FaultCase("security.mavlink_signing_timestamp", "three runs: stored timestamp 1 h ahead, "
              "then reused, then deleted", "each run signs above the stored timestamp; without "
              "it PX4 refuses the frames as replays", _signing_timestamp),
    FaultCase("security.mavlink_second_gcs", "a second ground station (unsigned; wrong key) "
              "streams full thrust, asks OFFBOARD and arming", "PX4 refuses all its frames; "
              "our stream stays in force", _second_gcs),
    FaultCase("security.mavlink_replay", "our recorded signed frames replayed to PX4",
              "every replay refused", _replay),
)
