"""``./bee study``: ILC campaigns over seeds x robots x settings, in-process, on Dask distributed.

A campaign (``campaign``) is ``./bee perch``'s in-process twin (bee_experiments.inprocess): the trimming phase
(open-loop flights, the authority check, closed-loop trimming flights; a refused robot or a failed trimming ends
the campaign with that reason), optionally a hover, then attempts until a perch or ``max_iterations``: each
attempt flies the current estimate; a flight that passes the discard rule (sec. 4.4) gives an update, which the
divergence guard (``bee_ilc.ilc.DivergenceGuard``) keeps, shortens or reverts; every new estimate is a new
iteration (sec. 5.6: iteration = version of U_d_hat); at most ``attempts_per_iteration`` attempts with one
estimate. Optionally a repair (sec. 5.6) before iteration N. Deterministic for a spec.

A study (``run_study``) submits each campaign not yet finished as one task to a Dask cluster (a LocalCluster of
N single-threaded worker processes, or ``--scheduler ADDRESS``), writes each finished campaign atomically to
``OUT/campaigns/<key>.json`` (a resumed study skips those), then the table (``table.md``, ``table.json``) and the
plots (``success.png``: share perched by iteration; ``iterations.png``: iterations to perch per campaign).
"""
from __future__ import annotations

import argparse
import collections
import copy
import dataclasses
import hashlib
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from bee_common.atomic_io import atomic_write_bytes, atomic_write_text
from bee_common.config import config_dir

CFG = config_dir()
STUDY_YAML = CFG / "study.yaml"
FAMILY_YAML = CFG / "robots" / "family.yaml"


class StudyError(ValueError):
    """A study that cannot start or finish (bad arguments, failed campaigns): one line for the user."""


# ---------------------------------------------------------------- what one campaign is

@dataclasses.dataclass(frozen=True)
class CampaignSpec:
    """One campaign: ILC setting x robot (preset, family member) x noise seed, with the campaign's bounds."""
    setting: str                                   # label of the ILC setting
    ilc: tuple = ()                                # ((key, value), ...) overrides of config/ilc.yaml's group ilc
    robot: str = "default"                         # preset: config/robots/NAME.yaml, or a file path
    robot_seed: int | None = None                  # family member N around the preset (None: the preset itself)
    seed: int = 1                                  # noise seed of every flight (bee_experiments.seeds)
    max_iterations: int = 12
    attempts_per_iteration: int = 3
    attempt_s: float | None = None                 # None: campaign.yaml's attempt_timeout_s
    trim: bool = True                              # ./bee perch's trimming phase first
    trim_s: float | None = None                    # one closed-loop trimming flight (None: campaign.yaml's)
    hover_s: float = 0.0                           # a hover after the trimming, its RMS reported (0: none)
    repair_after: int = -1                         # sec. 5.6 repair before this iteration (-1: never)
    repair_shrink: float = 1.0
    thrust_trim: bool = True                       # the open-loop flights' T_o_hat to the first closed-loop flight
    perch_check: bool = True                       # the perch refusal after trimming (campaign.perch_min_need_share)
    gate: tuple = ()                               # (key, value) overrides of campaign.yaml's hover_gate rule

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["ilc"] = {k: v for k, v in self.ilc}
        d["gate"] = {k: v for k, v in self.gate}
        if not d["gate"]:
            del d["gate"]          # the key of a spec without gate overrides is what it was before the field
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "CampaignSpec":
        d = dict(d)
        d["ilc"] = tuple(sorted(d.get("ilc", {}).items()))
        d["gate"] = tuple(sorted(d.get("gate", {}).items()))
        return cls(**d)

    @property
    def robot_name(self) -> str:
        stem = Path(self.robot).stem if self.robot.endswith((".yaml", ".yml")) else self.robot
        return stem if self.robot_seed is None else f"{stem}-r{self.robot_seed}"

    def key(self) -> str:
        """File name of the campaign: readable part + a hash of the whole spec (another bound = another file)."""
        h = hashlib.sha256(json.dumps(self.as_dict(), sort_keys=True).encode()).hexdigest()[:10]
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{self.setting}__{self.robot_name}__s{self.seed}") + "__" + h


