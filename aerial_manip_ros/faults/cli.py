"""``aerial-manip-faults [--only GLOB] [--fast] [--out DIR]``: the fault campaign.

Injects every fault of the failsafe table into the twin (or the part of it the fault concerns),
one case after the other, and prints one row per fault: the fault, the expected action, the
observed action, PASS/FAIL and what was lost; then the campaign's wall time and a verdict.
Writes DIR/faults.md (the table) and DIR/faults.json. Exit status 0 if every case passed and
nothing was lost, 1 otherwise, 2 for a pattern that selects nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .base import CaseContext, CaseResult, run_case
from .registry import all_cases, select


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(results: list[CaseResult]) -> str:
    rows = ["| fault | expected action | observed action | result | lost |",
            "|---|---|---|---|---|"]
    for r in results:
        lost = "; ".join(r.outcome.lost) or "nothing"
        rows.append(f"| `{r.case.name}`: {_cell(r.case.fault)} | {_cell(r.case.expected)} | "
                    f"{_cell(r.outcome.observed)} | {'PASS' if r.outcome.ok else 'FAIL'} | "
                    f"{_cell(lost)} |")
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aerial-manip-faults",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append", default=None, metavar="GLOB",
                        help="run only the cases matching this name pattern (repeatable), "
                             "e.g. 'mocap.*'")
    parser.add_argument("--fast", action="store_true", help="leave out the slow cases")
    parser.add_argument("--list", action="store_true", help="list the cases and exit")
    parser.add_argument("--out", type=Path, default=Path("results/faults"),
                        help="where faults.md and faults.json go (and each case's files)")
    args = parser.parse_args(argv)

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    args.out = args.out.resolve()  # the cases change directories and build paths in it
    cases = select(all_cases(), args.only, args.fast)
    if not cases:
        print(f"aerial-manip-faults: no case matches {args.only}", file=sys.stderr)
        return 2
    if args.list:
        for c in cases:
            print(f"{c.name:40s} {'slow' if c.slow else 'fast'}  {c.fault}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    results: list[CaseResult] = []
    t0 = time.monotonic()
    for i, case in enumerate(cases, 1):
        print(f"[{i}/{len(cases)}] {case.name}: {case.fault}", flush=True)
        result = run_case(case, CaseContext(args.out / case.name, domain))
        mark = "PASS" if result.outcome.ok else "FAIL"
        lost = "; ".join(result.outcome.lost) or "nothing lost"
        print(f"    {mark} ({result.wall_s:.1f} s): {result.outcome.observed} — {lost}",
              flush=True)
        results.append(result)
    wall = time.monotonic() - t0
    table = markdown_table(results)
    failed = [r.case.name for r in results if not r.outcome.ok]
    verdict = (f"PASS: {len(results)} of {len(results)} faults handled as designed, nothing "
               f"lost ({wall:.0f} s)" if not failed else
               f"FAIL: {len(failed)} of {len(results)} faults not as designed or with a loss: "
               f"{', '.join(failed)} ({wall:.0f} s)")
    (args.out / "faults.md").write_text(table + f"\nCampaign wall time: {wall:.0f} s.\n\n"
                                        f"{verdict}\n")
    (args.out / "faults.json").write_text(json.dumps({
        "wall_s": wall, "verdict": verdict,
        "cases": [{"name": r.case.name, "fault": r.case.fault, "expected": r.case.expected,
                   "observed": r.outcome.observed, "passed": r.outcome.passed,
                   "lost": r.outcome.lost, "wall_s": r.wall_s, "slow": r.case.slow,
                   "details": r.outcome.details} for r in results]}, indent=2, default=str))
    print()
    print(table)
    print(f"Campaign wall time: {wall:.0f} s ({len(results)} cases); table in "
          f"{args.out / 'faults.md'}")
    print(verdict)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
