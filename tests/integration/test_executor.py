"""The nodes' executor (bee_common.node_support.run_node, the EventsExecutor by default): a node answers
its services, records raw messages, and stops cleanly on SIGINT and SIGTERM (rclpy 7.1's
``EventsExecutor.spin()`` does none of the first and last, hence the ``spin_once`` loop)."""
from __future__ import annotations

import signal
import time

import pytest

from conftest import ROOT, wait_for

pytestmark = pytest.mark.graph


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_node_answers_its_service_records_and_stops_on_a_signal(launch, rclpy_node, tmp_path, sig):
    from bee_msgs.msg import FlightEvent
    from bee_msgs.srv import StartRecording
    from bee_common.qos import EVENT_QOS
    from bee_record.bag_read import open_bag
    from std_srvs.srv import Trigger
    rec = launch("bee_record", "flight_recorder_node", "--ros-args", "--params-file", str(ROOT / "config" / "recorder.yaml"),
                 "-p", f"recorder.root:={tmp_path / 'flights'}", "-p", "recorder.topics:=/bee/flight/event",
                 "-r", "__node:=flight_recorder")
    pub = rclpy_node.create_publisher(FlightEvent, "/bee/flight/event", EVENT_QOS)
    start = rclpy_node.create_client(StartRecording, "/bee/recorder/start")
    stop = rclpy_node.create_client(Trigger, "/bee/recorder/stop")

    def call(client, request):
        fut = client.call_async(request)
        wait_for(fut.done, 30, f"an answer of {client.srv_name}", spin=rclpy_node.spin_once)
        return fut.result()
    wait_for(lambda: start.service_is_ready() and stop.service_is_ready() and pub.get_subscription_count() == 1,
             60, "the recorder's services and subscription", spin=rclpy_node.spin_once)
    wait_for(lambda: call(start, StartRecording.Request(name="r")).success, 30, "the recording to start",
             spin=rclpy_node.spin_once)
    for i in range(5):
        pub.publish(FlightEvent(kind=FlightEvent.ARMED, source="test", flight_id=f"f{i}"))
    path = ""

    def stopped() -> bool:
        nonlocal path
        r = call(stop, Trigger.Request())
        path = r.message if r.success else ""
        return r.success
    wait_for(stopped, 30, "the record to close", spin=rclpy_node.spin_once)
    assert open_bag(path).counts() == {"/bee/flight/event": 5}

    rec.proc.send_signal(sig)
    t0 = time.monotonic()
    assert rec.wait_exit(10) == 0, rec.output()
    assert time.monotonic() - t0 < 10
    assert "Traceback" not in rec.output()
