"""Result records of the lab's flight experiments and their JSON (``summary.json``, docs/summary-json.md).

* Campaign (sec. 5.6): :class:`AttemptResult` per perching attempt (with its :class:`AttemptTrajectory` for the
  figures), :class:`TrimFlightResult` per trimming flight, :class:`CampaignSummary`.
* Other experiments: :class:`FlightSeries` per flight, :class:`ExperimentSummary`; error statistics
  (:func:`rms_per_axis`, :func:`error_stats`).
* From flight records: :func:`attempt_trajectory_from_record`, :func:`trim_flight_from_record`.
* Reading back: :func:`load_summary`, :func:`attempts_from_summary`. NaN is written as ``null``.

Plain Python and numpy; nothing here writes files (``bee_experiments.report.write`` does).
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from bee_common.schema import rename_old_keys

if TYPE_CHECKING:
    from bee_ilc.flight_data import FlightRecord
    from bee_ilc.trajectory import ReferenceTrajectory

SUMMARY_FORMAT = "beeflight.summary/2"
# /2: torque keys end in _n_m (bee_common.schema.RENAMED) and the single-loop controller is "single_loop" (its
# ControllerState.controller_type), not "single"; load_summary reads a /1 file as /2 (_summary_from_v1)
_SUMMARY_V1 = "beeflight.summary/1"
REFERENCE_START_OFFSET_M = (-0.010, 0.0, 0.0)   # reference start relative to the hover setpoint (sec. 5.6)
NAN = math.nan
EXPERIMENTS = ("hover", "track", "trim")
CONTROLLER_LABELS = {"single_loop": "single-loop (proposed)", "cascaded": "cascaded (2014a baseline)"}


def _arr(name: str, value: Any, shape_tail: tuple = ()) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise ValueError(f"{name} must have shape (n{''.join(', ' + str(s) for s in shape_tail)}), got {a.shape}")
    return a


def _set_per_sample(obj: Any, t_name: str, names: Sequence[str], shape_tail: tuple = ()) -> np.ndarray:
    """Set the fields ``t_name`` and ``names`` of the frozen dataclass ``obj`` to float arrays, the times of
    shape (n,) and each of ``names`` of shape (n, *shape_tail) with the same n; ValueError naming the field
    otherwise. Returns the times."""
    t = _arr(t_name, getattr(obj, t_name))
    object.__setattr__(obj, t_name, t)
    for name in names:
        a = _arr(name, getattr(obj, name), shape_tail)
        if a.shape[0] != t.size:
            raise ValueError(f"{name} has {a.shape[0]} samples, {t_name} has {t.size}")
        object.__setattr__(obj, name, a)
    return t


def finite(v: float | None) -> bool:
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
        _set_per_sample(self, "t_ref_s", ("x_m", "z_m", "tilt_rad"))


_ATTEMPT_FLOATS = ("closest_x_m", "contact_tilt_deg", "contact_speed_mps", "delta_norm", "start_x_m",
                   "duration_s", "end_wall_clock_s")


@dataclasses.dataclass(frozen=True)
class AttemptResult:
    """What the campaign collects per perching attempt. NaN = not available.

    iteration: the U_d_hat version flown (0 = no feedforward); attempt: number within the iteration (from 1).
    outcome: 'perched' | 'crashed' | 'landed' | 'bounced' | 'timeout' | 'aborted' | ... (success = 'perched').
    closest_x_m: largest world X reached (m); contact_tilt_deg: theta at first wall contact (deg);
    contact_speed_mps: speed normal to the wall at contact; delta_norm: the ILC's dimensionless |delta| of this
    record (delta_rms: its RMS per component, SI; mocap_outliers_rejected: frames of it the ILC dropped as outliers);
    ilc_accepted / ilc_reason: whether the record updated U_d_hat and why (not); start_x_m: X at the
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
    mocap_outliers_rejected: int | None = None   # mocap frames the ILC dropped as outliers; None: not computed
    outcome_source: str = "simulator"   # who said the outcome: simulator | mocap | operator (an override)
    mocap_outcome: str = ""   # live: the mocap classifier's outcome (differs from outcome on an override)
    mocap_evidence: str = ""  # live: the classifier's evidence line
    mocap_poses_lost: int | None = None   # live: poses in the record the campaign's own stream lacked; None: no record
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
        n_out = self.mocap_outliers_rejected
        if n_out is not None and (int(n_out) != n_out or n_out < 0):
            raise ValueError(f"mocap_outliers_rejected must be an integer >= 0 or None, got {n_out!r}")
        object.__setattr__(self, "mocap_outliers_rejected", None if n_out is None else int(n_out))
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

    t_s (n,): time since the flight's start (s); tau_o_x_n_m / tau_o_y_n_m (n,): the adaptive roll / pitch
    torque-offset estimates (N m, body i / j); rms_error_m (3,): RMS position error per world axis (m).
    """

    index: int
    t_s: np.ndarray
    tau_o_x_n_m: np.ndarray
    tau_o_y_n_m: np.ndarray
    rms_error_m: np.ndarray
    record_path: str = ""

    def __post_init__(self) -> None:
        if _set_per_sample(self, "t_s", ("tau_o_x_n_m", "tau_o_y_n_m")).size < 1:
            raise ValueError("t_s must hold at least one sample")
        rms = np.asarray(self.rms_error_m, dtype=float)
        if rms.shape != (3,):
            raise ValueError(f"rms_error_m must have shape (3,), got {rms.shape}")
        object.__setattr__(self, "rms_error_m", rms)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def to_json_dict(self) -> dict:
        return _jsonable({
            "index": self.index, "record_path": self.record_path, "duration_s": self.duration_s,
            "rms_error_m": self.rms_error_m, "rms_error_norm_m": float(np.linalg.norm(self.rms_error_m)),
            "tau_o_x_start_n_m": self.tau_o_x_n_m[0], "tau_o_x_end_n_m": self.tau_o_x_n_m[-1],
            "tau_o_y_start_n_m": self.tau_o_y_n_m[0], "tau_o_y_end_n_m": self.tau_o_y_n_m[-1]})


@dataclasses.dataclass(frozen=True)
class FlightSeries:
    """One hover or tracking flight: t_s (n,) s since the flight's (or trajectory's) start, world position_m
    (n, 3) and the reference_m (n, 3) it was flying at those times (the setpoint repeated for hover)."""

    controller: str       # 'single_loop' | 'cascaded' (ControllerState.controller_type)
    index: int
    t_s: np.ndarray
    position_m: np.ndarray
    reference_m: np.ndarray
    record_path: str = ""

    def __post_init__(self) -> None:
        ref = np.asarray(self.reference_m, dtype=float)
        if ref.shape == (3,):                   # a setpoint: the same reference at every sample
            object.__setattr__(self, "reference_m", np.broadcast_to(ref, (np.size(self.t_s), 3)).copy())
        _set_per_sample(self, "t_s", ("position_m", "reference_m"), (3,))


@dataclasses.dataclass(frozen=True)
class ErrorStats:
    """Per-axis statistics of position - reference (m), shape (3,) each, over ``n_samples`` samples."""

    mean_m: np.ndarray
    std_m: np.ndarray
    rms_m: np.ndarray
    n_samples: int


def error_window(t_s: np.ndarray, pos: np.ndarray, ref: np.ndarray, t_from_s: float) -> np.ndarray:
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
    e = error_window(t_s, pos, ref, t_from_s)
    return np.sqrt(np.mean(e * e, axis=0))


def error_stats(t_s: np.ndarray, pos: np.ndarray, ref: np.ndarray, t_from_s: float = -math.inf) -> ErrorStats:
    """Mean, standard deviation and RMS per axis of pos - ref over t_s >= t_from_s (rms^2 = mean^2 + std^2)."""
    return _stats(error_window(t_s, pos, ref, t_from_s))


def _stats(e: np.ndarray) -> ErrorStats:
    return ErrorStats(e.mean(axis=0), e.std(axis=0), np.sqrt(np.mean(e * e, axis=0)), int(e.shape[0]))


def _pooled_stats(flights: Sequence[FlightSeries], t_from_s: float) -> ErrorStats:
    return _stats(np.concatenate([error_window(f.t_s, f.position_m, f.reference_m, t_from_s) for f in flights]))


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
        flights as dicts (index, record_path, usable, reason, samples, residual_n_m, tau_o_hat_*_n_m)."""
        origin = reference_origin(hover_setpoint_m, reference_origin_m)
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
        deltas = [d for _, d in iteration_deltas(attempts)]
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
             "iterations": [iteration_dict(it, group, wall_x_m) for it, group in by_iteration(attempts)],
             "attempts": [a.to_json_dict(wall_x_m) for a in attempts],
             "trim": trim_dict(trim_flights),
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
             "controllers": controllers, "trim": trim_dict(trim_flights) if trim_flights else None,
             "files": list(files)}
        return _jsonable(d)


