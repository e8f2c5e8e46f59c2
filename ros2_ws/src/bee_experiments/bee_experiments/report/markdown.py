"""``report.md``: the campaign's story and tables, and the hover / track / trim reports, as Markdown lines."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from bee_experiments.report.records import (CONTROLLER_LABELS, AttemptResult, CampaignSummary, ExperimentSummary,
                                            FlightSeries, TrimFlightResult, by_iteration, finite, iteration_deltas,
                                            iteration_dict, trim_dict)

if TYPE_CHECKING:
    from bee_ilc.trajectory import ReferenceTrajectory

FIGURE_TITLES = {
    "perch_xz_paths.png": "X-Z paths per iteration, reference dashed, wall grey (paper figure 13)",
    "perch_time_series.png": "X, Z and tilt vs reference time per iteration (paper figure 14)",
    "perch_progress.png": "|delta| and closest X per attempt over the iterations",
    "trim_estimates.png": "torque-offset estimates and RMS error over the trimming flights (paper figure 16)",
    "hover.png": "hover: mean and RMS position error per axis, per controller (paper figure 8)",
    "track.png": "trajectory following: flights vs reference, mean and RMS error per axis (paper figure 11)",
}


def _duration(s: float) -> str:
    if not finite(s):
        return "unknown"
    return f"{s:.1f} s" if s < 120 else f"{int(s // 60)} min {s % 60:.0f} s"


def _cm(v: float, fmt: str = ".1f") -> str:
    return format(100.0 * v, fmt) + " cm" if finite(v) else "-"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _figure_link(p: Path) -> str:
    return f"![{FIGURE_TITLES.get(p.name, p.stem)}]({p.name})"


# ---------------------------------------------------------------------------------------------- campaign

def attempts_markdown(attempts: Sequence[AttemptResult], wall_x_m: float) -> str:
    """The attempt table as Markdown (also for the README)."""
    f = lambda v, fmt: format(v, fmt) if finite(v) else "-"  # noqa: E731
    rows = [(str(a.iteration), str(a.attempt), f(100 * a.closest_x_m, ".2f"), f(100 * a.gap_to_wall_m(wall_x_m), ".2f"),
             f(a.contact_tilt_deg, ".1f"), f(a.contact_speed_mps, ".3f"), a.outcome, f(a.delta_norm, ".3f"),
             "accepted" if a.ilc_accepted else (f"not used: {a.ilc_reason}" if a.ilc_reason else "-"))
            for a in attempts]
    return _md_table(("iter", "attempt", "X max [cm]", "gap to wall [cm]", "tilt at contact [deg]",
                      "contact speed [m/s]", "outcome", "abs(delta)", "ILC"), rows)


def _campaign_story(summary: CampaignSummary, attempts: Sequence[AttemptResult],
                    trim_flights: Sequence[TrimFlightResult], wall_x_m: float,
                    open_loop: Sequence[Mapping[str, Any]] = ()) -> list[str]:
    lines = []
    used = [o for o in open_loop if o.get("usable")]
    if open_loop:
        lines.append(f"Open-loop trimming (sec. 5.2): {len(open_loop)} flights, {len(used)} usable"
                     + (": residual roll / pitch torque " + "; ".join(
                         f"{1e6 * o['residual_n_m'][0]:+.3f} / {1e6 * o['residual_n_m'][1]:+.3f}" for o in used)
                        + f" uNm, estimate then {1e6 * used[-1]['tau_o_hat_new_n_m'][0]:+.3f} / "
                        f"{1e6 * used[-1]['tau_o_hat_new_n_m'][1]:+.3f} uNm." if used else "."))
    groups = dict(by_iteration(attempts))
    if 0 in groups:
        g = iteration_dict(0, groups[0], wall_x_m)
        verdict = (f"perched in {g['perched']} of {g['attempts']} attempts" if g["perched"] else
                   f"fell short of the wall by {_cm(g['best_gap_to_wall_m'])} (outcomes: "
                   + ", ".join(f"{k} x{v}" for k, v in g["outcomes"].items()) + ")")
        lines.append(f"Iteration 0 (no feedforward) reached X = {_cm(g['best_closest_x_m'])} and {verdict}.")
    first = next((a for a in attempts if a.perched), None)
    if first is None:
        lines.append("No attempt perched.")
    else:
        lines.append(f"First perch: iteration {first.iteration}, attempt {first.attempt} (contact tilt "
                     f"{first.contact_tilt_deg:.0f} deg, contact speed {first.contact_speed_mps:.2f} m/s).")
    perches = [(it, sum(a.perched for a in g)) for it, g in groups.items() if any(a.perched for a in g)]
    if perches:
        lines.append("Perches per iteration: " + ", ".join(f"iteration {it}: {n}" for it, n in perches) + ".")
    deltas = iteration_deltas(attempts)
    if len(deltas) >= 2:
        vals = [d for _, d in deltas]
        falls = sum(b < a for a, b in zip(vals, vals[1:]))
        trend = "falls" if vals[-1] < vals[0] else "does not fall"
        lines.append(f"|delta| per iteration: {', '.join(f'{d:.3g}' for d in vals)}; it {trend} from "
                     f"{vals[0]:.3g} to {vals[-1]:.3g} (decreasing in {falls} of {len(vals) - 1} steps).")
    vel = [(a.iteration, a.attempt, a.delta_rms[0]) for a in attempts if a.delta_rms]
    if vel:
        lines.append("RMS X_dot error vs the reference (the part of delta learning removes; its acceleration "
                     "terms sit at the mocap noise floor): "
                     + ", ".join(f"{it}.{att}: {100 * v:.1f} cm/s" for it, att, v in vel) + ".")
    if trim_flights:
        t = trim_dict(trim_flights)
        lines.append(f"Trimming: {len(trim_flights)} flights ({t['total_duration_s']:.1f} s flown), RMS position "
                     f"error {_cm(t['rms_error_norm_first_m'])} -> {_cm(t['rms_error_norm_last_m'])}; roll / pitch "
                     f"torque-offset estimates moved {1e6 * t['tau_o_x_change_n_m']:+.3f} / "
                     f"{1e6 * t['tau_o_y_change_n_m']:+.3f} uNm.")
    lines.append(f"Wall-clock time: {_duration(summary.wall_clock_s)}"
                 + (f" (trimming {_duration(summary.trim_wall_clock_s)})" if finite(summary.trim_wall_clock_s)
                    else "") + ".")
    return lines



def campaign_markdown(summary: CampaignSummary, attempts: Sequence[AttemptResult], reference: "ReferenceTrajectory",
                      trim_flights: Sequence[TrimFlightResult], wall_x_m: float, hover: Sequence[float],
                      origin: Sequence[float], figures: Sequence[Path],
                      open_loop: Sequence[Mapping[str, Any]] = ()) -> list[str]:
    """The lines of the campaign's report.md: header, story, attempts, iterations, real-time loop, figures."""
    ref_end_x = float(reference.position_m[-1, 0] + origin[0])
    md = [f"# Perching campaign `{summary.campaign}`", "",
          f"**{'SUCCESS' if summary.success else 'FAILED'}**: {summary.stop_reason}", "",
          f"- started {summary.started_utc}, seed {summary.seed}, robot `{summary.robot}`"
          + (f", resumed from `{summary.resumed_from}`" if summary.resumed_from else ""),
          f"- success rule: {summary.perches_required} perches at one iteration, at most "
          f"{summary.max_iterations} iterations",
          f"- world X: hover setpoint {_cm(hover[0])}, reference {_cm(origin[0])} -> {_cm(ref_end_x)}, "
          f"wall {_cm(wall_x_m)}", f"- clock: {summary.clock}", "", "## Story", ""]
    md += [f"- {line}" for line in _campaign_story(summary, attempts, trim_flights, wall_x_m, open_loop)]
    md += ["", "## Attempts", "", attempts_markdown(attempts, wall_x_m), "", "## Iterations", ""]
    rows = []
    for it, group in by_iteration(attempts):
        g = iteration_dict(it, group, wall_x_m)
        rows.append((str(it), str(g["attempts"]), str(g["perched"]), _cm(g["best_closest_x_m"], ".2f"),
                     _cm(g["best_gap_to_wall_m"], ".2f"),
                     f"{g['delta_norm']:.3f}" if finite(g["delta_norm"]) else "-",
                     ", ".join(f"{k} x{v}" for k, v in g["outcomes"].items())))
    md += [_md_table(("iteration", "attempts", "perched", "best X", "best gap to wall", "mean abs(delta)",
                      "outcomes"), rows), ""] + realtime_loop_md(summary.realtime_loop) + ["## Figures", ""]
    md += [_figure_link(p) + "\n" for p in figures]
    return md


