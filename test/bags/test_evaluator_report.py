"""The offline evaluator (and the report command) on synthetic bags of the graph.

The bags are made here: a scripted vehicle and arm motion is "measured" (MOCAP poses with
noise, joint states), and the core's filter, NSB generator and position loop are run on it as
the nodes run them (the mocap node on each pose it gets, the reference node at 100 Hz and the
UAV controller at 200 Hz, each on the newest input it has received, publishing every 4th
setpoint and every 20th estimate), with the delivery delays of a local graph and a few messages
lost on the way (poses the mocap node misses, odometry and joint states the recorder misses).
The messages are rclpy messages built with the nodes' own converters, serialized with
``serialize_message`` and written with ``BagWriter`` in receive order. The evaluator must
reproduce the recorded commands within its default tolerances; a doubled controller gain (an
extra parameter file) must fail it.
"""

from __future__ import annotations

import bisect
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import Point, PointStamped, PoseStamped, QuaternionStamped, WrenchStamped
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension

from aerial_manip_ros.bags import evaluator, stage_uav
from aerial_manip_ros.bags.bagio import BagError, BagWriter, bag_topics, typestore
from aerial_manip_ros.core.mocap_filter import MocapFilter
from aerial_manip_ros.core.nsb import NsbGenerator
from aerial_manip_ros.core.rig import RigModel
from aerial_manip_ros.core.rotations import R_to_euler_zxy, R_to_quat, euler_zxy_to_R, quat_to_R
from aerial_manip_ros.core.trajectory import MissionTrajectory
from aerial_manip_ros.core.uav_control import UavPositionController
from aerial_manip_ros.nodes.common import s_to_stamp, stamp_to_s
from aerial_manip_ros.nodes.msgs import (
    JointReference,
    OdometrySample,
    PointReference,
    from_odometry,
    joint_reference_msg,
    joint_state_msg,
    odometry_msg,
    point_reference_msg,
    quat_msg,
)
from aerial_manip_ros.nodes.uav_controller_node import ESTIMATE_LABELS

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
TWIN_YAML = REPO / "config" / "twin.yaml"
T0_S = 1_700_000_000.0
IDLE_S = 0.8  # before the mission start
FLIGHT_S = 6.6  # past the take-off (6 s), so the report has samples after it
MS = 1e-3


# -- a synthetic flight of the graph ---------------------------------------------------------


