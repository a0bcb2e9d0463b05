"""Scalar summaries of a flight case (the numbers behind Figs. 5, 7 and 9) and their JSON file.

Errors are taken as measured minus desired, in the world frame W, in metres; "after take-off"
means the samples with ``t_s >= takeoff_end_s`` (``CaseLog.after_takeoff``).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from aerial_manip_ros.twin.log import CaseLog

_RESERVED_KEYS = ("scenario", "cases")


def ee_error_W_m(log: CaseLog) -> np.ndarray:
    """End-effector tracking error p_W_E − p_W_Ed per sample, (N, 3) in metres."""
    return log.p_W_E - log.p_W_Ed


def obstacle_distances_m(log: CaseLog) -> np.ndarray:
    """Distance |p_W_B − center| from the UAV base to each obstacle centre, (N, n_obst), m."""
    centers_W_m = np.array([obstacle.center_W_m for obstacle in log.obstacles], dtype=float)
    return np.linalg.norm(log.p_W_B[:, None, :] - centers_W_m.reshape(1, -1, 3), axis=2)


def joint_limit_violation_rad(log: CaseLog) -> np.ndarray:
    """How far each joint is outside its [lower, upper] limits, (N, n) in rad; 0 inside.

    A NaN bound in ``joint_limits_rad`` means no limit on that side.
    """
    lower_rad = np.nan_to_num(log.joint_limits_rad[:, 0], nan=-np.inf)
    upper_rad = np.nan_to_num(log.joint_limits_rad[:, 1], nan=np.inf)
    return np.maximum.reduce([lower_rad - log.eta_rad, log.eta_rad - upper_rad,
                              np.zeros_like(log.eta_rad)])


def joint_limit_margin_rad(log: CaseLog) -> np.ndarray:
    """Distance of each joint to its nearer limit, (N, n) in rad: negative outside, inf for a
    joint without limits (a NaN bound means no limit on that side)."""
    lower_rad = np.nan_to_num(log.joint_limits_rad[:, 0], nan=-np.inf)
    upper_rad = np.nan_to_num(log.joint_limits_rad[:, 1], nan=np.inf)
    return np.minimum(log.eta_rad - lower_rad, upper_rad - log.eta_rad)


def _rms(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """Root mean square of ``values`` along ``axis`` (all elements when None)."""
    return np.sqrt(np.mean(np.square(values), axis=axis))


def _optional_float(value: float | None) -> float | None:
    """``value`` as a Python float, or None."""
    return None if value is None else float(value)


def case_metrics(log: CaseLog) -> dict[str, Any]:
    """Tracking, obstacle, joint-limit and timing metrics of one case, as JSON-ready Python values.

    Keys (units in the names): ``name``; ``ee_rmse_m`` (RMSE of |p_W_E − p_W_Ed| over the whole
    case); ``ee_rmse_after_takeoff_m``, ``ee_max_error_m`` and ``ee_rmse_axis_m`` ([x, y, z]) after
    take-off, the quantity of Fig. 9; ``uav_rmse_m`` (RMSE of |p_W_B − p_W_Bd|, whole case);
    ``min_obstacle_distance_m`` (min over all samples and obstacles of |p_W_B − center|, Fig. 7)
    and ``min_obstacle_clearance_m`` (min over obstacles of that distance minus the safety
    distance r), both None without obstacles; ``joints_within_limits_fraction`` (after take-off,
    share of samples where every limited joint is inside its limits, Fig. 5) and
    ``joint_excursion_rad`` (after take-off, per joint, the largest distance outside its limits);
    ``joint_margin_min_rad`` (after take-off, per joint, the smallest distance to its nearer
    limit, negative outside, None without limits: what JAL keeps open);
    ``peak_thrust_N`` (largest thrust command), ``peak_joint_torque_Nm`` (per joint, largest
    |τ_η| command) and ``peak_body_torque_Nm`` (per body axis, largest |τ| command of the inner
    loop; None when the log has none), over the whole case;
    ``estimates_final`` (last sample of each adaptive estimate, float or list); ``sim_time_s``,
    ``wall_time_s`` and ``real_time_factor`` (sim/wall, None when the wall time is 0).

    Raises:
        ValueError: when the log has no samples, or none at or after ``takeoff_end_s``.
    """
    if log.t_s.shape[0] == 0:
        raise ValueError(f"case {log.name!r}: the log has no samples")
    after = log.after_takeoff
    if not np.any(after):
        raise ValueError(f"case {log.name!r}: no samples at or after takeoff_end_s = "
                         f"{log.takeoff_end_s} s (last sample at t = {log.t_s[-1]} s)")

    ee_error_m = ee_error_W_m(log)
    ee_error_norm_m = np.linalg.norm(ee_error_m, axis=1)
    uav_error_norm_m = np.linalg.norm(log.p_W_B - log.p_W_Bd, axis=1)

    min_distance_m = min_clearance_m = None
    if log.obstacles:
        min_distance_per_obstacle_m = obstacle_distances_m(log).min(axis=0)
        safety_distances_m = np.array([o.safety_distance_m for o in log.obstacles], dtype=float)
        min_distance_m = min_distance_per_obstacle_m.min()
        min_clearance_m = (min_distance_per_obstacle_m - safety_distances_m).min()

    violation_rad = joint_limit_violation_rad(log)[after]
    wall_time_s = float(log.wall_time_s)
    return {
        "name": log.name,
        "ee_rmse_m": float(_rms(ee_error_norm_m)),
        "ee_rmse_after_takeoff_m": float(_rms(ee_error_norm_m[after])),
        "ee_max_error_m": float(ee_error_norm_m[after].max()),
        "ee_rmse_axis_m": _rms(ee_error_m[after], axis=0).tolist(),
        "uav_rmse_m": float(_rms(uav_error_norm_m)),
        "min_obstacle_distance_m": _optional_float(min_distance_m),
        "min_obstacle_clearance_m": _optional_float(min_clearance_m),
        "joints_within_limits_fraction": float(np.mean(np.all(violation_rad == 0.0, axis=1))),
        "joint_excursion_rad": violation_rad.max(axis=0).tolist(),
        "joint_margin_min_rad": [None if math.isinf(m) else float(m)
                                 for m in joint_limit_margin_rad(log)[after].min(axis=0)],
        "peak_thrust_N": float(log.thrust_N.max()),
        "peak_joint_torque_Nm": np.abs(log.tau_eta_Nm).max(axis=0).tolist(),
        "peak_body_torque_Nm": (None if log.tau_B_Nm is None
                                else np.abs(log.tau_B_Nm).max(axis=0).tolist()),
        "estimates_final": {key: np.asarray(value[-1], dtype=float).tolist()
                            for key, value in log.estimates.items()},
        "sim_time_s": float(log.sim_time_s),
        "wall_time_s": wall_time_s,
        "real_time_factor": None if wall_time_s == 0.0 else float(log.sim_time_s) / wall_time_s,
    }


def write_metrics(path: str | os.PathLike[str], scenario_name: str, cases: list[dict[str, Any]],
                  extra: dict[str, Any] | None = None) -> None:
    """Write ``{"scenario": scenario_name, "cases": cases, **extra}`` as indented JSON at ``path``.

    The file is replaced atomically: either the old content or the complete new one is on disk,
    never a partial write, and no temporary file is left behind.

    Raises:
        ValueError: when ``extra`` uses the reserved keys "scenario" or "cases".
        TypeError: when a value is not JSON-serializable (the file at ``path`` is left untouched).
    """
    extra = extra or {}
    clashes = [key for key in _RESERVED_KEYS if key in extra]
    if clashes:
        raise ValueError(f"write_metrics: extra must not contain the reserved keys {clashes}")
    text = json.dumps({"scenario": scenario_name, "cases": cases, **extra}, indent=2) + "\n"

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as tmp:
            os.fchmod(tmp.fileno(), 0o644)  # mkstemp makes it 0600
            tmp.write(text)
            tmp.flush()
            os.fsync(tmp.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
