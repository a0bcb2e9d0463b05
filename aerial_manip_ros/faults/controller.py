"""Fault cases: controller — the core's graceful degradations, flown in the lockstep twin.

Each case takes Example 2 (``config/scenarios/example2_oa.yaml``, OA on), changes it in memory so
that one degradation must happen, and flies it for a few seconds of simulated time with the
lockstep runner (MuJoCo plant and the core's loops at the rig's rates, no ROS, faster than real
time). It checks that the commands stay bounded (thrust within ``thrust_range_N``, joint torques
within ±``torque_limit_Nm``, no non-finite value anywhere in the log), that the core's
``degradations()`` named the case while it lasted (read at the runner's 50 Hz log rate), and that
the UAV kept flying (no :class:`~aerial_manip_ros.twin.runner.CaseDiverged`, altitude and tilt
within bounds once airborne).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import yaml

from ..core.params import merge
from ..core.rig import RigConfig
from ..nodes.common import resolve_config_path
from ..twin import runner
from ..twin.log import CaseLog
from ..twin.scenario import Case, scenario_from_dict
from .base import CaseContext, FaultCase, Outcome, expect, non_finite

BASE_SCENARIO = "scenarios/example2_oa.yaml"
BASE_CASE = "with_oa"


def _case(override: Mapping) -> Case:
    """Example 2's OA case with ``override`` merged over it (validated as a scenario file is)."""
    data = yaml.safe_load(resolve_config_path(BASE_SCENARIO, "scenario").read_text("utf-8"))
    base = next(c for c in data["cases"] if c["name"] == BASE_CASE)
    data["cases"] = [{"name": "fault", "set": merge(copy.deepcopy(base.get("set") or {}),
                                                     override)}]
    return scenario_from_dict(data).cases[0]


@dataclass
class Flight:
    """One lockstep flight: its log (None if it diverged), the degradations reported at each
    log row, and the divergence message if any."""

    case: Case
    log: CaseLog | None
    reported: list[tuple[float, tuple[str, ...]]]
    diverged: str | None

    def first_and_last(self, prefix: str) -> tuple[float, float] | None:
        """(first, last) time at which a degradation starting with ``prefix`` was reported."""
        times = [t for t, flags in self.reported if any(f.startswith(prefix) for f in flags)]
        return (times[0], times[-1]) if times else None

    def example(self, prefix: str) -> str:
        return next((f for _, flags in self.reported for f in flags if f.startswith(prefix)), "")


@contextmanager
def _watched(reported: list[tuple[float, tuple[str, ...]]], log_dt_s: float) -> Iterator[None]:
    """The runner's controllers, noting every degradation each time the runner logs (it asks
    for the estimates once per log row, every ``log_dt_s``). The runner builds its controllers
    by the module name ``runner.Controllers``, swapped here for the flight and always restored."""
    base = runner.Controllers

    class Watched(base):
        def estimates(self):
            reported.append((len(reported) * log_dt_s, self.nsb.degradations()
                             + self.uav.degradations()
                             + self.arm.degradations(self.rig.joint_names)))
            return super().estimates()

    runner.Controllers = Watched
    try:
        yield
    finally:
        runner.Controllers = base


def fly(override: Mapping, duration_s: float) -> Flight:
    """Fly Example 2 changed by ``override`` for ``duration_s`` of simulated time."""
    case = _case(override)
    reported: list[tuple[float, tuple[str, ...]]] = []
    with _watched(reported, 1.0 / case.config.rates.log_hz):
        try:
            log = runner.run_case(case, duration_s=duration_s)
        except runner.CaseDiverged as err:
            return Flight(case, None, reported, str(err))
    return Flight(case, log, reported, None)


def _tilt_rad(euler_zxy: np.ndarray) -> np.ndarray:
    """Tilt of the body z axis from the vertical for Euler z-x-y angles (N, 3): cos φ·cos θ."""
    return np.arccos(np.clip(np.cos(euler_zxy[:, 0]) * np.cos(euler_zxy[:, 1]), -1.0, 1.0))


