"""The XM430 bus driver with the real dynamixel_sdk against a minimal Protocol 2.0 responder on a
pseudo-terminal: start-up order and refusals, units and signs, the torque → current → torque
round trip and the clamp, missing and corrupt replies, hardware errors, NaN commands, shutdown
(also on KeyboardInterrupt), and the runner thread.

The responder is no emulator (that is ``twin/dxl_emulator.py``): three servos as byte tables,
PING / READ / WRITE / SYNC_READ / SYNC_WRITE (FAST_SYNC_READ and REBOOT where a test asks), the
EEPROM lock, the Operating Mode → Goal Current reset, and Present Current following Goal
Current. It records every write and can drop, corrupt or hold replies.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import logging
import math
import os
import random
import select
import threading
import time
import tty
from collections.abc import Iterator

import numpy as np
import pytest
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.servo_model import (
    CURRENT_A_PER_LSB,
    RAD_PER_TICK,
    VELOCITY_RAD_S_PER_LSB,
    ServoModel,
    ServoModelConfig,
)
from aerial_manip_ros.drivers.xm430_bus import (
    Xm430Bus,
    Xm430BusConfig,
    Xm430BusError,
    Xm430BusRunner,
)
from aerial_manip_ros.drivers.xm430_table import (
    HARDWARE_ERROR_STATUS,
    MODEL_NUMBER,
    decode_hardware_error,
)

# Real time on a shared 2-core machine: a reply can miss its window when the host stalls (up to
# ~150 ms seen here); such a test is retried, never loosened.
pytestmark = pytest.mark.flaky(reruns=2)

PING, READ, WRITE, REBOOT = 0x01, 0x02, 0x03, 0x08
SYNC_READ, FAST_SYNC_READ, SYNC_WRITE = 0x82, 0x8A, 0x83
HEADER = b"\xff\xff\xfd\x00"
ACCESS_ERROR, DATA_RANGE_ERROR = 0x07, 0x04

LIMIT_LSB = 669  # Current Limit (38) for the default 1.8 A: floor(1.8 / 2.69 mA)
WATCHDOG = 5  # Bus Watchdog (98) for the default 100 ms


def crc16(data: bytes) -> int:
    """CRC-16 of Protocol 2.0 (e-manual 'CRC Calculation'): polynomial 0x8005, initial 0, MSB
    first, no final XOR."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Byte stuffing: 0xFD after every 0xFF 0xFF 0xFD."""
    out = bytearray()
    for byte in payload:
        out.append(byte)
        if out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    return payload.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def packet(sid: int, body: bytes, *, stuffed: bool = True, bad_crc: bool = False) -> bytes:
    body = stuff(body) if stuffed else body
    head = HEADER + bytes([sid]) + (len(body) + 2).to_bytes(2, "little") + body
    crc = crc16(head) ^ (0xFFFF if bad_crc else 0)
    return head + crc.to_bytes(2, "little")


