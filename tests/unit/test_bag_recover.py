"""Crash recovery: a writer killed with SIGKILL mid-stream, torn files, refusals."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import String

import bee_common.atomic_io
import bee_record.bag
from bee_record.bag import BagWriter, qos_profile_dict
from bee_record.bag_read import BagError, open_bag
from bee_record.bag_recover import recover

STORE = get_typestore(Stores.ROS2_JAZZY)
T0_NS = 1_700_000_000_000_000_000
DT_NS = 100_000  # 10 kHz
N_STEPS = 12_345
# flush_period_s = 0.5 at 10 kHz: flushes after /pose steps 0, 5000 and 10000.
FLUSHED = {"/pose": 10_001, "/status": 1_000}

CHILD = textwrap.dedent("""
    import json, sys
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    from bee_record.bag import BagWriter, qos_profile_dict

    bag_dir, n, t0, dt = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    w = BagWriter(bag_dir, flush_period_s=0.5, chunk_size=64 * 1024 * 1024)
    w.add_topic("/pose", "geometry_msgs/msg/PoseStamped",
                [qos_profile_dict("best_effort", "volatile", "keep_last", 5)])
    w.add_topic("/status", "std_msgs/msg/String", [qos_profile_dict()])
    m = PoseStamped()
    for i in range(n):
        t = t0 + i * dt
        m.pose.position.x = float(i)
        w.write("/pose", serialize_message(m), t, t - 1000)
        if i % 10 == 0:
            w.write("/status", serialize_message(String(data=f"mode {i // 10}")), t + 1, t)
    print(json.dumps({"flushed": w.flushed_message_counts(), "written": w.message_counts()}),
          flush=True)
    sys.stdin.read()  # wait, with the last chunk unflushed, until killed
