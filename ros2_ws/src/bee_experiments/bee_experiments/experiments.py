"""The lab's experiments through the real node graph: ``./bee perch | hover | track | trim``.

* ``perch`` (the main job, sections 5.2-5.6): trimming flights until the adaptive estimates
  settle (figure 16); then per iteration (= version of U_d_hat): hover at the setpoint, the
  controller starts the perching reference when the hover gate holds, contact / perched / crashed
  is detected by the simulator, the record is closed, ``/bee/ilc/compute_feedforward`` turns it
  into the next estimate, repeat; stops on success (``perches_required`` perches at one iteration)
  or after ``max_iterations``. ``--resume DIR`` continues a campaign from its saved state.
  ``--live``: the same campaign against a graph already running (the real robot, or a rehearsal):
  no simulator service or event, the operator readies each flight, outcomes from mocap
  (:mod:`bee_experiments.live`, :mod:`bee_experiments.mocap_outcome`); only how a flight starts and how its
  outcome is known differ (the session's flight interface).
* ``hover`` (figure 8), ``track`` (figures 9-11), ``trim`` (figure 16).

Common options: ``--seed N``, ``--out DIR``, ``--set key=value`` (``campaign.key`` for the
experiment's own settings in config/campaign.yaml, ``node.param`` for any node parameter),
``--robot FILE`` (the simulated robot). Records, ILC state, logs, summary.json, report.md and
figures land in the output directory.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import math
import os
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from bee_common.graph_runner import GraphError, parse_sets
from bee_common.schema import from_mapping, param, to_mapping
from bee_ilc import flight_data
from bee_experiments import report
from bee_experiments.progress import CampaignProgress, ProgressError
from bee_experiments.seeds import flight_seed
from bee_ilc.open_loop_trim import OpenLoopTrimError, OpenLoopTrimParams, residual_torque_from_record
from bee_common import config
from bee_common.atomic_io import check_writable
from bee_ilc.ilc_state import sha256_file
from bee_experiments.live import FlightSkipped, OperatorQuit
from bee_experiments.session import FlightGraphError, Session, SessionParams, outcome_from_record
from bee_ilc.trajectory import load_reference

@dataclasses.dataclass(frozen=True)
class CampaignParams:
    hover_setpoint_m: tuple = param((0.0, 0.0, 0.08), -1.0, 1.0, "m", "hover setpoint (sec. 5.6: X = 0)")
    wall_x_m: float = param(0.104, -1.0, 1.0, "m", "wall plane (sec. 5.6: 10.4 cm); must match robot.yaml wall.x_m")
    start_scatter_m: float = param(0.003, 0.0, 0.05, "m", "seeded scatter of the start position (X, Y)")
    open_loop_trim_flights: int = param(3, 0, 20, "", "open-loop trimming flights before the closed-loop ones "
                                        "(sec. 5.2; each corrects tau_o_hat by the residual torque it measures)")
    open_loop_flight_s: float = param(0.4, 0.1, 2.0, "s", "simulated time of one open-loop flight (it falls)")
    min_torque_margin_n_m: float = param(0.2e-6, 0.0, 1e-5, "N m",
                                        "refuse the robot before closed-loop trimming when the roll or pitch torque "
                                        "left at the hover amplitude, with the open-loop offsets cancelled, is below "
                                        "this in one direction (bee_control.authority; measured threshold: "
                                        "docs/robots.md)")
    perch_min_need_share: float = param(0.75, 0.0, 1.0, "",
                                        "refuse the perch (not the hover) after trimming when the drive gives less "
                                        "than this share of the pitch torque the reference's approach needs (J "
                                        "theta_ddot + the wing drag's moment) at some sample, with the trimmed "
                                        "estimates (bee_control.authority.reference_perch_authority; 0: never; "
                                        "measured threshold: docs/robots.md)")
    trim_flights_max: int = param(4, 0, 50, "", "closed-loop trimming flights at most (figure 16: 9)")
    trim_flights_min: int = param(2, 0, 50, "", "trimming flights at least")
    trim_flight_s: float = param(3.0, 0.5, 60.0, "s", "duration of one trimming flight")
    trim_settled_n_m: float = param(0.02e-6, 0.0, 1e-5, "N m",
                                   "estimates settled: pitch/roll tau_o_hat moved less than this in a flight")
    reference_path: str = param("config/perch_reference.npz", doc="perching reference (make_trajectory)")
    attempt_timeout_s: float = param(5.0, 1.0, 60.0, "s", "longest attempt (hover gate wait + trajectory + fall)")
    linger_s: float = param(0.3, 0.0, 5.0, "s", "simulate this long after perched/crashed (a perch must hold)")
    max_iterations: int = param(8, 0, 50, "", "stop after flying this U_d_hat iteration without success")
    attempts_per_iteration: int = param(3, 1, 20, "", "attempts at most with one U_d_hat")
    perches_required: int = param(1, 1, 20, "", "success = this many perches with one U_d_hat")
    repair_before_iteration: int = param(-1, -1, 50, "", "perch: the robot is repaired (sec. 5.6: new wings and "
                                         "hinges, true actuator errors redrawn) before this iteration and re-trimmed; "
                                         "-1 = never")
    hover_flight_s: float = param(10.0, 1.0, 120.0, "s", "hover: flight duration (figure 8)")
    hover_flights: int = param(1, 1, 20, "", "hover: flights per controller")
    rms_from_s: float = param(2.0, 0.0, 60.0, "s", "hover/trim: RMS error from this time on")
    track_flights: int = param(5, 1, 20, "", "track: flights per controller (sec. 5.3: 5)")
    track_hover_s: float = param(1.0, 0.0, 10.0, "s", "track: hover before the trajectory starts")
    controllers: str = param("single_loop,cascaded", doc="hover/track: controllers to compare")


def trimming_settled(p: CampaignParams, flights_in_phase: int, moved_n_m: float, held: bool) -> bool:
    """Closed-loop trimming stops (sec. 5.2, figure 16): at least ``trim_flights_min`` flights in this phase,
    and the last one held the hover to its end and moved roll/pitch tau_o_hat less than ``trim_settled_n_m``."""
    return flights_in_phase >= p.trim_flights_min and held and moved_n_m < p.trim_settled_n_m


def _load_campaign_params(sets: dict) -> CampaignParams:
    doc = yaml.safe_load((config.config_dir() / "campaign.yaml").read_text())
    values = dict(doc["campaign"]["ros__parameters"]["campaign"])
    values.update(sets.pop("campaign", {}))
    return from_mapping(CampaignParams, values, prefix="campaign.")


def load_gate_rule(sets: dict | None = None):
    """The hover gate's derivation rule (config/campaign.yaml group 'hover_gate', ``--set hover_gate.*``;
    bee_control.hover_gate.HoverGateRuleParams); ValueError naming the parameter."""
    from bee_control.hover_gate import HoverGateRuleParams
    doc = yaml.safe_load((config.config_dir() / "campaign.yaml").read_text())
    values = dict(doc["campaign"]["ros__parameters"].get("hover_gate", {}))
    values.update(sets or {})
    return from_mapping(HoverGateRuleParams, values, prefix="hover_gate.")


def _load_gate_rule(kind: str, sets: dict):
    """./bee perch: the hover gate's rule, checked at start-up; --set hover_gate.* applies to perch only."""
    gate_sets = sets.pop("hover_gate", {})
    if gate_sets and kind != "perch":
        raise ValueError(f"--set hover_gate.{sorted(gate_sets)[0]}: hover_gate.* applies to ./bee perch only")
    return load_gate_rule(gate_sets) if kind == "perch" else None


