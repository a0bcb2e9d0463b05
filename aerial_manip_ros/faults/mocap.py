"""Fault cases: mocap — the mocap node against the MOCAP faults the twin plays.

Each case starts, in this process and in an rclpy context of its own (under a namespace of its
own, so that no other MOCAP in the domain reaches it), the mocap node with config/twin.yaml's
parameters, fed on ``mocap/pose`` by a MOCAP that plays the twin's: a timer that captures the
pose of a body flying a level circle (0.5 m radius at 0.5 m/s, nose along the path) at fixed
times, at the twin's MOCAP rate, with its noise model
(:func:`~..nodes.twin_node.mocap_measurement`) and latency from twin.yaml's ``mocap`` section,
through the twin's own :class:`~..nodes.twin_node.MocapFaults`, the fault injected with the
syntax of the twin's ``fault`` parameter. A moving body, not a hovering one: a velocity
differenced across a gap, or a frozen pose taken for the truth, only shows on a body that
moves.

The case records every odometry message the node publishes and its ``odometry`` diagnostics
status at 50 Hz, and checks them against what was sent and the truth at each pose's capture
time: odometry only of poses that were sent (never a prediction), of each pose that should pass
and of none that should not; no non-finite value ever (else it is "lost": it would reach the
motors through the controller); the position within :data:`POSITION_TOL_M` of the truth; the
velocity within :data:`VELOCITY_TOL_M_S` of it, except for :data:`SETTLE_S` after a
re-initialization (whose first odometry is at rest, σ = 1 m/s), and never that much faster than
the body; and the diagnostics :mod:`~..nodes.mocap_node` promises. The counts are exact, from
the stamps sent.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rclpy
import yaml
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.params import load
from ..nodes.cdr import decode_odometry
from ..nodes.common import (
    ERROR,
    OK,
    SENSOR_PUB_QOS,
    WARN,
    make_executor,
    resolve_config_path,
    ros_now_s,
    s_to_stamp,
)
from ..nodes.mocap_node import MocapNode
from ..nodes.msgs import quat_msg, yaw_quat
from ..nodes.twin_node import MocapFaults, MocapSimConfig, mocap_measurement, parse_fault
from .base import CaseContext, FaultCase, Outcome, expect, non_finite

RADIUS_M, RATE_RAD_S, HEIGHT_M = 0.5, 1.0, 1.0
"""The body's circle: radius, angular rate about z_W, height (speed RADIUS_M·RATE_RAD_S)."""
POSITION_TOL_M = 0.02
VELOCITY_TOL_M_S = 0.3
SETTLE_S = 0.25
"""After a re-initialization the velocity is checked only for not exceeding the body's speed
by more than VELOCITY_TOL_M_S, for this long (s)."""
WARM_S = 0.7
"""Streaming before the fault (s): the filter converged, the frame rate measured."""
DIAG_HZ = 50.0
_REINIT_VAR = 0.5  # m²/s²: a twist covariance this large is a (re-)initialization's (σ = 1)
_BENCHES = itertools.count()
_CATCH_UP = 4  # the node's subscription keeps 5 (SENSOR_QOS)
_ODOM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE)


def truth(t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p_W_B in m, v_W_B in m/s, q_W_B (w, x, y, z)) of the body at ``t_s`` (s)."""
    a = RATE_RAD_S * t_s
    p = np.array([RADIUS_M * math.cos(a), RADIUS_M * math.sin(a), HEIGHT_M])
    v = RADIUS_M * RATE_RAD_S * np.array([-math.sin(a), math.cos(a), 0.0])
    return p, v, yaw_quat(a + 0.5 * math.pi)


def _flatten(mapping: dict, prefix: str = "") -> list[Parameter]:
    out = []
    for key, value in mapping.items():
        name = f"{prefix}.{key}" if prefix else key
        out.extend(_flatten(value, name) if isinstance(value, dict)
                   else [Parameter(name, value=value)])
    return out


@dataclass
class Odom:
    """One odometry message as received, with the truth of its pose's capture."""

    stamp_s: float
    t_s: float  # capture time of its pose (s since the bench started), nan if not found
    p: np.ndarray
    v_W: np.ndarray
    var_v: float  # twist covariance of v_x (m²/s²)
    finite: bool  # False: not finite (or malformed, or its quaternion not a rotation)


