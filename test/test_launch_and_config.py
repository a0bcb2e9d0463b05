"""The launch files and the ROS parameter files they start the nodes with.

The launch files are run from an install prefix made here (ament_index finds the package's
share directory there) in two ways:

- always, against stand-ins of launch and launch_ros that record each action's arguments
  (PyPI has no ROS 2 launch): the declared arguments and their defaults, each node's package,
  executable, namespace, parameters and remappings, the include of rig.launch.py by
  twin.launch.py, the controllers' on-exit callback (shutdown or respawn) and respawn flag, and
  the robot_state_publisher / rviz2 actions, called as launch would call them (the URDF they
  pass is the one of the parameter file);
- where launch and launch_ros import (a sourced Jazzy environment), with launch itself: the
  declared arguments through the include, and whole launches of stand-in executables (shell
  scripts recording their command line and parameter files) in which a controller exits.

The parameter files are checked by the nodes' own parameter bindings: every key must be a
parameter the node declares, with a value its configuration accepts.
"""

from __future__ import annotations

import ast
import importlib
import os
import shutil
import signal
import subprocess
import sys
import time
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from aerial_manip_ros import entry
from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.core.params import merge
from aerial_manip_ros.nodes.graph import flatten, free_udp_port, node_sections, read_yaml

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


# -- launch files ---------------------------------------------------------------------------


def _install_prefix(tmp_path: Path, *packages: str) -> Path:
    """An install prefix as colcon makes it, for ament_index (AMENT_PREFIX_PATH): the package's
    share/ (config/ as in the source tree, launch/ copied: ros2 launch does not follow
    symlinks), plus an empty index entry for each of ``packages`` (robot_state_publisher,
    rviz2: "installed")."""
    prefix = tmp_path / 'install'
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    share = prefix / 'share' / PACKAGE
    share.mkdir()
    (share / 'config').symlink_to(CONFIG)
    (share / 'launch').mkdir()
    for name in LAUNCH_FILES:
        shutil.copy(ROOT / 'launch' / name, share / 'launch' / name)
    for name in (PACKAGE, *packages):
        (index / name).touch()
    return prefix


@pytest.fixture
def install(tmp_path, monkeypatch):
    """``install(*packages)``: the prefix of :func:`_install_prefix`, first on
    AMENT_PREFIX_PATH."""

    def make(*packages: str) -> Path:
        prefix = _install_prefix(tmp_path / f'p{len(list(tmp_path.iterdir()))}', *packages)
        monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(
            [str(prefix), *filter(None, [os.environ.get('AMENT_PREFIX_PATH')])]))
        return prefix

    return make


def _has_launch() -> bool:
    try:
        import launch.actions  # noqa: F401
        import launch_ros.actions  # noqa: F401
    except ImportError:
        return False
    return True


NEEDS_LAUNCH = pytest.mark.skipif(
    not _has_launch(), reason='launch and launch_ros are not importable (PyPI has no ROS 2 '
    'launch): run these in a sourced Jazzy environment (ros2 launch)')


# -- launch files against stand-ins of launch and launch_ros (always) --------------------------


class _Recorded:
    """A stand-in of a launch or launch_ros class: keeps its constructor's arguments."""

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs

    @property
    def kind(self) -> str:
        return type(self).__name__

    def __repr__(self) -> str:
        return f'{self.kind}{self.args}{self.kwargs}'


def _standin(module_name: str) -> types.ModuleType:
    """A module whose every attribute is a :class:`_Recorded` subclass of that name."""
    module = types.ModuleType(module_name)
    module.__path__ = []  # a package: its submodules come from sys.modules
    classes: dict[str, type] = {}

    def attribute(name: str) -> type:
        if name.startswith('__'):
            raise AttributeError(name)
        return classes.setdefault(name, type(name, (_Recorded,), {}))

    module.__getattr__ = attribute
    return module


LAUNCH_MODULES = ('launch', 'launch.actions', 'launch.conditions', 'launch.launch_description',
                  'launch.launch_description_sources', 'launch.substitutions', 'launch_ros',
                  'launch_ros.actions', 'launch_ros.parameter_descriptions')


