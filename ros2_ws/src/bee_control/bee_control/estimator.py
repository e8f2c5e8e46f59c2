"""State estimator: 500 Hz motion capture in, a full state at every 100 us control step out.

Section 5.1: there is no direct velocity or rate measurement; velocities and rates are
filtered derivatives of the motion-capture pose. Here:

* translation: per world axis a fixed-gain polynomial observer with state (X, X_dot, X_ddot,
  X^(3)) (a constant-jerk model, so polynomial motion up to cubic is followed without lag);
  the acceleration feeds Gamma = |r_ddot - g| or its projection (eq. 11 text);
* rotation: the same idea on SO(3) with state (q, omega, omega_dot, omega_ddot) in the body
  frame: the innovation is the body rotation vector log(q_pred^-1 q_meas) between the
  predicted and the measured attitude;
* each filter's gains put all observer poles at exp(-bandwidth * sample_period) (Ackermann,
  computed once); the gains are dimensionless, so irregular sample gaps are handled by
  scaling with the actual interval;
* the capture stamp is the measurement time; ``estimate(t_s)`` predicts to ``t_s`` (latency
  compensation, a parameter) and rides through dropouts by prediction, reporting ``stale_s``
  and ``valid = False`` beyond ``max_stale_s``;
* outliers: innovation gate (growing with the gap); after ``max_consecutive_rejects``
  rejections in a row the filter re-acquires the measurement (keeping the derivatives).

The filter equations are kernels (bee_common.jit: compiled with numba, or interpreted with
``BEE_JIT=0``) on a float64 state array; :class:`StateEstimator` holds that array and turns the
kernels' result codes into counters. The flight manager calls the same kernels on the same array
inside its block loop (bee_control.flight_manager), so there is one implementation of each equation.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from bee_common import jit, rotations
from bee_common.schema import param

Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
_EYE9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)

# the rotation functions of bee_common.rotations, compiled from their one source
_quat_mul = jit.kernel(getattr(rotations.quat_mul, "py_func", rotations.quat_mul))
_quat_exp = jit.kernel(getattr(rotations.quat_exp, "py_func", rotations.quat_exp))
_quat_log = jit.kernel(getattr(rotations.quat_log, "py_func", rotations.quat_log))
_quat_to_rotation = jit.kernel(getattr(rotations.quat_to_rotation, "py_func",
                                       rotations.quat_to_rotation))

# ---- state array of the estimator (float64)
S_X = 0           # per axis a: [4a .. 4a+3] = position, velocity, acceleration, jerk
S_Q = 12          # attitude quaternion xyzw
S_W = 16          # body rates, their derivative and second derivative
S_WD = 19
S_WDD = 22
S_T_LAST = 25     # capture stamp of the last accepted sample (-inf before the first)
S_N_OK = 26       # accepted samples since the last (re)start
S_REJ = 27        # rejections in a row
S_N = 28
# ---- parameter array
P_KP = 0          # 4 translational gains, 4 attitude gains
P_KQ = 4
P_WARMUP = 8
P_MAX_STALE = 9
P_PREDICT = 10
P_GATE_P = 11
P_GATE_A = 12
P_GATE_Q = 13
P_GATE_W = 14
P_MAX_REJ = 15
P_QN_ERR = 16
P_MAX_GAP = 17
P_N = 18
# ---- estimate row (float64; also the first part of the flight manager's sample row)
E_POS = 0
E_VEL = 3
E_ACC = 6
E_R = 9
E_Q = 18
E_W = 22
E_WD = 25
E_STALE = 28
E_VALID = 29
E_T = 30
E_N = 31
# ---- result codes of update_kernel
U_ACCEPTED = 0
U_RESTART = 1
U_REACQUIRED = 2
U_OUTLIER = 3
U_NONFINITE = 4
U_QUAT_NORM = 5
U_STAMP_REPEAT = 6
U_STAMP_BACK = 7


@dataclasses.dataclass(frozen=True)
class EstimatorParams:
    """Parameters of :class:`StateEstimator` (YAML group ``estimator``)."""
    sample_period_s: float = param(0.002, 1e-4, 0.1, "s",
                                   "nominal motion-capture period (VICON 500 Hz, sec. 5.1)")
    position_bandwidth_radps: float = param(
        50.0, 1.0, 500.0, "rad/s", "translational observer poles (4 repeated) at "
        "exp(-bw*T); acceleration error ~6 (w/bw)^2; noise gains grow ~bw (vel) and ~bw^2 (acc): "
        "6900 1/s^2 per unit position noise at 100 rad/s; 50 rad/s keeps the 0.15 mm mocap "
        "noise from reaching the thrust law (closed-loop runs crashed at 100)")
    attitude_bandwidth_radps: float = param(
        50.0, 1.0, 500.0, "rad/s", "attitude observer poles (4 repeated); rate noise "
        "~bw x attitude noise")
    predict_to_query_time: bool = param(
        True, doc="latency compensation: predict from the capture stamp to the query time")
    max_stale_s: float = param(0.1, 0.0, 1.0, "s",
                               "estimate invalid when the last accepted sample is older")
    position_gate_m: float = param(0.005, 1e-5, 1.0, "m",
                                   "innovation gate on position at the nominal period")
    gate_accel_mps2: float = param(30.0, 0.0, 1e4, "m/s^2",
                                   "gate growth 0.5*a*gap^2 for unmodelled acceleration")
    attitude_gate_rad: float = param(0.2, 1e-4, math.pi, "rad",
                                     "innovation gate on the attitude residual angle")
    gate_angular_accel_radps2: float = param(3000.0, 0.0, 1e6, "rad/s^2",
                                             "attitude gate growth 0.5*alpha*gap^2")
    max_consecutive_rejects: int = param(10, 1, 100000, "",
                                         "after this many rejections in a row, re-acquire")
    warmup_samples: int = param(25, 1, 100000, "", "accepted samples before valid")
    max_quat_norm_error: float = param(0.1, 0.0, 1.0, "",
                                       "reject quaternions with | |q| - 1 | above this")
    max_gap_s: float = param(0.2, 0.0, 10.0, "s",
                             "a gap longer than this restarts the filter (warm-up again)")


@dataclasses.dataclass(frozen=True, slots=True)
class Estimate:
    """Estimated state at ``t_s``. World frame for position, velocity, acceleration;
    ``rotation`` is R (body to world) as a row-major 9-tuple; rates in the body frame."""
    t_s: float
    position_m: Vec3
    velocity_mps: Vec3
    accel_mps2: Vec3
    rotation: tuple[float, ...]
    quat_xyzw: tuple[float, float, float, float]
    omega_body_radps: Vec3
    stale_s: float
    valid: bool
    omega_dot_body_radps2: Vec3 = _ZERO3


@dataclasses.dataclass(frozen=True)
class EstimatorStats:
    """Counters since construction / reset. ``rejected_invalid`` is the sum of the four kinds after it
    (a sample counts once, under the first check it fails: values, quaternion norm, stamp)."""
    accepted: int
    rejected_outlier: int        # innovation outside the gate (e.g. a 5 cm mocap jump)
    rejected_invalid: int
    reacquired: int
    rejected_nonfinite: int = 0  # NaN / inf / not a number / wrong length: stamp, position or quaternion
    rejected_quat_norm: int = 0  # | |q| - 1 | above max_quat_norm_error, or |q| = 0
    rejected_stamp_back: int = 0     # capture stamp older than the last accepted one
    rejected_stamp_repeat: int = 0   # capture stamp equal to the last accepted one

    def to_dict(self, prefix: str = "") -> dict:
        return {prefix + f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def observer_gains(n_states: int, pole: float) -> tuple[float, ...]:
    """Dimensionless gains of an n-state polynomial observer with all poles at ``pole``.

    Scaled state s_k = x^(k) T^k, transition s_i' = sum_{k>=i} s_k / (k-i)!, measurement
    after prediction; returns K with eig((I - K H) F) = pole (Ackermann's formula).
    """
    f = np.zeros((n_states, n_states))
    for i in range(n_states):
        for k in range(i, n_states):
            f[i, k] = 1.0 / math.factorial(k - i)
    c = np.zeros((1, n_states))
    c[0, 0] = 1.0
    c = c @ f
    obs = np.vstack([c @ np.linalg.matrix_power(f, i) for i in range(n_states)])
    poly = np.poly([pole] * n_states)
    phi = sum(a * np.linalg.matrix_power(f, n_states - i) for i, a in enumerate(poly))
    e_n = np.zeros((n_states, 1))
    e_n[-1, 0] = 1.0
    k = phi @ np.linalg.solve(obs, e_n)
    return tuple(float(v) for v in k.ravel())


class StateEstimator:
    """Fuses motion-capture samples into an :class:`Estimate` at any query time."""

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params or EstimatorParams()
        p = self.params
        kp = observer_gains(4, math.exp(-p.position_bandwidth_radps * p.sample_period_s))
        kq = observer_gains(4, math.exp(-p.attitude_bandwidth_radps * p.sample_period_s))
        self._p = np.array(kp + kq + (
            p.warmup_samples, p.max_stale_s, 1.0 if p.predict_to_query_time else 0.0,
            p.position_gate_m, p.gate_accel_mps2, p.attitude_gate_rad, p.gate_angular_accel_radps2,
            p.max_consecutive_rejects, p.max_quat_norm_error, p.max_gap_s), dtype=np.float64)
        assert self._p.size == P_N
        self._s = np.zeros(S_N)
        self._row = np.zeros(E_N)
        self.reset()

    def reset(self) -> None:
        """Forget all samples (invalid until warm-up again)."""
        s = self._s
        s[:] = 0.0
        s[S_Q + 3] = 1.0
        s[S_T_LAST] = -math.inf
        self._accepted = self._outliers = self._invalid = self._reacquired = 0
        self._bad = {"nonfinite": 0, "quat_norm": 0, "stamp_back": 0, "stamp_repeat": 0}

    @property
    def stats(self) -> EstimatorStats:
        b = self._bad
        return EstimatorStats(self._accepted, self._outliers, self._invalid, self._reacquired,
                              b["nonfinite"], b["quat_norm"], b["stamp_back"], b["stamp_repeat"])

    def _reject(self, kind: str) -> bool:
        self._invalid += 1
        self._bad[kind] += 1
        return False

    @property
    def last_capture_time_s(self) -> float:
        """Capture stamp of the last accepted sample (-inf before the first)."""
        return float(self._s[S_T_LAST])

    # ------------------------------------------------------------------------------------
    def update_mocap(self, capture_time_s: float, position_m: Sequence[float],
                     quat_xyzw: Sequence[float]) -> bool:
        """Feed one pose captured at ``capture_time_s`` [s]; returns True when accepted.

        Rejected: non-finite or malformed values, a non-unit quaternion, a stamp not newer
        than the last accepted one, or an innovation outside the gate.
        """
        try:
            px, py, pz = (float(v) for v in position_m)
            qx, qy, qz, qw = (float(v) for v in quat_xyzw)
            t = float(capture_time_s)
        except (TypeError, ValueError):
            return self._reject("nonfinite")
        code = update_kernel(self._s, self._p, t, px, py, pz, qx, qy, qz, qw)
        if code <= U_REACQUIRED:
            self._accepted += 1
            if code == U_REACQUIRED:
                self._outliers += 1
                self._reacquired += 1
            return True
        if code == U_OUTLIER:
            self._outliers += 1
            return False
        return self._reject(_REJECT_KIND[code])

    # ------------------------------------------------------------------------------------
    def estimate(self, t_s: float) -> Estimate:
        """State at query time ``t_s`` [s], predicted from the last accepted sample."""
        row = self._row
        estimate_kernel(self._s, self._p, t_s, row, 0)
        return estimate_from_row(row.tolist(), 0)


_REJECT_KIND = {U_NONFINITE: "nonfinite", U_QUAT_NORM: "quat_norm", U_STAMP_REPEAT: "stamp_repeat",
                U_STAMP_BACK: "stamp_back"}


def estimate_from_row(v: list, o: int) -> Estimate:
    """The :class:`Estimate` of an estimate row (a list of floats) starting at index ``o``."""
    return Estimate(v[o + E_T], (v[o], v[o + 1], v[o + 2]), (v[o + 3], v[o + 4], v[o + 5]),
                    (v[o + 6], v[o + 7], v[o + 8]), tuple(v[o + E_R:o + E_R + 9]),
                    (v[o + 18], v[o + 19], v[o + 20], v[o + 21]), (v[o + 22], v[o + 23], v[o + 24]),
                    v[o + E_STALE], v[o + E_VALID] != 0.0, (v[o + 25], v[o + 26], v[o + 27]))


def estimate_to_row(e: Estimate, row: np.ndarray, o: int) -> None:
    """Write an :class:`Estimate` (from any estimator) into a row at index ``o``."""
    row[o:o + E_N] = (*e.position_m, *e.velocity_mps, *e.accel_mps2, *e.rotation, *e.quat_xyzw,
                      *e.omega_body_radps, *e.omega_dot_body_radps2, e.stale_s,
                      1.0 if e.valid else 0.0, e.t_s)


# ----------------------------------------------------------------------------------------
# kernels (numba subset; one implementation, called by StateEstimator and the flight manager)
# ----------------------------------------------------------------------------------------
@jit.kernel
def _predict_attitude(s, h):
    """(q, omega, omega_dot) predicted ``h`` seconds ahead (body-frame Taylor series)."""
    wx, wy, wz = s[S_W], s[S_W + 1], s[S_W + 2]
    dx, dy, dz = s[S_WD], s[S_WD + 1], s[S_WD + 2]
    jx, jy, jz = s[S_WDD], s[S_WDD + 1], s[S_WDD + 2]
    hh = 0.5 * h * h
    hhh = hh * h / 3.0
    q = _quat_mul((s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3]),
                  _quat_exp(wx * h + dx * hh + jx * hhh, wy * h + dy * hh + jy * hhh,
                            wz * h + dz * hh + jz * hhh))
    return (q, (wx + dx * h + jx * hh, wy + dy * h + jy * hh, wz + dz * h + jz * hh),
            (dx + jx * h, dy + jy * h, dz + jz * h))


@jit.kernel
def estimate_kernel(s, p, t_s, row, o):
    """State at query time ``t_s`` [s] predicted from the last accepted sample, written into
    ``row[o:o + E_N]`` (layout E_*)."""
    stale = t_s - s[S_T_LAST]
    row[o + E_T] = t_s
    if s[S_N_OK] == 0.0:
        for i in range(E_N - 1):
            row[o + i] = 0.0
        row[o + E_R] = 1.0
        row[o + E_R + 4] = 1.0
        row[o + E_R + 8] = 1.0
        row[o + E_Q + 3] = 1.0
        row[o + E_STALE] = math.inf
        return
    valid = s[S_N_OK] >= p[P_WARMUP] and stale <= p[P_MAX_STALE]
    h = stale if p[P_PREDICT] != 0.0 else 0.0
    if h < 0.0:
        h = 0.0
    elif h > p[P_MAX_STALE]:
        h = p[P_MAX_STALE]
    hh = 0.5 * h * h
    hhh = hh * h / 3.0
    for ax in range(3):
        x, v, a, j = s[4 * ax], s[4 * ax + 1], s[4 * ax + 2], s[4 * ax + 3]
        row[o + E_POS + ax] = x + v * h + a * hh + j * hhh
        row[o + E_VEL + ax] = v + a * h + j * hh
        row[o + E_ACC + ax] = a + j * h
    if h > 0.0:
        q, w, wd = _predict_attitude(s, h)
    else:
        q = (s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3])
        w = (s[S_W], s[S_W + 1], s[S_W + 2])
        wd = (s[S_WD], s[S_WD + 1], s[S_WD + 2])
    r = _quat_to_rotation(q)
    for i in range(9):
        row[o + E_R + i] = r[i]
    for i in range(4):
        row[o + E_Q + i] = q[i]
    for i in range(3):
        row[o + E_W + i] = w[i]
        row[o + E_WD + i] = wd[i]
    row[o + E_STALE] = stale
    row[o + E_VALID] = 1.0 if valid else 0.0


@jit.kernel
def _restart(s, t, px, py, pz, qm):
    for i in range(S_N):
        s[i] = 0.0
    s[0], s[4], s[8] = px, py, pz
    for i in range(4):
        s[S_Q + i] = qm[i]
    s[S_T_LAST] = t
    s[S_N_OK] = 1.0


@jit.kernel
def update_kernel(s, p, t, px, py, pz, qx, qy, qz, qw):
    """One pose captured at ``t`` [s]: checks, prediction to ``t``, gate, correction of the
    fixed-gain polynomial observers. Returns a U_* code (the counters live in Python)."""
    if not math.isfinite(t + px + py + pz + qx + qy + qz + qw):
        return U_NONFINITE
    qn = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if abs(qn - 1.0) > p[P_QN_ERR] or qn == 0.0:
        return U_QUAT_NORM
    qm = (qx / qn, qy / qn, qz / qn, qw / qn)
    h = t - s[S_T_LAST]
    if h <= 0.0:
        return U_STAMP_REPEAT if h == 0.0 else U_STAMP_BACK
    if s[S_N_OK] == 0.0 or h > p[P_MAX_GAP]:
        _restart(s, t, px, py, pz, qm)
        return U_RESTART

    # prediction to the capture time
    pred = np.empty(12)
    for ax in range(3):
        x, v, a, j = s[4 * ax], s[4 * ax + 1], s[4 * ax + 2], s[4 * ax + 3]
        pred[4 * ax] = x + h * (v + h * (0.5 * a + h * j / 6.0))
        pred[4 * ax + 1] = v + h * (a + 0.5 * h * j)
        pred[4 * ax + 2] = a + h * j
        pred[4 * ax + 3] = j
    qp, wp, wdp = _predict_attitude(s, h)

    # innovations and gate (gate grows with the gap for unmodelled accelerations)
    rp = (px - pred[0], py - pred[4], pz - pred[8])
    rq = _quat_log(_quat_mul((-qp[0], -qp[1], -qp[2], qp[3]), qm))
    gate_p = p[P_GATE_P] + 0.5 * p[P_GATE_A] * h * h
    gate_q = p[P_GATE_Q] + 0.5 * p[P_GATE_W] * h * h
    if (rp[0] * rp[0] + rp[1] * rp[1] + rp[2] * rp[2] > gate_p * gate_p
            or rq[0] * rq[0] + rq[1] * rq[1] + rq[2] * rq[2] > gate_q * gate_q):
        s[S_REJ] += 1.0
        if s[S_REJ] < p[P_MAX_REJ]:
            return U_OUTLIER
        # persistent disagreement: trust the sensor, keep the derivatives
        s[S_REJ] = 0.0
        for ax in range(3):
            s[4 * ax + 1] = pred[4 * ax + 1]
            s[4 * ax + 2] = pred[4 * ax + 2]
            s[4 * ax + 3] = pred[4 * ax + 3]
        s[0], s[4], s[8] = px, py, pz
        for i in range(4):
            s[S_Q + i] = qm[i]
        for i in range(3):
            s[S_W + i] = wp[i]
            s[S_WD + i] = wdp[i]
        s[S_T_LAST] = t
        s[S_N_OK] += 1.0
        return U_REACQUIRED

    # correction, eq. of the fixed-gain polynomial observer (scaled gains / T^k)
    k0, k1, k2, k3 = p[P_KP], p[P_KP + 1], p[P_KP + 2], p[P_KP + 3]
    g1, g2, g3 = k1 / h, k2 / (h * h), k3 / (h * h * h)
    for ax in range(3):
        r = rp[ax]
        s[4 * ax] = pred[4 * ax] + k0 * r
        s[4 * ax + 1] = pred[4 * ax + 1] + g1 * r
        s[4 * ax + 2] = pred[4 * ax + 2] + g2 * r
        s[4 * ax + 3] = pred[4 * ax + 3] + g3 * r
    c0, c1, c2, c3 = p[P_KQ], p[P_KQ + 1], p[P_KQ + 2], p[P_KQ + 3]
    e1, e2, e3 = c1 / h, c2 / (h * h), c3 / (h * h * h)
    q = _quat_mul(qp, _quat_exp(c0 * rq[0], c0 * rq[1], c0 * rq[2]))
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        s[S_Q + i] = q[i] / n
    for i in range(3):
        s[S_W + i] = wp[i] + e1 * rq[i]
        s[S_WD + i] = wdp[i] + e2 * rq[i]
        s[S_WDD + i] = s[S_WDD + i] + e3 * rq[i]
    s[S_T_LAST] = t
    s[S_N_OK] += 1.0
    s[S_REJ] = 0.0
    return U_ACCEPTED


@jit.on_warm_up("bee_control.estimator")
def _warm_up() -> None:
    est = StateEstimator()
    for k in range(30):
        est.update_mocap(k * 0.002, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    est.update_mocap(0.07, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    est.estimate(0.0601)