def reference_origin(hover_setpoint_m: Sequence[float], reference_origin_m: Sequence[float] | None) -> tuple:
    if reference_origin_m is not None:
        o = tuple(float(v) for v in reference_origin_m)
    else:
        o = tuple(float(h) + d for h, d in zip(hover_setpoint_m, REFERENCE_START_OFFSET_M))
    if len(o) != 3:
        raise ValueError(f"reference_origin_m / hover_setpoint_m must have 3 elements, got {len(o)}")
    return o


def by_iteration(attempts: Sequence[AttemptResult]) -> list[tuple[int, list[AttemptResult]]]:
    out: dict[int, list[AttemptResult]] = {}
    for a in attempts:
        out.setdefault(a.iteration, []).append(a)
    return sorted(out.items())


def iteration_deltas(attempts: Sequence[AttemptResult]) -> list[tuple[int, float]]:
    """(iteration, mean finite |delta| of its attempts) for the iterations that have one."""
    out = []
    for it, group in by_iteration(attempts):
        ds = [a.delta_norm for a in group if finite(a.delta_norm)]
        if ds:
            out.append((it, float(np.mean(ds))))
    return out


def iteration_dict(it: int, group: list[AttemptResult], wall_x_m: float) -> dict:
    xs = [a.closest_x_m for a in group if finite(a.closest_x_m)]
    ds = [a.delta_norm for a in group if finite(a.delta_norm)]
    outcomes: dict[str, int] = {}
    for a in group:
        outcomes[a.outcome] = outcomes.get(a.outcome, 0) + 1
    best = max(xs) if xs else NAN
    return {"iteration": it, "attempts": len(group), "perched": sum(a.perched for a in group),
            "outcomes": outcomes, "best_closest_x_m": best, "best_gap_to_wall_m": wall_x_m - best,
            "delta_norm": float(np.mean(ds)) if ds else NAN,
            "ilc_accepted": any(a.ilc_accepted for a in group)}


