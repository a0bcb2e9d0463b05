"""``aerial-manip-bringup``: the whole graph as separate processes, with its parameter files.

    aerial-manip-bringup [FILE ...] [--namespace NS] [--out DIR] [--fly] [--duration S]

Without ``--fly`` it starts the nodes and waits for Ctrl-C (the rig: an operator arms and
starts through the services). With ``--fly`` it flies the mission itself: starts the recorder
(``--out``/bag), waits for the joint states and the references, then (at most
:data:`READY_TIMEOUT_S`) until the UAV controller reports fresh odometry, a fresh reference and
PX4 alive, calls ``arm`` (again while it is refused for freshness) and ``start_mission``, lets
the mission run, calls ``land``, stops the graph and ends with the report of the bag
(:mod:`aerial_manip_ros.bags.report`): ``metrics.json``, ``report.md`` and the figures in
``--out``, with the rates and setpoint sample ages from the nodes' diagnostics — and one
verdict line, PASS or FAIL with the numbers (:mod:`.verdict`). Exit status: 0 on PASS, 1 on
FAIL, 2 for an invalid parameter file, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import threading
import time
from collections.abc import Callable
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
from .arm_controller_node import ArmControllerNodeConfig
from .check_params import check_files
from .common import (
    DIAGNOSTICS_TOPIC,
    ERROR,
    OK,
    SENSOR_QOS,
    SpinThread,
    init_process,
    resolve_config_path,
)
from .graph import Graph, node_config
from .reference_node import ReferenceNodeConfig, load_mission
from .twin_node import TwinNodeConfig
from .uav_controller_node import UavControllerNodeConfig
from .verdict import FlightOutcome, judge

MOCAP_RATE_HZ = 120.0
"""The rig's MOCAP rate (OptiTrack), the nominal odometry rate without a twin."""


class Monitor(Node):
    """The bring-up's view of the graph: diagnostics, the streams' first arrival, the services,
    and what went wrong while it watched (:attr:`events`: a stopped bus, a failsafe)."""

    STREAMS = (("joint_states", JointState), ("reference/uav", MultiDOFJointTrajectory),
               ("reference/arm", JointTrajectory))
    """Streams whose first message :meth:`wait_for` waits for (then it stops listening)."""

    def __init__(self) -> None:
        super().__init__("flight_monitor")
        self.latest: set[str] = set()
        self.diagnostics: dict[str, dict[str, Any]] = {}
        self.events: list[str] = []
        self._lock = threading.Lock()
        self._streams = {topic: self.create_subscription(msg_type, topic, self._seen(topic),
                                                         SENSOR_QOS)
                         for topic, msg_type in self.STREAMS}
        self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 50)
        # statuses are named "<node's fully qualified name without the />: <status>": this
        # graph's are those of the nodes in this namespace
        self._prefix = self.get_namespace().strip("/")
        # the UAV controller's services are under it: <ns>/uav_controller/arm, …
        self.clients_ = {name: self.create_client(Trigger, f"uav_controller/{name}")
                         for name in ("arm", "start_mission", "land", "kill", "resume")}
        self.mocap_switch = self.create_client(SetBool, "twin/mocap_enabled")

    def stop_listening(self) -> None:
        """Unsubscribe from :attr:`STREAMS` (their first messages are what counted)."""
        for subscription in self._streams.values():
            self.destroy_subscription(subscription)
        self._streams = {}

    def _seen(self, topic: str):
        def callback(msg) -> None:
            with self._lock:
                self.latest.add(topic)
        return callback

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        with self._lock:
            for s in msg.status:
                if s.name.partition(":")[0].rpartition("/")[0] != self._prefix:
                    continue  # a node of another namespace
                values = {"level": s.level[0] if isinstance(s.level, bytes) else int(s.level),
                          "message": s.message, "received_s": now,
                          **{kv.key: kv.value for kv in s.values}}
                self.diagnostics[s.name] = values
                event = _event(s.name, values)
                if event is not None and event not in self.events:
                    self.events.append(event)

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
        """Wait until each of ``topics`` (of :attr:`STREAMS`) has delivered a message."""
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


def _event(name: str, values: dict[str, Any]) -> str | None:
    """What a status says went wrong, in words (None: nothing the verdict counts)."""
    if name.endswith("twin: physics") and values["level"] >= ERROR:
        return f"twin: {values['message']}"
    if name.endswith("twin: px4") and values.get("failsafe", "none") != "none":
        return f"PX4 failsafe ({values['failsafe']}, mode {values['message']})"
    if name.endswith("arm_controller: bus") and values["level"] >= ERROR:
        return f"arm bus: {values['message']}"
    if name.endswith("uav_controller: controller") and values["message"].startswith(
            ("failsafe", "pilot")):
        return f"UAV controller {values['message']}"
    return None


