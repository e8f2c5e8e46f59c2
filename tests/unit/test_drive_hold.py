"""bee_sim.sim_realtime.DriveHold: drive samples played at their stamps on the plant's step grid, late
blocks counted, a bounded hold then a ramp to the zero-drive level when samples stop."""
from __future__ import annotations

import collections

import pytest

from bee_common.realtime import Histogram
from bee_sim.sim_realtime import DriveHold

T0, DT = 1_000_000_000, 100_000
MID = (150.0, 150.0)


def _hold(late_after_ns: int = 250_000, hold_steps: int = 50, ramp_v_per_step: float = 0.3):
    q = collections.deque()
    return q, DriveHold(q, T0, DT, MID, late_after_ns, Histogram(), hold_steps, ramp_v_per_step)


def _block(q, first_step: int, volts, offset_ns: int = 0) -> None:
    """Queue one block: sample j stamped at step first_step + j (+ offset), (v, 300 - v)."""
    for j, v in enumerate(volts):
        q.append((T0 + (first_step + j) * DT + offset_ns, v, 300.0 - v, j == 0))


def test_on_time_samples_take_effect_at_their_own_step():
    q, h = _hold()
    for i in range(5):
        q.append((T0 + i * DT + 30_000, 150.0 + i, 150.0 - i, False))   # stamps 30 us into their step
    assert [h.sample(i) for i in range(5)] == [(150.0 + i, 150.0 - i) for i in range(5)]
    assert (h.counts["applied"], h.counts["held_steps"], h.counts["late"]) == (5, 0, 0)
    assert h.age.max_ns == 0 and h.age.count == 5       # effect at the step start, never "before" the stamp


def test_missing_samples_hold_the_last_one_and_are_counted():
    q, h = _hold()
    assert h.sample(0) == MID                            # nothing yet: the initial (zero-drive) level
    q.append((T0 + DT, 160.0, 140.0, True))
    assert [h.sample(i) for i in (1, 2, 3)] == [(160.0, 140.0)] * 3
    assert h.counts["held_steps"] == 3 and h.counts["applied"] == 1


def test_stamps_round_to_the_nearest_step_and_future_samples_wait():
    q, h = _hold()
    q.append((T0 + 2 * DT + 40_000, 161.0, 139.0, True))   # rounds to step 2
    q.append((T0 + 3 * DT + 60_000, 162.0, 138.0, False))  # rounds to step 4
    assert h.sample(0) == MID and h.sample(1) == MID
    assert h.sample(2) == (161.0, 139.0)
    assert h.sample(3) == (161.0, 139.0) and len(q) == 1  # still queued: its step has not come
    assert h.sample(4) == (162.0, 138.0)


def test_late_samples_apply_at_once_newest_wins_and_pre_flight_ones_are_dropped():
    q, h = _hold(late_after_ns=250_000)
    q.append((T0 - 5 * DT, 199.0, 101.0, True))           # from before the flight
    q.append((T0 + 1 * DT, 151.0, 149.0, True))
    q.append((T0 + 2 * DT, 152.0, 148.0, False))          # both arrive only when step 5 is due
    assert h.sample(5) == (152.0, 148.0)
    assert h.counts["superseded"] == 1 and h.counts["applied"] == 1
    assert h.counts["late"] == 1 and h.age.max_ns == 3 * DT   # took effect 300 us after its stamp
    assert not q


def test_blocks_play_sample_by_sample_and_a_late_block_counts_and_plays_its_remaining_samples():
    q, h = _hold()
    _block(q, 0, [160.0, 161.0, 162.0, 163.0])
    assert [h.sample(i) for i in range(4)] == [(v, 300.0 - v) for v in (160.0, 161.0, 162.0, 163.0)]
    assert (h.counts["blocks"], h.counts["late_blocks"], h.counts["on_time"]) == (1, 0, 4)
    # the next block (steps 4..7) arrives only once step 5 has been played: steps 4, 5 hold 163 V
    assert [h.sample(i) for i in (4, 5)] == [(163.0, 137.0)] * 2
    _block(q, 4, [170.0, 171.0, 172.0, 173.0])
    assert h.sample(6) == (172.0, 128.0)                 # its own sample: on time again
    assert h.sample(7) == (173.0, 127.0)
    c = h.counts
    assert (c["blocks"], c["late_blocks"], c["late_samples"], c["superseded"]) == (2, 1, 2, 2)
    assert (c["on_time"], c["held_steps"]) == (6, 2)


def test_starved_output_holds_for_the_bounded_time_then_ramps_to_the_zero_level_and_stays():
    q, h = _hold(hold_steps=3, ramp_v_per_step=1.0)
    _block(q, 0, [152.5])
    assert h.sample(0) == (152.5, 147.5)
    assert [h.sample(i) for i in (1, 2, 3)] == [(152.5, 147.5)] * 3     # held 3 steps
    assert h.sample(4) == (151.5, 148.5)                                  # then 1 V per step
    assert h.sample(5) == (150.5, 149.5)
    assert h.sample(6) == MID and h.sample(7) == MID                       # at zero, no overshoot
    assert h.counts["ramp_steps"] == 3
    _block(q, 8, [160.0])                                                  # samples again: played
    assert h.sample(8) == (160.0, 140.0)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="dt_ns"):
        DriveHold(collections.deque(), T0, 0, MID, 0)
    with pytest.raises(ValueError, match="ramp_v_per_step"):
        DriveHold(collections.deque(), T0, DT, MID, 0, None, 5, 0.0)
