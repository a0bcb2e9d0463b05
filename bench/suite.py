"""Every benchmark in one run: results/bench/results.json and the table doc/benchmarks.md.

    .venv/bin/python bench/suite.py [--quick] [--only NAME ...] [--workers N]

Parts, in order: each benchmark script (control-step cost, NSB step cost, mission sampling
cost, lockstep speed, the PX4 link's stream, the bus cycle, CDR conversions, the graph's CPU and
sample ages, the k_sub sweep),
run in a process of its own with ``--json`` (a script that takes no ``--json`` is reported by
its printed lines), then the twin sweeps (:mod:`aerial_manip_ros.twin.sweep`: MOCAP noise and
latency, mass, inertia, payload and wind on the paper's two examples, the Section V scenario and
a mission of the new kinds, each for the paper's scheme, the baseline and the ablations; and the
rig's UAV gains under an attitude bias). A fixed pure-Python + numpy workload is timed at the
start and at the end; every timing (a number in µs or ms) is also given as a multiple of it.
``--quick`` runs a reduced grid (two values per sweep, flights cut a few seconds after
take-off, shorter benchmarks) for development. Each part's failure is a row of the table; the
last line is the verdict, and the exit status is 1 if any part failed.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import timeit
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import load, merge
from aerial_manip_ros.core.trajectory import MissionConfig
from aerial_manip_ros.twin import sweep as sw
from aerial_manip_ros.twin.scenario import read_scenario_yaml

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"


@dataclass(frozen=True)
class Script:
    """A benchmark script of bench/, its arguments in a full and in a quick run."""

    name: str
    file: str
    what: str
    args: tuple[str, ...] = ()
    quick_args: tuple[str, ...] = ()
    timeout_s: float = 600.0
    default: bool = True  # run without --only


SCRIPTS = (
    Script("control_step", "bench_control_step.py", "one control step (NSB + UAV + arm), µs"),
    Script("nsb_step", "bench_nsb_step.py", "one NSB reference step alone, µs"),
    Script("missions", "bench_missions.py", "one mission sample per kind of segment, µs",
           quick_args=("--number", "2000")),
    Script("lockstep", "bench_lockstep.py", "lockstep runner on Example 2, real-time factor",
           quick_args=("--duration", "10")),
    Script("px4_link", "bench_px4_link.py", "PX4 link's 200 Hz setpoint stream: rate, jitter",
           args=("--duration", "60"), quick_args=("--duration", "5")),
    Script("xm430_cycle", "bench_xm430_cycle.py", "arm bus cycle at 1 Mbps against the emulator",
           quick_args=("--cycles", "500")),
    Script("cdr", "bench_cdr.py", "message conversions, rclpy vs nodes/cdr.py, µs",
           quick_args=("--number", "300")),
    Script("graph", "bench_graph.py", "demo graph against the twin: CPU, sample ages, rates",
           quick_args=("--duration", "10", "--no-profile")),
    Script("ksub", "bench_ksub.py", "Example 2 with OA over k_sub: the gain's effect",
           quick_args=("--gains", "0", "1")),
    Script("flights", "bench_flights.py", "demo flight again and again (only with --only)",
           args=("--runs", "3", "--out", "results/bench/flights"),
           quick_args=("--runs", "1", "--out", "results/bench/flights"), timeout_s=900.0,
           default=False),
)
PARTS = (*(s.name for s in SCRIPTS), "sweeps")


@dataclass
class Part:
    """The outcome of one part: its numbers, the lines it printed, or why it failed."""

    name: str
    what: str
    status: str = "ok"
    numbers: dict[str, float] = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)
    error: str | None = None
    wall_s: float = 0.0
    files: list[str] = field(default_factory=list)  # what it wrote besides its numbers


# ---------------------------------------------------------------------------------------------
# The reference workload and the machine


REFERENCE = "a pure-Python loop of 1000 float operations + a numpy pseudo-inverse of a 3×9 matrix"


def reference_workload_us() -> float:
    """µs of one fixed workload (:data:`REFERENCE`; the pseudo-inverse is the EE Jacobian's
    size), the best of 7 runs of 200 each."""
    J = np.random.default_rng(0).normal(size=(3, 9))

    def work() -> None:
        total = 0.0
        for i in range(1000):
            total += (i % 7) * 0.5
        np.linalg.pinv(J)

    return 1e6 * min(timeit.repeat(work, number=200, repeat=7)) / 200


def machine() -> dict[str, Any]:
    """CPU model, cores, Python, numpy, the commit and the load average now."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain"],
                           capture_output=True, text=True).stdout.strip()
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "platform": platform.platform(),
            "commit": commit + (" + uncommitted changes" if dirty else ""),
            "load_average_start": list(os.getloadavg())}


