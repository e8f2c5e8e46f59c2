"""Disturbance cores of the plant (bee_sim.disturbance): the stated spectrum and the tether law."""
import math

import numpy as np
import pytest

from bee_sim.disturbance import (BandLimitedNoise, corner_frequency_hz, gauss_markov_coefficients,
                                 gauss_markov_psd, tether_wrench)

IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _series(sigma, tau, dt, n, seed=3):
    noise = BandLimitedNoise((sigma, sigma, sigma), tau, dt)
    rng = np.random.default_rng(seed)
    return np.asarray(noise.block(rng.standard_normal((n, 3)).tolist()))


def test_psd_integrates_to_the_variance_and_halves_at_the_corner():
    sigma, tau = 2.0, 0.05
    fc = corner_frequency_hz(tau)
    f = np.linspace(0.0, 2000.0 * fc, 400001)
    s = np.array([gauss_markov_psd(x, sigma, tau) for x in f])
    # integral_0^F of the Lorentzian = sigma^2 (2/pi) atan(2 pi F tau): the truncated tail is known exactly
    expect = sigma ** 2 * 2.0 / math.pi * math.atan(2.0 * math.pi * f[-1] * tau)
    assert np.trapezoid(s, f) == pytest.approx(expect, rel=1e-4)
    assert gauss_markov_psd(fc, sigma, tau) == pytest.approx(0.5 * gauss_markov_psd(0.0, sigma, tau))


def test_sampled_process_has_the_stated_variance_correlation_and_spectrum():
    sigma, tau, dt = 1.0, 0.02, 1e-3
    x = _series(sigma, tau, dt, 400_000)          # 400 s = 10000 correlation times per channel
    # variance: ~10000 independent stretches -> relative std of the estimate ~1.4 %; 3 channels pooled
    assert np.var(x) == pytest.approx(sigma ** 2, rel=0.05)
    lag = int(round(tau / dt))
    r = np.mean([np.corrcoef(c[:-lag], c[lag:])[0, 1] for c in x])
    assert r == pytest.approx(math.exp(-1.0), abs=0.03)
    # averaged periodogram vs the one-sided PSD, well below Nyquist (aliasing < 1 % there)
    seg = 4000
    segs = x.reshape(3, -1, seg).reshape(-1, seg)
    p = np.mean(np.abs(np.fft.rfft(segs, axis=1)) ** 2, axis=0) * 2.0 * dt / seg
    f = np.fft.rfftfreq(seg, dt)
    for target in (1.0, corner_frequency_hz(tau), 40.0):
        k = int(np.argmin(np.abs(f - target)))
        band = slice(k - 2, k + 3)
        assert np.mean(p[band]) == pytest.approx(gauss_markov_psd(f[k], sigma, tau), rel=0.15)


def test_coefficients_are_the_exact_discretisation():
    a, q = gauss_markov_coefficients(3.0, 0.1, 0.01)
    assert a == pytest.approx(math.exp(-0.1))
    assert q * q / (1.0 - a * a) == pytest.approx(9.0)          # stationary variance sigma^2
    with pytest.raises(ValueError):
        gauss_markov_coefficients(1.0, 0.0, 0.01)


def test_tether_spring_pulls_the_attachment_point_to_the_anchor_and_its_torque_is_r_cross_f():
    k, h = 2e-4, 6e-3
    f, tau = tether_wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), IDENTITY, (0.0, 0.0, 0.0),
                           anchor_m=(0.1, 0.0, h), attach_body_m=(0.0, 0.0, h), stiffness_npm=k, damping_nspm=0.0)
    assert f == pytest.approx((k * 0.1, 0.0, 0.0))
    assert tau == pytest.approx((0.0, h * k * 0.1, 0.0))       # (0, 0, h) x (F, 0, 0) = (0, h F, 0)


def test_tether_damping_opposes_the_attachment_velocity_from_rotation_and_translation():
    c, h = 1e-5, 6e-3
    # body rotated 90 deg about K (body i = world J); pitching at 2 rad/s moves the attach point along body +i
    rot = (0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    f, tau = tether_wrench((0.3, 0.2, 0.1), (0.0, 0.0, 0.5), rot, (0.0, 2.0, 0.0), anchor_m=(0.3, 0.2, 0.1 + h),
                           attach_body_m=(0.0, 0.0, h), stiffness_npm=0.0, damping_nspm=c)
    # v_a = v + R (w x r_a) = (0, 0, 0.5) + R (2 h, 0, 0) = (0, 2 h, 0.5) in the world
    assert f == pytest.approx((0.0, -c * 2 * h, -c * 0.5))
    # power of the damper on the attach point is negative
    assert f[1] * 2 * h + f[2] * 0.5 < 0.0