class FakeServos:
    """XM430 servos answering on the master side of a pty; see the module docstring."""

    def __init__(self, ids: tuple[int, ...] = (1, 2, 3), *, models: dict | None = None,
                 fast: bool = False) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.tables = {}
        for sid in ids:
            t = bytearray(700)
            t[0:2] = (models or {}).get(sid, 1020).to_bytes(2, "little")
            t[6], t[7], t[9], t[11], t[63] = 48, sid, 250, 3, 0x34  # 63: Shutdown default
            t[38:40] = (1193).to_bytes(2, "little")
            t[132:136] = (2048).to_bytes(4, "little")
            self.tables[sid] = t
        self.fast = fast
        self.echo_current = True  # Present Current follows Goal Current while torque is on
        self._writes: list[tuple[int, int, int, str]] = []  # (id, address, value, instruction)
        self.refused: list[tuple[int, int, int]] = []  # (id, address, error)
        self.sync_reads: list[tuple[int, int, list[int]]] = []  # (instruction, address, ids)
        self.instructions: list[tuple[int, int]] = []  # (instruction, id)
        self.mute: set[int] = set()  # hear everything, answer nothing
        self.drop: collections.Counter = collections.Counter()  # feedback answers to skip
        self.corrupt: collections.Counter = collections.Counter()  # feedback answers, bad CRC
        self.booting_until: dict[int, float] = {}
        self.booted = dict.fromkeys(ids, time.monotonic())  # Realtime Tick (120) counts from it
        self.tick_runs = True  # false: Realtime Tick stands still (as after a restart)
        self.hold: tuple[threading.Event, threading.Event] | None = None
        self._loops = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        os.close(self.master)
        os.close(self.slave)

    # --- the table --------------------------------------------------------------------------

    def sync(self) -> None:
        """Return once every byte the driver wrote so far has been handled (a sync write has
        no status packet to wait for)."""
        if threading.current_thread() is self._thread:
            return
        target = self._loops + 2  # one whole loop that began after this call
        deadline = time.monotonic() + 2.0
        while self._loops < target and time.monotonic() < deadline:
            time.sleep(0.001)

    def get(self, sid: int, address: int, size: int) -> int:
        self.sync()
        value = int.from_bytes(self.tables[sid][address:address + size], "little")
        return value - (1 << 8 * size) if value >> (8 * size - 1) else value

    def set(self, sid: int, address: int, size: int, value: int) -> None:
        self.tables[sid][address:address + size] = (value % (1 << 8 * size)).to_bytes(size,
                                                                                     "little")

    def set_feedback(self, sid: int, current: int, velocity: int, position: int) -> None:
        self.set(sid, 126, 2, current)
        self.set(sid, 128, 4, velocity)
        self.set(sid, 132, 4, position)

    def inject_hardware_error(self, sid: int, bits: int) -> None:
        """The bits latch; those in Shutdown (63) turn the torque off, as on the servo."""
        self.tables[sid][70] = bits
        if bits & self.tables[sid][63]:
            self.tables[sid][64] = 0

    def restart(self, sid: int) -> None:
        """Power lost and back at once: RAM at zero (torque off, watchdog 0), Realtime Tick from 0,
        the position count within one turn."""
        t, position = self.tables[sid], self.get(sid, 132, 4)
        t[64:] = bytes(len(t) - 64)
        self.set(sid, 132, 4, position % 4096)
        self.booted[sid] = time.monotonic()

    def _tick(self, sid: int) -> None:
        if self.tick_runs:
            ms = int(1000 * (time.monotonic() - self.booted[sid])) % 32768
            self.tables[sid][120:122] = ms.to_bytes(2, "little")

    @property
    def writes(self) -> list[tuple[int, int, int, str]]:
        """Every write applied, in order: (id, address, value, 'write' or 'sync_write')."""
        self.sync()
        return self._writes

    def written(self, sid: int, address: int) -> list[int]:
        return [v for i, a, v, _kind in self.writes if i == sid and a == address]

    # --- serving ----------------------------------------------------------------------------

    def _serve(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.02)
            if ready:
                try:
                    buf += os.read(self.master, 4096)
                except OSError:
                    return
            while (found := self._take(buf)) is not None:
                self._handle(*found)
            self._loops += 1

    @staticmethod
    def _take(buf: bytearray) -> tuple[int, int, bytes] | None:
        start = buf.find(HEADER)
        if start < 0:
            del buf[:max(len(buf) - 3, 0)]
            return None
        del buf[:start]
        if len(buf) < 7:
            return None
        total = 7 + int.from_bytes(buf[5:7], "little")
        if len(buf) < total:
            return None
        pkt = bytes(buf[:total])
        del buf[:total]
        if crc16(pkt[:-2]) != int.from_bytes(pkt[-2:], "little"):
            return (pkt[4], -1, b"")
        return pkt[4], pkt[7], unstuff(pkt[8:-2])

    def _send(self, data: bytes) -> None:
        os.write(self.master, data)

    def _answers(self, sid: int) -> bool:
        return (sid in self.tables and sid not in self.mute
                and time.monotonic() >= self.booting_until.get(sid, 0.0))

    def _status(self, sid: int, error: int, data: bytes = b"", bad_crc: bool = False) -> bytes:
        if self.tables[sid][70]:
            error |= 0x80  # Alert
        return packet(sid, bytes([0x55, error]) + data, bad_crc=bad_crc)

    def _handle(self, sid: int, inst: int, params: bytes) -> None:
        self.instructions.append((inst, sid))
        if inst == PING and self._answers(sid):
            t = self.tables[sid]
            self._send(self._status(sid, 0, bytes(t[0:2]) + bytes([t[6]])))
        elif inst == READ and self._answers(sid):
            address, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4],
                                                                                "little")
            self._send(self._status(sid, 0, bytes(self.tables[sid][address:address + n])))
        elif inst == WRITE and sid in self.tables:
            error = self._apply(sid, int.from_bytes(params[0:2], "little"), params[2:], "write")
            if self._answers(sid):
                self._send(self._status(sid, error))
        elif inst == SYNC_WRITE:
            address, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4],
                                                                                "little")
            for k in range(4, len(params), n + 1):
                if params[k] in self.tables:
                    self._apply(params[k], address, params[k + 1:k + 1 + n], "sync_write")
        elif inst in (SYNC_READ, FAST_SYNC_READ):
            self._sync_read(inst, params)
        elif inst == REBOOT and self._answers(sid):
            self._send(self._status(sid, 0))
            t, position = self.tables[sid], self.get(sid, 132, 4)
            t[64:] = bytes(len(t) - 64)  # RAM back to its defaults
            self.set(sid, 132, 4, position % 4096)  # the count restarts within one turn
            self.booting_until[sid] = time.monotonic() + 0.1
            self.booted[sid] = self.booting_until[sid]

    def _apply(self, sid: int, address: int, data: bytes, kind: str) -> int:
        t = self.tables[sid]
        if address < 64 and t[64]:
            self.refused.append((sid, address, ACCESS_ERROR))
            return ACCESS_ERROR
        if address == 102 and t[98] == 0xFF:
            self.refused.append((sid, address, DATA_RANGE_ERROR))
            return DATA_RANGE_ERROR
        t[address:address + len(data)] = data
        self._writes.append((sid, address, self.get(sid, address, len(data)), kind))
        if address == 11:
            t[102:104] = t[38:40]  # switching Operating Mode resets Goal Current
        if address == 102 and self.echo_current and t[64]:
            t[126:128] = t[102:104]
        return 0

    def _sync_read(self, inst: int, params: bytes) -> None:
        address, n = int.from_bytes(params[0:2], "little"), int.from_bytes(params[2:4], "little")
        ids = list(params[4:])
        self.sync_reads.append((inst, address, ids))
        if self.hold is not None:
            arrived, release = self.hold
            self.hold = None
            arrived.set()
            release.wait(5.0)
        if inst == FAST_SYNC_READ and not self.fast:
            return  # an old firmware: no answer
        chunks = []
        for sid in ids:
            if not self._answers(sid):
                continue
            if address == 120 and self.drop[sid] > 0:
                self.drop[sid] -= 1
                continue
            self._tick(sid)
            data = bytes(self.tables[sid][address:address + n])
            bad = address == 120 and self.corrupt[sid] > 0
            if bad:
                self.corrupt[sid] -= 1
            if inst == SYNC_READ:
                self._send(self._status(sid, 0, data, bad_crc=bad))
            else:
                chunks.append((sid, data))
        if inst == FAST_SYNC_READ and chunks:
            body = bytearray([0x55])
            for sid, data in chunks:
                error = 0x80 if self.tables[sid][70] else 0
                body += bytes([error, sid]) + data + b"\0\0"  # per-servo CRC: not checked
            self._send(packet(0xFE, bytes(body[:-2]), stuffed=False))


