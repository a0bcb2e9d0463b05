"""The ground station's PX4 link against the twin's PX4 emulator: pymavlink on both ends, UDP on
loopback, the MuJoCo plant behind the emulator, in real time. No ROS."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from aerial_manip_ros.core.trajectory import quintic
from aerial_manip_ros.drivers.mavlink_util import mavutil
from aerial_manip_ros.drivers.px4_link import (
    Px4CommandError,
    Px4Link,
    Px4LinkConfig,
    Px4LinkError,
)
from aerial_manip_ros.faults.px4 import CoreFlight, Streamer, free_udp_port, px4_rig, wait_until

# Real time on a shared 2-core machine: a reply can miss its window when the host stalls (up to
# ~150 ms seen here); such a test is retried, never loosened.
pytestmark = [pytest.mark.twin, pytest.mark.flaky(reruns=2)]

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def rig(*, link_key: str | None = None, emulator_key: str | None = None, on_link_change=None,
        **emulator_options):
    """Twin (on the ground, arm held), PX4 emulator and link, started; stopped on exit (the
    fault campaign's harness, :func:`aerial_manip_ros.faults.px4.px4_rig`)."""
    return px4_rig(link={"signing_key_file": link_key},
                   emulator={"signing_key_file": emulator_key, **emulator_options},
                   on_link_change=on_link_change)


def idle():
    return LEVEL, 5.0


def test_offboard_handshake_succeeds_against_the_emulator():
    with rig() as r, Streamer(r.link, idle):
        r.link.start_offboard()
        state = r.link.state()
        assert state.armed and state.mode == "OFFBOARD"
        status = r.emulator.status()
        assert status.armed and status.mode == "OFFBOARD"
        assert status.setpoint_rate_hz > 150


@pytest.mark.parametrize(("hook", "word"), [("deny_mode_change", "DO_SET_MODE"),
                                           ("deny_arming", "ARM"),
                                           ("ignore_commands", "NO_ACK")])
def test_each_refusal_ends_in_a_clear_error_and_the_link_survives(hook, word):
    with rig(**{hook: True}) as r, Streamer(r.link, idle):
        with pytest.raises(Px4CommandError) as err:
            r.link.start_offboard()
        assert word in str(err.value).upper()
        sent = r.link.setpoints_sent
        time.sleep(0.3)
        state = r.link.state()
        assert state.running and state.link_alive
        assert r.link.setpoints_sent > sent + 30  # the stream goes on
        assert not r.emulator.status().armed


def test_offboard_is_refused_without_a_stream():
    with rig() as r, pytest.raises(Px4LinkError, match="stream"):
        r.link.start_offboard()


def test_stream_loss_triggers_the_emulators_failsafe_and_resumption_is_reported():
    with rig() as r:
        with Streamer(r.link, idle):
            r.link.start_offboard()
        # the controller stopped: the link stops streaming, PX4's COM_OF_LOSS_T runs out
        elapsed = wait_until(lambda: r.emulator.status().failsafe != "none", 3.0, "failsafe")
        assert elapsed < 1.0 + Px4LinkConfig().setpoint_timeout_s + 0.5
        assert r.emulator.status().mode == "AUTO.LOITER"
        # the link sees the failsafe: PX4's STATUSTEXT, then the mode in the next HEARTBEAT
        wait_until(lambda: r.link.state().mode in ("AUTO.LOITER", "AUTO.LAND"), 2.0,
                   "the link to see the failsafe mode")
        assert r.link.state().stream_started_s is None
        assert any("failsafe" in t.text.lower() for t in r.link.state().statustexts)
        sent = r.link.setpoints_sent
        with Streamer(r.link, idle):
            wait_until(lambda: r.emulator.status().stream_resumed, 2.0, "stream resumed")
            state = r.link.state()
            assert state.stream_started_s is not None and state.setpoints_sent > sent
            assert state.mode in ("AUTO.LOITER", "AUTO.LAND")  # PX4 stays in its failsafe


def test_autopilot_heartbeat_loss_is_detected_within_3_s():
    changes: list[tuple[float, bool, str]] = []
    with rig(on_link_change=lambda alive, why: changes.append((time.monotonic(), alive, why))) \
            as r:
        assert r.link.state().link_alive
        t_stop = time.monotonic()
        r.emulator.stop()
        wait_until(lambda: any(not c[1] for c in changes), 3.5, "the link-lost callback")
        assert not r.link.state().link_alive
        lost = [c for c in changes if not c[1]]
        assert lost and lost[-1][0] - t_stop <= 3.0
        assert "heartbeat" in lost[-1][2].lower()


def write_key(path, key: bytes, mode: int = 0o600) -> str:
    path.write_bytes(key)
    os.chmod(path, mode)
    return str(path)


def test_signed_traffic_flows_and_unsigned_or_wrongly_signed_setpoints_are_ignored(tmp_path):
    key = write_key(tmp_path / "key.bin", bytes(range(32)))
    with rig(link_key=key, emulator_key=key) as r, Streamer(r.link, idle):
        r.link.start_offboard()
        assert r.link.state().armed and r.link.state().signing
        received = r.emulator.status().setpoints_received
        wait_until(lambda: r.emulator.status().setpoints_received > received + 50, 2.0,
                   "signed setpoints")
        host, port = r.emulator.local_address
        before = r.emulator.status()
        # two intruders send full thrust: one without a key, one with the wrong key
        for wrong_key in (None, bytes(32)):
            intruder = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=255,
                                                  source_component=190)
            if wrong_key is not None:
                intruder.setup_signing(wrong_key, sign_outgoing=True, link_id=7)
            for _ in range(20):
                intruder.mav.set_attitude_target_send(0, 1, 1, 7, LEVEL, 0.0, 0.0, 0.0, 1.0)
                time.sleep(0.005)
            intruder.close()
        time.sleep(0.1)
        after = r.emulator.status()
        assert after.rejected_unsigned >= before.rejected_unsigned + 20
        assert after.rejected_bad_signature >= before.rejected_bad_signature + 20
        assert after.setpoints_received > before.setpoints_received  # ours still flow


