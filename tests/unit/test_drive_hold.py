"""bee_sim.drive_playout.DriveHold: drive samples played at their stamps on the plant's step grid if they
arrived by the start of their step (a DAQ's output buffer), late ones dropped and counted, a bounded hold
then a ramp to the zero-drive level when samples stop. Compiled and interpreted kernels agree."""
from __future__ import annotations

import numpy as np
import pytest

from bee_common.realtime import Histogram
from bee_sim import drive_playout
from bee_sim.drive_playout import DriveHold

T0, DT = 1_000_000_000, 100_000
MID = (150.0, 150.0)


def _hold(late_after_ns: int = 250_000, hold_steps: int = 50, ramp_v_per_step: float = 0.3, ring_steps=8192):
    return DriveHold(T0, DT, MID, late_after_ns, Histogram(), hold_steps, ramp_v_per_step, ring_steps)


def _block(h, first_step: int, volts, arrival_step: float | None = None, offset_ns: int = 0) -> None:
    """One block: sample j stamped at step first_step + j (+ offset), (v, 300 - v); arrived at the start
    of step ``arrival_step`` (default: one step before its first sample)."""
    a = first_step - 1 if arrival_step is None else arrival_step
    h.put(T0 + first_step * DT + offset_ns, DT, int(T0 + a * DT), [float(v) for v in volts],
          [300.0 - v for v in volts])


def test_on_time_samples_take_effect_at_their_own_step():
    h = _hold()
    for i in range(5):   # stamps 30 us into their step, each arrived a step early
        h.put(T0 + i * DT + 30_000, DT, T0 + (i - 1) * DT, [150.0 + i], [150.0 - i])
    assert [h.sample(i) for i in range(5)] == [(150.0 + i, 150.0 - i) for i in range(5)]
    c = h.counts
    assert (c["applied"], c["on_time"], c["held_steps"], c["late"], c["steps"]) == (5, 5, 0, 0, 5)
    assert h.age.max_ns == 0 and h.age.count == 5       # effect at the step start, never "before" the stamp


def test_missing_samples_hold_the_last_one_and_are_counted_with_their_age():
    h = _hold(late_after_ns=150_000)
    assert h.sample(0) == MID                            # nothing yet: the initial (zero-drive) level
    _block(h, 1, [160.0])
    assert [h.sample(i) for i in (1, 2, 3)] == [(160.0, 140.0)] * 3
    c = h.counts
    assert (c["held_steps"], c["applied"]) == (3, 1)     # step 0 and steps 2, 3
    assert h.age.max_ns == 2 * DT and c["late"] == 1     # step 3 runs on a sample 200 us old


def test_stamps_round_to_the_nearest_step_and_future_samples_wait():
    h = _hold()
    h.put(T0 + 2 * DT + 40_000, DT, T0, [161.0], [139.0])   # rounds to step 2
    h.put(T0 + 3 * DT + 60_000, DT, T0, [162.0], [138.0])   # rounds to step 4
    assert h.sample(0) == MID and h.sample(1) == MID
    assert h.sample(2) == (161.0, 139.0)
    assert h.sample(3) == (161.0, 139.0)
    assert h.sample(4) == (162.0, 138.0)


def test_a_sample_arriving_after_its_step_began_is_dropped_whenever_the_steps_are_played():
    """The rule is about arrival, not about when the integrator plays: the same blocks give the same
    voltages whether the steps are played before or after the late block is put."""
    late_then_play, play_then_late = _hold(), _hold()
    for h in (late_then_play, play_then_late):
        _block(h, 0, [160.0, 161.0, 162.0, 163.0])
    # the next block (steps 4..7) arrives during step 5: steps 4 and 5 hold 163 V, steps 6 and 7 are its own
    _block(late_then_play, 4, [170.0, 171.0, 172.0, 173.0], arrival_step=5.5)
    out1 = [late_then_play.sample(i) for i in range(8)]
    out2 = [play_then_late.sample(i) for i in range(5)]
    _block(play_then_late, 4, [170.0, 171.0, 172.0, 173.0], arrival_step=5.5)
    out2 += [play_then_late.sample(i) for i in range(5, 8)]
    expect = [(v, 300.0 - v) for v in (160.0, 161.0, 162.0, 163.0, 163.0, 163.0, 172.0, 173.0)]
    assert out1 == expect and out2 == expect
    for h in (late_then_play, play_then_late):
        c = h.counts
        assert (c["blocks"], c["late_blocks"], c["late_samples"]) == (2, 1, 2)
        assert (c["on_time"], c["held_steps"], c["superseded"]) == (6, 2, 0)


def test_a_newer_block_replaces_unplayed_samples_and_pre_flight_samples_are_dropped():
    h = _hold()
    _block(h, -5, [199.0])                               # stamped before the flight
    _block(h, 1, [151.0, 152.0, 153.0])
    _block(h, 2, [162.0, 163.0])                         # a newer block for steps 2, 3, in time
    assert [h.sample(i) for i in range(4)] == [MID, (151.0, 149.0), (162.0, 138.0), (163.0, 137.0)]
    c = h.counts
    assert (c["superseded"], c["pre_flight"], c["on_time"]) == (2, 1, 3)


