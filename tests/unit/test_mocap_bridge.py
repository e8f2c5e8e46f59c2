"""Mocap bridge core: conversions from the real libmotioncapture objects, stamping, occlusion
counting, statistics, backoff, the pipe protocol, reconnect supervision and the bounded connect."""
from __future__ import annotations

import math
import socket

import motioncapture
import pytest

from bee_control.mocap_bridge import (BandWatch, BodyNames, Backoff, BridgeCore, BridgeLoop, BridgeParams,
                                      Connected, Frame, MocapConnectError, ReaderError, ReaderProcess,
                                      RecordDecoder, SlidingWindow, capture_stamp_ns, connect_bounded,
                                      encode_record, library_config, normalised_quat, parse_mock_bodies,
                                      rigid_body_pose, server_address)
from bee_common.schema import from_mapping

# A unit quaternion with four distinct components, written w, x, y, z as the mock expects.
QW, QX, QY, QZ = 0.7302967433, 0.1825741858, -0.3651483717, 0.5477225575
MOCK = f"bee(0.05,-0.02,0.1,{QW},{QX},{QY},{QZ});other(1,2,3,1,0,0,0)"


def mock_params(**kw) -> BridgeParams:
    return from_mapping(BridgeParams, {"type": "mock", "rigid_bodies": MOCK, **kw})


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def frame(t_s: float, found: bool = True, q=(0.0, 0.0, 0.0, 1.0), pos=(0.1, 0.2, 0.3)) -> Frame:
    return Frame(int(t_s * 1e9) + 10**18, int(t_s * 1e9), 1, found, pos, q)


# ---------------------------------------------------------------- the real library
def test_real_mock_rigid_body_is_metres_and_wxyz_reordered_to_xyzw():
    kind, cfg = library_config(mock_params())
    mc = motioncapture.connect(kind, cfg)
    mc.waitForNextFrame()
    bodies = mc.rigidBodies
    assert sorted(bodies) == ["bee", "other"]  # ';'-separated entries all parsed
    pos, q = rigid_body_pose(bodies["bee"])
    assert pos == pytest.approx((0.05, -0.02, 0.1), abs=1e-7)  # float32 in the library
    assert q == pytest.approx((QX, QY, QZ, QW), abs=1e-7)
    assert all(type(v) is float for v in pos + q)


