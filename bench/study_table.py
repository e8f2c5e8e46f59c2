"""Table and spread of ILC campaigns written by ``bench/ilc_study.py --json`` (one file per robot or seed).

    python bench/study_table.py RUN1.json RUN2.json ... [--label TEXT]

Per campaign (robot x seed): the robot's true offsets and TRUE torque margin (bee_sim.robot_family.true_margins; in brackets the
margin towards +pitch, which the perch needs),
the stack's margin after open-loop trimming, the true thrust-to-weight ratio at the rail (T/W,
bee_sim.actuation.max_thrust_n), whether trimming held a hover (closed-loop trimming flights: RMS per
flight, x = crashed), the hover RMS (``--hover-s``), the iteration it perched at, else the best |delta| and the
closest approach to the wall (X max of the truth) within the campaign, and what its attempts ended in:
  short = fell to the floor before reaching the wall; body = body or wing touched the wall first;
  slid = the pads touched and slid off; fast = too fast for the pads; pads = a pad attached and the perch failed.
Then the spread over the campaigns that trimmed: median / range of iterations to perch, share perched within 8
and 12. Markdown on stdout.
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import perch_study as ps  # noqa: E402


def _why(row: dict) -> str:
    c = row.get("contact") or ""
    if row["outcome"] == "perched":
        return "perched"
    if not c:
        return "short" if row["outcome"] == "crashed" else row["outcome"]
    if "too fast" in c:
        return "fast"
    if "sliding" in c or c.startswith("pads at"):
        return "slid"
    if "body/wing" in c:
        return "body"
    return "pads"


def _truth(args: dict) -> tuple[str, np.ndarray, float, float, float]:
    from bee_sim.actuation import max_thrust_n
    from bee_sim.plant import Plant
    from bee_sim.robot_family import family_preset, true_margins
    from bee_sim.robot_file import load_preset
    base = args.get("robot") or str(ps.CFG / "robot.yaml")
    rs = args.get("robot_seed")
    preset = family_preset(int(rs), base, ps.CFG / "robots" / "family.yaml") if rs not in (None, "None") \
        else load_preset(base)
    s = ps.Setup({}, preset)
    off = np.asarray(Plant(s.robot, s.wall, s.floor, ps.DT_S).true_offsets(s.track_p.mass_kg).torque_offset_n_m) * 1e6
    tm = true_margins(s.robot, s.mapper_p)
    name = f"r{rs}" if rs not in (None, "None") else {"robot": "default"}.get(Path(base).stem, Path(base).stem)
    tw = max_thrust_n(s.robot.true_calibration()) / (s.robot.mass_kg * s.robot.gravity_mps2)
    return name, off, (tm.smallest()[0] * 1e6 if tm.feasible else 0.0), (tm.plus[1] * 1e6 if tm.feasible else 0.0), tw


def rows_of(path: str) -> list[dict]:
    d = json.loads(Path(path).read_text())
    name, off, true_m, plus_pitch, tw = _truth(d["args"])
    out = []
    for r in d["results"]:
        trims = r.get("trims") or [{}]
        t0 = trims[0]
        flights = " ".join(f"{f['rms_cm']:.1f}{'' if f['outcome'] == 'hovered' else 'x'}" for f in t0.get("flights", []))
        deltas = [(row["delta"], row["iteration"]) for row in r["rows"] if math.isfinite(row["delta"])]
        best = min(deltas) if deltas else (math.nan, -1)
        why = collections.Counter(_why(row) for row in r["rows"] if row["outcome"] != "perched")
        hover = r.get("hover") or {}
        out.append(dict(robot=name, seed=r["seed"], off=off, true_margin=true_m, plus_pitch=plus_pitch, tw=tw,
                        stack_margin=(t0.get("margin_n_m") or math.nan) * 1e6, trimmed=bool(t0.get("trimmed")),
                        stop=r.get("stop", ""), flights=flights,
                        hover=(f"{hover['rms_cm']:.2f}" if hover["outcome"] == "hovered" else
                               f"crashed at {hover['sim_s']:.1f} s") if hover else "-",
                        perched_at=r["perched_at"], attempts=r["attempts"], best=best,
                        closest_cm=max((row["max_x"] for row in r["rows"]), default=math.nan) * 100, why=why))
    return out


def table(rows: list[dict]) -> str:
    lines = ["| robot | seed | true offsets roll / pitch / yaw [uNm] | true margin (+pitch) | stack margin | T/W | trimming "
             "flights RMS [cm] | hover RMS [cm] | perched at | best abs(delta) (it.) | X max [cm] | attempts ended |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        o = r["off"]
        if r["trimmed"]:
            trim = r["flights"]
        else:
            trim = ("refused" if r["stop"].startswith("refused") else "failed: " + r["flights"]) if r["stop"] else "-"
        res = str(r["perched_at"]) if r["perched_at"] is not None else ("-" if not r["trimmed"] else
                                                                     "refused" if r["stop"].startswith("perch refused")
                                                                     else "no")
        best = f"{r['best'][0]:.1f} ({r['best'][1]})" if math.isfinite(r["best"][0]) else "-"
        why = ", ".join(f"{k} {v}" for k, v in sorted(r["why"].items(), key=lambda kv: -kv[1])) or "-"
        lines.append(f"| {r['robot']} | {r['seed']} | {o[0]:+.2f} / {o[1]:+.2f} / {o[2]:+.2f} | {r['true_margin']:.2f} ({r['plus_pitch']:.2f}) | "
                     f"{r['stack_margin']:.2f} | {r['tw']:.2f} | {trim} | {r['hover']} | {res} | {best} | "
                     f"{r['closest_cm']:.1f} | {why} |")
    return "\n".join(lines)


def spread(rows: list[dict], label: str) -> str:
    n = len(rows)
    trimmed = [r for r in rows if r["trimmed"]]
    its = [r["perched_at"] for r in trimmed if r["perched_at"] is not None]
    refused = sum(r["stop"].startswith("refused") for r in rows)
    failed = sum(bool(r["stop"]) and not r["stop"].startswith("refused") and not r["trimmed"] for r in rows)
    perch_refused = sum(r["stop"].startswith("perch refused") for r in rows)
    med = lambda v: float(np.median(v)) if v else math.nan  # noqa: E731
    inf = [r["perched_at"] if r["perched_at"] is not None else math.inf for r in trimmed]
    hov = [float(r["hover"]) for r in trimmed if r["hover"] not in ("-",) and "crashed" not in r["hover"]]
    hov_crashed = sum("crashed" in r["hover"] for r in trimmed)
    return (f"**{label}**: {n} campaigns; refused {refused}, trimming failed {failed}, trimmed {len(trimmed)}; "
            f"of the trimmed: perch refused {perch_refused}, perched within 8 iterations {sum(i <= 8 for i in its)}/{len(trimmed)}, within 12 "
            f"{sum(i <= 12 for i in its)}/{len(trimmed)} ({100 * len(its) / max(1, len(trimmed)):.0f} %); iterations "
            f"to perch median {med(inf):g} (of the trimmed, no perch = inf), {med(its):g} of those that perched, "
            f"range {min(its) if its else '-'}-{max(its) if its else '-'}; hover RMS median {med(hov):.2f} cm "
            f"(range {min(hov, default=math.nan):.2f}-{max(hov, default=math.nan):.2f}), {hov_crashed} hover(s) crashed")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--label", default="campaigns")
    args = ap.parse_args()
    rows = [r for f in args.files for r in rows_of(f)]
    print(table(rows))
    print()
    print(spread(rows, args.label))


if __name__ == "__main__":
    main()
