"""A stop signal at any moment of a node process's life (aerial_manip_ros/entry.py,
nodes/common.py: install_stop_signals, run_node): during the imports of the console script,
rclpy.init, the node's build, its autostart, the spinning and the clean-up — exit status 0, no
traceback, the safe shutdown of what was opened; a controller stopped during its start-up says
what it was doing; the twin keeps serving the bus while the arm turns its torque off on the same
Ctrl-C."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.node import Node
from sensor_msgs.msg import JointState

from aerial_manip_ros import entry
from aerial_manip_ros.nodes.common import SENSOR_QOS, SpinThread
from aerial_manip_ros.twin.dxl_emulator import DxlBusEmulator, DxlBusEmulatorConfig
from aerial_manip_ros.twin.plant import TwinPlant
from aerial_manip_ros.twin.realtime import RealtimeTwin

REPO = Path(__file__).resolve().parents[2]
TWIN_YAML = REPO / "config" / "twin.yaml"
SERVOS = {1: (0, 2048, 1), 2: (1, 2048, 1), 3: (2, 2048, 1)}  # as config/twin.yaml wires them
CTRL_C_THEN_LAUNCH = (signal.SIGINT, signal.SIGINT, signal.SIGTERM)
"""A terminal's Ctrl-C, launch's SIGINT to each node, its SIGTERM a while later."""


def script(name: str, *ros_args: str, **popen) -> subprocess.Popen:
    """Console script ``name`` as ``ros2 run`` starts it: the interpreter runs the function
    of setup.py's console_scripts, nothing imported before it."""
    code = f"import sys; from aerial_manip_ros.entry import {entry_function(name)} as f; " \
           "sys.exit(f())"
    return subprocess.Popen([sys.executable, "-c", code, "--ros-args", *ros_args], cwd=REPO,
                            env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def entry_function(name: str) -> str:
    """The function of aerial_manip_ros.entry that console script ``name`` runs."""
    scripts = setup_py_console_scripts()
    module, _, function = scripts[name].partition(":")
    assert module == "aerial_manip_ros.entry", scripts[name]
    return function


def setup_py_console_scripts() -> dict[str, str]:
    import ast

    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            lines = ast.literal_eval(node.value)["console_scripts"]
            return {k.strip(): v.strip() for k, _, v in (s.partition("=") for s in lines)}
    raise AssertionError("setup.py: no entry_points")


def catches(pid: int, signum: int) -> bool:
    """The process has a handler of its own for ``signum`` (/proc/<pid>/status, SigCgt)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next(int(line.split()[1], 16) for line in text.splitlines()
                if line.startswith("SigCgt:"))
    return bool(mask >> (signum - 1) & 1)


def wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def signal_and_finish(proc: subprocess.Popen, sigs=CTRL_C_THEN_LAUNCH, gap_s: float = 0.05,
                      timeout_s: float = 20.0) -> str:
    """Send ``sigs``, ``gap_s`` apart; the process's stderr once it has exited (killed after
    ``timeout_s``)."""
    try:
        for sig in sigs:
            if proc.poll() is None:
                proc.send_signal(sig)
            time.sleep(gap_s)
        _, stderr = proc.communicate(timeout=timeout_s)
        return stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def assert_clean_stop(proc: subprocess.Popen, stderr: str) -> None:
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the early handler ---------------------------------------------------------------------------


def test_the_entry_module_imports_nothing_heavy():
    """Its handler must be in place before rclpy, numpy or MuJoCo start loading."""
    probe = ("import sys, aerial_manip_ros.entry; "
             "print(sorted(m for m in sys.modules if m.partition('.')[0] in "
             "{'rclpy', 'numpy', 'mujoco', 'yaml', 'aerial_manip_ros'}))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == "['aerial_manip_ros', 'aerial_manip_ros.entry']", out


def test_every_node_script_goes_through_the_entry_and_reaches_the_nodes_main():
    scripts = setup_py_console_scripts()
    for name, module in entry.SCRIPTS.items():
        assert scripts[name] == f"aerial_manip_ros.entry:{entry_function(name)}", name
        assert callable(getattr(entry, entry_function(name)))
        assert (REPO / (module.replace(".", "/") + ".py")).is_file(), module


EARLY = textwrap.dedent("""
    import os, signal, sys
    from aerial_manip_ros import entry
    entry.install_early_stop()
    os.kill(os.getpid(), signal.SIGTERM)  # while "importing"
    os.kill(os.getpid(), signal.SIGINT)   # a second one: ignored
    from aerial_manip_ros.nodes import common
    try:
        common.install_stop_signals(raise_interrupt=sys.argv[1] == "raise")
    except KeyboardInterrupt:
        print("interrupted")
    print("requested" if common.stop_requested() else "not requested")
    common.install_stop_signals(raise_interrupt=False)  # taken over: not counted twice
    print("requested" if common.stop_requested() else "not requested")