def test_malformed_mock_string_is_refused_where_the_library_would_drop_bodies_silently():
    mc = motioncapture.connect("mock", {"rigid_bodies": "bee(1,2,3);other(1,2,3,1,0,0,0)"})
    mc.waitForNextFrame()
    assert mc.rigidBodies == {}  # the library stops at the bad entry and says nothing
    with pytest.raises(ValueError, match="rigid_bodies"):
        mock_params(rigid_bodies="bee(1,2,3);other(1,2,3,1,0,0,0)")
    assert parse_mock_bodies(MOCK)["other"] == (1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------- parameters and addresses
def test_ports_map_to_each_library_backend():
    def cfg(t, port=0):
        return library_config(from_mapping(BridgeParams, {"type": t, "hostname": "10.0.0.5", "port": port}))
    assert cfg("vicon") == ("vicon", {"hostname": "10.0.0.5:801"})
    assert cfg("vicon", 9000) == ("vicon", {"hostname": "10.0.0.5:9000"})
    assert cfg("vrpn") == ("vrpn", {"hostname": "10.0.0.5:3883"})
    assert cfg("qualisys") == ("qualisys", {"hostname": "10.0.0.5", "port": "22222"})
    assert cfg("optitrack", 1600) == ("optitrack", {"hostname": "10.0.0.5", "port_command": "1600"})
    assert server_address(from_mapping(BridgeParams, {"type": "optitrack", "hostname": "h"})) == "h:1510"


@pytest.mark.parametrize("values, name", [
    ({"type": "phasespace"}, "type"),
    ({"subject": ""}, "subject"),
    ({"hostname": "10.0.0.5:801"}, "hostname"),
    ({"rate_min_hz": 600.0}, "rate_min_hz"),
    ({"backoff_initial_s": 20.0}, "backoff_initial_s"),
    ({"port": 70000}, "port"),
])
def test_bad_parameters_are_refused_by_name(values, name):
    with pytest.raises(ValueError, match=name):
        from_mapping(BridgeParams, values)


# ---------------------------------------------------------------- stamping and per-frame logic
def test_stamp_is_arrival_minus_latency():
    assert capture_stamp_ns(1_700_000_000_123_456_789, 2.5e-3) == 1_700_000_000_120_956_789
    assert capture_stamp_ns(5_000_000, 0.0) == 5_000_000


def test_frames_without_the_subject_publish_nothing_and_are_counted():
    core = BridgeCore(mock_params(system_latency_s=0.004))
    assert core.on_frame(frame(1.0, found=False), 1.0) is None
    out = core.on_frame(frame(1.01), 1.01)
    assert out.stamp_ns == frame(1.01).arrival_ns - 4_000_000
    assert out.position_m == (0.1, 0.2, 0.3)
    assert core.on_frame(frame(1.02, q=(0.0, 0.0, 0.0, 0.0)), 1.02) is None
    assert core.on_frame(frame(1.03, pos=(math.nan, 0.0, 0.0)), 1.03) is None
    s = core.stats(1.03)
    assert (s.frames_total, s.poses_total, s.occluded_total, s.invalid_total) == (4, 1, 1, 2)


def test_quaternion_is_normalised_and_kept_in_one_hemisphere_until_reconnect():
    core = BridgeCore(mock_params())
    first = core.on_frame(frame(0.0, q=(0.0, 0.0, 0.0, -2.0)), 0.0)
    assert first.quat_xyzw == (0.0, 0.0, 0.0, 1.0)  # unit length, first with w >= 0
    s = math.sqrt(0.5)
    q_tumbled = (s, 0.0, 0.0, -s)  # same rotation as (-s, 0, 0, s): nearer to the previous one?
    prev = core.on_frame(frame(0.01, q=(0.0, 0.0, 0.0, 1.0)), 0.01).quat_xyzw
    out = core.on_frame(frame(0.02, q=q_tumbled), 0.02).quat_xyzw
    assert sum(a * b for a, b in zip(out, prev)) >= 0.0
    assert out == pytest.approx((-s, 0.0, 0.0, s))
    core.on_connected()  # after a reconnect the hemisphere starts afresh (w >= 0)
    assert core.on_frame(frame(0.03, q=(0.6, 0.0, 0.0, -0.8)), 0.03).quat_xyzw == pytest.approx((-0.6, 0, 0, 0.8))
    assert normalised_quat((0.0, 0.0, 0.0, 1e-9)) is None


def test_rates_staleness_and_diagnostic_level_from_a_100_hz_stream_with_occlusions():
    p = mock_params(rate_min_hz=70.0, rate_max_hz=90.0, stale_warn_s=0.05, frame_timeout_s=0.5)
    core = BridgeCore(p)
    core.on_connected()
    for k in range(300):  # 3 s at 100 Hz, every 5th frame occluded, hand-off 200 us
        t = 1.0 + 0.01 * k
        core.on_frame(frame(t, found=(k % 5 != 4)), t + 2e-4)
    now = 1.0 + 0.01 * 299
    s = core.stats(now)
    assert s.frame_rate_hz == pytest.approx(100.0, rel=0.02)
    assert s.pose_rate_hz == pytest.approx(80.0, rel=0.02)
    assert s.handoff_mean_s == pytest.approx(2e-4, abs=1e-8) and s.handoff_max_s == pytest.approx(2e-4, abs=1e-8)
    assert s.staleness_s == pytest.approx(0.01, abs=1e-8)  # the last frame (k = 299) was occluded
    assert core.level(s)[0] == 0
    assert core.level(core.stats(now + 0.1))[0] == 1  # 110 ms without a pose
    late = core.stats(now + 2.0)
    assert late.pose_rate_hz == 0.0 and core.level(late)[0] == 2
    core.on_disconnected()
    assert "not connected" in core.level(core.stats(now))[1]


def test_sliding_window_rate_over_the_first_part_of_the_window():
    w = SlidingWindow(1.0)
    assert w.rate_hz(0.0) == 0.0
    for k in range(51):
        w.add(0.02 * k)
    assert w.rate_hz(1.0) == pytest.approx(50.0)  # events in (0, 1]: 50
    assert w.rate_hz(1.5) == pytest.approx(25.0)  # (0.5, 1.5]: 25, the stream stopped at 1.0
    early = SlidingWindow(1.0)
    for k in range(26):
        early.add(0.02 * k)
    assert early.rate_hz(0.5) == pytest.approx(26 / 0.5)  # over the 0.5 s seen so far


def test_band_watch_reports_each_transition_once():
    b = BandWatch(450.0, 550.0)
    assert b.update(500.0) is None
    assert "outside [450, 550]" in b.update(300.0)
    assert b.update(200.0) is None
    assert "back inside" in b.update(499.0)
    assert BandWatch(450.0, 550.0).update(0.0) is not None  # starting outside warns at once


def test_backoff_doubles_up_to_the_cap_and_resets():
    b = Backoff(0.5, 10.0)
    assert [b.next_s() for _ in range(7)] == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0]
    b.reset()
    assert b.next_s() == 0.5
    with pytest.raises(ValueError, match="initial_s"):
        Backoff(2.0, 1.0)


# ---------------------------------------------------------------- pipe protocol
def test_records_survive_arbitrary_splitting_of_the_byte_stream():
    recs = [Connected(123), BodyNames(("bee", "other")), frame(0.5),
            frame(0.51, found=False, q=(0.0, 0.0, 0.0, 0.0)), ReaderError("RuntimeError: boom")]
    data = b"".join(encode_record(r) for r in recs)
    dec = RecordDecoder()
    got = []
    for i in range(0, len(data), 7):
        got += dec.feed(data[i:i + 7])
    assert got == recs
    with pytest.raises(ValueError, match="kind"):
        RecordDecoder().feed(b"\x09\x00\x00")


