"""Cost of one full control step (NSB + UAV position loop + arm loop), in µs.

Printed next to the cost of a 3×9 numpy pseudo-inverse measured in the same run, so the
figure can be read on a loaded machine. Aim: ≤ 50 µs median. The attitude torque loop (the
twin's stand-in for PX4) is reported apart.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from benchjson import add_json_argument, write_json

from aerial_manip_ros.twin.runner import Controllers
from aerial_manip_ros.twin.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "example2_oa.yaml"
N = 20000
AIM_US = 50.0


def percentiles(samples_s: list[float]) -> tuple[float, float]:
    us = np.array(samples_s) * 1e6
    return float(np.median(us)), float(np.percentile(us, 99))


def measure(n: int = N) -> dict[str, float]:
    """Median and p99 (µs) of the control step, of the attitude loop and of a 3×9 pinv, each
    over ``n`` interleaved samples after a warm-up."""
    case = load_scenario(SCENARIO).cases[1]  # with OA: both subtask code paths are exercised
    ctl = Controllers(case.config)
    rng = np.random.default_rng(0)
    q0 = np.array([0.2, 0.1, 1.3, 0.02, -0.03, 0.1, 0.0, 0.6, 1.1])
    ctl.nsb.reset(q0)
    ctl.attitude.reset(q0[3:6])
    clock = time.perf_counter
    step_s, att_s, pinv_s = [], [], []
    J = rng.normal(size=(3, 9))
    warm_up = min(1000, n // 10)
    for i in range(n + warm_up):
        q = q0 + 0.01 * rng.normal(size=9)
        v, eta_dot = 0.05 * rng.normal(size=3), 0.05 * rng.normal(size=3)
        p_ed = np.array([0.05, -0.1, 1.0]) + 0.01 * rng.normal(size=3)
        t0 = clock()
        ref = ctl.nsb.step(0.005, q, p_ed, np.zeros(3))
        cmd = ctl.uav.step(0.005, q[:3], v, q[3:6], ref.p_W_Bd, ref.v_W_Bd, ref.a_W_Bd,
                           ref.psi_d)
        ctl.arm.step(0.01, q[6:], eta_dot, ref.eta_d, ref.eta_dot_d, ref.eta_ddot_d)
        t1 = clock()
        ctl.attitude.step(0.005, q[3:6], np.zeros(3), np.array([cmd.roll_d, cmd.pitch_d]),
                          ref.psi_d, ref.psi_dot_d, ref.psi_ddot_d)
        t2 = clock()
        np.linalg.pinv(J)
        t3 = clock()
        if i >= warm_up:
            step_s.append(t1 - t0)
            att_s.append(t2 - t1)
            pinv_s.append(t3 - t2)
    out = {}
    for name, samples in (("control_step", step_s), ("attitude_step", att_s),
                          ("pinv_3x9", pinv_s)):
        out[f"{name}_median_us"], out[f"{name}_p99_us"] = percentiles(samples)
    out["control_step_per_pinv"] = out["control_step_median_us"] / out["pinv_3x9_median_us"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=N, help="samples")
    add_json_argument(parser)
    args = parser.parse_args()
    r = measure(args.number)
    print(f"control step (NSB + UAV + arm), {args.number} samples: "
          f"median {r['control_step_median_us']:.1f} µs, p99 {r['control_step_p99_us']:.1f} µs")
    print(f"attitude torque loop (twin only):          median {r['attitude_step_median_us']:.1f}"
          f" µs, p99 {r['attitude_step_p99_us']:.1f} µs")
    print(f"numpy pinv of a 3x9 matrix (same run):     median {r['pinv_3x9_median_us']:.1f} µs,"
          f" p99 {r['pinv_3x9_p99_us']:.1f} µs")
    s50 = r["control_step_median_us"]
    print(f"ratio control step / pinv: {r['control_step_per_pinv']:.1f}x (median); aim: median "
          f"<= {AIM_US:.0f} µs -> {'met' if s50 <= AIM_US else 'NOT met'}")
    write_json(args.json, r)


if __name__ == "__main__":
    main()
