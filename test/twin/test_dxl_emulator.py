"""The XM430 bus emulator against the real dynamixel_sdk (PortHandler on the emulator's pty)."""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator

import numpy as np
import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load
from aerial_manip_ros.twin import dxl_protocol as dxl
from aerial_manip_ros.twin.dxl_emulator import (
    VELOCITY_LSB_RAD_S,
    DxlBusEmulator,
    DxlBusEmulatorConfig,
    DxlWrite,
)
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.realtime import RealtimeTwin

# Real time on a shared 2-core machine: a reply can miss its window when the host stalls (up to
# ~150 ms seen here); such a test is retried, never loosened.
pytestmark = [pytest.mark.twin, pytest.mark.flaky(reruns=2)]

# Control table addresses (XM430-W350, e-manual).
MODEL_NUMBER, RETURN_DELAY, OPERATING_MODE, CURRENT_LIMIT = 0, 9, 11, 38
TORQUE_ENABLE, LED, STATUS_RETURN_LEVEL, HW_ERROR = 64, 65, 68, 70
BUS_WATCHDOG, GOAL_CURRENT, GOAL_POSITION = 98, 102, 116
PRESENT_CURRENT, PRESENT_VELOCITY, PRESENT_POSITION = 126, 128, 132
BAUD_RATE = 8
OVERLOAD = 0x20
JOINTS = {1: (0, 2048, 1), 2: (1, 1024, -1), 3: (2, 3072, 1)}
TICKS_PER_RAD = 4096 / (2 * math.pi)


def s16(value: int) -> int:
    return value - (1 << 16) if value & 0x8000 else value


def s32(value: int) -> int:
    return value - (1 << 32) if value & 0x80000000 else value


class Host:
    """The real SDK on the emulator's pty: PortHandler + Protocol 2.0 packet handler."""

    def __init__(self, emu: DxlBusEmulator, baud_bps: int = 1_000_000) -> None:
        self.port = PortHandler(emu.port_path)
        assert self.port.openPort() and self.port.setBaudRate(baud_bps)
        self.ph = PacketHandler(2.0)

    def write(self, dxl_id: int, address: int, size: int, value: int) -> tuple[int, int]:
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}
        return fn[size](self.port, dxl_id, address, value % (1 << (8 * size)))

    def read(self, dxl_id: int, address: int, size: int) -> tuple[int, int, int]:
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}
        return fn[size](self.port, dxl_id, address)

    def ok_write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        assert self.write(dxl_id, address, size, value) == (COMM_SUCCESS, 0)

    def ok_read(self, dxl_id: int, address: int, size: int) -> int:
        value, result, error = self.read(dxl_id, address, size)
        assert (result, error) == (COMM_SUCCESS, 0)
        return value

    def raw(self, packet: bytes, wait_s: float = 0.05) -> list[dxl.Packet]:
        """Send ``packet`` and return the status packets received within ``wait_s``."""
        self.port.clearPort()
        self.port.writePort(packet)
        deadline, data = time.monotonic() + wait_s, b""
        while time.monotonic() < deadline:
            data += self.port.readPort(4096)
            time.sleep(0.001)
        return dxl.PacketParser(byte_timeout_s=math.inf).feed(data)

    def close(self) -> None:
        self.port.closePort()


def current_mode_torque_on(host: Host, dxl_id: int, goal: int = 0) -> None:
    host.ok_write(dxl_id, OPERATING_MODE, 1, 0)
    host.ok_write(dxl_id, GOAL_CURRENT, 2, goal)
    host.ok_write(dxl_id, TORQUE_ENABLE, 1, 1)


@pytest.fixture
def emu() -> Iterator[DxlBusEmulator]:
    emulator = DxlBusEmulator(DxlBusEmulatorConfig(return_delay_time=0), None, JOINTS)
    with emulator:
        yield emulator


@pytest.fixture
def host(emu: DxlBusEmulator) -> Iterator[Host]:
    h = Host(emu)
    yield h
    h.close()


def test_config_is_validated_and_the_joint_map_too():
    with pytest.raises(ConfigError, match="operating_mode"):
        load(DxlBusEmulatorConfig, {"operating_mode": 2}, "")
    with pytest.raises(ConfigError, match="baud_rate"):
        load(DxlBusEmulatorConfig, {"baud_rate": 8}, "")
    cfg = DxlBusEmulatorConfig()
    with pytest.raises(ValueError, match="direction"):
        DxlBusEmulator(cfg, None, {1: (0, 0, 2)})
    with pytest.raises(ValueError, match="same joint"):
        DxlBusEmulator(cfg, None, {1: (0, 0, 1), 2: (0, 0, 1)})
    with pytest.raises(ValueError, match="id"):
        DxlBusEmulator(cfg, None, {253: (0, 0, 1)})
    with pytest.raises(RuntimeError, match="not started"):
        _ = DxlBusEmulator(cfg, None, {1: (0, 0, 1)}).port_path


