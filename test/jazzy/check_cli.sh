#!/usr/bin/env bash
# The package as a ROS 2 Jazzy user drives it: built by colcon in a scratch workspace
# (--symlink-install), then ros2 pkg / launch / topic / param / service / lifecycle against the
# twin, Ctrl-C, colcon test, and the rig's launch file on a machine without the rig.
#
#   test/jazzy/check_cli.sh [ENV_SH]      (or JAZZY_ENV=ENV_SH; default /tmp/jazzy/env.sh)
#   make jazzy-check [JAZZY_ENV=...]
#
# ENV_SH: the script that puts the ROS 2 command line (ros2, colcon) on the path, e.g.
# /opt/ros/jazzy/setup.bash or the env.sh of /work/shared/tools/ros2-cli-env.sh. Prints one
# PASS/FAIL/SKIP line per check and a verdict; exits 1 when any check fails. Every ROS process
# stays on loopback, on ROS_DOMAIN_ID (default 77). Takes ~8 minutes (colcon test: ~5;
# CHECK_CLI_COLCON_TEST=0 skips it; CHECK_CLI_KEEP=1 keeps the workspace and its logs;
# CHECK_CLI_OVERLAY=<setup.bash> sources a workspace on top, e.g. one with tf2_msgs).
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
pkg=aerial_manip_ros
env_sh=${1:-${JAZZY_ENV:-/tmp/jazzy/env.sh}}
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-77}

[[ -f $env_sh ]] || { echo "check_cli: no $env_sh (the ROS 2 environment to source)" >&2; exit 2; }
set +u  # ROS setup scripts read unset variables
# shellcheck disable=SC1090
source "$env_sh"
# CHECK_CLI_OVERLAY: a workspace's setup.bash sourced on top (e.g. one with tf2_msgs, which the
# ROS 2 command line built from sources lacks and every apt install has)
if [[ -n ${CHECK_CLI_OVERLAY:-} ]]; then
  # shellcheck disable=SC1090
  source "$CHECK_CLI_OVERLAY"
fi
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST  # whatever the environment script set
command -v ros2 >/dev/null && command -v colcon >/dev/null \
  || { echo "check_cli: $env_sh puts no ros2 or colcon on the path" >&2; exit 2; }

ws=$(mktemp -d "${TMPDIR:-/tmp}/${pkg}_cli.XXXXXX")
export ROS_LOG_DIR=$ws/ros_log COLCON_HOME=$ws/colcon_home
mkdir "$ws/src"
ln -s "$repo" "$ws/src/$pkg"

passed=0 failed=0 skipped=0
# pass|fail|skip NAME [WHAT...]: one line per check
pass() { local name=$1; shift; echo "PASS $name${*:+: $*}"; passed=$((passed + 1)); }
fail() { local name=$1; shift; echo "FAIL $name${*:+: $*}"; failed=$((failed + 1)); }
skip() { local name=$1; shift; echo "SKIP $name${*:+: $*}"; skipped=$((skipped + 1)); }
# the last lines of a file, indented, as evidence under a FAIL line
evidence() { tail -n "${2:-15}" "$1" 2>/dev/null | sed 's/^/    | /'; }

launch_pgids=()
cleanup() {
  local pgid
  for pgid in "${launch_pgids[@]}"; do
    if kill -0 -- "-$pgid" 2>/dev/null; then
      kill -INT -- "-$pgid" 2>/dev/null || true
      sleep 5
      kill -KILL -- "-$pgid" 2>/dev/null || true
    fi
  done
  ros2 daemon stop >/dev/null 2>&1 || true
  if [[ ${CHECK_CLI_KEEP:-0} == 1 ]]; then echo "(workspace and logs kept: $ws)"; else rm -rf "$ws"; fi
}
trap cleanup EXIT

# start_launch FILE LOG: `ros2 launch` in a session (process group) of its own; sets launch_pid
start_launch() {
  setsid ros2 launch "$pkg" "$1" >"$2" 2>&1 </dev/null &
  launch_pid=$!
  launch_pgids+=("$launch_pid")
}

