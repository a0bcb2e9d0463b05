"""The launch files and the ROS parameter files they start the nodes with.

`launch` is not installed here (PyPI has no ROS 2 launch), so the launch files are checked
statically: their launch_ros ``Node(...)`` calls, read with ``ast``. The parameter files are
checked by the nodes' own parameter bindings: every key must be a parameter the node declares,
with a value its configuration accepts.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import merge
from aerial_manip_ros.nodes.graph import flatten, node_sections, read_yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'aerial_manip_ros'
CONFIG = ROOT / 'config'
RIG_NODES = frozenset({'mocap', 'reference', 'uav_controller', 'arm_controller'})
LAUNCH_FILES = {
    'twin.launch.py': ('twin.yaml', RIG_NODES | {'twin'}),
    'rig.launch.py': ('rig.yaml', RIG_NODES),
}
PARAM_FILES = {name: nodes for name, nodes in LAUNCH_FILES.values()}
NODE_CONFIG_CLASSES = {  # node -> (module, configuration class)
    'mocap': ('mocap_node', 'MocapNodeConfig'),
    'reference': ('reference_node', 'ReferenceNodeConfig'),
    'uav_controller': ('uav_controller_node', 'UavControllerNodeConfig'),
    'arm_controller': ('arm_controller_node', 'ArmControllerNodeConfig'),
    'twin': ('twin_node', 'TwinNodeConfig'),
}


def _console_scripts() -> dict[str, str]:
    """setup.py's console_scripts: name -> 'module:function'."""
    tree = ast.parse((ROOT / 'setup.py').read_text(), filename='setup.py')
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            for keyword in node.keywords:
                if keyword.arg == 'entry_points':
                    scripts = ast.literal_eval(keyword.value)['console_scripts']
                    return dict(
                        (part.strip() for part in line.split('=', 1)) for line in scripts)
    raise AssertionError('setup.py: setup() has no literal entry_points')


def _launch_tree(name: str) -> ast.Module:
    path = ROOT / 'launch' / name
    return ast.parse(path.read_text(), filename=str(path))


def _node_calls(tree: ast.Module) -> list[dict[str, ast.expr]]:
    """The keyword arguments of every ``Node(...)`` call."""
    calls = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else getattr(func, 'attr', None)
            if name == 'Node':
                assert not node.args, f'line {node.lineno}: Node() takes keywords only'
                assert all(k.arg is not None for k in node.keywords), (
                    f'line {node.lineno}: no **kwargs, so that the call can be checked')
                calls.append({k.arg: k.value for k in node.keywords})
    return calls


def _literal(call: dict[str, ast.expr], key: str) -> str:
    assert key in call, f'a Node() call has no {key}='
    value = call[key]
    assert isinstance(value, ast.Constant) and isinstance(value.value, str), (
        f'{key}= must be a string literal')
    return value.value


# -- launch files (static) ---------------------------------------------------------------------


def test_every_node_has_a_console_script_with_its_main():
    scripts = _console_scripts()
    assert scripts['aerial-manip-sim'] == 'aerial_manip_ros.twin.cli:main'
    assert scripts['aerial-manip-bringup'] == 'aerial_manip_ros.nodes.bringup:main'
    for node in NODE_CONFIG_CLASSES:
        assert scripts[node] == f'aerial_manip_ros.nodes.{node}_node:main'
    for target in scripts.values():
        module, _, function = target.partition(':')
        assert callable(getattr(importlib.import_module(module), function)), target


@pytest.mark.parametrize('launch_file', sorted(LAUNCH_FILES))
def test_launch_file_starts_each_node_from_its_console_script(launch_file):
    param_file, expected_nodes = LAUNCH_FILES[launch_file]
    tree = _launch_tree(launch_file)
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body), 'no module-level generate_launch_description()'
    scripts = _console_scripts()
    calls = _node_calls(tree)
    names = [_literal(call, 'name') for call in calls]
    assert len(names) == len(set(names)), f'a node is started twice: {names}'
    assert set(names) == expected_nodes
    for call in calls:
        name = _literal(call, 'name')
        assert _literal(call, 'package') == PACKAGE, name
        executable = _literal(call, 'executable')
        assert executable == name, f'{name}: executable {executable!r}'
        assert executable in scripts, f'{name}: {executable!r} is not a console script'
        for key in ('namespace', 'parameters'):
            assert key in call, f'{name}: no {key}='
        namespace = call['namespace']
        assert isinstance(namespace, ast.Name), f'{name}: namespace= must be the argument'