def test_true_torque_curve_is_odd_saturates_and_differs_from_the_host_fit():
    cfg = DxlBusEmulatorConfig()
    current = np.linspace(-3.2, 3.2, 641).tolist()
    tau = np.array([cfg.true_torque_Nm(i) for i in current])
    np.testing.assert_array_equal(tau, [-cfg.true_torque_Nm(-i) for i in current])
    assert cfg.true_torque_Nm(0.1) == 0.0  # below the friction threshold
    assert cfg.true_torque_Nm(1.0) == pytest.approx(1.60)
    assert np.max(np.abs(tau)) == pytest.approx(4.1)
    host_fit = 1.769 * 1.0 - 0.221
    assert 0.0 < abs(cfg.true_torque_Nm(1.0) - host_fit) < 0.1


def test_reading_present_values_leaves_the_settings_version_and_a_write_changes_it(host, emu):
    table = emu._servos[1].table
    version = table.version
    for _ in range(3):
        host.ok_read(1, PRESENT_POSITION, 4)  # the emulator stores the present values
    assert table.version == version  # the motors' torques are not recomputed for reads
    host.ok_write(1, GOAL_CURRENT, 2, 100)
    assert table.version > version


def test_ping_and_broadcast_ping(host, emu):
    assert host.ph.ping(host.port, 1) == (1020, COMM_SUCCESS, 0)
    assert host.ph.ping(host.port, 9)[1] == COMM_RX_TIMEOUT
    found, result = host.ph.broadcastPing(host.port)
    assert result == COMM_SUCCESS and found == {i: [1020, 46] for i in JOINTS}
    # raw: one status packet per servo, in order of id
    replies = host.raw(dxl.encode_packet(dxl.BROADCAST_ID, dxl.PING))
    assert [p.dxl_id for p in replies] == [1, 2, 3] and all(p.crc_ok for p in replies)
    assert emu.status().instructions["ping"] == 4  # every ping on the bus, id 9 too


def test_read_write_and_the_write_log(host, emu):
    assert host.ok_read(1, MODEL_NUMBER, 2) == 1020
    assert host.ok_read(2, RETURN_DELAY, 1) == 0
    host.ok_write(2, LED, 1, 1)
    assert host.ok_read(2, LED, 1) == 1
    assert host.ok_read(3, CURRENT_LIMIT, 2) == 1193
    host.ok_write(3, GOAL_POSITION, 4, 1000)
    assert emu.status().writes == (DxlWrite(2, LED, 1), DxlWrite(3, GOAL_POSITION, 1000))
    # a read across undefined bytes (66, 67) is fine, beyond the table it is an Access Error
    data, result, error = host.ph.readTxRx(host.port, 1, 64, 7)
    assert (result, error) == (COMM_SUCCESS, 0) and len(data) == 7
    assert host.ph.readTxRx(host.port, 1, 660, 4)[1:] == (COMM_SUCCESS, dxl.ERR_ACCESS)


def test_eeprom_is_locked_while_the_torque_is_on(host, emu):
    host.ok_write(1, TORQUE_ENABLE, 1, 1)
    assert host.write(1, OPERATING_MODE, 1, 0) == (COMM_SUCCESS, dxl.ERR_ACCESS)
    assert host.write(1, RETURN_DELAY, 1, 10) == (COMM_SUCCESS, dxl.ERR_ACCESS)
    host.ok_write(1, TORQUE_ENABLE, 1, 0)
    host.ok_write(1, OPERATING_MODE, 1, 0)
    assert emu.status().servos[1].operating_mode == 0
    assert emu.status().errors == {"access": 2}


