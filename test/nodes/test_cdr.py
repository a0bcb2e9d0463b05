"""The CDR codec against rclpy's own serialization (rmw_fastrtps) on random messages.

Decoders: decode(serialize_message(msg)) is what the msgs.py ``from_*`` function makes of
``msg``, for messages with random frame ids (alignment), empty and longer sequences and NaNs.
Encoders: deserialize_message(encode(sample)) is the message the msgs.py builder makes.
Truncated, corrupted and random buffers give None.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Transform, Twist
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import (
    JointTrajectory,
    JointTrajectoryPoint,
    MultiDOFJointTrajectory,
    MultiDOFJointTrajectoryPoint,
)

from aerial_manip_ros.nodes import cdr
from aerial_manip_ros.nodes.msgs import (
    JointReference,
    OdometrySample,
    PointReference,
    from_joint_reference,
    from_joint_state,
    from_odometry,
    from_point_reference,
    from_pose_stamped,
    joint_reference_msg,
    joint_state_msg,
    odometry_msg,
    point_reference_msg,
)

JOINTS = ("joint1", "joint2", "joint3")
N = 300  # random messages of each type


# -- random messages -----------------------------------------------------------------------------


def _name(rng: np.random.Generator) -> str:
    """0 to 9 characters, one of them sometimes two bytes long in UTF-8."""
    return "".join(rng.choice(list("ab_/xü"), size=int(rng.integers(0, 10))))


def _value(rng: np.random.Generator, nan_p: float = 0.03) -> float:
    return math.nan if rng.random() < nan_p else float(rng.normal())


def _values(rng: np.random.Generator, n: int) -> list[float]:
    return [_value(rng) for _ in range(n)]


def _stamp(rng: np.random.Generator, header) -> None:
    header.stamp.sec = int(rng.integers(-2**31, 2**31))
    header.stamp.nanosec = int(rng.integers(0, 2**32))
    header.frame_id = _name(rng)


def _quaternion(rng: np.random.Generator, q) -> None:
    """A unit quaternion, or (sometimes) one of any norm."""
    v = rng.normal(size=4)
    if rng.random() < 0.8:
        v /= np.linalg.norm(v)
    q.x, q.y, q.z, q.w = (math.nan if rng.random() < 0.02 else float(x) for x in v)


def _vector(rng: np.random.Generator, v) -> None:
    v.x, v.y, v.z = _values(rng, 3)


def _twist(rng: np.random.Generator) -> Twist:
    twist = Twist()
    _vector(rng, twist.linear)
    _vector(rng, twist.angular)
    return twist


def _joint_names(rng: np.random.Generator) -> list[str]:
    """Mostly a permutation of JOINTS, sometimes with another joint or one missing."""
    names = list(rng.permutation(JOINTS))
    if rng.random() < 0.2:
        names.append(_name(rng))
    if rng.random() < 0.1:
        names.pop()
    return names


def _length(rng: np.random.Generator, n: int) -> int:
    """Mostly ``n``, sometimes 0 or another length."""
    return n if rng.random() < 0.8 else int(rng.integers(0, n + 2))


def random_pose_stamped(rng: np.random.Generator) -> PoseStamped:
    msg = PoseStamped()
    _stamp(rng, msg.header)
    _vector(rng, msg.pose.position)
    _quaternion(rng, msg.pose.orientation)
    return msg


def random_odometry(rng: np.random.Generator) -> Odometry:
    msg = Odometry()
    _stamp(rng, msg.header)
    msg.child_frame_id = _name(rng)
    _vector(rng, msg.pose.pose.position)
    _quaternion(rng, msg.pose.pose.orientation)
    msg.twist.twist = _twist(rng)
    msg.pose.covariance = _values(rng, 36)
    msg.twist.covariance = _values(rng, 36)
    return msg


def random_joint_state(rng: np.random.Generator) -> JointState:
    msg = JointState()
    _stamp(rng, msg.header)
    msg.name = _joint_names(rng)
    n = len(msg.name)
    msg.position, msg.velocity, msg.effort = (_values(rng, _length(rng, n)) for _ in range(3))
    return msg


def random_joint_trajectory(rng: np.random.Generator) -> JointTrajectory:
    msg = JointTrajectory()
    _stamp(rng, msg.header)
    msg.joint_names = _joint_names(rng)
    n = len(msg.joint_names)
    for _ in range(int(rng.choice([0, 1, 1, 1, 2, 3]))):
        point = JointTrajectoryPoint()
        point.positions, point.velocities, point.accelerations, point.effort = (
            _values(rng, _length(rng, n)) for _ in range(4))
        point.time_from_start.sec = int(rng.integers(0, 100))
        msg.points.append(point)
    return msg


def random_multi_dof_trajectory(rng: np.random.Generator) -> MultiDOFJointTrajectory:
    msg = MultiDOFJointTrajectory()
    _stamp(rng, msg.header)
    msg.joint_names = [_name(rng) for _ in range(int(rng.integers(0, 3)))]
    for _ in range(int(rng.choice([0, 1, 1, 1, 2, 3]))):
        point = MultiDOFJointTrajectoryPoint()
        for _ in range(int(rng.choice([0, 1, 1, 2]))):
            tf = Transform()
            _vector(rng, tf.translation)
            _quaternion(rng, tf.rotation)
            point.transforms.append(tf)
        point.velocities = [_twist(rng) for _ in range(int(rng.choice([0, 1, 1, 2])))]
        point.accelerations = [_twist(rng) for _ in range(int(rng.choice([0, 1, 1, 2])))]
        point.time_from_start.nanosec = int(rng.integers(0, 10**9))
        msg.points.append(point)
    return msg


# -- comparisons ---------------------------------------------------------------------------------


def assert_same(actual, expected, where: str = "") -> None:
    """Equal values of the same types, NaN equal to NaN: samples (dataclasses, tuples, arrays)
    and messages."""
    assert type(actual) is type(expected), f"{where}: {type(actual)} vs {type(expected)}"
    fields = (expected.get_fields_and_field_types() if hasattr(expected, "_fields_and_field_types")
              else getattr(expected, "__dataclass_fields__", None))
    if fields is not None:
        for field in fields:
            assert_same(getattr(actual, field), getattr(expected, field), f"{where}.{field}")
    elif isinstance(expected, (list, tuple)) and \
            not all(isinstance(x, (int, float)) for x in expected):
        assert len(actual) == len(expected), where
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_same(a, e, f"{where}[{i}]")
    elif expected is not None:
        np.testing.assert_array_equal(np.asarray(actual), np.asarray(expected), err_msg=where,
                                      strict=True)


# (message type, a random message, its decoder, the msgs.py conversion of the message)
DECODERS = {
    "PoseStamped": (PoseStamped, random_pose_stamped, cdr.decode_pose_stamped,
                    from_pose_stamped),
    "Odometry": (Odometry, random_odometry, cdr.decode_odometry, from_odometry),
    "JointState": (JointState, random_joint_state,
                   lambda raw: cdr.decode_joint_state(raw, JOINTS),
                   lambda msg: from_joint_state(msg, JOINTS)),
    "JointTrajectory": (JointTrajectory, random_joint_trajectory,
                        lambda raw: cdr.decode_joint_reference(raw, JOINTS),
                        lambda msg: from_joint_reference(msg, JOINTS)),
    "MultiDOFJointTrajectory": (MultiDOFJointTrajectory, random_multi_dof_trajectory,
                                cdr.decode_point_reference, from_point_reference),
}


@pytest.mark.parametrize("kind", DECODERS)
def test_decoding_the_serialized_message_equals_its_conversion(kind):
    _, random_msg, decode, convert = DECODERS[kind]
    rng = np.random.default_rng(11)
    outcomes = set()
    for i in range(N):
        msg = random_msg(rng)
        expected = convert(msg)
        assert_same(decode(serialize_message(msg)), expected, f"{kind} #{i}")
        outcomes.add(expected is None)
    assert outcomes == {True, False} or kind == "PoseStamped", "both valid and invalid ones"


# -- encoders ------------------------------------------------------------------------------------


def _array(rng: np.random.Generator, *shape: int) -> np.ndarray:
    return np.array(_values(rng, int(np.prod(shape)))).reshape(shape)


def _unit(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _odometry_pair(rng: np.random.Generator):
    sample = OdometrySample(float(rng.uniform(0.0, 2e9)), _array(rng, 3), _unit(rng),
                            _array(rng, 3), _array(rng, 3), _array(rng, 6, 6), _array(rng, 6, 6))
    frame_id, child_frame_id = _name(rng), _name(rng)
    return (cdr.encode_odometry(sample, frame_id, child_frame_id),
            odometry_msg(sample, frame_id, child_frame_id))


def _joint_state_pair(rng: np.random.Generator):
    names = tuple(_name(rng) for _ in range(int(rng.integers(0, 4))))
    columns = [_array(rng, _length(rng, len(names))) for _ in range(3)]
    stamp_s = float(rng.uniform(0.0, 2e9))
    return (cdr.encode_joint_state(stamp_s, names, *columns),
            joint_state_msg(stamp_s, names, *columns))


def _joint_reference_pair(rng: np.random.Generator):
    names = tuple(_name(rng) for _ in range(int(rng.integers(0, 4))))
    ref = JointReference(float(rng.uniform(0.0, 2e9)), names,
                         *(_array(rng, _length(rng, len(names))) for _ in range(3)))
    return cdr.encode_joint_reference(ref), joint_reference_msg(ref)


def _point_reference_pair(rng: np.random.Generator):
    ref = PointReference(float(rng.uniform(0.0, 2e9)), _array(rng, 3), _array(rng, 3),
                         _array(rng, 3), *_values(rng, 3))
    joint, frame_id = _name(rng), _name(rng)
    return (cdr.encode_point_reference(ref, joint, frame_id),
            point_reference_msg(ref, joint, frame_id))


ENCODERS = {"Odometry": _odometry_pair, "JointState": _joint_state_pair,
            "JointTrajectory": _joint_reference_pair,
            "MultiDOFJointTrajectory": _point_reference_pair}


@pytest.mark.parametrize("kind", ENCODERS)
def test_deserializing_the_encoding_equals_the_built_message(kind):
    rng = np.random.default_rng(12)
    for i in range(N):
        raw, expected = ENCODERS[kind](rng)
        assert raw[:4] == cdr.ENCAPSULATION
        assert_same(deserialize_message(raw, type(expected)), expected, f"{kind} #{i}")


def test_the_nodes_encodings_decode_to_their_samples():
    """What a node publishes is what the subscriber's decoder gets (odometry: the sample)."""
    rng = np.random.default_rng(13)
    for _ in range(50):
        raw, msg = _odometry_pair(rng)
        assert_same(cdr.decode_odometry(raw), from_odometry(msg))
        raw, msg = _point_reference_pair(rng)
        assert_same(cdr.decode_point_reference(raw), from_point_reference(msg))


