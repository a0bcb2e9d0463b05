"""The recorder and the player nodes: bags of the graph's topics, and their replay.

The recorder runs in-process (spun with a probe node that publishes the graph's message types)
and as a process stopped with SIGINT / SIGTERM while it writes; its bags are read back with
``bagio``, with the ``mcap`` package (an independent MCAP reader) and through
``metadata.yaml`` (what ``ros2 bag info`` reads). The player runs in-process against a bag
written with ``BagWriter`` and as a process (exit status when done and on a bad bag). The
real-time tests share a loaded machine: they are retried, never loosened.
"""

from __future__ import annotations

import array
import contextlib
import dataclasses
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from aerial_manip_ros.bags.bagio import BagWriter, bag_topics, read_bag
from aerial_manip_ros.bags.player import PlayerNode
from aerial_manip_ros.bags.recorder import GRAPH_TOPICS, RecorderNode
from aerial_manip_ros.nodes.common import LATCHED_QOS, SENSOR_QOS, NodeStartupError, s_to_stamp

pytestmark = [pytest.mark.ros]

REPO = Path(__file__).resolve().parents[2]
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
T0_S = 1_700_000_000.0  # stamps of the published messages


# -- helpers ---------------------------------------------------------------------------------------


@pytest.fixture
def ros():
    """An rclpy context for the test (its own domain: test/conftest.py)."""
    rclpy.init()
    yield
    rclpy.try_shutdown()


