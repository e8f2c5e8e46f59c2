"""Reference trajectories for the controllers (plain Python per sample, numpy per trajectory).

* :class:`ReferenceSample` - the flat-output reference the controllers consume: position and its
  first four derivatives (eq. 13 needs up to r_d^(3); eq. 28 needs r_d^(4)).
* :class:`Setpoint` - a constant position (hover).
* :class:`PolynomialTrajectory` - the trajectory-following test of section 5.3 / figure 9: three
  waypoints in a given duration, derivatives 1-4 zero at both ends.
* :class:`SampledTrajectory` - the perching reference file written by bee_ilc (docs/conventions.md).
* :func:`perch_start_time` - the start-time shift of section 4.4, eq. (63).
* :class:`FeedforwardTable` - the ILC feedforward (section 4.5) indexed by trajectory time.

All positions are world-frame metres; a trajectory's ``sample(t_traj_s)`` takes *trajectory*
time (0 at the trajectory start) and holds the end samples outside [0, duration].

The per-sample evaluations are kernels (bee_common.jit) writing a reference row (layout RS_*);
``sample()`` and the flight manager's block loop call the same kernels on the same tables.
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Protocol, Sequence

import numpy as np

from bee_common import jit

Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)

# reference row: position, velocity, acceleration, jerk, snap (3 each), trajectory time
RS_POS, RS_VEL, RS_ACC, RS_JERK, RS_SNAP, RS_T = 0, 3, 6, 9, 12, 15
RS_N = 16


@dataclasses.dataclass(frozen=True, slots=True)
class ReferenceSample:
    """Reference at one instant, world frame. ``t_s``: trajectory time of the sample."""
    t_s: float
    position_m: Vec3
    velocity_mps: Vec3 = _ZERO3
    accel_mps2: Vec3 = _ZERO3
    jerk_mps3: Vec3 = _ZERO3
    snap_mps4: Vec3 = _ZERO3


@dataclasses.dataclass(frozen=True, slots=True)
class Feedforward2D:
    """One ILC feedforward sample (section 4.5): thrust offset [m/s^2] and planar torque
    tau_bar [rad/s^2] about the world -J axis (docs/conventions.md)."""
    d_thrust_mps2: float = 0.0
    d_tau_bar_radps2: float = 0.0


def reference_from_row(v: list, o: int) -> ReferenceSample:
    """The :class:`ReferenceSample` of a reference row (a list of floats) at index ``o``."""
    return ReferenceSample(v[o + RS_T], (v[o], v[o + 1], v[o + 2]), (v[o + 3], v[o + 4], v[o + 5]),
                           (v[o + 6], v[o + 7], v[o + 8]), (v[o + 9], v[o + 10], v[o + 11]),
                           (v[o + 12], v[o + 13], v[o + 14]))


def reference_to_row(r: ReferenceSample, row: np.ndarray, o: int) -> None:
    """Write a :class:`ReferenceSample` into a row at index ``o``."""
    row[o:o + RS_N] = (*r.position_m, *r.velocity_mps, *r.accel_mps2, *r.jerk_mps3, *r.snap_mps4,
                       r.t_s)


class Reference(Protocol):
    """What the flight manager needs from a reference."""
    duration_s: float

    def sample(self, t_traj_s: float) -> ReferenceSample: ...


def _vec3(name: str, v: Sequence[float]) -> Vec3:
    try:
        out = tuple(float(x) for x in v)
    except TypeError:
        raise ValueError(f"{name} must be a 3-sequence of numbers, got {v!r}") from None
    if len(out) != 3 or not all(math.isfinite(x) for x in out):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return out  # type: ignore[return-value]


class Setpoint:
    """A constant position reference (all derivatives zero)."""

    duration_s = math.inf

    def __init__(self, position_m: Sequence[float]) -> None:
        self.position_m = _vec3("position_m", position_m)

    def sample(self, t_traj_s: float) -> ReferenceSample:
        return ReferenceSample(t_traj_s, self.position_m)


# ----------------------------------------------------------------------------------------
# polynomial trajectory (section 5.3, figure 9)
# ----------------------------------------------------------------------------------------
_DEG = 10  # 11 constraints per axis: 5 at each end (position, derivatives 1-4 zero) + midpoint


def _poly_row(t: float, k: int) -> np.ndarray:
    """Row of the k-th derivative of sum_i c_i t^i evaluated at t."""
    row = np.zeros(_DEG + 1)
    for i in range(k, _DEG + 1):
        row[i] = math.factorial(i) / math.factorial(i - k) * t ** (i - k)
    return row


class PolynomialTrajectory:
    """One degree-10 polynomial per axis through three waypoints (figure 9).

    ``p(0) = w0``, ``p(t_mid) = w1``, ``p(T) = w2`` and derivatives 1-4 zero at t = 0 and
    t = T (section 5.3). A single polynomial (rather than two 9th-order pieces that would
    stop at the middle waypoint) flies through the middle point smoothly; 11 constraints
    fix the 11 coefficients uniquely. Default waypoints move 5 cm in X and 2 cm up and
    back in Z over 1.5 s (per-axis peaks |v| 0.085 m/s, |a| 0.36 m/s^2, |jerk| 2.1 m/s^3,
    |snap| 15 m/s^4). Waypoints are relative to ``origin_m`` (world frame).
    """

    def __init__(self, waypoints_m: Sequence[Sequence[float]] = (
            (0.0, 0.0, 0.0), (0.03, 0.0, 0.02), (0.05, 0.0, 0.0)),
            duration_s: float = 1.5, mid_time_s: float | None = None,
            origin_m: Sequence[float] = _ZERO3) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        if len(waypoints_m) != 3:
            raise ValueError(f"waypoints_m must hold 3 waypoints, got {len(waypoints_m)}")
        org = _vec3("origin_m", origin_m)
        wps = [tuple(a + o for a, o in zip(_vec3(f"waypoints_m[{i}]", w), org))
               for i, w in enumerate(waypoints_m)]
        t_mid = 0.5 * duration_s if mid_time_s is None else float(mid_time_s)
        if not 0.0 < t_mid < duration_s:
            raise ValueError(f"mid_time_s must lie in (0, duration_s), got {mid_time_s!r}")
        self.duration_s = float(duration_s)
        self.waypoints_m = tuple(wps)
        rows = [_poly_row(0.0, k) for k in range(5)] + [_poly_row(t_mid, 0)] + \
               [_poly_row(self.duration_s, k) for k in range(5)]
        a = np.array(rows)
        coef = []
        for axis in range(3):
            b = np.zeros(_DEG + 1)
            b[0], b[5], b[6] = wps[0][axis], wps[1][axis], wps[2][axis]
            coef.append(np.linalg.solve(a, b))
        # coefficients of derivative k per axis (row 3 k + axis), highest power first (Horner),
        # padded with leading zeros to _DEG + 1
        self._h = np.zeros((15, _DEG + 1))
        for k in range(5):
            for axis in range(3):
                p = np.polynomial.Polynomial(coef[axis]).deriv(k) if k else \
                    np.polynomial.Polynomial(coef[axis])
                cs = p.coef[::-1]
                self._h[3 * k + axis, _DEG + 1 - cs.size:] = cs
        self._row = np.zeros(RS_N)

    def kernel_table(self) -> tuple[int, np.ndarray, float, float]:
        """(kind, table, duration, dt) for the flight manager's block loop."""
        return REF_POLY, self._h, self.duration_s, 0.0

    def sample(self, t_traj_s: float) -> ReferenceSample:
        """Reference at trajectory time ``t_traj_s`` [s] (held at the ends)."""
        row = self._row
        poly_kernel(self._h, self.duration_s, t_traj_s, row, 0)
        return reference_from_row(row.tolist(), 0)


