"""Tests of the planar perching model (eq. 43-45, 60)."""
import math

import numpy as np
import pytest

from bee_ilc import model2d
from bee_ilc.model2d import Model2dParams

P = Model2dParams()


def test_derivative_matches_eq45_as_printed_with_tilt_about_minus_j():
    x = np.array([0.01, 0.2, -0.02, 0.1, 0.3, -1.5, 11.0])
    u = np.array([9.0, 40.0])
    f = model2d.derivative(x, u, P)
    expected = [0.2, -11.0 * math.sin(0.3) - 2.0 * 0.2, 0.1, 11.0 * math.cos(0.3) - 9.81, -1.5, 40.0,
                -150.0 * (11.0 - 9.0)]
    np.testing.assert_allclose(f, expected, rtol=1e-15, atol=1e-15)
    # theta > 0 tilts k towards -I: the thrust pushes away from the wall (conventions.md)
    assert f[1] < 0.0


def test_hover_is_an_equilibrium():
    x = model2d.hover_state(P)
    np.testing.assert_allclose(model2d.derivative(x, np.array([P.g_mps2, 0.0]), P), np.zeros(7), atol=1e-15)


def test_jacobians_match_finite_differences_vectorised():
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(5, 7)) * [0.05, 0.3, 0.05, 0.3, 1.0, 5.0, 3.0] + [0, 0, 0, 0, 0, 0, 9.81]
    us = rng.normal(size=(5, 2)) * [2.0, 50.0] + [9.81, 0.0]
    a, b = model2d.jacobians(xs, us, P)
    assert a.shape == (5, 7, 7) and b.shape == (5, 7, 2)
    eps = 1e-6
    for i in range(7):
        d = np.zeros(7)
        d[i] = eps
        fd = (model2d.derivative(xs + d, us, P) - model2d.derivative(xs - d, us, P)) / (2 * eps)
        np.testing.assert_allclose(a[:, :, i], fd, rtol=1e-7, atol=1e-7)
    for i in range(2):
        d = np.zeros(2)
        d[i] = eps
        fd = (model2d.derivative(xs, us + d, P) - model2d.derivative(xs, us - d, P)) / (2 * eps)
        np.testing.assert_allclose(b[:, :, i], fd, rtol=1e-7, atol=1e-6)


def test_rk4_matches_closed_form_constant_tilt_and_thrust_lag():
    th, gam0, t_cmd = -0.2, 9.81, 11.0
    x0 = np.array([0.0, 0.0, 0.0, 0.0, th, 0.0, gam0])
    t = np.linspace(0.0, 0.5, 501)
    xs = model2d.simulate_rk4(x0, t, lambda _t: np.array([t_cmd, 0.0]), P)
    gam = t_cmd + (gam0 - t_cmd) * np.exp(-P.gamma_per_s * t)      # first-order lag, eq. 4
    np.testing.assert_allclose(xs[:, 6], gam, rtol=1e-6)   # RK4, gamma h = 0.15
    np.testing.assert_allclose(xs[:, 4], th, atol=1e-15)
    # Z_ddot = Gamma cos(theta) - g integrated twice in closed form
    c, k = math.cos(th), P.gamma_per_s
    z = c * (t_cmd * t ** 2 / 2 + (gam0 - t_cmd) * (t / k - (1 - np.exp(-k * t)) / k ** 2)) - P.g_mps2 * t ** 2 / 2
    np.testing.assert_allclose(xs[:, 2], z, atol=1e-8)
    # X_dot with the steady thrust: X_dot -> -Gamma sin(theta) / xi (linear drag)
    xi = P.xi_per_s
    late = t > 0.1
    approx = -t_cmd * math.sin(th) / xi * (1 - np.exp(-xi * t))
    np.testing.assert_allclose(xs[late, 1], approx[late], rtol=2e-2)
    assert xs[-1, 1] > 0.0                                            # theta < 0 accelerates towards +I


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="state"):
        model2d.derivative(np.zeros(6), np.zeros(2), P)
    with pytest.raises(ValueError, match="u"):
        model2d.jacobians(np.zeros(7), np.zeros(3), P)
    with pytest.raises(ValueError, match="x0"):
        model2d.simulate_rk4(np.zeros(3), np.linspace(0, 1, 3), lambda t: np.zeros(2), P)
