"""Disturbances of the true plant that the controller does not model (sec. 6.1: "unmodeled unsteady
aerodynamics, latency, wire tether, and other disturbances"). Plain Python cores, no rclpy.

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


class BandLimitedNoise:
    """Independent Gauss-Markov channels with a shared correlation time; ``block(e)`` advances one
    sample per row of standard-normal draws ``e`` (rows of len(sigmas)) and returns the columns."""

    def __init__(self, sigmas: Sequence[float], tau_s: float, dt_s: float) -> None:
        self.sigmas = tuple(float(s) for s in sigmas)
        co = [gauss_markov_coefficients(s, tau_s, dt_s) for s in self.sigmas]
        self.a = co[0][0] if co else 1.0
        self.q = tuple(c[1] for c in co)
        self.state = [0.0] * len(self.sigmas)
        self.on = any(s > 0.0 for s in self.sigmas)

    def reset(self) -> None:
        self.state = [0.0] * len(self.sigmas)

    def block(self, draws) -> tuple[list[float], ...]:
        """Three channels (the plant's i, j, k axes); ``draws``: rows of 3 standard normals."""
        if len(self.sigmas) != 3:
            raise ValueError("block() advances exactly 3 channels")
        a = self.a
        qi, qj, qk = self.q
        ni, nj, nk = self.state
        oi, oj, ok = [], [], []
        for e0, e1, e2 in draws:
            ni = a * ni + qi * e0
            nj = a * nj + qj * e1
            nk = a * nk + qk * e2
            oi.append(ni)
            oj.append(nj)
            ok.append(nk)
        self.state = [ni, nj, nk]
        return oi, oj, ok


def tether_wrench(p: Sequence[float], v: Sequence[float], rot: Sequence[float], w: Sequence[float],
                  anchor_m: Sequence[float], attach_body_m: Sequence[float], stiffness_npm: float,
                  damping_nspm: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(force in the world frame [N], torque about the CoM in the body frame [N m]) of the tether.

    ``rot`` is the row-major body -> world rotation, ``w`` the body rates.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
    ax, ay, az = attach_body_m
    wx, wy, wz = w
    # attachment point and its velocity, world frame
    pa = (p[0] + r00 * ax + r01 * ay + r02 * az, p[1] + r10 * ax + r11 * ay + r12 * az,
          p[2] + r20 * ax + r21 * ay + r22 * az)
    cx, cy, cz = wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax   # w x r_a (body)
    va = (v[0] + r00 * cx + r01 * cy + r02 * cz, v[1] + r10 * cx + r11 * cy + r12 * cz,
          v[2] + r20 * cx + r21 * cy + r22 * cz)
    f = tuple(-stiffness_npm * (pa[i] - anchor_m[i]) - damping_nspm * va[i] for i in range(3))
    # body-frame force R^T f, torque r_a x f_body
    fb = (r00 * f[0] + r10 * f[1] + r20 * f[2], r01 * f[0] + r11 * f[1] + r21 * f[2],
          r02 * f[0] + r12 * f[1] + r22 * f[2])
    tau = (ay * fb[2] - az * fb[1], az * fb[0] - ax * fb[2], ax * fb[1] - ay * fb[0])
    return f, tau