@pytest.fixture
def fake() -> Iterator[FakeServos]:
    servos = FakeServos()
    yield servos
    servos.close()


def config(fake: FakeServos, **overrides) -> Xm430BusConfig:
    data = {"port": fake.path, "reply_timeout_ms": 40.0, "use_fast_sync_read": False}
    data.update(overrides)
    return load(Xm430BusConfig, data, "xm430_bus")


def joints(**per_joint) -> list[dict]:
    """The default three joints with per-joint overrides {index: {key: value}}."""
    base = [{"name": "joint1", "servo_id": 1, "limits_rad": [-math.pi, math.pi]},
            {"name": "joint2", "servo_id": 2, "limits_rad": [-0.7, 2.2]},
            {"name": "joint3", "servo_id": 3, "limits_rad": [-2.2, 2.2]}]
    for index, values in per_joint.items():
        base[int(index[1:])].update(values)
    return base


def torque_off_everywhere(fake: FakeServos) -> bool:
    return all(fake.get(i, 64, 1) == 0 and fake.get(i, 102, 2) == 0 for i in fake.tables)


# --- the responder itself --------------------------------------------------------------------

def test_crc_matches_the_e_manual_example_and_the_sdk() -> None:
    # e-manual Protocol 2.0, PING example: FF FF FD 00 01 03 00 01, CRC 0x19 0x4E.
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19
    rng = random.Random(3)
    sdk = Protocol2PacketHandler()
    for _ in range(20):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
        assert crc16(data) == sdk.updateCRC(0, list(data), len(data))


# --- configuration ---------------------------------------------------------------------------

