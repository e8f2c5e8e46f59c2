"""Flight recorder node: every flight topic to one rosbag2-layout MCAP bag directory per flight.

Subscriptions are raw (``raw=True``): the exact CDR bytes from DDS go into the bag, nothing is
deserialised. Log times are always the system (wall) clock, as rosbag2's, never the node's ROS clock
(sim time in lockstep), so one record has one clock and its metadata's start and duration are the
recording's. Under the SingleThreadedExecutor (``BEE_EXECUTOR=single``) each message goes in with DDS's
receive time (``log_time``) and source time (``publish_time``) from the message info; under the default
EventsExecutor, whose callbacks cannot take the message info (rclpy 7.1), both are the system time at
which the callback runs (as rosbag2 before Jazzy wrote them); the latched messages written when a record
opens get the wall clock.

Start / stop:
* ``/bee/recorder/start`` (bee_msgs/StartRecording, name relative to ``recorder.root``) opens a
  new bag (never overwrites: an existing directory is refused). While one of its subscriptions has
  not yet matched every QoS-compatible publisher the graph shows on that topic it answers
  ``success=false, message='discovering: ...'`` (the caller retries): a record opened then would
  miss that publisher's first messages;
* ``/bee/recorder/stop`` (std_srvs/Trigger) closes it once the graph is quiet (no message for
  ``recorder.quiet_s``): until then it answers ``success=false, message='draining'``, so the caller
  retries and every message of the flight is in the file when it says ``success=true``
  (message = the bag path);
* in the real-time graph (``recorder.close_after_s`` > 0) the controller streams between flights, so
  the graph is never quiet: stop closes the bag ``close_after_s`` after the first stop request;
* with ``recorder.auto_from_events`` the ARMED / ENDED flight events do the same by flight id.

A records root that is read-only or full: start answers ``success=false`` with the error and the path (the
flight is not flown); a write that fails mid-record (disk full) gives the record up and removes its
directory (never a half-written record), the flight runs on unrecorded, and the next stop answers
``success=false, message='record failed: cannot write <path>: <why>; ...'`` (the campaign stops there).
Records closed before stay as they are. Counted on /diagnostics as ``record_failures_total``.

A recorder killed mid-flight leaves a file readable up to its last flush (``flush_period_s``);
``bee_record.bag_recover`` rewrites it into a complete bag.
"""
from __future__ import annotations

import dataclasses
import importlib
import time
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_srvs.srv import Trigger

from bee_common.node_support import (Diagnostics, Group, declare_groups, discovery_pending,
                                      events_executor_selected, reject_unknown_parameters, run_node)
from bee_common.qos import EVENT_QOS, LATCHED_QOS, STREAM_QOS
from bee_common.schema import param
from bee_msgs.msg import FlightEvent, RecorderProgress, SimTick
from bee_msgs.srv import StartRecording

from bee_record.bag import BagWriter, qos_profile_dict

# topic -> (type, qos)
TOPICS = {
    "/bee/mocap/pose": ("geometry_msgs/msg/PoseStamped", STREAM_QOS),
    "/bee/control/wrench": ("bee_msgs/msg/WrenchBlock", STREAM_QOS),
    "/bee/drive": ("bee_msgs/msg/DriveSignal", STREAM_QOS),
    "/bee/control/state": ("bee_msgs/msg/ControllerState", STREAM_QOS),
    "/bee/truth/odom": ("nav_msgs/msg/Odometry", STREAM_QOS),
    "/bee/flight/event": ("bee_msgs/msg/FlightEvent", EVENT_QOS),
    "/bee/ilc/feedforward": ("bee_msgs/msg/Feedforward", LATCHED_QOS),
    "/bee/sim/tick": ("bee_msgs/msg/SimTick", STREAM_QOS),
    "/bee/sim/mocap_sync": ("bee_msgs/msg/MocapSync", STREAM_QOS),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", None),
}


def _msg_class(type_name: str):
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _qos_dict(qos) -> dict:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
    rel = "reliable" if qos.reliability == ReliabilityPolicy.RELIABLE else "best_effort"
    dur = "transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
    hist = "keep_all" if qos.history == HistoryPolicy.KEEP_ALL else "keep_last"
    return qos_profile_dict(rel, dur, hist, int(qos.depth))