def timing_ratio(key: str, value: float, reference_us: float) -> float | None:
    """``value`` as a multiple of the reference workload, when ``key`` is a timing."""
    scale = {"_us": 1.0, "_ms": 1e3}.get(key[-3:])
    return None if scale is None or reference_us <= 0 else value * scale / reference_us


# ---------------------------------------------------------------------------------------------
# Benchmark scripts


def run_script(script: Script, quick: bool) -> Part:
    """Run one bench/ script in its own process; its numbers from ``--json``."""
    part = Part(script.name, script.what)
    path = ROOT / "bench" / script.file
    if not path.exists():
        part.status, part.error = "failed", f"no script {path.relative_to(ROOT)}"
        return part
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    args = list(script.quick_args if quick else script.args)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "numbers.json"
        for command in ([sys.executable, str(path), *args, "--json", str(out)],
                        [sys.executable, str(path), *args]):
            try:
                proc = subprocess.run(command, cwd=ROOT, env=env, capture_output=True,
                                      text=True, timeout=script.timeout_s)
            except subprocess.TimeoutExpired:
                part.status, part.error = "failed", f"timed out after {script.timeout_s:.0f} s"
                return part
            if not (proc.returncode == 2 and "unrecognized arguments: --json" in proc.stderr):
                break  # a script without --json is run again without it
        part.lines = proc.stdout.strip().splitlines()
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-3:]
            part.status, part.error = "failed", f"exit {proc.returncode}: " + " / ".join(tail)
        if out.exists():
            part.numbers = {k: float(v) for k, v in json.loads(out.read_text()).items()
                            if isinstance(v, int | float)}
    return part


# ---------------------------------------------------------------------------------------------
# Sweeps


@dataclass(frozen=True)
class Axis:
    """A swept variable: dotted keys, the values of a full and of a quick run, and how a value
    is written for a scenario (``setting(value, base)``; None: as it is)."""

    name: str
    label: str
    keys: tuple[str, ...]
    values: tuple[float, ...]
    quick_values: tuple[float, ...]
    setting: Callable[[float, Base], Any] | None = None


AXES = (
    Axis("noise", "MOCAP position noise σ [m]", ("measurement.noise_position_m",),
         (0.0, 0.001, 0.003, 0.01), (0.0, 0.01)),
    Axis("latency", "MOCAP latency [s]", ("measurement.latency_s",), (0.0, 0.01, 0.03),
         (0.0, 0.03)),
    # 1 is the scenario as written (NOMINAL): flown once for all axes, kept in the quick grid
    Axis("mass", "true mass / model mass", ("plant.mass_scale",),
         (0.7, 0.85, 1.0, 1.15, 1.3), (0.7, 1.0, 1.3)),
    Axis("inertia", "true inertia / model inertia", ("plant.inertia_scale",),
         (0.7, 0.85, 1.0, 1.15, 1.3), (0.7, 1.0, 1.3)),
    # no payload is the nominal flight (the same cell as the other sweeps' nominal one)
    Axis("payload", "payload picked up at mid-path [kg]", ("plant.payload",),
         (0.0, 0.1, 0.2, 0.3), (0.0, 0.3),
         lambda m, base: {"mass_kg": m, "t_s": base.mid_path_s} if m else {"mass_kg": 0.0}),
    Axis("wind", "constant wind force along x [N]", ("plant.wind.force_N",),
         (0.0, 1.0, 2.0, 4.0), (0.0, 4.0), lambda x, base: [x, 0.0, 0.0]),
)
RIG_GAINS = Axis("rig_gains", "k1 = k2 of the UAV position loop, with a 0.035 rad (2°) roll "
                 "bias and PX4's inner loop", ("controller.uav.k1", "controller.uav.k2"),
                 (1.0, 2.0, 3.0), (1.0, 2.0), lambda k, base: [k, k, k])
