"""The regression test of every controller change: the committed twin bag, replayed through
the core by the offline evaluator, must give back the commands recorded.

After a deliberate change of the controllers or of config/twin.yaml, record the bag again with
``test/data/record_twin_bag.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from aerial_manip_ros.bags.evaluator import evaluate

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / "test" / "data" / "twin_example2"
CONFIG = ROOT / "config" / "twin.yaml"


def test_the_committed_twin_bag_is_reproduced_by_the_core():
    evaluation = evaluate(BAG, [CONFIG])
    assert evaluation.within() == [], evaluation.table()
    assert evaluation.stages["uav"].compared >= 500  # the 50 Hz setpoints of the 12 s flight


def test_a_10_percent_change_of_the_position_gain_is_caught(tmp_path):
    changed = tmp_path / "k1.yaml"
    changed.write_text(yaml.safe_dump({"/**/uav_controller": {"ros__parameters": {
        "controller": {"k1": [1.1, 1.1, 1.1]}}}}))
    failures = evaluate(BAG, [CONFIG, changed], stages=("uav",)).within()
    assert failures and all(f.startswith("uav") for f in failures), failures
