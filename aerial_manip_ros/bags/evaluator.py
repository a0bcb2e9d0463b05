"""Offline regression: replay a bag of the graph through the core and compare the commands.

``aerial-manip-evaluate BAG [--config FILE ...] [--namespace NS]`` reads a bag, feeds the
recorded inputs of each node through the core, deterministically (no executor, no wall clock:
the bag's own message stamps and receive times), and compares what the core computes with what
the node recorded. Each node is checked as a stage of its own, fed with the recorded inputs of
that node, so that a regression shows up in the stage that has it:

``mocap``
    ``mocap/pose`` → :class:`~aerial_manip_ros.core.mocap_filter.MocapFilter` (the mocap node's
    ``filter`` section), one pose at a time from the state of the previous recorded ``odom``;
    each accepted pose's estimate is matched by stamp to the recorded ``odom`` (position,
    velocity, attitude, body rate). Poses without recorded odometry (the node missed them, or
    the recorder missed its odometry) are fed or not, whichever reproduces the next odometry.
``reference``
    recorded ``odom`` + ``joint_states`` + the mission (the reference node's scenario, started
    at the recorded ``mission/start`` stamp, the hold point before) →
    :class:`~aerial_manip_ros.core.nsb.NsbGenerator`, one step per recorded tick (the stamp of
    ``reference/uav`` is the node's tick time), started from the previous recorded tick's
    reference ξ_d, ξ̇_d, ξ̈_d: ``reference/uav`` (p_W_Bd, its rates, ψ_d), ``reference/arm``
    (η_d and its rates) and ``reference/ee_desired`` must come out.
``uav``
    recorded ``odom`` + ``reference/uav`` →
    :class:`~aerial_manip_ros.core.uav_control.UavPositionController` at every tick of the
    200 Hz loop: the published ticks at the stamps of the recorded setpoints (every
    ``log_every_n_ticks``-th tick), the ``log_every_n_ticks − 1`` unpublished ones spread evenly
    between them; idle (zero thrust, level at the vehicle's yaw) before the mission start,
    adapting from it on, until the flight ends (the first zero-thrust setpoint after the start,
    or a gap of more than ``FLIGHT_GAP_S``: the landing). Each tick takes the newest odometry
    predicted to the tick (p + v·age) and the newest reference (held at rest once older than
    ``reference_timeout_s``). Thrust (N) and attitude (the angle between the computed and the
    recorded quaternion, rad) are compared at the published ticks, m̂ and F̂_q with the recorded
    ``estimates`` (on every 5th published tick, after that tick's adaptation step; they carry no
    stamp and are paired by their order, see :func:`pair_estimates`). With ``resync`` (the
    default) m̂ and F̂_q are then set to the recorded values, so that the unpublished ticks'
    inputs, which are only inferred, cannot make the estimates drift over a long flight;
    without it they run free from m̂(0).

Which message a node had as its newest at a tick is not in the bag: the recorder receives it at
another time than the node (DDS delivery; on a loaded machine the recorder lags by up to
0.3 s), and best-effort topics lose messages on either side. Every recorded message stamped
before the tick and within the node's timeouts is a candidate (:class:`InputModel`), the
likeliest first (the latency of the last decided tick); the combination that reproduces the
recorded output is searched for (:func:`_search`). That cannot hide a regression: the
candidates are discrete recorded samples, and a changed gain or law leaves none that
reproduces the output (and, while nothing reproduces, the search stops: :class:`_Searcher`).
For the UAV loop, the inputs of a published tick are found by the attitude (the direction of
m̂·a − F̂_q does not depend on m̂), then those of the unpublished ticks before it by the thrust
(:func:`_best_unpublished`).

The tolerances (:data:`DEFAULT_TOLERANCES`) were measured on bags of our own graph against the
twin: the MOCAP filter and the NSB step replay to float rounding (1e-14 and below) but for the
few ticks whose input the bag lacks; the UAV loop's attitude to 1e-6 rad and its thrust to
~1e-3 N (95th percentile: the unpublished ticks' times are known to the loop's jitter only).
A 10 % change of a gain is orders of magnitude above that (see the comments there). Every stage
must also compare at least ``min_coverage`` of the recorded outputs of its window.
"""

from __future__ import annotations

import argparse
import bisect
import copy
import itertools
import json
import math
import sys
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..core.mocap_filter import MocapFilter
from ..core.nsb import NsbGenerator
from ..core.rig import RigModel
from ..core.rotations import (
    R_to_euler_zxy,
    R_to_quat,
    euler_zxy_to_R,
    quat_multiply,
    quat_to_R,
    wrap_angle,
)
from ..core.trajectory import MissionConfig, MissionTrajectory
from ..core.uav_control import UavPositionController
from .bagio import BagError, bag_topics, read_bag

STAGES = ("mocap", "reference", "uav")
FLIGHT_GAP_S = 1.0
"""A longer gap in the setpoints after the mission start ends the flight (landing)."""
MOCAP_WARMUP_S = 2.0
"""When the node's filter ran before the bag's first pose: its odometry is not compared for
this long (the replayed filter starts from that pose and converges to the node's)."""
START_EARLY_NS = 20_000_000
"""A non-zero setpoint up to this long before the mission start stamp is already flying (the
controller is set flying just before the start is stamped)."""
NS = 1_000_000_000
MAX_EXHAUSTIVE = 4096
"""Candidate combinations of a tick tried one by one when the coordinate descent finds none
that reproduces the recorded output."""
_GOOD_ENOUGH = 1e-6
"""A candidate input set that reproduces a recorded output this well (m/s, rad/s; N, rad) is
taken without trying the others: the floor is the float rounding of the tick time."""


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


# -- results ---------------------------------------------------------------------------------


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


# -- reading a bag into time-indexed streams -------------------------------------------------


def topic_name(relative: str, namespace: str = "") -> str:
    """The recorded (fully resolved) name of a graph topic under ``namespace``."""
    ns = namespace.strip("/")
    return f"/{ns}/{relative}" if ns else f"/{relative}"


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def stamp_s(stamp: Any) -> float:
    """As :func:`~aerial_manip_ros.nodes.common.stamp_to_s` (the nodes' conversion)."""
    return stamp.sec + 1e-9 * stamp.nanosec


