"""Reports of the lab's flight experiments: ``summary.json``, ``report.md`` and figures in the paper's style.

* Campaign (sec. 5.6): :class:`AttemptResult` per perching attempt, :class:`TrimFlightResult` per trimming
  flight, :class:`CampaignSummary`; :func:`table_header` / :func:`attempt_line` give the live progress table,
  :func:`write_campaign_report` the report (figures 13, 14, 16 and the |delta| trend).
* Other experiments: :class:`FlightSeries` per flight, :class:`ExperimentSummary`;
  :func:`write_hover_report` (figure 8), :func:`write_track_report` (figure 11), :func:`write_trim_report`
  (figure 16).

Plain Python (numpy, matplotlib's Agg canvas without pyplot, so no global figure state). Every file is written
atomically (temporary file + rename), ``summary.json`` last, so an interrupted report never leaves half a summary.
The fields of ``summary.json`` are documented in ``docs/summary-json.md``; NaN is written as ``null``.
"""
from __future__ import annotations

import dataclasses
import io
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from bee_common.atomic_io import atomic_write_bytes

if TYPE_CHECKING:
    from bee_ilc.flight_data import FlightRecord
    from bee_ilc.trajectory import ReferenceTrajectory

SUMMARY_FORMAT = "beeflight.summary/1"
REFERENCE_START_OFFSET_M = (-0.010, 0.0, 0.0)   # reference start relative to the hover setpoint (sec. 5.6)
BODY_LENGTH_M = 0.013                            # drawn body length in figure 13 (robot-parameters.md)
NAN = math.nan
EXPERIMENTS = ("hover", "track", "trim")
CONTROLLER_LABELS = {"single": "single-loop (proposed)", "cascaded": "cascaded (2014a baseline)"}
_CONTROLLER_COLORS = {"single": "tab:red", "cascaded": "tab:blue"}
_AXES = ("X", "Y", "Z")


def _arr(name: str, value: Any, shape_tail: tuple = ()) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise ValueError(f"{name} must have shape (n{''.join(', ' + str(s) for s in shape_tail)}), got {a.shape}")
    return a


def _finite(v: float | None) -> bool:
    return v is not None and math.isfinite(v)


# ----------------------------------------------------------------------------------------------
# Data model

@dataclasses.dataclass(frozen=True)
class AttemptTrajectory:
    """The flown path of one perching attempt, for plotting: world frame, on reference time.

    ``t_ref_s`` is the reference's own time (0 = first sample of the perching reference, as the controller's
    ``traj_time_s``; negative just before the start). ``x_m``, ``z_m`` world position (m); ``tilt_rad`` theta
    about -J (docs/conventions.md). ``source`` says which stream it came from ('mocap' or 'truth').
    """

    t_ref_s: np.ndarray   # (n,)
    x_m: np.ndarray       # (n,)
    z_m: np.ndarray       # (n,)
    tilt_rad: np.ndarray  # (n,)
    source: str = "mocap"

    def __post_init__(self) -> None:
        t = _arr("t_ref_s", self.t_ref_s)
        for name in ("t_ref_s", "x_m", "z_m", "tilt_rad"):
            a = _arr(name, getattr(self, name))
            if a.shape != t.shape:
                raise ValueError(f"{name} has shape {a.shape}, t_ref_s has {t.shape}")
            object.__setattr__(self, name, a)


_ATTEMPT_FLOATS = ("closest_x_m", "contact_tilt_deg", "contact_speed_mps", "delta_norm", "start_x_m",
                   "duration_s", "end_wall_clock_s")


@dataclasses.dataclass(frozen=True)
class AttemptResult:
    """What the campaign collects per perching attempt. NaN = not available.

    iteration: the U_d_hat version flown (0 = no feedforward); attempt: number within the iteration (from 1).
    outcome: 'perched' | 'crashed' | 'landed' | 'bounced' | 'timeout' | 'aborted' | ... (success = 'perched').
    closest_x_m: largest world X reached (m); contact_tilt_deg: theta at first wall contact (deg);
    contact_speed_mps: speed normal to the wall at contact; delta_norm: the ILC's dimensionless |delta| of this
    record (delta_rms: its RMS per component, SI); ilc_accepted / ilc_reason: whether the record updated U_d_hat and why (not); start_x_m: X at the
    perch start relative to the hover setpoint; duration_s: sim time from perch start to the end of the attempt;
    end_wall_clock_s: campaign wall-clock time at the attempt's end (caller's clock); traj: path for figures.
    """

    campaign: str
    iteration: int
    attempt: int
    record_path: str
    outcome: str
    closest_x_m: float
    contact_tilt_deg: float = NAN
    contact_speed_mps: float = NAN
    delta_norm: float = NAN
    ilc_accepted: bool = False
    ilc_reason: str = ""
    start_x_m: float = NAN
    duration_s: float = NAN
    end_wall_clock_s: float = NAN
    delta_rms: tuple = ()   # RMS per delta component (SI; ComputeFeedforward.delta_rms), () if not computed
    outcome_source: str = "simulator"   # who said the outcome: simulator | mocap | operator (an override)
    mocap_outcome: str = ""   # live: the mocap classifier's outcome (differs from outcome on an override)
    mocap_evidence: str = ""  # live: the classifier's evidence line
    traj: AttemptTrajectory | None = None

    def __post_init__(self) -> None:
        if int(self.iteration) != self.iteration or self.iteration < 0:
            raise ValueError(f"iteration must be an integer >= 0, got {self.iteration!r}")
        if int(self.attempt) != self.attempt or self.attempt < 0:
            raise ValueError(f"attempt must be an integer >= 0, got {self.attempt!r}")
        if not self.outcome:
            raise ValueError("outcome must be a non-empty string")
        for name in _ATTEMPT_FLOATS:
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "delta_rms", tuple(float(v) for v in self.delta_rms))
        if self.delta_rms and len(self.delta_rms) != 7:
            raise ValueError(f"delta_rms must have 7 components or none, got {len(self.delta_rms)}")

    @property
    def perched(self) -> bool:
        return self.outcome == "perched"

    def gap_to_wall_m(self, wall_x_m: float) -> float:
        """wall X minus the closest X reached (m); NaN when either is unknown."""
        return wall_x_m - self.closest_x_m

    def to_json_dict(self, wall_x_m: float = NAN) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "traj"}
        d["perched"] = self.perched
        d["gap_to_wall_m"] = self.gap_to_wall_m(wall_x_m)
        return _jsonable(d)

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> "AttemptResult":
        """Inverse of :meth:`to_json_dict` (``traj`` is not stored in summary.json: None)."""
        names = {f.name for f in dataclasses.fields(cls)} - {"traj"}
        kw = {k: d[k] for k in names if k in d}
        for k in _ATTEMPT_FLOATS:
            if k in kw and kw[k] is None:
                kw[k] = NAN
        return cls(**kw)