# -- malformed buffers ---------------------------------------------------------------------------

def _valid_buffers(rng: np.random.Generator) -> dict[str, bytes]:
    """Per kind of DECODERS, a buffer that decodes to a sample (no trailing bytes but for
    PoseStamped, which is serialized by rclpy)."""
    sample = OdometrySample(1.7e9, rng.normal(size=3), _unit(rng), rng.normal(size=3),
                            rng.normal(size=3), rng.normal(size=(6, 6)), rng.normal(size=(6, 6)))
    pose = PoseStamped()
    pose.header.frame_id = "mocap"
    pose.pose.orientation.w = 1.0
    return {
        "PoseStamped": serialize_message(pose),
        "Odometry": cdr.encode_odometry(sample, "world", "base_link"),
        "JointState": cdr.encode_joint_state(1.7e9, JOINTS, *rng.normal(size=(3, 3))),
        "JointTrajectory": cdr.encode_joint_reference(
            JointReference(1.7e9, JOINTS, *rng.normal(size=(3, 3)))),
        "MultiDOFJointTrajectory": cdr.encode_point_reference(
            PointReference(1.7e9, *rng.normal(size=(3, 3)), 0.5, 0.1, 0.2), "base_link"),
    }


def test_a_truncated_buffer_gives_none():
    """Every prefix of an encoding (PoseStamped: shorter than its fields without padding)."""
    for kind, raw in _valid_buffers(np.random.default_rng(14)).items():
        decode = DECODERS[kind][2]
        assert decode(raw) is not None, kind
        whole = len(raw) if kind != "PoseStamped" else 4 + 8 + 4 + len("mocap") + 1 + 7 * 8
        for n in range(whole):
            assert decode(raw[:n]) is None, (kind, n)


