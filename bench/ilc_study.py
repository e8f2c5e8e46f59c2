"""ILC campaigns over seeds, in-process (bench/perch_study.py's flights): the divergence guard, the
paper's algorithm beside ours, repair after iteration N (issue 14).

Per seed: the trimming of ``./bee perch`` (``perch_study.trim_phase``: open-loop flights, the authority check,
closed-loop trimming flights, with config/campaign.yaml's settings; a refused robot or a failed trimming ends the
campaign with that reason), optionally a hover (``--hover-s``), then attempts until a perch or ``--max-iterations``: each attempt flies the
current estimate; a flight that passes the discard rule (sec. 4.4) gives an update, which the
divergence guard (``bee_ilc.ilc.DivergenceGuard``, ``--ilc guard=false`` to switch off) keeps, shortens
or reverts; every new estimate is a new iteration (sec. 5.6: iteration = version of U_d_hat). As
``./bee perch``: at most ``--attempts-per-iteration`` attempts with one estimate.

    python bench/ilc_study.py --seeds 0 1 2 ... [--max-iterations 12] [--ilc KEY=VALUE ...]
                              [--robot FILE] [--robot-seed N] [--repair-after N [--repair-shrink F]]
                              [--hover-s 10] [--no-trim] [--json OUT]

Prints one row per attempt, then the summary: success within 8 and 12 iterations, median iterations
to the first perch, median |delta| per iteration. ``--robot FILE``: a robot preset
(config/robots/*.yaml, bee_sim.robot_file); ``--robot-seed N``: family robot N around it.
``--repair-after N``: sec. 5.6, the robot is repaired (true actuator
errors redrawn with the graph's repair seed, ``robot.repair_*``) before iteration N, or right after
its first perch if that comes earlier, and re-trimmed (the same trimming phase, from the estimates it had);
the estimate is kept (scaled by ``--repair-shrink``). Deterministic for a seed.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import perch_study as ps  # noqa: E402

from bee_control.hover_gate import discard_s_tau_max  # noqa: E402
from bee_ilc import flight_data  # noqa: E402
from bee_ilc.ilc import DivergenceGuard, GuardState, IlcProblem, iteration_radius  # noqa: E402
from bee_experiments.seeds import flight_seed  # noqa: E402
from bee_sim.plant import Plant  # noqa: E402
from bee_sim.robot_file import load_preset  # noqa: E402


def repaired(s: ps.Setup, seed: int) -> ps.Setup:
    """A copy of the setup whose robot is repaired (sec. 5.6) with the campaign's repair seed."""
    plant = Plant(s.robot, s.wall, s.floor, ps.DT_S)
    r = copy.copy(s)
    r.robot = plant.apply_repair(np.random.default_rng(flight_seed(seed, "repair")))
    return r


def _trim_summary(ph: ps.TrimPhase | None, gate=None) -> dict:
    if ph is None:
        return dict(trimmed=False, stop="not trimmed (--no-trim)", flights=[], margin_n_m=math.nan)
    return dict(trimmed=not ph.stop, stop=ph.stop, margin_n_m=ph.margin_n_m, flights=ph.flights,
                tau_uNm=[v * 1e6 for v in ph.trim.tau_o_n_m], t_o_mps2=ph.trim.t_o_mps2,
                open_loop_usable=sum(r is not None for r in ph.open_loop),
                gate_radps=gate.s_tau_gate_radps if gate else math.nan,
                gate_derived_radps=gate.derived_radps if gate else math.nan, gate_basis=gate.basis if gate else "")


