"""The mocap-only outcome classifier on synthetic pose streams with the emulator's noise, dropouts and
outliers (bee_sim.mocap_emulator), for the default robot's geometry and a larger one."""
from __future__ import annotations

import io
import math

import numpy as np
import pytest

from bee_experiments.live import Operator, OperatorQuit, _read_key, poses_lost
from bee_experiments.mocap_outcome import Geometry, NoiseModel, classify
from bee_sim.mocap_emulator import MocapEmulator, MocapParams
from bee_sim.plant import RobotParams

WALL_X = 0.104
NOISE = MocapParams()


def _geom(scale: float = 1.0) -> Geometry:
    r = RobotParams()
    return Geometry.from_robot(WALL_X, 0.0, np.asarray(r.pad_positions_m) * scale, np.asarray(r.body_points_m) * scale)


def _quat_pitch(theta: float) -> tuple:
    """Rotation about world Y by -theta: positive theta turns the pads (-k) towards the wall (+X)."""
    return (0.0, -math.sin(theta / 2), 0.0, math.cos(theta / 2))


def _stream(path, seed: int, near_wall=lambda p: WALL_X - p[0] < NOISE.near_wall_distance_m):
    """path(t) -> (position, theta); captured by the emulator every 2 ms for 1.2 s."""
    emu = MocapEmulator(NOISE, np.random.default_rng(seed))
    ts, ps, qs = [], [], []
    for k in range(600):
        t = k * NOISE.period_s
        pos, th = path(t)
        s = emu.capture(t, pos, _quat_pitch(th), near_wall(pos))
        if s is not None:
            ts.append(s.capture_time_s)
            ps.append(s.position_m)
            qs.append(s.quat_xyzw)
    return np.array(ts), np.array(ps), np.array(qs)


def _noise() -> NoiseModel:
    return NoiseModel(position_noise_m=NOISE.position_noise_m, orientation_noise_rad=NOISE.orientation_noise_rad,
                      period_s=NOISE.period_s)


def _pad_depth(g: Geometry) -> float:
    """CoM to the pads' plane along -k."""
    return float(-g.pads_m[:, 2].mean())


def _approach(g: Geometry, stop_gap_m: float, perch: bool, t_hit: float = 0.5, v: float = 0.3):
    """Flies towards the wall at v, tilting to 90 deg; reaches the wall plane with its pads minus
    ``stop_gap_m`` at t_hit, then stays on the wall (perch) or falls to the floor."""
    h = _pad_depth(g)
    x_hit = WALL_X - h - stop_gap_m
    fall_rest_z = h

    def path(t):
        if t <= t_hit:   # decelerating approach: zero X speed at the closest point for a near miss
            s = (t_hit - t)
            x = x_hit - (v * s if stop_gap_m == 0.0 else 0.5 * (v / 0.2) * min(s, 0.2) ** 2 + v * max(0.0, s - 0.2))
            return (x, 0.0, 0.08), math.radians(90.0) * min(1.0, t / t_hit)
        if perch:
            return (x_hit, 0.0, 0.08), math.radians(90.0)
        dt = t - t_hit
        z = max(fall_rest_z, 0.08 - 0.5 * 9.81 * dt * dt)
        return (x_hit - 0.01 * min(dt, 0.2), 0.0, z), math.radians(90.0)
    return path


@pytest.mark.parametrize("scale", [1.0, 1.4])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_perched_and_near_misses_of_1_and_2_mm_are_told_apart(scale, seed):
    g = _geom(scale)
    out = classify(*_stream(_approach(g, 0.0, True), seed), g, _noise())
    assert out.outcome == "perched", out.evidence()
    for miss in (1e-3, 2e-3):
        o = classify(*_stream(_approach(g, miss, False), seed), g, _noise())
        assert o.outcome == "fell_short", (miss, o.evidence())
        assert not o.touched
        assert abs(o.min_gap_m - miss) < 4 * o.touch_tol_m   # measured gap ~ the true one


@pytest.mark.parametrize("seed", [1, 2])
def test_a_touch_that_does_not_hold_is_a_bounce_not_a_perch(seed):
    g = _geom()
    out = classify(*_stream(_approach(g, 0.0, False), seed), g, _noise())
    assert out.touched and out.outcome == "bounced", out.evidence()