def test_write_errors_follow_the_protocol(host):
    assert host.write(1, MODEL_NUMBER, 2, 7) == (COMM_SUCCESS, dxl.ERR_ACCESS)  # read only
    assert host.write(1, 66, 1, 0) == (COMM_SUCCESS, dxl.ERR_ACCESS)  # no item there
    assert host.write(1, GOAL_CURRENT, 1, 5) == (COMM_SUCCESS, dxl.ERR_DATA_LENGTH)
    assert host.write(1, TORQUE_ENABLE, 1, 2) == (COMM_SUCCESS, dxl.ERR_DATA_RANGE)
    assert host.write(1, OPERATING_MODE, 1, 2) == (COMM_SUCCESS, dxl.ERR_DATA_RANGE)
    assert host.write(1, GOAL_CURRENT, 2, 1194) == (COMM_SUCCESS, dxl.ERR_DATA_LIMIT)
    assert host.write(1, GOAL_CURRENT, 2, -1194) == (COMM_SUCCESS, dxl.ERR_DATA_LIMIT)
    host.ok_write(1, CURRENT_LIMIT, 2, 400)
    assert host.write(1, GOAL_CURRENT, 2, 401) == (COMM_SUCCESS, dxl.ERR_DATA_LIMIT)
    host.ok_write(1, GOAL_CURRENT, 2, -400)
    assert s16(host.ok_read(1, GOAL_CURRENT, 2)) == -400
    # Goal Position within the position limits in Position Control Mode (the default)
    assert host.write(1, GOAL_POSITION, 4, 4096) == (COMM_SUCCESS, dxl.ERR_DATA_LIMIT)


def test_switching_operating_mode_resets_goal_current_to_the_limit(host, emu):
    host.ok_write(1, CURRENT_LIMIT, 2, 600)
    host.ok_write(1, OPERATING_MODE, 1, 0)
    assert host.ok_read(1, GOAL_CURRENT, 2) == 600
    host.ok_write(1, GOAL_CURRENT, 2, 0)
    host.ok_write(1, OPERATING_MODE, 1, 0)
    assert host.ok_read(1, GOAL_CURRENT, 2) == 600
    assert emu.status().servos[1].goal_current == 600


def test_sync_read_of_the_present_block_of_three_servos(host):
    group = GroupSyncRead(host.port, host.ph, PRESENT_CURRENT, 10)
    for dxl_id in JOINTS:
        assert group.addParam(dxl_id)
    assert group.txRxPacket() == COMM_SUCCESS
    for dxl_id, (_, offset, _) in JOINTS.items():
        assert group.isAvailable(dxl_id, PRESENT_CURRENT, 10)
        assert s32(group.getData(dxl_id, PRESENT_POSITION, 4)) == offset  # joints at rest at 0
        assert s32(group.getData(dxl_id, PRESENT_VELOCITY, 4)) == 0
        assert s16(group.getData(dxl_id, PRESENT_CURRENT, 2)) == 0
    # each servo answers in the order of the id list
    replies = host.raw(dxl.encode_packet(dxl.BROADCAST_ID, dxl.SYNC_READ, bytes(
        (PRESENT_POSITION, 0, 4, 0, 3, 1, 2))))
    assert [p.dxl_id for p in replies] == [3, 1, 2]
    assert [int.from_bytes(p.params[1:], "little") for p in replies] == [3072, 2048, 1024]


def test_sync_write_of_goal_current(host, emu):
    for dxl_id in JOINTS:
        host.ok_write(dxl_id, OPERATING_MODE, 1, 0)
    goals = {1: 100, 2: -200, 3: 0}
    group = GroupSyncWrite(host.port, host.ph, GOAL_CURRENT, 2)
    for dxl_id, goal in goals.items():
        assert group.addParam(dxl_id, list((goal % 65536).to_bytes(2, "little")))
    assert group.txPacket() == COMM_SUCCESS
    time.sleep(0.01)  # no status packet: let the emulator apply it
    servos = emu.status().servos
    assert {i: servos[i].goal_current for i in JOINTS} == goals
    assert s16(host.ok_read(2, GOAL_CURRENT, 2)) == -200
    assert emu.status().writes[-3:] == tuple(DxlWrite(i, GOAL_CURRENT, g) for i, g in goals.items())


def test_fast_sync_read_gives_what_sync_read_gives(host):
    current_mode_torque_on(host, 1, 200)
    time.sleep(0.2)
    host.ok_write(1, GOAL_CURRENT, 2, 0)  # the joint model stops the joint again
    time.sleep(0.3)
    normal = GroupSyncRead(host.port, host.ph, PRESENT_POSITION, 4)
    fast = GroupSyncRead(host.port, host.ph, PRESENT_POSITION, 4)
    for dxl_id in JOINTS:
        normal.addParam(dxl_id)
        fast.addParam(dxl_id)
    assert normal.txRxPacket() == COMM_SUCCESS
    assert fast.fastSyncRead() == COMM_SUCCESS
    for dxl_id in JOINTS:
        assert fast.getData(dxl_id, PRESENT_POSITION, 4) == pytest.approx(
            normal.getData(dxl_id, PRESENT_POSITION, 4), abs=2)
    assert fast.getData(1, PRESENT_POSITION, 4) > 2048 + 20  # servo 1 has turned


