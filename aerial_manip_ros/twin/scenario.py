"""Scenario files: a base configuration and the cases that override parts of it.

```yaml
name: example1_jal            # the output folder
title: "Example 1: ..."       # figure titles
description: "..."
rig: {...}                    # RigConfig          (aerial_manip_ros.core.rig)
controller: {...}             # ControllerConfig   (scheme, inner loop and their sections)
mission: {...}                # MissionConfig      (take-off, C path or segments)
plant: {...}                  # CasePlantConfig    (the twin: start pose, true-parameter scales,
                              #                     payload, wind)
measurement: {...}            # MeasurementConfig  (MOCAP noise and latency, attitude bias)
rates: {...}                  # RatesConfig
cases:
  - name: without_jal
    set: {controller: {nsb: {subtasks: {joint_limits: {gain: 0}}}}}
```
Every section is validated before anything runs; an error names its dotted key, prefixed with
``cases[i].set`` when the value comes from a case.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..core.arm_control import ArmControlConfig
from ..core.attitude_control import AttitudeControlConfig
from ..core.baseline import BaselineConfig
from ..core.errors import ConfigError
from ..core.nsb import NsbConfig
from ..core.params import load, merge, param, require, section
from ..core.px4_control import Px4AttitudeGains
from ..core.rig import RigConfig
from ..core.trajectory import MissionConfig
from ..core.uav_control import UavControlConfig
from .disturbances import PayloadConfig, WindConfig
from .measurement import MeasurementConfig


@dataclass(frozen=True)
class ControllerConfig:
    """The control scheme, its inner attitude loop and all controller sections."""

    scheme: str = param("paper", choices=("paper", "baseline"),
                        description="paper: NSB reference + adaptive backstepping position "
                                    "loop (nsb, uav); baseline: resolved-rate IK + PX4-style "
                                    "cascaded position loop (baseline)")
    inner_loop: str | None = param(None, choices=("paper", "px4"),
                                   description="attitude loop: paper (the adaptive torque law, "
                                               "attitude) or px4 (PX4's attitude P + rate "
                                               "PID, px4_attitude); null: paper for scheme "
                                               "paper, px4 for baseline")
    nsb: NsbConfig = section(NsbConfig)
    uav: UavControlConfig = section(UavControlConfig)
    attitude: AttitudeControlConfig = section(AttitudeControlConfig)
    px4_attitude: Px4AttitudeGains = section(Px4AttitudeGains)
    arm: ArmControlConfig = section(ArmControlConfig)
    baseline: BaselineConfig = section(BaselineConfig)

    @property
    def attitude_loop(self) -> str:
        """The inner loop that flies: ``inner_loop``, or the scheme's default."""
        if self.inner_loop is not None:
            return self.inner_loop
        return "px4" if self.scheme == "baseline" else "paper"


@dataclass(frozen=True)
class PlantConfig:
    """The twin's plant: where it starts and how its true parameters differ from the model."""

    mass_scale: float = param(1.0, positive=True, description="true masses × this factor")
    inertia_scale: float = param(1.0, positive=True, description="true inertias × this factor")
    start_position_m: tuple[float, ...] = param((0.0, 0.0, 0.0), length=3, units="m",
                                                description="start of the base; z ignored on "
                                                            "the ground")
    start_yaw_rad: float = param(0.0, units="rad", description="initial yaw")
    initial_eta_rad: tuple[float, ...] = param((0.0, 0.5, 1.0), units="rad",
                                               description="initial joint angles")
    on_ground: bool = param(True, description="start resting on the landing gear")


@dataclass(frozen=True)
class CasePlantConfig(PlantConfig):
    """The lockstep plant of a case: :class:`PlantConfig` and its disturbances."""

    payload: PayloadConfig = section(PayloadConfig)
    wind: WindConfig = section(WindConfig)


@dataclass(frozen=True)
class RatesConfig:
    """Loop rates of the lockstep runner (the rig's rates by default)."""

    physics_hz: float = param(1000.0, units="Hz", min=500.0, description="MuJoCo step rate")
    uav_hz: float = param(200.0, units="Hz", positive=True,
                          description="NSB + UAV position + attitude loops")
    arm_hz: float = param(100.0, units="Hz", positive=True, description="arm loop")
    state_hz: float = param(120.0, units="Hz", positive=True, description="MOCAP sampling")
    log_hz: float = param(50.0, units="Hz", positive=True, description="logging")

    def __post_init__(self) -> None:
        for key in ("uav_hz", "arm_hz"):
            ratio = self.physics_hz / getattr(self, key)
            require(abs(ratio - round(ratio)) < 1e-9 and ratio >= 1, key, getattr(self, key),
                    f"must divide physics_hz ({self.physics_hz}) into whole steps")
        for key in ("state_hz", "log_hz"):
            require(getattr(self, key) <= self.physics_hz, key, getattr(self, key),
                    f"must not exceed physics_hz ({self.physics_hz})")