def robot_path(robot: str) -> Path:
    """A preset name (config/robots/NAME.yaml) or a file (absolute, or relative to the current directory or to
    the config root's parent)."""
    if not robot.endswith((".yaml", ".yml")) and "/" not in robot:
        return CFG / "robots" / f"{robot}.yaml"
    p = Path(robot)
    if p.is_absolute() or p.exists():
        return p
    return CFG.parent / p


def preset_of(spec: CampaignSpec):
    from bee_sim.robot_file import load_preset
    base = robot_path(spec.robot)
    if spec.robot_seed is None:
        return load_preset(base)
    from bee_sim.robot_family import family_preset
    return family_preset(spec.robot_seed, str(base), FAMILY_YAML)


def setup_of(spec: CampaignSpec):
    from bee_experiments import inprocess as ip
    s = ip.Setup(dict(spec.ilc), preset_of(spec))
    s.trim_thrust = spec.thrust_trim
    if not spec.perch_check:
        s.campaign_p = dataclasses.replace(s.campaign_p, perch_min_need_share=0.0)
    if spec.trim_s is not None:
        s.campaign_p = dataclasses.replace(s.campaign_p, trim_flight_s=spec.trim_s)
    if spec.gate:
        from bee_common.schema import from_mapping
        from bee_control.hover_gate import HoverGateRuleParams
        s.gate_rule = from_mapping(HoverGateRuleParams, {**dataclasses.asdict(s.gate_rule), **dict(spec.gate)},
                                   prefix="hover_gate.")
    return s


# ---------------------------------------------------------------- the campaign (in-process)

def repaired(s, seed: int):
    """A copy of the setup whose robot is repaired (sec. 5.6) with the campaign's repair seed."""
    from bee_experiments.inprocess import DT_S
    from bee_experiments.seeds import flight_seed
    from bee_sim.plant import Plant
    plant = Plant(s.robot, s.wall, s.floor, DT_S)
    r = copy.copy(s)
    r.robot = plant.apply_repair(np.random.default_rng(flight_seed(seed, "repair")))
    return r


def _trim_summary(ph, gate=None) -> dict:
    if ph is None:
        return dict(trimmed=False, stop="not trimmed (--no-trim)", flights=[], margin_n_m=math.nan)
    g = dict(gate_radps=gate.s_tau_gate_radps if gate else math.nan,
             gate_derived_radps=gate.derived_radps if gate else math.nan, gate_basis=gate.basis if gate else "")
    return dict(trimmed=not ph.stop or ph.stop.startswith("perch refused"), stop=ph.stop, margin_n_m=ph.margin_n_m,
                flights=ph.flights, perch_share=ph.perch_share, perch_authority=ph.perch_authority,
                tau_uNm=[v * 1e6 for v in ph.trim.tau_o_n_m], t_o_mps2=ph.trim.t_o_mps2,
                open_loop_usable=sum(r is not None for r in ph.open_loop), **g)


def limited_in_perch(tr, window_steps: int | None = None) -> dict:
    """The mapper's limits in the perching segment of a flight (windows whose controller state is 'perching'):
    share of samples limited, share of windows with the rail / amplitude / bias / torque bit."""
    from bee_control.mapper import LIMIT_AMPLITUDE, LIMIT_BIAS, LIMIT_RAIL, LIMIT_TORQUE
    from bee_experiments.inprocess import WINDOW_STEPS
    window_steps = WINDOW_STEPS if window_steps is None else window_steps
    sel = [i for i, why in enumerate(tr.mode_reason) if why == "perching"]
    if not sel:
        return dict(limited=math.nan, rail=math.nan, amplitude=math.nan, bias=math.nan, torque=math.nan)
    fl = [tr.limit_flags[i] for i in sel]
    share = lambda bit: sum(1 for f in fl if f & bit) / len(fl)   # noqa: E731
    return dict(limited=sum(tr.limit_hits[i] for i in sel) / (len(sel) * window_steps), rail=share(LIMIT_RAIL),
                amplitude=share(LIMIT_AMPLITUDE), bias=share(LIMIT_BIAS), torque=share(LIMIT_TORQUE))