@pytest.mark.parametrize(("overrides", "key"), [
    ({"baud": 4_500_000}, "xm430_bus.baud"),
    ({"protocol": 1.0}, "xm430_bus.protocol"),
    ({"bus_watchdog_ms": 30}, "xm430_bus.bus_watchdog_ms"),
    ({"bus_watchdog_ms": 2560}, "xm430_bus.bus_watchdog_ms"),
    ({"joints": joints(j1={"direction": 0})}, "xm430_bus.joints[1].direction"),
    ({"joints": joints(j2={"current_limit_A": 3.3})}, "xm430_bus.joints[2].current_limit_A"),
    ({"joints": joints(j0={"limits_rad": [1.0, -1.0]})}, "xm430_bus.joints[0].limits_rad"),
    ({"joints": joints(j2={"servo_id": 1})}, "xm430_bus.joints"),
    ({"servo_model": {"blend_torque_Nm": 0.0}}, "xm430_bus.servo_model.blend_torque_Nm"),
])
def test_config_refusals_name_the_key(overrides: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        load(Xm430BusConfig, overrides, "xm430_bus")
    assert info.value.key == key


# --- start-up --------------------------------------------------------------------------------

def test_start_up_writes_every_register_in_a_legal_order(fake: FakeServos) -> None:
    with Xm430Bus(config(fake)) as bus:
        assert bus.is_open
        for sid in (1, 2, 3):
            sequence = [(a, v) for i, a, v, kind in fake.writes if i == sid and kind == "write"]
            assert sequence == [(64, 0), (9, 0), (11, 0), (38, LIMIT_LSB), (98, 0),
                                (98, WATCHDOG), (102, 0), (64, 1)]
            t = fake.tables[sid]
            assert (t[9], t[11], fake.get(sid, 38, 2), t[98], fake.get(sid, 102, 2), t[64]) == \
                (0, 0, LIMIT_LSB, WATCHDOG, 0, 1)
        assert not fake.refused  # no EEPROM write with the torque on
        order = [(i, a, v) for i, a, v, kind in fake.writes if kind == "write"]
        first_torque_on = min(k for k, w in enumerate(order) if w[1:] == (64, 1))
        assert all(a >= 64 for _i, a, _v in order[first_torque_on:])


def test_start_up_clears_a_tripped_watchdog(fake: FakeServos) -> None:
    for t in fake.tables.values():
        t[98] = 0xFF  # -1: tripped
    with Xm430Bus(config(fake)):
        assert all(fake.written(i, 98) == [0, WATCHDOG] for i in fake.tables)
        assert all(fake.get(i, 102, 2) == 0 for i in fake.tables)


def test_a_wrong_model_is_refused_naming_the_servo_and_register() -> None:
    fake = FakeServos(models={2: 1030})  # XM430-W210
    try:
        with pytest.raises(Xm430BusError, match=r"servo 2 \(joint2\): Model Number \(0\) is "
                                                r"1030, expected 1020") as info:
            Xm430Bus(config(fake)).open()
        assert info.value.servo_id == 2 and info.value.register is MODEL_NUMBER
        assert torque_off_everywhere(fake)
    finally:
        fake.close()


def test_a_missing_id_is_refused_naming_it() -> None:
    fake = FakeServos(ids=(1, 2))
    try:
        with pytest.raises(Xm430BusError, match=r"servo 3 \(joint3\): no reply to PING") as info:
            Xm430Bus(config(fake)).open()
        assert info.value.servo_id == 3
    finally:
        fake.close()


def test_a_latched_hardware_error_refuses_start_up_unless_reboot_on_error(
        fake: FakeServos) -> None:
    fake.inject_hardware_error(2, 0x20)
    with pytest.raises(Xm430BusError, match=r"servo 2 .*Hardware Error Status \(70\) = 0x20 "
                                            r"\(overload\) at start-up, latched until "
                                            r"REBOOT") as info:
        Xm430Bus(config(fake)).open()
    assert info.value.register is HARDWARE_ERROR_STATUS
    assert (REBOOT, 2) not in fake.instructions
    with Xm430Bus(config(fake, reboot_on_error=True)) as bus:
        assert (REBOOT, 2) in fake.instructions
        assert fake.tables[2][70] == 0 and fake.tables[2][64] == 1
        assert bus.state().reboots == 1


def test_a_joint_outside_its_limits_at_start_up_is_refused(fake: FakeServos) -> None:
    fake.set_feedback(2, 0, 0, 2048 - 600)  # η2 = -0.92 rad < -0.7
    with pytest.raises(Xm430BusError, match=r"servo 2 \(joint2\): η = -0.920 rad at start-up"):
        Xm430Bus(config(fake)).open()
    assert torque_off_everywhere(fake)


def test_fast_sync_read_is_used_when_answered_and_dropped_when_not() -> None:
    for supported in (True, False):
        fake = FakeServos(fast=supported)
        try:
            fake.set_feedback(3, -7, 11, 2048 + 100)
            with Xm430Bus(config(fake, use_fast_sync_read=True)) as bus:
                assert bus.state().fast_sync_read is supported
                fake.sync_reads.clear()
                reading = bus.cycle([0.0, 0.0, 0.0])
                assert fake.sync_reads[0][0] == (FAST_SYNC_READ if supported else SYNC_READ)
                assert not any(reading.stale)
                assert reading.eta_rad[2] == pytest.approx(100 * RAD_PER_TICK)
                assert reading.eta_dot_rad_s[2] == pytest.approx(11 * VELOCITY_RAD_S_PER_LSB)
                assert reading.current_A[2] == pytest.approx(-7 * CURRENT_A_PER_LSB)
                if supported:  # one silent servo fails the whole fast read: sync read again
                    fake.mute.add(2)
                    fake.sync_reads.clear()
                    assert bus.cycle([0.0, 0.0, 0.0]).stale == (False, True, False)
                    assert [(inst, ids) for inst, _a, ids in fake.sync_reads[:2]] == \
                        [(FAST_SYNC_READ, [1, 2, 3]), (SYNC_READ, [1, 2, 3])]
        finally:
            fake.close()


# --- units, signs, round trip ----------------------------------------------------------------

def test_units_and_signs_through_a_cycle(fake: FakeServos) -> None:
    fake.echo_current = False
    fake.set_feedback(1, -100, -50, 2048 + 512)
    fake.set_feedback(2, -100, -50, 1000 - 1024)
    fake.set_feedback(3, 37, 3, 99)  # the count restarted within one turn: zero 4000 → -96
    cfg = config(fake, joints=joints(j1={"direction": -1, "zero_offset_ticks": 1000},
                                     j2={"zero_offset_ticks": 4000}))
    with Xm430Bus(cfg) as bus:
        r = bus.cycle([0.0, 0.0, 0.0])
        w = 0.229 * 2 * math.pi / 60
        assert r.eta_rad == pytest.approx([math.pi / 4, math.pi / 2, 195 * 2 * math.pi / 4096])
        assert r.eta_dot_rad_s == pytest.approx([-50 * w, 50 * w, 3 * w])
        assert r.current_A == pytest.approx([-0.269, 0.269, 37 * 0.00269])
        model = ServoModel(ServoModelConfig())
        assert r.tau_est_Nm == pytest.approx([model.torque_Nm(c) for c in r.current_A])
        assert r.tau_est_Nm[0] < 0 < r.tau_est_Nm[1]
        assert r.names == ("joint1", "joint2", "joint3") and r.ok


def test_position_wraps_around_the_32_bit_count(fake: FakeServos) -> None:
    start = 2**31 - 16  # the largest counts a signed 32-bit register holds
    fake.set_feedback(1, 0, 0, start)
    cfg = config(fake, joints=joints(j0={"zero_offset_ticks": start % 4096}))
    with Xm430Bus(cfg) as bus:
        assert bus.cycle([0.0, 0.0, 0.0]).eta_rad[0] == pytest.approx(0.0)
        fake.set_feedback(1, 0, 0, start + 32)  # wraps to -2**31 + 16
        assert fake.get(1, 132, 4) < 0
        assert bus.cycle([0.0, 0.0, 0.0]).eta_rad[0] == pytest.approx(32 * RAD_PER_TICK)
        fake.set_feedback(1, 0, 0, start - 32)  # and back
        assert bus.cycle([0.0, 0.0, 0.0]).eta_rad[0] == pytest.approx(-32 * RAD_PER_TICK)


def test_torque_current_torque_round_trip_and_clamp(fake: FakeServos) -> None:
    cfg = config(fake, joints=joints(j1={"direction": -1}))
    with Xm430Bus(cfg) as bus:
        tau = [1.0, -0.5, 0.02]
        r = bus.cycle(tau)
        # by hand: I = (|τ| + 0.221)/1.769 outside the blend, I = τ·I_b/τ_b inside
        assert fake.get(1, 102, 2) == round((1.0 + 0.221) / 1.769 / 0.00269)  # 257
        assert fake.get(2, 102, 2) == round((0.5 + 0.221) / 1.769 / 0.00269)  # +152: d = -1
        assert fake.get(3, 102, 2) == round(0.02 * (0.271 / 1.769) / 0.05 / 0.00269)  # 23
        assert r.current_cmd_A == pytest.approx([257 * 0.00269, -152 * 0.00269, 23 * 0.00269])
        back = bus.cycle(tau).tau_est_Nm  # Present Current now follows Goal Current
        half_lsb_Nm = 1.769 * CURRENT_A_PER_LSB / 2
        assert np.all(np.abs(back - tau) <= half_lsb_Nm + 1e-12)
        bus.cycle([10.0, -10.0, -10.0])
        assert [fake.get(i, 102, 2) for i in (1, 2, 3)] == [LIMIT_LSB, LIMIT_LSB, -LIMIT_LSB]
        state = bus.state()
        assert state.clamped_commands == 3 and state.nonfinite_commands == 0


def test_a_controller_passed_to_cycle_sees_this_cycles_reading_and_its_torque_goes_out(
        fake: FakeServos) -> None:
    seen = []

    def control(reading):
        seen.append(reading)
        return [1.0, -0.5, 0.0]

    with Xm430Bus(config(fake)) as bus:
        first = bus.cycle(control)
        assert len(seen) == 1 and seen[0].stamp_s == first.stamp_s
        np.testing.assert_array_equal(seen[0].eta_rad, first.eta_rad)
        assert np.all(np.isnan(seen[0].current_cmd_A))  # nothing written yet when it runs
        assert fake.get(1, 102, 2) == 257 and fake.get(2, 102, 2) == -152  # same cycle
        assert first.current_cmd_A == pytest.approx([257 * 0.00269, -152 * 0.00269, 0.0])
        with pytest.raises(ValueError, match="shape"):
            bus.cycle(lambda r: [0.0])


def test_a_non_finite_torque_is_never_written(fake: FakeServos) -> None:
    with Xm430Bus(config(fake)) as bus:
        bus.cycle([1.0, 1.0, 1.0])
        assert all(fake.get(i, 102, 2) == 257 for i in (1, 2, 3))
        r = bus.cycle([math.nan, 0.5, math.inf])
        assert [fake.get(i, 102, 2) for i in (1, 2, 3)] == [0, 152, 0]
        assert r.current_cmd_A[0] == 0.0 and r.current_cmd_A[2] == 0.0
        assert bus.state().nonfinite_commands == 2
        with pytest.raises(ValueError, match="shape"):
            bus.cycle([0.0, 0.0])


# --- faults ----------------------------------------------------------------------------------

def test_a_missing_reply_is_retried_once_then_the_joint_is_stale(fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1)) as bus:
        fake.set_feedback(2, 0, 0, 2048 + 100)
        first = bus.cycle([0.0, 0.0, 0.0])
        fake.drop[2] = 1
        fake.sync_reads.clear()
        r = bus.cycle([0.0, 0.0, 0.0])
        assert [ids for _inst, _a, ids in fake.sync_reads] == [[1, 2, 3], [2]]
        assert not any(r.stale) and bus.state().read_retries == 1

        fake.corrupt[3] = 1
        assert not any(bus.cycle([0.0, 0.0, 0.0]).stale)

        fake.drop[2] = 2
        fake.set_feedback(2, 0, 0, 2048 + 200)  # not seen: the joint keeps its last value
        r = bus.cycle([0.0, 0.0, 0.0])
        assert r.stale == (False, True, False)
        assert r.eta_rad[1] == first.eta_rad[1] and r.age_s[1] > 0.0
        state = bus.state()
        assert state.consecutive_failures == (0, 1, 0) and state.failures == (0, 1, 0)
        assert "no status packet" in state.last_failure[1]
        r = bus.cycle([0.0, 0.0, 0.0])
        assert not any(r.stale) and r.eta_rad[1] == pytest.approx(200 * RAD_PER_TICK)
        assert bus.state().consecutive_failures == (0, 0, 0)


