"""bee_control.watchdog: trip time, ramp shape (with the real mapper core), late checks, re-arm; and the
WrenchBlock checks the mapper node refuses blocks with."""
from __future__ import annotations

import math

import pytest

from bee_control.mapper import DriveMapper, MapperParams
from bee_common.schema import override
from bee_control.watchdog import MAX_DT_S, Watchdog, wrench_block_problem

DT = 1e-4
TIMEOUT, CHECK = 5e-3, 5e-4
RATE = 3000.0                     # V/s
T0_NS = 1_000_000_000             # stamp of the last command block (system clock)


def _flying(n: int = 200):
    """A mapper that has flown a hover command block of n samples, and a watchdog re-armed by it."""
    m = DriveMapper(override(MapperParams(), ramp_down_rate_vps=RATE))
    m.map_block(T0_NS * 1e-9, DT, [1.0e-3] * n, [0.0] * n, [0.0] * n, [0.0] * n)
    w = Watchdog(TIMEOUT, CHECK, full_ramp_s=150.0 / RATE)
    w.command(10.0, T0_NS, n, DT)
    return m, w, m._drive[0], T0_NS + int(round(n * DT * 1e9))


def test_trips_exactly_at_the_timeout_and_not_before_a_command():
    m, w, _, end_ns = _flying()
    assert Watchdog(TIMEOUT, CHECK, 0.05).check(1e6, 0, m.ramp_down_block) is None   # never commanded
    assert w.check(10.0 + TIMEOUT - 1e-9, end_ns, m.ramp_down_block) is None
    step = w.check(10.0 + TIMEOUT, end_ns + 5_000_000, m.ramp_down_block)
    assert step.tripped and w.tripped and w.trips == 1
    assert step.silent_s == pytest.approx(TIMEOUT, abs=1e-12)
    assert step.n == 5 and step.skipped == 0 and step.t0_ns == end_ns + 5_000_000
    again = w.check(10.0 + TIMEOUT + CHECK, step.t0_ns + 500_000, m.ramp_down_block)
    assert not again.tripped and w.trips == 1                           # one trip per silence


def test_next_check_is_the_trip_time_while_commanded_then_every_check_period():
    """The node's watchdog thread sleeps until next_check_s: a check then trips exactly at the timeout."""
    m, w, _, end_ns = _flying()
    assert Watchdog(TIMEOUT, CHECK, 0.05).next_check_s(3.0) == 3.0 + CHECK          # never commanded: poll
    assert w.next_check_s(10.001) == 10.0 + TIMEOUT                                  # the trip time
    assert w.check(w.next_check_s(10.001), end_ns + 5_000_000, m.ramp_down_block).tripped
    assert w.next_check_s(10.0 + TIMEOUT) == pytest.approx(10.0 + TIMEOUT + CHECK)  # ramp blocks
    w.command(10.02, end_ns + 20_000_000, 20, DT)                                    # re-armed
    assert w.next_check_s(10.021) == pytest.approx(10.02 + TIMEOUT)
    assert w.next_check_s(10.03) == 10.03                                            # overdue: now


def test_ramp_blocks_never_start_in_the_consumers_past():
    m, w, _, end_ns = _flying()
    step = w.check(10.0 + TIMEOUT, end_ns - 3_000_000, m.ramp_down_block)   # now before the last block's end
    assert step.t0_ns == end_ns
    nxt = w.check(10.0 + TIMEOUT + 1e-5, end_ns - 2_000_000, m.ramp_down_block)
    assert nxt.t0_ns == end_ns + step.n * 100_000                      # contiguous with the previous block


def test_ramp_shape_is_the_mapper_rate_per_sample_on_time_checks():
    m, w, a0, end_ns = _flying()
    amps, now_ns = [], end_ns
    for k in range(200):
        step = w.check(10.0 + TIMEOUT + k * CHECK, now_ns, m.ramp_down_block)
        amps += list(step.block.amp_left_v)
        now_ns = step.t0_ns + step.n * 100_000
    want = [max(0.0, a0 - RATE * DT * (k + 1)) for k in range(len(amps))]
    assert amps == pytest.approx(want, abs=1e-9)
    k_zero = math.ceil(a0 / (RATE * DT))                                 # zero after a0 / rate
    assert amps[k_zero - 1] == 0.0 and amps[k_zero - 2] > 0.0
    assert set(step.block.v_left_v) == {150.0} and set(step.block.v_right_v) == {150.0}


def test_a_late_check_advances_the_ramp_with_the_clock():
    m, w, a0, end_ns = _flying()
    first = w.check(10.0 + TIMEOUT, end_ns, m.ramp_down_block)
    late_ns = first.t0_ns + first.n * 100_000 + 10_000_000             # the next check runs 10 ms late
    late = w.check(10.0 + TIMEOUT + 0.0105, late_ns, m.ramp_down_block)
    assert late.skipped == 100 and late.t0_ns == late_ns
    k = first.n + late.skipped + 1                                      # samples of ramp so far
    assert late.block.amp_left_v[0] == pytest.approx(max(0.0, a0 - RATE * DT * k), abs=1e-9)
    # after much longer than a full ramp the skip is bounded (a full ramp), the drive is at zero
    later = w.check(10.0 + 100.0, late_ns + 100_000_000_000, m.ramp_down_block)
    assert later.skipped == int((150.0 / RATE) / DT) + 1 and set(later.block.amp_left_v) == {0.0}


def test_a_command_re_arms_and_the_next_silence_trips_again():
    m, w, _, end_ns = _flying()
    assert w.check(10.0 + TIMEOUT, end_ns, m.ramp_down_block).tripped
    w.command(20.0, end_ns + 50_000_000, 20, DT)
    assert not w.tripped and w.next_ns == end_ns + 52_000_000
    assert w.check(20.0 + TIMEOUT / 2, end_ns + 52_000_000, m.ramp_down_block) is None
    step = w.check(20.0 + TIMEOUT + 1e-9, end_ns + 57_000_000, m.ramp_down_block)
    assert step.tripped and w.trips == 2


@pytest.mark.parametrize("args, words", [
    ((20, 20, 19, 20, DT, 0, 0), "unequal length"),
    ((0, 3, 3, 3, DT, 0, 0), "unequal length"),
    ((20, 20, 20, 20, math.nan, 0, 0), "dt_s = nan"),
    ((20, 20, 20, 20, math.inf, 0, 0), "dt_s = inf"),
    ((20, 20, 20, 20, 0.0, 0, 0), "dt_s = 0.0"),
    ((20, 20, 20, 20, -DT, 0, 0), "dt_s = -0.0001"),
    ((20, 20, 20, 20, 2 * MAX_DT_S, 0, 0), "dt_s = 0.002"),
    ((20, 20, 20, 20, DT, -1, 0), "invalid stamp"),
    ((20, 20, 20, 20, DT, 0, 1_000_000_000), "invalid stamp"),
])
def test_wrench_block_problems_are_named(args, words):
    assert words in wrench_block_problem(*args)


def test_good_blocks_have_no_problem():
    assert wrench_block_problem(20, 20, 20, 20, DT, 5, 999_999_999) == ""
    assert wrench_block_problem(0, 0, 0, 0, DT, 0, 0) == ""
