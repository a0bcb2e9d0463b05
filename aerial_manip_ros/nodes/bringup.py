"""``aerial-manip-bringup``: the whole graph as separate processes, with its parameter files.

    aerial-manip-bringup [FILE ...] [--namespace NS] [--out DIR] [--fly] [--duration S]

Without ``--fly`` it starts the nodes and waits for Ctrl-C (the rig: an operator arms and
starts through the services). With ``--fly`` it flies the mission itself: waits for odometry,
joint states and the references, calls ``arm`` and ``start_mission``, lets the mission run,
calls ``land``, stops the graph and writes ``metrics.json`` and the figures to ``--out``. The
monitor that samples the flight is an rclpy node in this process; on the twin it reads the
twin's truth topics.
"""

from __future__ import annotations

import argparse
import json
import math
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
from geometry_msgs.msg import PointStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from ..core.errors import ConfigError
from ..core.rig import RigModel
from ..core.rotations import R_to_euler_zxy, quat_to_R
from ..core.trajectory import MissionTrajectory
from ..twin.log import CaseLog, ObstacleLog
from ..twin.metrics import case_metrics
from .common import (
    LATCHED_QOS,
    REALTIME_SWITCH_INTERVAL_S,
    SENSOR_QOS,
    install_stop_signals,
    resolve_config_path,
    stamp_to_s,
)
from .graph import Graph, node_config
from .msgs import from_joint_reference, from_joint_state, from_odometry, from_point_reference
from .reference_node import ReferenceNodeConfig, load_mission


class Monitor(Node):
    """Samples the flight at ``rate_hz`` from the graph's topics; counts message rates."""

    def __init__(self, joint_names: tuple[str, ...], rate_hz: float = 50.0) -> None:
        super().__init__("flight_monitor")
        self.names = joint_names
        self.latest: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.rows: list[dict[str, Any]] = []
        self.mission_start_s: float | None = None
        self._lock = threading.Lock()
        subs = [("twin/odom_truth", Odometry, from_odometry),
                ("twin/ee_truth", PointStamped, _point),
                ("reference/ee_desired", PointStamped, _point),
                ("reference/uav", MultiDOFJointTrajectory, from_point_reference),
                ("reference/arm", JointTrajectory, lambda m: from_joint_reference(m, self.names)),
                ("joint_states", JointState, lambda m: _joint_state(m, self.names)),
                ("setpoint/thrust", WrenchStamped, lambda m: m.wrench.force.z),
                ("estimates", Float64MultiArray, _estimates)]
        for topic, msg_type, convert in subs:
            qos = SENSOR_QOS if msg_type in (Odometry, JointState, PointStamped) else 10
            self.create_subscription(msg_type, topic, self._store(topic, convert), qos)
        self.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 50)
        self.create_subscription(Header, "mission/start", self._on_start, LATCHED_QOS)
        self.clients_ = {name: self.create_client(Trigger, name)
                         for name in ("arm", "start_mission", "land", "kill")}
        self.mocap_switch = self.create_client(SetBool, "twin/mocap_enabled")
        self.create_timer(1.0 / rate_hz, self._sample)

    def _store(self, topic: str, convert):
        def callback(msg) -> None:
            value = convert(msg)
            if value is None:
                return
            with self._lock:
                self.latest[topic] = value
                self.counts[topic] = self.counts.get(topic, 0) + 1
        return callback

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        with self._lock:
            for s in msg.status:
                self.diagnostics[s.name] = {"level": s.level[0] if isinstance(s.level, bytes)
                                            else int(s.level), "message": s.message,
                                            "received_s": now,
                                            **{kv.key: kv.value for kv in s.values}}

    def _on_start(self, msg: Header) -> None:
        self.mission_start_s = stamp_to_s(msg.stamp)

    def _sample(self) -> None:
        if self.mission_start_s is None:
            return
        with self._lock:
            latest = dict(self.latest)
        needed = ("twin/odom_truth", "twin/ee_truth", "reference/ee_desired", "reference/uav",
                  "reference/arm", "joint_states", "setpoint/thrust")
        if any(k not in latest for k in needed):
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        row = {k: latest[k] for k in needed}
        row["estimates"] = latest.get("estimates")
        row["t_s"] = now - self.mission_start_s
        with self._lock:
            self.rows.append(row)

    def diagnostic(self, suffix: str) -> dict[str, str] | None:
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


def _point(msg: PointStamped) -> np.ndarray:
    return np.array([msg.point.x, msg.point.y, msg.point.z])


def _joint_state(msg: JointState, names: tuple[str, ...]):
    state = from_joint_state(msg, names)
    if state is None:
        return None
    order = [list(msg.name).index(n) for n in names]
    effort = np.array(msg.effort)[order] if len(msg.effort) == len(msg.name) else \
        np.zeros(len(names))
    return state[1], effort


