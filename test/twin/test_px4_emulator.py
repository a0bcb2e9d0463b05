"""The PX4 emulator against a raw pymavlink ground station, in real time on 127.0.0.1.

The ground station here cheats on purpose: it reads the twin's true state for an altitude hold
and knows the true thrust curve, so that the tests exercise the emulator and nothing else.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.px4_control import Px4AttitudeController, Px4AttitudeGains
from aerial_manip_ros.core.rotations import quat_to_R
from aerial_manip_ros.core.thrust_model import ThrustModel, ThrustModelConfig
from aerial_manip_ros.drivers.mavlink_util import mavlink as mav
from aerial_manip_ros.drivers.mavlink_util import mavutil, px4_mode_encode, px4_mode_name
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.px4_emulator import FORCE_DISARM_MAGIC, Px4Emulator, Px4EmulatorConfig
from aerial_manip_ros.twin.realtime import RealtimeTwin, hold_joints

# Real time on a shared 2-core machine: a reply can miss its window when the host stalls (up to
# ~150 ms seen here); such a test is retried, never loosened.
pytestmark = [pytest.mark.twin, pytest.mark.flaky(reruns=2)]

G = 9.81
ETA_FOLDED = np.array([0.0, 0.5, 1.0])
LEVEL_NORTH = (1.0, 0.0, 0.0, 0.0)  # FRD in NED: level, nose north
OFFBOARD, AUTO = 6, 4
LOITER, LAND = 3, 6


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def roll_quat(roll_rad: float) -> tuple[float, float, float, float]:
    """FRD in NED rolled by ``roll_rad`` about the body x axis, nose north."""
    return (math.cos(roll_rad / 2), math.sin(roll_rad / 2), 0.0, 0.0)


class Gcs:
    """A bare pymavlink ground station on udpin (system 255, component 190); a reader thread
    drains the socket all the time, as a real one does, into a queue the test reads in order."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=1)
        self._lock = threading.Lock()  # the pymavlink codec
        self._inbox: deque = deque()
        self._arrived = threading.Condition()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.conn.fd], [], [], 0.05)[0]:
                continue
            with self._lock:
                msg = self.conn.recv_msg()
            if msg is not None and msg.get_type() != "BAD_DATA":
                with self._arrived:
                    self._inbox.append(msg)
                    self._arrived.notify_all()

    def close(self) -> None:
        self._stop.set()
        self._reader.join()
        self.conn.close()

    def send(self, name: str, *args) -> None:
        with self._lock:
            getattr(self.conn.mav, name)(*args)

    def recv(self, kind, timeout_s: float, condition: Callable = lambda m: True):
        """The next message of type ``kind`` (a name or a list) meeting ``condition``; the
        messages before it are consumed."""
        kinds = {kind} if isinstance(kind, str) else set(kind)
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while True:
                while self._inbox:
                    msg = self._inbox.popleft()
                    if msg.get_type() in kinds and condition(msg):
                        return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._arrived.wait(remaining)

    def heartbeat(self, condition: Callable = lambda m: True, timeout_s: float = 3.0):
        return self.recv("HEARTBEAT", timeout_s, condition)

    def command(self, command: int, *params: float, timeout_s: float = 1.0):
        """(COMMAND_ACK or None, STATUSTEXTs received before it)."""
        with self._arrived:
            self._inbox.clear()
        p = [*params, *[0.0] * (7 - len(params))]
        self.send("command_long_send", 1, 1, command, 0, *p)
        texts = []
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self.recv(["COMMAND_ACK", "STATUSTEXT"], remaining)
            if msg is None:
                break
            if msg.get_type() == "STATUSTEXT":
                texts.append(msg.text)
            elif msg.command == command:
                return msg, texts
        return None, texts

    def set_mode(self, main: int, sub: int = 0):
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            main, sub)

    def arm(self, arm: bool = True, magic: float = 0.0):
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, magic)

    def setpoint(self, q_ned_frd, thrust: float) -> None:
        self.send("set_attitude_target_send", 0, 1, 1, 7, list(q_ned_frd), 0.0, 0.0, 0.0, thrust)


