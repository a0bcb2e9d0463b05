"""The twin's fault injection: the ``fault`` parameter, its syntax, and the MOCAP faults it plays.

The MOCAP faults are checked on the poses :class:`MocapFaults` lets out (pure), then through
the twin node: set over its parameter service as ``ros2 param set /twin fault …`` does, seen
in the poses it publishes and in its diagnostics.
"""

from __future__ import annotations

import contextlib
import socket

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.nodes.common import stamp_to_s
from aerial_manip_ros.nodes.twin_node import (
    MOCAP_FAULTS,
    FaultRequest,
    MocapFaults,
    TwinNode,
    parse_fault,
)

RATE_HZ = 120.0
P = np.array([0.1, -0.2, 1.0])
Q = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])


# -- the syntax ------------------------------------------------------------------------------


@pytest.mark.parametrize(("value", "request_"), [
    ("mocap.dropout:1.0", FaultRequest("mocap", "dropout", "1.0")),
    (" mocap.nan_quaternion ", FaultRequest("mocap", "nan_quaternion", None)),
    ("px4.rc_mode:POSCTL", FaultRequest("px4", "rc_mode", "POSCTL")),
    ("bus.crc:all:0.05", FaultRequest("bus", "crc", "all:0.05")),
])
def test_parse_fault_splits_target_name_and_argument(value, request_):
    assert parse_fault(value) == request_
    assert str(request_) == value.strip()


@pytest.mark.parametrize(("value", "says"), [
    ("", "is not <target>.<name>"),
    ("dropout:1.0", "is not <target>.<name>"),
    ("camera.dropout:1", "target one of mocap, px4, bus"),
    ("mocap.", "is not <target>.<name>"),
    ("mocap.dropout:", "nothing after the ':'"),
])
def test_parse_fault_refuses_what_is_not_the_syntax_naming_the_value(value, says):
    with pytest.raises(ValueError, match=says) as err:
        parse_fault(value)
    assert repr(value) in str(err.value)


# -- the MOCAP faults, pure ------------------------------------------------------------------


def _play(faults: MocapFaults, t0: float, t1: float, rng=None):
    """Captures at 120 Hz from t0 to t1 (s) through ``faults``: [(capture t, what was sent)],
    the pose moving 1 mm per frame (with noise when ``rng``)."""
    out = []
    for k in range(round((t1 - t0) * RATE_HZ)):
        t = t0 + k / RATE_HZ
        p = P + np.array([0.0, 0.0, 0.001 * k])
        if rng is not None:
            p = p + rng.normal(0.0, 0.001, 3)
        out.append((t, faults.apply(t, p, Q.copy())))
    return out


def test_no_fault_lets_every_pose_through_unchanged():
    for t, sent in _play(MocapFaults(), 10.0, 11.0):
        stamp, p, q = sent
        assert stamp == t and q.tolist() == Q.tolist()


def test_dropout_sends_nothing_for_its_duration_from_the_injection():
    faults = MocapFaults()
    assert faults.inject("dropout", "0.5", 10.0) == "no pose for 0.5 s"
    played = _play(faults, 10.0, 11.0)
    dropped = [t for t, sent in played if sent is None]
    assert dropped == [t for t, _ in played if t < 10.5]
    assert faults.active(10.2) == ["dropout (0.3 s left)"] and faults.active(10.6) == []


def test_jump_and_nan_quaternion_change_only_the_next_pose():
    faults = MocapFaults()
    faults.inject("jump", "1.0", 10.0)
    faults.inject("nan_quaternion", None, 10.0)
    assert faults.active(10.0) == ["jump of 1 m pending", "NaN quaternion pending"]
    (_, first), (_, second) = _play(faults, 10.0, 10.0 + 2.0 / RATE_HZ)
    np.testing.assert_allclose(first[1] - P, [1.0, 0.0, 0.0], atol=1e-12)
    assert np.isnan(first[2]).all()
    np.testing.assert_allclose(second[1] - P, [0.0, 0.0, 0.001], atol=1e-12)
    assert np.isfinite(second[2]).all() and faults.active(10.1) == []


def test_freeze_repeats_the_next_pose_bit_for_bit_with_new_stamps():
    faults = MocapFaults()
    faults.inject("freeze", "0.25", 10.0)
    played = _play(faults, 10.0, 10.5, np.random.default_rng(1))
    frozen = [(t, sent) for t, sent in played if t < 10.25]
    p0, q0 = frozen[0][1][1], frozen[0][1][2]
    for t, (stamp, p, q) in frozen:
        assert stamp == t and p.tobytes() == p0.tobytes() and q.tobytes() == q0.tobytes()
    after = [sent[1] for t, sent in played if t >= 10.25]
    assert all(p.tobytes() != p0.tobytes() for p in after)


