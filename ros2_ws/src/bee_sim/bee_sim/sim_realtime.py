"""Real-time mode of the plant simulator: integrate at 10 kHz on the wall clock, in a thread.

Used by :class:`bee_sim.plant_simulator_node.PlantSimulatorNode` when ``sim.realtime`` is true, with the same
scheduler as the controller (:class:`bee_common.realtime.DeadlineScheduler`). During a flight,
step ``i`` covers ``[t0 + i dt, t0 + (i + 1) dt)`` on the system clock and is integrated once that
interval has passed (the state never runs ahead of the wall clock; a late wake-up integrates the
missed steps in one block). Drive samples (``/bee/drive``, any block length) are applied at their
stamps: a sample is in force from the step its stamp falls in (rounded to the nearest step) and is
held until the next one. A sample that arrives after its step was integrated is applied at the
next step (real hardware also acts on a command only once it arrives); the counts say how often:

* ``held_steps``: steps without a sample of their own (the previous one held);
* ``superseded``: samples replaced by a newer one before their step came;
* ``late``: samples applied more than ``late_after_s`` after their stamp;
* drive age: step time - sample stamp when a sample takes effect (percentiles).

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

    def __init__(self, node, sched: SchedulerParams, late_after_s: float) -> None:
        self.node = node
        self.sched = sched
        self.dt_ns = int(round(node.p.dt_s * 1e9))
        self.window_steps = node.p.truth_period_steps   # one tick per mocap capture
        self.late_after_ns = int(round(late_after_s * 1e9))
        self._drive: collections.deque[tuple] = collections.deque()
        self._go = threading.Event()
        self._stop = threading.Event()
        self.loop_stats = LoopStats(node.p.dt_s, 1.5 * node.p.dt_s)
        self.drive_age = Histogram()
        self.counts: dict[str, int] = {}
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
        """Queue every sample of a DriveSignal block: (stamp ns, v_left, v_right)."""
        t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        d = int(round(msg.dt_s * 1e9))
        for k, (vl, vr) in enumerate(zip(msg.voltage_left_v, msg.voltage_right_v)):
            self._drive.append((t + k * d, vl, vr))

    def flight_started(self) -> None:
        """The node has reset the plant and set ``node.flight`` (t0 = ``node.t_ns``)."""
        self._go.set()

    def diag(self) -> dict:
        d = {"rt_" + k: v for k, v in self.counts.items()}
        d.update(self.loop_stats.summary("flight_"))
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
        sched = DeadlineScheduler(node.p.dt_s, self.sched.spin_s)
        sched.start(time.perf_counter_ns() - (time.time_ns() - t0))
        self.loop_stats.reset()
        self.drive_age.reset()
        mid = node.plant.true_calibration().v_mid_v
        hold = DriveHold(self._drive, t0, dt, (mid, mid), self.late_after_ns, self.drive_age)
        self.counts = hold.counts
        i = 0                                   # steps integrated so far
        while not self._stop.is_set() and node.flight is f:
            wake = sched.wait()
            self.loop_stats.woke(wake)
            target = wake.index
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
                        self.loop_stats.done(wake, time.perf_counter_ns())
                        return          # the flight ended
                    vls, vrs = [], []
            self.loop_stats.done(wake, time.perf_counter_ns())


class DriveHold:
    """Zero-order hold of drive samples on the step grid ``[t0 + i dt, t0 + (i + 1) dt)`` (plain Python).

    ``queue`` holds ``(stamp_ns, v_left_v, v_right_v)`` in arrival order (another thread may append).
    :meth:`sample` gives the voltages in force during step ``i``: the newest queued sample whose stamp
    rounds to a step <= i, else the previous one (``initial`` before any). Samples stamped before the
    flight are dropped; counts: ``held_steps``, ``superseded``, ``applied``, ``late`` (taking effect
    more than ``late_after_ns`` after the stamp); ``age`` (a Histogram) gets step time - stamp."""

    def __init__(self, queue: collections.deque, t0_ns: int, dt_ns: int, initial: tuple[float, float],
                 late_after_ns: int, age: Histogram | None = None) -> None:
        if dt_ns <= 0:
            raise ValueError(f"dt_ns must be > 0, got {dt_ns!r}")
        self.queue = queue
        self.t0_ns, self.dt_ns = int(t0_ns), int(dt_ns)
        self.hold = (float(initial[0]), float(initial[1]))
        self.late_after_ns = late_after_ns
        self.age = age
        self.counts = {"steps": 0, "held_steps": 0, "superseded": 0, "late": 0, "applied": 0,
                       "slipped_steps": 0}

    def sample(self, i: int) -> tuple[float, float]:
        """(v_left, v_right) [V] in force during step ``i`` (call with increasing ``i``)."""
        q, t0, dt, c = self.queue, self.t0_ns, self.dt_ns, self.counts
        half = dt // 2
        fresh, stamp_in = False, 0
        while q:
            stamp, vl, vr = q[0]
            if stamp - t0 + half >= (i + 1) * dt:
                break                           # belongs to a later step
            q.popleft()
            if stamp < t0 - half:
                continue                        # from before this flight
            if fresh:
                c["superseded"] += 1
            fresh, stamp_in = True, stamp
            self.hold = (vl, vr)
        if fresh:
            age = t0 + i * dt - stamp_in
            if self.age is not None:
                self.age.add_ns(age if age > 0 else 0)
            c["applied"] += 1
            if age > self.late_after_ns:
                c["late"] += 1
        else:
            c["held_steps"] += 1
        return self.hold