@dataclasses.dataclass(frozen=True)
class TrimFlightResult:
    """One closed-loop trimming flight (sec. 5.2, 6.1; figure 16).

    t_s (n,): time since the flight's start (s); tau_o_x_nm / tau_o_y_nm (n,): the adaptive roll / pitch
    torque-offset estimates (N m, body i / j); rms_error_m (3,): RMS position error per world axis (m).
    """

    index: int
    t_s: np.ndarray
    tau_o_x_nm: np.ndarray
    tau_o_y_nm: np.ndarray
    rms_error_m: np.ndarray
    record_path: str = ""

    def __post_init__(self) -> None:
        t = _arr("t_s", self.t_s)
        if t.size < 1:
            raise ValueError("t_s must hold at least one sample")
        for name in ("tau_o_x_nm", "tau_o_y_nm"):
            a = _arr(name, getattr(self, name))
            if a.shape != t.shape:
                raise ValueError(f"{name} has shape {a.shape}, t_s has {t.shape}")
            object.__setattr__(self, name, a)
        rms = np.asarray(self.rms_error_m, dtype=float)
        if rms.shape != (3,):
            raise ValueError(f"rms_error_m must have shape (3,), got {rms.shape}")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "rms_error_m", rms)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def to_json_dict(self) -> dict:
        return _jsonable({
            "index": self.index, "record_path": self.record_path, "duration_s": self.duration_s,
            "rms_error_m": self.rms_error_m, "rms_error_norm_m": float(np.linalg.norm(self.rms_error_m)),
            "tau_o_x_start_nm": self.tau_o_x_nm[0], "tau_o_x_end_nm": self.tau_o_x_nm[-1],
            "tau_o_y_start_nm": self.tau_o_y_nm[0], "tau_o_y_end_nm": self.tau_o_y_nm[-1]})


@dataclasses.dataclass(frozen=True)
class FlightSeries:
    """One hover or tracking flight: t_s (n,) s since the flight's (or trajectory's) start, world position_m
    (n, 3) and the reference_m (n, 3) it was flying at those times (the setpoint repeated for hover)."""

    controller: str       # 'single' | 'cascaded'
    index: int
    t_s: np.ndarray
    position_m: np.ndarray
    reference_m: np.ndarray
    record_path: str = ""

    def __post_init__(self) -> None:
        t = _arr("t_s", self.t_s)
        for name in ("position_m", "reference_m"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape == (3,) and name == "reference_m":
                a = np.broadcast_to(a, (t.size, 3)).copy()
            if a.shape != (t.size, 3):
                raise ValueError(f"{name} must have shape ({t.size}, 3), got {a.shape}")
            object.__setattr__(self, name, a)
        object.__setattr__(self, "t_s", t)


@dataclasses.dataclass(frozen=True)
class ErrorStats:
    """Per-axis statistics of position - reference (m), shape (3,) each, over ``n_samples`` samples."""

    mean_m: np.ndarray
    std_m: np.ndarray
    rms_m: np.ndarray
    n_samples: int


def _error_window(t_s: np.ndarray, pos: np.ndarray, ref: np.ndarray, t_from_s: float) -> np.ndarray:
    t = _arr("t_s", t_s)
    p = np.asarray(pos, dtype=float)
    r = np.asarray(ref, dtype=float)
    if p.shape != (t.size, 3):
        raise ValueError(f"pos must have shape ({t.size}, 3), got {p.shape}")
    if r.shape not in ((t.size, 3), (3,)):
        raise ValueError(f"ref must have shape ({t.size}, 3) or (3,), got {r.shape}")
    sel = t >= t_from_s
    if not sel.any():
        raise ValueError(f"t_from_s={t_from_s} leaves no samples (t_s ends at {t[-1] if t.size else 'empty'})")
    return (p - r)[sel] if r.ndim == 2 else p[sel] - r


def rms_per_axis(t_s: np.ndarray, pos: np.ndarray, ref: np.ndarray, t_from_s: float = -math.inf) -> np.ndarray:
    """RMS of pos - ref per axis (3,) over the samples with t_s >= t_from_s; pos (n, 3), ref (n, 3) or (3,)."""
    e = _error_window(t_s, pos, ref, t_from_s)
    return np.sqrt(np.mean(e * e, axis=0))


def error_stats(t_s: np.ndarray, pos: np.ndarray, ref: np.ndarray, t_from_s: float = -math.inf) -> ErrorStats:
    """Mean, standard deviation and RMS per axis of pos - ref over t_s >= t_from_s (rms^2 = mean^2 + std^2)."""
    return _stats(_error_window(t_s, pos, ref, t_from_s))


def _stats(e: np.ndarray) -> ErrorStats:
    return ErrorStats(e.mean(axis=0), e.std(axis=0), np.sqrt(np.mean(e * e, axis=0)), int(e.shape[0]))


def _pooled_stats(flights: Sequence[FlightSeries], t_from_s: float) -> ErrorStats:
    return _stats(np.concatenate([_error_window(f.t_s, f.position_m, f.reference_m, t_from_s) for f in flights]))


@dataclasses.dataclass(frozen=True)
class CampaignSummary:
    """Campaign-level facts the orchestrator knows (the per-attempt data comes separately).

    started_utc: ISO 8601 from the caller's clock; wall_clock_s: whole campaign incl. trimming (s);
    success / stop_reason: outcome and why it stopped; perches_required: perches at one iteration for success;
    config: the knobs used (JSON-able values), echoed verbatim.
    """

    campaign: str
    started_utc: str
    wall_clock_s: float
    success: bool
    stop_reason: str
    perches_required: int
    max_iterations: int
    seed: int
    robot: str
    trim_wall_clock_s: float = NAN
    reference_path: str = ""
    reference_sha256: str = ""
    resumed_from: str = ""
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    clock: str = "lockstep"  # 'lockstep' | 'realtime' (./bee perch --realtime)
    # realtime: per flight of this session, the loop figures of the graph's /diagnostics (session.REALTIME_FIGURES)
    realtime_loop: Sequence[Mapping[str, Any]] = ()

    def to_json_dict(self, attempts: Sequence[AttemptResult] = (), trim_flights: Sequence[TrimFlightResult] = (),
                     reference: "ReferenceTrajectory | None" = None, wall_x_m: float = NAN,
                     hover_setpoint_m: Sequence[float] = (NAN, NAN, NAN),
                     reference_origin_m: Sequence[float] | None = None, files: Sequence[str] = (),
                     open_loop: Sequence[Mapping[str, Any]] = ()) -> dict:
        """The content of summary.json (docs/summary-json.md); ``open_loop``: the open-loop trimming
        flights as dicts (index, record_path, usable, reason, samples, residual_nm, tau_o_hat_*_nm)."""
        origin = _origin(hover_setpoint_m, reference_origin_m)
        meta = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        meta["config"] = dict(self.config)
        meta["realtime_loop"] = [dict(x) for x in self.realtime_loop]
        ref = None
        if reference is not None:
            ref = {"path": self.reference_path, "sha256": self.reference_sha256,
                   "duration_s": float(reference.t_s[-1] - reference.t_s[0]),
                   "length_m": float(reference.position_m[-1, 0] - reference.position_m[0, 0]),
                   "terminal_tilt_deg": math.degrees(float(reference.tilt_rad[-1])),
                   "end_x_m": float(reference.position_m[-1, 0] + origin[0])}
        first = next((a for a in attempts if a.perched), None)
        deltas = [d for _, d in _iteration_deltas(attempts)]
        d = {"format": SUMMARY_FORMAT, "kind": "campaign", **meta,
             "geometry": {"wall_x_m": wall_x_m, "hover_setpoint_m": list(hover_setpoint_m),
                          "reference_origin_m": list(origin)},
             "reference": ref,
             "totals": {"attempts": len(attempts), "iterations_flown": len({a.iteration for a in attempts}),
                        "perched": sum(a.perched for a in attempts),
                        "ilc_updates_accepted": sum(a.ilc_accepted for a in attempts),
                        "first_perch": None if first is None else {"iteration": first.iteration,
                                                                   "attempt": first.attempt},
                        "delta_norm_falls": len(deltas) >= 2 and deltas[-1] < deltas[0],
                        "flight_time_s": float(np.nansum([a.duration_s for a in attempts]))},
             "iterations": [_iteration_dict(it, group, wall_x_m) for it, group in _by_iteration(attempts)],
             "attempts": [a.to_json_dict(wall_x_m) for a in attempts],
             "trim": _trim_dict(trim_flights),
             "open_loop_trim": [dict(o) for o in open_loop],
             "files": list(files)}
        return _jsonable(d)

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> "CampaignSummary":
        """The campaign-level fields of a summary.json dict (attempts: :func:`attempts_from_summary`)."""
        _check_format(d, "campaign")
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d}
        for k in ("wall_clock_s", "trim_wall_clock_s"):
            kw[k] = NAN if kw.get(k) is None else float(kw[k])
        kw["realtime_loop"] = tuple({k: NAN if v is None else v for k, v in x.items()}
                                    for x in kw.get("realtime_loop", ()))
        return cls(**kw)