def test_resting_on_the_floor_beside_the_wall_is_not_perched():
    """At the wall's X, pads flush, but on the floor (a robot that slid down the sheet)."""
    g = _geom()
    h = _pad_depth(g)
    path = lambda t: ((WALL_X - h, 0.0, 0.003), math.radians(90.0))  # noqa: E731
    out = classify(*_stream(path, 5), g, _noise())
    assert out.touched and not out.perched, out.evidence()


def test_a_perched_robot_that_still_moves_at_the_end_is_not_perched():
    g = _geom()
    h = _pad_depth(g)
    path = lambda t: ((WALL_X - h, 0.0, 0.08 - 0.02 * t), math.radians(90.0))  # noqa: E731 - sliding down
    out = classify(*_stream(path, 6), g, _noise())
    assert not out.at_rest and not out.perched, out.evidence()


def test_outliers_do_not_fake_a_touch():
    """Outliers of 1 cm every 50 frames near the wall: the median stream never reaches it."""
    g = _geom()
    t, p, q = _stream(_approach(g, 2e-3, False), 7)
    p = p.copy()
    p[::50, 0] += 0.01
    out = classify(t, p, q, g, _noise())
    assert out.outcome == "fell_short" and out.outliers_rejected >= len(p[::50]) - 2, out.evidence()


def test_aborted_and_lost_tracking():
    g = _geom()
    t, p, q = _stream(_approach(g, 0.0, True), 8)
    assert classify(t, p, q, g, _noise(), aborted_before_perch=True).outcome == "aborted"
    assert classify(t[:3], p[:3], q[:3], g, _noise()).outcome == "aborted"
    early = t < 0.3   # the stream stops 0.9 s before the flight ends, robot still moving
    assert classify(t[early], p[early], q[early], g, _noise(), flight_end_s=1.2).outcome == "aborted"


def test_thresholds_scale_with_noise_and_robot():
    g, g2 = _geom(), _geom(1.5)
    t, p, q = _stream(_approach(g, 0.0, True), 9)
    a = classify(t, p, q, g, _noise())
    b = classify(t, p, q, g2, _noise())
    c = classify(t, p, q, g, NoiseModel(position_noise_m=3 * NOISE.position_noise_m,
                                        orientation_noise_rad=NOISE.orientation_noise_rad))
    assert b.touch_tol_m > a.touch_tol_m          # a larger robot: orientation noise moves its points more
    assert c.still_tol_m == pytest.approx(3 * a.still_tol_m, rel=0.01)


def test_operator_keys():
    out = io.StringIO()
    assert _read_key("? ", "fsq", io.StringIO("x\nf\n"), out) == "f"        # a wrong key asks again
    with pytest.raises(OperatorQuit):
        _read_key("? ", "fsq", io.StringIO(""), out)                          # end of input = quit
    op = Operator(yes=True, say=lambda s: None)
    assert op.ready("flight") == "fly" and op.confirm("perched", "evidence") == ""


def _true_contact_s(path, g: Geometry, surface: str = "wall") -> float:
    """First time in 0.3-1 s a contact point of the noise-free path is within 25 um of the wall plane or the
    floor (20 us steps: at >= 0.1 m/s into it, at most 0.25 ms early)."""
    from bee_common.rotations import rotations_from_quats
    pts = np.vstack([g.pads_m, g.body_points_m])
    t = np.arange(0.3, 1.0, 2e-5)
    pos, th = zip(*(path(x) for x in t))
    pos = np.asarray(pos)
    r = rotations_from_quats(np.array([_quat_pitch(x) for x in th]))
    if surface == "wall":
        gap = WALL_X - (pos[:, 0] + np.max(np.einsum("nj,kj->nk", r[:, 0, :], pts), axis=1))
    else:
        gap = pos[:, 2] + np.min(np.einsum("nj,kj->nk", r[:, 2, :], pts), axis=1) - g.floor_z_m
    return float(t[np.flatnonzero(gap <= 2.5e-5)[0]])


