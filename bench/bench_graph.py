"""The whole graph against the twin: sample age behind each setpoint, one-hop latency, CPU.

Starts the graph of ``config/twin.yaml`` as separate processes (as ``make demo`` does), flies
Example 2 for ``--duration`` seconds (30 by default) and prints:

- the age of the MOCAP sample behind each setpoint when the PX4 link sends it (capture stamp
  in the twin → MAVLink send in uav_controller: twin → mocap → uav_controller, p50 and p99),
  next to a bare rclpy one-hop latency measured in the same run (a PoseStamped publisher in a
  process of its own at 120 Hz, stamped at publication, received here);
- the rates of odometry, of the setpoints arriving at the PX4 emulator and of the joint states
  over the flight (aims: ≥ 118 Hz, ≥ 198 Hz, ≥ 99 Hz);
- the CPU use of each node process over the flight (% of one core, from /proc).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped

from aerial_manip_ros.nodes.bringup import Monitor, fly
from aerial_manip_ros.nodes.common import SENSOR_QOS, SpinThread, stamp_to_s
from aerial_manip_ros.nodes.graph import Graph

CONFIG = Path(__file__).resolve().parents[1] / "config" / "twin.yaml"

PUBLISHER = """
import time, rclpy
from rclpy.node import Node
from geometry_msgs.msg import PoseStamped
from aerial_manip_ros.nodes.common import SENSOR_QOS, install_stop_signals
rclpy.init(); install_stop_signals()
node = Node("one_hop_publisher"); pub = node.create_publisher(PoseStamped, "one_hop", SENSOR_QOS)
deadline = time.monotonic()
try:
    while True:
        msg = PoseStamped(); msg.header.stamp = node.get_clock().now().to_msg(); pub.publish(msg)
        deadline += 1 / 120; time.sleep(max(0.0, deadline - time.monotonic()))
except KeyboardInterrupt:
    pass
"""


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="flight, s")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init()
    hops: list[float] = []
    lock = threading.Lock()
    with tempfile.TemporaryDirectory() as tmp:
        graph = Graph([CONFIG], Path(tmp))
        publisher = None
        spinner = None
        try:
            graph.start()
            monitor = Monitor()

            def on_hop(msg: PoseStamped) -> None:
                age = monitor.get_clock().now().nanoseconds * 1e-9 - stamp_to_s(msg.header.stamp)
                with lock:
                    hops.append(age)

            monitor.create_subscription(PoseStamped, "one_hop", on_hop, SENSOR_QOS)
            spinner = SpinThread(monitor)
            publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=dict(os.environ))
            cpu0 = {n: cpu_seconds(p.pid) for n, p in graph.processes.items()}
            t0 = time.monotonic()
            with lock:
                hops.clear()
            flight = fly(graph, monitor, args.duration, progress=lambda *a, **k: None)
            span = time.monotonic() - t0
            cpu = {n: 100 * (cpu_seconds(p.pid) - cpu0[n]) / span
                   for n, p in graph.processes.items() if p.poll() is None}
        finally:
            if publisher is not None:
                publisher.send_signal(2)
                publisher.wait(10)
            if spinner is not None:
                spinner.stop()
            graph.stop()
            rclpy.try_shutdown()
    hop_ms = 1e3 * np.array(hops)
    ages = flight["setpoint_sample_age_ms"]
    print(f"flight of {args.duration:.0f} s, {os.cpu_count()} cores")
    print(f"MOCAP sample age at the setpoint's send: p50 {ages.get('p50', float('nan')):.1f} ms, "
          f"p99 {ages.get('p99', float('nan')):.1f} ms")
    print(f"bare rclpy one hop (same run):           p50 {np.percentile(hop_ms, 50):.1f} ms, "
          f"p99 {np.percentile(hop_ms, 99):.1f} ms ({hop_ms.size} messages)")
    print("rates over the flight: " + ", ".join(f"{k} {v:.1f} Hz"
                                               for k, v in flight["rates_hz"].items()))
    print("CPU (% of one core): " + ", ".join(f"{k} {v:.0f}" for k, v in cpu.items()))


if __name__ == "__main__":
    main()