""")


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def crashed(tmp_path_factory):
    """A bag whose writer was SIGKILLed after its last flush; returns (dir, child report, sha)."""
    root = tmp_path_factory.mktemp("crash")
    script = root / "child.py"
    script.write_text(CHILD)
    bag_dir = root / "flight_crash"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(str(Path(m.__file__).resolve().parents[1])
                                                  for m in (bee_record.bag, bee_common.atomic_io)))
    proc = subprocess.Popen([sys.executable, str(script), str(bag_dir), str(N_STEPS), str(T0_NS),
                             str(DT_NS)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            env=env, text=True)
    try:
        line = proc.stdout.readline()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdin.close()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    report = json.loads(line)
    return bag_dir, report, sha(bag_dir / "flight_crash_0.mcap")


@pytest.fixture(scope="module")
def recovered(crashed):
    """recover() run on a copy of the crashed bag (the crashed one stays as it was)."""
    bag_dir, _, _ = crashed
    copy = bag_dir.parent / "copy" / bag_dir.name
    shutil.copytree(bag_dir, copy)
    return recover(copy)


@pytest.mark.process
def test_killed_writer_leaves_no_metadata_and_an_unreadable_bag(crashed):
    bag_dir, report, _ = crashed
    assert report["flushed"] == FLUSHED
    assert report["written"] == {"/pose": N_STEPS, "/status": (N_STEPS + 9) // 10}
    assert sorted(p.name for p in bag_dir.iterdir()) == ["flight_crash_0.mcap"]
    with pytest.raises(BagError, match="recover"):
        open_bag(bag_dir)


@pytest.mark.process
def test_recover_keeps_every_message_up_to_the_last_flush(crashed, recovered):
    _, _, crashed_sha = crashed
    bag_dir = recovered.path
    assert recovered.messages_recovered == FLUSHED
    assert recovered.rewritten and recovered.metadata_written
    assert recovered.backup_path == bag_dir / "flight_crash_0.mcap.crashed"
    assert sha(recovered.backup_path) == crashed_sha  # original kept byte for byte
    with RosbagsReader(bag_dir) as reader:
        got = {"/pose": [], "/status": []}
        for conn, t_ns, raw in reader.messages():
            got[conn.topic].append((t_ns, STORE.deserialize_cdr(raw, conn.msgtype)))
    assert [m.pose.position.x for _, m in got["/pose"]] == [float(i) for i in range(10_001)]
    assert [t for t, _ in got["/pose"]] == [T0_NS + i * DT_NS for i in range(10_001)]
    assert [m.data for _, m in got["/status"]] == [f"mode {i}" for i in range(1_000)]


@pytest.mark.process
def test_recovered_bag_is_read_by_mcap_ros2_and_bag_read(recovered):
    bag_dir = recovered.path
    with open(recovered.mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        qos = {c.topic: yaml.safe_load(c.metadata["offered_qos_profiles"])
               for c in summary.channels.values()}
        n_pose = sum(1 for _ in reader.iter_decoded_messages(topics=["/pose"]))
    assert n_pose == FLUSHED["/pose"]
    assert qos["/pose"] == [qos_profile_dict("best_effort", "volatile", "keep_last", 5)]
    bag = open_bag(bag_dir)
    assert bag.counts() == FLUSHED
    assert bag.custom_data()["recovered"] == "true"
    first = next(iter(bag.messages(topics=["/pose"])))
    assert (first.log_time_ns, first.publish_time_ns) == (T0_NS, T0_NS - 1000)


@pytest.mark.process
def test_recover_is_idempotent(recovered):
    bag_dir = recovered.path
    before = {p.name: sha(p) for p in bag_dir.iterdir()}
    again = recover(bag_dir)
    assert not again.rewritten and not again.metadata_written
    assert again.messages_recovered == FLUSHED
    assert {p.name: sha(p) for p in bag_dir.iterdir()} == before


def write_flushed_bag(path: Path, n: int, every: int, custom_data=None) -> Path:
    """A closed bag of n String messages (log time i ns) with an explicit flush every `every`."""
    with BagWriter(path, chunk_size=64 * 1024 * 1024) as w:
        w.add_topic("/s", "std_msgs/msg/String", [qos_profile_dict()])
        for i in range(n):
            w.write("/s", serialize_message_string(i), i, i)
            if i % every == every - 1:
                w.flush()
        w.close(custom_data)
    return path / f"{path.name}_0.mcap"


def serialize_message_string(i: int) -> bytes:
    return serialize_message(String(data=f"s{i}"))


def test_torn_chunk_is_dropped_and_earlier_chunks_kept(tmp_path: Path):
    mcap_path = write_flushed_bag(tmp_path / "torn", 1000, 100)
    with open(mcap_path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    torn = chunks[4]
    data = mcap_path.read_bytes()
    cut = torn.chunk_start_offset + torn.chunk_length // 2
    mcap_path.write_bytes(data[:cut])
    (tmp_path / "torn" / "metadata.yaml").unlink()
    report = recover(tmp_path / "torn")
    expected = chunks[3].message_end_time + 1  # log time i for message i
    assert report.messages_recovered == {"/s": expected}
    assert report.bytes_discarded == cut - torn.chunk_start_offset
    assert report.stop_reason
    with RosbagsReader(tmp_path / "torn") as reader:
        texts = [STORE.deserialize_cdr(raw, c.msgtype).data for c, _, raw in reader.messages()]
    assert texts == [f"s{i}" for i in range(expected)]


def test_killed_inside_close_only_rebuilds_metadata(tmp_path: Path):
    mcap_path = write_flushed_bag(tmp_path / "late", 250, 100, {"iteration": "4"})
    (tmp_path / "late" / "metadata.yaml").unlink()
    before = sha(mcap_path)
    report = recover(tmp_path / "late")
    assert not report.rewritten and report.metadata_written
    assert report.messages_recovered == {"/s": 250}
    assert sha(mcap_path) == before
    bag = open_bag(tmp_path / "late")
    assert bag.custom_data()["iteration"] == "4"
    assert bag.custom_data()["recovered"] == "true"
    with RosbagsReader(tmp_path / "late") as reader:
        assert sum(1 for _ in reader.messages()) == 250


def test_rerun_after_interrupted_recovery_and_foreign_backup(tmp_path: Path):
    mcap_path = write_flushed_bag(tmp_path / "again", 300, 100)
    mcap_path.write_bytes(mcap_path.read_bytes()[:-100])  # lose footer and summary
    (tmp_path / "again" / "metadata.yaml").unlink()
    backup = mcap_path.with_name(mcap_path.name + ".crashed")
    backup.write_bytes(b"something else")
    with pytest.raises(BagError, match="differs"):
        recover(tmp_path / "again")
    assert backup.read_bytes() == b"something else"
    backup.write_bytes(mcap_path.read_bytes())  # as left by a recovery interrupted after step 2
    assert recover(tmp_path / "again").messages_recovered == {"/s": 300}


def test_refusals(tmp_path: Path):
    with pytest.raises(BagError, match="does not exist"):
        recover(tmp_path / "missing")
    a_file = tmp_path / "plain.mcap"
    a_file.write_bytes(b"x")
    with pytest.raises(BagError, match="is a file"):
        recover(a_file)
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "readme.txt").write_text("not a bag")
    with pytest.raises(BagError, match="not a bag"):
        recover(notes)
    (notes / "other_0.mcap").write_bytes(b"x")
    with pytest.raises(BagError, match="notes_0.mcap"):
        recover(notes)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "junk_0.mcap").write_bytes(b"definitely not mcap")
    with pytest.raises(BagError, match="not an MCAP file"):
        recover(junk)
    (junk / "junk_0.mcap").write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(BagError, match="nothing recoverable"):
        recover(junk)
    assert sorted(p.name for p in junk.iterdir()) == ["junk_0.mcap"]
    assert issubclass(BagError, ValueError)
