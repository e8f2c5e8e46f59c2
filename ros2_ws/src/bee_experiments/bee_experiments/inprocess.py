"""In-process perching flights (paper sec. 4.3-4.5, 5.2, 5.6): the plant, the mocap emulator and the controller
loop of the graph, no DDS, deterministic for a seed. One implementation for ``./bee study``
(bee_experiments.study) and the bench scripts (bench/perch_study.py, bench/ilc_study.py).

Each attempt (``fly``): the robot starts flapping at the hover setpoint, holds it until the hover gate of
sec. 4.4/5.6 holds, flies the perching reference (eq. 63 shift) with the current ILC estimate U_d_hat as
feedforward and goes idle at its end. The ILC inputs are built exactly as the graph's ILC server builds them:
a ``bee_ilc.flight_data.FlightRecord`` made from the flight's delivered mocap samples and controller states
(``record_from_trace``). ``trim_phase`` is the trimming of ``./bee perch`` (open-loop flights, the authority
check, closed-loop trimming flights, config/campaign.yaml).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import yaml

from bee_control.adaptive_tracking import AdaptiveEstimates, AdaptiveTrackingController, TrackingParams
from bee_control.estimator import EstimatorParams, StateEstimator
from bee_control.flight_manager import FlightManager, FlightManagerParams
from bee_control.hover_gate import DerivedGate, HoverGateRuleParams, derive_gate, weighted_norm
from bee_control.mapper import DriveMapper, MapperParams
from bee_control.reference import FeedforwardTable, SampledTrajectory
from bee_common.schema import from_mapping
from bee_control.window_loop import ModeRequest, WindowLoop
from bee_common.config import config_dir
from bee_common.rotations import pitch_theta
from bee_experiments.experiments import CampaignParams
from bee_experiments.seeds import flight_seed
from bee_ilc.flight_data import Event, FlightRecord
from bee_ilc.ilc import IlcParams, IlcProblem
from bee_ilc.trajectory import load_reference
from bee_sim.closed_loop import Trace, run_flight, spin_up_hover
from bee_sim.mocap_emulator import MocapEmulator
from bee_sim.plant import Plant
from bee_sim.robot_file import RobotPreset, load_preset

CFG = config_dir()
REF_PATH = CFG / "perch_reference.npz"
MODE_CODES = {"idle": 0, "hover": 1, "trajectory": 2, "abort": 5}   # bee_msgs ControllerState
WINDOW_STEPS = 20
DT_S = 1e-4


def _group(name: str, node: str, group: str | None = None) -> dict:
    p = yaml.safe_load(open(CFG / name))[node]["ros__parameters"]
    return dict(p[group]) if group else p


class Setup:
    """Everything built from the config YAMLs (as the graph does)."""

    def __init__(self, ilc_overrides: dict | None = None, preset: RobotPreset | None = None) -> None:
        preset = preset or load_preset(CFG / "robot.yaml")
        self.preset = preset
        self.robot, self.wall, self.floor = preset.robot, preset.wall, preset.floor
        self.mocap = preset.mocap(_group("mocap.yaml", "mocap_emulator", "mocap"))
        c = _group("controller.yaml", "controller")
        self.est_p = from_mapping(EstimatorParams, c["estimator"])
        self.track_p = from_mapping(TrackingParams, c["tracking"])
        self.modes_p = from_mapping(FlightManagerParams, c["modes"])
        nd = c["node"]
        self.trim0 = AdaptiveEstimates(nd["initial_t_o_mps2"], *nd["initial_eps"], tuple(nd["initial_tau_o_n_m"]))
        self.origin = tuple(nd["perch_origin_m"])
        self.setpoint = (0.0, 0.0, self.origin[2])
        self.mapper_p = from_mapping(MapperParams, _group("mapper.yaml", "drive_mapper", "mapper"))
        self.trim_yaw = True                    # open-loop trimming corrects tau_o_hat yaw too (bee_ilc.open_loop_trim)
        self.trim_thrust = True                 # ... and hands its T_o_hat to the first closed-loop flight
        self.campaign_p = from_mapping(CampaignParams, _group("campaign.yaml", "campaign", "campaign"),
                                       prefix="campaign.")
        self.gate_rule = from_mapping(HoverGateRuleParams, _group("campaign.yaml", "campaign", "hover_gate"),
                                      prefix="hover_gate.")
        self.ilc_p = from_mapping(IlcParams, {**_group("ilc.yaml", "ilc_server", "ilc"), **(ilc_overrides or {})})
        self.reference = load_reference(str(REF_PATH))
        self.perch_ref = SampledTrajectory.from_npz(REF_PATH, origin_m=self.origin)
        self.problem = IlcProblem.from_reference(self.reference, self.ilc_p)

    def ref_xz(self, t_ref: float) -> tuple[float, float]:
        r = self.reference
        return float(np.interp(t_ref, r.t_s, r.state2d[:, 0])), float(np.interp(t_ref, r.t_s, r.state2d[:, 2]))


class _TrimKeeper:
    """Wraps a WindowLoop; keeps the controller estimates at the perch start (the hover trim)."""

    def __init__(self, loop: WindowLoop) -> None:
        self.loop, self.trim = loop, None

    def run(self, *a, **k):
        r = self.loop.run(*a, **k)
        if any(kind == "perch_start" for kind, _, _ in r.events):
            self.trim = self.loop.manager.controller.estimates
        return r


def _flight_parts(s: Setup, rng_seed: int, trim: AdaptiveEstimates):
    """Plant hovering at the setpoint (spun up), seeded mocap emulator, controller loop from ``trim``."""
    plant = Plant(s.robot, s.wall, s.floor, DT_S, np.random.default_rng(rng_seed))
    plant.reset(s.setpoint)
    spin_up_hover(plant, 0.0, DT_S)
    emu = MocapEmulator(s.mocap, np.random.default_rng(rng_seed + 1))
    emu.reseed(rng_seed + 1)
    factory = lambda: FlightManager(s.modes_p, lambda i: AdaptiveTrackingController(s.track_p, i),  # noqa: E731
                                    StateEstimator(s.est_p), trim)
    loop = WindowLoop(factory, s.track_p.mass_kg, s.track_p.gravity_mps2)
    return plant, emu, loop


def open_loop_trim(s: Setup, seed: int, flights: int, trim: AdaptiveEstimates,
                   flight_s: float = 0.4, use_thrust: bool = True, first: int = 0,
                   quiet: bool = False) -> tuple[AdaptiveEstimates, list]:
    """Sec. 5.2: short open-loop flights, each correcting tau_o_hat by the residual it measures
    (bee_ilc.open_loop_trim, as ./bee perch's open-loop phase) and, with ``use_thrust``, T_o_hat by the thrust
    offset it measures (./bee perch hands both to the first closed-loop flight); flights ``first`` ..
    (noise as the campaign's open-loop flight n); (estimates, per-flight results)."""
    from bee_ilc.open_loop_trim import OpenLoopTrimError, OpenLoopTrimParams, residual_torque
    olp = OpenLoopTrimParams(inertia_kgm2=tuple(s.track_p.inertia_kgm2[:2]),
                             inertia_yaw_kgm2=s.track_p.inertia_kgm2[2] if s.trim_yaw else 0.0)
    results = []
    for k in range(first, first + flights):
        plant, emu, loop = _flight_parts(s, flight_seed(seed, "open_loop", k), trim)
        loop.request(ModeRequest("open_loop", s.setpoint))
        tr = run_flight(plant, emu, loop, DriveMapper(s.mapper_p), duration_s=flight_s,
                        window_steps=WINDOW_STEPS, wall_x_m=s.wall.x_m,
                        stop=lambda st: st in ("crashed", "on_floor"))
        rec = record_from_trace(tr, f"s{seed}-ol{k}")
        modes = np.where(np.asarray(tr.mode) == "open_loop", 6, rec.state_mode)
        tau = np.asarray(tr.tau_o_n_m)
        try:
            r = residual_torque(rec.mocap_t_s, rec.mocap_quat, rec.state_t_s, modes, tau, olp, rec.mocap_pos,
                                s.modes_p.open_loop_thrust_factor * s.track_p.gravity_mps2, s.track_p.gravity_mps2)
        except (OpenLoopTrimError, ValueError) as exc:
            results.append(None)
            if not quiet:
                print(f"  open-loop flight {k}: not usable ({exc})", flush=True)
            continue
        results.append(r)
        trim = dataclasses.replace(trim, tau_o_n_m=tuple(r.tau_o_hat_new_n_m),
                                   t_o_mps2=r.thrust_offset_mps2 if use_thrust and math.isfinite(r.thrust_offset_mps2)
                                   else trim.t_o_mps2)
    return trim, results


def hover_flight(s: Setup, trim: AdaptiveEstimates, duration_s: float, rng_seed: int,
                 rms_from_s: float = 0.0) -> tuple[AdaptiveEstimates, dict]:
    """One closed-loop hover from ``trim`` (a trimming flight, sec. 5.2, or figure 8's hover): (final
    estimates, {rms_m (3,), outcome 'hovered' | 'crashed', tau_o_n_m, sim_s})."""
    plant, emu, loop = _flight_parts(s, rng_seed, trim)
    loop.request(ModeRequest("hover", s.setpoint))
    tr = run_flight(plant, emu, loop, DriveMapper(s.mapper_p), duration_s=duration_s,
                    window_steps=WINDOW_STEPS, wall_x_m=s.wall.x_m, stop=lambda st: st in ("crashed", "on_floor"))
    a = tr.arrays()
    t = a["t_s"]
    sel = t >= t[0] + rms_from_s
    err = a["position_m"][sel] - np.asarray(s.setpoint)
    rms = np.sqrt(np.mean(err ** 2, axis=0)) if sel.any() else np.full(3, math.nan)
    aborted = any(kind == "aborted" for kind, _, _ in tr.events)
    outcome = "crashed" if tr.status in ("crashed", "on_floor") or aborted else "hovered"
    est = loop.manager.trim_estimates
    hovering = np.asarray(tr.mode) == "hover"
    s_norm = weighted_norm(a["s_tau"][hovering], s.modes_p.s_tau_weights)
    return est, dict(rms_m=rms, outcome=outcome, tau_o_n_m=tuple(est.tau_o_n_m), sim_s=float(t[-1] - t[0]),
                     gate_series=(t[hovering], s_norm))


def authority(s: Setup, trim: AdaptiveEstimates, when: str) -> tuple[bool, str, float]:
    """The stack's torque authority at hover with ``trim``'s tau_o_hat cancelled at m (g + T_o_hat), as
    ./bee perch checks it (bee_control.authority): (fly?, the message, smallest roll/pitch margin [N m])."""
    from bee_control.authority import authority_verdict, stack_margins
    m = stack_margins(s.mapper_p, s.track_p.mass_kg, s.track_p.gravity_mps2, trim.t_o_mps2, trim.tau_o_n_m)
    ok, msg = authority_verdict(m, s.campaign_p.min_torque_margin_n_m, when)
    return ok, msg, (m.smallest()[0] if m.feasible else 0.0)


def perch_authority(s: Setup, trim: AdaptiveEstimates, t_o_mps2: float, when: str) -> tuple[bool, str, float]:
    """./bee perch's check after trimming (bee_control.authority.reference_perch_authority): can the drive give the
    pitch torque the reference's approach needs with ``trim``'s tau_o_hat and ``t_o_mps2``? (perch?, message,
    share of the need that fits at the worst sample)."""
    from bee_control.authority import perch_verdict, reference_perch_authority
    pa = reference_perch_authority(s.mapper_p, s.track_p.mass_kg, s.track_p.inertia_kgm2[1], t_o_mps2,
                                   trim.tau_o_n_m, s.reference)
    ok, msg = perch_verdict(pa, s.campaign_p.perch_min_need_share, when)
    return ok or s.campaign_p.perch_min_need_share <= 0.0, msg, pa.share


@dataclasses.dataclass
class TrimPhase:
    """What one trimming phase of ./bee perch gave (sec. 5.2): the estimates the attempts start from, or why
    the campaign stops (refused by the authority check, or no closed-loop flight held the hover)."""
    trim: AdaptiveEstimates
    stop: str = ""                                  # "" = trimmed
    margin_n_m: float = math.nan                     # the stack's margin after open-loop trimming
    perch_share: float = math.nan                    # share of the reference's pitch torque need the drive gives
    perch_authority: str = ""
    authority: str = ""
    open_loop: list = dataclasses.field(default_factory=list)     # bee_ilc.open_loop_trim results (None: unusable)
    flights: list = dataclasses.field(default_factory=list)       # closed loop: outcome, rms_cm, tau_uNm, moved_n_m
    open_loop_flown: int = 0                        # flight numbers go on across phases (seeds stay distinct)
    trim_flown: int = 0
    gate_series: list = dataclasses.field(default_factory=list)  # (t_s, weighted |S_tau|) of each flight that held


def hover_gate(s: Setup, ph: TrimPhase | None) -> DerivedGate:
    """The hover gate's |S_tau| threshold for the attempts after trimming phase ``ph`` (bee_control.hover_gate, the
    campaign's rule: config/campaign.yaml group hover_gate)."""
    return derive_gate(ph.gate_series if ph is not None else [], s.modes_p.s_tau_gate_radps, s.modes_p.hover_dwell_s,
                       s.gate_rule)


def trim_phase(s: Setup, seed: int, trim: AdaptiveEstimates | None = None, prior: TrimPhase | None = None,
               quiet: bool = False) -> TrimPhase:
    """The trimming of ./bee perch (bee_experiments.experiments.PerchCampaign._trim_phase) in-process, with the
    campaign's settings (config/campaign.yaml): ``open_loop_trim_flights`` open-loop flights (tau_o_hat and
    T_o_hat from each, bee_ilc.open_loop_trim), the authority check (refused below ``min_torque_margin_n_m``),
    then closed-loop hovers of ``trim_flight_s`` until the campaign's settled rule
    (bee_experiments.experiments.trimming_settled) or ``trim_flights_max``; the estimates of each flight (a
    crashed one too) go to the next. Fails when no closed-loop flight held the hover. ``prior``: the phase
    before (a repair re-trims; flight numbers go on)."""
    from bee_experiments.experiments import trimming_settled
    p = s.campaign_p
    trim = s.trim0 if trim is None else trim
    ph = TrimPhase(trim, open_loop_flown=prior.open_loop_flown if prior else 0,
                   trim_flown=prior.trim_flown if prior else 0)
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    if p.open_loop_trim_flights > 0:
        trim, ph.open_loop = open_loop_trim(s, seed, p.open_loop_trim_flights, trim, p.open_loop_flight_s,
                                            use_thrust=s.trim_thrust, first=ph.open_loop_flown, quiet=quiet)
        ph.open_loop_flown += p.open_loop_trim_flights
        ok, ph.authority, ph.margin_n_m = authority(s, trim, "after open-loop trimming (measured offsets)")
        say(f"  open loop: tau_o_hat ({trim.tau_o_n_m[0] * 1e6:+.3f}, {trim.tau_o_n_m[1] * 1e6:+.3f}) uNm, "
            f"T_o_hat {trim.t_o_mps2:+.2f} m/s^2; {ph.authority}")
        ph.trim = trim
        if not ok:
            ph.stop = ph.authority
            return ph
    held = False
    for i in range(p.trim_flights_max):
        before = np.asarray(trim.tau_o_n_m[:2])
        trim, r = hover_flight(s, trim, p.trim_flight_s, flight_seed(seed, "trim", ph.trim_flown))
        ph.trim_flown += 1
        moved = float(np.max(np.abs(np.asarray(trim.tau_o_n_m[:2]) - before)))
        ph.flights.append(dict(outcome=r["outcome"], rms_cm=float(np.linalg.norm(r["rms_m"])) * 100,
                               tau_uNm=[v * 1e6 for v in trim.tau_o_n_m[:2]], moved_n_m=moved, sim_s=r["sim_s"]))
        say(f"  trim flight {i}: {r['outcome']}, RMS {ph.flights[-1]['rms_cm']:.2f} cm, tau_o_hat "
            f"({trim.tau_o_n_m[0] * 1e6:+.3f}, {trim.tau_o_n_m[1] * 1e6:+.3f}) uNm, moved {moved * 1e6:.3f} uNm")
        held = held or r["outcome"] == "hovered"
        if r["outcome"] == "hovered":
            ph.gate_series.append(r["gate_series"])
        if trimming_settled(p, i + 1, moved, r["outcome"] == "hovered"):
            break
    ph.trim = trim
    if ph.flights and not held:
        ph.stop = (f"trimming failed: none of {len(ph.flights)} trimming flights held the hover; the robot is not "
                   f"flyable with these estimates")
        return ph
    if ph.flights:
        # as the campaign: T_o_hat of the last usable open-loop flight (else the initial one), tau_o_hat trimmed
        t_o = next((r.thrust_offset_mps2 for r in reversed(ph.open_loop)
                    if r is not None and math.isfinite(r.thrust_offset_mps2)), s.trim0.t_o_mps2)
        ok, ph.perch_authority, ph.perch_share = perch_authority(s, trim, t_o, "after trimming (trimmed estimates)")
        say(f"  {ph.perch_authority}")
        if not ok:
            ph.stop = ph.perch_authority
    return ph


def fly(s: Setup, trim: AdaptiveEstimates, u_d: np.ndarray | None, seed: int, attempt: int,
        duration_s: float, s_tau_gate_radps: float | None = None) -> tuple[Trace, AdaptiveEstimates | None]:
    plant, emu, loop = _flight_parts(s, flight_seed(seed, "attempt", attempt), trim)
    ff = None if u_d is None else FeedforwardTable(float(s.problem.t_s[0]), s.problem.dt_s,
                                                  u_d[:, 0].tolist(), u_d[:, 1].tolist())
    loop.request(ModeRequest("perch", s.setpoint, s.perch_ref, ff, s_tau_gate_radps=s_tau_gate_radps))
    keeper = _TrimKeeper(loop)
    tr = run_flight(plant, emu, keeper, DriveMapper(s.mapper_p), duration_s=duration_s,
                    window_steps=WINDOW_STEPS, wall_x_m=s.wall.x_m,
                    stop=lambda st: st in ("perched", "crashed", "on_floor"))
    return tr, keeper.trim


def record_from_trace(tr: Trace, flight_id: str) -> FlightRecord:
    """The FlightRecord the recorder would have written for this flight (mocap, states, events)."""
    a = tr.arrays()
    t_state = a["t_s"] + (WINDOW_STEPS - 1) * DT_S          # the node stamps a window's last step
    modes = []
    for m, why in zip(tr.mode, tr.mode_reason):
        modes.append((4 if why == "perching" else 3) if m == "perch" else MODE_CODES.get(m, 0))
    modes = np.asarray(modes, dtype=int)
    traj_t = np.where(np.isin(modes, (2, 4)), a["traj_time_s"], np.nan)
    events = [Event(kind, float(t), str(reason), (math.nan,) * 3, math.nan, math.nan, math.nan, "controller")
              for kind, reason, t in tr.events if kind in ("armed", "hover_ready", "perch_start",
                                                           "aborted", "trajectory_done")]
    events += [Event(e.kind, e.t_s, e.detail, e.position_m, e.tilt_rad, e.normal_speed_mps, math.nan, "plant")
               for e in tr.contacts]
    events.sort(key=lambda e: e.t_s)
    mt = np.array([m.capture_time_s for m in tr.mocap])
    order = np.argsort(mt, kind="stable")
    pos = a["position_m"]
    est = {k: np.full(len(modes), np.nan) for k in ("eps_i", "eps_j", "t_o")}
    est.update({"tau_o_x": a["tau_o_n_m"][:, 0], "tau_o_y": a["tau_o_n_m"][:, 1], "tau_o_z": a["tau_o_n_m"][:, 2],
                "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2]})
    return FlightRecord(
        path="<in-process>", flight_id=flight_id, events=tuple(events),
        mocap_t_s=mt[order], mocap_pos=np.array([m.position_m for m in tr.mocap]).reshape(-1, 3)[order],
        mocap_quat=np.array([m.quat_xyzw for m in tr.mocap]).reshape(-1, 4)[order],
        state_t_s=t_state, state_mode=modes, state_traj_time_s=traj_t, state_s_tau=a["s_tau"],
        state_ref_pos=a["ref_m"], state_est=est, truth_t_s=a["t_s"], truth_pos=pos, truth_quat=a["quat_xyzw"])


def summarise(tr: Trace) -> dict:
    """Max X (truth, from the hover setpoint), first wall touch, outcome."""
    a = tr.arrays()
    x = a["position_m"][:, 0]
    th = pitch_theta(a["quat_xyzw"])
    k = int(np.argmax(x))
    first = next((e for e in tr.contacts if e.kind in ("contact", "bounced")), None)
    start = next((t for kind, _, t in tr.events if kind == "perch_start"), math.nan)
    return dict(max_x=float(x[k]), tilt_at_max=float(th[k]),
                contact_tilt=first.tilt_rad if first else math.nan,
                contact_vn=first.normal_speed_mps if first else math.nan,
                contact_kind=first.detail if first else "",
                outcome=tr.status, t_start=start, t_end=float(a["t_s"][-1]))


