"""One tick of each control loop, as the nodes run it: the seam every caller shares.

The UAV controller node, the arm controller node, the offline bag evaluator (and the lockstep
runner) call these functions, so a replay cannot drift from what a node computes. A tick owns
no clock and no I/O: it takes the time ``now_s`` (s, the clock of the inputs' stamps), the
newest inputs and a controller, steps the controller (its state is the only thing that
changes) and returns the setpoint. Inputs are duck-typed (:class:`Odometry`,
:class:`UavReference`, :class:`JointReference`; the nodes' message samples are such), so the
core stays free of ROS; any position controller with the step of
:class:`~.uav_control.UavPositionController` plugs in (a baseline).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .arm_control import ArmController
from .rotations import R_to_euler_zxy, R_to_quat, euler_zxy_to_R, quat_to_R
from .uav_control import UavCommand


class Odometry(Protocol):
    """A state estimate of the UAV at ``stamp_s`` (W ENU, B FLU)."""

    stamp_s: float
    p_W_B: np.ndarray  # (3,) m
    v_W_B: np.ndarray  # (3,) m/s
    quat_W_B_wxyz: np.ndarray  # (4,)


class UavReference(Protocol):
    """A reference of the UAV at ``stamp_s``: p_W_Bd (m), its rates (m/s, m/s²), ψ_d (rad)."""

    stamp_s: float
    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray
    psi: float


class JointReference(Protocol):
    """A reference of the arm at ``stamp_s``: η_d (rad) and its rates."""

    stamp_s: float
    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray


class PositionController(Protocol):
    """The position loop's interface (:meth:`.UavPositionController.step`)."""

    def step(self, dt_s: float, p: np.ndarray, v: np.ndarray, euler_zxy: np.ndarray,
             p_d: np.ndarray, v_d: np.ndarray, a_d: np.ndarray, yaw_d: float) -> UavCommand: ...


_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False


def euler_of(odometry: Odometry) -> np.ndarray:
    """Θ = (φ, θ, ψ) (rad, z-x-y) of the odometry's attitude."""
    return R_to_euler_zxy(quat_to_R(odometry.quat_W_B_wxyz))


def setpoint_quat(command: UavCommand) -> np.ndarray:
    """The attitude setpoint q_W_Bd (w, x, y, z) of (φ_d, θ_d, ψ_d)."""
    return R_to_quat(euler_zxy_to_R(command.roll_d, command.pitch_d, command.yaw_d))


def idle_setpoint(euler_zxy: np.ndarray | None) -> np.ndarray:
    """The idle attitude setpoint (sent with zero thrust): level at the yaw of ``euler_zxy``
    (the vehicle's Θ; None: no odometry yet, yaw 0)."""
    yaw = 0.0 if euler_zxy is None else float(euler_zxy[2])
    return R_to_quat(euler_zxy_to_R(0.0, 0.0, yaw))


@dataclass(frozen=True)
class UavTick:
    """What one tick of the position loop sends: the command and its attitude quaternion."""

    command: UavCommand
    quat_W_Bd_wxyz: np.ndarray  # (4,) the attitude setpoint; thrust: command.thrust_N
    reference_held: bool  # the reference was older than the timeout: held at rest


def uav_tick(controller: PositionController, dt_s: float, now_s: float, odometry: Odometry,
             reference: UavReference, reference_timeout_s: float,
             euler_zxy: np.ndarray | None = None) -> UavTick:
    """One tick of the UAV controller node's loop at ``now_s``: the odometry predicted to now
    (p + v·age, age ≥ 0), the reference held at rest (zero rates) once older than
    ``reference_timeout_s``, one controller step of ``dt_s`` (eqs. 15–19, 22). ``euler_zxy``:
    the odometry's Θ if already known (:func:`euler_of`)."""
    if now_s - reference.stamp_s <= reference_timeout_s:
        held, v_d, a_d = False, reference.v_W, reference.a_W
    else:
        held, v_d, a_d = True, _ZERO3, _ZERO3
    age = max(0.0, now_s - odometry.stamp_s)
    p = odometry.p_W_B + odometry.v_W_B * age
    if euler_zxy is None:
        euler_zxy = euler_of(odometry)
    cmd = controller.step(dt_s, p, odometry.v_W_B, euler_zxy, reference.p_W, v_d, a_d,
                          reference.psi)
    return UavTick(cmd, setpoint_quat(cmd), held)


@dataclass(frozen=True)
class ArmTick:
    """What one tick of the arm loop sends, and where the arm holds."""

    tau_Nm: np.ndarray  # (n,) joint torques
    hold_eta_rad: np.ndarray | None  # the position held (no fresh reference); None: tracking


def arm_tick(controller: ArmController, dt_s: float, now_s: float, eta_rad: np.ndarray,
             eta_dot_rad_s: np.ndarray, reference: JointReference | None,
             reference_timeout_s: float, hold_eta_rad: np.ndarray | None,
             adapt: bool = True) -> ArmTick:
    """One tick of the arm controller node's loop at ``now_s``: tracks the reference while it
    is no older than ``reference_timeout_s``, else holds ``hold_eta_rad`` (the position of the
    previous tick's hold; the measured η when the hold starts) at rest; one controller step
    of ``dt_s`` (eqs. 18, 21, 23, 25), its estimates stepped only if ``adapt`` (false: a limp
    joint)."""
    if reference is not None and now_s - reference.stamp_s <= reference_timeout_s:
        hold = None
        eta_d, eta_dot_d, eta_ddot_d = reference.eta, reference.eta_dot, reference.eta_ddot
    else:
        hold = np.array(eta_rad, dtype=float) if hold_eta_rad is None else hold_eta_rad
        eta_d = hold
        eta_dot_d = eta_ddot_d = np.zeros_like(hold)
    tau = controller.step(dt_s, eta_rad, eta_dot_rad_s, eta_d, eta_dot_d, eta_ddot_d, adapt)
    return ArmTick(tau, hold)
