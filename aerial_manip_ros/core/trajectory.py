"""End-effector missions: take-off, then the paper's C (Section IV) or a sequence of segments.

The paper does not give its path's shape, so it is defined here (and kept in the scenario YAML).
A mission is, in time order:

1. take-off: a straight line from the end-effector's position at t = 0 to the start of the path,
   with a quintic (minimum-jerk) time law over ``takeoff.duration_s``; then ``takeoff.hold_s`` at
   rest;
2. the path: either ``c_path`` (the C of the paper's Examples: a horizontal arc, as the ``arc``
   segment below) or ``segments``, a list flown in order;
3. ``final_hold_s`` at rest at the path's last point.

``mission.segments`` (each entry a mapping with ``type:`` and that type's fields; every point is
in the world frame, m; every time law starts and ends at rest with zero acceleration)::

    mission:
      takeoff: {duration_s: 6.0, hold_s: 1.0}
      segments:
        - {type: circle, center_m: [-0.5, 0.0, 1.0], radius_m: 0.3, start_angle_rad: 0.0,
           turns: 1.0, duration_s: 15.0, ramp_s: 3.0}
        - {type: line, to_m: [-0.2, 0.3, 1.0], duration_s: 4.0}
        - {type: hold, duration_s: 2.0}
        - {type: waypoints, points: [{t_s: 3.0, p_m: [-0.5, 0.3, 1.1]},
                                     {t_s: 6.0, p_m: [-0.8, 0.0, 1.0]}]}
        - {type: lemniscate, center_m: [-0.8, 0.0, 1.0], half_length_m: 0.3, heading_rad: 0.0,
           laps: 1, duration_s: 16.0, ramp_s: 3.0}
        - {type: arc, center_m: [-0.5, 0.0, 1.0], radius_m: 0.3, start_angle_rad: 3.14159265,
           sweep_rad: 3.14159265, duration_s: 8.0}
      final_hold_s: 2.0

- ``waypoints``: through ``points`` (each ``t_s``, s from the segment's start, strictly
  increasing, and ``p_m``) along the quintic spline of minimum jerk (C⁴ inside, at rest at both
  ends): :class:`MinimumJerkSpline`;
- ``circle``: horizontal, about ``center_m`` at ``radius_m``, from ``start_angle_rad`` through
  ``turns`` turns (counter-clockwise when positive), the angle on :func:`ramp_cruise`'s time law
  (constant speed between ``ramp_s`` long starts and stops);
- ``lemniscate``: the horizontal figure-eight of Gerono, x = a sin φ, y = a sin φ cos φ in a frame
  at ``center_m`` turned by ``heading_rad`` about z (a = ``half_length_m``), φ from 0 through
  ``laps`` · 2π on :func:`ramp_cruise`'s time law: it starts and ends at its centre, the crossing;
- ``line``: a straight line to ``to_m``, quintic time law over ``duration_s``;
- ``hold``: at rest for ``duration_s``;
- ``arc``: the C's horizontal arc (the fields of ``c_path``), quintic time law on its angle.

Joining rule: each segment starts where the previous one ends. ``line`` (without ``from_m``),
``hold`` and ``waypoints`` whose first ``t_s`` is > 0 start there by construction; a segment that
fixes its own start (``circle`` and ``arc`` at their start angle, ``lemniscate`` at its centre,
``line`` at ``from_m``, ``waypoints`` at the point of ``t_s: 0``) must start within 1 µm of the
previous end, else a ConfigError names ``mission.segments[i].…`` with both points. The first
segment must fix its start (the take-off flies to it). Since every segment starts and ends at
rest with zero acceleration, p_ed is C² in time across the whole mission.

``c_path`` and ``segments`` are exclusive (a scenario whose base has ``c_path`` replaces it with
``c_path: null`` next to its ``segments``); with neither, the mission is the default C.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from typing import Protocol

import numpy as np

from .errors import ConfigError
from .params import param, require, section

TimeLaw = Callable[[float], tuple[float, float, float]]
"""t (s) → (s, ds/dt, d²s/dt²): progress along a segment, from 0 to 1."""

Sample = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(p, ṗ, p̈) of the end-effector reference (m, m/s, m/s²)."""

JOIN_TOLERANCE_M = 1e-6
"""How close a segment that fixes its start must start to the previous segment's end."""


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


