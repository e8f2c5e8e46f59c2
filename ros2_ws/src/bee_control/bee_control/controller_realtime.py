"""Real-time mode of the controller node: the 10 kHz control law on the wall clock, in blocks.

Used by :class:`bee_control.controller_node.ControllerNode` when ``node.realtime`` is true (no
rclpy timer: a loop thread on the system clock). The control law still runs every 100 us sample, but
the samples go out in blocks (:class:`bee_common.realtime.BlockPlanner`; docs/interfaces.md, real-time
block protocol): the loop wakes when a pose arrives, or at the latest ``node.rt_min_lead_s`` before the
next sample is due if none comes, and computes the samples up to ``node.rt_lead_s`` plus one block of
``B = node.rt_block_samples`` (one mocap period) after the wake-up. With poses every B samples that is one
block of B samples per pose, its first sample due ``rt_lead_s`` after the pose arrived. Per block:

1. run what the executor thread handed over (mode requests, flight end) - the loop thread is the
   only one that touches the :class:`~bee_control.window_loop.WindowLoop`;
2. deliver the poses that arrived since the last block (capture stamps) before sample 0;
3. ``WindowLoop.run(t_due, n, dt, deliveries)`` - the same control law as lockstep; the estimator
   predicts to each sample's due time, which compensates the lead;
4. publish one WrenchBlock of the n samples stamped with the due time of its first sample, a
   ControllerState at every ``state_every``-th sample of the 10 kHz grid (500 Hz), and the block's
   flight events.

A block is never computed for a first sample due in less than the minimum lead: after a late wake-up the
loop jumps ahead (counted: ``skipped_samples``); the drive output holds meanwhile (bee_sim.sim_realtime).
Figures on /diagnostics (``flight_*``: since the flight began): wake-up rate and misses (a wake-up period
longer than 1.5 mocap periods), lateness behind the deadline, compute time per block, the pipeline latency
pose arrival -> due time of the first sample computed with it (``pipeline_latency``), capture stamp -> that
due time (``pose_age``, the capture -> drive latency) and capture -> arrival (``pose_transport``).

Flights: a SetMode (other than idle) made while no flight runs is held until poses arrive; the
first pose after it starts a flight (fresh estimator and controller, trim from the trim file) and
hands the request to the loop, which arms it once the estimate is valid, exactly as in lockstep.
Until then the loop is idle and streams disarmed blocks (the mapper's watchdog sees a live
controller). If poses stop while the request waits for a valid estimate, the start is cancelled
with an ``aborted`` event; once flying, the FlightManager aborts on stale mocap
(``modes.abort_stale_s``) and the blocks go out disarmed. The flight id is the one of the last
ARMED event of another node (the simulator's), else ``realtime/<n>``; an ENDED event of that
flight sets idle and saves the trim (in a helper thread: no file I/O in the loop).
"""
from __future__ import annotations

import collections
import os
import threading
import time
from typing import Callable

from bee_common.node_support import RateStats
from bee_common.realtime import (BlockPlanner, Histogram, LoopStats, SchedulerParams, Wake, start_loop_thread,
                                  tune_thread)
from bee_control.trim_store import save_trim
from bee_control.window_loop import ModeRequest

ACTIVE_MODES = ("hover", "trajectory", "perch")
EXIT_LOOP_DIED = 70