def test_fast_sync_read_needs_firmware_45():
    emulator = DxlBusEmulator(DxlBusEmulatorConfig(firmware_version=44, return_delay_time=0),
                              None, JOINTS)
    with emulator:
        host = Host(emulator)
        group = GroupSyncRead(host.port, host.ph, PRESENT_POSITION, 4)
        group.addParam(1)
        assert group.fastSyncRead() != COMM_SUCCESS
        assert group.txRxPacket() == COMM_SUCCESS
        host.close()


def test_reboot_clears_a_latched_hardware_error(host, emu):
    current_mode_torque_on(host, 2, 50)
    emu.raise_hardware_error(2, OVERLOAD)
    model, result, error = host.ph.ping(host.port, 2)
    assert result == COMM_SUCCESS and error & dxl.ALERT
    value, result, error = host.read(2, HW_ERROR, 1)
    assert (value, result, error) == (OVERLOAD, COMM_SUCCESS, dxl.ALERT)
    assert host.read(2, TORQUE_ENABLE, 1)[0] == 0  # Shutdown(63) has the overload bit
    assert emu.status().servos[2].applied_current_A == 0.0
    assert host.write(2, TORQUE_ENABLE, 1, 1) == (COMM_SUCCESS, dxl.ALERT | dxl.ERR_RESULT_FAIL)
    assert host.ph.reboot(host.port, 2) == (COMM_SUCCESS, dxl.ALERT)  # sent before the reboot
    assert host.read(2, HW_ERROR, 1) == (0, COMM_SUCCESS, 0)
    servo = emu.status().servos[2]
    assert not servo.torque_enabled and servo.hardware_error_status == 0
    assert servo.operating_mode == 0  # EEPROM kept, RAM reset
    assert servo.goal_current == 1193
    host.ok_write(2, TORQUE_ENABLE, 1, 1)


def test_injected_faults_are_visible_to_the_sdk(host, emu):
    emu.drop_replies(1)
    assert host.ph.ping(host.port, 1)[1] == COMM_RX_TIMEOUT
    assert host.ph.ping(host.port, 1)[1] == COMM_SUCCESS
    emu.drop_replies(1, count=None)
    assert host.write(1, LED, 1, 1)[0] == COMM_RX_TIMEOUT
    assert host.ph.ping(host.port, 1)[1] == COMM_RX_TIMEOUT
    emu.clear_faults()
    assert host.ok_read(1, LED, 1) == 1  # the write without an answer was executed
    emu.corrupt_replies(2)
    assert host.ph.ping(host.port, 2)[1] == COMM_RX_CORRUPT
    assert host.ph.ping(host.port, 2)[1] == COMM_SUCCESS
    emu.set_present(3, False)
    assert host.ph.ping(host.port, 3)[1] == COMM_RX_TIMEOUT
    assert sorted(host.ph.broadcastPing(host.port)[0]) == [1, 2]
    group = GroupSyncRead(host.port, host.ph, PRESENT_POSITION, 4)
    for dxl_id in JOINTS:
        group.addParam(dxl_id)
    assert group.txRxPacket() == COMM_RX_TIMEOUT
    assert not group.isAvailable(3, PRESENT_POSITION, 4)
    assert group.fastSyncRead() != COMM_SUCCESS
    emu.set_present(3, True)
    emu.corrupt_replies(3)
    assert group.fastSyncRead() == COMM_RX_CORRUPT
    assert group.fastSyncRead() == COMM_SUCCESS
    status = emu.status()
    assert (status.replies_dropped, status.replies_corrupted) == (3, 2)


def test_a_bad_instruction_crc_is_answered_with_a_crc_error(host, emu):
    packet = bytearray(dxl.encode_packet(1, dxl.READ, bytes((MODEL_NUMBER, 0, 2, 0))))
    packet[-1] ^= 0xFF
    (reply,) = host.raw(bytes(packet))
    assert (reply.dxl_id, reply.params) == (1, bytes((dxl.ERR_CRC,)))
    assert emu.status().crc_errors == 1
    (reply,) = host.raw(dxl.encode_packet(1, dxl.CLEAR, bytes((1, 0x44, 0x58, 0x4C, 0x22))))
    assert reply.params == bytes((dxl.ERR_INSTRUCTION,))


def test_status_return_level(host, emu):
    # the new level already governs the answer to the write that sets it
    assert host.write(1, STATUS_RETURN_LEVEL, 1, 0)[0] == COMM_RX_TIMEOUT
    assert host.write(1, LED, 1, 1)[0] == COMM_RX_TIMEOUT
    assert host.read(1, LED, 1)[1] == COMM_RX_TIMEOUT
    assert host.ph.ping(host.port, 1)[1] == COMM_SUCCESS  # PING always answers
    assert emu.status().writes[-1] == DxlWrite(1, LED, 1)
    host.write(1, STATUS_RETURN_LEVEL, 1, 1)
    assert host.ok_read(1, LED, 1) == 1
    assert host.write(1, LED, 1, 0)[0] == COMM_RX_TIMEOUT


