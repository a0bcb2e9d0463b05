"""Time series of one flight case, as sampled by the lockstep runner (and later read from bags).

Every array shares the first axis, the sample index; frames and units are in the names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ObstacleLog:
    """A spherical obstacle of the OA subtask: centre, activation distance R, safety distance r."""

    center_W_m: tuple[float, float, float]
    activation_distance_m: float
    safety_distance_m: float


@dataclass
class CaseLog:
    """One case of a scenario (e.g. "with JAL" or "without subtask"), sampled at a fixed rate."""

    name: str
    t_s: np.ndarray  # (N,)
    p_W_E: np.ndarray  # (N, 3) end-effector, measured
    p_W_Ed: np.ndarray  # (N, 3) end-effector, desired (the mission trajectory)
    p_W_B: np.ndarray  # (N, 3) UAV base, measured
    p_W_Bd: np.ndarray  # (N, 3) UAV base, reference from the NSB generator
    euler_zxy_rad: np.ndarray  # (N, 3) measured (phi, theta, psi)
    eta_rad: np.ndarray  # (N, n) joint angles, measured
    eta_d_rad: np.ndarray  # (N, n) joint angles, reference from the NSB generator
    thrust_N: np.ndarray  # (N,) thrust command
    tau_eta_Nm: np.ndarray  # (N, n) joint torque command
    joint_limits_rad: np.ndarray  # (n, 2) [lower, upper]; NaN where a joint has no limit
    takeoff_end_s: float
    obstacles: list[ObstacleLog] = field(default_factory=list)
    euler_d_rad: np.ndarray | None = None  # (N, 3) attitude setpoint (phi_d, theta_d, psi_d)
    tau_B_Nm: np.ndarray | None = None  # (N, 3) body torque command of the inner loop
    estimates: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (N,) or (N, k)
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0

    def __post_init__(self) -> None:
        n = self.t_s.shape[0]
        for key in ("p_W_E", "p_W_Ed", "p_W_B", "p_W_Bd", "euler_zxy_rad", "eta_rad",
                    "eta_d_rad", "thrust_N", "tau_eta_Nm", "euler_d_rad", "tau_B_Nm"):
            value = getattr(self, key)
            if value is not None and value.shape[0] != n:
                raise ValueError(f"CaseLog.{key} has {value.shape[0]} samples, t_s has {n}")
        for key, value in self.estimates.items():
            if value.shape[0] != n:
                raise ValueError(f"CaseLog.estimates[{key!r}] has {value.shape[0]} samples, "
                                 f"t_s has {n}")

    @property
    def after_takeoff(self) -> np.ndarray:
        """Boolean mask of the samples at or after the end of take-off."""
        return self.t_s >= self.takeoff_end_s
