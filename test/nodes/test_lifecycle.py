"""The hardware nodes as managed (lifecycle) nodes, against the twin's emulators.

arm_controller on the bus emulator (a pty): configure leaves every servo's torque off, activate
turns it on with joint_states flowing, deactivate turns it off again, cleanup closes the bus.
uav_controller on the PX4 emulator (UDP): configure opens the link, activate starts the setpoint
stream, the flight services are refused unless active, deactivate is refused in flight; its
services are under the node. As processes: autostart false waits unconfigured for the lifecycle
services (on either executor), a missing serial device stops the start with one line.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import State as StateMsg
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import Odometry
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from aerial_manip_ros.core.rotations import R_to_euler_zxy, quat_to_R
from aerial_manip_ros.nodes.arm_controller_node import ArmControllerNode
from aerial_manip_ros.nodes.common import (
    COMMAND_QOS,
    EXECUTORS,
    OK,
    SENSOR_QOS,
    WARN,
    SpinThread,
    stamp_to_s,
)
from aerial_manip_ros.nodes.graph import free_udp_port
from aerial_manip_ros.nodes.msgs import (
    OdometrySample,
    PointReference,
    odometry_msg,
    point_reference_msg,
)
from aerial_manip_ros.nodes.uav_controller_node import FlightState, UavControllerNode
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.px4_emulator import Px4Emulator, Px4EmulatorConfig
from aerial_manip_ros.twin.realtime import RealtimeTwin, hold_joints

pytestmark = [pytest.mark.ros, pytest.mark.twin]

REPO = Path(__file__).resolve().parents[2]
TWIN_YAML = REPO / "config" / "twin.yaml"
JOINTS = ("joint1", "joint2", "joint3")
SERVOS = {1: (0, 2048, 1), 2: (1, 2048, 1), 3: (2, 2048, 1)}
ETA0 = np.array([0.0, 0.5, 1.0])
Z3 = np.zeros(3)
Z66 = np.zeros((6, 6))
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


# -- helpers ---------------------------------------------------------------------------------


def wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def level(s) -> int:
    return s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)


def newest(arrays: list, name: str, after_s: float):
    """The newest status ``<node>: <name>`` of a DiagnosticArray stamped after ``after_s``."""
    found = [s for a in arrays if stamp_to_s(a.header.stamp) > after_s
             for s in a.status if s.name.endswith(f": {name}")]
    return found[-1] if found else None


def call(spin, nodes, client, request, timeout_s: float = 10.0):
    assert spin(nodes, client.service_is_ready, 5.0), f"service {client.srv_name} not up"
    future = client.call_async(request)
    assert spin(nodes, future.done, timeout_s), f"no answer from {client.srv_name}"
    return future.result()


class Lifecycle:
    """A node's lifecycle services, called from ``probe`` (what `ros2 lifecycle` calls)."""

    def __init__(self, probe: Node, node_name: str, spin, nodes) -> None:
        self._change = probe.create_client(ChangeState, f"{node_name}/change_state")
        self._get = probe.create_client(GetState, f"{node_name}/get_state")
        self._spin, self._nodes = spin, nodes

    def get(self) -> str:
        return call(self._spin, self._nodes, self._get, GetState.Request()).current_state.label

    def set(self, transition_id: int) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition_id))
        return call(self._spin, self._nodes, self._change, request, 20.0).success


def statuses_after(spin, nodes, diags: list, name: str, timeout_s: float = 3.0):
    """The first status ``name`` published after now."""
    t0 = time.time()
    assert spin(nodes, lambda: newest(diags, name, t0) is not None, timeout_s), \
        f"no {name} status"
    return newest(diags, name, t0)


# -- arm_controller in-process on the bus emulator --------------------------------------------