# ros2_q ARGS...: a ros2 command that looks a node up (--no-daemon: its own discovery; on a
# loaded machine that can miss the node): again, up to 6 times, while it answers "Node not
# found". Its output on stdout, status 0.
ros2_q() {
  local out attempt
  for attempt in 1 2 3 4 5 6; do
    out=$(timeout 60 ros2 "$@" 2>&1) || true
    [[ $out == *"Node not found"* ]] || break
    sleep 1
  done
  echo "$out"
}

# wait_exit PID TIMEOUT_S: 0 once PID has exited (its status in exit_status), 1 on timeout
wait_exit() {
  local deadline=$((SECONDS + $2))
  while kill -0 "$1" 2>/dev/null; do
    ((SECONDS < deadline)) || return 1
    sleep 0.5
  done
  exit_status=0
  wait "$1" || exit_status=$?
}

# yaml_value FILE NODE KEY.PATH: a value of a ROS parameter file (section /**/NODE)
yaml_value() {
  python3 - "$@" <<'EOF'
import sys
import yaml
value = yaml.safe_load(open(sys.argv[1]))[f'/**/{sys.argv[2]}']['ros__parameters']
for key in sys.argv[3].split('.'):
    value = value[key]
print(value)
EOF
}

rev=$(git -C "$repo" rev-parse --short HEAD 2>/dev/null || echo "?")
[[ -z $(git -C "$repo" status --porcelain 2>/dev/null) ]] || rev+=" + uncommitted changes"
echo "== check_cli: $pkg from $repo ($rev); ROS from $env_sh; ROS_DOMAIN_ID=$ROS_DOMAIN_ID;" \
  "workspace $ws"

# -- build ---------------------------------------------------------------------------------------
if (cd "$ws" && colcon build --symlink-install --base-paths src >"$ws/build.log" 2>&1); then
  pass build "colcon build --symlink-install"
else
  fail build "colcon build --symlink-install"
  evidence "$ws/build.log" 30
  echo "VERDICT: FAIL (the package does not build; $failed failed)"
  exit 1
fi
set +u
# shellcheck disable=SC1091
source "$ws/install/setup.bash"
set -u

# -- a. executables ------------------------------------------------------------------------------
expected=$(python3 - "$repo/setup.py" <<'EOF'
import ast
import sys
tree = ast.parse(open(sys.argv[1]).read())
for node in ast.walk(tree):
    if isinstance(node, ast.keyword) and node.arg == 'entry_points':
        for script in ast.literal_eval(node.value)['console_scripts']:
            print(script.partition('=')[0].strip())
EOF
)
listed=$(ros2 pkg executables "$pkg" 2>&1 | awk -v p="$pkg" '$1 == p {print $2}' | sort) || true
if [[ $listed == "$(sort <<<"$expected")" ]]; then
  pass a.executables "ros2 pkg executables lists the $(wc -l <<<"$listed") console scripts of setup.py"
else
  fail a.executables "expected: $(sort <<<"$expected" | tr '\n' ' ')| listed: $(tr '\n' ' ' <<<"$listed")"
fi

# -- b. twin.launch.py and the rates -------------------------------------------------------------
twin_log=$ws/twin_launch.log
start_launch twin.launch.py "$twin_log"
twin_pid=$launch_pid
nodes=(/twin /mocap /arm_controller /reference /uav_controller)
deadline=$((SECONDS + 60))
up=0
while ((SECONDS < deadline)) && kill -0 "$twin_pid" 2>/dev/null; do
  node_list=$(ros2 node list --no-daemon 2>/dev/null || true)
  up=1
  for n in "${nodes[@]}"; do grep -qx -- "$n" <<<"$node_list" || up=0; done
  ((up)) && break
  sleep 2
done
if ((up)) && [[ $(ps -o pgid= -p "$twin_pid" | tr -d ' ') == "$twin_pid" ]]; then
  pass b.launch "twin.launch.py up (pid $twin_pid, its own process group): ${nodes[*]}"
else
  fail b.launch "twin.launch.py: not all of ${nodes[*]} up within 60 s"
  evidence "$twin_log" 30
fi