COUNTERS = {"odometry": ("mocap: odometry", "accepted"),
            "joint_states": ("arm_controller: bus", "cycles"),
            "px4_setpoints": ("twin: px4", "setpoints_received")}
"""Rates of the flight from the nodes' own counters in their diagnostics: (status, key)."""

OVERRUNS = ("twin: physics", "overruns")
"""The twin's count of falls behind real time (by more than its ``max_lag_s``), reported for
the flight; the streams' rates judge what it did to the graph."""

READY_TIMEOUT_S = 15.0
"""How long ``arm`` may wait for fresh odometry, a valid reference and PX4."""

_RETRYABLE = ("odometry is not fresh", "no heartbeat from PX4", "no UAV reference received")
"""Refusals of ``arm`` that a moment can cure (besides a reference that is too old, and PX4's
TEMPORARILY_REJECTED: e.g. its view of the setpoint stream not yet fresh)."""


def _retryable(refusal: str) -> bool:
    return refusal.startswith(_RETRYABLE) or (refusal.startswith("UAV reference is")
                                              and refusal.endswith(" s old")) or (
        refusal.startswith("PX4 refused:") and "TEMPORARILY_REJECTED" in refusal)


def readiness(monitor: Monitor, max_odometry_age_s: float, max_reference_age_s: float
              ) -> list[str]:
    """The conditions for ``arm`` that the UAV controller's diagnostics say are not met."""
    link = monitor.diagnostic("uav_controller: px4_link")
    controller = monitor.diagnostic("uav_controller: controller") or {}
    missing = []
    if link is None or link["level"] != OK:
        missing.append("PX4 alive" + (f" ({link['message']})" if link else ""))
    odometry_age = float(controller.get("odometry_age_s", "inf"))
    if not odometry_age <= max_odometry_age_s:
        missing.append(f"odometry fresh ({odometry_age:.3f} s old, limit "
                       f"{max_odometry_age_s} s)")
    reference_age = float(controller.get("reference_age_s", "inf"))
    if not reference_age <= max_reference_age_s:
        missing.append(f"UAV reference valid and fresh ({reference_age:.3f} s old, limit "
                       f"{max_reference_age_s} s)")
    return missing


def arm_when_ready(graph: Graph, monitor: Monitor, max_odometry_age_s: float,
                   max_reference_age_s: float, timeout_s: float = READY_TIMEOUT_S) -> str:
    """Wait (at most ``timeout_s``) until the controller reports fresh odometry, a fresh
    reference and PX4 alive, then ``arm``, again while it is refused for freshness; the answer
    of the ``arm`` that succeeded, RuntimeError naming what was never ready."""
    deadline = time.monotonic() + timeout_s
    refusal = ""
    while True:
        graph.check()
        missing = readiness(monitor, max_odometry_age_s, max_reference_age_s)
        if not missing:
            answer = monitor.call("arm")
            if answer.success:
                return answer.message
            refusal = answer.message
            if not _retryable(refusal):
                raise RuntimeError(f"arm refused: {refusal}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"not ready to arm within {timeout_s} s: "
                               + "; ".join(missing or [f"arm refused: {refusal}"]))
        time.sleep(0.2)


