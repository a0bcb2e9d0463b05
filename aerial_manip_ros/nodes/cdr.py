"""The hot messages <-> their CDR bytes, without rclpy's C <-> Python message conversion.

A raw subscription hands its callback the serialized message; :func:`decode_odometry` and the
other decoders read the fields they need from it and return what the :mod:`.msgs` ``from_*``
function returns for the deserialized message (the same validation: both go through the same
``*_sample`` / ``joint_*`` function of :mod:`.msgs`). The encoders write the bytes of the
message the :mod:`.msgs` builder makes, for ``Publisher.publish(bytes)``.

The format is XCDR1 (plain CDR) as Fast DDS writes it: a 4-byte encapsulation header
``00 01 00 00`` (little-endian), then the fields in declaration order, each primitive aligned
to its size counted from the byte after the header; a string is a uint32 length (with the NUL),
its bytes and a NUL; a sequence a uint32 count and its elements (no alignment for none). The
decoders accept trailing bytes (rmw's buffers carry padding) and return None for a buffer that
is truncated, malformed or big-endian (encapsulation ``00 00``, which Fast DDS never writes).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from .common import s_to_stamp
from .msgs import (
    BASE_FRAME,
    WORLD_FRAME,
    JointReference,
    OdometrySample,
    PointReference,
    PoseSample,
    joint_reference,
    joint_state,
    linear_velocity_B,
    odometry_sample,
    point_reference,
    pose_sample,
    yaw_quat,
)

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little-endian
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time: sec, nanosec
_POSE = struct.Struct("<7d")  # geometry_msgs/Pose: position, orientation (x, y, z, w)
_ODOMETRY = struct.Struct("<85d")  # pose, its covariance, twist, its covariance
_TWIST = struct.Struct("<6d")  # geometry_msgs/Twist: linear, angular
_TRANSFORM_SIZE, _TWIST_SIZE = _POSE.size, _TWIST.size  # bytes of Transform, Twist
_DURATION_SIZE = _STAMP.size


class CdrError(ValueError):
    """A buffer that is not the CDR of the expected message."""


# -- reading -----------------------------------------------------------------------------------


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) & -size


def _payload(raw: bytes) -> memoryview:
    """The bytes after the encapsulation header: offsets and alignment count from there."""
    if raw[:2] != ENCAPSULATION[:2]:
        raise CdrError(f"encapsulation {bytes(raw[:4]).hex()} is not little-endian CDR")
    return memoryview(raw)[4:]


def _count(buf: memoryview, offset: int, element_size: int) -> tuple[int, int]:
    """(n, offset of the first element) of the sequence at ``offset``; its elements of
    ``element_size`` bytes (aligned to at most 8) must fit in ``buf``."""
    offset = _align(offset, 4)
    (n,) = _U32.unpack_from(buf, offset)
    offset += 4
    if n:
        offset = _align(offset, min(element_size, 8))
        if offset + n * element_size > len(buf):
            raise CdrError(f"a sequence of {n} elements runs past the end")
    return n, offset


def _string(buf: memoryview, offset: int) -> tuple[str, int]:
    """(the string at ``offset``, the offset after it)."""
    n, start = _count(buf, offset, 1)
    return (str(buf[start:start + n - 1], "utf-8") if n > 1 else ""), start + n


def _strings(buf: memoryview, offset: int) -> tuple[list[str], int]:
    n, offset = _count(buf, offset, 4)  # each at least a uint32 length
    names = []
    for _ in range(n):
        name, offset = _string(buf, offset)
        names.append(name)
    return names, offset


@lru_cache(maxsize=64)
def _doubles_struct(n: int) -> struct.Struct:
    return struct.Struct(f"<{n}d")


def _doubles(buf: memoryview, offset: int) -> tuple[tuple[float, ...], int]:
    """(the float64 sequence at ``offset``, the offset after it)."""
    n, offset = _count(buf, offset, 8)
    return _doubles_struct(n).unpack_from(buf, offset), offset + 8 * n


def _skip_string(buf: memoryview, offset: int) -> int:
    n, start = _count(buf, offset, 1)
    return start + n


def _header(buf: memoryview) -> tuple[float, int]:
    """(std_msgs/Header stamp in s, the offset after the header); frame_id is skipped."""
    sec, nanosec = _STAMP.unpack_from(buf, 0)
    return sec + 1e-9 * nanosec, _skip_string(buf, _STAMP.size)  # as common.stamp_to_s


def _first_twist(buf: memoryview, offset: int) -> tuple[tuple[float, ...] | None, int]:
    """(the first Twist of the sequence at ``offset`` or None if it is empty, the offset after
    the sequence)."""
    n, offset = _count(buf, offset, _TWIST_SIZE)
    return (_TWIST.unpack_from(buf, offset) if n else None), offset + n * _TWIST_SIZE


_MALFORMED = (CdrError, struct.error, UnicodeDecodeError)


def decode_pose_stamped(raw: bytes) -> PoseSample | None:
    """geometry_msgs/PoseStamped: its :func:`.msgs.pose_sample`, None if malformed."""
    try:
        buf = _payload(raw)
        stamp_s, offset = _header(buf)
        pose = _POSE.unpack_from(buf, _align(offset, 8))
    except _MALFORMED:
        return None
    return pose_sample(stamp_s, pose)


def decode_odometry(raw: bytes) -> OdometrySample | None:
    """nav_msgs/Odometry: what :func:`.msgs.from_odometry` returns, None also if malformed."""
    try:
        buf = _payload(raw)
        stamp_s, offset = _header(buf)
        offset = _skip_string(buf, offset)  # child_frame_id
        d = _ODOMETRY.unpack_from(buf, _align(offset, 8))
    except _MALFORMED:
        return None
    return odometry_sample(stamp_s, d[0:7], d[43:49], d[7:43], d[49:85])


def decode_joint_state(raw: bytes, names: tuple[str, ...]
                       ) -> tuple[float, np.ndarray, np.ndarray] | None:
    """sensor_msgs/JointState: what :func:`.msgs.from_joint_state` returns, None also if
    malformed."""
    try:
        buf = _payload(raw)
        stamp_s, offset = _header(buf)
        joint_names, offset = _strings(buf, offset)
        position, offset = _doubles(buf, offset)
        velocity, offset = _doubles(buf, offset)
        _doubles(buf, offset)  # effort: read only to check that the message is whole
    except _MALFORMED:
        return None
    return joint_state(stamp_s, joint_names, position, velocity, names)


def _skip_joint_trajectory_point(buf: memoryview, offset: int) -> int:
    for _ in range(4):  # positions, velocities, accelerations, effort
        n, offset = _count(buf, offset, 8)
        offset += 8 * n
    return _skip_duration(buf, offset)


def _skip_duration(buf: memoryview, offset: int) -> int:
    offset = _align(offset, 4)
    _STAMP.unpack_from(buf, offset)  # raises if it is cut off
    return offset + _DURATION_SIZE


def decode_joint_reference(raw: bytes, names: tuple[str, ...]) -> JointReference | None:
    """trajectory_msgs/JointTrajectory: what :func:`.msgs.from_joint_reference` returns, None
    also if malformed."""
    try:
        buf = _payload(raw)
        stamp_s, offset = _header(buf)
        joint_names, offset = _strings(buf, offset)
        n_points, offset = _count(buf, offset, 4)
        if not n_points:
            return None
        positions, offset = _doubles(buf, offset)
        velocities, offset = _doubles(buf, offset)
        accelerations, offset = _doubles(buf, offset)
        n, offset = _count(buf, offset, 8)  # effort
        offset = _skip_duration(buf, offset + 8 * n)
        for _ in range(n_points - 1):
            offset = _skip_joint_trajectory_point(buf, offset)
    except _MALFORMED:
        return None
    return joint_reference(stamp_s, joint_names, positions, velocities, accelerations, names)


def _skip_multi_dof_point(buf: memoryview, offset: int) -> int:
    for size in (_TRANSFORM_SIZE, _TWIST_SIZE, _TWIST_SIZE):
        n, offset = _count(buf, offset, size)
        offset += n * size
    return _skip_duration(buf, offset)


def decode_point_reference(raw: bytes) -> PointReference | None:
    """trajectory_msgs/MultiDOFJointTrajectory: what :func:`.msgs.from_point_reference`
    returns, None also if malformed."""
    try:
        buf = _payload(raw)
        stamp_s, offset = _header(buf)
        n, offset = _count(buf, offset, 4)  # joint_names
        for _ in range(n):
            offset = _skip_string(buf, offset)
        n_points, offset = _count(buf, offset, 4)
        if not n_points:
            return None
        n, offset = _count(buf, offset, _TRANSFORM_SIZE)
        if not n:
            return None
        transform = _POSE.unpack_from(buf, offset)
        velocity, offset = _first_twist(buf, offset + n * _TRANSFORM_SIZE)
        acceleration, offset = _first_twist(buf, offset)
        offset = _skip_duration(buf, offset)
        for _ in range(n_points - 1):
            offset = _skip_multi_dof_point(buf, offset)
    except _MALFORMED:
        return None
    return point_reference(stamp_s, transform, velocity, acceleration)


# -- writing -----------------------------------------------------------------------------------


def _struct_at(offset: int, fields: Sequence[tuple[str, int]]) -> struct.Struct:
    """The Struct of ``fields`` ((struct code, count) each, aligned to its size, none for a
    count of 0) when it starts ``offset`` bytes after the encapsulation header."""
    fmt = "<"
    for code, n in fields:
        size = struct.calcsize(code)
        if n:
            pad = _align(offset, size) - offset
            fmt += f"{pad}x{n}{code}"
            offset += pad + n * size
    return struct.Struct(fmt)


def _string_bytes(offset: int, text: str) -> bytes:
    """The CDR of ``text`` when it starts at ``offset`` (with its alignment padding first)."""
    data = text.encode() + b"\0"
    return bytes(_align(offset, 4) - offset) + _U32.pack(len(data)) + data


def _strings_bytes(offset: int, items: Sequence[str | tuple[str, ...]]) -> bytes:
    """The CDR of consecutive fields from ``offset``: a str is a string, a tuple a sequence of
    strings."""
    out = b""
    for item in items:
        if isinstance(item, tuple):
            out += bytes(_align(offset + len(out), 4) - offset - len(out)) + _U32.pack(len(item))
            for text in item:
                out += _string_bytes(offset + len(out), text)
        else:
            out += _string_bytes(offset + len(out), item)
    return out


@lru_cache(maxsize=16)
def _layout(strings: tuple[str | tuple[str, ...], ...], fields: tuple[tuple[str, int], ...]
            ) -> tuple[bytes, struct.Struct]:
    """(the bytes of the strings after the header stamp, the Struct of the fields after
    them): a message's constant part, and how to pack the rest."""
    prefix = _strings_bytes(_STAMP.size, strings)
    return prefix, _struct_at(_STAMP.size + len(prefix), fields)