def _scaled_quintic(t_s: float, duration_s: float) -> tuple[float, float, float]:
    """:func:`quintic` over ``duration_s``: (s, ds/dt, d²s/dt²)."""
    s, ds, dds = quintic(t_s / duration_s)
    return s, ds / duration_s, dds / (duration_s * duration_s)


def ramp_cruise(t_s: float, duration_s: float, ramp_s: float) -> tuple[float, float, float]:
    """s(t) from 0 to 1 over ``duration_s`` at the constant rate V = 1 / (T − r) except for a
    start and a stop of ``ramp_s`` = r (0 < r ≤ T/2), in which ṡ follows the :func:`quintic`
    from 0 to V (so s̈ and its derivative are 0 at both ends of a ramp); with ṡ (1/s), s̈ (1/s²).
    Clamped outside [0, T]."""
    if t_s <= 0.0:
        return 0.0, 0.0, 0.0
    if t_s >= duration_s:
        return 1.0, 0.0, 0.0
    rate = 1.0 / (duration_s - ramp_s)
    mirrored = t_s > duration_s - ramp_s
    t = duration_s - t_s if mirrored else t_s
    if t >= ramp_s:
        s, ds, dds = rate * (t - 0.5 * ramp_s), rate, 0.0
    else:
        tau = t / ramp_s
        t2 = tau * tau
        q, dq, _ = quintic(tau)
        s = rate * ramp_s * t2 * t2 * (2.5 - 3.0 * tau + t2)  # r · ∫₀^τ quintic
        ds, dds = rate * q, rate * dq / ramp_s
    return (1.0 - s, ds, -dds) if mirrored else (s, ds, dds)