def arm_params(port: str, **extra) -> dict:
    limits = {"joint1": [-3.1416, 3.1416], "joint2": [-0.7, 2.2], "joint3": [-2.2, 2.2]}
    joints = {name: {"servo_id": i + 1, "limits_rad": limits[name], "zero_offset_ticks": 2048,
                     "direction": 1} for i, name in enumerate(JOINTS)}
    return {"reference_timeout_s": 0.3, "port_wait_s": 2.0,
            "bus": {"port": port, "bus_watchdog_ms": 500, "reply_timeout_ms": 20.0,
                    "joints": {"names": list(JOINTS), **joints}}, **extra}


@pytest.mark.flaky(reruns=2)
def test_arm_controller_torque_follows_configure_activate_deactivate_and_cleanup(ros, spin):
    with DxlBusEmulator(DxlBusEmulatorConfig(), None, SERVOS) as bus:
        ros(arm_params(bus.port_path), "arm_controller")
        node, probe = ArmControllerNode(), Node("probe")
        nodes = [node, probe]
        try:
            states: list[JointState] = []
            probe.create_subscription(JointState, "joint_states", states.append, SENSOR_QOS)
            diags: list[DiagnosticArray] = []
            probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
            lifecycle = Lifecycle(probe, "/arm_controller", spin, nodes)

            # constructed: unconfigured, the bus untouched
            assert lifecycle.get() == "unconfigured"
            s = statuses_after(spin, nodes, diags, "bus")
            assert level(s) == WARN and s.message.startswith("unconfigured")
            assert s.hardware_id == bus.port_path

            # configure: the servos checked, every torque still off, nothing published
            assert lifecycle.set(Transition.TRANSITION_CONFIGURE), node.failure
            assert lifecycle.get() == "inactive"
            assert node.runner is not None and node.runner.running
            assert not bus.any_torque_enabled()
            assert all(s.operating_mode == 0 for s in bus.status().servos.values())  # current
            spin(nodes, lambda: False, 0.3)
            assert states == [] and not bus.any_torque_enabled()
            s = statuses_after(spin, nodes, diags, "bus")
            assert level(s) == WARN and s.message.startswith("inactive")

            # activate: torque on, joint_states flowing, the bus OK
            assert lifecycle.set(Transition.TRANSITION_ACTIVATE), node.failure
            assert lifecycle.get() == "active"
            assert bus.any_torque_enabled()
            assert spin(nodes, lambda: len(states) >= 20, 5.0), f"{len(states)} joint states"
            assert list(states[-1].name) == list(JOINTS)
            # stamped on the node clock at the read: a few ms old, not more
            assert 0.0 <= time.time() - stamp_to_s(states[-1].header.stamp) < 0.5
            assert spin(nodes, lambda: (s := newest(diags, "bus", time.time() - 0.6))
                        is not None and level(s) == OK and s.message == "cycling", 3.0)

            # deactivate: the cycle stopped, torque off, the bus still open
            assert lifecycle.set(Transition.TRANSITION_DEACTIVATE), node.failure
            assert lifecycle.get() == "inactive"
            assert not bus.any_torque_enabled()
            assert node.runner.running and not node.runner.cycling
            spin(nodes, lambda: False, 0.2)  # the last samples in flight
            n = len(states)
            spin(nodes, lambda: False, 0.3)
            assert len(states) == n, "joint_states kept flowing after deactivate"
            s = statuses_after(spin, nodes, diags, "bus")
            assert level(s) == WARN and "torque off" in s.message

            # activate again: the same bus, torque on again
            assert lifecycle.set(Transition.TRANSITION_ACTIVATE), node.failure
            assert bus.any_torque_enabled()
            assert spin(nodes, lambda: len(states) >= n + 10, 5.0)
            assert lifecycle.set(Transition.TRANSITION_DEACTIVATE), node.failure
            assert not bus.any_torque_enabled()

            # cleanup: the bus closed, unconfigured
            assert lifecycle.set(Transition.TRANSITION_CLEANUP), node.failure
            assert lifecycle.get() == "unconfigured" and node.runner is None
            assert not bus.any_torque_enabled()
            s = statuses_after(spin, nodes, diags, "bus")
            assert level(s) == WARN and s.message.startswith("unconfigured")

            # and configure again, then the safe shutdown from active
            assert lifecycle.set(Transition.TRANSITION_CONFIGURE), node.failure
            assert lifecycle.set(Transition.TRANSITION_ACTIVATE), node.failure
            assert bus.any_torque_enabled()
            node.close()
            assert not bus.any_torque_enabled()
            assert node.lifecycle_state == "finalized"
        finally:
            node.close()
            node.destroy_node()
            probe.destroy_node()


