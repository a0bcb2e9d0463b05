"""Each node in-process with rclpy: the right messages out for given messages in.

Every test starts the node under test and a helper node (``probe``) that publishes the inputs and
records the outputs, and spins both. The node reads its parameters from the file the ``ros``
fixture writes. The UAV controller runs against the PX4 emulator and the twin, the arm controller
against the bus emulator on a pty (its internal joint model), the twin node stands up its own:
those run in real time on a shared machine and are retried, never loosened (see test/twin).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.mocap_filter import (
    REASON_BACKWARDS,
    REASON_MALFORMED,
    REASON_NON_FINITE,
)
from aerial_manip_ros.core.rotations import R_to_euler_zxy, quat_to_R
from aerial_manip_ros.core.trajectory import MissionTrajectory
from aerial_manip_ros.nodes.arm_controller_node import ArmControllerNode
from aerial_manip_ros.nodes.common import (
    COMMAND_QOS,
    ERROR,
    LATCHED_QOS,
    OK,
    SENSOR_QOS,
    WARN,
    s_to_stamp,
    stamp_to_s,
)
from aerial_manip_ros.nodes.mocap_node import MocapNode
from aerial_manip_ros.nodes.msgs import (
    JointReference,
    OdometrySample,
    PointReference,
    from_point_reference,
    joint_reference_msg,
    joint_state_msg,
    odometry_msg,
    point_reference_msg,
    quat_msg,
    yaw_quat,
)
from aerial_manip_ros.nodes.reference_node import EeReferenceConfig, ReferenceNode, load_mission
from aerial_manip_ros.nodes.twin_node import TwinNode
from aerial_manip_ros.nodes.uav_controller_node import FlightState, UavControllerNode
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.px4_emulator import Px4Emulator, Px4EmulatorConfig
from aerial_manip_ros.twin.realtime import RealtimeTwin, hold_joints

pytestmark = [pytest.mark.ros]

REPO = Path(__file__).resolve().parents[2]
JOINTS = ("joint1", "joint2", "joint3")
ETA0 = np.array([0.0, 0.5, 1.0])
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
Z3 = np.zeros(3)
Z66 = np.zeros((6, 6))
# a reader that keeps everything: counts must not depend on how fast the test's executor runs
DEEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.BEST_EFFORT)
OBSTACLES = {"nsb": {"subtasks": {"obstacle_avoidance": {"gain": 1.0, "obstacles": {
    "names": ["post"],
    "post": {"center_m": [0.5, 0.0, 1.5], "activation_distance_m": 0.9,
             "safety_distance_m": 0.6}}}}}}


# -- helpers ---------------------------------------------------------------------------------


@contextlib.contextmanager
def closing(node: Node) -> Iterator[Node]:
    """The node, closed (its ``close()`` if it has one) and destroyed on exit."""
    try:
        yield node
    finally:
        close = getattr(node, "close", None)
        if close is not None:
            close()
        node.destroy_node()


def activate(node):
    """A managed node configured, then activated (what run_node's autostart does)."""
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.failure
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS, node.failure
    return node


def record(node: Node, msg_type, topic: str, qos=10) -> list:
    """Every message ``node`` receives on ``topic``, in order of arrival."""
    received: list = []
    node.create_subscription(msg_type, topic, received.append, qos)
    return received


def matched(node: Node, topic: str) -> bool:
    """A publisher of ``node`` on ``topic`` (fully qualified) has a matched subscriber."""
    return any(p.topic_name == topic and p.get_subscription_count() > 0 for p in node.publishers)


def pause(spin, nodes, seconds: float) -> None:
    spin(nodes, lambda: False, seconds)


def call(spin, nodes, client, request, timeout_s: float = 5.0):
    assert spin(nodes, client.service_is_ready, 5.0), f"service {client.srv_name} not up"
    future = client.call_async(request)
    assert spin(nodes, future.done, timeout_s), f"no answer from {client.srv_name}"
    return future.result()


def level(s) -> int:
    return s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)


def statuses(arrays: list, name: str, after_s: float = -math.inf) -> list:
    """The statuses called ``<node>: <name>`` in DiagnosticArrays stamped after ``after_s``."""
    return [s for a in arrays if stamp_to_s(a.header.stamp) > after_s
            for s in a.status if s.name.endswith(f": {name}")]


def pose_msg(stamp_s: float, p, q_wxyz) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = s_to_stamp(stamp_s)
    msg.header.frame_id = "mocap"
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, p)
    msg.pose.orientation = quat_msg(np.asarray(q_wxyz, dtype=float))
    return msg


def position(msg: Odometry) -> np.ndarray:
    p = msg.pose.pose.position
    return np.array([p.x, p.y, p.z])


def orientation(msg: Odometry) -> np.ndarray:
    q = msg.pose.pose.orientation
    return np.array([q.w, q.x, q.y, q.z])


