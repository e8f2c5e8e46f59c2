"""In-process perching campaign (paper sec. 4.3-4.5, 5.6): adaptive tracking + ILC, no DDS.

Each attempt: the robot starts flapping at the hover setpoint, holds it until the hover gate of
sec. 4.4/5.6 holds, flies the perching reference (eq. 63 shift) with the current ILC estimate
U_d_hat as feedforward and goes idle at its end.  The ILC inputs are built exactly as the graph's
ILC server builds them: a ``bee_ilc.flight_data.FlightRecord`` made from the flight's delivered
mocap samples and controller states, then ``measured_2d`` / ``start_conditions`` and
``IlcProblem.update``.  The adaptive estimates of the hover before each perch start are carried
into the next attempt (sec. 5.6: the robot is trimmed in hover between attempts).

    python bench/perch_study.py [--seeds 0 1] [--iterations 8] [--attempt-s 3.0] [--ilc KEY=VALUE]
                                [--robot config/robots/paper.yaml | --robot-seed N] [--study perch|trim]

Prints one row per attempt and the in-process wall time.  Deterministic for a seed.
``--study trim``: the trimming of sec. 5.2 / figure 16 only: open-loop flights from the configured
initial estimate, the torque-authority check, closed-loop trimming flights (RMS per flight, the
estimates), then a hover (RMS from 2 s, figure 8).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from bee_experiments.inprocess import (  # noqa: F401  (re-exported for the other bench scripts)
    CFG, DT_S, MODE_CODES, REF_PATH, WINDOW_STEPS, Setup, TrimPhase, _flight_parts, _TrimKeeper, authority, fly,
    hover_flight,
    open_loop_trim, record_from_trace, summarise, trim_phase)
from bee_experiments.seeds import flight_seed
from bee_ilc import flight_data
from bee_sim.plant import Plant
from bee_sim.robot_file import RobotPreset, load_preset


def campaign(s: Setup, seed: int, iterations: int, attempt_s: float, trim_s: float) -> list[dict]:
    """Attempts after ./bee perch's trimming (``trim_s`` 0: none), an ILC update from every usable one."""
    u_d = np.zeros((s.problem.n, 2))
    trim = s.trim0
    if trim_s > 0.0:
        ph = trim_phase(s, seed)
        if ph.stop:
            print(f"seed {seed}: {ph.stop}", flush=True)
            return []
        trim = ph.trim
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


