"""Control-table facts of the DYNAMIXEL XM430-W350 (Protocol 2.0) used by :mod:`.xm430_bus`.

Checked against the ROBOTIS e-manual (emanual.robotis.com/docs/en/dxl/x/xm430-w350/, its source
``ROBOTIS-GIT/emanual`` docs/en/dxl/x/xm430-w350.md and the included control-table sections) and
the Protocol 2.0 page (docs/en/dxl/protocol2.md):

* EEPROM area: addresses 0–63, writable only while Torque Enable (64) is 0.
* Model Number (0, 2 B) = 1020; Firmware Version (6, 1 B); Return Delay Time (9, 1 B, unit 2 µs,
  default 250); Operating Mode (11, 1 B: 0 current control, default 3 position control); Current
  Limit (38, 2 B, 0–1193, about 2.69 mA per LSB, default 1193); Shutdown (63, 1 B, default
  0x34: overheating, electrical shock, overload): the Hardware Error Status bits that turn the
  torque off.
* RAM area (back to its defaults at every power-on and REBOOT): Torque Enable (64, 1 B);
  Hardware Error Status (70, 1 B); Bus Watchdog (98, 1 B,
  firmware ≥ v38: 0 disables and clears a trip, 1–127 in 20 ms units, −1 after a trip — then
  the goal registers are read-only and a write gets Data Range Error); Goal Current (102, 2 B,
  −Current Limit … +Current Limit); Realtime Tick (120, 2 B, ms, 0–32767 then 0 again: counts
  from 0 at power-on and REBOOT); Present PWM (124, 2 B); Present Current (126, 2 B), Present
  Velocity (128, 4 B,
  0.229 rev/min), Present Position (132, 4 B; in current control a signed multi-turn count, back
  within one turn after power-on or REBOOT).
* Switching Operating Mode resets Goal Current to Current Limit.
* Hardware Error Status bits: 0 input voltage, 2 overheating, 3 motor encoder, 4 electrical
  shock, 5 overload (1, 6, 7 unused). An error whose bit is in Shutdown (63) clears Torque
  Enable to 0 and latches until REBOOT (Torque Enable cannot be set to 1 before); one outside
  it is only reported. While any bit is set the status packets carry the Alert bit (0x80) in
  their error field, whose low 7 bits are the processing error number (1 Result Fail … 7
  Access Error).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass


@dataclass(frozen=True)
class Register:
    """One control-table item: name, address, size in bytes, and whether it is signed."""

    name: str
    address: int
    size: int
    signed: bool = False

    def __str__(self) -> str:
        return f"{self.name} ({self.address})"


MODEL_NUMBER = Register("Model Number", 0, 2)
FIRMWARE_VERSION = Register("Firmware Version", 6, 1)
RETURN_DELAY_TIME = Register("Return Delay Time", 9, 1)
OPERATING_MODE = Register("Operating Mode", 11, 1)
CURRENT_LIMIT = Register("Current Limit", 38, 2)
SHUTDOWN = Register("Shutdown", 63, 1)
TORQUE_ENABLE = Register("Torque Enable", 64, 1)
HARDWARE_ERROR_STATUS = Register("Hardware Error Status", 70, 1)
BUS_WATCHDOG = Register("Bus Watchdog", 98, 1, signed=True)
GOAL_CURRENT = Register("Goal Current", 102, 2, signed=True)
REALTIME_TICK = Register("Realtime Tick", 120, 2)
PRESENT_CURRENT = Register("Present Current", 126, 2, signed=True)
PRESENT_VELOCITY = Register("Present Velocity", 128, 4, signed=True)
PRESENT_POSITION = Register("Present Position", 132, 4, signed=True)

EEPROM_END = 64
"""Addresses below this are EEPROM: writable only with Torque Enable 0."""

MODEL_NUMBER_XM430_W350 = 1020
OPERATING_MODE_CURRENT = 0
CURRENT_LIMIT_MAX_LSB = 1193
BUS_WATCHDOG_UNIT_MS = 20
BUS_WATCHDOG_MAX = 127
BUS_WATCHDOG_TRIPPED = -1
BUS_WATCHDOG_MIN_FIRMWARE = 38
SHUTDOWN_DEFAULT = 0x34
REALTIME_TICK_MODULUS = 32768
"""Realtime Tick counts 0 … 32767 ms, then 0 again."""

FEEDBACK_START = REALTIME_TICK.address
FEEDBACK_LENGTH = PRESENT_POSITION.address + PRESENT_POSITION.size - FEEDBACK_START
"""The cycle's block, addresses 120–135 (16 bytes): Realtime Tick (a restarted servo's count
starts again from 0), Moving, Moving Status, Present PWM, Present Current, Velocity and
Position."""


_FEEDBACK = struct.Struct("<HBBhhii")  # 120 tick, 122 moving, 123 moving status, 124 PWM,
# 126 current, 128 velocity, 132 position: little-endian, as the control table


def decode_feedback(data: bytes) -> tuple[int, int, int, int]:
    """(Realtime Tick, Present Current, Present Velocity, Present Position) of the cycle's block
    ``data`` (16 bytes from address 120; the signed ones signed)."""
    tick, _moving, _status, _pwm, current, velocity, position = _FEEDBACK.unpack(data)
    return tick, current, velocity, position


HARDWARE_ERROR_BITS = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}

STATUS_ALERT = 0x80
"""Alert bit of a status packet's error field: a hardware error is latched."""

STATUS_ERRORS = {
    0x01: "Result Fail",
    0x02: "Instruction Error",
    0x03: "CRC Error",
    0x04: "Data Range Error",
    0x05: "Data Length Error",
    0x06: "Data Limit Error",
    0x07: "Access Error",
}

SUPPORTED_BAUDS = (1_000_000, 2_000_000, 3_000_000, 4_000_000)
"""Bus rates the Python SDK's PortHandler accepts that the XM430 Baud Rate (8) offers (the
servo's 4.5 Mbps is missing from the SDK's list)."""


def decode_hardware_error(value: int) -> tuple[str, ...]:
    """Names of the bits set in a Hardware Error Status (70) value; unknown bits as 'bit N'."""
    return tuple(HARDWARE_ERROR_BITS.get(bit, f"bit {bit}") for bit in range(8)
                 if value & (1 << bit))


def describe_hardware_error(value: int) -> str:
    """'0x24 (overheating, overload)' for a Hardware Error Status value."""
    return f"0x{value:02X} ({', '.join(decode_hardware_error(value)) or 'none'})"


def describe_status_error(error: int) -> str:
    """The processing error of a status packet's error byte, e.g. 'Access Error'."""
    number = error & ~STATUS_ALERT
    return STATUS_ERRORS.get(number, f"error number {number}")
