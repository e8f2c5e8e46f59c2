"""Drive-signal mapper node: /bee/control/wrench (thrust, torques) -> /bee/drive (piezo voltages).

Every WrenchBlock is mapped sample by sample by the :class:`bee_control.mapper.DriveMapper` core
(amplitude for thrust, differential amplitude for roll, bias for pitch, split-cycle for yaw, hard
limits) and answered with one DriveSignal block of the same length and stamp.

Watchdog (real-time mode, :class:`bee_control.watchdog.Watchdog`): when no command arrives for
``node.watchdog_timeout_s`` of wall time the drive ramps to zero and an ``aborted`` FlightEvent says why.
The ramp goes out in blocks of ``watchdog_check_s`` samples flagged ``DriveSignal.WATCHDOG`` until a
command arrives again. A thread of its own sleeps until the trip time of the last command (then every
``watchdog_check_s`` while tripped), so the node wakes ~once per timeout, not once per check period. In lockstep the simulator cannot advance without a command, so the watchdog is
the simulator's stall detection instead.

Bad input never stops this node (it owns the watchdog): a WrenchBlock that cannot be mapped (arrays of
unequal length, dt_s not finite / not > 0 / coarser than 1 kHz, an invalid stamp) is refused and answered
with a ramp-down block of its length (flagged WATCHDOG), the rest of that flight is ramped down too, an
``aborted`` FlightEvent names the reason, and /diagnostics counts it (``bad_blocks_total``). Non-finite
samples are mapped as zero thrust and torque (``nonfinite_samples_total``); stamps that go back or repeat
are mapped and counted (``stamps_back_total``, ``stamps_repeated_total``).

``DriveSignal.limit_flags`` carries the message's own bits (rail, amplitude, bias, slew, thrust,
watchdog), translated from the core's; the core's split, torque and non-finite limits have no bit
in the message and show only in ``limit_hits_total``. Real time: a WrenchBlock of B samples is
mapped as a whole into one DriveSignal with the same stamp (the due time of its first sample: the
controller computes blocks ``rt_lead_s`` ahead) and ``node.rt_hold_ahead_s`` of look-ahead samples after
them that hold the block's last command (``DriveSignal.lookahead_samples``; the drive output plays them
only if the next block is late); /diagnostics adds how far ahead of
that due time each drive block goes out (``flight_drive_headroom``: stamp - publish time, system
clock) and how many went out already due (``flight_late_blocks``: the output will underrun).
"""
from __future__ import annotations

import dataclasses
import threading
import time

from rclpy.node import Node

from bee_control import mapper as core_bits
from bee_common import msg_util
from bee_control.mapper import DriveMapper, MapperParams
from bee_common.qos import EVENT_QOS, STREAM_QOS
from bee_common.node_support import Diagnostics, Group, declare_groups, reject_unknown_parameters, run_node
from bee_common.realtime import Histogram, SchedulerParams, tune_process, tune_thread
from bee_common.schema import param
from bee_control.watchdog import MAX_BLOCK_SAMPLES, Watchdog, wrench_block_problem
from bee_msgs.msg import DriveSignal, FlightEvent, WrenchBlock

# core limit bit -> DriveSignal bit (the core's split / torque / non-finite bits have none)
_MSG_BITS = ((core_bits.LIMIT_RAIL, DriveSignal.LIMIT_RAIL), (core_bits.LIMIT_AMPLITUDE, DriveSignal.LIMIT_AMPLITUDE),
             (core_bits.LIMIT_BIAS, DriveSignal.LIMIT_BIAS), (core_bits.LIMIT_SLEW, DriveSignal.LIMIT_SLEW),
             (core_bits.LIMIT_THRUST, DriveSignal.LIMIT_THRUST))


def msg_limit_flags(core_flags: int) -> int:
    """The DriveSignal limit bits for the mapper core's ``limit_flags``."""
    out = 0
    for core_bit, msg_bit in _MSG_BITS:
        if core_flags & core_bit:
            out |= msg_bit
    return out


@dataclasses.dataclass(frozen=True)
class MapperNodeParams:
    realtime: bool = param(False, doc="true: wall-clock operation with the watchdog; false: lockstep")
    watchdog_timeout_s: float = param(5e-3, 1e-4, 1.0, "s", "no command for this long -> ramp the drive to zero (real time)")
    watchdog_check_s: float = param(1e-3, 1e-4, 0.1, "s", "real time: ramp block length and check period "
                                    "while tripped (the trip itself is detected at the timeout)")
    rt_hold_ahead_s: float = param(2e-3, 0.0, 0.05, "s", "real time: each drive block carries this much more, "
                                   "holding the block's last command (DriveSignal.lookahead_samples), so a next "
                                   "block that comes late finds the output still running the carrier (0 = none)")
    rt_fifo_priority: int = param(0, 0, 99, "", "real time: SCHED_FIFO priority of the node's threads "
                                  "(0 = normal scheduling; needs CAP_SYS_NICE)")


