"""Where the recorder writes and the player reads: a bag stays inside its folder, and no
half-written bag is ever left at the recorder's bag_path."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Header

from aerial_manip_ros.bags.bagio import BagError, read_bag
from aerial_manip_ros.bags.player import PlayerNode, check_bag_files
from aerial_manip_ros.bags.recorder import RecorderNode, bag_location
from aerial_manip_ros.core.errors import ConfigError
from aerial_manip_ros.faults.params import ParameterClient, start_node
from aerial_manip_ros.faults.security import write_bag
from aerial_manip_ros.nodes.common import NodeStartupError

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def tree(tmp_path):
    """tmp/bags (the folder) with a link ``bags/out`` to tmp/outside and ``bags/in`` to
    bags/sub; tmp/outside holds a bag."""
    folder, outside = tmp_path / "bags", tmp_path / "outside"
    (folder / "sub").mkdir(parents=True)
    outside.mkdir()
    (folder / "out").symlink_to(outside, target_is_directory=True)
    (folder / "in").symlink_to(folder / "sub", target_is_directory=True)
    return folder, outside


@pytest.mark.parametrize(("name", "inside"), [
    ("flight1", "flight1"),
    ("2024-05/flight1", "2024-05/flight1"),
    ("a/../flight1", "flight1"),  # a '..' that stays inside
    ("in/flight1", "sub/flight1"),  # a link that stays inside
])
def test_a_name_inside_the_folder_is_the_bag(tree, name, inside):
    folder, _ = tree
    assert bag_location(str(folder), name) == folder.resolve() / inside


@pytest.mark.parametrize(("name", "words"), [
    ("../outside/flight1", "outside bag_folder"),
    ("a/../../flight1", "outside bag_folder"),
    ("out/flight1", "outside bag_folder"),
    ("/tmp/flight1", "not an absolute path"),
    (".", "itself"),
    ("sub/..", "itself"),
])
def test_a_name_that_leaves_the_folder_is_refused_naming_bag_path(tree, name, words):
    folder, _ = tree
    with pytest.raises(ConfigError) as info:
        bag_location(str(folder), name)
    assert info.value.key == "bag_path" and words in info.value.reason, info.value


def test_a_folder_that_is_itself_a_link_is_where_it_points(tree, tmp_path):
    folder, outside = tree
    linked = tmp_path / "linked_folder"
    linked.symlink_to(outside, target_is_directory=True)
    assert bag_location(str(linked), "flight1") == outside.resolve() / "flight1"


def test_without_a_folder_absolute_paths_are_as_given_and_names_stay_in_the_working_dir(
        tree, monkeypatch):
    folder, outside = tree
    monkeypatch.chdir(folder)
    assert bag_location("", str(outside / "x")) == outside / "x"  # the operator's own choice
    assert bag_location("", "sub/x") == folder.resolve() / "sub" / "x"
    for name in ("../x", "out/x"):
        with pytest.raises(ConfigError) as info:
            bag_location("", name)
        assert info.value.key == "bag_path" and "the working directory" in info.value.reason


# -- the nodes -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["../outside/new", "out/new", "/tmp/new"])
def test_the_recorder_refuses_to_start_and_makes_nothing_outside(tree, name):
    folder, outside = tree
    code, stderr = start_node("recorder", [], ["-p", f"bag_folder:={folder}",
                                               "-p", f"bag_path:={name}"])
    assert code == 2, stderr
    assert stderr.strip().startswith("[recorder] invalid parameter: bag_path: "), stderr
    assert list(outside.iterdir()) == []
    assert sorted(p.name for p in folder.iterdir()) == ["in", "out", "sub"]


def test_the_player_refuses_a_bag_out_of_its_folder(tree, ros):
    folder, outside = tree
    write_bag(outside / "bag")
    for name in ("../outside/bag", "out/bag", str(outside / "bag")):
        with pytest.raises(ConfigError) as info:
            PlayerNode(parameter_overrides=[Parameter("bag_folder", value=str(folder)),
                                            Parameter("bag_path", value=name)])
        assert info.value.key == "bag_path"
    player = PlayerNode(parameter_overrides=[Parameter("bag_path", value=str(outside / "bag")),
                                             Parameter("start_delay_s", value=30.0)])
    player.close()  # without a folder, an absolute path is the operator's choice
    player.destroy_node()


def test_the_player_reads_no_storage_file_linked_out_of_the_bag(tmp_path, ros):
    outside = tmp_path / "outside"
    write_bag(outside)
    bag = tmp_path / "bag"
    write_bag(bag)
    (mcap,) = bag.glob("*.mcap")
    mcap.unlink()
    mcap.symlink_to(next(outside.glob("*.mcap")))
    with pytest.raises(BagError, match="outside the bag's directory"):
        check_bag_files(bag)
    with pytest.raises(NodeStartupError, match="outside the bag's directory"):
        PlayerNode(parameter_overrides=[Parameter("bag_path", value=str(bag))])


def test_a_storage_file_linked_inside_the_bag_is_read(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag)
    (mcap,) = bag.glob("*.mcap")
    kept = bag / "data.mcap"
    mcap.rename(kept)
    mcap.symlink_to(kept.name)
    check_bag_files(bag)
    assert [m.msg.frame_id for m in read_bag(bag)] == [str(i) for i in range(5)]


@pytest.mark.parametrize(("service", "name", "value"), [
    ("set_parameters", "bag_path", "../elsewhere"),
    ("set_parameters_atomically", "bag_folder", "/"),
])
def test_the_bag_parameters_cannot_change_while_recording(tree, ros, service, name, value):
    folder, _ = tree
    recorder = RecorderNode(parameter_overrides=[
        Parameter("bag_folder", value=str(folder)), Parameter("bag_path", value="rec"),
        Parameter("topics", value=["test/none"])])
    client = ParameterClient(recorder.get_fully_qualified_name())
    try:
        (result, *_) = client.call(recorder, service, [Parameter(name, value=value)])
        assert not result.successful and result.reason.startswith(f"{name}: read-only")
        assert recorder.bag_path == folder.resolve() / "rec"
        assert recorder.get_parameter(name).value == {"bag_path": "rec",
                                                      "bag_folder": str(folder)}[name]
    finally:
        client.destroy()
        recorder.close()
        recorder.destroy_node()


def test_a_folder_and_no_name_record_to_a_dated_bag_in_the_folder(tmp_path, ros):
    folder = tmp_path / "not" / "yet"
    with closing(RecorderNode(parameter_overrides=[
            Parameter("bag_folder", value=str(folder)),
            Parameter("topics", value=["test/none"])])) as recorder:
        assert recorder.bag_path.parent == folder.resolve()
        assert recorder.bag_path.name[:8].isdigit()  # YYYYmmdd-HHMMSS
    assert (recorder.bag_path / "metadata.yaml").is_file()
    recorder.destroy_node()


def test_an_existing_path_or_link_is_never_written(tmp_path, ros):
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(NodeStartupError, match="already exists"):
        RecorderNode(parameter_overrides=[Parameter("bag_path", value=str(dangling))])
    assert not (tmp_path / "nowhere").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling"]  # no hidden directory


# -- never a half-written bag ----------------------------------------------------------------------


def test_nothing_is_at_bag_path_until_the_bag_is_finished(tmp_path, ros):
    bag = tmp_path / "bag"
    streamer = Node("streamer")
    recorder = RecorderNode(parameter_overrides=[
        Parameter("bag_path", value=str(bag)), Parameter("topics", value=["test/half"]),
        Parameter("discovery_period_s", value=0.05)])
    try:
        pub = streamer.create_publisher(Header, "/test/half", 10)
        executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        executor.add_node(streamer)
        sent, deadline = 0, time.monotonic() + 20.0
        while recorder.message_counts().get("/test/half", 0) < 10 and \
                time.monotonic() < deadline:
            if pub.get_subscription_count():  # (best effort: until 10 have arrived)
                pub.publish(Header(frame_id=str(sent)))
                sent += 1
            executor.spin_once(timeout_sec=0.01)
        executor.shutdown()
        staging = recorder._sink.staging  # noqa: SLF001
        assert recorder.message_counts()["/test/half"] >= 10
        assert not os.path.lexists(bag)
        assert staging.parent == tmp_path and staging.name.startswith(".bag.")
        assert (staging / "bag").is_dir()
        recorder.close()
        recorded = recorder.message_counts()["/test/half"]  # all written by now
    finally:
        recorder.close()
        recorder.destroy_node()
        streamer.destroy_node()
    numbers = [int(m.msg.frame_id) for m in read_bag(bag)]
    assert len(numbers) == recorded and numbers == sorted(numbers)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


KILLED_SCRIPT = """
import sys, time, rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from aerial_manip_ros.bags.recorder import RecorderNode
rclpy.init()
recorder = RecorderNode(parameter_overrides=[
    Parameter("bag_path", value=sys.argv[1]), Parameter("topics", value=["test/killed"]),
    Parameter("discovery_period_s", value=0.05)])
probe = rclpy.create_node("probe")
pub = probe.create_publisher(Header, "/test/killed", 10)
executor = SingleThreadedExecutor()
executor.add_node(recorder)
executor.add_node(probe)
deadline = time.monotonic() + 20.0
while recorder.message_counts().get("/test/killed", 0) < 5 and time.monotonic() < deadline:
    if pub.get_subscription_count():
        pub.publish(Header(frame_id="x"))
    executor.spin_once(timeout_sec=0.01)
print("recording", flush=True)
while True:
    executor.spin_once(timeout_sec=0.1)
"""


def test_a_recorder_killed_outright_leaves_no_bag_at_bag_path(tmp_path):
    bag = tmp_path / "bag"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_SCRIPT, str(bag)],
                            env=dict(os.environ), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "recording", proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    assert not os.path.lexists(bag)
    (staging,) = tmp_path.iterdir()  # what was written, for `ros2 bag reindex`
    assert staging.name.startswith(".bag.") and staging.name.endswith(".recording")
    assert list((staging / "bag").glob("*.mcap"))
    assert not (staging / "bag" / "metadata.yaml").exists()
