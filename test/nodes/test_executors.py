"""The executors every process runs on (nodes/common.py): both kinds serve timers,
subscriptions, services and messages published from a node's own threads; a node process on
either stops cleanly on SIGINT, SIGTERM and a second SIGINT, with its safe shutdown (the arm's
bus torque off)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.nodes.common import EXECUTORS, SENSOR_QOS, SpinThread, make_executor
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.realtime import RealtimeTwin

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
TWIN_YAML = REPO / "config" / "twin.yaml"


def wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.mark.parametrize("kind", EXECUTORS)
def test_each_executor_serves_timers_subscriptions_services_and_thread_publishers(kind, ros):
    ros()
    server, client = Node("server"), Node("client")
    ticks, received, served = [], [], []
    server.create_timer(0.01, lambda: ticks.append(time.monotonic()))
    server.create_subscription(String, "chatter", lambda m: received.append(m.data), 100)

    def handle(request, response):
        served.append(threading.current_thread().name)
        response.success, response.message = True, "done"
        return response

    server.create_service(Trigger, "do", handle)
    pub = client.create_publisher(String, "chatter", 100)
    trigger = client.create_client(Trigger, "do")
    spinner = SpinThread(server, client, kind=kind, name="under_test")
    try:
        assert wait(lambda: pub.get_subscription_count() >= 1, 5.0)
        publisher = threading.Thread(target=lambda: [pub.publish(String(data=str(i)))
                                                     or time.sleep(0.002) for i in range(50)])
        publisher.start()  # published from a thread of the node's own, not the executor's
        publisher.join()
        assert trigger.wait_for_service(timeout_sec=5.0)
        future = trigger.call_async(Trigger.Request())
        assert wait(future.done, 5.0), "no answer from the service"
        assert future.result().message == "done"
        assert wait(lambda: len(received) == 50, 5.0), len(received)
        assert received == [str(i) for i in range(50)]
        t0 = len(ticks)
        time.sleep(0.5)
        assert 35 <= len(ticks) - t0 <= 65, "a 100 Hz timer over 0.5 s"
        assert served == ["under_test"]
    finally:
        spinner.stop()
        server.destroy_node()
        client.destroy_node()


def test_an_unknown_executor_is_refused_by_name():
    with pytest.raises(ConfigError) as err:
        make_executor("multi_threaded")
    assert err.value.key == "executor"


def node_process(module: str, *ros_args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", f"aerial_manip_ros.nodes.{module}",
                             "--ros-args", *ros_args], env=dict(os.environ), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_bad_executor_parameter_exits_2_naming_it():
    proc = node_process("mocap_node", "-p", "executor:=multi_threaded")
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 2, stderr
    assert "executor" in stderr and "multi_threaded" in stderr, stderr
    assert "Traceback" not in stderr


SERVOS = {1: (0, 2048, 1), 2: (1, 2048, 1), 3: (2, 2048, 1)}  # as config/twin.yaml wires them


@pytest.mark.twin
@pytest.mark.flaky(reruns=2)  # real time on a shared machine: a stalled host can trip the bus
@pytest.mark.parametrize("executor", EXECUTORS)
@pytest.mark.parametrize("sigs", [(signal.SIGINT,), (signal.SIGTERM,),
                                  (signal.SIGINT, signal.SIGINT)],
                         ids=["SIGINT", "SIGTERM", "SIGINT-twice"])
def test_the_arm_controller_process_stops_cleanly_with_the_torque_off(sigs, executor, ros):
    """The bus cycling under torque, then the signals (a terminal's Ctrl-C and a launcher's
    both reach a node): exit 0, no traceback, every servo's torque off."""
    ros()
    plant = TwinPlant(timestep_s=0.002)
    plant.place(np.zeros(3), 0.0, np.array([0.0, 0.5, 1.0]), on_ground=True)
    twin = RealtimeTwin(plant, physics_hz=500.0)
    bus = DxlBusEmulator(DxlBusEmulatorConfig(physics_loop_hz=500.0), twin, SERVOS)
    twin.start()
    bus.start()
    probe = Node("probe")
    states: list[JointState] = []
    probe.create_subscription(JointState, "/joint_states", states.append, SENSOR_QOS)
    spinner = SpinThread(probe)
    proc = node_process("arm_controller_node", "--params-file", str(TWIN_YAML),
                        "-p", f"bus.port:={bus.port_path}", "-p", f"executor:={executor}")
    try:
        assert wait(lambda: len(states) >= 20 or proc.poll() is not None, 30.0), \
            "no joint states"
        assert proc.poll() is None, proc.communicate()[1]
        assert bus.any_torque_enabled()
        for sig in sigs:
            proc.send_signal(sig)
            time.sleep(0.05)
        _, stderr = proc.communicate(timeout=20)
        assert proc.returncode == 0, stderr
        assert "Traceback" not in stderr, stderr
        assert not bus.any_torque_enabled(), "a servo kept its torque on after the stop"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        spinner.stop()
        probe.destroy_node()
        bus.stop()
        twin.stop()
