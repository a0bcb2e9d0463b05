"""Every figure of a scenario is written as a real PNG, and nothing is left in memory."""

from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from test_metrics import make_log

from aerial_manip_ros.twin.figures import _references, write_figures
from aerial_manip_ros.twin.log import CaseLog, ObstacleLog

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALL_FIGURES = {"ee_trajectory.png", "ee_position.png", "uav_trajectory.png",
               "uav_position.png", "uav_error.png", "joint_angles.png", "joint_error.png",
               "obstacle_distance.png", "ee_error.png", "rmse.png", "attitude.png",
               "commands.png", "estimates.png"}
OPTIONAL = {"obstacle_distance.png", "estimates.png", "attitude.png"}  # need data in the log
OBSTACLE = ObstacleLog(center_W_m=(0.0, 1.2, 1.2), activation_distance_m=0.9,
                       safety_distance_m=0.6)


def _scenario(with_obstacles: bool, with_estimates: bool) -> list[CaseLog]:
    """Two cases flying the same EE path; the second one's UAV (and NSB reference) moves away.
    ``with_estimates`` also logs the attitude setpoint and the body torques."""
    logs = []
    for k, name in enumerate(("without subtask", "with subtask")):
        base = make_log(name)
        n = base.t_s.shape[0]
        shift_m = np.outer(np.linspace(0.0, 0.2 * k, n), [0.0, -1.0, 0.0])
        estimates = {"m_hat_kg": np.linspace(3.1, 3.2 + 0.1 * k, n),
                     "I_hat_kgm2": np.tile([0.05, 0.05, 0.05], (n, 1))} if with_estimates else {}
        logs.append(make_log(
            name,
            p_W_E=base.p_W_Ed + 0.01 * (k + 1) * np.sin(base.t_s)[:, None],
            p_W_B=base.p_W_B + shift_m,
            p_W_Bd=base.p_W_Bd + shift_m,
            eta_rad=np.column_stack([np.sin(0.3 * base.t_s + j) for j in range(3)]),
            joint_limits_rad=np.array([[np.nan, np.nan], [-0.5, 0.5], [-0.8, np.nan]]),
            obstacles=[OBSTACLE] if with_obstacles else [],
            estimates=estimates,
            euler_d_rad=np.full((n, 3), 0.01) if with_estimates else None,
            tau_B_Nm=np.outer(np.sin(base.t_s), [0.1, -0.1, 0.02]) if with_estimates else None))
    return logs


def _assert_pngs(paths: list[Path], out_dir: Path, expected_names: set[str]) -> None:
    """``paths`` are exactly the files in ``out_dir``, named as expected, each a non-trivial PNG."""
    assert {p.name for p in paths} == expected_names
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(expected_names)
    for path in paths:
        assert path.parent == out_dir
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC), f"{path.name} is not a PNG"
        assert len(data) > 10_000, f"{path.name} is only {len(data)} bytes"


@pytest.fixture(scope="module")
def full_scenario_dir(tmp_path_factory) -> tuple[Path, list[Path]]:
    out_dir = tmp_path_factory.mktemp("figures_oa")
    paths = write_figures(out_dir, "Example 2 (OA)", _scenario(True, True))
    return out_dir, paths


def test_all_figures_are_written_with_obstacles(full_scenario_dir) -> None:
    out_dir, paths = full_scenario_dir
    _assert_pngs(paths, out_dir, ALL_FIGURES)


def test_obstacle_and_estimate_figures_absent_without_data(tmp_path) -> None:
    out_dir = tmp_path / "created_on_demand"
    paths = write_figures(out_dir, "Example 1 (JAL)", _scenario(False, False))
    _assert_pngs(paths, out_dir, ALL_FIGURES - OPTIONAL)


def test_no_figure_stays_alive_after_a_call(tmp_path) -> None:
    gc.collect()
    alive_before = sum(isinstance(o, Figure) for o in gc.get_objects())
    write_figures(tmp_path, "one case", [make_log("single case")])
    gc.collect()
    assert sum(isinstance(o, Figure) for o in gc.get_objects()) == alive_before


def test_no_cases_is_rejected(tmp_path) -> None:
    with pytest.raises(ValueError, match="no cases"):
        write_figures(tmp_path, "empty", [])


def test_shared_reference_is_drawn_once_in_black() -> None:
    logs = _scenario(True, False)
    colours = ["tab:blue", "tab:orange"]
    assert [(label, colour) for label, colour, _ in _references(logs, colours, "p_W_Ed")] == [
        ("desired", "black")]
    assert [(label, colour) for label, colour, _ in _references(logs, colours, "p_W_Bd")] == [
        ("without subtask reference", "tab:blue"), ("with subtask reference", "tab:orange")]