def _checked(flight: Flight, degradation: str, *, airborne_after_s: float,
             min_altitude_m: float,
             extra: Callable[[Flight], list[tuple[bool, str]]] | None = None) -> Outcome:
    """The common checks of a degraded flight; ``degradation``: the report it must raise."""
    cfg = flight.case.config
    nsb, uav, arm = cfg.controller.nsb, cfg.controller.uav, cfg.controller.arm
    seen = flight.first_and_last(degradation)
    if flight.log is None:
        return expect(f"diverged: {flight.diverged}", [(False, "UAV kept flying")],
                      reported=bool(seen))
    log = flight.log
    lo, hi = uav.thrust_range_N
    limit = arm.torque_limit_Nm
    airborne = log.t_s >= airborne_after_s
    z_min = float(log.p_W_B[airborne, 2].min())
    tilt_max = float(_tilt_rad(log.euler_zxy_rad[airborne]).max())
    arrays = [log.p_W_E, log.p_W_Ed, log.p_W_B, log.p_W_Bd, log.euler_zxy_rad, log.eta_rad,
              log.eta_d_rad, *log.estimates.values()]
    finite = all(np.isfinite(a).all() for a in arrays)
    lost = non_finite(log.thrust_N, "thrust commands") + non_finite(
        log.tau_eta_Nm.ravel(), "joint torque commands")
    ee_error = float(np.linalg.norm(log.p_W_E - log.p_W_Ed, axis=1).max())
    dt = np.diff(log.t_s)  # a mean rate over a log period is at most the largest step rate
    speed = float((np.linalg.norm(np.diff(log.p_W_Bd, axis=0), axis=1) / dt).max())
    rate = float(np.abs(np.diff(log.eta_d_rad, axis=0) / dt[:, None]).max())
    checks = [
        (seen is not None, f"'{degradation}…' reported"),
        (bool(np.all((log.thrust_N >= lo) & (log.thrust_N <= hi))),
         f"thrust within [{lo:g}, {hi:g}] N"),
        (bool(np.all(np.abs(log.tau_eta_Nm) <= limit)), f"|τ_η| ≤ {limit:g} N·m"),
        (finite, "no non-finite value in the log"),
        (speed <= nsb.max_speed_m_s * (1 + 1e-6) and rate <= nsb.max_rate_rad_s * (1 + 1e-6),
         f"reference rates within {nsb.max_speed_m_s:g} m/s, {nsb.max_rate_rad_s:g} rad/s"),
        (z_min > min_altitude_m, f"UAV above {min_altitude_m:g} m after {airborne_after_s:g} s"),
        (tilt_max <= uav.max_tilt_rad + 0.1, f"tilt ≤ {uav.max_tilt_rad + 0.1:.1f} rad"),
    ] + (extra(flight) if extra else [])
    reported = (f"reported \"{flight.example(degradation)}\" ({seen[0]:.1f}–{seen[1]:.1f} s)"
                if seen else f"no '{degradation}' report")
    observed = (f"{reported}; thrust {log.thrust_N.min():.0f}–{log.thrust_N.max():.0f} N, "
                f"|τ_η| ≤ {np.abs(log.tau_eta_Nm).max():.2f} N·m; UAV z ≥ {z_min:.2f} m and tilt ≤ "
                f"{math.degrees(tilt_max):.0f}° once airborne, EE error ≤ {ee_error:.2f} m")
    return expect(observed, checks, lost=lost, ee_error_max_m=ee_error, z_min_m=z_min,
                  reference_speed_max_m_s=speed, reference_joint_rate_max_rad_s=rate,
                  tilt_max_rad=tilt_max, reported_s=seen,
                  degradations=sorted({f.split(" (")[0] for _, fl in flight.reported
                                       for f in fl}))


# -- the cases ------------------------------------------------------------------------------------

def _c_start() -> list[float]:
    """First point of Example 2's C (where the take-off ends, at 6 s)."""
    c = _case({}).config.mission.c_path
    return [c.center_m[0] + c.radius_m * math.cos(c.start_angle_rad),
            c.center_m[1] + c.radius_m * math.sin(c.start_angle_rad), c.center_m[2]]


def obstacle_inside_r(_: CaseContext) -> Outcome:
    """An obstacle centred where the take-off ends, r = 0.5 m beyond the arm's 0.45 m reach: the
    UAV cannot keep out of r while the end-effector is there."""
    obstacle = {"center_m": _c_start(), "activation_distance_m": 0.8, "safety_distance_m": 0.5}
    flight = fly({"controller": {"nsb": {"subtasks": {"obstacle_avoidance": {
        "obstacles": [obstacle]}}}}}, 6.0)
    return _checked(flight, "UAV inside obstacle", airborne_after_s=3.0, min_altitude_m=0.8)


def ee_path_far(_: CaseContext) -> Outcome:
    """The C moved 10 m away: the take-off line asks the end-effector for up to 3.1 m/s."""
    flight = fly({"mission": {"c_path": {"center_m": [-10.0, 0.0, 1.0]}}}, 7.0)

    def recovering(f: Flight) -> list[tuple[bool, str]]:
        error = np.linalg.norm(f.log.p_W_E - f.log.p_W_Ed, axis=1)
        return [(f.first_and_last("end-effector reference out of reach: error") is not None,
                 "e_e clipped and reported"),
                (error[-1] < 0.5 * error.max(), f"error shrinking once the path stops ("
                                                f"{error[-1]:.2f} m from {error.max():.2f} m)")]

    return _checked(flight, "end-effector reference out of reach: reference rate limited",
                    airborne_after_s=3.0, min_altitude_m=0.8, extra=recovering)


def ee_path_below_reach(_: CaseContext) -> Outcome:
    """From a hover at 1.5 m, a C 0.2 m under the floor: out of the arm's reach from the lowest
    UAV altitude the NSB allows (min_altitude_m)."""
    floor = _case({}).config.controller.nsb.min_altitude_m
    flight = fly({"plant": {"on_ground": False, "start_position_m": [-0.5, 0.0, 1.5]},
                  "mission": {"c_path": {"center_m": [-0.5, 0.0, -0.2]}}}, 6.0)

    def held(f: Flight) -> list[tuple[bool, str]]:
        z_d = float(f.log.p_W_Bd[:, 2].min())
        return [(z_d >= floor - 1e-9, f"UAV reference ≥ min_altitude_m {floor:g} m (min "
                                      f"{z_d:.3f} m)")]

    return _checked(flight, "end-effector reference out of reach: UAV reference held",
                    airborne_after_s=0.0, min_altitude_m=0.4, extra=held)