def campaign(s: ps.Setup, seed: int, max_iterations: int, attempts_per_iteration: int, attempt_s: float,
             trim: bool = True, repair_after: int = -1, repair_shrink: float = 1.0, quiet: bool = False,
             hover_s: float = 0.0) -> dict:
    """Trimming as ./bee perch (perch_study.trim_phase), then attempts and ILC updates; with ``hover_s`` a hover
    of that length after the trimming (RMS from campaign.rms_from_s, figure 8)."""
    pr: IlcProblem = s.problem
    guard = DivergenceGuard(pr)
    gstate = GuardState()
    u_d = np.zeros((pr.n, 2))
    ph = ps.trim_phase(s, seed, quiet=quiet) if trim else None
    gate = ps.hover_gate(s, ph)                  # the hover gate's |S_tau| threshold from the trimming flights
    trims = [_trim_summary(ph, gate)]
    if not quiet and ph is not None and not ph.stop:
        print(f"{seed:4d} hover gate: {gate.basis}", flush=True)
    hover = None
    if ph is not None and ph.stop:
        return dict(seed=seed, perched_at=None, attempts=0, stop=ph.stop, rows=[], trims=trims, hover=None,
                    repair_iteration=None, perched_before_repair=None)
    trim = ph.trim if ph is not None else s.trim0
    if hover_s > 0.0:
        _, h = ps.hover_flight(s, trim, hover_s, flight_seed(seed, "flight", 0), s.campaign_p.rms_from_s)
        hover = dict(outcome=h["outcome"], rms_cm=float(np.linalg.norm(h["rms_m"])) * 100,
                     axes_mm=(h["rms_m"] * 1e3).tolist(), sim_s=h["sim_s"])
        if not quiet:
            print(f"{seed:4d} hover {hover_s:g} s: {h['outcome']}, RMS {hover['rms_cm']:.2f} cm", flush=True)
    fs = s                                   # the setup the robot flies (changes at a repair)
    iteration, in_iter, attempt = 0, 0, 0
    rows, perched_at, repaired_done, stop = [], None, False, ""
    repair_now, repair_iteration, perched_before = False, None, None
    while True:
        if repair_now or (0 <= repair_after <= iteration and not repaired_done):
            fs = repaired(s, seed)
            ph = ps.trim_phase(fs, seed, trim, ph, quiet)      # as ./bee perch after a repair
            gate = ps.hover_gate(s, ph)
            trims.append(_trim_summary(ph, gate))
            if ph.stop:
                stop = f"after the repair: {ph.stop}"
                break
            trim = ph.trim
            u_d = pr.clip(repair_shrink * u_d)
            repair_iteration, repair_now = iteration, False
            gstate = GuardState(iteration)      # the robot changed: the base flight no longer describes it
            repaired_done = True
            if not quiet:
                print(f"{seed:4d} repair before iteration {iteration}: re-trimmed, estimate x{repair_shrink:g}",
                      flush=True)
        if iteration > max_iterations:
            stop = f"no perch within {max_iterations} iterations"
            break
        tr, hover_trim = ps.fly(fs, trim, u_d if u_d.any() else None, seed, attempt, attempt_s,
                                gate.s_tau_gate_radps)
        summ = ps.summarise(tr)
        rec = ps.record_from_trace(tr, f"s{seed}-a{attempt}")
        meas = flight_data.measured_2d(rec, s.ref_xz, pr.dt_s)
        norm, acc, reason, action, pred = math.nan, False, "no perching segment", "", math.nan
        perched = summ["outcome"] == "perched"
        if meas is not None and not perched:
            start = dataclasses.replace(
                flight_data.start_conditions(rec, s.setpoint[0]),
                s_tau_max_radps=discard_s_tau_max(s.ilc_p.start_s_tau_max, s.modes_p.s_tau_gate_radps,
                                                  gate.s_tau_gate_radps))
            upd = pr.update(u_d, meas.t_ref_s, meas.x, meas.xdot, start)
            norm, acc, reason, pred = upd.delta_norm, upd.accepted, upd.reason, upd.predicted_norm
            if acc:
                dec = guard.decide(gstate, iteration, u_d, upd)
                u_d, gstate, action, reason = dec.u_next, dec.state, dec.action, dec.reason
        elif perched:
            reason = "perched"
        if hover_trim is not None:
            trim = hover_trim
        row = dict(seed=seed, attempt=attempt, iteration=iteration, max_x=summ["max_x"],
                   outcome=summ["outcome"], contact=summ["contact_kind"], contact_tilt=summ["contact_tilt"],
                   contact_vn=summ["contact_vn"], delta=norm, predicted=pred, accepted=acc, action=action,
                   reason=reason, repaired=repaired_done)
        rows.append(row)
        if not quiet:
            print(f"{seed:4d} {attempt:3d} {iteration:3d} {summ['max_x'] * 100:6.2f} {summ['outcome']:8s} "
                  f"{norm:6.2f} {pred:6.2f} {action:9s} {reason[:90]}", flush=True)
        attempt += 1
        in_iter += 1
        if perched and repair_after >= 0 and not repaired_done:
            # sec. 5.6: the hinges failed "just as the robot was close to a successful landing": a perch
            # before the repair iteration brings the repair forward; the campaign goes on after it
            perched_before, repair_now = iteration, True
            continue
        if perched:
            perched_at = iteration
            break
        if acc:
            iteration += 1
            in_iter = 0
        elif in_iter >= attempts_per_iteration:
            stop = f"{in_iter} attempts with iteration {iteration} and no accepted update"
            break
    return dict(seed=seed, perched_at=perched_at, attempts=attempt, stop=stop, rows=rows, trims=trims, hover=hover,
                repair_iteration=repair_iteration, perched_before_repair=perched_before)


def summary(results: list[dict], label: str, repair_after: int = -1) -> dict:
    its = [r["perched_at"] for r in results]
    ok = [i for i in its if i is not None]
    n = len(results)
    per_iter = {}
    for r in results:
        for row in r["rows"]:
            if math.isfinite(row["delta"]) and row["accepted"]:
                per_iter.setdefault(row["iteration"], {})[r["seed"]] = row["delta"]   # last flight of it
    med = {k: (float(np.median(list(v.values()))), len(v)) for k, v in sorted(per_iter.items())}
    out = dict(label=label, n=n, within8=sum(i <= 8 for i in ok), within12=sum(i <= 12 for i in ok),
               median_iterations=float(np.median([i if i is not None else math.inf for i in its])) if n else math.nan,
               perched_at=its, median_delta=med)
    if repair_after >= 0:
        after = [None if r["perched_at"] is None or r["repair_iteration"] is None
                 else r["perched_at"] - r["repair_iteration"] for r in results]
        out["repair_iteration"] = [r["repair_iteration"] for r in results]
        out["after_repair"] = after
        out["within4_after_repair"] = sum(a is not None and a <= 4 for a in after)
    return out