@dataclasses.dataclass(frozen=True)
class ExperimentSummary:
    """Facts of a hover / track / trim run; t_from_s: start of the RMS window in each flight (s)."""

    experiment: str          # 'hover' | 'track' | 'trim'
    name: str
    started_utc: str
    wall_clock_s: float
    success: bool
    message: str
    seed: int
    robot: str
    t_from_s: float = 0.0
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    # flights with no error statistics: {"flight", "outcome", "reason", "flown_s", "record_path"} each
    # (crashed / aborted before the RMS window opened, or no controller reference recorded)
    unusable_flights: Sequence[Mapping[str, Any]] = ()
    clock: str = "lockstep"  # 'lockstep' (simulated time) | 'realtime' (wall clock, --realtime)
    # realtime: per flight, the loop figures of the graph's /diagnostics (session.REALTIME_FIGURES)
    realtime_loop: Sequence[Mapping[str, Any]] = ()

    def __post_init__(self) -> None:
        if self.experiment not in EXPERIMENTS:
            raise ValueError(f"experiment must be one of {EXPERIMENTS}, got {self.experiment!r}")

    def to_json_dict(self, flights: Sequence[FlightSeries] = (), trim_flights: Sequence[TrimFlightResult] = (),
                     files: Sequence[str] = ()) -> dict:
        """The content of summary.json for this experiment (docs/summary-json.md)."""
        meta = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        meta["config"] = dict(self.config)
        meta["realtime_loop"] = [dict(x) for x in self.realtime_loop]
        per_flight = []
        for f in flights:
            s = error_stats(f.t_s, f.position_m, f.reference_m, self.t_from_s)
            per_flight.append({"controller": f.controller, "index": f.index, "record_path": f.record_path,
                               "duration_s": float(f.t_s[-1] - f.t_s[0]), "n_samples": s.n_samples,
                               "mean_error_m": s.mean_m, "std_error_m": s.std_m, "rms_error_m": s.rms_m})
        controllers = {}
        for c in dict.fromkeys(f.controller for f in flights):
            s = _pooled_stats([f for f in flights if f.controller == c], self.t_from_s)
            controllers[c] = {"flights": sum(f.controller == c for f in flights), "n_samples": s.n_samples,
                              "mean_error_m": s.mean_m, "std_error_m": s.std_m, "rms_error_m": s.rms_m}
        meta["unusable_flights"] = [dict(u) for u in self.unusable_flights]
        d = {"format": SUMMARY_FORMAT, "kind": self.experiment, **meta, "flights": per_flight,
             "controllers": controllers, "trim": _trim_dict(trim_flights) if trim_flights else None,
             "files": list(files)}
        return _jsonable(d)


def _origin(hover_setpoint_m: Sequence[float], reference_origin_m: Sequence[float] | None) -> tuple:
    if reference_origin_m is not None:
        o = tuple(float(v) for v in reference_origin_m)
    else:
        o = tuple(float(h) + d for h, d in zip(hover_setpoint_m, REFERENCE_START_OFFSET_M))
    if len(o) != 3:
        raise ValueError(f"reference_origin_m / hover_setpoint_m must have 3 elements, got {len(o)}")
    return o


def _by_iteration(attempts: Sequence[AttemptResult]) -> list[tuple[int, list[AttemptResult]]]:
    out: dict[int, list[AttemptResult]] = {}
    for a in attempts:
        out.setdefault(a.iteration, []).append(a)
    return sorted(out.items())


def _iteration_deltas(attempts: Sequence[AttemptResult]) -> list[tuple[int, float]]:
    """(iteration, mean finite |delta| of its attempts) for the iterations that have one."""
    out = []
    for it, group in _by_iteration(attempts):
        ds = [a.delta_norm for a in group if _finite(a.delta_norm)]
        if ds:
            out.append((it, float(np.mean(ds))))
    return out


