"""The one interface of the benchmark scripts to bench/suite.py: ``--json PATH``.

Each script measures into a flat mapping of numbers (units in the key names: ``_us``, ``_ms``,
``_s``, ``_hz``, ``_pct``; a timing ends in ``_us`` or ``_ms``), prints it its own way and,
given ``--json PATH``, writes the mapping there.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=None, metavar="PATH",
                        help="also write the numbers to PATH as JSON (for bench/suite.py)")


def write_json(path: Path | None, result: Mapping[str, float]) -> None:
    """Write ``result`` to ``path`` (nothing when None)."""
    if path is not None:
        path.write_text(json.dumps(dict(result), indent=2) + "\n", encoding="utf-8")