def trim_study(s: Setup, seed: int, open_loop_flights: int, trim_flights: int, trim_s: float,
               hover_s: float, refuse: bool = True, use_thrust: bool = True) -> dict:
    """Open-loop trimming, the authority check, a fixed number of closed-loop trimming flights (figure 16), a
    hover (figure 8)."""
    from bee_sim.robot_family import true_margins
    truth = Plant(s.robot, s.wall, s.floor, DT_S).true_offsets(s.track_p.mass_kg)
    tt = np.asarray(truth.torque_offset_n_m[:2]) * 1e6
    true_m = true_margins(s.robot, s.mapper_p)
    tm, ta, tsg = true_m.smallest()
    print(f"seed {seed}: true tau_o (roll, pitch) = ({tt[0]:+.3f}, {tt[1]:+.3f}) uNm; TRUE margin "
          f"{tm * 1e6:.3f} uNm ({tsg}{('roll', 'pitch')[ta]})" + ("" if true_m.feasible else " (hover beyond the drive)"),
          flush=True)
    trim, ol = open_loop_trim(s, seed, open_loop_flights, s.trim0, use_thrust=use_thrust)
    e0 = np.asarray(trim.tau_o_n_m[:2]) * 1e6
    print(f"  open loop ({open_loop_flights} flights): tau_o_hat = ({e0[0]:+.3f}, {e0[1]:+.3f}) uNm, "
          f"error ({e0[0] - tt[0]:+.3f}, {e0[1] - tt[1]:+.3f}); T_o_hat {trim.t_o_mps2:+.2f} (true "
          f"{truth.thrust_offset_mps2:+.2f}) m/s^2", flush=True)
    ok, msg, est_margin = authority(s, trim, "after open-loop trimming")
    print("  " + msg, flush=True)
    out = dict(seed=seed, truth_n_m=tt.tolist(), open_loop_n_m=e0.tolist(), true_margin_n_m=tm,
               true_feasible=true_m.feasible, est_margin_n_m=est_margin,
               verdict=ok, message=msg, trim=[], hover=None)
    if not ok and refuse:
        return out
    rows = out["trim"]
    for i in range(trim_flights):
        before = np.asarray(trim.tau_o_n_m[:2]) * 1e6
        trim, r = hover_flight(s, trim, trim_s, flight_seed(seed, "trim", i))
        after = np.asarray(trim.tau_o_n_m[:2]) * 1e6
        rms = float(np.linalg.norm(r["rms_m"])) * 100
        rows.append(dict(flight=i, rms_cm=rms, outcome=r["outcome"], tau=after.tolist(),
                         moved=float(np.max(np.abs(after - before)))))
        print(f"  trim {i}: {r['outcome']:8s} RMS {rms:6.2f} cm  tau_o_hat ({after[0]:+.3f}, {after[1]:+.3f}) uNm "
              f"moved {rows[-1]['moved']:.3f}", flush=True)
    hover = None
    if hover_s > 0:
        _, h = hover_flight(s, trim, hover_s, flight_seed(seed, "flight", 0), rms_from_s=2.0)
        hover = dict(rms_cm=float(np.linalg.norm(h["rms_m"])) * 100, axes_mm=(h["rms_m"] * 1e3).tolist(),
                     outcome=h["outcome"])
        print(f"  hover {hover_s:.0f} s: {h['outcome']} RMS {hover['rms_cm']:.2f} cm "
              f"(X/Y/Z {hover['axes_mm'][0]:.1f}/{hover['axes_mm'][1]:.1f}/{hover['axes_mm'][2]:.1f} mm)", flush=True)
    out["hover"] = hover
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--iterations", type=int, default=8, help="attempts per seed (stops at the first perch)")
    ap.add_argument("--attempt-s", type=float, default=3.0, help="simulated time cap per attempt [s]")
    ap.add_argument("--trim-s", type=float, default=1.0, help="0: no trimming; else ./bee perch's trimming "
                    "(open-loop flights, authority check, closed-loop flights; config/campaign.yaml)")
    ap.add_argument("--ilc", action="append", default=[], metavar="KEY=VALUE",
                    help="override an ILC parameter of config/ilc.yaml (repeatable), e.g. cg_iterations=3")
    ap.add_argument("--robot", default=None, help="robot preset file (default config/robot.yaml)")
    ap.add_argument("--robot-seed", type=int, nargs="*", default=None,
                    help="fly family robot(s) N (config/robots/family.yaml spreads around --robot); one campaign each")
    ap.add_argument("--study", choices=("perch", "trim"), default="perch")
    ap.add_argument("--open-loop-flights", type=int, default=3)
    ap.add_argument("--trim-flights", type=int, default=9, help="--study trim: closed-loop flights (figure 16: 9)")
    ap.add_argument("--trim-flight-s", type=float, default=3.4, help="--study trim: one trimming flight [s]")
    ap.add_argument("--hover-s", type=float, default=10.0, help="--study trim: final hover [s] (0: none)")
    ap.add_argument("--min-margin-n-m", type=float, default=None,
                    help="refusal threshold [N m] (default: campaign.yaml's min_torque_margin_n_m)")
    ap.add_argument("--fly-refused", action="store_true", help="--study trim: fly refused robots too (to measure "
                    "the threshold)")
    ap.add_argument("--no-thrust-trim", action="store_true", help="--study trim: keep T_o_hat of controller.yaml "
                    "(do not take the open-loop flights' thrust offset)")
    ap.add_argument("--json", default=None, help="--study trim: append one JSON line per robot and seed here")
    args = ap.parse_args()
    base = args.robot or str(CFG / "robot.yaml")
    if args.robot_seed:
        from bee_sim.robot_family import family_preset
        for rs in args.robot_seed:
            print(f"=== family robot {rs} (around {base})", flush=True)
            args._robot_label = f"family{rs}"
            run_one(args, family_preset(rs, base, CFG / "robots" / "family.yaml"))
        return
    args._robot_label = base
    run_one(args, load_preset(base))


def run_one(args, preset: RobotPreset) -> None:
    overrides = {}
    for item in args.ilc:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--ilc expects KEY=VALUE, got {item!r}")
        overrides[key] = yaml.safe_load(value)
    s = Setup(overrides, preset)
    if args.min_margin_n_m is not None:
        s.campaign_p = dataclasses.replace(s.campaign_p, min_torque_margin_n_m=args.min_margin_n_m)
    if args.study == "trim":
        import json
        for seed in args.seeds:
            r = trim_study(s, seed, args.open_loop_flights, args.trim_flights, args.trim_flight_s, args.hover_s,
                           not args.fly_refused, not args.no_thrust_trim)
            if args.json:
                with open(args.json, "a") as fh:
                    fh.write(json.dumps({"robot": getattr(args, "_robot_label", ""), **r}, default=float) + "\n")
        return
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
