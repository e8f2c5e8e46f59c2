"""Persistent ILC state of one perching campaign (sec. 5.6: "iteration" = version of U_d_hat).

Layout of a campaign directory:
  index.json       every flight attempt (accepted or refused, with reason) and its provenance, the
                   campaign's reference sha256, and a sha256 checksum of the index content itself
  ud_0001.npz ...  the U_d_hat estimate produced by each accepted update (arrays only, no pickle)

Writes are atomic (temporary file in the same directory, fsync, rename, fsync of the directory):
the U_d file first, then the index, so a crash leaves at most an unreferenced file behind.
Opening never rewrites existing files; a corrupt index or U_d file, a missing U_d file, or a
reference hash mismatch raises :class:`IlcStateError` and leaves everything on disk as it was.
A store is never reset silently (sec. 5.6: the estimate is kept across repairs).
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import zipfile
from typing import Mapping, NamedTuple

import numpy as np

from bee_common.atomic_io import atomic_write_bytes

INDEX_NAME = "index.json"
FORMAT = "bee_ilc.ilc_state/1"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


class IlcStateError(RuntimeError):
    """The campaign directory is inconsistent, corrupt or belongs to another reference."""


# ----------------------------------------------------------------------------------------------
# File helpers (also used for the reference trajectory file)

def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str) -> str:
    """Hex sha256 of the file at ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """An .npz archive of ``arrays`` with fixed timestamps and order, so equal data gives equal bytes."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype == object:
                raise ValueError(f"array {name!r} has dtype object; only plain arrays are stored")
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def write_npz_atomic(path: str, arrays: Mapping[str, np.ndarray]) -> str:
    """Atomically write a reproducible .npz; returns its sha256 hex digest."""
    data = npz_bytes(arrays)
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Provenance:
    """One flight attempt as recorded in the campaign index."""

    attempt: int                    # 1, 2, ... over the whole campaign
    flown_iteration: int            # U_d_hat version flown (0 = no ILC correction)
    accepted: bool                  # the flight updated U_d_hat
    reason: str                     # why it was accepted or refused
    record_path: str                # flight record the update was computed from
    reference_path: str
    reference_sha256: str
    delta_norm: float               # weighted norm of delta_j (eq. 56), nan if not computed
    n_used: int                     # ILC grid samples used (partial flights: fewer)
    truncated: bool                 # the flight ended before the reference did
    time_s: float                   # wall-clock UNIX time supplied by the caller
    result_iteration: int | None    # the new iteration if accepted
    u_d_file: str | None            # file name of the new U_d_hat, relative to the campaign dir
    u_d_sha256: str | None
    guard: dict | None = None       # divergence guard: action, |delta| vs base, step fraction (bee_ilc.ilc);
                                    # None in campaigns stored before the guard existed
    delta_rms: list | None = None   # RMS per delta component (ComputeFeedforward.delta_rms), [] if not computed;
                                    # None in campaigns stored before it was kept
    mocap_outliers_rejected: int | None = None   # mocap frames dropped as outliers; None: not computed / not kept


class Snapshot(NamedTuple):
    """Latest estimate: iteration 0 with ``u_d`` None means no accepted update yet (U_d_hat = 0)."""

    iteration: int
    u_d: np.ndarray | None
    provenance: Provenance | None


def _provenance(entry: dict) -> Provenance:
    e = dict(entry)
    e["delta_norm"] = float("nan") if e["delta_norm"] is None else float(e["delta_norm"])
    return Provenance(**e)


def _index_checksum(body: dict) -> str:
    return sha256_bytes(json.dumps(body, sort_keys=True).encode())


class IlcStore:
    """U_d_hat estimates and attempt history of one campaign directory.

    ``IlcStore(directory, reference_sha256)`` opens the campaign (creating it if the directory has
    no index and no state files); it raises :class:`IlcStateError` if the campaign was started with
    another reference, or if any state file fails its checksum.
    """

    def __init__(self, directory: str, reference_sha256: str, reference_path: str = ""):
        if not isinstance(reference_sha256, str) or len(reference_sha256) != 64:
            raise ValueError(f"reference_sha256 must be a 64-character hex string, got {reference_sha256!r}")
        self.directory = os.path.abspath(directory)
        self.reference_sha256 = reference_sha256
        self._index_path = os.path.join(self.directory, INDEX_NAME)
        if not os.path.exists(self._index_path):
            stray = sorted(f for f in os.listdir(self.directory) if f.startswith("ud_")) \
                if os.path.isdir(self.directory) else []
            if stray:
                raise IlcStateError(
                    f"{self.directory}: U_d files {stray[:3]} present but {INDEX_NAME} is missing; "
                    "refusing to start a new campaign over them (restore the index or use a new directory)")
            os.makedirs(self.directory, exist_ok=True)
            self._body = {"format": FORMAT, "reference_sha256": reference_sha256,
                          "reference_path": reference_path, "entries": []}
            self._write_index()
        self._body = self._read_index()
        if self._body["reference_sha256"] != reference_sha256:
            raise IlcStateError(
                f"{self._index_path}: campaign was started with reference sha256 "
                f"{self._body['reference_sha256']} ({self._body.get('reference_path', '')!r}), "
                f"but reference {reference_path!r} has sha256 {reference_sha256}; the ILC state is not reset "
                "silently: use a new campaign directory for a new reference")
        for entry in self._body["entries"]:
            if entry["u_d_file"] is not None:
                self._load_ud(entry)          # verifies every stored estimate

    # -- reading -------------------------------------------------------------------------------
    def _read_index(self) -> dict:
        try:
            with open(self._index_path, "rb") as fh:
                raw = fh.read()
            doc = json.loads(raw.decode())
            checksum = doc.pop("checksum")
        except (OSError, ValueError, KeyError, AttributeError, TypeError) as exc:
            raise IlcStateError(f"{self._index_path}: unreadable or truncated ILC index ({exc}); "
                                "files left unchanged") from exc
        if not isinstance(doc, dict) or _index_checksum(doc) != checksum:
            raise IlcStateError(f"{self._index_path}: ILC index checksum mismatch (corrupt or edited); "
                                "files left unchanged")
        if doc.get("format") != FORMAT:
            raise IlcStateError(f"{self._index_path}: unknown format {doc.get('format')!r}, expected {FORMAT!r}")
        return doc

    def _load_ud(self, entry: dict) -> np.ndarray:
        path = os.path.join(self.directory, entry["u_d_file"])
        try:
            digest = sha256_file(path)
        except OSError as exc:
            raise IlcStateError(f"{path}: U_d file of iteration {entry['result_iteration']} is missing "
                                f"({exc}); files left unchanged") from exc
        if digest != entry["u_d_sha256"]:
            raise IlcStateError(f"{path}: U_d file of iteration {entry['result_iteration']} fails its sha256 "
                                "checksum (corrupt or truncated); files left unchanged")
        with np.load(path, allow_pickle=False) as z:
            return np.array(z["u_d"], dtype=float)

    def latest_arrays(self) -> dict:
        """Every array stored with the latest estimate (``u_d`` and, if any, the guard's), checksum-verified."""
        for entry in reversed(self._body["entries"]):
            if entry["accepted"]:
                self._load_ud(entry)
                with np.load(os.path.join(self.directory, entry["u_d_file"]), allow_pickle=False) as z:
                    return {k: np.array(z[k]) for k in z.files}
        return {}

    def history(self) -> tuple[Provenance, ...]:
        """Every attempt, oldest first."""
        return tuple(_provenance(e) for e in self._body["entries"])

    def latest(self) -> Snapshot:
        """(iteration, U_d_hat (N, 2) or None, provenance of the update that produced it)."""
        for entry in reversed(self._body["entries"]):
            if entry["accepted"]:
                return Snapshot(entry["result_iteration"], self._load_ud(entry), _provenance(entry))
        return Snapshot(0, None, None)

    # -- writing -------------------------------------------------------------------------------
    def _write_index(self) -> None:
        doc = dict(self._body)
        doc["checksum"] = _index_checksum(self._body)
        atomic_write_bytes(self._index_path, json.dumps(doc, sort_keys=True, indent=1, allow_nan=False).encode())

    def commit(self, u_d: np.ndarray | None, *, accepted: bool, reason: str, record_path: str,
               delta_norm: float, n_used: int, truncated: bool, time_s: float,
               reference_path: str = "", flown_iteration: int | None = None, guard: dict | None = None,
               extra_arrays: Mapping[str, np.ndarray] | None = None, delta_rms=None,
               mocap_outliers_rejected: int | None = None) -> Provenance:
        """Record one attempt; if ``accepted``, store ``u_d`` (N, 2) as the next iteration.

        ``guard`` (JSON-able scalars) goes into the index entry, ``extra_arrays`` into the estimate's file;
        ``delta_rms`` and ``mocap_outliers_rejected`` (the rest of the answer) into the entry, so that the
        answer can be given again without computing it again (:func:`committed_answer`)."""
        if not np.isfinite(time_s):
            raise ValueError(f"time_s must be finite, got {time_s!r}")
        if _index_checksum(self._read_index()) != _index_checksum(self._body):
            raise IlcStateError(f"{self._index_path} changed on disk since it was opened (another writer?)")
        current = self.latest()
        entry = {
            "attempt": len(self._body["entries"]) + 1,
            "flown_iteration": current.iteration if flown_iteration is None else int(flown_iteration),
            "accepted": bool(accepted), "reason": str(reason), "record_path": str(record_path),
            "reference_path": str(reference_path or self._body.get("reference_path", "")),
            "reference_sha256": self.reference_sha256,
            "delta_norm": float(delta_norm) if np.isfinite(delta_norm) else None,   # strict JSON
            "n_used": int(n_used), "truncated": bool(truncated), "time_s": float(time_s),
            "result_iteration": None, "u_d_file": None, "u_d_sha256": None,
        }
        if delta_rms is not None:
            entry["delta_rms"] = [float(v) if np.isfinite(v) else None for v in delta_rms]     # strict JSON
        if mocap_outliers_rejected is not None:
            entry["mocap_outliers_rejected"] = int(mocap_outliers_rejected)
        if guard is not None:
            entry["guard"] = {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                              for k, v in guard.items()}                                   # strict JSON
        if accepted:
            u_d = np.asarray(u_d, dtype=float)
            if u_d.ndim != 2 or u_d.shape[1] != 2 or not np.all(np.isfinite(u_d)):
                raise ValueError(f"u_d must be a finite (N, 2) array, got shape {u_d.shape}")
            if current.u_d is not None and current.u_d.shape != u_d.shape:
                raise ValueError(f"u_d shape {u_d.shape} differs from iteration {current.iteration}'s "
                                 f"{current.u_d.shape}")
            iteration = current.iteration + 1
            name = f"ud_{iteration:04d}.npz"
            extra = dict(extra_arrays or {})
            if "u_d" in extra:
                raise ValueError("extra_arrays must not contain 'u_d'")
            digest = write_npz_atomic(os.path.join(self.directory, name), {**extra, "u_d": u_d})
            entry.update(result_iteration=iteration, u_d_file=name, u_d_sha256=digest)
        self._body = dict(self._body, entries=self._body["entries"] + [entry])
        self._write_index()
        return _provenance(entry)


def committed_answer(history, record_path: str, flown_iteration: int, iteration: int) -> Provenance | None:
    """The answer already committed for ``record_path`` flown with estimate ``flown_iteration``, if it is still
    the answer in force for a server holding ``iteration``; else None (compute it, or refuse the request).

    A caller that lost the answer (it died after the commit, before it noted the result) asks again and gets the
    same answer instead of a refusal or a second update from the same flight: an accepted update counts when it
    produced ``iteration`` (the latest estimate), a refusal when the server still holds the estimate flown.
    ``history``: :meth:`IlcStore.history`, oldest first; ``record_path`` as committed (resolved)."""
    for e in reversed(tuple(history)):
        if e.record_path == str(record_path) and e.flown_iteration == int(flown_iteration):
            current = e.result_iteration == iteration if e.accepted else e.flown_iteration == iteration
            return e if current else None
    return None
