"""What a ROS user expects of the nodes: a reliable subscriber (RViz's default) connects to the
sensor streams, diagnostics arrive on /diagnostics, the drivers' Python log records reach the
node's logger, and the reference never steps on stale joint states or odometry."""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Log
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from aerial_manip_ros.nodes.common import (
    DIAGNOSTICS_TOPIC,
    ERROR,
    OK,
    PACKAGE_LOGGER,
    SENSOR_PUB_QOS,
    SENSOR_QOS,
    forward_python_logging,
    s_to_stamp,
)
from aerial_manip_ros.nodes.mocap_node import MocapNode
from aerial_manip_ros.nodes.msgs import OdometrySample, joint_state_msg, odometry_msg, yaw_quat
from aerial_manip_ros.nodes.reference_node import ReferenceNode

pytestmark = [pytest.mark.ros]

JOINTS = ("joint1", "joint2", "joint3")
ETA0 = np.array([0.0, 0.5, 1.0])
P_B = np.array([0.2, -0.1, 0.4])
Z3 = np.zeros(3)
Z66 = np.zeros((6, 6))
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
"""What RViz, MoveIt and ``ros2 topic echo`` subscribe with by default."""


@contextlib.contextmanager
def closing(node: Node) -> Iterator[Node]:
    try:
        yield node
    finally:
        close = getattr(node, "close", None)
        if close is not None:
            close()
        node.destroy_node()


def record(node: Node, msg_type, topic: str, qos=10) -> list:
    received: list = []
    node.create_subscription(msg_type, topic, received.append, qos)
    return received


def level(s) -> int:
    return s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)


# -- QoS -------------------------------------------------------------------------------------


def test_sensor_publishers_are_reliable_and_subscribers_best_effort():
    assert SENSOR_PUB_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert SENSOR_QOS.reliability == ReliabilityPolicy.BEST_EFFORT


def test_a_reliable_subscriber_receives_odometry_and_the_mocap_node_takes_best_effort_poses(
        ros, spin):
    ros({"filter": {"transform": {"frame": "enu"}}}, "mocap")
    with closing(MocapNode()) as node, closing(Node("probe")) as probe:
        # a best-effort MOCAP driver (vrpn_mocap publishes sensor-data QoS) and an RViz-like
        # reliable reader of the odometry
        pub = probe.create_publisher(PoseStamped, "mocap/pose",
                                     QoSProfile(depth=5,
                                                reliability=ReliabilityPolicy.BEST_EFFORT))
        odoms = record(probe, Odometry, "odom", RELIABLE)
        nodes = [node, probe]
        assert spin(nodes, lambda: pub.get_subscription_count() > 0
                    and node._pub.get_subscription_count() > 0, 5.0), \
            "a reliable subscriber did not match the odometry publisher"
        t0 = time.time()
        for i in range(20):
            msg = PoseStamped()
            msg.header.stamp = s_to_stamp(t0 + 0.01 * i)
            msg.header.frame_id = "mocap"
            msg.pose.position.z = 1.0
            msg.pose.orientation.w = 1.0
            pub.publish(msg)
            spin(nodes, lambda: False, 0.01)
        assert spin(nodes, lambda: len(odoms) >= 10, 5.0), f"{len(odoms)} odometry messages"


# -- diagnostics -----------------------------------------------------------------------------


def test_diagnostics_are_on_slash_diagnostics_whatever_the_namespace(ros, spin):
    ros({"filter": {"transform": {"frame": "enu"}}}, "mocap")
    with closing(MocapNode(namespace="rig7")) as node, closing(Node("probe")) as probe:
        diags = record(probe, DiagnosticArray, DIAGNOSTICS_TOPIC)
        assert spin([node, probe], lambda: len(diags) >= 1, 5.0)
    names = [s.name for s in diags[0].status]
    assert names and all(n.startswith("rig7/mocap: ") for n in names), names


# -- logging ---------------------------------------------------------------------------------


