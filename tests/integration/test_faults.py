"""Fault injection in the lockstep graph: kill -9 a node mid-flight (the recorder's own case is in
test_lockstep_graph.py, the controller under the real-time watchdog in test_realtime.py)."""
from __future__ import annotations

import hashlib
import os
import signal

import pytest

from conftest import ROOT

from bee_common.graph_runner import GraphError
from bee_experiments.session import Session, SessionParams

pytestmark = pytest.mark.graph

SETPOINT = (0.0, 0.0, 0.08)


def _tree_digest(d):
    h = hashlib.sha256()
    for p in sorted(d.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(d)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("victim", ["plant_simulator", "mocap_emulator", "drive_mapper", "ilc_server"])
def test_a_node_killed_mid_flight_is_named_its_record_stays_readable_and_the_ilc_state_is_unchanged(
        ros_env, tmp_path, victim):
    from bee_msgs.msg import DriveSignal
    from bee_msgs.srv import StartFlight
    from bee_record.bag_recover import recover
    from mcap_ros2.reader import read_ros2_messages
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    with Session(ROOT, tmp_path, SessionParams(), log=lambda *_: None) as s:
        state = tmp_path / "ilc_state"
        c = s.client
        c.spin_until(lambda: (state / "index.json").exists(), 30, "ILC state index", alive=s.alive)
        digest = _tree_digest(state)
        c.set_mode("hover", SETPOINT, alive=s.alive)
        bag = c.start_recording("kill/flight", alive=s.alive)
        req = StartFlight.Request(flight_id="kill/flight", seed=1, duration_s=3.0, linger_s=0.0)
        req.start_position_m.z = SETPOINT[2]
        assert c.start_flight(req, alive=s.alive).accepted
        mcap = os.path.join(bag, os.path.basename(bag) + "_0.mcap")
        c.spin_until(lambda: os.path.getsize(mcap) > 200_000, 60, "record data on disk", alive=s.alive)
        proc = s.graph.procs[victim]
        os.killpg(proc.pid, signal.SIGKILL)
        assert proc.wait(10) == -signal.SIGKILL
        with pytest.raises(GraphError, match=f"required node '{victim}' exited with code -9"):
            c.spin_until(lambda: False, 30, "the death noticed", alive=s.alive)
    # the session closed the graph: the recorder (alive) closed the bag on shutdown
    if not os.path.exists(os.path.join(bag, "metadata.yaml")):
        recover(bag)
    with Reader(bag) as r:
        drives = [raw for conn, _, raw in r.messages() if conn.topic == "/bee/drive"]
    assert len(drives) > 50
    for raw in drives:
        deserialize_message(raw, DriveSignal)
    with open(mcap, "rb") as f:
        n = sum(1 for m in read_ros2_messages(f, topics=["/bee/drive"]))
    assert n == len(drives)
    assert _tree_digest(state) == digest        # no iteration committed: the state is byte-identical
