"""The ROS parameter bridge: declarations -> descriptors, start-up validation, live changes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.nsb import NsbConfig
from aerial_manip_ros.core.params import param, require_bounds, section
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


# -- the parameter services: all or nothing ------------------------------------------------------


@dataclass(frozen=True)
class Bounded:
    """Two values that are only valid together: x within [lo, hi]."""

    lo: float = param(1.0, description="lower bound")
    hi: float = param(8.0, description="upper bound")
    x: float = param(3.0, description="a value within the bounds")
    rate_hz: float = param(10.0, min=1.0, max=100.0, read_only=True, description="a rate")

    def __post_init__(self) -> None:
        require_bounds("lo_hi", (self.lo, self.hi), "x", self.x)


@pytest.fixture
def bounded(ros):
    """A node with the Bounded section (live but rate_hz) and a client of its services."""
    from aerial_manip_ros.faults.params import ParameterClient

    ros(None, "bounded")
    node = Node("bounded")
    binding = ParamBinding(node, Bounded, live=("lo", "hi", "x"))
    client = ParameterClient(node.get_fully_qualified_name())
    yield node, binding, client
    client.destroy()
    node.destroy_node()


def test_the_set_parameters_service_applies_a_pair_valid_only_together(bounded):
    node, binding, client = bounded
    pair = [Parameter("lo", value=4.0), Parameter("x", value=5.0)]
    results = client.call(node, "set_parameters", pair)
    assert [r.successful for r in results] == [True, True]
    assert (binding.config.lo, binding.config.x) == (4.0, 5.0)
    assert (node.get_parameter("lo").value, node.get_parameter("x").value) == (4.0, 5.0)


def test_rclpy_alone_would_half_apply_that_pair(bounded):
    """(what the services are protected from) Node.set_parameters, rclpy's, one by one."""
    node, binding, _ = bounded
    results = node.set_parameters([Parameter("lo", value=4.0), Parameter("x", value=5.0)])
    assert [r.successful for r in results] == [False, True]
    assert (binding.config.lo, binding.config.x) == (1.0, 5.0)


@pytest.mark.parametrize("service", ["set_parameters", "set_parameters_atomically"])
@pytest.mark.parametrize(("bad", "words"), [
    (Parameter("x", value=10.0), "x: must lie within lo_hi"),
    (Parameter("x", value=4), "x: expected a double, got an integer (write 4.0, not 4)"),
    (Parameter("x", value="4.0"), "x: expected a double, got a string"),
    (Parameter("x", value=math.inf), "x: must be finite"),
    (Parameter("rate_hz", value=20.0), "rate_hz: read-only"),
    (Parameter("rate_hz", value=1000.0), "rate_hz: read-only"),
    (Parameter("y", value=1.0), "y: not a parameter of /bounded"),
], ids=["cross-field", "integer", "string", "inf", "read-only", "read-only-range", "unknown"])
def test_a_request_with_one_bad_value_changes_nothing(bounded, service, bad, words):
    node, binding, client = bounded
    before = binding.config
    results = client.call(node, service, [Parameter("hi", value=9.0), bad])
    assert len(results) == 2
    for r in results:
        assert not r.successful and words in r.reason, r.reason
    if service == "set_parameters":
        assert all(r.reason.startswith("nothing applied: ") for r in results)
    assert binding.config == before
    assert node.get_parameter("hi").value == 8.0


@dataclass(frozen=True)
class Ranged:
    rate_hz: float = param(10.0, min=1.0, max=100.0, description="a live rate")
    count: int = param(3, min=0, description="a count")


def test_a_range_refusal_of_rclpy_names_the_parameter(ros):
    """A live parameter with a declared range: rclpy's own range check refuses it first."""
    from aerial_manip_ros.faults.params import ParameterClient

    ros(None, "ranged")
    node = Node("ranged")
    binding = ParamBinding(node, Ranged, live=("rate_hz", "count"))
    client = ParameterClient(node.get_fully_qualified_name())
    try:
        r, _ = client.call(node, "set_parameters_atomically",
                           [Parameter("count", value=4), Parameter("rate_hz", value=1000.0)])
        assert not r.successful and "rate_hz" in r.reason and "range" in r.reason, r.reason
        assert binding.config == Ranged()
        assert node.get_parameter("count").value == 3
    finally:
        client.destroy()
        node.destroy_node()


def test_two_bindings_on_one_node_answer_together(bounded):
    """(run_node's ProcessConfig binding beside the node's own) a read-only parameter of the
    second refuses the request with the first's parameters."""
    from aerial_manip_ros.nodes.common import ProcessConfig

    node, binding, client = bounded
    ParamBinding(node, ProcessConfig)
    results = client.call(node, "set_parameters", [Parameter("x", value=4.0),
                                                   Parameter("executor", value="events")])
    assert all(not r.successful and "executor: read-only" in r.reason for r in results)
    assert binding.config.x == 3.0
    (r,) = client.call(node, "set_parameters", [Parameter("x", value=4.0)])
    assert r.successful and binding.config.x == 4.0


def test_a_node_without_parameter_services_still_binds(ros):
    ros(None, "quiet")
    node = Node("quiet", start_parameter_services=False)
    binding = ParamBinding(node, Bounded, live=("x",))
    assert binding.config == Bounded()
    node.destroy_node()


def test_ros_keys_and_entry_names_of_lists(ros):
    params = {"nsb": {"subtasks": {"obstacle_avoidance": {"obstacles": {
        "names": ["post", "tree"],
        "post": {"center_m": [0.5, 0.0, 1.5], "activation_distance_m": 0.9,
                 "safety_distance_m": 0.6},
        "tree": {"center_m": [2.0, 0.0, 1.0], "activation_distance_m": 1.0,
                 "safety_distance_m": 0.5}}}}}}
    _, binding = make(ros, params)
    lists = "nsb.subtasks.obstacle_avoidance.obstacles"
    assert binding.entry_names(lists) == ["post", "tree"]
    assert binding.ros_key(f"{lists}[1].center_m") == f"{lists}.tree.center_m"
    assert binding.ros_key("inner.gain") == "inner.gain"


def test_a_bound_node_is_not_kept_alive_by_the_bindings(ros):
    import gc
    import weakref

    ros(None, "gone")
    node = Node("gone")
    binding = ParamBinding(node, Bounded, live=("x",))
    ref = weakref.ref(node)
    node.destroy_node()
    del node, binding
    gc.collect()
    assert ref() is None
