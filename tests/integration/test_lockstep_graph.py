"""The simulated flight graph over real DDS: determinism, hover quality, zero-loss records, crash safety."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from conftest import ROOT, assert_record_on_one_clock, wait_for

from bee_record.bag_read import open_bag
from bee_experiments.session import Session, SessionParams

pytestmark = pytest.mark.graph   # every test here starts node processes over DDS

SETPOINT = (0.0, 0.0, 0.08)
WINDOW_S = 0.004          # config/sim.yaml: 40 samples
STATE_PERIOD_S = 0.002    # ControllerState at 500 Hz
MOCAP_PERIOD_S = 0.002


def _hover(out, flight_id, seed, duration_s, scatter_m=0.003, **kw):
    with Session(ROOT, out, SessionParams(), log=lambda *_: None, **kw) as s:
        return s.flight(flight_id, "hover", setpoint=SETPOINT, start_m=SETPOINT, duration_s=duration_s,
                        seed=seed, scatter_m=scatter_m, linger_s=0.0)


def _payloads(bag_dir, topic):
    return [m.data for m in open_bag(bag_dir).messages([topic])]


def _samples(bag_dir, topic, cls, field):
    from rclpy.serialization import deserialize_message
    out = []
    for d in _payloads(bag_dir, topic):
        out += list(getattr(deserialize_message(d, cls), field))
    return out


def test_same_seed_same_bytes_other_seed_differs_window_length_does_not_matter(ros_env, tmp_path):
    from bee_msgs.msg import DriveSignal, WrenchBlock
    a = _hover(tmp_path / "a", "det/flight", seed=5, duration_s=0.6)
    b = _hover(tmp_path / "b", "det/flight", seed=5, duration_s=0.6)
    c = _hover(tmp_path / "c", "det/flight", seed=6, duration_s=0.6)
    for topic in ("/bee/truth/odom", "/bee/mocap/pose", "/bee/control/wrench", "/bee/drive"):
        pa, pb, pc = (_payloads(x.record_path, topic) for x in (a, b, c))
        assert len(pa) > 100
        assert pa == pb, (f"{topic}: same seed, different payloads ({len(pa)} vs {len(pb)} messages, "
                          f"first difference at {next(i for i, (x, y) in enumerate(zip(pa + [b''], pb + [b''])) if x != y)})")
        assert pa != pc, f"{topic}: different seeds, identical payloads"
    # a 2 ms window (one mocap period) flies the same flight as the default 4 ms one: the same
    # poses, the same 10 kHz command and drive samples, the truth of every 4 ms window start
    w20 = _hover(tmp_path / "w20", "det/flight", seed=5, duration_s=0.6,
                 node_overrides={"plant_simulator": {"sim.window_steps": 20}})
    assert len(_payloads(w20.record_path, "/bee/sim/tick")) == 2 * len(_payloads(a.record_path, "/bee/sim/tick"))
    assert _payloads(w20.record_path, "/bee/mocap/pose") == _payloads(a.record_path, "/bee/mocap/pose")
    for topic, cls, field in (("/bee/control/wrench", WrenchBlock, "thrust_n"),
                              ("/bee/control/wrench", WrenchBlock, "torque_y_n_m"),
                              ("/bee/drive", DriveSignal, "voltage_left_v"),
                              ("/bee/drive", DriveSignal, "voltage_right_v")):
        sa, sw = _samples(a.record_path, topic, cls, field), _samples(w20.record_path, topic, cls, field)
        assert len(sa) == 6000 and sa == sw, f"{topic} {field} differs with a 2 ms window"
    assert set(_payloads(a.record_path, "/bee/truth/odom")) <= set(_payloads(w20.record_path, "/bee/truth/odom"))
    for o in (a, b, c, w20):     # every record on the wall clock, latched feedforward included
        assert_record_on_one_clock(o.record_path, o.wall_s)


def test_hover_10s_rms_and_every_sample_recorded(ros_env, tmp_path):
    from rclpy.serialization import deserialize_message
    from bee_msgs.msg import MocapSync
    from bee_ilc import flight_data
    from bee_experiments import report
    duration = 10.0
    o = _hover(tmp_path, "hover/flight", seed=3, duration_s=duration)
    assert o.outcome == "timeout", o          # flew the whole duration (no crash, no abort)
    rec = flight_data.read_flight(o.record_path)
    t = rec.mocap_t_s - rec.mocap_t_s[0]
    rms = report.rms_per_axis(t, rec.mocap_pos, np.array(SETPOINT), t_from_s=2.0)
    print(f"hover RMS after 2 s: X {rms[0] * 1e3:.2f} Y {rms[1] * 1e3:.2f} Z {rms[2] * 1e3:.2f} mm")
    assert np.linalg.norm(rms) <= 5e-3
    # zero loss: every window of the lockstep chain is in the record exactly once
    counts = open_bag(o.record_path).counts()
    windows = int(round(duration / WINDOW_S))
    for topic in ("/bee/sim/tick", "/bee/sim/mocap_sync", "/bee/control/wrench", "/bee/drive"):
        assert counts[topic] == windows, (topic, counts[topic], windows)
    assert counts["/bee/control/state"] == int(round(duration / STATE_PERIOD_S))
    assert counts["/bee/truth/odom"] == windows + 1          # + the final state at the end
    syncs = [deserialize_message(d, MocapSync) for d in _payloads(o.record_path, "/bee/sim/mocap_sync")]
    assert counts["/bee/mocap/pose"] == sum(len(s.capture_stamps) for s in syncs)
    assert counts["/bee/mocap/pose"] > 0.9 * duration / MOCAP_PERIOD_S     # ~1 % dropouts at 500 Hz


def test_recorder_killed_mid_flight_leaves_a_recoverable_record(ros_env, tmp_path):
    from bee_record.bag_recover import recover
    from rosbags.rosbag2 import Reader
    with Session(ROOT, tmp_path, SessionParams(), log=lambda *_: None) as s:
        for spec in s.graph.specs:
            if spec.name == "flight_recorder":
                spec.required = False
        c = s.client
        c.set_mode("hover", SETPOINT, alive=s.alive)
        bag = c.start_recording("crash/flight", alive=s.alive)
        from bee_msgs.srv import StartFlight
        req = StartFlight.Request(flight_id="crash/flight", seed=1, duration_s=3.0, linger_s=0.0)
        req.start_position_m.z = SETPOINT[2]
        assert c.start_flight(req, alive=s.alive).accepted
        mcap = os.path.join(bag, os.path.basename(bag) + "_0.mcap")
        # kill once a few flushes have reached the file (flush period 0.25 s of log time)
        c.spin_until(lambda: os.path.getsize(mcap) > 200_000, 60, "record data on disk")
        os.killpg(s.graph.procs["flight_recorder"].pid, signal.SIGKILL)
        s.graph.procs["flight_recorder"].wait(10)
    assert not os.path.exists(os.path.join(bag, "metadata.yaml"))
    report = recover(bag)
    assert report.messages_recovered["/bee/drive"] > 50
    with Reader(bag) as r:
        n = sum(1 for _ in r.messages())
    assert n == sum(report.messages_recovered.values())


def test_a_second_graph_on_the_domain_is_refused_by_name(launch, rclpy_node, ros_env):
    """Another graph's controller on our ROS_DOMAIN_ID would answer our ticks too: refuse the domain."""
    from bee_experiments.flight_client import FlightClient, FlightGraphError
    strays = [launch("bee_control", "controller_node", "--ros-args",
                     "--params-file", str(ROOT / "config" / "controller.yaml"), "-p", "use_sim_time:=true",
                     "-r", "__node:=controller") for _ in range(2)]
    wait_for(lambda: [n for n, _ in rclpy_node.get_node_names_and_namespaces()].count("controller") == 2,
             30, "both controllers listed", spin=rclpy_node.spin_once)
    client = FlightClient(context=rclpy_node.context)
    try:
        with pytest.raises(FlightGraphError, match=r"/controller appear more than once on ROS_DOMAIN_ID "
                                                   + ros_env["ROS_DOMAIN_ID"]):
            client.check_domain_is_ours(["controller"], timeout_s=2.0, connect_timeout_s=30.0, settle_s=5.0)
        strays[1].proc.terminate()
        strays[1].proc.wait(30)
        # once the second one has left the graph, the domain is accepted
        client.check_domain_is_ours(["controller"], timeout_s=30.0, connect_timeout_s=30.0, settle_s=0.5)
    finally:
        client.close()
    assert strays[0].proc.poll() is None            # detected, not touched