@dataclasses.dataclass(frozen=True)
class RecorderParams:
    root: str = param("runs/flights", doc="directory under which bag directories are created")
    topics: str = param(",".join(TOPICS), doc="comma-separated topics to record (of the known set)")
    compression: str = param("zstd", doc="chunk compression: zstd | lz4 | none")
    flush_period_s: float = param(0.25, 0.01, 10.0, "s", "flush the open chunk this often (bounds crash loss)")
    quiet_s: float = param(0.15, 0.01, 5.0, "s", "stop closes the bag once no message arrived for this long")
    close_after_s: float = param(0.0, 0.0, 60.0, "s", "> 0: stop closes the bag this long after it was asked "
                                 "instead of waiting for quiet (the real-time graph is never quiet: the "
                                 "controller streams blocks between flights)")
    auto_from_events: bool = param(False, doc="start on ARMED and stop on ENDED flight events (name = flight id)")
    progress_every_windows: int = param(5, 1, 1000, "", "lockstep: report the recorded SimTick window this often "
                                        "on /bee/recorder/progress (the simulator waits when the recorder lags)")
    require_publishers: str = param("", doc="comma-separated recorded topics that must have a matched publisher "
                                    "before a record starts (the graph's streams, set per graph): the check on "
                                    "discovered publishers cannot see a node not discovered yet, whose first "
                                    "messages a record started then would miss")


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("flight_recorder")
        groups = declare_groups(self, GROUPS)
        self.p = groups["recorder"]
        reject_unknown_parameters(self)
        wanted = [t.strip() for t in self.p.topics.split(",") if t.strip()]
        unknown = [t for t in wanted if t not in TOPICS]
        if unknown:
            from bee_common.node_support import ParameterError
            raise ParameterError(f"{self.get_name()}: parameter 'recorder.topics' names unknown "
                                 f"topic(s) {unknown}; known: {list(TOPICS)}")
        self.required = [t.strip() for t in self.p.require_publishers.split(",") if t.strip()]
        if not_recorded := [t for t in self.required if t not in wanted]:
            from bee_common.node_support import ParameterError
            raise ParameterError(f"{self.get_name()}: parameter 'recorder.require_publishers' names topic(s) "
                                 f"{not_recorded} that are not recorded (recorder.topics)")
        self.root = Path(self.p.root)
        self.writer: BagWriter | None = None
        self.closing = False
        self.closing_since = 0.0
        self.last_msg_wall = time.monotonic()
        self.total = {t: 0 for t in wanted}
        self.last_path = ""
        self.failed = ""          # why the last record was given up (answered by the next stop)
        self.failures = 0
        self.topics = wanted
        self.latched: dict[str, tuple[bytes, int]] = {}   # last message of latched topics
        self._ticks_since_report = 0
        self._subs = {}
        for topic in wanted:
            type_name, qos = TOPICS[topic]
            qos = qos if qos is not None else 100
            self._subs[topic] = self.create_subscription(
                _msg_class(type_name), topic, self._make_cb(topic), qos, raw=True)
        self.pub_progress = self.create_publisher(RecorderProgress, "/bee/recorder/progress", EVENT_QOS)
        self.create_service(StartRecording, "/bee/recorder/start", self.on_start)
        self.create_service(Trigger, "/bee/recorder/stop", self.on_stop)
        if self.p.auto_from_events:
            self.create_subscription(FlightEvent, "/bee/flight/event", self.on_event, EVENT_QOS)
        self.create_timer(0.02, self._maybe_close, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diag = Diagnostics(self, "flight_recorder", self._diag)

    def _make_cb(self, topic: str):
        latched = TOPICS[topic][1] is LATCHED_QOS
        tick = topic == "/bee/sim/tick"

        def record(data: bytes, log_ns: int, pub_ns: int) -> None:
            self.last_msg_wall = time.monotonic()
            self.total[topic] += 1
            if latched:
                self.latched[topic] = (data, pub_ns)
            w = self.writer
            if w is not None:
                try:
                    w.write(topic, data, log_ns, pub_ns)
                except OSError as exc:
                    self._fail(exc)
                    return
                if tick:
                    self._progress(data)

        if events_executor_selected():
            def cb(data: bytes) -> None:
                now_ns = time.time_ns()
                record(data, now_ns, now_ns)
        else:
            def cb(data: bytes, info) -> None:
                rx = int(info["received_timestamp"]) or time.time_ns()     # 0: the rmw did not fill it in
                record(data, rx, int(info["source_timestamp"]))
        return cb

    def _progress(self, tick_cdr: bytes) -> None:
        """Every progress_every_windows recorded ticks: how far the record is (lockstep backpressure)."""
        self._ticks_since_report += 1
        if self._ticks_since_report < self.p.progress_every_windows:
            return
        self._ticks_since_report = 0
        t = deserialize_message(tick_cdr, SimTick)
        msg = RecorderProgress(flight_id=t.flight_id, window=t.window)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_progress.publish(msg)

    def _open(self, name: str) -> tuple[bool, str]:
        if self.writer is not None:
            return False, f"already recording to {self.writer.path}"
        rel = Path(name)
        if not name or rel.is_absolute() or ".." in rel.parts:
            return False, f"invalid record name {name!r} (relative path below the root, no '..')"
        try:
            w = BagWriter(self.root / rel, compression=self.p.compression,
                          flush_period_s=self.p.flush_period_s)
        except (FileExistsError, ValueError, OSError) as exc:
            return False, f"cannot open record: {exc}"
        for topic in self.topics:
            type_name, qos = TOPICS[topic]
            qos_list = [_qos_dict(qos)] if qos is not None else [qos_profile_dict("reliable", "volatile", "keep_last", 100)]
            w.add_topic(topic, type_name, qos_list)
        # a latched topic (the feedforward in use) is part of every record, as rosbag2 does for
        # transient-local publishers when it starts
        now_ns = time.time_ns()          # the log-time clock of every message (wall), not the ROS clock
        try:
            for topic, (data, pub_ns) in self.latched.items():
                w.write(topic, data, now_ns, pub_ns)
        except OSError as exc:
            self.writer = w
            self._fail(exc)
            msg, self.failed = self.failed, ""
            return False, msg
        self.writer = w
        self.failed = ""
        self.closing = False
        self.get_logger().info(f"recording to {w.path}")
        # lockstep backpressure from the first window: "this flight's record is open, none of its ticks
        # written yet" (window 0; the session names the record after the flight)
        msg = RecorderProgress(flight_id=name, window=0)
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_progress.publish(msg)
        return True, str(w.path)

    def on_start(self, req: StartRecording.Request, resp: StartRecording.Response):
        pending = discovery_pending(self, subscriptions=list(self._subs.values())) if self.writer is None else []
        if self.writer is None:
            pending += [f"{t} (no publisher matched yet)" for t in self.required
                        if self._subs[t].get_publisher_count() == 0]
        if pending:
            resp.success, resp.message, resp.path = False, "discovering: " + ", ".join(pending), ""
            return resp
        ok, msg = self._open(req.name)
        resp.success, resp.message, resp.path = ok, ("recording" if ok else msg), (msg if ok else "")
        return resp

    def on_stop(self, _req, resp: Trigger.Response):
        if self.writer is None:
            if self.failed:         # the flight's record was given up: say so, never "closed"
                resp.success, resp.message = False, self.failed
                self.failed = ""
            elif self.last_path:
                resp.success, resp.message = True, self.last_path
                self.last_path = ""
            else:
                resp.success, resp.message = False, "not recording"
            return resp
        if not self.closing:
            self.closing, self.closing_since = True, time.monotonic()
        self._maybe_close()
        if self.writer is None:
            resp.success, resp.message = True, self.last_path
            self.last_path = ""
        else:
            resp.success, resp.message = False, "draining"
        return resp

    def on_event(self, ev: FlightEvent) -> None:
        if ev.kind == FlightEvent.ARMED and ev.flight_id:
            self._open(ev.flight_id)
        elif ev.kind == FlightEvent.ENDED and self.writer is not None and not self.closing:
            self.closing, self.closing_since = True, time.monotonic()

    def _maybe_close(self) -> None:
        if self.writer is None or not self.closing:
            return
        now = time.monotonic()
        if self.p.close_after_s > 0.0:
            if now - self.closing_since < self.p.close_after_s:
                return
        elif now - self.last_msg_wall < self.p.quiet_s:
            return
        try:
            path = self.writer.close(custom_data={"recorder": "beeflight"})
        except OSError as exc:
            self._fail(exc)
            return
        self.last_path = str(path)
        counts = self.writer.message_counts()
        self.writer = None
        self.closing = False
        self.get_logger().info(f"closed {path}: {sum(counts.values())} messages")

    def _fail(self, exc: OSError) -> None:
        """A write, flush or close failed (records root full, read-only, I/O error): the record is given up
        and removed, so no half-written record is left; the next stop answers why (the flight itself runs
        on unrecorded, and the campaign stops on that answer)."""
        w, self.writer = self.writer, None
        self.closing = False
        self.failures += 1
        try:
            removed = f"the partial record {w.abort()} was removed"
        except OSError as rm_exc:
            removed = f"the partial record {w.path} could not be removed ({rm_exc}): it has no metadata.yaml"
        self.failed = f"record failed: cannot write {w.path}: {exc.strerror or exc}; {removed}"
        self.get_logger().error(self.failed)

    def close(self) -> None:
        if self.writer is not None:
            try:
                self.writer.close(custom_data={"recorder": "beeflight", "closed_by": "shutdown"})
            except OSError as exc:
                self._fail(exc)
            self.writer = None

    def _diag(self) -> dict:
        d = {f"received{t.replace('/', '_')}": n for t, n in self.total.items()}
        d["recording"] = str(self.writer.path) if self.writer else ""
        d["record_failures_total"] = self.failures
        return d


DESCRIPTION = "Flight recorder: raw CDR of every flight topic into one rosbag2-layout MCAP bag per flight."
# the node's parameter groups: declared from this table and listed by --help
GROUPS = [Group("recorder.", RecorderParams, "recorder")]


def main(args=None) -> int:
    return run_node(RecorderNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
