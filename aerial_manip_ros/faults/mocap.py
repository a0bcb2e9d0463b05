"""Fault cases: mocap (see aerial_manip_ros/faults/base.py)."""

from __future__ import annotations

from .base import FaultCase

CASES: tuple[FaultCase, ...] = ()