@pytest.mark.parametrize("v", [0.1, 0.3, 1.0])
@pytest.mark.parametrize("seed", [1, 2])
def test_first_sample_at_the_wall_is_within_its_bound_of_the_true_contact(v, seed):
    """The ILC's truncation on a real robot (surface reached, from mocap alone) against the true contact of
    the path the emulator captured: early by at most 8 sigma of reach / speed + one sample spacing, late by
    at most one spacing (surface_time_tolerance_s); with the emulator's dropouts and near-wall losses."""
    from bee_experiments.mocap_outcome import surface_time_tolerance_s
    g = _geom()
    path = _approach(g, 0.0, perch=seed % 2 == 0, t_hit=0.5 + 0.00037 * seed, v=v)  # contact between frames
    t_true = _true_contact_s(path, g)
    out = classify(*_stream(path, seed), g, _noise())
    assert out.surface == "wall", out.evidence()
    early, late = surface_time_tolerance_s(out)
    assert -early <= out.t_surface_s - t_true <= late, (out.t_surface_s - t_true, early, late, out.evidence())
    assert abs(out.surface_speed_mps - v) <= 0.3 * v + 0.05, out.surface_speed_mps   # the bound's speed is v's


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_braking_approach_is_within_the_gap_bound_where_the_time_bound_fails(seed):
    """A robot that brakes into the wall, its gap shrinking exponentially (time constant 10 ms, 0.3 m/s until
    2.8 mm from it; a rehearsal flight's reach did this as the robot rotated into the wall): the first sample
    at the wall comes earlier than the steady-approach bound allows, yet the true gap there is within
    surface_gap_bound_m, the bound that holds whatever the robot does next."""
    from bee_common.rotations import rotations_from_quats
    from bee_experiments.mocap_outcome import surface_gap_bound_m, surface_time_tolerance_s
    g = _geom()
    h, tau, c, v_far = _pad_depth(g), 0.01, 2e-4, 0.3
    s_far = tau * math.log(v_far * tau / c)          # where the exponential's speed is v_far
    t_hit = 0.6 + 0.00037 * seed

    def gap_of(t):                          # pads' gap to the wall plane, pads flush (90 deg)
        s = t_hit - t
        return c * math.expm1(min(s, s_far) / tau) + v_far * max(0.0, s - s_far)

    def path(t):
        return (WALL_X - h - (gap_of(t) if t < t_hit else 0.0), 0.0, 0.08), math.radians(90.0)
    out = classify(*_stream(path, seed), g, _noise())
    assert out.surface == "wall" and out.perched, out.evidence()
    pos, th = path(out.t_surface_s)
    r = rotations_from_quats(np.array([_quat_pitch(th)]))[0]
    true_gap = WALL_X - (pos[0] + float(np.max(np.vstack([g.pads_m, g.body_points_m]) @ r[0])))
    assert 0.0 < true_gap <= surface_gap_bound_m(out), (true_gap, surface_gap_bound_m(out), out.evidence())
    early, _ = surface_time_tolerance_s(out)
    assert t_hit - out.t_surface_s > early, (t_hit - out.t_surface_s, early)   # why the gap bound is the one


@pytest.mark.parametrize("seed", [1, 2])
def test_first_sample_at_the_floor_is_within_its_bound_of_the_true_landing(seed):
    """An upright robot dropped from 3 cm (0.8 m/s at the floor), after a near miss of the wall: the
    floor, not the wall, ends its free flight."""
    from bee_experiments.mocap_outcome import surface_time_tolerance_s
    g = _geom()
    low = float(-np.min(np.vstack([g.pads_m, g.body_points_m])[:, 2]))     # CoM above the lowest point, upright
    t_drop = 0.31 + 0.00041 * seed

    def path(t):
        fall = max(0.0, t - t_drop)
        return (0.05, 0.0, max(low, low + 0.03 - 0.5 * 9.81 * fall * fall)), 0.0
    t_true = _true_contact_s(path, g, "floor")
    out = classify(*_stream(path, seed, near_wall=lambda p: False), g, _noise(), perch_started=False)
    assert out.surface == "floor" and out.outcome == "landed", out.evidence()
    early, late = surface_time_tolerance_s(out)
    assert -early <= out.t_surface_s - t_true <= late, (out.t_surface_s - t_true, early, late)
    assert abs(out.surface_speed_mps - 0.77) <= 0.3, out.surface_speed_mps


