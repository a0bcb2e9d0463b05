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

``activation`` selects how the subtask switches on at d = R (an ablation of the paper's choice):

* ``smooth`` (the paper's eq. 13): the square of min{0, u} is the activation. f and ∇f both
  vanish at R, and σ grows from zero as the UAV enters the activation sphere;
* ``hard``: f_j = −min{0, u}, the same barrier without the square. f is continuous at R but ∇f
  jumps there from 0 to u'(R²)·2R = 2R/(R² − r²) along (p − c)/d: the subtask is switched fully
  on inside R and off outside. ∇_p f_j = −u'(D)·2(p − c); its Hessian −4u''(D)(p − c)(p − c)ᵀ −
  2u'(D)·I has a negative tangential part (the sphere), so the curvature is the radial part
  8(R² − r²)/(D − r²)³·(p − c)(p − c)ᵀ (PSD). The shell clamp applies likewise.
"""

from __future__ import annotations

import math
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
    activation: str = param("smooth", choices=("smooth", "hard"),
                            description="smooth: f = (min{0, u})², C¹ at R (the paper's eq. "
                                        "13); hard: f = −min{0, u}, σ switched fully on inside "
                                        "R and off outside (ablation)")


class ObstacleAvoidanceSubtask(Subtask):
    """f_ob(p) = Σ_j (min{0, (‖p − c_j‖² − R_j²)/(‖p − c_j‖² − r_j²)})² (``smooth``), or
    Σ_j −min{0, ·} (``hard``)."""

    name = "obstacle_avoidance"
    support = (0, 1, 2)  # p

    def __init__(self, config: ObstacleAvoidanceConfig) -> None:
        self.gain = config.gain
        self._obstacles = [(tuple(map(float, o.center_m)), o.activation_distance_m ** 2,
                            o.safety_distance_m ** 2) for o in config.obstacles]
        self._eps = config.inner_margin
        self._hard = config.activation == "hard"

    def terms(self, q: np.ndarray) -> SubtaskTerms:
        # per obstacle ∇f_j = a·(p − c) and curvature b·(p − c)(p − c)ᵀ, with u' = u'(D):
        # smooth a = 4s·u', b = 8u'²; hard a = −2u', b = 8u'/(D − r²). Floats: 3-vectors.
        n_q = q.shape[0]
        value = 0.0
        grad = np.zeros(n_q)
        curv = np.zeros((n_q, n_q))
        px, py, pz = q[:3].tolist()
        for (cx, cy, cz), R2, r2 in self._obstacles:
            dx, dy, dz = px - cx, py - cy, pz - cz
            D = dx * dx + dy * dy + dz * dz
            if D >= R2:
                continue
            D_c = r2 + self._eps * (R2 - r2)
            if D < D_c:
                if D == 0.0:  # at the centre: no direction, push up
                    dz = math.sqrt(D_c)
                D = D_c
            s = (D - R2) / (D - r2)
            u_prime = (R2 - r2) / (D - r2) ** 2
            if self._hard:
                value -= s
                a, b = -2.0 * u_prime, 8.0 * u_prime / (D - r2)
            else:
                value += s * s
                a, b = 4.0 * s * u_prime, 8.0 * u_prime * u_prime
            grad[:3] += (a * dx, a * dy, a * dz)
            bx, by, bz = b * dx, b * dy, b * dz
            curv[:3, :3] += ((bx * dx, bx * dy, bx * dz), (by * dx, by * dy, by * dz),
                             (bz * dx, bz * dy, bz * dz))
        return SubtaskTerms(value, grad, curv)