def spin(nodes, predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Spin ``nodes`` until ``predicate()`` holds; False on timeout."""
    executor = SingleThreadedExecutor()
    for node in nodes:
        executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.005)
        return predicate()
    finally:
        for node in nodes:
            executor.remove_node(node)


@contextlib.contextmanager
def closing(node: Node) -> Iterator[Node]:
    try:
        yield node
    finally:
        close = getattr(node, "close", None)
        if close is not None:
            close()
        node.destroy_node()


def params(**values) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


def plain(x):
    """An rclpy message or a rosbags message object as nested dicts/lists of Python values."""
    if hasattr(x, "get_fields_and_field_types"):  # rclpy message
        return {name: plain(getattr(x, name)) for name in x.get_fields_and_field_types()}
    if dataclasses.is_dataclass(x):  # rosbags message
        # not __msgtype__ nor the constants (ROS fields are lower case, constants upper)
        return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)
                if not f.name.startswith("__") and not f.name.isupper()}
    if isinstance(x, (np.ndarray, array.array)):
        return [plain(v) for v in x.tolist()]
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, bytes) and len(x) == 1:  # rclpy's byte fields
        return x[0]
    if isinstance(x, np.generic):
        return x.item()
    return x


def pose(i: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = s_to_stamp(T0_S + 0.01 * i)
    msg.header.frame_id = "world"
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = 0.1 * i, -0.2 * i, 1.0 + i
    s, c = math.sin(0.01 * i), math.cos(0.01 * i)
    msg.pose.orientation.w, msg.pose.orientation.z = c, s
    return msg


def joints(i: int) -> JointState:
    return JointState(header=Header(stamp=s_to_stamp(T0_S + 0.01 * i), frame_id=""),
                      name=["joint1", "joint2", "joint3"],
                      position=[0.01 * i, 0.5 - 0.01 * i, 1.0], velocity=[0.1, 0.2, float(i)],
                      effort=[])


def diagnostics(i: int) -> DiagnosticArray:
    st = DiagnosticStatus(level=bytes([i % 3]), name=f"probe/{i}", message=f"round {i}",
                          hardware_id="probe", values=[KeyValue(key="i", value=str(i))])
    return DiagnosticArray(header=Header(stamp=s_to_stamp(T0_S + 0.01 * i)), status=[st])


def numbered(i: int) -> Header:
    return Header(stamp=s_to_stamp(T0_S + 0.005 * i), frame_id=str(i))


def record_graph(path: Path, storage: str, rounds: int, namespace: str = "") -> dict[str, list]:
    """Record the probe's messages with an in-process recorder; the published messages per
    (resolved) topic."""
    prefix = f"/{namespace}" if namespace else ""
    published: dict[str, list] = {f"{prefix}/{t}": [] for t in (
        "mocap/pose", "joint_states", "mission/start")}
    published["/diagnostics"] = []  # absolute, whatever the namespace
    with closing(Node("probe", namespace=namespace)) as probe:
        pubs = {
            "mocap/pose": (probe.create_publisher(PoseStamped, "mocap/pose", SENSOR_QOS), pose),
            "joint_states": (probe.create_publisher(JointState, "joint_states", SENSOR_QOS),
                             joints),
            "/diagnostics": (probe.create_publisher(DiagnosticArray, "/diagnostics", 10),
                             diagnostics),
        }
        start_pub = probe.create_publisher(Header, "mission/start", LATCHED_QOS)
        # latched before the recorder is up: it must still be recorded
        start = Header(stamp=s_to_stamp(T0_S - 1.0), frame_id="start")
        start_pub.publish(start)
        published[f"{prefix}/mission/start"].append(start)
        with closing(RecorderNode(namespace=namespace, parameter_overrides=params(
                bag_path=str(path), storage=storage, discovery_period_s=0.1))) as recorder:
            nodes = [probe, recorder]
            assert spin(nodes, lambda: set(published) <= set(recorder.subscribed_topics)
                        and all(p.get_subscription_count() >= 1 for p, _ in pubs.values())
                        and recorder.message_counts().get(f"{prefix}/mission/start") == 1,
                        10.0), recorder.subscribed_topics
            for i in range(rounds):  # ~50 Hz
                for topic, (pub, make) in pubs.items():
                    msg = make(i)
                    pub.publish(msg)
                    published[topic if topic.startswith("/") else f"{prefix}/{topic}"].append(msg)
                end = time.monotonic() + 0.02
                spin(nodes, lambda end=end: time.monotonic() >= end, 1.0)
            pose_topic, joint_topic = f"{prefix}/mocap/pose", f"{prefix}/joint_states"
            assert spin(nodes, lambda: recorder.message_counts().get(pose_topic, 0) >= rounds
                        and recorder.message_counts().get(joint_topic, 0) >= rounds
                        and recorder.message_counts().get("/diagnostics", 0) >= rounds,
                        5.0), recorder.message_counts()
            end = time.monotonic() + 0.3  # the rest of the diagnostics
            spin(nodes, lambda: time.monotonic() >= end, 1.0)
    return published


def recorded_by_topic(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in read_bag(path):
        out.setdefault(m.topic, []).append(m)
    return out


def assert_recorded(path: Path, published: dict[str, list]) -> None:
    recorded = recorded_by_topic(path)
    for topic, msgs in published.items():
        got = recorded.get(topic, [])
        if topic.endswith("/diagnostics"):  # the recorder's own are recorded too
            got = [m for m in got if m.msg.status and m.msg.status[0].hardware_id == "probe"]
        assert [plain(m.msg) for m in got] == [plain(m) for m in msgs], topic
        times = [m.t_ns for m in got]
        assert times == sorted(times), topic
        now_ns = time.time_ns()
        assert all(now_ns - 60e9 < t <= now_ns for t in times), "receive times (node clock)"


@pytest.fixture(scope="module")
def graph_bag(tmp_path_factory) -> tuple[Path, dict[str, list]]:
    """A bag of the probe's graph topics (mcap), recorded once for the module."""
    path = tmp_path_factory.mktemp("graph") / "bag"
    rclpy.init()
    try:
        published = record_graph(path, "mcap", rounds=60)
    finally:
        rclpy.try_shutdown()
    return path, published


# -- recorder --------------------------------------------------------------------------------------


@pytest.mark.flaky(reruns=2)
def test_recorder_round_trip_every_message_equal_and_the_latched_start(graph_bag):
    path, published = graph_bag
    assert_recorded(path, published)
    topics = bag_topics(path)
    assert topics["/mission/start"].count == 1
    assert topics["/mission/start"].msgtype == "std_msgs/msg/Header"
    assert topics["/mocap/pose"].msgtype == "geometry_msgs/msg/PoseStamped"
    assert topics["/joint_states"].msgtype == "sensor_msgs/msg/JointState"
    assert topics["/diagnostics"].msgtype == "diagnostic_msgs/msg/DiagnosticArray"
    assert set(topics) <= {t if t.startswith("/") else "/" + t for t in GRAPH_TOPICS}


def test_recorded_mcap_opens_with_the_mcap_reader_and_metadata_has_what_bag_info_needs(
        graph_bag):
    path, _ = graph_bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    (name,) = info["relative_file_paths"]
    mcap_file = path / name
    assert mcap_file.suffix == ".mcap" and mcap_file.is_file()

    with mcap_file.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.id: c for c in summary.channels.values()}
        schemas = {s.id: s for s in summary.schemas.values()}
        counts: Counter = Counter()
        log_times = []
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "cdr"
            assert schema.encoding == "ros2msg" and schema.data
            counts[channel.topic] += 1
            log_times.append(message.log_time)
    assert {schemas[c.schema_id].name for c in channels.values()} >= {
        "geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/JointState", "std_msgs/msg/Header",
        "diagnostic_msgs/msg/DiagnosticArray"}
    assert summary.statistics.message_count == sum(counts.values())

    assert info["message_count"] == sum(counts.values())
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(log_times)
    assert info["duration"]["nanoseconds"] == max(log_times) - min(log_times) > 0
    by_topic = {}
    for entry in info["topics_with_message_count"]:
        meta = entry["topic_metadata"]
        assert meta["serialization_format"] == "cdr"
        assert isinstance(meta["offered_qos_profiles"], (list, str))
        channel = next(c for c in channels.values() if c.topic == meta["name"])
        assert schemas[channel.schema_id].name == meta["type"]
        by_topic[meta["name"]] = entry["message_count"]
    assert by_topic == dict(counts)
    assert by_topic == {t: i.count for t, i in bag_topics(path).items()}


