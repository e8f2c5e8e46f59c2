"""BagWriter + bag_read: real files, read back with rosbags and mcap-ros2-support."""
from __future__ import annotations

import sys

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import get_types_from_msg
from std_msgs.msg import String

from bee_record.bag import BagWriter, qos_profile_dict
from bee_record.bag_read import BagError, open_bag
from test_msg_definitions import expected_pose_stamped  # one copy of the rosbag2 schema order

T0_NS = 1_700_000_000_000_000_000
DT_NS = 100_000  # 10 kHz
N_POSE = 1500
STORE = get_typestore(Stores.ROS2_JAZZY)

QOS = {
    "/pose": [qos_profile_dict("best_effort", "volatile", "keep_last", 5)],
    "/status": [qos_profile_dict("reliable", "transient_local", "keep_last", 1),
                qos_profile_dict("reliable", "volatile", "keep_all", 0)],
    "/diag": [qos_profile_dict()],
}
TYPES = {"/pose": "geometry_msgs/msg/PoseStamped", "/status": "std_msgs/msg/String",
         "/diag": "diagnostic_msgs/msg/DiagnosticArray"}
METADATA_KEYS = ("version", "storage_identifier", "duration", "starting_time", "message_count",
                 "topics_with_message_count", "compression_format", "compression_mode",
                 "relative_file_paths", "files", "custom_data", "ros_distro")


def expected_pose_stamped_schema() -> str:
    return expected_pose_stamped()


def pose(i: int) -> bytes:
    m = PoseStamped()
    m.header.frame_id = "world"
    m.header.stamp.sec = i // 10_000
    m.header.stamp.nanosec = (i % 10_000) * DT_NS
    m.pose.position.x = float(i)
    m.pose.position.y = -0.5 * i
    m.pose.position.z = 0.001 * i
    m.pose.orientation.w = 1.0
    return serialize_message(m)


def status(i: int) -> bytes:
    return serialize_message(String(data=f"mode {i}"))


def diag(i: int) -> bytes:
    a = DiagnosticArray()
    a.header.frame_id = "bee"
    a.status = [DiagnosticStatus(level=b"\x01", name=f"motor{i}", message="ok", hardware_id="h",
                                 values=[KeyValue(key="temp", value=str(20 + i))])]
    return serialize_message(a)


def record_schedule() -> list[tuple[str, bytes, int, int]]:
    """(topic, cdr, log_time_ns, publish_time_ns) in arrival order."""
    out = []
    for i in range(N_POSE):
        t = T0_NS + i * DT_NS
        out.append(("/pose", pose(i), t, t - 1234))
        if i % 10 == 0:
            out.append(("/status", status(i // 10), t + 1, t - 7))
        if i % 100 == 0:
            out.append(("/diag", diag(i // 100), t + 2, t - 9))
    return out


@pytest.fixture(scope="module")
def schedule():
    return record_schedule()


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory, schedule) -> Path:
    path = tmp_path_factory.mktemp("bags") / "flight_007"
    w = BagWriter(path)
    for topic in ("/pose", "/status", "/diag"):
        w.add_topic(topic, TYPES[topic], QOS[topic])
    for topic, cdr, log_ns, pub_ns in schedule:
        w.write(topic, cdr, log_ns, pub_ns)
    assert w.message_counts() == {"/pose": N_POSE, "/status": N_POSE // 10, "/diag": N_POSE // 100}
    assert w.close({"iteration": "3", "trajectory": "perch_v2"}) == path
    return path


def test_bag_directory_layout(bag_dir: Path):
    assert sorted(p.name for p in bag_dir.iterdir()) == ["flight_007_0.mcap", "metadata.yaml"]


def test_rosbags_reads_every_topic_and_value(bag_dir: Path, schedule):
    with RosbagsReader(bag_dir) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {
            "/pose": N_POSE, "/status": N_POSE // 10, "/diag": N_POSE // 100}
        got = {"/pose": [], "/status": [], "/diag": []}
        for conn, t_ns, raw in reader.messages():  # a QoS mismatch would drop the topic here
            got[conn.topic].append((t_ns, STORE.deserialize_cdr(raw, conn.msgtype)))
        assert reader.topics["/pose"].msgdef.data == expected_pose_stamped_schema()
    assert [m.pose.position.x for _, m in got["/pose"]] == [float(i) for i in range(N_POSE)]
    assert [t for t, _ in got["/pose"]] == [T0_NS + i * DT_NS for i in range(N_POSE)]
    assert got["/pose"][123][1].header.frame_id == "world"
    assert got["/pose"][12345 % N_POSE][1].header.stamp.nanosec == (12345 % N_POSE) * DT_NS
    assert [m.data for _, m in got["/status"]] == [f"mode {i}" for i in range(N_POSE // 10)]
    assert [m.status[0].values[0].value for _, m in got["/diag"]] == [
        str(20 + i) for i in range(N_POSE // 100)]
    assert len(schedule) == sum(len(v) for v in got.values())


def test_mcap_ros2_decodes_with_full_schemas_and_qos_metadata(bag_dir: Path):
    with open(bag_dir / "flight_007_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == N_POSE + N_POSE // 10 + N_POSE // 100
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.name == TYPES[channel.topic]
            assert schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == QOS[channel.topic]
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        pose_schema = next(s for s in summary.schemas.values() if s.name == TYPES["/pose"])
        assert pose_schema.data.decode() == expected_pose_stamped_schema()
        xs, publish = [], []
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=["/pose"]):
            xs.append(decoded.pose.position.x)
            publish.append(message.log_time - message.publish_time)
            assert message.sequence == 0
    assert xs == [float(i) for i in range(N_POSE)]
    assert set(publish) == {1234}


def test_metadata_yaml_has_every_v9_key_and_matches_channels(bag_dir: Path):
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert tuple(info) == METADATA_KEYS
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy"
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["relative_file_paths"] == ["flight_007_0.mcap"]
    last_t = T0_NS + (N_POSE - 1) * DT_NS
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0_NS
    assert info["duration"]["nanoseconds"] == last_t - T0_NS
    total = N_POSE + N_POSE // 10 + N_POSE // 100
    assert info["message_count"] == total
    assert info["files"] == [{"path": "flight_007_0.mcap",
                              "starting_time": {"nanoseconds_since_epoch": T0_NS},
                              "duration": {"nanoseconds": last_t - T0_NS},
                              "message_count": total}]
    assert info["custom_data"] == {"iteration": "3", "trajectory": "perch_v2"}
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/status"]["message_count"] == N_POSE // 10
    for name, entry in topics.items():
        meta = entry["topic_metadata"]
        assert meta["type"] == TYPES[name] and meta["serialization_format"] == "cdr"
        assert meta["offered_qos_profiles"] == QOS[name]  # a sequence in v9
        assert meta["type_description_hash"].startswith("RIHS01_")
    assert topics["/pose"]["topic_metadata"]["type_description_hash"] == (
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")


def test_rosbag2_metadata_records_at_open_and_close(bag_dir: Path):
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with open(bag_dir / "flight_007_0.mcap", "rb") as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == "rosbag2"]
    assert len(records) == 2
    at_open = yaml.safe_load(records[0].metadata["serialized_metadata"])
    at_close = yaml.safe_load(records[1].metadata["serialized_metadata"])
    assert at_open["message_count"] == 0 and at_open["topics_with_message_count"] == []
    assert at_close == info


def test_bag_read_gives_exact_bytes_in_log_time_order(bag_dir: Path, schedule):
    reader = open_bag(bag_dir)
    assert reader.topics() == TYPES
    assert reader.counts() == {"/pose": N_POSE, "/status": N_POSE // 10, "/diag": N_POSE // 100}
    assert reader.custom_data() == {"iteration": "3", "trajectory": "perch_v2"}
    got = list(reader.messages())
    assert [tuple(m) for m in got] == [(t, TYPES[t], log, pub, cdr)
                                       for t, cdr, log, pub in schedule]
    assert reader.time_range_ns() == (T0_NS, T0_NS + (N_POSE - 1) * DT_NS)


def test_bag_read_filters_topics_and_time(bag_dir: Path):
    reader = open_bag(bag_dir)
    start, end = T0_NS + 100 * DT_NS, T0_NS + 200 * DT_NS
    got = list(reader.messages(topics=["/pose"], start_ns=start, end_ns=end))
    assert [m.log_time_ns for m in got] == [T0_NS + i * DT_NS for i in range(100, 200)]
    assert {m.topic for m in got} == {"/pose"}
    with pytest.raises(ValueError, match="/nope"):
        list(reader.messages(topics=["/nope"]))


def test_periodic_flush_bounds_what_is_on_disk(tmp_path: Path):
    w = BagWriter(tmp_path / "b", flush_period_s=0.5, chunk_size=64 * 1024 * 1024)
    w.add_topic("/s", "std_msgs/msg/String", [qos_profile_dict()])
    for i in range(1200):  # 1 kHz of log time for 1.2 s: flushes at 0, 0.5 and 1.0 s
        w.write("/s", status(i), i * 1_000_000, i * 1_000_000)
    assert w.flushed_message_counts() == {"/s": 1001}
    with open(w.mcap_path, "rb") as f:  # what a crash now would leave
        on_disk = []
        with pytest.raises(EndOfFile):
            for _, _, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                on_disk.append(message.log_time)
    assert on_disk == [i * 1_000_000 for i in range(1001)]
    w.close()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_chunk_compression_is_read_by_rosbags(tmp_path: Path, compression: str):
    path = tmp_path / f"b_{compression}"
    with BagWriter(path, compression=compression, chunk_size=4096) as w:
        w.add_topic("/pose", "geometry_msgs/PoseStamped", QOS["/pose"])
        for i in range(300):
            w.write("/pose", pose(i), T0_NS + i, T0_NS + i)
    with RosbagsReader(path) as reader:
        xs = [STORE.deserialize_cdr(raw, c.msgtype).pose.position.x
              for c, _, raw in reader.messages()]
    assert xs == [float(i) for i in range(300)]


def test_custom_package_type_from_ament_prefix_path(tmp_path: Path, monkeypatch):
    msg_dir = tmp_path / "install" / "share" / "bee_test_msgs" / "msg"
    msg_dir.mkdir(parents=True)
    (msg_dir / "Sample.msg").write_text("std_msgs/Header header\nfloat64[] thrust_n\nbool armed\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{tmp_path / 'install'}:{sys.prefix}")
    # CDR by hand: encapsulation, sec=5, nanosec=7, frame_id "bee", 2 doubles (8-aligned), bool
    cdr = bytes.fromhex("00010000" "05000000" "07000000" "04000000" "62656500" "02000000"
                        "00000000" "000000000000f03f" "0000000000000040" "01")
    with BagWriter(tmp_path / "custom") as w:
        w.add_topic("/sample", "bee_test_msgs/msg/Sample", [qos_profile_dict()])
        w.write("/sample", cdr, 10, 10)
    with RosbagsReader(tmp_path / "custom") as reader:
        conn = reader.connections[0]
        store = get_typestore(Stores.ROS2_JAZZY)
        store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        (_, _, raw), = reader.messages()
        m = store.deserialize_cdr(raw, conn.msgtype)
    assert (m.header.stamp.sec, m.header.frame_id, list(m.thrust_n), m.armed) == (
        5, "bee", [1.0, 2.0], True)


def test_refuses_to_overwrite_an_existing_directory_or_file(tmp_path: Path):
    existing = tmp_path / "flight"
    existing.mkdir()
    (existing / "keep.txt").write_text("precious")
    with pytest.raises(FileExistsError, match="flight"):
        BagWriter(existing)
    assert [p.name for p in existing.iterdir()] == ["keep.txt"]
    a_file = tmp_path / "file_bag"
    a_file.write_text("x")
    with pytest.raises(FileExistsError, match="file_bag"):
        BagWriter(a_file)
    assert a_file.read_text() == "x"


def test_writer_argument_errors(tmp_path: Path):
    with pytest.raises(ValueError, match="compression"):
        BagWriter(tmp_path / "a", compression="gzip")
    with pytest.raises(ValueError, match="flush_period_s"):
        BagWriter(tmp_path / "b", flush_period_s=0.0)
    w = BagWriter(tmp_path / "c")
    w.add_topic("/s", "std_msgs/msg/String", [qos_profile_dict()])
    with pytest.raises(ValueError, match="already added"):
        w.add_topic("/s", "std_msgs/msg/String", [qos_profile_dict()])
    with pytest.raises(ValueError, match="fully qualified"):
        w.add_topic("s2", "std_msgs/msg/String", [])
    with pytest.raises(ValueError, match=r"qos_profiles\[0\] lacks"):
        w.add_topic("/s3", "std_msgs/msg/String", [{"history": "keep_last"}])
    with pytest.raises(ValueError, match="'/unknown' was not added"):
        w.write("/unknown", b"\x00\x01\x00\x00", 0, 0)
    with pytest.raises(ValueError, match="must be >= 0"):
        w.write("/s", status(0), -1, 0)
    with pytest.raises(ValueError, match="differs"):
        w.add_topic("/s4", "std_msgs/msg/String", [], definition_text="string other\n")
    with pytest.raises(ValueError, match="custom_data"):
        w.close({"n": 3})
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write("/s", status(0), 0, 0)


@pytest.mark.parametrize("kwargs, name", [({"reliability": "sometimes"}, "reliability"),
                                          ({"depth": -1}, "depth"),
                                          ({"history": 1}, "history"),
                                          ({"deadline": (1,)}, "deadline")])
def test_qos_profile_dict_rejects_bad_values(kwargs, name):
    with pytest.raises(ValueError, match=name):
        qos_profile_dict(**kwargs)


def test_open_bag_refusals(tmp_path: Path, bag_dir: Path):
    with pytest.raises(BagError, match="does not exist"):
        open_bag(tmp_path / "missing")
    with pytest.raises(BagError, match="is a file"):
        open_bag(bag_dir / "flight_007_0.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="not a bag"):
        open_bag(tmp_path / "empty")
    # a copy of the good bag with its .mcap cut in the middle
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "metadata.yaml").write_bytes((bag_dir / "metadata.yaml").read_bytes())
    data = (bag_dir / "flight_007_0.mcap").read_bytes()
    (cut / "flight_007_0.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match="truncated"):
        open_bag(cut)
    (cut / "flight_007_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match="not an MCAP file"):
        open_bag(cut)
    (cut / "metadata.yaml").unlink()
    with pytest.raises(BagError, match="recover"):
        open_bag(cut)
    assert issubclass(BagError, ValueError)
