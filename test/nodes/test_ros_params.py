"""The ROS parameter bridge: declarations -> descriptors, start-up validation, live changes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.nsb import NsbConfig
from aerial_manip_ros.core.params import param, section
from aerial_manip_ros.core.rig import RigConfig
from aerial_manip_ros.nodes.ros_params import ParamBinding

pytestmark = pytest.mark.ros


@dataclass(frozen=True)
class Inner:
    gain: float = param(1.0, positive=True, max=10.0, description="a gain", units="1/s")
    vector: tuple[float, ...] = param((1.0, 2.0), length=2, description="a vector")


@dataclass(frozen=True)
class Example:
    rate_hz: float = param(100.0, units="Hz", min=1.0, max=500.0, read_only=True,
                           description="rate")
    count: int = param(3, min=0, description="a count")
    mode: str = param("a", choices=("a", "b"), description="a mode")
    key_file: str | None = param(None, description="optional file")
    inner: Inner = section(Inner)
    nsb: NsbConfig = section(NsbConfig)


def make(ros, params=None, **kw) -> tuple[Node, ParamBinding]:
    ros(params, "node")
    node = Node("node")
    return node, ParamBinding(node, Example, **kw)


def test_defaults_become_typed_parameters_with_descriptors(ros):
    node, binding = make(ros, live=("inner",))
    assert binding.config == Example()
    assert node.get_parameter("inner.gain").type_ == Parameter.Type.DOUBLE
    assert node.get_parameter("count").type_ == Parameter.Type.INTEGER
    assert list(node.get_parameter("inner.vector").value) == [1.0, 2.0]
    assert node.get_parameter("key_file").value == ""
    d = node.describe_parameter("rate_hz")
    assert d.read_only and "[Hz]" in d.description
    assert d.floating_point_range[0].from_value == 1.0
    assert d.floating_point_range[0].to_value == 500.0
    g = node.describe_parameter("inner.gain")
    assert not g.read_only and "> 0" in g.additional_constraints
    # outside the live prefixes everything is read-only: the node applies it at start-up only
    assert node.describe_parameter("count").read_only


def test_a_yaml_file_sets_nested_values_and_list_entries(ros):
    params = {"count": 5, "key_file": "/tmp/k", "inner": {"gain": 2.5},
              "nsb": {"subtasks": {"obstacle_avoidance": {"obstacles": {
                  "names": ["post", "tree"],
                  "post": {"center_m": [0.5, 0.0, 1.5], "activation_distance_m": 0.9,
                           "safety_distance_m": 0.6},
                  "tree": {"center_m": [2.0, 0.0, 1.0], "activation_distance_m": 1.0,
                           "safety_distance_m": 0.5}}}}}}
    _, binding = make(ros, params)
    cfg = binding.config
    assert cfg.count == 5 and cfg.key_file == "/tmp/k" and cfg.inner.gain == 2.5
    obstacles = cfg.nsb.subtasks.obstacle_avoidance.obstacles
    assert [o.center_m for o in obstacles] == [(0.5, 0.0, 1.5), (2.0, 0.0, 1.0)]
    assert obstacles[1].safety_distance_m == 0.5


@pytest.mark.parametrize(("params", "key", "words"), [
    ({"inner": {"gain": -1.0}}, "inner.gain", "> 0"),
    ({"inner": {"gain": 1}}, "inner.gain", "INTEGER"),  # an int where a float is declared
    ({"inner": {"vector": [1.0]}}, "inner.vector", "2 elements"),
    ({"mode": "c"}, "mode", "one of"),
    ({"rate_hz": 1000.0}, "rate_hz", "range"),
    ({"inner": {"gian": 1.0}}, "inner.gian", "unknown parameter"),
    ({"nsb": {"subtasks": {"obstacle_avoidance": {"obstacles": {
        "names": ["post"], "post": {"center_m": [0.0, 0.0, 1.0],
                                    "activation_distance_m": 0.5,
                                    "safety_distance_m": 0.6}}}}}},
     "nsb.subtasks.obstacle_avoidance.obstacles.post.safety_distance_m", "smaller than R"),
    ({"nsb": {"subtasks": {"obstacle_avoidance": {"obstacles": {
        "names": ["post"], "post": {"center_m": [0.0, 0.0, 1.0]}}}}}},
     "nsb.subtasks.obstacle_avoidance.obstacles.post.activation_distance_m", "missing"),
])
def test_a_bad_value_at_start_up_names_the_parameter(ros, params, key, words):
    ros(params, "node")
    node = Node("node")
    with pytest.raises(ConfigError) as info:
        ParamBinding(node, Example).check_undeclared()
    assert info.value.key == key
    assert words in str(info.value)


def test_a_valid_runtime_change_is_applied_and_reaches_on_change(ros):
    seen = []
    node, binding = make(ros, live=("inner",), on_change=seen.append)
    result = node.set_parameters([Parameter("inner.gain", Parameter.Type.DOUBLE, 4.0)])[0]
    assert result.successful
    assert binding.config.inner.gain == 4.0 and seen[-1].inner.gain == 4.0


@pytest.mark.parametrize(("name", "value", "words"), [
    ("inner.gain", -2.0, "> 0"),
    ("inner.gain", math.nan, "finite"),
    ("inner.vector", [1.0, 2.0, 3.0], "2 elements"),
    ("inner.gain", "fast", "expected 'Type.DOUBLE'"),
    ("rate_hz", 50.0, "read-only"),
])
def test_a_bad_runtime_change_is_refused_and_the_old_value_stays(ros, name, value, words):
    node, binding = make(ros, live=("inner", "rate_hz"))
    before = binding.config
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert words in result.reason, result.reason
    assert binding.config == before
    old = before.rate_hz if name == "rate_hz" else getattr(before.inner, name.split(".")[-1])
    now = node.get_parameter(name).value
    assert (list(now) == list(old)) if isinstance(old, tuple) else now == old


def test_on_change_may_refuse_a_change(ros):
    def refuse(cfg):
        raise ConfigError("inner.gain", cfg.inner.gain, "not while flying")

    node, binding = make(ros, live=("inner",), on_change=refuse)
    result = node.set_parameters([Parameter("inner.gain", value=3.0)])[0]
    assert not result.successful and "not while flying" in result.reason
    assert binding.config.inner.gain == 1.0


def test_optional_lists_and_required_entry_names(ros):
    ros({"arm": {"joints": {"names": ["a"], "a": {
        "axis": [0.0, 0.0, 1.0], "offset_m": [0.0, 0.0, -0.1], "limits_rad": []}}}}, "rig")
    node = Node("rig")
    cfg = ParamBinding(node, RigConfig).config
    (joint,) = cfg.arm.joints
    assert joint.name == "a" and joint.limits_rad is None  # [] means none