@pytest.mark.flaky(reruns=2)
def test_recorder_sqlite3_round_trip_under_a_namespace(ros, tmp_path):
    path = tmp_path / "bag"
    published = record_graph(path, "sqlite3", rounds=15, namespace="rig1")
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "sqlite3"
    assert info["relative_file_paths"][0].endswith(".db3")
    assert_recorded(path, published)
    assert "/rig1/mocap/pose" in bag_topics(path)


def recorder_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "aerial_manip_ros.bags.recorder", "--ros-args", *args]


@pytest.mark.flaky(reruns=2)
@pytest.mark.parametrize("executor", ["events", "single_threaded"])
@pytest.mark.parametrize("sigs", [(signal.SIGINT,), (signal.SIGTERM,),
                                  (signal.SIGINT, signal.SIGINT)],
                         ids=["SIGINT", "SIGTERM", "SIGINT-twice"])
def test_recorder_process_stopped_mid_write_leaves_a_readable_bag(sigs, executor, ros,
                                                                   tmp_path):
    path = tmp_path / "bag"
    proc = subprocess.Popen(
        recorder_command("-p", f"bag_path:={path}", "-p", "topics:=['test/stream']",
                         "-p", "discovery_period_s:=0.1", "-p", f"executor:={executor}"),
        env=dict(os.environ), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        with closing(Node("streamer")) as node:
            pub = node.create_publisher(Header, "/test/stream", RELIABLE)
            # the recorder subscribes once it sees the publisher
            assert spin([node], lambda: pub.get_subscription_count() >= 1
                        or proc.poll() is not None, 20.0)
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.2)  # let the matching complete on the recorder's side too
            i, t_next = 0, time.monotonic()
            t_end = t_next + 2.0
            while True:  # 200 Hz
                pub.publish(numbered(i))
                if time.monotonic() >= t_end:
                    break
                t_next += 0.005
                time.sleep(max(0.0, t_next - time.monotonic()))
                i += 1
            last = i
            for sig in sigs:  # a terminal's Ctrl-C and a launcher's both reach the node
                proc.send_signal(sig)
                time.sleep(0.05)
        _, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert str(path) in stderr  # the bag path is logged at start
    numbers = [int(m.msg.frame_id) for m in read_bag(path, require=["/test/stream"])]
    assert numbers, "nothing recorded"
    assert numbers == list(range(numbers[0], numbers[-1] + 1)), "gaps"
    assert numbers[-1] >= last - 1, (numbers[-1], last)
    assert numbers[0] < 100  # recording started with the stream