def _estimates(msg: Float64MultiArray) -> dict[str, float] | None:
    labels = msg.layout.dim[0].label.split(",") if msg.layout.dim else []
    if len(labels) != len(msg.data):
        return None
    return dict(zip(labels, msg.data, strict=True))


class Spinner:
    """Spins nodes in a background thread (the main thread makes the service calls)."""

    def __init__(self, *nodes: Node) -> None:
        self.executor = SingleThreadedExecutor()
        for node in nodes:
            self.executor.add_node(node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)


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


def flight_log(monitor: Monitor, rig: RigModel, takeoff_end_s: float,
               obstacles: list[ObstacleLog], duration_s: float) -> CaseLog:
    """The monitor's samples of the flight (mission start to ``duration_s``, before the
    landing) as a CaseLog (the format of the lockstep runs' figures)."""
    rows = [r for r in monitor.rows if 0.0 <= r["t_s"] <= duration_s]
    if not rows:
        raise RuntimeError("the monitor has no samples of the flight")
    est_keys = sorted({k for r in rows if r["estimates"] for k in r["estimates"]})
    estimates = {k: np.array([(r["estimates"] or {}).get(k, math.nan) for r in rows])
                 for k in est_keys}
    return CaseLog(
        name="graph", t_s=np.array([r["t_s"] for r in rows]),
        p_W_E=np.array([r["twin/ee_truth"] for r in rows]),
        p_W_Ed=np.array([r["reference/ee_desired"] for r in rows]),
        p_W_B=np.array([r["twin/odom_truth"].p_W_B for r in rows]),
        p_W_Bd=np.array([r["reference/uav"].p_W for r in rows]),
        euler_zxy_rad=np.array([R_to_euler_zxy(quat_to_R(r["twin/odom_truth"].quat_W_B_wxyz))
                                for r in rows]),
        eta_rad=np.array([r["joint_states"][0] for r in rows]),
        eta_d_rad=np.array([r["reference/arm"].eta for r in rows]),
        thrust_N=np.array([r["setpoint/thrust"] for r in rows]),
        tau_eta_Nm=np.array([r["joint_states"][1] for r in rows]),
        joint_limits_rad=rig.joint_limits_rad.copy(), takeoff_end_s=takeoff_end_s,
        obstacles=obstacles, estimates=estimates,
        sim_time_s=float(rows[-1]["t_s"]), wall_time_s=float(rows[-1]["t_s"]))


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
        takeoff_end = MissionTrajectory(mission, np.zeros(3)).takeoff_end_s
        duration = args.duration or max(30.0, MissionTrajectory(mission,
                                                                np.zeros(3)).duration_s)
        rig = RigModel(ref_cfg.rig)
        monitor = Monitor(tuple(j.name for j in ref_cfg.rig.arm.joints))
        spinner = Spinner(monitor)
        bag = start_recorder(graph, monitor) if not args.no_bag else None
        flight = fly(graph, monitor, duration, progress=print)
        obstacles = [ObstacleLog(tuple(o.center_m), o.activation_distance_m, o.safety_distance_m)
                     for o in ref_cfg.nsb.subtasks.obstacle_avoidance.obstacles]
        log = flight_log(monitor, rig, takeoff_end, obstacles, duration)
        metrics = {"scenario": ref_cfg.ee_reference.scenario_file,
                   "case": ref_cfg.ee_reference.case, "flight_s": duration, **flight,
                   "metrics": case_metrics(log)}
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        figures = []
        if not args.no_figures:
            from ..twin.figures import write_figures

            figures = write_figures(out, "Example 2 flown by the ROS graph against the twin",
                                    [log])
        m = metrics["metrics"]
        print(f"EE RMSE after take-off {100 * m['ee_rmse_after_takeoff_m']:.2f} cm, "
              f"min UAV-obstacle distance {m['min_obstacle_distance_m']}")
        print("rates " + ", ".join(f"{k} {v:.1f} Hz" for k, v in flight["rates_hz"].items()))
        print(f"results: {out / 'metrics.json'}" + (f" and {len(figures)} figures in {out}"
                                                    if figures else ""))
        if bag is not None:
            print(f"bag of the flight: {bag}")
        return 0
    except KeyboardInterrupt:
        return 0
    except (ConfigError, RuntimeError) as err:
        print(f"aerial-manip-bringup: {err}", file=sys.stderr)
        return 1
    finally:
        if spinner is not None:
            spinner.stop()
        if graph is not None:
            codes = graph.stop()
            bad = {k: v for k, v in codes.items() if v not in (0, -2)}
            if bad:
                print(f"nodes that did not exit cleanly: {bad}", file=sys.stderr)
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