@pytest.mark.parametrize("kind", DECODERS)
def test_a_corrupted_buffer_decodes_as_rclpy_does(kind, capfd):
    """Each 4-byte word in turn set to b"AAAA" (a count or a length past the end, a stamp, a
    double, text) in a valid message and in random ones (trajectories of several points): None
    if rclpy cannot deserialize it, else the conversion of its message.

    rmw_fastrtps's C type support only prints "sequence size exceeds remaining buffer" for a
    sequence inside a nested message (a trajectory point's) and returns what it has read:
    that is a failure too."""
    msg_type, random_msg, decode, convert = DECODERS[kind]
    rng = np.random.default_rng(15)
    buffers = [_valid_buffers(rng)[kind], *(serialize_message(random_msg(rng)) for _ in range(10))]
    for raw in buffers:
        for offset in range(4, len(raw) - 3, 4):
            corrupted = raw[:offset] + b"AAAA" + raw[offset + 4:]
            capfd.readouterr()
            try:
                expected = convert(deserialize_message(corrupted, msg_type))
            except RuntimeError:  # rclpy's RMWError
                expected = None
            if "exceeds remaining buffer" in capfd.readouterr().err:
                expected = None
            assert_same(decode(corrupted), expected, f"{kind} at byte {offset}")


def test_big_endian_and_invalid_utf8_give_none():
    for kind, raw in _valid_buffers(np.random.default_rng(16)).items():
        assert DECODERS[kind][2](b"\x00\x00\x00\x00" + raw[4:]) is None, kind
    raw = cdr.encode_joint_state(0.0, ("joint1", "joint2", "jo\xefnt3"), *np.zeros((3, 3)))
    invalid = raw.replace("\xef".encode(), b"\xff\xfe")
    assert cdr.decode_joint_state(invalid, JOINTS) is None


@pytest.mark.parametrize("kind", DECODERS)
def test_random_bytes_give_none(kind):
    decode = DECODERS[kind][2]
    rng = np.random.default_rng(17)
    assert decode(b"") is None
    for _ in range(500):
        garbage = rng.bytes(int(rng.integers(0, 300)))
        if rng.random() < 0.5:
            garbage = cdr.ENCAPSULATION + garbage
        assert decode(garbage) is None