def test_n_consecutive_failures_stop_every_servo(fake: FakeServos) -> None:
    with Xm430Bus(config(fake, max_consecutive_failures=3)) as bus:
        bus.cycle([1.0, 1.0, 1.0])
        fake.mute.add(2)
        assert bus.cycle([1.0, 1.0, 1.0]).stale == (False, True, False)
        bus.cycle([1.0, 1.0, 1.0])
        with pytest.raises(Xm430BusError, match=r"servo 2 \(joint2\): no valid status packet .* "
                                                r"in 3 consecutive cycles") as info:
            bus.cycle([1.0, 1.0, 1.0])
        assert info.value.servo_id == 2
        assert torque_off_everywhere(fake)  # the mute servo hears the writes too
        assert not bus.is_open
        with pytest.raises(Xm430BusError, match="stopped after"):
            bus.cycle([0.0, 0.0, 0.0])


def test_leaving_the_safety_limits_stops_every_servo(fake: FakeServos) -> None:
    with Xm430Bus(config(fake)) as bus:
        bus.cycle([0.5, 0.5, 0.5])
        fake.set_feedback(3, 0, 0, 2048 + 1500)  # 2.30 rad > 2.2
        with pytest.raises(Xm430BusError, match=r"servo 3 \(joint3\): η = 2.301 rad outside"):
            bus.cycle([0.5, 0.5, 0.5])
        assert torque_off_everywhere(fake)


def test_a_hardware_error_is_decoded_and_reported(fake: FakeServos,
                                                  caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING), Xm430Bus(config(fake, error_poll_hz=0.1)) as bus:
        bus.cycle([0.0, 0.0, 0.0])
        fake.inject_hardware_error(3, 0x24)
        bus.cycle([0.0, 0.0, 0.0])  # its status packet carries Alert: the poll runs at once
        r = bus.cycle([0.0, 0.0, 0.0])
        assert r.hardware_error == (0, 0, 0x24) and not r.ok
        assert decode_hardware_error(r.hardware_error[2]) == ("overheating", "overload")
        state = bus.state()
        assert state.alerts >= 1 and state.torque_enabled == (True, True, False)
        assert "servo 3 (joint3): Hardware Error Status (70) = 0x24 (overheating, overload)" \
            in caplog.text
        assert (REBOOT, 3) not in fake.instructions


