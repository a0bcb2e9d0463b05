"""The verdict of a flight of the graph: PASS or FAIL, with the numbers, in one line.

A flight passes when every gate holds: each stream at ≥ ``min_rate_fraction`` of its nominal
rate over the flight (the nodes' own counters, and the recorded bag), the end-effector RMSE
after the take-off within ``max_ee_rmse_m``, the UAV never inside an obstacle's safety distance
r, no node that exited before the end or uncleanly at it, no stopped bus, no failsafe of PX4 or
of the UAV controller, a twin that did not stop. Nothing here is a tolerance to tune a run into
passing: a collapsed flight must never look like a success.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class FlightGates:
    """What a good flight of the graph is."""

    min_rate_fraction: float = 0.95
    """Each stream's rate over the flight / its nominal rate, at least."""
    max_ee_rmse_m: float = 0.03
    """End-effector RMSE after the take-off (m), at most."""


@dataclass
class FlightOutcome:
    """What was measured of one flight; ``None`` where it was not measured (e.g. no bag)."""

    rates_hz: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    """Stream → (its rate over the flight, its nominal rate), Hz: from the nodes' counters
    (``odometry``, …) and from the recorded bag (``bag odom``, …)."""
    metrics: Mapping[str, Any] | None = None
    """The flight report's metrics (``ee_rmse_after_takeoff_m``, ``min_obstacle_clearance_m``)."""
    events: Sequence[str] = ()
    """What went wrong while the graph ran (a node that exited, a stopped bus, a failsafe, a
    refused command), in words."""
    require_metrics: bool = True
    """A flight without a report (not recorded) fails, unless this is False."""
    twin_overruns: int | None = None
    """How often the twin fell behind real time in the flight (shown, not judged: the rates
    are)."""


@dataclass(frozen=True)
class Verdict:
    passed: bool
    failures: tuple[str, ...]
    line: str
    """``PASS: …`` or ``FAIL: …`` with the figures of merit."""


def judge(outcome: FlightOutcome, gates: FlightGates = FlightGates()) -> Verdict:
    """Apply ``gates`` to ``outcome``."""
    failures = list(outcome.events)
    for stream, (rate, nominal) in outcome.rates_hz.items():
        if not _number(rate) >= gates.min_rate_fraction * nominal:
            failures.append(f"{stream} at {_number(rate):.1f} Hz < "
                            f"{100 * gates.min_rate_fraction:.0f} % of {nominal:g} Hz")
    m = outcome.metrics
    if m is None:
        if outcome.require_metrics:
            failures.append("no flight report (no metrics)")
    else:
        rmse = _number(m.get("ee_rmse_after_takeoff_m"))
        if not rmse <= gates.max_ee_rmse_m:
            failures.append(f"EE RMSE after take-off {100 * rmse:.2f} cm > "
                            f"{100 * gates.max_ee_rmse_m:g} cm")
        clearance = m.get("min_obstacle_clearance_m")
        if clearance is not None and not _number(clearance) > 0.0:
            failures.append(f"the UAV came {-100 * _number(clearance):.1f} cm inside an "
                            "obstacle's safety distance r")
    figures = []
    if m is not None:
        figures.append(f"EE RMSE {100 * _number(m.get('ee_rmse_after_takeoff_m')):.2f} cm")
        if m.get("min_obstacle_clearance_m") is not None:
            figures.append(f"clearance to r {100 * _number(m['min_obstacle_clearance_m']):.1f} cm")
    if outcome.rates_hz:
        figures.append("rates " + ", ".join(f"{k} {_number(v):.1f}"
                                            for k, (v, _) in outcome.rates_hz.items()) + " Hz")
    if outcome.twin_overruns is not None:
        figures.append(f"twin overruns {outcome.twin_overruns}")
    passed = not failures
    line = ("PASS: " + "; ".join(figures) if passed else
            "FAIL: " + "; ".join(failures) + (f" ({'; '.join(figures)})" if figures else ""))
    return Verdict(passed, tuple(failures), line)


def _number(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan
