"""Real-time mode of the plant simulator: the drive output's 10 kHz sample clock and the plant on it.

Used by :class:`bee_sim.plant_simulator_node.PlantSimulatorNode` when ``sim.realtime`` is true, with the same
scheduler as the controller (:class:`bee_common.realtime.DeadlineScheduler`, here on the system
clock). During a flight, step ``i`` covers ``[t0 + i dt, t0 + (i + 1) dt)`` of the system clock and is
integrated once that interval has passed (the state never runs ahead of the wall clock); the
integrator wakes every ``sim.rt_wake_steps`` steps and integrates the steps that have passed.

The drive plays like a buffered DAQ output (:class:`DriveHold`): every sample of a DriveSignal block
(any length) goes into a buffer keyed by its stamp and is played at the step its stamp falls in
(rounded to the nearest step). A block whose first sample arrives after it was due (arrival in this
process later than its stamp) is an underrun (counted: ``rt_underruns`` of ``rt_blocks_in``,
``flight_underrun_share``; ``flight_arrival_headroom``: stamp - arrival of first samples); samples
that arrive after their step was played are dropped in favour of newer ones (``rt_late_samples``,
``rt_late_blocks``), the rest of a late block plays at its own steps. Steps without a sample of their own hold the last voltages
for ``sim.rt_underrun_hold_s``, then ramp them to the zero-drive level at ``sim.rt_underrun_ramp_vps``
(the mapper watchdog's rate) until samples arrive again. /diagnostics: the sample clock's rate
(``flight_step_rate_hz``), samples played at their own step per second (``flight_played_rate_hz``),
held / late / superseded / ramped counts and the drive age (step time - sample stamp when a sample
takes effect: 0 when on time).

Every ``sim.truth_period_steps`` steps (500 Hz) the state is published on ``/bee/truth/odom`` and in a
``SimTick`` (the mocap emulator captures it); flights end as in lockstep. No ``/clock``.
"""
from __future__ import annotations

import collections
import os
import threading
import time

from bee_common.realtime import (DeadlineScheduler, Histogram, LoopStats, SchedulerParams, start_loop_thread,
                                  tune_thread)

EXIT_LOOP_DIED = 70
MAX_CATCHUP_STEPS = 10000     # a wake-up later than 1 s of sim time: skip ahead (counted), do not replay


