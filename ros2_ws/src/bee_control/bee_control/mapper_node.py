"""Drive-signal mapper node: /bee/control/wrench (thrust, torques) -> /bee/drive (piezo voltages).

Every WrenchBlock is mapped sample by sample by the :class:`bee_control.mapper.DriveMapper` core
(amplitude for thrust, differential amplitude for roll, bias for pitch, split-cycle for yaw, hard
limits) and answered with one DriveSignal block of the same length and stamp.

Watchdog (real-time mode): when no command arrives for ``node.watchdog_timeout_s`` of wall time the
drive ramps to zero and an ``aborted`` FlightEvent says why. In lockstep the simulator cannot advance
without a command, so the watchdog is the simulator's stall detection instead.
"""
from __future__ import annotations

import dataclasses
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from bee_control import msg_util
from bee_control.mapper import DriveMapper, MapperParams
from bee_control.qos import EVENT_QOS, STREAM_QOS
from bee_control.node_support import Diagnostics, Group, declare_group, reject_unknown_parameters, run_node
from bee_control.schema import param
from bee_msgs.msg import DriveSignal, FlightEvent, WrenchBlock


@dataclasses.dataclass(frozen=True)
class MapperNodeParams:
    realtime: bool = param(False, doc="true: wall-clock operation with the watchdog; false: lockstep")
    watchdog_timeout_s: float = param(5e-3, 1e-4, 1.0, "s", "no command for this long -> ramp the drive to zero (real time)")
    watchdog_check_s: float = param(5e-4, 1e-4, 0.1, "s", "watchdog check period (real time)")


class DriveMapperNode(Node):
    def __init__(self) -> None:
        super().__init__("drive_mapper")
        self.mp = declare_group(self, "mapper.", MapperParams)
        self.p = declare_group(self, "node.", MapperNodeParams)
        reject_unknown_parameters(self)
        self.core = DriveMapper(self.mp)
        self.seq = 0
        self.limit_hits = 0
        self.stats = {"blocks_in": 0, "blocks_out": 0, "samples_out": 0, "limit_hits_total": 0,
                      "watchdog_trips": 0}
        self.pub_drive = self.create_publisher(DriveSignal, "/bee/drive", STREAM_QOS)
        self.pub_event = self.create_publisher(FlightEvent, "/bee/flight/event", EVENT_QOS)
        self.create_subscription(WrenchBlock, "/bee/control/wrench", self.on_wrench, STREAM_QOS)
        self._flight_id = None
        self._last_cmd_wall = None
        self._tripped = False
        self._dt_s = 1e-4
        if self.p.realtime:
            self.create_timer(self.p.watchdog_check_s, self._watchdog,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diag = Diagnostics(self, "drive_mapper", lambda: dict(self.stats))

    def on_wrench(self, msg: WrenchBlock) -> None:
        self.stats["blocks_in"] += 1
        if msg.flight_id != self._flight_id:
            # a new flight: the slew limiter and ramp start from rest (decided by the block itself,
            # not by the arrival order of events, so lockstep flights stay reproducible)
            self._flight_id = msg.flight_id
            self.core.reset()
        self._last_cmd_wall = time.monotonic()
        self._tripped = False
        t0_s = msg_util.time_to_ns(msg.header.stamp) * 1e-9
        self._dt_s = msg.dt_s
        n = len(msg.thrust_n)
        if msg.armed:
            block = self.core.map_block(t0_s, msg.dt_s, msg.thrust_n, msg.torque_x_nm,
                                        msg.torque_y_nm, msg.torque_z_nm)
        else:
            block = self.core.ramp_down_block(t0_s, msg.dt_s, n)
        self._publish(msg.header.stamp, msg.dt_s, block)

    def _publish(self, stamp, dt_s: float, block) -> None:
        out = DriveSignal()
        out.header.stamp = stamp
        out.sequence = self.seq
        self.seq += 1
        out.dt_s = dt_s
        out.voltage_left_v = list(block.v_left_v)
        out.voltage_right_v = list(block.v_right_v)
        out.carrier_phase_rad = list(block.carrier_phase_rad)
        out.limit_flags = int(block.limit_flags)
        self.limit_hits += int(block.limit_hits)
        out.limit_hits_total = self.limit_hits
        self.pub_drive.publish(out)
        self.stats["blocks_out"] += 1
        self.stats["samples_out"] += len(out.voltage_left_v)
        self.stats["limit_hits_total"] = self.limit_hits

    def _watchdog(self) -> None:
        if self._last_cmd_wall is None:
            return
        silent_s = time.monotonic() - self._last_cmd_wall
        if silent_s < self.p.watchdog_timeout_s:
            return
        now = self.get_clock().now()
        n = max(1, int(round(self.p.watchdog_check_s / self._dt_s)))
        block = self.core.ramp_down_block(now.nanoseconds * 1e-9, self._dt_s, n)
        self._publish(now.to_msg(), self._dt_s, block)
        if not self._tripped:
            self._tripped = True
            self.stats["watchdog_trips"] += 1
            ev = FlightEvent(kind=FlightEvent.ABORTED, source=self.get_name(),
                             reason=f"watchdog: no command for {silent_s * 1e3:.1f} ms "
                                    f"(limit {self.p.watchdog_timeout_s * 1e3:.1f} ms); drive ramped to zero")
            ev.header.stamp = now.to_msg()
            self.pub_event.publish(ev)
            self.get_logger().error(ev.reason)


DESCRIPTION = "Drive-signal mapper: thrust and body torques -> two piezo drive voltages at 10 kHz, with hard limits."
GROUPS = [Group("mapper.", MapperParams, "mapping and limits"), Group("node.", MapperNodeParams, "node")]


def main(args=None) -> int:
    return run_node(DriveMapperNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