@dataclass
class Diag:
    """The node's ``odometry`` diagnostics status at ``t_s`` (s since the bench started)."""

    t_s: float
    level: int
    message: str


class Bench:
    """The mocap node and its MOCAP in one context of their own (see the module docstring);
    a context manager that leaves nothing behind."""

    def __init__(self, context: CaseContext) -> None:
        self.context = context
        self.shift_m: Callable[[float], float] = lambda t_s: 0.0  # the MOCAP's x offset at t_s
        self.odoms: list[Odom] = []
        self.diags: list[Diag] = []
        self.injected_at_s = math.nan
        self._injected_after = 0  # how many poses had been sent at the injection
        self._sent: list[tuple[float, float]] = []  # (stamp, capture time) of each pose sent
        twin = yaml.safe_load(resolve_config_path("twin.yaml", "files").read_text())
        self.sim: MocapSimConfig = load(MocapSimConfig,
                                        twin["/**/twin"]["ros__parameters"]["mocap"],
                                        "twin.mocap")
        self.params: dict = twin["/**/mocap"]["ros__parameters"]
        self.faults = MocapFaults()
        self._rng = np.random.default_rng(self.sim.seed)
        self._nodes: list[Node] = []
        self._executor: Executor | None = None
        self._ctx = Context()
        self._next_capture = 0

    def __enter__(self) -> Bench:
        rclpy.init(context=self._ctx, domain_id=self.context.ros_domain_id)
        try:
            # a namespace of its own: no other MOCAP (a twin) in the domain reaches the node
            namespace = f"mocap_fault_{os.getpid()}_{next(_BENCHES)}"
            self.node = MocapNode(context=self._ctx, namespace=namespace,
                                  parameter_overrides=_flatten(self.params))
            self._nodes.append(self.node)
            self.probe = Node("mocap_fault_probe", context=self._ctx, namespace=namespace)
            self._nodes.append(self.probe)
            self._pub = self.probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_PUB_QOS)
            self.probe.create_subscription(Odometry, "odom", self._on_odom, _ODOM_QOS,
                                           raw=True)
            self._executor = make_executor("events", self._ctx)  # as the nodes run
            for node in self._nodes:
                self._executor.add_node(node)
            self._wait_matched()
            self.t0 = ros_now_s(self.probe)
            self.probe.create_timer(1.0 / self.sim.rate_hz, self._play)
            self.probe.create_timer(1.0 / DIAG_HZ, self._sample_diagnostics)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._executor is not None:
            self._executor.shutdown(timeout_sec=1.0)
        for node in self._nodes:
            node.destroy_node()
        self._ctx.try_shutdown()

    # -- the MOCAP, the records ----------------------------------------------------------------

    def _wait_matched(self, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not (self._pub.get_subscription_count() and self.node._pub.get_subscription_count()):
            if time.monotonic() > deadline:
                raise RuntimeError("the probe and the mocap node did not match in "
                                   f"{timeout_s:g} s")
            self._executor.spin_once(timeout_sec=0.01)

    def now_s(self) -> float:
        """s since the bench started, on the ROS clock."""
        return ros_now_s(self.probe) - self.t0

    def _play(self) -> None:
        """The MOCAP: capture k at t0 + k/rate_hz, published latency_s later. A late timer (a
        loaded host) catches up at once, as the twin's physics thread does, with at most
        :data:`_CATCH_UP` poses (what the node's subscription queues); older ones are lost
        frames, never sent."""
        period = 1.0 / self.sim.rate_hz
        due = math.floor((ros_now_s(self.probe) - self.sim.latency_s - self.t0) / period)
        for k in range(max(self._next_capture, due + 1 - _CATCH_UP), due + 1):
            self._capture(self.t0 + k * period)
        self._next_capture = max(self._next_capture, due + 1)

    def _capture(self, captured: float) -> None:
        t = captured - self.t0
        p, _, q = truth(t)
        p_m, q_m = mocap_measurement(p, q, self.sim, self._rng)
        sent = self.faults.apply(captured, p_m, q_m)
        if sent is None:
            return
        stamp, p_m, q_m = sent
        msg = PoseStamped()
        msg.header.stamp = s_to_stamp(stamp)
        msg.header.frame_id = self.sim.frame_id
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, p_m)
        msg.pose.orientation = quat_msg(q_m)
        self._pub.publish(msg)
        self._sent.append((stamp, t))

    def _capture_time(self, stamp_s: float) -> float:
        for sent, t in reversed(self._sent):
            if abs(sent - stamp_s) < 1e-5:
                return t
        return math.nan

    def _on_odom(self, raw: bytes) -> None:
        sample = decode_odometry(raw)  # None: malformed, non-finite or not a rotation
        if sample is None:
            self.odoms.append(Odom(math.nan, math.nan, np.full(3, math.nan),
                                   np.full(3, math.nan), math.nan, False))
            return
        self.odoms.append(Odom(sample.stamp_s, self._capture_time(sample.stamp_s),
                               sample.p_W_B, sample.v_W_B, float(sample.twist_covariance[0, 0]),
                               True))

    def _sample_diagnostics(self) -> None:
        (s,) = [s for s in self.node._diagnostics() if s.name == "odometry"]
        self.diags.append(Diag(self.now_s(), s.level[0], s.message))

    # -- the case's script ---------------------------------------------------------------------

    def run_until(self, t_s: float) -> None:
        """Spin until ``t_s`` (s since the start)."""
        while self.now_s() < t_s:
            self._executor.spin_once(timeout_sec=0.005)

    def inject(self, fault: str) -> None:
        """``fault`` as the twin's ``fault`` parameter takes it (target mocap)."""
        request = parse_fault(fault)
        if request.target != "mocap":
            raise ValueError(f"{fault}: not a MOCAP fault")
        self.faults.inject(request.name, request.arg, ros_now_s(self.probe))
        self.injected_at_s = self.now_s()
        self._injected_after = len(self._sent)

    # -- what it saw ---------------------------------------------------------------------------

    def lost(self) -> list[str]:
        return non_finite([0.0 if o.finite else math.nan for o in self.odoms],
                          "odometry message(s) (a NaN on its way to the motors)")

    def sent_since_injection(self) -> list[tuple[float, float]]:
        """(stamp, capture time) of the poses sent since the injection, in order."""
        return self._sent[self._injected_after:]

    def last_before_injection(self) -> tuple[float, float]:
        """(stamp, capture time) of the last pose sent before the injection."""
        return self._sent[self._injected_after - 1]

    def has_odometry(self, stamp_s: float) -> bool:
        return any(abs(o.stamp_s - stamp_s) < 1e-5 for o in self.odoms)

    def first_after(self, t_s: float) -> Odom | None:
        after = [o for o in self.odoms if o.t_s > t_s]
        return min(after, key=lambda o: o.t_s) if after else None

    def missing(self, t_from: float, t_to: float, but: tuple[float, ...] = ()) -> int:
        """How many poses captured in (t_from, t_to), other than those stamped ``but``, gave
        no odometry."""
        return sum(1 for stamp, t in self._sent if t_from < t < t_to
                   and not any(abs(stamp - b) < 1e-9 for b in but)
                   and not self.has_odometry(stamp))

    def errors(self, exempt: Callable[[float], bool] = lambda t: False) -> dict[str, float]:
        """The worst position and velocity errors (m, m/s) against the truth, and the worst
        excess of speed over the body's, over the odometry whose capture is not ``exempt``;
        and how many odometry messages are of no pose that was sent (a prediction)."""
        pos = vel = over = 0.0
        unsent = 0
        settle_until = -math.inf
        for o in self.odoms:
            if not o.finite:
                continue
            if math.isnan(o.t_s):
                unsent += 1
                continue
            if o.var_v > _REINIT_VAR:
                settle_until = o.t_s + SETTLE_S
            p, v, _ = truth(o.t_s)
            over = max(over, float(np.linalg.norm(o.v_W) - np.linalg.norm(v)))
            if exempt(o.t_s):
                continue
            p = p + np.array([self.shift_m(o.t_s), 0.0, 0.0])
            pos = max(pos, float(np.linalg.norm(o.p - p)))
            if o.t_s > settle_until:
                vel = max(vel, float(np.linalg.norm(o.v_W - v)))
        return {"position_error_m": pos, "velocity_error_m_s": vel, "overspeed_m_s": over,
                "odometry_of_no_pose": unsent}

    def seen(self, t_from: float, t_to: float, level: int, pattern: str) -> Diag | None:
        """The last diagnostics at ``level`` or above whose message matches the regular
        expression ``pattern``, in the interval."""
        found = [d for d in self.diags if t_from <= d.t_s <= t_to and d.level >= level
                 and re.search(pattern, d.message)]
        return found[-1] if found else None

    def streaming_after(self, t_s: float) -> Diag | None:
        return next((d for d in self.diags if d.t_s > t_s and d.level == OK
                     and d.message == "streaming"), None)

    def filter_counts(self) -> dict[str, int]:
        return self.node.filter.counters()