def point(msg: PointStamped) -> np.ndarray:
    return np.array([msg.point.x, msg.point.y, msg.point.z])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stream_state(probe: Node, p_W_B, quat_W_B, eta, rate_hz: float = 50.0) -> None:
    """``probe`` publishes a vehicle at rest (odom) and its joints (joint_states), stamped now."""
    odom_pub = probe.create_publisher(Odometry, "odom", SENSOR_QOS)
    joints_pub = probe.create_publisher(JointState, "joint_states", SENSOR_QOS)

    def tick() -> None:
        now = time.time()
        odom_pub.publish(odometry_msg(OdometrySample(now, np.asarray(p_W_B), np.asarray(quat_W_B),
                                                     Z3, Z3, Z66, Z66)))
        joints_pub.publish(joint_state_msg(now, JOINTS, np.asarray(eta), Z3, Z3))

    probe.create_timer(1.0 / rate_hz, tick)


# -- mocap -----------------------------------------------------------------------------------

# frozen_after_s 0: a fixed noise-free pose is not a MOCAP (a real one never repeats a pose bit
# for bit), but these tests feed one
MOCAP_ENU = {"filter": {"transform": {"frame": "enu"}, "stale_after_s": 0.1,
                        "frozen_after_s": 0.0}}


def test_mocap_odometry_follows_the_poses_with_the_velocity_of_their_stamps(ros, spin):
    ros(MOCAP_ENU, "mocap")
    with closing(MocapNode()) as node, closing(Node("probe")) as probe:
        pub = probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_QOS)
        odoms = record(probe, Odometry, "odom", SENSOR_QOS)
        nodes = [node, probe]
        assert spin(nodes, lambda: matched(probe, "/mocap/pose") and matched(node, "/odom"))
        # nose along +y (yaw 90°), moving along +x at 0.5 m/s: in the body that is −y
        q = yaw_quat(math.pi / 2)
        p0, v_W = np.array([0.2, -0.3, 1.0]), np.array([0.5, 0.0, 0.0])
        t0 = time.time()
        n = 60
        for k in range(n):  # stamps 1/120 s apart, sent as fast as they are answered
            pub.publish(pose_msg(t0 + k / 120.0, p0 + v_W * k / 120.0, q))
            assert spin(nodes, lambda k=k: len(odoms) > k, 2.0), f"no odometry for pose {k}"
        first, last = odoms[0], odoms[-1]
        assert (first.header.frame_id, first.child_frame_id) == ("world", "base_link")
        assert stamp_to_s(first.header.stamp) == pytest.approx(t0, abs=1e-6)
        np.testing.assert_allclose(position(first), p0, atol=1e-9)  # frame enu: as given
        np.testing.assert_allclose(orientation(first), q, atol=1e-9)
        for k, msg in enumerate(odoms):  # one odometry per pose, stamped with the pose
            assert stamp_to_s(msg.header.stamp) == pytest.approx(t0 + k / 120.0, abs=1e-6)
        np.testing.assert_allclose(position(last), p0 + v_W * (n - 1) / 120.0, atol=2e-3)
        twist = last.twist.twist
        np.testing.assert_allclose([twist.linear.x, twist.linear.y, twist.linear.z],
                                   [0.0, -0.5, 0.0], atol=0.02)
        np.testing.assert_allclose([twist.angular.x, twist.angular.y, twist.angular.z], Z3,
                                   atol=0.05)


def test_mocap_a_nan_quaternion_a_cut_message_and_a_stamp_going_backwards_give_no_odometry(
        ros, spin):
    ros(MOCAP_ENU, "mocap")
    with closing(MocapNode()) as node, closing(Node("probe")) as probe:
        pub = probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_QOS)
        odoms = record(probe, Odometry, "odom", SENSOR_QOS)
        nodes = [node, probe]
        assert spin(nodes, lambda: matched(probe, "/mocap/pose") and matched(node, "/odom"))
        p, t0, dt = np.array([0.0, 0.0, 0.5]), time.time(), 1.0 / 120.0
        for k in range(2):
            pub.publish(pose_msg(t0 + k * dt, p, LEVEL))
            assert spin(nodes, lambda k=k: len(odoms) > k, 2.0)
        pub.publish(pose_msg(t0 + 2 * dt, p, [math.nan, 0.0, 0.0, 0.0]))
        pause(spin, nodes, 0.3)
        assert len(odoms) == 2
        pub.publish(serialize_message(pose_msg(t0 + 2 * dt, p, LEVEL))[:40])  # cut off
        pause(spin, nodes, 0.3)
        assert len(odoms) == 2 and node._last_reason == REASON_MALFORMED
        pub.publish(pose_msg(t0 + 0.5 * dt, p, LEVEL))  # before the newest accepted stamp
        pause(spin, nodes, 0.3)
        assert len(odoms) == 2
        pub.publish(pose_msg(t0 + 3 * dt, p, LEVEL))  # the stream goes on
        assert spin(nodes, lambda: len(odoms) == 3, 2.0)
        assert stamp_to_s(odoms[-1].header.stamp) == pytest.approx(t0 + 3 * dt, abs=1e-6)
        assert node.filter.rejected[REASON_NON_FINITE] == 1
        assert node.filter.rejected[REASON_BACKWARDS] == 1