def _describe(launch_file: str, monkeypatch, share: Path) -> list:
    """The entities of generate_launch_description() of the installed ``launch_file``, built
    from stand-ins of every launch and launch_ros module."""
    for name in LAUNCH_MODULES:
        monkeypatch.setitem(sys.modules, name, _standin(name))
    path = share / 'launch' / launch_file
    namespace: dict = {'__name__': 'launch_file', '__file__': str(path)}
    exec(compile(path.read_text(), str(path), 'exec'), namespace)
    description = namespace['generate_launch_description']()
    assert description.kind == 'LaunchDescription'
    (entities,) = description.args
    return list(entities)


def _of(entities: list, kind: str) -> list[_Recorded]:
    return [e for e in entities if isinstance(e, _Recorded) and e.kind == kind]


def _config(value) -> str | None:
    """The name of a LaunchConfiguration stand-in, else None."""
    if isinstance(value, _Recorded) and value.kind == 'LaunchConfiguration':
        return value.args[0]
    return None


def _typed(value, expected_type: type) -> str | None:
    """The launch argument behind ParameterValue(LaunchConfiguration(name), value_type=...)."""
    assert isinstance(value, _Recorded) and value.kind == 'ParameterValue', value
    assert value.kwargs.get('value_type') is expected_type, value
    return _config(value.args[0])


def _arguments(entities: list) -> dict[str, dict]:
    return {a.args[0]: a.kwargs for a in _of(entities, 'DeclareLaunchArgument')}


def _nodes(entities: list) -> dict[str, dict]:
    nodes = [n.kwargs for n in _of(entities, 'Node')]
    names = [n['name'] for n in nodes]
    assert len(names) == len(set(names)), f'a node is started twice: {names}'
    return dict(zip(names, nodes, strict=True))


RIG_ARGUMENTS = {'params_file', 'namespace', 'use_sim_time', 'mocap_pose_topic', 'autostart',
                 'on_controller_exit', 'robot_state_publisher', 'rviz'}
BOOL_ARGUMENTS = {'use_sim_time': 'false', 'autostart': 'true',
                  'robot_state_publisher': 'true', 'rviz': 'false'}


def _context(**configurations):
    """A stand-in of launch's LaunchContext for the launch files' callbacks."""
    return types.SimpleNamespace(is_shutdown=False, launch_configurations=configurations)


def test_every_node_has_a_console_script_with_its_main():
    scripts = _console_scripts()
    assert scripts['aerial-manip-sim'] == 'aerial_manip_ros.twin.cli:main'
    assert scripts['aerial-manip-bringup'] == 'aerial_manip_ros.nodes.bringup:main'
    assert scripts['aerial-manip-urdf'] == 'aerial_manip_ros.nodes.urdf_tool:main'
    for node in NODE_CONFIG_CLASSES:  # through the entry (its early stop handler), to main
        assert scripts[node] == f'aerial_manip_ros.entry:{node}'
        assert entry.SCRIPTS[node] == f'aerial_manip_ros.nodes.{node}_node'
        assert callable(importlib.import_module(entry.SCRIPTS[node]).main)
    for target in scripts.values():
        module, _, function = target.partition(':')
        assert callable(getattr(importlib.import_module(module), function)), target


def test_setup_py_installs_the_rviz_config():
    tree = ast.parse((ROOT / 'setup.py').read_text(), filename='setup.py')
    installs = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Tuple) and len(node.elts) == 2 and isinstance(
                node.elts[1], ast.Call):
            installs[ast.unparse(node.elts[0])] = ast.unparse(node.elts[1])
    assert installs["'share/' + package_name + '/config/rviz'"] == \
        "sorted(glob('config/rviz/*.rviz'))"
    assert (CONFIG / 'rviz' / 'aerial_manip.rviz').is_file()