def _quote(d: Diag | None) -> str:
    return f"'{d.message}'" if d is not None else "nothing"


def _motion_checks(errors: dict[str, float]) -> list[tuple[bool, str]]:
    return [(errors["odometry_of_no_pose"] == 0,
             f"odometry only of poses sent, never predicted ({errors['odometry_of_no_pose']})"),
            (errors["position_error_m"] <= POSITION_TOL_M,
             f"position within {POSITION_TOL_M} m of the truth "
             f"(worst {errors['position_error_m']:.3f} m)"),
            (errors["velocity_error_m_s"] <= VELOCITY_TOL_M_S,
             f"velocity within {VELOCITY_TOL_M_S} m/s (worst "
             f"{errors['velocity_error_m_s']:.2f} m/s)"),
            (errors["overspeed_m_s"] <= VELOCITY_TOL_M_S,
             f"never {VELOCITY_TOL_M_S} m/s faster than the body (worst "
             f"{errors['overspeed_m_s']:.2f} m/s)")]


def _around(b: Bench) -> tuple[float, list[tuple[float, float]], Odom | None]:
    """The stamp of the last pose sent before the injection, the poses sent since, and the
    first odometry of a pose captured after that last one."""
    stamp, t = b.last_before_injection()
    return stamp, b.sent_since_injection(), b.first_after(t)


