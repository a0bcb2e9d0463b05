"""``aerial-manip-report BAG --out DIR``: a bag of a flight in; metrics, a table and figures out.

    aerial-manip-report BAG --out DIR [--config FILE ...] [--namespace NS] [--no-figures]

Writes ``DIR/metrics.json`` (EE RMSE whole / after take-off / per axis, EE max error, UAV RMSE,
UAV–obstacle distance, joints within limits, final estimates, message rates over the flight),
``DIR/report.md`` (the same as a Markdown table) and the PNG figures of the lockstep runs (EE
and UAV trajectories, joint angles with limits, UAV–obstacle distance with R and r, tracking
errors, RMSE per axis, estimates), like the paper's Figs. 4–9 and 12–19.

Time zero is the mission start (``mission/start``); the flight ends with the last setpoint
with thrust (the UAV controller stops sending at the landing), or ``end_s`` after the start.
The measured positions are the twin's truth when the bag has it (``twin/odom_truth``,
``twin/ee_truth``), else, on the rig, the odometry and the end-effector of the rig model at
(odometry, joint states). Messages are converted as the nodes convert them
(:mod:`.streams`); one a node ignores (not finite, a joint missing) is skipped and counted
(``ignored_messages``). Rig geometry, obstacles and the mission come from the reference node's
section of the parameter files (default ``config/twin.yaml``). Samples are taken at 50 Hz on the
bag's receive times.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError
from ..core.rig import RigModel
from ..core.rotations import R_to_euler_zxy, quat_to_R
from ..core.trajectory import MissionTrajectory
from ..twin.log import CaseLog, ObstacleLog
from ..twin.metrics import case_metrics
from ..twin.progress import Progress
from .bagio import BagError, bag_topics, read_bag
from .streams import converters

SAMPLE_HZ = 50.0
REQUIRED = ("odom", "joint_states", "reference/uav", "reference/arm", "reference/ee_desired",
            "setpoint/thrust", "mission/start")


@dataclass
class _Latest:
    """The newest value of each stream while the bag is read in time order."""

    values: dict[str, Any] = field(default_factory=dict)


_PICK: dict[str, Callable[[Any], Any]] = {
    # what a row takes of each topic's converted message (the rest: as converted)
    "odom": lambda o: (o.p_W_B, o.quat_W_B_wxyz),
    "twin/odom_truth": lambda o: (o.p_W_B, o.quat_W_B_wxyz),
    "reference/uav": lambda r: r.p_W,
    "reference/arm": lambda r: r.eta,
    "joint_states": lambda j: (j[1], j[3]),  # η, effort
}


def flight_log(bag: str | Path, rig: RigModel, obstacles: list[ObstacleLog],
               takeoff_end_s: float, namespace: str = "", end_s: float | None = None,
               progress: bool = False) -> tuple[CaseLog, dict[str, Any]]:
    """The flight in ``bag`` as a CaseLog sampled at 50 Hz from the mission start (to
    ``end_s`` after it, or the end), and what the report says about its sources."""
    prefix = "/" + namespace.strip("/") + "/" if namespace.strip("/") else "/"
    topics = bag_topics(bag)
    names = tuple(j.name for j in rig.config.arm.joints)
    truth = f"{prefix}twin/odom_truth" in topics and f"{prefix}twin/ee_truth" in topics
    wanted = [*REQUIRED, "estimates", *(("twin/odom_truth", "twin/ee_truth") if truth else ())]
    full = {prefix + t: t for t in wanted}
    total = sum(topics[t].count for t in full if t in topics)
    bar = Progress(total, "reading the bag") if progress else None
    latest = _Latest()
    convert = converters(names)
    ignored: Counter[str] = Counter()
    rows: list[dict[str, Any]] = []
    times: dict[str, list[float]] = {}
    start = None
    next_sample = None
    flying_until = None  # the last setpoint with thrust: the controller stops at the landing
    for i, m in enumerate(read_bag(bag, full, require=[prefix + t for t in REQUIRED])):
        if bar is not None and i % 500 == 0:
            bar.update(i)
        short = full[m.topic]
        value = convert[short](m.msg)
        if value is None:  # the node ignores it too (not finite, a joint missing)
            ignored[short] += 1
            continue
        value = _PICK.get(short, lambda x: x)(value)
        latest.values[short] = value
        t = m.t_ns * 1e-9
        times.setdefault(short, []).append(t)
        if short == "mission/start" and start is None:
            start = value
            next_sample = start
        if short == "setpoint/thrust" and start is not None and value > 0.0:
            flying_until = t
        while next_sample is not None and t >= next_sample:
            if end_s is not None and next_sample - start > end_s:
                next_sample = None
                break
            if all(k in latest.values for k in REQUIRED if k != "mission/start"):
                rows.append(_row(latest.values, next_sample - start, rig, truth))
            next_sample += 1.0 / SAMPLE_HZ
    if bar is not None:
        bar.update(total)
        bar.close()
    if start is None:
        raise BagError(f"bag {bag}: no {prefix}mission/start message: not a flight")
    if flying_until is not None:
        rows = [r for r in rows if r["t"] <= flying_until - start]
    if not rows:
        raise BagError(f"bag {bag}: no samples of a flight after the mission start")
    est_keys = sorted({k for r in rows for k in (r["estimates"] or {})})
    log = CaseLog(
        name="flight", t_s=np.array([r["t"] for r in rows]),
        p_W_E=np.array([r["p_W_E"] for r in rows]),
        p_W_Ed=np.array([r["p_W_Ed"] for r in rows]),
        p_W_B=np.array([r["p_W_B"] for r in rows]),
        p_W_Bd=np.array([r["p_W_Bd"] for r in rows]),
        euler_zxy_rad=np.array([r["euler"] for r in rows]),
        eta_rad=np.array([r["eta"] for r in rows]), eta_d_rad=np.array([r["eta_d"] for r in rows]),
        thrust_N=np.array([r["thrust"] for r in rows]),
        tau_eta_Nm=np.array([r["tau"] for r in rows]),
        joint_limits_rad=rig.joint_limits_rad.copy(), takeoff_end_s=takeoff_end_s,
        obstacles=obstacles,
        estimates={k: np.array([(r["estimates"] or {}).get(k, math.nan) for r in rows])
                   for k in est_keys},
        sim_time_s=float(rows[-1]["t"]), wall_time_s=float(rows[-1]["t"]))
    span = float(rows[-1]["t"])
    end = start + span

    def rate(short: str) -> float:
        stamps = np.array(times.get(short, []))
        return float(np.count_nonzero((stamps >= start) & (stamps <= end)) / span) \
            if span > 0 else 0.0

    def longest_gap(short: str) -> float:
        """The longest silence of a stream in the flight (a stopped bus, a MOCAP dropout):
        the report's samples hold its last value meanwhile."""
        stamps = np.array(times.get(short, []))
        inside = np.concatenate([[start], stamps[(stamps >= start) & (stamps <= end)], [end]])
        return float(np.max(np.diff(inside)))

    info = {"measured_from": "twin truth" if truth else "odometry and the rig model",
            "flight_s": span,
            "rates_hz": {k: rate(k) for k in ("odom", "joint_states", "reference/uav",
                                              "setpoint/thrust")},
            "longest_gap_s": {k: longest_gap(k) for k in ("odom", "joint_states",
                                                          "reference/uav")},
            "ignored_messages": dict(ignored)}
    return log, info