def _iteration_dict(it: int, group: list[AttemptResult], wall_x_m: float) -> dict:
    xs = [a.closest_x_m for a in group if _finite(a.closest_x_m)]
    ds = [a.delta_norm for a in group if _finite(a.delta_norm)]
    outcomes: dict[str, int] = {}
    for a in group:
        outcomes[a.outcome] = outcomes.get(a.outcome, 0) + 1
    best = max(xs) if xs else NAN
    return {"iteration": it, "attempts": len(group), "perched": sum(a.perched for a in group),
            "outcomes": outcomes, "best_closest_x_m": best, "best_gap_to_wall_m": wall_x_m - best,
            "delta_norm": float(np.mean(ds)) if ds else NAN,
            "ilc_accepted": any(a.ilc_accepted for a in group)}


def _trim_dict(trim_flights: Sequence[TrimFlightResult]) -> dict:
    fl = list(trim_flights)
    d = {"flights": [f.to_json_dict() for f in fl], "total_duration_s": float(sum(f.duration_s for f in fl))}
    if fl:
        d["rms_error_norm_first_m"] = float(np.linalg.norm(fl[0].rms_error_m))
        d["rms_error_norm_last_m"] = float(np.linalg.norm(fl[-1].rms_error_m))
        d["tau_o_x_change_nm"] = float(fl[-1].tau_o_x_nm[-1] - fl[0].tau_o_x_nm[0])
        d["tau_o_y_change_nm"] = float(fl[-1].tau_o_y_nm[-1] - fl[0].tau_o_y_nm[0])
    return d


def _jsonable(x: Any) -> Any:
    """Plain JSON types; NaN / inf -> None (JSON has no NaN)."""
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if x is None or isinstance(x, str):
        return x
    raise ValueError(f"value {x!r} of type {type(x).__name__} is not JSON-able")


def _check_format(d: Mapping[str, Any], kind: str | None) -> None:
    if d.get("format") != SUMMARY_FORMAT:
        raise ValueError(f"summary format {d.get('format')!r} is not {SUMMARY_FORMAT!r}")
    if kind is not None and d.get("kind") != kind:
        raise ValueError(f"summary kind {d.get('kind')!r} is not {kind!r}")


def load_summary(path: str | Path) -> dict:
    """Read a summary.json (ValueError if it is not one of ours)."""
    d = json.loads(Path(path).read_text())
    _check_format(d, None)
    return d


def attempts_from_summary(d: Mapping[str, Any]) -> list[AttemptResult]:
    """The attempts of a campaign summary.json dict (without trajectories), e.g. for ``--resume``."""
    _check_format(d, "campaign")
    return [AttemptResult.from_json_dict(a) for a in d["attempts"]]


# ----------------------------------------------------------------------------------------------
# From flight records (plain numpy on bee_ilc.flight_data.FlightRecord arrays)

def attempt_trajectory_from_record(rec: "FlightRecord", source: str = "mocap", before_s: float = 0.05,
                                   t_ref_max_s: float = math.inf) -> AttemptTrajectory | None:
    """The attempt's path on reference time from ``before_s`` before the perch start to ``t_ref_max_s``;
    None when the record has no perching segment or no samples of ``source`` ('mocap' | 'truth')."""
    from bee_common.rotations import pitch_theta
    from bee_ilc.flight_data import perch_time_map
    if source not in ("mocap", "truth"):
        raise ValueError(f"source must be 'mocap' or 'truth', got {source!r}")
    tm = perch_time_map(rec)
    t, pos, quat = ((rec.mocap_t_s, rec.mocap_pos, rec.mocap_quat) if source == "mocap"
                    else (rec.truth_t_s, rec.truth_pos, rec.truth_quat))
    if tm is None or t.size == 0:
        return None
    t_ref = tm[1] + (t - tm[0])
    sel = (t_ref >= tm[1] - before_s) & (t_ref <= t_ref_max_s)
    if sel.sum() < 2:
        return None
    return AttemptTrajectory(t_ref[sel], pos[sel, 0], pos[sel, 2], np.unwrap(pitch_theta(quat[sel])), source)


def trim_flight_from_record(rec: "FlightRecord", index: int, t_from_s: float = 0.0) -> TrimFlightResult:
    """A trimming flight: estimates from the controller states, RMS of mocap position minus the controller's
    reference (interpolated to mocap times) over t >= t_from_s after the first controller state."""
    if rec.state_t_s.size < 2 or rec.mocap_t_s.size < 2:
        raise ValueError(f"record {rec.path!r} has too few controller states or mocap samples")
    t0 = float(rec.state_t_s[0])
    ref = np.stack([np.interp(rec.mocap_t_s, rec.state_t_s, rec.state_ref_pos[:, k]) for k in range(3)], axis=1)
    rms = rms_per_axis(rec.mocap_t_s - t0, rec.mocap_pos, ref, t_from_s)
    return TrimFlightResult(index, rec.state_t_s - t0, rec.state_est["tau_o_x"], rec.state_est["tau_o_y"], rms,
                            rec.path)


# ----------------------------------------------------------------------------------------------
# Live progress table

_COLS = (("iter", 4), ("att", 4), ("Xmax[cm]", 9), ("gap[cm]", 8), ("tilt@c[deg]", 12), ("v@c[m/s]", 9),
         ("outcome", 9), ("|delta|", 8))


def _num(v: float, width: int, fmt: str) -> str:
    return (format(v, fmt) if _finite(v) else "-").rjust(width)


def table_header() -> str:
    """Header of the live table (matches :func:`attempt_line`)."""
    return " ".join(name.rjust(w) if name != "outcome" else name.ljust(w) for name, w in _COLS) + "  ILC"


def attempt_line(a: AttemptResult, wall_x_m: float = NAN) -> str:
    """One line of the live table: iteration, attempt, closest X (cm), gap to the wall (cm), contact tilt (deg),
    contact speed (m/s), outcome, |delta|, ILC decision. Unknown (NaN) numbers print as '-'."""
    ilc = "accepted" if a.ilc_accepted else (f"not used: {a.ilc_reason}" if a.ilc_reason else "-")
    cells = (str(a.iteration).rjust(4), str(a.attempt).rjust(4), _num(100.0 * a.closest_x_m, 9, ".2f"),
             _num(100.0 * a.gap_to_wall_m(wall_x_m), 8, ".2f"), _num(a.contact_tilt_deg, 12, ".1f"),
             _num(a.contact_speed_mps, 9, ".3f"), a.outcome.ljust(9), _num(a.delta_norm, 8, ".3f"))
    return " ".join(cells) + "  " + ilc


