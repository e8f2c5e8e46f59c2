"""bee_common.realtime: absolute-deadline scheduler, block schedule, histogram percentiles, loop statistics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bee_common.realtime import BlockPlanner, DeadlineScheduler, Histogram, LoopStats, Wake, sleep_until_ns

P = 100_000   # 100 us in ns


class FakeTime:
    """A monotonic clock that only moves when slept on, worked on, or read (1 us per read while
    spinning), recording every sleep request."""

    def __init__(self, t0_ns: int = 10_000_000, overshoot_ns: int = 0) -> None:
        self.now = t0_ns
        self.overshoot_ns = overshoot_ns
        self.sleeps: list[float] = []

    def clock(self) -> int:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        if s > 0:
            self.now += int(round(s * 1e9)) + self.overshoot_ns
        else:
            self.now += 1_000      # a turn of the spin (sleep(0) releases the GIL)

    def work(self, ns: int) -> None:
        self.now += ns


def test_deadlines_are_absolute_and_do_not_drift():
    ft = FakeTime(overshoot_ns=7_000)
    s = DeadlineScheduler(1e-4, spin_s=20e-6, clock_ns=ft.clock, sleep=ft.sleep)
    t0 = s.start()
    for k in range(1, 2001):
        w = s.wait()
        assert (w.index, w.deadline_ns) == (k, t0 + k * P)
        assert w.deadline_ns <= w.now_ns < w.deadline_ns + 2_000     # spun to the deadline, not past it
        assert w.skipped == 0
        ft.work(55_000)
    # every coarse sleep ends spin_s before its deadline: deadline - spin - now at the call
    coarse = [x for x in ft.sleeps if x > 0]
    assert len(coarse) == 2000 and max(abs(x - 25e-6) for x in coarse[1:]) < 1e-12


def test_spin_phase_yields_with_sleep_zero():
    ft = FakeTime()
    s = DeadlineScheduler(1e-4, spin_s=1e-3, clock_ns=ft.clock, sleep=ft.sleep)   # spin > period
    s.start()
    s.wait()
    assert ft.sleeps and all(x == 0 for x in ft.sleeps)    # never a real sleep, 1 us turns of sleep(0)
    assert len(ft.sleeps) == 100


def test_late_by_less_than_a_period_runs_at_once_more_skips_to_latest_deadline():
    ft = FakeTime()
    s = DeadlineScheduler(1e-4, spin_s=0.0, clock_ns=ft.clock, sleep=ft.sleep)
    t0 = s.start()
    s.wait()                          # deadline 1
    ft.work(150_000)                  # now = t0 + 250 us: deadline 2 passed by 50 us
    n_sleeps = len(ft.sleeps)
    w = s.wait()
    assert (w.index, w.skipped) == (2, 0) and len(ft.sleeps) == n_sleeps
    ft.work(370_000)                  # now = t0 + 620 us: deadlines 3..6 passed
    w = s.wait()
    assert (w.index, w.deadline_ns, w.skipped) == (6, t0 + 6 * P, 3)
    w = s.wait()                      # back on the grid
    assert (w.index, w.deadline_ns, w.skipped) == (7, t0 + 7 * P, 0)
    assert s.skipped_total == 3


def test_scheduler_rejects_bad_arguments():
    with pytest.raises(ValueError, match="period_s"):
        DeadlineScheduler(0.0)
    with pytest.raises(ValueError, match="spin_s"):
        DeadlineScheduler(1e-4, spin_s=-1e-6)
    with pytest.raises(ValueError, match="start"):
        DeadlineScheduler(1e-4).wait()


def test_sleep_until_sleeps_coarse_then_spins_to_the_deadline():
    ft = FakeTime()
    end = sleep_until_ns(ft.now + 1_000_000, 50_000, clock_ns=ft.clock, sleep=ft.sleep)
    assert ft.sleeps[0] == pytest.approx(950e-6) and all(x == 0 for x in ft.sleeps[1:])
    assert end == ft.now >= 10_000_000 + 1_000_000
    ft2 = FakeTime()
    assert sleep_until_ns(ft2.now - 5, 50_000, clock_ns=ft2.clock, sleep=ft2.sleep) == ft2.now
    assert ft2.sleeps == []           # a deadline in the past: no wait at all


def test_histogram_percentiles_match_numpy_within_bin_resolution():
    rng = np.random.default_rng(4)
    fine = rng.gamma(4.0, 30e3, 20000)                  # ~120 us, all in the 1 us bins
    h = Histogram()
    for v in fine:
        h.add_ns(int(v))
    p50, p99 = h.percentiles_us((0.5, 0.99))
    assert abs(p50 - np.percentile(fine, 50) / 1e3) <= 1.0
    assert abs(p99 - np.percentile(fine, 99) / 1e3) <= 1.0
    coarse = rng.uniform(10e6, 50e6, 5000)               # 10-50 ms: 100 us bins
    h.reset()
    for v in coarse:
        h.add_ns(int(v))
    assert abs(h.percentiles_us((0.5,))[0] - np.percentile(coarse, 50) / 1e3) <= 100.0
    assert h.max_ns == int(coarse.max()) and h.count == 5000


def test_histogram_overflow_reports_the_exact_maximum_and_empty_is_nan():
    h = Histogram(fine_us=10, coarse_us=10, max_us=100)
    for v in (5_000, 3_000_000, 2_000_000):
        h.add_ns(v)
    assert h.percentiles_us((0.99,)) == [3000.0]
    assert h.percentiles_us((0.3,)) == [5.5]
    e = Histogram()
    assert math.isnan(e.percentiles_us((0.5,))[0])
    with pytest.raises(ValueError, match="quantiles"):
        e.percentiles_us((0.0,))
    with pytest.raises(ValueError, match="fine_us"):
        Histogram(fine_us=10, max_us=5)


def test_loop_stats_count_misses_over_the_threshold_and_the_rate():
    st = LoopStats(1e-4, 150e-6)
    t = 0
    periods = [100_000] * 96 + [150_000, 150_001, 400_000, 99_000]
    st.woke(Wake(0, t, t, 0))
    for k, p in enumerate(periods, start=1):
        t += p
        st.woke(Wake(k, t - 10_000, t, 1 if p == 400_000 else 0))
        st.done(Wake(k, t - 10_000, t, 0), t + 40_000)
    s = st.summary("x_")
    assert st.misses == 2                       # 150.001 us and 400 us; exactly 150 us is not a miss
    assert s["x_deadline_miss_share"] == pytest.approx(2 / 100)
    assert s["x_rate_hz"] == pytest.approx(100 / (sum(periods) * 1e-9))
    # bin centres, never above the exact maximum (all lateness values are 10 us, compute 40 us)
    assert s["x_period_max_us"] == 400.0 and s["x_late_p50_us"] == 10.0 and s["x_compute_p99_us"] == 40.0
    assert s["x_period_p50_us"] == 100.5
    assert s["x_skipped_periods"] == 1
    st.reset()
    assert st.summary("x_")["x_periods"] == 0
    with pytest.raises(ValueError, match="period_s"):
        LoopStats(2e-4, 150e-6)


def test_block_planner_gives_one_block_per_regular_pose_due_a_lead_after_its_arrival():
    b = BlockPlanner(P, 20, 1_500_000, 1_000_000)     # B = 20 samples (2 ms), lead 1.5 ms, at least 1 ms
    b.start(1_000_000_000_123)                        # not on the 100 us grid
    assert b.cursor_ns % P == 0 and 1_500_000 <= b.cursor_ns - 1_000_000_000_123 < 1_500_000 + P
    first = b.plan(1_000_000_000_123)                 # computed at start: up to lead + B ahead
    assert first[1] == 20
    arrival = 1_000_000_000_123 + 2_000_000 - 37_000   # poses every 2 ms, any phase of the grid
    for k in range(5):
        due, n = b.plan(arrival + k * 2_000_000)
        assert n == (19 if k == 0 else 20)             # the first re-phases to the poses, then blocks of B
        if k:   # latency = the lead, to the grid (the first pose still meets the start's block end)
            assert 1_500_000 - P < due - (arrival + k * 2_000_000) <= 1_500_000 + P
    assert b.skipped_samples == 0 and b.blocks == 6


def test_block_planner_jitter_and_a_missing_pose_change_block_lengths_not_the_contiguity():
    b = BlockPlanner(P, 20, 1_500_000, 1_000_000)
    b.start(0)
    assert b.plan(0) == (1_500_000, 20)                # samples up to 3.5 ms
    assert b.plan(2_300_000) == (3_500_000, 23)        # a pose 0.3 ms late: a longer block, to 5.8 ms
    assert b.plan(4_000_000) == (5_800_000, 17)        # the next on time: shorter, latency back to the lead
    # no pose: the loop wakes at the deadline, 1 ms before the next sample is due
    assert b.deadline_ns() == 7_500_000 - 1_000_000
    assert b.plan(b.deadline_ns()) == (7_500_000, 25)  # up to deadline + lead + B
    # a pose that arrives right after: samples are computed to 10 ms, 3.4 ms ahead (> lead + B / 2): no
    # block now, the pose waits for the next deadline (its first sample is 10 ms either way)
    assert b.plan(6_600_000) == (10_000_000, 0)
    assert b.plan(b.deadline_ns()) == (10_000_000, 25)
    assert b.skipped_samples == 0


def test_block_planner_never_computes_a_sample_due_sooner_than_the_minimum_lead_and_counts_the_jump():
    b = BlockPlanner(P, 20, 1_500_000, 1_000_000)
    b.start(0)
    b.plan(0)                                          # to 3.5 ms
    # stalled until 4.0 ms: 3.5 ms is past: jump to 4.0 + 1 ms (the minimum lead), up to 4.0 + 3.5 ms
    assert b.plan(4_000_000) == (5_000_000, 25)
    assert b.skipped_samples == 15                     # 3.5 .. 5.0 ms never computed
    # a wake-up 0.1 ms past the deadline (0.9 ms before the next sample is due): computed as planned
    assert b.plan(6_600_000) == (7_500_000, 26) and b.skipped_samples == 15
    # 0.6 ms past it (due in 0.4 ms, less than half the minimum lead): jump
    assert b.plan(b.deadline_ns() + 600_000) == (10_700_000, 25) and b.skipped_samples == 15 + 6


def test_block_planner_rejects_bad_arguments():
    for args in ((0, 10, 0, 0), (P, 0, 0, 0), (P, 10, 1, 2), (P, 10, 0, -1)):
        with pytest.raises(ValueError):
            BlockPlanner(*args)


def test_the_pacer_holds_sim_time_to_its_cap_and_does_not_catch_up_after_a_stall():
    """sim.max_real_time_factor: a simulation faster than the cap waits exactly until sim/cap of wall
    time has passed; one that fell behind by more than the slack goes on at once and is then held to the
    cap from there (no burst to make up for the stall); 0 = no cap."""
    from bee_common.realtime import Pacer
    p = Pacer(2.0, slack_s=0.004)
    p.start(wall_s=100.0, sim_s=5.0)
    assert p.delay_s(100.0, 5.004) == pytest.approx(0.002, abs=1e-12)     # 4 ms of sim at 2x: 2 ms of wall
    assert p.delay_s(100.001, 5.004) == pytest.approx(0.001, abs=1e-12)
    assert p.delay_s(100.003, 5.004) == 0.0                                # already late, within the slack
    assert p.delay_s(101.0, 5.008) == 0.0                                  # a 1-s stall: re-anchored ...
    assert p.delay_s(101.0, 5.012) == pytest.approx(0.002, abs=1e-12)     # ... held to the cap from there
    assert Pacer(0.0, 0.004).delay_s(0.0, 1e6) == 0.0
    for bad in ((-1.0, 0.0), (math.nan, 0.0), (math.inf, 0.0), (1.0, -1.0)):
        with pytest.raises(ValueError):
            Pacer(*bad)
