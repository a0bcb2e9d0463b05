"""The control table of the DYNAMIXEL XM430-W350 (Protocol 2.0), as data, with its write rules.

Addresses, sizes, access, defaults and ranges are the e-manual's
(``docs/en/dxl/x/xm430-w350``, "Control Table of EEPROM Area" / "of RAM Area"). Multi-byte items
are little-endian; signed items are two's complement. The rules of a write, from the e-manual's
Protocol 2.0 error table and the XM430 item descriptions:

- Access Error: a read-only item, a byte that belongs to no item, or an EEPROM item (address < 64)
  while Torque Enable(64) is 1 ("Data in the EEPROM Area can only be written when the value of
  Torque Enable(64) is cleared to '0'").
- Data Length Error: the data covers an item only in part ("when you attempt to only use 2 bytes of
  a item that has been defined as 4 bytes").
- Data Range Error: outside an item's fixed range.
- Data Limit Error: outside a configured limit — Goal PWM(100) beyond ±PWM Limit(36), Goal
  Current(102) beyond ±Current Limit(38), Goal Velocity(104) beyond ±Velocity Limit(44), Goal
  Position(116) outside Min/Max Position Limit(52, 48) in Position Control Mode.

Indirect Address/Data (168..251, 578..661) are not emulated: they read as 0 and refuse writes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from .dxl_protocol import ERR_ACCESS, ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_DATA_RANGE, ERR_NONE

EEPROM_END = 64  # addresses below are EEPROM
TABLE_BYTES = 662  # up to Indirect Data 56 (661); reads beyond are Access Errors

MODEL_NUMBER_XM430_W350 = 1020
CURRENT_LSB_A = 2.69e-3
VELOCITY_LSB_RPM = 0.229
TICKS_PER_REV = 4096
BAUD_RATES_BPS = {0: 9_600, 1: 57_600, 2: 115_200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
                  6: 4_000_000, 7: 4_500_000}
RETURN_DELAY_LSB_S = 2e-6
BUS_WATCHDOG_LSB_S = 0.020
REALTIME_TICK_MODULUS = 32768  # Realtime Tick(120): 0..32767 ms, then 0 again
HARDWARE_ERROR_BITS = {0: "input voltage", 2: "overheating", 3: "motor encoder",
                       4: "electrical shock", 5: "overload"}
"""Hardware Error Status(70) bits by number (the e-manual's names)."""
OPERATING_MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended_position",
                   5: "current_based_position", 16: "pwm"}
MODE_CURRENT = 0
MODE_POSITION = 3


@dataclass(frozen=True)
class ControlItem:
    """One item: ``name`` (snake case of the e-manual's), address and size (bytes), access,
    factory default, two's complement or not, and the fixed range (inclusive) or set of values."""

    address: int
    size: int
    name: str
    writable: bool
    default: int = 0
    signed: bool = False
    lo: int | None = None
    hi: int | None = None
    choices: frozenset[int] | None = None

    def decode(self, data: bytes) -> int:
        return int.from_bytes(data, "little", signed=self.signed)

    def encode(self, value: int) -> bytes:
        bits = 8 * self.size
        return (value % (1 << bits)).to_bytes(self.size, "little")

    def in_range(self, value: int) -> bool:
        if self.choices is not None:
            return value in self.choices
        return (self.lo is None or value >= self.lo) and (self.hi is None or value <= self.hi)


def _rw(address: int, size: int, name: str, default: int = 0, lo: int | None = None,
        hi: int | None = None, *, signed: bool = False,
        choices: frozenset[int] | None = None) -> ControlItem:
    return ControlItem(address, size, name, True, default, signed, lo, hi, choices)


def _r(address: int, size: int, name: str, default: int = 0, *,
       signed: bool = False) -> ControlItem:
    return ControlItem(address, size, name, False, default, signed)


# Drive Mode(10): bit 0 reverse, bit 2 time-based profile, bit 3 torque on by goal update.
_DRIVE_MODES = frozenset(b0 | b2 | b3 for b0 in (0, 1) for b2 in (0, 4) for b3 in (0, 8))

