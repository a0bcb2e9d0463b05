"""The end-effector mission of the paper's Section IV: take-off, then a C-shaped path.

The paper does not give the path's shape, so it is defined here (and kept in the scenario YAML):

1. take-off: a straight line from the end-effector's position at t = 0 to the first point of the
   C, with a quintic (minimum-jerk) time law over ``takeoff.duration_s``; then ``takeoff.hold_s``
   at rest;
2. the C: a horizontal arc of a circle (``center_m``, ``radius_m``) from ``start_angle_rad``
   through ``sweep_rad`` (counter-clockwise for positive sweep), with the same quintic time law
   over ``duration_s``; then the end-effector holds the last point.

Each segment starts and ends at rest with zero acceleration, so p_ed is C² in time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import param, section


@dataclass(frozen=True)
class TakeoffConfig:
    """Climb of the end-effector from its initial position to the start of the C."""

    duration_s: float = param(6.0, units="s", positive=True, description="take-off duration")
    hold_s: float = param(1.0, units="s", min=0.0, description="rest after take-off")


@dataclass(frozen=True)
class CPathConfig:
    """The C-shaped arc, horizontal, counter-clockwise for a positive sweep."""

    center_m: tuple[float, ...] = param((0.5, 0.0, 1.2), length=3, units="m",
                                        description="centre of the arc (its height is the C's)")
    radius_m: float = param(0.5, units="m", positive=True, description="radius of the arc")
    start_angle_rad: float = param(math.pi / 4, units="rad",
                                   description="polar angle of the first point about the centre")
    sweep_rad: float = param(3 * math.pi / 2, units="rad",
                             description="swept angle; 3π/2 draws a C")
    duration_s: float = param(20.0, units="s", positive=True, description="time along the arc")


@dataclass(frozen=True)
class MissionConfig:
    """Take-off then the C; the end-effector then holds for ``final_hold_s``."""

    takeoff: TakeoffConfig = section(TakeoffConfig)
    c_path: CPathConfig = section(CPathConfig)
    final_hold_s: float = param(2.0, units="s", min=0.0, description="rest at the end")

    @property
    def duration_s(self) -> float:
        """Take-off, hold, C and final hold, s."""
        return (self.takeoff.duration_s + self.takeoff.hold_s + self.c_path.duration_s
                + self.final_hold_s)


def quintic(tau: float) -> tuple[float, float, float]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] (clamped outside), with ds/dτ and d²s/dτ²."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2),
            30.0 * t2 * (1.0 - 2.0 * tau + t2),
            60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2))


class MissionTrajectory:
    """p_ed(t), ṗ_ed(t), p̈_ed(t) of the mission (m, m/s, m/s²), starting at ``p_W_E0``."""

    def __init__(self, config: MissionConfig, p_W_E0: np.ndarray) -> None:
        self.config = config
        c = config.c_path
        self._center = np.array(c.center_m, dtype=float)
        self._p0 = np.asarray(p_W_E0, dtype=float).copy()
        self._c_start = self._arc_point(c.start_angle_rad)
        self.takeoff_end_s = config.takeoff.duration_s
        self.c_start_s = self.takeoff_end_s + config.takeoff.hold_s
        self.c_end_s = self.c_start_s + c.duration_s
        self.duration_s = config.duration_s

    def _arc_point(self, angle: float) -> np.ndarray:
        r = self.config.c_path.radius_m
        return self._center + np.array([r * math.cos(angle), r * math.sin(angle), 0.0])

    @property
    def c_start_m(self) -> np.ndarray:
        """The first point of the C (the end of take-off), m."""
        return self._c_start.copy()

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_ed, ṗ_ed, p̈_ed) at time ``t_s``."""
        if t_s < self.c_start_s:
            T = self.config.takeoff.duration_s
            s, ds, dds = quintic(t_s / T)
            d = self._c_start - self._p0
            return self._p0 + s * d, (ds / T) * d, (dds / (T * T)) * d
        c = self.config.c_path
        T = c.duration_s
        s, ds, dds = quintic((t_s - self.c_start_s) / T)
        a = c.start_angle_rad + s * c.sweep_rad
        a_dot = ds / T * c.sweep_rad
        a_ddot = dds / (T * T) * c.sweep_rad
        r = c.radius_m
        ca, sa = math.cos(a), math.sin(a)
        p = self._center + np.array([r * ca, r * sa, 0.0])
        v = np.array([-r * sa * a_dot, r * ca * a_dot, 0.0])
        acc = np.array([-r * (sa * a_ddot + ca * a_dot * a_dot),
                        r * (ca * a_ddot - sa * a_dot * a_dot), 0.0])
        return p, v, acc


def rest_to_rest(t_s: float, duration_s: float, start: np.ndarray, end: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, rate and acceleration at ``t_s`` of the :func:`quintic` move from ``start`` to
    ``end`` in ``duration_s``: at rest at both ends, held at ``end`` after it."""
    s, ds, dds = quintic(t_s / duration_s)
    delta = end - start
    return start + s * delta, ds / duration_s * delta, dds / duration_s ** 2 * delta
