"""The checks between nodes' parameters (core.config_checks): pure, on the nodes' own sections."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from aerial_manip_ros.core.config_checks import (
    OBSTACLES,
    check_graph,
    check_param_tree,
    joint_limits_within_bus,
    load_section,
    node_params,
    obstacles_containing,
    start_clear_of_obstacles,
    twin_meets_drivers,
    twin_start_m,
)
from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.rig import ArmJointConfig, RigConfig
from aerial_manip_ros.core.subtasks.obstacle import ObstacleConfig
from aerial_manip_ros.drivers.xm430_bus import Xm430JointConfig

CONFIG = Path(__file__).resolve().parents[2] / "config"


def rig_joint(name: str, limits) -> ArmJointConfig:
    return ArmJointConfig(name, (0.0, -1.0, 0.0), (0.0, 0.0, -0.13), limits)


def bus_joint(name: str, servo_id: int, limits) -> Xm430JointConfig:
    return Xm430JointConfig(name, servo_id, limits)


BUS = [bus_joint("a", 1, (-1.0, 2.0)), bus_joint("b", 2, (-2.0, 2.0))]


def test_limits_within_or_on_the_bus_limits_pass():
    assert joint_limits_within_bus([rig_joint("a", (-0.5, 1.5)), rig_joint("b", (-2.0, 2.0))],
                                   BUS) == []
    assert joint_limits_within_bus([rig_joint("a", None), rig_joint("b", None)], BUS) == []


@pytest.mark.parametrize("limits", [(-1.1, 1.5), (-0.5, 2.01), (-3.0, 3.0)])
def test_a_limit_past_the_bus_limit_names_the_joint(limits):
    (p,) = joint_limits_within_bus([rig_joint("a", limits), rig_joint("b", (-1.0, 1.0))], BUS)
    assert (p.node, p.key, p.value) == ("reference", "rig.arm.joints.a.limits_rad",
                                        list(limits))
    assert "[-1, 2]" in p.reason and "bus.joints.a.limits_rad" in p.reason
    assert str(p).startswith("reference: rig.arm.joints.a.limits_rad: must lie within")


def test_joints_of_one_side_only_are_named_on_both_sides():
    problems = joint_limits_within_bus([rig_joint("a", None), rig_joint("c", (-1.0, 1.0))], BUS)
    assert [(p.node, p.key) for p in problems] == [("reference", "rig.arm.joints.names"),
                                                  ("arm_controller", "bus.joints.names")]
    assert "'c'" in problems[0].reason and "['b']" in problems[1].reason


def obstacle(center, R, r) -> ObstacleConfig:
    return ObstacleConfig(center, R, r)


def test_a_point_not_farther_than_r_is_inside():
    obstacles = [obstacle((0.0, 0.0, 1.0), 0.9, 0.5), obstacle((3.0, 0.0, 1.0), 0.9, 0.5)]
    assert obstacles_containing((0.0, 0.0, 0.5), obstacles) == [(0, 0.5)]  # on the sphere
    assert obstacles_containing((0.0, 0.0, 0.499), obstacles) == []
    (hit,) = obstacles_containing((3.0, 0.1, 1.0), obstacles)
    assert hit[0] == 1 and math.isclose(hit[1], 0.1)


def test_the_start_inside_an_obstacle_names_its_r():
    obstacles = [obstacle((0.5, 0.0, 1.5), 0.9, 0.6), obstacle((0.0, 0.0, 0.5), 0.9, 0.6)]
    (p,) = start_clear_of_obstacles((0.0, 0.0, 0.3), obstacles, ["post", "pad"])
    assert (p.node, p.key, p.value) == ("reference", f"{OBSTACLES}.pad.safety_distance_m", 0.6)
    assert "0.200 m from its centre" in p.reason
    (unnamed,) = start_clear_of_obstacles((0.0, 0.0, 0.3), obstacles)
    assert unnamed.key == f"{OBSTACLES}.1.safety_distance_m"


def test_the_twins_start_rests_on_the_ground():
    from aerial_manip_ros.twin.scenario import PlantConfig

    assert twin_start_m(PlantConfig(start_position_m=(1.0, 2.0, 5.0)), 0.4) == (1.0, 2.0, 0.4)
    assert twin_start_m(PlantConfig(start_position_m=(1.0, 2.0, 5.0), on_ground=False),
                        0.4) == (1.0, 2.0, 5.0)
    assert twin_start_m(PlantConfig(start_position_m=(1.0, 2.0, 5.0)), None) == (1.0, 2.0, 5.0)


def node_classes() -> dict[str, type]:
    from aerial_manip_ros.nodes.check_params import NODE_CLASSES, config_class

    return {n: config_class(n) for n in NODE_CLASSES}


def configs(overrides: dict[str, dict]) -> dict:
    """The nodes' configurations from twin.yaml with ``overrides`` (node -> ros__parameters)."""
    data = yaml.safe_load((CONFIG / "twin.yaml").read_text())
    classes = node_classes()
    out = {}
    for node, cls in classes.items():
        tree = node_params(data, node)
        for key, extra in overrides.items():
            if key == node:
                from aerial_manip_ros.core.params import merge

                tree = merge(tree, extra)
        out[node] = load_section(cls, tree)[0]
    return out


def test_the_twin_and_the_drivers_meet_in_twin_yaml():
    c = configs({})
    assert twin_meets_drivers(c["twin"], c["arm_controller"], c["uav_controller"]) == []