def test_the_periodic_poll_re_arms_a_tripped_watchdog_without_reboot(
        fake: FakeServos, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING), Xm430Bus(config(fake, error_poll_hz=50.0)) as bus:
        fake.tables[1][98] = 0xFF  # tripped: the servo stopped, its goal read-only
        time.sleep(0.03)
        bus.cycle([0.0, 0.0, 0.0])
        assert fake.written(1, 98)[-2:] == [0, WATCHDOG] and fake.tables[1][98] == WATCHDOG
        state = bus.state()
        assert state.watchdog_rearms == 1 and state.watchdog_tripped == (False, False, False)
        assert (REBOOT, 1) not in fake.instructions
        assert any("servo 1 (joint1): Bus Watchdog (98) tripped" in e.text and "re-armed" in e.text
                   for e in state.events)
        assert "servo 1 (joint1): Bus Watchdog (98) tripped" in caplog.text
        bus.cycle([1.0, 1.0, 1.0])
        assert fake.get(1, 102, 2) == 257  # the goal is writable again


def test_a_host_stall_longer_than_half_the_watchdog_polls_at_once(fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1)) as bus:  # no periodic poll in this test
        bus.cycle([0.0, 0.0, 0.0])
        polls = bus.state().error_polls
        time.sleep(0.01)
        bus.cycle([0.0, 0.0, 0.0])
        assert bus.state().error_polls == polls  # 10 ms: no reason to look
        for t in fake.tables.values():
            t[98] = 0xFF  # what a 100 ms watchdog does while the host is stopped
        time.sleep(0.12)
        bus.cycle([0.5, 0.5, 0.5])
        state = bus.state()
        assert state.error_polls == polls + 1 and state.watchdog_rearms == 3
        assert all(fake.tables[i][98] == WATCHDOG for i in (1, 2, 3))
        assert any("silence of the host since the last poll: 0.1" in e.text for e in state.events)
        bus.cycle([0.5, 0.5, 0.5])
        assert all(fake.get(i, 102, 2) > 0 for i in (1, 2, 3)) and bus.cycle([0.5] * 3).ok


def test_reboot_on_error_reboots_and_reconfigures(fake: FakeServos) -> None:
    fake.set_feedback(3, 0, 0, 65)
    cfg = config(fake, reboot_on_error=True, error_poll_hz=0.1,
                 joints=joints(j2={"zero_offset_ticks": 0}))
    with Xm430Bus(cfg) as bus:
        assert bus.cycle([0.3, 0.3, 0.3]).eta_rad[2] == pytest.approx(65 * RAD_PER_TICK)
        fake.set_feedback(3, 0, 0, -65)  # multi-turn count below 0; 4031 after a reboot
        assert bus.cycle([0.3, 0.3, 0.3]).eta_rad[2] == pytest.approx(-65 * RAD_PER_TICK)
        fake.inject_hardware_error(3, 0x20)
        fake.writes.clear()
        bus.cycle([0.3, 0.3, 0.3])
        assert (REBOOT, 3) in fake.instructions and fake.get(3, 132, 4) == 4031
        sequence = [(a, v) for i, a, v, kind in fake.writes if i == 3 and kind == "write"]
        assert sequence == [(64, 0), (9, 0), (11, 0), (38, LIMIT_LSB), (98, 0), (98, WATCHDOG),
                            (102, 0), (64, 1)]
        state = bus.state()
        assert state.reboots == 1 and state.recoveries == 1 and state.hardware_error == (0, 0, 0)
        r = bus.cycle([0.3, 0.3, 0.3])
        assert r.ok and r.eta_rad[2] == pytest.approx(-65 * RAD_PER_TICK)
        assert fake.tables[3][64] == 1 and fake.get(3, 102, 2) > 0


def configure_writes() -> list[tuple[int, int]]:
    """The acknowledged writes of the start-up configuration and torque on, in order."""
    return [(64, 0), (9, 0), (11, 0), (38, LIMIT_LSB), (98, 0), (98, WATCHDOG), (102, 0),
            (64, 1)]


def test_a_restarted_servo_is_seen_in_the_cycle_it_answers_and_recovered(
        fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1)) as bus:
        for _ in range(3):
            bus.cycle([0.3, 0.3, 0.3])
            time.sleep(0.01)
        fake.writes.clear()
        fake.restart(2)  # power lost and back: RAM zero, tick from 0
        r = bus.cycle([0.3, 0.3, 0.3])
        state = bus.state()
        assert state.restarts == 1 and state.recoveries == 1
        assert [(a, v) for i, a, v, kind in fake.writes if i == 2 and kind == "write"] == \
            configure_writes()
        assert fake.tables[2][64] == 1 and fake.tables[2][98] == WATCHDOG
        assert r.torque_enabled == (True, True, True) and not any(r.restarted)
        texts = [e.text for e in state.events]
        assert any("servo 2 (joint2): torque off: servo restarted (Realtime Tick (120) "
                   "restarted" in t for t in texts)
        assert any("servo 2 (joint2): recovered after its restart" in t for t in texts)
        assert bus.cycle([0.3, 0.3, 0.3]).ok and fake.get(2, 102, 2) > 0