class RealtimePlantRunner:
    """The wall-clock integrator of a plant simulator node (see the module docstring)."""

    def __init__(self, node, sched: SchedulerParams, late_after_s: float, wake_steps: int = 1,
                 hold_s: float = 5e-3, ramp_vps: float = 3000.0) -> None:
        self.node = node
        self.sched = sched
        self.dt_ns = int(round(node.p.dt_s * 1e9))
        self.wake_steps = int(wake_steps)
        self.hold_steps = int(round(hold_s / node.p.dt_s))
        self.ramp_v_per_step = ramp_vps * node.p.dt_s
        self._flight_wall_s = 0.0
        self.window_steps = node.p.truth_period_steps   # one tick per mocap capture
        self.late_after_ns = int(round(late_after_s * 1e9))
        self._drive: collections.deque[tuple] = collections.deque()
        self._go = threading.Event()
        self._stop = threading.Event()
        self.loop_stats = LoopStats(node.p.dt_s * self.wake_steps, 1.5 * node.p.dt_s * self.wake_steps)
        self.drive_age = Histogram()
        self.counts: dict[str, int] = {}
        self.arrival = {"blocks_in": 0, "underruns": 0}   # executor thread: blocks of this flight on arrival
        self.headroom = Histogram()                       # first sample's stamp - arrival (late: the 0 bin)
        self.tuning: list[str] = []
        self._thread = threading.Thread(target=self._main, name="plant_10khz", daemon=True)

    # ------------------------------------------------------------------ executor thread side
    def start(self) -> None:
        """Start the integrator thread (``fifo_priority`` > 0: the node's threads go SCHED_FIFO one below)."""
        start_loop_thread(self._thread, self.sched.fifo_priority, self.tuning)

    def close(self) -> None:
        self._stop.set()
        self._go.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def on_drive(self, msg) -> None:
        """Queue every sample of a DriveSignal block: (stamp ns, v_left, v_right, first of block)."""
        t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        d = int(round(msg.dt_s * 1e9))
        first = True
        for k, (vl, vr) in enumerate(zip(msg.voltage_left_v, msg.voltage_right_v)):
            self._drive.append((t + k * d, vl, vr, first))
            first = False
        f = self.node.flight
        if f is not None and t >= f.t0_ns:
            ahead = t - time.time_ns()          # first sample due - its arrival here
            a = self.arrival
            a["blocks_in"] += 1
            if ahead < 0:
                a["underruns"] += 1             # arrived after its first sample was due
            self.headroom.add_ns(ahead)

    def flight_started(self) -> None:
        """The node has reset the plant and set ``node.flight`` (t0 = ``node.t_ns``); executor thread,
        like :meth:`on_drive`."""
        self.headroom.reset()
        self.arrival = {"blocks_in": 0, "underruns": 0}
        self._go.set()

    def diag(self) -> dict:
        c = self.counts
        d = {"rt_" + k: v for k, v in c.items()}
        d.update(self.loop_stats.summary("flight_"))
        wall = self._flight_wall_s
        if wall > 0:
            d["flight_step_rate_hz"] = c.get("steps", 0) / wall
            d["flight_played_rate_hz"] = c.get("on_time", 0) / wall
        a = self.arrival
        d.update({"rt_" + k: v for k, v in a.items()})
        d["flight_underrun_share"] = a["underruns"] / a["blocks_in"] if a["blocks_in"] else 0.0
        d.update({"flight_" + k: v for k, v in self.headroom.summary("arrival_headroom").items()})
        d["wake_steps"] = self.wake_steps
        d.update({"flight_" + k: v for k, v in self.drive_age.summary("drive_age").items()})
        d["scheduler"] = "; ".join(self.tuning)
        return d

    # ------------------------------------------------------------------ loop thread
    def _main(self) -> None:
        try:
            self.tuning += tune_thread(self.sched)
            while not self._stop.is_set():
                self._go.wait(0.1)
                if self._stop.is_set():
                    return
                if not self._go.is_set():
                    continue
                self._go.clear()
                if self.node.flight is not None:
                    self._fly()
        except Exception as exc:  # noqa: BLE001 - a dead integrator must end the process
            if self._stop.is_set() or not self.node.context.ok():
                return
            self.node.get_logger().fatal(f"real-time integrator died: {exc!r}")
            os._exit(EXIT_LOOP_DIED)

    def _fly(self) -> None:
        node = self.node
        f = node.flight
        t0, dt = f.t0_ns, self.dt_ns
        w = self.wake_steps
        sched = DeadlineScheduler(node.p.dt_s * w, self.sched.spin_s, clock_ns=time.time_ns)
        sched.start(t0)                         # deadline k: the end of step k w
        self.loop_stats.reset()
        self.drive_age.reset()
        mid = node.plant.true_calibration().v_mid_v
        hold = DriveHold(self._drive, t0, dt, (mid, mid), self.late_after_ns, self.drive_age,
                         self.hold_steps, self.ramp_v_per_step)
        self.counts = hold.counts
        self._flight_wall_s = 0.0
        i = 0                                   # steps integrated so far
        while not self._stop.is_set() and node.flight is f:
            wake = sched.wait()
            self.loop_stats.woke(wake)
            self._flight_wall_s = (time.time_ns() - t0) * 1e-9
            target = (time.time_ns() - t0) // dt   # every step that has passed (>= wake.index * w)
            if target - i > MAX_CATCHUP_STEPS:
                hold.counts["slipped_steps"] += target - i - MAX_CATCHUP_STEPS
                i = target - MAX_CATCHUP_STEPS
            vls, vrs = [], []
            while i < target:
                vl, vr = hold.sample(i)
                vls.append(vl)
                vrs.append(vr)
                i += 1
                if i % self.window_steps == 0 or i == target:
                    hold.counts["steps"] += len(vls)
                    if not node.rt_integrate(vls, vrs, t0 + i * dt, i % self.window_steps == 0):
                        self.loop_stats.done(wake, time.time_ns())
                        return          # the flight ended
                    vls, vrs = [], []
            self.loop_stats.done(wake, time.time_ns())