def rest_to_rest(t_s: float, duration_s: float, start: np.ndarray, end: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, rate and acceleration at ``t_s`` of the :func:`quintic` move from ``start`` to
    ``end`` in ``duration_s``: at rest at both ends, held at ``end`` after it."""
    return _Line(start, end, duration_s).sample(t_s)


# -- pieces: the compiled segments, sampled in their own time ---------------------------------


class Piece(Protocol):
    """One segment of a mission, in its own time t ∈ [0, duration_s] (held at its ends
    outside)."""

    duration_s: float
    end_m: np.ndarray

    def sample(self, t_s: float) -> Sample: ...


class _Line:
    __slots__ = ("duration_s", "end_m", "_start", "_delta")

    def __init__(self, start_m: np.ndarray, end_m: np.ndarray, duration_s: float) -> None:
        self.end_m, self.duration_s = end_m, duration_s
        self._start = tuple(float(x) for x in start_m)  # floats: cheaper to combine than arrays
        self._delta = tuple(float(x) for x in end_m - start_m)

    def sample(self, t_s: float) -> Sample:
        s, ds, dds = _scaled_quintic(t_s, self.duration_s)
        d = self._delta
        return (np.array([x + s * dx for x, dx in zip(self._start, d, strict=True)]),
                np.array([ds * dx for dx in d]), np.array([dds * dx for dx in d]))


class _Hold:
    __slots__ = ("duration_s", "end_m", "_rows")

    def __init__(self, p_m: np.ndarray, duration_s: float) -> None:
        self.end_m, self.duration_s = p_m, duration_s
        self._rows = (tuple(p_m), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def sample(self, t_s: float) -> Sample:
        p, v, a = np.array(self._rows)
        return p, v, a


class _Arc:
    """Horizontal arc: angle θ₀ + s(t)·sweep about the centre at the radius."""

    __slots__ = ("duration_s", "end_m", "_center", "_radius", "_angle0", "_sweep", "_law")

    def __init__(self, center_m: tuple[float, ...], radius_m: float, angle0_rad: float,
                 sweep_rad: float, duration_s: float, law: TimeLaw) -> None:
        self._center, self._radius = center_m, radius_m
        self._angle0, self._sweep, self._law = angle0_rad, sweep_rad, law
        self.duration_s = duration_s
        self.end_m = self.point(angle0_rad + sweep_rad)

    def point(self, angle_rad: float) -> np.ndarray:
        cx, cy, cz = self._center
        r = self._radius
        return np.array([cx + r * math.cos(angle_rad), cy + r * math.sin(angle_rad), cz])

    def sample(self, t_s: float) -> Sample:
        s, ds, dds = self._law(t_s)
        a = self._angle0 + s * self._sweep
        a_dot, a_ddot = ds * self._sweep, dds * self._sweep
        cx, cy, cz = self._center
        rc, rs = self._radius * math.cos(a), self._radius * math.sin(a)
        return (np.array([cx + rc, cy + rs, cz]),
                np.array([-rs * a_dot, rc * a_dot, 0.0]),
                np.array([-rs * a_ddot - rc * a_dot * a_dot, rc * a_ddot - rs * a_dot * a_dot,
                          0.0]))


class _Lemniscate:
    """Gerono's figure-eight, x = a sin φ, y = a sin φ cos φ, turned by the heading."""

    __slots__ = ("duration_s", "end_m", "_center", "_a", "_cos", "_sin", "_phi_total", "_law")

    def __init__(self, center_m: tuple[float, ...], half_length_m: float, heading_rad: float,
                 laps: int, duration_s: float, law: TimeLaw) -> None:
        self._center, self._a = center_m, half_length_m
        self._cos, self._sin = math.cos(heading_rad), math.sin(heading_rad)
        self._phi_total, self._law = 2.0 * math.pi * laps, law
        self.duration_s = duration_s
        self.end_m = np.array(center_m, dtype=float)

    def sample(self, t_s: float) -> Sample:
        s, ds, dds = self._law(t_s)
        phi, w, w_dot = s * self._phi_total, ds * self._phi_total, dds * self._phi_total
        a = self._a
        s1, c1, s2, c2 = math.sin(phi), math.cos(phi), math.sin(2 * phi), math.cos(2 * phi)
        x, y = a * s1, 0.5 * a * s2
        vx, vy = a * c1 * w, a * c2 * w
        ax, ay = -a * s1 * w * w + a * c1 * w_dot, -2.0 * a * s2 * w * w + a * c2 * w_dot
        ch, sh = self._cos, self._sin
        cx, cy, cz = self._center
        return (np.array([cx + ch * x - sh * y, cy + sh * x + ch * y, cz]),
                np.array([ch * vx - sh * vy, sh * vx + ch * vy, 0.0]),
                np.array([ch * ax - sh * ay, sh * ax + ch * ay, 0.0]))


def _basis(tau: float) -> np.ndarray:
    """Rows: the monomials 1, τ, …, τ⁵ and their first and second derivatives."""
    t2 = tau * tau
    t3 = t2 * tau
    return np.array(((1.0, tau, t2, t3, t3 * tau, t3 * t2),
                     (0.0, 1.0, 2.0 * tau, 3.0 * t2, 4.0 * t3, 5.0 * t3 * tau),
                     (0.0, 0.0, 2.0, 6.0 * tau, 12.0 * t2, 20.0 * t3)))


def _jerk_snap(tau: float) -> np.ndarray:
    """Rows: the third and fourth derivatives of 1, τ, …, τ⁵."""
    return np.array(((0.0, 0.0, 0.0, 6.0, 24.0 * tau, 60.0 * tau * tau),
                     (0.0, 0.0, 0.0, 0.0, 24.0, 120.0 * tau)))


class MinimumJerkSpline:
    """The quintic spline through points p_k at times t_k (k = 0…N), at rest with zero
    acceleration at t_0 and t_N, with continuous jerk and snap at the inner points: the
    interpolant of least ∫‖p⃛‖² dt under these end conditions. C⁴ on (t_0, t_N)."""

    __slots__ = ("duration_s", "end_m", "_t_s", "_coeffs")

    def __init__(self, times_s: np.ndarray, points_m: np.ndarray) -> None:
        """``times_s`` (N+1,), strictly increasing, from 0; ``points_m`` (N+1, 3)."""
        t = np.asarray(times_s, dtype=float)
        p = np.asarray(points_m, dtype=float)
        n = len(t) - 1
        h = np.diff(t)
        # per piece, its coefficients from its boundary state b = (p, v, a at start; at end)
        to_coeffs = [np.linalg.inv(np.vstack((_basis(0.0), _basis(hk)))) for hk in h]
        # knot states x = (p_k, v_k, a_k) for k = 0…N; unknown: v_k, a_k at inner knots
        x = np.zeros((3 * (n + 1), 3))
        x[0::3] = p
        rows = np.zeros((2 * (n - 1), 3 * (n + 1)))
        for k in range(1, n):  # jerk and snap continuous at knot k
            r = slice(2 * (k - 1), 2 * k)
            rows[r, 3 * (k - 1):3 * k + 3] += _jerk_snap(h[k - 1]) @ to_coeffs[k - 1]
            rows[r, 3 * k:3 * k + 6] -= _jerk_snap(0.0) @ to_coeffs[k]
        unknown = np.array([3 * k + i for k in range(1, n) for i in (1, 2)], dtype=int)
        if n > 1:
            known = np.setdiff1d(np.arange(3 * (n + 1)), unknown)
            x[unknown] = np.linalg.solve(rows[:, unknown], -rows[:, known] @ x[known])
        self._coeffs = np.array([to_coeffs[k] @ x[3 * k:3 * k + 6] for k in range(n)])
        self._t_s = [float(tk) for tk in t]
        self.duration_s = self._t_s[-1]
        self.end_m = p[-1].copy()

    def sample(self, t_s: float) -> Sample:
        k = min(max(bisect_right(self._t_s, t_s) - 1, 0), len(self._coeffs) - 1)
        tau = min(max(t_s - self._t_s[k], 0.0), self._t_s[k + 1] - self._t_s[k])
        p, v, a = _basis(tau) @ self._coeffs[k]
        return p, v, a


# -- configuration --------------------------------------------------------------------------


@dataclass(frozen=True)
class TakeoffConfig:
    """Climb of the end-effector from its initial position to the start of the path."""

    duration_s: float = param(6.0, units="s", positive=True, description="take-off duration")
    hold_s: float = param(1.0, units="s", min=0.0, description="rest after take-off")


def _require_start(key: str, start: np.ndarray, previous_end: np.ndarray | None,
                       index: int) -> None:
    if previous_end is None:
        return
    require(float(np.linalg.norm(start - previous_end)) <= JOIN_TOLERANCE_M, key,
            [round(float(c), 9) for c in start],
            f"must start where segment {index - 1} ends, "
            f"{[round(float(c), 9) for c in previous_end]} (within {JOIN_TOLERANCE_M:g} m)")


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

    def piece(self, previous_end: np.ndarray | None, index: int) -> Piece:
        """The arc (``index``: its place in ``mission.segments``, for errors)."""
        T = self.duration_s
        arc = _Arc(self.center_m, self.radius_m, self.start_angle_rad, self.sweep_rad, T,
                   lambda t: _scaled_quintic(t, T))
        _require_start("center_m", arc.point(self.start_angle_rad), previous_end, index)
        return arc


@dataclass(frozen=True, kw_only=True)
class ArcSegment(CPathConfig):
    """The C's arc as a segment (its defaults are the default C)."""

    type: str = param("arc", choices=("arc",), description="segment type")


def _require_ramp(ramp_s: float, duration_s: float) -> None:
    require(2.0 * ramp_s <= duration_s, "ramp_s", ramp_s,
            f"must be at most half of duration_s ({duration_s})")


@dataclass(frozen=True, kw_only=True)
class CircleSegment:
    """Turns of a horizontal circle at constant speed between a smooth start and stop."""

    type: str = param("circle", choices=("circle",), description="segment type")
    center_m: tuple[float, ...] = param(length=3, units="m", description="centre of the circle")
    radius_m: float = param(units="m", positive=True, description="radius")
    start_angle_rad: float = param(0.0, units="rad",
                                   description="polar angle of the start about the centre")
    turns: float = param(1.0, description="turns flown; counter-clockwise when positive")
    duration_s: float = param(units="s", positive=True, description="time along the circle")
    ramp_s: float = param(2.0, units="s", positive=True,
                          description="start (and stop) from rest to the constant speed")

    def __post_init__(self) -> None:
        require(self.turns != 0.0, "turns", self.turns, "must not be 0")
        _require_ramp(self.ramp_s, self.duration_s)

    def piece(self, previous_end: np.ndarray | None, index: int) -> Piece:
        T, r = self.duration_s, self.ramp_s
        arc = _Arc(self.center_m, self.radius_m, self.start_angle_rad,
                   2.0 * math.pi * self.turns, T, lambda t: ramp_cruise(t, T, r))
        _require_start("center_m", arc.point(self.start_angle_rad), previous_end, index)
        return arc


@dataclass(frozen=True, kw_only=True)
class LemniscateSegment:
    """Laps of a horizontal figure-eight (Gerono's lemniscate) from and back to its centre."""

    type: str = param("lemniscate", choices=("lemniscate",), description="segment type")
    center_m: tuple[float, ...] = param(length=3, units="m",
                                        description="centre, where the eight crosses itself")
    half_length_m: float = param(units="m", positive=True,
                                 description="half the eight's length (its width is half that)")
    heading_rad: float = param(0.0, units="rad",
                               description="direction of the eight's length about z (0: x)")
    laps: int = param(1, min=1, description="laps of the eight")
    duration_s: float = param(units="s", positive=True, description="time along the eight")
    ramp_s: float = param(2.0, units="s", positive=True,
                          description="start (and stop) from rest to the constant speed")

    def __post_init__(self) -> None:
        _require_ramp(self.ramp_s, self.duration_s)

    def piece(self, previous_end: np.ndarray | None, index: int) -> Piece:
        T, r = self.duration_s, self.ramp_s
        eight = _Lemniscate(self.center_m, self.half_length_m, self.heading_rad, self.laps, T,
                            lambda t: ramp_cruise(t, T, r))
        _require_start("center_m", eight.end_m, previous_end, index)
        return eight


@dataclass(frozen=True, kw_only=True)
class LineSegment:
    """A straight line, at rest at both ends (quintic time law)."""

    type: str = param("line", choices=("line",), description="segment type")
    from_m: tuple[float, ...] | None = param(None, length=3, units="m",
                                             description="start; null: the previous segment's "
                                                         "end (required for the first segment)")
    to_m: tuple[float, ...] = param(length=3, units="m", description="end of the line")
    duration_s: float = param(units="s", positive=True, description="time along the line")

    def piece(self, previous_end: np.ndarray | None, index: int) -> Piece:
        if self.from_m is None:
            require(previous_end is not None, "from_m", None,
                    "required for the first segment (the take-off flies to it)")
            start = previous_end
        else:
            start = np.array(self.from_m)
            _require_start("from_m", start, previous_end, index)
        return _Line(start, np.array(self.to_m), self.duration_s)


@dataclass(frozen=True, kw_only=True)
class HoldSegment:
    """At rest where the previous segment ends."""

    type: str = param("hold", choices=("hold",), description="segment type")
    duration_s: float = param(units="s", positive=True, description="time at rest")

    def piece(self, previous_end: np.ndarray | None, index: int) -> Piece:
        require(previous_end is not None, "type", self.type,
                "a hold cannot be the first segment (it has no point of its own)")
        return _Hold(previous_end, self.duration_s)


@dataclass(frozen=True)
class Waypoint:
    """A point of a ``waypoints`` segment and when it is passed."""

    t_s: float = param(units="s", min=0.0, description="time from the segment's start")
    p_m: tuple[float, ...] = param(length=3, units="m", description="the point")


@dataclass(frozen=True, kw_only=True)
class WaypointsSegment:
    """Through points at given times along the :class:`MinimumJerkSpline`; a point at t_s = 0
    is the segment's start, otherwise it starts where the previous segment ends."""

    type: str = param("waypoints", choices=("waypoints",), description="segment type")
    points: tuple[Waypoint, ...] = param(description="the points, times strictly increasing")

    def __post_init__(self) -> None:
        require(len(self.points) > 0, "points", [], "needs at least one point")
        for i, (a, b) in enumerate(pairwise(self.points)):
            require(b.t_s > a.t_s, f"points[{i + 1}].t_s", b.t_s,
                    f"times must increase strictly (points[{i}].t_s = {a.t_s})")
        require(self.points[-1].t_s > 0.0, "points[0].t_s", 0.0,
                "needs a point after t_s = 0")

    @property
    def duration_s(self) -> float:
        """Time along the segment: the last point's time, s."""
        return self.points[-1].t_s

    def piece(self, previous_end: np.ndarray | None, index: int) -> Piece:
        points = [np.array(w.p_m) for w in self.points]
        times = [w.t_s for w in self.points]
        if times[0] == 0.0:
            _require_start("points[0].p_m", points[0], previous_end, index)
        else:
            require(previous_end is not None, "points[0].t_s", times[0],
                    "the first segment needs a point at t_s = 0 (the take-off flies to it)")
            points.insert(0, previous_end)
            times.insert(0, 0.0)
        return MinimumJerkSpline(np.array(times), np.array(points))


Segment = (WaypointsSegment | CircleSegment | LemniscateSegment | LineSegment | HoldSegment
           | ArcSegment)


@dataclass(frozen=True)
class MissionConfig:
    """Take-off, then the C (``c_path``) or ``segments``; the end-effector then holds for
    ``final_hold_s``."""

    takeoff: TakeoffConfig = section(TakeoffConfig)
    c_path: CPathConfig | None = param(None, description="the paper's C (the default path "
                                                         "when segments is empty); null with "
                                                         "segments")
    final_hold_s: float = param(2.0, units="s", min=0.0, description="rest at the end")
    segments: tuple[Segment, ...] = param((), description="the path as segments flown in "
                                                          "order, instead of c_path")

    def __post_init__(self) -> None:
        if self.segments:
            require(self.c_path is None, "segments", [seg.type for seg in self.segments],
                    "give c_path or segments, not both (c_path: null replaces a base "
                    "scenario's C)")
        elif self.c_path is None:
            object.__setattr__(self, "c_path", CPathConfig())
        self.pieces()  # the joining rule

    @property
    def path(self) -> tuple[CPathConfig | Segment, ...]:
        """The segments, or the C alone."""
        return self.segments or (self.c_path,)

    def pieces(self) -> list[Piece]:
        """The path's segments compiled, each from the previous one's end.

        Raises:
            ConfigError: naming ``segments[i].…`` when a segment does not start where the
                previous one ends, or the first one has no start of its own.
        """
        out: list[Piece] = []
        for i, seg in enumerate(self.path):
            try:
                out.append(seg.piece(out[-1].end_m if out else None, i))
            except ConfigError as err:
                if not self.segments:
                    raise
                raise ConfigError(f"segments[{i}].{err.key}", err.value, err.reason) from None
        return out

    @property
    def duration_s(self) -> float:
        """Take-off, hold, path and final hold, s."""
        return (self.takeoff.duration_s + self.takeoff.hold_s
                + sum(seg.duration_s for seg in self.path) + self.final_hold_s)


class MissionTrajectory:
    """p_ed(t), ṗ_ed(t), p̈_ed(t) of the mission (m, m/s, m/s²), starting at ``p_W_E0``; C² in
    t, held at ``p_W_E0`` before t = 0 and at the path's end after it.

    Attributes:
        takeoff_end_s: end of the take-off's line, s.
        path_start_s: start of the path (the C or the first segment), after the take-off's
            hold, s.
        path_end_s: end of the path, where the final hold begins, s.
        path_start_m: the path's first point, where the take-off ends, m.
        boundaries_s: where one piece (take-off, its hold, each segment) ends and the next
            begins, s.
        duration_s: the whole mission, s.
    """

    def __init__(self, config: MissionConfig, p_W_E0: np.ndarray) -> None:
        self.config = config
        path = config.pieces()
        self.path_start_m: np.ndarray = path[0].sample(0.0)[0]
        takeoff = config.takeoff
        first = [_Line(np.array(p_W_E0, dtype=float), self.path_start_m, takeoff.duration_s)]
        if takeoff.hold_s > 0.0:
            first.append(_Hold(self.path_start_m, takeoff.hold_s))
        self._pieces: list[Piece] = first + path
        starts = np.concatenate(([0.0], np.cumsum([p.duration_s for p in self._pieces])))
        self._starts_s = [float(t) for t in starts[:-1]]
        self.boundaries_s: tuple[float, ...] = tuple(float(t) for t in starts[1:])
        self.takeoff_end_s = takeoff.duration_s
        self.path_start_s = takeoff.duration_s + takeoff.hold_s
        self.path_end_s = self.boundaries_s[-1]
        self.duration_s = config.duration_s

    def sample(self, t_s: float) -> Sample:
        """(p_ed, ṗ_ed, p̈_ed) at time ``t_s``."""
        k = max(bisect_right(self._starts_s, t_s) - 1, 0)
        return self._pieces[k].sample(t_s - self._starts_s[k])