RIG_GAINS_CONTROLLERS = {
    "gamma_Fq=(0.01,0.01,0)": {"controller": {"uav": {"gamma_Fq": [0.01, 0.01, 0.0]}}},
    "gamma_Fq=(1,1,0)": {"controller": {"uav": {"gamma_Fq": [1.0, 1.0, 0.0]}}}}
RIG_GAINS_FIXED = {"measurement": {"attitude_bias_rad": [0.035, 0.0]},
                   "controller": {"inner_loop": "px4"}}
SWEPT_SCENARIOS = (("example1_jal", "with_jal"), ("example2_oa", "with_oa"),
                   ("section5_experiment", "with_oa"), ("missions", "sequence"))
"""(scenario file stem, base case; None: its first case)."""
RIG_SCENARIO = "section5_experiment"
QUICK_AFTER_PATH_START_S = 4.0  # a quick flight ends this long after the path starts


@dataclass(frozen=True)
class Base:
    """What a sweep needs of a scenario: its file, base case, flight length, obstacles."""

    path: Path
    case: str
    duration_s: float | None
    path_start_s: float
    end_s: float
    has_obstacles: bool

    @property
    def mid_path_s(self) -> float:
        """Halfway between the start of the path (after take-off and hold) and the end."""
        return self.path_start_s + (self.end_s - self.path_start_s) / 2


def scenario_base(stem: str, case: str | None, quick: bool) -> Base:
    """Read what the sweeps of scenario ``stem`` need (raises ConfigError)."""
    path = SCENARIOS / f"{stem}.yaml"
    data = read_scenario_yaml(path)
    cases = [c for c in data.get("cases") or [] if isinstance(c, Mapping)]
    if not cases:
        raise ConfigError(f"{stem}.cases", None, "no cases")
    chosen = case or cases[0].get("name")
    by_name = {c.get("name"): c for c in cases}
    if chosen not in by_name:
        raise ConfigError(f"{stem}.cases", chosen, f"no such case; cases: {sorted(by_name)}")
    resolved = merge({k: v for k, v in data.items() if k != "cases"},
                     by_name[chosen].get("set") or {})
    mission = load(MissionConfig, resolved.get("mission") or {}, "mission")
    path_start_s = mission.takeoff.duration_s + mission.takeoff.hold_s
    duration_s = (min(mission.duration_s, path_start_s + QUICK_AFTER_PATH_START_S) if quick
                  else None)
    obstacles = (((resolved.get("controller") or {}).get("nsb") or {}).get("subtasks")
                 or {}).get("obstacle_avoidance", {}).get("obstacles")
    return Base(path, chosen, duration_s, path_start_s,
                mission.duration_s if duration_s is None else duration_s, bool(obstacles))


def build_sweeps(quick: bool) -> tuple[list[sw.Sweep], list[str]]:
    """The sweeps of the suite, and the scenarios that could not be read (as messages)."""
    sweeps, errors = [], []

    def add(base: Base, stem: str, axis: Axis, controllers: Mapping, fixed: Mapping) -> None:
        values = axis.quick_values if quick else axis.values
        settings = (None if axis.setting is None else
                    tuple(axis.setting(v, base) for v in values))
        sweeps.append(sw.Sweep(f"{stem}.{axis.name}", base.path, base.case, axis.keys, values,
                               controllers, settings=settings, fixed=fixed,
                               duration_s=base.duration_s,
                               label=f"{stem} ({base.case}): {axis.label}"))

    for stem, case in SWEPT_SCENARIOS:
        try:
            base = scenario_base(stem, case, quick)
        except ConfigError as err:
            errors.append(f"{stem}: {err}")
            continue
        controllers = {k: v for k, v in sw.CONTROLLERS.items()
                       if k != "oa_hard" or base.has_obstacles}
        for axis in AXES:
            add(base, stem, axis, controllers, {})
        if stem == RIG_SCENARIO:
            add(base, stem, RIG_GAINS, RIG_GAINS_CONTROLLERS, RIG_GAINS_FIXED)
    return sweeps, errors


