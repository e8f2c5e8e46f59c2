"""Plant simulator node: the robot's true dynamics, and the clock of the lockstep graph.

Lockstep protocol (one window = ``sim.window_steps`` samples of ``sim.dt_s``):

1. the simulator publishes ``/clock`` and ``/bee/truth/odom`` at the window start ``t_k`` and a
   ``/bee/sim/tick`` (window index, the true poses on the truth grid in ``(t_{k-1}, t_k]``);
2. the mocap emulator captures those it samples and answers with the poses delivered in the
   window and a ``MocapSync``;
3. the controller computes every 10 kHz sample of the window and publishes one ``WrenchBlock``;
4. the mapper turns it into one ``DriveSignal`` block;
5. the simulator integrates the window sample by sample with that drive and goes to 1.

So the simulator never advances past what the controller and mapper have answered, and a flight is
a function of config + seed only. The window may span several mocap periods as long as every pose
delivered in it was captured by its start (window <= mocap latency + period): the default 4 ms
window with 2 ms latency at 500 Hz halves the DDS hops per simulated second against a 2 ms window
and gives the same flight (the truth grid keeps the capture instants). Flights are started by the
``/bee/sim/start_flight`` service and end on a terminal event (perched, crashed, landed) after
``linger_s``, or at ``duration_s``.

Real time (``sim.realtime: true``): no lockstep and no ``/clock``; a thread integrates at 10 kHz on
the wall clock (system clock stamps) applying each drive sample at its stamp, and publishes the
truth and the SimTick every ``truth_period_steps`` steps (:mod:`bee_sim.sim_realtime`; scheduler settings
in the ``rt.`` group). Flights start and end as in lockstep.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from bee_common import msg_util
from bee_common.events import CODES as EVENT_CODES
from bee_common.rotations import tilt_from_quat
from bee_common.qos import EVENT_QOS, STREAM_QOS
from bee_common.node_support import (Diagnostics, Group, consumer_missing, declare_groups, discovery_pending,
                                      reject_unknown_parameters, run_node)
from bee_common.realtime import Pacer, SchedulerParams
from bee_common.schema import param
from bee_msgs.msg import DriveSignal, FlightEvent, RecorderProgress, SimTick
from bee_msgs.srv import StartFlight
from geometry_msgs.msg import Pose
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock as ClockMsg

from bee_sim.contact import FloorParams, WallParams
from bee_sim.closed_loop import spin_up_hover
from bee_sim.plant import Plant, RobotParams


# the contact model's events published as FlightEvents (the others are the plant's own detail)
CONTACT_EVENTS = frozenset({"contact", "perched", "bounced", "detached", "crashed", "landed"})
TERMINAL = {"perched", "crashed", "landed"}


@dataclasses.dataclass(frozen=True)
class SimParams:
    dt_s: float = param(1e-4, 1e-6, 1e-2, "s", "integration and drive sample period (10 kHz)")
    window_steps: int = param(40, 1, 1000, "", "samples per lockstep window; a multiple of truth_period_steps, "
                              "window <= mocap latency + mocap period")
    truth_period_steps: int = param(20, 1, 1000, "", "true pose sampled for the mocap emulator every this many "
                                    "steps (its capture grid: 20 = 2 ms = 500 Hz); real time: the tick period")
    seed: int = param(0, 0, 2**31 - 1, "", "seed of the simulator's own randomness (yaw noise, scatter)")
    stall_timeout_s: float = param(10.0, 0.1, 600.0, "s", "wall time without a drive block before the flight is ended as stalled")
    body_frame: str = param("bee/base_link", doc="child frame id of /bee/truth/odom")
    world_frame: str = param("world", doc="frame id of poses")
    realtime: bool = param(False, doc="true: integrate on the wall clock in a thread (no /clock, no lockstep); "
                           "false: lockstep, the simulator is the clock")
    rt_underrun_hold_s: float = param(5e-3, 0.0, 1.0, "s", "real time: without drive samples, hold the last "
                                      "voltages this long, then ramp them to the zero-drive level")
    rt_underrun_ramp_vps: float = param(3000.0, 1.0, 1e6, "V/s", "real time: that ramp's rate (the mapper "
                                        "watchdog's ramp_down_rate_vps: 150 V in 50 ms)")
    rt_late_after_s: float = param(1e-3, 0.0, 1.0, "s", "real time: a drive sample taking effect later than "
                                   "this after its stamp counts as late")
    recorder_max_lag_windows: int = param(25, 0, 100000, "", "lockstep: do not run more than this many windows "
                                          "ahead of a recorder that reports progress on this flight (0 = never "
                                          "wait); 25 windows = 50 ControllerState messages, well inside the "
                                          "streams' KEEP_LAST depth of 200")
    recorder_wait_s: float = param(2.0, 0.01, 600.0, "s", "wall time to wait for a lagging recorder before "
                                   "running on without it for the rest of the flight")
    clock_period_s: float = param(0.05, 0.0, 10.0, "s", "lockstep: /clock is published at the window starts "
                                  "at least this far apart in sim time (and at every flight start and end); "
                                  "nodes with use_sim_time only stamp /diagnostics and the Feedforward with it, "
                                  "all flight data is stamped from the messages (0 = every window)")
    hold_until_drive: bool = param(False, doc="hardware-like rehearsal: a flight starts with the robot held on its "
                                   "stand (not integrated, mocap sees it) until the drive is switched on, as an "
                                   "operator's robot waits for the controller to fly it")
    hold_drive_v: float = param(1.0, 0.0, 300.0, "V", "hold_until_drive: the robot leaves the stand at the first drive "
                                "sample this far from the mid-rail voltage (robot.v_mid_v: the drive's 'off')")
    hold_timeout_s: float = param(60.0, 0.1, 3600.0, "s", "hold_until_drive: a robot never driven off its stand in this "
                                  "long ends its flight ('timeout: never driven'); the flight's duration_s runs from "
                                  "the moment it leaves the stand, as nothing times out on a real robot's stand")
    max_real_time_factor: float = param(0.0, 0.0, 1000.0, "", "lockstep: simulated time runs at most this many "
                                        "times the wall clock during a flight (0 = as fast as the graph goes; "
                                        "1 = a rehearsal that takes as long as the real robot's flight)")
    drift_between_flights: bool = param(False, doc="random walk of the true actuator errors before every flight "
                                        "but the first (robot.drift_*; seeded by the flight seed)")


@dataclasses.dataclass
class _Flight:
    flight_id: str
    seed: int
    t0_ns: int
    end_ns: int
    linger_ns: int
    terminal_ns: int | None = None
    outcome: str = "timeout"
    closest_x_m: float = -math.inf
    events: int = 0
    held: bool = False   # on the stand until the drive is on (sim.hold_until_drive)
    stand_ns: int = 0    # how long it was held there


def _fmt(values) -> str:
    return "(" + ", ".join(f"{float(v):+.4f}" for v in values) + ")"


class PlantSimulatorNode(Node):
    def __init__(self) -> None:
        super().__init__("plant_simulator")
        groups = declare_groups(self, GROUPS)
        self.robot = groups["robot"]
        self.wall = groups["wall"]
        self.floor = groups["floor"]
        self.p = groups["sim"]
        self.rt_p = groups["rt"]
        reject_unknown_parameters(self)
        if self.p.window_steps % self.p.truth_period_steps:
            from bee_common.node_support import ParameterError
            raise ParameterError(f"{self.get_name()}: parameter 'sim.window_steps' ({self.p.window_steps}) must "
                                 f"be a multiple of 'sim.truth_period_steps' ({self.p.truth_period_steps})")
        self.plant = Plant(self.robot, self.wall, self.floor, dt_s=self.p.dt_s,
                           rng=np.random.default_rng(self.p.seed))
        self.truth_ns = msg_util.s_to_ns(self.p.dt_s * self.p.truth_period_steps)
        self._truth: list[tuple[int, tuple, tuple]] = []   # (t_ns, position, quat xyzw) for the next tick
        self.t_ns = 0
        self.window = 0
        self.flight: _Flight | None = None
        self._repair_seed = 0   # the repair the robot is in (0: as configured)
        self._rec_progress: tuple[str, int] | None = None   # (flight id, window) the recorder has written
        self._window0 = 0                                    # self.window when the current flight started
        self._held_since: float | None = None   # wall time a tick was held back for the recorder
        self._no_wait_flight = ""               # flight for which the recorder was given up
        self._last_progress = time.monotonic()
        self.stats = {"windows_total": 0, "flights_total": 0, "stale_drive_blocks": 0, "bad_drive_blocks": 0}
        self._rtf_wall0 = time.perf_counter()
        self._rtf_sim0 = 0
        self.rtf = 0.0
        self.stand_s_last_flight = 0.0       # sim.hold_until_drive: time on the stand of the last flight
        self._hold_timeout_ns = msg_util.s_to_ns(self.p.hold_timeout_s)
        # at most one window ahead of the cap, no catching up after a stall of more than one window
        self._pacer = Pacer(self.p.max_real_time_factor, self.p.window_steps * self.p.dt_s)
        self._clock_period_ns = msg_util.s_to_ns(self.p.clock_period_s)
        self._clock_ns: int | None = None   # sim time last published on /clock

        self.pub_clock = self.create_publisher(ClockMsg, "/clock", 10)
        self.pub_tick = self.create_publisher(SimTick, "/bee/sim/tick", STREAM_QOS)
        self.pub_odom = self.create_publisher(Odometry, "/bee/truth/odom", STREAM_QOS)
        self.pub_event = self.create_publisher(FlightEvent, "/bee/flight/event", EVENT_QOS)
        self.rt = None
        if self.p.realtime:
            from bee_sim.sim_realtime import RealtimePlantRunner
            self.rt = RealtimePlantRunner(self, self.rt_p, self.p.rt_late_after_s,
                                          self.p.rt_underrun_hold_s, self.p.rt_underrun_ramp_vps)
        if self.rt is not None:   # real-time drive blocks: take every queued one per dispatch
            from bee_common.realtime_ros import REALTIME_INPUT_QOS, drain_subscription
            self.sub_drive = drain_subscription(self, DriveSignal, "/bee/drive", self.on_drive, REALTIME_INPUT_QOS)
        else:
            self.sub_drive = self.create_subscription(DriveSignal, "/bee/drive", self.on_drive, STREAM_QOS)
            self.sub_progress = self.create_subscription(RecorderProgress, "/bee/recorder/progress",
                                                         self.on_recorder_progress, EVENT_QOS)
        self.srv_start = self.create_service(StartFlight, "/bee/sim/start_flight", self.on_start_flight)
        self.create_timer(0.5, self._check_stall, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diag = Diagnostics(self, "plant_simulator", self._diag_values)
        self._publish_clock()
        if self.rt is not None:
            self.rt.start()
        self.get_logger().info(
            f"plant simulator ready: {'real time' if self.rt else 'lockstep window'} {self.p.window_steps} x "
            f"{self.p.dt_s * 1e6:.0f} us, wall at X = {self.wall.x_m:.3f} m")

    # ------------------------------------------------------------------ flights
    def on_start_flight(self, req: StartFlight.Request, resp: StartFlight.Response):
        if self.flight is not None:
            resp.accepted, resp.reason = False, f"flight '{self.flight.flight_id}' is still running"
            return resp
        pending = discovery_pending(self, [self.pub_tick, self.pub_odom, self.pub_event], [self.sub_drive])
        # lockstep: the ticks must reach the mocap emulator, not only the recorder
        if self.rt is None and (missing := consumer_missing(self, "/bee/sim/tick", "/bee/sim/mocap_sync")):
            pending.append(missing)
        # real time: the controller arms on this flight's ARMED event, so it must be a matched reader of the
        # events (a reliable volatile writer drops what it publishes before that: the robot then sat on its
        # stand for the whole flight, seen once on a slow host)
        if self.rt is not None and (missing := consumer_missing(self, "/bee/flight/event", "/bee/control/wrench")):
            pending.append(missing)
        # a recorder in the graph (its progress writer matched here) must be a matched tick reader too: a
        # reliable volatile writer drops what it publishes before that, and the record would start late
        # (discovery_pending only sees readers this node has discovered)
        if self.rt is None and self.sub_progress.get_publisher_count() > 0 and \
                (missing := consumer_missing(self, "/bee/sim/tick", "/bee/recorder/progress")):
            pending.append(missing)
        if self.pub_tick.get_subscription_count() < 1 or self.sub_drive.get_publisher_count() < 1 or pending:
            resp.accepted = False
            resp.reason = (f"lockstep graph not connected (tick subscribers "
                           f"{self.pub_tick.get_subscription_count()}, drive publishers "
                           f"{self.sub_drive.get_publisher_count()}; still discovering: {', '.join(pending) or '-'})")
            return resp
        if not (req.duration_s > 0.0 and math.isfinite(req.duration_s)):
            resp.accepted, resp.reason = False, f"duration_s must be > 0, got {req.duration_s}"
            return resp
        change = self._robot_change(req)
        rng = np.random.default_rng(req.seed)
        x, y, z = req.start_position_m.x, req.start_position_m.y, req.start_position_m.z
        if req.scatter_m > 0.0:
            dx, dy = rng.normal(0.0, req.scatter_m, size=2)
            x, y = x + float(dx), y + float(dy)
        self.plant.reset((x, y, z), on_floor=req.on_floor)
        if not req.on_floor:
            spin_up_hover(self.plant, (time.time_ns() if self.rt else self.t_ns) * 1e-9, self.p.dt_s)
        if self.rt is not None:
            self.t_ns = time.time_ns()   # real time: the flight starts now (after the spin-up)
        # Align flights to the window grid; sim time never goes backwards.
        self._window0 = self.window     # the flight's ticks are windows > this (the counter runs across flights)
        self.flight = _Flight(flight_id=req.flight_id, seed=int(req.seed), t0_ns=self.t_ns,
                              end_ns=self.t_ns + msg_util.s_to_ns(req.duration_s),
                              linger_ns=msg_util.s_to_ns(max(0.0, req.linger_s)),
                              held=self.p.hold_until_drive and not req.on_floor)
        self.stats["flights_total"] += 1
        self.stand_s_last_flight = 0.0
        self._held_since = None
        self._event(FlightEvent.ARMED, f"flight started at ({x:.4f}, {y:.4f}, {z:.4f}) m{change}")
        self._last_progress = time.monotonic()
        self._rtf_wall0, self._rtf_sim0 = time.perf_counter(), self.t_ns
        self._pacer.start(self._rtf_wall0, self.t_ns * 1e-9)
        self._truth = [self._truth_sample()]
        self._publish_clock()
        self._send_tick()
        if self.rt is not None:
            self.rt.flight_started()
        resp.accepted, resp.reason = True, "started"
        resp.start_position_m.x, resp.start_position_m.y, resp.start_position_m.z = x, y, z
        return resp

    def _robot_change(self, req: StartFlight.Request) -> str:
        """Between flights (sec. 5.6): a repair (a new repair seed) or, if configured, a drift step of
        the true actuator errors. Returns a note for the ARMED event ('' when nothing changed)."""
        r = None
        if req.repair_seed and req.repair_seed != self._repair_seed:
            self._repair_seed = int(req.repair_seed)
            r = self.plant.apply_repair(np.random.default_rng(self._repair_seed))
            what = f"repaired (seed {self._repair_seed})"
        elif self.p.drift_between_flights and self.stats["flights_total"] > 0:
            r = self.plant.drift(np.random.default_rng([int(req.seed), 1]))
            what = "drifted"
        if r is None:
            return ""
        note = (f"; robot {what}: gain errors {_fmt(r.gain_error_frac)}, stroke offset errors "
                f"{_fmt(r.stroke_offset_error_rad)} rad, resonance errors {_fmt(r.resonance_error_hz)} Hz, "
                f"thrust misalignment {_fmt(r.thrust_misalignment_error_rad)} rad")
        self.get_logger().info(note[2:])
        return note

    def on_drive(self, msg: DriveSignal) -> None:
        f = self.flight
        if f is None:
            return
        if self.rt is not None:
            self.rt.on_drive(msg)
            return
        stamp_ns = msg_util.time_to_ns(msg.header.stamp)
        if stamp_ns != self.t_ns:
            self.stats["stale_drive_blocks"] += 1
            return
        n = len(msg.voltage_left_v)
        if n != self.p.window_steps or len(msg.voltage_right_v) != n:
            self.stats["bad_drive_blocks"] += 1
            self.get_logger().error(f"drive block with {n} samples, expected {self.p.window_steps}")
            self._end_flight("aborted: malformed drive block")
            return
        # integrate in truth periods, sampling the true pose at each grid instant for the next tick
        events = []
        m = self.p.truth_period_steps
        vl, vr = msg.voltage_left_v, msg.voltage_right_v
        self._release_if_driven(f, vl, vr)
        for i in range(0, n, m):
            if not f.held:
                events += self.plant.step_block(vl[i:i + m], vr[i:i + m])
            self.t_ns += self.truth_ns
            self._truth.append(self._truth_sample())
        self.window += 1
        self.stats["windows_total"] += 1
        self._last_progress = time.monotonic()
        if self._after_steps(f, events):
            if (wait_s := self._pacer.delay_s(time.perf_counter(), self.t_ns * 1e-9)) > 0.0:
                time.sleep(wait_s)    # pacing (sim.max_real_time_factor): at most one window, nothing else is due
            if self._recorder_lags():
                self._held_since = time.monotonic()   # sent by on_recorder_progress or _check_stall
            else:
                self._send_tick()

    def _release_if_driven(self, f: _Flight, v_left_v, v_right_v) -> None:
        """sim.hold_until_drive: the robot leaves its stand at the first drive sample that is on; until
        then it is not integrated (its wings stay on the spun-up orbit, the flight's clock runs)."""
        mid, lim = self.robot.v_mid_v, self.p.hold_drive_v
        if f.held and any(abs(v - mid) > lim for v in (*v_left_v, *v_right_v)):
            f.held = False
            f.stand_ns = self.t_ns - f.t0_ns
            f.end_ns += f.stand_ns               # duration_s from leaving the stand
            self.stand_s_last_flight = f.stand_ns * 1e-9
            dev = max(abs(v - mid) for v in (*v_left_v, *v_right_v))
            self.get_logger().info(f"flight '{f.flight_id}': drive on, the robot leaves its stand at "
                                   f"{(self.t_ns - f.t0_ns) * 1e-9:.3f} s (up to {dev:.1f} V from mid-rail "
                                   f"in the block at {self.t_ns * 1e-9:.4f} s)")

    def _recorder_lags(self) -> bool:
        """Lockstep backpressure: the recorder of this flight is more than recorder_max_lag_windows behind."""
        lag = self.p.recorder_max_lag_windows
        rp = self._rec_progress
        f = self.flight
        if lag <= 0 or rp is None or f is None or rp[0] != f.flight_id or self._no_wait_flight == f.flight_id:
            return False
        # window 0: the recorder has opened this flight's record and written none of its ticks yet (it says
        # so before the flight starts, so that a recorder slow to take the first ticks holds the lockstep too)
        written = rp[1] if rp[1] > 0 else self._window0
        return self.window - written > lag

    def on_recorder_progress(self, msg: RecorderProgress) -> None:
        window, f = int(msg.window), self.flight
        if window == 0 and f is not None and msg.flight_id == f.flight_id:
            window = self.window     # a record opened mid-flight starts now: no tick before it is owed
        self._rec_progress = (msg.flight_id, window)
        if self._held_since is not None and self.flight is not None and not self._recorder_lags():
            self._held_since = None
            self._send_tick()

    def rt_integrate(self, v_left_v: list, v_right_v: list, t_end_ns: int, window_end: bool) -> bool:
        """Real time (integrator thread): integrate these samples up to ``t_end_ns``; at a window end
        publish the truth and a SimTick. False once the flight has ended."""
        f = self.flight
        if f is None:
            return False
        self._release_if_driven(f, v_left_v, v_right_v)
        events = [] if f.held else self.plant.step_block(v_left_v, v_right_v)
        self.t_ns = t_end_ns
        if not self._after_steps(f, events):
            return False
        if window_end:
            self.window += 1
            self.stats["windows_total"] += 1
            self._truth = [self._truth_sample()]
            self._send_tick()
        return True

    def _after_steps(self, f: _Flight, events) -> bool:
        """Events of the steps just integrated, then the end test; True while the flight goes on."""
        st = self.plant.state
        f.closest_x_m = max(f.closest_x_m, st.position_m[0])
        for ev in events:
            kind = EVENT_CODES[ev.kind] if ev.kind in CONTACT_EVENTS else None
            if kind is None:
                continue
            f.events += 1
            self._event(kind, ev.detail, position=ev.position_m, velocity=ev.velocity_mps,
                        tilt=ev.tilt_rad, normal_speed=ev.normal_speed_mps)
            if ev.kind in TERMINAL and f.terminal_ns is None:
                f.terminal_ns = self.t_ns
                f.outcome = ev.kind
        if f.terminal_ns is not None and self.t_ns >= f.terminal_ns + f.linger_ns:
            # A perch must still hold after the linger time to count.
            outcome = f.outcome
            if outcome == "perched" and st.status != "perched":
                outcome = f"fell after perching ({st.status})"
            self._end_flight(outcome)
            return False
        if f.held and self.t_ns - f.t0_ns >= self._hold_timeout_ns:
            self._end_flight("timeout: never driven off its stand")
            return False
        if not f.held and self.t_ns >= f.end_ns:
            self._end_flight("timeout" if st.status != "perched" else "perched")
            return False
        return True

    def _end_flight(self, outcome: str) -> None:
        f = self.flight
        self._publish_clock()
        self._publish_odom()
        self._event(FlightEvent.ENDED, outcome)
        wall = time.perf_counter() - self._rtf_wall0
        if wall > 0:
            self.rtf = (self.t_ns - self._rtf_sim0) * 1e-9 / wall
        self.get_logger().info(f"flight '{f.flight_id}' ended: {outcome} "
                               f"({(self.t_ns - f.t0_ns) * 1e-9:.3f} s sim, real-time factor {self.rtf:.2f})")
        self.flight = None

    def _check_stall(self) -> None:
        if self._held_since is not None and self.flight is not None and \
                time.monotonic() - self._held_since > self.p.recorder_wait_s:
            self.get_logger().warning(
                f"flight '{self.flight.flight_id}': the recorder is {self.window - self._rec_progress[1]} windows "
                f"behind for {self.p.recorder_wait_s} s; running on without waiting for it (its record may "
                f"miss messages)")
            self._no_wait_flight = self.flight.flight_id
            self._held_since = None
            self._send_tick()
            return
        if self._held_since is not None:
            return   # waiting for the recorder, not stalled
        if self.rt is None and self.flight is not None and time.monotonic() - self._last_progress > self.p.stall_timeout_s:
            self.get_logger().error(
                f"lockstep stalled: no drive block for window {self.window} within "
                f"{self.p.stall_timeout_s} s (is the mapper/controller/mocap emulator running?)")
            self._end_flight("aborted: lockstep stalled")

    # ------------------------------------------------------------------ publishing
    def _publish_clock(self) -> None:
        if self.rt is not None:
            return  # real time: wall time, no /clock
        self._clock_ns = self.t_ns
        self.pub_clock.publish(ClockMsg(clock=msg_util.ns_to_time(self.t_ns)))

    def _publish_odom(self) -> None:
        st = self.plant.state
        od = Odometry()
        od.header.stamp = msg_util.ns_to_time(self.t_ns)
        od.header.frame_id = self.p.world_frame
        od.child_frame_id = self.p.body_frame
        msg_util.set_point(od.pose.pose.position, st.position_m)
        msg_util.set_quat(od.pose.pose.orientation, st.quat_xyzw)
        # REP-105: twist in the child (body) frame.
        r = st.rotation
        v = st.velocity_mps
        od.twist.twist.linear.x = r[0] * v[0] + r[3] * v[1] + r[6] * v[2]
        od.twist.twist.linear.y = r[1] * v[0] + r[4] * v[1] + r[7] * v[2]
        od.twist.twist.linear.z = r[2] * v[0] + r[5] * v[1] + r[8] * v[2]
        w = st.omega_body_radps
        od.twist.twist.angular.x, od.twist.twist.angular.y, od.twist.twist.angular.z = w
        self.pub_odom.publish(od)

    def _truth_sample(self) -> tuple[int, tuple, tuple]:
        st = self.plant.state
        return self.t_ns, tuple(st.position_m), tuple(st.quat_xyzw)

    def _send_tick(self) -> None:
        f = self.flight
        st = self.plant.state
        if self._clock_ns is None or self.t_ns - self._clock_ns >= self._clock_period_ns:
            self._publish_clock()
        self._publish_odom()
        tick = SimTick()
        tick.header.stamp = msg_util.ns_to_time(self.t_ns)
        tick.header.frame_id = self.p.world_frame
        tick.window = self.window
        tick.steps = self.p.window_steps
        tick.dt_s = self.p.dt_s
        tick.flight_id = f.flight_id
        tick.flight_seed = f.seed
        msg_util.set_point(tick.true_pose.position, st.position_m)
        msg_util.set_quat(tick.true_pose.orientation, st.quat_xyzw)
        for t_ns, pos, quat in self._truth:
            tick.truth_stamps.append(msg_util.ns_to_time(t_ns))
            pose = Pose()
            msg_util.set_point(pose.position, pos)
            msg_util.set_quat(pose.orientation, quat)
            tick.truth_poses.append(pose)
        self._truth = []
        tick.flying = st.status not in ("perched", "crashed", "landed", "on_floor")
        self.pub_tick.publish(tick)

    def _event(self, kind: int, reason: str, position=None, velocity=None, tilt=None,
               normal_speed=0.0) -> None:
        st = self.plant.state
        ev = FlightEvent()
        ev.header.stamp = msg_util.ns_to_time(self.t_ns)
        ev.header.frame_id = self.p.world_frame
        ev.kind = kind
        ev.source = self.get_name()
        ev.flight_id = self.flight.flight_id if self.flight else ""
        ev.reason = reason
        msg_util.set_point(ev.position_m, st.position_m if position is None else position)
        vel = st.velocity_mps if velocity is None else velocity
        ev.velocity_mps.x, ev.velocity_mps.y, ev.velocity_mps.z = (float(c) for c in vel)
        ev.tilt_rad = float(tilt_from_quat(st.quat_xyzw) if tilt is None else tilt)
        ev.normal_speed_mps = float(normal_speed or 0.0)
        ev.closest_x_m = float(self.flight.closest_x_m) if self.flight and math.isfinite(
            self.flight.closest_x_m) else float(st.position_m[0])
        self.pub_event.publish(ev)

    def _diag_values(self) -> dict:
        d = dict(self.stats)
        d.update(sim_time_s=self.t_ns * 1e-9, real_time_factor_last_flight=self.rtf,
                 flight_stand_s=self.stand_s_last_flight,
                 flight=self.flight.flight_id if self.flight else "")
        if self.rt is not None:
            d.update(self.rt.diag())
        return d

    def close(self) -> None:
        if self.rt is not None:
            self.rt.close()


DESCRIPTION = "Plant simulator: true robot dynamics driven by the piezo drive signal; owns the lockstep clock."
# the node's parameter groups: declared from this table and listed by --help
GROUPS = [Group("robot.", RobotParams, "true robot"), Group("wall.", WallParams, "wall"),
          Group("floor.", FloorParams, "floor"), Group("sim.", SimParams, "simulation"),
          Group("rt.", SchedulerParams, "real-time loop (wall clock)")]


def main(args=None) -> int:
    return run_node(PlantSimulatorNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
