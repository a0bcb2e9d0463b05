"""The configurations the graph's nodes start with, from the ROS parameter files of a flight."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.trajectory import MissionConfig


@dataclass(frozen=True)
class GraphConfigs:
    """The configurations the graph's nodes start with from the parameter files."""

    files: tuple[Path, ...]
    mocap: Any  # MocapNodeConfig
    reference: Any  # ReferenceNodeConfig
    uav: Any  # UavControllerNodeConfig
    mission: MissionConfig | None  # the scenario's mission (ee_reference.source: scenario)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.reference.rig.arm.joints)


def default_config_files() -> list[Path]:
    from ..nodes.common import resolve_config_path

    return [resolve_config_path("twin.yaml", "config")]


def load_configs(files: Sequence[str | Path] | None = None, namespace: str = "") -> GraphConfigs:
    """The mocap, reference and UAV controller nodes' validated configurations from the ROS
    parameter files (default: the package's ``twin.yaml``; relative names also under the
    package's ``config/``). Inits rclpy for the parameter binding if it is not (no executor,
    nothing spins) and shuts it down again. ConfigError for an invalid file or value."""
    import rclpy

    from ..nodes.common import resolve_config_path
    from ..nodes.graph import node_config
    from ..nodes.mocap_node import MocapNodeConfig
    from ..nodes.reference_node import ReferenceNodeConfig, load_mission
    from ..nodes.uav_controller_node import UavControllerNodeConfig

    paths = (default_config_files() if not files else
             [resolve_config_path(str(f), "config") for f in files])
    started = not rclpy.ok()
    if started:
        rclpy.init(args=[])
    try:
        mocap = node_config(MocapNodeConfig, "mocap", paths, namespace)
        reference = node_config(ReferenceNodeConfig, "reference", paths, namespace)
        uav = node_config(UavControllerNodeConfig, "uav_controller", paths, namespace)
    finally:
        if started:
            rclpy.try_shutdown()
    mission = (load_mission(reference.ee_reference)
               if reference.ee_reference.source == "scenario" else None)
    return GraphConfigs(tuple(paths), mocap, reference, uav, mission)