def trim_dict(trim_flights: Sequence[TrimFlightResult]) -> dict:
    fl = list(trim_flights)
    d = {"flights": [f.to_json_dict() for f in fl], "total_duration_s": float(sum(f.duration_s for f in fl))}
    if fl:
        d["rms_error_norm_first_m"] = float(np.linalg.norm(fl[0].rms_error_m))
        d["rms_error_norm_last_m"] = float(np.linalg.norm(fl[-1].rms_error_m))
        d["tau_o_x_change_n_m"] = float(fl[-1].tau_o_x_n_m[-1] - fl[0].tau_o_x_n_m[0])
        d["tau_o_y_change_n_m"] = float(fl[-1].tau_o_y_n_m[-1] - fl[0].tau_o_y_n_m[0])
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
    """Read a summary.json (ValueError if it is not one of ours; one of the format before the ``_n_m`` rename is
    returned with its keys renamed, as this format)."""
    d = json.loads(Path(path).read_text())
    if isinstance(d, dict) and d.get("format") == _SUMMARY_V1:
        d = _summary_from_v1(d, str(path))
    _check_format(d, None)
    return d


def _summary_from_v1(d: Mapping[str, Any], source: str) -> dict:
    """A summary.json of format /1 as /2: renamed keys (bee_common.schema.RENAMED), controller "single" ->
    "single_loop" (the keys of ``controllers`` and each flight's ``controller``)."""
    v1 = {"single": "single_loop"}
    d = {**rename_old_keys(d, source), "format": SUMMARY_FORMAT}
    if isinstance(d.get("controllers"), dict):
        d["controllers"] = {v1.get(k, k): v for k, v in d["controllers"].items()}
    for f in d.get("flights") or ():
        if isinstance(f, dict) and f.get("controller") in v1:
            f["controller"] = v1[f["controller"]]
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
