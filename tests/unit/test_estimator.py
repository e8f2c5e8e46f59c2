"""State estimator: filtered derivatives of 500 Hz mocap, prediction, dropouts, outliers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bee_common.rotations import quat_exp, quat_mul, quat_to_rotation
from bee_control.estimator import EstimatorParams, StateEstimator, observer_gains
from bee_common.schema import override

T = 0.002  # mocap period


def _feed(est: StateEstimator, pose, t_end_s: float, skip=lambda k, t: False, t0_s=0.0):
    """Feed samples pose(t) -> (position, quat) on the 500 Hz grid; returns the last time."""
    k = 0
    t = t0_s
    while t <= t_end_s + 1e-12:
        if not skip(k, t):
            p, q = pose(t)
            est.update_mocap(t, p, q)
        k += 1
        t = t0_s + k * T
    return t - T


@pytest.mark.parametrize("n", [3, 4])
def test_observer_gains_place_all_poles(n):
    pole = math.exp(-100.0 * T)
    k = np.array(observer_gains(n, pole))
    f = np.array([[1.0 / math.factorial(c - r) if c >= r else 0.0 for c in range(n)]
                  for r in range(n)])
    h = np.zeros((1, n))
    h[0, 0] = 1.0
    a = (np.eye(n) - np.outer(k, h)) @ f
    assert np.allclose(np.poly(a), np.poly([pole] * n), atol=1e-9)


def _cubic_pose(t):
    p = (0.01 + 0.05 * t - 0.2 * t * t + 0.3 * t ** 3, -0.02 * t + 0.1 * t ** 3, 0.3 * t * t)
    # rotation about a fixed axis n with theta = w0 t + a t^2/2 + j t^3/6
    th = 0.5 * t + 2.0 * t * t / 2 + 3.0 * t ** 3 / 6
    n = (0.6, -0.48, 0.64)
    return p, quat_exp(*(th * c for c in n))


def test_polynomial_motion_is_tracked_exactly_between_samples():
    est = StateEstimator()
    t_last = _feed(est, _cubic_pose, 1.5)
    n = (0.6, -0.48, 0.64)
    for dt in (0.0, 3e-4, 1.1e-3, 1.9e-3):
        t = t_last + dt
        e = est.estimate(t)
        assert e.valid and e.stale_s == pytest.approx(dt)
        v = (0.05 - 0.4 * t + 0.9 * t * t, -0.02 + 0.3 * t * t, 0.6 * t)
        a = (-0.4 + 1.8 * t, 0.6 * t, 0.6)
        assert np.allclose(e.position_m, _cubic_pose(t)[0], atol=1e-9)
        assert np.allclose(e.velocity_mps, v, atol=1e-7)
        assert np.allclose(e.accel_mps2, a, atol=1e-5)
        w = 0.5 + 2.0 * t + 1.5 * t * t
        assert np.allclose(e.omega_body_radps, [w * c for c in n], atol=1e-5)
        assert np.allclose(e.omega_dot_body_radps2, [(2.0 + 3.0 * t) * c for c in n], atol=1e-3)
        assert np.allclose(e.rotation, quat_to_rotation(_cubic_pose(t)[1]), atol=1e-8)


def test_sinusoid_derivative_accuracy():
    # 1 Hz lateral oscillation (2 cm) and a roll oscillation under a steady yaw spin.
    # Repeated-pole observers overshoot the acceleration by ~6 (w/bw)^2 = 2.4 % at 1 Hz.
    w = 2.0 * math.pi

    def pose(t):
        p = (0.02 * math.sin(w * t), 0.0, 0.01 * math.cos(w * t))
        q = quat_mul(quat_exp(0.0, 0.0, 1.5 * t), quat_exp(0.3 * math.sin(w * t), 0.0, 0.0))
        return p, q

    errs = []
    # query 0.7 ms after each capture (prediction between samples); observer poles at 100 rad/s
    est = StateEstimator(EstimatorParams(position_bandwidth_radps=100.0, attitude_bandwidth_radps=100.0))
    for k in range(1500):
        t = k * T
        est.update_mocap(t, *pose(t))
        if k > 750:
            tq = t + 7e-4
            e = est.estimate(tq)
            phi, phid = 0.3 * math.sin(w * tq), 0.3 * w * math.cos(w * tq)
            om = (phid, 1.5 * math.sin(phi), 1.5 * math.cos(phi))
            errs.append((e.velocity_mps[0] - 0.02 * w * math.cos(w * tq),
                         e.accel_mps2[0] + 0.02 * w * w * math.sin(w * tq),
                         *(a - b for a, b in zip(e.omega_body_radps, om))))
    err = np.abs(np.array(errs)).max(axis=0)
    assert err[0] < 0.005 * 0.02 * w          # velocity within 0.5 % of its amplitude
    assert err[1] < 0.04 * 0.02 * w * w       # acceleration within 4 %
    assert err[2:].max() < 0.01 * 0.3 * w     # body rates within 1 % of the roll-rate amplitude


def test_prediction_compensates_latency():
    pose = lambda t: ((0.2 * t, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))  # noqa: E731
    pred, held = StateEstimator(), StateEstimator(
        override(EstimatorParams(), predict_to_query_time=False))
    t_last = _feed(pred, pose, 1.0)
    _feed(held, pose, 1.0)
    tq = t_last + 0.005
    assert pred.estimate(tq).position_m[0] == pytest.approx(0.2 * tq, abs=1e-9)
    assert held.estimate(tq).position_m[0] == pytest.approx(0.2 * t_last, abs=1e-9)
    assert held.estimate(tq).stale_s == pytest.approx(0.005)


def test_dropout_ride_through_and_staleness():
    def pose(t):
        return (0.1 * t + 0.5 * t * t, 0.0, 0.0), quat_exp(0.0, 0.0, 0.8 * t)

    p = EstimatorParams()
    est = StateEstimator(p)
    t_last = _feed(est, pose, 1.0)
    # no samples for 60 ms
    for dt in (0.005, 0.015, 0.025):
        e = est.estimate(t_last + dt)
        t = t_last + dt
        assert e.valid and e.stale_s == pytest.approx(dt)
        assert e.position_m[0] == pytest.approx(0.1 * t + 0.5 * t * t, abs=1e-7)
        assert e.omega_body_radps[2] == pytest.approx(0.8, abs=1e-6)
    e = est.estimate(t_last + p.max_stale_s + 1e-4)
    assert not e.valid and e.stale_s > p.max_stale_s
    assert all(math.isfinite(x) for x in e.position_m)
    # samples resume after 60 ms: valid again at once (no restart), still accurate
    t_resume = t_last + 0.060
    t_end = _feed(est, pose, t_resume + 0.01, t0_s=t_resume)
    e = est.estimate(t_end)
    assert e.valid and e.position_m[0] == pytest.approx(0.1 * t_end + 0.5 * t_end ** 2, abs=1e-6)
    assert e.velocity_mps[0] == pytest.approx(0.1 + t_end, abs=1e-4)


def test_long_gap_restarts_with_warmup():
    p = EstimatorParams()
    est = StateEstimator(p)
    pose = lambda t: ((0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))  # noqa: E731
    _feed(est, pose, 0.2)
    t0 = 0.2 + p.max_gap_s + 0.1
    est.update_mocap(t0, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))
    assert not est.estimate(t0).valid
    t_end = _feed(est, pose, t0 + (p.warmup_samples - 1) * T, t0_s=t0)
    assert est.estimate(t_end).valid


def test_warmup_samples_before_valid():
    p = EstimatorParams()
    est = StateEstimator(p)
    assert not est.estimate(0.0).valid and est.estimate(0.0).stale_s == math.inf
    for k in range(p.warmup_samples):
        est.update_mocap(k * T, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        assert est.estimate(k * T).valid == (k + 1 >= p.warmup_samples)


def _motion(t):
    return (0.05 * math.sin(3.0 * t), 0.02 * t, 0.1), quat_exp(0.1 * math.sin(4.0 * t), 0.0, 0.5 * t)


def test_single_outliers_are_rejected_without_effect():
    clean, dirty = StateEstimator(), StateEstimator()
    bad = {300: "jump", 420: "flip"}
    k_last = 600
    for k in range(k_last + 1):
        t = k * T
        p, q = _motion(t)
        if k in bad:
            if bad[k] == "jump":
                assert dirty.update_mocap(t, (p[0] + 0.02, p[1], p[2]), q) is False
            else:
                assert dirty.update_mocap(t, p, quat_mul(q, (1.0, 0.0, 0.0, 0.0))) is False
            continue  # the reference run simply misses these samples
        assert clean.update_mocap(t, p, q) and dirty.update_mocap(t, p, q)
    a, b = clean.estimate(k_last * T + 1e-4), dirty.estimate(k_last * T + 1e-4)
    assert a == b
    assert dirty.stats.rejected_outlier == 2 and dirty.stats.reacquired == 0


def test_persistent_jump_is_reacquired():
    p = EstimatorParams()
    est = StateEstimator(p)
    _feed(est, lambda t: ((0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0)), 0.5)
    results = [est.update_mocap(0.5 + (k + 1) * T, (0.03, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))
               for k in range(p.max_consecutive_rejects)]
    assert results == [False] * (p.max_consecutive_rejects - 1) + [True]
    assert est.stats.reacquired == 1
    t = 0.5 + p.max_consecutive_rejects * T
    assert est.estimate(t).position_m[0] == pytest.approx(0.03)


@pytest.mark.parametrize("pos,quat,stamp", [
    ((math.nan, 0.0, 0.0), (0, 0, 0, 1), 1.0), ((0.0, math.inf, 0.0), (0, 0, 0, 1), 1.0),
    ((0.0, 0.0, 0.0), (0, 0, 0, 2.0), 1.0), ((0.0, 0.0, 0.0), (0, 0, 0, 1), 0.02),
    ((0.0, 0.0), (0, 0, 0, 1), 1.0), ((0.0, 0.0, 0.0), (0, 0, 0, 1), math.nan)])
def test_invalid_samples_are_rejected(pos, quat, stamp):
    est = StateEstimator()
    _feed(est, lambda t: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), 0.02)
    before = est.estimate(0.03)
    assert est.update_mocap(stamp, pos, quat) is False
    assert est.stats.rejected_invalid == 1
    assert est.estimate(0.03) == before


def test_noise_levels_match_design():
    rng = np.random.default_rng(7)
    sig_p, sig_q = 5e-5, 1e-3
    # the noise gains below are those of 100 rad/s observers (the default is 50 rad/s): set it
    est = StateEstimator(EstimatorParams(position_bandwidth_radps=100.0, attitude_bandwidth_radps=100.0))
    vel, acc, om = [], [], []
    for k in range(3000):
        t = k * T
        p = tuple(0.1 + sig_p * rng.standard_normal(3))
        q = quat_exp(*(sig_q * rng.standard_normal(3)))
        est.update_mocap(t, p, q)
        if k > 500:
            e = est.estimate(t + 1e-3)
            vel.append(e.velocity_mps)
            acc.append(e.accel_mps2)
            om.append(e.omega_body_radps)
    # noise gains of the 100 rad/s observers: ~100 1/s (rate), ~6900 1/s^2 (acceleration),
    # evaluated 1 ms after a capture (prediction adds a little)
    assert np.sqrt(np.mean(np.square(vel))) < 1.5 * 100.0 * sig_p
    assert np.sqrt(np.mean(np.square(acc))) < 1.5 * 6900.0 * sig_p
    assert np.sqrt(np.mean(np.square(om))) < 1.5 * 100.0 * sig_q
    assert np.sqrt(np.mean(np.square(vel))) > 0.3 * 100.0 * sig_p  # the noise does get through