XM430_W350_ITEMS: tuple[ControlItem, ...] = (
    # EEPROM
    _r(0, 2, "model_number", MODEL_NUMBER_XM430_W350),
    _r(2, 4, "model_information"),
    _r(6, 1, "firmware_version"),
    _rw(7, 1, "id", 1, 0, 252),
    _rw(8, 1, "baud_rate", 1, 0, 7),
    _rw(9, 1, "return_delay_time", 250, 0, 254),
    _rw(10, 1, "drive_mode", 0, choices=_DRIVE_MODES),
    _rw(11, 1, "operating_mode", 3, choices=frozenset(OPERATING_MODES)),
    _rw(12, 1, "secondary_id", 255, 0, 255),
    _rw(13, 1, "protocol_type", 2, 2, 2),  # 1 (Protocol 1.0) is not emulated
    _rw(20, 4, "homing_offset", 0, -1_044_479, 1_044_479, signed=True),
    _rw(24, 4, "moving_threshold", 10, 0, 1023),
    _rw(31, 1, "temperature_limit", 80, 0, 100),
    _rw(32, 2, "max_voltage_limit", 160, 95, 160),
    _rw(34, 2, "min_voltage_limit", 95, 95, 160),
    _rw(36, 2, "pwm_limit", 885, 0, 885),
    _rw(38, 2, "current_limit", 1193, 0, 1193),
    _rw(44, 4, "velocity_limit", 200, 0, 1023),
    _rw(48, 4, "max_position_limit", 4095, 0, 4095),
    _rw(52, 4, "min_position_limit", 0, 0, 4095),
    _rw(63, 1, "shutdown", 52, 0, 255),
    # RAM
    _rw(64, 1, "torque_enable", 0, 0, 1),
    _rw(65, 1, "led", 0, 0, 1),
    _rw(68, 1, "status_return_level", 2, 0, 2),
    _r(69, 1, "registered_instruction"),
    _r(70, 1, "hardware_error_status"),
    _rw(76, 2, "velocity_i_gain", 1920, 0, 16383),
    _rw(78, 2, "velocity_p_gain", 100, 0, 16383),
    _rw(80, 2, "position_d_gain", 0, 0, 16383),
    _rw(82, 2, "position_i_gain", 0, 0, 16383),
    _rw(84, 2, "position_p_gain", 800, 0, 16383),
    _rw(88, 2, "feedforward_2nd_gain", 0, 0, 16383),
    _rw(90, 2, "feedforward_1st_gain", 0, 0, 16383),
    _rw(98, 1, "bus_watchdog", 0, 0, 127, signed=True),  # -1: Bus Watchdog Error (set, not written)
    _rw(100, 2, "goal_pwm", signed=True),  # power-on value: PWM Limit(36), see reset_ram
    _rw(102, 2, "goal_current", signed=True),  # power-on value: Current Limit(38)
    _rw(104, 4, "goal_velocity", 0, signed=True),
    _rw(108, 4, "profile_acceleration", 0, 0, 32767),
    _rw(112, 4, "profile_velocity", 0, 0, 32767),
    _rw(116, 4, "goal_position", 0, -1_048_575, 1_048_575, signed=True),
    _r(120, 2, "realtime_tick"),
    _r(122, 1, "moving"),
    _r(123, 1, "moving_status"),
    _r(124, 2, "present_pwm", signed=True),
    _r(126, 2, "present_current", signed=True),
    _r(128, 4, "present_velocity", signed=True),
    _r(132, 4, "present_position", signed=True),
    _r(136, 4, "velocity_trajectory", signed=True),
    _r(140, 4, "position_trajectory", signed=True),
    _r(144, 2, "present_input_voltage"),
    _r(146, 1, "present_temperature"),
)

GOAL_ITEMS = frozenset({"goal_pwm", "goal_current", "goal_velocity", "goal_position"})
"""Read-only while a Bus Watchdog Error is active (writes answer Data Range Error)."""

_SYMMETRIC_LIMITS = {"goal_pwm": "pwm_limit", "goal_current": "current_limit",
                     "goal_velocity": "velocity_limit"}