def _armed_reason(bag_dir):
    from rclpy.serialization import deserialize_message
    from bee_msgs.msg import FlightEvent
    evs = [deserialize_message(d, FlightEvent) for d in _payloads(bag_dir, "/bee/flight/event")]
    return next(e.reason for e in evs if e.kind == FlightEvent.ARMED)


def _fly_session(out, flights, repair_seed=0, **kw):
    with Session(ROOT, out, SessionParams(), log=lambda *_: None, **kw) as s:
        s.repair_seed = repair_seed
        return [s.flight(fid, "hover", setpoint=SETPOINT, start_m=SETPOINT, duration_s=0.4, seed=5,
                         scatter_m=0.003, linger_s=0.0) for fid in flights]


def test_repair_redraws_the_robot_reproducibly_and_drift_moves_it_between_flights(ros_env, tmp_path):
    """Sec. 5.6: a repaired robot (StartFlight.repair_seed) is a function of its seed, so a resumed
    campaign flies the same one; sim.drift_between_flights changes it before every later flight."""
    (r1,) = _fly_session(tmp_path / "r1", ["rep/flight"], repair_seed=77)
    (r2,) = _fly_session(tmp_path / "r2", ["rep/flight"], repair_seed=77)
    plain, drifted = _fly_session(tmp_path / "d", ["rep/flight", "rep/next"],
                                  node_overrides={"plant_simulator": {"sim.drift_between_flights": True}})
    assert "robot repaired (seed 77): gain errors (" in _armed_reason(r1.record_path)
    assert _payloads(r1.record_path, "/bee/truth/odom") == _payloads(r2.record_path, "/bee/truth/odom")
    assert _payloads(plain.record_path, "/bee/truth/odom") != _payloads(r1.record_path, "/bee/truth/odom")
    assert "robot" not in _armed_reason(plain.record_path)            # the first flight: as configured
    assert "robot drifted: gain errors (" in _armed_reason(drifted.record_path)