@pytest.mark.parametrize(("overrides", "node", "key"), [
    ({"arm_controller": {"bus": {"port": "/dev/ttyACM0"}}}, "arm_controller", "bus.port"),
    ({"twin": {"dxl_port_link": "/tmp/other"}}, "arm_controller", "bus.port"),
    ({"arm_controller": {"bus": {"joints": {"joint2": {"servo_id": 9}}}}}, "arm_controller",
     "bus.joints.joint2.servo_id"),
    ({"twin": {"servos": {"joint3": {"servo_id": 9}}}}, "arm_controller",
     "bus.joints.joint3.servo_id"),
    ({"uav_controller": {"link": {"url": "udpin:0.0.0.0:14550"}}}, "uav_controller",
     "link.url"),
    ({"uav_controller": {"link": {"url": "/dev/ttyUSB0:921600"}}}, "uav_controller",
     "link.url"),
    ({"twin": {"px4": {"url": "udpout:127.0.0.1:6551"}}}, "uav_controller", "link.url"),
    ({"uav_controller": {"link": {"url": "tcp:127.0.0.1:6550"}}}, "uav_controller",
     "link.url"),
])
def test_the_twin_and_the_drivers_not_meeting_names_the_drivers_parameter(overrides, node,
                                                                          key):
    c = configs(overrides)
    (p,) = twin_meets_drivers(c["twin"], c["arm_controller"], c["uav_controller"])
    assert (p.node, p.key) == (node, key)


def test_check_graph_leaves_out_the_nodes_not_given():
    c = configs({"reference": {"rig": {"arm": {"joints": {"joint2": {
        "limits_rad": [-1.0, 2.0]}}}}}})
    assert [p.key for p in check_graph(c, ground_height_m=0.3)] == [
        "rig.arm.joints.joint2.limits_rad"]
    assert check_graph({"reference": c["reference"], "mocap": c["mocap"]}) == []


# -- the loader of a ROS parameter file's mapping ----------------------------------------------


def test_node_params_merges_the_sections_that_apply():
    data = {"/**": {"ros__parameters": {"a": 1, "b": {"c": 1}}},
            "/**/n": {"ros__parameters": {"b": {"d": 2}}},
            "/ns/n": {"ros__parameters": {"a": 3}},
            "/**/m": {"ros__parameters": {"a": 4}}}
    assert node_params(data, "n") == {"a": 1, "b": {"c": 1, "d": 2}}
    assert node_params(data, "n", "ns") == {"a": 3, "b": {"c": 1, "d": 2}}
    assert node_params(data, "x") is None  # /** alone is no section of its own
    assert node_params({"n": {"ros__parameters": {"a": 5}}}, "n") == {"a": 5}


def test_an_entry_named_like_a_default_entry_keeps_its_other_defaults():
    rig, names = load_section(RigConfig, {"arm": {"joints": {"joint2": {
        "limits_rad": [-0.4, 1.9]}}}})
    defaults = RigConfig().arm.joints
    assert rig.arm.joints[1].limits_rad == (-0.4, 1.9)
    assert rig.arm.joints[1].axis == defaults[1].axis  # joint2's, not required again
    assert rig.arm.joints[0] == defaults[0]
    assert names == {"arm.joints": ["joint1", "joint2", "joint3"]}


def test_an_empty_list_is_none_and_new_entries_need_their_required_keys():
    rig, _ = load_section(RigConfig, {"arm": {"joints": {"names": ["joint1", "tool"],
                                                         "joint1": {"limits_rad": []},
                                                         "tool": {"axis": [1.0, 0.0, 0.0],
                                                                  "offset_m": [0.0, 0.0, 0.1]}}}})
    assert rig.arm.joints[0].limits_rad is None and rig.arm.joints[1].name == "tool"
    with pytest.raises(ConfigError) as info:
        load_section(RigConfig, {"arm": {"joints": {"names": ["joint1", "tool"]}}})
    assert info.value.key == "arm.joints.tool.axis"


@pytest.mark.parametrize(("tree", "key"), [
    ({"arm": {"joints": {"joint2": {"limits_rad": [2.0, -0.5]}}}}, "arm.joints.joint2.limits_rad"),
    ({"arm": {"joints": {"joint4": {"limits_rad": [1.0, 2.0]}}}}, "arm.joints.joint4"),
    ({"arm": {"joints": {"names": "joint1"}}}, "arm.joints.names"),
    ({"arm": {"ee_offset": [0.0, 0.0, 0.1]}}, "arm.ee_offset"),
    ({"gravity_m_s2": -9.81}, "gravity_m_s2"),
])
def test_load_section_names_the_ros_parameter(tree, key):
    with pytest.raises(ConfigError) as info:
        load_section(RigConfig, tree)
    assert info.value.key == key


@pytest.mark.parametrize("name", ["rig.yaml", "twin.yaml"])
def test_the_config_files_have_no_problem_between_nodes(name):
    from aerial_manip_ros.twin.plant import TwinPlant

    data = yaml.safe_load((CONFIG / name).read_text())
    assert check_param_tree(data, node_classes(),
                            ground_height_m=TwinPlant().ground_height_m()) == []


def test_check_param_tree_finds_the_problems_of_a_mapping():
    data = yaml.safe_load((CONFIG / "twin.yaml").read_text())
    data["/**/reference"]["ros__parameters"]["nsb"]["subtasks"]["obstacle_avoidance"][
        "obstacles"] = {"names": ["low"], "low": {"center_m": [0.0, 0.0, 0.2],
                                                 "activation_distance_m": 1.0,
                                                 "safety_distance_m": 0.5}}
    data["/**/mocap"]["ros__parameters"]["filter"]["gate_m"] = -1.0
    problems = check_param_tree(data, node_classes(), ground_height_m=0.4)
    assert [(p.node, p.key) for p in problems] == [
        ("mocap", "filter.gate_m"), ("reference", f"{OBSTACLES}.low.safety_distance_m")]