@dataclass
class Stream:
    """The converted messages of one topic in stamp order (a topic's messages come from one
    publisher, so that is also their receive order): receive times (ns), header stamps (ns; the
    receive time for stamp-less messages) and the converted values."""

    topic: str
    recv_ns: list[int] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    invalid: int = 0  # messages the node's conversion rejects (non-finite, missing joint, …)

    def __len__(self) -> int:
        return len(self.values)

    def sort(self) -> None:
        """Put the messages in stamp order (stable) and make the receive times monotonic for
        the look-ups by receive time."""
        order = sorted(range(len(self.values)), key=lambda i: self.stamp_ns[i])
        self.stamp_ns = [self.stamp_ns[i] for i in order]
        self.values = [self.values[i] for i in order]
        recv, newest = [], -(1 << 62)
        for i in order:
            newest = max(newest, self.recv_ns[i])
            recv.append(newest)
        self.recv_ns = recv

    def received_by(self, t_ns: int) -> int | None:
        """Index of the newest message received (by the recorder) at or before ``t_ns``."""
        i = bisect.bisect_right(self.recv_ns, t_ns) - 1
        return i if i >= 0 else None

    def stamped_by(self, t_ns: int) -> int | None:
        """Index of the newest message stamped at or before ``t_ns``."""
        i = bisect.bisect_right(self.stamp_ns, t_ns) - 1
        return i if i >= 0 else None

    def in_window(self, start_ns: int, end_ns: int) -> int:
        """Messages received in [start_ns, end_ns]."""
        return bisect.bisect_right(self.recv_ns, end_ns) - bisect.bisect_left(self.recv_ns,
                                                                               start_ns)


class InputModel:
    """Which message of a stream a node had as its newest at its ticks.

    A node's newest input at a tick is stamped before the tick and no older than ``back_ns``
    (its timeouts); a later tick never has an older one. The likeliest is the one the same
    latency (tick − stamp) as at the previous decided tick gives; before the first decision,
    the newest the recorder had received by then.
    """

    def __init__(self, stream: Stream, back_ns: int) -> None:
        self.stream = stream
        self.back_ns = back_ns
        self.last: int | None = None
        self.latency_ns: int | None = None

    def likeliest(self, t_ns: int) -> int | None:
        s = self.stream
        if self.latency_ns is not None:
            i = s.stamped_by(t_ns - self.latency_ns)
        else:
            i = s.received_by(t_ns)
            if i is not None and s.stamp_ns[i] > t_ns:
                i = None
        newest = s.stamped_by(t_ns)
        if i is None:
            i = newest
        if i is not None and self.last is not None:
            i = min(max(i, self.last), newest)
        return i

    def candidates(self, t_ns: int) -> list[int]:
        """The likeliest first, then every other possible one, nearest to it first."""
        s = self.stream
        first = self.likeliest(t_ns)
        if first is None:
            return []
        hi = s.stamped_by(t_ns)
        lo = bisect.bisect_left(s.stamp_ns, t_ns - self.back_ns)
        lo = max(lo - 1, 0, self.last if self.last is not None else 0)
        others = sorted((i for i in range(lo, hi + 1) if i != first),
                        key=lambda i: abs(i - first))
        return [first, *others]

    def decide(self, t_ns: int, index: int) -> None:
        self.last = index
        self.latency_ns = t_ns - self.stream.stamp_ns[index]


class _Searcher:
    """The candidate search of one stage (:func:`_search`), which stops searching while the
    outputs keep failing to reproduce: with a changed core no candidate can, and trying them
    all at every tick would make a failing evaluation a hundred times slower than a passing
    one. After MISS_STREAK misses in a row only the likeliest inputs are tried, with a full
    search again every RETRY_EVERY ticks (a stretch of inputs the bag lacks ends)."""

    MISS_STREAK = 5
    RETRY_EVERY = 25

    def __init__(self, good_enough: float) -> None:
        self.good_enough = good_enough
        self.misses = 0
        self._since = 0
        self.shortcuts = 0  # ticks evaluated on the likeliest inputs only

    def __call__(self, candidates: Sequence[Sequence[int]],
                 trial: Callable[[tuple[int, ...]], tuple]) -> tuple:
        if self.misses >= self.MISS_STREAK and self._since < self.RETRY_EVERY:
            self._since += 1
            self.shortcuts += 1
            choice = tuple(c[0] for c in candidates)
            result = (choice, *trial(choice))
        else:
            self._since = 0
            result = _search(candidates, trial, self.good_enough)
        self.misses = 0 if result[1] <= self.good_enough else self.misses + 1
        return result


def _search(candidates: Sequence[Sequence[int]], trial: Callable[[tuple[int, ...]], tuple],
            good_enough: float, rounds: int = 3) -> tuple:
    """Coordinate descent over one candidate list per input: starts at the first of each,
    then tries each list's alternatives with the others fixed, keeping the best, until nothing
    improves (or ``rounds``); then, if nothing reproduced the output, every combination (up to
    MAX_EXHAUSTIVE of them). ``trial(choice)`` returns (score, …); returns (choice, score, …)
    of the best. Stops at once when a score is ``good_enough`` (an exact reproduction)."""
    choice = tuple(c[0] for c in candidates)
    best = trial(choice)
    if best[0] <= good_enough:
        return (choice, *best)
    seen = {choice}
    for _ in range(rounds):
        improved = False
        for d, options in enumerate(candidates):
            for option in options:
                attempt = choice[:d] + (option,) + choice[d + 1:]
                if attempt in seen:
                    continue
                seen.add(attempt)
                result = trial(attempt)
                if result[0] < best[0]:
                    best, choice, improved = result, attempt, True
                    if best[0] <= good_enough:
                        return (choice, *best)
        if not improved:
            break
    size = math.prod(len(c) for c in candidates)
    if size <= MAX_EXHAUSTIVE:  # the descent can get stuck: try every combination
        for attempt in itertools.product(*candidates):
            if attempt in seen:
                continue
            result = trial(attempt)
            if result[0] < best[0]:
                best, choice = result, attempt
                if best[0] <= good_enough:
                    break
    return (choice, *best)