def test_backwards_steps_the_stamps_back_until_clear():
    faults = MocapFaults()
    faults.inject("backwards", "2", 10.0)
    faults.inject("backwards", "0.5", 10.0)  # a second step adds up
    assert all(stamp == pytest.approx(t - 2.5) for t, (stamp, _, _) in
               _play(faults, 10.0, 10.5))
    assert faults.active(10.5) == ["stamps 2.5 s back"]
    assert faults.inject("clear", None, 10.5) == "every MOCAP fault ended"
    assert all(stamp == t for t, (stamp, _, _) in _play(faults, 10.5, 10.7))


def test_half_rate_drops_every_other_pose_for_its_duration():
    faults = MocapFaults()
    faults.inject("half_rate", "0.5", 10.0)
    played = _play(faults, 10.0, 11.0)
    sent_during = [t for t, sent in played if t < 10.5 and sent is not None]
    assert np.diff(sent_during) == pytest.approx(2.0 / RATE_HZ)
    assert all(sent is not None for t, sent in played if t >= 10.5)


def test_offset_displaces_every_pose_until_clear():
    faults = MocapFaults()
    faults.inject("offset", "-1.5", 10.0)
    for k, (_, (_, p, _)) in enumerate(_play(faults, 10.0, 10.2)):
        np.testing.assert_allclose(p, P + [-1.5, 0.0, 0.001 * k], atol=1e-12)
    faults.inject("clear", None, 10.2)
    (_, (_, p, _)), = _play(faults, 10.2, 10.2 + 1.0 / RATE_HZ)
    np.testing.assert_allclose(p, P, atol=1e-12)


@pytest.mark.parametrize(("name", "arg", "says"), [
    ("teleport", None, "unknown MOCAP fault 'teleport': one of dropout"),
    ("dropout", None, "mocap.dropout needs a duration in s > 0"),
    ("dropout", "-1", "mocap.dropout needs a duration in s > 0"),
    ("freeze", "nan", "mocap.freeze needs a duration"),
    ("half_rate", "fast", "mocap.half_rate needs a duration"),
    ("jump", "0", "mocap.jump needs a distance in m ≠ 0"),
    ("offset", "inf", "mocap.offset needs a distance"),
    ("nan_quaternion", "1", "mocap.nan_quaternion takes no argument"),
    ("clear", "all", "mocap.clear takes no argument"),
])
def test_a_bad_mocap_fault_is_refused_naming_it_and_changes_nothing(name, arg, says):
    faults = MocapFaults()
    with pytest.raises(ValueError, match=says):
        faults.inject(name, arg, 10.0)
    assert faults.active(10.0) == []
    assert all(sent is not None and sent[0] == t for t, sent in _play(faults, 10.0, 10.1))


def test_every_mocap_fault_is_described():
    assert set(MOCAP_FAULTS) == {"dropout", "jump", "nan_quaternion", "freeze", "backwards",
                                 "half_rate", "offset", "clear"}


# -- through the twin node -------------------------------------------------------------------

DEEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.BEST_EFFORT)


@contextlib.contextmanager
def twin_node(ros, tmp_path, **params):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground_station:
        ground_station.bind(("127.0.0.1", 0))  # where the emulated PX4 sends
        port = ground_station.getsockname()[1]
        ros({"physics_hz": 500.0, "dxl_port_link": str(tmp_path / "dev" / "ttyDXL"),
             "px4": {"url": f"udpout:127.0.0.1:{port}"}, "dxl": {"physics_loop_hz": 500.0},
             **params}, "twin")
        node = TwinNode()
        try:
            yield node
        finally:
            node.close()
            node.destroy_node()


def _set_fault(spin, nodes, client, value):
    """Set ``fault`` over the parameter service, as ``ros2 param set /twin fault`` does."""
    assert spin(nodes, client.service_is_ready, 5.0), "no /twin/set_parameters"
    msg = ParameterMsg(name="fault", value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                          string_value=value))
    future = client.call_async(SetParameters.Request(parameters=[msg]))
    assert spin(nodes, future.done, 5.0), "no answer from /twin/set_parameters"
    return future.result().results[0]


def _status(arrays, name: str):
    found = [s for a in arrays for s in a.status if s.name.endswith(f": {name}")]
    return found[-1] if found else None