class Streamer:
    """Streams SET_ATTITUDE_TARGET at ``rate_hz`` from ``setpoint() -> (q_ned_frd, thrust)``."""

    def __init__(self, gcs: Gcs, rate_hz: float, setpoint: Callable) -> None:
        self._gcs, self._period, self._setpoint = gcs, 1.0 / rate_hz, setpoint
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            self._gcs.setpoint(*self._setpoint())
            due += self._period
            self._stop.wait(max(0.0, due - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def altitude_hold(r, z_ref_m: float, attitude: dict) -> Callable:
    """Setpoints with attitude ``attitude["q"]`` and the thrust of a PD on the true height."""
    mass = r.plant.total_mass_kg()
    model = r.config.true_thrust_model()

    def setpoint():
        s = r.twin.snapshot()
        a = min(max(4.0 * (z_ref_m - s.p_W_B[2]) - 4.0 * s.v_W_B[2], -3.0), 3.0)
        q = attitude["q"]
        tilt_cos = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)
        return q, model.normalized(mass * (G + a) / tilt_cos)

    return setpoint


@contextmanager
def rig(*, gcs_key: bytes | None = None, **config) -> Iterator[SimpleNamespace]:
    """Plant on the floor nose north, real-time twin with the arm held, emulator, ground station."""
    port = free_udp_port()
    plant = TwinPlant()
    plant.place(np.zeros(3), math.pi / 2, ETA_FOLDED, on_ground=True)
    twin = RealtimeTwin(plant, realtime=True)
    hold_joints(twin, ETA_FOLDED, kp=30.0, kd=1.0)
    cfg = Px4EmulatorConfig(url=f"udpout:127.0.0.1:{port}", **config)
    emu = Px4Emulator(cfg, twin)
    gcs = Gcs(port, gcs_key)
    streamers: list[Streamer] = []

    def stream(rate_hz: float, setpoint: Callable) -> Streamer:
        streamers.append(Streamer(gcs, rate_hz, setpoint))
        return streamers[-1]

    twin.start()
    emu.start()
    try:
        assert gcs.heartbeat() is not None, "no HEARTBEAT from the emulator"
        yield SimpleNamespace(plant=plant, twin=twin, emu=emu, gcs=gcs, config=cfg, stream=stream)
    finally:
        for s in streamers:
            s.stop()
        gcs.close()
        emu.stop()
        twin.stop()


def wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.005) -> float:
    """Poll until ``predicate()``; returns the monotonic time it became true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return time.monotonic()
        time.sleep(poll_s)
    raise AssertionError(f"condition not met within {timeout_s} s")


def take_off(r, z_ref_m: float) -> tuple[Streamer, dict]:
    """Stream an altitude hold, engage OFFBOARD, arm, and wait until near ``z_ref_m``."""
    attitude = {"q": LEVEL_NORTH}
    streamer = r.stream(50.0, altitude_hold(r, z_ref_m, attitude))
    time.sleep(1.2)
    assert r.gcs.set_mode(OFFBOARD)[0].result == mav.MAV_RESULT_ACCEPTED
    assert r.gcs.arm()[0].result == mav.MAV_RESULT_ACCEPTED
    wait_for(lambda: r.twin.snapshot().p_W_B[2] > z_ref_m - 0.15
             and abs(r.twin.snapshot().v_W_B[2]) < 0.4, timeout_s=6.0)
    return streamer, attitude


# -- mode encoding, configuration, controller oracles (no link) ---------------------------------

def test_custom_mode_encoding_follows_px4_custom_mode_h():
    # union px4_custom_mode { uint16 reserved; uint8 main_mode; uint8 sub_mode; } little endian
    assert px4_mode_encode(OFFBOARD) == int.from_bytes(bytes([0, 0, 6, 0]), "little") == 393216
    assert px4_mode_encode(AUTO, LOITER) == int.from_bytes(bytes([0, 0, 4, 3]), "little")
    assert px4_mode_encode(AUTO, LAND) == 0x06040000
    assert px4_mode_name(AUTO, LAND) == "AUTO.LAND"
    assert px4_mode_name(OFFBOARD, 0) == "OFFBOARD"


def test_config_is_validated_and_the_true_thrust_curve_differs_from_the_ground_station_default():
    with pytest.raises(ConfigError, match="url"):
        load(Px4EmulatorConfig, {"url": "tcp:127.0.0.1:5760"}, "px4")
    with pytest.raises(ConfigError, match=r"px4\.attitude\.rate_p"):
        load(Px4EmulatorConfig, {"attitude": {"rate_p": [0.1, 0.1]}}, "px4")
    with pytest.raises(ConfigError, match="unknown key"):
        load(Px4EmulatorConfig, {"COM_OF_LOSS_T": 1.0}, "px4")
    cfg = load(Px4EmulatorConfig, {"offboard_loss_timeout_s": 0.5}, "px4")
    assert cfg.offboard_loss_timeout_s == 0.5
    true, assumed = cfg.true_thrust_model(), ThrustModel(ThrustModelConfig())
    assert true.force_N(cfg.thrust_hover_normalized) == pytest.approx(cfg.thrust_hover_force_N)
    assert abs(true.force_N(0.5) / assumed.force_N(0.5) - 1.0) > 0.05


def test_attitude_controller_matches_px4_laws_on_simple_errors():
    ctl = Px4AttitudeController(Px4AttitudeGains())
    level = np.array([1.0, 0.0, 0.0, 0.0])

    def about(axis: int, angle: float) -> np.ndarray:
        q = np.zeros(4)
        q[0], q[1 + axis] = math.cos(angle / 2), math.sin(angle / 2)
        return q

    # small tilt error: rate = P · 2 sin(e/2) about the error axis
    np.testing.assert_allclose(ctl.rate_setpoint(level, about(0, 0.05)),
                               [6.5 * 2 * math.sin(0.025), 0, 0], atol=1e-9)
    np.testing.assert_allclose(ctl.rate_setpoint(level, about(1, -0.05)),
                               [0, -6.5 * 2 * math.sin(0.025), 0], atol=1e-9)
    # yaw: weighted error, gain rescaled by 1/MC_YAW_WEIGHT (PX4 setProportionalGain)
    np.testing.assert_allclose(ctl.rate_setpoint(level, about(2, 0.2)),
                               [0, 0, 2.8 / 0.4 * 2 * math.sin(0.4 * 0.1)], atol=1e-9)
    # rate limit MC_ROLLRATE_MAX = 220 deg/s
    assert ctl.rate_setpoint(level, about(0, 1.5))[0] == pytest.approx(math.radians(220.0))
    # rate PID: P on the error, integrator limited to MC_RR_INT_LIM, output saturated at 1 unit
    gains = Px4AttitudeGains()
    torque = ctl.torque(np.array([0.1, 0, 0]), np.zeros(3), 0.004, integrate=True)
    assert torque[0] == pytest.approx(0.15 * 0.1 * 10.0)
    for _ in range(20000):
        torque = ctl.torque(np.array([0.1, 0, 0]), np.zeros(3), 0.004, integrate=True)
    assert torque[0] == pytest.approx((0.15 * 0.1 + gains.rate_int_lim[0]) * 10.0)
    torque = ctl.torque(np.array([50.0, 0, 0]), np.zeros(3), 0.004, integrate=True)
    assert torque[0] == pytest.approx(gains.torque_per_unit_Nm[0])


def test_signing_key_file_must_be_private_and_32_bytes(tmp_path):
    twin = RealtimeTwin(TwinPlant())
    path = tmp_path / "px4.key"
    path.write_bytes(os.urandom(32))
    for mode in (0o644, 0o640, 0o604):
        os.chmod(path, mode)
        with pytest.raises(ConfigError, match="chmod 600"):
            Px4Emulator(Px4EmulatorConfig(signing_key_file=str(path)), twin)
    short = tmp_path / "short.key"
    short.write_bytes(os.urandom(31))
    os.chmod(short, 0o600)
    with pytest.raises(ConfigError, match="holds 31 bytes"):
        Px4Emulator(Px4EmulatorConfig(signing_key_file=str(short)), twin)
    with pytest.raises(ConfigError, match="No such file"):
        Px4Emulator(Px4EmulatorConfig(signing_key_file=str(tmp_path / "none.key")), twin)
    os.chmod(path, 0o600)
    Px4Emulator(Px4EmulatorConfig(signing_key_file=str(path)), twin)  # accepted, not started


# -- over the link ------------------------------------------------------------------------------

def test_heartbeat_attitude_and_battery_telemetry():
    with rig() as r:
        hb = r.gcs.heartbeat()
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.type == mav.MAV_TYPE_HEXAROTOR == 13
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 == 12
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == px4_mode_encode(AUTO, LOITER)  # boots in Hold
        assert hb.system_status == mav.MAV_STATE_STANDBY
        assert hb.get_msgbuf()[0] == mav.PROTOCOL_MARKER_V2

        t_end = time.monotonic() + 1.0
        attitudes = []
        while time.monotonic() < t_end:
            msg = r.gcs.recv(["ATTITUDE", "ATTITUDE_TARGET"], t_end - time.monotonic())
            if msg is not None and msg.get_type() == "ATTITUDE":
                attitudes.append(msg)
        assert 45 <= len(attitudes) <= 55
        att = attitudes[-1]
        # placed with ENU yaw pi/2 (nose north): NED yaw 0, level
        assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.0, 0.0, 0.0), abs=0.02)
        assert r.gcs.recv("ATTITUDE_TARGET", 0.5) is not None

        sys_status = r.gcs.recv("SYS_STATUS", 1.0)
        assert sys_status.voltage_battery == pytest.approx(25190, abs=20)  # 6S full, idle sag
        assert sys_status.current_battery == 50  # cA: 0.5 A avionics
        assert sys_status.battery_remaining == 100


@pytest.mark.slow
def test_offboard_needs_a_setpoint_stream_then_arming_is_acknowledged():
    with rig() as r:
        ack, texts = r.gcs.set_mode(OFFBOARD)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert ack.target_system == 255 and ack.target_component == 190
        assert any("offboard signal" in t for t in texts)  # the reason comes before the ACK

        for _ in range(3):  # 1 Hz for 2 s: below offboard_min_rate_hz
            r.gcs.setpoint(LEVEL_NORTH, 0.0)
            time.sleep(1.0)
        assert r.gcs.set_mode(OFFBOARD)[0].result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert r.emu.status().setpoint_rate_hz <= 2.0

        r.stream(25.0, lambda: (LEVEL_NORTH, 0.0))
        time.sleep(1.2)
        status = r.emu.status()
        assert status.offboard_signal and 20.0 <= status.setpoint_rate_hz <= 27.0
        assert status.last_setpoint.type_mask == 7
        assert r.gcs.set_mode(OFFBOARD)[0].result == mav.MAV_RESULT_ACCEPTED
        assert r.gcs.heartbeat(lambda m: m.custom_mode == px4_mode_encode(OFFBOARD)) is not None

        ack, texts = r.gcs.arm()
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        hb = r.gcs.heartbeat(lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.system_status == mav.MAV_STATE_ACTIVE
        assert r.emu.status().armed
        assert r.gcs.arm(False)[0].result == mav.MAV_RESULT_ACCEPTED  # on the ground
        assert not r.emu.status().armed


def test_command_results_and_odometry():
    with rig() as r:
        assert r.gcs.command(mav.MAV_CMD_DO_SET_SERVO, 1, 1500)[0].result == (
            mav.MAV_RESULT_UNSUPPORTED)
        assert r.gcs.set_mode(3)[0].result == mav.MAV_RESULT_TEMPORARILY_REJECTED  # POSCTL
        ack, texts = r.gcs.command(mav.MAV_CMD_NAV_LAND)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert "Landing at current position" in texts
        assert r.gcs.heartbeat(lambda m: m.custom_mode == px4_mode_encode(AUTO, LAND))
        assert r.gcs.set_mode(AUTO, LOITER)[0].result == mav.MAV_RESULT_ACCEPTED

        r.gcs.send("odometry_send", 123456, mav.MAV_FRAME_LOCAL_FRD, mav.MAV_FRAME_BODY_FRD,
                   1.0, 2.0, -0.5, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                   [math.nan] * 21, [math.nan] * 21, 0, mav.MAV_ESTIMATOR_TYPE_VISION)
        wait_for(lambda: r.emu.status().odometry_received == 1, 1.0)
        odom = r.emu.status().last_odometry
        assert (odom["x"], odom["y"], odom["z"]) == (1.0, 2.0, -0.5)
        assert odom["estimator_type"] == mav.MAV_ESTIMATOR_TYPE_VISION


def test_hook_deny_mode_change():
    with rig(deny_mode_change=True) as r:
        ack, texts = r.gcs.set_mode(AUTO, LAND)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED and texts
        assert r.emu.status().mode == "AUTO.LOITER"
        assert r.gcs.arm()[0].result == mav.MAV_RESULT_ACCEPTED  # only mode changes are denied


def test_hook_deny_arming():
    with rig(deny_arming=True) as r:
        ack, texts = r.gcs.arm()
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert any(t.startswith("Arming denied") for t in texts)
        assert not r.emu.status().armed


def test_hook_ignore_commands():
    with rig(ignore_commands=True) as r:
        ack, texts = r.gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout_s=0.5)
        assert ack is None and texts == []
        status = r.emu.status()
        assert status.commands_received == 1 and not status.armed


@pytest.mark.slow
def test_attitude_tracking_ned_frd_roll_and_the_kill_switch():
    with rig() as r:
        _, attitude = take_off(r, 1.2)
        target = roll_quat(math.radians(10.0))
        attitude["q"] = target
        t0 = time.monotonic()
        late = []
        while time.monotonic() < t0 + 1.0:
            msg = r.gcs.recv("ATTITUDE", 0.2)
            if time.monotonic() > t0 + 0.8:
                late.append(msg)
        # converged within 1 s; positive roll in FRD...
        for msg in late:
            assert math.degrees(msg.roll) == pytest.approx(10.0, abs=1.0)
            assert math.degrees(msg.pitch) == pytest.approx(0.0, abs=1.5)
            assert math.degrees(msg.yaw) == pytest.approx(0.0, abs=2.0)
        # ... is right wing down: the body's left axis (FLU y) points up in the world
        R_W_B = quat_to_R(r.twin.snapshot().quat_W_B_wxyz)
        assert R_W_B[2, 1] == pytest.approx(math.sin(math.radians(10.0)), abs=0.02)
        tracked = r.gcs.recv("ATTITUDE_TARGET", 0.5)
        np.testing.assert_allclose(tracked.q, target, atol=1e-6)

        ack, texts = r.gcs.arm(False)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert "Disarming denied! Not landed" in texts
        assert r.gcs.arm(False, FORCE_DISARM_MAGIC)[0].result == mav.MAV_RESULT_ACCEPTED
        assert not r.emu.status().armed
        time.sleep(0.3)
        assert r.twin.snapshot().v_W_B[2] < -2.0  # motors off: falling


@pytest.mark.slow
def test_offboard_loss_holds_then_lands_and_disarms():
    with rig() as r:
        streamer, _ = take_off(r, 1.2)
        streamer.stop()
        t_stop = time.monotonic()
        t_hold = wait_for(lambda: r.emu.status().mode == "AUTO.LOITER", 2.0)
        sim_hold = r.twin.time_s
        assert 0.95 <= t_hold - t_stop <= 1.0 + 0.15  # COM_OF_LOSS_T, on the wall clock
        p_hold = r.twin.snapshot().p_W_B
        status = r.emu.status()
        assert status.failsafe == "hold" and status.armed
        assert "Failsafe enabled: no offboard" in status.statustexts
        text = r.gcs.recv("STATUSTEXT", 1.0, lambda m: "no offboard" in m.text)
        assert text.severity == mav.MAV_SEVERITY_CRITICAL
        hb = r.gcs.heartbeat(lambda m: m.custom_mode == px4_mode_encode(AUTO, LOITER))
        assert hb.system_status == mav.MAV_STATE_CRITICAL
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED

        resumed = r.stream(50.0, lambda: (LEVEL_NORTH, 0.6))  # the stream comes back...
        time.sleep(0.5)
        status = r.emu.status()
        assert status.mode == "AUTO.LOITER" and status.stream_resumed  # ...and is not obeyed
        resumed.stop()

        wait_for(lambda: r.emu.status().mode == "AUTO.LAND", 3.0)
        assert r.twin.time_s - sim_hold == pytest.approx(2.0, abs=0.05)  # failsafe_hold_s, sim
        assert r.emu.status().failsafe == "land"
        assert np.linalg.norm(r.twin.snapshot().p_W_B - p_hold) < 0.2  # it held its position

        time.sleep(0.6)  # velocity loop time constant 1/MPC_Z_VEL_P_ACC = 0.25 s
        assert r.twin.snapshot().v_W_B[2] == pytest.approx(-0.7, abs=0.1)  # MPC_LAND_SPEED
        wait_for(lambda: not r.emu.status().armed, 6.0)
        status = r.emu.status()
        assert status.landed and "Disarmed by landing" in status.statustexts
        assert r.twin.snapshot().p_W_B[2] == pytest.approx(r.plant.ground_height_m(), abs=0.02)


def test_signing_rejects_unsigned_and_wrongly_signed_messages(tmp_path):
    key = os.urandom(32)
    path = tmp_path / "px4.key"
    path.write_bytes(key)
    os.chmod(path, 0o600)
    with rig(signing_key_file=str(path), gcs_key=key) as r:
        assert r.gcs.heartbeat().get_signed()
        signing = r.gcs.conn.mav.signing

        r.gcs.setpoint(LEVEL_NORTH, 0.1)
        wait_for(lambda: r.emu.status().setpoints_received == 1, 1.0)

        signing.sign_outgoing = False
        r.gcs.setpoint(LEVEL_NORTH, 0.2)
        r.gcs.send("radio_status_send", 200, 190, 100, 20, 25, 0, 0)  # PX4 accepts it unsigned
        signing.sign_outgoing = True
        wait_for(lambda: r.emu.status().rejected_unsigned == 1, 1.0)

        signing.secret_key = bytes(32)
        r.gcs.setpoint(LEVEL_NORTH, 0.3)
        signing.secret_key = key
        wait_for(lambda: r.emu.status().rejected_bad_signature == 1, 1.0)

        r.gcs.setpoint(LEVEL_NORTH, 0.4)
        wait_for(lambda: r.emu.status().setpoints_received == 2, 1.0)
        status = r.emu.status()
        assert status.last_setpoint.thrust == pytest.approx(0.4)
        assert (status.rejected_unsigned, status.rejected_bad_signature) == (1, 1)


# -- ports -----------------------------------------------------------------------------------

PX4_AND_GCS_PORTS = {
    14550,                                  # QGroundControl; PX4's GCS link
    *range(14540, 14550), *range(14580, 14590), *range(18570, 18580),  # PX4 SITL instances
    *range(14280, 14290), 13030, 13280,     # PX4 SITL onboard payload, gimbal
    4560,                                   # PX4's simulator link (TCP)
    14555, 14557,                           # MAVROS's defaults
}
DDS_FIRST_PORT = 7400  # RTPS port base: domain 0 and up use 7400 + 250·domain + …


def _port(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


def test_the_twin_mavlink_port_is_off_px4_qgc_and_dds_ports():
    """A twin started beside a PX4 SITL or QGroundControl must not swap traffic with them."""
    import yaml

    twin_yaml = yaml.safe_load(
        (Path(__file__).resolve().parents[2] / "config" / "twin.yaml").read_text())
    twin_url = twin_yaml["/**/twin"]["ros__parameters"]["px4"]["url"]
    link_url = twin_yaml["/**/uav_controller"]["ros__parameters"]["link"]["url"]
    assert _port(twin_url) == _port(link_url)  # the two ends meet
    for url in (twin_url, Px4EmulatorConfig().url):
        port = _port(url)
        assert port not in PX4_AND_GCS_PORTS and port < DDS_FIRST_PORT, url
        assert "127.0.0.1" in url  # loopback only
