"""The UAV controller's flight states against the PX4 emulator and the twin, in-process: PX4
leaving OFFBOARD (an RC switch, PX4's failsafe) → ``pilot`` with the stream stopped and no
re-engagement until ``resume``; a controller started under an armed vehicle streams nothing;
``land`` holds while the arm stows; a reference far from the vehicle is refused; the flight
state on ``flight_state``."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from aerial_manip_ros.core.rotations import R_to_euler_zxy, quat_to_R
from aerial_manip_ros.nodes.common import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS
from aerial_manip_ros.nodes.graph import free_udp_port
from aerial_manip_ros.nodes.msgs import (
    OdometrySample,
    PointReference,
    odometry_msg,
    point_reference_msg,
)
from aerial_manip_ros.nodes.uav_controller_node import FlightState, UavControllerNode
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.px4_emulator import Px4Emulator, Px4EmulatorConfig
from aerial_manip_ros.twin.realtime import RealtimeTwin, hold_joints

pytestmark = [pytest.mark.ros, pytest.mark.twin]

ETA0 = np.array([0.0, 0.5, 1.0])
Z3 = np.zeros(3)
Z66 = np.zeros((6, 6))
LAND_STOW_S = 0.6


@dataclass
class Rig:
    node: UavControllerNode
    probe: Node
    emulator: Px4Emulator
    twin: RealtimeTwin
    clients: dict
    states: list[str] = field(default_factory=list)
    ref_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def nodes(self) -> list[Node]:
        return [self.node, self.probe]

    def call(self, spin, name: str, timeout_s: float = 15.0) -> Trigger.Response:
        future = self.clients[name].call_async(Trigger.Request())
        assert spin(self.nodes, future.done, timeout_s), f"{name}: no answer"
        return future.result()

    def setpoints_in(self, spin, seconds: float) -> int:
        before = self.emulator.status().setpoints_received
        spin(self.nodes, lambda: False, seconds)
        return self.emulator.status().setpoints_received - before


def init_ros(ros, port: int) -> None:
    ros({"odometry_timeout_s": 0.3, "arm_max_odometry_age_s": 0.15, "reference_timeout_s": 0.3,
         "land_stow_s": LAND_STOW_S, "link": {"url": f"udpin:127.0.0.1:{port}"}},
        "uav_controller")


@contextlib.contextmanager
def make_rig(spin, port: int, emulator: Px4Emulator | None = None,
             twin: RealtimeTwin | None = None, probe_name: str = "probe") -> Iterator[Rig]:
    """The node (and, unless given, a fresh emulator and twin) on ``port`` (rclpy initialized
    by :func:`init_ros`), fed fresh odometry and a reference at the vehicle (plus
    ``rig.ref_offset``)."""
    own = emulator is None
    if own:
        plant = TwinPlant(timestep_s=0.002)
        plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
        twin = RealtimeTwin(plant, physics_hz=500.0)
        hold_joints(twin, ETA0, kp=8.0, kd=0.4)
        emulator = Px4Emulator(Px4EmulatorConfig(url=f"udpout:127.0.0.1:{port}"), twin)
        twin.start()
    node = UavControllerNode()
    probe = Node(probe_name)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.failure
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS, node.failure
        if own:
            emulator.start()
        odom_pub = probe.create_publisher(Odometry, "odom", SENSOR_QOS)
        ref_pub = probe.create_publisher(MultiDOFJointTrajectory, "reference/uav", COMMAND_QOS)
        rig = Rig(node, probe, emulator, twin, {})
        probe.create_subscription(String, "flight_state", lambda m: rig.states.append(m.data),
                                  LATCHED_QOS)

        def feed() -> None:
            s = twin.snapshot()
            now = time.time()
            odom_pub.publish(odometry_msg(OdometrySample(now, s.p_W_B, s.quat_W_B_wxyz, s.v_W_B,
                                                         s.omega_B, Z66, Z66)))
            yaw = R_to_euler_zxy(quat_to_R(s.quat_W_B_wxyz))[2]
            ref_pub.publish(point_reference_msg(PointReference(
                now, s.p_W_B + rig.ref_offset, Z3, Z3, yaw), "base_link"))

        probe.create_timer(0.01, feed)
        rig.clients.update({name: probe.create_client(Trigger, f"/uav_controller/{name}")
                            for name in ("arm", "start_mission", "land", "kill", "resume")})
        assert spin(rig.nodes, lambda: node.link.state().link_alive, 5.0)
        assert spin(rig.nodes, lambda: node._ref is not None
                    and time.time() - node._odom.stamp_s < 0.05, 3.0)
        assert spin(rig.nodes, lambda: all(c.service_is_ready()
                                           for c in rig.clients.values()), 5.0)
        yield rig
    finally:
        with contextlib.suppress(Exception):
            node.close()
        with contextlib.suppress(Exception):
            node.destroy_node()
        probe.destroy_node()
        if own:
            emulator.stop()
            twin.stop()


@pytest.fixture
def rig(ros, spin) -> Iterator[Rig]:
    port = free_udp_port()
    init_ros(ros, port)
    with make_rig(spin, port) as rig:
        yield rig


def fly(rig: Rig, spin) -> None:
    """arm + start_mission (the reference at the vehicle: it stays where it is)."""
    answer = rig.call(spin, "arm")
    assert answer.success, answer.message
    answer = rig.call(spin, "start_mission")
    assert answer.success, answer.message
    assert rig.node.state == FlightState.FLYING


def wait_state(rig: Rig, spin, state: FlightState, timeout_s: float = 5.0) -> bool:
    return spin(rig.nodes, lambda: rig.node.state == state, timeout_s)


@pytest.mark.parametrize("fault", [("rc_mode", "POSCTL"), ("failsafe", "hold")])
def test_offboard_left_in_flight_stops_the_stream_until_resume(rig, spin, fault):
    fly(rig, spin)
    assert rig.setpoints_in(spin, 0.3) > 20
    rig.emulator.inject(*fault)
    assert wait_state(rig, spin, FlightState.PILOT, 3.0), rig.node.state
    spin(rig.nodes, lambda: False, 0.3)  # setpoints already on the wire
    assert rig.setpoints_in(spin, 1.0) == 0, "the controller fights the pilot"
    assert rig.node.state == FlightState.PILOT, "re-engaged unasked"
    assert spin(rig.nodes, lambda: "pilot" in rig.states, 2.0), rig.states
    diagnostics = rig.node._diagnostics()[0]
    assert diagnostics.message.startswith("pilot: PX4 left OFFBOARD")
    answer = rig.call(spin, "resume")
    assert answer.success, answer.message
    assert rig.node.state == FlightState.FLYING
    assert rig.emulator.status().mode == "OFFBOARD"
    assert rig.setpoints_in(spin, 0.3) > 20


def test_resume_refused_unless_pilot_or_with_a_distant_reference(rig, spin):
    answer = rig.call(spin, "resume")
    assert not answer.success and "resume needs state pilot (now idle)" in answer.message
    fly(rig, spin)
    rig.emulator.inject("rc_mode", "POSCTL")
    assert wait_state(rig, spin, FlightState.PILOT, 3.0)
    rig.ref_offset = np.array([0.8, 0.0, 0.0])
    spin(rig.nodes, lambda: False, 0.2)
    answer = rig.call(spin, "resume")
    assert not answer.success and "more than 0.5 m" in answer.message, answer.message
    assert rig.node.state == FlightState.PILOT


def test_land_from_pilot_lands_and_returns_to_idle(rig, spin):
    fly(rig, spin)
    rig.emulator.inject("rc_mode", "POSCTL")
    assert wait_state(rig, spin, FlightState.PILOT, 3.0)
    answer = rig.call(spin, "land")
    assert answer.success and answer.message == "AUTO.LAND", answer.message
    assert wait_state(rig, spin, FlightState.IDLE, 15.0), rig.node.state


def test_land_in_flight_holds_while_the_arm_stows(rig, spin):
    fly(rig, spin)
    t0 = time.monotonic()
    future = rig.clients["land"].call_async(Trigger.Request())
    assert spin(rig.nodes, lambda: rig.node.state == FlightState.STOWING, 1.0)
    assert rig.setpoints_in(spin, 0.2) > 10, "no hold setpoints while stowing"
    assert spin(rig.nodes, future.done, 10.0)
    answer = future.result()
    assert answer.success and answer.message == "arm stowed, AUTO.LAND", answer.message
    assert time.monotonic() - t0 >= LAND_STOW_S
    assert spin(rig.nodes, lambda: rig.states[-2:] == ["stowing", "landing"]
                or "landing" in rig.states, 2.0), rig.states
    assert rig.states.index("stowing") < rig.states.index("landing")


def test_a_reference_far_from_the_vehicle_is_refused(rig, spin):
    rig.ref_offset = np.array([2.0, 0.0, 0.0])
    spin(rig.nodes, lambda: rig.node._refused_refs > 3, 2.0)
    assert rig.node._refused_refs > 3
    assert np.linalg.norm(rig.node._ref.p_W - rig.node._odom.p_W_B) < 1.0
    assert "refused" in rig.node._diagnostics()[0].message


def test_a_controller_started_under_an_armed_vehicle_streams_nothing(ros, spin):
    port = free_udp_port()
    init_ros(ros, port)
    with make_rig(spin, port) as first:
        fly(first, spin)
        emulator, twin = first.emulator, first.twin
        # keep the emulator and the twin: the node alone goes (a crash of its process)
        first.node.close()
        first.node.destroy_node()
        assert spin([first.probe], lambda: emulator.status().mode != "OFFBOARD", 5.0)
        assert emulator.status().armed
        with make_rig(spin, port, emulator, twin, "probe2") as second:
            assert wait_state(second, spin, FlightState.PILOT, 3.0), second.node.state
            assert second.setpoints_in(spin, 1.0) == 0
            answer = second.call(spin, "arm")
            assert not answer.success, answer.message