@pytest.mark.parametrize("seed", [1, 2])
def test_a_near_miss_marks_no_wall_contact(seed):
    g = _geom()
    out = classify(*_stream(_approach(g, 2e-3, perch=False), seed), g, _noise())
    assert out.surface != "wall" and out.outcome == "fell_short", out.evidence()


class _FakeClient:
    """The calls LiveFlights makes on the flight client, logged; the watch is interrupted."""

    def __init__(self):
        self.calls = []
        self.live = type("W", (), {"poses": []})()

    def refuse_shared_domain(self):
        pass

    def start_recording(self, name, timeout_s=30.0):
        self.calls.append(("record", name))

    def live_reset(self):
        pass

    def publish_event(self, kind, flight_id, reason):
        self.calls.append((kind, flight_id))

    def set_mode(self, mode, *a, **k):
        self.calls.append(("mode", mode))

    def spin_until(self, *a, **k):
        raise KeyboardInterrupt()          # Ctrl-C while waiting for the flight

    def stop_recording(self, timeout_s=30.0):
        self.calls.append(("stop", ""))
        return ""


def test_ctrl_c_in_a_live_flight_sets_idle_closes_the_flight_and_the_record():
    from bee_experiments.live import LiveFlights
    c = _FakeClient()
    s = type("S", (), {"client": c, "repair_seed": 0})()
    lf = LiveFlights(_geom(), _noise(), Operator(yes=True, say=lambda t: None))
    with pytest.raises(KeyboardInterrupt):
        lf.fly(s, "iter00/attempt01", "perch", setpoint=(0, 0, 0.08), start_m=(0, 0, 0.08), duration_s=5.0,
               seed=1, scatter_m=0.0, linger_s=0.3, reference_path="r.npz", ff_iteration=0, controller_type="",
               start_delay_s=0.0, record=True, trim_tau_o_n_m=())
    assert c.calls == [("record", "iter00/attempt01"), ("armed", "iter00/attempt01"), ("mode", "perch"),
                       ("mode", "idle"), ("ended", "iter00/attempt01"), ("stop", "")]


def test_a_live_flight_flown_again_after_an_interrupted_try_records_under_a_new_name():
    """--resume flies a flight cut short again under its name; the recorder (never overwrites) holds the
    first try's record, so this try is recorded as <flight>.try2 (then .try3 ...); other refusals stand."""
    from bee_experiments.flight_client import FlightGraphError
    from bee_experiments.live import start_record
    taken = {"iter01/attempt01", "iter01/attempt01.try2"}

    class Recorder(_FakeClient):
        def start_recording(self, name, timeout_s=30.0):
            self.calls.append(("record", name))
            if name in taken:
                raise FlightGraphError(f"recorder refused '{name}': cannot open record: [Errno 17] refusing to "
                                       f"overwrite an existing record: 'runs/flights/{name}'")
            return f"runs/flights/{name}"
    c, said = Recorder(), []
    assert start_record(c, "iter01/attempt01", 30.0, said.append) == "runs/flights/iter01/attempt01.try3"
    assert [n for _, n in c.calls] == ["iter01/attempt01", "iter01/attempt01.try2", "iter01/attempt01.try3"]
    assert len(said) == 2 and "iter01/attempt01.try3" in said[1]
    assert start_record(c, "iter02/attempt01", 30.0, said.append) == "runs/flights/iter02/attempt01"

    class Full(_FakeClient):
        def start_recording(self, name, timeout_s=30.0):
            raise FlightGraphError(f"recorder refused '{name}': cannot open record: No space left on device")
    with pytest.raises(FlightGraphError, match="No space left"):
        start_record(Full(), "iter01/attempt01", 30.0, said.append)


def test_poses_lost_counts_the_records_poses_the_campaign_did_not_receive():
    """Within the span the campaign received (the record starts earlier and ends later); stamps as the
    messages carry them (s + ns)."""
    rec = [k * 0.002 + 11.0 for k in range(100)]
    got = rec[10:40] + rec[45:90]
    assert poses_lost(rec, got) == 5
    assert poses_lost(rec, rec[10:90]) == 0 and poses_lost(rec, []) == 0