# ----------------------------------------------------------------------------------------------
# Writing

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


def _duration(s: float) -> str:
    if not _finite(s):
        return "unknown"
    return f"{s:.1f} s" if s < 120 else f"{int(s // 60)} min {s % 60:.0f} s"


def _cm(v: float, fmt: str = ".1f") -> str:
    return format(100.0 * v, fmt) + " cm" if _finite(v) else "-"


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def attempts_markdown(attempts: Sequence[AttemptResult], wall_x_m: float) -> str:
    """The attempt table as Markdown (also for the README)."""
    f = lambda v, fmt: format(v, fmt) if _finite(v) else "-"  # noqa: E731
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
                         f"{1e6 * o['residual_nm'][0]:+.3f} / {1e6 * o['residual_nm'][1]:+.3f}" for o in used)
                        + f" uNm, estimate then {1e6 * used[-1]['tau_o_hat_new_nm'][0]:+.3f} / "
                        f"{1e6 * used[-1]['tau_o_hat_new_nm'][1]:+.3f} uNm." if used else "."))
    groups = dict(_by_iteration(attempts))
    if 0 in groups:
        g = _iteration_dict(0, groups[0], wall_x_m)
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
    deltas = _iteration_deltas(attempts)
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
        t = _trim_dict(trim_flights)
        lines.append(f"Trimming: {len(trim_flights)} flights ({t['total_duration_s']:.1f} s flown), RMS position "
                     f"error {_cm(t['rms_error_norm_first_m'])} -> {_cm(t['rms_error_norm_last_m'])}; roll / pitch "
                     f"torque-offset estimates moved {1e6 * t['tau_o_x_change_nm']:+.3f} / "
                     f"{1e6 * t['tau_o_y_change_nm']:+.3f} uNm.")
    lines.append(f"Wall-clock time: {_duration(summary.wall_clock_s)}"
                 + (f" (trimming {_duration(summary.trim_wall_clock_s)})" if _finite(summary.trim_wall_clock_s)
                    else "") + ".")
    return lines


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
    if not _finite(wall_x_m):
        raise ValueError(f"wall_x_m must be finite, got {wall_x_m!r}")
    hover = tuple(float(v) for v in hover_setpoint)
    if len(hover) != 3:
        raise ValueError(f"hover_setpoint must have 3 elements, got {len(hover)}")
    origin = _origin(hover, reference_origin_m)
    out = _prepare(out_dir)
    attempts = list(attempts)
    trim_flights = list(trim_flights)
    written: list[Path] = []
    with_traj = [a for a in attempts if a.traj is not None] if figures else []
    if with_traj:
        written.append(_render(out / "perch_xz_paths.png", _fig_xz_paths, with_traj, reference, origin,
                               wall_x_m, hover))
        written.append(_render(out / "perch_time_series.png", _fig_time_series, with_traj, reference, origin,
                               wall_x_m))
    if attempts and figures:
        written.append(_render(out / "perch_progress.png", _fig_progress, attempts, reference, origin, wall_x_m))
    if trim_flights and figures:
        written.append(_render(out / "trim_estimates.png", _fig_trim, trim_flights))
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
    for it, group in _by_iteration(attempts):
        g = _iteration_dict(it, group, wall_x_m)
        rows.append((str(it), str(g["attempts"]), str(g["perched"]), _cm(g["best_closest_x_m"], ".2f"),
                     _cm(g["best_gap_to_wall_m"], ".2f"),
                     f"{g['delta_norm']:.3f}" if _finite(g["delta_norm"]) else "-",
                     ", ".join(f"{k} x{v}" for k, v in g["outcomes"].items())))
    md += [_md_table(("iteration", "attempts", "perched", "best X", "best gap to wall", "mean abs(delta)",
                      "outcomes"), rows), ""] + realtime_loop_md(summary.realtime_loop) + ["## Figures", ""]
    md += [f"![{_FIGURE_TITLES.get(p.name, p.stem)}]({p.name})" + "\n" for p in written]
    written.append(_write_text(out / "report.md", "\n".join(md) + "\n"))
    d = summary.to_json_dict(attempts, trim_flights, reference, wall_x_m, hover, origin,
                             files=[p.name for p in written] + ["summary.json"], open_loop=open_loop)
    written.append(_write_json(out / "summary.json", d))
    return written


_FIGURE_TITLES = {
    "perch_xz_paths.png": "X-Z paths per iteration, reference dashed, wall grey (paper figure 13)",
    "perch_time_series.png": "X, Z and tilt vs reference time per iteration (paper figure 14)",
    "perch_progress.png": "|delta| and closest X per attempt over the iterations",
    "trim_estimates.png": "torque-offset estimates and RMS error over the trimming flights (paper figure 16)",
    "hover.png": "hover: mean and RMS position error per axis, per controller (paper figure 8)",
    "track.png": "trajectory following: flights vs reference, mean and RMS error per axis (paper figure 11)",
}


def _experiment_md(summary: ExperimentSummary, title: str) -> list[str]:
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
        return "-" if x is None or not _finite(x) else format(x * scale, fmt)
    rows = [(str(x.get("flight_id", "")), num(x.get("played_rate_hz")), num(x.get("underrun_share"), 100, ".3f"),
             f"{num(x.get('underruns'))} / {num(x.get('blocks'))}", num(x.get("pipeline_latency_p50_us")),
             num(x.get("pipeline_latency_p99_us")), num(x.get("capture_to_drive_p50_us")),
             num(x.get("capture_to_drive_p99_us")), num(x.get("deadline_miss_share"), 100, ".2f"),
             num(x.get("skipped_blocks"))) for x in loop]
    return ["## Real-time loop (wall clock; goals: 10 kHz played, < 0.1 % underruns, pipeline p99 <= 2 ms)", "",
            _md_table(("flight", "played [samples/s]", "underruns [%]", "underruns / blocks",
                       "pipeline p50 [us]", "pipeline p99 [us]", "capture->drive p50 [us]",
                       "capture->drive p99 [us]", "controller misses [%]", "skipped blocks"), rows), ""]


def _series_md(summary: ExperimentSummary, flights: Sequence[FlightSeries]) -> list[str]:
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