def _row(v: dict[str, Any], t: float, rig: RigModel, truth: bool) -> dict[str, Any]:
    eta, tau = v["joint_states"]
    p_B, q_B = v["twin/odom_truth"] if truth else v["odom"]
    euler = R_to_euler_zxy(quat_to_R(q_B))
    p_E = v["twin/ee_truth"] if truth else rig.fk(np.concatenate([p_B, euler, eta]))
    return {"t": t, "p_W_E": p_E, "p_W_Ed": v["reference/ee_desired"], "p_W_B": p_B,
            "p_W_Bd": v["reference/uav"], "euler": euler, "eta": eta,
            "eta_d": v["reference/arm"], "thrust": v["setpoint/thrust"], "tau": tau,
            "estimates": v.get("estimates")}


def markdown(metrics: dict[str, Any], info: dict[str, Any], bag: Path) -> str:
    m = metrics
    rows = [("EE RMSE after take-off", f"{100 * m['ee_rmse_after_takeoff_m']:.2f} cm"),
            ("EE RMSE x / y / z after take-off",
             " / ".join(f"{100 * e:.2f}" for e in m["ee_rmse_axis_m"]) + " cm"),
            ("EE max error after take-off", f"{100 * m['ee_max_error_m']:.2f} cm"),
            ("EE RMSE, whole flight", f"{100 * m['ee_rmse_m']:.2f} cm"),
            ("UAV RMSE (vs NSB reference)", f"{100 * m['uav_rmse_m']:.2f} cm"),
            ("min UAV–obstacle distance", "–" if m["min_obstacle_distance_m"] is None
             else f"{m['min_obstacle_distance_m']:.3f} m"),
            ("joints within limits after take-off",
             f"{100 * m['joints_within_limits_fraction']:.0f} %"),
            ("flight sampled", f"{info['flight_s']:.1f} s from the mission start")]
    rates = info.get("rates_hz", {})
    rows += [(f"{k} rate", f"{v:.1f} Hz") for k, v in rates.items()]
    rows += [(f"{k} longest gap", f"{v:.3f} s" + (" — its last value held in the samples"
                                                   if v > 0.5 else ""))
             for k, v in info.get("longest_gap_s", {}).items()]
    lines = [f"# Flight report: {bag.name}", "",
             f"Measured from: {info['measured_from']}.", "", "| quantity | value |",
             "|---|---|", *[f"| {k} | {v} |" for k, v in rows], ""]
    return "\n".join(lines)


