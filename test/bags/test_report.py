"""The report command on the committed twin bag, and its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aerial_manip_ros.bags.bagio import BagError, bag_topics, trim_bag
from aerial_manip_ros.bags.report import main, report

pytestmark = pytest.mark.ros

DATA = Path(__file__).resolve().parents[1] / "data"
BAG = DATA / "twin_example2"
CONFIG = Path(__file__).resolve().parents[2] / "config" / "twin.yaml"


def test_the_report_of_the_twin_bag_has_metrics_a_table_and_the_figures(tmp_path):
    result = report(BAG, tmp_path, [CONFIG], progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["measured_from"] == "twin truth"
    m = metrics["metrics"]
    for key in ("ee_rmse_after_takeoff_m", "ee_rmse_axis_m", "uav_rmse_m",
                "min_obstacle_distance_m", "joints_within_limits_fraction"):
        assert key in m
    # the committed flight: take-off and the start of the C path, tracked within 3 cm
    assert 0.0 < m["ee_rmse_after_takeoff_m"] < 0.03, m
    assert m["min_obstacle_distance_m"] > 0.6
    assert 10.0 < metrics["flight_s"] <= 12.1
    assert metrics["rates_hz"]["odom"] > 100.0
    assert 0.0 < metrics["longest_gap_s"]["joint_states"] < 0.5  # no stream stopped
    table = (tmp_path / "report.md").read_text()
    assert "| EE RMSE after take-off |" in table and "twin truth" in table
    assert "| joint_states longest gap |" in table
    names = {Path(f).name for f in result["figures"]}
    for name in ("ee_trajectory.png", "uav_trajectory.png", "joint_angles.png",
                 "obstacle_distance.png", "ee_error.png", "rmse.png", "estimates.png"):
        assert name in names and (tmp_path / name).stat().st_size > 10_000, name


def test_a_bag_without_joint_states_is_refused_naming_the_topic(tmp_path):
    topics = set(bag_topics(BAG)) - {"/joint_states"}
    trim_bag(BAG, tmp_path / "no_joints", topics)
    with pytest.raises(BagError, match="no topic /joint_states"):
        report(tmp_path / "no_joints", tmp_path / "out", [CONFIG], figures=False,
               progress=False)


def test_the_command_prints_a_clear_error_for_a_missing_bag(tmp_path, capsys):
    assert main([str(tmp_path / "nothing"), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "no such file or directory" in err and "Traceback" not in err


def test_the_command_writes_the_report(tmp_path, capsys):
    assert main([str(BAG), "--out", str(tmp_path), "--no-figures"]) == 0
    assert "EE RMSE after take-off" in capsys.readouterr().out
    assert (tmp_path / "report.md").is_file() and not list(tmp_path.glob("*.png"))