def _unusable_md(summary: ExperimentSummary) -> list[str]:
    if not summary.unusable_flights:
        return []
    rows = [(str(u.get("flight", "")), str(u.get("outcome", "")), str(u.get("reason", "")) or "-",
             f"{u['flown_s']:.2f}" if _finite(u.get("flown_s")) else "-",
             f"`{u['record_path']}`" if u.get("record_path") else "-") for u in summary.unusable_flights]
    return ["## Flights without error statistics", "",
            f"These flights ended before the error window (t >= {summary.t_from_s:g} s) or recorded no reference; "
            "no RMS is given for them.", "",
            _md_table(("flight", "outcome", "reason", "flown [s]", "record"), rows), ""]


def _write_experiment(out: Path, summary: ExperimentSummary, md: list[str], figs: list[Path],
                      flights: Sequence[FlightSeries] = (), trim_flights: Sequence[TrimFlightResult] = ()
                      ) -> list[Path]:
    md = md + _unusable_md(summary)
    if figs:
        md += ["## Figures", ""] + [f"![{_FIGURE_TITLES.get(p.name, p.stem)}]({p.name})" for p in figs]
    written = figs + [_write_text(out / "report.md", "\n".join(md) + "\n")]
    d = summary.to_json_dict(flights, trim_flights, files=[p.name for p in written] + ["summary.json"])
    return written + [_write_json(out / "summary.json", d)]


def _check_flights(flights: Sequence[FlightSeries], summary: ExperimentSummary) -> list[FlightSeries]:
    flights, t_from_s = list(flights), summary.t_from_s
    if not flights and not summary.unusable_flights:
        raise ValueError("flights must hold at least one FlightSeries (or the summary unusable flights)")
    for f in flights:
        _error_window(f.t_s, f.position_m, f.reference_m, t_from_s)   # ValueError if the window is empty
    return flights


def write_hover_report(out_dir: str | Path, summary: ExperimentSummary,
                       flights: Sequence[FlightSeries]) -> list[Path]:
    """Hover flights (sec. 5.2, figure 8): hover.png, report.md, summary.json (last); returns the paths."""
    flights = _check_flights(flights, summary)
    out = _prepare(out_dir)
    figs = [_render(out / "hover.png", _fig_hover, flights, summary.t_from_s)] if flights else []
    return _write_experiment(out, summary, _experiment_md(summary, "Hover") + _series_md(summary, flights),
                             figs, flights)


def write_track_report(out_dir: str | Path, summary: ExperimentSummary,
                       flights: Sequence[FlightSeries]) -> list[Path]:
    """Trajectory following (sec. 5.3, figures 9-11): track.png, report.md, summary.json; returns the paths."""
    flights = _check_flights(flights, summary)
    out = _prepare(out_dir)
    figs = [_render(out / "track.png", _fig_track, flights, summary.t_from_s)] if flights else []
    return _write_experiment(out, summary, _experiment_md(summary, "Trajectory following")
                             + _series_md(summary, flights), figs, flights)


def write_trim_report(out_dir: str | Path, summary: ExperimentSummary,
                      trim_flights: Sequence[TrimFlightResult]) -> list[Path]:
    """Trimming flights (sec. 6.1, figure 16): trim_estimates.png, report.md, summary.json; returns the paths."""
    trim_flights = list(trim_flights)
    if not trim_flights and not summary.unusable_flights:
        raise ValueError("trim_flights must hold at least one TrimFlightResult (or the summary unusable flights)")
    out = _prepare(out_dir)
    if not trim_flights:
        return _write_experiment(out, summary, _experiment_md(summary, "Trimming"), [])
    figs = [_render(out / "trim_estimates.png", _fig_trim, trim_flights)]
    rows = [(str(f.index), f"{f.duration_s:.2f}", *(f"{100 * v:.2f}" for v in f.rms_error_m),
             f"{1e6 * f.tau_o_x_nm[0]:+.3f} -> {1e6 * f.tau_o_x_nm[-1]:+.3f}",
             f"{1e6 * f.tau_o_y_nm[0]:+.3f} -> {1e6 * f.tau_o_y_nm[-1]:+.3f}") for f in trim_flights]
    t = _trim_dict(trim_flights)
    md = _experiment_md(summary, "Trimming") + [
        f"RMS position error {_cm(t['rms_error_norm_first_m'])} -> {_cm(t['rms_error_norm_last_m'])} over "
        f"{len(trim_flights)} flights ({t['total_duration_s']:.1f} s).", "",
        _md_table(("flight", "duration [s]", "RMS X [cm]", "RMS Y [cm]", "RMS Z [cm]", "roll tau_o [uNm]",
                   "pitch tau_o [uNm]"), rows), ""]
    return _write_experiment(out, summary, md, figs, trim_flights=trim_flights)


# ----------------------------------------------------------------------------------------------
# Figures (matplotlib Figure + Agg canvas; no pyplot state)