""")


@pytest.mark.parametrize("mode", ["raise", "poll"])
def test_install_stop_signals_takes_over_a_request_the_early_handler_recorded(mode):
    result = subprocess.run([sys.executable, "-c", EARLY, mode], cwd=REPO, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    expected = (["interrupted"] if mode == "raise" else []) + ["requested", "not requested"]
    assert result.stdout.split("\n")[:-1] == expected, result.stdout


def test_the_entry_runs_a_script_by_name_as_a_module():
    """``python -m aerial_manip_ros.entry mocap --ros-args …`` reaches the node (which refuses
    a parameter it does not declare: status 2); an unknown name: status 2, the usage."""
    result = subprocess.run([sys.executable, "-m", "aerial_manip_ros.entry", "mocap",
                             "--ros-args", "-p", "filter.gate_mm:=0.2"], cwd=REPO,
                            capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert result.returncode == 2, result.stderr
    assert "invalid parameter" in result.stderr and "filter.gate_mm" in result.stderr
    result = subprocess.run([sys.executable, "-m", "aerial_manip_ros.entry", "nonexistent"],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "usage" in result.stderr, result.stderr


# -- a stop at any moment of the start-up ----------------------------------------------------------


START_DELAYS_S = (0.0, 0.05, 0.2, 0.4, 0.7, 1.0, 1.5, 2.0, 3.0)
"""After the early handler is in place (t = 0): the imports (about 1.5 s here), rclpy.init, the
build, the spinning."""


@pytest.mark.parametrize("delay_s", START_DELAYS_S)
def test_mocap_stopped_at_any_moment_of_its_start_exits_0_without_a_traceback(delay_s):
    proc = script("mocap", "--params-file", str(TWIN_YAML))
    assert wait(lambda: catches(proc.pid, signal.SIGTERM), 10.0), "no early handler"
    time.sleep(delay_s)
    t0 = time.monotonic()
    stderr = signal_and_finish(proc)
    assert_clean_stop(proc, stderr)
    assert time.monotonic() - t0 < 10.0


@pytest.mark.parametrize("delay_s", (0.1, 0.8, 1.6, 2.5))
def test_reference_stopped_at_any_moment_of_its_start_exits_0_without_a_traceback(delay_s):
    proc = script("reference", "--params-file", str(TWIN_YAML))
    assert wait(lambda: catches(proc.pid, signal.SIGTERM), 10.0), "no early handler"
    time.sleep(delay_s)
    assert_clean_stop(proc, signal_and_finish(proc))


@pytest.mark.parametrize("sigs", [(signal.SIGTERM,), (signal.SIGINT,)], ids=["TERM", "INT"])
@pytest.mark.parametrize("delay_s", (0.3, 1.2, 2.0, 3.0))
def test_uav_controller_stopped_at_any_moment_of_its_start_exits_0_without_a_traceback(
        delay_s, sigs):
    """Its autostart opens the MAVLink link (a loopback port of its own here)."""
    proc = script("uav_controller", "--params-file", str(TWIN_YAML),
                  "-p", f"link.url:=udpin:127.0.0.1:{free_udp_port()}")
    assert wait(lambda: catches(proc.pid, signal.SIGTERM), 10.0), "no early handler"
    time.sleep(delay_s)
    assert_clean_stop(proc, signal_and_finish(proc, sigs))


def test_a_stop_during_the_wait_for_the_bus_port_says_what_the_start_up_was_doing(tmp_path):
    """``ros2 launch … rig.launch.py`` without the rig: the launch shuts down on the failed
    uav_controller while the arm controller still waits for its port."""
    port = tmp_path / "ttyACM0"
    proc = script("arm_controller", "--params-file", str(TWIN_YAML),
                  "-p", f"bus.port:={port}", "-p", "port_wait_s:=10.0")
    # the imports (1.5-3 s on a loaded machine), then the wait for the port (10 s): signalled
    # in the wait
    time.sleep(3.0)
    assert proc.poll() is None, proc.communicate()[1]
    t0 = time.monotonic()
    stderr = signal_and_finish(proc, (signal.SIGINT,), timeout_s=8.0)
    assert_clean_stop(proc, stderr)
    assert time.monotonic() - t0 < 4.0, "the stop waited for the port"
    lines = [line for line in stderr.splitlines() if "stopped during start-up" in line]
    assert lines == [f"[arm_controller] stopped during start-up: waiting for bus.port "
                     f"'{port}' (does not exist yet)"], stderr


def test_a_stop_before_the_start_up_says_nothing(tmp_path):
    """Stopped during its imports, the arm controller never started: no start-up line."""
    proc = script("arm_controller", "--params-file", str(TWIN_YAML),
                  "-p", f"bus.port:={tmp_path / 'ttyACM0'}", "-p", "port_wait_s:=10.0")
    assert wait(lambda: catches(proc.pid, signal.SIGTERM), 10.0), "no early handler"
    stderr = signal_and_finish(proc, (signal.SIGINT,), timeout_s=20.0)
    assert_clean_stop(proc, stderr)
    assert "stopped during start-up" not in stderr, stderr


@pytest.fixture
def bus():
    """The servos of config/twin.yaml on a pty, in this process."""
    plant = TwinPlant(timestep_s=0.002)
    plant.place(np.zeros(3), 0.0, np.array([0.0, 0.5, 1.0]), on_ground=True)
    twin = RealtimeTwin(plant, physics_hz=500.0)
    emulator = DxlBusEmulator(DxlBusEmulatorConfig(physics_loop_hz=500.0), twin, SERVOS)
    twin.start()
    emulator.start()
    yield emulator
    emulator.stop()
    twin.stop()


@pytest.mark.twin
def test_a_stop_while_the_bus_start_up_is_retried_closes_it_and_says_so(bus):
    """Servo 3 silent: the start-up fails and is tried again 1 s later; the stop in between
    names the bus; no servo's torque was ever turned on."""
    bus.drop_replies(3, None)
    proc = script("arm_controller", "--params-file", str(TWIN_YAML),
                  "-p", f"bus.port:={bus.port_path}", "-p", "startup_attempts:=5")
    assert wait(lambda: bus.status().packets_received > 0 or proc.poll() is not None, 30.0)
    time.sleep(0.5)  # the first attempt's PINGs unanswered, or the wait before the next one
    stderr = signal_and_finish(proc)
    assert_clean_stop(proc, stderr)
    (line,) = [x for x in stderr.splitlines() if "stopped during start-up" in x]
    assert line.startswith("[arm_controller] stopped during start-up: ") and \
        repr(bus.port_path) in line, line
    assert not any(w.address == 64 and w.value == 1 for w in bus.status().writes)
    assert not bus.any_torque_enabled()


