"""``aerial-manip-bringup``: the whole graph as separate processes, with its parameter files.

    aerial-manip-bringup [FILE ...] [--namespace NS] [--out DIR] [--fly] [--duration S]

Without ``--fly`` it starts the nodes and waits for Ctrl-C (the rig: an operator arms and
starts through the services). With ``--fly`` it flies the mission itself: starts the recorder
(``--out``/bag), waits for odometry, joint states and the references, calls ``arm`` and
``start_mission``, lets the mission run, calls ``land``, stops the graph and ends with the
report of the bag (:mod:`aerial_manip_ros.bags.report`): ``metrics.json``, ``report.md`` and
the figures in ``--out``, with the rates and setpoint sample ages from the nodes'
diagnostics.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from ..bags.bagio import BagError
from ..bags.report import report
from ..core.errors import ConfigError
from ..core.trajectory import MissionTrajectory
from .common import (
    REALTIME_SWITCH_INTERVAL_S,
    SENSOR_QOS,
    SpinThread,
    install_stop_signals,
    resolve_config_path,
)
from .graph import Graph, node_config
from .reference_node import ReferenceNodeConfig, load_mission


class Monitor(Node):
    """The bring-up's view of the graph: diagnostics, the references' arrival, the services."""

    def __init__(self) -> None:
        super().__init__("flight_monitor")
        self.latest: set[str] = set()
        self.diagnostics: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()
        for topic, msg_type in (("joint_states", JointState),
                                ("reference/uav", MultiDOFJointTrajectory),
                                ("reference/arm", JointTrajectory)):
            self.create_subscription(msg_type, topic, self._seen(topic), SENSOR_QOS)
        self.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 50)
        self.clients_ = {name: self.create_client(Trigger, name)
                         for name in ("arm", "start_mission", "land", "kill")}
        self.mocap_switch = self.create_client(SetBool, "twin/mocap_enabled")

    def _seen(self, topic: str):
        def callback(msg) -> None:
            with self._lock:
                self.latest.add(topic)
        return callback

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        with self._lock:
            for s in msg.status:
                self.diagnostics[s.name] = {"level": s.level[0] if isinstance(s.level, bytes)
                                            else int(s.level), "message": s.message,
                                            "received_s": now,
                                            **{kv.key: kv.value for kv in s.values}}

    def diagnostic(self, suffix: str) -> dict[str, Any] | None:
        """The newest status whose name ends with ``suffix`` (e.g. "twin: px4")."""
        with self._lock:
            for name, values in self.diagnostics.items():
                if name.endswith(suffix):
                    return dict(values)
        return None

    def call(self, name: str, timeout_s: float = 20.0, request=None):
        client = self.mocap_switch if name == "twin/mocap_enabled" else self.clients_[name]
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise RuntimeError(f"service {name} not available within {timeout_s} s")
        future = client.call_async(request if request is not None else Trigger.Request())
        deadline = time.monotonic() + timeout_s
        while not future.done():
            if time.monotonic() > deadline:
                raise RuntimeError(f"service {name}: no answer within {timeout_s} s")
            time.sleep(0.01)
        return future.result()

    def set_mocap(self, enabled: bool):
        return self.call("twin/mocap_enabled", request=SetBool.Request(data=enabled))

    def wait_for(self, topics: tuple[str, ...], timeout_s: float, graph: Graph | None = None
                 ) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                missing = [t for t in topics if t not in self.latest]
            if not missing:
                return
            if graph is not None:
                graph.check()
            if time.monotonic() > deadline:
                raise RuntimeError(f"no message on {missing} within {timeout_s} s")
            time.sleep(0.05)


COUNTERS = {"odometry": ("mocap: odometry", "accepted"),
            "joint_states": ("arm_controller: bus", "cycles"),
            "px4_setpoints": ("twin: px4", "setpoints_received")}
"""Rates of the flight from the nodes' own counters in their diagnostics: (status, key)."""


