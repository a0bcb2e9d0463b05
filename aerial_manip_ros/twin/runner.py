"""Lockstep runner without ROS: the MuJoCo plant and the core's controllers at the rig's rates.

At each physics step (1 kHz by default) where something is due, in the rig's order:
disturbances (payload, wind) → MOCAP capture (120 Hz) and delivery (``measurement.latency_s``
later) → reference (NSB, or the baseline's resolved-rate IK), position loop and inner attitude
loop (200 Hz; the attitude loop reads the plant's attitude fresh, with its estimate's bias, as
PX4 reads its IMU and EKF) → arm loop (100 Hz, reading the joint encoders) → log (50 Hz); MuJoCo
then steps to the next such event in one call. Every loop due at a step reads the same plant
state, taken once. The position and arm loops are the core's ticks (:mod:`..core.loops`), the
functions the nodes run: the position loop predicts the newest MOCAP sample to now as the UAV
controller node does.

``controller.scheme`` picks the reference and position loop (``paper``: NsbGenerator and
UavPositionController; ``baseline``: ResolvedRateReference and CascadedPositionController),
``controller.inner_loop`` the attitude loop (``paper``: AttitudeController's torque law;
``px4``: PX4's attitude P + rate PID fed the attitude setpoint of the position loop).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..core.arm_control import ArmController
from ..core.attitude_control import AttitudeController
from ..core.baseline import CascadedPositionController, ResolvedRateReference
from ..core.loops import UavTick, arm_tick, uav_tick
from ..core.nsb import NsbGenerator, NsbReference
from ..core.px4_control import Px4AttitudeController
from ..core.rig import RigModel
from ..core.rotations import R_to_euler_zxy, quat_to_R
from ..core.trajectory import MissionTrajectory
from ..core.uav_control import UavPositionController
from .disturbances import DisturbanceSchedule
from .log import CaseLog, ObstacleLog
from .measurement import AttitudeEstimate, LockstepSensors, measure
from .plant import PlantState, TwinPlant
from .scenario import Case, CaseConfig


class Controllers:
    """The core's loops for one case, wired as on the rig (no I/O, no clock).

    ``nsb`` is the reference generator (``NsbGenerator`` or the baseline's
    ``ResolvedRateReference``), ``uav`` the position loop, ``attitude`` the inner loop's
    controller (``AttitudeController`` or ``Px4AttitudeController``), ``arm`` the arm loop.
    """

    def __init__(self, config: CaseConfig) -> None:
        self.rig = RigModel(config.rig)
        c = config.controller
        gravity = config.rig.gravity_m_s2
        if c.scheme == "baseline":
            self.nsb = ResolvedRateReference(c.baseline, self.rig)
            self.uav = CascadedPositionController(c.baseline, self.rig.total_mass_kg, gravity)
        else:
            self.nsb = NsbGenerator(c.nsb, self.rig)
            self.uav = UavPositionController(c.uav, gravity)
        self.inner_loop = c.attitude_loop
        self.attitude = (AttitudeController(c.attitude) if self.inner_loop == "paper"
                         else Px4AttitudeController(c.px4_attitude))
        self.arm = ArmController(c.arm)

    def reset(self, q: np.ndarray) -> None:
        """Start the reference and the attitude loop at the generalized coordinates ``q``."""
        self.nsb.reset(q)
        if self.inner_loop == "paper":
            self.attitude.reset(q[3:6])
        else:
            self.attitude.reset()

    def attitude_torque(self, dt_s: float, estimate: AttitudeEstimate, tick: UavTick,
                        ref: NsbReference) -> np.ndarray:
        """Body torque (N·m, B) of the inner loop for the position loop's attitude setpoint."""
        cmd = tick.command
        if self.inner_loop == "paper":
            return self.attitude.step(dt_s, estimate.euler_zxy_rad, estimate.euler_rate_rad_s,
                                      np.array([cmd.roll_d, cmd.pitch_d]), ref.psi_d,
                                      ref.psi_dot_d, ref.psi_ddot_d)
        return self.attitude.update(estimate.quat_W_B_wxyz, estimate.omega_B_rad_s,
                                    tick.quat_W_Bd_wxyz, dt_s)[0]

    def estimates(self) -> dict[str, float | np.ndarray]:
        attitude = self.attitude.estimates() if self.inner_loop == "paper" else {}
        return {**self.uav.estimates(), **attitude, **self.arm.estimates()}