def _of(odom: Odom | None, stamp_s: float) -> bool:
    return odom is not None and abs(odom.stamp_s - stamp_s) < 1e-5


# -- the cases -------------------------------------------------------------------------------


def _dropout(seconds: float) -> Callable[[CaseContext], Outcome]:
    def run(context: CaseContext) -> Outcome:
        with Bench(context) as b:
            b.run_until(WARM_S)
            b.inject(f"mocap.dropout:{seconds:g}")
            t_in = b.injected_at_s
            b.run_until(t_in + seconds + 0.6)
            cfg = b.node.params.config.filter
            last, ((stamp, t), *_), first = _around(b)
            gap = stamp - last
            stale = b.seen(t_in, t + 0.05, ERROR, "^stale: no MOCAP pose for")
            counts = b.filter_counts()
            reinit = counts["initialized: gap longer than max_dt_s"]
            errors = b.errors()
            streaming = b.streaming_after(t)
            observed = (f"no odometry for {gap:.2f} s, {_quote(stale)}; resumed with the first "
                        f"pose, {'re-initialized at rest' if reinit else 'predicted across'}; "
                        f"worst velocity error {errors['velocity_error_m_s']:.2f} m/s")
            return expect(observed, [
                (stale is not None, "ERROR 'stale: no MOCAP pose for …'"),
                (_of(first, stamp), "odometry resumed with the first pose after the gap"),
                (reinit == int(gap > cfg.max_dt_s),
                 f"re-initialized if and only if the gap > max_dt_s ({cfg.max_dt_s:g} s)"),
                (b.missing(t_in, b.now_s() - 0.1) == 0, "odometry of every pose sent"),
                *_motion_checks(errors),
                (streaming is not None, "'streaming' again")],
                lost=b.lost(), gap_s=gap, **errors, **counts)
    return run