def test_rig_launch_declares_its_arguments_and_starts_each_node_from_its_console_script(
        install, monkeypatch):
    share = install() / 'share' / PACKAGE
    entities = _describe('rig.launch.py', monkeypatch, share)
    arguments = _arguments(entities)
    assert set(arguments) == RIG_ARGUMENTS
    assert arguments['params_file']['default_value'] == str(share / 'config' / 'rig.yaml')
    assert arguments['namespace']['default_value'] == ''
    assert arguments['mocap_pose_topic']['default_value'].startswith('/vrpn_mocap/')
    assert arguments['on_controller_exit']['default_value'] == 'shutdown'
    assert arguments['on_controller_exit']['choices'] == ['shutdown', 'respawn']
    for name, default in BOOL_ARGUMENTS.items():
        assert arguments[name]['default_value'] == default, name
    assert all(a['description'] for a in arguments.values())
    nodes = _nodes(entities)
    assert set(nodes) == RIG_NODES
    scripts = _console_scripts()
    for name, node in nodes.items():
        assert (node['package'], node['executable']) == (PACKAGE, name)
        assert name in scripts
        assert _config(node['namespace']) == 'namespace', name
        params_file, overrides = node['parameters']
        assert _config(params_file) == 'params_file', name
        assert _typed(overrides.pop('use_sim_time'), bool) == 'use_sim_time', name
        if name in ('arm_controller', 'uav_controller'):
            assert _typed(overrides.pop('autostart'), bool) == 'autostart', name
        assert overrides == {}, name
    remapped = {name: node.get('remappings') for name, node in nodes.items()
                if node.get('remappings')}
    (remap,) = remapped['mocap']
    assert remap[0] == 'mocap/pose' and _config(remap[1]) == 'mocap_pose_topic'
    assert set(remapped) == {'mocap'}


def test_rig_launch_shuts_down_loudly_or_respawns_when_a_controller_exits(install,
                                                                          monkeypatch):
    entities = _describe('rig.launch.py', monkeypatch, install() / 'share' / PACKAGE)
    nodes = _nodes(entities)
    for name in ('arm_controller', 'uav_controller'):
        node = nodes[name]
        respawn = node['respawn']
        assert respawn.kind == 'EqualsSubstitution', name
        assert _config(respawn.args[0]) == 'on_controller_exit' and respawn.args[1] == 'respawn'
        assert node['respawn_delay'] > 0
        on_exit = node['on_exit']
        event = types.SimpleNamespace(returncode=3)
        actions = on_exit(event, _context(on_controller_exit='shutdown'))
        (shutdown,) = _of(actions, 'Shutdown')
        (log,) = _of(actions, 'LogInfo')
        reason = shutdown.kwargs['reason']
        assert name in reason and 'code 3' in reason, reason
        assert reason in log.kwargs['msg']
        (log,) = on_exit(event, _context(on_controller_exit='respawn'))
        assert log.kind == 'LogInfo' and name in log.kwargs['msg'] and 'respawn' in \
            log.kwargs['msg']
        stopping = _context(on_controller_exit='shutdown')
        stopping.is_shutdown = True  # Ctrl-C: every node exits, no second reason
        assert not on_exit(event, stopping)
        # a clean stop (exit 0: the node was asked to, e.g. a terminal's Ctrl-C that reached it
        # before the launch): the launch stops too, without the alarm
        actions = on_exit(types.SimpleNamespace(returncode=0),
                          _context(on_controller_exit='shutdown'))
        (shutdown,) = _of(actions, 'Shutdown')
        assert not _of(actions, 'LogInfo') and name in shutdown.kwargs['reason']
    for name in RIG_NODES - {'arm_controller', 'uav_controller'}:
        assert 'on_exit' not in nodes[name] and 'respawn' not in nodes[name], name


def _opaque(entities: list, condition: str) -> _Recorded:
    (action,) = [a for a in _of(entities, 'OpaqueFunction')
                 if _config(a.kwargs['condition'].args[0]) == condition]
    assert action.kwargs['condition'].kind == 'IfCondition'
    return action


def test_rig_launch_logs_one_line_without_robot_state_publisher_or_rviz2(install, monkeypatch):
    entities = _describe('rig.launch.py', monkeypatch, install() / 'share' / PACKAGE)
    for condition, package in (('robot_state_publisher', 'robot_state_publisher'),
                               ('rviz', 'rviz2')):
        action = _opaque(entities, condition)
        context = _context(params_file=str(CONFIG / 'rig.yaml'), namespace='')
        (log,) = action.kwargs['function'](context, *action.kwargs['args'])
        assert log.kind == 'LogInfo' and f'{package} not installed' in log.kwargs['msg']


