"""Wall-clock scheduling for the real-time flight graph (plain Python, no rclpy).

Shared by the controller's 10 kHz loop and the plant simulator's real-time integrator:

* :class:`DeadlineScheduler` - a periodic loop on absolute deadlines ``t0 + k * period`` of a
  monotonic clock (``time.perf_counter_ns``): sleep until ``spin_s`` before the deadline (Python's
  ``time.sleep`` is ``clock_nanosleep`` on CLOCK_MONOTONIC; with the thread's timer slack set to
  1 ns by :func:`tune_thread` it wakes within tens of microseconds on an idle core), then
  busy-wait to the deadline. Deadlines never drift (absolute, not ``sleep(period)``); a wake-up
  more than one period late skips to the latest passed deadline and counts the skipped ones.
* :class:`BlockPlanner` - which samples of the 10 kHz grid of the system clock the controller's next
  block holds: computed when a pose arrives, ``lead`` ahead of its first sample (docs/interfaces.md,
  real-time block protocol).
* :func:`sleep_until_ns` - the same two-phase wait for a single deadline (the mocap emulator's
  delivery times).
* :func:`tune_thread` - timer slack, the process's GIL switch interval, optional CPU pinning and
  SCHED_FIFO priority for the calling thread; :func:`tune_process` - SCHED_FIFO for every thread.
* :class:`Histogram` - 1 us bins (coarser above 5 ms) for percentiles over a whole flight;
  :class:`LoopStats` - rate, misses, period / lateness / compute percentiles of a loop.

The busy-wait releases the GIL on every turn (``time.sleep(0)``), so the node's executor thread
(pose callbacks, services) runs in the loop's slack instead of waiting for the interpreter's
switch interval. Hot path in plain integers; no allocation per period except the returned tuple.
"""
from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import sys
import time
from typing import Callable, NamedTuple

from bee_common.schema import param

_PR_SET_TIMERSLACK = 29


@dataclasses.dataclass(frozen=True)
class SchedulerParams:
    """Wall-clock loop settings (ROS parameter group ``rt``)."""
    spin_s: float = param(0.0, 0.0, 0.01, "s",
                          "sleep until this long before each deadline, then busy-wait to it "
                          "(0 = sleep only, the default: the block lead absorbs a sleep's wake-up "
                          "lateness of tens of us, and spinning takes CPU the rest of the graph "
                          "needs); at a 100 us period any value >= the period spins the whole slack")
    switch_interval_s: float = param(1e-4, 1e-6, 0.1, "s",
                                     "Python GIL switch interval of the process (sys.setswitchinterval; "
                                     "the default 5 ms lets a callback thread hold the loop for 5 ms)")
    fifo_priority: int = param(0, 0, 99, "", "SCHED_FIFO priority of the loop thread, the node's other "
                               "threads one below (0 = normal scheduling; needs CAP_SYS_NICE; FIFO threads "
                               "preempt every normal process of the machine; one that spins takes its core)")
    cpu: int = param(-1, -1, 1023, "", "pin the loop thread to this CPU (-1 = no pinning)")


class Wake(NamedTuple):
    """One return of :meth:`DeadlineScheduler.wait` (monotonic clock, ns)."""
    index: int        # deadline index k (deadline = t0 + k * period)
    deadline_ns: int
    now_ns: int       # clock when the wait returned
    skipped: int      # deadlines passed without a wake-up (the loop was more than a period late)


class DeadlineScheduler:
    """Periodic wake-ups on absolute deadlines of a monotonic clock.

    ``clock_ns`` and ``sleep`` are injectable (tests); ``spin_s`` is the busy-wait margin.
    """

    def __init__(self, period_s: float, spin_s: float = 120e-6,
                 clock_ns: Callable[[], int] = time.perf_counter_ns,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        if not spin_s >= 0.0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s!r}")
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(round(spin_s * 1e9))
        self._clock = clock_ns
        self._sleep = sleep
        self._t0 = None
        self._k = 0
        self.skipped_total = 0

    def start(self, t0_ns: int | None = None) -> int:
        """Deadline 0 at ``t0_ns`` (default: now); the first :meth:`wait` returns deadline 1."""
        self._t0 = self._clock() if t0_ns is None else int(t0_ns)
        self._k = 0
        return self._t0

    def wait(self) -> Wake:
        """Block until the next deadline; late by more than a period -> the latest passed one."""
        if self._t0 is None:
            raise ValueError("wait() before start()")
        clock, p = self._clock, self.period_ns
        k = self._k + 1
        deadline = self._t0 + k * p
        now = clock()
        skipped = 0
        if now >= deadline + p:
            k_now = (now - self._t0) // p
            skipped = k_now - k
            k, deadline = k_now, self._t0 + k_now * p
        elif now < deadline:
            coarse = deadline - self.spin_ns - now
            if coarse > 0:
                self._sleep(coarse * 1e-9)
            sleep = self._sleep
            now = clock()
            while now < deadline:
                sleep(0)          # releases the GIL: the executor thread runs in the slack
                now = clock()
        self._k = k
        self.skipped_total += skipped
        return Wake(k, deadline, clock(), skipped)


