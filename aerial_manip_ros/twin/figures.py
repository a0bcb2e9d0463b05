"""PNG figures of one scenario with all its cases overlaid, after the paper's Figs. 4–9.

Each case has one colour throughout; a reference (desired EE path, NSB reference) is drawn
dashed, in black when every case shares it and in the case's colour otherwise. Obstacles are
drawn as circles of the safety distance r (solid) and the activation distance R (dotted).
Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas: no pyplot, no global
state, nothing kept alive after a call.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from aerial_manip_ros.twin.log import CaseLog, ObstacleLog
from aerial_manip_ros.twin.metrics import case_metrics, ee_error_W_m, obstacle_distances_m

DPI = 120
_AXIS_NAMES = ("x", "y", "z")
_PLANES = ((0, 1), (0, 2))  # the x–y and x–z projections
# Line styles that tell apart the columns of one case (obstacles, estimate components);
# "--" is left out because it marks references.
_COLUMN_STYLES = ("-", "-.", ":", (0, (5, 1, 1, 1, 1, 1)))
_OBSTACLE_COLOUR = "dimgray"
_LIMIT_COLOUR = "red"
_TAKEOFF_COLOUR = "grey"

Colour = tuple[float, ...] | str


def write_figures(out_dir: Path, scenario_title: str, logs: list[CaseLog]) -> list[Path]:
    """Write the scenario's figures as PNG files into ``out_dir`` and return their paths.

    Files: ``ee_trajectory.png`` (Figs. 4/6/12/13), ``ee_position.png`` (the same per axis vs
    t), ``uav_trajectory.png``, ``uav_position.png`` (Fig. 15), ``uav_error.png`` (Fig. 16),
    ``joint_angles.png`` (Figs. 5/17), ``joint_error.png`` (Fig. 18), ``obstacle_distance.png``
    (Fig. 7, only when a case has obstacles), ``ee_error.png`` (Figs. 8/14), ``rmse.png``
    (Figs. 9/19), ``attitude.png`` (Θ and its setpoint, only when a case logs the setpoint),
    ``commands.png`` (thrust, body torques when logged, joint torques) and ``estimates.png``
    (only when a case logs adaptive estimates).

    Raises:
        ValueError: when ``logs`` is empty, or a case has no samples after take-off.
    """
    if not logs:
        raise ValueError(f"write_figures({scenario_title!r}): no cases to plot")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    colours = _case_colours(len(logs))
    figures = {
        "ee_trajectory": _trajectory_figure(
            f"{scenario_title}: end-effector trajectory", logs, colours, "p_W_E", "p_W_Ed",
            with_3d=True),
        "ee_position": _per_axis_figure(
            f"{scenario_title}: end-effector position", logs, colours, "p_W_E", "p_W_Ed",
            [f"{name} (m)" for name in _AXIS_NAMES]),
        "uav_trajectory": _trajectory_figure(
            f"{scenario_title}: UAV trajectory and NSB reference", logs, colours, "p_W_B",
            "p_W_Bd", with_3d=False),
        "uav_position": _per_axis_figure(
            f"{scenario_title}: UAV position and reference", logs, colours, "p_W_B", "p_W_Bd",
            [f"{name} (m)" for name in _AXIS_NAMES]),
        "uav_error": _error_figure(
            f"{scenario_title}: UAV tracking error", logs, colours,
            lambda log: log.p_W_B - log.p_W_Bd, [f"e_{name} (m)" for name in _AXIS_NAMES],
            norm_label="|e| (m)"),
        "joint_angles": _joint_angles_figure(scenario_title, logs, colours),
        "joint_error": _error_figure(
            f"{scenario_title}: joint tracking error η − η_d", logs, colours,
            lambda log: log.eta_rad - log.eta_d_rad,
            [f"e_η{i + 1} (rad)" for i in range(logs[0].eta_rad.shape[1])]),
        "obstacle_distance": _obstacle_distance_figure(scenario_title, logs, colours),
        "ee_error": _error_figure(
            f"{scenario_title}: end-effector tracking error", logs, colours, ee_error_W_m,
            [f"e_{name} (m)" for name in _AXIS_NAMES], norm_label="|e| (m)"),
        "rmse": _rmse_figure(scenario_title, logs, colours),
        "attitude": _per_axis_figure(
            f"{scenario_title}: attitude and its setpoint", logs, colours, "euler_zxy_rad",
            "euler_d_rad", ["φ (rad)", "θ (rad)", "ψ (rad)"]),
        "commands": _commands_figure(scenario_title, logs, colours),
        "estimates": _estimates_figure(scenario_title, logs, colours),
    }
    paths = []
    for name, figure in figures.items():
        if figure is not None:
            path = out_dir / f"{name}.png"
            figure.savefig(path, dpi=DPI)
            paths.append(path)
    return paths


def _new_figure(title: str, width_in: float, height_in: float) -> Figure:
    """An empty titled figure on the Agg canvas, size in inches."""
    figure = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(figure)
    figure.suptitle(title)
    return figure


def _case_colours(n_cases: int) -> list[Colour]:
    """One colour per case, from the tab10 cycle (which has no black, kept for references)."""
    cycle = matplotlib.colormaps["tab10"].colors
    return [cycle[i % len(cycle)] for i in range(n_cases)]


def _references(logs: Sequence[CaseLog], colours: Sequence[Colour],
                key: str) -> list[tuple[str, Colour, CaseLog]]:
    """(label, colour, log) per reference ``key`` to draw; a single black one if cases share it."""
    first = logs[0]
    shared = all(np.array_equal(log.t_s, first.t_s)
                 and np.allclose(getattr(log, key), getattr(first, key), equal_nan=True)
                 for log in logs[1:])
    if shared:
        return [("desired", "black", first)]
    return [(f"{log.name} reference", colour, log)
            for log, colour in zip(logs, colours, strict=True)]


def _obstacles(logs: Sequence[CaseLog]) -> list[ObstacleLog]:
    """The distinct obstacles of all cases, in order of appearance."""
    return list(dict.fromkeys(obstacle for log in logs for obstacle in log.obstacles))


def _draw_obstacles(ax: Axes, obstacles: Sequence[ObstacleLog], plane: tuple[int, int]) -> None:
    """Circles of radius r (solid) and R (dotted) around each obstacle, projected on ``plane``."""
    for k, obstacle in enumerate(obstacles):
        center = (obstacle.center_W_m[plane[0]], obstacle.center_W_m[plane[1]])
        for radius_m, style, name in ((obstacle.safety_distance_m, "-", "safety distance r"),
                                      (obstacle.activation_distance_m, ":",
                                       "activation distance R")):
            ax.add_patch(Circle(center, radius_m, fill=False, color=_OBSTACLE_COLOUR,
                                linestyle=style, label=name if k == 0 else None))


def _mark_takeoff(ax: Axes, logs: Sequence[CaseLog]) -> None:
    """A vertical grey line at each distinct end of take-off."""
    for k, takeoff_end_s in enumerate(sorted({log.takeoff_end_s for log in logs})):
        ax.axvline(takeoff_end_s, color=_TAKEOFF_COLOUR, linewidth=1.0,
                   label="end of take-off" if k == 0 else None)


def _plot_columns(ax: Axes, t_s: np.ndarray, values: np.ndarray, colour: Colour, label: str,
                  linestyle: str | None = None) -> None:
    """Plot (N,) or (N, k) ``values`` against ``t_s``; columns get distinct styles and labels."""
    columns = values.reshape(len(t_s), -1)
    for k, column in enumerate(columns.T):
        ax.plot(t_s, column, color=colour,
                linestyle=linestyle or _COLUMN_STYLES[k % len(_COLUMN_STYLES)],
                label=label if columns.shape[1] == 1 else f"{label} [{k}]")


def _time_axes(figure: Figure, logs: Sequence[CaseLog], ylabels: Sequence[str]) -> list[Axes]:
    """One gridded subplot per label, stacked with a shared time axis and the take-off marked."""
    axes = figure.subplots(len(ylabels), 1, sharex=True, squeeze=False)[:, 0].tolist()
    for ax, ylabel in zip(axes, ylabels, strict=True):
        ax.set_ylabel(ylabel)
        ax.grid(True)
        _mark_takeoff(ax, logs)
    axes[-1].set_xlabel("t (s)")
    return axes


def _figure_legend(figure: Figure) -> None:
    """One legend below the axes, with each label of any subplot once."""
    entries: dict[str, object] = {}
    for ax in figure.axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    figure.legend(list(entries.values()), list(entries), loc="outside lower center",
                  ncols=min(len(entries), 4))


def _trajectory_figure(title: str, logs: Sequence[CaseLog], colours: Sequence[Colour],
                       measured_key: str, reference_key: str, with_3d: bool) -> Figure:
    """Measured paths and reference of the points ``measured_key``/``reference_key`` (m).

    A 3-D view when ``with_3d``, then the x–y and x–z projections with the obstacles.
    """
    n_columns = len(_PLANES) + int(with_3d)
    figure = _new_figure(title, 5.5 * n_columns, 5.5)
    views: list[tuple[Axes, tuple[int, ...]]] = []
    if with_3d:
        views.append((figure.add_subplot(1, n_columns, 1, projection="3d"), (0, 1, 2)))
    for plane in _PLANES:
        views.append((figure.add_subplot(1, n_columns, len(views) + 1), plane))

    references = _references(logs, colours, reference_key)
    obstacles = _obstacles(logs)
    for ax, dims in views:
        for log, colour in zip(logs, colours, strict=True):
            ax.plot(*getattr(log, measured_key)[:, dims].T, color=colour, label=log.name)
        for label, colour, log in references:
            ax.plot(*getattr(log, reference_key)[:, dims].T, color=colour, linestyle="--",
                    label=label)
        ax.set_xlabel(f"{_AXIS_NAMES[dims[0]]} (m)")
        ax.set_ylabel(f"{_AXIS_NAMES[dims[1]]} (m)")
        ax.grid(True)
        if len(dims) == 3:
            ax.set_zlabel(f"{_AXIS_NAMES[dims[2]]} (m)")
        else:
            _draw_obstacles(ax, obstacles, dims)
            ax.set_aspect("equal", adjustable="datalim")
    _figure_legend(figure)
    return figure


def _joint_angles_figure(scenario_title: str, logs: Sequence[CaseLog],
                         colours: Sequence[Colour]) -> Figure:
    """η and η_d (rad) per joint vs t, with the finite joint limits (Fig. 5)."""
    n_joints = logs[0].eta_rad.shape[1]
    figure = _new_figure(f"{scenario_title}: joint angles", 10.0, 2.6 * n_joints + 1.0)
    axes = _time_axes(figure, logs, [f"η{i + 1} (rad)" for i in range(n_joints)])
    references = _references(logs, colours, "eta_d_rad")
    for i, ax in enumerate(axes):
        for log, colour in zip(logs, colours, strict=True):
            _plot_columns(ax, log.t_s, log.eta_rad[:, i], colour, log.name)
        for label, colour, log in references:
            _plot_columns(ax, log.t_s, log.eta_d_rad[:, i], colour, label, linestyle="--")
        limits_rad = sorted({float(v) for log in logs for v in log.joint_limits_rad[i]
                             if np.isfinite(v)})
        for limit_rad in limits_rad:
            ax.axhline(limit_rad, color=_LIMIT_COLOUR, linestyle="--", linewidth=1.0,
                       label="joint limit")
    _figure_legend(figure)
    return figure


def _obstacle_distance_figure(scenario_title: str, logs: Sequence[CaseLog],
                              colours: Sequence[Colour]) -> Figure | None:
    """UAV–obstacle distance (m) vs t per case and obstacle, with R and r (Fig. 7); None if no
    case has obstacles."""
    obstacles = _obstacles(logs)
    if not obstacles:
        return None
    figure = _new_figure(f"{scenario_title}: UAV–obstacle distance", 10.0, 5.0)
    (ax,) = _time_axes(figure, logs, ["distance UAV–obstacle (m)"])
    for log, colour in zip(logs, colours, strict=True):
        if log.obstacles:
            _plot_columns(ax, log.t_s, obstacle_distances_m(log), colour, log.name)
    for radius_m, style, name in (
            *{(o.activation_distance_m, ":", "R") for o in obstacles},
            *{(o.safety_distance_m, "-", "r") for o in obstacles}):
        ax.axhline(radius_m, color=_OBSTACLE_COLOUR, linestyle=style,
                   label=f"{name} = {radius_m:.2f} m")
        ax.annotate(f"{name} = {radius_m:.2f} m", (1.0, radius_m),
                    xycoords=("axes fraction", "data"), xytext=(-4, 3),
                    textcoords="offset points", ha="right", va="bottom", color=_OBSTACLE_COLOUR)
    _figure_legend(figure)
    return figure


def _per_axis_figure(title: str, logs: Sequence[CaseLog], colours: Sequence[Colour],
                     measured_key: str, reference_key: str,
                     ylabels: Sequence[str]) -> Figure | None:
    """Each column of ``measured_key`` vs t, one subplot per column, with the reference
    ``reference_key`` dashed; None when no case logs the reference."""
    logs_with = [(log, colour) for log, colour in zip(logs, colours, strict=True)
                 if getattr(log, reference_key) is not None]
    if not logs_with:
        return None
    figure = _new_figure(title, 10.0, 2.6 * len(ylabels) + 1.0)
    axes = _time_axes(figure, logs, ylabels)
    references = _references([log for log, _ in logs_with], [c for _, c in logs_with],
                             reference_key)
    for i, ax in enumerate(axes):
        for log, colour in logs_with:
            _plot_columns(ax, log.t_s, getattr(log, measured_key)[:, i], colour, log.name)
        for label, colour, log in references:
            _plot_columns(ax, log.t_s, getattr(log, reference_key)[:, i], colour, label,
                          linestyle="--")
    _figure_legend(figure)
    return figure


def _error_figure(title: str, logs: Sequence[CaseLog], colours: Sequence[Colour],
                  error_of: Callable[[CaseLog], np.ndarray], ylabels: Sequence[str],
                  norm_label: str | None = None) -> Figure:
    """A tracking error (N, k) per column vs t, and its norm when ``norm_label`` is given
    (Figs. 8, 14, 16, 18)."""
    labels = [*ylabels, *([norm_label] if norm_label else [])]
    figure = _new_figure(title, 10.0, 2.2 * len(labels) + 1.0)
    axes = _time_axes(figure, logs, labels)
    for log, colour in zip(logs, colours, strict=True):
        error = error_of(log)
        columns = [*error.T, *([np.linalg.norm(error, axis=1)] if norm_label else [])]
        for ax, values in zip(axes, columns, strict=True):
            _plot_columns(ax, log.t_s, values, colour, log.name)
    _figure_legend(figure)
    return figure


def _commands_figure(scenario_title: str, logs: Sequence[CaseLog],
                     colours: Sequence[Colour]) -> Figure:
    """Thrust (N), body torques (N·m, when logged) and joint torques (N·m) commanded vs t."""
    with_body = any(log.tau_B_Nm is not None for log in logs)
    labels = ["thrust (N)", *(["τ_B (N·m)"] if with_body else []), "τ_η (N·m)"]
    figure = _new_figure(f"{scenario_title}: commands", 10.0, 2.6 * len(labels) + 1.0)
    axes = _time_axes(figure, logs, labels)
    for log, colour in zip(logs, colours, strict=True):
        _plot_columns(axes[0], log.t_s, log.thrust_N, colour, log.name)
        if with_body and log.tau_B_Nm is not None:
            _plot_columns(axes[1], log.t_s, log.tau_B_Nm, colour, log.name)
        _plot_columns(axes[-1], log.t_s, log.tau_eta_Nm, colour, log.name)
    _figure_legend(figure)
    return figure


def _rmse_figure(scenario_title: str, logs: Sequence[CaseLog],
                 colours: Sequence[Colour]) -> Figure:
    """Bars of the EE RMSE after take-off (m) per axis and of its norm, one per case (Fig. 9)."""
    figure = _new_figure(f"{scenario_title}: end-effector RMSE after take-off", 9.0, 5.5)
    ax = figure.subplots()
    groups = np.arange(len(_AXIS_NAMES) + 1)
    width = 0.8 / len(logs)
    for k, (log, colour) in enumerate(zip(logs, colours, strict=True)):
        metrics = case_metrics(log)
        values_m = [*metrics["ee_rmse_axis_m"], metrics["ee_rmse_after_takeoff_m"]]
        bars = ax.bar(groups + (k - (len(logs) - 1) / 2) * width, values_m, width,
                      color=colour, label=log.name)
        ax.bar_label(bars, fmt="%.4f", padding=2, fontsize=8)
    ax.set_xticks(groups, [*_AXIS_NAMES, "norm"])
    ax.set_ylabel("RMSE (m)")
    ax.margins(y=0.15)
    ax.grid(True, axis="y")
    _figure_legend(figure)
    return figure


def _estimates_figure(scenario_title: str, logs: Sequence[CaseLog],
                      colours: Sequence[Colour]) -> Figure | None:
    """Each adaptive estimate vs t, one subplot per estimate; None if no case logs estimates."""
    keys = list(dict.fromkeys(key for log in logs for key in log.estimates))
    if not keys:
        return None
    figure = _new_figure(f"{scenario_title}: adaptive estimates", 10.0, 2.2 * len(keys) + 1.0)
    axes = _time_axes(figure, logs, keys)
    for ax, key in zip(axes, keys, strict=True):
        for log, colour in zip(logs, colours, strict=True):
            if key in log.estimates:
                _plot_columns(ax, log.t_s, log.estimates[key], colour, log.name)
    _figure_legend(figure)
    return figure