def _one_bad_pose(fault: str, reason: str) -> Callable[[CaseContext], Outcome]:
    def run(context: CaseContext) -> Outcome:
        with Bench(context) as b:
            b.run_until(WARM_S)
            b.inject(fault)
            t_in = b.injected_at_s
            b.run_until(t_in + 0.5)
            (bad, _), *_ = b.sent_since_injection()
            counts = b.filter_counts()
            errors = b.errors()
            warn = b.seen(t_in, t_in + 0.5, WARN, f"{reason} ×1")
            missing = b.missing(0.0, b.now_s() - 0.1, but=(bad,))
            observed = (f"{counts[f'rejected: {reason}']} pose rejected, {_quote(warn)}; every "
                        f"other pose gave odometry ({len(b.odoms)}, "
                        f"{sum(not o.finite for o in b.odoms)} non-finite), worst position "
                        f"error {errors['position_error_m'] * 1e3:.1f} mm")
            return expect(observed, [
                (counts[f"rejected: {reason}"] == 1 and not b.has_odometry(bad),
                 f"the pose rejected ({reason})"),
                (counts["initializations"] == 1, "no re-initialization"),
                (warn is not None, f"WARN 'poses rejected …: {reason} ×1'"),
                (missing == 0, f"odometry of every other pose ({missing} missing)"),
                *_motion_checks(errors)], lost=b.lost(), **errors, **counts)
    return run


def _offset(context: CaseContext) -> Outcome:
    shift = 1.0
    with Bench(context) as b:
        b.run_until(WARM_S)
        b.inject(f"mocap.offset:{shift:g}")
        t_in = b.injected_at_s
        cfg = b.node.params.config.filter
        b.run_until(t_in + cfg.max_dt_s + 0.8)
        b.shift_m = lambda t: shift if t > t_in else 0.0
        last, sent, first = _around(b)
        taken = next(stamp for stamp, _ in sent if stamp - last > cfg.max_dt_s)
        counts = b.filter_counts()
        errors = b.errors()
        jumps = counts["rejected: position jump"]
        stale = b.seen(t_in, first.t_s if first else math.inf, ERROR, "^stale: no MOCAP pose")
        observed = (f"{jumps} poses rejected as jumps, no odometry for "
                    f"{taken - last:.2f} s ({_quote(stale)}), then re-initialized at "
                    f"the new position; worst error there {errors['position_error_m'] * 1e3:.1f}"
                    f" mm")
        return expect(observed, [
            (_of(first, taken) and jumps == sum(stamp < taken for stamp, _ in sent),
             f"rejected for max_dt_s ({cfg.max_dt_s:g} s), then taken"),
            (counts["initialized: gap longer than max_dt_s"] == 1, "re-initialized once"),
            (stale is not None, "ERROR 'stale: …' while rejected"),
            *_motion_checks(errors)], lost=b.lost(), **errors, **counts)


