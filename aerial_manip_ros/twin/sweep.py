"""Sweeps: one scenario case flown over the values of one swept key, once per controller.

A :class:`Sweep` names a base case of a scenario YAML, the dotted key(s) it sweeps (as in a
case's ``set``), the values, and the controllers to compare, each a named mapping of overrides
(:data:`CONTROLLERS`: the paper's scheme, the baseline, the ablations). Every cell of the grid
controllers × values is a scenario of one case, validated by
:func:`~aerial_manip_ros.twin.scenario.scenario_from_dict` and flown by
:func:`~aerial_manip_ros.twin.runner.run_case` in a worker process; its metrics are those of
:func:`~aerial_manip_ros.twin.metrics.case_metrics`. Overrides merge in the order: the base
case's ``set``, the sweep's ``fixed``, the controller's, the swept value's.

:func:`run_sweeps` runs the cells of several sweeps in one process pool (a cell shared by two
sweeps — the nominal one, say — is flown once), draws a progress bar, and rewrites each sweep's
JSON file as its cells finish: an interrupted run keeps what finished. A cell that diverges or
fails (an invalid key, an exception) is recorded with its status and message; the sweep goes on.
:func:`write_plot` draws the RMSE against the swept value, one line per controller.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..core.errors import ConfigError
from ..core.params import merge
from .metrics import case_metrics, write_metrics
from .progress import Progress
from .runner import CaseDiverged, run_case
from .scenario import read_scenario_yaml, scenario_from_dict

_ADAPTATION_OFF = {"adaptation": False}
CONTROLLERS: dict[str, dict[str, Any]] = {
    "paper": {},
    "baseline": {"controller": {"scheme": "baseline"}},
    "adaptation_off": {"controller": {"uav": _ADAPTATION_OFF, "attitude": _ADAPTATION_OFF,
                                      "arm": _ADAPTATION_OFF}},
    "subtasks_off": {"controller": {"nsb": {"subtasks": {
        "joint_limits": {"gain": 0.0}, "obstacle_avoidance": {"gain": 0.0}}}}},
    "oa_hard": {"controller": {"nsb": {"subtasks": {
        "obstacle_avoidance": {"activation": "hard"}}}}},
}
"""The controllers compared in a sweep: overrides of the scenario, by name."""

STATUS_OK, STATUS_DIVERGED, STATUS_FAILED = "ok", "diverged", "failed"

FlyFunction = Callable[[Mapping[str, Any], float | None], dict[str, Any]]
"""Flies a one-case scenario mapping for a duration (None: its whole mission); returns metrics."""


def nested(key: str, value: Any) -> dict[str, Any]:
    """The override mapping that sets dotted ``key`` ("plant.wind.force_N") to ``value``."""
    out: Any = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


@dataclass(frozen=True)
class Sweep:
    """One scenario case over the values of the swept key(s), for each controller.

    ``keys`` are set together to each value (e.g. ``controller.uav.k1`` and ``.k2``);
    ``settings`` are what is written at them for each of ``values`` (the plotted numbers), by
    default the values themselves — e.g. ``[x, 0, 0]`` for a wind force ``x`` along x.
    ``controllers`` maps a name to its overrides; ``fixed`` overrides every cell;
    ``duration_s`` cuts every flight short (None: the whole mission).
    """

    name: str
    scenario: Path
    case: str
    keys: tuple[str, ...]
    values: tuple[float, ...]
    controllers: Mapping[str, Mapping[str, Any]]
    settings: tuple[Any, ...] | None = None
    fixed: Mapping[str, Any] = field(default_factory=dict)
    duration_s: float | None = None
    label: str = ""

    def __post_init__(self) -> None:
        if not all(c.isalnum() or c in "-_." for c in self.name):
            raise ConfigError("sweep.name", self.name, "use letters, digits, '-', '_' and '.'")
        if not self.keys or not self.values or not self.controllers:
            raise ConfigError(f"{self.name}.keys", self.keys,
                              "a sweep needs at least one key, one value and one controller")
        if self.settings is not None and len(self.settings) != len(self.values):
            raise ConfigError(f"{self.name}.settings", self.settings,
                              f"expected {len(self.values)} settings, one per value")


@dataclass(frozen=True)
class Cell:
    """One flight of a sweep: its scenario mapping (one case) and the key of what is flown."""

    controller: str
    value: float
    scenario: dict[str, Any]
    duration_s: float | None
    key: str


def cell_key(scenario: Mapping[str, Any], duration_s: float | None) -> str:
    """Hash of what a cell flies: its validated configuration when it validates (so that two
    sweeps' nominal cells, written differently, are one flight), else its mapping."""
    try:
        text = repr(scenario_from_dict(scenario).cases[0].config)
    except ConfigError:
        text = json.dumps(scenario["cases"][0]["set"], sort_keys=True, default=str)
    return hashlib.sha256(f"{text}|{duration_s}".encode()).hexdigest()[:16]



def cells(sweep: Sweep, base: Mapping[str, Any] | None = None) -> list[Cell]:
    """The grid of ``sweep``, controllers (outer) × values (inner); ``base`` is the scenario
    mapping (read from ``sweep.scenario`` when None).

    Raises:
        ConfigError: when the scenario has no case named ``sweep.case``.
    """
    base = read_scenario_yaml(sweep.scenario) if base is None else base
    by_name = {c.get("name"): c for c in base.get("cases") or [] if isinstance(c, Mapping)}
    if sweep.case not in by_name:
        raise ConfigError(f"{sweep.name}.case", sweep.case,
                          f"no such case in {sweep.scenario}; cases: {sorted(by_name)}")
    case_set = by_name[sweep.case].get("set") or {}
    settings = sweep.values if sweep.settings is None else sweep.settings
    grid = []
    for controller, overrides in sweep.controllers.items():
        for value, setting in zip(sweep.values, settings, strict=True):
            override = merge(merge(case_set, sweep.fixed), overrides)
            for key in sweep.keys:
                override = merge(override, nested(key, setting))
            scenario = {**{k: v for k, v in base.items() if k != "cases"},
                        "cases": [{"name": f"{controller}_{value:g}", "set": override}]}
            grid.append(Cell(controller, float(value), scenario, sweep.duration_s,
                             cell_key(scenario, sweep.duration_s)))
    return grid


def fly_cell(scenario: Mapping[str, Any], duration_s: float | None) -> dict[str, Any]:
    """Fly the one case of ``scenario`` in lockstep; its :func:`case_metrics`."""
    case = scenario_from_dict(scenario).cases[0]
    return case_metrics(run_case(case, duration_s=duration_s))


def run_cell(fly: FlyFunction, scenario: Mapping[str, Any],
             duration_s: float | None) -> dict[str, Any]:
    """``fly`` one cell and record its outcome: ``status`` (ok, diverged, failed), ``metrics``
    (None unless ok), ``error`` (the message, None if ok), ``wall_s`` and ``cpu_s`` (the
    process's CPU time, what sizes a grid on a loaded machine). Never raises."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    status, metrics, error = STATUS_OK, None, None
    try:
        metrics = fly(scenario, duration_s)
    except CaseDiverged as err:
        status, error = STATUS_DIVERGED, str(err)
    except ConfigError as err:
        status, error = STATUS_FAILED, f"ConfigError: {err}"
    except Exception as err:  # a broken cell is a result, not a crash
        status = STATUS_FAILED
        error = f"{type(err).__name__}: {err}\n{traceback.format_exc(limit=4)}"
    return {"status": status, "metrics": metrics, "error": error,
            "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}


@dataclass
class SweepResult:
    """The finished cells of one sweep (in grid order) and where its JSON file is."""

    sweep: Sweep
    path: Path
    cells: list[dict[str, Any]] = field(default_factory=list)
    error: str | None = None  # the sweep could not be built (e.g. a missing scenario)


def _sweep_header(sweep: Sweep) -> dict[str, Any]:
    return {"sweep": sweep.name, "label": sweep.label or sweep.name,
            "scenario_file": str(sweep.scenario), "case": sweep.case, "keys": list(sweep.keys),
            "values": list(sweep.values), "controllers": list(sweep.controllers),
            "duration_s": sweep.duration_s}


def save_result(result: SweepResult, complete: bool) -> None:
    """Write ``result`` to its JSON file, atomically (see :func:`write_metrics`)."""
    write_metrics(result.path, result.sweep.name, result.cells,
                  {**_sweep_header(result.sweep), "complete": complete, "error": result.error})


def load_result(path: Path) -> dict[str, Any]:
    """A sweep's JSON file as written by :func:`save_result`."""
    return json.loads(Path(path).read_text(encoding="utf-8"))


def run_sweeps(sweeps: Sequence[Sweep], out_dir: Path, fly: FlyFunction = fly_cell,
               workers: int | None = None, progress: bool | None = None) -> list[SweepResult]:
    """Fly every cell of ``sweeps`` in a pool of ``workers`` processes (default: the CPU count)
    and write ``out_dir/<sweep>.json`` as cells finish; ``progress`` as Progress's ``enabled``.

    ``fly`` must be picklable (a module-level function). A sweep that cannot be built is
    recorded with its ``error`` and no cells.
    """
    out_dir = Path(out_dir)
    results, grids = [], []
    for sweep in sweeps:
        result = SweepResult(sweep, out_dir / f"{sweep.name}.json")
        try:
            grid = cells(sweep)
        except ConfigError as err:
            grid, result.error = [], str(err)
        results.append(result)
        grids.append(grid)
        save_result(result, complete=not grid)
    unique = {cell.key: cell for grid in grids for cell in grid}
    if not unique:
        return results
    records: dict[str, dict[str, Any]] = {}

    def publish(key: str, record: dict[str, Any]) -> None:
        records[key] = record
        for result, grid in zip(results, grids, strict=True):
            if any(cell.key == key for cell in grid):
                result.cells = [{"controller": c.controller, "value": c.value, "key": c.key,
                                 **records[c.key]} for c in grid if c.key in records]
                save_result(result, complete=len(result.cells) == len(grid))

    workers = workers or os.cpu_count() or 1
    counts = {STATUS_OK: 0, STATUS_DIVERGED: 0, STATUS_FAILED: 0}
    with (Progress(len(unique), f"sweeps ({len(unique)} flights, {workers} workers)",
                   enabled=progress) as bar,
          ProcessPoolExecutor(max_workers=workers) as pool):
        pending: dict[Future, str] = {
            pool.submit(run_cell, fly, cell.scenario, cell.duration_s): key
            for key, cell in unique.items()}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    key = pending.pop(future)
                    try:
                        record = future.result()
                    except Exception as err:  # the worker process died
                        record = {"status": STATUS_FAILED, "metrics": None,
                                  "error": f"{type(err).__name__}: {err}", "wall_s": None,
                                  "cpu_s": None}
                    counts[record["status"]] += 1
                    publish(key, record)
                    bar.update(len(records), suffix=", ".join(
                        f"{n} {s}" for s, n in counts.items() if n))
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    return results


def series(result: Mapping[str, Any], metric: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per controller of a sweep's JSON mapping: (values, ``metric``), NaN where a cell did not
    finish ok or has no such metric; values in the sweep's order."""
    out = {}
    for controller in result["controllers"]:
        by_value = {c["value"]: c for c in result["cases"] if c["controller"] == controller}
        values = np.array(result["values"], dtype=float)
        ys = [by_value[v]["metrics"].get(metric, np.nan)
              if v in by_value and by_value[v]["status"] == STATUS_OK else np.nan
              for v in values]
        out[controller] = (values, np.array([np.nan if y is None else y for y in ys], float))
    return out


PLOTTED = (("ee_rmse_after_takeoff_m", "EE RMSE after take-off [cm]"),
           ("uav_rmse_m", "UAV RMSE [cm]"))


def write_plot(result: Mapping[str, Any], path: Path) -> Path:
    """PNG of :data:`PLOTTED` (in cm) against the swept value, one line per controller; a
    cell that diverged or failed is a gap in its line and an ✕ at the top of the axes."""
    figure = Figure(figsize=(10, 4), dpi=110, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(PLOTTED))
    for ax, (metric, ylabel) in zip(axes, PLOTTED, strict=True):
        for controller, (xs, ys) in series(result, metric).items():
            line, = ax.plot(xs, ys * 100.0, "o-", label=controller)
            broken = np.isnan(ys)
            if np.any(broken):
                ax.plot(xs[broken], np.ones(int(broken.sum())), "x", color=line.get_color(),
                        markersize=9, transform=ax.get_xaxis_transform(), clip_on=False)
        ax.set_xlabel(" = ".join(result["keys"]))
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize="small")
    figure.suptitle(result.get("label") or result["sweep"])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path)
    return path
