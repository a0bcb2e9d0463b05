"""bench/suite.py: the sweeps it defines and the page it writes (nothing is flown or timed)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))
import suite  # noqa: E402

from aerial_manip_ros.twin import sweep as sw  # noqa: E402

pytestmark = pytest.mark.bench


def test_nominal_cells_of_every_axis_are_one_flight() -> None:
    """Noise 0, latency 0, mass and inertia 1, no payload and no wind are the same flight, so
    the suite flies it once per controller."""
    base = suite.scenario_base("example2_oa", "with_oa", quick=False)
    nominal_keys = set()
    for axis in suite.AXES:
        values = axis.values
        sweep = sw.Sweep(axis.name, base.path, base.case, axis.keys, values, {"paper": {}},
                         settings=None if axis.setting is None else
                         tuple(axis.setting(v, base) for v in values))
        grid = sw.cells(sweep)
        nominal = [c for c in grid if c.value == (1.0 if axis.name in ("mass", "inertia")
                                                  else 0.0)]
        assert len(nominal) == 1, axis.name
        nominal_keys.add(nominal[0].key)
    assert len(nominal_keys) == 1


def test_payload_is_picked_up_at_mid_path() -> None:
    base = suite.scenario_base("example2_oa", "with_oa", quick=True)
    setting = suite.AXES[[a.name for a in suite.AXES].index("payload")].setting
    assert setting(0.2, base) == {"mass_kg": 0.2, "t_s": pytest.approx(
        base.path_start_s + (base.duration_s - base.path_start_s) / 2)}
    assert base.path_start_s < base.mid_path_s < base.duration_s


def test_page_reports_failed_parts_numbers_and_ratios(tmp_path: Path) -> None:
    results = {
        "quick": True, "date": "today", "wall_s": 60.0, "reference_us": [100.0, 300.0],
        "verdict": "FAIL: 1 of 2 parts failed (ksub)",
        "machine": {"cpu": "CPU", "cores": 2, "python": "3.11", "numpy": "2", "platform": "L",
                    "commit": "abc", "load_average_start": [1, 1, 1],
                    "load_average_end": [2, 2, 2]},
        "parts": [vars(suite.Part("lockstep", "speed", numbers={"step_us": 400.0,
                                                                "real_time_factor": 9.0})),
                  vars(suite.Part("ksub", "k_sub", "failed", error="no script"))]}
    doc = tmp_path / "benchmarks.md"
    suite.write_doc(doc, results, tmp_path / "benchmarks")
    text = doc.read_text()
    assert "| ksub | failed: no script |" in text
    assert "| lockstep | step_us | 400 | 2 |" in text  # 400 µs / mean(100, 300) µs
    assert "| lockstep | real_time_factor | 9 |  |" in text  # not a timing: no ratio
    assert text.rstrip().endswith("**FAIL: 1 of 2 parts failed (ksub)**")