def test_without_recover_power_loss_a_restarted_servo_stays_limp_and_reported(
        fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1, recover_power_loss=False)) as bus:
        bus.cycle([0.3, 0.3, 0.3])
        time.sleep(0.01)
        fake.writes.clear()
        fake.restart(3)
        r = bus.cycle([0.3, 0.3, 0.3])
        assert r.restarted == (False, False, True) and r.torque_enabled == (True, True, False)
        assert not r.ok
        for _ in range(3):
            r = bus.cycle([0.3, 0.3, 0.3])
        assert r.restarted[2] and fake.tables[3][64] == 0  # never torqued on behind our back
        assert (3, 64, 1) not in [w[:3] for w in fake.writes]
        problems = bus.state().problems
        assert [(p.name, p.severe) for p in problems] == [("joint3", True)]
        assert problems[0].text.startswith("joint3 (servo 3): torque off: servo restarted")
        assert "recover_power_loss is false" in problems[0].text
        bus.disable_torque()
        fake.set(3, 102, 2, LIMIT_LSB)  # what the XM430 has after a power-on
        bus.enable_torque()  # the next torque-on configures it again, Goal Current 0 first
        assert fake.get(3, 102, 2) == 0 and fake.tables[3][64] == 1
        assert bus.cycle([0.3, 0.3, 0.3]).ok and not bus.state().problems


def test_a_standing_realtime_tick_is_checked_and_is_no_restart_if_the_ram_is_intact(
        fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1)) as bus:
        bus.cycle([0.0, 0.0, 0.0])
        fake.tick_runs = False  # a servo whose tick misbehaves, its RAM as written
        for _ in range(3):
            time.sleep(0.1)
            assert bus.cycle([0.0, 0.0, 0.0]).ok
        state = bus.state()
        assert state.tick_false_alarms >= 3 and state.restarts == 0


def test_the_poll_sees_a_restart_the_tick_missed(fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=20.0, recover_power_loss=False)) as bus:
        bus.cycle([0.0, 0.0, 0.0])
        booted = fake.booted[1]
        fake.restart(1)
        fake.booted[1] = booted  # by chance the tick goes on as before
        deadline = time.monotonic() + 1.0
        while not bus.cycle([0.0, 0.0, 0.0]).restarted[0]:
            assert time.monotonic() < deadline, "restart not seen"
            time.sleep(0.01)
        assert "Bus Watchdog (98) reads 0" in bus.state().problems[0].text


def test_an_error_outside_the_shutdown_set_is_reported_and_the_servo_still_commanded(
        fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1, reboot_on_error=True)) as bus:
        bus.cycle([0.0, 0.0, 0.0])
        fake.inject_hardware_error(1, 0x01)  # input voltage: not in Shutdown 0x34
        assert fake.tables[1][64] == 1
        bus.cycle([0.0, 0.0, 0.0])  # Alert: the poll runs
        polls = bus.state().error_polls
        for _ in range(10):  # every reply still carries Alert: no poll in every cycle
            r = bus.cycle([1.0, 1.0, 1.0])
        assert bus.state().error_polls == polls
        assert r.hardware_error == (0x01, 0, 0) and r.torque_enabled == (True, True, True)
        assert fake.get(1, 102, 2) == 257  # still commanded
        assert (REBOOT, 1) not in fake.instructions  # even with reboot_on_error
        problems = bus.state().problems
        assert [(p.name, p.severe) for p in problems] == [("joint1", False)]
        assert "0x01 (input voltage), not in its Shutdown (63) set 0x34: torque stays on" in \
            problems[0].text


def test_an_error_outside_the_shutdown_set_does_not_refuse_the_start_up(
        fake: FakeServos) -> None:
    fake.inject_hardware_error(3, 0x01)
    with Xm430Bus(config(fake)) as bus:
        assert fake.tables[3][64] == 1 and bus.state().hardware_error == (0, 0, 0x01)
        assert any("at start-up, not in its Shutdown (63) set" in e.text
                   for e in bus.state().events)


def test_torque_on_is_refused_for_a_latched_shutdown_error(fake: FakeServos) -> None:
    bus = Xm430Bus(config(fake))
    try:
        bus.open(torque=False)
        fake.inject_hardware_error(2, 0x20)
        with pytest.raises(Xm430BusError, match=r"servo 2 \(joint2\): Hardware Error Status "
                                                r"\(70\) = 0x20 \(overload\) before Torque "
                                                r"Enable, latched until REBOOT"):
            bus.enable_torque()
        assert torque_off_everywhere(fake) and bus.is_open
    finally:
        bus.close()


def test_a_saturated_current_limit_is_reported_after_the_threshold(fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1, saturation_report_s=0.2)) as bus:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.1:
            bus.cycle([0.0, 10.0, 0.0])
        assert not bus.state().problems  # saturated, not yet for long
        while time.monotonic() - t0 < 0.3:
            r = bus.cycle([0.0, 10.0, 0.0])
        assert r.saturated_s[1] > 0.2 and r.saturated_s[0] == 0.0
        problems = bus.state().problems
        assert [(p.name, p.severe) for p in problems] == [("joint2", False)]
        assert problems[0].text.startswith("joint2 (servo 2): current limit saturated for 0.")
        assert fake.get(2, 102, 2) == LIMIT_LSB and bus.is_open  # the bus keeps running
        bus.cycle([0.0, 0.5, 0.0])
        assert not bus.state().problems
        assert any("no longer saturated" in e.text for e in bus.state().events)


def test_crc_errors_are_counted(fake: FakeServos) -> None:
    with Xm430Bus(config(fake, error_poll_hz=0.1)) as bus:
        fake.corrupt[3] = 1
        fake.corrupt[1] = 1
        assert not any(bus.cycle([0.0, 0.0, 0.0]).stale)
        state = bus.state()
        assert state.corrupt_replies == 2 and state.read_retries == 1