@dataclass(frozen=True)
class CaseConfig:
    """One fully resolved case of a scenario."""

    rig: RigConfig = section(RigConfig)
    controller: ControllerConfig = section(ControllerConfig)
    mission: MissionConfig = section(MissionConfig)
    plant: CasePlantConfig = section(CasePlantConfig)
    measurement: MeasurementConfig = section(MeasurementConfig)
    rates: RatesConfig = section(RatesConfig)

    def __post_init__(self) -> None:
        n = len(self.rig.arm.joints)
        arm = self.controller.arm
        for key in ("k9", "k10", "I_eta_hat0_kgm2"):
            value = getattr(arm, key)
            require(len(value) == n, f"controller.arm.{key}", value,
                    f"expected {n} elements, one per joint of rig.arm.joints")
        require(len(self.plant.initial_eta_rad) == n, "plant.initial_eta_rad",
                self.plant.initial_eta_rad, f"expected {n} elements, one per joint")


@dataclass(frozen=True)
class Case:
    name: str
    label: str
    config: CaseConfig


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    description: str
    cases: tuple[Case, ...]


_TOP_KEYS = {"name", "title", "description", "cases", *CaseConfig.__dataclass_fields__}
_CASE_KEYS = {"name", "label", "set"}


def _text(data: Mapping, key: str, where: str, default: str | None = None) -> str:
    value = data.get(key, default)
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where}{key}", value, "expected a non-empty string")
    return value


def _check_finite_tree(value: Any, key: str) -> None:
    """YAML accepts .nan and .inf anywhere; refuse them wherever they are."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(key, value, "must be finite")
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_finite_tree(v, f"{key}.{k}" if key else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_finite_tree(v, f"{key}[{i}]")


def _load_case(data: Mapping, key_prefix: str) -> CaseConfig:
    try:
        return load(CaseConfig, data, "")
    except ConfigError as err:
        if key_prefix:
            raise ConfigError(f"{key_prefix}.{err.key}", err.value, err.reason) from None
        raise


def scenario_from_dict(data: Any) -> Scenario:
    """Validate a scenario mapping (parsed YAML) and resolve its cases."""
    if not isinstance(data, Mapping):
        raise ConfigError("<scenario>", data, "expected a mapping at the top level")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ConfigError(unknown[0], data[unknown[0]],
                          f"unknown key; expected one of {sorted(_TOP_KEYS)}")
    _check_finite_tree(dict(data), "")
    name = _text(data, "name", "")
    require(all(c.isalnum() or c in "-_" for c in name), "name", name,
            "use letters, digits, '-' and '_' only (it names the output folder)")
    base = {k: data[k] for k in CaseConfig.__dataclass_fields__ if k in data}
    _load_case(base, "")
    raw_cases = data.get("cases")
    if not isinstance(raw_cases, list) or not raw_cases:
        raise ConfigError("cases", raw_cases, "expected a non-empty list of cases")
    cases = []
    for i, raw in enumerate(raw_cases):
        where = f"cases[{i}]"
        if not isinstance(raw, Mapping):
            raise ConfigError(where, raw, "expected a mapping with name and set")
        unknown = sorted(set(raw) - _CASE_KEYS)
        if unknown:
            raise ConfigError(f"{where}.{unknown[0]}", raw[unknown[0]],
                              f"unknown key; expected one of {sorted(_CASE_KEYS)}")
        case_name = _text(raw, "name", f"{where}.")
        override = raw.get("set") or {}
        if not isinstance(override, Mapping):
            raise ConfigError(f"{where}.set", override, "expected a mapping")
        unknown = sorted(set(override) - set(CaseConfig.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"{where}.set.{unknown[0]}", override[unknown[0]],
                              f"unknown key; expected one of "
                              f"{sorted(CaseConfig.__dataclass_fields__)}")
        config = _load_case(merge(base, override), f"{where}.set")
        cases.append(Case(case_name, _text(raw, "label", f"{where}.", case_name), config))
    names = [c.name for c in cases]
    require(len(set(names)) == len(names), "cases", names, "case names must be unique")
    return Scenario(name, _text(data, "title", "", name), _text(data, "description", "", name),
                    tuple(cases))


def read_scenario_yaml(path: str | Path) -> dict[str, Any]:
    """A scenario file's mapping as parsed, not yet validated (:func:`scenario_from_dict`
    does that); ConfigError when it cannot be read, is not YAML or not a mapping."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError("<file>", str(path), f"cannot read scenario: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError("<file>", str(path), f"not valid YAML: {err}") from None
    if not isinstance(data, Mapping):
        raise ConfigError("<file>", str(path), "expected a mapping at the top level")
    return dict(data)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file."""
    return scenario_from_dict(read_scenario_yaml(path))