def test_look_ahead_samples_fill_in_for_a_late_block_and_never_replace_a_blocks_own():
    h = _hold()
    # block 1: steps 0..3 its own, 4..7 holding its last command (look-ahead)
    h.put(T0, DT, T0 - DT, [160.0, 161.0, 162.0, 163.0, 163.5, 163.6, 163.7, 163.8], [140.0] * 8, lookahead=4)
    # block 2 (steps 4..7 own, 8..9 look-ahead) arrives during step 5: its steps 4, 5 are late
    h.put(T0 + 4 * DT, DT, T0 + 5 * DT + 1, [170.0, 171.0, 172.0, 173.0, 174.0, 175.0], [130.0] * 6, lookahead=2)
    # a look-ahead sample for step 7 (block 2's own) arriving later: ignored
    h.put(T0 + 7 * DT, DT, T0 + DT, [199.0], [199.0], lookahead=1)
    assert [h.sample(i)[0] for i in range(10)] == [160.0, 161.0, 162.0, 163.0, 163.5, 163.6, 172.0, 173.0,
                                                    174.0, 175.0]
    c = h.counts
    assert (c["on_time"], c["lookahead_steps"], c["held_steps"], c["applied"]) == (6, 4, 0, 10)
    assert c["late_samples"] == 2 and c["late_blocks"] == 1
    with pytest.raises(ValueError, match="lookahead"):
        h.put(T0, DT, T0, [1.0], [1.0], lookahead=2)


def test_starved_output_holds_for_the_bounded_time_then_ramps_to_the_zero_level_and_stays():
    h = _hold(hold_steps=3, ramp_v_per_step=1.0)
    _block(h, 0, [152.5])
    assert h.sample(0) == (152.5, 147.5)
    assert [h.sample(i) for i in (1, 2, 3)] == [(152.5, 147.5)] * 3     # held 3 steps
    assert h.sample(4) == (151.5, 148.5)                                  # then 1 V per step
    assert h.sample(5) == (150.5, 149.5)
    assert h.sample(6) == MID and h.sample(7) == MID                       # at zero, no overshoot
    assert h.counts["ramp_steps"] == 3
    _block(h, 8, [160.0], arrival_step=7)                                  # samples again: played
    assert h.sample(8) == (160.0, 140.0)
    assert h.counts["longest_hold_steps"] == 7                             # steps 1..7 without a sample
    late_start = _hold()
    _block(late_start, 30, [155.0])                                       # nothing before step 30: the start
    late_start.sample(32)
    assert late_start.counts["held_steps"] == 32 and late_start.counts["longest_hold_steps"] == 2


def test_samples_beyond_the_ring_and_skipped_steps_are_counted_not_played():
    h = _hold(ring_steps=16)
    _block(h, 20, [170.0], arrival_step=0)              # 20 steps ahead of a 16-step ring
    assert h.counts["beyond_ring"] == 1
    h.skip(30)
    assert h.next_step == 30 and h.counts["slipped_steps"] == 30
    _block(h, 25, [171.0], arrival_step=0)              # for a skipped step: late
    assert h.sample(30) == MID and h.counts["late_samples"] == 1


def test_compiled_and_interpreted_kernels_play_a_random_stream_identically():
    """Integer and copy arithmetic only: both paths must agree exactly (same machine, same run)."""
    rng = np.random.default_rng(3)

    def run(put, play):
        ring_step = np.full(64, -1, dtype=np.int64)
        ring_stamp = np.zeros(64, dtype=np.int64)
        ring_v = np.zeros((64, 2))
        ring_ahead = np.zeros(64, dtype=np.int64)
        ist = np.array([0, 0, T0], dtype=np.int64)
        fst = np.array([*MID, *MID])
        counts = np.zeros(13, dtype=np.int64)
        outs = []
        r = np.random.default_rng(7)
        for k in range(200):
            first = k * 5 + int(r.integers(-3, 4))
            n = int(r.integers(1, 12))
            arrival = T0 + (first + int(r.integers(-4, 3))) * DT
            vl = 150.0 + r.standard_normal(n)
            put(ring_step, ring_stamp, ring_v, ring_ahead, ist, counts, T0, DT, T0 + first * DT, DT, arrival, vl,
                300.0 - vl, int(r.integers(0, n + 1)))
            ol, orr, age = np.empty(5), np.empty(5), np.empty(5, dtype=np.int64)
            play(ring_step, ring_stamp, ring_v, ring_ahead, ist, fst, counts, T0, DT, 4, 0.5, 250_000, 5, ol, orr,
                 age)
            outs.append((ol.copy(), orr.copy(), age.copy()))
        return outs, counts

    del rng
    a, ca = run(drive_playout.put_block, drive_playout.play_steps)
    b, cb = run(getattr(drive_playout.put_block, "py_func", drive_playout.put_block),
                getattr(drive_playout.play_steps, "py_func", drive_playout.play_steps))
    assert np.array_equal(ca, cb) and ca[0] == 1000
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            assert np.array_equal(u, v)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="dt_ns"):
        DriveHold(T0, 0, MID, 0)
    with pytest.raises(ValueError, match="ramp_v_per_step"):
        DriveHold(T0, DT, MID, 0, None, 5, 0.0)
    h = _hold()
    with pytest.raises(ValueError, match="same length|one length"):
        h.put(T0, DT, T0, [1.0, 2.0], [1.0])
    h.sample(3)
    with pytest.raises(ValueError, match="already played"):
        h.sample(2)
