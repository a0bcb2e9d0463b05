"""One tick per loop: the UAV controller node and the offline evaluator compute their setpoints
with the same function of the core (:func:`aerial_manip_ros.core.loops.uav_tick`), so a change
to the node cannot silently diverge from its replay. The node is driven in-process, tick by tick,
with a stand-in for its PX4 link and a fixed clock; each setpoint it hands the link must be the
core tick's, bit for bit, on a controller fed the same inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rclpy

from aerial_manip_ros.bags import stage_uav
from aerial_manip_ros.core import loops
from aerial_manip_ros.core.uav_control import UavPositionController
from aerial_manip_ros.nodes import uav_controller_node
from aerial_manip_ros.nodes.msgs import OdometrySample, PointReference
from aerial_manip_ros.nodes.uav_controller_node import FlightState, UavControllerNode

pytestmark = pytest.mark.ros

Z66 = np.zeros((6, 6))


class _Link:
    """The node's PX4 link, as far as a tick uses it: PX4 armed in OFFBOARD, every setpoint
    kept."""

    def __init__(self) -> None:
        self.setpoints: list[tuple[np.ndarray, float]] = []

    def flight_mode(self) -> tuple[bool, str, bool]:
        return True, "OFFBOARD", True

    def set_attitude_setpoint(self, q: np.ndarray, thrust_N: float,
                              sample_time_s: float | None = None) -> bool:
        self.setpoints.append((np.array(q), float(thrust_N)))
        return True


@pytest.fixture
def node():
    rclpy.init(args=[])
    node = UavControllerNode()
    try:
        yield node
    finally:
        node.link = None  # the stand-in: nothing to close
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()


def _inputs(k: int, t_s: float) -> tuple[OdometrySample, PointReference]:
    rng = np.random.default_rng(k)
    yaw = 0.3 + 0.01 * k
    q = np.array([math.cos(yaw / 2), 0.02, -0.01, math.sin(yaw / 2)])
    odom = OdometrySample(t_s - 0.004, np.array([0.1, -0.2, 1.0]) + 0.01 * rng.normal(size=3),
                          q / np.linalg.norm(q), 0.1 * rng.normal(size=3),
                          0.1 * rng.normal(size=3), Z66, Z66)
    ref = PointReference(t_s - (0.5 if k % 7 == 6 else 0.003),  # every 7th: stale
                         np.array([0.0, 0.0, 1.1]) + 0.01 * rng.normal(size=3),
                         0.1 * rng.normal(size=3), 0.2 * rng.normal(size=3), yaw + 0.05)
    return odom, ref


def test_the_node_sends_what_the_core_tick_computes_bit_for_bit(node, monkeypatch):
    link = _Link()
    clock = [100.0]
    monkeypatch.setattr(uav_controller_node, "ros_now_s", lambda _node: clock[0])
    monkeypatch.setattr(uav_controller_node, "ros_to_monotonic_s", lambda _node, t: t)
    node.link = link
    cfg = node.params.config
    core = UavPositionController(cfg.controller, cfg.gravity_m_s2)  # the evaluator's side
    dt = 1.0 / cfg.rate_hz
    expected = []
    for k in range(30):
        clock[0] = 100.0 + k * dt
        odom, ref = _inputs(k, clock[0])
        node._odom, node._ref = odom, ref
        if k < 3:  # armed, before the mission: the idle setpoint
            node.state = FlightState.ARMED
            expected.append((loops.idle_setpoint(loops.euler_of(odom)), 0.0))
        else:
            node.state = FlightState.FLYING
            tick = loops.uav_tick(core, dt, clock[0], odom, ref, cfg.reference_timeout_s)
            expected.append((tick.quat_W_Bd_wxyz, tick.command.thrust_N))
        node._tick()
    assert len(link.setpoints) == len(expected)
    for k, ((q, f), (q_e, f_e)) in enumerate(zip(link.setpoints, expected, strict=True)):
        np.testing.assert_array_equal(q, q_e, err_msg=f"tick {k}")
        assert f == f_e, f"tick {k}"
    np.testing.assert_array_equal(node.controller.Fq_hat, core.Fq_hat)
    assert node.controller.m_hat == core.m_hat


def test_the_node_and_the_evaluator_call_the_same_tick():
    assert uav_controller_node.uav_tick is loops.uav_tick
    assert uav_controller_node.idle_setpoint is loops.idle_setpoint
    assert stage_uav.uav_tick is loops.uav_tick
    assert stage_uav.idle_setpoint is loops.idle_setpoint
