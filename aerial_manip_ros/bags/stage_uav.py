"""Stage ``uav`` of the evaluator: the position loop at every tick of the UAV controller node.

Recorded ``odom`` + ``reference/uav`` → :func:`~aerial_manip_ros.core.loops.uav_tick` (the
node's own tick, with :class:`~aerial_manip_ros.core.uav_control.UavPositionController`) at
every tick of the 200 Hz loop: the published ticks at the stamps of the recorded setpoints (every
``log_every_n_ticks``-th tick), the ``log_every_n_ticks − 1`` unpublished ones spread evenly
between them; idle (:func:`~aerial_manip_ros.core.loops.idle_setpoint`: zero thrust, level at the
vehicle's yaw) before the mission start, adapting from it on, until the flight ends (the first
zero-thrust setpoint after the start, or a gap of more than ``FLIGHT_GAP_S``: the landing).
Each tick takes the newest odometry predicted to the tick (p + v·age) and the newest reference
(held at rest once older than ``reference_timeout_s``). Thrust (N) and attitude (the angle
between the computed and the recorded quaternion, rad) are compared at the published ticks, m̂
and F̂_q with the recorded ``estimates`` (on every 5th published tick, after that tick's
adaptation step; they carry no stamp and are paired by their order, see
:func:`pair_estimates`). With ``resync`` (the default) m̂ and F̂_q are then set to the recorded
values (:meth:`~aerial_manip_ros.core.uav_control.UavPositionController.with_state`), so that
the unpublished ticks' inputs, which are only inferred, cannot make the estimates drift over a
long flight; without it they run free from m̂(0).

The inputs of a published tick are found by the attitude (the direction of m̂·a − F̂_q does not
depend on m̂), then those of the unpublished ticks before it by the thrust
(:func:`_best_unpublished`).
"""

from __future__ import annotations

import bisect
import itertools
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.loops import euler_of, idle_setpoint, uav_tick
from ..core.uav_control import UavControlState, UavPositionController
from .configs import GraphConfigs
from .inputs import InputModel, Searcher
from .results import Errors, StageResult, norm, quat_angle
from .streams import NS, Stream

FLIGHT_GAP_S = 1.0
"""A longer gap in the setpoints after the mission start ends the flight (landing)."""
START_EARLY_NS = 20_000_000
"""A non-zero setpoint up to this long before the mission start stamp is already flying (the
controller is set flying just before the start is stamped)."""


@dataclass(frozen=True)
class Setpoint:
    stamp_ns: int
    stamp_s: float
    recv_ns: int
    quat: np.ndarray
    thrust_N: float


