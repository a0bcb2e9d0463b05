"""The demo graph against the twin: CPU per process, where it goes, sample ages, rates.

Starts the graph of ``config/twin.yaml`` as separate processes with the recorder (as
``make demo`` does), flies Example 2 for ``--duration`` seconds (30 by default) and prints:

- the CPU of each process over the flight (% of one core, from /proc), the four rig nodes'
  sum next to its aim (35 %) and the whole demo graph's (twin, four nodes, recorder: 90 %);
- beside it, measured in the same run, a bare rclpy publisher process and subscriber process
  (the EventsExecutor, callbacks that do nothing) carrying the rig nodes' message load: every
  topic the four nodes publish at its rate, received as many times as the graph receives it —
  the floor of what ROS itself costs at that load in Python;
- where the time goes in each node: the functions holding most samples of a sampling
  profiler (py-spy, non-blocking, only threads holding the GIL — Python's own work, not the
  waits — at ``--profile-hz`` per process; ``--no-profile`` to skip), inclusive and self, in
  % of the node's samples;
- the age of the MOCAP sample behind each setpoint when the PX4 link sends it (p50, p99)
  and the rates of odometry, setpoints at the PX4 emulator and joint states over the flight.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from benchjson import add_json_argument, write_json

from aerial_manip_ros.nodes.bringup import Monitor, fly, start_recorder
from aerial_manip_ros.nodes.common import SpinThread, init_process
from aerial_manip_ros.nodes.graph import Graph

CONFIG = Path(__file__).resolve().parents[1] / "config" / "twin.yaml"
RIG_NODES = ("mocap", "arm_controller", "reference", "uav_controller")
AIM_RIG_PCT, AIM_GRAPH_PCT = 35.0, 90.0

RIG_LOAD = (  # topic, message type, rate (Hz), subscriptions to it in the four rig nodes
    ("mocap/pose", "geometry_msgs.msg.PoseStamped", 120.0, 1),  # in from the MOCAP
    ("odom", "nav_msgs.msg.Odometry", 120.0, 2),
    ("joint_states", "sensor_msgs.msg.JointState", 100.0, 1),
    ("reference/uav", "trajectory_msgs.msg.MultiDOFJointTrajectory", 100.0, 1),
    ("reference/arm", "trajectory_msgs.msg.JointTrajectory", 100.0, 1),
    ("reference/ee_desired", "geometry_msgs.msg.PointStamped", 50.0, 0),
    ("setpoint/attitude", "geometry_msgs.msg.QuaternionStamped", 50.0, 0),
    ("setpoint/thrust", "geometry_msgs.msg.WrenchStamped", 50.0, 0),
    ("estimates", "std_msgs.msg.Float64MultiArray", 10.0, 0),
)
"""The rig nodes' message load (doc/message_budget.md): what they publish and take in."""

BARE = """
import importlib, sys, time
from aerial_manip_ros.nodes.common import (SENSOR_QOS, init_process, make_executor,
                                           spin_until_shutdown, stop_requested)
from rclpy.node import Node
load = [(t, getattr(importlib.import_module(m.rsplit(".", 1)[0]), m.rsplit(".", 1)[1]), r, n)
        for t, m, r, n in {load!r}]
init_process()
node = Node("bare_" + sys.argv[1])
try:
    if sys.argv[1] == "publisher":
        pubs = [(node.create_publisher(cls, "bare/" + t, SENSOR_QOS), cls, 1.0 / r)
                for t, cls, r, _ in load if r > 0]
        due = [time.monotonic()] * len(pubs)
        while True:
            now = time.monotonic()
            for i, (pub, cls, period) in enumerate(pubs):
                if now >= due[i]:
                    pub.publish(cls())
                    due[i] += period
            time.sleep(max(0.0, min(due) - time.monotonic()))
    else:
        for t, cls, r, n in load:
            for _ in range(n):
                node.create_subscription(cls, "bare/" + t, lambda msg: None, SENSOR_QOS)
        executor = make_executor("events")
        executor.add_node(node)
        spin_until_shutdown(executor)
except KeyboardInterrupt:
    pass
"""


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _function(frame: str) -> str:
    """``name (module.py)`` of a py-spy frame ``name (/path/module.py:line)``."""
    name, _, where = frame.partition(" (")
    return f"{name} ({where.rsplit('/', 1)[-1].split(':')[0].rstrip(')')})" if where else name


def profile(raw: Path, top: int) -> list[tuple[str, float, float]]:
    """(function, inclusive %, self %) of the ``top`` functions of a py-spy raw profile."""
    inclusive: collections.Counter[str] = collections.Counter()
    own: collections.Counter[str] = collections.Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        n = int(count)
        frames = [_function(f) for f in stack.split(";")]
        total += n
        for f in set(frames):
            inclusive[f] += n
        if frames:
            own[frames[-1]] += n
    if not total:
        return []
    return [(f, 100 * inclusive[f] / total, 100 * own[f] / total)
            for f, _ in own.most_common(top)]


def _key(name: str) -> str:
    """``name`` ("bench (monitor)") as part of a JSON key ("bench_monitor")."""
    return re.sub(r"\W+", "_", name).strip("_")


