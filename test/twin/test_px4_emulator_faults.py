"""The PX4 emulator's fault injection, its chunked STATUSTEXT, the modes a pilot's RC switch
selects, and signing against replays, against the raw pymavlink ground station of
test_px4_emulator.py, in real time on 127.0.0.1."""

from __future__ import annotations

import math
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_px4_emulator import (  # the raw ground station and rig (test/twin is on sys.path)
    AUTO,
    LEVEL_NORTH,
    LOITER,
    OFFBOARD,
    rig,
    roll_quat,
    take_off,
    wait_for,
)

from aerial_manip_ros.core.rotations import quat_to_R
from aerial_manip_ros.drivers.mavlink_util import mavlink as mav
from aerial_manip_ros.drivers.mavlink_util import px4_mode_encode, signing_timestamp_now
from aerial_manip_ros.drivers.px4_link import Px4LinkConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.px4_emulator import FAULTS, Px4Emulator, Px4EmulatorConfig
from aerial_manip_ros.twin.realtime import RealtimeTwin

pytestmark = [pytest.mark.twin, pytest.mark.flaky(reruns=2)]

POSCTL, ALTCTL = 3, 2
CRIT = mav.MAV_SEVERITY_CRITICAL


def test_the_emulators_ids_are_px4s_and_the_links_defaults():
    emulator, link = Px4EmulatorConfig(), Px4LinkConfig()
    assert (emulator.system_id, emulator.component_id) == (1, 1)  # MAV_SYS_ID, AUTOPILOT1
    assert (link.autopilot_system_id, link.autopilot_component_id) == (1, 1)
    twin_yaml = yaml.safe_load(
        (Path(__file__).resolve().parents[2] / "config" / "twin.yaml").read_text())
    px4 = twin_yaml["/**/twin"]["ros__parameters"]["px4"]
    gcs = twin_yaml["/**/uav_controller"]["ros__parameters"]["link"]
    assert (px4.get("system_id", 1), px4.get("component_id", 1)) == (
        gcs.get("autopilot_system_id", 1), gcs.get("autopilot_component_id", 1))


@pytest.fixture
def idle_emulator():
    """An emulator that is not started: inject() acts on its state only."""
    return Px4Emulator(Px4EmulatorConfig(), RealtimeTwin(TwinPlant()))


@pytest.mark.parametrize("name, arg, message", [
    ("nope", None, "'nope' unknown"),
    ("rc_mode", None, "'rc_mode' needs an argument"),
    ("rc_mode", "MANUAL", "'rc_mode': mode 'MANUAL' not one of"),
    ("rc_mode", "OFFBOARD", "'rc_mode': mode 'OFFBOARD'"),
    ("heartbeat_loss", "-1", "'heartbeat_loss': '-1' is not a number in"),
    ("heartbeat_loss", "0", "'heartbeat_loss'"),
    ("heartbeat_loss", "abc", "'heartbeat_loss'"),
    ("heartbeat_loss", "601", "'heartbeat_loss'"),
    ("heartbeat_loss", "nan", "'heartbeat_loss'"),
    ("failsafe", "rtl", "'failsafe': action 'rtl' not one of"),
    ("battery_low", "150", "'battery_low'"),
    ("long_text", None, "'long_text' needs an argument"),
    ("clear", "all", "'clear' takes no argument"),
])
def test_unknown_faults_and_bad_arguments_are_refused_naming_the_fault(idle_emulator, name,
                                                                       arg, message):
    with pytest.raises(ValueError, match=message):
        idle_emulator.inject(name, arg)
    assert idle_emulator.status().faults == ()


def test_every_documented_fault_is_accepted_and_described(idle_emulator):
    examples = {"rc_mode": "posctl", "heartbeat_loss": "0.5", "refuse_offboard": None,
                "failsafe": "hold", "battery_low": "30", "long_text": "x" * 60, "clear": None}
    assert set(examples) == set(FAULTS)
    for name, arg in examples.items():
        assert idle_emulator.inject(name, arg).startswith(f"{name}: ")
    done = idle_emulator.inject("rc_mode:AUTO.LAND")  # "name:arg" in one string
    assert done == "rc_mode: the pilot switched AUTO.LOITER → AUTO.LAND"  # from failsafe:hold
    status = idle_emulator.status()
    assert len(status.faults) == len(examples) + 1 and status.mode == "AUTO.LAND"


def statustext_chunks_received(gcs, count: int, timeout_s: float = 2.0) -> list:
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        msg = gcs.recv("STATUSTEXT", deadline - time.monotonic())
        if msg is not None:
            got.append(msg)
    return got


