"""The campaign's machinery: a crashing case is a failed row, the table and the verdict."""

from __future__ import annotations

import json

import pytest

from aerial_manip_ros.faults import cli
from aerial_manip_ros.faults.base import CaseContext, FaultCase, Outcome, expect, run_case


def _crash(context):
    raise RuntimeError("boom")


def test_a_crashing_case_is_a_failed_outcome(tmp_path):
    case = FaultCase("mocap.crash", "a case that raises", "—", _crash)
    result = run_case(case, CaseContext(tmp_path))
    assert not result.outcome.ok
    assert "RuntimeError: boom" in result.outcome.observed


def test_a_case_returning_the_wrong_type_fails(tmp_path):
    result = run_case(FaultCase("mocap.none", "x", "y", lambda c: None), CaseContext(tmp_path))
    assert not result.outcome.ok and "not Outcome" in result.outcome.observed


def test_expect_names_the_failed_checks():
    out = expect("landed", [(True, "landed"), (False, "arm stowed")], lost=["bag"])
    assert not out.passed and out.observed == "landed; NOT: arm stowed" and out.lost == ["bag"]
    assert expect("held", [(True, "x")]).ok


def test_unknown_area_refused():
    with pytest.raises(ValueError, match="area 'nowhere'"):
        FaultCase("nowhere.x", "f", "e", lambda c: Outcome("", True))


def test_cli_table_verdict_and_exit_status(tmp_path, monkeypatch, capsys):
    good = FaultCase("mocap.good", "fault a", "hold", lambda c: Outcome("held", True))
    lossy = FaultCase("px4.lossy", "fault b", "land", lambda c: Outcome("landed", True, ["bag"]))
    monkeypatch.setattr(cli, "all_cases", lambda: (good, lossy))
    assert cli.main(["--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "| `mocap.good`: fault a | hold | held | PASS | nothing |" in out
    assert "| `px4.lossy`: fault b | land | landed | FAIL | bag |" in out
    assert "FAIL: 1 of 2" in out and "Campaign wall time" in out
    data = json.loads((tmp_path / "faults.json").read_text())
    assert [c["name"] for c in data["cases"]] == ["mocap.good", "px4.lossy"]
    assert cli.main(["--out", str(tmp_path), "--only", "mocap.*"]) == 0
    assert "PASS: 1 of 1" in capsys.readouterr().out
    assert cli.main(["--out", str(tmp_path), "--only", "nothing.*"]) == 2
