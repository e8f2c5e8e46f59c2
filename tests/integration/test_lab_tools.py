"""./bee topic | service | bag | preflight against running node processes, and the Foxglove bridge
read by an independent WebSocket client (foxglove.websocket.v1) that decodes CDR with the schema
the server advertises (mcap_ros2's decoder, not rclpy)."""
from __future__ import annotations

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import time

import pytest
import yaml

from conftest import ROOT, wait_for

MOCK = ["--ros-args", "--params-file", str(ROOT / "config" / "mocap_bridge.yaml"), "-p", "bridge.type:=mock",
        "-p", "bridge.rate_min_hz:=50.0", "-p", "bridge.rate_max_hz:=150.0"]
MOCK_HZ = 100.0            # libmotioncapture's mock backend (config/mocap_bridge.yaml mock_frequency_hz)
MOCK_Z_M = 0.1             # its default body bee(0, 0, 0.1, identity)


def bee(ros_env, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.update(ros_env)
    return subprocess.run([sys.executable, str(ROOT / "tools" / "bee_cli.py"), *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout_s)


def one_line_error(r: subprocess.CompletedProcess, code: int = 2) -> str:
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    return r.stderr


@pytest.mark.graph
def test_topic_list_echo_hz_and_service_call_against_running_nodes(launch, ros_env):
    launch("bee_control", "mocap_bridge_node", *MOCK, name="mocap_bridge")
    launch("bee_ilc", "ilc_server_node", "--ros-args", "--params-file", str(ROOT / "config" / "ilc.yaml"),
           name="ilc_server")

    def listed():
        r = bee(ros_env, "topic", "list")
        return r.stdout if ("/bee/mocap/pose [geometry_msgs/msg/PoseStamped]" in r.stdout
                            and "/bee/ilc/feedforward [bee_msgs/msg/Feedforward]" in r.stdout) else None
    wait_for(listed, 60.0, "topic list with the pose and feedforward topics", poll_s=0.5)

    r = bee(ros_env, "topic", "echo", "/bee/mocap/pose", "-n", "2")
    assert r.returncode == 0, r.stderr
    docs = [yaml.safe_load(d) for d in r.stdout.split("---\n") if d.strip()]
    assert len(docs) == 2
    for d in docs:
        assert d["header"]["frame_id"] == "world"
        assert d["pose"]["position"]["z"] == pytest.approx(MOCK_Z_M, abs=1e-6)
        assert d["pose"]["orientation"]["w"] == pytest.approx(1.0)
    one_line_error(bee(ros_env, "topic", "echo", "/bee/nothing", "--once", "--timeout-s", "1"))
    r = bee(ros_env, "topic", "echo", "/bee/mocap/pose", "--once", "--field", "pose.position.z")
    assert r.returncode == 0 and yaml.safe_load(r.stdout.split("---")[0]) == pytest.approx(MOCK_Z_M, abs=1e-6), r
    r = bee(ros_env, "topic", "info", "/bee/mocap/pose")
    assert r.returncode == 0 and "Type: geometry_msgs/msg/PoseStamped" in r.stdout and "Publisher count: 1" in r.stdout
    assert "/mocap_bridge  reliability reliable" in r.stdout, r.stdout

    r = bee(ros_env, "topic", "hz", "/bee/mocap/pose", "--duration", "3")
    assert r.returncode == 0, r.stderr
    rates = [float(x) for x in re.findall(r"average rate: ([0-9.]+)", r.stdout)]
    assert rates, r.stdout
    # the mock paces itself at 100 Hz; a loaded machine delays frames but cannot make them faster
    # than its pacing nor slower than half (the bridge's own diagnostics band here: 50-150 Hz)
    assert 0.5 * MOCK_HZ < rates[-1] < 1.2 * MOCK_HZ, r.stdout
    assert re.search(r"min: [0-9.]+s max: [0-9.]+s std dev: [0-9.]+s window: \d+", r.stdout)

    r = bee(ros_env, "service", "list")
    assert "/bee/ilc/compute_feedforward [bee_msgs/srv/ComputeFeedforward]" in r.stdout, r.stdout
    assert "get_parameters" not in r.stdout
    r = bee(ros_env, "service", "call", "/bee/ilc/compute_feedforward", "bee_msgs/srv/ComputeFeedforward",
            "{record_path: no/such/record}", "--timeout-s", "30")
    assert r.returncode == 0, r.stderr
    answer = yaml.safe_load(r.stdout)
    assert answer["request"] == {"record_path": "no/such/record", "flown_iteration": -1,   # the fields' defaults
                                 "hover_gate_s_tau_radps": 0.0}
    assert answer["response"]["accepted"] is False and "no/such/record" in answer["response"]["reason"]
    assert "not available" in one_line_error(
        bee(ros_env, "service", "call", "/bee/nothing", "std_srvs/srv/Trigger", "--timeout-s", "1"), code=1)


@pytest.mark.graph    # the invalid name is refused by rclpy, after init: on the test's own domain
def test_bad_service_requests_are_one_line_exit_2_before_any_discovery(ros_env):
    for bad, says in ((["{record_path: [unclosed"], "not valid YAML"), (["{recordpath: x}"], "no field 'recordpath'"),
                      (["{record_path: 3}"], "'record_path' is a string")):
        assert says in one_line_error(bee(ros_env, "service", "call", "/bee/ilc/compute_feedforward",
                                          "bee_msgs/srv/ComputeFeedforward", *bad))
    assert "has no srv 'Nope'" in one_line_error(
        bee(ros_env, "service", "call", "/bee/ilc/compute_feedforward", "bee_msgs/srv/Nope", "{}"))
    assert "invalid service name" in one_line_error(bee(ros_env, "service", "call", "bad name!", "std_srvs/srv/Trigger"))


def _rows(table: str) -> dict[str, str]:
    """check name (up to its first '(') -> verdict of each table row."""
    out = {}
    for line in table.splitlines():
        m = re.match(r"^(\S.*?)\s{2,}.*\s(PASS|FAIL)$", line)
        if m:
            out[m.group(1).split(" (")[0]] = m.group(2)
    return out


@pytest.mark.graph
def test_preflight_table_and_exit_status_on_a_live_graph(launch, ros_env, tmp_path):
    launch("bee_control", "mocap_bridge_node", *MOCK, name="mocap_bridge")
    # SCHED_FIFO as the lab runs them (config/graphs/sim_realtime.yaml): a loaded machine then slows the loop
    # less (at load 25-50 without it, the controller's rate stayed below 9 kHz for the 90 s below)
    launch("bee_control", "controller_node", "--ros-args", "--params-file", str(ROOT / "config" / "controller.yaml"),
           "-p", "node.realtime:=true", "-p", "rt.fifo_priority:=50", name="controller")
    launch("bee_control", "drive_mapper_node", "--ros-args", "--params-file", str(ROOT / "config" / "mapper.yaml"),
           "-p", "node.realtime:=true", "-p", "node.rt_fifo_priority:=48", name="drive_mapper")
    # thresholds for the mock (100 Hz) on a shared 2-core machine, the records root in tmp; the controller
    # computes its 10 kHz samples whatever the pose rate (blocks at the deadline between poses): 10 % slack
    relaxed = ["--set", "mocap_rate_min_hz=50", "--set", "mocap_rate_max_hz=150", "--set", "mocap_stale_max_s=0.1",
               "--set", "controller_rate_min_hz=9000", "--set", f"records_root={tmp_path / 'records'}"]

    # every row but "commands reach the mapper" can pass here: on 2 shared cores the Python 10 kHz loop misses
    # the 5 ms watchdog now and then (the row that says so); retried because a starved process can miss a window
    must_pass = ("mocap pose rate", "mocap staleness", "controller loop rate", "mapper watchdog", "drive at zero",
                 "disk space for records")

    def ready():
        r = bee(ros_env, "preflight", *relaxed)
        rows = _rows(r.stdout)
        return (r, rows) if all(rows.get(k) == "PASS" for k in must_pass) else None
    r, rows = wait_for(ready, 90.0, f"preflight passing {must_pass}", poll_s=0.5)
    assert "armed, timeout 5.0 ms" in r.stdout and "over" in r.stdout
    assert len(rows) == 7 and r.stdout.rstrip().splitlines()[-1].startswith("preflight: ")
    assert r.returncode == (0 if all(v == "PASS" for v in rows.values()) else 1)

    # the lab's thresholds (500 Hz VICON) fail the 100 Hz mock, and say so; so does a full disk
    strict = bee(ros_env, "preflight", "--set", f"records_root={tmp_path}", "--set", "records_min_free_mb=1000000000")
    assert strict.returncode == 1, strict.stdout
    srows = _rows(strict.stdout)
    assert srows["mocap pose rate"] == "FAIL" and srows["disk space for records"] == "FAIL", strict.stdout
    assert "450-550 Hz" in strict.stdout
    one_line_error(bee(ros_env, "preflight", "--set", "listen_s=0"))
    one_line_error(bee(ros_env, "preflight", "--set", "no_such_threshold=1"))


@pytest.mark.process
def test_bag_info_cli_on_clean_crashed_and_non_bags(tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from bee_record.bag import BagWriter, qos_profile_dict
    w = BagWriter(tmp_path / "flight", flush_period_s=1e9)
    w.add_topic("/bee/mocap/pose", "geometry_msgs/msg/PoseStamped", [qos_profile_dict()])
    for i in range(50):
        w.write("/bee/mocap/pose", serialize_message(PoseStamped()), 10 ** 18 + i * 2_000_000, 10 ** 18)
    w.flush()
    (tmp_path / "crashed").mkdir()
    shutil.copy(w.mcap_path, tmp_path / "crashed" / "crashed_0.mcap")     # what a SIGKILL leaves
    w.close()
    env = {}
    ok = bee(env, "bag", "info", str(tmp_path / "flight"))
    assert ok.returncode == 0, ok.stderr
    assert "Messages:           50" in ok.stdout and "Duration:           0.098000000s" in ok.stdout
    assert "Count: 50 | Serialization Format: cdr" in ok.stdout
    crashed = bee(env, "bag", "info", str(tmp_path / "crashed"))
    assert crashed.returncode == 1 and "no metadata.yaml" in crashed.stdout and "Messages:           50" in crashed.stdout
    one_line_error(bee(env, "bag", "info", str(tmp_path / "nothing")))


@pytest.mark.graph
def test_foxglove_bridge_serves_decodable_pose_messages(launch, ros_env):
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    from websockets.sync.client import connect
    launch("bee_control", "mocap_bridge_node", *MOCK, name="mocap_bridge")
    fox = launch("bee_tools", "foxglove_bridge_node", "--ros-args", "--params-file",
                 str(ROOT / "config" / "foxglove.yaml"), "-p", "bridge.port:=0", name="foxglove_bridge")
    port = int(wait_for(lambda: re.search(r"serving ws://127\.0\.0\.1:(\d+)", fox.output()), 60.0,
                        "the bridge's port in its log").group(1))
    # connect once the pose channel exists, as a user opening a running bridge does (seen once with
    # foxglove-sdk 0.30.3: a subscribe sent right after a channel's first advertisement was refused as
    # "unknown channel"; not reproduced in 3 runs since, nor with the SDK alone)
    wait_for(lambda: "serving /bee/mocap/pose [geometry_msgs/msg/PoseStamped]" in fox.output(), 60.0,
             "the bridge serving the pose topic")
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=30) as ws:
        channel = None
        deadline = time.monotonic() + 60.0
        while channel is None:
            assert time.monotonic() < deadline, "no /bee/mocap/pose channel advertised"
            msg = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(msg, str):
                doc = json.loads(msg)
                if doc.get("op") == "advertise":
                    channel = next((c for c in doc["channels"] if c["topic"] == "/bee/mocap/pose"), None)
        assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
        assert channel["schemaName"] == "geometry_msgs/msg/PoseStamped"
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}))
        decoder = DecoderFactory().decoder_for("cdr", Schema(id=1, name=channel["schemaName"], encoding="ros2msg",
                                                             data=channel["schema"].encode()))
        poses = []
        while len(poses) < 3:
            assert time.monotonic() < deadline, f"only {len(poses)} pose messages"
            msg = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(msg, bytes) and msg[0] == 0x01:          # MessageData
                sub_id, log_time_ns = struct.unpack_from("<IQ", msg, 1)
                assert sub_id == 7 and abs(log_time_ns - time.time_ns()) < 60e9
                poses.append(decoder(msg[13:]))
    for p in poses:
        assert p.header.frame_id == "world"
        assert p.pose.position.z == pytest.approx(MOCK_Z_M, abs=1e-6) and p.pose.orientation.w == pytest.approx(1.0)
