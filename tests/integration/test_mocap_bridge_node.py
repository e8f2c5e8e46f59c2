"""mocap_bridge_node over DDS with the real libmotioncapture: its mock backend (poses, stamps, units,
rate, occlusions on /diagnostics) and an unreachable VICON server (bounded, named failure)."""
from __future__ import annotations

import pytest
import math
import socket
import statistics
import time

from conftest import ROOT, wait_for

pytestmark = pytest.mark.graph   # every test here starts node processes over DDS

LATENCY_S = 0.25  # large, so a stamp without (or with twice) the latency cannot pass
QW, QX, QY, QZ = 0.7302967433, 0.1825741858, -0.3651483717, 0.5477225575
BODIES = f"bee(0.05,-0.02,0.1,{QW},{QX},{QY},{QZ});other(1,2,3,1,0,0,0)"


def bridge(launch, *overrides: str):
    args = ["--ros-args", "--params-file", str(ROOT / "config" / "mocap_bridge.yaml")]
    for o in overrides:
        args += ["-p", f"bridge.{o}"]
    return launch("bee_control", "mocap_bridge_node", *args, name="mocap_bridge")


def diagnostics_probe(node):
    from diagnostic_msgs.msg import DiagnosticArray
    got = []

    def on_diag(msg):
        for st in msg.status:
            if st.name == "mocap_bridge":
                got.append((st.level[0] if isinstance(st.level, bytes) else st.level, st.message,
                            {kv.key: kv.value for kv in st.values}))
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    return got


def test_mock_poses_arrive_in_metres_xyzw_with_capture_stamps(launch, rclpy_node):
    from geometry_msgs.msg import PoseStamped
    from bee_common.qos import STREAM_QOS
    poses = []
    rclpy_node.create_subscription(PoseStamped, "/bee/mocap/pose",
                                   lambda m: poses.append((time.time_ns(), m)), STREAM_QOS)
    diags = diagnostics_probe(rclpy_node)
    proc = bridge(launch, "type:=mock", f"rigid_bodies:={BODIES}", f"system_latency_s:={LATENCY_S}",
                  "rate_min_hz:=50.0", "rate_max_hz:=150.0", "frame_id:=vicon_world")
    wait_for(lambda: len(poses) >= 200, 60.0, "200 poses on /bee/mocap/pose", spin=rclpy_node.spin_once)
    wait_for(lambda: any(d[2].get("poses_total", "0") != "0" for d in diags), 30.0,
             "a /diagnostics status with poses", spin=rclpy_node.spin_once)

    _, m = poses[-1]
    assert m.header.frame_id == "vicon_world"
    p, q = m.pose.position, m.pose.orientation
    assert math.isclose(p.x, 0.05, abs_tol=1e-7) and math.isclose(p.y, -0.02, abs_tol=1e-7)
    assert math.isclose(p.z, 0.1, abs_tol=1e-7)
    for got, want in zip((q.x, q.y, q.z, q.w), (QX, QY, QZ, QW)):  # mock wxyz -> message xyzw
        assert math.isclose(got, want, abs_tol=1e-6)

    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for _, m in poses]
    lags_s = [(rx - st) * 1e-9 for (rx, _), st in zip(poses, stamps)]
    # stamp = arrival in the bridge - latency, and arrival precedes receipt here
    assert min(lags_s) >= LATENCY_S
    assert statistics.median(lags_s) - LATENCY_S < 0.05
    intervals_s = [(b - a) * 1e-9 for a, b in zip(stamps, stamps[1:])]
    assert min(intervals_s) > 0.0  # one pose per library frame, in order
    assert statistics.median(intervals_s) >= 0.0095  # the mock sleeps 10 ms per frame
    rate_hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
    level, message, values = [d for d in diags if d[2].get("poses_total", "0") != "0"][-1]
    print(f"\nmock rate from stamps {rate_hz:.1f} Hz; bridge diagnostics: {message}; "
          f"pose_rate_hz {values['pose_rate_hz']}, hand-off mean {values['handoff_mean_us']} us, "
          f"max {values['handoff_max_us']} us; receipt - stamp - latency median "
          f"{(statistics.median(lags_s) - LATENCY_S) * 1e3:.2f} ms")
    assert values["occluded_total"] == "0" and values["connected"] == "True"
    assert proc.proc.poll() is None


def test_occluded_subject_publishes_nothing_counts_and_warns(launch, rclpy_node):
    from geometry_msgs.msg import PoseStamped
    from bee_common.qos import STREAM_QOS
    poses = []
    rclpy_node.create_subscription(PoseStamped, "/bee/mocap/pose", poses.append, STREAM_QOS)
    diags = diagnostics_probe(rclpy_node)
    proc = bridge(launch, "type:=mock", "rigid_bodies:=other(1,2,3,1,0,0,0)")  # no 'bee' in the scene
    wait_for(lambda: any(int(d[2].get("occluded_total", "0")) >= 50 for d in diags), 60.0,
             "/diagnostics counting occluded frames", spin=rclpy_node.spin_once)
    level, message, values = [d for d in diags if int(d[2].get("occluded_total", "0")) >= 50][-1]
    assert poses == []
    assert values["frames_total"] == values["occluded_total"] and values["poses_total"] == "0"
    assert level == 2 and "no pose of 'bee'" in message
    out = wait_for(lambda: "outside [450, 550] Hz" in proc.output() and proc.output(), 30.0,
                   "the rate band warning in the log")
    assert "subject 'bee' not tracked" in out and "it tracks: other" in out


def test_unreachable_vicon_server_exits_nonzero_naming_host_and_port(launch):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = bridge(launch, "type:=vicon", "hostname:=127.0.0.1", f"port:={port}", "connect_timeout_s:=2.0")
    code = proc.wait_exit(60.0)
    assert code == 3
    assert f"cannot reach vicon server at 127.0.0.1:{port} within 2 s" in proc.output()