_STYLE = {"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 7, "xtick.labelsize": 7,
          "ytick.labelsize": 7, "axes.spines.top": False, "axes.spines.right": False, "lines.linewidth": 1.0,
          "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.5, "legend.frameon": False}
_PERCHED, _FAILED = "tab:green", "tab:red"


def _render(path: Path, make, *args) -> Path:
    """Build a figure with ``make(*args)`` in the house style and write it as PNG atomically."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    with matplotlib.rc_context(_STYLE):
        fig = make(*args)
        FigureCanvasAgg(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=150)
    atomic_write_bytes(str(path), buf.getvalue())
    return path


def _new(w_in: float, h_in: float, nrows: int = 1, ncols: int = 1, **kw):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(w_in, h_in), layout="constrained")
    return fig, fig.subplots(nrows, ncols, squeeze=False, **kw)


def _body_segments(tr: AttemptTrajectory, every_s: float) -> np.ndarray:
    """(m, 2, 2) body-axis segments [bottom (landing gear), top] in (X, Z) m, one per ``every_s`` of flight."""
    t = tr.t_ref_s
    bins = np.floor(np.maximum(t, 0.0) / every_s)
    idx = np.flatnonzero((t >= 0.0) & np.r_[True, np.diff(bins) > 0])
    # body k in the X-Z plane for theta about -J: k = (-sin theta, cos theta)
    k = np.stack([-np.sin(tr.tilt_rad[idx]), np.cos(tr.tilt_rad[idx])], axis=1)
    c = np.stack([tr.x_m[idx], tr.z_m[idx]], axis=1)
    return np.stack([c - 0.5 * BODY_LENGTH_M * k, c + 0.5 * BODY_LENGTH_M * k], axis=1)


def _wall(ax, wall_cm: float, xmax_cm: float) -> None:
    ax.axvspan(wall_cm, xmax_cm, color="0.88", lw=0, zorder=0)
    ax.axvline(wall_cm, color="0.35", lw=1.5, zorder=1)


def _fig_xz_paths(attempts, reference, origin, wall_x_m, hover):
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    groups = _by_iteration(attempts)
    ncols = min(len(groups), 4)
    nrows = -(-len(groups) // ncols)
    fig, axs = _new(2.2 * ncols + 0.3, 2.0 * nrows + 0.4, nrows, ncols)
    rx = 100 * (reference.position_m[:, 0] + origin[0])
    rz = 100 * (reference.position_m[:, 2] + origin[2])
    xlim = (min(rx.min(), 100 * hover[0]) - 2.0, 100 * wall_x_m + 1.5)
    ylim = (min(rz.min(), 100 * hover[2]) - 6.0, max(rz.max(), 100 * hover[2]) + 4.0)
    for ax, (it, group) in zip(axs.flat, groups):
        _wall(ax, 100 * wall_x_m, xlim[1])
        ax.plot(rx, rz, "k--", lw=0.9, zorder=3)
        ax.plot(100 * hover[0], 100 * hover[2], "k+", ms=6)
        for a in group:
            color = _PERCHED if a.perched else _FAILED
            ax.plot(100 * a.traj.x_m, 100 * a.traj.z_m, color=color, lw=0.7, alpha=0.8)
            seg = 100 * _body_segments(a.traj, 0.04)
            ax.add_collection(LineCollection(seg, colors=color, linewidths=1.8, alpha=0.55))
            ax.plot(seg[:, 0, 0], seg[:, 0, 1], ".", color=color, ms=2.5)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"iteration {it}: {sum(a.perched for a in group)}/{len(group)} perched")
        ax.set_xlabel("X [cm]")
        ax.set_ylabel("Z [cm]")
    for ax in list(axs.flat)[len(groups):]:
        ax.set_visible(False)
    axs[0, 0].legend(handles=[Line2D([], [], color="k", ls="--", label="reference"),
                              Line2D([], [], color=_PERCHED, lw=1.5, label="perched"),
                              Line2D([], [], color=_FAILED, lw=1.5, label="not perched")], loc="lower left")
    fig.suptitle("Perching attempts in the I-K plane (body axis every 40 ms, dot = landing gear)", fontsize=8)
    return fig


def _final_iteration(groups) -> int:
    return max(groups, key=lambda g: (sum(a.perched for a in g[1]), g[0]))[0]


def _fig_time_series(attempts, reference, origin, wall_x_m):
    import matplotlib
    groups = _by_iteration(attempts)
    fig, axs = _new(7.2, 5.0, 3, 2, sharex=True)
    t_ref = reference.t_s
    ref = (100 * (reference.position_m[:, 0] + origin[0]), 100 * (reference.position_m[:, 2] + origin[2]),
           np.degrees(reference.tilt_rad))
    cmap = matplotlib.colormaps["viridis"]
    its = [it for it, _ in groups]
    span = max(1, max(its) - min(its))
    final = _final_iteration(groups)
    for col in range(2):
        for row, name in enumerate(("X [cm]", "Z [cm]", "tilt [deg]")):
            ax = axs[row, col]
            ax.plot(t_ref, ref[row], "k--", lw=1.0, label="reference", zorder=3)
            ax.set_ylabel(name)
            if row == 0:
                ax.axhline(100 * wall_x_m, color="0.35", lw=1.2, label="wall")
            if row == 2:
                ax.axhline(90.0, color="0.6", lw=0.6, ls=":")
        axs[2, col].set_xlabel("reference time [s]")
        axs[0, col].set_xlim(-0.05, float(t_ref[-1]) + 0.25)
    for it, group in groups:
        a = next((a for a in group if a.ilc_accepted), None) or max(
            group, key=lambda a: a.closest_x_m if _finite(a.closest_x_m) else -math.inf)
        color = cmap(0.9 * (it - min(its)) / span)
        for row, y in enumerate((100 * a.traj.x_m, 100 * a.traj.z_m, np.degrees(a.traj.tilt_rad))):
            axs[row, 0].plot(a.traj.t_ref_s, y, color=color, lw=1.0, label=f"iteration {it}" if row == 0 else None)
    for a in dict(groups)[final]:
        color, ls = (_PERCHED, "-") if a.perched else (_FAILED, "--")
        for row, y in enumerate((100 * a.traj.x_m, 100 * a.traj.z_m, np.degrees(a.traj.tilt_rad))):
            axs[row, 1].plot(a.traj.t_ref_s, y, color=color, ls=ls, lw=1.0)
    zlo = min(float(ref[1].min()), float(np.min([100 * a.traj.z_m[0] for a in attempts]))) - 10.0
    for col in range(2):
        axs[1, col].set_ylim(bottom=max(axs[1, col].get_ylim()[0], zlo))
    axs[0, 0].set_title("per iteration: the attempt the ILC learned from")
    axs[0, 1].set_title(f"iteration {final}: perched (solid), not perched (dashed)")
    fig.legend(*axs[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=min(len(groups) + 2, 7))
    return fig


def _fig_progress(attempts, reference, origin, wall_x_m):
    fig, axs = _new(5.0, 4.2, 2, 1, sharex=True)
    ax_d, ax_x = axs[:, 0]
    it = np.array([a.iteration for a in attempts], dtype=float)
    jit = np.array([0.06 * (a.attempt - 1) for a in attempts])
    d = np.array([a.delta_norm for a in attempts])
    acc = np.array([a.ilc_accepted for a in attempts])
    fin = np.isfinite(d)
    if fin.any():
        trend = _iteration_deltas(attempts)
        ax_d.plot([t for t, _ in trend], [v for _, v in trend], "k-", lw=0.8, label="mean per iteration")
        ax_d.plot(it[fin & acc] + jit[fin & acc], d[fin & acc], "o", color="tab:blue", ms=4, label="accepted update")
        ax_d.plot(it[fin & ~acc] + jit[fin & ~acc], d[fin & ~acc], "o", mfc="none", color="tab:blue", ms=4,
                  label="not used")
        pos = d[fin & (d > 0)]
        if pos.size and pos.max() / pos.min() > 20:
            ax_d.set_yscale("log")
        ax_d.legend(loc="upper right")
    else:
        ax_d.text(0.5, 0.5, "no |delta| computed", transform=ax_d.transAxes, ha="center")
    ax_d.set_ylabel("|delta| (dimensionless)")
    x = np.array([100 * a.closest_x_m for a in attempts])
    per = np.array([a.perched for a in attempts])
    ax_x.axhline(100 * wall_x_m, color="0.35", lw=1.2, label="wall")
    ax_x.axhline(100 * (reference.position_m[-1, 0] + origin[0]), color="k", ls="--", lw=0.8, label="reference end")
    ax_x.plot(it[per] + jit[per], x[per], "*", color=_PERCHED, ms=8, label="perched")
    ax_x.plot(it[~per] + jit[~per], x[~per], "x", color=_FAILED, ms=5, label="not perched")
    ax_x.set_ylabel("closest X [cm]")
    ax_x.set_xlabel("iteration (version of U_d)")
    ax_x.xaxis.get_major_locator().set_params(integer=True)
    ax_x.legend(loc="lower right", ncol=2)
    return fig


def _fig_trim(trim_flights):
    fig, axs = _new(6.4, 4.6, 3, 1, sharex=True)
    gap = 0.1 * max(f.duration_s for f in trim_flights) + 1e-3
    t0 = 0.0
    for f in trim_flights:
        t = f.t_s - f.t_s[0] + t0
        t_end = t0 + f.duration_s
        for k, (color, ls) in enumerate((("tab:blue", "-"), ("tab:orange", "--"), ("tab:green", ":"))):
            axs[0, 0].plot([t0, t_end], [100 * f.rms_error_m[k]] * 2, color=color, ls=ls, lw=2.0,
                           label=f"{_AXES[k]}" if f is trim_flights[0] else None)
        for row, y in ((1, f.tau_o_x_nm), (2, f.tau_o_y_nm)):
            axs[row, 0].plot(t, 1e6 * y, color="k", lw=0.9)
            axs[row, 0].plot(t[0], 1e6 * y[0], "*", color="tab:red", ms=7)
        t0 = t_end + gap
    axs[0, 0].set_ylabel("RMS error [cm]")
    axs[0, 0].set_ylim(bottom=0.0)
    axs[0, 0].legend(loc="upper right", ncol=3)
    axs[1, 0].set_ylabel("roll offset est. [uNm]")
    axs[2, 0].set_ylabel("pitch offset est. [uNm]")
    axs[2, 0].set_xlabel("flight time [s] (flights back to back; gaps = breaks, * = flight start)")
    axs[0, 0].set_title(f"{len(trim_flights)} trimming flights: adaptive torque-offset estimates and RMS error")
    return fig


def _stat_boxes(ax_mean, ax_rms, flights, t_from_s) -> None:
    """Per axis and controller: boxes over flights of the per-flight mean error and RMS error (cm)."""
    ctrls = list(dict.fromkeys(f.controller for f in flights))
    w = 0.7 / len(ctrls)
    for j, c in enumerate(ctrls):
        stats = [error_stats(f.t_s, f.position_m, f.reference_m, t_from_s) for f in flights if f.controller == c]
        color = _CONTROLLER_COLORS.get(c, f"C{j + 2}")
        pos = np.arange(3) + (j - (len(ctrls) - 1) / 2) * w
        for ax, key in ((ax_mean, "mean_m"), (ax_rms, "rms_m")):
            data = [[100 * getattr(s, key)[k] for s in stats] for k in range(3)]
            bp = ax.boxplot(data, positions=pos, widths=0.8 * w, patch_artist=True, showfliers=False,
                            medianprops={"color": "k"}, manage_ticks=False)
            for b in bp["boxes"]:
                b.set(facecolor=color, alpha=0.35, edgecolor=color)
            for line in bp["whiskers"] + bp["caps"]:
                line.set(color=color)
            for k in range(3):
                ax.plot([pos[k]] * len(data[k]), data[k], ".", color=color, ms=3)
            ax.plot([], [], "s", color=color, alpha=0.5, label=f"{CONTROLLER_LABELS.get(c, c)} ({len(stats)})")
    for ax, name in ((ax_mean, "mean error [cm]"), (ax_rms, "RMS error [cm]")):
        ax.set_xticks(range(3), _AXES)
        ax.set_ylabel(name)
    ax_mean.axhline(0.0, color="0.5", lw=0.6)
    ax_rms.set_ylim(0.0, 1.5 * ax_rms.get_ylim()[1])
    ax_rms.legend(loc="upper center")


def _fig_hover(flights, t_from_s):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    m = fig.subplot_mosaic([["mean"] * 3 + ["rms"] * 3, ["X", "X", "Y", "Y", "Z", "Z"]])
    _stat_boxes(m["mean"], m["rms"], flights, t_from_s)
    for k, name in enumerate(_AXES):
        ax = m[name]
        for f in flights:
            ax.plot(f.t_s, 100 * (f.position_m[:, k] - f.reference_m[:, k]), lw=0.6, alpha=0.7,
                    color=_CONTROLLER_COLORS.get(f.controller, "C2"))
        ax.axvline(t_from_s, color="0.5", ls=":", lw=0.8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{name} error [cm]")
    fig.suptitle("Hover: position error per axis (boxes over flights; dotted = start of the RMS window)", fontsize=8)
    return fig


def _fig_track(flights, t_from_s):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7.2, 5.0), layout="constrained")
    m = fig.subplot_mosaic([["X", "mean"], ["X", "mean"], ["Y", "mean"], ["Y", "rms"], ["Z", "rms"], ["Z", "rms"]],
                           width_ratios=[1.6, 1.0])
    ref = flights[0]
    for k, name in enumerate(_AXES):
        ax = m[name]
        for j, c in enumerate(dict.fromkeys(f.controller for f in flights)):
            fl = [f for f in flights if f.controller == c]
            color = _CONTROLLER_COLORS.get(c, f"C{j + 2}")
            for f in fl:
                ax.plot(f.t_s, 100 * f.position_m[:, k], color=color, lw=0.5, alpha=0.3)
            grid = fl[0].t_s[(fl[0].t_s >= max(f.t_s[0] for f in fl)) & (fl[0].t_s <= min(f.t_s[-1] for f in fl))]
            mean = np.mean([np.interp(grid, f.t_s, f.position_m[:, k]) for f in fl], axis=0)
            ax.plot(grid, 100 * mean, color=color, lw=1.3, label=CONTROLLER_LABELS.get(c, c))
        ax.plot(ref.t_s, 100 * ref.reference_m[:, k], "k--", lw=1.0, label="reference")
        ax.set_ylabel(f"{name} [cm]")
    m["X"].legend(loc="best")
    m["Z"].set_xlabel("time [s]")
    _stat_boxes(m["mean"], m["rms"], flights, t_from_s)
    m["X"].set_title("flights (light) and their mean (solid) vs the reference")
    return fig
