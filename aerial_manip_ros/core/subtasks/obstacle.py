"""Obstacle avoidance of the UAV (OA), the paper's eqs. (13)–(14), for any number of obstacles.

For each obstacle j with centre c_j, activation distance R_j and safety distance r_j < R_j, with
D = ‖p − c_j‖² and u = (D − R²)/(D − r²):  f_j = (min{0, u})², f_ob = Σ_j f_j.
f_j is C¹ at d = R (both f and ∇f vanish there), so the subtask switches on smoothly, and grows
steeply as d → r. The paper leaves the gradient at zero for d ≤ r (eq. 14), which stops
pushing exactly when the UAV is in the most danger; here D is clamped at D_c = r² + ε(R² − r²),
so inside that shell (just outside r) s and u'(D) keep their values at the shell and the push is
applied along p − c_j: the UAV keeps being pushed out at the strongest level per unit distance,
and ‖∇f‖ never exceeds its value on the shell (finite and bounded everywhere). At p = c_j
exactly, where p − c_j has no direction, the push is that of the top of the shell (p − c_j
taken as (0, 0, √D_c)): straight up, away from the ground, rather than none at all.
∇_p f_j = 2·s·u'(D)·2(p − c), with s = min{0, u} and u'(D) = (R² − r²)/(D − r²)²; the curvature
is the Gauss–Newton 2∇s∇sᵀ (PSD).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import param, require
from .base import Subtask, SubtaskTerms


@dataclass(frozen=True)
class ObstacleConfig:
    """A spherical keep-out region around ``center_m``."""

    center_m: tuple[float, ...] = param(length=3, units="m", description="obstacle centre (ENU)")
    activation_distance_m: float = param(units="m", positive=True,
                                         description="R: the subtask acts for d < R")
    safety_distance_m: float = param(units="m", positive=True,
                                     description="r: the UAV must stay farther than r")

    def __post_init__(self) -> None:
        require(self.safety_distance_m < self.activation_distance_m, "safety_distance_m",
                self.safety_distance_m,
                f"r must be smaller than R = activation_distance_m ({self.activation_distance_m})")


@dataclass(frozen=True)
class ObstacleAvoidanceConfig:
    """OA subtask for the UAV position p."""

    gain: float = param(0.0, min=0.0, description="k_sub of OA (0 disables it)")
    obstacles: tuple[ObstacleConfig, ...] = param((), description="obstacles to keep away from")
    inner_margin: float = param(0.01, min=1e-6, max=0.5,
                                description="ε: D is clamped at r² + ε(R² − r²)")


class ObstacleAvoidanceSubtask(Subtask):
    """f_ob(p) = Σ_j (min{0, (‖p − c_j‖² − R_j²)/(‖p − c_j‖² − r_j²)})²."""

    name = "obstacle_avoidance"

    def __init__(self, config: ObstacleAvoidanceConfig) -> None:
        self.gain = config.gain
        self._obstacles = [(np.array(o.center_m, dtype=float), o.activation_distance_m ** 2,
                            o.safety_distance_m ** 2) for o in config.obstacles]
        self._eps = config.inner_margin

    def terms(self, q: np.ndarray) -> SubtaskTerms:
        n_q = q.shape[0]
        value = 0.0
        grad = np.zeros(n_q)
        curv = np.zeros((n_q, n_q))
        for center, R2, r2 in self._obstacles:
            dp = q[:3] - center
            D = float(dp @ dp)
            if D >= R2:
                continue
            D_c = r2 + self._eps * (R2 - r2)
            if D < D_c:
                if D == 0.0:  # at the centre: no direction, push up
                    dp = np.array([0.0, 0.0, np.sqrt(D_c)])
                D = D_c
            s = (D - R2) / (D - r2)
            grad_s = (R2 - r2) / (D - r2) ** 2 * 2.0 * dp
            value += s * s
            grad[:3] += 2.0 * s * grad_s
            curv[:3, :3] += 2.0 * np.outer(grad_s, grad_s)
        return SubtaskTerms(value, grad, curv)
