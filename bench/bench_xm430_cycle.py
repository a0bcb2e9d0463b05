"""One full bus cycle (sync read of 120–135 + sync write of Goal Current, 3 servos) at 1 Mbps.

The real dynamixel_sdk against the twin's Protocol 2.0 emulator on a pseudo-terminal (which
sleeps out the wire time of every packet and the servos' return delay, here 0), without the
MuJoCo plant. Printed: cycle time p50 and p99 next to the wire time of the same bytes at that
baud. Aim: ≤ 2× the wire time at p50.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from benchjson import add_json_argument, write_json

from aerial_manip_ros.drivers.xm430_bus import Xm430Bus, Xm430BusConfig, Xm430JointConfig
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from aerial_manip_ros.twin.dxl_protocol import (
    encode_fast_sync_read_status,
    encode_packet,
    encode_status,
    wire_time_s,
)

IDS = (1, 2, 3)
SYNC_READ, FAST_SYNC_READ, SYNC_WRITE = 0x82, 0x8A, 0x83


def cycle_bytes(fast: bool) -> int:
    """Bytes on the wire in one cycle: the read instruction, the replies, the write."""
    block = (120).to_bytes(2, "little") + (16).to_bytes(2, "little")
    read = encode_packet(0xFE, FAST_SYNC_READ if fast else SYNC_READ, block + bytes(IDS))
    data = bytes(16)
    replies = (encode_fast_sync_read_status([(0, i, data) for i in IDS]) if fast
               else b"".join(encode_status(i, 0, data) for i in IDS))
    write = encode_packet(0xFE, SYNC_WRITE, (102).to_bytes(2, "little")
                          + (2).to_bytes(2, "little")
                          + b"".join(bytes([i]) + (0).to_bytes(2, "little") for i in IDS))
    return len(read) + len(replies) + len(write)


def measure(cycles: int = 3000, baud: int = 1_000_000) -> dict[str, float]:
    """Cycle time p50 and p99 (ms) after 100 warm-up cycles, the wire time of the same bytes
    (ms), and their ratio at p50."""
    mapping = {i: (i - 1, 2048, 1) for i in IDS}
    joints = tuple(Xm430JointConfig(name=f"joint{i}", servo_id=i, limits_rad=(-3.0, 3.0))
                   for i in IDS)
    with DxlBusEmulator(DxlBusEmulatorConfig(), None, mapping) as emulator:
        config = Xm430BusConfig(port=emulator.port_path, baud=baud, joints=joints,
                                bus_watchdog_ms=0)
        with Xm430Bus(config) as bus:
            times = []
            for i in range(cycles):
                t0 = time.perf_counter()
                bus.cycle([0.0, 0.0, 0.0])
                if i >= 100:  # warm-up
                    times.append(time.perf_counter() - t0)
                time.sleep(0.002)
            fast = bus.state().fast_sync_read
    wire_ms = wire_time_s(cycle_bytes(fast), baud) * 1e3
    p50, p99 = (float(np.percentile(times, q)) * 1e3 for q in (50, 99))
    return {"baud": baud, "cycles": len(times), "fast_sync_read": float(fast),
            "cycle_bytes": cycle_bytes(fast), "cycle_p50_ms": p50, "cycle_p99_ms": p99,
            "wire_ms": wire_ms, "p50_over_wire": p50 / wire_ms}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--baud", type=int, default=1_000_000)
    add_json_argument(parser)
    args = parser.parse_args()
    r = measure(args.cycles, args.baud)
    print(f"bus cycle at {args.baud / 1e6:g} Mbps, 3 servos, "
          f"{'fast ' if r['fast_sync_read'] else ''}sync read + sync write, {r['cycles']} "
          f"cycles: p50 {r['cycle_p50_ms']:.3f} ms, p99 {r['cycle_p99_ms']:.3f} ms")
    print(f"wire time of the same {r['cycle_bytes']} bytes: {r['wire_ms']:.3f} ms -> "
          f"p50 / wire = {r['p50_over_wire']:.2f}x (aim <= 2x)")
    write_json(args.json, r)


if __name__ == "__main__":
    main()