@jit.kernel
def poly_kernel(h, duration_s, t_traj_s, row, o):
    """Horner evaluation of the 15 polynomials of ``h`` at ``t_traj_s`` held to [0, duration]
    (outside it at rest at the end point) into ``row[o:o + RS_N]``."""
    t = t_traj_s
    if 0.0 > t:
        t = 0.0
    if duration_s < t:
        t = duration_s
    for i in range(15):
        acc = 0.0
        for c in range(h.shape[1]):
            acc = acc * t + h[i, c]
        row[o + i] = acc
    if t != t_traj_s:  # outside the trajectory: at rest at the end point
        for i in range(3, 15):
            row[o + i] = 0.0
    row[o + RS_T] = t_traj_s


# ----------------------------------------------------------------------------------------
# sampled reference (.npz written by bee_ilc)
# ----------------------------------------------------------------------------------------
_NPZ_VECTORS = ("position_m", "velocity_mps", "accel_mps2", "jerk_mps3", "snap_mps4")


class SampledTrajectory:
    """A reference on a uniform time grid, linearly interpolated; positions offset by ``origin_m``.

    Arrays: ``t_s (N,)`` uniform and increasing, and ``position_m, velocity_mps, accel_mps2,
    jerk_mps3, snap_mps4`` each ``(N, 3)`` in trajectory-relative coordinates. Trajectory time
    is ``t_s - t_s[0]``. Optional ``tilt_rad (N,)``, ``u_ff (N, 2)`` and ``meta`` are kept.
    """

    def __init__(self, t_s: np.ndarray, position_m: np.ndarray, velocity_mps: np.ndarray,
                 accel_mps2: np.ndarray, jerk_mps3: np.ndarray, snap_mps4: np.ndarray,
                 origin_m: Sequence[float] = _ZERO3, tilt_rad: np.ndarray | None = None,
                 u_ff: np.ndarray | None = None, meta: dict | None = None) -> None:
        t = np.asarray(t_s, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"t_s must be 1-D with at least 2 samples, got shape {t.shape}")
        dt = np.diff(t)
        if not np.all(np.isfinite(t)) or np.any(dt <= 0.0) or \
                np.max(np.abs(dt - dt.mean())) > 1e-6 * max(dt.mean(), 1e-12) + 1e-12:
            raise ValueError("t_s must be finite, increasing and uniformly spaced")
        self.origin_m = _vec3("origin_m", origin_m)
        arrays = {}
        for name, arr in zip(_NPZ_VECTORS, (position_m, velocity_mps, accel_mps2, jerk_mps3,
                                            snap_mps4)):
            a = np.asarray(arr, dtype=float)
            if a.shape != (t.size, 3):
                raise ValueError(f"{name} must have shape ({t.size}, 3), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} contains non-finite values")
            arrays[name] = a
        self.t_s = t - t[0]
        self.dt_s = float(dt.mean())
        self.duration_s = float(self.t_s[-1])
        self.position_m = arrays["position_m"] + np.asarray(self.origin_m)
        self.velocity_mps = arrays["velocity_mps"]
        self.accel_mps2 = arrays["accel_mps2"]
        self.jerk_mps3 = arrays["jerk_mps3"]
        self.snap_mps4 = arrays["snap_mps4"]
        self.tilt_rad = None if tilt_rad is None else np.asarray(tilt_rad, dtype=float)
        self.u_ff = None if u_ff is None else np.asarray(u_ff, dtype=float)
        self.meta = dict(meta or {})
        stacked = np.hstack([self.position_m, self.velocity_mps, self.accel_mps2,
                             self.jerk_mps3, self.snap_mps4])
        self._tab = np.ascontiguousarray(stacked, dtype=np.float64)
        self._n = t.size
        self._row = np.zeros(RS_N)

    def kernel_table(self) -> tuple[int, np.ndarray, float, float]:
        """(kind, table, duration, dt) for the flight manager's block loop."""
        return REF_SAMPLED, self._tab, self.duration_s, self.dt_s

    @classmethod
    def from_npz(cls, path: str | Path, origin_m: Sequence[float] = _ZERO3) -> "SampledTrajectory":
        """Load the reference file of docs/conventions.md; ``origin_m`` places it in the world."""
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise ValueError(f"path: cannot read reference file {path}: {exc}") from exc
        missing = [k for k in ("t_s",) + _NPZ_VECTORS if k not in data]
        if missing:
            raise ValueError(f"path: reference file {path} lacks {', '.join(missing)}")
        meta = {}
        if "meta" in data:
            try:
                meta = json.loads(str(data["meta"]))
            except json.JSONDecodeError as exc:
                raise ValueError(f"path: reference file {path} has a bad meta string") from exc
        return cls(data["t_s"], *(data[k] for k in _NPZ_VECTORS), origin_m=origin_m,
                   tilt_rad=data.get("tilt_rad"), u_ff=data.get("u_ff"), meta=meta)

    def sample(self, t_traj_s: float) -> ReferenceSample:
        """Linear interpolation at trajectory time ``t_traj_s`` [s]; the first sample before
        the start; after the end the last position at rest (zero derivatives)."""
        row = self._row
        sampled_kernel(self._tab, self.dt_s, self.duration_s, t_traj_s, row, 0)
        return reference_from_row(row.tolist(), 0)


