"""Package shape (ament_python, ros2/examples style), lint, and the core's import boundary."""

import ast
import configparser
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'aerial_manip_ros'
CORE_DIR = ROOT / PACKAGE / 'core'
# Hardware and middleware stay in the nodes; the core is plain Python and numpy.
CORE_FORBIDDEN_IMPORTS = frozenset({'rclpy', 'pymavlink', 'dynamixel_sdk'})
LINTED_PATHS = (PACKAGE, 'test', 'bench', 'launch', 'setup.py')


def _manifest() -> ET.Element:
    return ET.parse(ROOT / 'package.xml').getroot()


def _setup_py_keyword(name: str) -> object:
    """Return the literal value of keyword `name` in setup.py's setup(...) call."""
    tree = ast.parse((ROOT / 'setup.py').read_text(), filename='setup.py')
    constants = {
        target.id: node.value.value
        for node in tree.body
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant)
        for target in node.targets
        if isinstance(target, ast.Name)
    }
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            for keyword in node.keywords:
                if keyword.arg == name:
                    if isinstance(keyword.value, ast.Name):
                        return constants[keyword.value.id]
                    return ast.literal_eval(keyword.value)
    raise AssertionError(f'setup.py: setup() has no literal keyword {name!r}')


def test_manifest_is_format_3_ament_python():
    root = _manifest()
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.findtext('export/build_type') == 'ament_python'
    assert 'rclpy' in [e.text for e in root.findall('exec_depend')]
    assert 'python3-pytest' in [e.text for e in root.findall('test_depend')]


def test_manifest_and_setup_py_agree():
    root = _manifest()
    assert _setup_py_keyword('name') == root.findtext('name')
    assert _setup_py_keyword('version') == root.findtext('version')


def test_setup_cfg_installs_scripts_where_ros2_run_looks():
    config = configparser.ConfigParser()
    config.read(ROOT / 'setup.cfg')
    assert config.get('develop', 'script_dir') == f'$base/lib/{PACKAGE}'
    assert config.get('install', 'install_scripts') == f'$base/lib/{PACKAGE}'


def test_ruff_check_passes():
    paths = [p for p in LINTED_PATHS if (ROOT / p).exists()]
    result = subprocess.run(
        [sys.executable, '-m', 'ruff', 'check', '--no-cache', *paths],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def _core_sources() -> list[Path]:
    assert CORE_DIR.is_dir(), f'{CORE_DIR} is missing'
    sources = sorted(CORE_DIR.rglob('*.py'))
    assert sources, f'{CORE_DIR} has no Python sources'
    return sources


def test_core_sources_do_not_import_middleware_or_hardware():
    offences = []
    for path in _core_sources():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                modules = [node.module]
            else:
                continue
            offences += [
                f'{path.relative_to(ROOT)}:{node.lineno}: imports {module}'
                for module in modules
                if module.partition('.')[0] in CORE_FORBIDDEN_IMPORTS
            ]
    assert not offences, '\n'.join(offences)


def test_importing_core_loads_no_middleware_or_hardware():
    """Catch indirect imports too: import every core module in a clean interpreter."""
    _core_sources()
    probe = (
        'import importlib, pkgutil, sys\n'
        f'import {PACKAGE}.core as core\n'
        f"for m in pkgutil.walk_packages(core.__path__, '{PACKAGE}.core.'):\n"
        '    importlib.import_module(m.name)\n'
        f'print(sorted({set(CORE_FORBIDDEN_IMPORTS)!r} & set(sys.modules)))\n'
    )
    result = subprocess.run(
        [sys.executable, '-c', probe], cwd=ROOT, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == '[]', f'importing the core loaded {result.stdout.strip()}'


@pytest.mark.slow
def test_colcon_builds_and_installs_the_package():
    result = subprocess.run(
        ['bash', str(ROOT / '.ci' / 'colcon_check.sh')],
        cwd=ROOT,
        env={**os.environ, 'VENV': sys.prefix},
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_colcon_test_runs_pytest():
    """colcon's python test step runs pytest only for a package with a test dependency on it
    (colcon_core.task.python.test.has_test_dependency: tests_require or the extras test,
    tests, testing); setuptools >= 72 drops tests_require, and colcon falls back to unittest,
    which finds nothing ("Ran 0 tests")."""
    from colcon_core.task.python.test import has_test_dependency

    extras = _setup_py_keyword('extras_require')
    assert 'pytest' in extras['test']
    assert has_test_dependency({'extras_require': extras}, 'pytest')


def test_pytest_starts_beside_the_launch_testing_plugins_of_jazzy(tmp_path):
    """A sourced Jazzy puts launch_testing's and launch_testing_ros's pytest11 plugins on the
    path; their hooks take the py.path arguments that pytest 9 removed, and pytest refuses to
    start with them. Stand-ins with the same entry point names and the same kind of hook must
    not stop the suite (pytest.ini: -p no:launch_testing -p no:launch_ros)."""
    plugin = (
        'def pytest_pycollect_makemodule(path, parent):  # py.path argument: gone in pytest 9\n'
        '    return None\n'
    )
    for dist, name in (('launch_testing', 'launch_testing'), ('launch_testing_ros', 'launch_ros')):
        module = f'fake_{dist}_plugin'
        (tmp_path / f'{module}.py').write_text(plugin)
        info = tmp_path / f'{dist}-0.0.0.dist-info'
        info.mkdir()
        (info / 'METADATA').write_text(f'Metadata-Version: 2.1\nName: {dist}\nVersion: 0.0.0\n')
        (info / 'entry_points.txt').write_text(f'[pytest11]\n{name} = {module}\n')
    env = {**os.environ,
           'PYTHONPATH': os.pathsep.join(filter(None, [str(tmp_path),
                                                       os.environ.get('PYTHONPATH')]))}
    env.pop('PYTEST_ADDOPTS', None)  # (colcon test sets it)
    command = [sys.executable, '-m', 'pytest', '--collect-only', '-q',
               'test/test_package.py::test_manifest_is_format_3_ament_python']
    result = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    # the stand-ins do break pytest when the ini file does not disable them
    result = subprocess.run([*command, '-c', os.devnull, '--rootdir', str(ROOT)], cwd=ROOT,
                            env=env, capture_output=True, text=True)
    assert result.returncode != 0 and 'PluginValidationError' in result.stdout + result.stderr, \
        result.stdout + result.stderr


@pytest.mark.parametrize('script', ['check_cli.sh', 'tf2_msgs_overlay.sh'])
def test_the_jazzy_cli_scripts_are_valid_bash(script):
    """test/jazzy/ runs only where a ROS CLI is (make jazzy-check): here, their syntax."""
    result = subprocess.run(['bash', '-n', str(ROOT / 'test' / 'jazzy' / script)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
