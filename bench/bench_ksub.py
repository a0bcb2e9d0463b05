"""The effect of OA's k_sub: Example 2's ``with_oa`` case flown in lockstep for a sweep of k_sub.

Prints one row per gain: EE RMSE and largest EE error after take-off, the smallest distance from
the UAV to the obstacle's centre (r = 0.6 m, R = 0.9 m), the share of time after take-off with
every joint inside its limits, and the wall time. k_sub = 0 is the case without OA.

    .venv/bin/python bench/bench_ksub.py [--activation smooth|hard] [--gains 0 0.1 1]
"""

from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import yaml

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--activation", choices=("smooth", "hard"), default="smooth")
    parser.add_argument("--gains", type=float, nargs="+", default=GAINS)
    args = parser.parse_args()
    data = yaml.safe_load(SCENARIO.read_text(encoding="utf-8"))
    print(f"{SCENARIO.name}, case with_oa, OA activation {args.activation}")
    print(f"{'k_sub':>6} {'EE RMSE cm':>10} {'EE max cm':>9} {'min dist m':>10} "
          f"{'joints in limits %':>18} {'wall s':>6}")
    for gain in args.gains:
        t0 = time.perf_counter()
        m = case_metrics(run_case(with_oa_case(data, gain, args.activation)))
        print(f"{gain:6g} {100 * m['ee_rmse_after_takeoff_m']:10.2f} "
              f"{100 * m['ee_max_error_m']:9.2f} {m['min_obstacle_distance_m']:10.3f} "
              f"{100 * m['joints_within_limits_fraction']:18.1f} "
              f"{time.perf_counter() - t0:6.1f}", flush=True)


if __name__ == "__main__":
    main()
