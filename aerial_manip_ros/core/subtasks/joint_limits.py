"""Joint angle limitation (JAL), the paper's eq. (12) in a corrected shape.

Per limited joint the paper's factor (1 − η/η_max)(η/η_min − 1) is, up to a constant, the
concave quadratic (η_max − η)(η − η_min); normalized by the half range h = (η_max − η_min)/2 it is
g(η) = (η_max − η)(η − η_min)/h² ∈ [0, 1] inside the limits, 1 at the centre c, 0 at a limit.
We minimize f_lim = −Σ_i g_i(η_i): a sum rather than the paper's product (which couples all
joints, vanishes when any one joint sits at a limit, divides by zero for a zero limit, and whose
sign makes σ = −k∇f climb toward the limits for an odd number of joints). Then
∂f/∂η_i = 2(η_i − c_i)/h_i² and the Hessian is diag(2/h_i²) (PSD).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import param
from .base import Subtask, SubtaskTerms


@dataclass(frozen=True)
class JointLimitsConfig:
    """JAL subtask; the limits are the rig's ``arm.joints[i].limits_rad``."""

    gain: float = param(0.0, min=0.0, description="k_sub of JAL (0 disables it)")


class JointLimitsSubtask(Subtask):
    """f_lim(η) = −Σ_i (η_max,i − η_i)(η_i − η_min,i)/h_i² over the joints that have limits."""

    name = "joint_limits"

    def __init__(self, config: JointLimitsConfig, joint_limits_rad: np.ndarray) -> None:
        self.gain = config.gain
        limits = np.asarray(joint_limits_rad, dtype=float)
        self._limited = np.flatnonzero(np.isfinite(limits).all(axis=1))
        lo, hi = limits[self._limited, 0], limits[self._limited, 1]
        self._lo, self._hi = lo, hi
        self._center = 0.5 * (lo + hi)
        self._inv_h2 = 1.0 / (0.5 * (hi - lo)) ** 2
        self._n_joints = limits.shape[0]
        self.support = tuple(6 + int(j) for j in self._limited)  # q = [p, Θ, η]

    def terms(self, q: np.ndarray) -> SubtaskTerms:
        n_q = q.shape[0]
        eta = q[n_q - self._n_joints:][self._limited]
        idx = n_q - self._n_joints + self._limited
        value = -float(np.sum((self._hi - eta) * (eta - self._lo) * self._inv_h2))
        grad = np.zeros(n_q)
        grad[idx] = 2.0 * (eta - self._center) * self._inv_h2
        curv = np.zeros((n_q, n_q))
        curv[idx, idx] = 2.0 * self._inv_h2
        return SubtaskTerms(value, grad, curv)
