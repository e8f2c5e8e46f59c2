"""Drive watchdog core (the mapper's, real time): when commands stop, ramp the drive to zero.

Plain Python, times passed in: ``now_s`` is a monotonic clock (silence is measured on it), ``now_ns`` the
system clock the drive blocks are stamped on. :class:`Watchdog` decides *when* (no valid command for
``timeout_s``) and *which samples* a ramp block covers; the ramp shape itself is the mapper core's
(:meth:`bee_control.mapper.DriveMapper.ramp_down_block`: amplitude and bias fall at ``ramp_down_rate_vps``),
passed in as ``ramp(t0_s, dt_s, n) -> block``.

* Trip: the first :meth:`Watchdog.check` with ``now_s - last_command_s >= timeout_s``.
* Ramp blocks: ``n = round(check_s / dt_s)`` samples (at least 1), stamped at the later of now and the end
  of the previous block (the samples lie ahead of the consumer, never in its past). A check that runs
  late first advances the ramp over the samples no block covered, so the drive reaches zero
  ``amplitude / ramp_down_rate_vps`` after the trip however the checks are scheduled.
* Re-arm: a valid command (:meth:`Watchdog.command`) ends the trip; the next silence trips again.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable


@dataclasses.dataclass(frozen=True)
class RampStep:
    """What one check did: the ramp block sent (stamped ``t0_ns``, ``n`` samples of ``dt_s``), after
    advancing the ramp by ``skipped`` uncovered samples; ``tripped`` on the check that tripped."""

    t0_ns: int
    n: int
    dt_s: float
    skipped: int
    tripped: bool
    silent_s: float
    block: Any


class Watchdog:
    def __init__(self, timeout_s: float, check_s: float, full_ramp_s: float, dt_s: float = 1e-4) -> None:
        """``full_ramp_s``: time the longest ramp takes (largest amplitude or bias / ramp rate); a late
        check never advances the ramp by more than that."""
        if not (timeout_s > 0.0 and check_s > 0.0 and full_ramp_s >= 0.0 and dt_s > 0.0):
            raise ValueError("timeout_s, check_s, dt_s must be > 0 and full_ramp_s >= 0")
        self.timeout_s = float(timeout_s)
        self.check_s = float(check_s)
        self.full_ramp_s = float(full_ramp_s)
        self.dt_s = float(dt_s)
        self.last_command_s: float | None = None   # monotonic time of the last valid command
        self.next_ns = 0                           # end of the last block sent (system clock)
        self.tripped = False
        self.trips = 0

    def command(self, now_s: float, stamp_ns: int, n: int, dt_s: float) -> None:
        """A valid command block arrived at ``now_s``, its drive covering ``n`` samples of ``dt_s`` from
        ``stamp_ns``: re-arm."""
        self.last_command_s = float(now_s)
        self.tripped = False
        self.dt_s = float(dt_s)
        self.next_ns = int(stamp_ns) + int(round(n * dt_s * 1e9))

    def silent_s(self, now_s: float) -> float:
        return float("inf") if self.last_command_s is None else now_s - self.last_command_s

    def next_check_s(self, now_s: float) -> float:
        """When the next :meth:`check` can act (monotonic): the trip time while commands are fresh, one
        check period from now while tripped or before the first command."""
        if self.last_command_s is None or self.tripped:
            return now_s + self.check_s
        return max(now_s, self.last_command_s + self.timeout_s)

    def check(self, now_s: float, now_ns: int, ramp: Callable[[float, float, int], Any]) -> RampStep | None:
        """Run one watchdog check; None while commands are fresh (or before the first command)."""
        if self.last_command_s is None:
            return None
        silent = now_s - self.last_command_s
        if silent < self.timeout_s:
            return None
        dt_ns = int(round(self.dt_s * 1e9))
        skipped = 0
        if self.tripped and now_ns > self.next_ns + dt_ns:
            skipped = int(min((now_ns - self.next_ns) // dt_ns, int(self.full_ramp_s / self.dt_s) + 1))
            ramp(self.next_ns * 1e-9, self.dt_s, skipped)
        t0_ns = max(int(now_ns), self.next_ns)
        n = max(1, int(round(self.check_s / self.dt_s)))
        block = ramp(t0_ns * 1e-9, self.dt_s, n)
        self.next_ns = t0_ns + int(round(n * self.dt_s * 1e9))
        first = not self.tripped
        if first:
            self.tripped = True
            self.trips += 1
        return RampStep(t0_ns, n, self.dt_s, skipped, first, silent, block)


# ------------------------------------------------------------------------------------------ input checks
MAX_DT_S = 1e-3          # coarser than 1 kHz cannot carry the ~120 Hz carrier (8 samples per cycle)
MAX_BLOCK_SAMPLES = 100_000


def wrench_block_problem(n_thrust: int, n_tx: int, n_ty: int, n_tz: int, dt_s: float,
                         stamp_sec: int, stamp_nanosec: int) -> str:
    """'' for a WrenchBlock the mapper can map; else why it must be refused (one line)."""
    if not n_thrust == n_tx == n_ty == n_tz:
        return (f"arrays of unequal length (thrust {n_thrust}, torque x {n_tx}, y {n_ty}, z {n_tz})")
    if n_thrust > MAX_BLOCK_SAMPLES:
        return f"{n_thrust} samples in one block (at most {MAX_BLOCK_SAMPLES})"
    if not (dt_s == dt_s and 0.0 < dt_s <= MAX_DT_S):     # NaN fails the first test
        return f"dt_s = {dt_s!r} (must be finite, > 0 and <= {MAX_DT_S:g} s)"
    if stamp_sec < 0 or not 0 <= stamp_nanosec < 1_000_000_000:
        return f"invalid stamp ({stamp_sec} s, {stamp_nanosec} ns)"
    return ""
