"""µs per message of the hot messages' conversions: rclpy against nodes/cdr.py, in one run.

In: rclpy's deserialize_message + the msgs.py ``from_*`` conversion (what a subscription of
Python messages costs the node) against the cdr decoder of the same bytes. Out: the msgs.py
builder (reusing its message) + serialize_message (what publishing a Python message costs
besides sending) against the cdr encoder. Each the best of 5 runs of ``--number`` calls.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np
from benchjson import add_json_argument, write_json
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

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


def cases() -> list[tuple[str, object, object]]:
    """(name, the rclpy way, the cdr way), as the nodes fill the messages."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=4)
    odom = OdometrySample(1.7e9, rng.normal(size=3), q / np.linalg.norm(q), rng.normal(size=3),
                          rng.normal(size=3), np.eye(6), np.eye(6))
    eta = rng.normal(size=(3, 3))
    arm = JointReference(1.7e9, JOINTS, *eta)
    uav = PointReference(1.7e9, *rng.normal(size=(3, 3)), 0.3, 0.1, 0.0)
    pose = PoseStamped()
    pose.header.frame_id = "rig"
    pose.pose.orientation.w = 1.0
    raw = {"pose": serialize_message(pose), "odom": cdr.encode_odometry(odom),
           "joints": cdr.encode_joint_state(1.7e9, JOINTS, *eta),
           "arm": cdr.encode_joint_reference(arm),
           "uav": cdr.encode_point_reference(uav, "base_link")}
    return [
        ("in  PoseStamped", lambda: from_pose_stamped(deserialize_message(raw["pose"],
                                                                          PoseStamped)),
         lambda: cdr.decode_pose_stamped(raw["pose"])),
        ("in  Odometry", lambda: from_odometry(deserialize_message(raw["odom"], Odometry)),
         lambda: cdr.decode_odometry(raw["odom"])),
        ("in  JointState", lambda: from_joint_state(deserialize_message(raw["joints"],
                                                                        JointState), JOINTS),
         lambda: cdr.decode_joint_state(raw["joints"], JOINTS)),
        ("in  JointTrajectory", lambda: from_joint_reference(
            deserialize_message(raw["arm"], JointTrajectory), JOINTS),
         lambda: cdr.decode_joint_reference(raw["arm"], JOINTS)),
        ("in  MultiDOFJointTrajectory", lambda: from_point_reference(
            deserialize_message(raw["uav"], MultiDOFJointTrajectory)),
         lambda: cdr.decode_point_reference(raw["uav"])),
        ("out Odometry", lambda: serialize_message(odometry_msg(odom)),
         lambda: cdr.encode_odometry(odom)),
        ("out JointState", lambda: serialize_message(joint_state_msg(
            1.7e9, JOINTS, *eta)),
         lambda: cdr.encode_joint_state(1.7e9, JOINTS, *eta)),
        ("out JointTrajectory", lambda: serialize_message(joint_reference_msg(arm)),
         lambda: cdr.encode_joint_reference(arm)),
        ("out MultiDOFJointTrajectory", lambda: serialize_message(point_reference_msg(
            uav, "base_link")),
         lambda: cdr.encode_point_reference(uav, "base_link")),
    ]


def measure(number: int = 2000) -> dict[str, float]:
    """µs per call of each message's rclpy way and cdr way, and their ratio."""
    out = {}
    for name, with_rclpy, with_cdr in cases():
        key = name.replace("  ", " ").replace(" ", "_")
        t_rclpy, t_cdr = (1e6 * min(timeit.repeat(f, number=number, repeat=5)) / number
                          for f in (with_rclpy, with_cdr))
        out.update({f"{key}_rclpy_us": t_rclpy, f"{key}_cdr_us": t_cdr,
                    f"{key}_rclpy_over_cdr": t_rclpy / t_cdr})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=2000, help="calls per run")
    add_json_argument(parser)
    args = parser.parse_args()
    r = measure(args.number)
    print(f"{'message':30s} {'rclpy µs':>9s} {'cdr µs':>8s} {'ratio':>6s}")
    for key in (k.removesuffix("_cdr_us") for k in r if k.endswith("_cdr_us")):
        print(f"{key.replace('_', ' '):30s} {r[f'{key}_rclpy_us']:9.1f} {r[f'{key}_cdr_us']:8.1f}"
              f" {r[f'{key}_rclpy_over_cdr']:6.1f}")
    write_json(args.json, r)


if __name__ == "__main__":
    main()
