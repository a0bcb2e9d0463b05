"""µs per ``MissionTrajectory.sample`` call inside each kind of mission segment (the reference
node and the lockstep runner call it at 200 Hz). Each the best of 5 runs of ``--number`` calls at
times spread over the segment, and as a ratio to the floor of any sample(): allocating its three
returned 3-vectors (``np.empty(3)`` × 3), measured in the same run.
"""

from __future__ import annotations

import argparse
import math
import timeit

import numpy as np
from benchjson import add_json_argument, write_json

from aerial_manip_ros.core.params import load
from aerial_manip_ros.core.trajectory import MissionConfig, MissionTrajectory

START = [0.2, 0.0, 1.0]
SEGMENTS = {
    "takeoff": [{"type": "hold", "duration_s": 1.0}],  # timed in the take-off below
    "line": [{"type": "line", "to_m": [-0.4, 0.2, 1.2], "duration_s": 8.0}],
    "hold": [{"type": "hold", "duration_s": 8.0}],
    "circle": [{"type": "circle", "center_m": [-0.2, 0.0, 1.0], "radius_m": 0.4,
                "duration_s": 8.0}],
    "lemniscate": [{"type": "lemniscate", "center_m": START, "half_length_m": 0.4,
                    "duration_s": 8.0}],
    "arc": [{"type": "arc", "center_m": [-0.2, 0.0, 1.0], "radius_m": 0.4,
             "start_angle_rad": 0.0, "sweep_rad": math.pi, "duration_s": 8.0}],
    "waypoints_10": [{"type": "waypoints", "points": [
        {"t_s": 0.8 * (k + 1), "p_m": [0.2 - 0.05 * k, 0.1 * math.sin(k), 1.0]}
        for k in range(10)]}],
}


def microseconds_per_call(name: str, number: int) -> float:
    segments = SEGMENTS[name]
    if segments[0]["type"] != "lemniscate":
        segments = [{"type": "line", "from_m": START, "to_m": START, "duration_s": 1.0},
                    *segments]
    traj = MissionTrajectory(load(MissionConfig, {"segments": segments}, "mission"),
                             np.zeros(3))
    t0, t1 = (0.0, traj.takeoff_end_s) if name == "takeoff" else \
        (traj.boundaries_s[-2], traj.boundaries_s[-1])
    times = list(np.linspace(t0, t1, number))
    sample = traj.sample

    def run() -> None:
        for t in times:
            sample(t)

    return min(timeit.repeat(run, number=1, repeat=5)) / number * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--number", type=int, default=20000, help="calls per run")
    add_json_argument(parser)
    args = parser.parse_args()
    floor_us = min(timeit.repeat(lambda: (np.empty(3), np.empty(3), np.empty(3)),
                                 number=args.number, repeat=5)) / args.number * 1e6
    result = {"three_vectors_us": floor_us}
    for name in SEGMENTS:
        result[f"sample_{name}_us"] = microseconds_per_call(name, args.number)
    for key, value in result.items():
        print(f"{key:28s} {value:6.2f} µs  ({value / floor_us:4.1f}× three_vectors)")
    write_json(args.json, result)


if __name__ == "__main__":
    main()