def _load_live_params(kind: str, args, sets: dict):
    """./bee perch: the live campaign's timing (config/campaign.yaml group 'live', --set live.*), checked at
    start-up even without --live (a bad file is found before the lab needs it); None for other experiments."""
    live_sets = sets.pop("live", {})
    if live_sets and not (kind == "perch" and getattr(args, "live", False)):
        raise ValueError(f"--set live.{sorted(live_sets)[0]}: live.* applies to ./bee perch --live only")
    if kind != "perch":
        return None
    from bee_experiments.live import load_live_params
    return load_live_params(sets=live_sets)


LOCKSTEP_GRAPH = "config/graphs/sim_lockstep.yaml"
REALTIME_GRAPH = "config/graphs/sim_realtime.yaml"


def _config_root() -> Path:
    """The directory holding config/ (bee_common.config): graph and parameter paths start there."""
    return config.config_root()


def _now_utc() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


# the controller types of bee_control (ControllerState.controller_type, summary.json); "single" is a short alias
CONTROLLER_ALIASES = {"single": "single_loop", "single_loop": "single_loop", "cascaded": "cascaded"}


def parse_controllers(text: str) -> list[str]:
    """``single|single_loop|cascaded|both`` or a comma-separated list -> controller types, in order;
    ValueError naming the bad entry."""
    out: list[str] = []
    for c in (c.strip() for c in text.split(",")):
        if not c:
            continue
        names = ["single_loop", "cascaded"] if c == "both" else [CONTROLLER_ALIASES.get(c)]
        if names[0] is None:
            raise ValueError(f"--controller: unknown controller {c!r} (single_loop or single, cascaded, both)")
        out += [n for n in names if n not in out]
    if not out:
        raise ValueError("--controller: no controller given")
    return out

def live_judgement(robot_file: str, wall_x_m: float, live=None):
    """What the live campaign judges outcomes with: the robot's contact points (its robot file), the
    wall (campaign.wall_x_m), the floor, the motion capture's noise and period (config/mocap.yaml;
    for a VICON: the lab's measured values) and the outcome windows of ``live`` (LiveParams)."""
    from bee_experiments.live import LiveParams
    live = live or LiveParams()
    from bee_experiments.mocap_outcome import NoiseModel, geometry_from_robot_file
    doc = yaml.safe_load(config.resolve("config/mocap.yaml").read_text())["mocap_emulator"]["ros__parameters"]
    m = doc["mocap"]
    rdoc = yaml.safe_load(config.resolve(robot_file).read_text())["plant_simulator"]["ros__parameters"]
    facing = float(rdoc.get("wall", {}).get("max_pad_facing_rad", math.radians(50.0)))
    noise = NoiseModel(position_noise_m=float(m["position_noise_m"]), orientation_noise_rad=float(m["orientation_noise_rad"]),
                       period_s=float(m["period_s"]), max_pad_facing_rad=facing, rest_s=live.rest_s,
                       tracking_lost_s=live.tracking_lost_s)
    return geometry_from_robot_file(str(config.resolve(robot_file)), wall_x_m), noise


class Experiment:
    """Shared machinery: output directory, session, Ctrl-C handling, timing."""

    def __init__(self, kind: str, args, params: CampaignParams, node_sets: dict, live_params=None) -> None:
        self.kind = kind
        self.args = args
        self.p = params
        self.live_p = live_params     # LiveParams of --live (config/campaign.yaml group 'live')
        self.node_sets = node_sets
        self.t_start = time.monotonic()
        self.started_utc = _now_utc()
        self.seed = int(args.seed)
        self.robot = str(args.robot)
        self.realtime = bool(getattr(args, "realtime", False))
        self.loop: list[dict] = []      # real time: the loop figures of every flight (Session.flight)
        if args.resume:
            self.out = Path(args.resume).absolute()
        elif args.out:
            self.out = Path(args.out).absolute()
        else:
            stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
            self.out = Path.cwd() / "runs" / f"{kind}-{stamp}"
        self.name = self.out.name

    def session(self) -> Session:
        sp = SessionParams(robot_file=self.robot, graph=REALTIME_GRAPH if self.realtime else LOCKSTEP_GRAPH)
        flights = None
        if getattr(self.args, "live", False):
            from bee_experiments.live import LiveFlights, Operator, load_live_params
            live_p = self.live_p or load_live_params()
            geom, noise = live_judgement(self.robot, self.p.wall_x_m, live_p)
            flights = LiveFlights(geom, noise, Operator(yes=self.args.yes, say=self.say), live_p,
                                  hook=self.args.operator_hook or "", log=self.say)
        return Session(_config_root(), self.out, sp, self.node_sets, log=self.say, flights=flights)

    def say(self, text: str) -> None:
        print(text, flush=True)

    def say_loop(self, o) -> None:
        """Real time: the flight's loop figures in one line."""
        x = o.loop
        if not x:
            return
        self.say(f"  {o.flight_id}: played {x['played_rate_hz']:.0f} samples/s, underruns {x['underruns']:.0f} / "
                 f"{x['blocks']:.0f} blocks ({100 * x['underrun_share']:.3f} %), pipeline latency p50 "
                 f"{x['pipeline_latency_p50_us']:.0f} p99 {x['pipeline_latency_p99_us']:.0f} us, capture -> drive "
                 f"p99 {x['capture_to_drive_p99_us']:.0f} us, controller misses {100 * x['deadline_miss_share']:.2f} %")

    def elapsed(self) -> float:
        return time.monotonic() - self.t_start


