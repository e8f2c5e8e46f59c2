"""The campaign against a live graph (``./bee perch --live``): no simulator service or event is used.

:class:`LiveFlights` is the live implementation of the session's flight interface (the other is
:class:`bee_experiments.session.SimulatedFlights`); the campaign's state machine
(:class:`bee_experiments.experiments.PerchCampaign`) is the same for both. Per flight:

1. the operator is asked to get the robot ready (one key: **f**ly / **s**kip / **q**uit;
   ``--yes``: fly); an optional operator hook command then runs (rehearsal: it resets the
   simulated robot as an operator would; on the real robot: none, or a lab's own script);
2. the recorder starts, an ARMED event names the flight (the real-time controller takes its
   flight id from it), the controller gets the flight's mode;
3. the flight is watched on ``/bee/mocap/pose`` and ``/bee/control/state`` only: a hover ends at
   its duration (capture time), a perching or open-loop flight when the controller went idle
   after flying; then the campaign waits until the robot is at rest (``rest_s`` still), or the pose
   stream stopped (``stale_pose_s`` of wall time), or ``settle_s`` of capture time passed;
4. the controller is set idle (drive to zero), an ENDED event closes the flight, the recorder stops;
5. the outcome is classified from the record's mocap alone (:mod:`bee_experiments.mocap_outcome`),
   shown with its evidence, and the operator confirms it or corrects it (kept as an override).

Ctrl-C at any point: the controller is set idle, the recorder stopped, the KeyboardInterrupt goes
on to the campaign, which saves its progress (``--resume`` continues).

Every wait and window is a declared parameter (:class:`LiveParams`: config/campaign.yaml, group
``live``, ``--set live.<key>=<value>``), checked before anything starts.
"""
from __future__ import annotations

import dataclasses
import math
import os
import shlex
import subprocess
import sys
import time

import numpy as np

from bee_common.rotations import tilt_from_quat
from bee_common.schema import from_mapping, param
from bee_ilc import flight_data
from bee_experiments.flight_client import FlightGraphError
from bee_experiments.mocap_outcome import (Geometry, NoiseModel, classify, still_tolerance_m,
                                           surface_gap_bound_m, surface_time_tolerance_s)
from bee_experiments.session import FlightOutcome

OUTCOME_KEYS = {"p": "perched", "b": "bounced", "c": "crashed", "f": "fell_short", "a": "aborted",
                "l": "landed", "t": "timeout"}


EXISTING_RECORD = "refusing to overwrite an existing record"   # bee_record.bag.BagWriter's refusal


def start_record(c, flight_id: str, timeout_s: float, log=print) -> str:
    """Open the record of ``flight_id`` on the running graph's recorder. A record of that name left by an
    earlier try that was cut short (Ctrl-C, a dead node: ``--resume`` flies the flight again) lies on the
    recorder's disk, which never overwrites: this try is recorded as ``<flight>.try<N>``."""
    name = flight_id
    for n in range(2, 100):
        try:
            return c.start_recording(name, timeout_s=timeout_s)
        except FlightGraphError as exc:
            if EXISTING_RECORD not in str(exc):
                raise
        name = f"{flight_id}.try{n}"
        log(f"  {flight_id}: a record of an earlier, interrupted try exists; recording this one as {name}")
    raise FlightGraphError(f"recorder refused '{flight_id}': 98 earlier tries of it are recorded")


def poses_lost(record_t_s, received_t_s) -> int:
    """Poses of the record within the span of the ones this client received that it did not receive
    (capture stamps; the record holds every pose the graph delivered)."""
    got = np.asarray(received_t_s, float)
    rec = np.asarray(record_t_s, float)
    if got.size == 0:
        return 0
    span = rec[(rec >= got.min()) & (rec <= got.max())]
    return int(np.setdiff1d(np.round(span * 1e9).astype(np.int64), np.round(got * 1e9).astype(np.int64)).size)


class FlightSkipped(Exception):
    """The operator skipped this flight (it was not flown)."""


