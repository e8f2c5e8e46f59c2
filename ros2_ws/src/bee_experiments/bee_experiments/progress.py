"""The progress of a perching campaign: what ``./bee perch --resume DIR`` needs to go on (``progress.json``).

:class:`CampaignProgress` holds every counter of the campaign's state machine, the attempts flown and the
records of the trimming flights; :meth:`CampaignProgress.save` writes it atomically after every flight and
:meth:`CampaignProgress.load` reads it back, refusing a file of another format or with a missing or
mistyped field with one :class:`ProgressError` naming the file and the field (a file of the format before the
``_n_m`` rename is read with its keys renamed).
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Mapping

from bee_common.atomic_io import atomic_write_bytes
from bee_common.schema import rename_old_keys
from bee_experiments.report import AttemptResult

# /2: the flights' seeds come from bee_experiments.seeds (SeedSequence); /1 files were written when they were
# seed * 1000 + k, and a campaign resumed from one would fly its later flights with noise of another derivation.
# /3: torque keys end in _n_m (bee_common.schema.RENAMED); a /2 file is read with its old keys renamed
PROGRESS_FORMAT = "beeflight.perch_progress/3"
_RENAMED_FORMATS = ("beeflight.perch_progress/2",)
_OLD_FORMATS = {"beeflight.perch_progress/1": "written before the flights' seeds came from SeedSequence "
                "(bee_experiments.seeds): resuming would fly the rest of the campaign with other noise"}


class ProgressError(ValueError):
    """A progress.json that cannot be resumed from (the message names the file and why)."""


@dataclasses.dataclass(kw_only=True)
class CampaignProgress:
    """The state of a perching campaign between two flights (section 5.6's procedure)."""

    iteration: int = 0                   # the U_d_hat version in force (0 = no feedforward)
    attempt_in_iteration: int = 0        # attempts flown with it
    perches_this_iteration: int = 0      # ... of which perched
    trim_done: bool = False              # the current trimming phase is over
    repaired: bool = False               # the robot was repaired (sec. 5.6; actuator errors redrawn)
    trim_flown: int = 0                  # closed-loop trimming flights flown, all phases
    trim_phase_start: int = 0            # the first closed-loop trimming flight of the current phase
    open_loop_flown: int = 0             # open-loop trimming flights flown, all phases
    open_loop_left: int = 0              # ... still to fly in the current phase
    trim_tau_next_n_m: list = dataclasses.field(default_factory=list)   # tau_o_hat for the next flight (N m), or []
    open_loop_results: list = dataclasses.field(default_factory=list)  # per open-loop flight, for summary.json
    seed: int                            # the campaign's --seed
    robot: str                           # the simulated robot's parameter file
    reference_sha256: str                # the perching reference the campaign learns on
    attempts: list = dataclasses.field(default_factory=list)           # AttemptResult per attempt flown
    trim_records: list = dataclasses.field(default_factory=list)       # record paths of the trimming flights

    def to_json_dict(self, wall_x_m: float = math.nan) -> dict:
        """progress.json's content; ``wall_x_m`` only fills each attempt's gap to the wall."""
        d: dict[str, Any] = {"format": PROGRESS_FORMAT}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            d[f.name] = [a.to_json_dict(wall_x_m) for a in v] if f.name == "attempts" else v
        return d

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any], source: str = "progress.json") -> "CampaignProgress":
        """Inverse of :meth:`to_json_dict`; ProgressError naming ``source`` and the field when it cannot be."""
        if not isinstance(d, Mapping):
            raise ProgressError(f"{source}: not a JSON object")
        fmt = d.get("format")
        if fmt in _RENAMED_FORMATS:
            try:
                d = rename_old_keys(d, source)
            except ValueError as exc:
                raise ProgressError(str(exc)) from None
        elif fmt != PROGRESS_FORMAT:
            why = _OLD_FORMATS.get(fmt, f"this ./bee reads {PROGRESS_FORMAT!r} only")
            raise ProgressError(f"{source}: format {fmt!r}, {why}; start a new campaign (--out)")
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                raise ProgressError(f"{source}: no '{f.name}'")
            v = d[f.name]
            want = {"int": int, "bool": bool, "str": str, "list": list}[str(f.type)]
            ok = isinstance(v, want) and (want is not int or not isinstance(v, bool))
            if not ok:
                raise ProgressError(f"{source}: '{f.name}' = {v!r} is not {f.type}")
            kw[f.name] = v
        try:
            kw["attempts"] = [AttemptResult.from_json_dict(a) for a in kw["attempts"]]
        except (TypeError, ValueError, AttributeError) as exc:
            raise ProgressError(f"{source}: an attempt cannot be read back ({exc})") from None
        return cls(**kw)

    def save(self, path: str | Path, wall_x_m: float = math.nan) -> None:
        """Write progress.json atomically (an interrupted save leaves the previous one)."""
        text = json.dumps(self.to_json_dict(wall_x_m), indent=1, sort_keys=True, default=str)
        atomic_write_bytes(str(path), text.encode("utf-8"))

    @classmethod
    def load(cls, path: str | Path) -> "CampaignProgress":
        """Read progress.json (ProgressError when missing, not JSON or not a progress file of this format)."""
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise ProgressError(f"{p}: no such file (not a campaign directory)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ProgressError(f"{p}: not readable as JSON ({exc})") from None
        return cls.from_json_dict(d, str(p))
