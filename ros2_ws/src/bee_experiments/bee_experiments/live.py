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
   after flying; then the campaign waits until the robot is at rest, or the pose stream stopped
   (``stale_s`` of wall time), or ``settle_s`` of capture time passed;
4. the controller is set idle (drive to zero), an ENDED event closes the flight, the recorder stops;
5. the outcome is classified from the record's mocap alone (:mod:`bee_experiments.mocap_outcome`),
   shown with its evidence, and the operator confirms it or corrects it (kept as an override).

Ctrl-C at any point: the controller is set idle, the recorder stopped, the KeyboardInterrupt goes
on to the campaign, which saves its progress (``--resume`` continues).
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

from bee_ilc import flight_data
from bee_experiments.flight_client import FlightGraphError
from bee_experiments.mocap_outcome import Geometry, NoiseModel, classify
from bee_experiments.session import FlightOutcome

OUTCOME_KEYS = {"p": "perched", "b": "bounced", "c": "crashed", "f": "fell_short", "a": "aborted",
                "l": "landed", "t": "timeout"}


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
    hook: str = ""                  # operator hook command (shell words), run after 'fly'
    stale_s: float = 2.0            # wall time without a pose (after the first of the flight): the stream stopped
    settle_s: float = 1.0           # capture time to wait for the robot to come to rest after the flight
    start_timeout_s: float = 30.0   # wall time for the first pose after the controller got its mode
    max_wall_s: float = 600.0       # one flight at most this long (wall), whatever happens


class LiveFlights:
    """How a live flight starts (the operator) and how its outcome is known (mocap alone)."""

    starts_graph = False

    def __init__(self, geometry: Geometry, noise: NoiseModel, operator: Operator, params: LiveParams = LiveParams(),
                 log=print) -> None:
        self.geom, self.noise, self.op, self.p, self.log = geometry, noise, operator, params, log
        self.held_to_end = False   # the last hover flight reached its duration (the campaign's 'timeout')

    # -- graph
    def wait_graph(self, s) -> None:
        c = s.client
        t = s.params.connect_timeout_s
        for cli in (c.cli_mode, c.cli_rec_start, c.cli_rec_stop, c.cli_ilc):
            c.spin_until(cli.service_is_ready, t, f"service {cli.srv_name} (is the graph running on "
                         f"ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')}?)")
        c.spin_until(lambda: c.node.count_publishers("/bee/mocap/pose") >= 1, t, "a publisher of /bee/mocap/pose")
        c.watch_live()
        c.refuse_shared_domain()

    # -- one flight
    def fly(self, s, flight_id: str, mode: str, *, setpoint, start_m, duration_s: float, seed: int,
            scatter_m: float, linger_s: float, reference_path: str, ff_iteration: int, controller_type: str,
            start_delay_s: float, record: bool, trim_tau_o_nm) -> FlightOutcome:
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
                c.start_recording(flight_id)
            c.live_reset()
            c.publish_event("armed", flight_id, f"live flight ({mode})")
            c.set_mode(mode, setpoint, reference_path, ff_iteration, controller_type, start_delay_s,
                       trim_tau_o_nm=trim_tau_o_nm)
            armed = True
            end_reason = self._watch(c, mode, duration_s)
        finally:   # Ctrl-C or an error included: drive to zero, flight closed, record closed
            if armed:
                self._idle(c)
            c.publish_event("ended", flight_id, "live flight over")
            if record:
                path = c.stop_recording()
        wall = time.monotonic() - t0
        return self._outcome(c, flight_id, path, mode, end_reason, wall)

    def _hook(self, flight_id, mode, start_m, seed, scatter_m, duration_s, repair_seed) -> None:
        if not self.p.hook:
            return
        env = dict(os.environ, BEE_FLIGHT_ID=flight_id, BEE_FLIGHT_MODE=mode, BEE_SEED=str(int(seed)),
                   BEE_START_M=" ".join(f"{v:.6f}" for v in start_m), BEE_SCATTER_M=f"{scatter_m:.6f}",
                   BEE_DURATION_S=f"{duration_s:.3f}", BEE_REPAIR_SEED=str(int(repair_seed)))
        r = subprocess.run(shlex.split(self.p.hook), env=env, capture_output=True, text=True)
        if r.returncode != 0:
            raise FlightGraphError(f"operator hook '{self.p.hook}' failed (exit {r.returncode}): "
                                   f"{(r.stderr or r.stdout).strip()[-400:]}")

    @staticmethod
    def _idle(c) -> None:
        try:
            c.set_mode("idle", timeout_s=10.0)
        except FlightGraphError as exc:   # the mapper's watchdog still ramps the drive down
            print(f"  WARNING: the controller did not accept 'idle': {exc}", file=sys.stderr)

    def _watch(self, c, mode: str, duration_s: float) -> str:
        """Spin until the flight is over (see the module doc); returns why it ended."""
        w = c.live
        start = time.monotonic()
        c.spin_until(lambda: w.poses, self.p.start_timeout_s, "the first pose of the flight")
        t_first = w.poses[0][0]
        flying_seen, done_at = False, None
        while True:
            c.executor.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            t_last = w.poses[-1][0]
            if now - w.last_pose_wall > self.p.stale_s:
                return "pose stream stopped"
            if now - start > self.p.max_wall_s:
                return "flight took too long (wall clock)"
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
        return float(np.quantile(d, 0.9)) <= 5.0 * self.noise.position_noise_m + 1e-6

    def _outcome(self, c, flight_id: str, path: str, mode: str, end_reason: str, wall: float) -> FlightOutcome:
        w = c.live
        t = p = q = None
        if path:
            try:
                rec = flight_data.read_flight(path)
                t, p, q = rec.mocap_t_s, rec.mocap_pos, rec.mocap_quat
            except (ValueError, OSError) as exc:
                self.log(f"  record {path} unreadable ({exc}); classifying the poses this client received")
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
            outcome_source="operator" if override else "mocap", mocap_outcome=outcome, mocap_evidence=evidence)