def report(bag: str | Path, out: str | Path, config_files: list[Path], namespace: str = "",
           figures: bool = True, title: str | None = None, end_s: float | None = None,
           progress: bool = True) -> dict[str, Any]:
    """Write metrics.json, report.md and the figures of the flight in ``bag`` to ``out``."""
    import rclpy

    from ..nodes.graph import node_config
    from ..nodes.reference_node import ReferenceNodeConfig, load_mission

    bag, out = Path(bag), Path(out)
    started = not rclpy.ok()
    if started:
        rclpy.init()
    try:
        cfg: ReferenceNodeConfig = node_config(ReferenceNodeConfig, "reference", config_files,
                                               namespace)
    finally:
        if started:
            rclpy.try_shutdown()
    takeoff_end = MissionTrajectory(load_mission(cfg.ee_reference), np.zeros(3)).takeoff_end_s
    obstacles = [ObstacleLog(tuple(o.center_m), o.activation_distance_m, o.safety_distance_m)
                 for o in cfg.nsb.subtasks.obstacle_avoidance.obstacles]
    log, info = flight_log(bag, RigModel(cfg.rig), obstacles, takeoff_end, namespace, end_s,
                           progress)
    try:
        metrics = case_metrics(log)
    except ValueError as err:  # e.g. a flight that ends before the take-off does
        raise BagError(f"bag {bag}: {err}") from None
    out.mkdir(parents=True, exist_ok=True)
    result = {"bag": str(bag), **info, "metrics": metrics}
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "report.md").write_text(markdown(metrics, info, bag))
    if figures:
        from ..twin.figures import write_figures

        result["figures"] = [str(p) for p in write_figures(out, title or f"Flight {bag.name}",
                                                           [log])]
    return result


def main(argv: list[str] | None = None) -> int:
    from ..nodes.common import resolve_config_path

    parser = argparse.ArgumentParser(prog="aerial-manip-report",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", help="rosbag2 directory")
    parser.add_argument("--out", required=True, help="directory for the report")
    parser.add_argument("--config", action="append", default=None,
                        help="ROS parameter file(s) of the flight (default: twin.yaml)")
    parser.add_argument("--namespace", default="", help="namespace of the recorded topics")
    parser.add_argument("--no-figures", action="store_true")
    args = parser.parse_args(argv)
    try:
        files = [resolve_config_path(f, "--config") for f in (args.config or ["twin.yaml"])]
        result = report(args.bag, args.out, files, args.namespace, not args.no_figures)
    except (BagError, ConfigError) as err:
        print(f"aerial-manip-report: {err}", file=sys.stderr)
        return 1
    m = result["metrics"]
    print(f"EE RMSE after take-off {100 * m['ee_rmse_after_takeoff_m']:.2f} cm; "
          f"report: {Path(args.out) / 'report.md'}, {Path(args.out) / 'metrics.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
