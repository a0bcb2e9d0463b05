"""Stage ``mocap`` of the evaluator: the recorded poses through the MOCAP filter.

``mocap/pose`` → :class:`~aerial_manip_ros.core.mocap_filter.MocapFilter` (the mocap node's
``filter`` section), one pose at a time from the state of the previous recorded ``odom``; each
accepted pose's estimate is matched by stamp to the recorded ``odom`` (position, velocity,
attitude, body rate). Poses without recorded odometry (the node missed them, or the recorder
missed its odometry) are fed or not, whichever reproduces the next odometry.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Mapping
from typing import Any

from ..core.mocap_filter import MocapFilter
from .inputs import GOOD_ENOUGH
from .results import Errors, StageResult, norm, quat_angle
from .streams import NS, Stream, stamp_ns

MOCAP_WARMUP_S = 2.0
"""When the node's filter ran before the bag's first pose: its odometry is not compared for
this long (the replayed filter starts from that pose and converges to the node's)."""
MAX_SUBSET_POSES = 4
"""Poses in a row without recorded odometry whose every subset is tried (more: all or none)."""


def _started_at(filt: MocapFilter, sample: Any) -> MocapFilter:
    """The filter with a recorded odometry's mean (stamp, p, v, q, ω) in its state; the
    covariances (they depend on the sample times only) and the rest of its state stay."""
    return filt.with_state(dataclasses.replace(
        filt.state(), stamp_s=sample.stamp_s, p_W_B=sample.p_W_B, v_W_B=sample.v_W_B,
        quat_W_B_wxyz=sample.quat_W_B_wxyz, omega_B=sample.omega_B))


def _odom_errors(est: Any, sample: Any) -> dict[str, float]:
    return {"position_m": norm(est.p_W_B - sample.p_W_B),
            "velocity_m_s": norm(est.v_W_B - sample.v_W_B),
            "attitude_rad": quat_angle(est.quat_W_B_wxyz, sample.quat_W_B_wxyz),
            "body_rate_rad_s": norm(est.omega_B - sample.omega_B)}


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
    errors = Errors(t0_ns, {"position_m": "m", "velocity_m_s": "m/s",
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
            filt = _started_at(filt, value)
            continue
        recorded = odom_at.get(k)
        if recorded is None:
            pending.append(value)
            continue
        best = None
        for subset in _subsets(len(pending)):
            trial = filt.with_state(filt.state())
            for use, pose in zip(subset, pending, strict=True):
                if use:
                    trial.update(*pose)
            if not trial.update(*value).accepted:
                continue
            e = _odom_errors(trial.estimate(), recorded)
            score = _odom_score(e)
            if best is None or score < best[0]:
                best = (score, trial, e, subset)
            if score <= GOOD_ENOUGH:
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
        filt = _started_at(filt, recorded)
    result.compared = len(errors.values["position_m"])
    result.errors = errors.stats()
    result.counts.update(counters)
    result.counts.update({f"rejected: {k}": v for k, v in filt.rejected.items() if v})
    return result
