"""The campaign's rclpy client of the flight graph: services and events, waited on with deadlines.

One node in the campaign process. Every call spins the node until the answer arrives or its
deadline passes (then :class:`FlightGraphError` says which service or event was missing).
"""
from __future__ import annotations

import math
import os
import time
from typing import Callable, Sequence

from bee_common import events
from bee_common.node_support import duplicate_node_names
from bee_common.qos import EVENT_QOS, LATCHED_QOS
from bee_msgs.msg import Feedforward, FlightEvent
from bee_msgs.srv import ComputeFeedforward, SetMode, StartFlight, StartRecording
from std_srvs.srv import Trigger


LOCKSTEP_LINKS = (("/bee/sim/tick", "sub"), ("/bee/sim/mocap_sync", "sub"),
                  ("/bee/control/wrench", "sub"), ("/bee/drive", "sub"))
REALTIME_LINKS = (("/bee/sim/tick", "sub"), ("/bee/mocap/pose", "sub"),
                  ("/bee/control/wrench", "sub"), ("/bee/drive", "sub"))
# topic -> subscriptions expected with the recorder up (its own + the graph's consumers)
RECORDED_LINKS = (("/bee/sim/tick", 2), ("/bee/sim/mocap_sync", 2), ("/bee/control/wrench", 2),
                  ("/bee/drive", 2), ("/bee/mocap/pose", 2), ("/bee/control/state", 1),
                  ("/bee/truth/odom", 1))


class FlightGraphError(RuntimeError):
    """A service or event of the flight graph did not answer in time, or refused."""


class LiveWatch:
    """What a live flight is watched by: the pose stream, the controller's mode and its events."""

    KIND_CODES = events.CODES

    def __init__(self) -> None:
        self.newest_capture_s: float | None = None   # kept across flights: the graph's clock for our events
        self.reset()

    def reset(self) -> None:
        self.poses: list = []            # (capture time s, (x, y, z), (qx, qy, qz, qw))
        self.last_pose_wall = time.monotonic()
        self.mode = None                 # ControllerState.mode of the newest state
        self.perch_started = False
        self.aborted = False
        self.aborted_reason = ""

    def on_pose(self, msg) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        self.poses.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, (p.x, p.y, p.z),
                           (q.x, q.y, q.z, q.w)))
        self.newest_capture_s = self.poses[-1][0]
        self.last_pose_wall = time.monotonic()

    def on_state(self, msg) -> None:
        self.mode = int(msg.mode)

    def on_event(self, ev) -> None:
        if ev.source != "controller":    # only the controller's events: no simulator fact
            return
        if ev.kind == FlightEvent.PERCH_START:
            self.perch_started = True
        elif ev.kind == FlightEvent.ABORTED:
            self.aborted, self.aborted_reason = True, ev.reason