@jit.kernel
def sampled_kernel(tab, dt_s, duration_s, t_traj_s, row, o):
    """Linear interpolation of the rows of ``tab`` (uniform grid ``dt_s``) into ``row[o:o + RS_N]``."""
    x = t_traj_s / dt_s
    n = tab.shape[0]
    if x <= 0.0:
        for c in range(15):
            row[o + c] = tab[0, c]
    else:
        i = int(x)
        if i >= n - 1:
            for c in range(15):
                row[o + c] = tab[n - 1, c]
            if not t_traj_s <= duration_s:  # after the end: the last position at rest
                for c in range(3, 15):
                    row[o + c] = 0.0
        else:
            f = x - i
            for c in range(15):
                a = tab[i, c]
                row[o + c] = a + f * (tab[i + 1, c] - a)
    row[o + RS_T] = t_traj_s


REF_CONST = 0      # kinds of reference tables of the block loop: a setpoint (row 0 = its position),
REF_POLY = 1       # PolynomialTrajectory, SampledTrajectory, any other object with sample() (Python)
REF_SAMPLED = 2
REF_OTHER = 3


@jit.kernel
def reference_kernel(kind, tab, duration_s, dt_s, t_traj_s, row, o):
    """The reference of a table of ``kind`` at trajectory time ``t_traj_s`` into ``row[o:]``."""
    if kind == REF_POLY:
        poly_kernel(tab, duration_s, t_traj_s, row, o)
    elif kind == REF_SAMPLED:
        sampled_kernel(tab, dt_s, duration_s, t_traj_s, row, o)
    elif kind == REF_CONST:
        for c in range(3):
            row[o + c] = tab[0, c]
        for c in range(3, 15):
            row[o + c] = 0.0
        row[o + RS_T] = t_traj_s