def _message(stamp_s: float, layout: tuple[bytes, struct.Struct], *values) -> bytes:
    stamp = s_to_stamp(stamp_s)
    prefix, body = layout
    return b"".join((ENCAPSULATION, _STAMP.pack(stamp.sec, stamp.nanosec), prefix,
                     body.pack(*values)))


def encode_odometry(sample: OdometrySample, frame_id: str = WORLD_FRAME,
                    child_frame_id: str = BASE_FRAME) -> bytes:
    """The CDR of :func:`.msgs.odometry_msg` (``sample``, ``frame_id``, ``child_frame_id``)."""
    layout = _layout((frame_id, child_frame_id), (("d", 85),))
    q = np.asarray(sample.quat_W_B_wxyz, dtype=float).tolist()
    return _message(sample.stamp_s, layout, *np.asarray(sample.p_W_B, dtype=float).tolist(),
                    q[1], q[2], q[3], q[0], *np.ravel(sample.pose_covariance).tolist(),
                    *linear_velocity_B(sample).tolist(),
                    *np.asarray(sample.omega_B, dtype=float).tolist(),
                    *np.ravel(sample.twist_covariance).tolist())


def _doubles_fields(*counts: int) -> tuple[tuple[str, int], ...]:
    """Struct fields of consecutive float64 sequences of ``counts`` elements."""
    return tuple(field for n in counts for field in (("I", 1), ("d", n)))


