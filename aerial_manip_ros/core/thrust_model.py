"""Thrust model: newtons ↔ PX4's normalized collective thrust.

PX4 takes the thrust of SET_ATTITUDE_TARGET as a normalized signal u ∈ [0, 1]. Its thrust curve
(parameter THR_MDL_FAC = k) is rel_thrust = k·u² + (1 − k)·u, so the force along the body z is

    F(u) = F_max·(k·u² + (1 − k)·u).

F_max is not measured directly: it follows from the hover point, the normalized thrust u_h that
holds a vehicle of weight ``hover_force_N`` (PX4's hover-thrust estimate of this vehicle as
flown: the flight log's ``hover_thrust_estimate.hover_thrust``; not MPC_THR_HOVER, which is only
the estimator's starting point and is never written back):
F_max = F_h/(k·u_h² + (1 − k)·u_h).
The ground station inverts the curve to send u for the thrust in newtons its controller wants,
clamped to [``min_normalized``, ``max_normalized``].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import param, require


@dataclass(frozen=True)
class ThrustModelConfig:
    """The thrust curve the ground station assumes."""

    hover_normalized: float = param(0.5, min=0.05, max=0.95,
                                    description="u_h: normalized thrust at hover (PX4's "
                                                "hover-thrust estimate, ulog hover_thrust_"
                                                "estimate.hover_thrust; not MPC_THR_HOVER)")
    hover_force_N: float = param(31.4, units="N", positive=True,
                                 description="weight held at u_h (mass × g of the rig when u_h "
                                             "was measured)")
    quadratic_factor: float = param(0.3, min=0.0, max=1.0,
                                    description="k: THR_MDL_FAC of the vehicle")
    min_normalized: float = param(0.05, min=0.0, max=1.0,
                                  description="lowest normalized thrust sent (keeps motors idling)")
    max_normalized: float = param(0.9, min=0.0, max=1.0,
                                  description="highest normalized thrust sent (attitude headroom)")

    def __post_init__(self) -> None:
        require(self.min_normalized < self.max_normalized, "min_normalized",
                self.min_normalized, f"must be below max_normalized ({self.max_normalized})")


class ThrustModel:
    """F(u) and its inverse for one thrust curve."""

    def __init__(self, config: ThrustModelConfig) -> None:
        self.config = config
        k, u_h = config.quadratic_factor, config.hover_normalized
        self.max_force_N = config.hover_force_N / (k * u_h * u_h + (1.0 - k) * u_h)

    def force_N(self, normalized: float) -> float:
        """F(u), N, for u in [0, 1]."""
        k = self.config.quadratic_factor
        return self.max_force_N * (k * normalized * normalized + (1.0 - k) * normalized)

    def normalized(self, force_N: float) -> float:
        """The u with F(u) = ``force_N``, clamped to the configured range; non-finite → minimum."""
        cfg = self.config
        if not math.isfinite(force_N):
            return cfg.min_normalized
        rel = max(force_N, 0.0) / self.max_force_N
        k = cfg.quadratic_factor
        if k < 1e-9 or rel == 0.0:
            u = rel
        else:  # k·u² + (1 − k)·u − rel = 0, positive root, written to avoid cancellation
            u = 2.0 * rel / ((1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * rel))
        return min(max(u, cfg.min_normalized), cfg.max_normalized)
