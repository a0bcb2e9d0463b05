"""Stage ``reference`` of the evaluator: one NSB step per recorded tick of the reference node.

Recorded ``odom`` + ``joint_states`` + the mission (the reference node's scenario, started at
the recorded ``mission/start`` stamp, the hold point before) →
:class:`~aerial_manip_ros.core.nsb.NsbGenerator`, one step per recorded tick (the stamp of
``reference/uav`` is the node's tick time), started from the previous recorded tick's reference
ξ_d, ξ̇_d, ξ̈_d (:class:`~aerial_manip_ros.core.nsb.NsbState`): ``reference/uav`` (p_W_Bd, its
rates, ψ_d), ``reference/arm`` (η_d and its rates) and ``reference/ee_desired`` must come out.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..core.loops import euler_of
from ..core.nsb import NsbGenerator, NsbState
from ..core.rig import RigModel
from ..core.rotations import wrap_angle
from ..core.trajectory import MissionTrajectory
from .configs import GraphConfigs
from .inputs import GOOD_ENOUGH, InputModel, Searcher
from .results import Errors, StageResult, norm
from .streams import NS, Stream


def _nsb_state(uav: Any, arm: Any) -> NsbState:
    """The generator's state ξ_d, ξ̇_d, ξ̈_d of a recorded tick: one step from it is the check."""
    return NsbState(np.concatenate([uav.p_W, [uav.psi], arm.eta]),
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
            hold = rig.fk(np.concatenate([o.p_W_B, euler_of(o), joints.values[j][1]]))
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
    search = Searcher(GOOD_ENOUGH)
    euler_cache: dict[int, np.ndarray] = {}
    errors = Errors(t0_ns, {"uav_position_m": "m", "uav_velocity_m_s": "m/s",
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
        state = _nsb_state(prev_uav, arm_by_stamp[prev_ns])
        odom_c, joint_c = odom_model.candidates(t_ns), joint_model.candidates(t_ns)
        ee_c = ee_candidates(t_ns, t_s)
        if not odom_c or not joint_c or not ee_c:
            counters["ticks without an input in the bag"] += 1
            continue

        def trial(choice: tuple[int, ...], ee_c: list = ee_c,
                  state: NsbState = state, rec: tuple = (rec_uav, rec_arm)
                  ) -> tuple:
            io, ij, ie = choice
            rec_uav, rec_arm = rec
            if io not in euler_cache:
                euler_cache[io] = euler_of(odom.values[io])
            o = odom.values[io]
            q = np.concatenate([o.p_W_B, euler_cache[io], joints.values[ij][1]])
            p_ed, v_ed = ee_c[ie]
            ref = nsb.with_state(state).step(dt, q, p_ed, v_ed)
            score = (norm(ref.v_W_Bd - rec_uav.v_W) + abs(ref.psi_dot_d - rec_uav.psi_dot)
                     + norm(ref.eta_dot_d - rec_arm.eta_dot))
            return score, ref, p_ed

        choice, score, ref, p_ed = search((odom_c, joint_c, range(len(ee_c))), trial)
        if score <= GOOD_ENOUGH:  # an inexact match says nothing about the node's inputs
            odom_model.decide(t_ns, choice[0])
            joint_model.decide(t_ns, choice[1])
        if choice[:2] != (odom_c[0], joint_c[0]):
            counters["ticks whose inputs were not the likeliest"] += 1
        errors.add(t_ns,
                   uav_position_m=norm(ref.p_W_Bd - rec_uav.p_W),
                   uav_velocity_m_s=norm(ref.v_W_Bd - rec_uav.v_W),
                   uav_acceleration_m_s2=norm(ref.a_W_Bd - rec_uav.a_W),
                   yaw_rad=abs(wrap_angle(ref.psi_d - rec_uav.psi)),
                   arm_position_rad=float(np.max(np.abs(ref.eta_d - rec_arm.eta))),
                   arm_velocity_rad_s=float(np.max(np.abs(ref.eta_dot_d - rec_arm.eta_dot))),
                   arm_acceleration_rad_s2=float(np.max(np.abs(ref.eta_ddot_d
                                                               - rec_arm.eta_ddot))))
        rec_ee = ee_by_stamp.get(t_ns)
        if rec_ee is not None:
            errors.add(t_ns, ee_desired_m=norm(p_ed - rec_ee))
    result.compared = len(errors.values["uav_position_m"])
    result.errors = errors.stats()
    result.counts.update(counters)
    if search.shortcuts:
        result.counts["ticks not searched (a run of unreproduced ones)"] = search.shortcuts
    if start_ns is None:
        result.notes.append("no mission/start recorded: the hold point throughout")
    return result
