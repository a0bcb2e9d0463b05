"""The mocap node on MOCAP faults: what it publishes and what its diagnostics say.

The node runs on a simulated clock (``use_sim_time``, /clock published here, as a simulator
does), so that "now" is exactly what the test says: the poses go in at a known time as the bytes
its subscription hands it (its raw subscription's callback, called here: what arrived when is
exact), its diagnostics are read at a known time, and the odometry it publishes is counted by its
own rate meter. Nothing here depends on how fast the host runs the test. The same faults
through DDS, from a moving body with the twin's noise, in real time, are the fault campaign's
(aerial_manip_ros/faults/mocap.py, run by test/faults).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.mocap_filter import (
    INIT_GAP,
    INIT_TIME_BASE,
    INIT_UNFROZEN,
    REASON_BACKWARDS,
    REASON_FROZEN,
    REASON_NON_FINITE,
)
from aerial_manip_ros.nodes.common import ERROR, OK, WARN, ros_now_s, s_to_stamp
from aerial_manip_ros.nodes.mocap_node import MocapNode, StampRate
from aerial_manip_ros.nodes.msgs import quat_msg

RATE_HZ = 120.0
LEVEL = np.array([1.0, 0.0, 0.0, 1e-3]) / math.sqrt(1.0 + 1e-6)
MOCAP_ENU = {"filter": {"transform": {"frame": "enu"}}}


def _raw(stamp_s: float, p, q=LEVEL) -> bytes:
    msg = PoseStamped()
    msg.header.stamp = s_to_stamp(stamp_s)
    msg.header.frame_id = "world"
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, p)
    msg.pose.orientation = quat_msg(np.asarray(q, dtype=float))
    return serialize_message(msg)


class Stream:
    """Poses of a body at 0.5 m/s along x with 1 mm of noise, fed to ``node`` on a clock of
    the test's (``now_s``); ``odometry`` counts what the node published."""

    T0_S = 1000.0

    def __init__(self, node: MocapNode, probe: Node, spin, seed: int = 0) -> None:
        self.node, self._probe, self._spin = node, probe, spin
        self.rng = np.random.default_rng(seed)
        self._clock = probe.create_publisher(Clock, "/clock", 10)
        assert spin([node, probe], lambda: self._clock.get_subscription_count() > 0, 5.0)
        self.now_s = -math.inf
        self.wait(self.T0_S)

    def wait(self, dt_s: float) -> None:
        """Advance the node's clock by ``dt_s`` (s)."""
        t = self.T0_S if math.isinf(self.now_s) else self.now_s + dt_s
        self._clock.publish(Clock(clock=s_to_stamp(t)))
        assert self._spin([self.node, self._probe],
                          lambda: abs(ros_now_s(self.node) - t) < 1e-6, 5.0), "no /clock"
        self.now_s = t

    @property
    def odometry(self) -> int:
        return self.node._rate.count

    def pose(self, t_s: float) -> np.ndarray:
        return np.array([0.5 * t_s, 0.0, 1.0]) + 0.001 * self.rng.normal(size=3)

    def feed(self, n: int, rate_hz: float = RATE_HZ, *, behind_s: float = 0.0,
             pose=None, quat=LEVEL) -> None:
        """``n`` poses captured ``1/rate_hz`` apart from now on, each stamped ``behind_s``
        before its capture; the clock is advanced to the last capture, when they all arrive.
        ``pose(t)`` instead of the moving body's position, ``quat`` its orientation (w, x, y,
        z)."""
        t0 = self.now_s
        self.wait(n / rate_hz)
        for k in range(1, n + 1):
            t = t0 + k / rate_hz
            p = self.pose(t) if pose is None else pose(t)
            self.node._on_pose(_raw(t - behind_s, p, quat))

    def odometry_status(self):
        (s,) = [s for s in self.node._diagnostics() if s.name == "odometry"]
        return s.level[0], s.message, {kv.key: kv.value for kv in s.values}


@pytest.fixture
def mocap(ros, spin):
    """``mocap(params)``: a MocapNode with config ``params`` (MOCAP_ENU by default) on the
    test's clock."""
    nodes = []

    def make(params: dict | None = None) -> Stream:
        ros({**(params if params is not None else MOCAP_ENU), "use_sim_time": True}, "mocap")
        nodes.extend([MocapNode(), Node("probe")])
        return Stream(nodes[-2], nodes[-1], spin)

    yield make
    for node in nodes:
        node.destroy_node()


