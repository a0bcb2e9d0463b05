"""The MOCAP node's TF broadcast: world → base_link, the same pose as its odometry.

Oracles: the Odometry the node publishes for the same estimate (its CDR bytes, deserialized by
rclpy), and the transform's meaning, p_W = R(q)·p_B + t, against the filter's input pose. The
broadcast itself needs tf2_msgs, which the PyPI wheels lack: the broadcaster is tested with a
recording publisher here, against a real /tf subscription only where tf2_msgs is installed.
"""

from __future__ import annotations

import math
import sys
import time
import types

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TransformStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.mocap_filter import MocapFilter, MocapFilterConfig, MocapFrameConfig
from aerial_manip_ros.core.rotations import quat_to_R
from aerial_manip_ros.nodes.cdr import encode_odometry
from aerial_manip_ros.nodes.common import OK, SENSOR_QOS, WARN, s_to_stamp
from aerial_manip_ros.nodes.mocap_node import (
    TF_MISSING,
    TF_QOS,
    TF_TOPIC,
    MocapNode,
    TfBroadcaster,
    body_transform,
    write_transform,
)
from aerial_manip_ros.nodes.msgs import OdometrySample, quat_msg

MOCAP_ENU = {"filter": {"transform": {"frame": "enu"}}}
P0 = np.array([0.4, -1.2, 1.5])
Q0 = np.array([math.cos(0.35), 0.3 * math.sin(0.35), -0.4 * math.sin(0.35),
               math.sqrt(0.75) * math.sin(0.35)])  # unit, about a tilted axis by 0.7 rad
STAMP_S = 1_717_000_000.123456789


def _estimate(stamp_s: float = STAMP_S, p=P0, q=Q0):
    filt = MocapFilter(MocapFilterConfig(transform=MocapFrameConfig(frame="enu")))
    assert filt.update(stamp_s, np.asarray(p), np.asarray(q)).accepted
    return filt.estimate()


def _odometry_of(est) -> Odometry:
    """The Odometry the node publishes for ``est`` (the node's own encoding)."""
    _, _, twist_cov_B = est.twist_in_body()
    raw = encode_odometry(OdometrySample(est.stamp_s, est.p_W_B, est.quat_W_B_wxyz, est.v_W_B,
                                         est.omega_B, est.pose_covariance, twist_cov_B))
    return deserialize_message(raw, Odometry)


# -- the pure function ----------------------------------------------------------------------


def test_mocap_tf_transform_is_the_odometry_pose_with_its_stamp():
    est = _estimate()
    odom = _odometry_of(est)
    tf = body_transform(est)
    assert (tf.sec, tf.nanosec) == (odom.header.stamp.sec, odom.header.stamp.nanosec)
    p, q = odom.pose.pose.position, odom.pose.pose.orientation
    assert tf.translation == (p.x, p.y, p.z)
    assert tf.rotation_xyzw == (q.x, q.y, q.z, q.w)


def test_mocap_tf_transform_maps_body_points_into_the_world():
    """Parent → child in TF is the child's pose in the parent: p_W = R·p_B + t."""
    est = _estimate()
    tf = body_transform(est)
    x, y, z, w = tf.rotation_xyzw
    R = quat_to_R(np.array([w, x, y, z]))
    # frame enu: the MOCAP pose is the body pose in the world, as given
    np.testing.assert_allclose(tf.translation, P0, atol=1e-12)
    for p_B in (np.zeros(3), np.array([0.0, 0.0, -0.45]), np.array([0.3, -0.2, 0.1])):
        np.testing.assert_allclose(R @ p_B + np.array(tf.translation),
                                   P0 + quat_to_R(Q0) @ p_B, atol=1e-9)


def test_mocap_tf_write_transform_fills_a_transform_stamped_in_place():
    msg = TransformStamped()
    msg.header.frame_id, msg.child_frame_id = "w", "b"
    stamp = msg.header.stamp
    tf = body_transform(_estimate())
    write_transform(msg, tf)
    assert msg.header.stamp is stamp  # in place: no new objects on the hot path
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (tf.sec, tf.nanosec)
    t, r = msg.transform.translation, msg.transform.rotation
    assert (t.x, t.y, t.z) == tf.translation
    assert (r.x, r.y, r.z, r.w) == tf.rotation_xyzw
    assert (msg.header.frame_id, msg.child_frame_id) == ("w", "b")


class _Recorder:
    """A publisher that keeps (the message object, its transform at publication)."""

    def __init__(self) -> None:
        self.sent: list[tuple[object, TransformStamped]] = []

    def publish(self, msg) -> None:
        (t,) = msg.transforms
        copy = TransformStamped()
        copy.header.frame_id, copy.child_frame_id = t.header.frame_id, t.child_frame_id
        write_transform(copy, body_transform(types.SimpleNamespace(
            stamp_s=t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec,
            p_W_B=(t.transform.translation.x, t.transform.translation.y,
                   t.transform.translation.z),
            quat_W_B_wxyz=(t.transform.rotation.w, t.transform.rotation.x,
                           t.transform.rotation.y, t.transform.rotation.z))))
        self.sent.append((msg, copy))