# ---------------------------------------------------------------------------------- perch
class PerchCampaign(Experiment):
    def __init__(self, args, params, node_sets, live_params=None, gate_rule=None):
        super().__init__("perch", args, params, node_sets, live_params)
        self.progress_path = self.out / "progress.json"
        self.reference_path = params.reference_path
        self.reference = load_reference(config.resolve(self.reference_path))
        self.reference_sha = sha256_file(config.resolve(self.reference_path))
        # everything --resume needs (progress.json, bee_experiments.progress)
        self.state = CampaignProgress(seed=self.seed, robot=self.robot, reference_sha256=self.reference_sha,
                                      open_loop_left=self.p.open_loop_trim_flights)
        self.trim: list[report.TrimFlightResult] = []   # the trimming flights of state.trim_records, for the report
        self.trim_wall_s = math.nan
        self.resumed_from = ""
        self.stop_reason = ""
        self.modes = flight_data.controller_modes(node_sets.get("controller"))
        self.s_tau_weights = tuple(float(v) for v in self.modes.s_tau_weights)
        self.gate_rule = gate_rule if gate_rule is not None else load_gate_rule()
        self._gate = None             # the hover gate of the current trimming phase (from its records)
        if args.resume:
            self._load_progress()
        if args.max_iterations is not None:
            self.p = dataclasses.replace(self.p, max_iterations=int(args.max_iterations))

    # -- persistence (after every flight, atomically)
    def _save_progress(self) -> None:
        self.state.save(self.progress_path, self.p.wall_x_m)

    def _load_progress(self) -> None:
        try:
            st = CampaignProgress.load(self.progress_path)
        except ProgressError as exc:
            raise SystemExit(f"--resume {self.out}: {exc}") from None
        if st.reference_sha256 != self.reference_sha:
            raise SystemExit(f"--resume: the campaign used another reference (sha256 {st.reference_sha256})")
        self.seed, self.robot = st.seed, st.robot
        paths, st.trim_records = st.trim_records, []
        self.state = st
        for i, path in enumerate(paths):
            self._add_trim(path, i)
        self.resumed_from = str(self.out)

    def _add_trim(self, path: str, index: int) -> None:
        try:
            rec = flight_data.read_flight(path)
            self.trim.append(report.trim_flight_from_record(rec, index, self.p.rms_from_s * 0.0))
        except (ValueError, OSError) as exc:
            self.say(f"  (trim record {path} not usable for the report: {exc})")
            return
        self.state.trim_records.append(self.trim[-1].record_path)

    # -- the campaign
    def run(self) -> int:
        p = self.p
        self.say(f"perching campaign '{self.name}' -> {self.out}")
        if not self.progress_path.exists():
            # from here on --resume can continue, whenever the campaign stops (progress.json holds the state
            # after the last completed flight: a flight cut short by a dead node or Ctrl-C is flown again)
            self.out.mkdir(parents=True, exist_ok=True)
            self._save_progress()
        with self.session() as s:
            self.loop = s.flight_loops
            if self.state.repaired:
                s.repair_seed = self.repair_seed   # a resumed campaign flies the same repaired robot
            if not self.state.trim_done:
                self._trim_phase(s)
            self.say(report.table_header())
            for a in self.state.attempts:
                self.say(report.attempt_line(a, p.wall_x_m))
            if self.resumed_from and self.state.trim_done:
                self._adopt_lost_answer(s)
            while True:
                if self.state.perches_this_iteration >= p.perches_required:
                    return self._finish(True, f"perched {self.state.perches_this_iteration}x at iteration "
                                              f"{self.state.iteration}")
                if self.state.iteration > p.max_iterations:
                    return self._finish(False, f"no success within {p.max_iterations} iterations")
                if self.stop_reason:
                    return self._finish(False, self.stop_reason)
                if 0 <= p.repair_before_iteration <= self.state.iteration and not self.state.repaired:
                    self._repair(s)
                    self.say(report.table_header())
                    continue
                self._attempt(s)

    @property
    def repair_seed(self) -> int:
        return flight_seed(self.seed, "repair")

    def _repair(self, s: Session) -> None:
        """Sec. 5.6: the robot is repaired between iterations (its actuators change); the adaptive
        estimates are re-trimmed, the learned feedforward is kept."""
        self.say(f"repair before iteration {self.state.iteration}: new wings and hinges (true actuator errors "
                 f"redrawn, seed {self.repair_seed}); re-trimming")
        s.repair_seed = self.repair_seed
        self.state.repaired = True
        self._new_trim_phase()
        self._save_progress()
        self._trim_phase(s)

    def _new_trim_phase(self) -> None:
        """The next trimming phase flies open loop again, then its own closed-loop flights."""
        self._gate = None
        self.state.trim_done = False
        self.state.trim_phase_start = self.state.trim_flown
        self.state.open_loop_left = self.p.open_loop_trim_flights

    def _stack_model(self):
        """(mapper params with the run's --set, controller.yaml's tracking and node groups, T_o_hat: the open-loop
        flights' measured one, else the initial one)."""
        from bee_control.mapper import MapperParams
        doc = yaml.safe_load((config.config_dir() / "mapper.yaml").read_text())
        mvals = dict(doc["drive_mapper"]["ros__parameters"]["mapper"])
        mvals.update({k.split(".", 1)[1]: v for k, v in self.node_sets.get("drive_mapper", {}).items()
                      if k.startswith("mapper.")})
        mp = from_mapping(MapperParams, mvals, prefix="mapper.")
        c = yaml.safe_load((config.config_dir() / "controller.yaml").read_text())["controller"]["ros__parameters"]
        tr, nd = c["tracking"], c["node"]
        t_o = self._measured_t_o()
        t_o = float(nd["initial_t_o_mps2"]) if not math.isfinite(t_o) else t_o
        return mp, tr, nd, t_o

    def _authority(self, tau_o_hat_n_m, when: str) -> tuple[bool, str]:
        """The stack's torque authority at hover with ``tau_o_hat_n_m`` cancelled (bee_control.authority)."""
        from bee_control.authority import authority_verdict, stack_margins
        mp, tr, _, t_o = self._stack_model()
        m = stack_margins(mp, float(tr["mass_kg"]), float(tr["gravity_mps2"]), t_o,
                          tuple(float(v) for v in tau_o_hat_n_m))
        return authority_verdict(m, self.p.min_torque_margin_n_m, when)

    def _perch_authority(self, when: str) -> tuple[bool, str]:
        """Whether the drive can give the pitch torque the reference's approach needs with the trimmed estimates
        (the last trimming flight's roll / pitch tau_o_hat, yaw as the open-loop trimming left it;
        bee_control.authority.reference_perch_authority)."""
        from bee_control.authority import perch_verdict, reference_perch_authority
        if self.p.perch_min_need_share <= 0.0 or not self.trim:
            return True, ""
        mp, tr, nd, t_o = self._stack_model()
        yaw = float(nd["initial_tau_o_n_m"][2])
        for r in self.state.open_loop_results:          # the last usable open-loop flight's yaw (the closed loop
            if r.get("usable"):                          # does not record yaw in the trim records)
                yaw = float(r["tau_o_hat_new_n_m"][2])
        last = self.trim[-1]
        tau = (float(last.tau_o_x_n_m[-1]), float(last.tau_o_y_n_m[-1]), float(yaw))
        pa = reference_perch_authority(mp, float(tr["mass_kg"]), float(tr["inertia_kgm2"][1]), t_o, tau,
                                       self.reference)
        return perch_verdict(pa, self.p.perch_min_need_share, when)

    def _initial_tau_o_n_m(self) -> list:
        c = yaml.safe_load((config.config_dir() / "controller.yaml").read_text())["controller"]["ros__parameters"]
        return [float(v) for v in c["node"]["initial_tau_o_n_m"]]

    def _trim_phase(self, s: Session) -> None:
        p = self.p
        t0 = time.monotonic()
        if p.open_loop_trim_flights > 0 and self.state.open_loop_left == p.open_loop_trim_flights:
            self.say(self._authority(self.state.trim_tau_next_n_m or self._initial_tau_o_n_m(),
                                     "before trimming (nominal calibration, initial estimates)")[1])
        self._open_loop_trim(s)
        if p.open_loop_trim_flights > 0:
            ok, msg = self._authority(self.state.trim_tau_next_n_m or self._initial_tau_o_n_m(),
                                      "after open-loop trimming (measured offsets)")
            self.say(msg)
            if not ok:
                self.stop_reason = msg
                self._new_trim_phase()
                self._save_progress()
                return
        self.say(f"trimming: up to {p.trim_flights_max} closed-loop hover flights of {p.trim_flight_s:.1f} s")
        # flight numbers go on across trimming phases (a repair re-trims): record names stay unique
        outcomes = []
        for i in range(self.state.trim_flown, self.state.trim_phase_start + p.trim_flights_max):
            self.state.trim_flown = i + 1
            try:
                o = s.flight(f"trim/flight{i:02d}", "hover", setpoint=p.hover_setpoint_m,
                             start_m=p.hover_setpoint_m, duration_s=p.trim_flight_s,
                             seed=flight_seed(self.seed, "trim", i),
                             scatter_m=p.start_scatter_m, linger_s=0.0, **self._trim_next())
            except FlightSkipped:
                self.say(f"  trim flight {i}: skipped by the operator")
                self._save_progress()
                continue
            self.state.trim_tau_next_n_m = []
            self._add_trim(o.record_path, i)
            outcomes.append(o.outcome)
            t = self.trim[-1] if self.trim else None
            if t is None:
                continue
            moved = max(abs(t.tau_o_x_n_m[-1] - t.tau_o_x_n_m[0]), abs(t.tau_o_y_n_m[-1] - t.tau_o_y_n_m[0]))
            self.say(f"  trim flight {i}: {o.outcome}, RMS error {np.linalg.norm(t.rms_error_m) * 100:.2f} cm, "
                     f"tau_o_hat (roll, pitch) = ({t.tau_o_x_n_m[-1] * 1e6:+.3f}, {t.tau_o_y_n_m[-1] * 1e6:+.3f}) uNm, "
                     f"moved {moved * 1e6:.3f} uNm")
            self._save_progress()
            if trimming_settled(p, i + 1 - self.state.trim_phase_start, moved, o.outcome == "timeout"):
                break
        if outcomes and "timeout" not in outcomes:   # no flight held the hover to its end
            self.stop_reason = (f"trimming failed: none of {len(outcomes)} trimming flights held the hover "
                                f"({', '.join(sorted(set(outcomes)))}); the robot is not flyable with these "
                                f"estimates")
            self._new_trim_phase()                       # --resume trims again
            self.trim_wall_s = (0.0 if math.isnan(self.trim_wall_s) else self.trim_wall_s) + time.monotonic() - t0
            self._save_progress()
            return
        self.trim_wall_s = (0.0 if math.isnan(self.trim_wall_s) else self.trim_wall_s) + time.monotonic() - t0
        ok, msg = self._perch_authority("after trimming (trimmed estimates)")
        if msg:
            self.say(msg)
        if not ok:
            self.stop_reason = msg
            self._new_trim_phase()                       # --resume trims again (and checks again)
            self._save_progress()
            return
        self.state.trim_done = True
        self._save_progress()
        self._hover_gate()

    def _hover_gate(self):
        """The hover gate's |S_tau_hat| threshold for the attempts (bee_control.hover_gate): derived from the
        closed-loop trimming flights of the current phase that held the hover, read back from their records (so a
        resumed campaign derives the same one); said once per phase."""
        if self._gate is not None:
            return self._gate
        from bee_control.hover_gate import derive_gate
        series = []
        for path in self.state.trim_records:
            try:
                rec = flight_data.read_flight(path)
            except (ValueError, OSError):
                continue
            m = re.search(r"flight(\d+)$", rec.flight_id)
            if (m is not None and int(m.group(1)) < self.state.trim_phase_start) or rec.outcome != "timeout":
                continue                      # an earlier phase (before a repair), or it did not hold the hover
            series.append(flight_data.hover_s_tau(rec, self.s_tau_weights))
        self._gate = derive_gate(series, self.modes.s_tau_gate_radps, self.modes.hover_dwell_s, self.gate_rule)
        self.say(f"hover gate: {self._gate.basis}")
        return self._gate

    def _open_loop_trim(self, s: Session) -> None:
        """Sec. 5.2: short open-loop flights (no feedback, tau_c = tau_o_hat), each measuring the
        residual torque offset and correcting tau_o_hat for the next (bee_ilc.open_loop_trim)."""
        p = self.p
        if self.state.open_loop_left <= 0:
            return
        self.say(f"open-loop trimming: {self.state.open_loop_left} flights of {self.ol_params.max_fit_s:.2f} s "
                 f"fitted (sec. 5.2)")
        while self.state.open_loop_left > 0:
            k = self.state.open_loop_flown
            self.state.open_loop_flown += 1
            self.state.open_loop_left -= 1
            try:
                o = s.flight(f"trim/open_loop{k:02d}", "open_loop", setpoint=p.hover_setpoint_m,
                             start_m=p.hover_setpoint_m, duration_s=p.open_loop_flight_s,
                             seed=flight_seed(self.seed, "open_loop", k), scatter_m=0.0, linger_s=0.0,
                             **self._trim_next())
            except FlightSkipped:
                self.say(f"  open-loop flight {k}: skipped by the operator")
                self._save_progress()
                continue
            try:
                r = residual_torque_from_record(flight_data.read_flight(o.record_path), self.ol_params,
                                                *self.open_loop_thrust)
            except (OpenLoopTrimError, ValueError, OSError) as exc:
                self.say(f"  open-loop flight {k}: not usable ({exc}); estimate kept")
                self.state.open_loop_results.append({"index": k, "record_path": o.record_path, "usable": False,
                                               "reason": str(exc)})
                self._save_progress()
                continue
            self.state.open_loop_results.append({
                "index": k, "record_path": o.record_path, "usable": True, "reason": "",
                "samples": r.samples, "residual_n_m": list(r.residual_n_m),
                "tau_o_hat_flown_n_m": list(r.tau_o_hat_flown_n_m), "tau_o_hat_new_n_m": list(r.tau_o_hat_new_n_m),
                "thrust_offset_mps2": r.thrust_offset_mps2})
            self.state.trim_tau_next_n_m = list(r.tau_o_hat_new_n_m)
            self.say(f"  open-loop flight {k}: residual (roll, pitch, yaw) = ({r.residual_n_m[0] * 1e6:+.3f}, "
                     f"{r.residual_n_m[1] * 1e6:+.3f}, {r.yaw_residual_n_m * 1e6:+.3f}) uNm over {r.samples} samples -> "
                     f"tau_o_hat = ({r.tau_o_hat_new_n_m[0] * 1e6:+.3f}, {r.tau_o_hat_new_n_m[1] * 1e6:+.3f}, "
                     f"{r.tau_o_hat_new_n_m[2] * 1e6:+.3f}) uNm, T_o_hat {r.thrust_offset_mps2:+.2f} m/s^2")
            self._save_progress()

    @functools.cached_property
    def open_loop_thrust(self) -> tuple[float, float]:
        """(T_c of an open-loop flight, g): controller.yaml's modes.open_loop_thrust_factor * g."""
        c = yaml.safe_load((config.config_dir() / "controller.yaml").read_text())["controller"]["ros__parameters"]
        g = float(c["tracking"]["gravity_mps2"])
        return float(c["modes"]["open_loop_thrust_factor"]) * g, g

    def _trim_next(self) -> dict:
        """What the next flight starts from when open-loop trimming measured it (SetMode trim_tau_o_n_m,
        trim_t_o_mps2): tau_o_hat, and T_o_hat from the same (last usable) open-loop flight; empty: the controller
        keeps its own estimates."""
        if not self.state.trim_tau_next_n_m:
            return {}
        t_o = self._measured_t_o()
        return dict(trim_tau_o_n_m=self.state.trim_tau_next_n_m, trim_t_o_mps2=[t_o] if math.isfinite(t_o) else [])

    def _measured_t_o(self) -> float:
        """T_o from the last usable open-loop flight (nan: none)."""
        for r in reversed(self.state.open_loop_results):
            if r.get("usable") and math.isfinite(r.get("thrust_offset_mps2", math.nan)):
                return float(r["thrust_offset_mps2"])
        return math.nan

    @functools.cached_property
    def ol_params(self) -> OpenLoopTrimParams:
        """The fit's inertia is the controller's (config/controller.yaml tracking.inertia_kgm2); yaw is trimmed too."""
        doc = yaml.safe_load((config.config_dir() / "controller.yaml").read_text())
        inertia = doc["controller"]["ros__parameters"]["tracking"]["inertia_kgm2"]
        return OpenLoopTrimParams(inertia_kgm2=(float(inertia[0]), float(inertia[1])),
                                  inertia_yaw_kgm2=float(inertia[2]))

    def _attempt(self, s: Session) -> None:
        p = self.p
        self.state.attempt_in_iteration += 1
        a_no = self.state.attempt_in_iteration
        it = self.state.iteration
        flight_id = f"iter{it:02d}/attempt{a_no:02d}"
        seed = flight_seed(self.seed, "attempt", len(self.state.attempts))
        gate = self._hover_gate()
        s.wait_feedforward(it)     # also at 0: an ILC state ahead of progress.json is refused before flying
        try:
            o = s.flight(flight_id, "perch", setpoint=p.hover_setpoint_m, start_m=p.hover_setpoint_m,
                         duration_s=p.attempt_timeout_s, seed=seed, scatter_m=p.start_scatter_m,
                         linger_s=p.linger_s, reference_path=p.reference_path, ff_iteration=it,
                         hover_gate_s_tau_radps=gate.s_tau_gate_radps, **self._trim_next())
        except FlightSkipped:   # not flown: the same attempt is asked for again (or quit)
            self.state.attempt_in_iteration -= 1
            self.say(f"  {flight_id}: skipped by the operator")
            return
        self.say_loop(o)
        # A failed attempt feeds the ILC (a new iteration when accepted); a perched one keeps the
        # estimate so that the next attempts test it again (the paper's iteration 8: 5 attempts).
        answer = None if o.perched else s.compute_feedforward(o.record_path, flown_iteration=it,
                                                              hover_gate_s_tau_radps=gate.s_tau_gate_radps)
        self._note_attempt(o, it, a_no, answer)

    def _adopt_lost_answer(self, s: Session) -> None:
        """--resume of a campaign that died after the ILC server committed the update from its last attempt and
        before progress.json noted it: the server holds iteration N+1, progress.json N, and the record of the
        attempt N's next one is complete in the campaign. The server is asked again for that record, flown with
        N; it answers what it committed (ilc_state.committed_answer: nothing recomputed) and the campaign notes
        the attempt as it would have, then flies N+1. Anything else (the server further ahead, no such record, or
        the server never committed an answer for it) is refused before flying, naming both states."""
        it = self.state.iteration
        if not s.flights.starts_graph or s.held_feedforward() != it + 1:   # live: the records are not ours
            return
        a_no = self.state.attempt_in_iteration + 1
        flight_id = f"iter{it:02d}/attempt{a_no:02d}"
        path = s.out_dir / "flights" / flight_id
        if not path.is_dir():
            return
        answer = s.compute_feedforward(str(path), flown_iteration=it,
                                       hover_gate_s_tau_radps=self._hover_gate().s_tau_gate_radps)
        if not (answer.accepted and answer.iteration == it + 1):
            return        # not the answer to this record: wait_feedforward refuses with its line
        try:
            o = outcome_from_record(flight_id, str(path))
        except (ValueError, OSError) as exc:      # BagError is a ValueError
            self.say(f"  {flight_id}: the ILC server learnt from this record, which is unreadable now ({exc})")
            return
        self.say(f"  {flight_id}: the ILC server committed iteration {it + 1} from this attempt's record before "
                 f"the campaign stopped; adopted (not flown or computed again)")
        self.state.attempt_in_iteration = a_no
        self._note_attempt(o, it, a_no, answer)

    def _note_attempt(self, o, it: int, a_no: int, answer) -> None:
        """Note attempt ``a_no`` of iteration ``it`` (outcome ``o``, the ILC server's ``answer`` or None when it
        perched) in the campaign state and save progress.json."""
        p = self.p
        self.state.trim_tau_next_n_m = []
        traj, start_x, duration = None, math.nan, math.nan
        try:
            rec = flight_data.read_flight(o.record_path)
            traj = report.attempt_trajectory_from_record(rec, "truth", t_ref_max_s=float(self.reference.t_s[-1]) + 0.3)
            start = flight_data.start_conditions(rec, p.hover_setpoint_m[0], self.s_tau_weights)
            start_x = start.x_m
            tm = flight_data.perch_time_map(rec)
            if tm is not None:
                duration = flight_data.usable_end_s(rec) - tm[0]
        except (ValueError, OSError) as exc:
            self.say(f"  record {o.record_path} unreadable: {exc}")
        accepted, reason, delta, delta_rms, outliers = False, "", math.nan, (), None
        if answer is None:
            self.state.perches_this_iteration += 1
            reason = "perched: estimate kept"
        else:
            r = answer
            accepted, reason, delta = bool(r.accepted), r.reason, float(r.delta_norm)
            delta_rms = tuple(r.delta_rms)
            outliers = int(r.mocap_outliers_rejected) if r.mocap_outliers_rejected >= 0 else None
            if accepted:
                self.state.iteration = int(r.iteration)
                self.state.attempt_in_iteration = 0
                self.state.perches_this_iteration = 0
        if (not accepted and self.state.attempt_in_iteration >= p.attempts_per_iteration
                and self.state.perches_this_iteration < p.perches_required):
            self.stop_reason = (f"{self.state.attempt_in_iteration} attempts with iteration {it} gave "
                                f"{self.state.perches_this_iteration} perch(es) and no accepted update")
        res = report.AttemptResult(
            campaign=self.name, iteration=it, attempt=a_no, record_path=o.record_path, outcome=o.outcome,
            closest_x_m=o.closest_x_m, contact_tilt_deg=math.degrees(o.contact_tilt_rad),
            contact_speed_mps=o.contact_speed_mps, delta_norm=delta, ilc_accepted=accepted,
            ilc_reason=reason or o.aborted_reason, start_x_m=start_x, duration_s=duration,
            end_wall_clock_s=self.elapsed(), delta_rms=delta_rms, mocap_outliers_rejected=outliers, traj=traj,
            outcome_source=o.outcome_source, mocap_outcome=o.mocap_outcome, mocap_evidence=o.mocap_evidence,
            mocap_poses_lost=o.mocap_poses_lost)
        self.state.attempts.append(res)
        self.say(report.attempt_line(res, p.wall_x_m))
        self._save_progress()

    def _finish(self, success: bool, reason: str) -> int:
        self._write_report(success, reason)
        wall = self.elapsed()
        self.say(f"\n{'SUCCESS' if success else 'FAILED'}: {reason}")
        self.say(f"report: {self.out / 'report.md'}")
        self.say(f"wall-clock time: {wall:.1f} s")
        return 0 if success else 1

    def _write_report(self, success: bool, reason: str, figures: bool = True) -> None:
        summary = report.CampaignSummary(
            campaign=self.name, started_utc=self.started_utc, wall_clock_s=self.elapsed(), success=success,
            stop_reason=reason, perches_required=self.p.perches_required, max_iterations=self.p.max_iterations,
            seed=self.seed, robot=self.robot, trim_wall_clock_s=self.trim_wall_s,
            reference_path=self.reference_path, reference_sha256=self.reference_sha,
            resumed_from=self.resumed_from, config=to_mapping(self.p),
            clock="realtime" if self.realtime else "lockstep", realtime_loop=list(self.loop))
        report.write_campaign_report(self.out, summary, self.state.attempts, self.reference, self.trim,
                                     self.p.wall_x_m, self.p.hover_setpoint_m, figures=figures,
                                     open_loop=self.state.open_loop_results)

    def interrupted(self, why: str = "interrupted (Ctrl-C)") -> int:
        # progress.json is not written here: it holds the state after the last completed flight, and a
        # flight cut short must not count (its attempt would be lost from the iteration's budget)
        self._write_report(False, f"{why}; continue with --resume " + str(self.out))
        self.say(f"\ninterrupted: everything recorded so far is in {self.out}; continue with "
                 f"./bee perch --resume {self.out}")
        return 130

    def stopped(self, why: str) -> str:
        """The graph failed (a node died, a service or event did not come): the one line for the user. The
        report says why; progress.json keeps the state after the last completed flight, so --resume flies
        the flight that was cut short again (its partial record is set aside, Session.flight)."""
        try:
            self._write_report(False, f"{why}; continue with --resume {self.out}", figures=False)
        except Exception as exc:     # noqa: BLE001 - e.g. the output folder is full: the stop is what to say
            why += f" (no report: {type(exc).__name__}: {exc})"
        return (f"{why}; the campaign stopped after its last completed flight: continue with "
                f"./bee perch --resume {self.out}")