@pytest.mark.ros
@pytest.mark.parametrize('param_file', ['rig.yaml', 'twin.yaml'])
def test_rig_launch_starts_robot_state_publisher_with_the_urdf_of_the_params_file(
        install, monkeypatch, param_file):
    from aerial_manip_ros.nodes.urdf_tool import urdf_from_params

    share = install('robot_state_publisher') / 'share' / PACKAGE
    entities = _describe('rig.launch.py', monkeypatch, share)
    action = _opaque(entities, 'robot_state_publisher')
    context = _context(params_file=str(share / 'config' / param_file), namespace='')
    (node,) = action.kwargs['function'](context, *action.kwargs['args'])
    assert node.kind == 'Node'
    kwargs = node.kwargs
    assert (kwargs['package'], kwargs['executable']) == ('robot_state_publisher',) * 2
    assert _config(kwargs['namespace']) == 'namespace'
    (params,) = kwargs['parameters']
    description = params['robot_description']
    assert description.kind == 'ParameterValue' and description.kwargs['value_type'] is str
    (urdf,) = description.args
    assert urdf == urdf_from_params([CONFIG / param_file])
    assert ET.fromstring(urdf).tag == 'robot'
    assert _typed(params['use_sim_time'], bool) == 'use_sim_time'


def test_rig_launch_starts_rviz2_with_the_installed_config(install, monkeypatch):
    share = install('rviz2') / 'share' / PACKAGE
    entities = _describe('rig.launch.py', monkeypatch, share)
    action = _opaque(entities, 'rviz')
    (node,) = action.kwargs['function'](_context(namespace=''), *action.kwargs['args'])
    kwargs = node.kwargs
    assert (kwargs['package'], kwargs['executable']) == ('rviz2', 'rviz2')
    assert _config(kwargs['namespace']) == 'namespace'
    assert kwargs['arguments'] == ['-d', str(share / 'config' / 'rviz' / 'aerial_manip.rviz')]
    (params,) = kwargs['parameters']
    assert _typed(params['use_sim_time'], bool) == 'use_sim_time'


def test_twin_launch_starts_the_twin_and_includes_rig_launch_forwarding_its_arguments(
        install, monkeypatch):
    share = install() / 'share' / PACKAGE
    rig_arguments = _arguments(_describe('rig.launch.py', monkeypatch, share))
    entities = _describe('twin.launch.py', monkeypatch, share)
    arguments = _arguments(entities)
    assert set(arguments) == RIG_ARGUMENTS - {'mocap_pose_topic'}
    assert arguments['params_file']['default_value'] == str(share / 'config' / 'twin.yaml')
    for name in set(arguments) - {'params_file'}:  # the same defaults as rig.launch.py's
        assert arguments[name]['default_value'] == rig_arguments[name]['default_value'], name
        assert arguments[name].get('choices') == rig_arguments[name].get('choices'), name
    nodes = _nodes(entities)
    assert set(nodes) == {'twin'}  # every other node comes from rig.launch.py, once
    twin = nodes['twin']
    assert (twin['package'], twin['executable']) == (PACKAGE, 'twin')
    assert _config(twin['namespace']) == 'namespace'
    params_file, overrides = twin['parameters']
    assert _config(params_file) == 'params_file'
    assert _typed(overrides['use_sim_time'], bool) == 'use_sim_time'
    (include,) = _of(entities, 'IncludeLaunchDescription')
    (source,) = include.args
    assert source.kind == 'PythonLaunchDescriptionSource'
    assert source.args == (str(share / 'launch' / 'rig.launch.py'),)
    forwarded = dict(include.kwargs['launch_arguments'])
    assert set(forwarded) == RIG_ARGUMENTS
    assert forwarded.pop('mocap_pose_topic') == 'mocap/pose'  # the twin publishes it itself
    assert {name: _config(value) for name, value in forwarded.items()} == {
        name: name for name in forwarded}
    assert entities.index(twin_node := _of(entities, 'Node')[0]) < entities.index(include), (
        twin_node, 'the hardware stand-in starts first')


def test_twin_launch_names_the_twins_mavlink_port():
    text = (ROOT / 'launch' / 'twin.launch.py').read_text()
    assert 'UDP 6550 (loopback' in text and 'UDP 14550' not in text


# -- launch files with launch and launch_ros (a Jazzy environment) -----------------------------