def encode_joint_state(stamp_s: float, names: tuple[str, ...], eta: np.ndarray,
                       eta_dot: np.ndarray, effort_Nm: np.ndarray) -> bytes:
    """The CDR of :func:`.msgs.joint_state_msg` (same arguments)."""
    columns = [np.asarray(x, dtype=float).tolist() for x in (eta, eta_dot, effort_Nm)]
    layout = _layout(("", tuple(names)), _doubles_fields(*(len(c) for c in columns)))
    return _message(stamp_s, layout, *(v for c in columns for v in (len(c), *c)))


def encode_joint_reference(ref: JointReference) -> bytes:
    """The CDR of :func:`.msgs.joint_reference_msg` (``ref``)."""
    columns = [np.asarray(x, dtype=float).tolist() for x in (ref.eta, ref.eta_dot,
                                                              ref.eta_ddot)]
    # one point: positions, velocities, accelerations, no effort, time_from_start 0
    layout = _layout(("", tuple(ref.names)),
                     (("I", 1), *_doubles_fields(*(len(c) for c in columns), 0),
                      ("i", 1), ("I", 1)))
    return _message(ref.stamp_s, layout, 1, *(v for c in columns for v in (len(c), *c)),
                    0, 0, 0)


# one point: one Transform, one Twist of velocities, one of accelerations, time_from_start
_POINT_REFERENCE_FIELDS = (("I", 1), ("I", 1), ("d", 7), ("I", 1), ("d", 6), ("I", 1),
                           ("d", 6), ("i", 1), ("I", 1))


def encode_point_reference(ref: PointReference, joint: str, frame_id: str = WORLD_FRAME
                           ) -> bytes:
    """The CDR of :func:`.msgs.point_reference_msg` (``ref``, ``joint``, ``frame_id``)."""
    layout = _layout((frame_id, (joint,)), _POINT_REFERENCE_FIELDS)
    q = yaw_quat(ref.psi).tolist()
    return _message(ref.stamp_s, layout, 1,
                    1, *np.asarray(ref.p_W, dtype=float).tolist(), q[1], q[2], q[3], q[0],
                    1, *np.asarray(ref.v_W, dtype=float).tolist(), 0.0, 0.0,
                    float(ref.psi_dot),
                    1, *np.asarray(ref.a_W, dtype=float).tolist(), 0.0, 0.0,
                    float(ref.psi_ddot), 0, 0)