# ---------------------------------------------------------------------------------- hover / track / trim
class FlightsExperiment(Experiment):
    def _series(self, rec, controller: str, index: int, t_origin: float) -> report.FlightSeries:
        sel = np.isfinite(rec.state_ref_pos).all(axis=1) & (rec.state_mode != 0)
        ts, ref = rec.state_t_s[sel], rec.state_ref_pos[sel]
        if ts.size < 2:
            raise ValueError(f"{rec.path}: no controller reference in the record")
        t = rec.mocap_t_s[(rec.mocap_t_s >= ts[0]) & (rec.mocap_t_s <= ts[-1])]
        pos = np.stack([np.interp(t, rec.mocap_t_s, rec.mocap_pos[:, i]) for i in range(3)], axis=1)
        refi = np.stack([np.interp(t, ts, ref[:, i]) for i in range(3)], axis=1)
        return report.FlightSeries(controller, index, t - t_origin, pos, refi, rec.path)

    def run(self) -> int:
        p = self.p
        controllers = parse_controllers(self.args.controller or p.controllers)
        flights, trims, unusable = [], [], []
        ok, messages = True, []
        with self.session() as s:
            self.loop = s.flight_loops
            if self.kind == "track":
                # sec. 5.3: the robot is trimmed before the comparison (closed-loop trimming flights)
                for i in range(p.trim_flights_min):
                    o = s.flight(f"track/trim/flight{i:02d}", "hover", setpoint=p.hover_setpoint_m,
                                 start_m=p.hover_setpoint_m, duration_s=p.trim_flight_s,
                                 seed=flight_seed(self.seed, "trim", i),
                                 scatter_m=p.start_scatter_m, linger_s=0.0)
                    self.say(f"track/trim/flight{i:02d}: {o.outcome} (trimming before the comparison)")
            for ctype in controllers:
                n = p.hover_flights if self.kind == "hover" else (p.track_flights if self.kind == "track"
                                                                   else p.trim_flights_max)
                for i in range(n):
                    fid = f"{self.kind}/{ctype}/flight{i:02d}"
                    seed = flight_seed(self.seed, "trim" if self.kind == "trim" else "flight", i)
                    if self.kind == "track":
                        o = s.flight(fid, "trajectory", setpoint=p.hover_setpoint_m, start_m=p.hover_setpoint_m,
                                     duration_s=p.track_hover_s + 1.5 + 0.5, seed=seed,
                                     scatter_m=0.0, linger_s=0.0, reference_path="figure9",
                                     controller_type=ctype, start_delay_s=p.track_hover_s)
                    else:
                        dur = self.args.duration or (p.hover_flight_s if self.kind == "hover" else p.trim_flight_s)
                        o = s.flight(fid, "hover", setpoint=p.hover_setpoint_m, start_m=p.hover_setpoint_m,
                                     duration_s=dur, seed=seed, scatter_m=p.start_scatter_m, linger_s=0.0,
                                     controller_type=ctype)
                    self.say_loop(o)
                    if o.outcome != "timeout":
                        ok = False
                        messages.append(f"{fid}: {o.outcome} {o.aborted_reason}".strip())
                    t_from = p.rms_from_s if self.kind in ("hover", "trim") else 0.0
                    try:
                        rec = flight_data.read_flight(o.record_path)
                        if self.kind == "trim":
                            trims.append(report.trim_flight_from_record(rec, i, p.rms_from_s))
                            t = trims[-1]
                            self.say(f"{fid}: {o.outcome}; RMS {np.round(t.rms_error_m * 1000, 2)} mm; tau_o_hat "
                                     f"({t.tau_o_x_n_m[-1] * 1e6:+.3f}, {t.tau_o_y_n_m[-1] * 1e6:+.3f}) uNm")
                            continue
                        t_origin = rec.state_t_s[0] if self.kind == "hover" else \
                            (rec.state_t_s[np.flatnonzero(np.isfinite(rec.state_traj_time_s))[0]]
                             if np.isfinite(rec.state_traj_time_s).any() else rec.state_t_s[0])
                        fs = self._series(rec, ctype, i, t_origin)
                        rms = report.rms_per_axis(fs.t_s, fs.position_m, fs.reference_m, t_from)
                    except ValueError as exc:     # crashed / aborted before the error window: no RMS
                        why = ("no controller reference recorded" if "reference" in str(exc)
                               else "ended before the error window")
                        unusable.append({"flight": fid, "outcome": o.outcome, "reason": o.aborted_reason or why,
                                         "flown_s": o.sim_s, "record_path": o.record_path})
                        self.say(f"{fid}: {o.outcome}{' (' + o.aborted_reason + ')' if o.aborted_reason else ''} "
                                 f"after {o.sim_s:.2f} s; no RMS error (the window starts at {t_from:g} s)")
                        continue
                    flights.append(fs)
                    self.say(f"{fid}: {o.outcome}; RMS error X/Y/Z = {rms[0] * 1000:.2f} / "
                             f"{rms[1] * 1000:.2f} / {rms[2] * 1000:.2f} mm (wall {o.wall_s:.1f} s)")
        summary = report.ExperimentSummary(
            experiment=self.kind, name=self.name, started_utc=self.started_utc, wall_clock_s=self.elapsed(),
            success=ok, message="; ".join(messages) or "all flights completed", seed=self.seed, robot=self.robot,
            t_from_s=p.rms_from_s if self.kind in ("hover", "trim") else 0.0, config=to_mapping(p),
            unusable_flights=unusable, clock="realtime" if self.realtime else "lockstep",
            realtime_loop=list(self.loop))
        writer = {"hover": report.write_hover_report, "track": report.write_track_report}.get(self.kind)
        try:
            if writer:
                writer(self.out, summary, flights)
            else:
                report.write_trim_report(self.out, summary, trims)
        except ValueError as exc:      # nothing to report (every flight ended early)
            self.say(f"no report: {exc}")
            return 1
        self.say(f"report: {self.out / 'report.md'}; wall-clock time {self.elapsed():.1f} s")
        return 0 if ok else 1


