#!/usr/bin/env bash
# tf2_msgs built into a workspace of its own, for a ROS 2 command line that lacks it (the one
# that ros2-cli-env.sh builds from sources beside the PyPI wheels; every apt install has it).
#
#   test/jazzy/tf2_msgs_overlay.sh ENV_SH GEOMETRY2_GIT_DIR WS
#
# GEOMETRY2_GIT_DIR: a (bare) git repository of github.com/ros2/geometry2; branch jazzy is used.
# Then: CHECK_CLI_OVERLAY=WS/install/setup.bash test/jazzy/check_cli.sh ENV_SH. About 1 minute.
set -euo pipefail
env_sh=$1 src=$2 ws=$3
set +u
# shellcheck disable=SC1090
source "$env_sh"
set -u
venv=$(dirname "$(dirname "$(command -v python3)")")
rm -rf "$ws/src"; mkdir -p "$ws/src"
git --git-dir="$src" archive jazzy tf2_msgs | tar -x -C "$ws/src"
cd "$ws"
AMENT_PREFIX_PATH=$venv:${AMENT_PREFIX_PATH:-} CMAKE_PREFIX_PATH=$venv:${CMAKE_PREFIX_PATH:-} \
  colcon build --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$(command -v python3)" \
  -DCMAKE_BUILD_TYPE=Release > "$ws/build.log" 2>&1 || { tail -20 "$ws/build.log"; exit 1; }
echo "ready: CHECK_CLI_OVERLAY=$ws/install/setup.bash"