def test_bus_watchdog_stops_the_servo_and_locks_the_goal(host, emu):
    current_mode_torque_on(host, 1, 100)
    host.ok_write(1, BUS_WATCHDOG, 1, 5)  # 100 ms
    for _ in range(5):  # talking to the servo keeps it alive
        time.sleep(0.05)
        host.ok_read(1, PRESENT_POSITION, 4)
    assert emu.status().servos[1].applied_current_A == pytest.approx(100 * 2.69e-3)
    time.sleep(0.25)
    assert host.read(1, BUS_WATCHDOG, 1) == (0xFF, COMM_SUCCESS, 0)  # -1: Bus Watchdog Error
    servo = emu.status().servos[1]
    assert servo.bus_watchdog == -1 and servo.applied_current_A == 0.0 and servo.torque_enabled
    assert host.write(1, GOAL_CURRENT, 2, 10) == (COMM_SUCCESS, dxl.ERR_DATA_RANGE)
    host.ok_write(1, BUS_WATCHDOG, 1, 0)
    host.ok_write(1, GOAL_CURRENT, 2, 10)
    assert emu.status().servos[1].applied_current_A == pytest.approx(10 * 2.69e-3)


def test_factory_reset(host, emu):
    host.ok_write(1, RETURN_DELAY, 1, 0)
    host.ok_write(1, OPERATING_MODE, 1, 0)
    (reply,) = host.raw(dxl.encode_packet(1, dxl.FACTORY_RESET, bytes((0x02,))))
    assert reply.params == bytes((0,))
    assert host.ok_read(1, OPERATING_MODE, 1) == 3
    assert host.ok_read(1, RETURN_DELAY, 1) == 250
    assert host.ok_read(1, BAUD_RATE, 1) == 3  # kept by option 0x02
    assert host.raw(dxl.encode_packet(dxl.BROADCAST_ID, dxl.FACTORY_RESET, bytes((0xFF,)))) == []
    assert host.ok_read(2, BAUD_RATE, 1) == 3  # broadcast "reset all" is not executed


def test_the_bus_runs_at_the_hosts_baud_rate(emu):
    host = Host(emu, baud_bps=57_600)
    assert host.ph.ping(host.port, 1)[1] == COMM_RX_TIMEOUT  # the servos are at 1 Mbps
    assert emu.status().host_baud_bps == 57_600
    host.port.setBaudRate(1_000_000)
    host.ok_write(1, BAUD_RATE, 1, 1)  # 57 600 bps from now on
    assert host.ph.ping(host.port, 1)[1] == COMM_RX_TIMEOUT
    host.port.setBaudRate(57_600)
    t0 = time.perf_counter()
    assert host.ph.ping(host.port, 1) == (1020, COMM_SUCCESS, 0)
    elapsed = time.perf_counter() - t0
    assert elapsed >= dxl.wire_time_s(10 + 14, 57_600)  # 4.2 ms of wire time
    host.close()


@pytest.mark.parametrize("return_delay", [0, 250])
def test_wire_time_and_return_delay_are_emulated(return_delay):
    cfg = DxlBusEmulatorConfig(return_delay_time=return_delay)
    with DxlBusEmulator(cfg, None, JOINTS) as emulator:
        host = Host(emulator)
        group = GroupSyncRead(host.port, host.ph, 0, 147)  # the whole table, 3 servos
        for dxl_id in JOINTS:
            group.addParam(dxl_id)
        n_bytes = (14 + 3) + 3 * (11 + 147)
        bound_s = dxl.wire_time_s(n_bytes, 1_000_000) + 3 * return_delay * 2e-6
        for _ in range(10):
            t0 = time.perf_counter()
            assert group.txRxPacket() == COMM_SUCCESS
            elapsed = time.perf_counter() - t0
            assert bound_s <= elapsed < bound_s + 0.03
        host.close()


def test_without_timing_the_answer_comes_at_once():
    cfg = DxlBusEmulatorConfig(baud_rate=0, return_delay_time=250, emulate_timing=False)
    with DxlBusEmulator(cfg, None, JOINTS) as emulator:
        host = Host(emulator, baud_bps=9600)  # a ping would take 25 ms on a 9600 bps wire
        t0 = time.perf_counter()
        for _ in range(10):
            assert host.ph.ping(host.port, 1)[1] == COMM_SUCCESS
        assert (time.perf_counter() - t0) / 10 < 0.4 * dxl.wire_time_s(10 + 14, 9600)
        host.close()