@pytest.mark.parametrize("every_n", [1, 3])
def test_mocap_tf_broadcaster_sends_every_nth_estimate_through_one_message(every_n):
    pub, message = _Recorder(), types.SimpleNamespace(transforms=[])
    tf = TfBroadcaster(pub, message, every_n, "world", "base_link")
    stamps = [STAMP_S + k / 120.0 for k in range(7)]
    sent = [tf.offer(_estimate(t, P0 + 0.01 * k)) for k, t in enumerate(stamps)]
    assert sent == [k % every_n == 0 for k in range(7)]
    assert tf.sent == sum(sent) == len(pub.sent)
    assert all(msg is message for msg, _ in pub.sent)  # one reused message
    for (_, t), stamp in zip(pub.sent, [s for s, b in zip(stamps, sent, strict=True) if b],
                             strict=True):
        assert (t.header.frame_id, t.child_frame_id) == ("world", "base_link")
        ros_stamp = s_to_stamp(stamp)
        assert (t.header.stamp.sec, t.header.stamp.nanosec) == (ros_stamp.sec,
                                                                 ros_stamp.nanosec)


# -- the node ---------------------------------------------------------------------------------


def _tf_status(node: MocapNode) -> DiagnosticStatus:
    (tf,) = [s for s in node._diagnostics() if s.name == "tf"]
    return tf


def _level(s: DiagnosticStatus) -> int:
    return s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)


@pytest.fixture
def no_tf2_msgs(monkeypatch):
    """tf2_msgs unimportable, as with the PyPI wheels (also where it is installed)."""
    monkeypatch.setitem(sys.modules, "tf2_msgs", None)
    monkeypatch.setitem(sys.modules, "tf2_msgs.msg", None)


@pytest.mark.ros
def test_mocap_without_tf2_msgs_warns_once_and_says_so_in_its_diagnostics(ros, spin, capfd,
                                                                           no_tf2_msgs):
    ros(MOCAP_ENU, "mocap")
    node = MocapNode()
    try:
        assert node.tf is None
        assert not [p for p in node.publishers if p.topic_name == TF_TOPIC]
        status = _tf_status(node)
        assert status.message == TF_MISSING and _level(status) == WARN
        # the odometry goes on
        probe = Node("probe")
        try:
            odoms: list = []
            probe.create_subscription(Odometry, "odom", odoms.append, SENSOR_QOS)
            pub = probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_QOS)
            msg = PoseStamped()
            msg.header.stamp = s_to_stamp(time.time())
            msg.pose.position.z = 1.0
            msg.pose.orientation = quat_msg(np.array([1.0, 0.0, 0.0, 0.0]))
            assert spin([node, probe], lambda: any(p.get_subscription_count() for p in
                                                   probe.publishers
                                                   if p.topic_name == "/mocap/pose"))
            pub.publish(msg)
            assert spin([node, probe], lambda: odoms, 3.0)
        finally:
            probe.destroy_node()
    finally:
        node.destroy_node()
    err = capfd.readouterr().err
    assert err.count(TF_MISSING) == 1, err


@pytest.mark.ros
def test_mocap_tf_broadcast_off_publishes_no_tf(ros):
    ros({**MOCAP_ENU, "tf": {"broadcast": False}}, "mocap")
    node = MocapNode()
    try:
        assert node.tf is None
        assert not [p for p in node.publishers if p.topic_name == TF_TOPIC]
        status = _tf_status(node)
        assert _level(status) == OK and "off" in status.message
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_mocap_tf_every_n_poses_below_one_is_refused_by_key(ros):
    ros({**MOCAP_ENU, "tf": {"every_n_poses": 0}}, "mocap")
    with pytest.raises(ConfigError) as info:
        MocapNode()
    assert info.value.key == "tf.every_n_poses"


@pytest.mark.ros
def test_mocap_broadcasts_world_to_base_link_on_tf(ros, spin):
    pytest.importorskip("tf2_msgs", reason="tf2_msgs is not installed (PyPI has no wheel; "
                                           "every apt Jazzy install has it)")
    from tf2_msgs.msg import TFMessage

    ros({**MOCAP_ENU, "tf": {"every_n_poses": 2}}, "mocap")
    node, probe = MocapNode(), Node("probe")
    try:
        assert node.tf is not None and _level(_tf_status(node)) == OK
        tfs: list = []
        odoms: list = []
        probe.create_subscription(TFMessage, TF_TOPIC, tfs.append, TF_QOS)
        probe.create_subscription(Odometry, "odom", odoms.append, SENSOR_QOS)
        pub = probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_QOS)
        assert spin([node, probe], lambda: any(
            p.topic_name == TF_TOPIC and p.get_subscription_count() for p in node.publishers))
        t0 = time.time()
        for k in range(4):
            msg = PoseStamped()
            msg.header.stamp = s_to_stamp(t0 + k / 120.0)
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = P0.tolist()
            msg.pose.orientation = quat_msg(Q0)
            pub.publish(msg)
            assert spin([node, probe], lambda k=k: len(odoms) > k, 3.0)
        assert spin([node, probe], lambda: len(tfs) >= 2, 3.0)
        assert len(tfs) == 2  # poses 0 and 2
        for tf_msg, odom in zip(tfs, (odoms[0], odoms[2]), strict=True):
            (t,) = tf_msg.transforms
            assert (t.header.frame_id, t.child_frame_id) == ("world", "base_link")
            assert t.header.stamp == odom.header.stamp
            p = odom.pose.pose.position
            tr = t.transform.translation
            assert (tr.x, tr.y, tr.z) == (p.x, p.y, p.z)
    finally:
        probe.destroy_node()
        node.destroy_node()
