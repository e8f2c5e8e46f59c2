"""The drive output's sample buffer in real time: drive blocks played on a 10 kHz step grid the way a
buffered DAQ output plays them (plain Python + compiled kernels, no rclpy; time passed in).

:class:`DriveHold` keeps one slot per step of the grid ``[t0 + i dt, t0 + (i + 1) dt)`` (a ring of
``ring_steps`` steps). :meth:`DriveHold.put` writes a block (any length, any sample period) with the
time it arrived in this process; :meth:`DriveHold.play` gives the voltages in force during a run of
steps, in order. The rule is the DAQ's: a sample plays at the step its stamp rounds to if it had
arrived by the start of that step; one that arrives after its step began is dropped (counted,
``late_samples``), and so is every sample of a block once its step has been played. The result depends
on the arrival times only, not on when the integrator gets round to playing the steps, so a late wake-up
of the simulator's thread changes no physics (it only delays the outputs).

Steps without a sample of their own hold the last voltages for ``hold_steps`` steps, then ramp them to
the zero-drive level at ``ramp_v_per_step`` (the mapper watchdog's ramp): a silent upstream never leaves
the actuators at a stale voltage. Samples stamped before the flight (before ``t0`` less half a step) are
dropped.

Look-ahead samples (real time: the mapper appends samples that hold the block's last command,
``DriveSignal.lookahead_samples``) play only where no sample of a block's own arrived in time; a sample
of a block's own replaces one, never the other way round.

Counts (``counts``): ``steps`` played, ``on_time`` (with a sample of a block's own), ``lookahead_steps``
(with a look-ahead sample), ``applied`` (either), ``held_steps``,
``ramp_steps``, ``late`` (steps whose voltages in force are older than ``late_after_ns``), ``late_samples``,
``superseded`` (a block's own sample replaced by a newer one for the same step before it played), ``blocks`` /
``late_blocks`` (blocks put; those whose first sample came after its step began), ``longest_hold_steps``
(the longest run of steps without a sample of their own after the first one played), ``pre_flight`` and
``beyond_ring`` (dropped), ``slipped_steps`` (the caller's: steps skipped without playing). ``age`` (a
:class:`bee_common.realtime.Histogram`) gets, per step, the step start - the stamp of the voltages in
force (0 when on time, growing while held).
"""
from __future__ import annotations

import numpy as np

from bee_common import jit
from bee_common.jit import kernel

# counters (int64 array) shared by the kernels
(_STEPS, _ON_TIME, _HELD, _RAMP, _LATE, _LATE_SAMPLES, _SUPERSEDED, _BLOCKS, _LATE_BLOCKS, _PRE, _BEYOND,
 _LOOKAHEAD, _LONGEST_HOLD) = range(13)
_COUNT_NAMES = ("steps", "on_time", "held_steps", "ramp_steps", "late", "late_samples", "superseded", "blocks",
                "late_blocks", "pre_flight", "beyond_ring", "lookahead_steps", "longest_hold_steps")
# integer state: next step to play, steps held in a row, stamp of the voltages in force
_NEXT, _STARVED, _STAMP = range(3)