def test_current_mode_moves_the_joint_model(host, emu):
    current_mode_torque_on(host, 2, 150)  # 0.40 A → 0.53 N·m → 1.05 rad/s after ~0.05 s
    time.sleep(0.3)
    velocity = s32(host.ok_read(2, PRESENT_VELOCITY, 4))
    assert velocity * VELOCITY_LSB_RAD_S == pytest.approx(
        float(emu.config.true_torque_Nm(150 * 2.69e-3)) / emu.config.model_damping_Nms_rad,
        rel=0.05)
    assert s32(host.ok_read(2, PRESENT_POSITION, 4)) > 1024 + 100
    assert s16(host.ok_read(2, PRESENT_CURRENT, 2)) == 150
    host.ok_write(2, TORQUE_ENABLE, 1, 0)
    assert host.ok_read(2, PRESENT_CURRENT, 2) == 0


def test_present_position_is_folded_into_one_turn_at_boot_and_reboot():
    with DxlBusEmulator(DxlBusEmulatorConfig(return_delay_time=0), None,
                        {1: (0, 2 * 4096 + 100, 1)}) as emulator:
        host = Host(emulator)
        assert s32(host.ok_read(1, PRESENT_POSITION, 4)) == 100
        current_mode_torque_on(host, 1, -300)  # turn backwards through 0: multi-turn count
        time.sleep(0.4)
        host.ok_write(1, TORQUE_ENABLE, 1, 0)
        turned, previous = s32(host.ok_read(1, PRESENT_POSITION, 4)), None
        while turned != previous:  # the limp joint coasts to rest before the reboot
            time.sleep(0.05)
            previous, turned = turned, s32(host.ok_read(1, PRESENT_POSITION, 4))
        assert turned < -100
        assert host.ph.reboot(host.port, 1) == (COMM_SUCCESS, 0)
        assert s32(host.ok_read(1, PRESENT_POSITION, 4)) == pytest.approx(turned + 4096, abs=5)
        host.close()


@pytest.fixture
def twin_bus() -> Iterator[tuple[RealtimeTwin, DxlBusEmulator, Host]]:
    plant = TwinPlant()
    plant.place(np.zeros(3), 0.0, np.zeros(3), on_ground=True)  # arm hanging straight down
    twin = RealtimeTwin(plant, realtime=True)
    emulator = DxlBusEmulator(DxlBusEmulatorConfig(return_delay_time=0), twin, JOINTS)
    emulator.start()
    twin.start()
    host = Host(emulator)
    yield twin, emulator, host
    host.close()
    emulator.stop()
    twin.stop()


def test_constant_current_swings_the_twin_joint_and_the_readings_follow(twin_bus):
    twin, emu, host = twin_bus
    current_mode_torque_on(host, 2, 120)  # 0.32 A → 0.38 N·m against gravity on joint 2
    time.sleep(1.0)
    # servo 2 is mounted reversed (direction -1): a positive current swings joint 2 negative
    assert twin.snapshot().eta_rad[1] < -0.2
    group = GroupSyncRead(host.port, host.ph, PRESENT_CURRENT, 10)
    for dxl_id in JOINTS:
        group.addParam(dxl_id)
    for _ in range(20):
        before = twin.snapshot()
        assert group.txRxPacket() == COMM_SUCCESS
        after = twin.snapshot()
        for dxl_id, (joint, offset, direction) in JOINTS.items():
            ticks = s32(group.getData(dxl_id, PRESENT_POSITION, 4))
            velocity = s32(group.getData(dxl_id, PRESENT_VELOCITY, 4)) * VELOCITY_LSB_RAD_S
            lo, hi = sorted(offset + direction * TICKS_PER_RAD * s.eta_rad[joint]
                            for s in (before, after))
            assert lo - 2 <= ticks <= hi + 2
            v_lo, v_hi = sorted(direction * s.eta_dot_rad_s[joint] for s in (before, after))
            assert v_lo - 0.05 <= velocity <= v_hi + 0.05
        assert s16(group.getData(2, PRESENT_CURRENT, 2)) == 120
        assert group.getData(1, PRESENT_CURRENT, 2) == 0
        time.sleep(0.02)
    twin.check()
    emu.check()


def test_the_bus_watchdog_expires_on_time_without_polling(host, emu):
    current_mode_torque_on(host, 1, 100)
    sent_s = time.perf_counter()
    host.ok_write(1, BUS_WATCHDOG, 1, 3)  # 60 ms from this, the last instruction for servo 1
    answered_s = time.perf_counter()  # the emulator took the instruction in between
    while emu.status().servos[1].bus_watchdog != -1:
        assert time.perf_counter() - sent_s < 1.0, "the Bus Watchdog never expired"
        time.sleep(0.0005)
    expired_s = time.perf_counter()
    assert expired_s - sent_s >= 0.060, "expired early"
    assert expired_s - answered_s < 0.060 + 0.015  # the thread waits for the deadline, no poll
    assert emu.status().servos[1].applied_current_A == 0.0


