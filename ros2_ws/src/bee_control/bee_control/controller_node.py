"""Controller node: the 10 kHz adaptive tracking loop (section 3) between mocap and the mapper.

Loop per 100 us step: estimate (``StateEstimator``) -> mode logic and control law
(``FlightManager`` around ``AdaptiveTrackingController`` or the ``CascadedController`` baseline)
-> one sample of ``/bee/control/wrench``.

Lockstep (simulated graph): each ``/bee/sim/mocap_sync`` names the poses delivered in the window
and the step of each delivery; once they have all arrived the node computes every sample of the
window and answers with one WrenchBlock, plus one ControllerState (the window's last step) and the
window's flight events. Nothing depends on arrival timing, so flights are reproducible.

Real time (``node.realtime: true``): the loop runs on the wall clock in its own thread and wakes
when a pose arrives (at the latest ``node.rt_min_lead_s`` before the next sample is due), computing
the samples up to ``node.rt_lead_s`` plus one block of ``node.rt_block_samples`` 100 us samples ahead
(the estimator predicting to each sample's due time): one WrenchBlock per pose and a ControllerState
every ``node.state_every_steps`` samples (see :mod:`bee_control.controller_realtime`; scheduler
settings in the ``rt.`` group). /diagnostics then carries the wake-up rate, misses, skipped samples
and the pipeline latency.

Modes come from ``/bee/control/set_mode``; a request made before a flight is armed when the
estimator first has a valid estimate (until then the robot gets the open-loop trim command:
thrust m (g + T_o_hat), torque tau_o_hat, i.e. the command that cancels the estimated offsets).
The ILC feedforward comes latched on ``/bee/ilc/feedforward``. Trim estimates are saved to
``node.trim_file`` at the end of every flight and loaded at the start of the next.
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node

from bee_common import msg_util
from bee_common.events import CODES as EVENT_CODES
from bee_common.rotations import tilt_from_quat
from bee_control.adaptive_tracking import AdaptiveEstimates, AdaptiveTrackingController, TrackingParams
from bee_control.cascaded import CascadedController, CascadedParams
from bee_control.estimator import EstimatorParams, StateEstimator
from bee_control.flight_manager import FlightManager, FlightManagerParams
from bee_common.node_support import (Diagnostics, Group, RateStats, consumer_missing, declare_groups,
                                      discovery_pending, reject_unknown_parameters, run_node)
from bee_common.qos import EVENT_QOS, LATCHED_QOS, STREAM_QOS
from bee_common.realtime import SchedulerParams
from bee_control.reference import FeedforwardTable, PolynomialTrajectory, SampledTrajectory
from bee_common.schema import param
from bee_common.timegrid import block_grid
from bee_control.trim_store import TrimStoreError, load_trim, save_trim
from bee_control.window_loop import ModeRequest, WindowLoop
from bee_msgs.msg import ControllerState, Feedforward, FlightEvent, MocapSync, WrenchBlock
from bee_msgs.srv import SetMode

MODE_CODES = {"idle": ControllerState.MODE_IDLE, "hover": ControllerState.MODE_HOVER,
              "trajectory": ControllerState.MODE_TRAJECTORY, "abort": ControllerState.MODE_ABORT,
              "open_loop": ControllerState.MODE_OPEN_LOOP}


@dataclasses.dataclass(frozen=True)
class ControllerNodeParams:
    controller_type: str = param("single_loop", doc="'single_loop' (section 3) or 'cascaded' (figure 4 baseline)")
    trim_file: str = param("", doc="trim estimates saved after / loaded before each flight ('' = none)")
    initial_t_o_mps2: float = param(0.0, -5.0, 5.0, "m/s^2", "T_o_hat of the first flight (open-loop trim result)")
    initial_eps: tuple = param((0.0, 0.0), -0.5, 0.5, "rad", "eps_i, eps_j estimates of the first flight")
    initial_tau_o_n_m: tuple = param((0.0, 0.0, 0.0), -2e-6, 2e-6, "N m",
                                    "tau_o_hat of the first flight (open-loop trim result, sec. 5.2)")
    perch_origin_m: tuple = param((-0.01, 0.0, 0.08), -1.0, 1.0, "m",
                                  "world position of the perching reference's start (sec. 5.6: X = -1.0 cm)")
    figure9_waypoints_m: tuple = param((0.0, 0.0, 0.0, 0.03, 0.0, 0.02, 0.05, 0.0, 0.0), -1.0, 1.0, "m",
                                       "3 waypoints of the 'figure9' test trajectory, relative to the setpoint")
    figure9_duration_s: float = param(1.5, 0.1, 30.0, "s", "duration of the 'figure9' trajectory (sec. 5.3)")
    frame_id: str = param("world", doc="frame of the state message")
    realtime: bool = param(False, doc="true: 10 kHz loop on the wall clock in its own thread, poses on "
                           "arrival (mocap bridge or real-time emulator); false: lockstep with the simulator")
    rt_period_s: float = param(1e-4, 2e-5, 1e-2, "s", "real time: control period (10 kHz, sec. 5.1)")
    rt_block_samples: int = param(20, 1, 1000, "", "real time: samples per WrenchBlock, B (20 = 2 ms = one mocap "
                                  "period: one block per pose; docs/interfaces.md, real-time block protocol)")
    rt_lead_s: float = param(1.5e-3, 0.0, 0.1, "s", "real time: a block computed on a pose's arrival starts this "
                             "long after it (the pipeline latency; covers compute, mapping and both DDS hops; "
                             "the estimator predicts to each sample's due time)")
    rt_min_lead_s: float = param(1e-3, 0.0, 0.1, "s", "real time: without a pose the next block is computed at "
                                 "the latest this long before its first sample is due (<= rt_lead_s)")
    state_every_steps: int = param(20, 1, 10000, "", "one ControllerState every this many "
                                   "steps (20 = 500 Hz)")


def _vec(v, xyz) -> None:
    v.x, v.y, v.z = float(xyz[0]), float(xyz[1]), float(xyz[2])


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        groups = declare_groups(self, GROUPS)
        self.est_p = groups["estimator"]
        self.track_p = groups["tracking"]
        self.casc_p = groups["cascaded"]
        self.modes_p = groups["modes"]
        self.p = groups["node"]
        self.rt_p = groups["rt"]
        reject_unknown_parameters(self)
        if self.p.controller_type not in ("single_loop", "cascaded"):
            from bee_common.node_support import ParameterError
            raise ParameterError(f"{self.get_name()}: parameter 'node.controller_type' must be "
                                 f"'single_loop' or 'cascaded', got {self.p.controller_type!r}")
        self.default_trim = AdaptiveEstimates(self.p.initial_t_o_mps2, self.p.initial_eps[0],
                                              self.p.initial_eps[1], tuple(self.p.initial_tau_o_n_m))
        self.controller_type = self.p.controller_type
        self.next_controller_type = self.p.controller_type
        self._trim_override: dict = {}   # SetMode.trim_tau_o_n_m / trim_t_o_mps2 for the next flight
        self.loop = WindowLoop(lambda: self._new_manager(self.controller_type),
                               self.track_p.mass_kg, self.track_p.gravity_mps2)
        self.flight_id = None
        self.poses: dict[int, tuple] = {}
        self.syncs: list[MocapSync] = []
        self.feedforward: Feedforward | None = None
        self.seq = 0
        self.stats = {"windows": 0, "steps": 0, "poses": 0, "flights": 0}
        self.compute = RateStats(2e-3, 2e-3)
        self._compute_us: list[float] = []
        self.pub_wrench = self.create_publisher(WrenchBlock, "/bee/control/wrench", STREAM_QOS)
        self.pub_state = self.create_publisher(ControllerState, "/bee/control/state", STREAM_QOS)
        self.pub_event = self.create_publisher(FlightEvent, "/bee/flight/event", EVENT_QOS)
        self.sub_pose = self.create_subscription(PoseStamped, "/bee/mocap/pose", self.on_pose, STREAM_QOS)
        self.sub_sync = None
        self.rt = None
        if self.p.realtime:
            from bee_control.controller_realtime import RealtimeRunner
            if self.p.rt_min_lead_s > self.p.rt_lead_s:
                from bee_common.node_support import ParameterError
                raise ParameterError(f"{self.get_name()}: parameter 'node.rt_min_lead_s' ({self.p.rt_min_lead_s}) "
                                     f"must not exceed 'node.rt_lead_s' ({self.p.rt_lead_s})")
            self.rt = RealtimeRunner(self, self.rt_p, self.p.rt_period_s, self.p.state_every_steps,
                                     self.modes_p.abort_stale_s, self.p.rt_block_samples, self.p.rt_lead_s,
                                     self.p.rt_min_lead_s)
            self._rt_wrench = WrenchBlock()
            self._rt_wrench.header.frame_id = "bee/base_link"
        else:
            self.sub_sync = self.create_subscription(MocapSync, "/bee/sim/mocap_sync", self.on_sync, STREAM_QOS)
        self.create_subscription(Feedforward, "/bee/ilc/feedforward", self.on_feedforward, LATCHED_QOS)
        self.create_subscription(FlightEvent, "/bee/flight/event", self.on_event, EVENT_QOS)
        self.create_service(SetMode, "/bee/control/set_mode", self.on_set_mode)
        self.diag = Diagnostics(self, "controller", self._diag)
        if self.rt is not None:
            self.rt.start()

    # ------------------------------------------------------------------ configuration
    def _trim(self) -> AdaptiveEstimates:
        est = self.default_trim
        if self.p.trim_file and Path(self.p.trim_file).exists():
            try:
                est = load_trim(self.p.trim_file)
            except TrimStoreError as exc:
                self.get_logger().error(f"trim file refused, using the configured trim: {exc}")
        if self._trim_override:   # SetMode.trim_tau_o_n_m / trim_t_o_mps2: for the next flight, then saved
            est = dataclasses.replace(est, **self._trim_override)
            self._trim_override = {}
        return est

    def _new_manager(self, controller_type: str) -> FlightManager:
        if controller_type == "cascaded":
            factory = lambda init: CascadedController(self.casc_p, init)  # noqa: E731
        else:
            factory = lambda init: AdaptiveTrackingController(self.track_p, init)  # noqa: E731
        return FlightManager(self.modes_p, factory, StateEstimator(self.est_p), self._trim())

    def on_feedforward(self, msg: Feedforward) -> None:
        self.feedforward = msg

    def on_set_mode(self, req: SetMode.Request, resp: SetMode.Response):
        mode = req.mode
        ctype = req.controller_type or self.p.controller_type
        if ctype not in ("single_loop", "cascaded"):
            resp.accepted, resp.reason = False, f"unknown controller_type {ctype!r}"
            return resp
        if self.rt is None and mode != "idle":
            # lockstep: a window message dropped before matching would stall the chain
            pending = discovery_pending(self, [self.pub_wrench, self.pub_state, self.pub_event],
                                        [self.sub_pose, self.sub_sync])
            # the wrench blocks must reach the mapper (the recorder subscribes to them too), and the
            # syncs must come from an emulator already seen
            if missing := consumer_missing(self, "/bee/control/wrench", "/bee/drive"):
                pending.append(missing)
            if self.sub_sync.get_publisher_count() < 1:
                pending.append("/bee/sim/mocap_sync (no publisher matched yet)")
            if pending:
                resp.accepted, resp.reason = False, "discovering: " + ", ".join(pending)
                return resp
        sp = (req.setpoint_m.x, req.setpoint_m.y, req.setpoint_m.z)
        reference, ff = None, None
        try:
            if mode in ("trajectory", "perch"):
                if req.reference_path == "figure9":
                    w = self.p.figure9_waypoints_m
                    reference = PolynomialTrajectory((w[0:3], w[3:6], w[6:9]), self.p.figure9_duration_s,
                                                     origin_m=sp)
                else:
                    origin = self.p.perch_origin_m if mode == "perch" else sp
                    reference = SampledTrajectory.from_npz(req.reference_path, origin_m=origin)
            elif mode not in ("idle", "hover", "open_loop"):
                raise ValueError(f"unknown mode {mode!r} (idle, hover, trajectory, perch, open_loop)")
        except (ValueError, OSError, KeyError) as exc:
            resp.accepted, resp.reason = False, f"reference refused: {exc}"
            return resp
        if mode == "perch" and req.ff_iteration > 0:
            have = self.feedforward.iteration if self.feedforward is not None else 0
            if have != req.ff_iteration:
                resp.accepted = False
                resp.reason = f"feedforward iteration {req.ff_iteration} not received yet (have {have})"
                return resp
            f = self.feedforward
            ff = FeedforwardTable(f.t0_s, f.dt_s, list(f.thrust_mps2), list(f.tau_bar_radps2))
        if len(req.trim_tau_o_n_m) not in (0, 3) or not all(math.isfinite(v) for v in req.trim_tau_o_n_m):
            resp.accepted = False
            resp.reason = f"trim_tau_o_n_m must be empty or 3 finite values [N m], got {list(req.trim_tau_o_n_m)}"
            return resp
        if len(req.trim_t_o_mps2) not in (0, 1) or not all(math.isfinite(v) for v in req.trim_t_o_mps2):
            resp.accepted = False
            resp.reason = f"trim_t_o_mps2 must be empty or 1 finite value [m/s^2], got {list(req.trim_t_o_mps2)}"
            return resp
        gate = float(req.hover_gate_s_tau_radps)
        if not (math.isfinite(gate) and gate >= 0.0):
            resp.accepted = False
            resp.reason = f"hover_gate_s_tau_radps must be 0 (configured) or a positive threshold [rad/s], got {gate}"
            return resp
        if len(req.trim_tau_o_n_m) == 3:
            self._trim_override["tau_o_n_m"] = tuple(float(v) for v in req.trim_tau_o_n_m)
        if len(req.trim_t_o_mps2) == 1:
            self._trim_override["t_o_mps2"] = float(req.trim_t_o_mps2[0])
        self.next_controller_type = ctype
        mreq = ModeRequest(mode, sp, reference, ff, int(req.ff_iteration) if ff is not None else 0,
                           max(0.0, float(req.start_delay_s)), gate if mode == "perch" and gate > 0.0 else None)
        if self.rt is not None:
            self.rt.request(mreq)
        else:
            self.loop.request(mreq)
        resp.accepted, resp.reason = True, "armed at the next flight start" if mode != "idle" else "idle"
        return resp

    # ------------------------------------------------------------------ lockstep
    def on_pose(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        if self.rt is not None:
            self.rt.on_pose(msg_util.time_to_ns(msg.header.stamp), (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
            return
        self.poses[msg_util.time_to_ns(msg.header.stamp)] = ((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
        self.stats["poses"] += 1
        if self.syncs:
            self._process()

    def on_sync(self, msg: MocapSync) -> None:
        self.syncs.append(msg)
        self._process()

    def on_event(self, ev: FlightEvent) -> None:
        if self.rt is not None:
            if ev.source != self.get_name():
                if ev.kind == FlightEvent.ARMED:
                    self.rt.on_armed(ev.flight_id)
                elif ev.kind == FlightEvent.ENDED:
                    self.rt.on_ended(ev.flight_id)
            return
        if ev.kind == FlightEvent.ENDED and ev.source != self.get_name() and ev.flight_id == self.flight_id:
            self._save_trim()
            m = self.loop.manager
            if m is not None and m.mode != "idle":
                try:
                    m.set_mode("idle", 0.0)
                except ValueError:
                    pass

    def _save_trim(self) -> None:
        if self.loop.manager is not None and self.p.trim_file:
            try:
                save_trim(self.p.trim_file, self.loop.manager.trim_estimates, note=f"after {self.flight_id}")
            except (OSError, ValueError) as exc:
                self.get_logger().error(f"could not save trim estimates: {exc}")

    def _process(self) -> None:
        while self.syncs:
            sync = self.syncs[0]
            stamps = [msg_util.time_to_ns(s) for s in sync.capture_stamps]
            if any(s not in self.poses for s in stamps):
                return  # a pose of this window is still on its way
            self.syncs.pop(0)
            t_wall = time.perf_counter()
            self._window(sync, stamps)
            self._compute_us.append((time.perf_counter() - t_wall) * 1e6)

    def _window(self, sync: MocapSync, stamps: list[int]) -> None:
        if sync.flight_id != self.flight_id:
            if self.loop.manager is not None:
                self._save_trim()
            self.flight_id = sync.flight_id
            self.controller_type = self.next_controller_type
            self.loop.new_flight()
            self.stats["flights"] += 1
        deliveries = []
        for step_idx, cap in sorted(zip(sync.delivery_step, stamps)):
            pos, quat = self.poses.pop(cap)
            deliveries.append((step_idx, cap * 1e-9, pos, quat))
        t0_ns = msg_util.time_to_ns(sync.header.stamp)
        n, dt = sync.steps, sync.dt_s
        # ControllerState at every state_every_steps-th sample of sim time (500 Hz whatever the window)
        every = self.p.state_every_steps
        k0, _ = block_grid(t0_ns * 1e-9, dt)
        first = (every - 1 - k0) % every
        r = self.loop.run(t0_ns * 1e-9, n, dt, deliveries, keep=range(first, n, every))
        self.stats["windows"] += 1
        self.stats["steps"] += n
        w = WrenchBlock()
        w.header.stamp = sync.header.stamp
        w.header.frame_id = "bee/base_link"
        w.sequence = self.seq
        w.flight_id = self.flight_id or ""
        self.seq += 1
        w.dt_s = dt
        w.thrust_n, w.torque_x_n_m, w.torque_y_n_m, w.torque_z_n_m = (r.thrust_n, r.torque_x_n_m,
                                                                   r.torque_y_n_m, r.torque_z_n_m)
        w.armed = r.armed
        self.pub_wrench.publish(w)
        for j, step in r.kept:
            self._publish_state(step, t0_ns + msg_util.s_to_ns(j * dt))
        for kind, reason, t in r.events:
            self._publish_event(kind, reason, t, r.last)

    def publish_wrench_block(self, t_ns: int, dt_s: float, r) -> None:
        """Real time: one WrenchBlock stamped ``t_ns`` (due time of its first sample, system clock);
        reuses one message."""
        w = self._rt_wrench
        w.header.stamp.sec, w.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        w.sequence = self.seq
        self.seq += 1
        w.flight_id = self.flight_id or ""
        w.dt_s = dt_s
        w.thrust_n, w.torque_x_n_m, w.torque_y_n_m, w.torque_z_n_m = (r.thrust_n, r.torque_x_n_m,
                                                                   r.torque_y_n_m, r.torque_z_n_m)
        w.armed = r.armed
        self.pub_wrench.publish(w)

    def close(self) -> None:
        if self.rt is not None:
            self.rt.close()

    def _publish_state(self, step, t_ns: int) -> None:
        s = ControllerState()
        s.header.stamp = msg_util.ns_to_time(t_ns)
        s.header.frame_id = self.p.frame_id
        mode = step.mode
        if mode == "perch":
            s.mode = ControllerState.MODE_PERCH if step.reference is not None and step.perch_running \
                else ControllerState.MODE_PERCH_WAIT
        else:
            s.mode = MODE_CODES.get(mode, ControllerState.MODE_IDLE)
        s.mode_reason = step.mode_reason
        s.controller_type = self.controller_type
        s.traj_time_s = float(step.traj_time_s) if s.mode in (ControllerState.MODE_PERCH,
                                                              ControllerState.MODE_TRAJECTORY) else math.nan
        s.ff_iteration = self.loop.ff_iteration
        if step.feedforward is not None:
            s.ff_thrust_mps2 = float(step.feedforward.d_thrust_mps2)
            s.ff_tau_bar_radps2 = float(step.feedforward.d_tau_bar_radps2)
        if step.reference is not None:
            _vec(s.ref_position_m, step.reference.position_m)
            _vec(s.ref_velocity_mps, step.reference.velocity_mps)
            _vec(s.ref_accel_mps2, step.reference.accel_mps2)
        e = step.estimate
        _vec(s.position_m, e.position_m)
        _vec(s.velocity_mps, e.velocity_mps)
        _vec(s.accel_mps2, e.accel_mps2)
        msg_util.set_quat(s.orientation, e.quat_xyzw)
        _vec(s.omega_body_radps, e.omega_body_radps)
        s.mocap_stale_s = float(e.stale_s)
        a = e.accel_mps2
        s.gamma_mps2 = math.sqrt(a[0] ** 2 + a[1] ** 2 + (a[2] + self.track_p.gravity_mps2) ** 2)
        o = step.output
        s.s_gamma = float(o.s_gamma)
        _vec(s.s_tau, o.s_tau)
        s.lyapunov_v = float(o.lyapunov_v)
        est = o.estimates
        s.eps_i, s.eps_j, s.t_o_mps2 = float(est.eps_i), float(est.eps_j), float(est.t_o_mps2)
        _vec(s.tau_o_n_m, est.tau_o_n_m)
        s.thrust_cmd_n = float(o.thrust_n)
        _vec(s.torque_cmd_n_m, o.torque_n_m)
        self.pub_state.publish(s)

    def _publish_event(self, kind: str, reason: str, t_s: float, step) -> None:
        ev = FlightEvent()
        ev.header.stamp = msg_util.ns_to_time(msg_util.s_to_ns(t_s))
        ev.header.frame_id = self.p.frame_id
        ev.kind = EVENT_CODES.get(kind, FlightEvent.ABORTED)
        ev.source = self.get_name()
        ev.flight_id = self.flight_id or ""
        ev.reason = reason
        if step is not None:
            _vec(ev.position_m, step.estimate.position_m)
            _vec(ev.velocity_mps, step.estimate.velocity_mps)
            ev.tilt_rad = float(tilt_from_quat(step.estimate.quat_xyzw))
        self.pub_event.publish(ev)
        if kind == "aborted":
            self.get_logger().warning(f"{self.flight_id}: aborted: {reason}")

    def _diag(self) -> dict:
        d = dict(self.stats)
        c = sorted(self._compute_us)
        self._compute_us = []
        if c:
            d.update(window_compute_p50_us=c[len(c) // 2], window_compute_max_us=c[-1])
        d["mode"] = self.loop.manager.mode if self.loop.manager else "idle"
        if self.loop.manager:       # the mocap samples of this flight the estimator refused, by kind
            d.update(self.loop.manager.estimator.stats.to_dict("mocap_"))
        if self.rt is not None:
            d.update(self.rt.diag())
        return d


DESCRIPTION = "Adaptive tracking controller (section 3) at 10 kHz, with the cascaded baseline (figure 4)."
# the node's parameter groups: declared from this table and listed by --help
GROUPS = [Group("estimator.", EstimatorParams, "state estimator"), Group("tracking.", TrackingParams, "single loop"),
          Group("cascaded.", CascadedParams, "baseline"), Group("modes.", FlightManagerParams, "modes"),
          Group("node.", ControllerNodeParams, "node"),
          Group("rt.", SchedulerParams, "real-time loop (wall clock)")]


def main(args=None) -> int:
    return run_node(ControllerNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
