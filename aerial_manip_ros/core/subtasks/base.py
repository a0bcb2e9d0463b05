"""The subtask interface: a cost f_sub(q) to descend in the null space of the end-effector task."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SubtaskTerms:
    """f(q), its gradient ∂f/∂q (n_q,) and a positive semi-definite curvature (n_q, n_q).

    The curvature is the exact Hessian where that is PSD, else its Gauss–Newton part; the NSB
    generator uses it for a semi-implicit step, so stiff subtasks (large k_sub) stay stable at
    the controller's sample rate.
    """

    value: float
    gradient: np.ndarray
    curvature: np.ndarray


class Subtask(ABC):
    """A subtask with gain ``gain`` (k_sub, eq. 11): σ = −k_sub·∂f_sub/∂q."""

    name: str
    gain: float
    support: tuple[int, ...]  # the indices of q that f_sub depends on (∂f/∂q is 0 elsewhere)

    @abstractmethod
    def terms(self, q: np.ndarray) -> SubtaskTerms:
        """f_sub and its derivatives at the generalized coordinates ``q`` = [p, Θ, η]."""