@pytest.mark.parametrize('launch_file', sorted(LAUNCH_FILES))
def test_launch_file_reads_its_installed_parameter_file(launch_file):
    param_file, _ = LAUNCH_FILES[launch_file]
    tree = _launch_tree(launch_file)
    strings = [n.value for n in ast.walk(tree)
               if isinstance(n, ast.Constant) and isinstance(n.value, str)]
    yaml_files = {Path(s).name for s in strings if s.endswith('.yaml') and ' ' not in s}
    assert yaml_files == {param_file}
    for name in yaml_files:
        assert (CONFIG / name).is_file(), f'config/{name} does not exist'
    share_calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
                   and getattr(n.func, 'id', None) == 'get_package_share_directory']
    assert share_calls, 'the parameter file must come from the installed share directory'
    assert all(ast.literal_eval(c.args[0]) == PACKAGE for c in share_calls)
    assert 'config' in strings
    # the namespace is a launch argument
    arguments = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
                 and getattr(n.func, 'id', None) == 'DeclareLaunchArgument']
    assert 'namespace' in [ast.literal_eval(a.args[0]) for a in arguments]


def _run_launch_file(launch_file: str, share: Path, monkeypatch) -> tuple[list, list]:
    """Run generate_launch_description() against stand-ins of launch and launch_ros (with the
    keyword arguments of their Jazzy signatures); the Node and DeclareLaunchArgument calls."""
    import sys
    import types

    import ament_index_python.packages

    nodes, arguments = [], []

    def node(*, executable, package=None, name=None, namespace=None, exec_name=None,
             parameters=None, remappings=None, ros_arguments=None, arguments=None,
             output='log', **execute_process):
        nodes.append(dict(executable=executable, package=package, name=name,
                          namespace=namespace, parameters=parameters, remappings=remappings))

    def declare(name, *, default_value=None, description=None, choices=None):
        arguments.append((name, default_value))

    modules = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.SimpleNamespace(DeclareLaunchArgument=declare),
        'launch.launch_description': types.SimpleNamespace(LaunchDescription=list),
        'launch.substitutions': types.SimpleNamespace(
            LaunchConfiguration=lambda name, default=None: ('LaunchConfiguration', name)),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.SimpleNamespace(Node=node),
    }
    for module_name, module in modules.items():
        monkeypatch.setitem(sys.modules, module_name, module)
    monkeypatch.setattr(ament_index_python.packages, 'get_package_share_directory',
                        lambda package: str(share) if package == PACKAGE else None)
    path = ROOT / 'launch' / launch_file
    namespace: dict = {'__name__': 'launch_file', '__file__': str(path)}
    exec(compile(path.read_text(), str(path), 'exec'), namespace)
    description = namespace['generate_launch_description']()
    assert len(description) == len(nodes) + len(arguments)
    return nodes, arguments


@pytest.mark.parametrize('launch_file', sorted(LAUNCH_FILES))
def test_launch_file_runs_and_passes_the_installed_parameter_file(launch_file, tmp_path,
                                                                  monkeypatch):
    param_file, expected_nodes = LAUNCH_FILES[launch_file]
    share = tmp_path / 'share' / PACKAGE
    nodes, arguments = _run_launch_file(launch_file, share, monkeypatch)
    assert ('namespace', '') in arguments
    assert {n['name'] for n in nodes} == expected_nodes
    for n in nodes:
        assert n['parameters'] == [str(share / 'config' / param_file)], n['name']
        assert n['namespace'] == ('LaunchConfiguration', 'namespace'), n['name']
    remapped = {n['name']: n['remappings'] for n in nodes if n['remappings']}
    if launch_file == 'rig.launch.py':  # the MOCAP driver's topic, e.g. vrpn_mocap's
        assert remapped == {'mocap': [('mocap/pose', ('LaunchConfiguration',
                                                      'mocap_pose_topic'))]}
        assert dict(arguments)['mocap_pose_topic'].startswith('/vrpn_mocap/')
    else:  # the twin publishes mocap/pose itself
        assert remapped == {}


@pytest.mark.parametrize('param_file', sorted(PARAM_FILES))
def test_parameter_file_has_a_section_per_launched_node_and_no_other(param_file):
    data = read_yaml(CONFIG / param_file)
    assert set(data) == {f'/**/{node}' for node in PARAM_FILES[param_file]}
    for node in PARAM_FILES[param_file]:
        assert node_sections(data, node), f'{param_file}: /**/{node} has no ros__parameters'


# -- parameter files against the nodes' declarations -------------------------------------------


@pytest.fixture
def rclpy_context():
    import rclpy

    rclpy.init(args=[])
    yield
    rclpy.try_shutdown()


def _config_class(node: str) -> type:
    module, cls = NODE_CONFIG_CLASSES[node]
    return getattr(importlib.import_module(f'aerial_manip_ros.nodes.{module}'), cls)