NOMINAL = ("mass", 1.0)
"""The cell of each scenario as written: its mass sweep's value 1 (no scenario scales it)."""

CONTROLLER_NOTES = {
    "paper": "the paper's scheme (NSB + adaptive backstepping), as the scenario sets it",
    "baseline": "PX4-style cascaded position control and resolved-rate IK for the arm",
    "adaptation_off": "the paper's scheme with every estimate frozen at its initial value",
    "subtasks_off": "the paper's scheme with every subtask gain 0",
    "oa_hard": "the paper's scheme with OA switched on hard at R instead of smoothly",
}

CELL_COLUMNS = (("ee_rmse_after_takeoff_m", "EE RMSE [cm]", 100.0),
                ("ee_max_error_m", "EE max [cm]", 100.0),
                ("uav_rmse_m", "UAV RMSE [cm]", 100.0),
                ("min_obstacle_distance_m", "min obstacle distance [m]", 1.0),
                ("peak_thrust_N", "peak thrust [N]", 1.0),
                ("peak_joint_torque_Nm", "peak joint torque, largest joint [N·m]", 1.0),
                ("joints_within_limits_fraction", "joints within limits [%]", 100.0))
"""The metrics of a cell shown in the side-by-side table: key, header, scale."""


def run_sweep_part(quick: bool, out_dir: Path, plot_dir: Path, workers: int | None) -> Part:
    """Fly every sweep; plots into ``plot_dir``; the part fails if a scenario could not be read
    or a cell failed (a diverged cell is a result)."""
    part = Part("sweeps", "twin sweeps: RMSE vs noise, latency, mismatch, payload, wind, gains")
    sweeps, errors = build_sweeps(quick)
    results = sw.run_sweeps(sweeps, out_dir, workers=workers)
    counts = {sw.STATUS_OK: 0, sw.STATUS_DIVERGED: 0, sw.STATUS_FAILED: 0}
    first_failure: dict[str, str] = {}
    for result in results:
        if result.error:
            errors.append(f"{result.sweep.name}: {result.error}")
        for cell in result.cells:
            counts[cell["status"]] += 1
            if cell["status"] == sw.STATUS_FAILED:
                first_failure.setdefault(result.sweep.name, cell["error"].splitlines()[0])
        part.files.append(str(result.path))
        if result.cells:
            sw.write_plot(sw.load_result(result.path), plot_dir / f"{result.sweep.name}.png")
    part.numbers = {f"cells_{k}": float(v) for k, v in counts.items()}
    part.numbers["sweeps"] = float(len(results))
    flown = {c["key"]: c for r in results for c in r.cells if c.get("cpu_s") is not None}
    if flown:
        cpu_s = [c["cpu_s"] for c in flown.values()]
        part.numbers.update({
            "flights": float(len(flown)),
            "flight_wall_median_s": float(np.median([c["wall_s"] for c in flown.values()])),
            "flight_cpu_median_s": float(np.median(cpu_s)),
            "flights_cpu_total_s": float(np.sum(cpu_s)),
            "idle_wall_estimate_s": float(np.sum(cpu_s)) / (workers or os.cpu_count() or 1)})
    part.lines = errors + [f"{name}: first failed cell: {message}"
                           for name, message in first_failure.items()]
    if errors or counts[sw.STATUS_FAILED]:
        part.status = "failed"
        part.error = (f"{len(errors)} scenario(s)/sweep(s) not built, "
                      f"{counts[sw.STATUS_FAILED]} cell(s) failed")
    return part


# ---------------------------------------------------------------------------------------------
# The Markdown page