def fly(graph: Graph, monitor: Monitor, duration_s: float, progress=print) -> dict[str, Any]:
    """Arm, start the mission, fly ``duration_s`` from its start, land; the flight's figures
    of merit (rates over the flight, setpoint sample ages)."""
    monitor.wait_for(("joint_states", "reference/uav", "reference/arm"), 60.0, graph)
    deadline = time.monotonic() + 30.0
    while (monitor.diagnostic("mocap: odometry") or {}).get("message") != "streaming":
        graph.check()
        if time.monotonic() > deadline:
            raise RuntimeError("the mocap node reports no odometry stream")
        time.sleep(0.1)
    deadline = time.monotonic() + 30.0
    while True:  # the controller itself sees both streams (discovery can take seconds)
        status = monitor.diagnostic("uav_controller: controller") or {}
        if max(float(status.get("odometry_age_s", "inf")),
               float(status.get("reference_age_s", "inf"))) < 0.5:
            break
        graph.check()
        if time.monotonic() > deadline:
            raise RuntimeError(f"the UAV controller lacks odometry or a reference: {status}")
        time.sleep(0.1)
    time.sleep(1.0)  # let the filters settle on the stream
    for service in ("arm", "start_mission"):
        answer = monitor.call(service)
        if not answer.success:
            raise RuntimeError(f"{service} refused: {answer.message}")
        progress(f"{service}: {answer.message}")
    t0 = time.monotonic()
    start = {k: _counter(monitor, *v) for k, v in COUNTERS.items()}
    while (elapsed := time.monotonic() - t0) < duration_s:
        graph.check()
        time.sleep(min(1.0, duration_s - elapsed))
        progress(f"\rflying {min(elapsed + 1.0, duration_s):5.1f} / {duration_s:.1f} s", end="")
    progress("")
    end = {k: _counter(monitor, *v) for k, v in COUNTERS.items()}
    controller = monitor.diagnostic("uav_controller: px4_link") or {}
    answer = monitor.call("land")
    progress(f"land: {answer.message}")
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        px4 = monitor.diagnostic("twin: px4")
        if px4 is not None and px4.get("armed") == "False":
            break
        time.sleep(0.25)
    rates = {k: (end[k][1] - start[k][1]) / (end[k][0] - start[k][0])
             for k in COUNTERS if start[k] is not None and end[k] is not None
             and end[k][0] > start[k][0]}
    return {"rates_hz": rates,
            "setpoint_sample_age_ms": {k: float(controller[f"sample_age_{k}_ms"])
                                       for k in ("p50", "p99")
                                       if f"sample_age_{k}_ms" in controller}}


RECORDED = ("odom", "joint_states", "reference/uav", "reference/arm", "setpoint/thrust")
"""Topics the recorder must have subscribed to before the flight starts."""


def start_recorder(graph: Graph, monitor: Monitor, timeout_s: float = 30.0) -> Path:
    """Record the graph's topics to ``<out>/bag`` (a bag of an earlier run there is replaced)
    with the recorder node as a process of the graph; returns the bag's path once the recorder
    has subscribed to the flight's topics."""
    bag = (graph.out / "bag").resolve()
    if bag.exists():
        shutil.rmtree(bag)
    params = graph.out / "recorder.yaml"
    params.write_text(yaml.safe_dump({"/**/recorder": {"ros__parameters": {
        "bag_path": str(bag)}}}))
    graph.start_node("recorder", [params])
    deadline = time.monotonic() + timeout_s
    while True:
        status = monitor.diagnostic("recorder: bag") or {}
        waiting = status.get("waiting_for", "").split(", ")
        if status and not any(name.endswith(f"/{t}") for name in waiting for t in RECORDED):
            return bag
        graph.check()
        if time.monotonic() > deadline:
            raise RuntimeError(f"the recorder did not subscribe within {timeout_s} s: {status}")
        time.sleep(0.1)


