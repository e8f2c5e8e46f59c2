"""References: figure-9 polynomial, sampled perching file, eq. 63 shift, ILC feedforward table."""
from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from bee_control.reference import (FeedforwardTable, PolynomialTrajectory, SampledTrajectory,
                                   Setpoint, perch_start_time)


def _derivs(traj, t):
    s = traj.sample(t)
    return [s.position_m, s.velocity_mps, s.accel_mps2, s.jerk_mps3, s.snap_mps4]


def test_polynomial_through_waypoints_with_rest_at_both_ends():
    wps = ((0.0, 0.0, 0.3), (0.03, 0.01, 0.32), (0.05, -0.01, 0.3))
    traj = PolynomialTrajectory(wps, duration_s=1.5)
    for t, w in ((0.0, wps[0]), (0.75, wps[1]), (1.5, wps[2])):
        assert np.allclose(traj.sample(t).position_m, w, atol=1e-12)
    for t in (0.0, 1.5):
        for d in _derivs(traj, t)[1:]:
            assert np.allclose(d, 0.0, atol=1e-9)
    # outside the trajectory: held at the ends, at rest
    assert traj.sample(-1.0).position_m == traj.sample(0.0).position_m
    assert traj.sample(3.0).velocity_mps == (0.0, 0.0, 0.0)
    assert np.allclose(traj.sample(3.0).position_m, wps[2])


def test_polynomial_derivatives_are_consistent():
    traj = PolynomialTrajectory()
    h = 1e-5
    for t in (0.2, 0.6, 1.1):
        lo, hi, mid = _derivs(traj, t - h), _derivs(traj, t + h), _derivs(traj, t)
        for k in range(4):
            fd = (np.array(hi[k]) - np.array(lo[k])) / (2 * h)
            assert np.allclose(fd, mid[k + 1], rtol=1e-5, atol=1e-8)
    # the default is comparable to (somewhat gentler than) a 5 cm circle at 1.25 s
    t = np.linspace(0, 1.5, 301)
    v = max(max(abs(x) for x in traj.sample(ti).velocity_mps) for ti in t)
    assert 0.05 < v < 0.26


def test_setpoint_is_constant_at_rest():
    s = Setpoint((0.1, 0.2, 0.3)).sample(12.0)
    assert s.position_m == (0.1, 0.2, 0.3) and s.snap_mps4 == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="position_m"):
        Setpoint((0.0, math.nan, 0.0))


def _grid(traj, dt=1e-3):
    t = np.arange(0.0, traj.duration_s + 0.5 * dt, dt)
    cols = [np.array([_derivs(traj, ti)[k] for ti in t]) for k in range(5)]
    return t, cols


def test_sampled_trajectory_npz_roundtrip_interpolation_and_origin(tmp_path):
    traj = PolynomialTrajectory(((0, 0, 0), (0.03, 0, 0.02), (0.06, 0, 0)), duration_s=0.5)
    t, cols = _grid(traj)
    path = tmp_path / "ref.npz"
    np.savez(path, t_s=t + 2.0, position_m=cols[0], velocity_mps=cols[1], accel_mps2=cols[2],
             jerk_mps3=cols[3], snap_mps4=cols[4], tilt_rad=np.zeros(t.size),
             u_ff=np.zeros((t.size, 2)), state2d=np.zeros((t.size, 7)),
             meta=json.dumps({"xi_per_s": 2.0}))
    ref = SampledTrajectory.from_npz(path, origin_m=(-0.01, 0.0, 0.3))
    assert ref.duration_s == pytest.approx(0.5) and ref.meta["xi_per_s"] == 2.0
    for tq in (0.0, 0.1234, 0.3337, 0.5):
        s, exact = ref.sample(tq), traj.sample(tq)
        assert np.allclose(s.position_m, np.add(exact.position_m, (-0.01, 0.0, 0.3)), atol=1e-6)
        assert np.allclose(s.velocity_mps, exact.velocity_mps, atol=1e-5)
        assert np.allclose(s.snap_mps4, exact.snap_mps4, rtol=1e-2, atol=1e-2)
    # midway between two samples: the mean of the two
    a, b = ref.sample(0.010), ref.sample(0.011)
    m = ref.sample(0.0105)
    assert np.allclose(m.accel_mps2, 0.5 * (np.array(a.accel_mps2) + b.accel_mps2), atol=1e-12)
    end = ref.sample(0.9)
    assert end.velocity_mps == (0.0, 0.0, 0.0) and np.allclose(end.position_m, (0.05, 0, 0.3))