@dataclass(frozen=True)
class LoopReference:
    """An NSB (or baseline) reference as the core's loop ticks take it (:mod:`..core.loops`),
    stamped when it was generated: in lockstep it is never stale."""

    stamp_s: float
    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray
    psi: float
    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray

    @classmethod
    def of(cls, t_s: float, ref: NsbReference) -> LoopReference:
        return cls(t_s, ref.p_W_Bd, ref.v_W_Bd, ref.a_W_Bd, ref.psi_d, ref.eta_d,
                   ref.eta_dot_d, ref.eta_ddot_d)


class CaseDiverged(RuntimeError):
    """The flight left the envelope (crash, flip, non-finite state)."""


def run_case(case: Case, progress: Callable[[float], None] | None = None,
             duration_s: float | None = None) -> CaseLog:
    """Fly one case in lockstep and return its log; ``progress`` gets the simulated time.

    Until the first MOCAP sample is delivered (``measurement.latency_s``) the controllers see
    the true initial state, at rest.
    """
    cfg = case.config
    rates = cfg.rates
    plant = TwinPlant(timestep_s=1.0 / rates.physics_hz, mass_scale=cfg.plant.mass_scale,
                      inertia_scale=cfg.plant.inertia_scale)
    plant.place(np.array(cfg.plant.start_position_m), cfg.plant.start_yaw_rad,
                np.array(cfg.plant.initial_eta_rad), on_ground=cfg.plant.on_ground)
    dt = plant.timestep_s
    sensors = LockstepSensors(cfg.measurement, dt)
    disturbances = DisturbanceSchedule(cfg.plant.payload, cfg.plant.wind, dt)
    ctl = Controllers(cfg)
    meas = measure(plant.state())
    mission = MissionTrajectory(cfg.mission, ctl.rig.fk(meas.q))
    ctl.reset(meas.q)
    duration = mission.duration_s if duration_s is None else duration_s

    n_steps = int(round(duration / dt))
    uav_every = int(round(rates.physics_hz / rates.uav_hz))
    arm_every = int(round(rates.physics_hz / rates.arm_hz))
    dt_uav, dt_arm = uav_every * dt, arm_every * dt
    state_ticks = _ticks(rates.state_hz, dt)
    log_ticks = _ticks(rates.log_hz, dt)
    next_state, next_log = next(state_ticks), next(log_ticks)
    rows: list[tuple] = []
    ref: NsbReference | None = None
    thrust = 0.0
    euler_d = np.full(3, math.nan)
    tau_B = np.zeros(3)
    tau_eta = np.zeros(ctl.rig.n_joints)
    wall0 = time.perf_counter()
    k = 0
    while k < n_steps:
        t = k * dt
        disturbances.apply(k, plant)
        state: PlantState | None = None
        if k == next_state:
            state = plant.state()
            _check_envelope(case.name, t, state)
            sensors.capture(k, state)
            next_state = next(state_ticks)
        if sensors.next_delivery() == k:
            state = state or plant.state()
            meas = sensors.deliver(k, state)
        if k % uav_every == 0:
            state = state or plant.state()
            p_ed, v_ed, _ = mission.sample(t)
            ref = ctl.nsb.step(dt_uav, meas.q, p_ed, v_ed)
            tick = uav_tick(ctl.uav, dt_uav, t, meas, LoopReference.of(t, ref), math.inf,
                            meas.q[3:6])
            cmd = tick.command
            tau_B = ctl.attitude_torque(dt_uav, sensors.attitude(state), tick, ref)
            thrust = cmd.thrust_N
            euler_d = np.array([cmd.roll_d, cmd.pitch_d, ref.psi_d])
            plant.set_wrench(thrust, tau_B)
        if k % arm_every == 0 and ref is not None:
            state = state or plant.state()
            tau_eta = arm_tick(ctl.arm, dt_arm, t, state.eta_rad, state.eta_dot_rad_s,
                               LoopReference.of(t, ref), math.inf, None).tau_Nm
            plant.set_joint_torques(tau_eta)
        if k == next_log:
            next_log = next(log_ticks)
            rows.append(_log_row(t, state or plant.state(), mission.sample(t)[0], ref, thrust,
                                 euler_d, tau_B, tau_eta, ctl.estimates()))
            if progress is not None:
                progress(t)
        # nothing changes the controls until the next event: step MuJoCo up to it in one call
        k_next = min(n_steps, next_state, next_log, (k // uav_every + 1) * uav_every,
                     (k // arm_every + 1) * arm_every)
        for event in (sensors.next_delivery(), disturbances.next_event(k)):
            if event is not None and k < event < k_next:
                k_next = event
        plant.step(k_next - k)
        k = k_next
    wall = time.perf_counter() - wall0
    return _case_log(case, ctl, mission.takeoff_end_s, rows, n_steps * dt, wall)


def _ticks(rate_hz: float, dt_s: float):
    """Physics step indices of the samples of a ``rate_hz`` clock: the first step at or after
    each sample time i/rate_hz."""
    i = 0
    while True:
        yield math.ceil(i / (rate_hz * dt_s) - 1e-9)
        i += 1


def _check_envelope(name: str, t: float, state: PlantState) -> None:
    _, x, y, _ = state.quat_W_B_wxyz.tolist()
    tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))  # R_WB[2, 2]
    if not np.all(np.isfinite(state.p_W_B)) or tilt > 1.2 or state.p_W_B[2] < -0.1:
        raise CaseDiverged(f"case {name!r} diverged at t = {t:.2f} s: p_W_B = "
                           f"{np.round(state.p_W_B, 3).tolist()}, tilt = {math.degrees(tilt):.0f}°")


def _log_row(t: float, state: PlantState, p_ed: np.ndarray, ref: NsbReference | None,
             thrust: float, euler_d: np.ndarray, tau_B: np.ndarray, tau_eta: np.ndarray,
             estimates: dict) -> tuple:
    """One log sample: the state's own arrays (copies already) and copies of the loops'."""
    p_bd = ref.p_W_Bd if ref is not None else state.p_W_B
    eta_d = ref.eta_d if ref is not None else state.eta_rad
    return (t, state.p_W_E, p_ed.copy(), state.p_W_B, p_bd.copy(), state.quat_W_B_wxyz,
            state.eta_rad, eta_d.copy(), thrust, tau_eta.copy(), euler_d, tau_B.copy(),
            estimates)


def _case_log(case: Case, ctl: Controllers, takeoff_end_s: float, rows: list[tuple],
              sim_time_s: float, wall_time_s: float) -> CaseLog:
    cols = list(zip(*rows, strict=True))
    estimates = {k: np.array([row[k] for row in cols[12]], dtype=float) for k in cols[12][0]}
    obstacles = [ObstacleLog(tuple(o.center_m), o.activation_distance_m, o.safety_distance_m)
                 for o in case.config.controller.nsb.subtasks.obstacle_avoidance.obstacles]
    return CaseLog(
        name=case.name, t_s=np.array(cols[0]), p_W_E=np.array(cols[1]), p_W_Ed=np.array(cols[2]),
        p_W_B=np.array(cols[3]), p_W_Bd=np.array(cols[4]),
        euler_zxy_rad=np.array([R_to_euler_zxy(quat_to_R(q)) for q in cols[5]]),
        eta_rad=np.array(cols[6]), eta_d_rad=np.array(cols[7]), thrust_N=np.array(cols[8]),
        tau_eta_Nm=np.array(cols[9]), euler_d_rad=np.array(cols[10]),
        tau_B_Nm=np.array(cols[11]), joint_limits_rad=ctl.rig.joint_limits_rad.copy(),
        takeoff_end_s=takeoff_end_s, obstacles=obstacles, estimates=estimates,
        sim_time_s=sim_time_s, wall_time_s=wall_time_s)
