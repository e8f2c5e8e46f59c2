"""Mocap bridge node: a motion-capture server (libmotioncapture) -> /bee/mocap/pose.

Same topic, type and conventions as the mocap emulator (geometry_msgs/PoseStamped, STREAM_QOS):
stamp = capture time = arrival - ``bridge.system_latency_s`` on the system clock, position in metres,
quaternion xyzw (the library's ``rotation.x, .y, .z, .w``; normalised, sign-continuous), frame id
``bridge.frame_id``.  One node serves vicon, optitrack, qualisys, vrpn and mock (``bridge.type``).

The library runs in a reader child process (its connect holds the GIL and may never return, and
VICON's waitForNextFrame spins for ever without a server; only a process can be stopped).  The
node's reader thread blocks on that child's pipe and publishes from there; a frame missing the
subject publishes nothing and counts as an occlusion; no frame for ``bridge.frame_timeout_s`` ->
the child is killed and the bridge reconnects with exponential backoff.  At start-up an unreachable
server ends the node within ``bridge.connect_timeout_s`` with exit code 3 and a message naming the
host and port.  /diagnostics: frame and pose rate, staleness, occlusions, reconnects, hand-off delay.

Measuring ``system_latency_s`` (camera exposure -> arrival here, minus nothing else): VICON Tracker
shows the system latency in its status panel and the DataStream SDK reports the same figure
(GetLatencyTotal), which this binding does not expose: read it there for your camera rate.  To measure
the whole chain, film a LED blinked by this host: put a marker-sized LED in the volume, toggle it
from this machine at a known wall time and find, in the recorded poses of a marker on it, when it
appears; or use the camera sync output on an oscilloscope against a GPIO toggled on pose arrival.
"""
from __future__ import annotations

import sys
import threading
import time

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node

from bee_common import msg_util
from bee_control.mocap_bridge import (BandWatch, BridgeCore, BridgeLoop, BridgeParams, MocapConnectError,
                                      PoseOut, connect_bounded, describe_server)
from bee_common.node_support import (Diagnostics, Group, ParameterError, declare_groups,
                                      reject_unknown_parameters, run_node)
from bee_common.qos import STREAM_QOS

EXIT_UNREACHABLE = 3


class MocapBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("mocap_bridge")
        groups = declare_groups(self, GROUPS)
        self.p = groups["bridge"]
        reject_unknown_parameters(self)
        if self.get_parameter("use_sim_time").value:
            raise ParameterError(f"{self.get_name()}: use_sim_time must be false: the bridge stamps "
                                 f"poses with the system clock")
        self.core = BridgeCore(self.p)
        self.band = BandWatch(self.p.rate_min_hz, self.p.rate_max_hz)
        self.lock = threading.Lock()
        self.pub = self.create_publisher(PoseStamped, "/bee/mocap/pose", STREAM_QOS)
        log = self.get_logger()
        log.info(f"connecting to the {describe_server(self.p)} "
                 f"(subject '{self.p.subject}', timeout {self.p.connect_timeout_s:g} s)")
        source = connect_bounded(self.p, should_abort=lambda: not self.context.ok())
        log.info(f"connected; publishing '{self.p.subject}' on /bee/mocap/pose")
        self._stop = threading.Event()
        self.loop = BridgeLoop(self.core, source, lambda: connect_bounded(self.p, should_abort=self._stop.is_set),
                               self._publish,
                               self._log, time.monotonic, self._stop.wait, self.lock)
        self._stats = None
        self.diag = Diagnostics(self, "mocap_bridge", self._diag_values, level=self._diag_level)
        self._thread = threading.Thread(target=self._run, name="mocap_reader", daemon=True)
        self._thread.start()

    def _log(self, level: str, message: str) -> None:
        # one call site per severity: rclpy refuses a severity change at the same call site
        logger = self.get_logger()
        if level == "error":
            logger.error(message)
        elif level == "warn":
            logger.warning(message)
        else:
            logger.info(message)

    def _run(self) -> None:
        try:
            self.loop.run(self._stop.is_set)
        except Exception as exc:  # noqa: BLE001 - after shutdown publish() raises; report anything else
            if not self._stop.is_set() and self.context.ok():
                self.get_logger().fatal(f"reader thread died: {exc!r}")

    def _publish(self, pose: PoseOut) -> None:
        msg = PoseStamped()
        msg.header.stamp = msg_util.ns_to_time(pose.stamp_ns)
        msg.header.frame_id = self.p.frame_id
        msg_util.set_point(msg.pose.position, pose.position_m)
        msg_util.set_quat(msg.pose.orientation, pose.quat_xyzw)
        self.pub.publish(msg)

    def _diag_level(self) -> tuple[int, str]:
        # Diagnostics asks for the level first, then the values: one snapshot serves both.
        with self.lock:
            s = self._stats = self.core.stats(time.monotonic())
        change = self.band.update(s.pose_rate_hz)
        if change is not None:
            self._log("info" if self.band.inside else "warn", change)
        return self.core.level(s)

    def _diag_values(self) -> dict:
        s = self._stats
        return {"connected": s.connected, "frame_rate_hz": s.frame_rate_hz, "pose_rate_hz": s.pose_rate_hz,
                "staleness_s": s.staleness_s, "occluded_total": s.occluded_total,
                "invalid_total": s.invalid_total, "frames_total": s.frames_total,
                "poses_total": s.poses_total, "reconnects_total": s.reconnects_total,
                "connect_failures_total": s.connect_failures_total,
                "handoff_mean_us": s.handoff_mean_s * 1e6, "handoff_max_us": s.handoff_max_s * 1e6,
                "server": describe_server(self.p), "subject": self.p.subject}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.loop.close()


DESCRIPTION = ("Mocap bridge: VICON / OptiTrack / Qualisys / VRPN / mock rigid body -> /bee/mocap/pose "
               "(capture-time stamps, metres, quaternion xyzw), with rate, staleness and occlusion "
               "diagnostics and reconnect with backoff.")
# the node's parameter groups: declared from this table and listed by --help
GROUPS = [Group("bridge.", BridgeParams, "motion-capture bridge")]


def main(args=None) -> int:
    # The executor only runs the 1 Hz diagnostics timer (poses are published by the reader
    # thread); the single-threaded one also returns on SIGINT, which the EventsExecutor of
    # node_support.make_executor does not (it spins at 100 % CPU after Ctrl-C on this Jazzy).
    from rclpy.executors import SingleThreadedExecutor
    try:
        return run_node(MocapBridgeNode, DESCRIPTION, GROUPS, args, executor_factory=SingleThreadedExecutor)
    except MocapConnectError as exc:
        print(f"[ERROR] mocap_bridge: {exc}", file=sys.stderr, flush=True)
        return EXIT_UNREACHABLE


if __name__ == "__main__":
    raise SystemExit(main())