def flight_setpoints(s: Mapping[str, Stream]) -> tuple[list[Setpoint], int | None, int]:
    """(setpoints in stamp order, index of the first flying one or None, index past the last
    flying one): flying from the mission start (a non-zero thrust up to START_EARLY_NS before
    it) to the first zero-thrust setpoint or gap longer than FLIGHT_GAP_S."""
    att, thrust = s["setpoint/attitude"], s["setpoint/thrust"]
    att_by_stamp = dict(zip(att.stamp_ns, att.values, strict=True))
    points = [Setpoint(st, st * 1e-9, r, att_by_stamp[st], f)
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


def _estimate_values(values: Mapping[str, float]) -> tuple[float, np.ndarray] | None:
    if "m_hat_kg" not in values:
        return None
    return values["m_hat_kg"], np.array([values.get(f"Fq_hat_{a}_N", 0.0) for a in "xyz"])


ESTIMATES_EVERY = 5
"""The UAV controller publishes its estimates on every 5th published setpoint tick."""
PAIRING_WINDOW = 10
"""Estimates over which the pairing offset is taken (a dropped message shifts it)."""


def pair_estimates(points: Sequence[Setpoint], est: Stream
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


def _copy(ctl: UavPositionController) -> UavPositionController:
    """A copy of a controller that its next steps cannot change."""
    return ctl.with_state(ctl.state())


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
        state = _copy(ctl)
        for k, t in enumerate(times):
            step(state, t, tuple(m[k] for m in model))
        leaf(state)
        return best[0]
    his = [[min(hi, max(lo, s.stamped_by(t) if s.stamped_by(t) is not None else lo))
            for t in times] for s, lo, hi in zip(streams, previous, current, strict=True)]

    def walk(k: int, state: Any, last: tuple[int, ...]) -> None:
        if k == n:
            leaf(_copy(state))
            return
        options = list(itertools.product(*(range(lo, max(h[k], lo) + 1)
                                           for lo, h in zip(last, his, strict=True))))
        options.sort(key=lambda o: sum(abs(o[d] - model[d][k]) for d in range(len(o))))
        for option in options:
            if budget[0] <= 0 or (best[0] is not None and best[0][0] <= good_enough):
                return
            budget[0] -= 1
            child = _copy(state)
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
    errors = Errors(t0_ns, {"thrust_N": "N", "attitude_rad": "rad", "m_hat_kg": "kg",
                             "Fq_hat_N": "N", "idle_thrust_N": "N", "idle_attitude_rad": "rad"})
    counters: Counter[str] = Counter()
    odom_model, ref_model = InputModel(odom, back_ns), InputModel(refs, back_ns)
    eulers = [euler_of(o) for o in odom.values]
    search = Searcher(ATTITUDE_EXACT_RAD)

    # idle setpoints (before the flight): zero thrust, level at the vehicle's yaw
    warmup_ns = (odom.stamp_ns[0] + back_ns) if len(odom) else None
    for p in points[: first if first is not None else len(points)]:
        if warmup_ns is None or p.stamp_ns < warmup_ns:
            counters["idle setpoints before the odometry in the bag"] += 1
            continue
        cands = odom_model.candidates(p.stamp_ns)
        angles = [(quat_angle(idle_setpoint(eulers[i]), p.quat), i) for i in cands]
        angle, i = min(angles) if angles else (quat_angle(idle_setpoint(None), p.quat), None)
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
                ctl = ctl.with_state(UavControlState(*est_at[j]))
                known = True
            continue
        odom_c, ref_c = odom_model.candidates(p.stamp_ns), ref_model.candidates(p.stamp_ns)
        if not odom_c or not ref_c:
            counters["ticks without an input in the bag"] += 1
            previous = None
            continue

        # 1. this tick's inputs, by the attitude: the direction of m̂·a − F̂_q does not depend
        # on the m̂ that the unpublished ticks leave
        def by_attitude(choice: tuple[int, ...], p: Setpoint = p,
                        ctl: UavPositionController = ctl) -> tuple:
            tick = uav_tick(_copy(ctl), dt, p.stamp_s, odom.values[choice[0]],
                            refs.values[choice[1]], timeout, eulers[choice[0]])
            return (quat_angle(tick.quat_W_Bd_wxyz, p.quat),)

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
            uav_tick(state, dt, t_ns * 1e-9, odom.values[inputs[0]], refs.values[inputs[1]],
                     timeout, eulers[inputs[0]])

        def published(state: UavPositionController, p: Setpoint = p,
                      choice: tuple = choice) -> tuple:
            tick = uav_tick(state, dt, p.stamp_s, odom.values[choice[0]],
                            refs.values[choice[1]], timeout, eulers[choice[0]])
            e_f = abs(tick.command.thrust_N - p.thrust_N)
            e_q = quat_angle(tick.quat_W_Bd_wxyz, p.quat)
            return e_f + 10.0 * e_q, e_f, e_q

        _, e_f, e_q, ctl = _best_unpublished(ctl, times, (odom, refs),
                                             previous if exact else None, choice, latency,
                                             unpublished, published, THRUST_EXACT_N)
        previous = choice if exact else None
        errors.add(p.stamp_ns, thrust_N=e_f, attitude_rad=e_q)
        if j in est_at:
            m_hat, fq = est_at[j]
            errors.add(p.stamp_ns, m_hat_kg=abs(ctl.m_hat - m_hat),
                       Fq_hat_N=norm(ctl.Fq_hat - fq))
            if resync:
                ctl = ctl.with_state(UavControlState(m_hat, fq))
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