class _Sink:
    """A stand-in for a ROS logger: what it was asked to log, at which severity."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, LoggingSeverity]] = []

    def _at(severity: LoggingSeverity):
        def log(self, message: str) -> bool:
            self.lines.append((message, severity))
            return True
        return log

    debug, info, warning = (_at(LoggingSeverity.DEBUG), _at(LoggingSeverity.INFO),
                            _at(LoggingSeverity.WARN))
    error, fatal = _at(LoggingSeverity.ERROR), _at(LoggingSeverity.FATAL)


def test_the_package_python_log_records_go_to_the_ros_logger_with_their_severity():
    # (created first, as the modules' loggers are: after an import of launch a new logger is a
    # LaunchLogger that does not propagate, which forward_python_logging undoes)
    log = logging.getLogger(f"{PACKAGE_LOGGER}.drivers.xm430_bus")
    sink = _Sink()
    handler = forward_python_logging(sink)
    try:
        log.debug("not shown")  # below INFO: dropped, as the ROS logger's default
        log.info("bus opened at %d baud", 1_000_000)
        log.warning("joint2 did not answer")
        log.error("torque off")
        log.critical("bus gone")
        assert sink.lines == [
            ("[xm430_bus] bus opened at 1000000 baud", LoggingSeverity.INFO),
            ("[xm430_bus] joint2 did not answer", LoggingSeverity.WARN),
            ("[xm430_bus] torque off", LoggingSeverity.ERROR),
            ("[xm430_bus] bus gone", LoggingSeverity.FATAL)]
        # re-targeted, not doubled
        second = _Sink()
        assert forward_python_logging(second) is handler
        log.warning("again")
        assert len(sink.lines) == 4 and second.lines == [("[xm430_bus] again",
                                                          LoggingSeverity.WARN)]
        assert not logging.getLogger(PACKAGE_LOGGER).propagate
    finally:
        logging.getLogger(PACKAGE_LOGGER).removeHandler(handler)


def test_records_of_every_severity_reach_a_real_ros_logger_without_an_error(ros, capfd):
    """rclpy's logger fixes the severity of each call site: one site for all severities would
    raise on the second ("Logger severity cannot be changed between calls")."""
    ros()
    log = logging.getLogger(f"{PACKAGE_LOGGER}.drivers.xm430_bus")
    node = Node("severity_probe")
    handler = forward_python_logging(node.get_logger())
    try:
        for _ in range(2):
            log.info("info line")
            log.warning("warning line")
            log.error("error line")
        err = capfd.readouterr().err
        assert "Logging error" not in err and "Traceback" not in err, err
        assert err.count("[xm430_bus] warning line") == 2, err
        assert err.count("[xm430_bus] error line") == 2, err
    finally:
        logging.getLogger(PACKAGE_LOGGER).removeHandler(handler)
        node.destroy_node()


def test_a_driver_warning_reaches_rosout_under_the_node_name(ros, spin):
    ros()
    node = Node("logging_probe")
    probe = Node("rosout_reader")
    logs = record(probe, Log, "/rosout", QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    log = logging.getLogger(f"{PACKAGE_LOGGER}.drivers.px4_link")
    handler = forward_python_logging(node.get_logger())
    try:
        assert spin([node, probe], lambda: node.count_subscribers("/rosout") > 0, 5.0)
        log.warning("no heartbeat")
        assert spin([node, probe], lambda: any(m.msg == "[px4_link] no heartbeat"
                                               for m in logs), 5.0)
        line = next(m for m in logs if m.msg == "[px4_link] no heartbeat")
        assert line.name == "logging_probe" and line.level == Log.WARN
    finally:
        logging.getLogger(PACKAGE_LOGGER).removeHandler(handler)
        probe.destroy_node()
        node.destroy_node()


# -- stale state -----------------------------------------------------------------------------


def test_the_reference_stops_on_stale_joint_states_and_resumes_when_they_are_fresh(ros, spin):
    """A bus that stopped: joint states keep coming (or not) with an old stamp; no reference
    may be integrated against them (the UAV reference drifted 0.59 m that way)."""
    ros({"ee_reference": {"source": "topic"}, "state_timeout_s": 0.2}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        odom_pub = probe.create_publisher(Odometry, "odom", SENSOR_QOS)
        joints_pub = probe.create_publisher(JointState, "joint_states", SENSOR_QOS)
        joints_lag_s = [0.0]

        def tick() -> None:
            now = time.time()
            odom_pub.publish(odometry_msg(OdometrySample(now, P_B, yaw_quat(0.3), Z3, Z3, Z66,
                                                         Z66)))
            joints_pub.publish(joint_state_msg(now - joints_lag_s[0], JOINTS, ETA0, Z3, Z3))

        probe.create_timer(0.02, tick)
        uav = record(probe, MultiDOFJointTrajectory, "reference/uav")
        arm = record(probe, JointTrajectory, "reference/arm")
        diags = record(probe, DiagnosticArray, DIAGNOSTICS_TOPIC)
        nodes = [node, probe]
        assert spin(nodes, lambda: len(uav) >= 10 and len(arm) >= 10, 5.0)
        joints_lag_s[0] = 1.0  # the bus stopped a second ago; its last stamp repeats
        spin(nodes, lambda: False, 0.3)
        n_uav, n_arm = len(uav), len(arm)
        diags.clear()
        spin(nodes, lambda: False, 1.0)
        assert len(uav) == n_uav and len(arm) == n_arm, "references from stale joint states"
        nsb = [s for d in diags for s in d.status if s.name.endswith("reference: nsb")]
        assert nsb and "joint_states_age_s" in nsb[-1].message, nsb[-1].message
        joints_lag_s[0] = 0.0
        assert spin(nodes, lambda: len(uav) >= n_uav + 10, 3.0), "did not resume"
        diags.clear()
        assert spin(nodes, lambda: any(level(s) == OK for d in diags for s in d.status
                                       if s.name.endswith("reference: nsb")), 3.0)


def test_the_reference_never_steps_on_joint_states_that_were_stale_from_the_start(ros, spin):
    ros({"ee_reference": {"source": "topic"}, "state_timeout_s": 0.2}, "reference")
    with closing(ReferenceNode()) as node, closing(Node("probe")) as probe:
        odom_pub = probe.create_publisher(Odometry, "odom", SENSOR_QOS)
        joints_pub = probe.create_publisher(JointState, "joint_states", SENSOR_QOS)
        stamp = time.time() - 5.0  # one reading, long ago, published again and again

        def tick() -> None:
            odom_pub.publish(odometry_msg(OdometrySample(time.time(), P_B, yaw_quat(0.3), Z3,
                                                         Z3, Z66, Z66)))
            joints_pub.publish(joint_state_msg(stamp, JOINTS, ETA0, Z3, Z3))

        probe.create_timer(0.02, tick)
        uav = record(probe, MultiDOFJointTrajectory, "reference/uav")
        diags = record(probe, DiagnosticArray, DIAGNOSTICS_TOPIC)
        nodes = [node, probe]
        assert spin(nodes, lambda: len(diags) >= 3, 5.0)
        assert uav == []
        nsb = [s for d in diags for s in d.status if s.name.endswith("reference: nsb")]
        assert nsb and level(nsb[-1]) != OK and "joint_states" in nsb[-1].message
        assert level(nsb[-1]) != ERROR  # not started: a warning