# the nominal rates, from the parameters the launch file gives the nodes
twin_yaml=$repo/config/twin.yaml
declare -A nominal=(
  [/odom]=$(yaml_value "$twin_yaml" twin mocap.rate_hz)            # one odom per MOCAP pose
  [/joint_states]=$(yaml_value "$twin_yaml" arm_controller rate_hz)  # one per bus cycle
  [/reference/uav]=$(yaml_value "$twin_yaml" reference rate_hz)     # one per NSB step
)
tolerance=0.15  # ros2 topic hz is a Python subscriber beside six busy processes on two cores
if ((up)); then
  sleep 5  # past the start-up transients (the twin's first stalls, the arm's bus wait)
  for topic in /odom /joint_states /reference/uav; do
    hz_out=$ws/hz_${topic//\//_}.log
    timeout -s INT 12 ros2 topic hz "$topic" --window 500 >"$hz_out" 2>&1 || true
    rate=$(awk '/average rate:/ {r = $3} END {print r}' "$hz_out")
    want=${nominal[$topic]}
    if [[ -n $rate ]] && python3 -c "import sys; r, w, t = map(float, sys.argv[1:]); \
        sys.exit(abs(r - w) > t * w)" "$rate" "$want" "$tolerance"; then
      pass "b.hz $topic" "$rate Hz (nominal $want Hz ± ${tolerance#0.}%)"
    else
      fail "b.hz $topic" "${rate:-no} Hz measured (nominal $want Hz ± ${tolerance#0.}%)"
      evidence "$hz_out" 4
    fi
  done
else
  for topic in /odom /joint_states /reference/uav; do fail "b.hz $topic" "the graph is not up"; done
fi

# -- c. parameters -------------------------------------------------------------------------------
if ((up)); then
  out=$(ros2_q param get --no-daemon /reference rate_hz)
  want=${nominal[/reference/uav]}
  if [[ $out == *"Double value is: ${want}"* ]]; then
    pass c.param_get "ros2 param get --no-daemon /reference rate_hz: $out"
  else
    fail c.param_get "ros2 param get --no-daemon /reference rate_hz: $out (expected $want)"
  fi
  out=$(ros2_q param set --no-daemon /reference state_timeout_s 0.25)
  back=$(ros2_q param get --no-daemon /reference state_timeout_s)
  if [[ $out == *"Set parameter successful"* && $back == *"Double value is: 0.25"* ]]; then
    pass c.param_set "ros2 param set --no-daemon /reference state_timeout_s 0.25: $out; now: $back"
  else
    fail c.param_set "ros2 param set --no-daemon /reference state_timeout_s 0.25: $out; now: $back"
  fi
  # a refused set: ros2 param set exits 0 then, the output says why
  out=$(ros2_q param set --no-daemon /reference state_timeout_s -1.0)
  back=$(ros2_q param get --no-daemon /reference state_timeout_s)
  if [[ $out == *"Setting parameter failed: "?* && $out == *state_timeout_s* \
        && $back == *"Double value is: 0.25"* ]]; then
    pass c.param_refused "ros2 param set --no-daemon /reference state_timeout_s -1.0: $out; kept: $back"
  else
    fail c.param_refused "ros2 param set --no-daemon /reference state_timeout_s -1.0: $out; now: $back"
  fi
  out=$(ros2_q param set --no-daemon /reference rate_hz 200.0)
  if [[ $out == *"Setting parameter failed: "?* ]]; then
    pass c.param_read_only "ros2 param set --no-daemon /reference rate_hz 200.0: $out"
  else
    fail c.param_read_only "ros2 param set --no-daemon /reference rate_hz 200.0: $out"
  fi
else
  fail c.params "the graph is not up"
fi

# -- i. TF: world → base_link from the mocap node -------------------------------------------------
if ((up)); then
  if python3 -c "import tf2_msgs.msg" 2>/dev/null; then
    out=$(timeout -s INT 20 ros2 topic echo --once /tf tf2_msgs/msg/TFMessage 2>&1 || true)
    if grep -q "frame_id: world" <<<"$out" && grep -q "child_frame_id: base_link" <<<"$out"; then
      pass i.tf "/tf carries world -> base_link"
    else
      fail i.tf "no world -> base_link on /tf: $(head -c 300 <<<"$out")"
    fi
  else
    skip i.tf "tf2_msgs is not installed in this environment (CHECK_CLI_OVERLAY: a workspace with it)"
  fi
fi

# -- d. the flight through the services ----------------------------------------------------------
# call NAME: ros2 service call of a std_srvs/Trigger service; output in call_out, 0 on success
call() {
  call_out=$(timeout 30 ros2 service call "$1" std_srvs/srv/Trigger 2>&1) || true
  [[ $call_out == *"success=True"* ]]
}
if ((up)); then
  services=$(ros2 service list --no-daemon 2>/dev/null || true)
  if grep -qx /uav_controller/arm <<<"$services"; then svc=/uav_controller
  elif grep -qx /arm <<<"$services"; then svc=""  # the names before the lifecycle nodes
  else svc=/uav_controller
  fi
  if timeout 20 ros2 topic echo --once /odom nav_msgs/msg/Odometry >/dev/null 2>&1; then
    armed=0
    for attempt in 1 2 3 4 5; do
      if call "$svc/arm"; then armed=1; break; fi
      sleep 2
    done
    if ((armed)); then
      pass d.arm "$svc/arm (attempt $attempt): $(tail -1 <<<"$call_out")"
      if call "$svc/start_mission"; then
        pass d.start_mission "$svc/start_mission: $(tail -1 <<<"$call_out")"
        sleep 5
        # a ground station must not stop streaming setpoints in flight
        out=$(ros2_q lifecycle set --no-daemon /uav_controller deactivate)
        state=$(ros2_q lifecycle get --no-daemon /uav_controller)
        if [[ $out == *"Transitioning failed"* && $state == active* ]]; then
          pass e.deactivate_refused_in_flight "/uav_controller: $out; still $state"
        else
          fail e.deactivate_refused_in_flight "/uav_controller: $out; now $state"
        fi
        sleep 5
        if kill -0 "$twin_pid" 2>/dev/null && call "$svc/land"; then
          pass d.land "after 10 s of flight: $svc/land: $(tail -1 <<<"$call_out")"
        else
          fail d.land "$svc/land: $(tail -3 <<<"$call_out" | tr '\n' ' ')"
          evidence "$twin_log" 20
        fi
      else
        fail d.start_mission "$svc/start_mission: $(tail -3 <<<"$call_out" | tr '\n' ' ')"
      fi
    else
      fail d.arm "$svc/arm refused 5 times: $(tail -3 <<<"$call_out" | tr '\n' ' ')"
    fi
  else
    fail d.flight "no /odom message within 20 s"
  fi
  sleep 3  # the landing under way
else
  fail d.flight "the graph is not up"
fi

# -- e. lifecycle --------------------------------------------------------------------------------
if ((up)); then
  for attempt in 1 2 3; do  # (its own discovery: it can miss a node on a loaded machine)
    lifecycle_nodes=$(timeout 60 ros2 lifecycle nodes --no-daemon 2>/dev/null || true)
    grep -qx /arm_controller <<<"$lifecycle_nodes" && break
    sleep 1
  done
  if ! grep -qx /arm_controller <<<"$lifecycle_nodes"; then
    skip e.lifecycle "/arm_controller is not a lifecycle node in this tree (ros2 lifecycle nodes:" \
      "$(tr '\n' ' ' <<<"${lifecycle_nodes:-none}"))"
  else
    for n in /arm_controller /uav_controller; do
      state=$(ros2_q lifecycle get --no-daemon "$n")
      if [[ $state == active* ]]; then pass "e.lifecycle_get $n" "$state"
      else fail "e.lifecycle_get $n" "$state"; fi
    done
    # once landed and disarmed (AUTO.LAND takes a while): the UAV controller stops and starts
    # streaming again
    for attempt in $(seq 1 15); do
      out=$(ros2_q lifecycle set --no-daemon /uav_controller deactivate)
      [[ $out == *"Transitioning successful"* ]] && break
      sleep 2
    done
    state=$(ros2_q lifecycle get --no-daemon /uav_controller)
    if [[ $out == *"Transitioning successful"* && $state == inactive* ]]; then
      pass "e.lifecycle_set deactivate" "/uav_controller (landed, attempt $attempt): $out; now $state"
      out=$(ros2_q lifecycle set --no-daemon /uav_controller activate)
      state=$(ros2_q lifecycle get --no-daemon /uav_controller)
      if [[ $out == *"Transitioning successful"* && $state == active* ]]; then
        pass "e.lifecycle_set activate" "/uav_controller: $out; now $state"
      else
        fail "e.lifecycle_set activate" "/uav_controller: $out; now $state"
      fi
    else
      fail "e.lifecycle_set deactivate" "/uav_controller: $out; now $state"
    fi
    # the arm: torque off, bus closed, bus opened and checked again. Not activate: with the
    # torque off the arm hangs limp, outside the bus's safety limits, and torque-on is then
    # refused by design (activate re-reads the joints within their limits)
    for step in deactivate:inactive cleanup:unconfigured configure:inactive; do
      transition=${step%%:*} want=${step##*:}
      out=$(ros2_q lifecycle set --no-daemon /arm_controller "$transition")
      state=$(ros2_q lifecycle get --no-daemon /arm_controller)
      if [[ $out == *"Transitioning successful"* && $state == "$want"* ]]; then
        pass "e.lifecycle_set $transition" "/arm_controller: $out; now $state"
      else
        fail "e.lifecycle_set $transition" "/arm_controller: $out; now $state"
        grep -E "^\[arm_controller-[0-9]+\] .*(refused|failed)" "$twin_log" | tail -3 \
          | cut -c1-300 | sed 's/^/    | /' || true
      fi
    done
  fi
else
  fail e.lifecycle "the graph is not up"
fi

# -- f. Ctrl-C -----------------------------------------------------------------------------------
# a terminal's Ctrl-C: SIGINT to the foreground process group, ros2 launch and its nodes alike
mapfile -t node_pids < <(pgrep -g "$twin_pid" | grep -vx "$twin_pid" || true)
kill -INT -- "-$twin_pid" 2>/dev/null || true
t0=$SECONDS
if wait_exit "$twin_pid" 15; then
  pass f.launch_exit "ros2 launch exited $((SECONDS - t0)) s after SIGINT, status $exit_status"
else
  fail f.launch_exit "ros2 launch still running 15 s after SIGINT"
fi
started=$(grep -c "process started with pid" "$twin_log" || true)
clean=$(grep -c "process has finished cleanly" "$twin_log" || true)
if ((started > 0 && clean == started)); then
  pass f.nodes_exit_0 "$clean of $started node processes finished cleanly (exit 0)"
else
  fail f.nodes_exit_0 "$clean of $started node processes finished cleanly"
  grep -E "process has (died|finished)|exit code" "$twin_log" | sed 's/^/    | /' || true
fi
bad=$(grep -n -E "Traceback|KeyboardInterrupt|process has died" "$twin_log" || true)
if [[ -z $bad ]]; then
  pass f.no_traceback "no Traceback, KeyboardInterrupt or 'process has died' in the launch output"
else
  fail f.no_traceback "$(grep -c Traceback <<<"$bad" || true) tracebacks," \
    "$(grep -c KeyboardInterrupt <<<"$bad" || true) KeyboardInterrupt," \
    "$(grep -c "process has died" <<<"$bad" || true) 'process has died' in the launch output"
  echo "    the exceptions, by process (count, line):"
  grep -E "^\[[^]]+\] [A-Za-z_][A-Za-z0-9_.]*(Error|Exception|KeyboardInterrupt)\b|process has died" \
    "$twin_log" | cut -c1-200 | sort | uniq -c | sort -rn | head -12 | sed 's/^/    | /' || true
  echo "    the first traceback:"
  awk '/Traceback/ && !n {n = 1} n && n++ <= 40' "$twin_log" | cut -c1-200 | sed 's/^/    | /'
fi
sleep 1
left=$(pgrep -g "$twin_pid" || true)
if [[ -z $left ]]; then
  pass f.no_process_left "none of the group's ${#node_pids[@]} processes left"
else
  fail f.no_process_left "still running: $(ps -o pid=,args= -p "$(tr '\n' ',' <<<"$left" \
    | sed 's/,$//')" | tr '\n' ';')"
fi
echo "    (launch output: $(wc -l <"$twin_log") lines; its last ones:)"
evidence "$twin_log" 12

# -- h. rig.launch.py without the rig ------------------------------------------------------------
if [[ -e /dev/ttyACM0 || -e /dev/ttyUSB0 ]]; then
  skip h.rig "this machine has /dev/ttyACM0 or /dev/ttyUSB0: the rig may be attached"
else
  rig_log=$ws/rig_launch.log
  start_launch rig.launch.py "$rig_log"
  rig_pid=$launch_pid
  if wait_exit "$rig_pid" 45; then
    pass h.rig_shuts_down "ros2 launch rig.launch.py ended by itself, status $exit_status"
  else
    fail h.rig_shuts_down "ros2 launch rig.launch.py still running 45 s after its start"
    kill -INT -- "-$rig_pid" 2>/dev/null || true
    wait_exit "$rig_pid" 15 || kill -KILL -- "-$rig_pid" 2>/dev/null || true
  fi
  # one clear line per controller: why it cannot start, or — stopped by the launch's shutdown
  # while still waiting for its device — what it was waiting for
  for n in arm_controller uav_controller; do
    lines=$(grep -E "^\[$n(-[0-9]+)?\] .*(cannot start|stopped during start-up)" "$rig_log" \
      || true)
    count=$(grep -c . <<<"$lines" || true)
    if ((count == 1)); then
      pass "h.cannot_start $n" "$(sed 's/^ *//' <<<"$lines")"
    else
      fail "h.cannot_start $n" "$count 'cannot start' / 'stopped during start-up' lines (expected one)"
      grep -E "\[$n(-[0-9]+)?\]" "$rig_log" | head -8 | sed 's/^/    | /' || true
    fi
  done
  if grep -q -E "Traceback" "$rig_log"; then
    fail h.no_traceback "Traceback in the rig launch output"
    grep -n -B2 -A12 Traceback "$rig_log" | head -40 | sed 's/^/    | /' || true
  else
    pass h.no_traceback "no Traceback in the rig launch output"
  fi
  echo "    (rig launch output: $(wc -l <"$rig_log") lines; its last ones:)"
  evidence "$rig_log" 14
fi

# -- g. colcon test ------------------------------------------------------------------------------
# the fast layer only (-m "not slow"): the slow one flies the twin for minutes
test_log=$ws/colcon_test.log
test_status=0
if [[ ${CHECK_CLI_COLCON_TEST:-1} == 0 ]]; then
  skip g.colcon_test "CHECK_CLI_COLCON_TEST=0"
else
(cd "$ws" && colcon test --packages-select "$pkg" --pytest-args -m "not slow" \
  >"$test_log" 2>&1) || test_status=$?
result=$(cd "$ws" && colcon test-result --verbose 2>&1) || true
summary=$(grep -E "^Summary: [0-9]+ tests" <<<"$result" || true)
if [[ $summary =~ ^Summary:\ ([0-9]+)\ tests,\ ([0-9]+)\ errors,\ ([0-9]+)\ failures ]] \
    && ((BASH_REMATCH[1] > 0 && BASH_REMATCH[2] == 0 && BASH_REMATCH[3] == 0)) \
    && ((test_status == 0)) && [[ -f $ws/build/$pkg/pytest.xml ]] \
    && ! grep -q pytest.missing_result "$ws/build/$pkg/pytest.xml"; then
  pass g.colcon_test "colcon test --pytest-args -m 'not slow' (pytest, build/$pkg/pytest.xml):" \
    "$summary"
else
  fail g.colcon_test "colcon test exit $test_status; colcon test-result: ${summary:-no summary}"
  evidence "$test_log" 25
  grep -v "^Summary" <<<"$result" | head -40 | sed 's/^/    | /' || true
fi
fi

# -- verdict -------------------------------------------------------------------------------------
if ((failed == 0)); then
  echo "VERDICT: PASS ($passed passed, $skipped skipped)"
else
  echo "VERDICT: FAIL ($failed failed, $passed passed, $skipped skipped)"
  exit 1
fi