def campaign(s, seed: int, max_iterations: int, attempts_per_iteration: int, attempt_s: float,
             trim: bool = True, repair_after: int = -1, repair_shrink: float = 1.0, quiet: bool = False,
             hover_s: float = 0.0) -> dict:
    """Trimming as ./bee perch (inprocess.trim_phase), then attempts and ILC updates; with ``hover_s`` a hover
    of that length after the trimming (RMS from campaign.rms_from_s, figure 8). ``s``: an inprocess.Setup."""
    from bee_control.hover_gate import discard_s_tau_max
    from bee_experiments import inprocess as ip
    from bee_experiments.seeds import flight_seed
    from bee_ilc import flight_data
    from bee_ilc.ilc import DivergenceGuard, GuardState
    pr = s.problem
    guard = DivergenceGuard(pr)
    gstate = GuardState()
    u_d = np.zeros((pr.n, 2))
    ph = ip.trim_phase(s, seed, quiet=quiet) if trim else None
    gate = ip.hover_gate(s, ph)                  # the hover gate's |S_tau| threshold from the trimming flights
    trims = [_trim_summary(ph, gate)]
    if not quiet and ph is not None and not ph.stop:
        print(f"{seed:4d} hover gate: {gate.basis}", flush=True)
    hover = None
    if ph is not None and ph.stop:
        return dict(seed=seed, perched_at=None, attempts=0, stop=ph.stop, rows=[], trims=trims, hover=None,
                    repair_iteration=None, perched_before_repair=None)
    trim = ph.trim if ph is not None else s.trim0
    if hover_s > 0.0:
        _, h = ip.hover_flight(s, trim, hover_s, flight_seed(seed, "flight", 0), s.campaign_p.rms_from_s)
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
            ph = ip.trim_phase(fs, seed, trim, ph, quiet)      # as ./bee perch after a repair
            gate = ip.hover_gate(s, ph)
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
        tr, hover_trim = ip.fly(fs, trim, u_d if u_d.any() else None, seed, attempt, attempt_s,
                                gate.s_tau_gate_radps)
        summ = ip.summarise(tr)
        rec = ip.record_from_trace(tr, f"s{seed}-a{attempt}")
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
                   reason=reason, repaired=repaired_done, mapper=limited_in_perch(tr))
        rows.append(row)
        if not quiet:
            print(f"{seed:4d} {attempt:3d} {iteration:3d} {summ['max_x'] * 100:6.2f} {summ['outcome']:8s} "
                  f"{norm:6.2f} {pred:6.2f} {row['mapper']['limited'] * 100:5.0f} {action:9s} {reason[:80]}",
                  flush=True)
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


def robot_truth(s) -> dict:
    """The robot's true offsets, TRUE torque margin (bee_sim.robot_family.true_margins; plus_pitch: towards +pitch,
    which the perch needs) and thrust-to-weight ratio at the rail."""
    from bee_experiments.inprocess import DT_S
    from bee_sim.actuation import max_thrust_n
    from bee_sim.plant import Plant
    from bee_sim.robot_family import true_margins
    off = np.asarray(Plant(s.robot, s.wall, s.floor, DT_S).true_offsets(s.track_p.mass_kg).torque_offset_n_m) * 1e6
    tm = true_margins(s.robot, s.mapper_p)
    tw = max_thrust_n(s.robot.true_calibration()) / (s.robot.mass_kg * s.robot.gravity_mps2)
    return dict(offsets_uNm=[float(v) for v in off], true_margin_uNm=float(tm.smallest()[0] * 1e6) if tm.feasible
                else 0.0, plus_pitch_uNm=float(tm.plus[1] * 1e6) if tm.feasible else 0.0, thrust_to_weight=float(tw))