class OperatorQuit(KeyboardInterrupt):
    """The operator quit the campaign (handled as Ctrl-C: progress saved, --resume continues)."""


def _read_key(prompt: str, keys: str, stream_in=None, stream_out=None) -> str:
    """One key from the terminal (no Enter needed on a tty); a line's first character otherwise."""
    stream_in = stream_in or sys.stdin
    stream_out = stream_out or sys.stdout
    while True:
        stream_out.write(prompt)
        stream_out.flush()
        if stream_in.isatty():
            import termios
            import tty
            fd = stream_in.fileno()
            old = termios.tcgetattr(fd)
            try:
                tty.setcbreak(fd)
                ch = stream_in.read(1)
            finally:
                termios.tcsetattr(fd, termios.TCSADRAIN, old)
            stream_out.write(ch + "\n")
        else:
            line = stream_in.readline()
            if not line:
                raise OperatorQuit()
            ch = (line.strip() or "\n")[0]
        if ch in ("\x03",):
            raise KeyboardInterrupt()
        ch = "\n" if ch in ("\r", "\n") else ch.lower()
        if ch in keys:
            return ch


class Operator:
    """The person at the bench: asked before each flight and after it."""

    def __init__(self, yes: bool = False, say=print) -> None:
        self.yes = yes
        self.say = say

    def ready(self, what: str) -> str:
        """'fly' | 'skip'; OperatorQuit on quit."""
        self.say(f"  next: {what}")
        if self.yes:
            return "fly"
        k = _read_key("  get the robot ready: [f]ly / [s]kip / [q]uit ? ", "fsq")
        if k == "q":
            raise OperatorQuit()
        return "fly" if k == "f" else "skip"

    def confirm(self, outcome: str, evidence: str) -> str:
        """The outcome the operator confirms ('' = as classified) or corrects to."""
        self.say(f"  mocap says: {outcome} ({evidence})")
        if self.yes:
            return ""
        keys = "".join(OUTCOME_KEYS) + "\n"
        k = _read_key("  [Enter] confirm, or correct: " + ", ".join(f"[{c}]{n[1:]}" for c, n in OUTCOME_KEYS.items())
                      + " ? ", keys)
        return "" if k == "\n" or OUTCOME_KEYS[k] == outcome else OUTCOME_KEYS[k]


@dataclasses.dataclass(frozen=True)
class LiveParams:
    """The live campaign's timing (config/campaign.yaml, group ``live``; ``--set live.<key>=<value>``).

    Wall-clock waits are for the graph and the operator's bench; capture-time windows are on the
    motion capture's stamps (the robot's clock: sim time in a lockstep rehearsal)."""
    connect_timeout_s: float = param(90.0, 1.0, 3600.0, "s", "wall time for the running graph's services (controller, "
                                     "recorder, ILC server) and a publisher of /bee/mocap/pose to appear")
    first_pose_timeout_s: float = param(30.0, 0.5, 3600.0, "s", "wall time for the first pose of a flight after the "
                                        "controller accepted its mode (mocap off or the robot out of view)")
    stale_pose_s: float = param(2.0, 0.05, 600.0, "s", "wall time without a new pose after the first of the flight: "
                                "the pose stream stopped, the flight is over")
    settle_s: float = param(1.0, 0.0, 60.0, "s", "capture time after the flight ended (duration reached, controller "
                            "idle or aborted) to wait for the robot to come to rest before the record closes")
    rest_s: float = param(0.1, 0.01, 10.0, "s", "capture time the robot must stay still to be at rest (ends the "
                          "settle wait; the outcome's 'motion stopped for some time', e.g. perched)")
    tracking_lost_s: float = param(0.1, 0.01, 60.0, "s", "outcome: the pose stream ended this much capture time "
                                   "before the flight did and the robot was not at rest: tracking lost (aborted)")
    max_flight_wall_s: float = param(600.0, 1.0, 7200.0, "s", "one flight at most this much wall time, whatever "
                                     "happens (then it is closed as any other)")
    service_timeout_s: float = param(30.0, 1.0, 600.0, "s", "wall time for the controller to accept a mode and "
                                     "the recorder to open or close a record")
    idle_timeout_s: float = param(10.0, 0.5, 120.0, "s", "wall time for the controller to accept 'idle' after a "
                                  "flight or Ctrl-C (the mapper's watchdog ramps the drive down without it)")
    hook_timeout_s: float = param(120.0, 1.0, 3600.0, "s", "wall time the operator hook may take before the "
                                  "flight is refused")
    ilc_timeout_s: float = param(120.0, 1.0, 3600.0, "s", "wall time for the ILC server's answer to "
                                 "compute_feedforward")
    feedforward_timeout_s: float = param(30.0, 1.0, 600.0, "s", "wall time for the ILC server's new estimate to "
                                         "arrive on /bee/ilc/feedforward after it accepted a record")

    def validate(self) -> None:
        if self.settle_s < self.rest_s:
            raise ValueError(f"parameter 'live.settle_s' = {self.settle_s:g} s must be at least 'live.rest_s' = "
                             f"{self.rest_s:g} s (the robot could never be seen at rest before the record closes)")