class RealtimeRunner:
    """The wall-clock loop of a controller node (see the module docstring)."""

    def __init__(self, node, sched: SchedulerParams, period_s: float, state_every: int,
                 abort_stale_s: float, block_samples: int = 1, lead_s: float = 0.0,
                 min_lead_s: float = 0.0) -> None:
        self.node = node
        self.sched = sched
        self.period_s = period_s
        self.dt_ns = int(round(period_s * 1e9))
        self.blocks = BlockPlanner(self.dt_ns, block_samples, int(round(lead_s * 1e9)),
                                   int(round(min_lead_s * 1e9)))
        self.block_s = period_s * block_samples
        self._pose_event = threading.Event()
        self.state_every = state_every
        self.abort_stale_ns = int(abort_stale_s * 1e9)
        self._inbox: collections.deque[Callable[[], None]] = collections.deque()
        self._poses: collections.deque[tuple] = collections.deque()
        self._start_req: ModeRequest | None = None   # held until the first pose
        self._in_flight = False
        self._flight_hint = ""
        self._generated_id = False   # the flight id was made up (no ARMED event named it before it began)
        self._last_cap_ns = 0
        self.window = RateStats(self.block_s, 1.5 * self.block_s)
        self.flight_stats = LoopStats(self.block_s, 1.5 * self.block_s)   # miss: wake-up period > 1.5 blocks (mocap periods)
        self.pose_age = Histogram()        # due time of the first sample using a pose - capture stamp
        self.pose_transport = Histogram()  # arrival in this process - capture stamp
        self.pipeline = Histogram()        # due time of the first sample using a pose - its arrival here
        self._skipped0 = 0                 # skipped_samples when the flight began
        self._prev_totals = (0.0, 0.0)
        self._prev_samples: tuple[float | None, int] = (None, 0)
        self.tuning: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name="control_10khz", daemon=True)

    # ------------------------------------------------------------------ executor thread side
    def start(self) -> None:
        """Start the loop thread (with ``fifo_priority`` > 0 the node's threads first go SCHED_FIFO one below)."""
        start_loop_thread(self._thread, self.sched.fifo_priority, self.tuning)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def on_pose(self, cap_ns: int, pos: tuple, quat: tuple) -> None:
        self._poses.append((cap_ns, pos, quat, time.time_ns()))
        self._pose_event.set()             # the loop computes the next block now

    def request(self, req: ModeRequest) -> None:
        self._inbox.append(lambda: self._request(req))

    def on_armed(self, flight_id: str) -> None:
        self._inbox.append(lambda: self._armed(flight_id))

    def on_ended(self, flight_id: str) -> None:
        self._inbox.append(lambda: self._ended(flight_id))

    def diag(self) -> dict:
        d = self.window.drain()      # rate_hz: blocks (wake-ups) per second
        now, steps = time.monotonic(), self.node.stats["steps"]
        t_prev, s_prev = self._prev_samples
        if t_prev is not None and now > t_prev:
            d["sample_rate_hz"] = (steps - s_prev) / (now - t_prev)   # samples computed per second (10 kHz)
        self._prev_samples = (now, steps)
        ticks, misses = d["ticks_total"], d["deadline_misses_total"]
        dt, dm = ticks - self._prev_totals[0], misses - self._prev_totals[1]
        self._prev_totals = (ticks, misses)
        d["deadline_miss_share"] = dm / dt if dt > 0 else 0.0
        d.update(self.flight_stats.summary("flight_"))
        d.update({"flight_" + k: v for k, v in self.pose_age.summary("pose_age").items()})
        d.update({"flight_" + k: v for k, v in self.pose_transport.summary("pose_transport").items()})
        d.update({"flight_" + k: v for k, v in self.pipeline.summary("pipeline_latency").items()})
        b = self.blocks
        d["block_samples"] = b.samples
        d["lead_us"] = b.lead_ns * 1e-3
        d["min_lead_us"] = b.min_lead_ns * 1e-3
        d["skipped_samples_total"] = b.skipped_samples
        d["flight_skipped_samples"] = b.skipped_samples - self._skipped0
        d["in_flight"] = self._in_flight
        d["scheduler"] = "; ".join(self.tuning)
        return d

    # ------------------------------------------------------------------ loop thread
    def _main(self) -> None:
        try:
            self.tuning += tune_thread(self.sched)
            b = self.blocks
            self.node.get_logger().info(
                f"real-time loop at {1.0 / self.period_s:.0f} Hz on the wall clock: a block per pose "
                f"({b.samples} samples = {self.block_s * 1e3:.2f} ms at the mocap rate), lead "
                f"{b.lead_ns * 1e-6:.2f} ms, at least {b.min_lead_ns * 1e-6:.2f} ms ({'; '.join(self.tuning)})")
            b.start(time.time_ns())
            stats, window, event, stop = self.flight_stats, self.window, self._pose_event, self._stop
            k = 0
            while not stop.is_set():
                deadline = b.deadline_ns()
                wait_ns = deadline - time.time_ns()
                if wait_ns > 0:
                    event.wait(wait_ns * 1e-9)
                event.clear()
                now = time.time_ns()
                k += 1
                wake = Wake(k, min(deadline, now), now, 0)
                window.tick(now * 1e-9)
                flying = self._in_flight          # flight_* statistics: from flight start to ENDED
                if flying:
                    stats.woke(wake)
                self._step(now)
                if flying:
                    stats.done(wake, time.time_ns())
        except Exception as exc:  # noqa: BLE001 - a dead loop must take the process down
            if self._stop.is_set() or not self.node.context.ok():
                return
            self.node.get_logger().fatal(f"real-time loop died: {exc!r}; exiting (the mapper's watchdog "
                                         f"ramps the drive down)")
            os._exit(EXIT_LOOP_DIED)

    def _step(self, now_ns: int) -> None:
        inbox = self._inbox
        while inbox:
            inbox.popleft()()
        node, loop = self.node, self.node.loop
        due_ns, n = self.blocks.plan(now_ns)
        if n == 0:
            return                            # computed up to a block ahead already: the poses wait
        deliveries = []
        poses = self._poses
        if poses:
            if self._start_req is not None:
                self._new_flight()
            while poses:
                cap_ns, pos, quat, arrival_ns = poses.popleft()
                deliveries.append((0, cap_ns * 1e-9, pos, quat))
                self.pose_age.add_ns(due_ns - cap_ns)
                self.pose_transport.add_ns(arrival_ns - cap_ns)
                self.pipeline.add_ns(due_ns - arrival_ns)
                self._last_cap_ns = cap_ns
            node.stats["poses"] += len(deliveries)
        elif loop.pending is not None and now_ns - self._last_cap_ns > self.abort_stale_ns \
                and loop.manager is not None and loop.manager.mode == "idle":
            # mocap lost while the request waited for a valid estimate: do not stay armed on trim
            loop.pending = None
            node._publish_event("aborted", f"mocap lost before arming ({(now_ns - self._last_cap_ns) * 1e-6:.0f} ms "
                                f"without a pose); flight start cancelled", now_ns * 1e-9, None)
        every = self.state_every
        first = (every - 1 - due_ns // self.dt_ns) % every    # ControllerState on the 10 kHz grid (500 Hz)
        r = loop.run(due_ns * 1e-9, n, self.period_s, deliveries, keep=range(first, n, every))
        node.publish_wrench_block(due_ns, self.period_s, r)
        node.stats["steps"] += n
        for j, step in r.kept:
            node._publish_state(step, due_ns + j * self.dt_ns)
        for kind, reason, t in r.events:
            node._publish_event(kind, reason, t, r.last)

    def _flying(self) -> bool:
        loop = self.node.loop
        m = loop.manager
        return self._in_flight and m is not None and (m.mode in ACTIVE_MODES or loop.pending is not None
                                                      or loop.deferred is not None)

    def _request(self, req: ModeRequest) -> None:
        loop = self.node.loop
        if req.mode == "idle":
            self._start_req = None
            loop.pending, loop.deferred = None, None
            if loop.manager is not None and loop.manager.mode != "idle":
                loop.manager.set_mode("idle", time.time_ns() * 1e-9)
        elif self._flying():
            loop.request(req)          # a mode change in flight, as in lockstep
        else:
            self._start_req = req      # the flight starts with the next pose

    def _armed(self, flight_id: str) -> None:
        """Another node (the simulator) armed flight ``flight_id``: the name of the flight we start
        next, or of the one that just started if its first pose came before this event."""
        if self._in_flight and self._generated_id:
            self.node.flight_id, self._generated_id = flight_id, False
        else:
            self._flight_hint = flight_id

    def _new_flight(self) -> None:
        node, loop = self.node, self.node.loop
        self._save_trim()
        self._generated_id = not self._flight_hint
        node.flight_id = self._flight_hint or f"realtime/{node.stats['flights'] + 1}"
        self._flight_hint = ""
        node.controller_type = node.next_controller_type
        loop.new_flight()
        loop.request(self._start_req)
        self._start_req = None
        self._in_flight = True
        node.stats["flights"] += 1
        self.flight_stats.reset()
        self.pose_age.reset()
        self.pose_transport.reset()
        self.pipeline.reset()
        self._skipped0 = self.blocks.skipped_samples

    def _ended(self, flight_id: str) -> None:
        node, loop = self.node, self.node.loop
        if not self._in_flight or (flight_id and not self._generated_id and flight_id != node.flight_id):
            return
        self._in_flight = False
        self._save_trim()
        loop.pending, loop.deferred = None, None
        m = loop.manager
        if m is not None and m.mode != "idle":
            try:
                m.set_mode("idle", time.time_ns() * 1e-9)
            except ValueError:
                pass

    def _save_trim(self) -> None:
        node = self.node
        m = node.loop.manager
        if m is None or not node.p.trim_file:
            return
        est, note = m.trim_estimates, f"after {node.flight_id}"

        def write() -> None:
            try:
                save_trim(node.p.trim_file, est, note=note)
            except (OSError, ValueError) as exc:
                node.get_logger().error(f"could not save trim estimates: {exc}")
        threading.Thread(target=write, name="trim_writer", daemon=True).start()