# ----------------------------------------------------------------------------------------
# eq. (63): start-time shift
# ----------------------------------------------------------------------------------------
def perch_start_time(ref: SampledTrajectory, x0_m: float, xi_per_s: float = 0.0) -> float:
    """Trajectory time t0' [s] at which to join ``ref`` when starting at rest at X = ``x0_m``.

    Eq. (63) as printed, X0 = X_ref(t0') + int_{t0'}^{tf} X_dot_ref(t) dt, is an identity
    (its right side is X_ref(tf) for every t0'). What section 4.4 means ("the extra distance
    at the beginning would eventually be cancelled out by the deficit in the initial
    velocity") is: a robot starting at rest while the reference moves at X_dot_ref(t0') gets
    the same accelerations (feedforward inputs) and so keeps, to first order, the velocity
    deficit X_dot_ref(t0') for the rest of the trajectory; it ends at X_ref(tf) iff

        X0 = X_ref(t0') + int_{t0'}^{tf} X_dot_ref(t0') dt = X_ref(t0') + X_dot_ref(t0') (tf - t0').

    With the linear drag of eq. (45) (``xi_per_s`` > 0) the deficit decays and the integral
    becomes X_dot_ref(t0') (1 - exp(-xi (tf - t0'))) / xi. Returns the earliest root on the
    grid (linear interpolation); 0 when the robot is at or behind the start. ``x0_m`` is a
    world X [m] (the reference includes its origin).
    """
    if not math.isfinite(x0_m):
        raise ValueError(f"x0_m must be finite, got {x0_m!r}")
    if not (math.isfinite(xi_per_s) and xi_per_s >= 0.0):
        raise ValueError(f"xi_per_s must be >= 0, got {xi_per_s!r}")
    t = ref.t_s
    x = ref.position_m[:, 0]
    v = ref.velocity_mps[:, 0]
    rest = ref.duration_s - t
    if xi_per_s > 0.0:
        travel = v * -np.expm1(-xi_per_s * rest) / xi_per_s
    else:
        travel = v * rest
    h = x + travel - x0_m  # increasing from <= 0 at the start to X_ref(tf) - X0 at the end
    if h[0] >= 0.0:
        return 0.0
    idx = np.flatnonzero(h >= 0.0)
    if idx.size == 0:
        raise ValueError(f"x0_m = {x0_m!r} lies beyond the reference end point "
                         f"X_ref(tf) = {x[-1]!r}")
    k = int(idx[0])
    frac = -h[k - 1] / (h[k] - h[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


# ----------------------------------------------------------------------------------------
# ILC feedforward table (section 4.5)
# ----------------------------------------------------------------------------------------
class FeedforwardTable:
    """ILC corrections on a uniform grid starting at trajectory time ``t0_s``.

    ``d_thrust_mps2[n]`` and ``d_tau_bar_radps2[n]`` at ``t0_s + n dt_s``; linear
    interpolation inside, zero outside (the correction only exists along the trajectory).
    """

    def __init__(self, t0_s: float, dt_s: float, d_thrust_mps2: Sequence[float],
                 d_tau_bar_radps2: Sequence[float]) -> None:
        if not math.isfinite(t0_s):
            raise ValueError(f"t0_s must be finite, got {t0_s!r}")
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        thr = np.asarray(d_thrust_mps2, dtype=float).ravel()
        tau = np.asarray(d_tau_bar_radps2, dtype=float).ravel()
        if thr.size != tau.size or thr.size == 0:
            raise ValueError(f"d_thrust_mps2 ({thr.size}) and d_tau_bar_radps2 ({tau.size}) "
                             "must be non-empty and equally long")
        if not (np.all(np.isfinite(thr)) and np.all(np.isfinite(tau))):
            raise ValueError("d_thrust_mps2 / d_tau_bar_radps2 contain non-finite values")
        self.t0_s, self.dt_s = float(t0_s), float(dt_s)
        self._tab = np.ascontiguousarray(np.vstack([thr, tau]), dtype=np.float64)
        self._n = thr.size
        self.duration_s = (self._n - 1) * self.dt_s
        self._row = np.zeros(3)

    def kernel_table(self) -> tuple[np.ndarray, float, float]:
        """(table [thrust row; tau_bar row], t0, dt) for the flight manager's block loop."""
        return self._tab, self.t0_s, self.dt_s

    def sample(self, t_traj_s: float) -> Feedforward2D:
        """Feedforward at trajectory time ``t_traj_s`` [s]."""
        row = self._row
        feedforward_kernel(self._tab, self.t0_s, self.dt_s, t_traj_s, row, 0)
        return Feedforward2D(float(row[1]), float(row[2]))


@jit.kernel
def feedforward_kernel(tab, t0_s, dt_s, t_traj_s, row, o):
    """Linear interpolation of the feedforward table: row[o:o + 3] = (1, d_thrust, d_tau_bar)."""
    x = (t_traj_s - t0_s) / dt_s
    n = tab.shape[1]
    row[o] = 1.0
    if x < 0.0 or x > n - 1:
        row[o + 1] = 0.0
        row[o + 2] = 0.0
    elif n == 1:
        row[o + 1] = tab[0, 0]
        row[o + 2] = tab[1, 0]
    else:
        i = min(int(x), n - 2)
        f = x - i
        row[o + 1] = tab[0, i] + f * (tab[0, i + 1] - tab[0, i])
        row[o + 2] = tab[1, i] + f * (tab[1, i + 1] - tab[1, i])


@jit.on_warm_up("bee_control.reference")
def _warm_up() -> None:
    PolynomialTrajectory().sample(0.3)
    t = np.arange(5) * 0.01
    z = np.zeros((5, 3))
    SampledTrajectory(t, z, z, z, z, z).sample(0.015)
    FeedforwardTable(0.0, 0.01, [0.0, 1.0], [0.0, 1.0]).sample(0.005)

