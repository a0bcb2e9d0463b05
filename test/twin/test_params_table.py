"""doc/parameters.md is generated from the parameter declarations and must be current."""

from pathlib import Path

import pytest

from aerial_manip_ros.twin.params_table import (
    ENTRY,
    NODES,
    config_class,
    live_prefixes,
    markdown,
    node_params,
)

DOC = Path(__file__).resolve().parents[2] / "doc" / "parameters.md"


def test_parameter_table_is_current():
    assert DOC.read_text(encoding="utf-8") == markdown(), (
        "doc/parameters.md is stale: run "
        "`.venv/bin/python -m aerial_manip_ros.twin.params_table > doc/parameters.md`")


def test_every_parameter_has_a_description():
    text = markdown()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) > 50
    assert all(not line.rstrip().endswith("|  |") for line in rows)


def test_every_row_has_its_columns():
    """A '|' in a description (|x|) is escaped, or it would split the row."""
    for block in markdown().split("\n\n"):
        lines = block.splitlines()
        if not lines or not lines[0].startswith("| "):
            continue
        columns = lines[0].count(" | ") + 1
        for line in lines[2:]:
            assert line.replace("\\|", "").count(" | ") + 1 == columns, line


def test_the_scenario_and_every_node_have_tables():
    text = markdown()
    assert "## Scenario parameters" in text and "### `controller`" in text
    for node in NODES:
        assert f"### `{node}`" in text
    assert "| `bus.joints.names` | string[] | [joint1, joint2, joint3] |" in text
    assert f"| `bus.joints.{ENTRY}.servo_id` | integer |" in text


def test_live_prefixes_are_the_nodes():
    assert live_prefixes("mocap") == ()
    assert "controller" in live_prefixes("uav_controller")
    assert "controller" in live_prefixes("arm_controller")


@pytest.fixture
def rclpy_context():
    import rclpy

    rclpy.init(args=[])
    yield
    rclpy.try_shutdown()


@pytest.mark.ros
@pytest.mark.parametrize("node", list(NODES))
def test_node_table_lists_what_the_binding_declares(rclpy_context, node):
    """Names, types and read-only flags as the node's ParamBinding declares them (with the
    default entries in place of <name>)."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from aerial_manip_ros.nodes.ros_params import ParamBinding

    rows = node_params(node)
    entries = {row.name[:-len(".names")]: row.default.strip("[]").split(", ")
               for row in rows if row.name.endswith(".names")}
    expected = {}
    for row in rows:
        names = [row.name]
        for field, entry_names in entries.items():
            marker = f"{field}.{ENTRY}."
            if row.name.startswith(marker):
                names = [row.name.replace(ENTRY, e, 1) for e in entry_names if e]
        for name in names:
            expected[name] = row
    probe = Node(f"{node}_table_probe", start_parameter_services=False)
    try:
        ParamBinding(probe, config_class(node), live=live_prefixes(node))
        declared = {name for name in probe._parameters  # noqa: SLF001
                    if name not in ("use_sim_time", "start_type_description_service")}
        assert declared == set(expected)
        for name, row in expected.items():
            descriptor = probe.describe_parameter(name)
            assert descriptor.read_only == row.read_only, name
            ros_type = Parameter.Type(descriptor.type).name.lower()
            assert ros_type == row.ros_type.replace("[]", "_array"), name
    finally:
        probe.destroy_node()
