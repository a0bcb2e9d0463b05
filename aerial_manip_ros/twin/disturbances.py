"""Disturbances of the lockstep plant: a payload picked up at the end-effector and wind.

The payload is a point mass that the end-effector holds from ``t_s`` on: a step of the true mass,
centre of mass and inertia that breaks the paper's Assumption 1 (slowly varying uncertainties) on
purpose. The wind is a world-frame force at the base's centre of mass, constant plus a gust that
lasts ``gust_duration_s`` from ``gust_t_s``. Both change only at their event times, which the
runner treats as events (it never steps MuJoCo across one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.params import param
from .plant import TwinPlant


@dataclass(frozen=True)
class PayloadConfig:
    """A point mass held at the end-effector (site ``ee``) from ``t_s`` on."""

    mass_kg: float = param(0.0, units="kg", min=0.0, description="payload mass; 0: none")
    t_s: float = param(0.0, units="s", min=0.0, description="time of the pick-up")


@dataclass(frozen=True)
class WindConfig:
    """World-frame force (W = ENU) on the base's centre of mass: constant plus one gust."""

    force_N: tuple[float, ...] = param((0.0, 0.0, 0.0), length=3, units="N",
                                       description="constant wind force")
    gust_force_N: tuple[float, ...] = param((0.0, 0.0, 0.0), length=3, units="N",
                                            description="force added during the gust")
    gust_t_s: float = param(0.0, units="s", min=0.0, description="start of the gust")
    gust_duration_s: float = param(0.0, units="s", min=0.0,
                                   description="length of the gust; 0: no gust")


def _first_step(t_s: float, dt_s: float) -> int:
    """The first physics step at or after ``t_s``."""
    return math.ceil(t_s / dt_s - 1e-9)


class DisturbanceSchedule:
    """Applies a case's payload and wind to a plant at their physics steps."""

    def __init__(self, payload: PayloadConfig, wind: WindConfig, dt_s: float) -> None:
        self._payload_step = _first_step(payload.t_s, dt_s) if payload.mass_kg > 0 else None
        self._payload_kg = payload.mass_kg
        self._force_N = np.array(wind.force_N)
        self._gust_N = np.array(wind.gust_force_N)
        events = {0}
        self._gust_steps = None
        if wind.gust_duration_s > 0 and np.any(self._gust_N):
            self._gust_steps = (_first_step(wind.gust_t_s, dt_s),
                                _first_step(wind.gust_t_s + wind.gust_duration_s, dt_s))
            events.update(self._gust_steps)
        if self._payload_step is not None:
            events.add(self._payload_step)
        self._events = sorted(events)

    def force_W_N(self, k: int) -> np.ndarray:
        """Wind force (N, in W) during physics step ``k``."""
        gusting = self._gust_steps is not None and self._gust_steps[0] <= k < self._gust_steps[1]
        return self._force_N + self._gust_N if gusting else self._force_N

    def payload_kg(self, k: int) -> float:
        """Payload mass (kg) during physics step ``k``."""
        picked_up = self._payload_step is not None and k >= self._payload_step
        return self._payload_kg if picked_up else 0.0

    def next_event(self, k: int) -> int | None:
        """The first step after ``k`` at which something changes, None if nothing does."""
        return next((e for e in self._events if e > k), None)

    def apply(self, k: int, plant: TwinPlant) -> None:
        """Set the plant's wind and payload for step ``k`` if ``k`` is an event step."""
        if k in self._events:
            plant.set_base_force_W(self.force_W_N(k))
            if k == self._payload_step:
                plant.set_payload_mass(self._payload_kg)