def load_live_params(values=None, sets=None) -> LiveParams:
    """LiveParams from config/campaign.yaml (``campaign.ros__parameters.live``) with ``sets`` (the
    ``--set live.*`` values) applied; ValueError naming the parameter."""
    if values is None:
        import yaml
        from bee_common import config
        doc = yaml.safe_load((config.config_dir() / "campaign.yaml").read_text())
        values = doc["campaign"]["ros__parameters"].get("live", {})
    merged = dict(values or {})
    merged.update(sets or {})
    return from_mapping(LiveParams, merged, prefix="live.")


class LiveFlights:
    """How a live flight starts (the operator) and how its outcome is known (mocap alone)."""

    starts_graph = False

    def __init__(self, geometry: Geometry, noise: NoiseModel, operator: Operator, params: LiveParams = LiveParams(),
                 hook: str = "", log=print) -> None:
        self.geom, self.noise, self.op, self.p, self.log = geometry, noise, operator, params, log
        self.hook = hook          # operator hook command (shell words), run after 'fly'
        self.ilc_timeout_s = params.ilc_timeout_s
        self.feedforward_timeout_s = params.feedforward_timeout_s
        self.held_to_end = False   # the last hover flight reached its duration (the campaign's 'timeout')

    # -- graph
    def wait_graph(self, s) -> None:
        c = s.client
        t = self.p.connect_timeout_s
        for cli in (c.cli_mode, c.cli_rec_start, c.cli_rec_stop, c.cli_ilc):
            c.spin_until(cli.service_is_ready, t, f"service {cli.srv_name} (is the graph running on "
                         f"ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')}?)")
        c.spin_until(lambda: c.node.count_publishers("/bee/mocap/pose") >= 1, t, "a publisher of /bee/mocap/pose")
        c.watch_live()
        c.refuse_shared_domain()

    # -- one flight
    def fly(self, s, flight_id: str, mode: str, *, setpoint, start_m, duration_s: float, seed: int,
            scatter_m: float, linger_s: float, reference_path: str, ff_iteration: int, controller_type: str,
            start_delay_s: float, record: bool, trim_tau_o_n_m, trim_t_o_mps2=(),
            hover_gate_s_tau_radps: float = 0.0) -> FlightOutcome:
        c = s.client
        c.refuse_shared_domain()
        what = (f"{flight_id} ({mode}{', feedforward iteration %d' % ff_iteration if ff_iteration else ''}) "
                f"from ({start_m[0]:.3f}, {start_m[1]:.3f}, {start_m[2]:.3f}) m")
        if self.op.ready(what) == "skip":
            raise FlightSkipped(flight_id)
        self._hook(flight_id, mode, start_m, seed, scatter_m, duration_s, s.repair_seed)
        t0 = time.monotonic()
        path, armed = "", False
        try:
            if record:
                start_record(c, flight_id, self.p.service_timeout_s, self.log)
            c.live_reset()
            c.publish_event("armed", flight_id, f"live flight ({mode})")
            c.set_mode(mode, setpoint, reference_path, ff_iteration, controller_type, start_delay_s,
                       trim_tau_o_n_m=trim_tau_o_n_m, trim_t_o_mps2=trim_t_o_mps2,
                       hover_gate_s_tau_radps=hover_gate_s_tau_radps,
                       timeout_s=self.p.service_timeout_s)
            armed = True
            end_reason = self._watch(c, mode, duration_s)
            if mode == "perch":
                self._mark_surface(c, flight_id)
        finally:   # Ctrl-C or an error included: drive to zero, flight closed, record closed
            if armed:
                self._idle(c)
            c.publish_event("ended", flight_id, "live flight over")
            if record:
                path = c.stop_recording(timeout_s=self.p.service_timeout_s)
        wall = time.monotonic() - t0
        return self._outcome(c, flight_id, path, mode, end_reason, wall)

    def _mark_surface(self, c, flight_id: str) -> None:
        """Into the record, before it closes: a CONTACT event (source: this campaign) stamped at the first
        pose at the wall plane or the floor (:func:`bee_experiments.mocap_outcome.classify`), where the
        ILC truncates the flight (bee_ilc.flight_data.usable_end_s). On a real robot nothing else reports
        contact: without it the learning window would run to the trajectory's end, through the impact."""
        w = c.live
        if len(w.poses) < 5:
            return
        t = np.array([x[0] for x in w.poses])
        p = np.array([x[1] for x in w.poses]).reshape(-1, 3)
        q = np.array([x[2] for x in w.poses]).reshape(-1, 4)
        m = classify(t, p, q, self.geom, self.noise)
        if not math.isfinite(m.t_surface_s):
            return
        k = int(np.searchsorted(t, m.t_surface_s))
        k = min(k, len(t) - 1)
        early, late = surface_time_tolerance_s(m)
        c.publish_event("contact", flight_id,
                        f"mocap: {m.surface} reached ({m.surface_speed_mps:.2f} m/s into it, true gap <= "
                        f"{surface_gap_bound_m(m) * 1e3:.2f} mm; a steady approach touches within "
                        f"-{early * 1e3:.1f}/+{late * 1e3:.1f} ms of this sample)",
                        t_s=m.t_surface_s, position_m=tuple(p[k]), normal_speed_mps=m.surface_speed_mps,
                        tilt_rad=tilt_from_quat(q[k]))

    def _hook(self, flight_id, mode, start_m, seed, scatter_m, duration_s, repair_seed) -> None:
        if not self.hook:
            return
        env = dict(os.environ, BEE_FLIGHT_ID=flight_id, BEE_FLIGHT_MODE=mode, BEE_SEED=str(int(seed)),
                   BEE_START_M=" ".join(f"{v:.6f}" for v in start_m), BEE_SCATTER_M=f"{scatter_m:.6f}",
                   BEE_DURATION_S=f"{duration_s:.3f}", BEE_REPAIR_SEED=str(int(repair_seed)))
        try:
            r = subprocess.run(shlex.split(self.hook), env=env, capture_output=True, text=True,
                               timeout=self.p.hook_timeout_s)
        except subprocess.TimeoutExpired:
            raise FlightGraphError(f"operator hook '{self.hook}' took longer than live.hook_timeout_s = "
                                   f"{self.p.hook_timeout_s:g} s") from None
        if r.returncode != 0:
            raise FlightGraphError(f"operator hook '{self.hook}' failed (exit {r.returncode}): "
                                   f"{(r.stderr or r.stdout).strip()[-400:]}")

    def _idle(self, c) -> None:
        try:
            c.set_mode("idle", timeout_s=self.p.idle_timeout_s)
        except FlightGraphError as exc:   # the mapper's watchdog still ramps the drive down
            print(f"  WARNING: the controller did not accept 'idle': {exc}", file=sys.stderr)

    def _watch(self, c, mode: str, duration_s: float) -> str:
        """Spin until the flight is over (see the module doc); returns why it ended."""
        w = c.live
        start = time.monotonic()
        c.spin_until(lambda: w.poses, self.p.first_pose_timeout_s,
                     "the first pose of the flight (live.first_pose_timeout_s)")
        t_first = w.poses[0][0]
        flying_seen, done_at = False, None
        while True:
            c.executor.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            t_last = w.poses[-1][0]
            if now - w.last_pose_wall > self.p.stale_pose_s:
                return "pose stream stopped"
            if now - start > self.p.max_flight_wall_s:
                return "flight took too long (wall clock, live.max_flight_wall_s)"
            if w.mode not in (None, 0):
                flying_seen = True
            if done_at is None:
                if mode in ("hover", "trajectory") and t_last - t_first >= duration_s:
                    done_at = t_last
                    self._idle(c)
                elif mode in ("perch", "open_loop") and flying_seen and w.mode == 0:
                    done_at = t_last
                elif w.aborted:
                    done_at = t_last
                elif t_last - t_first >= duration_s:
                    done_at = t_last
                    self._idle(c)
                if done_at is not None:
                    self.held_to_end = mode in ("hover", "trajectory") and not w.aborted
                continue
            if t_last - done_at >= self.p.settle_s:
                return "settle time over"
            if t_last - done_at >= self.noise.rest_s and self._at_rest(w.poses, t_last):
                return "robot at rest"

    def _at_rest(self, poses, t_last: float) -> bool:
        recent = np.array([p for t, p, _ in poses if t >= t_last - self.noise.rest_s])
        if len(recent) < 5:
            return False
        d = np.linalg.norm(recent - np.median(recent, axis=0), axis=1)
        return float(np.quantile(d, 0.9)) <= still_tolerance_m(self.noise)

    def _outcome(self, c, flight_id: str, path: str, mode: str, end_reason: str, wall: float) -> FlightOutcome:
        w = c.live
        t = p = q = None
        lost = None
        if path:
            try:
                rec = flight_data.read_flight(path)
                t, p, q = rec.mocap_t_s, rec.mocap_pos, rec.mocap_quat
            except (ValueError, OSError) as exc:
                self.log(f"  record {path} unreadable ({exc}); classifying the poses this client received")
            else:
                lost = poses_lost(t, [x[0] for x in w.poses])
                if lost:
                    self.log(f"  WARNING: this campaign's pose stream lacked {lost} of the record's poses (a starved "
                             f"process: its CONTACT mark was judged without them; the outcome is the record's)")
        if t is None or len(t) == 0:
            t = np.array([x[0] for x in w.poses])
            p = np.array([x[1] for x in w.poses]).reshape(-1, 3)
            q = np.array([x[2] for x in w.poses]).reshape(-1, 4)
        perching = mode == "perch"
        m = classify(t, p, q, self.geom, self.noise, perch_started=perching and w.perch_started,
                     aborted_before_perch=w.aborted and not w.perch_started)
        outcome = m.outcome
        if mode in ("hover", "trajectory") and self.held_to_end and outcome != "aborted":
            outcome = "timeout"          # the campaign's word for 'held the flight to its end'
        elif perching and not w.perch_started and not w.aborted:
            outcome = "aborted"          # the hover gate never opened
        evidence = f"{m.evidence()}; flight ended: {end_reason}"
        override = self.op.confirm(outcome, evidence) if mode == "perch" else ""
        self.held_to_end = False
        return FlightOutcome(
            flight_id=flight_id, record_path=path, outcome=override or outcome, closest_x_m=m.closest_x_m,
            contact_tilt_rad=m.tilt_at_closest_rad if m.touched else math.nan,
            contact_speed_mps=m.approach_speed_mps if m.touched else math.nan,
            perch_started=w.perch_started, aborted_reason=w.aborted_reason, wall_s=wall,
            sim_s=float(t[-1] - t[0]) if len(t) > 1 else math.nan,
            outcome_source="operator" if override else "mocap", mocap_outcome=outcome, mocap_evidence=evidence,
            mocap_poses_lost=lost)