def test_mocap_diagnostics_report_a_stopped_stream_as_stale(ros, spin):
    ros(MOCAP_ENU, "mocap")
    with closing(MocapNode()) as node, closing(Node("probe")) as probe:
        pub = probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_QOS)
        diags = record(probe, DiagnosticArray, "diagnostics")
        streaming = {"on": True}

        def tick() -> None:
            if streaming["on"]:
                pub.publish(pose_msg(time.time(), [0.0, 0.0, 0.5], LEVEL))

        probe.create_timer(0.01, tick)
        nodes = [node, probe]
        assert spin(nodes, lambda: any(level(s) == OK and s.message == "streaming"
                                       for s in statuses(diags, "odometry")), 4.0)
        streaming["on"] = False
        t_stop = time.time()
        stale_after = MOCAP_ENU["filter"]["stale_after_s"]
        assert spin(nodes, lambda: any(level(s) == ERROR and "stale" in s.message
                                       for s in statuses(diags, "odometry",
                                                         t_stop + stale_after)), 4.0)


def test_mocap_frame_motive_y_up_maps_a_y_up_pose_to_enu(ros, spin):
    ros({"filter": {"transform": {"frame": "motive_y_up"}}}, "mocap")
    with closing(MocapNode()) as node, closing(Node("probe")) as probe:
        pub = probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_QOS)
        odoms = record(probe, Odometry, "odom", SENSOR_QOS)
        nodes = [node, probe]
        assert spin(nodes, lambda: matched(probe, "/mocap/pose") and matched(node, "/odom"))
        # Motive Y-up: 2 m up, 0.5 m along its z; the rigid body turned 90° about up (+y_M)
        c = math.cos(math.pi / 4)
        pub.publish(pose_msg(time.time(), [1.0, 2.0, 0.5], [c, 0.0, c, 0.0]))
        assert spin(nodes, lambda: odoms, 2.0)
        np.testing.assert_allclose(position(odoms[0]), [1.0, -0.5, 2.0], atol=1e-9)
        q = orientation(odoms[0])
        np.testing.assert_allclose(q * np.sign(q[0]), yaw_quat(math.pi / 2), atol=1e-9)


# -- reference -------------------------------------------------------------------------------

P_B = np.array([0.2, -0.1, 0.4])
YAW = 0.3


def q_of(p_W_B, psi, eta) -> np.ndarray:
    """Generalized coordinates of a level vehicle: [p, (φ, θ, ψ), η]."""
    euler = R_to_euler_zxy(quat_to_R(yaw_quat(psi)))
    return np.concatenate([p_W_B, euler, eta])