# ---------------------------------------------------------------------------------------------- hover / track / trim

def experiment_header(summary: ExperimentSummary, title: str) -> list[str]:
    return [f"# {title} `{summary.name}`", "", f"**{'SUCCESS' if summary.success else 'FAILED'}**: "
            f"{summary.message}", "", f"- started {summary.started_utc}, seed {summary.seed}, robot "
            f"`{summary.robot}`, wall-clock {_duration(summary.wall_clock_s)}",
            f"- clock: {summary.clock}",
            f"- errors from t >= {summary.t_from_s:g} s of each flight", ""] + realtime_loop_md(summary.realtime_loop)


def realtime_loop_md(loop: Sequence[Mapping[str, Any]]) -> list[str]:
    """The "Real-time loop" section of report.md: one row per flight (empty in lockstep)."""
    if not loop:
        return []
    def num(x, scale: float = 1.0, fmt: str = ".0f") -> str:  # noqa: E306
        return "-" if x is None or not finite(x) else format(x * scale, fmt)
    rows = [(str(x.get("flight_id", "")), num(x.get("played_rate_hz")), num(x.get("underrun_share"), 100, ".3f"),
             f"{num(x.get('underruns'))} / {num(x.get('blocks'))}", num(x.get("pipeline_latency_p50_us")),
             num(x.get("pipeline_latency_p99_us")), num(x.get("capture_to_drive_p50_us")),
             num(x.get("capture_to_drive_p99_us")), num(x.get("deadline_miss_share"), 100, ".2f"),
             num(x.get("skipped_samples"))) for x in loop]
    return ["## Real-time loop (wall clock; goals: 10 kHz played, < 0.1 % underruns, pipeline p99 <= 2 ms)", "",
            _md_table(("flight", "played [samples/s]", "underruns [%]", "underruns / blocks",
                       "pipeline p50 [us]", "pipeline p99 [us]", "capture->drive p50 [us]",
                       "capture->drive p99 [us]", "controller misses [%]", "skipped samples"), rows), ""]