@pytest.mark.ros
@pytest.mark.twin
@pytest.mark.flaky(reruns=2)
def test_the_fault_parameter_injects_mocap_faults_and_refuses_bad_values(ros, spin, tmp_path):
    with twin_node(ros, tmp_path) as node:
        probe = Node("probe")
        try:
            poses: list = []
            probe.create_subscription(PoseStamped, "mocap/pose", poses.append, DEEP_QOS)
            diags: list = []
            probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
            client = probe.create_client(SetParameters, "/twin/set_parameters")
            nodes = [node, probe]
            assert spin(nodes, lambda: len(poses) > 30, 5.0)

            result = _set_fault(spin, nodes, client, "mocap.dropout:1.0")
            assert result.successful, result.reason
            assert node.get_parameter("fault").value == "mocap.dropout:1.0"
            t_in = node._last_injection[1]  # the twin's clock when it took it
            assert spin(nodes, lambda: "faults: dropout" in getattr(
                _status(diags, "mocap"), "message", ""), 3.0)
            assert _status(diags, "mocap").level == b"\x01"  # WARN while a fault is on
            assert spin(nodes, lambda: any(stamp_to_s(m.header.stamp) > t_in + 1.1
                                           for m in poses), 5.0)
            assert not [m for m in poses if t_in < stamp_to_s(m.header.stamp) < t_in + 1.0]

            for bad, says in (("mocap.dropout:-1", "mocap.dropout needs a duration"),
                              ("mocap", "is not <target>.<name>"),
                              ("arm.stow", "target one of mocap, px4, bus")):
                result = _set_fault(spin, nodes, client, bad)
                assert not result.successful and result.reason.startswith("fault: ")
                assert says in result.reason, result.reason
            assert node.get_parameter("fault").value == "mocap.dropout:1.0"  # the last one

            assert _set_fault(spin, nodes, client, "mocap.freeze:0.3").successful
            t_in = node._last_injection[1]
            assert spin(nodes, lambda: any(stamp_to_s(m.header.stamp) > t_in + 0.4
                                           for m in poses), 5.0)
            frozen = [m.pose for m in poses if t_in < stamp_to_s(m.header.stamp) < t_in + 0.29]
            assert len(frozen) > 20 and all(f == frozen[0] for f in frozen)  # bit for bit
            after = [m.pose for m in poses if stamp_to_s(m.header.stamp) > t_in + 0.31]
            assert after and all(f != frozen[0] for f in after)

            def faults_status():
                s = _status(diags, "faults")
                return None if s is None else (s.message, {v.key: v.value for v in s.values})

            assert spin(nodes, lambda: (faults_status() or ("", {}))[1].get("injections")
                        == "2", 3.0)
            assert faults_status()[0].startswith("last: mocap.freeze:0.3 (")
        finally:
            probe.destroy_node()


@pytest.mark.ros
@pytest.mark.twin
@pytest.mark.flaky(reruns=2)
def test_px4_and_bus_faults_go_to_their_emulators_inject(ros, tmp_path, monkeypatch):
    with twin_node(ros, tmp_path) as node:
        calls = []

        def recorder(name, arg):
            calls.append((name, arg))
            if name == "refuse":
                raise KeyError("no such thing")
            return f"{name} done"

        for target, emulator in (("px4", node.px4), ("bus", node.dxl)):
            monkeypatch.setattr(emulator, "inject", recorder, raising=False)
            done = node.set_parameters([Parameter("fault", value=f"{target}.rc_mode:POSCTL")])
            assert done[0].successful, done[0].reason
            refused = node.set_parameters([Parameter("fault", value=f"{target}.refuse")])[0]
            assert not refused.successful
            assert refused.reason == f"fault: {target}.refuse: 'no such thing'"
            assert node.get_parameter("fault").value == f"{target}.rc_mode:POSCTL"
        assert calls == [("rc_mode", "POSCTL"), ("refuse", None)] * 2
        assert node._injections == 2


@pytest.mark.ros
@pytest.mark.twin
def test_an_emulator_without_inject_refuses_its_target(ros, tmp_path, monkeypatch):
    with twin_node(ros, tmp_path) as node:
        monkeypatch.delattr(type(node.px4), "inject", raising=False)
        result = node.set_parameters([Parameter("fault", value="px4.heartbeat_loss:2")])[0]
        assert not result.successful
        assert result.reason == ("fault: px4.heartbeat_loss:2: the PX4 emulator has no "
                                 "inject() in this build")


@pytest.mark.ros
def test_a_fault_at_start_up_is_refused_naming_the_parameter(ros, tmp_path):
    with pytest.raises(ConfigError) as err, twin_node(ros, tmp_path, fault="mocap.dropout:1"):
        pass
    assert err.value.key == "fault" and "running twin" in err.value.reason
