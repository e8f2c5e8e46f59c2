"""Disturbances of the true plant that the controller does not model (sec. 6.1: "unmodeled unsteady
aerodynamics, latency, wire tether, and other disturbances"). Plain Python cores, no rclpy; the
per-sample equations are bee_common.jit kernels (compiled with numba, the same source interpreted
with BEE_JIT=0).

* Band-limited random wrench: each channel is a first-order Gauss-Markov (Ornstein-Uhlenbeck)
  process x' = -x / tau + w, stationary standard deviation ``sigma``, correlation time ``tau``.
  Its one-sided power spectral density is

      S(f) = 4 sigma^2 tau / (1 + (2 pi f tau)^2)        [unit^2 / Hz],

  flat up to the corner f_c = 1 / (2 pi tau) and falling at -20 dB/decade above it; autocorrelation
  sigma^2 exp(-|lag| / tau). Sampled exactly: x_{k+1} = a x_k + q e_k, a = exp(-dt/tau),
  q = sigma sqrt(1 - a^2), e_k ~ N(0, 1).
* Wire tether (sec. 2.1: four 51-gauge copper wires; sec. 5.1: "not taken into consideration due to
  its unpredictable nature"): a spring-damper from an attachment point on the body to a fixed
  anchor, F = -k (p_a - anchor) - c v_a, p_a = p + R r_a, v_a = v + R (w x r_a); its torque about
  the centre of mass is r_a x (R^T F) in the body frame.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from bee_common.jit import kernel, on_warm_up


def gauss_markov_coefficients(sigma: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(a, q) of the exact discretisation x_{k+1} = a x_k + q e_k of the process above."""
    if not (tau_s > 0.0 and dt_s > 0.0 and sigma >= 0.0):
        raise ValueError(f"need tau_s > 0, dt_s > 0, sigma >= 0 (got {tau_s}, {dt_s}, {sigma})")
    a = math.exp(-dt_s / tau_s)
    return a, sigma * math.sqrt(1.0 - a * a)


def gauss_markov_psd(f_hz: float, sigma: float, tau_s: float) -> float:
    """One-sided PSD S(f) = 4 sigma^2 tau / (1 + (2 pi f tau)^2) of the continuous process."""
    x = 2.0 * math.pi * f_hz * tau_s
    return 4.0 * sigma * sigma * tau_s / (1.0 + x * x)


def corner_frequency_hz(tau_s: float) -> float:
    """Half-power corner 1 / (2 pi tau) of the spectrum."""
    return 1.0 / (2.0 * math.pi * tau_s)


@kernel
def ou_block_add(a, q, state, draws, out, col0):
    """Advance 3 Gauss-Markov channels one sample per row of ``draws`` (rows of 3 standard normals):
    x <- a x + q_c e_c; adds x to ``out[k, col0 + c]`` (float64 arrays; ``state`` (3,) updated)."""
    ni, nj, nk = float(state[0]), float(state[1]), float(state[2])
    qi, qj, qk = float(q[0]), float(q[1]), float(q[2])
    a = float(a)
    for k in range(draws.shape[0]):
        ni = a * ni + qi * float(draws[k, 0])
        nj = a * nj + qj * float(draws[k, 1])
        nk = a * nk + qk * float(draws[k, 2])
        out[k, col0] += ni
        out[k, col0 + 1] += nj
        out[k, col0 + 2] += nk
    state[0], state[1], state[2] = ni, nj, nk


class BandLimitedNoise:
    """Independent Gauss-Markov channels with a shared correlation time; ``block(e)`` advances one
    sample per row of standard-normal draws ``e`` (rows of len(sigmas)) and returns the columns."""

    def __init__(self, sigmas: Sequence[float], tau_s: float, dt_s: float) -> None:
        self.sigmas = tuple(float(s) for s in sigmas)
        co = [gauss_markov_coefficients(s, tau_s, dt_s) for s in self.sigmas]
        self.a = co[0][0] if co else 1.0
        self.q = tuple(c[1] for c in co)
        self.q_arr = np.array(self.q, dtype=float)
        self.x = np.zeros(len(self.sigmas))   # the channels' values (float64, updated in place)
        self.on = any(s > 0.0 for s in self.sigmas)

    @property
    def state(self) -> list[float]:
        return self.x.tolist()

    def reset(self) -> None:
        self.x[:] = 0.0

    def block(self, draws) -> tuple[list[float], ...]:
        """Three channels (the plant's i, j, k axes); ``draws``: rows of 3 standard normals."""
        if len(self.sigmas) != 3:
            raise ValueError("block() advances exactly 3 channels")
        e = np.asarray(draws, dtype=float).reshape(-1, 3)
        out = np.zeros((e.shape[0], 3))
        ou_block_add(self.a, self.q_arr, self.x, e, out, 0)
        oi, oj, ok = out.T.tolist()
        return oi, oj, ok


@kernel
def tether_kernel(px, py, pz, vx, vy, vz, r00, r01, r02, r10, r11, r12, r20, r21, r22, wx, wy, wz,
                  anx, any_, anz, ax, ay, az, stiffness_npm, damping_nspm):
    """Scalar form of :func:`tether_wrench`: (fx, fy, fz) world, (tx, ty, tz) body."""
    # attachment point and its velocity, world frame
    pax = px + r00 * ax + r01 * ay + r02 * az
    pay = py + r10 * ax + r11 * ay + r12 * az
    paz = pz + r20 * ax + r21 * ay + r22 * az
    cx, cy, cz = wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax   # w x r_a (body)
    vax = vx + r00 * cx + r01 * cy + r02 * cz
    vay = vy + r10 * cx + r11 * cy + r12 * cz
    vaz = vz + r20 * cx + r21 * cy + r22 * cz
    f0 = -stiffness_npm * (pax - anx) - damping_nspm * vax
    f1 = -stiffness_npm * (pay - any_) - damping_nspm * vay
    f2 = -stiffness_npm * (paz - anz) - damping_nspm * vaz
    # body-frame force R^T f, torque r_a x f_body
    fb0 = r00 * f0 + r10 * f1 + r20 * f2
    fb1 = r01 * f0 + r11 * f1 + r21 * f2
    fb2 = r02 * f0 + r12 * f1 + r22 * f2
    return f0, f1, f2, ay * fb2 - az * fb1, az * fb0 - ax * fb2, ax * fb1 - ay * fb0


def tether_wrench(p: Sequence[float], v: Sequence[float], rot: Sequence[float], w: Sequence[float],
                  anchor_m: Sequence[float], attach_body_m: Sequence[float], stiffness_npm: float,
                  damping_nspm: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(force in the world frame [N], torque about the CoM in the body frame [N m]) of the tether.

    ``rot`` is the row-major body -> world rotation, ``w`` the body rates.
    """
    args = [float(c) for c in (*p[:3], *v[:3], *rot[:9], *w[:3], *anchor_m[:3], *attach_body_m[:3])]
    f0, f1, f2, t0, t1, t2 = tether_kernel(*args, float(stiffness_npm), float(damping_nspm))
    return (f0, f1, f2), (t0, t1, t2)


@on_warm_up("bee_sim.disturbance")
def _warm_up() -> None:
    BandLimitedNoise((1.0, 1.0, 1.0), 0.02, 1e-4).block(np.zeros((2, 3)))
    tether_wrench((0.0,) * 3, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), (0.0,) * 3,
                  (0.0,) * 3, (0.0,) * 3, 1.0, 1.0)