# ---------------------------------------------------------------------------------- CLI
class _Parser(argparse.ArgumentParser):
    """argparse with one-line refusals (``./bee hover: argument --seed: invalid int value: 'x'``)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (--help for the options)\n")


def _parser(kind: str) -> argparse.ArgumentParser:
    ap = _Parser(prog=f"./bee {kind}", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1, help="seed of every random choice (default 1)")
    ap.add_argument("--out", help="output directory (default runs/<kind>-<time>)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="campaign.<key>=v (config/campaign.yaml) or <node>.<param>=v (repeatable)")
    ap.add_argument("--robot", default="config/robot.yaml", help="simulated robot parameter file "
                    "(config/robots/: default.yaml, paper.yaml)")
    ap.add_argument("--robot-seed", type=int, dest="robot_seed", default=None,
                    help="fly robot N of the family (config/robots/family.yaml spreads around --robot); "
                    "the generated preset is written to the output directory")
    ap.add_argument("--resume", help="perch: continue the campaign in this directory")
    ap.add_argument("--max-iterations", type=int, dest="max_iterations", help="perch: iterations at most")
    ap.add_argument("--duration", type=float, help="hover/trim: flight duration [s]")
    ap.add_argument("--controller", help="hover/track: single_loop (or single), cascaded, both, "
                    "or a comma-separated list")
    ap.add_argument("--realtime", action="store_true",
                    help=f"fly the wall-clock graph ({REALTIME_GRAPH}: same config and seeds as lockstep) and "
                         "report its loop figures (played rate, underruns, latency, deadline misses)")
    if kind == "perch":
        ap.add_argument("--live", action="store_true", help="fly against the graph already running on this "
                        "ROS domain (config/graphs/hardware.yaml, or a rehearsal graph), using no simulator "
                        "service or event: the operator readies the robot before each flight, outcomes come "
                        "from mocap (confirmed or corrected by the operator)")
        ap.add_argument("--yes", action="store_true", help="--live: fly every flight and accept every outcome "
                        "without asking (tests, rehearsals)")
        ap.add_argument("--operator-hook", dest="operator_hook", metavar="CMD",
                        help="--live: command run after 'fly' before each flight (flight in BEE_* environment "
                        "variables); rehearsal: 'python3 -m bee_sim.rehearsal_operator'")
    return ap


SEED_MAX = 2 ** 31 - 1      # --seed; each flight's seed is derived from it (bee_experiments.seeds)
OPTION_KINDS = {"resume": ("perch",), "max_iterations": ("perch",), "duration": ("hover", "trim"),
                "controller": ("hover", "track")}


def _range(cls, name: str) -> tuple[float, float]:
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.metadata["lo"], f.metadata["hi"]


def _robot_groups(robot_file: str, sim_sets: dict) -> dict:
    """The simulator's robot / wall / floor groups of ``robot_file`` with --set plant_simulator.* applied,
    each checked against its schema; ValueError naming the file or the parameter."""
    from bee_sim.contact import FloorParams, WallParams
    from bee_sim.plant import RobotParams
    try:
        doc = yaml.safe_load(config.resolve(robot_file).read_text())
        values = doc["plant_simulator"]["ros__parameters"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise ValueError(f"--robot {robot_file}: not a robot parameter file "
                         f"(plant_simulator.ros__parameters; {type(exc).__name__})") from None
    out = {}
    for group, cls in (("robot", RobotParams), ("wall", WallParams), ("floor", FloorParams)):
        g = dict(values.get(group, {}) or {})
        g.update({k[len(group) + 1:]: v for k, v in sim_sets.items() if k.startswith(group + ".")})
        try:
            out[group] = from_mapping(cls, g, prefix=f"{group}.")
        except (ValueError, TypeError) as exc:
            raise ValueError(f"--robot {robot_file} with --set plant_simulator.*: {exc}") from None
    return out


def check_options(kind: str, args, p: CampaignParams, sets: dict, graph_nodes: set[str]) -> None:
    """Refuse arguments that cannot work before anything starts: ValueError, one line naming the option and
    what is allowed. ``p`` are the campaign settings after --set campaign.*, ``sets`` the node overrides."""
    for opt, kinds in OPTION_KINDS.items():
        if getattr(args, opt) is not None and kind not in kinds:
            raise ValueError(f"--{opt.replace('_', '-')} applies to ./bee {' / '.join(kinds)} only")
    if not 0 <= args.seed <= SEED_MAX:
        raise ValueError(f"--seed {args.seed}: must be in [0, {SEED_MAX}]")
    unknown = sorted(set(sets) - graph_nodes)
    if unknown:
        raise ValueError(f"--set {unknown[0]}.*: no node '{unknown[0]}' in the flight graph "
                         f"(nodes: {', '.join(sorted(graph_nodes))}; campaign.* for the experiment)")
    if args.out is not None and Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out {args.out}: exists and is not a directory")
    if args.resume is not None:
        if args.out is not None:
            raise ValueError("--resume continues in its own directory: give --resume or --out, not both")
        try:      # refused here, before any node starts: missing, unreadable, another format
            CampaignProgress.load(Path(args.resume) / "progress.json")
        except ProgressError as exc:
            raise ValueError(f"--resume {args.resume}: {exc}") from None
    # records, ILC state, progress and report go there: a read-only or full folder is refused now, not
    # after the first flight (the recorder then also refuses to open a record there)
    out_opt, out_dir = (("--resume", args.resume) if args.resume is not None else ("--out", args.out)
                        if args.out is not None else ("output folder", Path.cwd() / "runs"))
    try:
        check_writable(out_dir)
    except OSError as exc:
        raise ValueError(f"{out_opt} {out_dir}: {exc.strerror}") from None
    if args.max_iterations is not None:
        lo, hi = _range(CampaignParams, "max_iterations")
        if not lo <= args.max_iterations <= hi:
            raise ValueError(f"--max-iterations {args.max_iterations}: must be in [{lo:g}, {hi:g}]")
    if kind in ("hover", "trim"):
        name = "hover_flight_s" if kind == "hover" else "trim_flight_s"
        lo, hi = _range(CampaignParams, name)
        if args.duration is not None:
            d = args.duration
            if not (math.isfinite(d) and d > p.rms_from_s and lo <= d <= hi):
                raise ValueError(f"--duration {d:g}: must exceed campaign.rms_from_s = {p.rms_from_s:g} s (the RMS "
                                 f"window starts there) and lie in [{lo:g}, {hi:g}] s")
        elif getattr(p, name) <= p.rms_from_s:
            raise ValueError(f"campaign.{name} = {getattr(p, name):g} s: must exceed campaign.rms_from_s = "
                             f"{p.rms_from_s:g} s (the RMS window starts there)")
    if kind in ("hover", "track"):
        parse_controllers(args.controller or p.controllers)
    if p.trim_flights_min > p.trim_flights_max:
        raise ValueError(f"campaign.trim_flights_min = {p.trim_flights_min}: must not exceed "
                         f"campaign.trim_flights_max = {p.trim_flights_max}")
    if kind == "perch":
        if "modes.s_tau_weights" in sets.get("controller", {}):
            raise ValueError("--set controller.modes.s_tau_weights: the ILC server's discard rule (sec. 4.4) "
                             "weighs S_tau_hat as the hover gate does, read from config/controller.yaml; "
                             "change it there so that both agree")
        if p.perches_required > p.attempts_per_iteration:
            raise ValueError(f"campaign.perches_required = {p.perches_required}: must not exceed "
                             f"campaign.attempts_per_iteration = {p.attempts_per_iteration} (success impossible)")
        if p.linger_s >= p.attempt_timeout_s:
            raise ValueError(f"campaign.linger_s = {p.linger_s:g} s: must be shorter than "
                             f"campaign.attempt_timeout_s = {p.attempt_timeout_s:g} s")
        if not config.resolve(p.reference_path).is_file():
            raise ValueError(f"campaign.reference_path {p.reference_path}: no such file")
        try:
            load_reference(config.resolve(p.reference_path))
        except Exception as exc:   # noqa: BLE001 - any unreadable file is refused, naming the setting
            raise ValueError(f"campaign.reference_path {p.reference_path}: not a perching reference "
                             f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
        if p.hover_setpoint_m[0] >= p.wall_x_m:
            raise ValueError(f"campaign.hover_setpoint_m X = {p.hover_setpoint_m[0]:g} m: must be in front of "
                             f"the wall, campaign.wall_x_m = {p.wall_x_m:g} m")
    if not config.resolve(args.robot).is_file():
        raise ValueError(f"--robot {args.robot}: no such file")
    groups = _robot_groups(args.robot, dict(sets.get("plant_simulator", {})))
    if kind == "perch" and not math.isclose(groups["wall"].x_m, p.wall_x_m, abs_tol=1e-6):
        raise ValueError(f"campaign.wall_x_m = {p.wall_x_m:g} m: the robot file {args.robot} puts the wall at "
                         f"wall.x_m = {groups['wall'].x_m:g} m (they must match)")
    problems = _config_disagreements(kind, p, sets)
    if problems:
        raise ValueError(problems[0] + (f" (and {len(problems) - 1} more such pair(s))" if len(problems) > 1 else ""))


def _config_disagreements(kind: str, p: CampaignParams, sets: dict) -> list[str]:
    """Values that must agree between the flight graph's files and the campaign (bee_common.config_checks),
    one line each naming both parameters; the campaign's part only for ./bee perch (the ILC's user)."""
    from bee_common.config_checks import disagreements
    from bee_common.graph_runner import graph_parameters, load_graph
    root = _config_root()
    _, specs = load_graph(root / SessionParams().graph)
    params = graph_parameters(specs, root, {k: v for k, v in sets.items() if k != "campaign"})
    if kind == "perch":
        # the --set campaign.* items were taken out of ``sets`` into ``p``: a value unlike the file's came from them
        filed = _load_campaign_params({})
        src = lambda key: "config/campaign.yaml" if getattr(filed, key) == getattr(p, key) else "--set"  # noqa: E731
        params["campaign"] = {
            "campaign.hover_setpoint_m": (tuple(p.hover_setpoint_m), src("hover_setpoint_m")),
            "campaign.reference_path": (str(config.resolve(p.reference_path).absolute()), src("reference_path"))}
    return disagreements(params, root=root)


def _graph_nodes() -> set[str]:
    from bee_common.graph_runner import load_graph
    _, specs = load_graph(_config_root() / SessionParams().graph)
    return {s.name for s in specs}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("perch", "hover", "track", "trim"):
        print("usage: ./bee perch|hover|track|trim [options]; --help for each", file=sys.stderr)
        return 2
    kind, rest = argv[0], argv[1:]
    args = _parser(kind).parse_args(rest)
    try:
        sets = parse_sets(args.set)
        params = _load_campaign_params(sets)
        live_p = _load_live_params(kind, args, sets)
        gate_rule = _load_gate_rule(kind, sets)
        if args.robot_seed is not None and not args.resume:      # a robot of the family: its preset in the run
            from bee_sim.robot_family import write_family_preset
            if not config.resolve(args.robot).is_file():
                raise ValueError(f"--robot {args.robot}: no such file")
            if not args.out:
                args.out = str(Path.cwd() / "runs" / f"{kind}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}")
            target = Path(args.out) / f"robot-seed{args.robot_seed}.yaml"
            write_family_preset(args.robot_seed, target, config.resolve(args.robot),
                                config.config_dir() / "robots" / "family.yaml")
            args.robot = str(target)
        check_options(kind, args, params, sets, _graph_nodes())      # refused before the graph starts
    except (GraphError, ValueError, OSError, KeyError) as exc:
        print(f"./bee {kind}: {exc}", file=sys.stderr)
        return 2
    exp = (PerchCampaign(args, params, sets, live_p, gate_rule) if kind == "perch"
           else FlightsExperiment(kind, args, params, sets))
    # SIGTERM stops like Ctrl-C; the caller's handler is back on return (main may run inside another program)
    previous_sigterm = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        return _run(exp, kind)
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)


def _run(exp, kind: str) -> int:
    try:
        return exp.run()
    except OperatorQuit:
        return exp.interrupted("quit by the operator") if isinstance(exp, PerchCampaign) else 130
    except KeyboardInterrupt:
        return exp.interrupted() if isinstance(exp, PerchCampaign) else 130
    except (GraphError, FlightGraphError) as exc:
        print(f"\n./bee {kind}: {exp.stopped(str(exc)) if isinstance(exp, PerchCampaign) else exc}",
              file=sys.stderr)
        return 1
    except Exception as exc:      # no traceback reaches a user: one line, the traceback in the output folder
        # (a perching campaign's progress.json holds the state after its last completed flight)
        return report_internal_error(exp.out, f"./bee {kind}", exc)


def report_internal_error(out_dir, prog: str, exc: BaseException) -> int:
    """Write the traceback to ``out_dir/error.log`` (or the system temp dir), print one line; exit status 3."""
    import tempfile
    import traceback
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    where = None
    for d in ([Path(out_dir)] if out_dir else []) + [Path(tempfile.gettempdir())]:
        try:
            d.mkdir(parents=True, exist_ok=True)
            where = d / ("error.log" if d != Path(tempfile.gettempdir()) else f"bee-error-{os.getpid()}.log")
            with open(where, "a") as f:
                f.write(f"{_now_utc()} {prog}\n{text}\n")
            break
        except OSError:
            where = None
    first = str(exc).splitlines()[0] if str(exc) else ""
    print(f"{prog}: internal error: {type(exc).__name__}: {first}"
          + (f" (traceback in {where})" if where else ""), file=sys.stderr)
    return INTERNAL_ERROR_EXIT


INTERNAL_ERROR_EXIT = 3
