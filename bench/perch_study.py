"""In-process perching campaign (paper sec. 4.3-4.5, 5.6): adaptive tracking + ILC, no DDS.

Each attempt: the robot starts flapping at the hover setpoint, holds it until the hover gate of
sec. 4.4/5.6 holds, flies the perching reference (eq. 63 shift) with the current ILC estimate
U_d_hat as feedforward and goes idle at its end.  The ILC inputs are built exactly as the graph's
ILC server builds them: a ``bee_ilc.flight_data.FlightRecord`` made from the flight's delivered
mocap samples and controller states, then ``measured_2d`` / ``start_conditions`` and
``IlcProblem.update``.  The adaptive estimates of the hover before each perch start are carried
into the next attempt (sec. 5.6: the robot is trimmed in hover between attempts).

    python bench/perch_study.py [--seeds 0 1] [--iterations 8] [--attempt-s 3.0] [--ilc KEY=VALUE]

Prints one row per attempt and the in-process wall time.  Deterministic for a seed.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import yaml

from bee_control.adaptive_tracking import AdaptiveEstimates, AdaptiveTrackingController, TrackingParams
from bee_control.estimator import EstimatorParams, StateEstimator
from bee_control.flight_manager import FlightManager, FlightManagerParams
from bee_control.mapper import DriveMapper, MapperParams
from bee_control.reference import FeedforwardTable, SampledTrajectory
from bee_common.schema import from_mapping
from bee_control.window_loop import ModeRequest, WindowLoop
from bee_common.rotations import pitch_theta
from bee_ilc import flight_data
from bee_ilc.flight_data import Event, FlightRecord
from bee_ilc.ilc import IlcParams, IlcProblem
from bee_ilc.trajectory import load_reference
from bee_sim.closed_loop import Trace, run_flight, spin_up_hover
from bee_sim.contact import FloorParams, WallParams
from bee_sim.mocap_emulator import MocapEmulator, MocapParams
from bee_sim.plant import Plant, RobotParams

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "config"
REF_PATH = CFG / "perch_reference.npz"
MODE_CODES = {"idle": 0, "hover": 1, "trajectory": 2, "abort": 5}   # bee_msgs ControllerState
WINDOW_STEPS = 20
DT_S = 1e-4


def _group(name: str, node: str, group: str | None = None) -> dict:
    p = yaml.safe_load(open(CFG / name))[node]["ros__parameters"]
    return dict(p[group]) if group else p


class Setup:
    """Everything built from the config YAMLs (as the graph does)."""

    def __init__(self, ilc_overrides: dict | None = None) -> None:
        self.robot = from_mapping(RobotParams, _group("robot.yaml", "plant_simulator", "robot"))
        self.wall = from_mapping(WallParams, _group("robot.yaml", "plant_simulator", "wall"))
        self.floor = from_mapping(FloorParams, _group("robot.yaml", "plant_simulator", "floor"))
        self.mocap = from_mapping(MocapParams, _group("mocap.yaml", "mocap_emulator", "mocap"))
        c = _group("controller.yaml", "controller")
        self.est_p = from_mapping(EstimatorParams, c["estimator"])
        self.track_p = from_mapping(TrackingParams, c["tracking"])
        self.modes_p = from_mapping(FlightManagerParams, c["modes"])
        nd = c["node"]
        self.trim0 = AdaptiveEstimates(nd["initial_t_o_mps2"], *nd["initial_eps"], tuple(nd["initial_tau_o_nm"]))
        self.origin = tuple(nd["perch_origin_m"])
        self.setpoint = (0.0, 0.0, self.origin[2])
        self.mapper_p = from_mapping(MapperParams, _group("mapper.yaml", "drive_mapper", "mapper"))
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


def trim_flight(s: Setup, seed: int, duration_s: float) -> AdaptiveEstimates:
    """Closed-loop trimming hover before the campaign (sec. 5.2, 5.6): its final estimates."""
    rng_seed = 1000 * seed + 999
    plant, emu, loop = _flight_parts(s, rng_seed, s.trim0)
    loop.request(ModeRequest("hover", s.setpoint))
    run_flight(plant, emu, loop, DriveMapper(s.mapper_p), duration_s=duration_s,
               window_steps=WINDOW_STEPS, wall_x_m=s.wall.x_m)
    return loop.manager.trim_estimates


def fly(s: Setup, trim: AdaptiveEstimates, u_d: np.ndarray | None, seed: int, attempt: int,
        duration_s: float) -> tuple[Trace, AdaptiveEstimates | None]:
    rng_seed = 1000 * seed + attempt
    plant, emu, loop = _flight_parts(s, rng_seed, trim)
    ff = None if u_d is None else FeedforwardTable(float(s.problem.t_s[0]), s.problem.dt_s,
                                                  u_d[:, 0].tolist(), u_d[:, 1].tolist())
    loop.request(ModeRequest("perch", s.setpoint, s.perch_ref, ff))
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
    est.update({"tau_o_x": a["tau_o_nm"][:, 0], "tau_o_y": a["tau_o_nm"][:, 1], "tau_o_z": a["tau_o_nm"][:, 2],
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


def campaign(s: Setup, seed: int, iterations: int, attempt_s: float, trim_s: float) -> list[dict]:
    u_d = np.zeros((s.problem.n, 2))
    trim = trim_flight(s, seed, trim_s) if trim_s > 0.0 else s.trim0
    rows = []
    for it in range(iterations):
        w0 = time.perf_counter()
        tr, hover_trim = fly(s, trim, None if it == 0 and not u_d.any() else u_d, seed, it, attempt_s)
        w_fly = time.perf_counter() - w0
        summ = summarise(tr)
        rec = record_from_trace(tr, f"s{seed}-a{it}")
        meas = flight_data.measured_2d(rec, s.ref_xz, s.problem.dt_s)
        w1 = time.perf_counter()
        if meas is None:
            acc, norm, reason = False, math.nan, "no perching segment"
        else:
            start = flight_data.start_conditions(rec, s.setpoint[0])
            upd = s.problem.update(u_d, meas.t_ref_s, meas.x, meas.xdot, start)
            acc, norm, reason = upd.accepted, upd.delta_norm, upd.reason
            if acc:
                u_d = upd.u_d_new
        w_ilc = time.perf_counter() - w1
        if hover_trim is not None:
            trim = hover_trim
        row = dict(seed=seed, attempt=it, **summ, delta=norm, accepted=acc, reason=reason,
                   wall_fly_s=w_fly, wall_ilc_s=w_ilc)
        rows.append(row)
        print(f"{seed:4d} {it:3d} {row['max_x'] * 100:7.2f} {math.degrees(row['tilt_at_max']):7.1f} "
              f"{math.degrees(row['contact_tilt']):8.1f} {row['contact_vn']:6.3f}  {row['outcome']:9s} "
              f"{row['t_start']:5.2f} {row['t_end']:5.2f} {norm:7.3f} {str(acc):5s} "
              f"{w_fly:5.1f} {w_ilc:4.1f}  {reason[:40]}", flush=True)
        if summ["outcome"] == "perched":
            break
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--iterations", type=int, default=8, help="attempts per seed (stops at the first perch)")
    ap.add_argument("--attempt-s", type=float, default=3.0, help="simulated time cap per attempt [s]")
    ap.add_argument("--trim-s", type=float, default=4.0, help="trimming hover before the campaign [s] (0: none)")
    ap.add_argument("--ilc", action="append", default=[], metavar="KEY=VALUE",
                    help="override an ILC parameter of config/ilc.yaml (repeatable), e.g. cg_iterations=3")
    args = ap.parse_args()
    overrides = {}
    for item in args.ilc:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--ilc expects KEY=VALUE, got {item!r}")
        overrides[key] = yaml.safe_load(value)
    s = Setup(overrides)
    print(f"ILC grid {s.problem.n} x {s.problem.dt_s * 1e3:.1f} ms, lambda_max {s.problem.lambda_max:.4g}")
    print("seed att  maxX_cm tilt@max contact_deg vn_mps  outcome   start   end  |delta| acc   "
          "wall_s ilc_s reason")
    for seed in args.seeds:
        rows = campaign(s, seed, args.iterations, args.attempt_s, args.trim_s)
        perched = [r["attempt"] for r in rows if r["outcome"] == "perched"]
        print(f"seed {seed}: perched at attempt {perched[0] if perched else 'never'}; "
              f"mean wall time per attempt {np.mean([r['wall_fly_s'] for r in rows]):.1f} s")


if __name__ == "__main__":
    main()