def _freeze(context: CaseContext) -> Outcome:
    seconds = 1.0
    with Bench(context) as b:
        b.run_until(WARM_S)
        b.inject(f"mocap.freeze:{seconds:g}")
        t_in = b.injected_at_s
        b.run_until(t_in + seconds + 0.6)
        cfg = b.node.params.config.filter
        sent = b.sent_since_injection()
        run = [(stamp, t) for stamp, t in sent if t < t_in + seconds]  # one pose repeated
        stamp0, t0 = run[0]
        taken = [stamp for stamp, _ in run if stamp - stamp0 <= cfg.frozen_after_s]
        undetected = [o for o in b.odoms if t0 <= o.t_s and o.stamp_s <= taken[-1]]
        p_err = max((float(np.linalg.norm(o.p - truth(o.t_s)[0])) for o in undetected),
                    default=0.0)
        frozen_odometry = [o for o in b.odoms if taken[-1] < o.stamp_s and o.t_s < run[-1][1]
                           + 0.5 / b.sim.rate_hz]
        frozen = b.seen(t_in, t_in + seconds, ERROR, "^MOCAP frozen: the same pose for")
        counts = b.filter_counts()
        moved = next(stamp for stamp, t in sent if t >= t_in + seconds)
        errors = b.errors(lambda t: t0 <= t <= t0 + cfg.frozen_after_s + 1e-3)
        observed = (f"odometry of the frozen pose for {cfg.frozen_after_s:g} s (up to "
                    f"{p_err * 1e3:.0f} mm off), then none ({counts['rejected: frozen pose']} "
                    f"rejected), {_quote(frozen)}; re-initialized when it moved again")
        return expect(observed, [
            (len(undetected) == len(taken), "odometry until frozen_after_s"),
            (not frozen_odometry and counts["rejected: frozen pose"] >= len(run) - len(taken),
             f"no odometry once frozen ({len(frozen_odometry)})"),
            (frozen is not None, "ERROR 'MOCAP frozen: the same pose for …'"),
            (b.has_odometry(moved) and counts["initializations"] == 2,
             "re-initialized when the pose changed"),
            *_motion_checks(errors)], lost=b.lost(), **errors, **counts)


def _backwards(step_s: float) -> Callable[[CaseContext], Outcome]:
    def run(context: CaseContext) -> Outcome:
        with Bench(context) as b:
            b.run_until(WARM_S)
            b.inject(f"mocap.backwards:{step_s:g}")
            t_in = b.injected_at_s
            cfg = b.node.params.config.filter
            b.run_until(t_in + min(step_s, cfg.max_dt_s) + 0.7)
            last, sent, first = _around(b)
            restart = step_s > cfg.max_dt_s
            if restart:  # the run of backwards stamps must span more than max_dt_s
                taken = next(stamp for stamp, _ in sent if stamp - sent[0][0] > cfg.max_dt_s)
            else:  # the stamps must pass the last accepted one
                taken = next(stamp for stamp, _ in sent if stamp > last)
            counts = b.filter_counts()
            back = counts["rejected: stamp went backwards"]
            warn = b.seen(t_in, first.t_s + (0.0 if restart else 0.1) if first else b.now_s(),
                          WARN, "stamp went backwards ×")  # (0.1 s: the step's 55 ms is short)
            errors = b.errors()
            why = "initialized: " + ("new time base" if restart else "stamps went back")
            behind = b.seen(first.t_s + 0.1 if first else math.inf, b.now_s(), ERROR,
                            r"^MOCAP stamps \d+\.\d+ s behind this clock")
            checks = [
                (back == sum(stamp < taken for stamp, _ in sent) and _of(first, taken),
                 f"rejected until {'they spanned max_dt_s' if restart else 'they caught up'},"
                 f" then taken ({back} rejected)"),
                (warn is not None, "WARN 'poses rejected …: stamp went backwards ×n'"),
                (counts[why] == 1, f"re-initialized once ({why})"),
                *_motion_checks(errors)]
            if restart:  # the odometry comes stamped step_s behind this clock
                checks.append((behind is not None, "ERROR 'MOCAP stamps … s behind this clock'"))
            observed = (f"{back} poses rejected ({_quote(warn)}), no odometry for "
                        f"{taken - last + step_s:.2f} s; then {why.split(': ')[1]}: "
                        f"re-initialized, odometry resumed"
                        + (f", {_quote(behind)}" if restart else ""))
            return expect(observed, checks, lost=b.lost(), **errors, **counts)
    return run