def test_arm_controller_configure_without_the_port_fails_naming_it_and_stays_unconfigured(
        ros, tmp_path):
    port = str(tmp_path / "ttyACM0")
    ros(arm_params(port, port_wait_s=0.2), "arm_controller")
    node = ArmControllerNode()
    try:
        assert node.trigger_configure() == FAILURE
        assert node.failure == f"bus.port {port!r} does not exist (waited 0.2 s)"
        assert node.lifecycle_state == "unconfigured" and node.runner is None
        assert node._state_machine.current_state[1] == "unconfigured"
    finally:
        node.close()
        node.destroy_node()


# -- uav_controller in-process on the PX4 emulator --------------------------------------------


@contextlib.contextmanager
def uav_rig(ros, spin) -> Iterator[tuple[UavControllerNode, Node, Px4Emulator]]:
    """The node (unconfigured) on the PX4 emulator and the twin, fed fresh odometry and a
    reference at the vehicle by ``probe``."""
    port = free_udp_port()
    ros({"odometry_timeout_s": 0.3, "arm_max_odometry_age_s": 0.15, "reference_timeout_s": 0.3,
         "link": {"url": f"udpin:127.0.0.1:{port}"}}, "uav_controller")
    plant = TwinPlant(timestep_s=0.002)
    plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
    twin = RealtimeTwin(plant, physics_hz=500.0)
    hold_joints(twin, ETA0, kp=8.0, kd=0.4)
    emulator = Px4Emulator(Px4EmulatorConfig(url=f"udpout:127.0.0.1:{port}"), twin)
    twin.start()
    node, probe = UavControllerNode(), Node("probe")
    try:
        odom_pub = probe.create_publisher(Odometry, "odom", SENSOR_QOS)
        ref_pub = probe.create_publisher(MultiDOFJointTrajectory, "reference/uav", COMMAND_QOS)

        def feed() -> None:
            s = twin.snapshot()
            now = time.time()
            odom_pub.publish(odometry_msg(OdometrySample(now, s.p_W_B, s.quat_W_B_wxyz, s.v_W_B,
                                                         s.omega_B, Z66, Z66)))
            yaw = R_to_euler_zxy(quat_to_R(s.quat_W_B_wxyz))[2]
            ref_pub.publish(point_reference_msg(PointReference(now, s.p_W_B, Z3, Z3, yaw),
                                                "base_link"))

        probe.create_timer(0.01, feed)
        yield node, probe, emulator
    finally:
        with contextlib.suppress(Exception):
            node.close()
        node.destroy_node()
        probe.destroy_node()
        emulator.stop()
        twin.stop()