ATEXIT_SCRIPT = """
import sys, time, rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import Header
from aerial_manip_ros.bags.recorder import RecorderNode
rclpy.init()
recorder = RecorderNode(parameter_overrides=[
    Parameter("bag_path", value=sys.argv[1]), Parameter("topics", value=["test/exit"]),
    Parameter("discovery_period_s", value=0.05)])
probe = rclpy.create_node("probe")
pub = probe.create_publisher(Header, "/test/exit", 10)
executor = SingleThreadedExecutor()
executor.add_node(recorder)
executor.add_node(probe)
deadline = time.monotonic() + 20.0
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    executor.spin_once(timeout_sec=0.01)
pub.publish(Header(frame_id="bye"))
while not recorder.message_counts() and time.monotonic() < deadline:
    executor.spin_once(timeout_sec=0.01)
# no close(), no shutdown: the interpreter exits with the bag open
"""


def test_recorder_closes_the_bag_at_interpreter_exit_when_never_closed(tmp_path):
    path = tmp_path / "bag"
    proc = subprocess.run([sys.executable, "-c", ATEXIT_SCRIPT, str(path)],
                          env=dict(os.environ), cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert [m.msg.frame_id for m in read_bag(path)] == ["bye"]


def test_recorder_refuses_an_existing_bag_path(ros, tmp_path):
    path = tmp_path / "bag"
    path.mkdir()
    with pytest.raises(NodeStartupError, match="already exists"):
        RecorderNode(parameter_overrides=params(bag_path=str(path)))


# -- player ----------------------------------------------------------------------------------------

PLAY_GAPS_S = [0.04, 0.12] * 8  # alternating short and long gaps between recorded messages


def write_play_bag(path: Path, storage: str = "mcap") -> tuple[list[int], int]:
    """/test/play: numbered Headers with PLAY_GAPS_S between them; /test/other: 5 poses.
    The receive times of /test/play and the number of /test/other messages."""
    t_ns = [1_000_000_000]
    for gap in PLAY_GAPS_S:
        t_ns.append(t_ns[-1] + int(gap * 1e9))
    with BagWriter(path, storage) as writer:
        writer.add_topic("/test/play", "std_msgs/msg/Header")
        writer.add_topic("/test/other", "geometry_msgs/msg/PoseStamped")
        others = iter(range(5))
        for i, t in enumerate(t_ns):
            writer.write("/test/play", t, serialize_message(numbered(i)))
            if i % 3 == 0 and (k := next(others, None)) is not None:
                writer.write("/test/other", t + 1000, serialize_message(pose(k)))
    return t_ns, 5


def listen(node: Node, cls, topic: str) -> list[tuple[float, object]]:
    got: list[tuple[float, object]] = []
    node.create_subscription(cls, topic, lambda m: got.append((time.monotonic(), m)), RELIABLE)
    return got


@pytest.mark.flaky(reruns=2)
def test_player_republishes_in_order_with_the_recorded_timing_over_rate(ros, tmp_path):
    path = tmp_path / "bag"
    t_ns, n_other = write_play_bag(path)
    rate = 2.0
    with closing(Node("listener")) as listener:
        plays = listen(listener, Header, "/test/play")
        others = listen(listener, PoseStamped, "/test/other")
        with closing(PlayerNode(parameter_overrides=params(
                bag_path=str(path), rate=rate, start_delay_s=0.5))) as player:
            nodes = [listener, player]
            assert spin(nodes, lambda: player.finished.is_set() and len(plays) == len(t_ns)
                        and len(others) == n_other, 10.0), (len(plays), player.state)
            assert player.state == "done" and not player.error
            assert player.message_counts() == {"/test/play": len(t_ns), "/test/other": n_other}
    assert [m.frame_id for _, m in plays] == [str(i) for i in range(len(t_ns))]
    assert [plain(m) for _, m in others] == [plain(pose(k)) for k in range(n_other)]
    arrivals = np.array([t for t, _ in plays])
    expected = (t_ns[-1] - t_ns[0]) * 1e-9 / rate
    assert abs((arrivals[-1] - arrivals[0]) - expected) < 0.3 * expected
    gaps = np.diff(arrivals)
    short = gaps[np.isclose(PLAY_GAPS_S, 0.04)]
    long = gaps[np.isclose(PLAY_GAPS_S, 0.12)]
    assert np.median(long) > 2.0 * np.median(short)  # 60 ms vs 20 ms at rate 2
    assert abs(np.median(long) - 0.06) < 0.03


@pytest.mark.flaky(reruns=2)
def test_player_plays_only_the_selected_topics_and_loops(ros, tmp_path):
    path = tmp_path / "bag"
    _, n_other = write_play_bag(path)
    with closing(Node("listener")) as listener:
        plays = listen(listener, Header, "/test/play")
        others = listen(listener, PoseStamped, "/test/other")
        with closing(PlayerNode(parameter_overrides=params(
                bag_path=str(path), rate=20.0, start_delay_s=0.5, topics=["test/other"],
                loop=True))) as player:
            assert list(player.topic_types) == ["/test/other"]
            assert spin([listener, player], lambda: len(others) >= 2 * n_other + 1, 10.0)
            assert not player.finished.is_set() and player.loops >= 2
    assert plays == []
    frames = [plain(m) for _, m in others]
    assert frames[:2 * n_other] == [plain(pose(k)) for k in range(n_other)] * 2


@pytest.mark.flaky(reruns=2)
def test_player_topics_follow_ros_remapping(ros, tmp_path):
    path = tmp_path / "bag"
    t_ns, _ = write_play_bag(path)
    with closing(Node("listener")) as listener:
        plays = listen(listener, Header, "/rig2/play")
        with closing(PlayerNode(cli_args=["--ros-args", "-r", "/test/play:=/rig2/play"],
                                parameter_overrides=params(bag_path=str(path), rate=20.0,
                                                           start_delay_s=0.5))) as player:
            assert spin([listener, player], lambda: len(plays) == len(t_ns), 10.0)
    assert [m.frame_id for _, m in plays] == [str(i) for i in range(len(t_ns))]


def player_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "aerial_manip_ros.bags.player", "--ros-args", *args]


