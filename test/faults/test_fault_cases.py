"""Every case of the fault campaign as a test: the fault handled as the failsafe table says,
nothing lost. The slow cases (graph flights, seconds of real time) are behind ``slow``."""

from __future__ import annotations

import os

import pytest

from aerial_manip_ros.faults.base import CaseContext, run_case
from aerial_manip_ros.faults.registry import all_cases

CASES = all_cases()


@pytest.mark.parametrize("case", [
    pytest.param(c, id=c.name, marks=[pytest.mark.slow] if c.slow else [])
    for c in CASES])
def test_fault_case(case, tmp_path):
    result = run_case(case, CaseContext(tmp_path, int(os.environ["ROS_DOMAIN_ID"])))
    why = {k: result.outcome.details[k] for k in ("states", "log_excerpt")
           if k in result.outcome.details}
    assert result.outcome.passed, f"{case.name}: expected {case.expected!r}; observed " \
                                  f"{result.outcome.observed!r} {why or ''}"
    assert not result.outcome.lost, f"{case.name}: lost {result.outcome.lost}"


def test_every_area_has_cases():
    areas = {c.area for c in CASES}
    assert {"mocap", "px4", "arm_bus", "graph", "params", "controller", "security"} <= areas