def _motion(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(p_W_B, q_W_B, η, η̇) of the scripted flight at ROS time ``t``."""
    s = max(0.0, t - (T0_S + IDLE_S))
    p = np.array([0.03 * s, -0.01 * s, 0.05 + 0.06 * s * s / (1.0 + 0.3 * s)])
    R = euler_zxy_to_R(0.01 * math.sin(2.0 * s), 0.008 * math.cos(1.3 * s),
                       0.02 * math.sin(0.5 * s))
    eta = np.array([0.05 * math.sin(0.7 * s), 0.5 + 0.1 * math.sin(s), 1.0 - 0.1 * math.sin(s)])
    eta_dot = np.array([0.035 * math.cos(0.7 * s), 0.1 * math.cos(s), -0.1 * math.cos(s)])
    return p, R_to_quat(R), eta, eta_dot


def _cdr(msg, msgtype: str) -> bytes:
    """``serialize_message(msg)`` without the trailing alignment padding (not even zeroed)
    that it adds to some types (JointTrajectory: 172 bytes where a DDS sample has 168) and
    that rosbags' strict reader rejects ("CDR message size mismatch")."""
    data = serialize_message(msg)
    store = typestore()
    for cut in (0, 4):
        try:
            store.deserialize_cdr(data[:len(data) - cut], msgtype)
            return data[:len(data) - cut]
        except Exception:
            if cut:
                raise
    raise AssertionError("unreachable")


class _Bag:
    """Messages to write, by receive time."""

    def __init__(self, namespace: str) -> None:
        self.prefix = f"/{namespace.strip('/')}/" if namespace.strip("/") else "/"
        self.items: list[tuple[int, int, str, str, bytes]] = []

    def add(self, recv_s: float, topic: str, msg) -> None:
        msgtype = type(msg).__module__.split(".")[0] + "/msg/" + type(msg).__name__
        self.items.append((int(round(recv_s * 1e9)), len(self.items), self.prefix + topic,
                           msgtype, _cdr(msg, msgtype)))

    def write(self, path: Path) -> Path:
        with BagWriter(path) as writer:
            for recv_ns, _, topic, msgtype, data in sorted(self.items):
                writer.add_topic(topic, msgtype)
                writer.write(topic, recv_ns, data)
        return path


def make_flight_bag(path: Path, cfgs: evaluator.GraphConfigs, namespace: str = "",
                    truth: bool = False, flight_s: float = FLIGHT_S,
                    extra: tuple[tuple[float, str, Any], ...] = ()) -> Path:
    """A bag of the graph flying the scripted motion (see the module docstring), with the
    ``extra`` messages (receive time after the start s, topic, message) in it too."""
    rng = np.random.default_rng(7)
    bag = _Bag(namespace)
    start = T0_S + IDLE_S
    end = start + flight_s
    names = cfgs.joint_names
    # the mocap node: every pose it gets, filtered; it misses every 37th
    filt = MocapFilter(cfgs.mocap.filter)
    odom_have: list[tuple[float, OdometrySample]] = []  # (when the nodes have it, sample)
    for i in range(int((end - T0_S) * 120.0)):
        t = T0_S + i / 120.0
        p, q, _, _ = _motion(t)
        p_meas = p + rng.normal(0.0, 1e-4, 3)
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = s_to_stamp(t), "world"
        pose.pose.position = Point(x=float(p_meas[0]), y=float(p_meas[1]), z=float(p_meas[2]))
        pose.pose.orientation = quat_msg(q)
        bag.add(t + 2.2 * MS, "mocap/pose", pose)
        if i % 37 == 36:
            continue
        stamp = stamp_to_s(pose.header.stamp)
        if not filt.update(stamp, p_meas, q).accepted:
            continue
        est = filt.estimate()
        _, _, twist_cov = est.twist_in_body()
        msg = odometry_msg(OdometrySample(est.stamp_s, est.p_W_B, est.quat_W_B_wxyz,
                                          est.v_W_B, est.omega_B, est.pose_covariance,
                                          twist_cov))
        odom_have.append((t + 3.0 * MS, from_odometry(msg)))
        if i % 97 != 50:  # the recorder misses a few
            bag.add(t + 3.3 * MS, "odom", msg)
        if truth:
            truth_msg = odometry_msg(OdometrySample(t, p, q, np.zeros(3), np.zeros(3),
                                                    np.zeros((6, 6)), np.zeros((6, 6))))
            bag.add(t + 0.3 * MS, "twin/odom_truth", truth_msg)
    # the arm controller: joint states at 100 Hz
    joints_have: list[tuple[float, tuple]] = []
    for j in range(int((end - T0_S) * 100.0)):
        t = T0_S + 1.3 * MS + j / 100.0
        _, _, eta, eta_dot = _motion(t)
        msg = joint_state_msg(t, names, eta, eta_dot, 0.01 * eta)
        joints_have.append((t + 1.0 * MS, (stamp_to_s(msg.header.stamp), eta, eta_dot)))
        if j % 89 != 44:
            bag.add(t + 1.2 * MS, "joint_states", msg)
    # the mission start (the UAV controller stamps it; latched)
    header = Header(stamp=s_to_stamp(start), frame_id="world")
    bag.add(start + 1.0 * MS, "mission/start", header)
    start_s = stamp_to_s(header.stamp)

    def newest(have, t):
        i = bisect.bisect_right(have, t, key=lambda item: item[0]) - 1
        return have[i][1] if i >= 0 else None

    # the reference node at 100 Hz
    rc = cfgs.reference
    rig = RigModel(rc.rig)
    nsb = NsbGenerator(rc.nsb, rig)
    hold = mission = None
    refs_have: list[tuple[float, PointReference]] = []
    count = 0
    for k in range(int((end - T0_S) * rc.rate_hz)):
        now = T0_S + 4.1 * MS + k / rc.rate_hz
        odom, joints = newest(odom_have, now), newest(joints_have, now)
        if odom is None or joints is None:
            continue
        euler = R_to_euler_zxy(quat_to_R(odom.quat_W_B_wxyz))
        q = np.concatenate([odom.p_W_B, euler, joints[1]])
        if hold is None:
            hold = rig.fk(q)
            nsb.reset(q)
        if mission is None and now >= start + 1.0 * MS:
            mission = MissionTrajectory(cfgs.mission, hold)
        p_ed, v_ed = (mission.sample(now - start_s)[:2] if mission is not None
                      else (hold, np.zeros(3)))
        ref = nsb.step(1.0 / rc.rate_hz, q, p_ed, v_ed)
        uav_ref = PointReference(now, ref.p_W_Bd, ref.v_W_Bd, ref.a_W_Bd, ref.psi_d,
                                 ref.psi_dot_d, ref.psi_ddot_d)
        uav_msg = point_reference_msg(uav_ref, "base_link")
        bag.add(now + 0.7 * MS, "reference/uav", uav_msg)
        bag.add(now + 0.8 * MS, "reference/arm", joint_reference_msg(JointReference(
            now, names, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d)))
        refs_have.append((now + 0.5 * MS, PointReference(
            stamp_to_s(uav_msg.header.stamp), ref.p_W_Bd.copy(), ref.v_W_Bd.copy(),
            ref.a_W_Bd.copy(), ref.psi_d, ref.psi_dot_d, ref.psi_ddot_d)))
        count += 1
        if count % 2 == 0:
            ee = PointStamped()
            ee.header.stamp, ee.header.frame_id = s_to_stamp(now), "world"
            ee.point = Point(x=float(p_ed[0]), y=float(p_ed[1]), z=float(p_ed[2]))
            bag.add(now + 0.9 * MS, "reference/ee_desired", ee)
        if truth and count % 2 == 0:
            p, q_true, eta, _ = _motion(now)
            e = PointStamped()
            e.header.stamp = s_to_stamp(now)
            p_e = rig.fk(np.concatenate([p, R_to_euler_zxy(quat_to_R(q_true)), eta]))
            e.point = Point(x=float(p_e[0]), y=float(p_e[1]), z=float(p_e[2]))
            bag.add(now + 0.3 * MS, "twin/ee_truth", e)
    # the UAV controller at 200 Hz: idle, then flying from the start until the landing
    uc = cfgs.uav
    ctl = UavPositionController(uc.controller, uc.gravity_m_s2)
    dt = 1.0 / uc.rate_hz
    every = uc.log_every_n_ticks
    for n in range(1, int((end - T0_S) * uc.rate_hz)):
        now = T0_S + 2.3 * MS + n * dt
        odom = newest(odom_have, now)
        if odom is None:
            continue
        euler = R_to_euler_zxy(quat_to_R(odom.quat_W_B_wxyz))
        if now < start:
            quat, thrust = R_to_quat(euler_zxy_to_R(0.0, 0.0, euler[2])), 0.0
        else:
            ref = newest(refs_have, now)
            age = max(0.0, now - odom.stamp_s)
            cmd = ctl.step(dt, odom.p_W_B + odom.v_W_B * age, odom.v_W_B, euler, ref.p_W,
                           ref.v_W, ref.a_W, ref.psi)
            quat = R_to_quat(euler_zxy_to_R(cmd.roll_d, cmd.pitch_d, cmd.yaw_d))
            thrust = cmd.thrust_N
        if n % every:
            continue
        att = QuaternionStamped()
        att.header.stamp, att.header.frame_id = s_to_stamp(now), "world"
        att.quaternion = quat_msg(quat)
        bag.add(now + 0.4 * MS, "setpoint/attitude", att)
        wrench = WrenchStamped()
        wrench.header.stamp, wrench.header.frame_id = s_to_stamp(now), "base_link"
        wrench.wrench.force.z = float(thrust)
        bag.add(now + 0.5 * MS, "setpoint/thrust", wrench)
        if n % (5 * every) == 0:
            est = ctl.estimates()
            values = [float(est["m_hat_kg"]), *map(float, est["Fq_hat_N"])]
            msg = Float64MultiArray(data=values)
            msg.layout.dim = [MultiArrayDimension(label=",".join(ESTIMATE_LABELS),
                                                  size=len(values), stride=len(values))]
            bag.add(now + 0.6 * MS, "estimates", msg)
    for after_s, topic, msg in extra:
        bag.add(start + after_s, topic, msg)
    return bag.write(path)


@pytest.fixture(scope="module")
def cfgs() -> evaluator.GraphConfigs:
    return evaluator.load_configs([TWIN_YAML])


@pytest.fixture(scope="module")
def flight_bag(tmp_path_factory, cfgs) -> Path:
    return make_flight_bag(tmp_path_factory.mktemp("bags") / "flight", cfgs)


@pytest.fixture(scope="module")
def evaluation(flight_bag) -> evaluator.Evaluation:
    return evaluator.evaluate(flight_bag, [TWIN_YAML])


def _params(tmp_path: Path, node: str, values: dict) -> Path:
    import yaml

    path = tmp_path / f"{node}_override.yaml"
    path.write_text(yaml.safe_dump({f"/**/{node}": {"ros__parameters": values}}))
    return path


# -- the evaluator ---------------------------------------------------------------------------


def test_the_bag_of_an_unchanged_core_is_reproduced_within_the_default_tolerances(evaluation):
    assert evaluation.within() == [], evaluation.table()
    for name in evaluator.STAGES:
        stage = evaluation.stages[name]
        assert stage.compared > 0 and stage.coverage >= 0.95, (name, stage)
    # the brief's numbers: thrust in N, attitude in rad, the arm reference in rad
    assert evaluation.thrust.count > 300 and evaluation.thrust.rms < 0.01
    assert evaluation.attitude.p95 < 1e-6
    assert evaluation.arm_reference.max < 1e-5
    assert evaluation.error("uav.m_hat_kg").count > 50
    # the messages lost on the way were noticed, not fatal
    assert evaluation.stages["mocap"].counts["poses the node did not have"] > 0
    assert evaluation.mission_start_s == pytest.approx(T0_S + IDLE_S)


def test_the_evaluation_is_deterministic(flight_bag, evaluation):
    again = evaluator.evaluate(flight_bag, [TWIN_YAML])
    assert again.to_dict() == evaluation.to_dict()


def test_a_doubled_position_gain_fails_the_uav_stage_only(flight_bag, tmp_path):
    k1 = _params(tmp_path, "uav_controller", {"controller": {"k1": [2.0, 2.0, 2.0]}})
    result = evaluator.evaluate(flight_bag, [TWIN_YAML, k1])
    failures = result.within()
    assert failures and all(f.startswith("uav.") for f in failures), failures
    assert any(f.startswith("uav.attitude_rad") for f in failures)
    assert any(f.startswith("uav.thrust_N") for f in failures)
    assert result.thrust.rms > 10 * evaluator.DEFAULT_TOLERANCES["uav.thrust_N"].rms


def test_a_changed_nsb_gain_fails_the_reference_stage(flight_bag, tmp_path):
    lam = _params(tmp_path, "reference", {"nsb": {"lambda_task": [1.2, 1.2, 1.2]}})
    failures = evaluator.evaluate(flight_bag, [TWIN_YAML, lam],
                                  stages=("reference",)).within()
    assert any(f.startswith("reference.uav_velocity_m_s") for f in failures), failures


def test_a_changed_filter_fails_the_mocap_stage(flight_bag, tmp_path):
    noise = _params(tmp_path, "mocap", {"filter": {"accel_noise_m_s2_rtHz": 2.0}})
    failures = evaluator.evaluate(flight_bag, [TWIN_YAML, noise], stages=("mocap",)).within()
    assert any(f.startswith("mocap.position_m") for f in failures), failures


def test_a_namespaced_bag_is_evaluated_with_its_namespace(tmp_path, cfgs):
    bag = make_flight_bag(tmp_path / "ns", cfgs, namespace="rig1", flight_s=1.0)
    assert "/rig1/odom" in bag_topics(bag)
    result = evaluator.evaluate(bag, [TWIN_YAML], namespace="rig1", stages=("uav",))
    assert result.within() == [], result.table()
    with pytest.raises(BagError, match=r"no topic .*/odom.*another --namespace"):
        evaluator.evaluate(bag, [TWIN_YAML])


def test_a_bag_without_a_needed_topic_is_refused_naming_it(tmp_path, flight_bag):
    from aerial_manip_ros.bags.bagio import trim_bag

    topics = set(bag_topics(flight_bag)) - {"/joint_states"}
    trim_bag(flight_bag, tmp_path / "no_joints", topics)
    with pytest.raises(BagError, match="no topic /joint_states"):
        evaluator.evaluate(tmp_path / "no_joints", [TWIN_YAML])
    # a stage that does not need it still runs
    result = evaluator.evaluate(tmp_path / "no_joints", [TWIN_YAML], stages=("uav",))
    assert result.stages["uav"].compared > 0


def test_the_command_prints_the_table_and_exits_1_outside_the_tolerances(flight_bag, tmp_path,
                                                                          capsys):
    out = tmp_path / "evaluation.json"
    assert evaluator.main([str(flight_bag), "--config", str(TWIN_YAML), "--stages", "uav",
                           "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "[uav]" in text and "thrust_N" in text and "within tolerances" in text
    assert json.loads(out.read_text())["failures"] == []
    k1 = _params(tmp_path, "uav_controller", {"controller": {"k1": [2.0, 2.0, 2.0]}})
    assert evaluator.main([str(flight_bag), "--config", str(TWIN_YAML), "--config", str(k1),
                           "--stages", "uav"]) == 1
    assert "OUTSIDE TOLERANCES" in capsys.readouterr().out
    assert evaluator.main([str(tmp_path / "nothing")]) == 1
    err = capsys.readouterr().err
    assert "no such file or directory" in err and "Traceback" not in err


# -- the report command (aerial_manip_ros.bags.report) on a bag without the twin's truth -----


def test_the_report_of_a_rig_bag_uses_the_odometry_and_the_rig_model(tmp_path, flight_bag):
    from aerial_manip_ros.bags.report import report

    result = report(flight_bag, tmp_path, [TWIN_YAML], progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["measured_from"] == "odometry and the rig model"
    for key in ("ee_rmse_m", "ee_rmse_after_takeoff_m", "ee_rmse_axis_m", "uav_rmse_m",
                "min_obstacle_distance_m", "joints_within_limits_fraction"):
        assert key in metrics["metrics"], key
    assert metrics["flight_s"] == pytest.approx(FLIGHT_S, abs=0.1)
    assert metrics["rates_hz"]["odom"] == pytest.approx(120 * 35 / 36, rel=0.05)
    assert metrics["rates_hz"]["setpoint/thrust"] == pytest.approx(50.0, rel=0.05)
    table = (tmp_path / "report.md").read_text()
    assert "| EE RMSE after take-off |" in table and "odometry and the rig model" in table
    assert result["figures"]
    for path in result["figures"]:
        assert Path(path).stat().st_size > 10_000, path


def test_the_report_of_a_twin_bag_uses_the_truth(tmp_path, cfgs):
    from aerial_manip_ros.bags.report import report

    bag = make_flight_bag(tmp_path / "twin", cfgs, truth=True)
    report(bag, tmp_path / "out", [TWIN_YAML], figures=False, progress=False)
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["measured_from"] == "twin truth"
    assert not list((tmp_path / "out").glob("*.png"))


def test_the_report_skips_and_counts_the_messages_the_nodes_would_ignore(tmp_path, cfgs):
    """A joint state with a NaN angle and one naming other joints: the nodes drop such
    messages, so the report does too, counting them (it used to stop at the first)."""
    from aerial_manip_ros.bags.report import report

    t = T0_S + IDLE_S + 1.0
    nan = joint_state_msg(t, cfgs.joint_names, np.array([0.0, math.nan, 1.0]), np.zeros(3),
                          np.zeros(3))
    wrong = joint_state_msg(t, ("a", "b", "c"), np.zeros(3), np.zeros(3), np.zeros(3))
    bag = make_flight_bag(tmp_path / "bad", cfgs, truth=True,
                          extra=((1.0, "joint_states", nan), (2.0, "joint_states", wrong)))
    report(bag, tmp_path / "out", [TWIN_YAML], figures=False, progress=False)
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["ignored_messages"] == {"joint_states": 2}
    assert math.isfinite(metrics["metrics"]["ee_rmse_m"])


def test_estimates_received_late_are_paired_with_the_tick_they_follow():
    # setpoints every 20 ms, estimates on every 5th from the 3rd; the recorder's backlog
    # delays some estimates by up to 90 ms (past the next setpoints' receipt)
    points = [stage_uav.Setpoint(i * 20_000_000, i * 0.02, i * 20_000_000 + 500_000,
                                 np.array([1.0, 0.0, 0.0, 0.0]), 30.0) for i in range(60)]
    est = evaluator.Stream("estimates")
    for k, i in enumerate(range(2, 60, 5)):
        lag = 90_000_000 if k % 3 == 1 else 600_000
        est.recv_ns.append(points[i].stamp_ns + lag)
        est.stamp_ns.append(points[i].stamp_ns + lag)
        est.values.append({"m_hat_kg": 3.0 + 0.01 * i, "Fq_hat_x_N": 0.0, "Fq_hat_y_N": 0.0,
                           "Fq_hat_z_N": 0.0})
    est.sort()
    paired = evaluator.pair_estimates(points, est)
    assert sorted(paired) == list(range(2, 60, 5))
    assert all(paired[i][0] == pytest.approx(3.0 + 0.01 * i) for i in paired)