def test_player_process_exits_0_when_done(tmp_path):
    path = tmp_path / "bag"
    write_play_bag(path)
    proc = subprocess.run(player_command("-p", f"bag_path:={path}", "-p", "rate:=10.0",
                                         "-p", "start_delay_s:=0.1"),
                          env=dict(os.environ), cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "done" in proc.stderr and "Traceback" not in proc.stderr


# -- errors ----------------------------------------------------------------------------------------


def truncated_bag(path: Path) -> Path:
    write_play_bag(path)
    (mcap_file,) = path.glob("*.mcap")
    os.truncate(mcap_file, mcap_file.stat().st_size // 2)
    return path


def unclosed_bag(path: Path) -> Path:
    write_play_bag(path)
    (path / "metadata.yaml").unlink()
    return path


def unknown_type_bag(path: Path) -> Path:
    store = get_typestore(Stores.ROS2_JAZZY)  # a fresh store: bagio's stays as it is
    store.register(get_types_from_msg("int32 counter\nstring note\n", "my_pkg/msg/Unknown"))
    Unknown = store.types["my_pkg/msg/Unknown"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/mystery", "my_pkg/msg/Unknown", typestore=store)
        writer.write(conn, 1000, store.serialize_cdr(Unknown(counter=1, note="x"),
                                                     "my_pkg/msg/Unknown"))
    return path


@pytest.mark.parametrize(("make", "reason"), [
    (lambda p: p, "no such file or directory"),
    (truncated_bag, "truncated"),
    (unclosed_bag, "no metadata.yaml"),
    (unknown_type_bag, "unknown message type 'my_pkg/msg/Unknown'"),
], ids=["missing", "truncated", "unclosed", "unknown-type"])
def test_player_refuses_a_bad_bag_naming_the_problem(make, reason, ros, tmp_path):
    path = make(tmp_path / "bag")
    with pytest.raises(NodeStartupError, match=reason) as err:
        PlayerNode(parameter_overrides=params(bag_path=str(path)))
    assert str(path) in str(err.value)


def test_player_refuses_a_topic_the_bag_does_not_have(ros, tmp_path):
    path = tmp_path / "bag"
    write_play_bag(path)
    with pytest.raises(NodeStartupError, match="no topic /nope"):
        PlayerNode(parameter_overrides=params(bag_path=str(path), topics=["/nope"]))


@pytest.mark.parametrize("case", ["player-unknown-type", "player-truncated", "recorder-exists"])
def test_bad_bags_exit_1_with_one_line_not_a_traceback(case, tmp_path):
    path = tmp_path / "bag"
    if case == "player-unknown-type":
        command, reason = player_command, "my_pkg/msg/Unknown"
        unknown_type_bag(path)
    elif case == "player-truncated":
        command, reason = player_command, "truncated"
        truncated_bag(path)
    else:
        command, reason = recorder_command, "already exists"
        path.mkdir()
    proc = subprocess.run(command("-p", f"bag_path:={path}"), env=dict(os.environ),
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert "cannot start" in proc.stderr and reason in proc.stderr
    assert "Traceback" not in proc.stderr


# -- sim time --------------------------------------------------------------------------------

FLIGHT_BAG = Path(__file__).resolve().parents[1] / "data" / "twin_example2"


@pytest.mark.parametrize("sim_time", [True, False], ids=["use_sim_time", "wall_clock"])
def test_a_replayed_flight_is_fresh_under_use_sim_time_and_stale_on_the_wall_clock(
        sim_time, ros):
    """The player's /clock (the bag's times) is what a node run with use_sim_time measures
    ages against: the reference steps on the recorded odometry and joint states; on the wall
    clock the same messages are minutes old and it must not."""
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    from aerial_manip_ros.nodes.reference_node import ReferenceNode

    with closing(ReferenceNode(parameter_overrides=params(use_sim_time=sim_time, **{
            "ee_reference.source": "topic", "state_timeout_s": 0.2}))) as reference, \
            closing(Node("listener")) as listener:
        refs = listen(listener, MultiDOFJointTrajectory, "/reference/uav")
        with closing(PlayerNode(parameter_overrides=params(
                bag_path=str(FLIGHT_BAG), topics=["/odom", "/joint_states"], clock_hz=100.0,
                start_delay_s=0.3, exit_when_done=False))) as player:
            nodes = [reference, listener, player]
            spin(nodes, lambda: len(refs) >= 50 or (not sim_time and player.message_counts()
                                                    .get("/odom", 0) >= 200), 10.0)
            played = player.message_counts()
    assert played["/odom"] > 0 and played["/joint_states"] > 0
    if sim_time:
        assert len(refs) >= 50, f"{len(refs)} references from {played}"
        stamps = [m.header.stamp.sec for _, m in refs]  # stamped on the bag's clock
        bag_start_s = yaml.safe_load((FLIGHT_BAG / "metadata.yaml").read_text())[
            "rosbag2_bagfile_information"]["starting_time"]["nanoseconds_since_epoch"] // 10**9
        assert all(abs(s - bag_start_s) < 120 for s in stamps)
    else:
        assert refs == []