class ControlTable:
    """The memory of one servo: items by name, reads and checked writes by address.

    ``overrides`` replaces factory defaults (e.g. the EEPROM a rig was configured with); RAM items
    return to their defaults on :meth:`reset_ram`.
    """

    def __init__(self, items: tuple[ControlItem, ...] = XM430_W350_ITEMS,
                 overrides: Mapping[str, int] | None = None) -> None:
        self.items = {item.name: item for item in items}
        self._owner = [None] * TABLE_BYTES
        for item in items:
            for a in range(item.address, item.address + item.size):
                self._owner[a] = item
        unknown = set(overrides or {}) - set(self.items)
        if unknown:
            raise ValueError(f"unknown control table items: {sorted(unknown)}")
        self._defaults = {item.name: item.default for item in items} | dict(overrides or {})
        self._mem = bytearray(TABLE_BYTES)
        self.version = 0
        """Stores of writable items so far (the settings; not the read-only items the servo
        reports, such as its present values): unchanged while no setting is stored."""
        for name, value in self._defaults.items():
            self[name] = value
        self.reset_ram()

    def __getitem__(self, name: str) -> int:
        item = self.items[name]
        return item.decode(self._mem[item.address:item.address + item.size])

    def __setitem__(self, name: str, value: int) -> None:
        """Store ``value`` without any check (the servo's own updates)."""
        item = self.items[name]
        self._mem[item.address:item.address + item.size] = item.encode(int(value))
        if item.writable:
            self.version += 1

    def reset_ram(self) -> None:
        """RAM items back to their power-on values: their defaults, and Goal PWM(100) and Goal
        Current(102) at PWM Limit(36) and Current Limit(38) (the values a switch of Operating
        Mode(11) gives them; the e-manual gives no other initial value)."""
        for item in self.items.values():
            if item.address >= EEPROM_END:
                self[item.name] = self._defaults[item.name]
        self.reset_goal_limits()

    def reset_goal_limits(self) -> None:
        """Goal PWM(100) and Goal Current(102) to PWM Limit(36) and Current Limit(38), as a
        switch of Operating Mode(11) does (e-manual, Operating Mode note)."""
        self["goal_pwm"] = self["pwm_limit"]
        self["goal_current"] = self["current_limit"]

    def factory_reset(self, keep: tuple[str, ...] = ()) -> None:
        """Every item back to the factory default (not the overrides) except those in ``keep``."""
        for item in self.items.values():
            if item.name not in keep:
                self[item.name] = item.default

    def read(self, address: int, length: int) -> bytes | None:
        """``length`` bytes from ``address`` (undefined bytes read 0); None outside the table."""
        if length < 1 or address < 0 or address + length > TABLE_BYTES:
            return None
        return bytes(self._mem[address:address + length])

    def plan_write(self, address: int, data: bytes) -> tuple[int, list[tuple[ControlItem, int]]]:
        """Check a write of ``data`` at ``address``: (error number, [(item, value)]); nothing is
        stored. ``ERR_NONE`` with the decoded items when the write is acceptable as a whole."""
        if not data:
            return ERR_DATA_LENGTH, []
        if address < 0 or address + len(data) > TABLE_BYTES:
            return ERR_ACCESS, []
        torque_on = self["torque_enable"] == 1
        writes: list[tuple[ControlItem, int]] = []
        a, end = address, address + len(data)
        while a < end:
            item = self._owner[a]
            if item is None or not item.writable or (item.address < EEPROM_END and torque_on):
                return ERR_ACCESS, []
            if item.address != a or a + item.size > end:
                return ERR_DATA_LENGTH, []
            writes.append((item, item.decode(data[a - address:a - address + item.size])))
            a += item.size
        for item, value in writes:
            if not item.in_range(value):
                return ERR_DATA_RANGE, []
        for item, value in writes:
            if not self._within_limit(item.name, value):
                return ERR_DATA_LIMIT, []
        return ERR_NONE, writes

    def _within_limit(self, name: str, value: int) -> bool:
        if name in _SYMMETRIC_LIMITS:
            return abs(value) <= self[_SYMMETRIC_LIMITS[name]]
        if name == "goal_position" and self["operating_mode"] == MODE_POSITION:
            return self["min_position_limit"] <= value <= self["max_position_limit"]
        return True
