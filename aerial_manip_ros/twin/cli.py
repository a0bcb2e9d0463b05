"""``aerial-manip-sim SCENARIO.yaml --out DIR``: fly every case of a scenario in the twin.

Writes DIR/<scenario name>/metrics.json and the PNG figures, prints where they are, and ends
with one verdict line: ``PASS: …`` when every case kept its end-effector RMSE after take-off
within ``--max-ee-rmse-cm`` (3 cm, the demo flight's gate) and its UAV outside every obstacle's
safety distance r, else ``FAIL: <case>: <gate> (<number>)``.
Exit status: 0 on PASS, 2 for an invalid scenario (nothing is run), 1 on FAIL or if a case
diverged.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..core.errors import ConfigError
from .figures import write_figures
from .metrics import case_metrics, write_metrics
from .progress import Progress
from .runner import CaseDiverged, run_case
from .scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aerial-manip-sim", description=__doc__.splitlines()[0])
    parser.add_argument("scenario", type=Path, help="scenario YAML (config/scenarios/*.yaml)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output directory")
    parser.add_argument("--case", action="append", default=None,
                        help="run only this case (repeatable)")
    parser.add_argument("--duration", type=float, default=None,
                        help="stop each case after this many seconds")
    parser.add_argument("--no-figures", action="store_true", help="write metrics.json only")
    parser.add_argument("--max-ee-rmse-cm", type=float, default=MAX_EE_RMSE_CM,
                        help="the verdict's gate on each case's EE RMSE after take-off (cm)")
    args = parser.parse_args(argv)

    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as err:
        print(f"aerial-manip-sim: invalid scenario {args.scenario}: {err}", file=sys.stderr)
        return 2
    cases = scenario.cases
    if args.case:
        unknown = sorted(set(args.case) - {c.name for c in cases})
        if unknown:
            print(f"aerial-manip-sim: no case {unknown[0]!r} in {args.scenario}; cases: "
                  f"{[c.name for c in cases]}", file=sys.stderr)
            return 2
        cases = tuple(c for c in cases if c.name in args.case)

    if args.duration is not None:
        takeoff = max(c.config.mission.takeoff.duration_s for c in cases)
        if not takeoff < args.duration:
            print(f"aerial-manip-sim: --duration {args.duration} must exceed the take-off "
                  f"({takeoff} s): the metrics are taken after take-off", file=sys.stderr)
            return 2

    out_dir = args.out / scenario.name
    out_dir.mkdir(parents=True, exist_ok=True)
    logs, metrics = [], []
    for i, case in enumerate(cases, 1):
        label = f"{scenario.name} [{i}/{len(cases)}] {case.name}"
        total = args.duration or case.config.mission.duration_s
        try:
            with Progress(total=total, label=label) as bar:
                log = run_case(case, duration_s=args.duration,
                               progress=lambda t, bar=bar: bar.update(t, suffix=f"t={t:5.1f}s"))
        except CaseDiverged as err:
            print(f"aerial-manip-sim: {err}", file=sys.stderr)
            print(f"FAIL: {scenario.name}: {err}")
            return 1
        logs.append(log)
        metrics.append(case_metrics(log))
        m = metrics[-1]
        margin = min((x for x in m["joint_margin_min_rad"] if x is not None), default=math.inf)
        print(f"{case.name}: EE RMSE after take-off {m['ee_rmse_after_takeoff_m'] * 100:.2f} cm, "
              f"UAV RMSE {m['uav_rmse_m'] * 100:.2f} cm, joints within limits "
              f"{m['joints_within_limits_fraction'] * 100:.0f} % (nearest {margin:.3f} rad)"
              + (f", min obstacle distance {m['min_obstacle_distance_m']:.3f} m"
                 if m["min_obstacle_distance_m"] is not None else "")
              + f", real-time factor {m['real_time_factor']:.1f}x")
    write_metrics(out_dir / "metrics.json", scenario.name, metrics,
                  {"title": scenario.title, "description": scenario.description})
    figures = [] if args.no_figures else write_figures(out_dir, scenario.title, logs)
    print(f"results: {out_dir}/metrics.json" + (f" and {len(figures)} figures (*.png)"
                                                 if figures else ""))
    failures = [f"{m['name']}: {gate}" for m in metrics
                for gate in verdict_failures(m, args.max_ee_rmse_cm)]
    if failures:
        print(f"FAIL: {scenario.name}: " + "; ".join(failures))
        return 1
    print(f"PASS: {scenario.name}: {len(metrics)} cases, EE RMSE after take-off "
          f"{min(m['ee_rmse_after_takeoff_m'] for m in metrics) * 100:.2f}-"
          f"{max(m['ee_rmse_after_takeoff_m'] for m in metrics) * 100:.2f} cm "
          f"(gate {args.max_ee_rmse_cm:g} cm), no UAV inside an obstacle's r")
    return 0


MAX_EE_RMSE_CM = 3.0
"""The verdict's default gate on a case's EE RMSE after take-off (the demo flight's)."""


def verdict_failures(metrics: dict, max_ee_rmse_cm: float) -> list[str]:
    """The gates a case's metrics break: EE RMSE after take-off above ``max_ee_rmse_cm``, the
    UAV inside an obstacle's safety distance r."""
    failures = []
    rmse_cm = metrics["ee_rmse_after_takeoff_m"] * 100
    if not rmse_cm <= max_ee_rmse_cm:
        failures.append(f"EE RMSE after take-off {rmse_cm:.2f} cm > {max_ee_rmse_cm:g} cm")
    clearance = metrics["min_obstacle_clearance_m"]
    if clearance is not None and clearance < 0.0:
        failures.append(f"UAV {-clearance * 100:.1f} cm inside an obstacle's r")
    return failures


if __name__ == "__main__":
    sys.exit(main())