def _converters(joint_names: tuple[str, ...]) -> dict[str, Callable[[Any], Any]]:
    """Per graph topic: the node's own conversion of the message (None: rejected)."""
    from ..nodes.msgs import (
        from_joint_reference,
        from_joint_state,
        from_odometry,
        from_point_reference,
    )

    def pose(m):
        p, q = m.pose.position, m.pose.orientation
        return (stamp_s(m.header.stamp), np.array([p.x, p.y, p.z]),
                np.array([q.w, q.x, q.y, q.z]))

    def joints(m):
        state = from_joint_state(m, joint_names)
        if state is None:
            return None
        order = [list(m.name).index(n) for n in joint_names]
        effort = (np.asarray(m.effort, dtype=float)[order] if len(m.effort) == len(m.name)
                  else np.zeros(len(joint_names)))
        return state[0], state[1], state[2], effort

    def point(m):
        return np.array([m.point.x, m.point.y, m.point.z])

    def quaternion(m):
        q = m.quaternion
        return np.array([q.w, q.x, q.y, q.z])

    def estimates(m):
        labels = m.layout.dim[0].label.split(",") if len(m.layout.dim) else []
        if len(labels) != len(m.data):
            return None
        return dict(zip(labels, (float(x) for x in m.data), strict=True))

    return {
        "mocap/pose": pose,
        "odom": from_odometry,
        "twin/odom_truth": from_odometry,
        "joint_states": joints,
        "reference/uav": from_point_reference,
        "reference/ee": from_point_reference,
        "reference/arm": lambda m: from_joint_reference(m, joint_names),
        "reference/ee_desired": point,
        "twin/ee_truth": point,
        "setpoint/attitude": quaternion,
        "setpoint/thrust": lambda m: float(m.wrench.force.z),
        "estimates": estimates,
        "mission/start": lambda m: stamp_s(m.stamp),
    }


def read_streams(bag: str | Path, namespace: str, topics: Iterable[str],
                 require: Iterable[str], joint_names: tuple[str, ...],
                 progress: bool | None = None, label: str = "reading bag"
                 ) -> dict[str, Stream]:
    """The graph topics ``topics`` (relative names) of ``bag`` as :class:`Stream` s, converted
    as the nodes convert them; BagError when a topic of ``require`` is missing. ``progress``:
    a progress bar on stderr (None: when it is a terminal)."""
    from ..twin.progress import Progress

    topics = list(dict.fromkeys(topics))
    names = {topic_name(t, namespace): t for t in topics}
    required = [topic_name(t, namespace) for t in require]
    available = bag_topics(bag)
    missing = sorted(set(required) - set(available))
    if missing:
        elsewhere = sorted(t for t in available for r in require
                           if t.endswith("/" + r) and t != topic_name(r, namespace))
        hint = (f"; the bag has {', '.join(elsewhere)}: another --namespace?" if elsewhere
                else "")
        raise BagError(f"bag {bag}: no topic {', '.join(missing)} (it has "
                       f"{', '.join(sorted(available)) or 'none'}){hint}")
    total = sum(available[n].count for n in names if n in available)
    convert = _converters(joint_names)
    streams = {t: Stream(t) for t in topics}
    done = 0
    with Progress(max(total, 1), label, enabled=progress) as bar:
        for m in read_bag(bag, topics=list(names), require=required):
            rel = names[m.topic]
            stream = streams[rel]
            value = convert[rel](m.msg)
            done += 1
            if done % 500 == 0:
                bar.update(done, f"{done}/{total} messages")
            if value is None:
                stream.invalid += 1
                continue
            header = getattr(m.msg, "header", None)
            if rel == "mission/start":
                stamp = stamp_ns(m.msg.stamp)
            else:
                stamp = stamp_ns(header.stamp) if header is not None else m.t_ns
            stream.recv_ns.append(int(m.t_ns))
            stream.stamp_ns.append(stamp)
            stream.values.append(value)
        bar.update(done)
    for stream in streams.values():
        stream.sort()
    return streams


# -- configuration ---------------------------------------------------------------------------


@dataclass(frozen=True)
class GraphConfigs:
    """The configurations the graph's nodes start with from the parameter files."""

    files: tuple[Path, ...]
    mocap: Any  # MocapNodeConfig
    reference: Any  # ReferenceNodeConfig
    uav: Any  # UavControllerNodeConfig
    mission: MissionConfig | None  # the scenario's mission (ee_reference.source: scenario)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.reference.rig.arm.joints)


def default_config_files() -> list[Path]:
    from ..nodes.common import resolve_config_path

    return [resolve_config_path("twin.yaml", "config")]


def load_configs(files: Sequence[str | Path] | None = None, namespace: str = "") -> GraphConfigs:
    """The mocap, reference and UAV controller nodes' validated configurations from the ROS
    parameter files (default: the package's ``twin.yaml``; relative names also under the
    package's ``config/``). Inits rclpy for the parameter binding if it is not (no executor,
    nothing spins) and shuts it down again. ConfigError for an invalid file or value."""
    import rclpy

    from ..nodes.common import resolve_config_path
    from ..nodes.graph import node_config
    from ..nodes.mocap_node import MocapNodeConfig
    from ..nodes.reference_node import ReferenceNodeConfig, load_mission
    from ..nodes.uav_controller_node import UavControllerNodeConfig

    paths = (default_config_files() if not files else
             [resolve_config_path(str(f), "config") for f in files])
    started = not rclpy.ok()
    if started:
        rclpy.init(args=[])
    try:
        mocap = node_config(MocapNodeConfig, "mocap", paths, namespace)
        reference = node_config(ReferenceNodeConfig, "reference", paths, namespace)
        uav = node_config(UavControllerNodeConfig, "uav_controller", paths, namespace)
    finally:
        if started:
            rclpy.try_shutdown()
    mission = (load_mission(reference.ee_reference)
               if reference.ee_reference.source == "scenario" else None)
    return GraphConfigs(tuple(paths), mocap, reference, uav, mission)


# -- helpers ---------------------------------------------------------------------------------


