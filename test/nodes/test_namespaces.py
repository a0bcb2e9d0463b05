"""Two rigs on one network: nodes under different namespaces do not hear each other."""

from __future__ import annotations

import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node

from aerial_manip_ros.nodes.common import SENSOR_QOS
from aerial_manip_ros.nodes.mocap_node import MocapNode

pytestmark = pytest.mark.ros


def test_a_pose_for_one_rig_reaches_only_that_rigs_odometry(ros, spin):
    ros({"filter": {"transform": {"frame": "enu"}}}, "mocap")
    rigs = {ns: MocapNode(namespace=f"/{ns}") for ns in ("rig1", "rig2")}
    probe = Node("probe")
    received = {ns: [] for ns in rigs}
    for ns in rigs:
        probe.create_subscription(Odometry, f"/{ns}/odom",
                                  lambda msg, ns=ns: received[ns].append(msg), SENSOR_QOS)
    pub = probe.create_publisher(PoseStamped, "/rig1/mocap/pose", SENSOR_QOS)
    nodes = [probe, *rigs.values()]
    try:
        assert rigs["rig1"].get_fully_qualified_name() == "/rig1/mocap"
        assert spin(nodes, lambda: pub.get_subscription_count() >= 1, 5.0)
        stamp = probe.get_clock().now()
        for i in range(20):
            msg = PoseStamped()
            msg.header.stamp = (stamp + Duration(seconds=i / 120)).to_msg()
            msg.header.frame_id = "world"
            msg.pose.position.x = 0.01 * i
            msg.pose.orientation.w = 1.0
            pub.publish(msg)
            spin(nodes, lambda: False, 0.02)
        assert spin(nodes, lambda: len(received["rig1"]) >= 10, 5.0)
        spin(nodes, lambda: False, 0.3)
        assert received["rig2"] == []
    finally:
        for node in nodes:
            node.destroy_node()