def _number(value: float | list[float] | None, scale: float = 1.0) -> str:
    """``value`` × ``scale`` in 3 significant digits; a list by its largest element."""
    if isinstance(value, list):
        value = max(value, default=None)
    if value is None or not np.isfinite(value):
        return "—"
    v = value * scale
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def _cell_text(cell: Mapping[str, Any] | None) -> str:
    if cell is None:
        return "—"
    if cell["status"] != sw.STATUS_OK:
        return cell["status"]
    m = cell["metrics"]
    return (f"{_number(m.get('ee_rmse_after_takeoff_m'), 100)} "
            f"({_number(m.get('ee_max_error_m'), 100)})")


def sweep_tables(files: list[str], plot_dir: Path, doc: Path) -> list[str]:
    """Markdown of the sweeps' JSON ``files``: the controllers side by side on each scenario as
    written (:data:`NOMINAL`), then a table per sweep (EE RMSE after take-off, EE max in
    parentheses, cm) with its plot."""
    lines: list[str] = []
    nominal: list[tuple[str, str, Mapping]] = []
    for path in files:
        result = sw.load_result(Path(path))
        lines += ["", f"### {result['label']}", ""]
        if result.get("error"):
            lines += [f"Not run: {result['error']}", ""]
            continue
        values = result["values"]
        lines += ["| controller | " + " | ".join(f"{v:g}" for v in values) + " |",
                  "|---|" + "---|" * len(values)]
        for controller in result["controllers"]:
            by_value = {c["value"]: c for c in result["cases"]
                        if c["controller"] == controller}
            lines.append(f"| {controller} | "
                         + " | ".join(_cell_text(by_value.get(v)) for v in values) + " |")
            if result["sweep"].endswith(f".{NOMINAL[0]}") and NOMINAL[1] in by_value:
                nominal.append((result["sweep"].split(".")[0], controller,
                                by_value[NOMINAL[1]]))
        plot = plot_dir / f"{result['sweep']}.png"
        if plot.exists():
            lines += ["", f"![{result['label']}]({os.path.relpath(plot, doc.parent)})"]
        if not result.get("complete", True):
            lines += ["", "(incomplete: the run was interrupted)"]
    if nominal:
        lines = ["", "### Side by side on each scenario as written", "",
                 "| scenario | controller | " + " | ".join(h for _, h, _ in CELL_COLUMNS) + " |",
                 "|---|---|" + "---|" * len(CELL_COLUMNS),
                 *(f"| {scenario} | {controller} | " + (
                     " | ".join(_number(cell["metrics"].get(k), s) for k, _, s in CELL_COLUMNS)
                     if cell["status"] == sw.STATUS_OK else
                     " | ".join([cell["status"]] * len(CELL_COLUMNS))) + " |"
                   for scenario, controller, cell in nominal),
                 "", "Per sweep: EE RMSE after take-off in cm (EE max error in parentheses), "
                 "one column per value of the swept variable; `diverged`: the flight left the "
                 "envelope (crash, flip), `failed`: it could not be flown (the message is in "
                 "the sweep's JSON file).", *lines]
    if lines:
        lines = ["", "Controllers: " + "; ".join(f"`{k}` {v}" for k, v in CONTROLLER_NOTES.items())
                 + ".", *lines]
    return lines