class BlockPlanner:
    """Which samples the controller's next real-time block holds (plain integers, ns of the system clock;
    docs/interfaces.md, real-time block protocol).

    Samples lie on the grid ``k dt``; blocks are contiguous (``cursor``: due time of the next sample not yet
    computed). The controller computes a block when a pose arrives, or at the latest at
    :meth:`deadline_ns` = cursor - ``min_lead`` if none comes. A block computed at ``now`` ends at the first
    grid time >= ``now + lead + B dt``: with poses arriving every ``B dt`` each block holds B samples and
    the first sample computed with a pose is due ``lead`` after the pose arrived (the pipeline latency),
    whatever the phase of the capture grid; a late pose makes the block computed at the deadline a little
    longer and the next one shorter. A block whose first sample would be due in less than half the
    minimum lead (the loop woke that late past its deadline) is never computed: the cursor jumps to the
    first grid time >= ``now + min_lead`` and the samples jumped over are counted (``skipped_samples``;
    the drive output holds meanwhile). A wake-up a little late (less than half the minimum lead) computes
    the block as planned: samples that then arrive after their step began are dropped one by one by the
    drive output, the rest still play.
    """

    def __init__(self, dt_ns: int, samples: int, lead_ns: int, min_lead_ns: int) -> None:
        if dt_ns <= 0 or samples < 1 or not 0 <= min_lead_ns <= lead_ns:
            raise ValueError(f"need dt_ns > 0, samples >= 1, 0 <= min_lead_ns <= lead_ns; got {dt_ns!r}, "
                             f"{samples!r}, {lead_ns!r}, {min_lead_ns!r}")
        self.dt_ns, self.samples = int(dt_ns), int(samples)
        self.lead_ns, self.min_lead_ns = int(lead_ns), int(min_lead_ns)
        self.cursor_ns = 0
        self.skipped_samples = 0
        self.blocks = 0

    def _ceil(self, t_ns: int) -> int:
        return -(-int(t_ns) // self.dt_ns) * self.dt_ns

    def start(self, now_ns: int) -> None:
        """The first block starts at the first grid time >= ``now + lead``."""
        self.cursor_ns = self._ceil(now_ns + self.lead_ns)

    def deadline_ns(self) -> int:
        """The latest time the next block may be computed."""
        return self.cursor_ns - self.min_lead_ns

    def plan(self, now_ns: int) -> tuple[int, int]:
        """(due time of the block's first sample, number of samples) for a block computed at ``now_ns``;
        advances the cursor past the block. The count is 0 when the samples computed already reach more
        than half a block beyond ``now + lead`` (a pose that came early or right after a deadline block:
        its first sample is the cursor whenever the block is computed, so the loop waits for the deadline
        or the next pose instead of sending a short block)."""
        if self.cursor_ns - now_ns < self.min_lead_ns // 2:
            ahead = self._ceil(now_ns + self.min_lead_ns)
            self.skipped_samples += (ahead - self.cursor_ns) // self.dt_ns
            self.cursor_ns = ahead
        first = self.cursor_ns
        if first - now_ns >= self.lead_ns + self.samples * self.dt_ns // 2:
            return first, 0     # more than half a block ahead of the lead: a pose now changes no earlier sample
        end = self._ceil(now_ns + self.lead_ns + self.samples * self.dt_ns)
        n = max(0, (end - first) // self.dt_ns)
        self.cursor_ns = first + n * self.dt_ns
        if n:
            self.blocks += 1
        return first, n


class Pacer:
    """A cap on how fast simulated time runs against the wall clock: ``delay_s`` says how long to wait
    before simulated time ``sim_s`` may go on, so that sim time never runs more than ``max_factor`` x the
    wall clock since :meth:`start` (0 = no cap). Behind the cap no debt builds up: a simulation that fell
    behind by more than ``slack_s`` of wall time is not then run faster than the cap to catch up."""

    def __init__(self, max_factor: float, slack_s: float) -> None:
        if not (max_factor >= 0.0 and math.isfinite(max_factor)) or not slack_s >= 0.0:
            raise ValueError(f"need max_factor >= 0 and slack_s >= 0, got {max_factor!r}, {slack_s!r}")
        self.max_factor = float(max_factor)
        self.slack_s = float(slack_s)
        self._wall0 = self._sim0 = 0.0

    def start(self, wall_s: float, sim_s: float) -> None:
        self._wall0, self._sim0 = wall_s, sim_s

    def delay_s(self, wall_s: float, sim_s: float) -> float:
        """Wall seconds to wait before going on from ``sim_s`` at wall time ``wall_s`` (>= 0)."""
        if self.max_factor <= 0.0:
            return 0.0
        due = self._wall0 + (sim_s - self._sim0) / self.max_factor
        if wall_s > due + self.slack_s:      # behind: re-anchor here, no catching up
            self.start(wall_s, sim_s)
            return 0.0
        return max(0.0, due - wall_s)


def sleep_until_ns(deadline_ns: int, spin_ns: int, clock_ns: Callable[[], int] = time.perf_counter_ns,
                   sleep: Callable[[float], None] = time.sleep) -> int:
    """Wait until ``clock_ns() >= deadline_ns`` (sleep, then busy-wait the last ``spin_ns``); returns now."""
    now = clock_ns()
    coarse = deadline_ns - spin_ns - now
    if coarse > 0:
        sleep(coarse * 1e-9)
        now = clock_ns()
    while now < deadline_ns:
        sleep(0)
        now = clock_ns()
    return now


def fifo_allowed() -> bool:
    """False when the environment sets ``BEE_FIFO=0``: no SCHED_FIFO anywhere (graph runner and nodes)."""
    return os.environ.get("BEE_FIFO", "1") != "0"


def tune_thread(params: SchedulerParams) -> list[str]:
    """Apply ``params`` to the calling thread (and the process's switch interval).

    Returns one line per setting saying what took effect or why not (for the node's log);
    never raises for a setting the system refuses.
    """
    notes = []
    sys.setswitchinterval(params.switch_interval_s)
    notes.append(f"GIL switch interval {params.switch_interval_s * 1e6:.0f} us")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
        notes.append("timer slack 1 ns" if ok else f"timer slack unchanged (errno {ctypes.get_errno()})")
    except (OSError, AttributeError) as exc:
        notes.append(f"timer slack unchanged ({exc})")
    if params.cpu >= 0:
        try:
            os.sched_setaffinity(0, {params.cpu})
            notes.append(f"pinned to CPU {params.cpu}")
        except (OSError, ValueError) as exc:
            notes.append(f"not pinned to CPU {params.cpu} ({exc})")
    if params.fifo_priority > 0 and not fifo_allowed():
        notes.append("SCHED_FIFO off (BEE_FIFO=0); normal scheduling")
    elif params.fifo_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(params.fifo_priority))
            notes.append(f"SCHED_FIFO priority {params.fifo_priority}")
        except (OSError, AttributeError) as exc:
            notes.append(f"SCHED_FIFO refused ({exc}); normal scheduling")
    return notes


def start_loop_thread(thread, fifo_priority: int, tuning: list) -> None:
    """Start a 10 kHz loop thread; with ``fifo_priority`` > 0 the process's other threads first go
    SCHED_FIFO one below it (the loop thread sets its own priority). Notes go to ``tuning``."""
    if fifo_priority > 0:
        tuning.append(tune_process(max(1, fifo_priority - 1)))
    thread.start()


def tune_process(fifo_priority: int) -> str:
    """Put every current thread of this process (executor, DDS threads) under SCHED_FIFO at
    ``fifo_priority`` (threads created later inherit their creator's policy); 0 = leave as is.

    With the GIL, a SCHED_FIFO loop thread alone is not enough: a normal-priority thread of the
    same process that holds the GIL and is preempted by other processes stalls the loop (priority
    inversion), so the whole process must run above the rest of the machine. Returns a note."""
    if fifo_priority <= 0:
        return "normal scheduling"
    if not fifo_allowed():
        return "normal scheduling (SCHED_FIFO off: BEE_FIFO=0)"
    done, failed = 0, ""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(fifo_priority))
            done += 1
        except (OSError, AttributeError) as exc:
            failed = str(exc)
    return f"process SCHED_FIFO {fifo_priority} ({done} threads)" + (f"; refused: {failed}" if failed else "")