@pytest.mark.twin
@pytest.mark.flaky(reruns=2)  # real time on a shared machine
def test_a_stop_at_the_torque_on_of_the_autostart_turns_the_torque_off(bus):
    """The signals as the first servo's torque goes on (the activate under way, or just
    done): exit 0, no traceback, every servo's torque off again."""
    proc = script("arm_controller", "--params-file", str(TWIN_YAML),
                  "-p", f"bus.port:={bus.port_path}")
    assert wait(lambda: bus.any_torque_enabled() or proc.poll() is not None, 30.0)
    stderr = signal_and_finish(proc, gap_s=0.01)
    assert_clean_stop(proc, stderr)
    assert not bus.any_torque_enabled(), "a servo kept its torque on after the stop"


# -- the twin keeps serving while the arm stops --------------------------------------------------


@pytest.mark.ros
@pytest.mark.twin
@pytest.mark.flaky(reruns=2)  # real time on a shared machine
def test_twin_and_arm_at_the_same_ctrl_c_the_torque_off_reaches_the_twin(ros, tmp_path):
    """``ros2 launch aerial_manip_ros twin.launch.py``, Ctrl-C: SIGINT to the twin and the arm
    controller at the same instant. The twin serves the bus through its stop grace: the arm's
    torque-off writes are answered (no I/O error, no failed write), the twin closes the bus
    with every servo's torque off."""
    ros()
    link = tmp_path / "ttyDXL"
    twin = script("twin", "--params-file", str(TWIN_YAML), "-p", f"dxl_port_link:={link}",
                  "-p", f"px4.url:=udpout:127.0.0.1:{free_udp_port()}",
                  "-p", "physics_hz:=500.0", "-p", "dxl.physics_loop_hz:=500.0",
                  process_group=0)
    arm = script("arm_controller", "--params-file", str(TWIN_YAML), "-p", f"bus.port:={link}",
                 process_group=twin.pid)
    probe = Node("probe")
    states: list[JointState] = []
    probe.create_subscription(JointState, "/joint_states", states.append, SENSOR_QOS)
    spinner = SpinThread(probe)
    try:
        assert wait(lambda: len(states) >= 50 or twin.poll() is not None
                    or arm.poll() is not None, 60.0), "no joint states"
        assert twin.poll() is None, twin.communicate()[1]
        assert arm.poll() is None, arm.communicate()[1]
        os.killpg(twin.pid, signal.SIGINT)  # the terminal's Ctrl-C
        _, arm_err = arm.communicate(timeout=20)
        _, twin_err = twin.communicate(timeout=20)
    finally:
        for proc in (arm, twin):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        spinner.stop()
        probe.destroy_node()
    assert_clean_stop(arm, arm_err)
    assert_clean_stop(twin, twin_err)
    bus_trouble = [line for line in arm_err.splitlines()
                   if "[xm430_bus]" in line and ("[WARN]" in line or "[ERROR]" in line)]
    assert not bus_trouble, arm_err
    assert "SerialException" not in arm_err and "Input/output error" not in arm_err, arm_err
    assert "every servo's torque off" in twin_err, twin_err
    assert not link.exists()