def print_summary(sm: dict) -> None:
    print(f"\n== {sm['label']}: {sm['n']} seeds; perched within 8 iterations {sm['within8']}/{sm['n']}, "
          f"within 12 {sm['within12']}/{sm['n']}; median iterations to perch {sm['median_iterations']:g}")
    print("   perched at iteration per seed:", sm["perched_at"])
    print("   median |delta| per iteration (seeds):",
          "  ".join(f"{k}: {v[0]:.2f} ({v[1]})" for k, v in sm["median_delta"].items()))
    if "after_repair" in sm:
        print(f"   repaired before iteration {sm['repair_iteration']}; iterations from the repair to the first "
              f"perch: {sm['after_repair']}; "
              f"within 4: {sm['within4_after_repair']}/{sm['n']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--max-iterations", type=int, default=12)
    ap.add_argument("--attempts-per-iteration", type=int, default=3)
    ap.add_argument("--attempt-s", type=float, default=None, help="longest attempt [s] (default: campaign.yaml's "
                    "attempt_timeout_s, hover gate wait + trajectory + fall)")
    ap.add_argument("--no-trim", action="store_true", help="no trimming: the attempts start from controller.yaml's "
                    "initial estimates")
    ap.add_argument("--no-thrust-trim", action="store_true", help="the first closed-loop flight starts from "
                    "controller.yaml's T_o_hat, not the open-loop flights' (as ./bee perch before SetMode.trim_t_o_mps2)")
    ap.add_argument("--trim-s", type=float, default=None, help="one closed-loop trimming flight [s] (default: "
                    "campaign.yaml's trim_flight_s)")
    ap.add_argument("--hover-s", type=float, default=0.0, help="a hover of this length after trimming, its RMS "
                    "reported (figure 8; 0: none)")
    ap.add_argument("--ilc", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--robot", default=None, help="robot preset file (default config/robot.yaml), "
                    "e.g. config/robots/paper.yaml")
    ap.add_argument("--robot-seed", type=int, default=None,
                    help="fly family robot N (config/robots/family.yaml spreads around --robot)")
    ap.add_argument("--repair-after", type=int, default=-1, help="repair before this iteration (-1: never)")
    ap.add_argument("--repair-shrink", type=float, default=1.0, help="U_d_hat scaled by this at the repair")
    ap.add_argument("--radius", action="store_true",
                    help="print the spectral radius of the gradient iteration with this model on the closed-loop F")
    ap.add_argument("--gate", action="append", default=[], metavar="KEY=VALUE",
                    help="override a hover_gate rule parameter of config/campaign.yaml, e.g. enabled=false (the "
                    "configured threshold for every robot)")
    ap.add_argument("--label", default="")
    ap.add_argument("--json", default=None, help="write rows and summary here")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    overrides = {}
    for item in args.ilc:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--ilc expects KEY=VALUE, got {item!r}")
        overrides[key] = yaml.safe_load(value)
    base = args.robot or str(ps.CFG / "robot.yaml")
    if args.robot_seed is not None:
        from bee_sim.robot_family import family_preset
        preset = family_preset(args.robot_seed, base, ps.CFG / "robots" / "family.yaml")
    else:
        preset = load_preset(base)
    s = ps.Setup(overrides, preset)
    s.trim_thrust = not args.no_thrust_trim
    gate_sets = {}
    for item in args.gate:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--gate expects KEY=VALUE, got {item!r}")
        gate_sets[key] = yaml.safe_load(value)
    if gate_sets:
        s.gate_rule = dataclasses.replace(s.gate_rule, **gate_sets)
    if args.trim_s is not None:
        s.campaign_p = dataclasses.replace(s.campaign_p, trim_flight_s=args.trim_s)
    bound = s.problem.convergence_bound()
    print(f"ILC grid {s.problem.n} x {s.problem.dt_s * 1e3:.1f} ms; {bound.text()}")
    if args.radius:
        plant = IlcProblem.from_reference(s.reference, dataclasses.replace(s.ilc_p, closed_loop=True))
        print(f"spectral radius of I - S F_model^T kappa F_closed-loop: {iteration_radius(s.problem, plant):.4f}")
    print("seed att  it maxX_cm outcome  |delta| pred  action    reason")
    w0 = time.perf_counter()
    attempt_s = s.campaign_p.attempt_timeout_s if args.attempt_s is None else args.attempt_s
    results = [campaign(s, seed, args.max_iterations, args.attempts_per_iteration, attempt_s, not args.no_trim,
                        args.repair_after, args.repair_shrink, args.quiet, args.hover_s) for seed in args.seeds]
    label = args.label or " ".join(args.ilc) or "default"
    sm = summary(results, label, args.repair_after)
    print_summary(sm)
    print(f"   wall time {time.perf_counter() - w0:.0f} s (machine shared)")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(summary=sm, results=results, args=vars(args)), indent=1,
                                              default=str))


if __name__ == "__main__":
    main()
