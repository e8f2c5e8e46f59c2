"""bee_sim.sim_realtime.DriveHold: drive samples applied at their stamps on the plant's step grid."""
from __future__ import annotations

import collections

import pytest

from bee_common.realtime import Histogram
from bee_sim.sim_realtime import DriveHold

T0, DT = 1_000_000_000, 100_000
MID = (150.0, 150.0)


def _hold(late_after_ns: int = 250_000):
    q = collections.deque()
    return q, DriveHold(q, T0, DT, MID, late_after_ns, Histogram())


def test_on_time_samples_take_effect_at_their_own_step():
    q, h = _hold()
    for i in range(5):
        q.append((T0 + i * DT + 30_000, 150.0 + i, 150.0 - i))   # stamps 30 us into their step
    assert [h.sample(i) for i in range(5)] == [(150.0 + i, 150.0 - i) for i in range(5)]
    assert (h.counts["applied"], h.counts["held_steps"], h.counts["late"]) == (5, 0, 0)
    assert h.age.max_ns == 0 and h.age.count == 5       # effect at the step start, never "before" the stamp


def test_missing_samples_hold_the_last_one_and_are_counted():
    q, h = _hold()
    assert h.sample(0) == MID                            # nothing yet: the initial (zero-drive) level
    q.append((T0 + DT, 160.0, 140.0))
    assert [h.sample(i) for i in (1, 2, 3)] == [(160.0, 140.0)] * 3
    assert h.counts["held_steps"] == 3 and h.counts["applied"] == 1


def test_stamps_round_to_the_nearest_step_and_future_samples_wait():
    q, h = _hold()
    q.append((T0 + 2 * DT + 40_000, 161.0, 139.0))       # rounds to step 2
    q.append((T0 + 3 * DT + 60_000, 162.0, 138.0))       # rounds to step 4
    assert h.sample(0) == MID and h.sample(1) == MID
    assert h.sample(2) == (161.0, 139.0)
    assert h.sample(3) == (161.0, 139.0) and len(q) == 1  # still queued: its step has not come
    assert h.sample(4) == (162.0, 138.0)


def test_late_samples_apply_at_once_newest_wins_and_pre_flight_ones_are_dropped():
    q, h = _hold(late_after_ns=250_000)
    q.append((T0 - 5 * DT, 199.0, 101.0))                 # from before the flight
    q.append((T0 + 1 * DT, 151.0, 149.0))
    q.append((T0 + 2 * DT, 152.0, 148.0))                 # both arrive only when step 5 is due
    assert h.sample(5) == (152.0, 148.0)
    assert h.counts["superseded"] == 1 and h.counts["applied"] == 1
    assert h.counts["late"] == 1 and h.age.max_ns == 3 * DT   # took effect 300 us after its stamp
    assert not q


def test_bad_step_is_refused():
    with pytest.raises(ValueError, match="dt_ns"):
        DriveHold(collections.deque(), T0, 0, MID, 0)
