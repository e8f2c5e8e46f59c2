"""Writing a report directory: figures first, then ``report.md``, ``summary.json`` last.

Every file is written atomically (temporary file + rename), ``summary.json`` last, so an interrupted report never
leaves half a summary.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from bee_common.atomic_io import atomic_write_bytes
from bee_experiments.report import figures as fg
from bee_experiments.report import markdown as md_
from bee_experiments.report.records import (AttemptResult, CampaignSummary, ExperimentSummary, FlightSeries,
                                            TrimFlightResult, error_window, finite, reference_origin)

if TYPE_CHECKING:
    from bee_ilc.trajectory import ReferenceTrajectory


def _write_text(path: Path, text: str) -> Path:
    atomic_write_bytes(str(path), text.encode("utf-8"))
    return path


def _write_json(path: Path, d: dict) -> Path:
    return _write_text(path, json.dumps(d, indent=2, allow_nan=False) + "\n")


def _prepare(out_dir: str | Path) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {str(out)!r} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_campaign_report(out_dir: str | Path, summary: CampaignSummary, attempts: Sequence[AttemptResult],
                          reference: "ReferenceTrajectory", trim_flights: Sequence[TrimFlightResult],
                          wall_x_m: float, hover_setpoint: Sequence[float], *,
                          reference_origin_m: Sequence[float] | None = None, figures: bool = True,
                          open_loop: Sequence[Mapping[str, Any]] = ()) -> list[Path]:
    """Write the campaign's figures, report.md and (last) summary.json into ``out_dir``; returns the paths.

    ``reference`` is trajectory-relative; it is drawn at ``reference_origin_m`` (world, m; default: the hover
    setpoint + REFERENCE_START_OFFSET_M). Figures without data (e.g. no trajectories) are skipped;
    ``figures=False`` skips all of them (milliseconds instead of ~1.6 s: for the rewrite after every attempt).
    """
    if not finite(wall_x_m):
        raise ValueError(f"wall_x_m must be finite, got {wall_x_m!r}")
    hover = tuple(float(v) for v in hover_setpoint)
    if len(hover) != 3:
        raise ValueError(f"hover_setpoint must have 3 elements, got {len(hover)}")
    origin = reference_origin(hover, reference_origin_m)
    out = _prepare(out_dir)
    attempts = list(attempts)
    trim_flights = list(trim_flights)
    written: list[Path] = []
    with_traj = [a for a in attempts if a.traj is not None] if figures else []
    if with_traj:
        written.append(fg.render(out / "perch_xz_paths.png", fg.fig_xz_paths, with_traj, reference, origin,
                                 wall_x_m, hover))
        written.append(fg.render(out / "perch_time_series.png", fg.fig_time_series, with_traj, reference, origin,
                                 wall_x_m))
    if attempts and figures:
        written.append(fg.render(out / "perch_progress.png", fg.fig_progress, attempts, reference, origin,
                                 wall_x_m))
    if trim_flights and figures:
        written.append(fg.render(out / "trim_estimates.png", fg.fig_trim, trim_flights))
    md = md_.campaign_markdown(summary, attempts, reference, trim_flights, wall_x_m, hover, origin, written,
                               open_loop)
    written.append(_write_text(out / "report.md", "\n".join(md) + "\n"))
    d = summary.to_json_dict(attempts, trim_flights, reference, wall_x_m, hover, origin,
                             files=[p.name for p in written] + ["summary.json"], open_loop=open_loop)
    written.append(_write_json(out / "summary.json", d))
    return written


def _write_experiment(out: Path, summary: ExperimentSummary, md: list[str], figs: list[Path],
                      flights: Sequence[FlightSeries] = (), trim_flights: Sequence[TrimFlightResult] = ()
                      ) -> list[Path]:
    md = md + md_.experiment_tail(summary, figs)
    written = figs + [_write_text(out / "report.md", "\n".join(md) + "\n")]
    d = summary.to_json_dict(flights, trim_flights, files=[p.name for p in written] + ["summary.json"])
    return written + [_write_json(out / "summary.json", d)]


def _check_flights(flights: Sequence[FlightSeries], summary: ExperimentSummary) -> list[FlightSeries]:
    flights, t_from_s = list(flights), summary.t_from_s
    if not flights and not summary.unusable_flights:
        raise ValueError("flights must hold at least one FlightSeries (or the summary unusable flights)")
    for f in flights:
        error_window(f.t_s, f.position_m, f.reference_m, t_from_s)   # ValueError if the window is empty
    return flights


def _write_series_report(out_dir: str | Path, summary: ExperimentSummary, flights: Sequence[FlightSeries],
                         figure: str, make, title: str) -> list[Path]:
    flights = _check_flights(flights, summary)
    out = _prepare(out_dir)
    figs = [fg.render(out / figure, make, flights, summary.t_from_s)] if flights else []
    return _write_experiment(out, summary, md_.experiment_header(summary, title)
                             + md_.series_markdown(summary, flights), figs, flights)


def write_hover_report(out_dir: str | Path, summary: ExperimentSummary,
                       flights: Sequence[FlightSeries]) -> list[Path]:
    """Hover flights (sec. 5.2, figure 8): hover.png, report.md, summary.json (last); returns the paths."""
    return _write_series_report(out_dir, summary, flights, "hover.png", fg.fig_hover, "Hover")


def write_track_report(out_dir: str | Path, summary: ExperimentSummary,
                       flights: Sequence[FlightSeries]) -> list[Path]:
    """Trajectory following (sec. 5.3, figures 9-11): track.png, report.md, summary.json; returns the paths."""
    return _write_series_report(out_dir, summary, flights, "track.png", fg.fig_track, "Trajectory following")


def write_trim_report(out_dir: str | Path, summary: ExperimentSummary,
                      trim_flights: Sequence[TrimFlightResult]) -> list[Path]:
    """Trimming flights (sec. 6.1, figure 16): trim_estimates.png, report.md, summary.json; returns the paths."""
    trim_flights = list(trim_flights)
    if not trim_flights and not summary.unusable_flights:
        raise ValueError("trim_flights must hold at least one TrimFlightResult (or the summary unusable flights)")
    out = _prepare(out_dir)
    if not trim_flights:
        return _write_experiment(out, summary, md_.experiment_header(summary, "Trimming"), [])
    figs = [fg.render(out / "trim_estimates.png", fg.fig_trim, trim_flights)]
    md = md_.experiment_header(summary, "Trimming") + md_.trim_markdown(summary, trim_flights)
    return _write_experiment(out, summary, md, figs, trim_flights=trim_flights)