pytestmark = pytest.mark.ros


# -- the frame rate from the stamps ------------------------------------------------------------


def test_stamp_rate_is_one_over_the_median_interval():
    rate = StampRate()
    assert rate.rate_hz() == 0.0  # nothing yet
    for _ in range(40):
        rate.add(1.0 / 120.0)
    rate.add(2.0 / 120.0)  # a lost frame
    rate.add(0.0001)  # a burst after a stall
    assert rate.rate_hz() == pytest.approx(120.0)
    for _ in range(30):
        rate.add(1.0 / 60.0)
    assert rate.rate_hz() == pytest.approx(60.0)


# -- dropout ---------------------------------------------------------------------------------


def test_a_dropout_stops_the_odometry_reports_stale_and_resumes(mocap):
    s = mocap()
    s.feed(60)
    assert s.odometry == 60
    assert s.odometry_status()[:2] == (OK, "streaming")
    s.wait(0.09)
    assert s.odometry_status()[:2] == (OK, "streaming")  # within stale_after_s (0.1 s)
    s.wait(0.11)  # nothing comes: nothing goes out, never a prediction
    assert s.odometry_status()[:2] == (ERROR, "stale: no MOCAP pose for 0.20 s")
    assert float(s.odometry_status()[2]["no_pose_for_s"]) == pytest.approx(0.2)
    assert s.odometry == 60
    s.feed(20)  # back after a 0.2 s gap: under max_dt_s, predicted across
    assert s.odometry == 80 and s.node.filter.initializations == 1
    assert s.odometry_status()[:2] == (OK, "streaming")
    s.wait(1.0)  # longer than max_dt_s: re-initialized at rest
    s.feed(1)
    assert s.node.filter.initialized_by[INIT_GAP] == 1
    np.testing.assert_array_equal(s.node.filter.estimate().v_W_B, 0.0)


# -- frozen ----------------------------------------------------------------------------------


def test_a_frozen_stream_gives_no_odometry_and_an_error_until_the_pose_changes(mocap):
    s = mocap()
    frozen_after = s.node.params.config.filter.frozen_after_s
    s.feed(30)
    frozen: dict[str, np.ndarray] = {}  # the pose of the first capture, repeated
    rate, n = 110.0, 44  # 0.39 s of one pose with new stamps, none frozen_after_s after the
    s.feed(n, rate, pose=lambda t: frozen.setdefault("p", s.pose(t)))  # first
    published = s.odometry - 30
    assert published == math.floor(frozen_after * rate) + 1  # before it counts as frozen
    assert s.node.filter.rejected[REASON_FROZEN] == n - published
    level, message, values = s.odometry_status()
    assert level == ERROR
    assert message.startswith(f"MOCAP frozen: the same pose for {(n - 1) / rate:.2f} s")
    assert float(values["frozen_for_s"]) == pytest.approx((n - 1) / rate, abs=1e-3)
    s.feed(1)  # it moves, under max_dt_s after the last accepted: re-initialized all the same
    assert s.odometry == 30 + published + 1
    assert s.node.filter.initialized_by[INIT_UNFROZEN] == 1
    level, message, _ = s.odometry_status()
    assert level == WARN and message == f"poses rejected in the last 2 s: {REASON_FROZEN} " \
                                        f"×{n - published}"


def test_frozen_after_s_zero_takes_a_fixed_pose_as_a_stream(mocap):
    """A noise-free source (a simulation with its MOCAP noise at zero): frozen detection off."""
    s = mocap({"filter": {"transform": {"frame": "enu"}, "frozen_after_s": 0.0}})
    s.feed(120, pose=lambda t: np.array([0.0, 0.0, 1.0]))
    assert s.odometry == 120 and s.odometry_status()[:2] == (OK, "streaming")


def test_a_frozen_source_that_then_stops_is_reported_stale(mocap):
    s = mocap()
    s.feed(72, pose=lambda t: np.array([0.0, 0.0, 1.0]))
    assert s.odometry_status()[1].startswith("MOCAP frozen")
    s.wait(0.15)  # no pose at all any more (the batch arrived at once: 0.15 s ago)
    assert s.odometry_status()[:2] == (ERROR, f"stale: no MOCAP pose for 0.15 s; poses "
                                              f"rejected in the last 2 s: {REASON_FROZEN} ×41")


# -- rejections, stamps going back -----------------------------------------------------------