def fly(graph: Graph, monitor: Monitor, duration_s: float, max_odometry_age_s: float,
        max_reference_age_s: float, progress=print,
        on_start: Callable[[], None] | None = None) -> dict[str, Any]:
    """Arm, start the mission, fly ``duration_s`` from its start, land; the flight's figures
    of merit (rates over the flight, setpoint sample ages). ``on_start()`` is called at the
    mission start (where a benchmark starts measuring)."""
    monitor.wait_for(tuple(topic for topic, _ in Monitor.STREAMS), 60.0, graph)
    monitor.stop_listening()  # seen: nothing needs them at 100 Hz in this process any more
    progress(f"arm: {arm_when_ready(graph, monitor, max_odometry_age_s, max_reference_age_s)}")
    answer = monitor.call("start_mission")
    if not answer.success:
        raise RuntimeError(f"start_mission refused: {answer.message}")
    progress(f"start_mission: {answer.message}")
    if on_start is not None:
        on_start()
    t0 = time.monotonic()
    start = {k: _counter(monitor, *v) for k, v in COUNTERS.items()}
    overruns = _counter(monitor, *OVERRUNS)
    while (elapsed := time.monotonic() - t0) < duration_s:
        graph.check()
        time.sleep(min(1.0, duration_s - elapsed))
        progress(f"\rflying {min(elapsed + 1.0, duration_s):5.1f} / {duration_s:.1f} s", end="")
    progress("")
    end = {k: _counter(monitor, *v) for k, v in COUNTERS.items()}
    now = _counter(monitor, *OVERRUNS)
    twin_overruns = now[1] - overruns[1] if overruns is not None and now is not None else None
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
             if start[k] is not None and end[k] is not None and end[k][0] > start[k][0]
             else 0.0 for k in COUNTERS}
    return {"rates_hz": rates, "twin_overruns": twin_overruns,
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
    init_process(["--ros-args", "-r", f"__ns:={args.namespace}"] if args.namespace else [])
    graph = None
    spinner = None
    bag = None
    flight: dict[str, Any] = {"rates_hz": {}}
    events: list[str] = []
    try:
        ref_cfg: ReferenceNodeConfig = node_config(ReferenceNodeConfig, "reference", files,
                                                   args.namespace)
        uav_cfg: UavControllerNodeConfig = node_config(UavControllerNodeConfig,
                                                       "uav_controller", files, args.namespace)
        graph = Graph(files, out, args.namespace)
        problems = check_files(graph.run_files, graph.namespace)
        if problems:  # between nodes: each one alone would have started
            for problem in problems:
                print(f"aerial-manip-bringup: {problem}", file=sys.stderr)
            return 2
        nominal = nominal_rates_hz(graph, files, args.namespace, ref_cfg, uav_cfg)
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
        flight = fly(graph, monitor, duration, uav_cfg.arm_max_odometry_age_s,
                     uav_cfg.reference_timeout_s, progress=print)
    except KeyboardInterrupt:
        return 130 if args.fly else 0
    except ConfigError as err:
        print(f"aerial-manip-bringup: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f"aerial-manip-bringup: {err}", file=sys.stderr)
        events.append(str(err).splitlines()[0])
    finally:
        if spinner is not None:
            spinner.stop()
            events[:0] = monitor.events
        if graph is not None:
            codes = graph.stop()  # the recorder closes the bag
            bad = {k: v for k, v in codes.items() if v != 0}
            if bad:
                events.append(f"nodes that did not exit cleanly: {bad}")
        rclpy.try_shutdown()
    result = {"scenario": ref_cfg.ee_reference.scenario_file, "case": ref_cfg.ee_reference.case,
              "flight_s": duration, **flight, "events": events}
    rates = {k: (v, nominal[k]) for k, v in flight["rates_hz"].items()}
    metrics = None
    if bag is not None:
        try:
            flown = report(bag, out, files, args.namespace, not args.no_figures,
                           "Example 2 flown by the ROS graph against the twin", duration)
        except BagError as err:
            print(f"aerial-manip-bringup: the flight's bag: {err}", file=sys.stderr)
            events.append(f"the flight's bag: {err}")
        else:
            metrics = flown["metrics"]
            result.update(bag=str(bag), metrics=metrics, bag_rates_hz=flown["rates_hz"],
                          figures=flown.get("figures", []))
            rates.update({f"bag {k}": (v, nominal[f"bag {k}"])
                          for k, v in flown["rates_hz"].items() if f"bag {k}" in nominal})
    verdict = judge(FlightOutcome(rates, metrics, events, require_metrics=bag is not None,
                                  twin_overruns=flight.get("twin_overruns")))
    result["verdict"] = {"passed": verdict.passed, "failures": list(verdict.failures)}
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"results: {out / 'metrics.json'}"
          + (f", {out / 'report.md'}, {len(result.get('figures', []))} figures; the bag: {bag} "
             "(aerial-manip-report, aerial-manip-play)" if metrics is not None else ""))
    print(verdict.line, flush=True)
    return 0 if verdict.passed else 1


def nominal_rates_hz(graph: Graph, files: list[Path], namespace: str,
                     ref_cfg: ReferenceNodeConfig, uav_cfg: UavControllerNodeConfig
                     ) -> dict[str, float]:
    """The rate each stream of the verdict should have (Hz), from the nodes' parameters: the
    counters of :data:`COUNTERS` and the recorded streams (``bag <topic>``)."""
    arm_hz = node_config(ArmControllerNodeConfig, "arm_controller", files, namespace).rate_hz
    mocap_hz = (node_config(TwinNodeConfig, "twin", files, namespace).mocap.rate_hz
                if graph.has_twin else MOCAP_RATE_HZ)
    return {"odometry": mocap_hz, "joint_states": arm_hz, "px4_setpoints": uav_cfg.rate_hz,
            "bag odom": mocap_hz, "bag joint_states": arm_hz, "bag reference/uav": ref_cfg.rate_hz,
            "bag setpoint/thrust": uav_cfg.rate_hz / uav_cfg.log_every_n_ticks}


if __name__ == "__main__":
    raise SystemExit(main())
