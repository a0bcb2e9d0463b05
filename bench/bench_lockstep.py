"""Real-time factor of the lockstep runner on the paper's Example 2 (aim: ≥ 20× on an idle
machine).

``--duration`` cuts every case short (default: the whole mission).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from benchjson import add_json_argument, write_json

from aerial_manip_ros.twin.runner import run_case
from aerial_manip_ros.twin.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "example2_oa.yaml"
AIM_RTF = 20.0


def measure(duration_s: float | None = None) -> dict[str, float]:
    """Per case and over all cases: simulated s, wall s, real-time factor; wall ms per
    simulated second."""
    scenario = load_scenario(SCENARIO)
    out: dict[str, float] = {}
    total_sim = total_wall = 0.0
    for case in scenario.cases:
        t0 = time.perf_counter()
        log = run_case(case, duration_s=duration_s)
        wall = time.perf_counter() - t0
        total_sim += log.sim_time_s
        total_wall += wall
        out[f"{case.name}_sim_s"] = log.sim_time_s
        out[f"{case.name}_wall_s"] = wall
        out[f"{case.name}_real_time_factor"] = log.sim_time_s / wall
    out["real_time_factor"] = total_sim / total_wall
    out["wall_per_sim_second_ms"] = 1e3 * total_wall / total_sim
    out["physics_hz"] = scenario.cases[0].config.rates.physics_hz
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="s of each case")
    add_json_argument(parser)
    args = parser.parse_args()
    result = measure(args.duration)
    names = [k.removesuffix("_sim_s") for k in result if k.endswith("_sim_s")]
    for name in names:
        print(f"{name}: {result[f'{name}_sim_s']:.1f} s simulated in "
              f"{result[f'{name}_wall_s']:.2f} s wall -> real-time factor "
              f"{result[f'{name}_real_time_factor']:.1f}x")
    rtf = result["real_time_factor"]
    print(f"Example 2, all cases: real-time factor {rtf:.1f}x (physics "
          f"{result['physics_hz']:.0f} Hz); aim >= {AIM_RTF:.0f}x -> "
          f"{'met' if rtf >= AIM_RTF else 'NOT met'}")
    write_json(args.json, result)


if __name__ == "__main__":
    main()
