#!/usr/bin/env bash
# Build the package with colcon in a scratch workspace, as `colcon build` does on the rig, and
# check the install tree that `ros2 run` and `ros2 launch` rely on.
# colcon comes from $VENV (default .venv; `make` creates it). No ROS install is needed: colcon-ros
# builds ament_python packages through setup.py alone.
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
pkg=aerial_manip_ros
venv=${VENV:-.venv}
[[ $venv == /* ]] || venv=$repo/$venv
colcon=$venv/bin/colcon
[[ -x $colcon ]] || { echo "colcon_check: no $colcon; run 'make' first" >&2; exit 1; }

ws=$(mktemp -d "${TMPDIR:-/tmp}/${pkg}_colcon.XXXXXX")
trap 'rm -rf "$ws"' EXIT
mkdir "$ws/src"
ln -s "$repo" "$ws/src/$pkg"
cd "$ws"

# COLCON_HOME in the scratch dir: no user defaults or mixins change the build.
COLCON_HOME=$ws/colcon_home "$colcon" build --base-paths src

# `colcon test` runs pytest only if the package declares a test dependency on it in what
# setup.py gives setuptools (extras_require test; setuptools >= 72 drops tests_require), else
# `python -m unittest`, which finds none of the tests: ask colcon as its test step does.
"$venv/bin/python" - "$repo/setup.py" <<'EOF'
import sys
from pathlib import Path

from colcon_core.task.python.test import has_test_dependency
from colcon_python_setup_py.package_identification.python_setup_py import get_setup_information

setup_py_data = get_setup_information(Path(sys.argv[1]))
assert has_test_dependency(setup_py_data, 'pytest'), (
    'colcon test would run unittest: setup.py declares no test dependency on pytest '
    f"(extras_require: {setup_py_data.get('extras_require')})")
print('ok: colcon test runs the tests with pytest (a test dependency on pytest in setup.py)')
EOF

prefix=$ws/install/$pkg
failures=0
expect_file() {
  if [[ -f $1 ]]; then echo "ok: ${1#"$ws"/}"; else echo "MISSING: ${1#"$ws"/}" >&2; failures=1; fi
}
expect_file "$prefix/share/ament_index/resource_index/packages/$pkg"
expect_file "$prefix/share/$pkg/package.xml"
# The console scripts, where `ros2 run` and launch_ros look for them (setup.cfg: install_scripts).
scripts=(aerial-manip-sim aerial-manip-bringup aerial-manip-record aerial-manip-play
         aerial-manip-report aerial-manip-evaluate aerial-manip-urdf mocap reference uav_controller
         arm_controller twin aerial-manip-faults aerial-manip-check-params)
for script in "${scripts[@]}"; do
  expect_file "$prefix/lib/$pkg/$script"
  [[ ! -f $prefix/lib/$pkg/$script || -x $prefix/lib/$pkg/$script ]] \
    || { echo "NOT EXECUTABLE: $script" >&2; failures=1; }
done
# What `ros2 launch aerial_manip_ros <file>` and the launch files read, named even if the glob
# below would miss them (a file deleted from the tree).
for f in config/twin.yaml config/rig.yaml config/scenarios/example2_oa.yaml \
    launch/twin.launch.py launch/rig.launch.py; do
  expect_file "$prefix/share/$pkg/$f"
done
# Every data file that setup.py and package_data declare must land in the install tree.
shopt -s nullglob
for f in "$repo"/config/*.yaml "$repo"/config/scenarios/*.yaml "$repo"/config/rviz/*.rviz \
    "$repo"/launch/*.py; do
  expect_file "$prefix/share/$pkg/${f#"$repo"/}"
done
site=$(echo "$prefix"/lib/python3*/site-packages)
for f in "$repo/$pkg"/twin/models/*.xml; do
  expect_file "$site/${f#"$repo"/}"
done
((failures == 0)) || exit 1

# With the workspace sourced, the ament index and Python must resolve to this install tree
# (not to the venv's editable install).
(
  set +u  # colcon's setup scripts read unset variables
  # shellcheck disable=SC1091
  source "$ws/install/setup.bash"
  "$venv/bin/python" - "$prefix" "${scripts[@]}" <<'EOF'
import importlib
import sys
from importlib.metadata import distribution
from pathlib import Path

from ament_index_python.packages import get_package_share_directory

prefix = Path(sys.argv[1])
share = Path(get_package_share_directory('aerial_manip_ros'))
assert share == prefix / 'share' / 'aerial_manip_ros', share
# every console script's target, from the installed metadata, imports from this install tree
targets = {ep.name: ep.value for ep in distribution('aerial_manip_ros').entry_points
           if ep.group == 'console_scripts'}
assert set(targets) == set(sys.argv[2:]), sorted(targets)
for name, target in sorted(targets.items()):
    module_name, _, function = target.partition(':')
    module = importlib.import_module(module_name)
    assert Path(module.__file__).is_relative_to(prefix), (name, module.__file__)
    assert callable(getattr(module, function)), target
print(f'ok: share directory and the targets of {len(targets)} console scripts resolve '
      f'into {prefix}')
EOF
  # `ros2 run aerial_manip_ros mocap --ros-args ...` runs this script: it must reach the node,
  # which refuses a parameter it does not declare (exit status 2) before touching anything.
  status=0
  out=$(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST timeout 60 "$prefix/lib/$pkg/mocap" \
    --ros-args -p filter.gate_mm:=0.2 2>&1) || status=$?
  if [[ $status == 2 && $out == *"invalid parameter"*"filter.gate_mm"* ]]; then
    echo "ok: lib/$pkg/mocap starts the node (an undeclared parameter: exit status 2)"
  else
    echo "FAILED: lib/$pkg/mocap --ros-args -p filter.gate_mm:=0.2: status $status" >&2
    echo "$out" >&2
    exit 1
  fi
)
echo "colcon_check: passed"