def _node_config(node: str, files: list[Path]):
    """What ``node`` starts with from ``files``: validated by node_config (types, values,
    required parameters), and refused, like the node does at start-up, for a key it does not
    declare (node_config itself does not check that)."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from aerial_manip_ros.nodes.graph import node_config
    from aerial_manip_ros.nodes.ros_params import ParamBinding

    cls = _config_class(node)
    config = node_config(cls, node, files)
    values: dict = {}
    for path in files:
        values = merge(values, node_sections(read_yaml(path), node))
    overrides = [Parameter(k, value=v) for k, v in flatten(values).items()]
    probe = Node(f'{node}_keys_probe', parameter_overrides=overrides,
                 start_parameter_services=False)
    try:
        ParamBinding(probe, cls).check_undeclared()
    finally:
        probe.destroy_node()
    return config


@pytest.mark.ros
@pytest.mark.parametrize(('param_file', 'node'), sorted(
    (name, node) for name, nodes in PARAM_FILES.items() for node in nodes))
def test_every_key_is_a_parameter_the_node_declares_and_accepts(rclpy_context, param_file,
                                                                 node):
    config = _node_config(node, [CONFIG / param_file])
    assert isinstance(config, _config_class(node))


@pytest.mark.ros
@pytest.mark.parametrize(('extra', 'key'), [
    ({'controller': {'gamma_mm': 0.1}}, 'controller.gamma_mm'),  # a typo is not a default
    ({'controller': {'gamma_m': 1}}, 'controller.gamma_m'),  # an integer for a double
    ({'controller': {'gamma_Fq': [0.01, 0.01]}}, 'controller.gamma_Fq'),
])
def test_the_check_refuses_a_bad_key(rclpy_context, tmp_path, extra, key):
    import yaml

    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({'/**/uav_controller': {'ros__parameters': extra}}))
    with pytest.raises(ConfigError) as info:
        _node_config('uav_controller', [CONFIG / 'rig.yaml', bad])
    assert info.value.key == key


def _with_oa_obstacle_avoidance():
    from aerial_manip_ros.twin.scenario import load_scenario

    scenario = load_scenario(CONFIG / 'scenarios' / 'example2_oa.yaml')
    (case,) = [c for c in scenario.cases if c.name == 'with_oa']
    return case.config.controller.nsb.subtasks.obstacle_avoidance


@pytest.mark.ros
@pytest.mark.parametrize('param_file', ['twin.yaml', 'rig.yaml'])
def test_reference_flies_example2_with_its_obstacle(rclpy_context, param_file):
    cfg = _node_config('reference', [CONFIG / param_file])
    expected = _with_oa_obstacle_avoidance()
    assert expected.gain > 0 and len(expected.obstacles) == 1
    assert cfg.nsb.subtasks.obstacle_avoidance == expected
    assert cfg.ee_reference.source == 'scenario'
    assert Path(cfg.ee_reference.scenario_file).name == 'example2_oa.yaml'
    assert cfg.ee_reference.case == 'with_oa'


@pytest.mark.ros
def test_rig_has_the_section_v_gains_and_the_rig_timeouts(rclpy_context):
    """The paper's Section V values: a later edit of rig.yaml must not drop them silently."""
    files = [CONFIG / 'rig.yaml']
    reference = _node_config('reference', files)
    assert reference.nsb.lambda_task == (0.05, 0.05, 0.1)  # λ = diag{0.05, 0.05, 0.1}
    uav = _node_config('uav_controller', files)
    assert uav.controller.k1 == (1.0, 1.0, 1.0)
    assert uav.controller.k2 == (1.0, 1.0, 1.0)
    assert uav.controller.gamma_m == 0.1
    assert uav.controller.gamma_Fq == (0.01, 0.01, 0.0)
    assert uav.controller.m_hat0_kg == 3.1
    assert (uav.odometry_timeout_s, uav.arm_max_odometry_age_s, uav.reference_timeout_s) == (
        0.1, 0.05, 0.1)
    assert uav.link.url.startswith('/dev/ttyUSB') and uav.link.url.endswith(':921600')
    arm = _node_config('arm_controller', files)
    assert arm.reference_timeout_s == 0.1
    assert (arm.bus.port, arm.bus.baud) == ('/dev/ttyACM0', 1_000_000)
    assert (arm.bus.bus_watchdog_ms, arm.bus.reply_timeout_ms) == (100, 5.0)
    assert [(j.name, j.servo_id) for j in arm.bus.joints] == [
        ('joint1', 1), ('joint2', 2), ('joint3', 3)]
    assert _node_config('mocap', files).filter.transform.frame == 'motive_y_up'


@pytest.mark.ros
def test_rig_and_twin_share_the_arm_gains_and_joint_limits(rclpy_context):
    """Section V has no arm gains: the rig flies the ones tuned against the bus emulator."""
    rig = _node_config('arm_controller', [CONFIG / 'rig.yaml'])
    twin = _node_config('arm_controller', [CONFIG / 'twin.yaml'])
    assert rig.controller == twin.controller
    assert rig.bus.joints == twin.bus.joints