@kernel
def put_block(ring_step, ring_stamp, ring_v, ring_ahead, istate, counts, t0_ns, dt_ns, stamp_ns, sample_dt_ns,
              arrival_ns, v_left, v_right, lookahead):
    """Write one block's samples into the ring (see the module docstring for the rule); its last
    ``lookahead`` samples are look-ahead ones (they never replace a sample of a block's own)."""
    n_ring = ring_step.shape[0]
    half = dt_ns // 2
    nxt = istate[_NEXT]
    counts[_BLOCKS] += 1
    first_ahead = v_left.shape[0] - lookahead
    for j in range(v_left.shape[0]):
        s = stamp_ns + j * sample_dt_ns
        k = s - t0_ns + half
        if k < 0:
            counts[_PRE] += 1
            continue
        step = k // dt_ns
        if step < nxt or arrival_ns > t0_ns + step * dt_ns:
            counts[_LATE_SAMPLES] += 1          # its step began (or was played) before it arrived
            if j == 0:
                counts[_LATE_BLOCKS] += 1
            continue
        if step >= nxt + n_ring:
            counts[_BEYOND] += 1
            continue
        slot = step % n_ring
        ahead = j >= first_ahead
        if ring_step[slot] == step:
            if ring_ahead[slot] == 0:
                if ahead:
                    continue                    # a look-ahead sample never replaces a block's own
                counts[_SUPERSEDED] += 1
        ring_step[slot] = step
        ring_stamp[slot] = s
        ring_v[slot, 0] = v_left[j]
        ring_v[slot, 1] = v_right[j]
        ring_ahead[slot] = 1 if ahead else 0


@kernel
def play_steps(ring_step, ring_stamp, ring_v, ring_ahead, istate, fstate, counts, t0_ns, dt_ns, hold_steps, ramp_v,
               late_after_ns, n, out_left, out_right, out_age_ns):
    """Play the next ``n`` steps: voltages in force into ``out_left/out_right``, drive age into
    ``out_age_ns``. ``fstate`` = (held left, held right, zero left, zero right)."""
    n_ring = ring_step.shape[0]
    i = istate[_NEXT]
    for j in range(n):
        slot = i % n_ring
        if ring_step[slot] == i:
            fstate[0] = ring_v[slot, 0]
            fstate[1] = ring_v[slot, 1]
            istate[_STAMP] = ring_stamp[slot]
            istate[_STARVED] = 0
            ring_step[slot] = -1
            if ring_ahead[slot]:
                counts[_LOOKAHEAD] += 1
            else:
                counts[_ON_TIME] += 1
        else:
            counts[_HELD] += 1
            istate[_STARVED] += 1
            if istate[_STARVED] > counts[_LONGEST_HOLD] and counts[_ON_TIME] + counts[_LOOKAHEAD] > 0:
                counts[_LONGEST_HOLD] = istate[_STARVED]     # runs after the first sample (not the start)
            if istate[_STARVED] > hold_steps:
                moved = False
                for c in range(2):
                    v, z = fstate[c], fstate[2 + c]
                    if abs(v - z) <= ramp_v:
                        fstate[c] = z
                    else:
                        fstate[c] = v - ramp_v if v > z else v + ramp_v
                    moved = moved or v != z
                if moved:
                    counts[_RAMP] += 1
        start = t0_ns + i * dt_ns
        age = start - istate[_STAMP]
        if age < 0:
            age = 0
        if age > late_after_ns:
            counts[_LATE] += 1
        out_left[j] = fstate[0]
        out_right[j] = fstate[1]
        out_age_ns[j] = age
        i += 1
    counts[_STEPS] += n
    istate[_NEXT] = i