@pytest.mark.flaky(reruns=2)
def test_uav_controller_streams_only_while_active_and_refuses_flight_services_otherwise(
        ros, spin):
    with uav_rig(ros, spin) as (node, probe, emulator):
        nodes = [node, probe]
        clients = {name: probe.create_client(Trigger, f"/uav_controller/{name}")
                   for name in ("arm", "start_mission", "land", "kill")}
        lifecycle = Lifecycle(probe, "/uav_controller", spin, nodes)

        def trigger(name: str) -> Trigger.Response:
            return call(spin, nodes, clients[name], Trigger.Request(), 20.0)

        # services under the node, none at the root any more
        assert spin(nodes, lambda: all(c.service_is_ready() for c in clients.values()), 5.0)
        names = {n for n, _ in probe.get_service_names_and_types()}
        assert {"/uav_controller/arm", "/uav_controller/start_mission", "/uav_controller/land",
                "/uav_controller/kill", "/uav_controller/change_state",
                "/uav_controller/get_state"} <= names
        assert not names & {"/arm", "/start_mission", "/land", "/kill"}

        # unconfigured: no link, every service refused
        assert lifecycle.get() == "unconfigured" and node.link is None
        for name in ("arm", "start_mission", "land"):
            answer = trigger(name)
            assert not answer.success and answer.message == "uav_controller is unconfigured"
        answer = trigger("kill")
        assert not answer.success and "no link to PX4" in answer.message, answer.message

        # configure: the link open (PX4 heard), no setpoint streamed, arm refused
        assert lifecycle.set(Transition.TRANSITION_CONFIGURE), node.failure
        emulator.start()  # after the link: it listens on the port by now
        assert spin(nodes, lambda: node.link.state().link_alive, 5.0)
        spin(nodes, lambda: False, 0.3)
        assert emulator.status().setpoints_received == 0
        answer = trigger("arm")
        assert not answer.success and answer.message == "uav_controller is inactive"
        assert not emulator.status().armed

        # activate: the stream runs; arm when ready
        assert lifecycle.set(Transition.TRANSITION_ACTIVATE), node.failure
        assert spin(nodes, lambda: emulator.status().setpoints_received > 50, 3.0)
        assert spin(nodes, lambda: node._ref is not None and node._odom is not None
                    and time.time() - node._odom.stamp_s < 0.05, 3.0)
        answer = trigger("arm")
        assert answer.success, answer.message
        assert emulator.status().armed and node.state == FlightState.ARMED

        # armed, then flying: deactivate refused, the stream goes on
        assert not lifecycle.set(Transition.TRANSITION_DEACTIVATE)
        assert lifecycle.get() == "active" and "armed" in node.failure, node.failure
        assert trigger("start_mission").success
        assert node.trigger_deactivate() == FAILURE and "flying" in node.failure, node.failure
        sent = emulator.status().setpoints_received
        assert spin(nodes, lambda: emulator.status().setpoints_received > sent + 20, 2.0)

        # killed: motors stopped; now deactivate stops the stream
        assert trigger("kill").success
        assert spin(nodes, lambda: not emulator.status().armed, 3.0)
        # refused until PX4 itself reports disarmed (its next HEARTBEAT)
        assert spin(nodes, lambda: not node.link.state().armed, 3.0)
        assert lifecycle.set(Transition.TRANSITION_DEACTIVATE), node.failure
        assert lifecycle.get() == "inactive"
        spin(nodes, lambda: False, 0.2)
        sent = emulator.status().setpoints_received
        spin(nodes, lambda: False, 0.3)
        assert emulator.status().setpoints_received == sent, "setpoints after deactivate"
        answer = trigger("land")
        assert not answer.success and answer.message == "uav_controller is inactive"
        assert trigger("kill").success  # kill works whenever the link is open

        # cleanup: the link closed
        assert lifecycle.set(Transition.TRANSITION_CLEANUP), node.failure
        assert lifecycle.get() == "unconfigured" and node.link is None


def test_uav_controller_services_are_under_its_namespace(ros, spin):
    ros({"link": {"url": f"udpin:127.0.0.1:{free_udp_port()}"}}, "uav_controller")
    node, probe = UavControllerNode(namespace="/drone1"), Node("probe")
    try:
        expected = {f"/drone1/uav_controller/{s}" for s in ("arm", "start_mission", "land",
                                                            "kill", "get_state")}
        assert spin([node, probe], lambda: expected <= {
            n for n, _ in probe.get_service_names_and_types()}, 5.0)
    finally:
        node.close()
        node.destroy_node()
        probe.destroy_node()