def test_long_texts_go_out_in_px4s_chunks_with_one_id():
    text = ("Preflight Fail: Accel Sensor 0 missing; Gyro Sensor 0 missing; Compass 0 "
            "uncalibrated; resolve the failures first")  # 113 bytes
    with rig() as r:
        assert r.emu.inject("long_text", text).endswith("113 bytes in 3 chunks")
        chunks = statustext_chunks_received(r.gcs, 3)
        assert [(m.chunk_seq, len(m.text)) for m in chunks] == [(0, 50), (1, 50), (2, 13)]
        assert len({m.id for m in chunks}) == 1 and chunks[0].id != 0
        assert "".join(m.text for m in chunks) == text
        assert {m.severity for m in chunks} == {mav.MAV_SEVERITY_WARNING}
        r.emu.inject("long_text", "short")
        [short] = statustext_chunks_received(r.gcs, 1)
        assert (short.text, short.chunk_seq) == ("short", 0)
        assert short.id not in (0, chunks[0].id)


def test_setpoints_outside_offboard_are_taken_but_ignored():
    with rig() as r:
        r.stream(50.0, lambda: (LEVEL_NORTH, 0.8))  # enough to lift off, were it flown
        wait_for(lambda: r.emu.status().setpoints_received > 30, 2.0)
        status = r.emu.status()
        assert status.mode == "AUTO.LOITER"
        assert status.setpoints_ignored == status.setpoints_received
        assert status.setpoint_sources == {255: status.setpoints_received}
        assert r.gcs.arm()[0].result == mav.MAV_RESULT_ACCEPTED  # armed in Hold, on the ground
        time.sleep(0.5)
        assert r.twin.snapshot().p_W_B[2] < r.plant.ground_height_m() + 0.05  # not flown


def test_non_finite_setpoints_are_refused_and_counted():
    with rig() as r:
        r.gcs.setpoint(LEVEL_NORTH, 0.3)
        r.gcs.setpoint(LEVEL_NORTH, math.nan)
        r.gcs.setpoint((math.nan, 0.0, 0.0, 0.0), 0.3)
        r.gcs.setpoint((1.0, math.inf, 0.0, 0.0), 0.3)
        wait_for(lambda: r.emu.status().non_finite_setpoints == 3, 1.0)
        status = r.emu.status()
        assert status.setpoints_received == 1 and status.last_setpoint.thrust == pytest.approx(0.3)


def test_a_downlink_loss_silences_everything_while_commands_still_act():
    with rig() as r:
        t0 = time.monotonic()
        r.emu.inject("heartbeat_loss", "1.2")
        time.sleep(0.05)
        ack, texts = r.gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout_s=0.5)
        assert ack is None and texts == []  # the ACK and "Armed by external command" lost
        status = r.emu.status()
        assert status.armed and status.downlink_lost and status.downlink_dropped >= 2
        assert r.gcs.recv(["HEARTBEAT", "ATTITUDE", "SYS_STATUS"], 1.2 - (time.monotonic() - t0)
                          - 0.1) is None
        hb = r.gcs.heartbeat(timeout_s=1.0)  # at once when the downlink is back
        assert hb is not None and time.monotonic() - t0 < 1.2 + 0.3
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert not r.emu.status().downlink_lost


def test_clear_ends_a_downlink_loss_early():
    with rig() as r:
        r.emu.inject("heartbeat_loss", "30")
        time.sleep(0.3)
        assert r.emu.inject("clear") == "clear: downlink back"
        assert r.gcs.recv("ATTITUDE", 0.2) is not None  # the telemetry streams resume at once
        assert r.gcs.heartbeat(timeout_s=1.2) is not None  # HEARTBEAT in its 1 s phase


def test_offboard_is_refused_once_with_px4s_texts():
    with rig() as r:
        r.stream(25.0, lambda: (LEVEL_NORTH, 0.0))
        time.sleep(1.2)
        r.emu.inject("refuse_offboard", "No offboard signal")
        ack, texts = r.gcs.set_mode(OFFBOARD)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert texts == ["Switching to Offboard is currently not available\t",
                         "No offboard signal"]
        assert r.emu.status().mode == "AUTO.LOITER"
        r.emu.inject("refuse_offboard")
        ack, texts = r.gcs.set_mode(OFFBOARD)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED and len(texts) == 1
        r.emu.inject("refuse_offboard")
        assert r.emu.inject("clear") == "clear: OFFBOARD refusal dropped"
        assert r.gcs.set_mode(OFFBOARD)[0].result == mav.MAV_RESULT_ACCEPTED


def test_an_injected_failsafe_holds_or_lands_and_clear_ends_it():
    with rig(failsafe_hold_s=0.3) as r:
        r.stream(50.0, lambda: (LEVEL_NORTH, 0.0))
        time.sleep(1.2)
        assert r.gcs.set_mode(OFFBOARD)[0].result == mav.MAV_RESULT_ACCEPTED
        assert r.gcs.arm()[0].result == mav.MAV_RESULT_ACCEPTED
        r.emu.inject("failsafe", "hold")
        text = r.gcs.recv("STATUSTEXT", 1.0, lambda m: m.text.startswith("Failsafe"))
        assert (text.text, text.severity) == ("Failsafe activated\t", CRIT)
        hb = r.gcs.heartbeat(lambda m: m.custom_mode == px4_mode_encode(AUTO, LOITER))
        assert hb.system_status == mav.MAV_STATE_CRITICAL
        time.sleep(0.5)  # past failsafe_hold_s: an injected Hold does not escalate to Land
        status = r.emu.status()
        assert (status.mode, status.failsafe, status.armed) == ("AUTO.LOITER", "hold", True)
        assert r.emu.inject("clear") == "clear: failsafe ended (mode stays AUTO.LOITER)"
        assert r.gcs.heartbeat(lambda m: m.system_status == mav.MAV_STATE_ACTIVE) is not None
        assert r.emu.status().mode == "AUTO.LOITER"
        r.emu.inject("failsafe")  # default: land
        status = r.emu.status()
        assert (status.mode, status.failsafe) == ("AUTO.LAND", "land")


