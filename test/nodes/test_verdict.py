"""The flight verdict (nodes/verdict.py) and the bring-up's wait before ``arm``: each gate fails
a flight that breaks it, and only such a flight. No ROS."""

from __future__ import annotations

import dataclasses

import pytest

from aerial_manip_ros.nodes import bringup
from aerial_manip_ros.nodes.verdict import FlightGates, FlightOutcome, judge

GOOD = FlightOutcome(
    rates_hz={"odometry": (119.6, 120.0), "joint_states": (99.9, 100.0),
              "px4_setpoints": (199.8, 200.0), "bag odom": (119.5, 120.0)},
    metrics={"ee_rmse_after_takeoff_m": 0.0132, "min_obstacle_clearance_m": 0.149})


def test_a_good_flight_passes_with_its_numbers():
    verdict = judge(GOOD)
    assert verdict.passed and verdict.failures == ()
    assert verdict.line.startswith("PASS: ")
    assert "EE RMSE 1.32 cm" in verdict.line and "odometry 119.6" in verdict.line


@pytest.mark.parametrize(("change", "expected"), [
    ({"rates_hz": {**GOOD.rates_hz, "joint_states": (13.0, 100.0)}},
     "joint_states at 13.0 Hz < 95 % of 100 Hz"),
    ({"rates_hz": {**GOOD.rates_hz, "bag odom": (113.9, 120.0)}}, "bag odom at 113.9 Hz"),
    ({"rates_hz": {**GOOD.rates_hz, "odometry": (float("nan"), 120.0)}}, "odometry at nan Hz"),
    ({"metrics": {"ee_rmse_after_takeoff_m": 0.155, "min_obstacle_clearance_m": 0.1}},
     "EE RMSE after take-off 15.50 cm > 3 cm"),
    ({"metrics": {"ee_rmse_after_takeoff_m": float("nan"), "min_obstacle_clearance_m": 0.1}},
     "EE RMSE after take-off nan cm"),
    ({"metrics": {"ee_rmse_after_takeoff_m": 0.01, "min_obstacle_clearance_m": -0.02}},
     "2.0 cm inside an obstacle's safety distance r"),
    ({"metrics": None}, "no flight report"),
    ({"events": ["node reference exited with status 1:"]}, "node reference exited"),
    ({"events": ["arm bus: bus stopped: servo 3"]}, "arm bus: bus stopped"),
    ({"events": ["PX4 failsafe (land, mode AUTO.LAND)"]}, "PX4 failsafe"),
], ids=["rate", "bag-rate", "rate-nan", "rmse", "rmse-nan", "inside-r", "no-report", "exited",
        "bus", "failsafe"])
def test_each_gate_fails_the_flight_that_breaks_it(change, expected):
    verdict = judge(dataclasses.replace(GOOD, **change))
    assert not verdict.passed
    assert verdict.line.startswith("FAIL: ") and expected in verdict.line, verdict.line
    assert len(verdict.failures) == 1, verdict.failures


def test_the_gates_sit_at_95_percent_and_3_cm():
    at = {"rates_hz": {"odometry": (114.0, 120.0)},
          "metrics": {"ee_rmse_after_takeoff_m": 0.03, "min_obstacle_clearance_m": None}}
    assert judge(dataclasses.replace(GOOD, **at)).passed
    assert not judge(dataclasses.replace(GOOD, **at), FlightGates(max_ee_rmse_m=0.029)).passed
    below = {"rates_hz": {"odometry": (113.9, 120.0)}}
    assert not judge(dataclasses.replace(GOOD, **below)).passed


def test_twin_overruns_are_shown_not_judged():
    verdict = judge(dataclasses.replace(GOOD, twin_overruns=2))
    assert verdict.passed and "twin overruns 2" in verdict.line


def test_an_unrecorded_flight_is_judged_without_a_report():
    verdict = judge(dataclasses.replace(GOOD, metrics=None, require_metrics=False))
    assert verdict.passed, verdict.line


# -- the wait before arm -----------------------------------------------------------------------


class FakeGraph:
    def check(self) -> None:
        pass