def test_uav_controller_diagnostics_show_the_lifecycle_state_and_the_link_url(ros, spin):
    url = f"udpin:127.0.0.1:{free_udp_port()}"
    ros({"link": {"url": url}}, "uav_controller")
    node, probe = UavControllerNode(), Node("probe")
    nodes = [node, probe]
    try:
        diags: list[DiagnosticArray] = []
        probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
        controller = statuses_after(spin, nodes, diags, "controller")
        link = statuses_after(spin, nodes, diags, "px4_link")
        assert level(controller) == WARN and controller.message == "unconfigured"
        assert level(link) == WARN and link.hardware_id == url
        assert node.trigger_configure() == SUCCESS
        controller = statuses_after(spin, nodes, diags, "controller")
        link = statuses_after(spin, nodes, diags, "px4_link")
        assert level(controller) == WARN and controller.message == "inactive"
        assert link.hardware_id == url and "lifecycle" in {kv.key for kv in link.values}
    finally:
        node.close()
        node.destroy_node()
        probe.destroy_node()


# -- as processes -------------------------------------------------------------------------------


def node_process(module: str, *ros_args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", f"aerial_manip_ros.nodes.{module}",
                             "--ros-args", *ros_args], env=dict(os.environ), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_uav_controller_process_without_its_serial_device_exits_1_with_one_line():
    url = "/dev/ttyUSB_aerial_manip_missing0:921600"
    proc = node_process("uav_controller_node", "-p", f"link.url:={url}")
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    assert stderr.splitlines() == [f"[uav_controller] cannot start: link.url {url!r}: "
                                   "no such device"], stderr
    assert "Traceback" not in stderr


@pytest.mark.flaky(reruns=2)  # real time on a shared machine
@pytest.mark.parametrize("executor", EXECUTORS)
def test_arm_controller_process_with_autostart_false_waits_unconfigured_for_the_services(
        executor, ros, spin):
    """The lifecycle services are served by either executor (the EventsExecutor by default):
    get_state, then configure (torque off), activate (torque on), deactivate (torque off);
    SIGINT from inactive stops the process cleanly."""
    ros()
    plant = TwinPlant(timestep_s=0.002)
    plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
    twin = RealtimeTwin(plant, physics_hz=500.0)
    bus = DxlBusEmulator(DxlBusEmulatorConfig(physics_loop_hz=500.0), twin, SERVOS)
    twin.start()
    bus.start()
    probe = Node("probe")
    states: list[JointState] = []
    probe.create_subscription(JointState, "/joint_states", states.append, SENSOR_QOS)
    get = probe.create_client(GetState, "/arm_controller/get_state")
    change = probe.create_client(ChangeState, "/arm_controller/change_state")
    spinner = SpinThread(probe)
    proc = node_process("arm_controller_node", "--params-file", str(TWIN_YAML),
                        "-p", f"bus.port:={bus.port_path}", "-p", "autostart:=false",
                        "-p", f"executor:={executor}")

    def ask(client, request, timeout_s: float = 15.0):
        future = client.call_async(request)
        assert wait(future.done, timeout_s), f"no answer from {client.srv_name}"
        return future.result()

    def transition(transition_id: int) -> bool:
        return ask(change, ChangeState.Request(transition=Transition(id=transition_id))).success

    try:
        assert get.wait_for_service(timeout_sec=30.0) and proc.poll() is None, \
            proc.poll() is not None and proc.communicate()[1]
        state = ask(get, GetState.Request()).current_state
        assert (state.id, state.label) == (StateMsg.PRIMARY_STATE_UNCONFIGURED, "unconfigured")
        time.sleep(0.3)
        assert states == [] and not bus.any_torque_enabled()

        assert transition(Transition.TRANSITION_CONFIGURE)
        assert ask(get, GetState.Request()).current_state.label == "inactive"
        assert not bus.any_torque_enabled()
        assert transition(Transition.TRANSITION_ACTIVATE)
        assert bus.any_torque_enabled()
        assert wait(lambda: len(states) >= 20, 5.0), f"{len(states)} joint states"
        assert transition(Transition.TRANSITION_DEACTIVATE)
        assert ask(get, GetState.Request()).current_state.label == "inactive"
        assert not bus.any_torque_enabled()

        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=20)
        assert proc.returncode == 0, stderr
        assert "Traceback" not in stderr, stderr
        assert not bus.any_torque_enabled()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        spinner.stop()
        probe.destroy_node()
        bus.stop()
        twin.stop()
