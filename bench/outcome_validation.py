"""Validate the mocap-only outcome classifier (bee_experiments.mocap_outcome) against the simulator's contact events.

In-process perching campaigns (bench/perch_study.py's machinery: plant, mocap emulator with its
noise, dropouts, near-wall losses and outliers, controller, mapper, ILC) fly attempts of many
seeds; each attempt lingers ``--linger-s`` after the plant's terminal status as the graph does.
Near misses: an attempt is flown again with the same feedforward and trim, the wall moved so that
its true closest approach is ``--near-miss-mm`` short of the wall (first flown without a wall to
find that approach). Each attempt is classified from its delivered mocap samples alone and
compared with the truth from the plant's contact events and final status.

    python bench/outcome_validation.py [--seeds 0 1 2 3] [--iterations 8] [--robot-set KEY=VALUE ...]

Prints one row per attempt and the confusion matrix (truth rows, classifier columns). Also the ILC's
truncation: per attempt the mocap's first sample at the wall or the floor (``t_surface_s``, what the live
campaign marks in a real robot's record) against the plant's first terminal contact event (what the
simulated campaign truncates at), with the bound of ``surface_time_tolerance_s``; summary at the end.
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import perch_study as ps  # noqa: E402

from bee_control.reference import FeedforwardTable  # noqa: E402
from bee_control.window_loop import ModeRequest  # noqa: E402
from bee_control.mapper import DriveMapper  # noqa: E402
from bee_ilc import flight_data  # noqa: E402
from bee_common.rotations import rotations_from_quats as rotations  # noqa: E402
from bee_experiments.mocap_outcome import Geometry, NoiseModel, classify, surface_time_tolerance_s  # noqa: E402
from bee_sim.closed_loop import run_flight  # noqa: E402

TRUTH_ROWS = ("perched", "pads touched", "body touched", "near miss <= 3 mm", "no touch")
COLS = ("perched", "bounced", "crashed", "fell_short", "aborted")


def fly(s: ps.Setup, trim, u_d, rng_seed: int, duration_s: float, linger_s: float):
    plant, emu, loop = ps._flight_parts(s, rng_seed, trim)
    ff = None if u_d is None else FeedforwardTable(float(s.problem.t_s[0]), s.problem.dt_s,
                                                  u_d[:, 0].tolist(), u_d[:, 1].tolist())
    loop.request(ModeRequest("perch", s.setpoint, s.perch_ref, ff))
    keeper = ps._TrimKeeper(loop)
    window_s = ps.WINDOW_STEPS * ps.DT_S
    state = {"n": None}

    def stop(status: str) -> bool:   # linger after perched / crashed / on the floor, as the graph does
        if state["n"] is None and status in ("perched", "crashed", "on_floor"):
            state["n"] = 0
        if state["n"] is not None:
            state["n"] += 1
            return state["n"] * window_s >= linger_s
        return False
    tr = run_flight(plant, emu, keeper, DriveMapper(s.mapper_p), duration_s=duration_s,
                    window_steps=ps.WINDOW_STEPS, wall_x_m=s.wall.x_m, stop=stop)
    return tr, keeper.trim


def truth_gap_m(tr, geom: Geometry) -> float:
    a = tr.arrays()
    r = rotations(a["quat_xyzw"])
    pts = np.vstack([geom.pads_m, geom.body_points_m])
    world_x = a["position_m"][:, 0][:, None] + np.einsum("nj,kj->nk", r[:, 0, :], pts)
    return float(geom.wall_x_m - world_x.max())


def truth_label(tr, geom: Geometry) -> str:
    wall = [e for e in tr.contacts if e.kind in ("contact", "bounced", "perched", "detached")
            and "floor" not in e.detail]
    if tr.status == "perched":
        return "perched"
    if wall:
        first = next((e for e in wall if e.kind in ("contact", "bounced")), wall[0])
        return "body touched" if "body" in first.detail else "pads touched"
    return "near miss <= 3 mm" if truth_gap_m(tr, geom) <= 3e-3 else "no touch"


def truth_contact_s(tr) -> float:
    """The plant's first terminal contact (wall or floor): where the simulated campaign's ILC truncates."""
    ts = [e.t_s for e in tr.contacts if e.kind in flight_data.TERMINAL_KINDS]
    return min(ts) if ts else float("nan")


def classify_trace(tr, geom: Geometry, noise: NoiseModel):
    mt = np.array([m.capture_time_s for m in tr.mocap])
    pos = np.array([m.position_m for m in tr.mocap]).reshape(-1, 3)
    quat = np.array([m.quat_xyzw for m in tr.mocap]).reshape(-1, 4)
    started = any(k == "perch_start" for k, _, _ in tr.events)
    aborted = any(k == "aborted" for k, _, _ in tr.events) and not started
    return classify(mt, pos, quat, geom, noise, perch_started=started, aborted_before_perch=aborted)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--attempt-s", type=float, default=3.0)
    ap.add_argument("--trim-s", type=float, default=2.0)
    ap.add_argument("--linger-s", type=float, default=0.3)
    ap.add_argument("--near-miss-mm", type=float, nargs="*", default=[1.0, 2.0])
    ap.add_argument("--robot-set", action="append", default=[], metavar="KEY=VALUE",
                    help="robot.* / wall.* override of config/robot.yaml (repeatable), e.g. robot.mass_kg=1.1e-4")
    args = ap.parse_args()
    s = ps.Setup()
    for item in args.robot_set:
        key, _, value = item.partition("=")
        group, _, name = key.partition(".")
        attr = {"robot": "robot", "wall": "wall", "floor": "floor"}[group]
        setattr(s, attr, dataclasses.replace(getattr(s, attr), **{name: yaml.safe_load(value)}))
    geom = Geometry.from_robot(s.wall.x_m, s.floor.z_m, s.robot.pad_positions_m, s.robot.body_points_m)
    noise = NoiseModel(position_noise_m=s.mocap.position_noise_m, orientation_noise_rad=s.mocap.orientation_noise_rad,
                       period_s=s.mocap.period_s, max_pad_facing_rad=s.wall.max_pad_facing_rad)
    print(f"robot overrides: {args.robot_set or 'none'}; reach {geom.reach_m * 1e3:.1f} mm")
    print("seed it  variant      truth              mocap       gap_true_mm gap_mocap_mm tol_mm  evidence")
    matrix = collections.Counter()
    rows = []
    trunc = []     # (variant, truth contact s, mocap surface s, early bound, late bound, speed, surface)
    t0 = time.perf_counter()
    wall0 = s.wall

    def record(seed, it, variant, tr):
        g = dataclasses.replace(geom, wall_x_m=s.wall.x_m)
        truth = truth_label(tr, g)
        out = classify_trace(tr, g, noise)
        matrix[(truth, out.outcome)] += 1
        rows.append((truth, out))
        ok = (truth == "perched") == out.perched
        t_true = truth_contact_s(tr)
        early, late = surface_time_tolerance_s(out)
        trunc.append((variant, t_true, out.t_surface_s, early, late, out.surface_speed_mps, out.surface,
                      truth_gap_m(tr, g)))
        dt = (out.t_surface_s - t_true) * 1e3
        print(f"{seed:4d} {it:2d}  {variant:11s}  {truth:17s}  {out.outcome:10s} {truth_gap_m(tr, g) * 1e3:+8.2f} "
              f"{out.min_gap_m * 1e3:+10.2f} {out.touch_tol_m * 1e3:7.2f}  {'' if ok else 'DISAGREE '}"
              f"{out.reason}; truncation {out.surface or '-'} {dt:+.1f} ms (-{early * 1e3:.1f}/+{late * 1e3:.1f})",
              flush=True)

    for seed in args.seeds:
        s.wall = wall0
        u_d = np.zeros((s.problem.n, 2))
        trim = (ps.hover_flight(s, s.trim0, args.trim_s, 1000 * seed + 999)[0]   # one trimming hover, as measured
                if args.trim_s > 0 else s.trim0)
        for it in range(args.iterations):
            ff = None if not u_d.any() else u_d
            rng_seed = 1000 * seed + it
            tr, hover_trim = fly(s, trim, ff, rng_seed, args.attempt_s, args.linger_s)
            record(seed, it, "attempt", tr)
            # near misses: the same attempt without the wall, then with the wall just beyond its reach
            if args.near_miss_mm:
                s.wall = dataclasses.replace(wall0, enabled=False)
                free, _ = fly(s, trim, ff, rng_seed, args.attempt_s, args.linger_s)
                reach = wall0.x_m - truth_gap_m(free, geom)
                for mm in args.near_miss_mm:
                    s.wall = dataclasses.replace(wall0, x_m=reach + mm * 1e-3)
                    trn, _ = fly(s, trim, ff, rng_seed, args.attempt_s, args.linger_s)
                    record(seed, it, f"miss {mm:.1f}mm", trn)
                s.wall = wall0
            rec = ps.record_from_trace(tr, f"s{seed}-a{it}")
            meas = flight_data.measured_2d(rec, s.ref_xz, s.problem.dt_s)
            if meas is not None and tr.status != "perched":
                start = flight_data.start_conditions(rec, s.setpoint[0])
                upd = s.problem.update(u_d, meas.t_ref_s, meas.x, meas.xdot, start)
                if upd.accepted:
                    u_d = upd.u_d_new
            if hover_trim is not None:
                trim = hover_trim
            if tr.status == "perched":
                break
    n = len(rows)
    agree = sum((t == "perched") == o.perched for t, o in rows)
    print(f"\n{n} attempts, perched vs not perched agree on {agree}; wall {time.perf_counter() - t0:.0f} s")
    print("| truth \\ mocap | " + " | ".join(COLS) + " |")
    print("|---" * (len(COLS) + 1) + "|")
    for tr_row in TRUTH_ROWS:
        print(f"| {tr_row} | " + " | ".join(str(matrix[(tr_row, c)]) for c in COLS) + " |")
    # ILC truncation: mocap first sample at a surface vs the plant's first terminal contact
    both = [x for x in trunc if np.isfinite(x[1]) and np.isfinite(x[2])]
    inside = [x for x in both if -x[3] - 1e-9 <= x[2] - x[1] <= x[4] + 1e-9]
    only_true = [x for x in trunc if np.isfinite(x[1]) and not np.isfinite(x[2])]
    only_mocap = [x for x in trunc if not np.isfinite(x[1]) and np.isfinite(x[2])]
    d = np.array([(x[2] - x[1]) * 1e3 for x in both])
    print(f"\ntruncation: {len(both)} attempts with a contact seen by both; mocap - plant = "
          + (f"{d.min():+.1f} .. {d.max():+.1f} ms (median {np.median(d):+.1f}); " if d.size else "")
          + f"{len(inside)} within their bound; contact the mocap missed: {len(only_true)}; mocap surface without a "
          f"plant contact: {len(only_mocap)} (true gaps {', '.join(f'{x[7] * 1e3:.2f}' for x in only_mocap)} mm)")
    for x in both:
        if x not in inside:
            print(f"  outside: {x[0]} {x[6]} {(x[2] - x[1]) * 1e3:+.2f} ms, bound -{x[3] * 1e3:.2f}/+{x[4] * 1e3:.2f}, "
                  f"{x[5]:.3f} m/s")
    return 0 if agree == n else 1


if __name__ == "__main__":
    raise SystemExit(main())