class DriveHold:
    """The drive output's buffer on the step grid of one flight (see the module docstring)."""

    def __init__(self, t0_ns: int, dt_ns: int, initial: tuple[float, float], late_after_ns: int,
                 age=None, hold_steps: int = 50, ramp_v_per_step: float = 0.3, ring_steps: int = 8192) -> None:
        if dt_ns <= 0:
            raise ValueError(f"dt_ns must be > 0, got {dt_ns!r}")
        if hold_steps < 0 or not ramp_v_per_step > 0.0:
            raise ValueError(f"need hold_steps >= 0 and ramp_v_per_step > 0, got {hold_steps!r}, {ramp_v_per_step!r}")
        if ring_steps < 1:
            raise ValueError(f"ring_steps must be >= 1, got {ring_steps!r}")
        self.t0_ns, self.dt_ns = int(t0_ns), int(dt_ns)
        self.zero = (float(initial[0]), float(initial[1]))
        self.late_after_ns = int(late_after_ns)
        self.age = age
        self.hold_steps = int(hold_steps)
        self.ramp_v = float(ramp_v_per_step)
        self._ring_step = np.full(int(ring_steps), -1, dtype=np.int64)
        self._ring_stamp = np.zeros(int(ring_steps), dtype=np.int64)
        self._ring_v = np.zeros((int(ring_steps), 2))
        self._ring_ahead = np.zeros(int(ring_steps), dtype=np.int64)
        self._istate = np.array([0, 0, self.t0_ns], dtype=np.int64)   # stamp: the zero level counts from t0
        self._fstate = np.array([*self.zero, *self.zero])
        self._counts = np.zeros(len(_COUNT_NAMES), dtype=np.int64)
        self.slipped_steps = 0
        self._out: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @property
    def next_step(self) -> int:
        """Index of the next step :meth:`play` plays."""
        return int(self._istate[_NEXT])

    @property
    def counts(self) -> dict[str, int]:
        c = {name: int(v) for name, v in zip(_COUNT_NAMES, self._counts)}
        c["applied"] = c["on_time"] + c["lookahead_steps"]
        c["slipped_steps"] = self.slipped_steps
        return c

    def put(self, stamp_ns: int, sample_dt_ns: int, arrival_ns: int, v_left_v, v_right_v,
            lookahead: int = 0) -> None:
        """One block: sample ``j`` stamped ``stamp_ns + j sample_dt_ns``, arrived at ``arrival_ns``; its
        last ``lookahead`` samples are look-ahead ones (``DriveSignal.lookahead_samples``)."""
        vl = np.asarray(v_left_v, dtype=float)
        vr = np.asarray(v_right_v, dtype=float)
        if vl.shape != vr.shape or vl.ndim != 1:
            raise ValueError(f"v_left_v and v_right_v must be 1-D of one length, got {vl.shape} and {vr.shape}")
        if not 0 <= lookahead <= vl.shape[0]:
            raise ValueError(f"lookahead must be within 0..{vl.shape[0]}, got {lookahead!r}")
        put_block(self._ring_step, self._ring_stamp, self._ring_v, self._ring_ahead, self._istate, self._counts,
                  self.t0_ns, self.dt_ns, int(stamp_ns), int(sample_dt_ns), int(arrival_ns), vl, vr, int(lookahead))

    def play(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Voltages (left, right) [V] in force during the next ``n`` steps (views valid until the next call)."""
        out = self._out.get(n)
        if out is None:
            out = self._out[n] = (np.empty(n), np.empty(n), np.empty(n, dtype=np.int64))
        vl, vr, age = out
        play_steps(self._ring_step, self._ring_stamp, self._ring_v, self._ring_ahead, self._istate, self._fstate,
                   self._counts,
                   self.t0_ns, self.dt_ns, self.hold_steps, self.ramp_v, self.late_after_ns, int(n), vl, vr, age)
        if self.age is not None:
            self.age.add_many_ns(age)
        return vl, vr

    def skip(self, n: int) -> None:
        """Skip ``n`` steps without playing them (counted in ``slipped_steps``)."""
        self._istate[_NEXT] += int(n)
        self.slipped_steps += int(n)

    def sample(self, i: int) -> tuple[float, float]:
        """The voltages in force during step ``i`` (steps up to ``i`` not played yet are played)."""
        if i < self.next_step:
            raise ValueError(f"step {i} was already played (next is {self.next_step})")
        vl, vr = self.play(i - self.next_step + 1)
        return float(vl[-1]), float(vr[-1])


@jit.on_warm_up("bee_sim.drive_playout")
def _warm_up() -> None:
    h = DriveHold(0, 100_000, (150.0, 150.0), 1_000_000, None, 2, 1.0, 64)
    h.put(0, 100_000, 0, [151.0, 152.0], [149.0, 148.0], 1)
    h.play(5)
