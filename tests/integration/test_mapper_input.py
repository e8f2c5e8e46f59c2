"""The drive mapper (the process that owns the drive watchdog) never dies on input: a malformed WrenchBlock
is refused, counted on /diagnostics, the drive ramps down and an aborted FlightEvent names the reason."""
from __future__ import annotations

import math

import pytest
import yaml

from conftest import ROOT, wait_for

N = 20                         # samples per block
DT_NS = 100_000                # 10 kHz
HOVER_N = 1.0e-3               # ~ the robot's weight: the drive flaps


def _block(flight: str, k: int, armed: bool = True, n: int = N):
    from bee_msgs.msg import WrenchBlock
    msg = WrenchBlock(dt_s=1e-4, armed=armed, sequence=k, flight_id=flight)
    t_ns = k * N * DT_NS
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.thrust_n = [HOVER_N] * n
    msg.torque_x_n_m = msg.torque_y_n_m = msg.torque_z_n_m = [0.0] * n
    return msg


@pytest.mark.graph
def test_malformed_wrench_blocks_are_refused_and_the_drive_ramps_down(launch, rclpy_node):
    from bee_msgs.msg import DriveSignal, FlightEvent
    from diagnostic_msgs.msg import DiagnosticArray
    from bee_common.qos import EVENT_QOS, STREAM_QOS
    from bee_msgs.msg import WrenchBlock

    mp = yaml.safe_load((ROOT / "config" / "mapper.yaml").read_text())["drive_mapper"]["ros__parameters"]["mapper"]
    mid = mp["v_mid_v"]
    # blocks until the largest amplitude + bias has ramped to zero at the mapper's rate
    rest_blocks = math.ceil((mp["max_amplitude_v"] + mp["max_bias_v"]) / mp["ramp_down_rate_vps"] / (N * 1e-4))
    mapper = launch("bee_control", "drive_mapper_node", "--ros-args",
                    "--params-file", str(ROOT / "config" / "mapper.yaml"))
    drive, events, diag = {}, [], {}
    rclpy_node.create_subscription(DriveSignal, "/bee/drive",
                                   lambda m: drive.setdefault(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                              []).append(m), STREAM_QOS)
    rclpy_node.create_subscription(FlightEvent, "/bee/flight/event", events.append, EVENT_QOS)

    def on_diag(arr):
        for st in arr.status:
            if st.name == "drive_mapper":
                diag.update({kv.key: kv.value for kv in st.values})
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    pub = rclpy_node.create_publisher(WrenchBlock, "/bee/control/wrench", STREAM_QOS)
    spin = rclpy_node.spin_once

    def answered(k: int, flight: str, armed: bool = True):
        pub.publish(_block(flight, k, armed))
        return wait_for(lambda: drive.get(k * N * DT_NS), 10, f"the answer to block {k}", spin=spin)
    # discovery: a disarmed block until it is answered (the mapper's writer has matched this reader)
    wait_for(lambda: pub.get_subscription_count() >= 1, 30, "the mapper's subscription", spin=spin)

    def warm():
        pub.publish(_block("warm", 0, armed=False))
        spin(0.1)
        return drive.get(0)
    wait_for(warm, 30, "a drive answer from the mapper", poll_s=0.0)
    drive.clear()

    for k in range(1, 11):                                             # a flight at hover thrust
        answered(k, "f1")
    flapping = [v for k in range(5, 11) for m in drive[k * N * DT_NS] for v in m.voltage_left_v]
    assert max(abs(v - mid) for v in flapping) > 10.0

    bad = _block("f1", 11)
    bad.torque_x_n_m = [0.0] * (N - 1)                                  # arrays of unequal length
    pub.publish(bad)
    nan_dt = _block("f1", 12)
    nan_dt.dt_s = math.nan                                             # non-finite sample period
    pub.publish(nan_dt)
    for k in (11, 12):                                                 # each answered by a ramp block
        (m,) = wait_for(lambda: drive.get(k * N * DT_NS), 5, f"the ramp answering bad block {k}", spin=spin)
        assert m.limit_flags & DriveSignal.WATCHDOG and len(m.voltage_left_v) == N
    for k in range(13, 60):                                            # the controller goes on commanding
        answered(k, "f1")
    assert mapper.proc.poll() is None, mapper.output()[-2000:]         # still running
    ramp = [m for k in range(11, 60) for m in drive[k * N * DT_NS]]
    assert all(m.limit_flags & DriveSignal.WATCHDOG for m in ramp)
    exc = [max(abs(v - mid) for v in m.voltage_left_v + m.voltage_right_v) for m in ramp]
    # a ramp, not a cut: still flapping 8 ms after the refusal; at rest (exactly mid-rail, amplitude 0)
    # once the largest amplitude + bias has fallen at the ramp rate
    assert max(exc[:5]) > 10.0 and len(ramp) > rest_blocks + 10
    assert all(v == mid for m in ramp[rest_blocks:] for v in m.voltage_left_v + m.voltage_right_v), exc

    ev = wait_for(lambda: [e for e in events if e.kind == FlightEvent.ABORTED and e.source == "drive_mapper"],
                  10, "the mapper's aborted event", spin=spin)
    assert len(ev) == 1 and ev[0].flight_id == "f1", [e.reason for e in ev]   # one per flight
    assert "refused WrenchBlock" in ev[0].reason and "unequal length" in ev[0].reason
    wait_for(lambda: diag.get("bad_blocks_total") == "2", 10, "bad_blocks_total = 2 on /diagnostics", spin=spin)

    for k in range(60, 70):                                            # a new flight flies again
        answered(k, "f2")
    assert max(abs(v - mid) for m in drive[69 * N * DT_NS] for v in m.voltage_left_v) > 10.0
    assert not drive[69 * N * DT_NS][0].limit_flags & DriveSignal.WATCHDOG

    # the counters before the wild blocks (a /diagnostics after every block so far was handled): the
    # checks below are increments, whatever the earlier part of the test already counted
    base = wait_for(lambda: dict(diag) if int(diag.get("blocks_in", 0)) >= 70 else None, 10,
                    "/diagnostics after the blocks of flight f2", spin=spin)
    count = lambda key: int(diag.get(key, 0)) - int(base.get(key, 0))  # noqa: E731
    # values a broken controller could send: NaN, inf, absurd; then a repeated and an older stamp
    wild = _block("f2", 70)
    wild.thrust_n = [math.nan, math.inf, 1e300, -1e300, 1.0, HOVER_N] * 3 + [HOVER_N] * 2
    wild.torque_x_n_m = [0.0, 0.0, 0.0, 0.0, 1e300, math.nan] * 3 + [0.0] * 2
    pub.publish(wild)
    pub.publish(_block("f2", 70))
    pub.publish(_block("f2", 50))
    (m,) = wait_for(lambda: drive.get(70 * N * DT_NS) if len(drive.get(70 * N * DT_NS, [])) == 2 else None,
                    10, "the answers to the wild and the repeated block", spin=spin)[:1]
    wait_for(lambda: drive.get(50 * N * DT_NS) and len(drive[50 * N * DT_NS]) == 2, 10,
             "the answer to the older block", spin=spin)
    rail = mp["v_rail_v"]
    for m in drive[70 * N * DT_NS] + drive[50 * N * DT_NS][1:]:
        assert all(math.isfinite(v) and 0.0 <= v <= rail for v in m.voltage_left_v + m.voltage_right_v)
    # 9 non-finite samples; the absurd finite ones (1e300 N, 1e300 N m) are counted too where the inverse
    # overflows (at most 6 more)
    wait_for(lambda: (count("stamps_repeated_total"), count("stamps_back_total")) == (1, 1)
             and 9 <= count("nonfinite_samples_total") <= 15, 10,
             f"the wild samples and the stamps counted on /diagnostics (before them: {base})", spin=spin)
    assert mapper.proc.poll() is None, mapper.output()[-2000:]
