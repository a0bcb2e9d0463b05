"""What a fault case is, what it reports, and the checks of "nothing lost".

A case's ``run`` gets a :class:`CaseContext` (a scratch directory of its own, the ROS domain
id to use if it starts ROS) and returns an :class:`Outcome`: the action observed, in the words
of the table, whether it is the expected one, and what was lost — a bag that does not read end
to end, a non-finite value written to a motor, a servo left with its torque on after the stop.
An exception escaping ``run`` is a failed case (:func:`run_case` turns it into an Outcome), never
a crashed campaign.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

AREAS = ("mocap", "px4", "arm_bus", "graph", "landing", "params", "controller", "security")


@dataclass(frozen=True)
class CaseContext:
    """Where a case may write (``workdir``, its own) and which ROS domain it may use."""

    workdir: Path
    ros_domain_id: int = 0


@dataclass
class Outcome:
    """What a case observed.

    ``observed``: the action seen, one line (for the table); ``passed``: it is the expected
    action and every check held; ``lost``: what was lost, one entry each (empty: nothing);
    ``details``: numbers behind the verdict (for the JSON results)."""

    observed: str
    passed: bool
    lost: list[str] = field(default_factory=list)
    details: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.passed and not self.lost


@dataclass(frozen=True)
class FaultCase:
    """One fault: ``name`` (``area.what``, unique), the fault injected, the expected action
    (the README's failsafe table) and ``run``. ``slow``: needs a flight of the whole graph or
    several seconds of real time (the regular tests run it behind the ``slow`` marker)."""

    name: str
    fault: str
    expected: str
    run: Callable[[CaseContext], Outcome]
    slow: bool = False

    @property
    def area(self) -> str:
        return self.name.split(".", 1)[0]

    def __post_init__(self) -> None:
        if self.area not in AREAS:
            raise ValueError(f"fault case {self.name!r}: area {self.area!r} not in {AREAS}")


@dataclass(frozen=True)
class CaseResult:
    case: FaultCase
    outcome: Outcome
    wall_s: float


def run_case(case: FaultCase, context: CaseContext) -> CaseResult:
    """Run one case; an exception is a failed outcome naming it (with its last frame)."""
    context.workdir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    try:
        outcome = case.run(context)
        if not isinstance(outcome, Outcome):
            raise TypeError(f"{case.name}: run returned {type(outcome).__name__}, not Outcome")
    except Exception as err:  # a case that crashes is a failed case, not a crashed campaign
        tb = traceback.extract_tb(err.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        outcome = Outcome(f"crashed: {type(err).__name__}: {err}{where}", False,
                          details={"traceback": traceback.format_exc()})
    return CaseResult(case, outcome, time.monotonic() - t0)


def expect(observed: str, checks: Iterable[tuple[bool, str]], *, lost: Iterable[str] = (),
           **details) -> Outcome:
    """An Outcome that passes when every check holds; the failed checks' texts are appended to
    ``observed`` ("…; NOT: <text>") so the table says what was missing."""
    failed = [text for ok, text in checks if not ok]
    if failed:
        observed = f"{observed}; NOT: {'; '.join(failed)}"
    return Outcome(observed, not failed, list(lost), details)


def non_finite(values: Iterable[float], what: str) -> list[str]:
    """``lost`` entries for non-finite values written to a motor (empty if all finite)."""
    bad = sum(1 for v in values if not math.isfinite(float(v)))
    return [f"{bad} non-finite {what}"] if bad else []
