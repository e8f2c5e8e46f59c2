"""Real-time mode of the controller node: the 10 kHz loop on the wall clock, in its own thread.

Used by :class:`bee_control.controller_node.ControllerNode` when ``node.realtime`` is true (no
rclpy timer: :class:`bee_common.realtime.DeadlineScheduler`, absolute deadlines, sleep then spin).
Per period, on the system clock (the clock of the poses' capture stamps):

1. run what the executor thread handed over (mode requests, flight end) - the loop thread is the
   only one that touches the :class:`~bee_control.window_loop.WindowLoop`;
2. deliver the poses that arrived since the last period (capture stamps, on arrival);
3. ``WindowLoop.run(t, 1, period, deliveries)`` - the same control law as lockstep, one sample;
4. publish one WrenchBlock (n = 1), every ``state_every`` periods a ControllerState (500 Hz),
   and the step's flight events.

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
from bee_common.realtime import (DeadlineScheduler, Histogram, LoopStats, SchedulerParams, start_loop_thread,
                                  tune_thread)
from bee_control.trim_store import save_trim
from bee_control.window_loop import ModeRequest

ACTIVE_MODES = ("hover", "trajectory", "perch")
EXIT_LOOP_DIED = 70


class RealtimeRunner:
    """The wall-clock loop of a controller node (see the module docstring)."""

    def __init__(self, node, sched: SchedulerParams, period_s: float, state_every: int,
                 abort_stale_s: float) -> None:
        self.node = node
        self.sched = sched
        self.period_s = period_s
        self.state_every = state_every
        self.abort_stale_ns = int(abort_stale_s * 1e9)
        self._inbox: collections.deque[Callable[[], None]] = collections.deque()
        self._poses: collections.deque[tuple] = collections.deque()
        self._start_req: ModeRequest | None = None   # held until the first pose
        self._in_flight = False
        self._flight_hint = ""
        self._generated_id = False   # the flight id was made up (no ARMED event named it before it began)
        self._last_cap_ns = 0
        self._count = 0
        self.window = RateStats(period_s, 1.5 * period_s)
        self.flight_stats = LoopStats(period_s, 1.5 * period_s)   # miss: period > 150 us at 10 kHz
        self.pose_age = Histogram()        # step time - capture stamp, at the step that applies it
        self.pose_transport = Histogram()  # arrival in this process - capture stamp
        self._prev_totals = (0.0, 0.0)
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

    def request(self, req: ModeRequest) -> None:
        self._inbox.append(lambda: self._request(req))

    def on_armed(self, flight_id: str) -> None:
        self._inbox.append(lambda: self._armed(flight_id))

    def on_ended(self, flight_id: str) -> None:
        self._inbox.append(lambda: self._ended(flight_id))

    def diag(self) -> dict:
        d = self.window.drain()
        ticks, misses = d["ticks_total"], d["deadline_misses_total"]
        dt, dm = ticks - self._prev_totals[0], misses - self._prev_totals[1]
        self._prev_totals = (ticks, misses)
        d["deadline_miss_share"] = dm / dt if dt > 0 else 0.0
        d.update(self.flight_stats.summary("flight_"))
        d.update({"flight_" + k: v for k, v in self.pose_age.summary("pose_age").items()})
        d.update({"flight_" + k: v for k, v in self.pose_transport.summary("pose_transport").items()})
        d["in_flight"] = self._in_flight
        d["scheduler"] = "; ".join(self.tuning)
        return d

    # ------------------------------------------------------------------ loop thread
    def _main(self) -> None:
        try:
            self.tuning += tune_thread(self.sched)
            self.node.get_logger().info(f"real-time loop at {1.0 / self.period_s:.0f} Hz on the wall clock "
                                        f"(spin {self.sched.spin_s * 1e6:.0f} us; {'; '.join(self.tuning)})")
            sched = DeadlineScheduler(self.period_s, self.sched.spin_s)
            sched.start()
            stats, window = self.flight_stats, self.window
            while not self._stop.is_set():
                wake = sched.wait()
                window.tick(wake.now_ns * 1e-9)
                flying = self._in_flight          # flight_* statistics: from flight start to ENDED
                if flying:
                    stats.woke(wake)
                self._step()
                if flying:
                    stats.done(wake, time.perf_counter_ns())
        except Exception as exc:  # noqa: BLE001 - a dead loop must take the process down
            if self._stop.is_set() or not self.node.context.ok():
                return
            self.node.get_logger().fatal(f"real-time loop died: {exc!r}; exiting (the mapper's watchdog "
                                         f"ramps the drive down)")
            os._exit(EXIT_LOOP_DIED)

    def _step(self) -> None:
        inbox = self._inbox
        while inbox:
            inbox.popleft()()
        node, loop = self.node, self.node.loop
        t_ns = time.time_ns()
        deliveries = []
        poses = self._poses
        if poses:
            if self._start_req is not None:
                self._new_flight()
            while poses:
                cap_ns, pos, quat, arrival_ns = poses.popleft()
                deliveries.append((0, cap_ns * 1e-9, pos, quat))
                self.pose_age.add_ns(t_ns - cap_ns)
                self.pose_transport.add_ns(arrival_ns - cap_ns)
                self._last_cap_ns = cap_ns
            node.stats["poses"] += len(deliveries)
        elif loop.pending is not None and t_ns - self._last_cap_ns > self.abort_stale_ns \
                and loop.manager is not None and loop.manager.mode == "idle":
            # mocap lost while the request waited for a valid estimate: do not stay armed on trim
            loop.pending = None
            node._publish_event("aborted", f"mocap lost before arming ({(t_ns - self._last_cap_ns) * 1e-6:.0f} ms "
                                f"without a pose); flight start cancelled", t_ns * 1e-9, None)
        r = loop.run(t_ns * 1e-9, 1, self.period_s, deliveries)
        node.publish_wrench_sample(t_ns, self.period_s, r)
        node.stats["steps"] += 1
        self._count += 1
        if self._count % self.state_every == 0 and r.last is not None:
            node._publish_state(r.last, t_ns)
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
