"""Mocap emulator node: VICON-like 500 Hz poses of the simulated robot on /bee/mocap/pose.

Same topic and type as the mocap bridge (geometry_msgs/PoseStamped, stamp = capture time), with
seeded noise, latency, dropouts, tracking losses near the wall and rare outliers (the
:class:`bee_sim.mocap_emulator.MocapEmulator` core).

Lockstep: on every ``/bee/sim/tick`` it captures the true poses the tick carries at this flight's
capture instants since the previous tick (``truth_stamps``: the simulator's truth grid must hold
them), then publishes the poses whose delivery time falls inside the window and a
``/bee/sim/mocap_sync`` naming them and their delivery step, which is what the controller waits for.
Each flight reseeds the emulator from the flight seed, so a flight is reproducible.

Real time (``emulator.realtime: true``): every SimTick is a capture (the simulator ticks at the mocap
rate); a delivered sample is held and published at capture + latency on the wall clock by a
delivery thread (:func:`bee_common.realtime.sleep_until_ns`), stamped with its capture time (the
tick's system-clock stamp). No MocapSync. A sample whose delivery time has already passed when its
tick arrives goes out at once and counts as ``late``.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node

from bee_common import msg_util
from bee_common.qos import STREAM_QOS
from bee_common.node_support import Diagnostics, Group, declare_groups, reject_unknown_parameters, run_node
from bee_common.realtime import Histogram, SchedulerParams, sleep_until_ns, tune_process, tune_thread
from bee_common.schema import param
from bee_msgs.msg import MocapSync, SimTick

from bee_sim.closed_loop import delivery_step
from bee_sim.mocap_emulator import MocapEmulator, MocapParams


@dataclasses.dataclass(frozen=True)
class EmulatorNodeParams:
    frame_id: str = param("world", doc="frame id of the published poses")
    wall_x_m: float = param(0.104, -1.0, 1.0, "m", "wall plane X, for tracking losses near the wall")
    realtime: bool = param(False, doc="true: capture every SimTick and publish at capture + latency on the "
                           "wall clock (no MocapSync); false: lockstep")
    rt_spin_s: float = param(0.0, 0.0, 0.01, "s", "real time: busy-wait this long before each delivery time "
                             "(0 = sleep only: the controller uses the capture stamp, so tens of us of "
                             "wake-up lateness cost nothing, and spinning takes CPU from the chain)")
    rt_fifo_priority: int = param(0, 0, 99, "", "real time: SCHED_FIFO priority of the node's threads "
                                  "(0 = normal scheduling; needs CAP_SYS_NICE)")


class MocapEmulatorNode(Node):
    def __init__(self) -> None:
        super().__init__("mocap_emulator")
        groups = declare_groups(self, GROUPS)
        self.mp = groups["mocap"]
        self.p = groups["emulator"]
        reject_unknown_parameters(self)
        self.core = MocapEmulator(self.mp, np.random.default_rng(0))
        self.period_ns = msg_util.s_to_ns(self.mp.period_s)
        self.flight_id = None
        self.queue = []  # MocapSample waiting for delivery, in capture order
        self._last_tick_ns: int | None = None   # lockstep: stamp of this flight's previous tick
        self._refused = ""
        self.stats = {"captured": 0, "dropped": 0, "published": 0, "windows": 0, "refused_windows": 0}
        self.pub_pose = self.create_publisher(PoseStamped, "/bee/mocap/pose", STREAM_QOS)
        self.pub_sync = None
        if self.p.realtime:
            self._rt_base_ns = 0
            self._rt_due: collections.deque[tuple[int, PoseStamped]] = collections.deque()
            self._rt_cv = threading.Condition()
            self._rt_stop = False
            self.stats.update(late=0)
            self.delivery_error = Histogram()     # publish time - (capture + latency)
            note = tune_process(self.p.rt_fifo_priority)    # the delivery thread inherits it
            self.get_logger().info(f"real time: delivery at capture + {self.mp.latency_s * 1e3:.1f} ms; {note}")
            self._rt_thread = threading.Thread(target=self._rt_deliver, name="mocap_delivery", daemon=True)
            self._rt_thread.start()
        else:
            self.pub_sync = self.create_publisher(MocapSync, "/bee/sim/mocap_sync", STREAM_QOS)
        self.create_subscription(SimTick, "/bee/sim/tick", self.on_tick, STREAM_QOS)
        self.diag = Diagnostics(self, "mocap_emulator", self._diag)

    def _diag(self) -> dict:
        d = dict(self.stats)
        if self.p.realtime:
            d.update(self.delivery_error.summary("delivery_error"))
        return d

    def _sync(self, tick: SimTick) -> MocapSync:
        sync = MocapSync()
        sync.header.stamp = tick.header.stamp
        sync.header.frame_id = self.p.frame_id
        sync.window = tick.window
        sync.steps = tick.steps
        sync.dt_s = tick.dt_s
        sync.flight_id = tick.flight_id
        return sync

    def _refuse(self, why: str, tick: SimTick) -> None:
        """A window without poses (the lockstep goes on; the controller aborts once mocap is stale)."""
        self.stats["refused_windows"] += 1
        if why != self._refused:
            self._refused = why
            self.get_logger().error(f"no poses published: {why}")
        self.pub_sync.publish(self._sync(tick))

    def near_wall(self, x_m: float) -> bool:
        return (self.p.wall_x_m - x_m) < self.mp.near_wall_distance_m

    def on_tick(self, tick: SimTick) -> None:
        if self.p.realtime:
            self._rt_tick(tick)
            return
        t_ns = msg_util.time_to_ns(tick.header.stamp)
        window_ns = msg_util.s_to_ns(tick.steps * tick.dt_s)
        if tick.flight_id != self.flight_id:
            self.flight_id = tick.flight_id
            self.core.reseed(int(tick.flight_seed))
            self.queue.clear()
            self._last_tick_ns = None
        # every pose delivered in this window must have been captured by its start
        latency_ns = msg_util.s_to_ns(self.mp.latency_s)
        if window_ns > latency_ns + self.period_ns:
            self._refuse(f"lockstep window {window_ns * 1e-6:g} ms exceeds mocap latency + period "
                         f"({(latency_ns + self.period_ns) * 1e-6:g} ms): poses due in it are not yet captured",
                         tick)
            return
        truth = {msg_util.time_to_ns(st): pose for st, pose in zip(tick.truth_stamps, tick.truth_poses)}
        first = t_ns if self._last_tick_ns is None else self._last_tick_ns + 1
        self._last_tick_ns = t_ns
        c_ns = -(-first // self.period_ns) * self.period_ns      # capture instants in (last tick, t_k]
        while c_ns <= t_ns:
            pose = truth.get(c_ns)
            if pose is None:
                self._refuse(f"capture instant {c_ns * 1e-9:.4f} s is not on the simulator's truth grid "
                             f"(mocap period {self.mp.period_s} s vs sim.truth_period_steps)", tick)
                return
            p, q = pose.position, pose.orientation
            sample = self.core.capture(c_ns * 1e-9, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w),
                                       self.near_wall(p.x))
            if sample is None:
                self.stats["dropped"] += 1
            else:
                self.stats["captured"] += 1
                self.queue.append(sample)
            c_ns += self.period_ns
        sync = self._sync(tick)
        end_ns = t_ns + window_ns
        keep = []
        for s in self.queue:
            d_ns = msg_util.s_to_ns(s.delivery_time_s)
            if d_ns >= end_ns:
                keep.append(s)
                continue
            msg = PoseStamped()
            msg.header.stamp = msg_util.ns_to_time(msg_util.s_to_ns(s.capture_time_s))
            msg.header.frame_id = self.p.frame_id
            msg_util.set_point(msg.pose.position, s.position_m)
            msg_util.set_quat(msg.pose.orientation, s.quat_xyzw)
            self.pub_pose.publish(msg)
            self.stats["published"] += 1
            sync.capture_stamps.append(msg.header.stamp)
            sync.delivery_step.append(delivery_step(s.delivery_time_s, t_ns * 1e-9, tick.dt_s, tick.steps))
        self.queue = keep
        self.stats["windows"] += 1
        self.pub_sync.publish(sync)

    # ------------------------------------------------------------------ real time
    def _rt_tick(self, tick: SimTick) -> None:
        t_ns = msg_util.time_to_ns(tick.header.stamp)
        if tick.flight_id != self.flight_id:
            self.flight_id = tick.flight_id
            self.core.reseed(int(tick.flight_seed))
            self._rt_base_ns = t_ns   # capture times relative to the flight start: exact frame grid
        p, q = tick.true_pose.position, tick.true_pose.orientation
        s = self.core.capture((t_ns - self._rt_base_ns) * 1e-9, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w),
                              self.near_wall(p.x))
        if s is None:
            self.stats["dropped"] += 1
            return
        self.stats["captured"] += 1
        msg = PoseStamped()
        msg.header.stamp = tick.header.stamp          # capture time (system clock)
        msg.header.frame_id = self.p.frame_id
        msg_util.set_point(msg.pose.position, s.position_m)
        msg_util.set_quat(msg.pose.orientation, s.quat_xyzw)
        with self._rt_cv:
            self._rt_due.append((t_ns + msg_util.s_to_ns(self.mp.latency_s), msg))
            self._rt_cv.notify()

    def _rt_deliver(self) -> None:
        tune_thread(SchedulerParams())   # timer slack 1 ns for this thread, GIL switch interval
        spin_ns = int(self.p.rt_spin_s * 1e9)
        while True:
            with self._rt_cv:
                while not self._rt_due and not self._rt_stop:
                    self._rt_cv.wait(0.5)
                if self._rt_stop:
                    return
                due_ns, msg = self._rt_due.popleft()
            now_sys = time.time_ns()
            if due_ns > now_sys:
                sleep_until_ns(time.perf_counter_ns() + (due_ns - now_sys), spin_ns)
            else:
                self.stats["late"] += 1
            try:
                self.pub_pose.publish(msg)
            except Exception:  # noqa: BLE001 - publisher gone at shutdown
                return
            self.delivery_error.add_ns(max(0, time.time_ns() - due_ns))
            self.stats["published"] += 1

    def close(self) -> None:
        if self.p.realtime:
            with self._rt_cv:
                self._rt_stop = True
                self._rt_cv.notify()
            self._rt_thread.join(timeout=2.0)


DESCRIPTION = "Mocap emulator: 500 Hz noisy, delayed, occasionally missing poses of the simulated robot."
# the node's parameter groups: declared from this table and listed by --help
GROUPS = [Group("mocap.", MocapParams, "mocap model"), Group("emulator.", EmulatorNodeParams, "node")]


def main(args=None) -> int:
    return run_node(MocapEmulatorNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