def measure(duration_s: float = 30.0, with_profile: bool = True, profile_hz: int = 50,
            top: int = 6) -> tuple[dict[str, float], dict[str, list[tuple[str, float, float]]]]:
    """Fly the graph for ``duration_s``; (numbers, the profile of each node process).

    Numbers: ``cpu_<process>_pct`` (% of one core over the flight), ``rig_nodes_cpu_pct``,
    ``demo_graph_cpu_pct``, ``bare_pair_cpu_pct``, ``setpoint_sample_age_p50_ms`` / ``_p99_ms``
    and ``rate_<stream>_hz``.
    """
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    py_spy = shutil.which("py-spy", path=str(Path(sys.executable).parent)) or \
        shutil.which("py-spy")
    init_process()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        graph = Graph([CONFIG], out)
        bare: dict[str, subprocess.Popen] = {}
        spies: dict[str, subprocess.Popen] = {}
        spinner = None
        try:
            # the bare pair first: a DDS participant that joins stalls every publisher of the
            # graph for up to a few hundred ms (measured), which must not fall in the flight
            for role in ("publisher", "subscriber"):
                bare[role] = subprocess.Popen([sys.executable, "-c", BARE.format(
                    load=RIG_LOAD), role], env=dict(os.environ))
            graph.start()
            monitor = Monitor()
            spinner = SpinThread(monitor, name="monitor")
            start_recorder(graph, monitor)
            procs = {**{n: p.pid for n, p in graph.processes.items()},
                     **{f"bare {r}": p.pid for r, p in bare.items()},
                     "bench (monitor)": os.getpid()}
            if py_spy and with_profile:
                for name, process in graph.processes.items():
                    spies[name] = subprocess.Popen(
                        [py_spy, "record", "--nonblocking", "--gil", "-r",
                         str(profile_hz), "-f", "raw", "-o", str(out / f"{name}.prof"),
                         "-p", str(process.pid)],
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            flight = {}

            def measure_from_here() -> None:
                flight["cpu0"] = {n: cpu_seconds(pid) for n, pid in procs.items()}
                flight["t0"] = time.monotonic()

            result = fly(graph, monitor, duration_s, 0.15, 0.3,
                         progress=lambda *a, **k: None, on_start=measure_from_here)
            span = time.monotonic() - flight["t0"]
            cpu = {n: 100 * (cpu_seconds(pid) - flight["cpu0"][n]) / span
                   for n, pid in procs.items()}
            for spy in spies.values():
                spy.send_signal(signal.SIGINT)
            for spy in spies.values():
                spy.wait(30)
            profiles = {n: profile(out / f"{n}.prof", top) for n in spies
                        if (out / f"{n}.prof").exists()}
        finally:
            for process in [*bare.values(), *spies.values()]:
                if process.poll() is None:
                    process.send_signal(signal.SIGINT)
                    process.wait(10)
            if spinner is not None:
                spinner.stop()
            graph.stop()
            rclpy.try_shutdown()
    rig = sum(cpu[n] for n in RIG_NODES)
    ages = result["setpoint_sample_age_ms"]
    numbers = {f"cpu_{_key(name)}_pct": pct for name, pct in cpu.items()}
    numbers.update({
        "duration_s": duration_s, "cores": float(os.cpu_count() or 0),
        "rig_nodes_cpu_pct": rig, "demo_graph_cpu_pct": rig + cpu["twin"] + cpu["recorder"],
        "bare_pair_cpu_pct": cpu["bare publisher"] + cpu["bare subscriber"],
        "setpoint_sample_age_p50_ms": ages.get("p50", float("nan")),
        "setpoint_sample_age_p99_ms": ages.get("p99", float("nan")),
        **{f"rate_{_key(k)}_hz": v for k, v in result["rates_hz"].items()}})
    return numbers, profiles


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="flight, s")
    parser.add_argument("--no-profile", action="store_true", help="no py-spy profiles")
    parser.add_argument("--profile-hz", type=int, default=50, help="py-spy samples per second")
    parser.add_argument("--top", type=int, default=6, help="functions per node profile")
    add_json_argument(parser)
    args = parser.parse_args()
    r, profiles = measure(args.duration, not args.no_profile, args.profile_hz, args.top)
    print(f"flight of {args.duration:.0f} s on {os.cpu_count()} cores")
    print("CPU over the flight (% of one core):")
    for key, pct in r.items():
        if key.startswith("cpu_"):
            print(f"  {key.removeprefix('cpu_').removesuffix('_pct').replace('_', ' '):18s} "
                  f"{pct:5.1f}")
    print(f"  four rig nodes     {r['rig_nodes_cpu_pct']:5.1f}  (aim ≤ {AIM_RIG_PCT:.0f})")
    print(f"  demo graph         {r['demo_graph_cpu_pct']:5.1f}  (twin + rig nodes + recorder; "
          f"aim ≤ {AIM_GRAPH_PCT:.0f})")
    print(f"  bare rclpy pair    {r['bare_pair_cpu_pct']:5.1f}  (the rig nodes' message load, "
          "callbacks doing nothing)")
    print(f"MOCAP sample age at the setpoint's send: p50 {r['setpoint_sample_age_p50_ms']:.1f} ms,"
          f" p99 {r['setpoint_sample_age_p99_ms']:.1f} ms")
    print("rates over the flight: " + ", ".join(
        f"{k.removeprefix('rate_').removesuffix('_hz').replace('_', ' ')} {v:.1f} Hz"
        for k, v in r.items() if k.startswith("rate_")))
    for name, rows in profiles.items():
        print(f"where {name}'s time goes (py-spy, % of its samples: inclusive / self):")
        for function, incl, own in rows:
            print(f"  {incl:5.1f} / {own:5.1f}  {function}")
    write_json(args.json, r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