# ---------------------------------------------------------------- supervision with a fake clock
class FakeSource:
    def __init__(self, script):
        self.script = list(script)  # per read: a list of records, or "dead"
        self.closed = False
        self._alive = True

    def read(self, timeout_s):
        if not self.script:
            clock.t += timeout_s
            return []
        item = self.script.pop(0)
        clock.t += 0.01
        if item == "dead":
            self._alive = False
            return []
        return item

    def alive(self):
        return self._alive

    def close(self):
        self.closed = True


class clock:  # noqa: N801 - a module-level fake clock for FakeSource
    t = 0.0


def make_loop(source, connects, **kw):
    clock.t = 100.0
    p = mock_params(frame_timeout_s=0.2, backoff_initial_s=0.5, backoff_max_s=1.5, **kw)
    core = BridgeCore(p)
    published, waits, logs = [], [], []

    def connect():
        item = connects.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    def wait(d):
        waits.append(d)
        clock.t += d
        return False

    loop = BridgeLoop(core, source, connect, published.append, lambda lv, m: logs.append((lv, m)),
                      lambda: clock.t, wait)
    return loop, core, published, waits, logs


def test_silent_server_is_dropped_and_reconnected_with_backoff():
    first = FakeSource([[frame(100.0)], [frame(100.01, found=False)]])  # then silence
    second = FakeSource([[frame(200.0)]])
    fail = MocapConnectError("cannot reach mock server at mock within 1 s")
    loop, core, published, waits, logs = make_loop(first, [fail, fail, fail, second])
    for _ in range(40):
        loop.step()
        if loop.source is second and published[-1:] and published[-1].stamp_ns == frame(200.0).arrival_ns - 2_000_000:
            break
    assert first.closed
    assert waits == [0.5, 1.0, 1.5, 1.5]  # doubling, capped at backoff_max_s
    assert loop.backoff.failures == 0  # reset by the success
    s = core.stats(clock.t)
    assert (s.reconnects_total, s.connect_failures_total, s.occluded_total, s.poses_total) == (1, 3, 1, 2)
    assert any("no frame for" in m for lv, m in logs if lv == "error")


def test_dead_reader_is_replaced_and_a_missing_subject_is_named():
    first = FakeSource([[BodyNames(("cf1", "cf2"))], "dead"])
    second = FakeSource([[BodyNames(("bee",)), frame(101.0)]])
    loop, core, published, waits, logs = make_loop(first, [second])
    for _ in range(5):
        loop.step()
    assert first.closed and loop.source is second and len(published) == 1
    assert any("'bee' not tracked" in m and "cf1, cf2" in m for _lv, m in logs)
    assert any("reader exited" in m for _lv, m in logs)
    assert core.stats(clock.t).reconnects_total == 1


# ---------------------------------------------------------------- the reader child, for real
@pytest.mark.process
def test_bounded_connect_to_the_real_mock_delivers_the_configured_pose():
    reader = connect_bounded(mock_params(), timeout_s=30.0)
    try:
        frames = []
        for _ in range(200):
            frames += [r for r in reader.read(1.0) if isinstance(r, Frame)]
            if len(frames) >= 3:
                break
        assert len(frames) >= 3 and all(f.found and f.n_bodies == 2 for f in frames)
        assert frames[0].position_m == pytest.approx((0.05, -0.02, 0.1), abs=1e-7)
        assert frames[0].quat_xyzw == pytest.approx((QX, QY, QZ, QW), abs=1e-7)
        assert frames[1].arrival_ns > frames[0].arrival_ns
    finally:
        reader.close()
    assert not reader.alive()


@pytest.mark.process
def test_unreachable_vicon_fails_within_the_timeout_naming_host_and_port():
    port = free_port()
    started = []

    def factory(p):
        started.append(ReaderProcess(p))
        return started[-1]

    p = from_mapping(BridgeParams, {"type": "vicon", "hostname": "127.0.0.1", "port": port})
    with pytest.raises(MocapConnectError, match=rf"cannot reach vicon server at 127\.0\.0\.1:{port} within 1 s"):
        connect_bounded(p, timeout_s=1.0, factory=factory)
    assert started[0].exit_code() is not None  # the hung child was killed, not left behind


@pytest.mark.process
def test_a_library_error_is_reported_with_the_address():
    port = free_port()
    p = from_mapping(BridgeParams, {"type": "qualisys", "hostname": "127.0.0.1", "port": port})
    with pytest.raises(MocapConnectError, match=rf"127\.0\.0\.1:{port}: RuntimeError: Error connecting QTM"):
        connect_bounded(p, timeout_s=30.0)
