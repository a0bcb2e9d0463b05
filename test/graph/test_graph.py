"""The whole graph as separate processes against the twin in real time (the README's main
command and the failures it must survive). Slow: tens of seconds of flight each."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter

from aerial_manip_ros.nodes.bringup import Monitor, arm_when_ready
from aerial_manip_ros.nodes.common import SpinThread
from aerial_manip_ros.nodes.graph import Graph
from aerial_manip_ros.nodes.verdict import FlightGates

pytestmark = [pytest.mark.slow, pytest.mark.twin, pytest.mark.ros]

CONFIG = Path(__file__).resolve().parents[2] / "config" / "twin.yaml"
NOMINAL_HZ = {"odometry": 120.0, "px4_setpoints": 200.0, "joint_states": 100.0}
GATES = FlightGates()


def test_the_graph_flies_example_2_against_the_twin(tmp_path):
    """≥ 30 s of Example 2 with MOCAP noise (σ = 1 mm, 0.5° in twin.yaml), the README's
    command, recorded: its verdict PASS, with the gates of every flight (EE RMSE after
    take-off ≤ 3 cm, the UAV outside r, every stream ≥ 95 % of its rate, clean exits)."""
    out = tmp_path / "flight"
    result = subprocess.run(
        [sys.executable, "-m", "aerial_manip_ros.nodes.bringup", "--fly", "--duration", "30",
         "--out", str(out), "--no-figures"], env=dict(os.environ), capture_output=True,
        text=True, timeout=240)
    print(result.stdout[-3000:], result.stderr[-3000:])
    verdict = result.stdout.strip().splitlines()[-1]
    assert result.returncode == 0 and verdict.startswith("PASS: "), verdict
    report = json.loads((out / "metrics.json").read_text())
    assert report["verdict"] == {"passed": True, "failures": []}
    assert report["events"] == []
    metrics = report["metrics"]
    assert report["flight_s"] >= 30.0
    assert metrics["ee_rmse_after_takeoff_m"] <= GATES.max_ee_rmse_m, metrics
    assert metrics["min_obstacle_clearance_m"] > 0.0, metrics
    for stream, nominal in NOMINAL_HZ.items():
        assert report["rates_hz"][stream] >= GATES.min_rate_fraction * nominal, report
    assert report["bag_rates_hz"]["odom"] >= GATES.min_rate_fraction * NOMINAL_HZ["odometry"]


def wait_until(predicate, timeout_s: float, what: str, graph: Graph | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if graph is not None:
            graph.check()
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def px4_mode(monitor: Monitor) -> str | None:
    status = monitor.diagnostic("twin: px4")
    return None if status is None else status["message"]


def call(monitor: Monitor, client, request, timeout_s: float = 10.0):
    assert client.wait_for_service(timeout_sec=timeout_s)
    future = client.call_async(request)
    wait_until(future.done, timeout_s, f"an answer from {client.srv_name}")
    return future.result()


def test_bad_inputs_and_a_mocap_dropout_end_as_specified_with_the_graph_running(tmp_path):
    rclpy.init()
    graph = Graph([CONFIG], tmp_path / "graph")
    spinner = None
    try:
        graph.start()
        monitor = Monitor()
        spinner = SpinThread(monitor)
        wait_until(lambda: (monitor.diagnostic("mocap: odometry") or {}).get("message")
                   == "streaming", 60.0, "odometry", graph)
        monitor.wait_for(("reference/uav", "joint_states"), 30.0, graph)

        # a bad value in a YAML file: that node stops at start-up naming the parameter
        bad = tmp_path / "bad.yaml"
        bad.write_text(yaml.safe_dump({"/**/mocap_bad": {"ros__parameters": {
            "filter": {"gate_m": -1.0}}}}))
        process = graph.start_node("mocap", [bad], name="mocap_bad")
        assert process.wait(30.0) == 2
        del graph.processes["mocap_bad"]
        log = (graph.out / "logs" / "mocap_bad.log").read_text()
        assert "filter.gate_m" in log and "must be > 0" in log, log

        # a bad runtime change (ros2 param set): refused, the old value stays in force
        setter = monitor.create_client(SetParameters, "/uav_controller/set_parameters")
        getter = monitor.create_client(GetParameters, "/uav_controller/get_parameters")
        bad_k1 = Parameter("controller.k1", value=[-1.0, 1.0, 1.0]).to_parameter_msg()
        result = call(monitor, setter, SetParameters.Request(parameters=[bad_k1])).results[0]
        assert not result.successful and "controller.k1" in result.reason, result
        value = call(monitor, getter, GetParameters.Request(names=["controller.k1"])).values[0]
        assert list(value.double_array_value) == [1.0, 1.0, 1.0]

        # stale odometry at arm time: refused, nothing armed
        monitor.set_mocap(False)
        time.sleep(0.5)
        answer = monitor.call("arm")
        assert not answer.success and "odometry" in answer.message, answer.message
        status = monitor.diagnostic("mocap: odometry")
        wait_until(lambda: (monitor.diagnostic("mocap: odometry") or {}).get("level") == 2,
                   5.0, "the mocap node to report the stream stale", graph)
        monitor.set_mocap(True)
        wait_until(lambda: (monitor.diagnostic("mocap: odometry") or {}).get("message")
                   == "streaming", 10.0, "odometry again", graph)
        assert (monitor.diagnostic("twin: px4") or {}).get("armed") == "False", status

        # a MOCAP dropout mid-flight: a short one is ridden through, a long one lands
        arm_when_ready(graph, monitor, max_odometry_age_s=0.15, max_reference_age_s=0.3)
        assert monitor.call("start_mission").success
        time.sleep(9.0)  # past the take-off
        assert px4_mode(monitor) == "OFFBOARD"
        monitor.set_mocap(False)
        time.sleep(0.1)  # under the twin's odometry_timeout_s (0.5 s)
        monitor.set_mocap(True)
        time.sleep(1.5)
        assert px4_mode(monitor) == "OFFBOARD"
        monitor.set_mocap(False)
        wait_until(lambda: px4_mode(monitor) == "AUTO.LAND", 5.0, "PX4 to land", graph)
        # the controller says why (its diagnostics come at 2 Hz)
        wait_until(lambda: "odometry" in (monitor.diagnostic("uav_controller: controller")
                                          or {}).get("message", ""), 3.0,
                   "the failsafe in the controller's diagnostics", graph)
        monitor.set_mocap(True)
        time.sleep(2.0)
        graph.check("twin", "mocap", "arm_controller", "reference", "uav_controller")
    finally:
        if spinner is not None:
            spinner.stop()
        codes = graph.stop()
        rclpy.try_shutdown()
    assert all(code == 0 for code in codes.values()), codes