def test_sampled_trajectory_rejects_bad_files(tmp_path):
    t = np.linspace(0, 1, 11)
    z = np.zeros((11, 3))
    with pytest.raises(ValueError, match="position_m"):
        SampledTrajectory(t, np.zeros((10, 3)), z, z, z, z)
    with pytest.raises(ValueError, match="uniformly"):
        SampledTrajectory(t ** 2, z, z, z, z, z)
    with pytest.raises(ValueError, match="non-finite"):
        SampledTrajectory(t, z, z + math.nan, z, z, z)
    np.savez(tmp_path / "bad.npz", t_s=t, position_m=z)
    with pytest.raises(ValueError, match="lacks velocity_mps"):
        SampledTrajectory.from_npz(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot read"):
        SampledTrajectory.from_npz(tmp_path / "junk.npz")


@functools.lru_cache(maxsize=1)
def _perch_ref():
    # an 11.4 cm dash in 0.65 s, started at -1 cm (section 5.6 geometry)
    traj = PolynomialTrajectory(((0, 0, 0), (0.06, 0, 0.01), (0.114, 0, 0)), duration_s=0.65)
    t, cols = _grid(traj, dt=1e-4)
    return SampledTrajectory(t, *cols, origin_m=(-0.010, 0.0, 0.0))


def _fly_feedforward(ref, x0, t0p, xi):
    """A robot at rest at x0 flying the reference's inputs from t0': x_ddot = u - xi x_dot with
    the u that realises the reference, u = a_ref + xi v_ref (exact trapezoid integration)."""
    k0 = int(round(t0p / ref.dt_s))
    dt = ref.dt_s
    x, v = x0 + (t0p - k0 * dt) * 0.0, 0.0
    a_ref, v_ref = ref.accel_mps2[:, 0], ref.velocity_mps[:, 0]
    for k in range(k0, ref.t_s.size - 1):
        u0 = a_ref[k] + xi * v_ref[k]
        u1 = a_ref[k + 1] + xi * v_ref[k + 1]
        # v' = u - xi v over one step (trapezoid on u, exact decay on v)
        e = math.exp(-xi * dt)
        v_new = v * e + 0.5 * dt * (u0 * e + u1)
        x += 0.5 * dt * (v + v_new)
        v = v_new
    return x


@pytest.mark.parametrize("xi", [0.0, 2.0])
@pytest.mark.parametrize("x0", [-0.005, 0.0, 0.008])
def test_eq63_shift_makes_a_resting_robot_end_on_the_reference(xi, x0):
    ref = _perch_ref()
    t0p = perch_start_time(ref, x0, xi_per_s=xi)
    assert 0.0 < t0p < ref.duration_s
    x_start = float(np.interp(t0p, ref.t_s, ref.position_m[:, 0]))
    assert x_start < x0  # the robot starts in front of the reference point it joins
    end = _fly_feedforward(ref, x0, t0p, xi)
    assert end == pytest.approx(ref.position_m[-1, 0], abs=2e-4)
    # without the shift the robot would overshoot by the whole initial offset
    naive = _fly_feedforward(ref, x0, 0.0, xi)
    assert abs(naive - ref.position_m[-1, 0]) > 0.9 * (x0 + 0.010)


def test_eq63_limits():
    ref = _perch_ref()
    assert perch_start_time(ref, -0.010) == 0.0   # exactly at the start
    assert perch_start_time(ref, -0.02) == 0.0    # behind the start: from the beginning
    with pytest.raises(ValueError, match="x0_m"):
        perch_start_time(ref, 0.2)                # beyond the end point
    with pytest.raises(ValueError, match="x0_m"):
        perch_start_time(ref, math.nan)


def test_feedforward_table():
    ff = FeedforwardTable(0.1, 0.01, [0.0, 1.0, 3.0], [10.0, 20.0, 0.0])
    s = ff.sample(0.115)
    assert s.d_thrust_mps2 == pytest.approx(1.0 + 0.5 * 2.0)
    assert s.d_tau_bar_radps2 == pytest.approx(10.0)
    assert ff.sample(0.1).d_tau_bar_radps2 == 10.0
    assert ff.sample(0.12).d_thrust_mps2 == pytest.approx(3.0)
    assert ff.sample(0.05).d_thrust_mps2 == 0.0 and ff.sample(0.2).d_tau_bar_radps2 == 0.0
    with pytest.raises(ValueError, match="equally long"):
        FeedforwardTable(0.0, 0.01, [0.0, 1.0], [0.0])
    with pytest.raises(ValueError, match="dt_s"):
        FeedforwardTable(0.0, 0.0, [0.0], [0.0])
