"""What an evaluation compares and finds: tolerances, error statistics, stage results.

The tolerances (:data:`DEFAULT_TOLERANCES`) were measured on bags of our own graph against the
twin: the MOCAP filter and the NSB step replay to float rounding (1e-14 and below) but for the
few ticks whose input the bag lacks; the UAV loop's attitude to 1e-6 rad and its thrust to
~1e-3 N (95th percentile: the unpublished ticks' times are known to the loop's jitter only).
A 10 % change of a gain is orders of magnitude above that (see the comments there). Every stage
must also compare at least ``min_coverage`` of the recorded outputs of its window.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.rotations import quat_multiply
from .streams import NS


@dataclass(frozen=True)
class Tolerance:
    """Largest accepted RMS, 95th percentile and maximum of an error (None: not checked)."""

    rms: float | None = None
    max: float | None = None
    p95: float | None = None


DEFAULT_TOLERANCES: dict[str, Tolerance] = {
    # Measured on three bags of the graph against the twin (the committed test/data/
    # twin_example2; a 12 s flight; a 3 s flight on an overloaded machine that ended in the
    # failsafe landing). Where the replay is exact (mocap, reference: errors at float rounding,
    # 1e-14 and below, but for the few ticks whose input the bag lacks) the bound is far above
    # rounding and far below what a 10 % change of a gain gives (noted per stage); where it is
    # statistical (the UAV loop: its unpublished ticks' times are known to ~0.1 ms), 3× the
    # worst seen on the two healthy bags.
    #
    # the filter replays bit for bit; its noise densities ×1.1 give 4e-5 m, 9e-3 m/s rms
    "mocap.position_m": Tolerance(rms=1e-6, max=1e-5),
    "mocap.velocity_m_s": Tolerance(rms=1e-4, max=1e-3),
    "mocap.attitude_rad": Tolerance(rms=1e-6, max=1e-5),
    "mocap.body_rate_rad_s": Tolerance(rms=1e-4, max=1e-3),
    # one NSB step from the recorded reference: 0 on most ticks; 3× the worst seen (ticks
    # whose odometry or joint state the bag lacks); λ ×1.1 gives 3e-5 m, 3e-3 m/s rms
    "reference.uav_position_m": Tolerance(rms=5e-6, max=2e-4),
    "reference.uav_velocity_m_s": Tolerance(rms=5e-4, max=2e-2),
    "reference.uav_acceleration_m_s2": Tolerance(rms=1e-2, max=0.3),
    "reference.yaw_rad": Tolerance(rms=5e-7, max=2e-5),
    "reference.arm_position_rad": Tolerance(rms=1e-6, max=3e-5),
    "reference.arm_velocity_rad_s": Tolerance(rms=1e-4, max=3e-3),
    "reference.arm_acceleration_rad_s2": Tolerance(rms=2e-3, max=5e-2),
    "reference.ee_desired_m": Tolerance(rms=1e-6, max=1e-5),
    # the position loop at every tick, m̂ and F̂_q resynchronized at 10 Hz: the attitude
    # replays to 1e-6 rad but at a tick whose odometry the bag lacks (1e-3 rad there); k1 or
    # k2 ×1.1 give 2e-3 rad at the 95th percentile; the thrust replays to 3e-3 N at the 95th
    # percentile (γ_m ×1.5: 0.02 N; m̂(0) + 0.05 kg: 0.04 N rms)
    "uav.thrust_N": Tolerance(rms=0.03, max=0.5, p95=0.01),
    "uav.attitude_rad": Tolerance(rms=5e-4, max=0.02, p95=3e-6),
    "uav.m_hat_kg": Tolerance(rms=5e-3, max=0.05, p95=1e-3),
    "uav.Fq_hat_N": Tolerance(rms=2e-5, max=1e-4, p95=5e-5),
    "uav.idle_thrust_N": Tolerance(max=0.0),
    "uav.idle_attitude_rad": Tolerance(rms=1e-4, max=1e-3),
}
DEFAULT_MIN_COVERAGE = 0.9


@dataclass(frozen=True)
class ErrorStats:
    """RMS and maximum of one error over the compared samples; ``t_max_s`` is when the largest
    occurred (s from the evaluation's time zero)."""

    unit: str
    count: int
    rms: float
    max: float
    t_max_s: float
    p50: float = math.nan  # median
    p95: float = math.nan  # 95th percentile

    @classmethod
    def of(cls, unit: str, errors: Sequence[float], times_s: Sequence[float]) -> ErrorStats:
        if not len(errors):
            return cls(unit, 0, math.nan, math.nan, math.nan)
        e = np.asarray(errors, dtype=float)
        i = int(np.argmax(e))
        p50, p95 = np.percentile(e, [50.0, 95.0])
        return cls(unit, int(e.size), float(np.sqrt(np.mean(e * e))), float(e[i]),
                   float(times_s[i]), float(p50), float(p95))


@dataclass
class StageResult:
    """One stage: what was compared, the error statistics and counters."""

    name: str
    description: str
    recorded: int  # recorded outputs in the stage's window
    compared: int  # of those, compared with a computed output
    errors: dict[str, ErrorStats] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def coverage(self) -> float:
        return self.compared / self.recorded if self.recorded else 0.0


@dataclass
class Evaluation:
    """The comparison of a bag with the core, stage by stage (see the module docstring)."""

    bag: str
    namespace: str
    config_files: tuple[str, ...]
    t0_ns: int  # time zero: the mission start stamp, else the bag's first receive time
    mission_start_s: float | None  # stamp of mission/start (s, ROS time), None if not recorded
    stages: dict[str, StageResult]

    def error(self, key: str) -> ErrorStats:
        """The statistics of ``"stage.quantity"`` (e.g. ``"uav.thrust_N"``)."""
        stage, quantity = key.split(".", 1)
        return self.stages[stage].errors[quantity]

    @property
    def thrust(self) -> ErrorStats:
        return self.error("uav.thrust_N")

    @property
    def attitude(self) -> ErrorStats:
        return self.error("uav.attitude_rad")

    @property
    def arm_reference(self) -> ErrorStats:
        return self.error("reference.arm_position_rad")

    def within(self, tolerances: Mapping[str, Tolerance] | None = None,
               min_coverage: float = DEFAULT_MIN_COVERAGE) -> list[str]:
        """What is outside ``tolerances`` (default :data:`DEFAULT_TOLERANCES`), one line each;
        empty when the bag is reproduced. A stage that compared nothing, or less than
        ``min_coverage`` of its recorded outputs, fails; a quantity without samples in a stage
        that compared something (no ``estimates`` recorded, say) is not checked."""
        tolerances = DEFAULT_TOLERANCES if tolerances is None else tolerances
        failures = []
        for name, stage in self.stages.items():
            if stage.compared == 0:
                failures.append(f"{name}: nothing compared ({stage.recorded} recorded outputs"
                                f"{'; ' + '; '.join(stage.notes) if stage.notes else ''})")
                continue
            if stage.coverage < min_coverage:
                failures.append(f"{name}: compared {stage.compared} of {stage.recorded} "
                                f"recorded outputs ({100 * stage.coverage:.0f}% < "
                                f"{100 * min_coverage:.0f}%)")
        for key, tol in tolerances.items():
            stage_name, quantity = key.split(".", 1)
            stage = self.stages.get(stage_name)
            if stage is None or stage.compared == 0 or quantity not in stage.errors:
                continue
            stats = stage.errors[quantity]
            if stats.count == 0:
                continue
            for what, value, limit in (("rms", stats.rms, tol.rms), ("p95", stats.p95, tol.p95),
                                       ("max", stats.max, tol.max)):
                if limit is not None and not value <= limit:
                    where = f" at t = {stats.t_max_s:.3f} s" if what == "max" else ""
                    failures.append(f"{key}: {what} {value:.3g} {stats.unit} > {limit:.3g} "
                                    f"{stats.unit}{where}")
        return failures

    def to_dict(self, tolerances: Mapping[str, Tolerance] | None = None) -> dict[str, Any]:
        """JSON-ready: every stage's statistics, counters and notes, and the failures."""
        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {
            "bag": self.bag, "namespace": self.namespace,
            "config_files": list(self.config_files),
            "mission_start_s": self.mission_start_s,
            "stages": {name: {
                "description": s.description, "recorded": s.recorded, "compared": s.compared,
                "coverage": s.coverage,
                "errors": {q: {"unit": e.unit, "count": e.count, "rms": num(e.rms),
                               "max": num(e.max), "t_max_s": num(e.t_max_s)}
                           for q, e in s.errors.items()},
                "counts": dict(s.counts), "notes": list(s.notes)}
                for name, s in self.stages.items()},
            "failures": self.within(tolerances),
        }

    def table(self, tolerances: Mapping[str, Tolerance] | None = None) -> str:
        """A plain-text table of every stage (the CLI's output)."""
        tolerances = DEFAULT_TOLERANCES if tolerances is None else tolerances
        failed = {line.split(":", 1)[0] for line in self.within(tolerances)}
        start = ("mission start" if self.mission_start_s is not None
                 else "first message (no mission/start recorded)")
        lines = [f"bag {self.bag}" + (f" (namespace {self.namespace})" if self.namespace
                                      else ""),
                 f"config {', '.join(self.config_files)}",
                 f"time zero: {start}", ""]
        header = (f"{'quantity':<26}{'n':>6}  {'rms (tol)':<21}{'p95 (tol)':<21}"
                  f"{'max (tol)':<21}{'at t [s]':>9}")

        def cell(value: float, limit: float | None) -> str:
            text = f"{value:.3g}" + (f" ({limit:.3g})" if limit is not None else "")
            return f"{text:<21}"

        for name, stage in self.stages.items():
            ok = "FAIL" if name in failed else "ok"
            lines.append(f"[{name}] {stage.description}")
            lines.append(f"  compared {stage.compared} of {stage.recorded} recorded outputs "
                         f"({100 * stage.coverage:.1f}%)  {ok}")
            lines.append("  " + header)
            for quantity, e in stage.errors.items():
                key = f"{name}.{quantity}"
                tol = tolerances.get(key) or Tolerance()
                if not e.count:
                    lines.append(f"  {quantity:<26}{0:>6}  —")
                    continue
                mark = "FAIL" if key in failed else ("ok" if key in tolerances else "")
                lines.append(f"  {quantity:<26}{e.count:>6}  {cell(e.rms, tol.rms)}"
                             f"{cell(e.p95, tol.p95)}{cell(e.max, tol.max)}"
                             f"{e.t_max_s:9.3f}  {mark}")
            if stage.counts:
                lines.append("  counts: " + ", ".join(f"{k} {v}" for k, v in stage.counts.items()))
            for note in stage.notes:
                lines.append(f"  note: {note}")
            lines.append("")
        failures = self.within(tolerances)
        lines.append("within tolerances" if not failures else
                     "OUTSIDE TOLERANCES:\n" + "\n".join(f"  {f}" for f in failures))
        return "\n".join(lines)


def quat_angle(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> float:
    """The angle (rad, in [0, π]) of the rotation between two unit quaternions; q ≡ −q."""
    a = np.asarray(a_wxyz, dtype=float)
    d = quat_multiply(np.array([a[0], -a[1], -a[2], -a[3]]), np.asarray(b_wxyz, dtype=float))
    return 2.0 * math.atan2(float(np.linalg.norm(d[1:])), abs(float(d[0])))


def norm(v: np.ndarray) -> float:
    """The Euclidean norm of a small vector."""
    return math.sqrt(float(v @ v))


class Errors:
    """Collects named errors with their times, into ErrorStats."""

    def __init__(self, t0_ns: int, units: Mapping[str, str]) -> None:
        self.t0_ns = t0_ns
        self.units = dict(units)
        self.values: dict[str, list[float]] = {k: [] for k in units}
        self.times: dict[str, list[float]] = {k: [] for k in units}

    def add(self, t_ns: int, **errors: float) -> None:
        t = (t_ns - self.t0_ns) / NS
        for k, v in errors.items():
            self.values[k].append(float(v))
            self.times[k].append(t)

    def stats(self) -> dict[str, ErrorStats]:
        return {k: ErrorStats.of(u, self.values[k], self.times[k]) for k, u in self.units.items()}
