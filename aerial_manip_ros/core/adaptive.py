"""Parameter projection for the adaptive laws (22)–(25).

The paper's laws integrate without bound; on a real rig an estimate must stay physical (a mass
above zero, an inertia inside what the frame can have). The projection zeroes each component of
the update that would push an estimate past its bound while it sits on that bound. For the
diagonal Lyapunov weights of the paper this never increases V̇ relative to the unprojected law,
so the convergence proof survives while estimates stay within bounds. Discretized with an Euler
step from a value inside the box, that projection is exactly the clip of the unprojected step.

Clipping the estimate itself (no hidden integrator behind it) is what keeps an estimate held at
its bound from winding up: the first step whose rate points back inside leaves the bound.
:func:`bound_message` says so for the diagnostics while an estimate sits on a bound.

The estimates are a controller's state: each controller gives them as a frozen dataclass
(``state()``) whose arrays are read-only copies (:func:`frozen_copy`), and ``with_state(state)``
returns a new controller with that state (the original is unchanged), as python-control keeps a
system's state vector apart from the system. A controller's ``adaptation`` parameter set false
freezes every estimate at its value (its initial one, from the start): the ablation of the
adaptive laws, the control law otherwise the same.
"""

from __future__ import annotations

import numpy as np


def projected_step(value: np.ndarray | float, rate: np.ndarray | float, dt_s: float,
                   lower: np.ndarray | float, upper: np.ndarray | float) -> np.ndarray | float:
    """value + dt·Proj(rate) for ``value`` inside [lower, upper] (elementwise): the clipped step."""
    if isinstance(value, float):
        return min(max(value + dt_s * rate, lower), upper)
    return np.minimum(np.maximum(value + dt_s * rate, lower), upper)


def frozen_copy(value: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``value``: an array a frozen state dataclass can hold."""
    out = np.array(value, dtype=float)
    out.flags.writeable = False
    return out


def bound_message(label: str, value: float, lower: float, upper: float, units: str) -> str | None:
    """"<label> at its upper bound (<upper> <units>)" (or lower) while ``value`` sits on that
    bound of the projection (the clip puts it exactly there), None while inside."""
    if value >= upper:
        return f"{label} at its upper bound ({upper:.4g} {units})"
    if value <= lower:
        return f"{label} at its lower bound ({lower:.4g} {units})"
    return None
