"""The UAV controller's command services against the PX4 emulator and the twin, in-process.

A slow autopilot (``mode_change_delay_s``: every DO_SET_MODE answered seconds late) keeps ``arm``
or ``land`` in progress; ``kill`` must be served meanwhile, abort the command sequence on the
link (no arm command after the kill) and leave the state killed.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from aerial_manip_ros.core.rotations import R_to_euler_zxy, quat_to_R
from aerial_manip_ros.nodes.common import COMMAND_QOS, SENSOR_QOS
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

MODE_CHANGE_DELAY_S = 2.0  # > the link's 1 s command timeout: without the kill it would resend
KILL_ANSWER_S = 0.5 * MODE_CHANGE_DELAY_S
ETA0 = np.array([0.0, 0.5, 1.0])
Z3 = np.zeros(3)
Z66 = np.zeros((6, 6))
ARMED_TEXT = "Armed by external command"


@dataclass
class Rig:
    node: UavControllerNode
    probe: Node
    emulator: Px4Emulator
    clients: dict

    @property
    def nodes(self) -> list[Node]:
        return [self.node, self.probe]


@pytest.fixture
def rig(ros, spin) -> Iterator[Rig]:
    """The node on a slow emulator, fed fresh odometry and a reference at the vehicle."""
    port = free_udp_port()
    ros({"odometry_timeout_s": 0.3, "arm_max_odometry_age_s": 0.15, "reference_timeout_s": 0.3,
         "link": {"url": f"udpin:127.0.0.1:{port}"}}, "uav_controller")
    plant = TwinPlant(timestep_s=0.002)
    plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
    twin = RealtimeTwin(plant, physics_hz=500.0)
    hold_joints(twin, ETA0, kp=8.0, kd=0.4)
    emulator = Px4Emulator(Px4EmulatorConfig(url=f"udpout:127.0.0.1:{port}",
                                             mode_change_delay_s=MODE_CHANGE_DELAY_S), twin)
    twin.start()
    node = UavControllerNode()
    probe = Node("probe")
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.failure
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS, node.failure
        emulator.start()  # after the node: its link listens on the port by now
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
        clients = {name: probe.create_client(Trigger, f"/uav_controller/{name}")
                   for name in ("arm", "start_mission", "land", "kill")}
        rig = Rig(node, probe, emulator, clients)
        assert spin(rig.nodes, lambda: node.link.state().link_alive, 5.0)
        assert spin(rig.nodes, lambda: node._ref is not None
                    and time.time() - node._odom.stamp_s < 0.05, 3.0)
        assert spin(rig.nodes, lambda: all(c.service_is_ready() for c in clients.values()), 5.0)
        yield rig
    finally:
        with contextlib.suppress(Exception):
            node.close()
        node.destroy_node()
        probe.destroy_node()
        emulator.stop()
        twin.stop()


def start(rig: Rig, spin, service: str):
    """Call ``service``; returns its future once the emulator has received a new command."""
    before = rig.emulator.status().commands_received
    future = rig.clients[service].call_async(Trigger.Request())
    assert spin(rig.nodes, lambda: rig.emulator.status().commands_received > before, 3.0), \
        f"{service} sent no command"
    return future


def kill_now(rig: Rig, spin) -> float:
    """Call ``kill``; asserts it succeeds and returns how long the answer took (s)."""
    t0 = time.monotonic()
    future = rig.clients["kill"].call_async(Trigger.Request())
    assert spin(rig.nodes, future.done, 3.0 * KILL_ANSWER_S), "no answer from kill"
    answered_s = time.monotonic() - t0
    assert future.result().success, future.result().message
    return answered_s


def answer(rig: Rig, spin, future, timeout_s: float) -> Trigger.Response:
    assert spin(rig.nodes, future.done, timeout_s), "no answer"
    return future.result()


@pytest.mark.flaky(reruns=2)
def test_kill_during_the_offboard_handshake_is_served_at_once_and_arm_never_follows(rig, spin):
    commands_before = rig.emulator.status().commands_received
    arm = start(rig, spin, "arm")  # DO_SET_MODE(OFFBOARD) sent, its answer 2 s away

    assert kill_now(rig, spin) < KILL_ANSWER_S  # not queued behind the hand-shake
    arm_answer = answer(rig, spin, arm, 1.0)  # aborted, not waiting for the slow answer
    assert not arm_answer.success and "aborted by a kill" in arm_answer.message, \
        arm_answer.message
    assert rig.node.state == FlightState.KILLED

    # the late OFFBOARD acknowledgement comes and goes: nothing follows it
    assert not spin(rig.nodes, lambda: rig.emulator.status().armed, MODE_CHANGE_DELAY_S + 1.0)
    status = rig.emulator.status()
    assert ARMED_TEXT not in status.statustexts
    assert status.commands_received == commands_before + 2  # DO_SET_MODE and the kill only
    assert rig.node.state == FlightState.KILLED


@pytest.mark.flaky(reruns=2)
def test_kill_during_land_is_served_at_once_and_the_late_land_leaves_it_killed(rig, spin):
    arm = answer(rig, spin, rig.clients["arm"].call_async(Trigger.Request()),
                 MODE_CHANGE_DELAY_S + 8.0)
    assert arm.success, arm.message
    assert rig.emulator.status().armed and rig.node.state == FlightState.ARMED
    land = start(rig, spin, "land")  # DO_SET_MODE(AUTO.LAND) sent, its answer 2 s away

    assert kill_now(rig, spin) < KILL_ANSWER_S
    assert spin(rig.nodes, lambda: not rig.emulator.status().armed, 1.0)
    land_answer = answer(rig, spin, land, 1.0)
    assert not land_answer.success and "aborted by a kill" in land_answer.message, \
        land_answer.message

    # the emulator switches to AUTO.LAND late; the node stays killed, the motors stopped
    assert spin(rig.nodes, lambda: rig.emulator.status().mode == "AUTO.LAND",
                MODE_CHANGE_DELAY_S + 1.0)
    assert rig.node.state == FlightState.KILLED and not rig.emulator.status().armed
    late = answer(rig, spin, rig.clients["land"].call_async(Trigger.Request()), 1.0)
    assert not late.success and "killed" in late.message, late.message
