"""Cost of one NSB reference step (NsbGenerator.step) alone, in µs.

Example 2's with_oa case (OA active: the UAV 0.8 m from the obstacle, inside R), and the same
without subtasks, each printed next to a 3×9 numpy pseudo-inverse measured in the same run so the
figures can be read on a loaded machine.

    .venv/bin/python bench/bench_nsb_step.py
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from benchjson import add_json_argument, write_json

from aerial_manip_ros.core.nsb import NsbGenerator
from aerial_manip_ros.core.rig import RigModel
from aerial_manip_ros.twin.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "example2_oa.yaml"
N = 20000


def median_us(samples_s: list[float]) -> float:
    return float(np.median(samples_s)) * 1e6


def time_steps(gen: NsbGenerator, q0: np.ndarray) -> tuple[float, float]:
    """Median µs of gen.step and of a 3×9 pinv, interleaved, after a warm-up."""
    rng = np.random.default_rng(0)
    gen.reset(q0)
    J = rng.normal(size=(3, 9))
    clock = time.perf_counter
    step_s, pinv_s = [], []
    p_ed0 = gen.rig.fk(q0)
    for i in range(N):
        q = q0 + 0.01 * rng.normal(size=9)
        p_ed = p_ed0 + 0.01 * rng.normal(size=3)
        t0 = clock()
        gen.step(0.005, q, p_ed, np.zeros(3))
        t1 = clock()
        np.linalg.pinv(J)
        t2 = clock()
        if i >= 1000:
            step_s.append(t1 - t0)
            pinv_s.append(t2 - t1)
    return median_us(step_s), median_us(pinv_s)


def measure() -> dict[str, float]:
    """Median µs of the NSB step with OA active and with no subtask, each beside a 3×9 pinv
    of the same run, and their ratios to it."""
    cfg = load_scenario(SCENARIO).cases[1].config  # with OA
    rig = RigModel(cfg.rig)
    nsb = cfg.controller.nsb
    off = dataclasses.replace(nsb, subtasks=dataclasses.replace(
        nsb.subtasks, obstacle_avoidance=dataclasses.replace(nsb.subtasks.obstacle_avoidance,
                                                             gain=0.0)))
    q0 = np.array([-0.3, 0.0, 1.5, 0.02, -0.03, 0.1, 0.0, 0.6, 1.1])  # 0.8 m from the obstacle
    out = {}
    for name, config in (("oa_active", nsb), ("no_subtask", off)):
        step, pinv = time_steps(NsbGenerator(config, rig), q0)
        out[f"nsb_step_{name}_median_us"] = step
        out[f"pinv_3x9_{name}_median_us"] = pinv
        out[f"nsb_step_{name}_per_pinv"] = step / pinv
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_argument(parser)
    args = parser.parse_args()
    r = measure()
    for name, label in (("oa_active", "NSB step, OA active"), ("no_subtask",
                                                               "NSB step, no subtask")):
        print(f"{label:22s}: median {r[f'nsb_step_{name}_median_us']:6.1f} µs   (3x9 pinv "
              f"{r[f'pinv_3x9_{name}_median_us']:5.1f} µs, ratio "
              f"{r[f'nsb_step_{name}_per_pinv']:4.1f}x)")
    write_json(args.json, r)


if __name__ == "__main__":
    main()