def test_battery_low_draws_the_battery_down_warns_and_clear_restores_it():
    with rig() as r:
        assert r.gcs.recv("SYS_STATUS", 1.0).battery_remaining == 100
        volts = r.emu.status().battery_voltage_V
        r.emu.inject("battery_low")
        text = r.gcs.recv("STATUSTEXT", 1.0)
        assert text.text == "Low battery level! Return advised"
        assert r.gcs.recv("SYS_STATUS", 1.0, lambda m: m.battery_remaining == 15) is not None
        assert r.emu.status().battery_voltage_V < volts - 3.0  # 6S at 15 %
        r.emu.inject("battery_low", "5")
        assert r.gcs.recv("SYS_STATUS", 1.0, lambda m: m.battery_remaining == 5) is not None
        assert r.emu.inject("clear") == "clear: battery charge restored"
        assert r.gcs.recv("SYS_STATUS", 1.0, lambda m: m.battery_remaining == 100) is not None


def frame(key: bytes, timestamp: int, thrust: float, link_id: int = 1) -> bytes:
    tx = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    tx.signing.secret_key, tx.signing.sign_outgoing = key, True
    tx.signing.link_id, tx.signing.timestamp = link_id, timestamp
    return bytes(tx.set_attitude_target_encode(0, 1, 1, 7, list(LEVEL_NORTH), 0, 0, 0,
                                               thrust).pack(tx))


def test_signing_refuses_a_replay_and_a_forged_frame_does_not_poison_the_stream(tmp_path):
    key = os.urandom(32)
    path = tmp_path / "px4.key"
    path.write_bytes(key)
    os.chmod(path, 0o600)
    with rig(signing_key_file=str(path), gcs_key=key) as r, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        address = r.emu.local_address
        now = signing_timestamp_now()
        first = frame(key, now, 0.25, link_id=5)
        s.sendto(first, address)
        wait_for(lambda: r.emu.status().setpoints_received == 1, 1.0)
        s.sendto(first, address)  # recorded and sent again
        s.sendto(frame(os.urandom(32), 2 ** 47, 1.0, link_id=5), address)  # forged, far ahead
        s.sendto(frame(key, now + 1, 0.35, link_id=5), address)  # the stream goes on
        wait_for(lambda: r.emu.status().setpoints_received == 2, 1.0)
        status = r.emu.status()
        assert (status.rejected_replayed, status.rejected_bad_signature) == (1, 1)
        assert status.last_setpoint.thrust == pytest.approx(0.35)
        assert status.signing_streams[(5, 255, 190)] == now + 1
        assert status.rejected_sources == {255: 2}


@pytest.mark.slow
def test_an_rc_switch_leaves_offboard_and_holds_until_the_ground_station_asks_again():
    with rig() as r:
        _, attitude = take_off(r, 1.2)
        p0 = r.twin.snapshot().p_W_B.copy()
        assert r.emu.inject("rc_mode", "POSCTL").endswith("OFFBOARD → POSCTL")
        hb = r.gcs.heartbeat(lambda m: m.custom_mode == px4_mode_encode(POSCTL))
        assert hb.base_mode & mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        attitude["q"] = roll_quat(math.radians(15.0))  # setpoints PX4 must not fly now
        ignored = r.emu.status().setpoints_ignored
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            s = r.twin.snapshot()
            assert np.linalg.norm(s.p_W_B - p0) < 0.2
            assert quat_to_R(s.quat_W_B_wxyz)[2, 2] > math.cos(math.radians(5.0))
            time.sleep(0.02)
        assert r.emu.status().setpoints_ignored > ignored + 50
        r.emu.inject("rc_mode", "ALTCTL")
        assert r.gcs.heartbeat(lambda m: m.custom_mode == px4_mode_encode(ALTCTL)) is not None
        time.sleep(0.5)
        assert abs(r.twin.snapshot().p_W_B[2] - p0[2]) < 0.2  # altitude held
        assert r.gcs.set_mode(OFFBOARD)[0].result == mav.MAV_RESULT_ACCEPTED  # asked again
        time.sleep(0.8)
        roll = math.degrees(math.atan2(quat_to_R(r.twin.snapshot().quat_W_B_wxyz)[2, 1],
                                       quat_to_R(r.twin.snapshot().quat_W_B_wxyz)[2, 2]))
        assert roll == pytest.approx(15.0, abs=3.0)  # the setpoint flown again