def write_doc(doc: Path, results: Mapping[str, Any], plot_dir: Path) -> None:
    """doc/benchmarks.md from the suite's ``results`` (and the sweeps' files they name)."""
    m = results["machine"]
    ref = results["reference_us"]
    mean_ref = float(np.mean(ref))
    lines = [
        "# Benchmarks", "",
        f"Written by `bench/suite.py{' --quick' if results['quick'] else ''}` on "
        f"{results['date']} (commit {m['commit']}) in {results['wall_s'] / 60:.1f} min. "
        "Do not edit: run the suite again.", "",
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}, "
        f"{m['platform']}; load average (1, 5, 15 min) "
        f"{', '.join(f'{x:.2f}' for x in m['load_average_start'])} at the start, "
        f"{', '.join(f'{x:.2f}' for x in m['load_average_end'])} at the end.", "",
        f"Reference workload ({REFERENCE}): {ref[0]:.0f} µs at the start, {ref[1]:.0f} µs at "
        f"the end; the column × ref gives each timing as a multiple of their mean "
        f"({mean_ref:.0f} µs).", "",
        "| part | status | wall [s] | what |", "|---|---|---|---|",
        *(f"| {p['name']} | {p['status']}{': ' + p['error'] if p['error'] else ''} | "
          f"{p['wall_s']:.0f} | {p['what']} |" for p in results["parts"]),
        "", "## Numbers", "", "| part | quantity | value | × ref |", "|---|---|---|---|"]
    for p in results["parts"]:
        for key, value in p["numbers"].items():
            ratio = timing_ratio(key, value, mean_ref)
            lines.append(f"| {p['name']} | {key} | {_number(value)} | "
                         f"{'' if ratio is None else f'{ratio:.3g}'} |")
        if not p["numbers"] and p["lines"]:
            lines += [f"| {p['name']} | (printed) | {line.replace('|', '/')} | |"
                      for line in p["lines"]]
    files = [f for p in results["parts"] if p["name"] == "sweeps" for f in p["files"]]
    sweeps = sweep_tables(files, plot_dir, doc)
    if sweeps:
        lines += ["", "## Sweeps", *sweeps]
    lines += ["", f"**{results['verdict']}**", ""]
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines), encoding="utf-8")


# ---------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="reduced grid, shorter runs")
    parser.add_argument("--only", action="append", choices=PARTS, default=None,
                        help="run only this part (repeatable)")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "bench",
                        help="results.json and the sweeps' JSON files")
    parser.add_argument("--doc", type=Path, default=ROOT / "doc" / "benchmarks.md",
                        help="the Markdown table; the plots go into its <stem>/ folder")
    parser.add_argument("--workers", type=int, default=None,
                        help="sweep processes (default: the CPU count)")
    args = parser.parse_args(argv)
    wanted = args.only or [s.name for s in SCRIPTS if s.default] + ["sweeps"]
    t0 = time.perf_counter()
    info = machine()
    reference = [reference_workload_us()]
    print(f"reference workload: {reference[0]:.0f} µs", flush=True)
    sweep_dir = args.out / "sweeps"
    plot_dir = args.doc.parent / args.doc.stem
    parts: list[Part] = []
    for script in SCRIPTS:
        if script.name in wanted:
            print(f"== {script.name}: {script.what}", flush=True)
            t = time.perf_counter()
            parts.append(run_script(script, args.quick))
            parts[-1].wall_s = time.perf_counter() - t
            for line in parts[-1].lines:
                print(f"   {line}")
    if "sweeps" in wanted:
        print("== sweeps", flush=True)
        t = time.perf_counter()
        for stale in [*sweep_dir.glob("*.json"), *plot_dir.glob("*.png")]:
            stale.unlink()
        try:
            parts.append(run_sweep_part(args.quick, sweep_dir, plot_dir, args.workers))
        except Exception as err:  # the table reports it like any other part
            parts.append(Part("sweeps", "twin sweeps", "failed",
                              error=f"{type(err).__name__}: {err}"))
        parts[-1].wall_s = time.perf_counter() - t
        for line in parts[-1].lines:
            print(f"   {line}")
    reference.append(reference_workload_us())
    info["load_average_end"] = list(os.getloadavg())
    failed = [p.name for p in parts if p.status != "ok"]
    verdict = (f"FAIL: {len(failed)} of {len(parts)} parts failed ({', '.join(failed)})"
               if failed else f"PASS: all {len(parts)} parts ran")
    results = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
               "quick": args.quick, "machine": info, "reference_us": reference,
               "wall_s": time.perf_counter() - t0, "verdict": verdict,
               "parts": [vars(p) for p in parts]}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n",
                                           encoding="utf-8")
    write_doc(args.doc, results, plot_dir)
    print(f"results: {args.out / 'results.json'}, table: {args.doc}")
    print(verdict)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