def _plain(x):
    """JSON-able copy (numpy scalars and arrays to Python; NaN stays NaN, as Python's json writes it)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x


def run_campaign(spec: CampaignSpec, quiet: bool = True) -> dict:
    """One campaign, in this process (a Dask task runs exactly this): {spec, key, truth, result, cpu_s, wall_s}."""
    w0, c0 = time.perf_counter(), time.process_time()
    s = setup_of(spec)
    attempt_s = s.campaign_p.attempt_timeout_s if spec.attempt_s is None else spec.attempt_s
    result = campaign(s, spec.seed, spec.max_iterations, spec.attempts_per_iteration, attempt_s, spec.trim,
                      spec.repair_after, spec.repair_shrink, quiet, spec.hover_s)
    return _plain(dict(spec=spec.as_dict(), key=spec.key(), truth=robot_truth(s), result=result,
                       cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - w0))


# ---------------------------------------------------------------- the table

def _why(row: dict) -> str:
    """What an attempt ended in: short = fell to the floor before reaching the wall; body = body or wing touched
    the wall first; slid = the pads touched and slid off; fast = too fast for the pads; pads = a pad attached and
    the perch failed."""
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


def campaign_row(doc: dict) -> dict:
    """The table's row of one campaign (deterministic: no timing in it)."""
    spec, r, truth = doc["spec"], doc["result"], doc["truth"]
    t0 = (r.get("trims") or [{}])[0]
    deltas = [(row["delta"], row["iteration"]) for row in r["rows"] if math.isfinite(row["delta"])]
    best = min(deltas) if deltas else (math.nan, -1)
    why = collections.Counter(_why(row) for row in r["rows"] if row["outcome"] != "perched")
    hover = r.get("hover") or {}
    per_iter = {}
    for row in r["rows"]:
        if math.isfinite(row["delta"]) and row["accepted"]:
            per_iter[row["iteration"]] = row["delta"]            # the last flight of an iteration
    stop = r.get("stop", "")
    return dict(key=doc["key"], setting=spec["setting"], robot=spec["robot"], robot_seed=spec["robot_seed"],
                robot_name=CampaignSpec.from_dict(spec).robot_name, seed=spec["seed"],
                offsets_uNm=truth["offsets_uNm"], true_margin_uNm=truth["true_margin_uNm"],
                plus_pitch_uNm=truth["plus_pitch_uNm"], thrust_to_weight=truth["thrust_to_weight"],
                stack_margin_uNm=(t0.get("margin_n_m") if t0.get("margin_n_m") is not None else math.nan) * 1e6,
                trimmed=bool(t0.get("trimmed")) or not spec["trim"], refused=stop.startswith("refused"), stop=stop,
                perch_refused=stop.startswith("perch refused"), perch_share=t0.get("perch_share", math.nan),
                trim_flights=[[f["rms_cm"], f["outcome"]] for f in t0.get("flights", [])],
                hover_rms_cm=hover.get("rms_cm") if hover.get("outcome") == "hovered" else None,
                hover_outcome=hover.get("outcome"), perched_at=r["perched_at"], attempts=r["attempts"],
                best_delta=best[0], best_delta_iteration=best[1],
                x_max_cm=max((row["max_x"] for row in r["rows"]), default=math.nan) * 100,
                ended=dict(sorted(why.items())), delta_per_iteration={str(k): v for k, v in sorted(per_iter.items())})


def _med(v) -> float:
    return float(np.median(v)) if len(v) else math.nan


def group_summary(rows: list[dict], setting: str, robot: str) -> dict:
    """Per setting x robot preset: the campaigns' success within 8 and 12 iterations (of those that trimmed;
    refused and failed trimmings counted apart), median iterations to perch (no perch = inf), median |delta|
    per iteration (over the campaigns that reached it)."""
    n = len(rows)
    trimmed = [r for r in rows if r["trimmed"]]
    its = [r["perched_at"] for r in trimmed]
    ok = [i for i in its if i is not None]
    per_iter: dict[int, list] = {}
    for r in trimmed:
        for k, v in r["delta_per_iteration"].items():
            per_iter.setdefault(int(k), []).append(v)
    return dict(setting=setting, robot=robot, n=n, refused=sum(r["refused"] for r in rows),
                perch_refused=sum(r.get("perch_refused", False) for r in rows),
                trim_failed=sum(not r["trimmed"] and not r["refused"] for r in rows), trimmed=len(trimmed),
                within8=sum(i <= 8 for i in ok), within12=sum(i <= 12 for i in ok),
                median_iterations=_med([i if i is not None else math.inf for i in its]),
                median_iterations_perched=_med(ok), perched_at=its,
                median_delta={str(k): [_med(v), len(v)] for k, v in sorted(per_iter.items())})


