"""Real-time mode of the plant simulator: the drive output's 10 kHz sample clock and the plant on it.

Used by :class:`bee_sim.plant_simulator_node.PlantSimulatorNode` when ``sim.realtime`` is true, with the same
scheduler as the controller (:class:`bee_common.realtime.DeadlineScheduler`, here on the system
clock). During a flight, step ``i`` covers ``[t0 + i dt, t0 + (i + 1) dt)`` of the system clock. The
integrator thread wakes at every truth instant (every ``sim.truth_period_steps`` steps: the mocap capture
grid), plays the steps of the truth periods that have passed and publishes the truth and a SimTick for each
(the state never runs ahead of the wall clock).

The drive plays like a buffered DAQ output (:class:`bee_sim.drive_playout.DriveHold`): every DriveSignal
block (any length) is stamped with its arrival time in this process when its callback runs; a sample plays
at the step its stamp falls in if it had arrived by the start of that step (its look-ahead samples,
``DriveSignal.lookahead_samples``, only where no block's own sample did), else it is dropped
(``rt_late_samples``; ``rt_late_blocks``: blocks whose first sample came too late). Playing by arrival
stamps makes the physics independent of when this thread gets to run: a late wake-up delays the truth and
the mocap, not the drive. A block whose first sample arrives after it was due is an underrun (counted:
``rt_underruns`` of ``rt_blocks_in``, ``flight_underrun_share``; ``flight_arrival_headroom``: stamp - arrival
of first samples). Steps without a sample of their own hold the last voltages for ``sim.rt_underrun_hold_s``,
then ramp them to the zero-drive level at ``sim.rt_underrun_ramp_vps`` (the mapper watchdog's rate) until
samples arrive again. /diagnostics: the sample clock's rate (``flight_step_rate_hz``), samples played at their
own step per second (``flight_played_rate_hz``), held / late / superseded / ramped counts and the drive age
(step start - stamp of the voltages in force: 0 when on time).

Every truth period (500 Hz) the state is published on ``/bee/truth/odom`` and in a ``SimTick`` (the mocap
emulator captures it); flights end as in lockstep. No ``/clock``.
"""
from __future__ import annotations

import collections
import os
import threading
import time

from bee_common.realtime import (DeadlineScheduler, Histogram, LoopStats, SchedulerParams, start_loop_thread,
                                  tune_thread)
from bee_sim.drive_playout import DriveHold

EXIT_LOOP_DIED = 70
MAX_CATCHUP_STEPS = 10000     # a wake-up later than 1 s of sim time: skip ahead (counted), do not replay


class RealtimePlantRunner:
    """The wall-clock integrator of a plant simulator node (see the module docstring)."""

    def __init__(self, node, sched: SchedulerParams, late_after_s: float, hold_s: float = 5e-3,
                 ramp_vps: float = 3000.0) -> None:
        self.node = node
        self.sched = sched
        self.dt_ns = int(round(node.p.dt_s * 1e9))
        self.hold_steps = int(round(hold_s / node.p.dt_s))
        self.ramp_v_per_step = ramp_vps * node.p.dt_s
        self._flight_wall_s = 0.0
        self.window_steps = node.p.truth_period_steps   # one tick per mocap capture
        self.late_after_ns = int(round(late_after_s * 1e9))
        self._lock = threading.Lock()                   # arrival stamp + queueing vs. the integrator's drain
        self._blocks: collections.deque[tuple] = collections.deque()
        self._go = threading.Event()
        self._stop = threading.Event()
        period_s = node.p.dt_s * self.window_steps
        self.loop_stats = LoopStats(period_s, 1.5 * period_s)
        self.drive_age = Histogram()
        self.counts: dict[str, int] = {}
        self._hold: DriveHold | None = None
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
        """Queue a DriveSignal block with its arrival time (one queue entry per block)."""
        t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        d = int(round(msg.dt_s * 1e9))
        with self._lock:
            arrival = time.time_ns()
            self._blocks.append((t, d, arrival, msg.voltage_left_v, msg.voltage_right_v, msg.lookahead_samples))
        f = self.node.flight
        if f is not None and t >= f.t0_ns:
            ahead = t - arrival                 # first sample due - its arrival here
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
        h = self._hold
        c = h.counts if h is not None else self.counts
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
        d["wake_steps"] = self.window_steps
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

    def _drain(self, hold: DriveHold) -> int:
        """Move the queued blocks into the playout buffer; returns the time of the drain (every block
        that arrived by then is in the buffer)."""
        with self._lock:
            now = time.time_ns()
            blocks, self._blocks = self._blocks, collections.deque()
        for t, d, arrival, vl, vr, ahead in blocks:
            hold.put(t, d, arrival, vl, vr, min(ahead, len(vl)))
        return now

    def _fly(self) -> None:
        node = self.node
        f = node.flight
        t0, dt, m = f.t0_ns, self.dt_ns, self.window_steps
        sched = DeadlineScheduler(node.p.dt_s * m, self.sched.spin_s, clock_ns=time.time_ns)
        sched.start(t0)                         # deadline k: the end of truth period k
        self.loop_stats.reset()
        self.drive_age.reset()
        mid = node.plant.true_calibration().v_mid_v
        hold = DriveHold(t0, dt, (mid, mid), self.late_after_ns, self.drive_age, self.hold_steps,
                         self.ramp_v_per_step)
        self._hold = hold
        self._flight_wall_s = 0.0
        while not self._stop.is_set() and node.flight is f:
            wake = sched.wait()
            self.loop_stats.woke(wake)
            now = self._drain(hold)
            self._flight_wall_s = (now - t0) * 1e-9
            # every step whose start has passed is decided (its samples had to arrive by then); play whole
            # truth periods of them
            i = hold.next_step
            target = ((now - t0) // dt + 1) // m * m
            if target - i > MAX_CATCHUP_STEPS:
                hold.skip(target - MAX_CATCHUP_STEPS - i)
                i = hold.next_step
            while i < target:
                vls, vrs = hold.play(m)
                i += m
                if not node.rt_integrate(vls, vrs, t0 + i * dt, True):
                    self.counts = hold.counts
                    self.loop_stats.done(wake, time.time_ns())
                    return          # the flight ended
            self.loop_stats.done(wake, time.time_ns())
        self.counts = hold.counts