_STUB = """#!/bin/sh
# a stand-in of a node: records its command line and parameters, runs until stopped or
# exits with $STUB_EXIT_<executable> after 1 s
name=$(basename "$0")
echo "$name $*" >> "$STUB_DIR/commands"
previous=""
for a in "$@"; do
  # the files launch_ros writes for the launch file's parameter dictionaries
  case "$previous $a" in "--params-file "*/launch_params_*) cat "$a" >> "$STUB_DIR/$name.params";;
  esac
  previous="$a"
done
eval code=\\${STUB_EXIT_$name:-}
if [ -n "$code" ]; then sleep 1; exit "$code"; fi
exec sleep 60
"""
_RUN = """import sys
import launch
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
service = launch.LaunchService()
service.include_launch_description(IncludeLaunchDescription(
    PythonLaunchDescriptionSource(sys.argv[1]),
    launch_arguments=[a.split(':=', 1) for a in sys.argv[2:]]))
sys.exit(service.run())
"""


def _stub_executables(prefix: Path) -> None:
    """The package's nodes, robot_state_publisher and rviz2 as :data:`_STUB` scripts."""
    for package, names in ((PACKAGE, sorted(RIG_NODES | {'twin'})),
                           ('robot_state_publisher', ['robot_state_publisher']),
                           ('rviz2', ['rviz2'])):
        lib = prefix / 'lib' / package
        lib.mkdir(parents=True, exist_ok=True)
        for name in names:
            (lib / name).write_text(_STUB)
            (lib / name).chmod(0o755)