def test_rejections_are_a_warning_for_the_window_after_them(mocap):
    s = mocap()
    s.feed(30)
    s.feed(1, quat=[math.nan, 0.0, 0.0, 0.0])
    s.feed(1)
    assert s.odometry == 31 and s.node.filter.rejected[REASON_NON_FINITE] == 1
    level, message, values = s.odometry_status()
    assert (level, message) == (WARN, f"poses rejected in the last 2 s: {REASON_NON_FINITE} ×1")
    assert values["last_rejection"] == REASON_NON_FINITE
    s.feed(235)
    assert s.odometry_status()[0] == WARN  # 1.97 s later
    s.feed(5)
    assert s.odometry_status()[:2] == (OK, "streaming")


def test_a_late_frame_is_rejected_and_warned_about_and_the_odometry_goes_on(mocap):
    s = mocap()
    s.feed(30)
    late = s.node.filter.last_stamp_s - 2.0 / RATE_HZ
    s.node._on_pose(_raw(late, s.pose(late)))
    s.feed(1)
    assert s.odometry == 31 and s.node.filter.rejected[REASON_BACKWARDS] == 1
    assert s.node.filter.initializations == 1
    assert s.odometry_status()[:2] == (WARN, f"poses rejected in the last 2 s: "
                                             f"{REASON_BACKWARDS} ×1")


def test_a_restarted_mocap_server_is_followed_and_its_clock_reported(mocap):
    """Its stamps jump 10 s back and run on from there: after max_dt_s of them a new time base;
    the odometry resumes, stamped as the poses are, and the node says the clocks disagree."""
    s = mocap()
    max_dt = s.node.params.config.filter.max_dt_s
    s.feed(30)
    n_back = round(0.8 * RATE_HZ)
    s.feed(n_back, behind_s=10.0)
    rejected = s.node.filter.rejected[REASON_BACKWARDS]
    assert rejected == math.floor(max_dt * RATE_HZ) + 1
    assert s.node.filter.initialized_by[INIT_TIME_BASE] == 1
    assert s.odometry == 30 + n_back - rejected
    level, message, values = s.odometry_status()
    assert level == ERROR
    assert message.startswith("MOCAP stamps 10.00 s behind this clock; ")
    assert f"{REASON_BACKWARDS} ×{rejected}" in message
    assert float(values["age_s"]) == pytest.approx(10.0, abs=0.1)


def test_stamps_ahead_of_the_clock_are_an_error_too(mocap):
    s = mocap()
    s.feed(30, behind_s=-1.0)
    level, message, _ = s.odometry_status()
    assert (level, message) == (ERROR, "MOCAP stamps 1.00 s ahead of this clock")
    assert s.odometry == 30  # published: the consumers judge the stamps on their own clocks


# -- the frame rate --------------------------------------------------------------------------


def test_a_halved_frame_rate_is_a_warning_and_the_odometry_follows_it(mocap):
    s = mocap()
    s.feed(60)
    s.feed(60, rate_hz=60.0)
    assert s.odometry == 120
    level, message, values = s.odometry_status()
    assert (level, message) == (WARN, "MOCAP at 60 Hz, expected 120 Hz")
    assert float(values["mocap_rate_hz"]) == pytest.approx(60.0)
    s.feed(60)
    assert s.odometry_status()[:2] == (OK, "streaming")


def test_expected_rate_hz_is_the_rate_checked(mocap):
    s = mocap({**MOCAP_ENU, "expected_rate_hz": 60.0})
    s.feed(30, rate_hz=60.0)
    assert s.odometry_status()[:2] == (OK, "streaming")
    s.feed(60, rate_hz=120.0)
    assert s.odometry_status()[:2] == (WARN, "MOCAP at 120 Hz, expected 60 Hz")


def test_expected_rate_hz_zero_turns_the_rate_check_off(mocap):
    s = mocap({**MOCAP_ENU, "expected_rate_hz": 0.0})
    s.feed(20, rate_hz=30.0)
    assert s.odometry_status()[:2] == (OK, "streaming")


@pytest.mark.parametrize(("params", "key"), [
    ({"expected_rate_hz": -1.0}, "expected_rate_hz"),
    ({"filter": {"frozen_after_s": -0.1}}, "filter.frozen_after_s"),
])
def test_bad_fault_parameters_are_refused_by_name(ros, params, key):
    ros(params, "mocap")
    with pytest.raises(ConfigError) as err:
        MocapNode()
    assert err.value.key == key