class DriveHold:
    """Playout of drive samples on the step grid ``[t0 + i dt, t0 + (i + 1) dt)`` (plain Python): the
    output buffer of a DAQ's sample clock, keyed by stamp.

    ``queue`` holds ``(stamp_ns, v_left_v, v_right_v, first_of_block)`` in arrival order (another
    thread may append). :meth:`sample` gives the voltages in force during step ``i``: the newest
    queued sample whose stamp rounds to a step <= i, else the previous one (``initial`` before any).
    Samples stamped before the flight are dropped.

    A sample whose step was already played when it is taken is late (``late_samples``); a block
    whose first sample is late is counted in ``late_blocks`` (``blocks``: blocks whose first sample
    was taken). The rest of a late block plays at its own steps. Steps
    without a sample of their own hold the last voltages (``held_steps``); after ``hold_steps``
    such steps in a row the held voltages ramp towards ``initial`` (the zero-drive level) at
    ``ramp_v_per_step`` per step (``ramp_steps``) - a bounded hold, then the ramp the mapper's
    watchdog makes, so a silent upstream never leaves the actuators at a stale voltage.

    Other counts: ``on_time`` (steps played with their own sample), ``late_samples``,
    ``superseded`` (replaced before taking effect), ``applied``, ``late`` (taking effect more than
    ``late_after_ns`` after the stamp); ``age`` (a Histogram) gets step time - stamp."""

    def __init__(self, queue: collections.deque, t0_ns: int, dt_ns: int, initial: tuple[float, float],
                 late_after_ns: int, age: Histogram | None = None, hold_steps: int = 50,
                 ramp_v_per_step: float = 0.3) -> None:
        if dt_ns <= 0:
            raise ValueError(f"dt_ns must be > 0, got {dt_ns!r}")
        if hold_steps < 0 or not ramp_v_per_step > 0.0:
            raise ValueError(f"need hold_steps >= 0 and ramp_v_per_step > 0, got {hold_steps!r}, {ramp_v_per_step!r}")
        self.queue = queue
        self.t0_ns, self.dt_ns = int(t0_ns), int(dt_ns)
        self.zero = (float(initial[0]), float(initial[1]))
        self.hold = self.zero
        self.late_after_ns = late_after_ns
        self.age = age
        self.hold_steps = int(hold_steps)
        self.ramp_v = float(ramp_v_per_step)
        self._starved = 0
        self.counts = {"steps": 0, "held_steps": 0, "superseded": 0, "late": 0, "applied": 0,
                       "slipped_steps": 0, "on_time": 0, "late_samples": 0, "blocks": 0, "late_blocks": 0,
                       "ramp_steps": 0}

    def sample(self, i: int) -> tuple[float, float]:
        """(v_left, v_right) [V] in force during step ``i`` (call with increasing ``i``)."""
        q, t0, dt, c = self.queue, self.t0_ns, self.dt_ns, self.counts
        half = dt // 2
        fresh, stamp_in, own = False, 0, False
        while q:
            stamp, vl, vr, first = q[0]
            k = stamp - t0 + half
            if k >= (i + 1) * dt:
                break                           # belongs to a later step
            q.popleft()
            if stamp < t0 - half:
                continue                        # from before this flight
            late = k < i * dt                   # its step was played without it
            if first:
                c["blocks"] += 1
                if late:
                    c["late_blocks"] += 1
            if late:
                c["late_samples"] += 1
            if fresh:
                c["superseded"] += 1
            fresh, stamp_in, own = True, stamp, not late
            self.hold = (vl, vr)
        if fresh:
            self._starved = 0
            age = t0 + i * dt - stamp_in
            if self.age is not None:
                self.age.add_ns(age if age > 0 else 0)
            c["applied"] += 1
            if own:
                c["on_time"] += 1
            if age > self.late_after_ns:
                c["late"] += 1
        else:
            c["held_steps"] += 1
            self._starved += 1
            if self._starved > self.hold_steps and self.hold != self.zero:
                c["ramp_steps"] += 1
                r = self.ramp_v
                self.hold = tuple(z if abs(v - z) <= r else (v - r if v > z else v + r)
                                  for v, z in zip(self.hold, self.zero))
        return self.hold