def test_a_world_readable_key_file_is_refused(tmp_path):
    key = write_key(tmp_path / "key.bin", bytes(range(32)), mode=0o644)
    link = Px4Link(Px4LinkConfig(url=f"udpin:127.0.0.1:{free_udp_port()}",
                                 signing_key_file=key))
    with pytest.raises(Px4LinkError, match="key.bin"):
        link.start()
    link.stop()


def test_a_nan_setpoint_is_never_sent_the_last_safe_one_is():
    state = {"n": 0}

    def sometimes_nan():
        state["n"] += 1
        if state["n"] % 3 == 0:
            return np.array([math.nan, 0.0, 0.0, 0.0]), math.nan
        return LEVEL, 6.0

    with rig() as r, Streamer(r.link, sometimes_nan):
        wait_until(lambda: r.emulator.status().setpoints_received > 100, 3.0, "setpoints")
        last = r.emulator.status().last_setpoint
        assert all(math.isfinite(v) for v in (*last.q_ned_frd, last.thrust))
        assert r.link.setpoints_rejected > 0


# --- closed loop: the core's position controller flies the twin through the link ------------


def mission(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Take off to 1 m in 4 s, hold, then 0.5 m along x in 4 s, hold (p, v, a)."""
    p, v, a = np.array([0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3)
    z0 = 0.365
    s, ds, dds = quintic(t / 4.0)
    p[2], v[2], a[2] = z0 + (1.0 - z0) * s, (1.0 - z0) * ds / 4.0, (1.0 - z0) * dds / 16.0
    s, ds, dds = quintic((t - 6.0) / 4.0)
    p[0], v[0], a[0] = 0.5 * s, 0.5 * ds / 4.0, 0.5 * dds / 16.0
    return p, v, a


@pytest.mark.slow
def test_the_core_position_controller_hovers_and_tracks_through_the_link():
    # the paper's Section V gains (the rig's): k1 = k2 = 1, gamma_m = 0.1, gamma_Fq = 0.01
    with rig() as r:
        flight = CoreFlight(r.twin, mission)
        with Streamer(r.link, flight.setpoint):
            r.link.start_offboard()
            flight.start_mission()
            time.sleep(12.0)
            assert r.emulator.status().mode == "OFFBOARD"
        r.twin.check()
    t = np.array([e[0] for e in flight.errors])
    err = np.array([e[1] for e in flight.errors])
    hover = (t > 4.0) & (t < 6.0)
    final = t > 11.0
    assert np.sqrt(np.mean(np.sum(err[t > 1.0] ** 2, axis=1))) < 0.10
    assert np.max(np.linalg.norm(err[hover], axis=1)) < 0.10
    assert np.max(np.linalg.norm(err[final], axis=1)) < 0.05
    assert 3.1 <= flight.controller.m_hat <= 8.0