def groups_of(rows: list[dict]) -> list[dict]:
    order = list(dict.fromkeys((r["setting"], r["robot"]) for r in rows))
    return [group_summary([r for r in rows if (r["setting"], r["robot"]) == g], *g) for g in order]


def _f(v, fmt: str = ".2f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def markdown(rows: list[dict], groups: list[dict]) -> str:
    out = ["| setting | robot | campaigns | refused | trimming failed | perch refused | perched within 8 | within 12 | "
           "median iterations to perch | median abs(delta) at iteration 0, 1, 2, ... (campaigns) |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for g in groups:
        med = "inf" if g["median_iterations"] == math.inf else _f(g["median_iterations"], "g")
        md = ", ".join(f"{v[0]:.2f} ({v[1]})" for v in g["median_delta"].values()) or "-"
        out.append(f"| {g['setting']} | {g['robot']} | {g['n']} | {g['refused']} | {g['trim_failed']} | "
                   f"{g.get('perch_refused', 0)} | {g['within8']}/{g['trimmed']} | {g['within12']}/{g['trimmed']} | {med} | {md} |")
    out += ["", "| setting | robot | seed | true offsets roll / pitch / yaw [uNm] | true margin (+pitch) [uNm] | "
            "stack margin | T/W | trimming flights RMS [cm] | hover RMS [cm] | perched at | best abs(delta) (it.) | "
            "X max [cm] | attempts ended |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        o = r["offsets_uNm"]
        flights = " ".join(f"{rms:.1f}{'' if oc == 'hovered' else 'x'}" for rms, oc in r["trim_flights"])
        trim = flights if r["trimmed"] else ("refused" if r["refused"] else "failed: " + flights)
        hover = _f(r["hover_rms_cm"]) if r["hover_outcome"] != "crashed" else "crashed"
        res = str(r["perched_at"]) if r["perched_at"] is not None else (
            "refused" if r.get("perch_refused") else "no" if r["trimmed"] else "-")
        best = f"{r['best_delta']:.1f} ({r['best_delta_iteration']})" if math.isfinite(r["best_delta"]) else "-"
        why = ", ".join(f"{k} {v}" for k, v in sorted(r["ended"].items(), key=lambda kv: -kv[1])) or "-"
        out.append(f"| {r['setting']} | {r['robot_name']} | {r['seed']} | {o[0]:+.2f} / {o[1]:+.2f} / {o[2]:+.2f} | "
                   f"{r['true_margin_uNm']:.2f} ({r['plus_pitch_uNm']:.2f}) | {_f(r['stack_margin_uNm'])} | "
                   f"{r['thrust_to_weight']:.2f} | {trim or '-'} | {hover} | {res} | {best} | {_f(r['x_max_cm'], '.1f')} "
                   f"| {why} |")
    return "\n".join(out) + "\n"


def plots(rows: list[dict], groups: list[dict], out: Path, max_iterations: int) -> list[Path]:
    """success.png: share of the trimmed campaigns perched by iteration k, per setting x robot;
    iterations.png: iterations to perch per campaign (no perch drawn above the limit)."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    written = []
    ks = np.arange(0, max_iterations + 1)
    fig, ax = plt.subplots(figsize=(6, 4))
    for g in groups:
        its = [i for i in g["perched_at"] if i is not None]
        share = [sum(i <= k for i in its) / max(1, g["trimmed"]) for k in ks]
        ax.step(ks, share, where="post", label=f"{g['setting']}, {g['robot']} ({g['trimmed']})")
    ax.set_xlabel("iteration")
    ax.set_ylabel("share perched (of the trimmed campaigns)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "success.png", io))
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for gi, g in enumerate(groups):
        its = [i if i is not None else max_iterations + 1 for i in g["perched_at"]]
        jitter = np.linspace(-0.15, 0.15, len(its)) if len(its) > 1 else np.zeros(len(its))
        ax.plot(gi + jitter, its, "o", alpha=0.7)
    ax.axhline(max_iterations + 0.5, color="0.5", lw=0.8)
    ax.set_xticks(range(len(groups)), [f"{g['setting']}\n{g['robot']}" for g in groups], fontsize=8)
    ax.set_ylabel(f"iterations to perch ({max_iterations + 1} = none)")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    written.append(_save(fig, out / "iterations.png", io))
    plt.close(fig)
    return written


def _save(fig, path: Path, io) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())
    return path


def write_table(docs: list[dict], out: Path, max_iterations: int) -> tuple[list[dict], list[dict]]:
    rows = [campaign_row(d) for d in docs]
    groups = groups_of(rows)
    atomic_write_text(out / "table.md", markdown(rows, groups))
    atomic_write_text(out / "table.json", json.dumps(dict(groups=groups, campaigns=rows), indent=1))
    plots(rows, groups, out, max_iterations)
    return rows, groups


# ---------------------------------------------------------------- the study (Dask)

def campaign_path(out: Path, spec: CampaignSpec) -> Path:
    return out / "campaigns" / f"{spec.key()}.json"


def load_finished(out: Path, spec: CampaignSpec) -> dict | None:
    """The finished campaign's document, or None (absent; unreadable or of another spec: run again)."""
    p = campaign_path(out, spec)
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return doc if doc.get("spec") == json.loads(json.dumps(spec.as_dict())) else None


def _client(scheduler: str | None, workers: int):
    from dask.distributed import Client, LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout="30s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise StudyError(f"--scheduler {scheduler}: cannot connect ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    # no dashboard; the scheduler's HTTP routes (health, metrics) on a free port, not 8787 (other clusters)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           scheduler_port=0, scheduler_kwargs=dict(dashboard_address=":0"), silence_logs=40)
    return Client(cluster), cluster


def run_study(specs: list[CampaignSpec], out: Path, scheduler: str | None = None, workers: int = 2,
              serial: bool = False, say=print) -> dict:
    """Run the campaigns not yet finished (one Dask task each, or in this process with ``serial``), write each
    as it finishes, then the table and plots. {docs, rows, groups, ran: [keys], skipped: [keys]}."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "campaigns").mkdir(exist_ok=True)
    done = {s.key(): d for s in specs if (d := load_finished(out, s)) is not None}
    pending = [s for s in specs if s.key() not in done]
    say(f"./bee study: {len(specs)} campaigns, {len(done)} finished before, {len(pending)} to run"
        + ("" if not pending else " in this process" if serial else
           f" on {scheduler}" if scheduler else f" on a local cluster of {workers} workers"))
    failed = []

    def keep(spec: CampaignSpec, doc: dict) -> None:
        atomic_write_text(campaign_path(out, spec), json.dumps(doc, indent=1))
        done[spec.key()] = doc
        r = doc["result"]
        say(f"  [{len(done)}/{len(specs)}] {spec.setting} {spec.robot_name} seed {spec.seed}: "
            + (f"perched at iteration {r['perched_at']}" if r["perched_at"] is not None else r["stop"])
            + f" ({doc['cpu_s']:.0f} s CPU)")

    if pending and serial:
        for spec in pending:
            keep(spec, run_campaign(spec))
    elif pending:
        from dask.distributed import as_completed
        client, cluster = _client(scheduler, workers)
        try:
            futs = {client.submit(run_campaign, spec, key=f"campaign-{spec.key()}", pure=False): spec
                    for spec in pending}
            for fut in as_completed(futs):
                spec = futs[fut]
                try:
                    keep(spec, fut.result())
                except Exception as exc:          # noqa: BLE001 - one campaign's failure is reported, the rest go on
                    failed.append((spec, exc))
                    say(f"  {spec.setting} {spec.robot_name} seed {spec.seed}: failed: {type(exc).__name__}: {exc}")
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    if failed:
        spec, exc = failed[0]
        raise StudyError(f"{len(failed)} of {len(pending)} campaigns failed (first: {spec.key()}: "
                         f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                         f"the finished ones are kept: run the same command again to retry")
    docs = [done[s.key()] for s in specs]
    rows, groups = write_table(docs, out, max(s.max_iterations for s in specs))
    return dict(docs=docs, rows=rows, groups=groups, ran=[s.key() for s in pending],
                skipped=[s.key() for s in specs if s not in pending])


# ---------------------------------------------------------------- command line

def _ints(text: str) -> list[int | None]:
    """'0-9', '0,3,5', '1', 'none' (robot seeds: the preset itself)."""
    out: list[int | None] = []
    for part in text.split(","):
        part = part.strip()
        if part.lower() == "none":
            out.append(None)
            continue
        m = re.fullmatch(r"(-?\d+)(?:-(\d+))?", part)
        if not m:
            raise argparse.ArgumentTypeError(f"expected N, N-M, a comma list of those or none, got {text!r}")
        a, b = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if b < a:
            raise argparse.ArgumentTypeError(f"empty range {part!r}")
        out.extend(range(a, b + 1))
    return out


def named_settings() -> dict:
    return dict((yaml.safe_load(STUDY_YAML.read_text()) or {}).get("study", {}).get("settings", {}) or {})


def parse_setting(text: str, named: dict) -> tuple[str, dict]:
    """NAME (config/study.yaml) or LABEL:KEY=VALUE,KEY=VALUE (on top of NAME's when LABEL is one)."""
    label, sep, rest = text.partition(":")
    if not label or not re.fullmatch(r"[A-Za-z0-9_.-]+", label):
        raise StudyError(f"--setting {text!r}: the label must be letters, digits, _ . -")
    over = dict(named.get(label, {}))
    if not sep and label not in named:
        raise StudyError(f"--setting {label!r}: not in config/study.yaml ({', '.join(named) or 'none'}); "
                         f"give its overrides as {label}:KEY=VALUE,...")
    for item in filter(None, rest.split(",")):
        k, eq, v = item.partition("=")
        if not eq or not k:
            raise StudyError(f"--setting {text!r}: expected KEY=VALUE, got {item!r}")
        over[k.strip()] = yaml.safe_load(v)
    _check_ilc(label, over)
    return label, over


def _check_ilc(label: str, over: dict) -> None:
    """The overrides as the ILC server would take them (bad key or value: one line naming it)."""
    from bee_common.schema import from_mapping
    from bee_experiments.inprocess import _group
    from bee_ilc.ilc import IlcParams
    try:
        from_mapping(IlcParams, {**_group("ilc.yaml", "ilc_server", "ilc"), **over})
    except Exception as exc:    # noqa: BLE001 - the schema's message names the parameter
        raise StudyError(f"--setting {label}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (--help for the options)\n")


def parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="./bee study", description=__doc__.split("\n\n")[0].split(": ", 1)[1],
                 epilog="Example (the README's ablation): ./bee study --out runs/ablation --setting paper "
                        "--setting ours --robot default --robot paper --robot-seeds 0-9 --seeds 1 --workers 2. "
                        "On a cluster: --scheduler tcp://HOST:8786 (README, 'Studies on a cluster').")
    ap.add_argument("--out", required=True, help="study folder: campaigns/*.json, table.md, table.json, *.png; "
                    "an existing one is resumed (finished campaigns are not run again)")
    ap.add_argument("--setting", action="append", default=[], metavar="NAME[:KEY=VALUE,...]",
                    help="an ILC setting (repeatable): a name of config/study.yaml (ours, paper) and/or "
                         "overrides of config/ilc.yaml, e.g. paper-k1:step_method=gradient,kappa_gain=1 "
                         "(default: ours)")
    ap.add_argument("--robot", action="append", default=[], metavar="NAME|FILE",
                    help="robot preset (repeatable): config/robots/NAME.yaml (default, paper) or a file "
                         "(default: default)")
    ap.add_argument("--robot-seeds", type=_ints, default=[None], metavar="N-M|N,M|none",
                    help="family members around each preset (config/robots/family.yaml); none = the preset "
                         "itself (default none)")
    ap.add_argument("--seeds", type=_ints, default=[1], metavar="N-M|N,M", help="noise seeds (default 1)")
    ap.add_argument("--max-iterations", type=int, default=12)
    ap.add_argument("--attempts-per-iteration", type=int, default=3)
    ap.add_argument("--attempt-s", type=float, default=None,
                    help="longest attempt [s] (default: config/campaign.yaml's attempt_timeout_s)")
    ap.add_argument("--trim-s", type=float, default=None,
                    help="one closed-loop trimming flight [s] (default: config/campaign.yaml's trim_flight_s)")
    ap.add_argument("--no-trim", action="store_true", help="no trimming phase: attempts start from "
                    "controller.yaml's initial estimates")
    ap.add_argument("--hover-s", type=float, default=0.0, help="a hover after trimming, its RMS in the table")
    ap.add_argument("--repair-after", type=int, default=-1, help="sec. 5.6 repair before this iteration (-1: never)")
    ap.add_argument("--repair-shrink", type=float, default=1.0, help="U_d_hat scaled by this at the repair")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, help="local cluster of N worker processes, one thread "
                       "each (default 2)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="a running Dask scheduler (tcp://HOST:PORT) instead of a local cluster")
    where.add_argument("--serial", action="store_true", help="no cluster: the campaigns one after the other in "
                       "this process")
    return ap


def specs_of(args) -> list[CampaignSpec]:
    named = named_settings()
    settings = [parse_setting(t, named) for t in (args.setting or ["ours"])]
    if len({label for label, _ in settings}) != len(settings):
        raise StudyError("--setting: two settings with one label")
    robots = args.robot or ["default"]
    for r in robots:
        if not robot_path(r).is_file():
            raise StudyError(f"--robot {r}: no such preset or file ({robot_path(r)})")
    for name, v, lo in (("--max-iterations", args.max_iterations, 0),
                        ("--attempts-per-iteration", args.attempts_per_iteration, 1),
                        ("--workers", 2 if args.workers is None else args.workers, 1)):
        if v < lo:
            raise StudyError(f"{name} {v}: must be >= {lo}")
    for name, v in (("--attempt-s", args.attempt_s), ("--trim-s", args.trim_s)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise StudyError(f"{name} {v}: must be a positive number of seconds")
    if not (math.isfinite(args.hover_s) and args.hover_s >= 0):
        raise StudyError(f"--hover-s {args.hover_s}: must be >= 0")
    if any(s is None or s < 0 for s in args.seeds):
        raise StudyError("--seeds: non-negative integers")
    return [CampaignSpec(setting=label, ilc=tuple(sorted(over.items())), robot=robot, robot_seed=rs, seed=seed,
                         max_iterations=args.max_iterations, attempts_per_iteration=args.attempts_per_iteration,
                         attempt_s=args.attempt_s, trim=not args.no_trim, trim_s=args.trim_s, hover_s=args.hover_s,
                         repair_after=args.repair_after, repair_shrink=args.repair_shrink)
            for label, over in settings for robot in robots for rs in args.robot_seeds for seed in args.seeds]


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        specs = specs_of(args)
        w0 = time.perf_counter()
        res = run_study(specs, Path(args.out), args.scheduler, 2 if args.workers is None else args.workers,
                        args.serial)
    except StudyError as exc:
        print(f"./bee study: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    print((out / "table.md").read_text().split("\n\n")[0])
    cpu = sum(d["cpu_s"] for d in res["docs"] if d["key"] in set(res["ran"]))
    print(f"./bee study: {len(res['ran'])} campaigns run ({cpu:.0f} s CPU), {len(res['skipped'])} skipped; "
          f"wall time {time.perf_counter() - w0:.0f} s; {out / 'table.md'}, table.json, success.png, iterations.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
