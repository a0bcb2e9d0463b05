"""The PX4 link's 200 Hz SET_ATTITUDE_TARGET stream, measured at the receiver.

Over ``--duration`` seconds (60 by default) a pymavlink peer on loopback, in a process of its
own, plays the autopilot (HEARTBEAT at 1 Hz) and timestamps every SET_ATTITUDE_TARGET it
receives; then a bare
absolute-deadline sleep loop at the same rate runs for the same time in the same process.
Printed: achieved rate and period jitter (p50, p99, max) of both, and the cost of one setpoint:
conversion (ENU/FLU → NED/FRD, newtons → normalized thrust) and MAVLink encode + send, in µs.
Aim: rate within 0.5 % of 200 Hz, p99 period no worse than 1.2× the bare loop's.
"""

from __future__ import annotations

import argparse
import multiprocessing
import socket
import time

import numpy as np
from benchjson import add_json_argument, write_json

from aerial_manip_ros.drivers.mavlink_util import mavlink, mavutil
from aerial_manip_ros.drivers.px4_link import Px4Link, Px4LinkConfig

RATE_HZ = 200.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def receiver(port: int, duration_s: float, out) -> None:
    """The autopilot's side, in its own process (no GIL shared with the link): HEARTBEAT at
    1 Hz, and the arrival time of every SET_ATTITUDE_TARGET after a 1 s warm-up."""
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                      source_component=1)
    stamps = []
    t0 = time.perf_counter()
    next_heartbeat = t0
    while True:
        now = time.perf_counter()
        if now >= next_heartbeat:
            peer.mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16,
                                    mavlink.MAV_STATE_STANDBY)
            next_heartbeat += 1.0
        if now - t0 > 2.0 + duration_s:
            break
        msg = peer.recv_match(type="SET_ATTITUDE_TARGET", blocking=True, timeout=0.1)
        now = time.perf_counter()
        if msg is not None and now - t0 >= 2.0:
            stamps.append(now)
    peer.close()
    out.send(stamps)


def measure_link(duration_s: float) -> np.ndarray:
    port = free_udp_port()
    link = Px4Link(Px4LinkConfig(url=f"udpin:127.0.0.1:{port}", setpoint_rate_hz=RATE_HZ))
    here, there = multiprocessing.Pipe()
    proc = multiprocessing.get_context("spawn").Process(target=receiver,
                                                        args=(port, duration_s, there))
    with link:
        proc.start()
        link.wait_for_autopilot(10.0)
        t_end = time.monotonic() + duration_s + 2.5
        while time.monotonic() < t_end:  # the controller: a fresh setpoint at 50 Hz
            link.set_attitude_setpoint((1.0, 0.0, 0.0, 0.0), 20.0)
            time.sleep(0.02)
        stamps = here.recv()
    proc.join()
    return np.array(stamps)


def measure_bare_loop(duration_s: float) -> np.ndarray:
    period = 1.0 / RATE_HZ
    stamps = []
    deadline = time.perf_counter()
    t_end = deadline + duration_s
    while deadline < t_end:
        deadline += period
        delay = deadline - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        stamps.append(time.perf_counter())
    return np.array(stamps)


def setpoint_cost_us(n: int = 20000) -> tuple[float, float]:
    """(conversion, encode + send) per setpoint, median µs, through the link's own code."""
    port = free_udp_port()
    link = Px4Link(Px4LinkConfig(url=f"udpin:127.0.0.1:{port}"))
    sink = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                      source_component=1)
    with link:
        sink.mav.heartbeat_send(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        link.wait_for_autopilot(5.0)
        rng = np.random.default_rng(0)
        quats = rng.normal(size=(n, 4))
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
        convert, send = [], []
        clock = time.perf_counter
        for q in quats:
            t0 = clock()
            link.set_attitude_setpoint(q, 25.0)
            t1 = clock()
            link._send_setpoint()  # the sender thread's own encode + send, timed in isolation
            t2 = clock()
            convert.append(t1 - t0)
            send.append(t2 - t1)
    sink.close()
    return float(np.median(convert) * 1e6), float(np.median(send) * 1e6)


def stream_stats(stamps_s: np.ndarray, prefix: str) -> dict[str, float]:
    """Rate (Hz, and its error in %) and period percentiles (ms) of a stream of stamps."""
    periods_ms = np.diff(stamps_s) * 1e3
    rate_hz = (len(stamps_s) - 1) / (stamps_s[-1] - stamps_s[0])
    return {f"{prefix}_rate_hz": rate_hz, f"{prefix}_rate_error_pct": (rate_hz / RATE_HZ - 1) * 100,
            f"{prefix}_period_p50_ms": float(np.percentile(periods_ms, 50)),
            f"{prefix}_period_p99_ms": float(np.percentile(periods_ms, 99)),
            f"{prefix}_period_max_ms": float(periods_ms.max())}


def measure(duration_s: float) -> dict[str, float]:
    """The link's stream and the bare loop's (:func:`stream_stats`), their p99 period ratio,
    and the cost of one setpoint."""
    link = stream_stats(measure_link(duration_s), "link")
    bare = stream_stats(measure_bare_loop(duration_s), "bare")
    convert_us, send_us = setpoint_cost_us()
    return {**link, **bare, "duration_s": duration_s,
            "p99_link_over_bare": link["link_period_p99_ms"] / bare["bare_period_p99_ms"],
            "setpoint_conversion_us": convert_us, "setpoint_encode_send_us": send_us}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per measurement")
    add_json_argument(parser)
    args = parser.parse_args()
    r = measure(args.duration)
    for prefix, label in (("link", "link at the receiver:    "),
                          ("bare", "bare deadline sleep loop:")):
        print(f"{label} {r[f'{prefix}_rate_hz']:8.2f} Hz ({r[f'{prefix}_rate_error_pct']:+.2f} %),"
              f" period p50 {r[f'{prefix}_period_p50_ms']:.3f} ms, p99 "
              f"{r[f'{prefix}_period_p99_ms']:.3f} ms, max {r[f'{prefix}_period_max_ms']:.3f} ms "
              f"over {args.duration:.0f} s")
    print(f"p99 period link / bare: {r['p99_link_over_bare']:.2f}x (aim <= 1.2x); rate error "
          f"{abs(r['link_rate_error_pct']):.2f} % (aim <= 0.5 %)")
    print(f"per setpoint: conversion {r['setpoint_conversion_us']:.1f} µs, MAVLink encode + send "
          f"{r['setpoint_encode_send_us']:.1f} µs (median)")
    write_json(args.json, r)


if __name__ == "__main__":
    main()
