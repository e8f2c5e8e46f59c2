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

Plain floats per call; numpy only at construction.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from bee_common.rotations import quat_exp, quat_log, quat_mul, quat_to_rotation
from bee_common.schema import param

Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
_EYE9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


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
        self._kp = observer_gains(4, math.exp(-p.position_bandwidth_radps * p.sample_period_s))
        self._kq = observer_gains(4, math.exp(-p.attitude_bandwidth_radps * p.sample_period_s))
        self.reset()

    def reset(self) -> None:
        """Forget all samples (invalid until warm-up again)."""
        self._t_last = -math.inf
        self._n_ok = 0
        self._x = [[0.0] * 4 for _ in range(3)]  # per axis: position, vel, acc, jerk
        self._q = (0.0, 0.0, 0.0, 1.0)
        self._w = [0.0, 0.0, 0.0]  # body rates, angular acceleration and its rate
        self._wd = [0.0, 0.0, 0.0]
        self._wdd = [0.0, 0.0, 0.0]
        self._rejects_in_row = 0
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
        return self._t_last

    # ------------------------------------------------------------------------------------
    def update_mocap(self, capture_time_s: float, position_m: Sequence[float],
                     quat_xyzw: Sequence[float]) -> bool:
        """Feed one pose captured at ``capture_time_s`` [s]; returns True when accepted.

        Rejected: non-finite or malformed values, a non-unit quaternion, a stamp not newer
        than the last accepted one, or an innovation outside the gate.
        """
        p = self.params
        try:
            px, py, pz = (float(v) for v in position_m)
            qx, qy, qz, qw = (float(v) for v in quat_xyzw)
            t = float(capture_time_s)
        except (TypeError, ValueError):
            return self._reject("nonfinite")
        if not math.isfinite(t + px + py + pz + qx + qy + qz + qw):
            return self._reject("nonfinite")
        qn = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if abs(qn - 1.0) > p.max_quat_norm_error or qn == 0.0:
            return self._reject("quat_norm")
        qm = (qx / qn, qy / qn, qz / qn, qw / qn)
        h = t - self._t_last
        if h <= 0.0:
            return self._reject("stamp_repeat" if h == 0.0 else "stamp_back")
        if self._n_ok == 0 or h > p.max_gap_s:
            self._restart(t, (px, py, pz), qm)
            return True

        # prediction to the capture time
        xs = self._x
        pred = []
        for ax in range(3):
            x, v, a, j = xs[ax]
            pred.append((x + h * (v + h * (0.5 * a + h * j / 6.0)),
                         v + h * (a + 0.5 * h * j), a + h * j, j))
        qp, wp, wdp = self._predict_attitude(h)

        # innovations and gate (gate grows with the gap for unmodelled accelerations)
        rp = (px - pred[0][0], py - pred[1][0], pz - pred[2][0])
        qp_inv = (-qp[0], -qp[1], -qp[2], qp[3])
        rq = quat_log(quat_mul(qp_inv, qm))
        gate_p = p.position_gate_m + 0.5 * p.gate_accel_mps2 * h * h
        gate_q = p.attitude_gate_rad + 0.5 * p.gate_angular_accel_radps2 * h * h
        if (rp[0] * rp[0] + rp[1] * rp[1] + rp[2] * rp[2] > gate_p * gate_p
                or rq[0] * rq[0] + rq[1] * rq[1] + rq[2] * rq[2] > gate_q * gate_q):
            self._rejects_in_row += 1
            self._outliers += 1
            if self._rejects_in_row < p.max_consecutive_rejects:
                return False
            # persistent disagreement: trust the sensor, keep the derivatives
            self._reacquired += 1
            self._rejects_in_row = 0
            for ax in range(3):
                x, v, a, j = pred[ax]
                xs[ax] = [(px, py, pz)[ax], v, a, j]
            self._q, self._w, self._wd = qm, list(wp), list(wdp)
            self._t_last = t
            self._n_ok += 1
            self._accepted += 1
            return True

        # correction, eq. of the fixed-gain polynomial observer (scaled gains / T^k)
        k0, k1, k2, k3 = self._kp
        g1, g2, g3 = k1 / h, k2 / (h * h), k3 / (h * h * h)
        for ax in range(3):
            x, v, a, j = pred[ax]
            r = rp[ax]
            xs[ax] = [x + k0 * r, v + g1 * r, a + g2 * r, j + g3 * r]
        c0, c1, c2, c3 = self._kq
        e1, e2, e3 = c1 / h, c2 / (h * h), c3 / (h * h * h)
        q = quat_mul(qp, quat_exp(c0 * rq[0], c0 * rq[1], c0 * rq[2]))
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self._q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self._w = [wp[0] + e1 * rq[0], wp[1] + e1 * rq[1], wp[2] + e1 * rq[2]]
        self._wd = [wdp[0] + e2 * rq[0], wdp[1] + e2 * rq[1], wdp[2] + e2 * rq[2]]
        wdd = self._wdd
        self._wdd = [wdd[0] + e3 * rq[0], wdd[1] + e3 * rq[1], wdd[2] + e3 * rq[2]]
        self._t_last = t
        self._n_ok += 1
        self._accepted += 1
        self._rejects_in_row = 0
        return True

    def _restart(self, t: float, pos: Vec3, q: tuple[float, float, float, float]) -> None:
        self._x = [[pos[ax], 0.0, 0.0, 0.0] for ax in range(3)]
        self._q = q
        self._w = [0.0, 0.0, 0.0]
        self._wd = [0.0, 0.0, 0.0]
        self._wdd = [0.0, 0.0, 0.0]
        self._t_last = t
        self._n_ok = 1
        self._rejects_in_row = 0
        self._accepted += 1

    # ------------------------------------------------------------------------------------
    def estimate(self, t_s: float) -> Estimate:
        """State at query time ``t_s`` [s], predicted from the last accepted sample."""
        p = self.params
        stale = t_s - self._t_last
        if self._n_ok == 0:
            return Estimate(t_s, _ZERO3, _ZERO3, _ZERO3, _EYE9, (0.0, 0.0, 0.0, 1.0), _ZERO3,
                            math.inf, False)
        valid = self._n_ok >= p.warmup_samples and stale <= p.max_stale_s
        h = stale if p.predict_to_query_time else 0.0
        if h < 0.0:
            h = 0.0
        elif h > p.max_stale_s:
            h = p.max_stale_s
        (x0, v0, a0, j0), (x1, v1, a1, j1), (x2, v2, a2, j2) = self._x
        hh = 0.5 * h * h
        hhh = hh * h / 3.0
        pos = (x0 + v0 * h + a0 * hh + j0 * hhh, x1 + v1 * h + a1 * hh + j1 * hhh,
               x2 + v2 * h + a2 * hh + j2 * hhh)
        vel = (v0 + a0 * h + j0 * hh, v1 + a1 * h + j1 * hh, v2 + a2 * h + j2 * hh)
        acc = (a0 + j0 * h, a1 + j1 * h, a2 + j2 * h)
        if h > 0.0:
            q, w, wd = self._predict_attitude(h)
        else:
            q, w, wd = self._q, tuple(self._w), tuple(self._wd)
        return Estimate(t_s, pos, vel, acc, quat_to_rotation(q), q, w, stale, valid, wd)

    def _predict_attitude(self, h: float) -> tuple:
        """(q, omega, omega_dot) predicted ``h`` seconds ahead (body-frame Taylor series)."""
        wx, wy, wz = self._w
        dx, dy, dz = self._wd
        jx, jy, jz = self._wdd
        hh = 0.5 * h * h
        hhh = hh * h / 3.0
        q = quat_mul(self._q, quat_exp(wx * h + dx * hh + jx * hhh, wy * h + dy * hh + jy * hhh,
                                       wz * h + dz * hh + jz * hhh))
        return (q, (wx + dx * h + jx * hh, wy + dy * h + jy * hh, wz + dz * h + jz * hh),
                (dx + jx * h, dy + jy * h, dz + jz * h))