def _half_rate(context: CaseContext) -> Outcome:
    seconds = 1.2
    with Bench(context) as b:
        b.run_until(WARM_S)
        b.inject(f"mocap.half_rate:{seconds:g}")
        t_in = b.injected_at_s
        b.run_until(t_in + seconds + 0.8)
        during = [stamp for stamp, t in b.sent_since_injection() if t < t_in + seconds]
        sent_hz = 1.0 / float(np.median(np.diff(during)))
        expected = b.node.params.config.expected_rate_hz
        warn = b.seen(t_in, t_in + seconds + 0.1, WARN, rf"MOCAP at \d+ Hz, expected "
                                                        rf"{expected:.0f} Hz")
        seen_hz = float(re.search(r"MOCAP at (\d+) Hz", warn.message)[1]) if warn else math.nan
        errors = b.errors()
        counts = b.filter_counts()
        missing = b.missing(0.0, b.now_s() - 0.1)
        streaming = b.streaming_after(t_in + seconds)
        observed = (f"odometry of each of the {sent_hz:.0f} Hz poses, {_quote(warn)}; "
                    f"{'streaming' if streaming else 'not streaming'} after")
        return expect(observed, [
            (abs(sent_hz - 0.5 * b.sim.rate_hz) < 0.1 * b.sim.rate_hz and missing == 0,
             f"odometry of every pose at half the rate ({missing} missing)"),
            (abs(seen_hz - sent_hz) < 0.1 * sent_hz,
             f"WARN 'MOCAP at {sent_hz:.0f} Hz, expected {expected:.0f} Hz'"),
            (counts["initializations"] == 1, "no re-initialization"),
            *_motion_checks(errors), (streaming is not None, "'streaming' after")],
            lost=b.lost(), rate_hz=sent_hz, **errors, **counts)


CASES: tuple[FaultCase, ...] = (
    FaultCase("mocap.dropout_200ms", "MOCAP dropout of 0.2 s",
              "no odometry (none predicted), ERROR stale after stale_after_s (0.1 s); resumes "
              "predicted across the gap", _dropout(0.2)),
    FaultCase("mocap.dropout_1s", "MOCAP dropout of 1 s",
              "no odometry, ERROR stale; resumes re-initialized at rest (no velocity across "
              "the gap)", _dropout(1.0)),
    FaultCase("mocap.dropout_5s", "MOCAP dropout of 5 s",
              "no odometry, ERROR stale; resumes re-initialized at rest", _dropout(5.0),
              slow=True),
    FaultCase("mocap.jump_1m", "one pose displaced by 1 m",
              "rejected by the gate, counted, WARN; odometry undisturbed",
              _one_bad_pose("mocap.jump:1.0", "position jump")),
    FaultCase("mocap.jump_sustained", "every pose displaced by 1 m from then on",
              "rejected for max_dt_s (0.5 s), ERROR stale; then re-initialized at the new "
              "position", _offset),
    FaultCase("mocap.nan_quaternion", "one pose with a NaN quaternion",
              "rejected, counted, WARN; never in the odometry",
              _one_bad_pose("mocap.nan_quaternion", "non-finite value")),
    FaultCase("mocap.frozen", "the same pose repeated with new stamps for 1 s",
              "after frozen_after_s (0.25 s) no odometry, ERROR frozen; resumes re-initialized "
              "when the pose changes", _freeze),
    FaultCase("mocap.backwards_step", "stamps step back by 55 ms (and stay)",
              "rejected until they catch up, counted, WARN; then re-initialized (no velocity "
              "from the compressed stamps)", _backwards(0.055)),
    FaultCase("mocap.backwards_restart", "stamps jump 2 s back and stay (server restart)",
              "rejected for max_dt_s (0.5 s), WARN; then a new time base: odometry resumes, "
              "ERROR stamps behind this clock", _backwards(2.0)),
    FaultCase("mocap.half_rate", "MOCAP frame rate halved for 1.2 s",
              "odometry at 60 Hz, WARN 'MOCAP at 60 Hz, expected 120 Hz'; no re-initialization",
              _half_rate),
)