class FlightClient:
    def __init__(self, node_name: str = "campaign", context=None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self._own_context = context is None
        if context is None:
            from rclpy.context import Context
            context = Context()
            rclpy.init(context=context)
        self.context = context
        self.node = rclpy.create_node(node_name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        n = self.node
        self.cli_mode = n.create_client(SetMode, "/bee/control/set_mode")
        self.cli_flight = n.create_client(StartFlight, "/bee/sim/start_flight")
        self.cli_rec_start = n.create_client(StartRecording, "/bee/recorder/start")
        self.cli_rec_stop = n.create_client(Trigger, "/bee/recorder/stop")
        self.cli_ilc = n.create_client(ComputeFeedforward, "/bee/ilc/compute_feedforward")
        self.events: list[FlightEvent] = []
        self.feedforward: Feedforward | None = None
        self.diagnostics: dict[str, tuple[int, dict]] = {}   # status name -> (arrival number, values), newest
        self.diag_seq = 0                                    # /diagnostics arrays received so far
        self.live: LiveWatch | None = None
        self._pub_event = None
        n.create_subscription(FlightEvent, "/bee/flight/event", self.events.append, EVENT_QOS)
        n.create_subscription(Feedforward, "/bee/ilc/feedforward", self._on_ff, LATCHED_QOS)

    def _on_ff(self, msg: Feedforward) -> None:
        self.feedforward = msg

    def watch_diagnostics(self) -> None:
        """Keep the newest /diagnostics status of every node in :attr:`diagnostics`."""
        from diagnostic_msgs.msg import DiagnosticArray

        def on_diag(msg) -> None:
            self.diag_seq += 1
            for st in msg.status:
                self.diagnostics[st.name] = (self.diag_seq, {kv.key: kv.value for kv in st.values})
        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)

    def diagnostics_after(self, names: Sequence[str], after_seq: int, timeout_s: float = 5.0,
                          alive=None) -> dict[str, dict]:
        """The newest /diagnostics status of each of ``names``, once each has one that arrived after the
        first ``after_seq`` arrays (arrival order, not stamps: a starved simulator's stamps lag); waits."""
        self.spin_until(lambda: all(self.diagnostics.get(n, (0, {}))[0] > after_seq for n in names), timeout_s,
                        f"/diagnostics of {', '.join(names)}", alive)
        return {n: self.diagnostics[n][1] for n in names}
    # -------------------------------------------------------------- live graph (no simulator)
    def watch_live(self) -> LiveWatch:
        """Subscribe to what a live flight is judged by (poses, controller state and events) and
        publish flight events of our own (ARMED / ENDED name and close a flight)."""
        if self.live is None:
            from bee_common.qos import STREAM_QOS
            from bee_msgs.msg import ControllerState
            from geometry_msgs.msg import PoseStamped
            self.live = LiveWatch()
            n = self.node
            n.create_subscription(PoseStamped, "/bee/mocap/pose", self.live.on_pose, STREAM_QOS)
            n.create_subscription(ControllerState, "/bee/control/state", self.live.on_state, STREAM_QOS)
            n.create_subscription(FlightEvent, "/bee/flight/event", self.live.on_event, EVENT_QOS)
            self._pub_event = n.create_publisher(FlightEvent, "/bee/flight/event", EVENT_QOS)
        return self.live

    def live_reset(self) -> None:
        for _ in range(3):   # take what is queued for the previous flight first
            self.executor.spin_once(timeout_sec=0.0)
        self.live.reset()

    def publish_event(self, kind: str, flight_id: str, reason: str, t_s: float | None = None,
                      position_m=None, tilt_rad: float = 0.0, normal_speed_mps: float = 0.0) -> None:
        """Stamped ``t_s`` (capture time) or with the newest pose's capture time, of this flight or the one
        before (the graph's clock: sim time in lockstep; this node's own clock is the wall clock there, and a
        record's events share one clock). The node's clock only before any pose arrived."""
        ev = FlightEvent()
        if t_s is None and self.live is not None:
            t_s = self.live.newest_capture_s
        if t_s is not None:
            sec = int(math.floor(t_s))
            nsec = int(round((t_s - sec) * 1e9))
            sec, nsec = sec + nsec // 1000000000, nsec % 1000000000
            ev.header.stamp.sec, ev.header.stamp.nanosec = sec, nsec
        else:
            ev.header.stamp = self.node.get_clock().now().to_msg()
        if position_m is not None:
            ev.position_m.x, ev.position_m.y, ev.position_m.z = (float(v) for v in position_m)
        ev.tilt_rad = float(tilt_rad)
        ev.normal_speed_mps = float(normal_speed_mps)
        ev.kind = LiveWatch.KIND_CODES[kind]
        ev.source = self.node.get_name()
        ev.flight_id = flight_id
        ev.reason = reason
        self._pub_event.publish(ev)

    # -------------------------------------------------------------- waiting
    def spin_until(self, cond: Callable[[], object], timeout_s: float, what: str,
                   alive: Callable[[], None] | None = None):
        deadline = time.monotonic() + timeout_s
        while True:
            v = cond()
            if v:
                return v
            if alive is not None:
                alive()
            if time.monotonic() > deadline:
                raise FlightGraphError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def pause(self, seconds: float, alive=None) -> None:
        """Keep spinning (callbacks keep running) for ``seconds`` of wall time."""
        until = time.monotonic() + seconds
        self.spin_until(lambda: time.monotonic() >= until, seconds + 1.0, "pause", alive)

    def call(self, client, request, timeout_s: float = 30.0, alive=None):
        self.spin_until(client.service_is_ready, timeout_s, f"service {client.srv_name}", alive)
        fut = client.call_async(request)
        self.spin_until(fut.done, timeout_s, f"answer of {client.srv_name}", alive)
        if fut.exception() is not None:
            raise FlightGraphError(f"{client.srv_name} failed: {fut.exception()}")
        return fut.result()

    def duplicate_nodes(self) -> list[str]:
        """Fully qualified node names that appear more than once on this ROS domain."""
        return duplicate_node_names(self.node)

    def check_domain_is_ours(self, node_names: Sequence[str], timeout_s: float = 25.0,
                             alive=None, connect_timeout_s: float = 60.0, settle_s: float = 1.0) -> None:
        """Refuse a domain another flight graph also uses: its controller, mapper or simulator would
        answer our messages too (two drive blocks per window, a foreign feedforward).

        Once every node of ours (``node_names``, without namespace) is listed, watches the node list
        for ``settle_s``; a name listed twice must disappear within ``timeout_s`` (a graph killed with
        SIGKILL stays listed until DDS expires its participants, ~20 s), else FlightGraphError naming
        the nodes and the domain. A graph that joins later: :meth:`refuse_shared_domain` (every flight)."""
        listed = lambda: {n for n, _ in self.node.get_node_names_and_namespaces()}  # noqa: E731
        self.spin_until(lambda: set(node_names) <= listed(), connect_timeout_s,
                        f"nodes {sorted(set(node_names) - listed())} in the graph", alive)
        try:   # watch for a second graph's nodes; none within settle_s: the domain is ours
            seen = self.spin_until(self.duplicate_nodes, settle_s, "duplicate node names", alive)
        except FlightGraphError:
            return
        try:
            self.spin_until(lambda: not self.duplicate_nodes(), timeout_s, "unique node names", alive)
        except FlightGraphError:
            raise self._shared_domain(self.duplicate_nodes() or seen) from None

    def refuse_shared_domain(self) -> None:
        """Between flights: FlightGraphError if a node name of the domain is now listed twice (a graph
        that joined after :meth:`check_domain_is_ours`, or one discovered late)."""
        dup = self.duplicate_nodes()
        if dup:
            raise self._shared_domain(dup)

    @staticmethod
    def _shared_domain(dup: Sequence[str]) -> FlightGraphError:
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        return FlightGraphError(f"node(s) {', '.join(dup)} appear more than once on ROS_DOMAIN_ID {domain}: "
                                f"another flight graph shares this domain; stop it or set another ROS_DOMAIN_ID")

    def call_until(self, client, request, ok: Callable, retry: Callable, refused: str,
                   timeout_s: float = 30.0, poll_s: float = 0.05, alive=None):
        """Call a service until ``ok(response)``; while ``retry(response)`` (a transient refusal:
        discovery, draining, a feedforward on its way) call again every ``poll_s`` until ``timeout_s``;
        anything else raises FlightGraphError('<refused>: <why>')."""
        deadline = time.monotonic() + timeout_s
        while True:
            r = self.call(client, request, alive=alive)
            if ok(r):
                return r
            why = getattr(r, "reason", None) or getattr(r, "message", "")
            if not retry(r) or time.monotonic() > deadline:
                raise FlightGraphError(f"{refused}: {why}")
            self.pause(poll_s, alive)

    def wait_graph(self, timeout_s: float = 60.0, need_recorder: bool = True, need_ilc: bool = True,
                   alive=None, realtime: bool = False) -> None:
        """Wait until every service exists and every link of the flight chain (lockstep, or the
        real-time graph's: no mocap sync) has a publisher and a subscriber."""
        clients = [self.cli_mode, self.cli_flight]
        if need_recorder:
            clients += [self.cli_rec_start, self.cli_rec_stop]
        if need_ilc:
            clients.append(self.cli_ilc)
        for c in clients:
            self.spin_until(c.service_is_ready, timeout_s, f"service {c.srv_name}", alive)
        for topic, _ in (REALTIME_LINKS if realtime else LOCKSTEP_LINKS):
            self.spin_until(lambda t=topic: self.node.count_subscribers(t) >= 1
                            and self.node.count_publishers(t) >= 1, timeout_s,
                            f"publisher and subscriber on {topic}", alive)
        if need_recorder:
            # the recorder must be subscribed too, or the first flight's record misses its start
            for topic, n in RECORDED_LINKS:
                if realtime and topic == "/bee/sim/mocap_sync":
                    continue
                self.spin_until(lambda t=topic, k=n: self.node.count_subscribers(t) >= k, timeout_s,
                                f"the recorder's subscription to {topic}", alive)

    # -------------------------------------------------------------- flight steps
    def set_mode(self, mode: str, setpoint=(0.0, 0.0, 0.08), reference_path: str = "",
                 ff_iteration: int = 0, controller_type: str = "", start_delay_s: float = 0.0,
                 alive=None, timeout_s: float = 30.0, trim_tau_o_n_m=(), trim_t_o_mps2=(),
                 hover_gate_s_tau_radps: float = 0.0) -> None:
        req = SetMode.Request(mode=mode, reference_path=reference_path, ff_iteration=ff_iteration,
                              controller_type=controller_type, start_delay_s=start_delay_s,
                              hover_gate_s_tau_radps=float(hover_gate_s_tau_radps),
                              trim_tau_o_n_m=[float(v) for v in trim_tau_o_n_m],
                              trim_t_o_mps2=[float(v) for v in trim_t_o_mps2])
        req.setpoint_m.x, req.setpoint_m.y, req.setpoint_m.z = (float(c) for c in setpoint)
        # The latched feedforward of a new iteration may still be on its way to the controller, or
        # (lockstep) the controller's own endpoints are still matching the graph's.
        self.call_until(self.cli_mode, req, lambda r: r.accepted,
                        lambda r: "feedforward" in r.reason or r.reason.startswith("discovering"),
                        f"controller refused mode '{mode}'", timeout_s, 0.2, alive)

    def start_recording(self, name: str, alive=None, timeout_s: float = 30.0) -> str:
        # 'discovering': a publisher is not matched yet; the record would miss its first messages
        return self.call_until(self.cli_rec_start, StartRecording.Request(name=name), lambda r: r.success,
                               lambda r: r.message.startswith("discovering"), f"recorder refused '{name}'",
                               timeout_s, alive=alive).path

    def stop_recording(self, timeout_s: float = 30.0, alive=None) -> str:
        return self.call_until(self.cli_rec_stop, Trigger.Request(), lambda r: r.success,
                               lambda r: r.message == "draining", "recorder did not close the bag",
                               timeout_s, alive=alive).message

    def fly(self, flight_id: str, start_m, scatter_m: float, seed: int, duration_s: float,
            linger_s: float, alive=None, timeout_s: float = 600.0, repair_seed: int = 0) -> list[FlightEvent]:
        """Start a simulated flight and wait for its ENDED event; returns its events."""
        first = len(self.events)
        req = StartFlight.Request(flight_id=flight_id, scatter_m=float(scatter_m), seed=int(seed),
                                  duration_s=float(duration_s), linger_s=float(linger_s),
                                  repair_seed=int(repair_seed))
        req.start_position_m.x, req.start_position_m.y, req.start_position_m.z = (float(c) for c in start_m)
        self.start_flight(req, alive)
        ended = lambda: any(e.kind == FlightEvent.ENDED and e.flight_id == flight_id  # noqa: E731
                            for e in self.events[first:])
        self.spin_until(ended, timeout_s, f"end of flight '{flight_id}'", alive)
        return [e for e in self.events[first:] if e.flight_id in (flight_id, "")]

    def start_flight(self, req: StartFlight.Request, alive=None, timeout_s: float = 30.0) -> StartFlight.Response:
        """Ask the simulator to start a flight; FlightGraphError if it refuses."""
        # 'not connected': the simulator's own endpoints have not matched the graph's yet (this
        # client's view of discovery is not the simulator's); anything else is final
        return self.call_until(self.cli_flight, req, lambda r: r.accepted,
                               lambda r: r.reason.startswith("lockstep graph not connected"),
                               f"simulator refused flight '{req.flight_id}'", timeout_s, alive=alive)

    def compute_feedforward(self, record_path: str, alive=None, timeout_s: float = 120.0,
                            flown_iteration: int = -1,
                            hover_gate_s_tau_radps: float = 0.0) -> ComputeFeedforward.Response:
        return self.call(self.cli_ilc, ComputeFeedforward.Request(
                             record_path=record_path, flown_iteration=int(flown_iteration),
                             hover_gate_s_tau_radps=float(hover_gate_s_tau_radps)),
                         timeout_s=timeout_s, alive=alive)

    def wait_feedforward(self, iteration: int, timeout_s: float = 30.0, alive=None) -> None:
        """Until the latched estimate of ``iteration`` arrives. One of a later iteration never turns into it (an
        earlier one may: the service answer can overtake the new estimate): FlightGraphError at once."""
        def arrived() -> bool:
            ff = self.feedforward
            if ff is not None and ff.iteration > iteration:
                raise FlightGraphError(
                    f"the ILC server holds iteration {ff.iteration} (campaign '{ff.campaign}'), this campaign is at "
                    f"iteration {iteration}: the two states disagree (the server's answer to the last update was "
                    f"lost, or another campaign's ILC state); not flying an attempt with the wrong estimate")
            return ff is not None and ff.iteration == iteration
        self.spin_until(arrived, timeout_s, f"feedforward iteration {iteration}", alive)

    def held_feedforward(self, timeout_s: float = 30.0, alive=None) -> int:
        """The iteration of the estimate the ILC server holds (its latched /bee/ilc/feedforward)."""
        self.spin_until(lambda: self.feedforward is not None, timeout_s, "the ILC server's feedforward", alive)
        return int(self.feedforward.iteration)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        if self._own_context:
            rclpy.try_shutdown(context=self.context)