class FakeMonitor:
    """Statuses as the UAV controller's diagnostics give them; ``arm`` answers in turn."""

    def __init__(self, statuses: dict[str, dict], answers: list[tuple[bool, str]]) -> None:
        self.statuses, self.answers, self.calls = statuses, list(answers), 0

    def diagnostic(self, suffix: str):
        return self.statuses.get(suffix)

    def call(self, name: str):
        assert name == "arm"
        self.calls += 1
        success, message = self.answers.pop(0)
        return type("Answer", (), {"success": success, "message": message})


READY = {"uav_controller: px4_link": {"level": 0, "message": "OFFBOARD"},
         "uav_controller: controller": {"odometry_age_s": "0.01", "reference_age_s": "0.02"}}


def test_arm_is_retried_while_refused_for_freshness():
    monitor = FakeMonitor(READY, [(False, "odometry is not fresh (0.358 s old, limit 0.15 s)"),
                                  (False, "UAV reference is 0.400 s old"),
                                  (False, "PX4 refused: MAV_CMD_DO_SET_MODE: "
                                          "TEMPORARILY_REJECTED: refused by the autopilot; "
                                          "autopilot said: Switching to Offboard denied: no "
                                          "offboard signal"),
                                  (True, "armed in OFFBOARD")])
    assert bringup.arm_when_ready(FakeGraph(), monitor, 0.15, 0.3, 5.0) == "armed in OFFBOARD"
    assert monitor.calls == 4


@pytest.mark.parametrize("refusal", [
    "UAV reference is more than 0.5 m from the vehicle",
    "PX4 refused: MAV_CMD_DO_SET_MODE: DENIED: refused by the autopilot",
    "cannot arm in state killed"])
def test_arm_refused_for_another_reason_fails_at_once(refusal):
    monitor = FakeMonitor(READY, [(False, refusal)])
    with pytest.raises(RuntimeError, match=f"arm refused: {refusal}"):
        bringup.arm_when_ready(FakeGraph(), monitor, 0.15, 0.3, 5.0)
    assert monitor.calls == 1


def test_a_graph_never_ready_names_the_conditions_that_failed():
    statuses = {"uav_controller: px4_link": {"level": 2, "message": "no heartbeat"},
                "uav_controller: controller": {"odometry_age_s": "0.4",
                                               "reference_age_s": "0.01"}}
    monitor = FakeMonitor(statuses, [])
    with pytest.raises(RuntimeError) as err:
        bringup.arm_when_ready(FakeGraph(), monitor, 0.15, 0.3, 0.5)
    message = str(err.value)
    assert "not ready to arm within 0.5 s" in message
    assert "PX4 alive (no heartbeat)" in message and "odometry fresh (0.400 s old" in message
    assert "reference" not in message
    assert monitor.calls == 0


@pytest.mark.parametrize(("name", "values", "event"), [
    ("twin: physics", {"level": 0, "message": "running", "overruns": "0"}, None),
    ("twin: physics", {"level": 1, "message": "running", "overruns": "3"}, None),  # (flight)
    ("twin: physics", {"level": 2, "message": "twin physics thread stopped", "overruns": "0"},
     "twin: twin physics thread stopped"),
    ("twin: px4", {"level": 0, "message": "OFFBOARD", "failsafe": "none"}, None),
    ("rig1/twin: px4", {"level": 0, "message": "AUTO.LAND", "failsafe": "land"},
     "PX4 failsafe (land, mode AUTO.LAND)"),
    ("arm_controller: bus", {"level": 0, "message": "cycling"}, None),
    ("arm_controller: bus", {"level": 2, "message": "bus stopped: servo 3 (joint3): η = 2.921 "
                                                    "rad outside the safety limits"},
     "arm bus: bus stopped: servo 3 (joint3): η = 2.921 rad outside the safety limits"),
    ("uav_controller: controller", {"level": 2, "message": "failsafe: odometry 0.35 s old in "
                                                           "flight: landing"},
     "UAV controller failsafe: odometry 0.35 s old in flight: landing"),
    ("uav_controller: controller", {"level": 0, "message": "flying"}, None),
])
def test_what_the_monitor_counts_against_a_flight(name, values, event):
    assert bringup._event(name, values) == event
