"""ILC campaigns over seeds, in-process, one after the other in this process (bee_experiments.study.campaign, the
campaign of ``./bee study``, which runs many on Dask): the divergence guard, the paper's algorithm beside ours,
repair after iteration N (issue 14).

Per seed: the trimming of ``./bee perch`` (``bee_experiments.inprocess.trim_phase``: open-loop flights, the authority check,
closed-loop trimming flights, with config/campaign.yaml's settings; a refused robot or a failed trimming ends the
campaign with that reason), optionally a hover (``--hover-s``), then attempts until a perch or ``--max-iterations``: each attempt flies the
current estimate; a flight that passes the discard rule (sec. 4.4) gives an update, which the
divergence guard (``bee_ilc.ilc.DivergenceGuard``, ``--ilc guard=false`` to switch off) keeps, shortens
or reverts; every new estimate is a new iteration (sec. 5.6: iteration = version of U_d_hat). As
``./bee perch``: at most ``--attempts-per-iteration`` attempts with one estimate.

    python bench/ilc_study.py --seeds 0 1 2 ... [--max-iterations 12] [--ilc KEY=VALUE ...]
                              [--robot FILE] [--robot-seed N] [--repair-after N [--repair-shrink F]]
                              [--hover-s 10] [--no-trim] [--json OUT]
    python bench/study_table.py OUT ...       # the table of ./bee study from those files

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
import dataclasses
import json
import time
from pathlib import Path

import yaml

from bee_experiments import study
from bee_ilc.ilc import IlcProblem, iteration_radius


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
    ap.add_argument("--no-perch-check", action="store_true", help="fly the perch even when the drive cannot give "
                    "the reference's pitch torque need (campaign.perch_min_need_share = 0)")
    ap.add_argument("--trim-s", type=float, default=None, help="one closed-loop trimming flight [s] (default: "
                    "campaign.yaml's trim_flight_s)")
    ap.add_argument("--hover-s", type=float, default=0.0, help="a hover of this length after trimming, its RMS "
                    "reported (figure 8; 0: none)")
    ap.add_argument("--ilc", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--gate", action="append", default=[], metavar="KEY=VALUE",
                    help="override a hover_gate rule parameter of config/campaign.yaml, e.g. enabled=false (the "
                    "configured threshold for every robot)")
    ap.add_argument("--robot", default="default", help="robot preset: config/robots/NAME.yaml or a file "
                    "(default: default), e.g. config/robots/paper.yaml")
    ap.add_argument("--robot-seed", type=int, default=None,
                    help="fly family robot N (config/robots/family.yaml spreads around --robot)")
    ap.add_argument("--repair-after", type=int, default=-1, help="repair before this iteration (-1: never)")
    ap.add_argument("--repair-shrink", type=float, default=1.0, help="U_d_hat scaled by this at the repair")
    ap.add_argument("--radius", action="store_true",
                    help="print the spectral radius of the gradient iteration with this model on the closed-loop F")
    ap.add_argument("--label", default="")
    ap.add_argument("--json", default=None, help="write the campaigns here (bench/study_table.py reads it)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    def key_values(items: list[str], option: str) -> dict:
        out = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep:
                ap.error(f"{option} expects KEY=VALUE, got {item!r}")
            out[key] = yaml.safe_load(value)
        return out
    overrides = key_values(args.ilc, "--ilc")
    gate_sets = key_values(args.gate, "--gate")
    label = args.label or "_".join(args.ilc) or "ours"
    specs = [study.CampaignSpec(setting=label, ilc=tuple(sorted(overrides.items())), robot=args.robot,
                                robot_seed=args.robot_seed, seed=seed, max_iterations=args.max_iterations,
                                attempts_per_iteration=args.attempts_per_iteration, attempt_s=args.attempt_s,
                                trim=not args.no_trim, trim_s=args.trim_s, hover_s=args.hover_s,
                                repair_after=args.repair_after, repair_shrink=args.repair_shrink,
                                thrust_trim=not args.no_thrust_trim, perch_check=not args.no_perch_check,
                                gate=tuple(sorted(gate_sets.items())))
             for seed in args.seeds]
    s = study.setup_of(specs[0])
    print(f"ILC grid {s.problem.n} x {s.problem.dt_s * 1e3:.1f} ms; {s.problem.convergence_bound().text()}")
    if args.radius:
        plant = IlcProblem.from_reference(s.reference, dataclasses.replace(s.ilc_p, closed_loop=True))
        print(f"spectral radius of I - S F_model^T kappa F_closed-loop: {iteration_radius(s.problem, plant):.4f}")
    print("seed att  it maxX_cm outcome  |delta| pred  lim%  action    reason")
    w0 = time.perf_counter()
    docs = [study.run_campaign(spec, quiet=args.quiet) for spec in specs]
    rows = [study.campaign_row(d) for d in docs]
    groups = study.groups_of(rows)
    print()
    print(study.markdown(rows, groups))
    print("   perched at iteration per seed:", [r["perched_at"] for r in rows])
    if args.repair_after >= 0:
        rep = [d["result"]["repair_iteration"] for d in docs]
        after = [None if d["result"]["perched_at"] is None or d["result"]["repair_iteration"] is None
                 else d["result"]["perched_at"] - d["result"]["repair_iteration"] for d in docs]
        print(f"   repaired before iteration {rep}; iterations from the repair to the first perch: {after}; "
              f"within 4: {sum(a is not None and a <= 4 for a in after)}/{len(after)}")
    print(f"   wall time {time.perf_counter() - w0:.0f} s (machine shared)")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(campaigns=docs), indent=1))


if __name__ == "__main__":
    main()