def test_reference_holds_the_current_state_then_the_mission_takes_off(ros, spin):
    ros({"ee_reference": {"source": "scenario", "scenario_file": "scenarios/example2_oa.yaml"},
         **OBSTACLES}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        stream_state(probe, P_B, yaw_quat(YAW), ETA0)
        uav = record(probe, MultiDOFJointTrajectory, "reference/uav")
        arm = record(probe, JointTrajectory, "reference/arm")
        ee = record(probe, PointStamped, "reference/ee_desired")
        start_pub = probe.create_publisher(Header, "mission/start", LATCHED_QOS)
        nodes = [node, probe]
        assert spin(nodes, lambda: len(uav) >= 10 and len(arm) >= 10 and len(ee) >= 5, 5.0)
        # before the mission starts: the references are the state it found, the EE is held
        for msg in uav[:10]:
            ref = from_point_reference(msg)
            assert ref is not None and list(msg.joint_names) == ["base_link"]
            assert msg.header.frame_id == "world"
            np.testing.assert_allclose(ref.p_W, P_B, atol=0.02)
            assert ref.psi == pytest.approx(YAW, abs=0.02)
        for msg in arm[:10]:
            assert list(msg.joint_names) == list(JOINTS)
            np.testing.assert_allclose(msg.points[0].positions, ETA0, atol=0.02)
        hold = node.rig.fk(q_of(P_B, YAW, ETA0))
        for msg in ee:
            np.testing.assert_allclose(point(msg), hold, atol=1e-6)
        # the mission starts: the take-off raises the end-effector reference
        start_pub.publish(Header(stamp=probe.get_clock().now().to_msg(), frame_id="world"))
        assert spin(nodes, lambda: point(ee[-1])[2] > hold[2] + 0.03, 6.0), \
            f"EE reference z {point(ee[-1])[2]:.3f} m, held at {hold[2]:.3f} m"


@pytest.mark.parametrize("case", ["circle", "lemniscate", "waypoints", "line_hold",
                                  "sequence"])
def test_the_reference_flies_every_kind_of_mission_from_a_scenario_file(case):
    """ee_reference.scenario_file / case: the rig's reference node takes the missions of
    config/scenarios/missions.yaml as it takes the paper's C."""
    mission = load_mission(EeReferenceConfig(scenario_file="scenarios/missions.yaml",
                                             case=case))
    assert mission.segments and mission.c_path is None
    trajectory = MissionTrajectory(mission, np.array([0.0, 0.0, 0.4]))
    for t in np.linspace(0.0, trajectory.duration_s, 50):
        assert all(np.all(np.isfinite(x)) for x in trajectory.sample(float(t)))


def test_reference_begins_a_start_that_came_before_its_first_pose(ros, spin):
    """mission/start before the node holds a pose (no state yet): kept, and the mission begins
    at the first tick that holds one, from the start's stamp (not dropped)."""
    ros({"ee_reference": {"source": "scenario", "scenario_file": "scenarios/example2_oa.yaml"},
         **OBSTACLES}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        start_pub = probe.create_publisher(Header, "mission/start", LATCHED_QOS)
        ee = record(probe, PointStamped, "reference/ee_desired")
        nodes = [node, probe]
        start = probe.get_clock().now()
        start_pub.publish(Header(stamp=start.to_msg(), frame_id="world"))
        assert spin(nodes, lambda: node._start_requested_s is not None, 3.0)
        assert node.mission is None
        stream_state(probe, P_B, yaw_quat(YAW), ETA0)
        assert spin(nodes, lambda: node.mission is not None, 5.0), "the early start was dropped"
        assert node._mission_start_s == pytest.approx(start.nanoseconds * 1e-9)
        hold = node.rig.fk(q_of(P_B, YAW, ETA0))
        assert spin(nodes, lambda: ee and point(ee[-1])[2] > hold[2] + 0.01, 6.0)


def test_reference_stows_the_arm_for_landing_then_hands_it_back_to_the_nsb(ros, spin):
    """flight_state landing: the arm reference leaves the NSB along a rest-to-rest quintic to
    stow.joints_rad (also with the odometry gone), the UAV reference at rest where the UAV is;
    flying again: the NSB, restarted from the measured state."""
    stow = [0.1, 0.9, 1.4]
    ros({"stow": {"joints_rad": stow, "duration_s": 0.5}, **OBSTACLES}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        stream_state(probe, P_B, yaw_quat(YAW), ETA0)
        uav = record(probe, MultiDOFJointTrajectory, "reference/uav")
        arm = record(probe, JointTrajectory, "reference/arm")
        state_pub = probe.create_publisher(String, "flight_state", LATCHED_QOS)
        nodes = [node, probe]
        assert spin(nodes, lambda: len(arm) >= 5, 5.0)
        state_pub.publish(String(data="landing"))
        assert spin(nodes, lambda: node._stow is not None and node._stow[0] is not None, 2.0)
        t0 = node._stow[0]
        del arm[:], uav[:]
        assert spin(nodes, lambda: len(arm) >= 80, 3.0)
        stamps = [stamp_to_s(m.header.stamp) - t0 for m in arm]
        eta = np.array([m.points[0].positions for m in arm])
        eta_dot = np.array([m.points[0].velocities for m in arm])
        np.testing.assert_allclose(eta[-1], stow, atol=1e-9)  # there after 0.5 s, and held
        np.testing.assert_allclose(eta_dot[-1], 0.0, atol=1e-9)
        moving = [i for i, t in enumerate(stamps) if 0.05 < t < 0.45]
        assert moving and all(np.all(np.abs(eta_dot[i]) > 0) for i in moving)
        # monotone from where the joints were to the stow angles, never past them
        for j in range(3):
            lo, hi = sorted((ETA0[j], stow[j]))
            assert np.all((eta[:, j] >= lo - 1e-9) & (eta[:, j] <= hi + 1e-9))
        for msg in uav[:5]:
            ref = from_point_reference(msg)
            np.testing.assert_allclose(ref.p_W, P_B, atol=1e-9)
            np.testing.assert_allclose(ref.v_W, 0.0, atol=1e-12)
        state_pub.publish(String(data="flying"))
        assert spin(nodes, lambda: node._stow is None, 2.0)
        del arm[:]
        assert spin(nodes, lambda: len(arm) >= 5, 2.0)
        np.testing.assert_allclose(arm[-1].points[0].positions, ETA0, atol=0.05)


def test_reference_stows_the_arm_without_odometry_or_joint_states(ros, spin):
    ros({"stow": {"joints_rad": [0.0, 0.5, 1.0], "duration_s": 0.3}}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        arm = record(probe, JointTrajectory, "reference/arm")
        state_pub = probe.create_publisher(String, "flight_state", LATCHED_QOS)
        state_pub.publish(String(data="pilot"))
        assert spin([node, probe], lambda: len(arm) >= 40, 3.0)  # no odometry, no joints
        np.testing.assert_allclose(arm[-1].points[0].positions,
                                   node.params.config.stow.joints_rad, atol=1e-9)


def test_reference_moves_toward_an_ee_reference_on_the_topic(ros, spin):
    ros({"ee_reference": {"source": "topic"}}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        stream_state(probe, P_B, yaw_quat(YAW), ETA0)
        uav = record(probe, MultiDOFJointTrajectory, "reference/uav")
        arm = record(probe, JointTrajectory, "reference/arm")
        ee = record(probe, PointStamped, "reference/ee_desired")
        ee_pub = probe.create_publisher(MultiDOFJointTrajectory, "reference/ee", COMMAND_QOS)
        start = node.rig.fk(q_of(P_B, YAW, ETA0))
        target = start + np.array([0.15, 0.0, 0.10])
        probe.create_timer(0.05, lambda: ee_pub.publish(point_reference_msg(
            PointReference(time.time(), target, Z3, Z3), "ee")))
        nodes = [node, probe]

        def ee_of_references() -> np.ndarray:
            ref = from_point_reference(uav[-1])
            return node.rig.fk(q_of(ref.p_W, ref.psi, np.array(arm[-1].points[0].positions)))

        assert spin(nodes, lambda: uav and arm and ee, 5.0)
        d0 = float(np.linalg.norm(target - start))
        # the measured state stays put, so the references keep moving at λ·|e|: catch them near
        assert spin(nodes, lambda: np.linalg.norm(ee_of_references() - target) < 0.6 * d0, 5.0)
        assert spin(nodes, lambda: np.allclose(point(ee[-1]), target, atol=1e-6), 2.0)


def test_reference_markers_show_the_obstacle_spheres_of_radius_R_and_r(ros, spin):
    ros({"ee_reference": {"source": "topic"}, **OBSTACLES}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        markers = record(probe, MarkerArray, "markers")
        assert spin([node, probe], lambda: markers, 3.0)
        spheres = {m.ns: m for m in markers[-1].markers if m.type == Marker.SPHERE}
        assert set(spheres) == {"obstacle_R", "obstacle_r"}
        for ns, radius in (("obstacle_R", 0.9), ("obstacle_r", 0.6)):
            m = spheres[ns]
            assert m.header.frame_id == "world" and m.action == Marker.ADD
            assert (m.scale.x, m.scale.y, m.scale.z) == pytest.approx((2 * radius,) * 3)
            assert (m.pose.position.x, m.pose.position.y, m.pose.position.z) == \
                pytest.approx((0.5, 0.0, 1.5))


# -- uav controller --------------------------------------------------------------------------


def uav_params(port: int) -> dict:
    """config/twin.yaml's uav_controller, the link on ``port``."""
    return {"odometry_timeout_s": 0.3, "arm_max_odometry_age_s": 0.15,
            "reference_timeout_s": 0.3,
            "controller": {"k1": [1.0, 1.0, 1.0], "k2": [1.0, 1.0, 1.0], "gamma_m": 1.0,
                           "gamma_Fq": [0.001, 0.001, 0.0], "m_hat0_kg": 3.1},
            "link": {"url": f"udpin:127.0.0.1:{port}"}}


@pytest.mark.twin
@pytest.mark.flaky(reruns=2)
def test_uav_controller_arms_only_when_ready_then_flies_and_kills(ros, spin):
    port = free_udp_port()
    ros(uav_params(port), "uav_controller")
    plant = TwinPlant(timestep_s=0.002)
    plant.place(np.zeros(3), 0.0, ETA0, on_ground=True)
    twin = RealtimeTwin(plant, physics_hz=500.0)
    hold_joints(twin, ETA0, kp=8.0, kd=0.4)
    emulator = Px4Emulator(Px4EmulatorConfig(url=f"udpout:127.0.0.1:{port}"), twin)
    twin.start()
    try:
        with closing(UavControllerNode()) as node, closing(Node("probe")) as probe:
            activate(node)
            emulator.start()  # after the node: its link listens on the port by now
            feed = {"odom_age_s": None, "reference": False}
            odom_pub = probe.create_publisher(Odometry, "odom", SENSOR_QOS)
            ref_pub = probe.create_publisher(MultiDOFJointTrajectory, "reference/uav",
                                             COMMAND_QOS)

            def odometry_tick() -> None:
                if feed["odom_age_s"] is not None:
                    s = twin.snapshot()
                    odom_pub.publish(odometry_msg(OdometrySample(
                        time.time() - feed["odom_age_s"], s.p_W_B, s.quat_W_B_wxyz, s.v_W_B,
                        s.omega_B, Z66, Z66)))

            def reference_tick() -> None:
                if feed["reference"]:
                    s = twin.snapshot()
                    yaw = R_to_euler_zxy(quat_to_R(s.quat_W_B_wxyz))[2]
                    ref_pub.publish(point_reference_msg(
                        PointReference(time.time(), s.p_W_B, Z3, Z3, yaw), "base_link"))

            probe.create_timer(0.01, odometry_tick)
            probe.create_timer(0.02, reference_tick)
            thrust = record(probe, WrenchStamped, "setpoint/thrust")
            starts = record(probe, Header, "mission/start", LATCHED_QOS)
            arm, start_mission, kill = (probe.create_client(Trigger, f"/uav_controller/{name}")
                                        for name in ("arm", "start_mission", "kill"))
            nodes = [node, probe]
            assert spin(nodes, lambda: node.link.state().link_alive, 5.0)

            answer = call(spin, nodes, arm, Trigger.Request())
            assert not answer.success and "odometry" in answer.message, answer.message
            feed["odom_age_s"] = 1.0  # stale odometry
            assert spin(nodes, lambda: node._odom is not None, 3.0)
            answer = call(spin, nodes, arm, Trigger.Request())
            assert not answer.success and "odometry" in answer.message, answer.message
            feed["odom_age_s"] = 0.0  # fresh, but no reference yet
            assert spin(nodes, lambda: time.time() - node._odom.stamp_s < 0.05, 3.0)
            answer = call(spin, nodes, arm, Trigger.Request())
            assert not answer.success and "reference" in answer.message, answer.message
            assert not emulator.status().armed
            assert thrust and all(m.wrench.force.z == 0.0 for m in thrust)  # idle stream

            feed["reference"] = True
            assert spin(nodes, lambda: node._ref is not None, 3.0)
            answer = call(spin, nodes, arm, Trigger.Request(), timeout_s=15.0)
            assert answer.success, answer.message
            status = emulator.status()
            assert status.armed and status.mode == "OFFBOARD"
            assert node.state == FlightState.ARMED

            thrust.clear()
            answer = call(spin, nodes, start_mission, Trigger.Request())
            assert answer.success, answer.message
            assert spin(nodes, lambda: starts, 3.0), "no mission/start"
            assert spin(nodes, lambda: any(m.wrench.force.z > 0.0 for m in thrust), 3.0)

            answer = call(spin, nodes, kill, Trigger.Request())
            assert answer.success, answer.message
            assert spin(nodes, lambda: not emulator.status().armed, 3.0)
            assert node.state == FlightState.KILLED
    finally:
        emulator.stop()
        twin.stop()


def test_uav_controller_refuses_a_negative_gain_and_applies_a_valid_one(ros, spin):
    ros(uav_params(free_udp_port()), "uav_controller")
    with closing(UavControllerNode()) as node, closing(Node("probe")) as probe:
        client = probe.create_client(SetParameters, "/uav_controller/set_parameters")
        nodes = [node, probe]

        def set_k1(values: list[float]):
            msg = Parameter("controller.k1", Parameter.Type.DOUBLE_ARRAY, values)
            request = SetParameters.Request(parameters=[msg.to_parameter_msg()])
            return call(spin, nodes, client, request).results[0]

        refused = set_k1([-1.0, 1.0, 1.0])
        assert not refused.successful and "controller.k1" in refused.reason, refused.reason
        assert node.controller.config.k1 == (1.0, 1.0, 1.0)
        assert list(node.get_parameter("controller.k1").value) == [1.0, 1.0, 1.0]
        accepted = set_k1([2.0, 1.5, 1.0])
        assert accepted.successful, accepted.reason
        assert node.controller.config.k1 == (2.0, 1.5, 1.0)
        assert node.params.config.controller.k1 == (2.0, 1.5, 1.0)


# -- arm controller --------------------------------------------------------------------------

ARM_MAPPING = {1: (0, 2048, 1), 2: (1, 2048, 1), 3: (2, 2048, 1)}
ARM_TARGET = np.array([0.4, 0.3, -0.3])


def arm_params(port: str) -> dict:
    """config/twin.yaml's arm_controller, the bus on ``port``."""
    limits = {"joint1": [-3.1416, 3.1416], "joint2": [-0.7, 2.2], "joint3": [-2.2, 2.2]}
    joints = {name: {"servo_id": i + 1, "limits_rad": limits[name], "zero_offset_ticks": 2048,
                     "direction": 1} for i, name in enumerate(JOINTS)}
    return {"reference_timeout_s": 0.3, "port_wait_s": 2.0,
            "controller": {"k9": [4.0, 3.0, 3.0], "k10": [4.0, 3.0, 3.0], "gamma_N": 20.0,
                           "gamma_I_eta": 1.0},
            "bus": {"port": port, "bus_watchdog_ms": 500, "reply_timeout_ms": 20.0,
                    "joints": {"names": list(JOINTS), **joints}}}


@contextlib.contextmanager
def arm_controller(ros) -> Iterator[tuple[ArmControllerNode, Node]]:
    """The node on the bus emulator (its internal joint model, η = 0 at start) and a probe."""
    with DxlBusEmulator(DxlBusEmulatorConfig(), None, ARM_MAPPING) as emulator:
        ros(arm_params(emulator.port_path), "arm_controller")
        with closing(ArmControllerNode()) as node, closing(Node("probe")) as probe:
            yield activate(node), probe


@pytest.mark.twin
@pytest.mark.flaky(reruns=2)
def test_arm_controller_publishes_joint_states_and_holds_without_a_valid_reference(ros, spin):
    with arm_controller(ros) as (node, probe):
        states = record(probe, JointState, "joint_states", DEEP_QOS)
        diags = record(probe, DiagnosticArray, "diagnostics")
        ref_pub = probe.create_publisher(JointTrajectory, "reference/arm", COMMAND_QOS)
        nodes = [node, probe]
        assert spin(nodes, lambda: len(states) >= 20 and statuses(diags, "reference"), 5.0)
        for msg in states:
            assert list(msg.name) == list(JOINTS)
            assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 3
            assert all(math.isfinite(x) for x in (*msg.position, *msg.velocity, *msg.effort))
        s = statuses(diags, "reference")[-1]
        assert level(s) == WARN and "holding" in s.message
        # a reference for joints the arm does not have is ignored: still holding, not moving
        assert spin(nodes, lambda: matched(probe, "/reference/arm"), 3.0)
        probe.create_timer(0.02, lambda: ref_pub.publish(joint_reference_msg(JointReference(
            time.time(), ("a", "b", "c"), ARM_TARGET, Z3, Z3))))
        t_wrong = time.time()
        assert spin(nodes, lambda: statuses(diags, "reference", t_wrong + 1.0), 4.0)
        for s in statuses(diags, "reference", t_wrong):
            assert level(s) == WARN and "holding" in s.message
        np.testing.assert_allclose(states[-1].position, Z3, atol=0.05)


@pytest.mark.twin
@pytest.mark.flaky(reruns=2)
def test_arm_controller_moves_the_joints_to_the_reference(ros, spin):
    with arm_controller(ros) as (node, probe):
        states = record(probe, JointState, "joint_states", DEEP_QOS)
        diags = record(probe, DiagnosticArray, "diagnostics")
        ref_pub = probe.create_publisher(JointTrajectory, "reference/arm", COMMAND_QOS)
        nodes = [node, probe]
        assert spin(nodes, lambda: states, 5.0)
        np.testing.assert_allclose(states[-1].position, Z3, atol=0.05)
        # in another order than the bus's: the node reorders by name
        probe.create_timer(0.02, lambda: ref_pub.publish(joint_reference_msg(JointReference(
            time.time(), JOINTS[::-1], ARM_TARGET[::-1], Z3, Z3))))
        t_ref = time.time()
        assert spin(nodes, lambda: np.all(np.abs(np.array(states[-1].position) - ARM_TARGET)
                                          < 0.1), 8.0), f"joints at {states[-1].position}"
        assert spin(nodes, lambda: any(level(s) == OK and s.message == "tracking"
                                       for s in statuses(diags, "reference", t_ref)), 3.0)


@pytest.mark.twin
@pytest.mark.flaky(reruns=2)
def test_arm_controller_does_not_adapt_on_stale_joints(ros, spin):
    with DxlBusEmulator(DxlBusEmulatorConfig(), None, ARM_MAPPING) as emulator:
        params = arm_params(emulator.port_path)
        params["bus"]["max_consecutive_failures"] = 200  # the bus must outlive the silence
        ros(params, "arm_controller")
        with closing(activate(ArmControllerNode())) as node:
            assert spin([node], lambda: node.runner.state().cycles > 20, 5.0)
            n_hat = node.controller.N_hat.copy()
            cycles = node.runner.state().cycles
            emulator.drop_replies(2, None)  # servo 2 silent: its joint goes stale
            assert spin([node], lambda: node._stale_cycles >= 3, 3.0)
            held = node.controller.N_hat.copy()
            stale = node._stale_cycles
            assert spin([node], lambda: node._stale_cycles >= stale + 2, 3.0)
            # no step of the adaptive laws while a joint is stale
            np.testing.assert_array_equal(node.controller.N_hat, held)
            emulator.clear_faults()  # replies again: fresh cycles, the loop steps again
            spin([node], lambda: False, 0.3)
            after = node._stale_cycles
            spin([node], lambda: False, 0.3)
            assert node._stale_cycles == after
            assert node.runner.state().running and node.runner.state().cycles > cycles
            assert n_hat.shape == held.shape


# -- twin ------------------------------------------------------------------------------------


@pytest.mark.twin
@pytest.mark.flaky(reruns=2)
def test_twin_node_streams_mocap_links_the_bus_and_cuts_mocap_on_request(ros, spin, tmp_path):
    link = tmp_path / "dev" / "ttyDXL"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground_station:
        ground_station.bind(("127.0.0.1", 0))  # where the emulated PX4 sends
        port = ground_station.getsockname()[1]
        ros({"physics_hz": 500.0, "dxl_port_link": str(link),
             "px4": {"url": f"udpout:127.0.0.1:{port}"}, "dxl": {"physics_loop_hz": 500.0}},
            "twin")
        with closing(TwinNode()) as node, closing(Node("probe")) as probe:
            assert link.is_symlink() and os.readlink(link) == node.dxl.port_path
            poses = record(probe, PoseStamped, "mocap/pose", DEEP_QOS)
            diags = record(probe, DiagnosticArray, "diagnostics")
            enable = probe.create_client(SetBool, "twin/mocap_enabled")
            nodes = [node, probe]
            assert spin(nodes, lambda: poses, 5.0)
            n0 = len(poses)
            pause(spin, nodes, 2.0)
            assert len(poses) - n0 >= 180, f"{len(poses) - n0} poses in 2 s"

            assert call(spin, nodes, enable, SetBool.Request(data=False)).success
            t_off = time.time()
            pause(spin, nodes, 0.6)
            assert not [m for m in poses if stamp_to_s(m.header.stamp) > t_off]
            assert call(spin, nodes, enable, SetBool.Request(data=True)).success
            t_on = time.time()
            assert spin(nodes, lambda: sum(stamp_to_s(m.header.stamp) > t_on
                                           for m in poses) >= 30, 3.0)

            assert spin(nodes, lambda: statuses(diags, "px4"), 3.0)
            px4 = statuses(diags, "px4")[-1]
            assert px4.message and px4.message == node.px4.status().mode
    assert not link.exists()  # close() removed the link


# -- bad parameters, exit statuses -----------------------------------------------------------


@pytest.mark.parametrize(("factory", "name", "params", "key"), [
    (MocapNode, "mocap", {"filter": {"gate_m": -1.0}}, "filter.gate_m"),
    (ArmControllerNode, "arm_controller",  # two gains for the bus's three joints
     {"port_wait_s": 0.0, "controller": {"k9": [1.0, 1.0], "k10": [1.0, 1.0],
                                         "I_eta_hat0_kgm2": [0.02, 0.02]}}, "controller.k9"),
    (ReferenceNode, "reference", {"ee_reference": {"case": "nonexistent"}}, "ee_reference.case"),
    (ReferenceNode, "reference", {"stow": {"joints_rad": [0.0, 3.0, 0.0]}}, "stow.joints_rad"),
    (ReferenceNode, "reference", {"stow": {"joints_rad": [0.0, 0.5]}}, "stow.joints_rad"),
    (UavControllerNode, "uav_controller", {"controller": {"k99": 1.0}}, "controller.k99"),
    (TwinNode, "twin", {"mocap": {"latency_s": 2.0}}, "mocap.latency_s"),
], ids=["mocap", "arm_controller", "reference", "stow_limits", "stow_length", "uav_controller",
      "twin"])
def test_an_invalid_parameter_stops_construction_naming_it(ros, factory, name, params, key):
    ros(params, name)
    node = None
    try:
        with pytest.raises(ConfigError) as err:
            node = factory()
        assert err.value.key == key
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()


def node_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "aerial_manip_ros.nodes.mocap_node", *args]


def test_run_node_exits_2_on_an_invalid_parameter(tmp_path):
    path = tmp_path / "mocap.yaml"
    path.write_text(yaml.safe_dump({"/**/mocap": {"ros__parameters": {
        "filter": {"gate_m": -1.0}}}}))
    proc = subprocess.run(node_command("--ros-args", "--params-file", str(path)),
                          env=dict(os.environ), cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "filter.gate_m" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_node_process_stops_cleanly_on(sig, ros, spin):
    ros(None, "probe")
    proc = subprocess.Popen(node_command(), env=dict(os.environ), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with closing(Node("probe")) as probe:
            diags = record(probe, DiagnosticArray, "/diagnostics")
            # up and spinning once it publishes its diagnostics (a timer of its executor)
            up = spin([probe], lambda: statuses(diags, "odometry") or proc.poll() is not None,
                      20.0)
        assert up and proc.poll() is None, "the mocap process did not come up"
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=10)
        assert proc.returncode == 0, stderr
        assert "Traceback" not in stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