def quat_angle(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> float:
    """The angle (rad, in [0, π]) of the rotation between two unit quaternions; q ≡ −q."""
    a = np.asarray(a_wxyz, dtype=float)
    d = quat_multiply(np.array([a[0], -a[1], -a[2], -a[3]]), np.asarray(b_wxyz, dtype=float))
    return 2.0 * math.atan2(float(np.linalg.norm(d[1:])), abs(float(d[0])))


def _norm(v: np.ndarray) -> float:
    return math.sqrt(float(v @ v))


def _euler(quat_wxyz: np.ndarray) -> np.ndarray:
    return R_to_euler_zxy(quat_to_R(quat_wxyz))


class _Errors:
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


# -- stage 1: the MOCAP filter ---------------------------------------------------------------

MAX_SUBSET_POSES = 4
"""Poses in a row without recorded odometry whose every subset is tried (more: all or none)."""


def _set_filter_mean(filt: MocapFilter, sample: Any) -> None:
    """Put a recorded odometry's state (stamp, p, v, q, ω) into the filter; its covariances stay
    (they depend on the sample times only). MocapFilter has no public setter for this."""
    filt._stamp_s = sample.stamp_s
    filt._x_pos = np.vstack([sample.p_W_B, sample.v_W_B])
    filt._quat = np.asarray(sample.quat_W_B_wxyz, dtype=float).copy()
    filt._omega_B = np.asarray(sample.omega_B, dtype=float).copy()


def _odom_errors(est: Any, sample: Any) -> dict[str, float]:
    return {"position_m": _norm(est.p_W_B - sample.p_W_B),
            "velocity_m_s": _norm(est.v_W_B - sample.v_W_B),
            "attitude_rad": quat_angle(est.quat_W_B_wxyz, sample.quat_W_B_wxyz),
            "body_rate_rad_s": _norm(est.omega_B - sample.omega_B)}


def _odom_score(e: Mapping[str, float]) -> float:
    return (e["position_m"] / 1e-3 + e["velocity_m_s"] / 1e-2 + e["attitude_rad"] / 1e-2
            + e["body_rate_rad_s"] / 1e-1)


def _subsets(n: int) -> list[tuple[bool, ...]]:
    """Which of ``n`` poses the node had: all first, then every subset (or only none)."""
    if n == 0:
        return [()]
    if n > MAX_SUBSET_POSES:
        return [(True,) * n, (False,) * n]
    out = [tuple(bool(m >> i & 1) for i in range(n)) for m in range((1 << n) - 1, -1, -1)]
    return out


def mocap_stage(cfg: Any, poses: Stream, odom: Stream, t0_ns: int) -> StageResult:
    """Recorded ``mocap/pose`` through the mocap node's filter vs the recorded ``odom``, one
    pose at a time from the recorded odometry before it."""
    from ..nodes.common import s_to_stamp

    result = StageResult("mocap", "mocap/pose → MocapFilter (from the previous recorded odom) "
                                  "vs odom, matched by stamp", 0, 0)
    if not len(poses):
        result.notes.append("no mocap/pose recorded")
        return result
    odom_at = dict(zip(odom.stamp_ns, odom.values, strict=True))
    first_pose_ns, last_pose_ns = poses.stamp_ns[0], poses.stamp_ns[-1]

    def key(stamp: float) -> int:  # the stamp the node gives the odometry of this pose
        return stamp_ns(s_to_stamp(stamp))

    pose_keys = [key(v[0]) for v in poses.values]
    # events in stamp order: poses, and odometry of poses the bag lacks (resynchronized to)
    events = [(k, 0, v) for k, v in zip(pose_keys, poses.values, strict=True)]
    pose_key_set = set(pose_keys)
    events += [(k, 1, v) for k, v in odom_at.items()
               if k not in pose_key_set and first_pose_ns <= k <= last_pose_ns]
    events.sort(key=lambda e: (e[0], e[1]))
    # the node's filter may have run before the bag's first pose (a trimmed bag, a recorder
    # started late), and its state then is unknown: the first seconds are not compared
    warmup_end_ns = first_pose_ns + int(MOCAP_WARMUP_S * NS)
    result.notes.append(f"the first {MOCAP_WARMUP_S:g} s of poses are not compared (the "
                        "filter's state before the bag is unknown)")
    errors = _Errors(t0_ns, {"position_m": "m", "velocity_m_s": "m/s",
                             "attitude_rad": "rad", "body_rate_rad_s": "rad/s"})
    counters: Counter[str] = Counter()
    filt = MocapFilter(cfg.filter)
    pending: list[tuple] = []  # poses since the last recorded odometry, without their own
    for k, kind, value in events:
        if kind == 1:  # the node had a pose the bag lacks: take its odometry
            counters["odometry without a pose in the bag (resynchronized)"] += 1
            for pose in pending:  # what came before it no longer matters
                filt.update(*pose)
            pending = []
            _set_filter_mean(filt, value)
            continue
        recorded = odom_at.get(k)
        if recorded is None:
            pending.append(value)
            continue
        best = None
        for subset in _subsets(len(pending)):
            trial = copy.deepcopy(filt)
            for use, pose in zip(subset, pending, strict=True):
                if use:
                    trial.update(*pose)
            if not trial.update(*value).accepted:
                continue
            e = _odom_errors(trial.estimate(), recorded)
            score = _odom_score(e)
            if best is None or score < best[0]:
                best = (score, trial, e, subset)
            if score <= _GOOD_ENOUGH:
                break
        if best is None:  # the filter rejects the pose the node accepted
            counters["odometry of a pose the filter rejects"] += 1
            if warmup_end_ns <= k:
                result.recorded += 1
            filt.update(*value)
        else:
            _, filt, e, subset = best
            counters["poses the node did not have"] += subset.count(False)
            if k >= warmup_end_ns:
                result.recorded += 1
                errors.add(k, **e)
        pending = []
        _set_filter_mean(filt, recorded)
    result.compared = len(errors.values["position_m"])
    result.errors = errors.stats()
    result.counts.update(counters)
    result.counts.update({f"rejected: {k}": v for k, v in filt.rejected.items() if v})
    return result


# -- stage 2: the NSB reference generator ----------------------------------------------------


def _set_nsb_state(nsb: NsbGenerator, xi: np.ndarray, xi_dot: np.ndarray,
                   xi_ddot: np.ndarray) -> None:
    """Put the generator's reference state ξ_d, ξ̇_d, ξ̈_d (copies) in place: NsbGenerator has no
    public setter (only reset(q), at rest), and one step from a recorded state is the check."""
    nsb._xi = xi.copy()
    nsb._xi_dot = xi_dot.copy()
    nsb._xi_ddot = xi_ddot.copy()


def _nsb_state(uav: Any, arm: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (np.concatenate([uav.p_W, [uav.psi], arm.eta]),
            np.concatenate([uav.v_W, [uav.psi_dot], arm.eta_dot]),
            np.concatenate([uav.a_W, [uav.psi_ddot], arm.eta_ddot]))


def reference_stage(cfgs: GraphConfigs, s: Mapping[str, Stream], t0_ns: int) -> StageResult:
    """One NSB step per recorded tick from the previous tick's recorded reference, on the
    recorded odometry and joint states, vs the recorded references."""
    rc = cfgs.reference
    result = StageResult("reference", "odom + joint_states + mission → NsbGenerator (one step "
                                      "from the previous recorded reference) vs reference/uav, "
                                      "reference/arm, reference/ee_desired", 0, 0)
    rig = RigModel(rc.rig)
    nsb = NsbGenerator(rc.nsb, rig)
    dt = 1.0 / rc.rate_hz
    back_ns = int(max(rc.state_timeout_s, 0.3) * NS)
    odom, joints, uav, arm = s["odom"], s["joint_states"], s["reference/uav"], s["reference/arm"]
    ee_des = s.get("reference/ee_desired") or Stream("reference/ee_desired")
    start = s.get("mission/start") or Stream("mission/start")
    arm_by_stamp = dict(zip(arm.stamp_ns, arm.values, strict=True))
    ee_by_stamp = dict(zip(ee_des.stamp_ns, ee_des.values, strict=True))
    ticks = [(st, u) for st, u in zip(uav.stamp_ns, uav.values, strict=True)
             if st in arm_by_stamp]
    result.recorded = max(len(ticks) - 1, 0)
    if len(uav) != len(ticks):
        result.counts["reference/uav without reference/arm"] = len(uav) - len(ticks)
    if not ticks:
        result.notes.append("no reference ticks recorded")
        return result

    start_ns = start.stamp_ns[0] if len(start) else None
    start_s = start.values[0] if len(start) else None
    start_recv_ns = start.recv_ns[0] if len(start) else None
    hold = next((p for st, p in zip(ee_des.stamp_ns, ee_des.values, strict=True)
                 if start_ns is None or st < start_ns), None)
    if hold is None:
        i, j = odom.stamped_by(ticks[0][0]), joints.stamped_by(ticks[0][0])
        if i is not None and j is not None:
            o = odom.values[i]
            hold = rig.fk(np.concatenate([o.p_W_B, _euler(o.quat_W_B_wxyz), joints.values[j][1]]))
            result.notes.append("hold point estimated from the first tick's state (no "
                                "reference/ee_desired before the mission start)")
    source = rc.ee_reference.source
    mission = (MissionTrajectory(cfgs.mission, hold)
               if source == "scenario" and cfgs.mission is not None and start_ns is not None
               and hold is not None else None)
    ee_topic = s.get("reference/ee") or Stream("reference/ee")
    ee_model = InputModel(ee_topic, back_ns)
    if source == "topic" and not len(ee_topic):
        result.notes.append("ee_reference.source is topic but reference/ee is not recorded: "
                            "the hold point is used")

    def ee_candidates(t_ns: int, t_s: float) -> list[tuple[np.ndarray, np.ndarray]]:
        zero = np.zeros(3)
        if mission is not None and t_ns >= start_ns:
            p, v, _ = mission.sample(t_s - start_s)
            out = [(p, v)]
            if t_ns <= start_recv_ns + back_ns:  # the node may not have had the start yet
                out.append((hold, zero))
            return out
        if source == "topic" and len(ee_topic):
            out = []
            for i in ee_model.candidates(t_ns):
                ref = ee_topic.values[i]
                fresh = t_s - ref.stamp_s <= rc.ee_reference.timeout_s
                out.append((ref.p_W, ref.v_W if fresh else zero))
            if out:
                return out
        return [(hold, zero)] if hold is not None else []

    odom_model, joint_model = InputModel(odom, back_ns), InputModel(joints, back_ns)
    search = _Searcher(_GOOD_ENOUGH)
    euler_cache: dict[int, np.ndarray] = {}
    errors = _Errors(t0_ns, {"uav_position_m": "m", "uav_velocity_m_s": "m/s",
                             "uav_acceleration_m_s2": "m/s²", "yaw_rad": "rad",
                             "arm_position_rad": "rad", "arm_velocity_rad_s": "rad/s",
                             "arm_acceleration_rad_s2": "rad/s²", "ee_desired_m": "m"})
    counters: Counter[str] = Counter()
    warmup_ns = max(odom.stamp_ns[0] if len(odom) else 0,
                    joints.stamp_ns[0] if len(joints) else 0) + back_ns
    for (prev_ns, prev_uav), (t_ns, rec_uav) in zip(ticks, ticks[1:], strict=False):
        if t_ns < warmup_ns:  # the node's inputs may be older than the bag
            counters["ticks before the inputs in the bag (not compared)"] += 1
            result.recorded -= 1
            continue
        rec_arm = arm_by_stamp[t_ns]
        t_s = rec_uav.stamp_s
        if t_ns - prev_ns > 1.5 * dt * NS:
            counters["tick intervals longer than 1.5 periods"] += 1
        xi, xi_dot, xi_ddot = _nsb_state(prev_uav, arm_by_stamp[prev_ns])
        odom_c, joint_c = odom_model.candidates(t_ns), joint_model.candidates(t_ns)
        ee_c = ee_candidates(t_ns, t_s)
        if not odom_c or not joint_c or not ee_c:
            counters["ticks without an input in the bag"] += 1
            continue

        def trial(choice: tuple[int, ...], ee_c: list = ee_c,
                  state: tuple = (xi, xi_dot, xi_ddot), rec: tuple = (rec_uav, rec_arm)
                  ) -> tuple:
            io, ij, ie = choice
            rec_uav, rec_arm = rec
            if io not in euler_cache:
                euler_cache[io] = _euler(odom.values[io].quat_W_B_wxyz)
            o = odom.values[io]
            q = np.concatenate([o.p_W_B, euler_cache[io], joints.values[ij][1]])
            p_ed, v_ed = ee_c[ie]
            _set_nsb_state(nsb, *state)
            ref = nsb.step(dt, q, p_ed, v_ed)
            score = (_norm(ref.v_W_Bd - rec_uav.v_W) + abs(ref.psi_dot_d - rec_uav.psi_dot)
                     + _norm(ref.eta_dot_d - rec_arm.eta_dot))
            return score, ref, p_ed

        choice, score, ref, p_ed = search((odom_c, joint_c, range(len(ee_c))), trial)
        if score <= _GOOD_ENOUGH:  # an inexact match says nothing about the node's inputs
            odom_model.decide(t_ns, choice[0])
            joint_model.decide(t_ns, choice[1])
        if choice[:2] != (odom_c[0], joint_c[0]):
            counters["ticks whose inputs were not the likeliest"] += 1
        errors.add(t_ns,
                   uav_position_m=_norm(ref.p_W_Bd - rec_uav.p_W),
                   uav_velocity_m_s=_norm(ref.v_W_Bd - rec_uav.v_W),
                   uav_acceleration_m_s2=_norm(ref.a_W_Bd - rec_uav.a_W),
                   yaw_rad=abs(wrap_angle(ref.psi_d - rec_uav.psi)),
                   arm_position_rad=float(np.max(np.abs(ref.eta_d - rec_arm.eta))),
                   arm_velocity_rad_s=float(np.max(np.abs(ref.eta_dot_d - rec_arm.eta_dot))),
                   arm_acceleration_rad_s2=float(np.max(np.abs(ref.eta_ddot_d
                                                               - rec_arm.eta_ddot))))
        rec_ee = ee_by_stamp.get(t_ns)
        if rec_ee is not None:
            errors.add(t_ns, ee_desired_m=_norm(p_ed - rec_ee))
    result.compared = len(errors.values["uav_position_m"])
    result.errors = errors.stats()
    result.counts.update(counters)
    if search.shortcuts:
        result.counts["ticks not searched (a run of unreproduced ones)"] = search.shortcuts
    if start_ns is None:
        result.notes.append("no mission/start recorded: the hold point throughout")
    return result


# -- stage 3: the UAV position loop ----------------------------------------------------------


@dataclass(frozen=True)
class _Setpoint:
    stamp_ns: int
    stamp_s: float
    recv_ns: int
    quat: np.ndarray
    thrust_N: float


def flight_setpoints(s: Mapping[str, Stream]) -> tuple[list[_Setpoint], int | None, int]:
    """(setpoints in stamp order, index of the first flying one or None, index past the last
    flying one): flying from the mission start (a non-zero thrust up to START_EARLY_NS before
    it) to the first zero-thrust setpoint or gap longer than FLIGHT_GAP_S."""
    att, thrust = s["setpoint/attitude"], s["setpoint/thrust"]
    att_by_stamp = dict(zip(att.stamp_ns, att.values, strict=True))
    points = [_Setpoint(st, st * 1e-9, r, att_by_stamp[st], f)
              for st, r, f in zip(thrust.stamp_ns, thrust.recv_ns, thrust.values, strict=True)
              if st in att_by_stamp]
    start = s.get("mission/start")
    if start is None or not len(start):
        return points, None, len(points)
    start_ns = start.stamp_ns[0]
    first = next((i for i, p in enumerate(points)
                  if p.stamp_ns >= start_ns or (p.stamp_ns >= start_ns - START_EARLY_NS
                                                and p.thrust_N != 0.0)), None)
    if first is None:
        return points, None, len(points)
    end = len(points)
    for i in range(first + 1, len(points)):
        if points[i].thrust_N == 0.0 or \
                points[i].stamp_ns - points[i - 1].stamp_ns > FLIGHT_GAP_S * NS:
            end = i
            break
    return points, first, end


def _uav_step(ctl: UavPositionController, dt: float, t_s: float, odom: Any, ref: Any,
              ref_timeout_s: float, euler: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
    """One tick of the node's position loop: (attitude quaternion, thrust N); ``euler``: the
    odometry's Euler angles, if already known."""
    if t_s - ref.stamp_s <= ref_timeout_s:
        p_d, v_d, a_d = ref.p_W, ref.v_W, ref.a_W
    else:  # the node holds a stale reference at rest
        p_d, v_d, a_d = ref.p_W, np.zeros(3), np.zeros(3)
    age = max(0.0, t_s - odom.stamp_s)
    p = odom.p_W_B + odom.v_W_B * age
    if euler is None:
        euler = _euler(odom.quat_W_B_wxyz)
    cmd = ctl.step(dt, p, odom.v_W_B, euler, p_d, v_d, a_d, ref.psi)
    return R_to_quat(euler_zxy_to_R(cmd.roll_d, cmd.pitch_d, cmd.yaw_d)), cmd.thrust_N


def _idle_quat(odom: Any | None) -> np.ndarray:
    yaw = 0.0 if odom is None else float(_euler(odom.quat_W_B_wxyz)[2])
    return R_to_quat(euler_zxy_to_R(0.0, 0.0, yaw))


def _estimate_values(values: Mapping[str, float]) -> tuple[float, np.ndarray] | None:
    if "m_hat_kg" not in values:
        return None
    return values["m_hat_kg"], np.array([values.get(f"Fq_hat_{a}_N", 0.0) for a in "xyz"])


ESTIMATES_EVERY = 5
"""The UAV controller publishes its estimates on every 5th published setpoint tick."""
PAIRING_WINDOW = 10
"""Estimates over which the pairing offset is taken (a dropped message shifts it)."""


def pair_estimates(points: Sequence[_Setpoint], est: Stream
                   ) -> dict[int, tuple[float, np.ndarray]]:
    """{setpoint index: (m̂, F̂_q)} of the recorded estimates, each on the published tick whose
    step it follows. The estimates carry no stamp, and under load the recorder receives them
    out of step with the setpoints; but they come on every 5th published tick, in order, and
    never before their tick: the k-th estimate is on the (k + offset)-th tick of that phase,
    the offset being the smallest that no estimate of the next few contradicts."""
    parsed = [(r, _estimate_values(v)) for r, v in zip(est.recv_ns, est.values, strict=True)]
    parsed = [(r, v) for r, v in parsed if v is not None]
    if not parsed or not points:
        return {}
    stamps = [p.stamp_ns for p in points]
    latest = [bisect.bisect_right(stamps, r) - 1 for r, _ in parsed]  # stamp ≤ receive time
    votes = Counter(i % ESTIMATES_EVERY for i in latest if i >= 0)
    phase = votes.most_common(1)[0][0] if votes else 0
    ticks = [i for i in range(len(points)) if i % ESTIMATES_EVERY == phase]
    tick_stamps = [stamps[i] for i in ticks]
    offsets = [bisect.bisect_right(tick_stamps, r) - 1 - k for k, (r, _) in enumerate(parsed)]
    out: dict[int, tuple[float, np.ndarray]] = {}
    for k, (_, values) in enumerate(parsed):
        n = k + min(offsets[k:k + PAIRING_WINDOW])
        if 0 <= n < len(ticks):
            out[ticks[n]] = values
    return out


ATTITUDE_EXACT_RAD = 1e-5
"""An attitude setpoint reproduced this well came from the inputs tried (float rounding of the
tick time aside)."""
THRUST_EXACT_N = 1e-5
"""A thrust reproduced this well ends the search of the unpublished ticks' inputs: their times
are only known to within the loop's jitter (≈0.1 ms), which leaves ~1e-6 N."""
MAX_UNPUBLISHED_STEPS = 200
"""Controller steps tried for the unpublished ticks of one interval."""


def _snapshot(obj: Any) -> Any:
    """A copy of a controller that its next steps cannot change: its attributes, with every
    array copied (a full deepcopy costs ten times more, and the configuration is frozen)."""
    c = copy.copy(obj)
    for k, v in vars(c).items():
        if isinstance(v, np.ndarray):
            setattr(c, k, v.copy())
    return c


def _modelled(stream: Stream, times: Sequence[int], hi: int, latency_ns: int,
              lo: int | None) -> list[int]:
    """The input index at each of ``times`` with the given latency, within [lo, hi]."""
    out = []
    for t in times:
        i = stream.stamped_by(t - latency_ns)
        i = hi if i is None else min(i, hi)
        out.append(i if lo is None else max(i, lo))
    return out


def _best_unpublished(ctl: Any, times: Sequence[int], streams: Sequence[Stream],
                      previous: tuple[int, ...] | None, current: tuple[int, ...],
                      latency_ns: Sequence[int], step: Callable[[Any, int, tuple], None],
                      final: Callable[[Any], tuple], good_enough: float) -> tuple:
    """The inputs of the unpublished ticks at ``times`` (between a published tick with inputs
    ``previous``, None when not known, and one with ``current``) that best reproduce the
    published tick: ``final(state)`` returns (score, …) and this returns (score, …, state).

    Every input index is between the two published ticks' and never older than at the tick
    before; the sequences are walked depth first from the latency model's (this tick's latency)
    outwards, sharing the steps of common prefixes, up to MAX_UNPUBLISHED_STEPS steps; the
    latency model's alone when ``previous`` is not known."""
    n = len(times)
    lows = previous if previous is not None else (None,) * len(streams)
    model = [_modelled(s, times, hi, lat, lo) for s, hi, lat, lo
             in zip(streams, current, latency_ns, lows, strict=True)]
    best: list[tuple | None] = [None]
    budget = [MAX_UNPUBLISHED_STEPS]

    def leaf(state: Any) -> None:
        result = final(state)
        if best[0] is None or result[0] < best[0][0]:
            best[0] = (*result, state)

    if previous is None or n == 0:
        state = _snapshot(ctl)
        for k, t in enumerate(times):
            step(state, t, tuple(m[k] for m in model))
        leaf(state)
        return best[0]
    his = [[min(hi, max(lo, s.stamped_by(t) if s.stamped_by(t) is not None else lo))
            for t in times] for s, lo, hi in zip(streams, previous, current, strict=True)]

    def walk(k: int, state: Any, last: tuple[int, ...]) -> None:
        if k == n:
            leaf(_snapshot(state))
            return
        options = list(itertools.product(*(range(lo, max(h[k], lo) + 1)
                                           for lo, h in zip(last, his, strict=True))))
        options.sort(key=lambda o: sum(abs(o[d] - model[d][k]) for d in range(len(o))))
        for option in options:
            if budget[0] <= 0 or (best[0] is not None and best[0][0] <= good_enough):
                return
            budget[0] -= 1
            child = _snapshot(state)
            step(child, times[k], option)
            walk(k + 1, child, option)

    walk(0, ctl, tuple(previous))
    return best[0]


def uav_stage(cfgs: GraphConfigs, s: Mapping[str, Stream], t0_ns: int,
              resync: bool = True) -> StageResult:
    """The position loop at every tick on the recorded odometry and UAV reference vs the
    recorded setpoints and estimates."""
    uc = cfgs.uav
    result = StageResult("uav", "odom + reference/uav → UavPositionController at "
                                f"{uc.rate_hz:g} Hz vs setpoint/attitude, setpoint/thrust, "
                                "estimates", 0, 0)
    dt = 1.0 / uc.rate_hz
    every = uc.log_every_n_ticks
    timeout = uc.reference_timeout_s
    back_ns = int(max(uc.odometry_timeout_s, uc.reference_timeout_s) * NS)
    odom, refs = s["odom"], s["reference/uav"]
    est = s.get("estimates") or Stream("estimates")
    points, first, end = flight_setpoints(s)
    errors = _Errors(t0_ns, {"thrust_N": "N", "attitude_rad": "rad", "m_hat_kg": "kg",
                             "Fq_hat_N": "N", "idle_thrust_N": "N", "idle_attitude_rad": "rad"})
    counters: Counter[str] = Counter()
    odom_model, ref_model = InputModel(odom, back_ns), InputModel(refs, back_ns)
    eulers = [_euler(o.quat_W_B_wxyz) for o in odom.values]
    search = _Searcher(ATTITUDE_EXACT_RAD)

    # idle setpoints (before the flight): zero thrust, level at the vehicle's yaw
    warmup_ns = (odom.stamp_ns[0] + back_ns) if len(odom) else None
    for p in points[: first if first is not None else len(points)]:
        if warmup_ns is None or p.stamp_ns < warmup_ns:
            counters["idle setpoints before the odometry in the bag"] += 1
            continue
        cands = odom_model.candidates(p.stamp_ns)
        angles = [(quat_angle(_idle_quat(odom.values[i]), p.quat), i) for i in cands]
        angle, i = min(angles) if angles else (quat_angle(_idle_quat(None), p.quat), None)
        errors.add(p.stamp_ns, idle_thrust_N=abs(p.thrust_N), idle_attitude_rad=angle)
    if first is None:
        result.notes.append("no flight: " + ("no mission/start recorded" if not len(
            s.get("mission/start") or []) else "no setpoint after the mission start"))
        result.errors = errors.stats()
        return result
    start_s = s["mission/start"].values[0]
    result.recorded = end - first

    est_at = pair_estimates(points, est)
    if len(est) and not est_at:
        result.notes.append("the estimates could not be paired with setpoints")

    ctl = UavPositionController(uc.controller, uc.gravity_m_s2)
    known = first > 0  # idle ticks recorded before the flight: the estimates start at m̂(0)
    if not known:
        result.notes.append("the bag starts in flight: compared from the first recorded "
                            "estimates on")
    previous: tuple[int, int] | None = None  # inputs of the previous published tick, if known
    for j in range(first, end):
        p = points[j]
        times: list[int] = []  # the unpublished (flying) ticks before this one
        if j > 0:
            prev = points[j - 1]  # the loop's deadlines are even; late ticks catch up
            span = p.stamp_ns - prev.stamp_ns
            times = [t for t in (prev.stamp_ns + span * k // every for k in range(1, every))
                     if j > first or t * 1e-9 >= start_s]
        if not known:
            if j in est_at:
                ctl.m_hat, ctl.Fq_hat = est_at[j][0], est_at[j][1].copy()
                known = True
            continue
        odom_c, ref_c = odom_model.candidates(p.stamp_ns), ref_model.candidates(p.stamp_ns)
        if not odom_c or not ref_c:
            counters["ticks without an input in the bag"] += 1
            previous = None
            continue

        # 1. this tick's inputs, by the attitude: the direction of m̂·a − F̂_q does not depend
        # on the m̂ that the unpublished ticks leave
        def by_attitude(choice: tuple[int, ...], p: _Setpoint = p,
                        ctl: UavPositionController = ctl) -> tuple:
            q, _ = _uav_step(_snapshot(ctl), dt, p.stamp_s, odom.values[choice[0]],
                             refs.values[choice[1]], timeout, eulers[choice[0]])
            return (quat_angle(q, p.quat),)

        choice, e_q = search((odom_c, ref_c), by_attitude)
        exact = e_q <= ATTITUDE_EXACT_RAD
        if exact:
            odom_model.decide(p.stamp_ns, choice[0])
            ref_model.decide(p.stamp_ns, choice[1])
        else:
            counters["ticks whose inputs are not in the bag"] += 1
        if choice != (odom_c[0], ref_c[0]):
            counters["ticks whose inputs were not the likeliest"] += 1

        # 2. the unpublished ticks' inputs, by the thrust: between the previous published
        # tick's and this one's, never older than at the tick before
        latency = (p.stamp_ns - odom.stamp_ns[choice[0]], p.stamp_ns - refs.stamp_ns[choice[1]])

        def unpublished(state: UavPositionController, t_ns: int, inputs: tuple) -> None:
            _uav_step(state, dt, t_ns * 1e-9, odom.values[inputs[0]], refs.values[inputs[1]],
                      timeout, eulers[inputs[0]])

        def published(state: UavPositionController, p: _Setpoint = p,
                      choice: tuple = choice) -> tuple:
            q, f = _uav_step(state, dt, p.stamp_s, odom.values[choice[0]],
                             refs.values[choice[1]], timeout, eulers[choice[0]])
            e_f, e_q = abs(f - p.thrust_N), quat_angle(q, p.quat)
            return e_f + 10.0 * e_q, e_f, e_q

        _, e_f, e_q, ctl = _best_unpublished(ctl, times, (odom, refs),
                                             previous if exact else None, choice, latency,
                                             unpublished, published, THRUST_EXACT_N)
        previous = choice if exact else None
        errors.add(p.stamp_ns, thrust_N=e_f, attitude_rad=e_q)
        if j in est_at:
            m_hat, fq = est_at[j]
            errors.add(p.stamp_ns, m_hat_kg=abs(ctl.m_hat - m_hat),
                       Fq_hat_N=_norm(ctl.Fq_hat - fq))
            if resync:
                ctl.m_hat, ctl.Fq_hat = m_hat, fq.copy()
    result.compared = len(errors.values["thrust_N"])
    result.errors = errors.stats()
    result.counts.update(counters)
    if search.shortcuts:
        result.counts["ticks not searched (a run of unreproduced ones)"] = search.shortcuts
    result.counts["idle setpoints"] = first
    result.counts["setpoints after the flight"] = len(points) - end
    if not len(est):
        result.notes.append("no estimates recorded: m̂, F̂_q not compared")
    result.notes.append("m̂, F̂_q resynchronized to each recorded estimate" if resync else
                        "m̂, F̂_q free-running from m̂(0)")
    return result


# -- the evaluation --------------------------------------------------------------------------

_STAGE_TOPICS = {
    "mocap": (("mocap/pose", "odom"), ()),
    "reference": (("odom", "joint_states", "reference/uav", "reference/arm"),
                  ("reference/ee_desired", "mission/start", "reference/ee")),
    "uav": (("odom", "reference/uav", "setpoint/attitude", "setpoint/thrust", "mission/start"),
            ("estimates",)),
}


def evaluate(bag: str | Path, config_files: Sequence[str | Path] | None = None,
             namespace: str = "", stages: Sequence[str] = STAGES,
             resync: bool = True,
             progress: bool | None = False) -> Evaluation:
    """Replay ``bag`` through the core, stage by stage (see the module docstring).

    ``config_files``: the graph's ROS parameter files (default: the package's twin.yaml);
    ``namespace``: the graph's namespace in the bag's topic names. Raises BagError (a missing
    bag or topic, a truncated file) and ConfigError (an invalid parameter file).
    """
    unknown = [st for st in stages if st not in STAGES]
    if unknown:
        raise ValueError(f"unknown stages {unknown}; expected some of {list(STAGES)}")
    cfgs = load_configs(config_files, namespace)
    required = sorted({t for st in stages for t in _STAGE_TOPICS[st][0]})
    optional = sorted({t for st in stages for t in _STAGE_TOPICS[st][1]} - set(required))
    streams = read_streams(bag, namespace, required + optional, required, cfgs.joint_names,
                           progress, "evaluating: reading bag")
    start = streams.get("mission/start")
    if start is not None and len(start):
        t0_ns, start_s = start.stamp_ns[0], start.values[0]
    else:
        firsts = [st.recv_ns[0] for st in streams.values() if len(st)]
        t0_ns, start_s = (min(firsts) if firsts else 0), None
    results: dict[str, StageResult] = {}
    for st in stages:
        if st == "mocap":
            results[st] = mocap_stage(cfgs.mocap, streams["mocap/pose"], streams["odom"], t0_ns)
        elif st == "reference":
            results[st] = reference_stage(cfgs, streams, t0_ns)
        else:
            results[st] = uav_stage(cfgs, streams, t0_ns, resync)
        invalid = {t: streams[t].invalid for t in _STAGE_TOPICS[st][0] if streams[t].invalid}
        if invalid:
            results[st].notes.append("messages the node ignores (not finite, joints "
                                     f"missing): {invalid}")
    return Evaluation(str(bag), namespace, tuple(str(f) for f in cfgs.files), t0_ns, start_s,
                      results)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aerial-manip-evaluate",
        description="Replay a bag of the graph through the core (MOCAP filter, NSB generator, "
                    "UAV position loop) and compare with the recorded odometry, references "
                    "and setpoints. Exit status 1 when outside the tolerances.")
    parser.add_argument("bag", help="rosbag2 directory")
    parser.add_argument("--config", action="append", default=[], metavar="FILE",
                        help="ROS parameter file of the graph (repeatable, later ones "
                             "override; default: twin.yaml)")
    parser.add_argument("--namespace", default="", help="namespace of the graph in the bag")
    parser.add_argument("--stages", default=",".join(STAGES),
                        help=f"comma-separated stages (default: {','.join(STAGES)})")
    parser.add_argument("--free-run", action="store_true",
                        help="do not resynchronize m̂, F̂_q to the recorded estimates")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    stages = [st.strip() for st in args.stages.split(",") if st.strip()]
    try:
        evaluation = evaluate(args.bag, args.config or None, args.namespace, stages,
                              not args.free_run, progress=None)
    except BagError as err:
        print(f"aerial-manip-evaluate: {err}", file=sys.stderr)
        return 1
    except ConfigError as err:
        print(f"aerial-manip-evaluate: invalid configuration: {err}", file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"aerial-manip-evaluate: {err}", file=sys.stderr)
        return 2
    print(evaluation.table())
    if args.json:
        Path(args.json).write_text(json.dumps(evaluation.to_dict(), indent=2) + "\n")
    return 1 if evaluation.within() else 0


if __name__ == "__main__":
    raise SystemExit(main())
