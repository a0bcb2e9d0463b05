"""The effect of OA's k_sub: Example 2's ``with_oa`` case flown in lockstep for a sweep of k_sub.

Prints one row per gain: EE RMSE and largest EE error after take-off, the smallest distance from
the UAV to the obstacle's centre (r = 0.6 m, R = 0.9 m), the share of time after take-off with
every joint inside its limits, and the wall time. k_sub = 0 is the case without OA.

    .venv/bin/python bench/bench_ksub.py [--activation smooth hard] [--gains 0 0.1 1] [--json F]
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import yaml
from benchjson import add_json_argument, write_json

from aerial_manip_ros.twin.metrics import case_metrics
from aerial_manip_ros.twin.runner import run_case
from aerial_manip_ros.twin.scenario import scenario_from_dict

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "example2_oa.yaml"
GAINS = (0.0, 0.1, 0.3, 1.0, 3.0, 10.0)


def with_oa_case(data: dict, gain: float, activation: str):
    """Example 2's with_oa case with the OA gain and activation replaced."""
    data = copy.deepcopy(data)
    case = next(c for c in data["cases"] if c["name"] == "with_oa")
    case["set"] = {"controller": {"nsb": {"subtasks": {"obstacle_avoidance": {
        "gain": gain, "activation": activation}}}}}
    data["cases"] = [case]
    return scenario_from_dict(data).cases[0]


def measure(gains=GAINS, activations=("smooth", "hard"), progress=print) -> dict[str, float]:
    """Per activation and gain: EE RMSE and max (cm) after take-off, the smallest UAV-obstacle
    distance (m), the share of time with the joints inside their limits (%), the wall time (s);
    ``progress`` gets one line per flight."""
    data = yaml.safe_load(SCENARIO.read_text(encoding="utf-8"))
    out: dict[str, float] = {}
    for activation in activations:
        progress(f"{SCENARIO.name}, case with_oa, OA activation {activation}")
        progress(f"{'k_sub':>6} {'EE RMSE cm':>10} {'EE max cm':>9} {'min dist m':>10} "
                 f"{'joints in limits %':>18} {'wall s':>6}")
        for gain in gains:
            t0 = time.perf_counter()
            m = case_metrics(run_case(with_oa_case(data, gain, activation)))
            row = {"ee_rmse_cm": 100 * m["ee_rmse_after_takeoff_m"],
                   "ee_max_cm": 100 * m["ee_max_error_m"],
                   "min_distance_m": m["min_obstacle_distance_m"],
                   "joints_within_limits_pct": 100 * m["joints_within_limits_fraction"],
                   "wall_s": time.perf_counter() - t0}
            out.update({f"{activation}_k{gain:g}_{k}": v for k, v in row.items()})
            progress(f"{gain:6g} {row['ee_rmse_cm']:10.2f} {row['ee_max_cm']:9.2f} "
                     f"{row['min_distance_m']:10.3f} {row['joints_within_limits_pct']:18.1f} "
                     f"{row['wall_s']:6.1f}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--activation", choices=("smooth", "hard"), nargs="+",
                        default=["smooth", "hard"])
    parser.add_argument("--gains", type=float, nargs="+", default=GAINS)
    add_json_argument(parser)
    args = parser.parse_args()
    write_json(args.json, measure(args.gains, args.activation,
                                  lambda line: print(line, flush=True)))


if __name__ == "__main__":
    main()