def _counter(monitor: Monitor, status_suffix: str, key: str) -> tuple[float, int] | None:
    """(when it arrived, value) of the newest report of counter ``key`` in a status."""
    values = monitor.diagnostic(status_suffix)
    if values is None or key not in values:
        return None
    return values["received_s"], int(values[key])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aerial-manip-bringup", description=__doc__.split(
        "\n\n")[0])
    parser.add_argument("files", nargs="*", help="ROS parameter files (default: twin.yaml)")
    parser.add_argument("--namespace", default="", help="namespace of every node")
    parser.add_argument("--out", default="results/graph", help="run directory (logs, results)")
    parser.add_argument("--fly", action="store_true", help="fly the mission and report")
    parser.add_argument("--duration", type=float, default=None,
                        help="seconds of flight after the mission start (default: the "
                             "mission's length, at least 30 s)")
    parser.add_argument("--no-figures", action="store_true", help="metrics only")
    parser.add_argument("--no-bag", action="store_true", help="do not record the flight")
    args = parser.parse_args(argv)
    try:
        files = [resolve_config_path(f, "files") for f in (args.files or ["twin.yaml"])]
    except ConfigError as err:
        print(f"aerial-manip-bringup: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    rclpy.init(args=["--ros-args", "-r", f"__ns:={args.namespace}"] if args.namespace else [])
    install_stop_signals()
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    graph = None
    spinner = None
    try:
        ref_cfg: ReferenceNodeConfig = node_config(ReferenceNodeConfig, "reference", files,
                                                   args.namespace)
        graph = Graph(files, out, args.namespace)
        print(f"starting {', '.join(graph.nodes)} (logs in {out / 'logs'})")
        graph.start()
        if not args.fly:
            print("running; Ctrl-C stops the graph")
            while True:
                graph.check()
                time.sleep(0.5)
        mission = load_mission(ref_cfg.ee_reference)
        duration = args.duration or max(30.0, MissionTrajectory(mission,
                                                                np.zeros(3)).duration_s)
        monitor = Monitor()
        spinner = SpinThread(monitor, name="monitor")
        bag = start_recorder(graph, monitor) if not args.no_bag else None
        flight = fly(graph, monitor, duration, progress=print)
    except KeyboardInterrupt:
        return 0
    except (ConfigError, RuntimeError) as err:
        print(f"aerial-manip-bringup: {err}", file=sys.stderr)
        return 1
    finally:
        if spinner is not None:
            spinner.stop()
        if graph is not None:
            codes = graph.stop()  # the recorder closes the bag
            bad = {k: v for k, v in codes.items() if v not in (0, -2)}
            if bad:
                print(f"nodes that did not exit cleanly: {bad}", file=sys.stderr)
        rclpy.try_shutdown()
    result = {"scenario": ref_cfg.ee_reference.scenario_file, "case": ref_cfg.ee_reference.case,
              "flight_s": duration, **flight}
    if bag is not None:
        try:
            flown = report(bag, out, files, args.namespace, not args.no_figures,
                           "Example 2 flown by the ROS graph against the twin", duration)
        except BagError as err:
            print(f"aerial-manip-bringup: the flight's bag: {err}", file=sys.stderr)
            return 1
        result.update(bag=str(bag), metrics=flown["metrics"], bag_rates_hz=flown["rates_hz"],
                      figures=flown.get("figures", []))
        m = flown["metrics"]
        print(f"EE RMSE after take-off {100 * m['ee_rmse_after_takeoff_m']:.2f} cm, "
              f"min UAV-obstacle distance {m['min_obstacle_distance_m']:.3f} m")
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    print("rates " + ", ".join(f"{k} {v:.1f} Hz" for k, v in flight["rates_hz"].items()))
    print(f"results: {out / 'metrics.json'}"
          + (f", {out / 'report.md'}, {len(result['figures'])} figures; the bag: {bag} "
             "(aerial-manip-report, aerial-manip-play)" if bag is not None else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