def _rig_joints(**limits_rad: tuple[float, float]) -> list[dict]:
    """The rig's arm joints as scenario entries, the named joints' limits replaced."""
    return [{**{f.name: getattr(j, f.name) for f in dataclasses.fields(j)},
             **({"limits_rad": list(limits_rad[j.name])} if j.name in limits_rad else {})}
            for j in RigConfig().arm.joints]


def arm_singular(_: CaseContext) -> Outcome:
    """The UAV made expensive in the NSB's metric (w_p = 500, JAL on): the take-off's climb goes
    first to the arm, which stretches to its singular extension (J⁺ damped there). On the rig
    joint2's lower limit (−0.5 rad) holds the arm short of it, so the case widens that joint's
    range (±3 rad) for the arm to get there."""
    flight = fly({"rig": {"arm": {"joints": _rig_joints(joint2=(-3.0, 3.0))}},
                  "controller": {"nsb": {"weight_translation": 500.0,
                                         "subtasks": {"joint_limits": {"gain": 1.0}}}}}, 6.5)

    def through(f: Flight) -> list[tuple[bool, str]]:
        return [(f.first_and_last("J⁺ damped") is not None, "damped J⁺ reported")]

    return _checked(flight, "arm near singular", airborne_after_s=3.0, min_altitude_m=0.5,
                    extra=through)


def joint_limit_held(_: CaseContext) -> Outcome:
    """The UAV made expensive (w_p = 500) and JAL off: the take-off's climb goes to the arm,
    which runs into joint2's lower limit; the reference holds the joint there (never past it)
    and the UAV takes up the motion."""
    flight = fly({"controller": {"nsb": {"weight_translation": 500.0}}}, 6.5)

    def inside(f: Flight) -> list[tuple[bool, str]]:
        limits = f.log.joint_limits_rad
        past = np.maximum(limits[:, 0] - f.log.eta_d_rad, f.log.eta_d_rad - limits[:, 1]).max()
        return [(past <= 1e-9, f"η_d never past a limit (worst {past:+.2g} rad)")]

    return _checked(flight, "joint reference held at its limit", airborne_after_s=3.0,
                    min_altitude_m=0.5, extra=inside)


def mass_at_bound(_: CaseContext) -> Outcome:
    """The plant 15 % heavier (3.68 kg) than m̂'s upper bound of 3.4 kg allows."""
    flight = fly({"plant": {"mass_scale": 1.15},
                  "controller": {"uav": {"mass_bounds_kg": [1.0, 3.4]}}}, 5.0)

    def held(f: Flight) -> list[tuple[bool, str]]:
        m_hat = f.log.estimates["m_hat_kg"]
        return [(float(m_hat.max()) == 3.4 and float(m_hat[-1]) == 3.4,
                 f"m̂ held at exactly 3.4 kg (max {float(m_hat.max()):.4f}, last "
                 f"{float(m_hat[-1]):.4f})")]

    return _checked(flight, "m̂ at its upper bound", airborne_after_s=3.0, min_altitude_m=0.6,
                    extra=held)


CASES: tuple[FaultCase, ...] = (
    FaultCase("controller.obstacle_inside_r",
              "obstacle on the end-effector path with r beyond the arm's reach: the UAV must "
              "enter r", "OA push at bounded rate, 'UAV inside obstacle's r' reported, commands "
              "bounded, flies on", obstacle_inside_r),
    FaultCase("controller.ee_path_far", "end-effector path 10 m away (take-off line at up to "
              "3.1 m/s)", "reference rate-limited (2 m/s), e_e clipped, both reported; error "
              "grows then recovers, flies on", ee_path_far),
    FaultCase("controller.ee_path_below_reach", "end-effector path under the floor, out of the "
              "arm's reach", "UAV reference held at min_altitude_m, reported; arm reaches down, "
              "flies on", ee_path_below_reach),
    FaultCase("controller.arm_singular", "arm driven to its singular extension (UAV "
              "expensive: w_p = 500; joint2's range widened to reach it)", "damped J⁺, 'arm near "
              "singular' reported, bounded rates, flies on", arm_singular),
    FaultCase("controller.joint_limit_held", "arm driven into joint2's limit (UAV expensive: "
              "w_p = 500, JAL off)", "η_d held at the limit, never past it, reported; the UAV "
              "takes up the motion, flies on", joint_limit_held),
    FaultCase("controller.mass_at_bound", "plant mass beyond m̂'s upper bound (3.68 kg vs "
              "3.4 kg)", "m̂ held at its bound (no wind-up), reported; UAV flies lower, bounded "
              "commands", mass_at_bound),
)