def _launch(prefix: Path, launch_file: str, stub_dir: Path, *arguments: str,
            exits: dict[str, int] | None = None, stop_after_s: float | None = None,
            timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """Run the installed ``launch_file`` with launch's LaunchService in a process of its own
    (stand-in nodes); SIGINT after ``stop_after_s`` if given."""
    env = {**os.environ, 'STUB_DIR': str(stub_dir),
           'PYTHONPATH': os.pathsep.join([str(ROOT), *filter(None, [
               os.environ.get('PYTHONPATH')])])}
    env.update({f'STUB_EXIT_{name}': str(code) for name, code in (exits or {}).items()})
    proc = subprocess.Popen(
        [sys.executable, '-c', _RUN, str(prefix / 'share' / PACKAGE / 'launch' / launch_file),
         *arguments], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        if stop_after_s is not None:
            time.sleep(stop_after_s)
            proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, '')


def _started(stub_dir: Path) -> dict[str, list[str]]:
    """Executable -> its command lines, in order."""
    started: dict[str, list[str]] = {}
    for line in (stub_dir / 'commands').read_text().splitlines():
        name, _, args = line.partition(' ')
        started.setdefault(name, []).append(args)
    return started


def _params(stub_dir: Path, name: str) -> dict:
    """The parameters of the launch file's dictionaries for ``name`` (launch_ros's generated
    files; all their sections)."""
    import yaml

    merged: dict = {}
    for document in yaml.safe_load_all((stub_dir / f'{name}.params').read_text()
                                       .replace('\n/', '\n---\n/')):
        for section in (document or {}).values():
            merged.update(section['ros__parameters'])
    return merged


@NEEDS_LAUNCH
@pytest.mark.parametrize('launch_file', sorted(LAUNCH_FILES))
def test_launch_declares_every_argument_including_the_included_ones(install, launch_file):
    from launch.launch_description_sources import PythonLaunchDescriptionSource

    share = install() / 'share' / PACKAGE
    source = PythonLaunchDescriptionSource(str(share / 'launch' / launch_file))
    description = source.try_get_launch_description_without_context()
    names = [a.name for a in description.get_launch_arguments()]
    assert len(names) == len(set(names)) and set(names) == RIG_ARGUMENTS, names


@NEEDS_LAUNCH
@pytest.mark.ros
def test_twin_launch_runs_every_node_once_and_shuts_down_when_a_controller_exits(
        install, tmp_path):
    from aerial_manip_ros.nodes.urdf_tool import urdf_from_params

    prefix = install('robot_state_publisher', 'rviz2')
    _stub_executables(prefix)
    stubs = tmp_path / 'stubs'
    stubs.mkdir()
    result = _launch(prefix, 'twin.launch.py', stubs, 'rviz:=true', 'namespace:=rig7',
                     exits={'uav_controller': 3})
    out = result.stdout
    assert 'uav_controller exited with code 3: shutting down the launch' in out, out
    started = _started(stubs)
    assert set(started) == RIG_NODES | {'twin', 'robot_state_publisher', 'rviz2'}, out
    assert all(len(lines) == 1 for lines in started.values()), started
    params_file = str(prefix / 'share' / PACKAGE / 'config' / 'twin.yaml')
    for name in RIG_NODES | {'twin'}:
        (line,) = started[name]
        assert f'--params-file {params_file} ' in line and '__ns:=/rig7' in line, line
        params = _params(stubs, name)
        assert params.pop('use_sim_time') is False, name
        if name in ('arm_controller', 'uav_controller'):
            assert params.pop('autostart') is True, name
        assert params == {}, name
    assert '-r mocap/pose:=mocap/pose' in started['mocap'][0]
    assert _params(stubs, 'robot_state_publisher')['robot_description'] == urdf_from_params(
        [CONFIG / 'twin.yaml'])
    assert f"-d {prefix / 'share' / PACKAGE / 'config' / 'rviz' / 'aerial_manip.rviz'}" in \
        started['rviz2'][0]


@NEEDS_LAUNCH
def test_rig_launch_respawns_a_controller_and_logs_without_robot_state_publisher(install,
                                                                                 tmp_path):
    prefix = install()  # neither robot_state_publisher nor rviz2
    _stub_executables(prefix)
    stubs = tmp_path / 'stubs'
    stubs.mkdir()
    result = _launch(prefix, 'rig.launch.py', stubs, 'on_controller_exit:=respawn',
                     'use_sim_time:=true', 'autostart:=false', 'rviz:=true',
                     exits={'arm_controller': 4}, stop_after_s=5.0)
    out = result.stdout
    assert 'arm_controller exited with code 4: respawning' in out, out
    assert 'shutting down the launch' not in out
    assert out.count('robot_state_publisher not installed') == 1
    assert out.count('rviz2 not installed') == 1
    started = _started(stubs)
    assert len(started['arm_controller']) >= 2, out  # 1 s alive + 2 s delay, stopped at 5 s
    assert set(started) == RIG_NODES
    params = _params(stubs, 'uav_controller')
    assert (params['use_sim_time'], params['autostart']) == (True, False)
    assert '/vrpn_mocap/' in started['mocap'][0]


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
def test_rig_has_the_section_v_and_tuned_gains_and_the_rig_timeouts(rclpy_context):
    """The paper's Section V values and the rig's tuned position gains (doc/benchmarks.md's
    rig-gains sweep; Section V's k = 1, γ_Fq = 0.01 held 9-24 cm offsets on PX4): a later edit
    of rig.yaml must not drop them silently."""
    files = [CONFIG / 'rig.yaml']
    reference = _node_config('reference', files)
    assert reference.nsb.lambda_task == (0.05, 0.05, 0.1)  # λ = diag{0.05, 0.05, 0.1}
    uav = _node_config('uav_controller', files)
    assert uav.controller.k1 == (2.0, 2.0, 2.0)
    assert uav.controller.k2 == (2.0, 2.0, 2.0)
    assert uav.controller.gamma_m == 0.1
    assert uav.controller.gamma_Fq == (1.0, 1.0, 0.0)
    assert uav.controller.m_hat0_kg == 3.1
    # odometry 0.3 s old in flight lands: a 0.2 s MOCAP dropout rides through (issue 12)
    assert (uav.odometry_timeout_s, uav.arm_max_odometry_age_s, uav.reference_timeout_s) == (
        0.3, 0.05, 0.1)
    assert reference.stow.joints_rad == (0.0, 0.5, 1.0)  # the arm folded for landing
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


def test_a_local_graph_gets_a_free_port_outside_the_ephemeral_range():
    """bind(0) hands out ports of the kernel's ephemeral range, where any socket's automatic
    source port can take one before the link binds it (seen: 'in use by another process')."""
    import random
    import socket

    low = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ports = [free_udp_port(random.Random(seed)) for seed in range(20)]
        held.bind(("127.0.0.1", ports[0]))  # a port held is never handed out
        assert free_udp_port(random.Random(0)) != ports[0]
    finally:
        held.close()
    assert all(10000 <= port < low for port in ports)
    for port in ports[1:]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))