def test_twin_joint_torques_follow_every_change_of_the_servos(twin_bus):
    twin, emu, host = twin_bus
    cfg = emu.config
    joint_ids = twin.plant._joint_ids
    applied = []
    twin.add_loop(100.0, lambda t_s, plant: applied.append(plant.data.ctrl[joint_ids].copy()),
                  name="record")

    def torques_after_a_while() -> np.ndarray:
        n = len(applied)
        deadline = time.monotonic() + 2.0
        while len(applied) < n + 3:  # loops run in order: "record" sees the dxl loop's torques
            assert time.monotonic() < deadline
            time.sleep(0.005)
        return applied[-1]

    np.testing.assert_array_equal(torques_after_a_while(), np.zeros(3))
    current_mode_torque_on(host, 3, 500)
    tau_3 = float(cfg.true_torque_Nm(500 * 2.69e-3))  # servo 3: joint 2, direction +1
    np.testing.assert_allclose(torques_after_a_while(), [0.0, 0.0, tau_3])
    host.ok_write(3, GOAL_CURRENT, 2, -300 & 0xFFFF)
    np.testing.assert_allclose(torques_after_a_while(),
                               [0.0, 0.0, float(cfg.true_torque_Nm(-300 * 2.69e-3))])
    current_mode_torque_on(host, 2, 200)  # servo 2: joint 1, direction -1
    np.testing.assert_allclose(torques_after_a_while()[1],
                               -float(cfg.true_torque_Nm(200 * 2.69e-3)))
    emu.raise_hardware_error(3, OVERLOAD)  # a test hook, not a packet: in Shutdown, torque off
    assert torques_after_a_while()[2] == 0.0
    emu.stop()  # an inactive bus applies no torque
    np.testing.assert_array_equal(torques_after_a_while(), np.zeros(3))


# -- the faults of the campaign (inject by name) ----------------------------------------------

REALTIME_TICK, SHUTDOWN, HOMING_OFFSET = 120, 63, 20


def test_inject_refuses_unknown_faults_and_bad_arguments_naming_them(emu):
    for spec, message in [
            ("melt:1", "inject 'melt:1': unknown fault 'melt'"),
            ("overload", "inject 'overload': overload takes 1 argument"),
            ("overload:9", "inject 'overload:9': no servo '9' (servos 1, 2, 3)"),
            ("crc:all:1.5", "inject 'crc:all:1.5': the fraction must be in [0, 1]"),
            ("crc:2:x", "inject 'crc:2:x': the fraction must be in [0, 1]"),
            ("power_loss:2:0", "inject 'power_loss:2:0': the seconds must be in (0, 60]"),
            ("power_loss:2:nan", "inject 'power_loss:2:nan': the seconds"),
            ("replug:2", "inject 'replug:2': servo 2 is not unplugged")]:
        with pytest.raises(ValueError, match=re.escape(message)):
            emu.inject(spec)
    assert emu.inject("crc", "all:0.05") == \
        "every servo: 5 % of the replies with a bad CRC, at random, until clear"
    assert all(s.crc_fraction == 0.05 for s in emu.status().servos.values())


def test_no_reply_and_clear(host, emu):
    assert "servo 1: no reply" in emu.inject("no_reply:1")
    assert host.ph.ping(host.port, 1)[1] == COMM_RX_TIMEOUT
    assert host.write(1, LED, 1, 1)[0] == COMM_RX_TIMEOUT
    assert emu.inject("clear").startswith("every fault cleared")
    assert host.ok_read(1, LED, 1) == 1  # executed though unanswered


def test_a_fraction_of_crc_errors_is_random_and_sustained(host, emu):
    emu.inject("crc:2:0.25")
    results = [host.ph.ping(host.port, 2)[1] for _ in range(200)]
    corrupt = results.count(COMM_RX_CORRUPT)
    assert 25 <= corrupt <= 80 and results.count(COMM_SUCCESS) == 200 - corrupt
    assert all(host.ph.ping(host.port, 1)[1] == COMM_SUCCESS for _ in range(20))  # only 2
    emu.inject("clear")
    assert all(host.ph.ping(host.port, 2)[1] == COMM_SUCCESS for _ in range(20))