def test_the_runner_asks_for_sched_fifo_and_warns_once_when_refused(
        fake: FakeServos, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING), running(fake, realtime_priority=10) as runner:
        wait_for(lambda: runner.state().cycles > 3)
        policy = os.sched_getscheduler(runner._thread.native_id)
        refused = runner.state().realtime_refused
        if policy == os.SCHED_FIFO:  # allowed here (CAP_SYS_NICE / RLIMIT_RTPRIO)
            assert refused is None
        else:
            assert refused is not None and "SCHED_FIFO 10 refused" in refused
            assert caplog.text.count("SCHED_FIFO 10 refused") == 1


# --- shutdown --------------------------------------------------------------------------------

def test_close_writes_goal_current_zero_then_torque_off(fake: FakeServos) -> None:
    bus = Xm430Bus(config(fake))
    bus.open()
    bus.cycle([1.0, -1.0, 0.5])
    fake.writes.clear()
    bus.close()
    acknowledged = [(i, a, v) for i, a, v, kind in fake.writes if kind == "write"]
    assert acknowledged == [(1, 102, 0), (2, 102, 0), (3, 102, 0),
                            (1, 64, 0), (2, 64, 0), (3, 64, 0)]
    assert [w[:3] for w in fake.writes if w[3] == "sync_write"] == \
        [(1, 102, 0), (2, 102, 0), (3, 102, 0)]
    assert fake.writes[0][3] == "sync_write"  # the one-packet Goal Current 0 comes first
    assert torque_off_everywhere(fake) and not bus.is_open
    bus.close()  # idempotent


def test_shutdown_on_keyboard_interrupt_in_the_owner_thread(fake: FakeServos) -> None:
    with pytest.raises(KeyboardInterrupt), Xm430Bus(config(fake)) as bus:
        bus.cycle([1.0, 1.0, 1.0])
        raise KeyboardInterrupt
    assert torque_off_everywhere(fake)


def test_the_bus_refuses_calls_from_another_thread(fake: FakeServos) -> None:
    with Xm430Bus(config(fake)) as bus:
        errors = []

        def other() -> None:
            try:
                bus.cycle([0.0, 0.0, 0.0])
            except Xm430BusError as err:
                errors.append(err)

        thread = threading.Thread(target=other, name="intruder")
        thread.start()
        thread.join()
        assert errors and "thread 'intruder'" in str(errors[0])


# --- the runner ------------------------------------------------------------------------------

def wait_for(predicate, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


@contextlib.contextmanager
def running(fake: FakeServos, **overrides) -> Iterator[Xm430BusRunner]:
    runner = Xm430BusRunner(Xm430Bus(config(fake, **overrides)), rate_hz=100.0)
    runner.start()
    try:
        yield runner
    finally:
        runner.stop()


def test_runner_cycles_with_the_newest_command_then_zero_after_the_timeout(
        fake: FakeServos) -> None:
    with running(fake) as runner:
        assert runner.running
        runner.set_torque([1.0, 1.0, 1.0])
        wait_for(lambda: fake.get(1, 102, 2) == 257)
        wait_for(lambda: (r := runner.latest()) is not None and
                 r.tau_est_Nm[0] == pytest.approx(1.0, abs=0.003))
        wait_for(lambda: fake.get(1, 102, 2) == 0)  # no new command for 0.1 s
        state = runner.state()
        assert state.command_timeouts == 1 and state.cycles >= 3 and state.bus.open
        with pytest.raises(ValueError, match="shape"):
            runner.set_torque([1.0])
    assert torque_off_everywhere(fake)
    assert runner.last_error is None and not runner.running


def test_runner_shuts_down_on_keyboard_interrupt_mid_cycle(fake: FakeServos) -> None:
    with running(fake) as runner:
        runner.set_torque([1.0, -1.0, 1.0])
        wait_for(lambda: fake.get(2, 102, 2) == -257)
        runner.command_timeout_s = None
        arrived, release = threading.Event(), threading.Event()
        fake.hold = (arrived, release)  # the next sync read waits: the thread is in rxPacket
        assert arrived.wait(2.0)
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(runner._thread.ident),
                                                   ctypes.py_object(KeyboardInterrupt))
        release.set()
        runner._thread.join(3.0)
        assert isinstance(runner.last_error, KeyboardInterrupt)
        assert not runner.running
    assert torque_off_everywhere(fake)


def test_runner_stops_the_bus_on_a_bus_error(fake: FakeServos) -> None:
    with running(fake, max_consecutive_failures=2) as runner:
        runner.command_timeout_s = None
        runner.set_torque([0.5, 0.5, 0.5])
        wait_for(lambda: fake.get(1, 102, 2) > 0)
        fake.mute.add(1)
        wait_for(lambda: not runner.running)
        assert isinstance(runner.last_error, Xm430BusError)
        assert runner.last_error.servo_id == 1
        runner._thread.join(2.0)
    assert torque_off_everywhere(fake)


def test_runner_start_raises_the_start_up_error() -> None:
    fake = FakeServos(models={3: 1030})
    try:
        runner = Xm430BusRunner(Xm430Bus(config(fake)))
        with pytest.raises(Xm430BusError, match=r"servo 3 .*Model Number"):
            runner.start()
        assert not runner.running
    finally:
        fake.close()


def test_a_second_driver_on_the_same_port_is_refused(fake: FakeServos) -> None:
    """One driver per bus (flock on the port): a second arm controller started by mistake
    must not write Goal Currents beside the first."""
    with Xm430Bus(config(fake)) as first:
        second = Xm430Bus(config(fake))
        with pytest.raises(Xm430BusError, match="in use by another process"):
            second.open()
        assert first.is_open
