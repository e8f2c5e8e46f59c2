"""The plain cores of ./bee topic | service | bag | preflight: types by name and YAML filling,
message YAML, rate statistics, preflight verdicts, bag info against metadata.yaml and the MCAP file."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import shutil
import statistics

import pytest
import yaml
from rclpy.serialization import serialize_message

from bee_tools import bag_info, msg_types, preflight
from bee_tools.rate import RateWindow, format_stats


# ----------------------------------------------------------------------------- msg_types
def test_resolve_accepts_the_ros2_spellings_and_names_what_is_missing():
    from bee_msgs.srv import ComputeFeedforward
    from geometry_msgs.msg import PoseStamped
    assert msg_types.resolve("geometry_msgs/msg/PoseStamped") is PoseStamped
    assert msg_types.resolve("geometry_msgs/PoseStamped") is PoseStamped
    assert msg_types.resolve("bee_msgs/srv/ComputeFeedforward", "srv") is ComputeFeedforward
    with pytest.raises(msg_types.MsgError, match="no msg 'Posed'.*PoseStamped"):
        msg_types.resolve("geometry_msgs/msg/Posed")
    with pytest.raises(msg_types.MsgError, match="no interface package 'nope_msgs'"):
        msg_types.resolve("nope_msgs/msg/X")
    with pytest.raises(msg_types.MsgError, match="malformed"):
        msg_types.resolve("PoseStamped")
    with pytest.raises(msg_types.MsgError, match="package 'geometry_msgs' has no srv types"):
        msg_types.resolve("geometry_msgs/srv/PoseStamped", "srv")
    with pytest.raises(msg_types.MsgError, match="not a service"):
        msg_types.resolve("bee_msgs/srv/ComputeFeedforward_Request", "srv")


def test_fill_sets_nested_fields_arrays_and_message_sequences():
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    m = msg_types.fill(PoseStamped(), yaml.safe_load(
        "{header: {stamp: {sec: 3, nanosec: 7}, frame_id: world}, pose: {position: {x: 1, z: -0.5}}}"))
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (3, 7, "world")
    assert m.pose.position.x == 1.0 and isinstance(m.pose.position.x, float)
    assert m.pose.position.z == -0.5 and m.pose.orientation.w == 1.0      # untouched: default
    d = msg_types.fill(DiagnosticArray(), {"status": [{"name": "a", "level": 2, "values": [{"key": "k", "value": "v"}]},
                                                      {"name": "b"}]})
    assert [s.name for s in d.status] == ["a", "b"]
    assert d.status[0].level == b"\x02" and d.status[0].values[0].key == "k"
    from bee_msgs.msg import DriveSignal
    ds = msg_types.fill(DriveSignal(), {"voltage_left_v": [1, 2.5], "limit_flags": 32})
    assert list(ds.voltage_left_v) == [1.0, 2.5] and ds.limit_flags == 32


@pytest.mark.parametrize("values, match", [
    ({"pose": {"positon": {"x": 1}}}, r"no field 'pose.positon' \(fields: x, y, z\)|no field 'pose.positon'"),
    ({"pose": {"position": {"x": "one"}}}, r"'pose.position.x' is a double"),
    ({"header": {"stamp": {"sec": 1.5}}}, r"'header.stamp.sec' is a int32 \(integer\)"),
    ({"header": {"stamp": {"nanosec": -1}}}, r"outside \[0, 4294967295\]"),
    ({"header": {"frame_id": 3}}, r"'header.frame_id' is a string"),
    ({"header": 5}, r"'header' is a message"),
])
def test_fill_refuses_bad_values_naming_the_field(values, match):
    from geometry_msgs.msg import PoseStamped
    with pytest.raises(msg_types.MsgError, match=match):
        msg_types.fill(PoseStamped(), values)


def test_fill_refuses_a_list_where_an_array_is_expected_and_bools_for_numbers():
    from bee_msgs.msg import DriveSignal
    with pytest.raises(msg_types.MsgError, match="'voltage_left_v' is a sequence<double>: give a list"):
        msg_types.fill(DriveSignal(), {"voltage_left_v": 3.0})
    with pytest.raises(msg_types.MsgError, match=r"'voltage_left_v\[1\]' is a double"):
        msg_types.fill(DriveSignal(), {"voltage_left_v": [1.0, True]})


@pytest.mark.parametrize("text, ok", [("{record_path: a/b}", True), ("", True), ("{", False),
                                      ("[1, 2]", False), ("just words", False)])
def test_parse_yaml_mapping(text, ok):
    if ok:
        assert isinstance(msg_types.parse_yaml_mapping(text), dict)
    else:
        with pytest.raises(msg_types.MsgError):
            msg_types.parse_yaml_mapping(text)


def test_to_yaml_round_trips_and_shortens_long_arrays_unless_full():
    from bee_msgs.msg import DriveSignal
    m = DriveSignal(sequence=4, dt_s=1e-4, voltage_left_v=[float(i) for i in range(25)],
                    voltage_right_v=[0.1, 0.2], limit_flags=32)
    m.header.frame_id = "x"
    short = yaml.safe_load(msg_types.to_yaml(m))
    assert short["voltage_left_v"][:10] == [float(i) for i in range(10)]
    assert short["voltage_left_v"][10] == "... (15 more, 25 in all)" and len(short["voltage_left_v"]) == 11
    assert short["voltage_right_v"] == [0.1, 0.2] and short["header"]["frame_id"] == "x"
    full = yaml.safe_load(msg_types.to_yaml(m, full=True))
    again = msg_types.fill(DriveSignal(), full)        # what echo prints, service call reads
    assert serialize_message(again) == serialize_message(m)
    assert yaml.safe_load(msg_types.to_yaml(m, field="header.frame_id")) == "x"
    assert yaml.safe_load(msg_types.to_yaml(m, field="header")) == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "x"}
    with pytest.raises(msg_types.MsgError, match="no field 'header.frame' \\(at 'frame'; fields there: stamp, frame_id"):
        msg_types.to_yaml(m, field="header.frame")
    nan = yaml.safe_load(msg_types.to_yaml(DriveSignal(dt_s=math.nan)))
    assert math.isnan(nan["dt_s"])


# ----------------------------------------------------------------------------- rate
def test_rate_window_matches_independent_statistics_and_keeps_only_the_window():
    times = [0.0, 0.010, 0.021, 0.030, 0.042, 0.050]
    w = RateWindow(window=100)
    for t in times:
        w.add(t)
    periods = [b - a for a, b in zip(times, times[1:])]
    s = w.stats()
    assert s.rate_hz == pytest.approx(1.0 / statistics.mean(periods), rel=1e-12)
    assert (s.min_s, s.max_s) == (pytest.approx(min(periods)), pytest.approx(max(periods)))
    assert s.std_s == pytest.approx(statistics.pstdev(periods), rel=1e-9)
    w3 = RateWindow(window=3)
    for t in times:
        w3.add(t)
    assert w3.stats().periods == 2 and w3.stats().rate_hz == pytest.approx(2 / (0.050 - 0.030))


def test_rate_window_edge_cases():
    w = RateWindow(window=10)
    assert w.stats() is None and format_stats(None) == "no new messages"
    w.add(1.0)
    assert w.stats() is None
    w.add(1.0)
    assert w.stats() is None                          # zero elapsed time: no rate
    with pytest.raises(ValueError, match="must not decrease"):
        w.add(0.5)
    with pytest.raises(ValueError, match="window"):
        RateWindow(1)
    w = RateWindow(10)
    w.add(0.0)
    w.add(0.5)
    assert format_stats(w.stats()).startswith("average rate: 2.000\n\tmin: 0.500000s max: 0.500000s")


# ----------------------------------------------------------------------------- preflight
def _good(p: preflight.PreflightParams) -> preflight.Measurements:
    from bee_tools.rate import RateStats
    return preflight.Measurements(
        listen_s=3.0, mocap_count=1500, mocap_rate=RateStats(500.0, 0.0019, 0.0021, 1e-5, 1499),
        mocap_stale_s=0.004, controller_rate_hz=9990.0, controller_seen=True, mapper_realtime=True,
        mapper_watchdog_timeout_s=0.005, drive_count=30000, drive_min_v=150.0, drive_max_v=150.0,
        drive_zero_v=150.0, drive_watchdog_blocks=0, records_path="runs/flights", free_bytes=5 * 10 ** 9)


def test_preflight_all_pass_then_each_fault_fails_its_own_row():
    import dataclasses
    from bee_tools.rate import RateStats
    p = preflight.PreflightParams()
    rows = preflight.verdicts(_good(p), p)
    assert len(rows) == 7 and all(r.ok for r in rows)
    assert preflight.format_table(rows).endswith("preflight: PASS")
    faults = {
        0: dict(mocap_rate=RateStats(100.0, 0.009, 0.011, 1e-4, 299)),
        1: dict(mocap_stale_s=0.5),
        2: dict(controller_rate_hz=3300.0),
        3: dict(mapper_realtime=False),
        4: dict(drive_max_v=150.2),
        5: dict(drive_watchdog_blocks=3),
        6: dict(free_bytes=10 ** 8),
    }
    for row, change in faults.items():
        got = preflight.verdicts(dataclasses.replace(_good(p), **change), p)
        assert [i for i, r in enumerate(got) if not r.ok] == [row], (change, got)
    table = preflight.format_table(preflight.verdicts(dataclasses.replace(_good(p), mapper_realtime=False), p))
    assert "FAIL (1 of 7 checks)" in table and "not armed" in table


def test_preflight_nothing_heard_is_a_fail_on_every_row():
    p = preflight.PreflightParams()
    rows = preflight.verdicts(preflight.Measurements(listen_s=3.0), p)
    assert not any(r.ok for r in rows)
    assert "no /diagnostics" in rows[2].value and "not readable" in rows[3].value
    assert "no /bee/drive message" in rows[4].value


def test_preflight_watchdog_too_slow_and_thresholds_from_file(tmp_path):
    import dataclasses
    p = preflight.PreflightParams()
    slow = dataclasses.replace(_good(p), mapper_watchdog_timeout_s=0.05)
    assert not preflight.verdicts(slow, p)[3].ok
    f = tmp_path / "pf.yaml"
    f.write_text("preflight:\n  ros__parameters:\n    preflight:\n      mocap_rate_min_hz: 90\n")
    q = preflight.load_params(f, {"mocap_rate_max_hz": 110.0})
    assert (q.mocap_rate_min_hz, q.mocap_rate_max_hz, q.listen_s) == (90.0, 110.0, p.listen_s)
    with pytest.raises(ValueError, match="preflight.mocap_rat"):
        preflight.load_params(f, {"mocap_rat": 1.0})
    with pytest.raises(ValueError, match="outside the allowed range"):
        preflight.load_params(None, {"listen_s": 0.0})
    assert preflight.load_params(preflight_config()) == preflight.PreflightParams()


def preflight_config():
    from conftest import ROOT
    return ROOT / "config" / "preflight.yaml"


def test_existing_parent(tmp_path):
    assert preflight.existing_parent(tmp_path / "a" / "b") == tmp_path


# ----------------------------------------------------------------------------- bag info
def _write_bag(path, n_pose=30, n_status=3, close=True, crash_copy=None):
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import String
    from bee_record.bag import BagWriter, qos_profile_dict
    w = BagWriter(path, flush_period_s=1e9)
    w.add_topic("/pose", "geometry_msgs/msg/PoseStamped", [qos_profile_dict()])
    w.add_topic("/status", "std_msgs/msg/String", [qos_profile_dict()])
    t0 = 1_700_000_000_000_000_000
    for i in range(n_pose):
        w.write("/pose", serialize_message(PoseStamped()), t0 + i * 2_000_000, t0)
    for i in range(n_status):
        w.write("/status", serialize_message(String(data=str(i))), t0 + i * 1_000_000 + 1, t0)
    if crash_copy is not None:
        w.flush()
        crash_copy.mkdir()
        shutil.copy(w.mcap_path, crash_copy / f"{crash_copy.name}_0.mcap")
    if close:
        w.close({"flight_id": "f1"})
    return t0


def test_bag_info_of_a_clean_bag_agrees_with_both_sources(tmp_path):
    t0 = _write_bag(tmp_path / "b")
    info = bag_info.inspect(tmp_path / "b")
    assert info.ok and info.metadata is not None and not info.crashed_files
    assert {t.name: t.count for t in info.mcap.topics.values()} == {"/pose": 30, "/status": 3}
    assert info.metadata.start_ns == t0 and info.metadata.duration_ns == 29 * 2_000_000
    text = bag_info.format_info(info)
    assert "Messages:           33" in text and "Duration:           0.058000000s" in text
    assert "Topic: /pose   | Type: geometry_msgs/msg/PoseStamped | Count: 30 | Serialization Format: cdr" in text
    assert "agree" in text and info.custom_data["flight_id"] == "f1"
    assert bag_info.inspect(tmp_path / "b" / "b_0.mcap").mcap.message_count == 33   # a bare .mcap file


def test_bag_info_reports_a_crashed_record_counted_by_scanning(tmp_path):
    _write_bag(tmp_path / "b", crash_copy=tmp_path / "crashed")
    info = bag_info.inspect(tmp_path / "crashed")
    assert not info.ok and info.metadata is None and "crashed_0.mcap" in info.crashed_files
    assert {t.name: t.count for t in info.mcap.topics.values()} == {"/pose": 30, "/status": 3}
    text = bag_info.format_info(info)
    assert "no metadata.yaml" in text and "crashed recorder" in text and "bee_record.bag_recover" in text
    torn = tmp_path / "torn"
    torn.mkdir()
    data = (tmp_path / "crashed" / "crashed_0.mcap").read_bytes()
    (torn / "torn_0.mcap").write_bytes(data[:len(data) // 2])           # the chunk cut short
    t = bag_info.inspect(torn)
    assert t.mcap.message_count < 33 and "inside a record" in t.crashed_files["torn_0.mcap"]


def test_bag_info_names_every_disagreement_of_metadata_and_mcap(tmp_path):
    _write_bag(tmp_path / "b")
    meta_path = tmp_path / "b" / "metadata.yaml"
    doc = yaml.safe_load(meta_path.read_text())
    info = doc["rosbag2_bagfile_information"]
    info["topics_with_message_count"][0]["message_count"] = 31
    info["topics_with_message_count"][1]["topic_metadata"]["type"] = "std_msgs/msg/Int32"
    info["duration"]["nanoseconds"] += 5
    meta_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    problems = bag_info.inspect(tmp_path / "b").problems
    assert any("/pose: metadata.yaml says 31 messages, the MCAP file holds 30" in p for p in problems)
    assert any("/status: metadata.yaml type std_msgs/msg/Int32" in p for p in problems)
    assert any("message_count 33 is not the sum" in p for p in problems)
    assert any(p.startswith("time range") for p in problems)
    assert len(problems) == 4


@pytest.mark.parametrize("make, match", [
    (lambda d: None, "does not exist"),
    (lambda d: d.mkdir(), "no .mcap file and no metadata.yaml"),
    (lambda d: (d.mkdir(), (d / "d_0.mcap").write_bytes(b"not mcap")), "not an MCAP file"),
])
def test_bag_info_refuses_what_is_no_bag(tmp_path, make, match):
    d = tmp_path / "d"
    make(d)
    with pytest.raises(bag_info.BagInfoError, match=match):
        bag_info.inspect(d)


# ----------------------------------------------------------------------------- foxglove bridge core, optional nodes
def test_bridge_topic_selection_and_throttle():
    from bee_tools.foxglove_node import Throttle, select_topics, topic_set
    available = {"/a": ["x/msg/A"], "/b": ["x/msg/B"], "/rosout": ["r/msg/L"], "/two": ["x/msg/A", "x/msg/B"]}
    exclude = topic_set("/rosout")
    assert select_topics(available, set(), exclude, set()) == [("/a", "x/msg/A"), ("/b", "x/msg/B")]
    assert select_topics(available, topic_set("b, /rosout"), exclude, set()) == [("/b", "x/msg/B")]
    assert select_topics(available, set(), exclude, {"/a"}) == [("/b", "x/msg/B")]
    t = Throttle(100.0)                     # 10 ms
    sent = [now for now in range(0, 100_000_000, 1_000_000) if t.allow(now)]   # 1 kHz for 100 ms
    assert sent == list(range(0, 100_000_000, 10_000_000))
    assert all(Throttle(0.0).allow(n) for n in (0, 0, 1))


def test_optional_graph_nodes_start_only_when_enabled(tmp_path):
    from bee_common.graph_runner import GraphError, load_graph
    from conftest import ROOT
    for g in ("hardware", "sim_realtime", "sim_lockstep"):
        _, specs = load_graph(ROOT / "config" / "graphs" / f"{g}.yaml")
        assert "foxglove_bridge" not in [s.name for s in specs]
        _, specs = load_graph(ROOT / "config" / "graphs" / f"{g}.yaml", enable=["foxglove_bridge"])
        fox = next(s for s in specs if s.name == "foxglove_bridge")
        assert fox.package == "bee_tools" and fox.required is False
    with pytest.raises(GraphError, match=r"--enable names node\(s\) not in the graph: \['nope'\]"):
        load_graph(ROOT / "config" / "graphs" / "hardware.yaml", enable=["nope"])
    bad = tmp_path / "g.yaml"
    bad.write_text("nodes:\n  - {name: a, package: p, executable: e, enabled: maybe}\n")
    with pytest.raises(GraphError, match="'enabled' must be true or false"):
        load_graph(bad)


def test_foxglove_layout_file_is_the_generated_one_and_plots_existing_fields():
    import json
    import re
    from conftest import ROOT
    from bee_tools import foxglove_layout
    text = (ROOT / "config" / "foxglove_layout.json").read_text()
    assert text == foxglove_layout.layout_json(), "run python -m bee_tools.foxglove_layout config/foxglove_layout.json"

    def values(node):
        if isinstance(node, dict):
            for k, v in node.items():
                if k == "value" and isinstance(v, str):
                    yield v
                yield from values(v)
        elif isinstance(node, list):
            for v in node:
                yield from values(v)
    plotted = set(values(json.loads(text)))
    assert plotted == {f"{t}.{f}" for t, f in foxglove_layout.MESSAGE_PATHS.values()}
    for topic, field in foxglove_layout.MESSAGE_PATHS.values():
        msg = msg_types.resolve(foxglove_layout.TOPIC_TYPES[topic])()
        for part in field.split("."):
            m = re.fullmatch(r"(\w+)(\[\d+\])?", part)
            assert m.group(1) in msg.get_fields_and_field_types(), (topic, field)
            msg = getattr(msg, m.group(1))
    doc = (ROOT / "docs" / "interfaces.md").read_text()
    for topic, type_name in foxglove_layout.TOPIC_TYPES.items():
        assert f"`{topic}` | {type_name.replace('/msg/', '/')}" in doc    # the graph's topics and types


def _sleeper_package(tmp_path, monkeypatch) -> None:
    """An installed package 'fakepkg' whose executable 'sleeper' sleeps 30 s (graphs of plain processes)."""
    prefix = tmp_path / "prefix"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "fakepkg").write_text("")
    exe = prefix / "lib" / "fakepkg" / "sleeper"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\nexec sleep 30\n")
    exe.chmod(0o755)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))


def _sleeper_graph(tmp_path, monkeypatch, nodes: str):
    """A started Graph of sleepers from the node lines ``nodes`` (its output in tmp_path/out.txt)."""
    from bee_common.graph_runner import Graph, load_graph
    _sleeper_package(tmp_path, monkeypatch)
    g = tmp_path / "g.yaml"
    g.write_text("nodes:\n" + nodes)
    _, specs = load_graph(g)
    graph = Graph(specs, tmp_path, out=open(tmp_path / "out.txt", "w"))
    graph.start()
    return graph


def _refused(tmp_path, key: str, bads, message: str) -> None:
    from bee_common.graph_runner import GraphError, load_graph
    g = tmp_path / "bad.yaml"
    for bad in bads:
        g.write_text(f"nodes:\n  - {{name: a, package: fakepkg, executable: sleeper, {key}: {bad}}}\n")
        with pytest.raises(GraphError, match=message):
            load_graph(g)


@pytest.mark.process
def test_graph_nodes_run_at_their_niceness_and_bad_values_are_refused(tmp_path, monkeypatch):
    graph = _sleeper_graph(tmp_path, monkeypatch, "  - {name: chain, package: fakepkg, executable: sleeper}\n"
                           "  - {name: recorder, package: fakepkg, executable: sleeper, nice: 7}\n")
    try:
        own = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, graph.procs["chain"].pid) == own
        assert os.getpriority(os.PRIO_PROCESS, graph.procs["recorder"].pid) == 7   # absolute (setpriority), whatever the runner runs at
    finally:
        graph.stop(timeout_s=5.0)
    _refused(tmp_path, "nice", ("-1", "20", "high", "true"), "'nice' must be an integer 0-19")


@pytest.mark.process
def test_graph_nodes_get_their_fifo_priority_or_run_normally_and_say_so(tmp_path, monkeypatch):
    graph = _sleeper_graph(tmp_path, monkeypatch, "  - {name: chain, package: fakepkg, executable: sleeper, fifo: 3}\n"
                           "  - {name: recorder, package: fakepkg, executable: sleeper}\n")
    try:
        chain, rec = graph.procs["chain"].pid, graph.procs["recorder"].pid
        assert os.sched_getscheduler(rec) == os.sched_getscheduler(0)     # unchanged without 'fifo'
        # may a child of this process use SCHED_FIFO at all? (root in CI; an rtprio limit elsewhere)
        code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(3))"
        allowed = subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0
        if allowed:
            assert os.sched_getscheduler(chain) == os.SCHED_FIFO and os.sched_getparam(chain).sched_priority == 3
        else:
            assert os.sched_getscheduler(chain) == os.sched_getscheduler(0)
            assert "SCHED_FIFO 3 refused" in (tmp_path / "out.txt").read_text()
    finally:
        graph.stop(timeout_s=5.0)
    _refused(tmp_path, "fifo", ("-1", "100", "high", "true"), "'fifo' must be an integer 0-99")
