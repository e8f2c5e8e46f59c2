"""Persist the adaptive estimates (the robot's trim) between flights.

The paper starts every flight from the previous flight's estimates (sec. 5.2, 6.1, fig. 16).
The file is JSON (hence also valid YAML), written atomically: a temporary file in the same
directory, flushed and fsync'ed, then renamed over the target. A corrupt, incomplete or
non-finite file is rejected with :class:`TrimStoreError` (a ValueError) naming the problem.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from bee_common.atomic_io import atomic_write_text
from bee_common.schema import rename_old_keys
from bee_control.adaptive_tracking import AdaptiveEstimates

FORMAT = "beeflight-trim"
VERSION = 2            # 2: the torques are "tau_o_n_m"; a version 1 file ("tau_o_nm") is read with it renamed
_RENAMED_VERSIONS = (1,)


class TrimStoreError(ValueError):
    """The trim file cannot be used."""


def save_trim(path: str | Path, estimates: AdaptiveEstimates, note: str = "") -> None:
    """Write ``estimates`` to ``path`` atomically (temp file + rename)."""
    vals = (estimates.t_o_mps2, estimates.eps_i, estimates.eps_j, *estimates.tau_o_n_m)
    if len(estimates.tau_o_n_m) != 3 or not all(math.isfinite(float(v)) for v in vals):
        raise ValueError(f"estimates must be finite with 3 torques, got {estimates!r}")
    doc = {"format": FORMAT, "version": VERSION, "note": str(note),
           "t_o_mps2": float(estimates.t_o_mps2), "eps_i": float(estimates.eps_i),
           "eps_j": float(estimates.eps_j),
           "tau_o_n_m": [float(t) for t in estimates.tau_o_n_m]}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


def load_trim(path: str | Path) -> AdaptiveEstimates:
    """Read estimates written by :func:`save_trim`; TrimStoreError if unusable."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise TrimStoreError(f"trim file {path}: cannot read ({exc.strerror})") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TrimStoreError(f"trim file {path}: corrupt JSON ({exc.msg} at line "
                             f"{exc.lineno})") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise TrimStoreError(f"trim file {path}: not a {FORMAT} file")
    if doc.get("version") in _RENAMED_VERSIONS:
        try:
            doc = rename_old_keys(doc, f"trim file {path}")
        except ValueError as exc:
            raise TrimStoreError(str(exc)) from None
    elif doc.get("version") != VERSION:
        raise TrimStoreError(f"trim file {path}: unsupported version {doc.get('version')!r}")
    missing = [k for k in ("t_o_mps2", "eps_i", "eps_j", "tau_o_n_m") if k not in doc]
    if missing:
        raise TrimStoreError(f"trim file {path}: missing {', '.join(missing)}")

    def num(key, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TrimStoreError(f"trim file {path}: {key} must be a finite number, got {v!r}")
        return float(v)

    tau = doc["tau_o_n_m"]
    if not isinstance(tau, list) or len(tau) != 3:
        raise TrimStoreError(f"trim file {path}: tau_o_n_m must be a list of 3 numbers")
    return AdaptiveEstimates(num("t_o_mps2", doc["t_o_mps2"]), num("eps_i", doc["eps_i"]),
                             num("eps_j", doc["eps_j"]),
                             tuple(num(f"tau_o_n_m[{i}]", t) for i, t in enumerate(tau)))


def load_trim_or(path: str | Path, default: AdaptiveEstimates) -> AdaptiveEstimates:
    """``load_trim(path)`` when the file exists, else ``default`` (a corrupt file still raises)."""
    if not Path(path).exists():
        return default
    return load_trim(path)
