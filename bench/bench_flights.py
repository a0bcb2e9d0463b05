"""Reliability of the demo flight: ``aerial-manip-bringup --fly`` again and again.

    bench/bench_flights.py [--runs 10] [--hog] [--out results/flights]

Runs the README's flight ``--runs`` times in a row (each a fresh graph of separate processes,
recorded and reported, its verdict the last line it prints), optionally with a one-core CPU
hog (``python3 -c 'while True: pass'``) running beside all of them, and prints each run's
verdict line, the EE RMSE and the rates, then ``N/M PASS``. Exits 1 unless every run passed:
a real-time flight that passes only sometimes is broken.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from benchjson import add_json_argument, write_json


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10, help="flights in a row")
    parser.add_argument("--hog", action="store_true", help="a one-core CPU hog beside them")
    parser.add_argument("--out", default="results/flights", help="a directory per run in it")
    parser.add_argument("--duration", type=float, default=None, help="flight, s (default: "
                                                                     "the bring-up's)")
    add_json_argument(parser)
    args = parser.parse_args()
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.hog else None
    passed = 0
    try:
        for run in range(1, args.runs + 1):
            out = Path(args.out) / f"run{run:02d}"
            command = [sys.executable, "-m", "aerial_manip_ros.nodes.bringup", "--fly",
                       "--no-figures", "--out", str(out)]
            if args.duration is not None:
                command += ["--duration", str(args.duration)]
            t0 = time.monotonic()
            result = subprocess.run(command, env=env, capture_output=True, text=True)
            lines = result.stdout.strip().splitlines()
            verdict = lines[-1] if lines else f"FAIL: no output ({result.stderr[-500:]})"
            ok = result.returncode == 0 and verdict.startswith("PASS")
            passed += ok
            print(f"run {run:2d} ({time.monotonic() - t0:4.0f} s, exit {result.returncode}): "
                  f"{verdict}", flush=True)
            if not ok and (out / "metrics.json").exists():
                events = json.loads((out / "metrics.json").read_text()).get("events", [])
                for event in events:
                    print(f"         {event}")
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    print(f"{passed}/{args.runs} PASS" + (" (with a one-core CPU hog)" if args.hog else ""))
    write_json(args.json, {"runs": args.runs, "passed": passed, "hog": float(args.hog)})
    return 0 if passed == args.runs else 1


if __name__ == "__main__":
    raise SystemExit(main())