def series_markdown(summary: ExperimentSummary, flights: Sequence[FlightSeries]) -> list[str]:
    if not flights:
        return []
    d = summary.to_json_dict(flights)
    c = lambda v: f"{100 * v:.2f}" if v is not None else "-"  # noqa: E731
    rows = [(CONTROLLER_LABELS.get(k, k), str(v["flights"]), *(c(x) for x in v["rms_error_m"]),
             *(c(x) for x in v["mean_error_m"])) for k, v in d["controllers"].items()]
    out = ["## Per controller (samples pooled over flights)", "",
           _md_table(("controller", "flights", "RMS X [cm]", "RMS Y [cm]", "RMS Z [cm]", "mean X [cm]",
                      "mean Y [cm]", "mean Z [cm]"), rows), "", "## Per flight", ""]
    rows = [(f["controller"], str(f["index"]), f"{f['duration_s']:.2f}", *(c(x) for x in f["rms_error_m"]),
             f"`{f['record_path']}`" if f["record_path"] else "-") for f in d["flights"]]
    return out + [_md_table(("controller", "flight", "duration [s]", "RMS X [cm]", "RMS Y [cm]", "RMS Z [cm]",
                             "record"), rows), ""]


def unusable_markdown(summary: ExperimentSummary) -> list[str]:
    if not summary.unusable_flights:
        return []
    rows = [(str(u.get("flight", "")), str(u.get("outcome", "")), str(u.get("reason", "")) or "-",
             f"{u['flown_s']:.2f}" if finite(u.get("flown_s")) else "-",
             f"`{u['record_path']}`" if u.get("record_path") else "-") for u in summary.unusable_flights]
    return ["## Flights without error statistics", "",
            f"These flights ended before the error window (t >= {summary.t_from_s:g} s) or recorded no reference; "
            "no RMS is given for them.", "",
            _md_table(("flight", "outcome", "reason", "flown [s]", "record"), rows), ""]


def experiment_tail(summary: ExperimentSummary, figures: Sequence[Path]) -> list[str]:
    """The closing sections of a hover / track / trim report: flights without statistics, figures."""
    md = unusable_markdown(summary)
    if figures:
        md += ["## Figures", ""] + [_figure_link(p) for p in figures]
    return md


def trim_markdown(summary: ExperimentSummary, trim_flights: Sequence[TrimFlightResult]) -> list[str]:
    """The body of the trimming report: RMS error over the flights and the torque-offset estimates per flight."""
    rows = [(str(f.index), f"{f.duration_s:.2f}", *(f"{100 * v:.2f}" for v in f.rms_error_m),
             f"{1e6 * f.tau_o_x_n_m[0]:+.3f} -> {1e6 * f.tau_o_x_n_m[-1]:+.3f}",
             f"{1e6 * f.tau_o_y_n_m[0]:+.3f} -> {1e6 * f.tau_o_y_n_m[-1]:+.3f}") for f in trim_flights]
    t = trim_dict(trim_flights)
    return [
        f"RMS position error {_cm(t['rms_error_norm_first_m'])} -> {_cm(t['rms_error_norm_last_m'])} over "
        f"{len(trim_flights)} flights ({t['total_duration_s']:.1f} s).", "",
        _md_table(("flight", "duration [s]", "RMS X [cm]", "RMS Y [cm]", "RMS Z [cm]", "roll tau_o [uNm]",
                   "pitch tau_o [uNm]"), rows), ""]
