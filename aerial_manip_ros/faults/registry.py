"""Every fault case, from the area modules (each defines ``CASES``)."""

from __future__ import annotations

import fnmatch
import importlib

from .base import FaultCase

AREA_MODULES = ("mocap", "px4", "arm_bus", "graph", "params", "controller", "security")
"""Modules of this package with a ``CASES`` tuple, in the campaign's order."""


def all_cases() -> tuple[FaultCase, ...]:
    """Every case, in campaign order; names are unique."""
    cases: list[FaultCase] = []
    for module in AREA_MODULES:
        cases.extend(importlib.import_module(f"{__package__}.{module}").CASES)
    seen: set[str] = set()
    for case in cases:
        if case.name in seen:
            raise ValueError(f"fault case {case.name!r} defined twice")
        seen.add(case.name)
    return tuple(cases)


def select(cases: tuple[FaultCase, ...], patterns: list[str] | None, fast_only: bool = False
           ) -> tuple[FaultCase, ...]:
    """The cases matching any of the glob ``patterns`` (all when none), without the slow ones
    with ``fast_only``."""
    chosen = tuple(c for c in cases
                   if not patterns or any(fnmatch.fnmatchcase(c.name, p) for p in patterns))
    return tuple(c for c in chosen if not (fast_only and c.slow))
