"""Invalid parameter files and runtime changes against the real nodes; aerial-manip-check-params.

The files are the table of :mod:`aerial_manip_ros.faults.params` (each overrides
``config/twin.yaml``); each node is started in-process as its console script starts it
(``run_node``: exit status and the one line on stderr), the check tool is run in-process too.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter

from aerial_manip_ros.core.config_checks import configs_from_tree
from aerial_manip_ros.faults.params import (
    INVALID_FILES,
    KINDS,
    ParameterClient,
    base_file,
    start_node,
    write_file,
)
from aerial_manip_ros.nodes import check_params
from aerial_manip_ros.nodes.check_params import (
    NODE_CLASSES,
    _node_check,
    _private_context,
    check_files,
    config_class,
)
from aerial_manip_ros.nodes.graph import free_udp_port

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
GRAPH_NODES = {"mocap", "reference", "uav_controller", "arm_controller", "twin"}
NODE_FILES = [f for f in INVALID_FILES if f.refused_by == "node"]


def test_the_table_covers_every_node_and_every_class_with_30_files_or_more():
    assert len(INVALID_FILES) >= 30
    assert len({f.name for f in INVALID_FILES}) == len(INVALID_FILES)
    assert {f.kind for f in INVALID_FILES} == set(KINDS)
    assert {f.node for f in NODE_FILES} == GRAPH_NODES  # each node refuses files itself
    for kind in ("wrong_type", "out_of_range", "wrong_length", "unknown_key"):
        assert {f.node for f in INVALID_FILES if f.kind == kind} == GRAPH_NODES, kind


@pytest.mark.parametrize("f", NODE_FILES, ids=[f.name for f in NODE_FILES])
def test_the_node_refuses_to_start_naming_the_parameter(f, tmp_path):
    path = write_file(f, tmp_path)
    code, stderr = start_node(f.node, [base_file(), path])
    lines = stderr.strip().splitlines()
    assert code == 2, stderr
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"[{f.node}] invalid parameter: {f.key}: "), lines[0]


@pytest.mark.parametrize("f", INVALID_FILES, ids=[f.name for f in INVALID_FILES])
def test_check_params_refuses_every_file_naming_the_node_and_the_parameter(f, tmp_path, capsys):
    path = write_file(f, tmp_path)
    assert check_params.main([str(base_file()), str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    problems = [line for line in err if not line.endswith(f"problem(s) in {base_file()}, {path}")]
    named = [line for line in problems
             if line.startswith(f"[check_params] {f.named_node}: {f.key}: ")]
    assert named, err
    if f.also is not None:
        assert all(f.also in line for line in named), named
    if f.refused_by == "check":  # valid for each node alone: only the problem between nodes
        assert problems == named, err


def test_a_file_refused_by_the_check_is_accepted_by_its_node_alone(tmp_path):
    """(the reason the check exists) The node starts: its own validation passes."""
    f = next(f for f in INVALID_FILES if f.kind == "joint_limit_outside_bus")
    path = write_file(f, tmp_path)
    context = _private_context([base_file(), path])
    try:
        config, _ = _node_check(f.node, config_class(f.node), context, "")
    finally:
        rclpy.try_shutdown(context=context)
    assert config.rig.arm.joints[1].limits_rad == (-0.5, 2.5)


@pytest.mark.parametrize("name", ["rig.yaml", "twin.yaml"])
def test_the_config_files_pass_the_check(name, capsys):
    assert check_params.main([str(CONFIG / name)]) == 0
    assert capsys.readouterr().out.strip().endswith(": OK")


def test_the_bringups_files_pass_the_check(tmp_path):
    """twin.yaml with the bring-up's private wiring (the twin's bus and MAVLink port moved)."""
    from aerial_manip_ros.nodes.graph import Graph

    graph = Graph([CONFIG / "twin.yaml"], tmp_path / "run")
    assert check_files(graph.run_files) == []
    moved = {"/**/arm_controller": {"ros__parameters": {"bus": {"port": "/tmp/x"}}}}
    extra = tmp_path / "moved.yaml"
    extra.write_text(yaml.safe_dump(moved))
    assert [(p.node, p.key) for p in check_files([*graph.run_files, extra])] == [
        ("arm_controller", "bus.port")]


def test_a_section_of_another_namespace_is_not_the_nodes(tmp_path):
    path = tmp_path / "ns.yaml"
    path.write_text(yaml.safe_dump({"/rig1/mocap": {"ros__parameters": {
        "filter": {"gate_m": -1.0}}}}))
    assert check_files([base_file(), path]) == []  # the root namespace's graph
    problems = check_files([base_file(), path], namespace="rig1")
    assert [(p.node, p.key) for p in problems] == [("mocap", "filter.gate_m")]


def test_unreadable_files_are_problems_naming_them(tmp_path, capsys):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("/**/mocap: {ros__parameters: [\n")
    mixed = tmp_path / "mixed.yaml"  # PyYAML reads it; rcl refuses it, and so would the node
    mixed.write_text(yaml.safe_dump({"/**/mocap": {"ros__parameters": {"filter": {
        "transform": {"offset_m": [0, 0.0, 0]}}}}}))
    assert [p.key for p in check_files([bad_yaml])] == [str(bad_yaml)]
    assert [p.key for p in check_files([tmp_path / "none.yaml"])] == [str(tmp_path / "none.yaml")]
    (problem,) = check_files([base_file(), mixed])
    assert "cannot parse" in problem.reason and "same type" in problem.reason
    assert check_params.main([str(mixed)]) == 2


def test_the_checks_nodes_are_not_seen_in_the_ros_graph():
    """A node of the check has its node's name: it must not be seen by the graph (a starting
    node refuses to run beside another of its name)."""
    rclpy.init()
    context = _private_context([base_file()])
    try:
        watcher = Node("watcher")
        hidden = Node("mocap", context=context, start_parameter_services=False,
                      enable_rosout=False)
        visible = Node("visible_probe", start_parameter_services=False)
        deadline = time.monotonic() + 10.0
        while "visible_probe" not in watcher.get_node_names() and time.monotonic() < deadline:
            time.sleep(0.05)
        names = watcher.get_node_names()
        assert "visible_probe" in names  # discovery works
        assert "mocap" not in names
        for n in (hidden, visible, watcher):
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        rclpy.try_shutdown()


@pytest.mark.parametrize("name", ["rig.yaml", "twin.yaml"])
def test_the_pure_loader_reads_a_file_as_the_nodes_do(name):
    """core.config_checks.configs_from_tree (no ROS) makes the configurations the nodes'
    bindings make from the same file."""
    data = yaml.safe_load((CONFIG / name).read_text())
    classes = {n: config_class(n) for n in NODE_CLASSES}
    pure, names, problems = configs_from_tree(data, classes)
    assert problems == []
    context = _private_context([CONFIG / name])
    try:
        for node, config in pure.items():
            bound, bound_names = _node_check(node, classes[node], context, "")
            assert config == bound, node
            for list_name, entries in bound_names.items():
                assert names[node][list_name] == entries
    finally:
        rclpy.try_shutdown(context=context)


# -- runtime changes on the real nodes -----------------------------------------------------------


@pytest.fixture
def graph_node(tmp_path):
    """``graph_node(name, **overrides)``: the node of ``name`` in-process with twin.yaml (the
    controllers unconfigured: nothing opened), and a parameter client of it."""
    from aerial_manip_ros.faults.params import node_class

    rclpy.init(args=["--ros-args", "--params-file", str(base_file())])
    made = []

    def make(name: str, **overrides):
        node = node_class(name)(parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        client = ParameterClient(node.get_fully_qualified_name())
        made.append((node, client))
        return node, client

    yield make
    for node, client in made:
        client.destroy()
        getattr(node, "close", lambda: None)()
        node.destroy_node()
    rclpy.try_shutdown()


@pytest.mark.parametrize("service", ["set_parameters", "set_parameters_atomically"])
@pytest.mark.parametrize(("name", "overrides", "good", "bad", "words"), [
    ("arm_controller", {"autostart": False}, ("controller.gamma_N", 5.0),
     ("controller.inertia_diag_bounds_kgm2", [0.002]), "2 elements"),
    ("arm_controller", {"autostart": False}, ("reference_timeout_s", 0.2),
     ("bus.joints.joint1.limits_rad", [-1.0, 1.0]), "read-only"),
    ("uav_controller", {"autostart": False}, ("controller.gamma_m", 0.5),
     ("controller.m_hat0_kg", 3), "expected a double, got an integer"),
    ("reference", {}, ("state_timeout_s", 0.5), ("ee_reference.timeout_s", -1.0), "> 0"),
    ("twin", {}, ("mocap.position_noise_m", 0.002), ("mocap.latency_s", 2.0), "0.5"),
    ("twin", {}, ("mocap.dropout_probability", 0.1), ("mocap.attitude_noise_rad", math.nan),
     "finite"),
], ids=["arm-length", "arm-read-only", "uav-type", "reference-range", "twin-range",
        "twin-nan"])
def test_a_request_with_one_bad_value_is_refused_whole(graph_node, tmp_path, name, overrides,
                                                       good, bad, words, service):
    if name == "twin":  # on endpoints of its own
        overrides = {"dxl_port_link": str(tmp_path / "ttyDXL"),
                     "px4.url": f"udpout:127.0.0.1:{free_udp_port()}"}
    node, client = graph_node(name, **overrides)
    before = node.params.config
    old = node.get_parameter(good[0]).value
    results = client.call(node, service, [Parameter(good[0], value=good[1]),
                                          Parameter(bad[0], value=bad[1])])
    assert len(results) == 2
    for r in results:
        assert not r.successful
        assert bad[0] in r.reason and words in r.reason, r.reason
    assert node.params.config == before
    assert node.get_parameter(good[0]).value == old
    # the good value alone is accepted: it was refused only with the bad one
    (alone,) = client.call(node, "set_parameters", [Parameter(good[0], value=good[1])])
    assert alone.successful, alone.reason


def test_a_pair_valid_only_together_is_applied_together(graph_node):
    """rclpy's own set_parameters service would check each alone: the bounds first, against
    the old estimate (refused), then the estimate against the old bounds (applied)."""
    node, client = graph_node("uav_controller", autostart=False)
    pair = [Parameter("controller.mass_bounds_kg", value=[4.0, 8.0]),
            Parameter("controller.m_hat0_kg", value=5.0)]
    assert [r.successful for r in client.call(node, "set_parameters", pair)] == [True, True]
    cfg = node.params.config.controller
    assert (cfg.mass_bounds_kg, cfg.m_hat0_kg) == ((4.0, 8.0), 5.0)
    assert node.controller.config.mass_bounds_kg == (4.0, 8.0)  # reached the controller
    # and either alone, the other as it was, is refused
    (r,) = client.call(node, "set_parameters",
                       [Parameter("controller.mass_bounds_kg", value=[1.0, 4.5])])
    assert not r.successful and "controller.m_hat0_kg" in r.reason
    assert node.params.config.controller.mass_bounds_kg == (4.0, 8.0)


def test_a_node_without_live_parameters_refuses_every_change(graph_node):
    node, client = graph_node("mocap")
    before = node.params.config
    for service in ("set_parameters", "set_parameters_atomically"):
        (r,) = client.call(node, service, [Parameter("filter.gate_m", value=0.3)])
        assert not r.successful and r.reason.startswith("filter.gate_m: read-only"), r.reason
    assert node.params.config == before


@pytest.mark.parametrize("service", ["set_parameters", "set_parameters_atomically"])
def test_an_unknown_parameter_is_refused_naming_it(graph_node, service):
    node, client = graph_node("reference")
    before = node.params.config
    results = client.call(node, service, [Parameter("state_timeout_s", value=0.5),
                                          Parameter("state_timeout_ss", value=0.5)])
    assert all(not r.successful and "state_timeout_ss: not a parameter" in r.reason
               for r in results), results
    assert node.params.config == before