class Histogram:
    """Counts of non-negative durations: 1 us bins below ``fine_us``, ``coarse_us`` bins up to
    ``max_us``, one overflow bin; the exact maximum is kept."""

    def __init__(self, fine_us: int = 5000, coarse_us: int = 100, max_us: int = 1_000_000) -> None:
        if not (1 <= fine_us < max_us and coarse_us >= 1):
            raise ValueError(f"need 1 <= fine_us < max_us and coarse_us >= 1, got {fine_us!r}, {coarse_us!r}, "
                             f"{max_us!r}")
        self._fine = int(fine_us)
        self._coarse_ns = int(coarse_us) * 1000
        self._n_bins = self._fine + -(-(int(max_us) - self._fine) // int(coarse_us))
        self.reset()

    def reset(self) -> None:
        self._bins = [0] * (self._n_bins + 1)
        self.count = 0
        self.max_ns = 0

    def add_ns(self, d_ns: int) -> None:
        i = d_ns // 1000
        if i >= self._fine:
            i = self._fine + (d_ns - self._fine * 1000) // self._coarse_ns
            if i > self._n_bins:
                i = self._n_bins
        elif i < 0:
            i = 0
        self._bins[i] += 1
        self.count += 1
        if d_ns > self.max_ns:
            self.max_ns = d_ns

    def add_many_ns(self, d_ns) -> None:
        """:meth:`add_ns` for each value of a sequence or integer array."""
        add = self.add_ns
        for d in (d_ns.tolist() if hasattr(d_ns, "tolist") else d_ns):
            add(d)

    def _centre_us(self, i: int) -> float:
        if i < self._fine:
            return i + 0.5
        return self._fine + (i - self._fine + 0.5) * self._coarse_ns * 1e-3

    def percentiles_us(self, qs: tuple[float, ...]) -> list[float]:
        """Centre [us] of the bin holding each quantile ``q`` in ``qs`` (0 < q <= 1, one pass; the
        overflow bin reports the exact maximum); nan when empty."""
        for q in qs:
            if not 0.0 < q <= 1.0:
                raise ValueError(f"quantiles must be in (0, 1], got {q!r}")
        if self.count == 0:
            return [float("nan")] * len(qs)
        order = sorted(range(len(qs)), key=lambda j: qs[j])
        out = [self.max_ns * 1e-3] * len(qs)
        acc, j = 0, 0
        for i, c in enumerate(self._bins):
            if not c:
                continue
            acc += c
            while j < len(order) and acc >= qs[order[j]] * self.count:
                out[order[j]] = self.max_ns * 1e-3 if i == self._n_bins else min(self._centre_us(i),
                                                                                   self.max_ns * 1e-3)
                j += 1
            if j == len(order):
                break
        return out

    def summary(self, name: str) -> dict[str, float]:
        """``{name}_p50_us, _p99_us, _max_us, _n`` for /diagnostics."""
        p50, p99 = self.percentiles_us((0.5, 0.99))
        return {f"{name}_p50_us": p50, f"{name}_p99_us": p99, f"{name}_max_us": self.max_ns * 1e-3,
                f"{name}_n": self.count}


class LoopStats:
    """Statistics of a periodic loop since :meth:`reset`: achieved rate, period jitter, deadline
    misses (periods longer than ``miss_threshold_s``), wake-up lateness, compute time per period."""

    def __init__(self, period_s: float, miss_threshold_s: float = 150e-6) -> None:
        if not 0.0 < period_s <= miss_threshold_s:
            raise ValueError(f"need 0 < period_s <= miss_threshold_s, got {period_s!r}, {miss_threshold_s!r}")
        self.period_s = period_s
        self.miss_threshold_ns = int(round(miss_threshold_s * 1e9))
        self.period = Histogram()
        self.late = Histogram()
        self.compute = Histogram()
        self.reset()

    def reset(self) -> None:
        for h in (self.period, self.late, self.compute):
            h.reset()
        self.wakes = 0
        self.misses = 0
        self.skipped = 0
        self._first_ns = self._prev_ns = None

    def woke(self, wake: Wake) -> None:
        """Record a wake-up (period = time since the previous one)."""
        now = wake.now_ns
        if self._prev_ns is None:
            self._first_ns = now
        else:
            d = now - self._prev_ns
            self.period.add_ns(d)
            if d > self.miss_threshold_ns:
                self.misses += 1
        self._prev_ns = now
        self.late.add_ns(now - wake.deadline_ns)
        self.skipped += wake.skipped
        self.wakes += 1

    def done(self, wake: Wake, end_ns: int) -> None:
        """Record the end of the work of the period that started at ``wake``."""
        self.compute.add_ns(end_ns - wake.now_ns)

    def summary(self, prefix: str) -> dict[str, float]:
        """Rate [Hz], miss share, skipped periods and period / lateness / compute percentiles [us]."""
        out = {}
        n = self.period.count
        if n and self._prev_ns > self._first_ns:
            out[f"{prefix}rate_hz"] = n * 1e9 / (self._prev_ns - self._first_ns)
        out[f"{prefix}periods"] = n
        out[f"{prefix}deadline_miss_share"] = self.misses / n if n else 0.0
        out[f"{prefix}skipped_periods"] = self.skipped
        for name, h in (("period", self.period), ("late", self.late), ("compute", self.compute)):
            s = h.summary(name)
            out.update({prefix + k: v for k, v in s.items() if not k.endswith("_n")})
        return out