class DriveMapperNode(Node):
    def __init__(self) -> None:
        super().__init__("drive_mapper")
        groups = declare_groups(self, GROUPS)
        self.mp = groups["mapper"]
        self.p = groups["node"]
        reject_unknown_parameters(self)
        self.core = DriveMapper(self.mp)
        self.seq = 0
        self.limit_hits = 0
        self.stats = {"blocks_in": 0, "blocks_out": 0, "samples_out": 0, "limit_hits_total": 0,
                      "watchdog_trips": 0, "bad_blocks_total": 0, "stamps_back_total": 0,
                      "stamps_repeated_total": 0}
        self.pub_drive = self.create_publisher(DriveSignal, "/bee/drive", STREAM_QOS)
        self.pub_event = self.create_publisher(FlightEvent, "/bee/flight/event", EVENT_QOS)
        if self.p.realtime:   # real-time blocks: take every queued one per dispatch
            from bee_common.realtime_ros import REALTIME_INPUT_QOS, drain_subscription
            drain_subscription(self, WrenchBlock, "/bee/control/wrench", self.on_wrench, REALTIME_INPUT_QOS)
        else:
            self.create_subscription(WrenchBlock, "/bee/control/wrench", self.on_wrench, STREAM_QOS)
        self._flight_id = None
        self._refused_flight = None        # flight whose drive is ramped down after a refused block
        self._last_stamp_ns = None
        self.headroom = Histogram()       # real time: block stamp - drive publish time (>= 0: ahead)
        self.late_blocks = 0              # real time: drive blocks published after their first sample was due
        # time a full ramp takes: the largest amplitude or bias at ramp_down_rate_vps
        full_ramp_s = max(self.mp.max_amplitude_v, self.mp.max_bias_v) / self.mp.ramp_down_rate_vps
        self.watchdog = Watchdog(self.p.watchdog_timeout_s, self.p.watchdog_check_s, full_ramp_s)
        self._lock = threading.Lock()      # real time: the watchdog thread vs. the executor's callbacks
        self._stop = threading.Event()
        self._wd_thread = None
        if self.p.realtime:
            notes = tune_thread(SchedulerParams()) + [tune_process(self.p.rt_fifo_priority)]
            self._wd_thread = threading.Thread(target=self._watchdog_loop, name="watchdog", daemon=True)
            self._wd_thread.start()        # after tune_process: it inherits the scheduling
            self.get_logger().info(f"real time: watchdog {self.p.watchdog_timeout_s * 1e3:.1f} ms; {'; '.join(notes)}")
        self.diag = Diagnostics(self, "drive_mapper", self._diag)

    def _diag(self) -> dict:
        d = dict(self.stats)
        d["nonfinite_samples_total"] = self.core.flag_counts["nonfinite"]
        d.update({f"limit_{name}_samples_total": n for name, n in self.core.flag_counts.items() if name != "nonfinite"})
        if self.p.realtime:
            d.update(self.headroom.summary("flight_drive_headroom"))
            d["flight_late_blocks"] = self.late_blocks
        return d

    def on_wrench(self, msg: WrenchBlock) -> None:
        with self._lock:
            self._on_wrench(msg)

    def _on_wrench(self, msg: WrenchBlock) -> None:
        self.stats["blocks_in"] += 1
        if msg.flight_id != self._flight_id:
            # a new flight: the slew limiter and ramp start from rest (decided by the block itself,
            # not by the arrival order of events, so lockstep flights stay reproducible)
            self._flight_id = msg.flight_id
            self.core.reset()
            self.headroom.reset()
            self.late_blocks = 0
            self._last_stamp_ns = None
        n = len(msg.thrust_n)
        problem = wrench_block_problem(n, len(msg.torque_x_n_m), len(msg.torque_y_n_m), len(msg.torque_z_n_m),
                                       msg.dt_s, msg.header.stamp.sec, msg.header.stamp.nanosec)
        if problem:
            self._refuse(msg, problem)
            return
        stamp_ns = msg_util.time_to_ns(msg.header.stamp)
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            self.stats["stamps_repeated_total" if stamp_ns == self._last_stamp_ns else "stamps_back_total"] += 1
        self._last_stamp_ns = stamp_ns
        self.watchdog.command(time.monotonic(), stamp_ns, n, msg.dt_s)
        t0_s = stamp_ns * 1e-9
        ahead = 0
        if msg.armed and self._refused_flight != msg.flight_id:
            if self.p.realtime and n:
                ahead = int(round(self.p.rt_hold_ahead_s / msg.dt_s))
            try:
                block = self.core.map_block(t0_s, msg.dt_s, msg.thrust_n, msg.torque_x_n_m,
                                            msg.torque_y_n_m, msg.torque_z_n_m, hold_ahead=ahead)
            except (ValueError, ArithmeticError) as exc:     # never die on input: refuse it instead
                self._refuse(msg, f"not mappable ({exc})")
                return
            flags = 0
        else:
            block = self.core.ramp_down_block(t0_s, msg.dt_s, n)
            flags = DriveSignal.WATCHDOG if self._refused_flight == msg.flight_id else 0
        self._publish(msg.header.stamp, msg.dt_s, block, flags, ahead)
        if self.p.realtime:
            ahead = stamp_ns - time.time_ns()
            self.headroom.add_ns(ahead)    # a late block counts in the 0 bin and in late_blocks
            if ahead < 0:
                self.late_blocks += 1

    def _refuse(self, msg: WrenchBlock, problem: str) -> None:
        """A block that cannot be mapped: count it, answer with a ramp-down block (so a lockstep simulator
        waiting for this window still gets its drive), ramp the rest of the flight down, say why once."""
        self.stats["bad_blocks_total"] += 1
        dt_s = self.watchdog.dt_s if problem.startswith("dt_s") else msg.dt_s
        valid_stamp = msg.header.stamp.sec >= 0 and 0 <= msg.header.stamp.nanosec < 1_000_000_000
        stamp = msg.header.stamp if valid_stamp else msg_util.ns_to_time(max(self.watchdog.next_ns, time.time_ns()))
        n = min(len(msg.thrust_n), MAX_BLOCK_SAMPLES)
        block = self.core.ramp_down_block(msg_util.time_to_ns(stamp) * 1e-9, dt_s, max(n, 1))
        self._publish(stamp, dt_s, block, DriveSignal.WATCHDOG)
        self.get_logger().error(f"refused WrenchBlock of flight '{msg.flight_id}': {problem}")
        if self._refused_flight != msg.flight_id:
            self._refused_flight = msg.flight_id
            ev = FlightEvent(kind=FlightEvent.ABORTED, source=self.get_name(),
                             reason=f"refused WrenchBlock: {problem}; drive ramped to zero")
            ev.header.stamp = stamp
            ev.flight_id = msg.flight_id
            self.pub_event.publish(ev)

    def _publish(self, stamp, dt_s: float, block, extra_flags: int = 0, lookahead: int = 0) -> None:
        out = DriveSignal()
        out.header.stamp = stamp
        out.sequence = self.seq
        self.seq += 1
        out.dt_s = dt_s
        out.voltage_left_v = list(block.v_left_v)
        out.voltage_right_v = list(block.v_right_v)
        out.carrier_phase_rad = list(block.carrier_phase_rad)
        out.limit_flags = msg_limit_flags(int(block.limit_flags)) | extra_flags
        self.limit_hits += int(block.limit_hits)
        out.limit_hits_total = self.limit_hits
        out.lookahead_samples = lookahead
        self.pub_drive.publish(out)
        self.stats["blocks_out"] += 1
        self.stats["samples_out"] += len(out.voltage_left_v) - lookahead
        self.stats["limit_hits_total"] = self.limit_hits

    def close(self) -> None:
        self._stop.set()
        if self._wd_thread is not None:
            self._wd_thread.join(timeout=2.0)

    def _watchdog_loop(self) -> None:
        """Real time: sleep until the watchdog can act, check, repeat (until the node closes)."""
        while not self._stop.is_set():
            with self._lock:
                wait_s = self.watchdog.next_check_s(time.monotonic()) - time.monotonic()
            if wait_s > 0 and self._stop.wait(wait_s):
                return
            with self._lock:
                self._watchdog()

    def _watchdog(self) -> None:
        step = self.watchdog.check(time.monotonic(), time.time_ns(), self.core.ramp_down_block)
        if step is None:
            return
        self._publish(msg_util.ns_to_time(step.t0_ns), step.dt_s, step.block, DriveSignal.WATCHDOG)
        if step.tripped:
            self.stats["watchdog_trips"] += 1
            ev = FlightEvent(kind=FlightEvent.ABORTED, source=self.get_name(),
                             reason=f"watchdog: no command for {step.silent_s * 1e3:.1f} ms "
                                    f"(limit {self.p.watchdog_timeout_s * 1e3:.1f} ms); drive ramped to zero")
            ev.header.stamp = msg_util.ns_to_time(step.t0_ns)
            ev.flight_id = self._flight_id or ""
            self.pub_event.publish(ev)
            self.get_logger().error(ev.reason)


DESCRIPTION = "Drive-signal mapper: thrust and body torques -> two piezo drive voltages at 10 kHz, with hard limits."
# the node's parameter groups: declared from this table and listed by --help
GROUPS = [Group("mapper.", MapperParams, "mapping and limits"), Group("node.", MapperNodeParams, "node")]


def main(args=None) -> int:
    return run_node(DriveMapperNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