def test_an_error_bit_outside_the_shutdown_set_keeps_the_torque_on(host, emu):
    current_mode_torque_on(host, 1, 100)
    assert "not in Shutdown 0x34: torque stays on" in emu.inject("input_voltage:1")
    value, result, error = host.read(1, HW_ERROR, 1)
    assert (value, result, error) == (0x01, COMM_SUCCESS, dxl.ALERT)
    assert host.read(1, TORQUE_ENABLE, 1)[0] == 1
    assert host.write(1, GOAL_CURRENT, 2, 200) == (COMM_SUCCESS, dxl.ALERT)  # still commanded
    assert emu.status().servos[1].applied_current_A == pytest.approx(200 * 2.69e-3)
    assert emu.torque_enabled(1)
    assert "in Shutdown 0x34: torque off" in emu.inject("overload:1")
    assert not emu.torque_enabled(1) and emu.status().servos[1].applied_current_A == 0.0


def test_a_power_loss_silences_the_servo_then_it_restarts_with_its_ram_at_the_defaults(
        host, emu):
    host.ok_write(2, HOMING_OFFSET, 4, 7)  # EEPROM: kept
    current_mode_torque_on(host, 2, 150)
    host.ok_write(2, BUS_WATCHDOG, 1, 25)
    time.sleep(0.4)
    assert host.ok_read(2, REALTIME_TICK, 2) >= 400
    assert "power lost for 0.3 s" in emu.inject("power_loss:2:0.3")
    servo = emu.status().servos[2]
    assert not servo.powered and not servo.torque_enabled and servo.applied_current_A == 0.0
    t0 = time.monotonic()
    assert host.ph.ping(host.port, 2)[1] == COMM_RX_TIMEOUT
    assert host.write(2, LED, 1, 1)[0] == COMM_RX_TIMEOUT  # hears nothing either
    assert host.ph.ping(host.port, 1)[1] == COMM_SUCCESS
    while host.ph.ping(host.port, 2)[1] != COMM_SUCCESS:
        assert time.monotonic() - t0 < 2.0, "the servo did not come back"
    assert time.monotonic() - t0 >= 0.25
    assert host.ok_read(2, REALTIME_TICK, 2) < 100  # counts again from 0
    assert host.ok_read(2, TORQUE_ENABLE, 1) == 0
    assert host.ok_read(2, BUS_WATCHDOG, 1) == 0
    assert host.ok_read(2, GOAL_CURRENT, 2) == 1193  # at Current Limit, as at power-on
    assert host.ok_read(2, LED, 1) == 0  # the write while without power was never heard
    assert host.ok_read(2, OPERATING_MODE, 1) == 0 and host.ok_read(2, HOMING_OFFSET, 4) == 7
    assert host.ok_read(2, SHUTDOWN, 1) == 0x34
    assert emu.status().servos[2].powered


def test_unplug_until_replug(host, emu):
    current_mode_torque_on(host, 3, 100)
    emu.inject("unplug:3")
    time.sleep(0.1)
    assert host.ph.ping(host.port, 3)[1] == COMM_RX_TIMEOUT
    assert not emu.any_torque_enabled()  # (the others were never on)
    assert "plugged in again: restarted" in emu.inject("replug:3")
    assert host.ph.ping(host.port, 3)[1] == COMM_SUCCESS
    assert host.ok_read(3, TORQUE_ENABLE, 1) == 0 and host.ok_read(3, REALTIME_TICK, 2) < 50
    emu.inject("unplug:3")
    emu.inject("clear")  # plugs it in again too
    assert host.ph.ping(host.port, 3)[1] == COMM_SUCCESS


def test_every_goal_current_received_is_summed_up_also_those_refused(host, emu):
    host.ok_write(1, OPERATING_MODE, 1, 0)
    host.ok_write(1, CURRENT_LIMIT, 2, 600)
    for value in (100, -250, 600):
        host.ok_write(1, GOAL_CURRENT, 2, value)
    assert host.write(1, GOAL_CURRENT, 2, 700) == (COMM_SUCCESS, dxl.ERR_DATA_LIMIT)
    group = GroupSyncWrite(host.port, host.ph, GOAL_CURRENT, 2)
    group.addParam(1, list((-601 % 65536).to_bytes(2, "little")))
    group.addParam(2, [5, 0])
    assert group.txPacket() == COMM_SUCCESS
    host.ph.ping(host.port, 1)  # the sync write has been handled
    goals = emu.status().servos
    assert goals[1].goal_currents == (5, -601, 700, 2)
    assert goals[2].goal_currents == (1, 5, 5, 0)
    assert goals[3].goal_currents == (0, None, None, 0)
    assert host.ok_read(1, GOAL_CURRENT, 2) == 600  # the refused ones were not applied