def test_a_graph_joining_during_a_session_stops_the_next_flight(launch, rclpy_node, ros_env, tmp_path):
    """check_domain_is_ours watches only at start-up: a graph discovered later is refused before the
    next flight, by name, instead of answering our ticks."""
    from bee_experiments.flight_client import FlightGraphError
    with Session(ROOT, tmp_path / "s", SessionParams(), log=lambda *_: None) as s:
        first = s.flight("join/first", "hover", setpoint=SETPOINT, start_m=SETPOINT, duration_s=0.2, seed=1)
        assert first.outcome == "timeout"
        launch("bee_control", "controller_node", "--ros-args", "--params-file", str(ROOT / "config" / "controller.yaml"),
               "-p", "use_sim_time:=true", "-r", "__node:=controller")
        wait_for(lambda: [n for n, _ in rclpy_node.get_node_names_and_namespaces()].count("controller") == 2,
                 30, "the second controller listed", spin=rclpy_node.spin_once)
        wait_for(lambda: "/controller" in s.client.duplicate_nodes(), 30, "the session to see it",
                 spin=lambda: s.client.executor.spin_once(timeout_sec=0.05))
        with pytest.raises(FlightGraphError, match=r"/controller appear more than once on ROS_DOMAIN_ID "
                                                   + ros_env["ROS_DOMAIN_ID"]):
            s.flight("join/second", "hover", setpoint=SETPOINT, start_m=SETPOINT, duration_s=0.2, seed=2)



def test_the_simulator_holds_the_lockstep_for_a_lagging_recorder(ros_env, rclpy_node, tmp_path):
    """The recorder reports the SimTick window it has written (/bee/recorder/progress); the simulator
    runs at most sim.recorder_max_lag_windows (25) ahead of it, so a recorder slowed down on a loaded
    machine cannot fall behind by the streams' KEEP_LAST depth (200) and lose messages. Here the test
    plays the recorder: its progress for the flight holds the simulator after window 25."""
    from bee_msgs.msg import FlightEvent, RecorderProgress, SimTick
    from bee_msgs.srv import StartFlight
    from bee_common.qos import EVENT_QOS, STREAM_QOS
    windows = []
    rclpy_node.create_subscription(SimTick, "/bee/sim/tick", lambda m: windows.append(m.window), STREAM_QOS)
    pub = rclpy_node.create_publisher(RecorderProgress, "/bee/recorder/progress", EVENT_QOS)
    spin = lambda: rclpy_node.spin_once(timeout_sec=0.01)  # noqa: E731
    with Session(ROOT, tmp_path, SessionParams(), log=lambda *_: None,
                 node_overrides={"plant_simulator": {"sim.recorder_wait_s": 60.0}}) as s:
        wait_for(lambda: pub.get_subscription_count() >= 1, 30, "the simulator's progress subscription", spin=spin)
        c = s.client
        c.set_mode("hover", SETPOINT, alive=s.alive)
        pub.publish(RecorderProgress(flight_id="bp/flight", window=0))
        req = StartFlight.Request(flight_id="bp/flight", seed=1, duration_s=0.5, linger_s=0.0)
        req.start_position_m.z = SETPOINT[2]
        first = len(c.events)
        assert c.start_flight(req, alive=s.alive).accepted
        wait_for(lambda: windows and windows[-1] >= 25, 60, "the flight to reach window 25", spin=spin)
        t_end = time.monotonic() + 1.0          # ~150 windows of wall time at the graph's speed
        while time.monotonic() < t_end:         # bounded observation: nothing may happen in it
            spin()
        assert max(windows) == 25, windows[-5:]
        pub.publish(RecorderProgress(flight_id="bp/flight", window=1000))
        c.spin_until(lambda: any(e.kind == FlightEvent.ENDED for e in c.events[first:]), 60, "flight end", s.alive)
        wait_for(lambda: windows[-1] == 124, 30, "the last window's tick", spin=spin)   # 0.5 s / 4 ms
    assert windows == sorted(windows) and len(set(windows)) == len(windows)
