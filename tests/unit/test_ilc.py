"""Tests of the lifted ILC (eq. 56-62) and the discard rule (sec. 4.4)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from bee_common.schema import from_mapping
from bee_ilc import ilc, model2d, trajectory as tr
from bee_ilc.ilc import IlcParams, IlcProblem, StartConditions

ROOT = Path(__file__).resolve().parents[2]
REF = tr.load_reference(str(ROOT / "config" / "perch_reference.npz"))
GOOD_START = StartConditions(x_m=0.002, s_tau_norm=0.3, speed_mps=0.02, tilt_rad=0.03)


@pytest.fixture(scope="module")
def small():
    """N = 131 (5 ms grid) closed-loop problem and its dense F."""
    prob = IlcProblem.from_reference(REF, IlcParams(grid_dt_s=0.005, smoothing_s=0.0, step_method="gradient"))
    return prob, ilc.dense_f(prob)


@pytest.fixture(scope="module")
def small_ol():
    """The same with the open-loop F of eq. 60-62."""
    prob = IlcProblem.from_reference(REF, IlcParams(grid_dt_s=0.005, smoothing_s=0.0, closed_loop=False,
                                                    step_method="gradient"))
    return prob, ilc.dense_f(prob)


@pytest.mark.parametrize("which", ["small", "small_ol"])
def test_structured_products_equal_dense_oracle(which, request):
    prob, f = request.getfixturevalue(which)
    rng = np.random.default_rng(7)
    v = rng.standard_normal((prob.n, 7))
    u = rng.standard_normal((prob.n, 2))
    dense_t = (f.T @ v.ravel()).reshape(prob.n, 2)
    assert np.abs(prob.ft_times(v) - dense_t).max() <= 1e-9 * np.abs(dense_t).max()
    dense = (f @ u.ravel()).reshape(prob.n, 7)
    assert np.abs(prob.f_times(u) - dense).max() <= 1e-9 * np.abs(dense).max()


def test_dense_f_is_lower_block_triangular_with_b_on_the_diagonal(small):
    prob, f = small
    for m, n in [(3, 4), (10, 60), (0, prob.n - 1)]:
        assert np.all(f[7 * m:7 * m + 7, 2 * n:2 * n + 2] == 0.0)
    for k in (0, 50, prob.n - 1):
        np.testing.assert_array_equal(f[7 * k:7 * k + 7, 2 * k:2 * k + 2], prob.b[k])


def test_dense_f_is_the_derivative_of_the_discretised_model(small_ol):
    """Finite differences of x_{k+1} = x_k + dt dx_k, dx_k = f(X_ref + x, U_ff + u) - f(X_ref, U_ff)."""
    prob, f = small_ol
    rng = np.random.default_rng(11)
    du = rng.standard_normal((prob.n, 2)) * [1.0, 10.0]

    def lifted(eps: float) -> np.ndarray:
        x, out = np.zeros(7), np.empty((prob.n, 7))
        for k in range(prob.n):
            out[k] = (model2d.derivative(prob.state_ref[k] + x, prob.u_ff[k] + eps * du[k], prob.model)
                      - prob.xdot_ref[k])
            x = x + prob.dt_s * out[k]
        return out
    fd = (lifted(1e-6) - lifted(-1e-6)) / 2e-6
    lin = (f @ du.ravel()).reshape(prob.n, 7)
    assert np.abs(fd - lin).max() <= 1e-6 * np.abs(lin).max()


def test_truncated_flight_gives_partial_update_from_truncated_f(small):
    prob, f = small
    rng = np.random.default_rng(5)
    n_cut = 70
    xdot = prob.xdot_ref + rng.standard_normal((prob.n, 7)) * prob.params.delta_scale
    u0 = rng.standard_normal((prob.n, 2))
    upd = prob.update(u0, prob.t_s[:n_cut], prob.state_ref[:n_cut], xdot[:n_cut], GOOD_START)
    assert upd.accepted and upd.truncated and upd.n_used == n_cut
    delta = (xdot - prob.xdot_ref)[:n_cut]
    f_trunc = f[:7 * n_cut]                                   # rows of the available samples
    expected = u0.ravel() - f_trunc.T @ (np.tile(prob.kappa, n_cut) * delta.ravel())
    np.testing.assert_allclose(upd.u_d_new.ravel(), expected, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(upd.u_d_new[n_cut:], u0[n_cut:])   # no information -> no change


def test_tracking_loss_truncates_at_first_non_finite_sample(small):
    prob, _ = small
    x = prob.state_ref.copy()
    x[90:] = np.nan
    upd = prob.update(np.zeros((prob.n, 2)), prob.t_s, x, prob.xdot_ref + 0.01, GOOD_START)
    assert upd.accepted and upd.truncated and upd.n_used == 90


@pytest.mark.parametrize("start, word", [
    (StartConditions(0.015, 0.3, 0.0, 0.0), "start X"),
    (StartConditions(-0.011, 0.3, 0.0, 0.0), "start X"),
    (StartConditions(0.0, 5.0, 0.0, 0.0), "S_tau"),
    (StartConditions(0.0, 0.3, 0.5, 0.0), "speed"),
    (StartConditions(0.0, 0.3, 0.0, -0.5), "tilt"),
    (StartConditions(0.0, float("nan"), 0.0, 0.0), "finite"),
])
def test_discard_rule_refuses_unstable_starts(small, start, word):
    prob, _ = small
    u0 = np.ones((prob.n, 2))
    upd = prob.update(u0, prob.t_s, prob.state_ref, prob.xdot_ref + 1.0, start)
    assert not upd.accepted and word in upd.reason and upd.reason.startswith("discarded")
    np.testing.assert_array_equal(upd.u_d_new, u0)


def test_discard_threshold_of_the_attempt_replaces_the_configured_one():
    # 3.5 rad/s: discarded by start_s_tau_max 3.0, kept when the attempt flew a gate that allows it
    from bee_ilc.ilc import IlcParams, check_start
    p = IlcParams()
    assert p.start_s_tau_max == 3.0
    assert not check_start(StartConditions(0.0, 3.5, 0.0, 0.0), p)[0]
    assert check_start(StartConditions(0.0, 3.5, 0.0, 0.0, s_tau_max_radps=4.2), p) == (True, "ok")
    ok, why = check_start(StartConditions(0.0, 4.5, 0.0, 0.0, s_tau_max_radps=4.2), p)
    assert not ok and "> 4.2" in why


def test_too_short_flight_is_refused(small):
    prob, _ = small
    upd = prob.update(np.zeros((prob.n, 2)), prob.t_s[:10], prob.state_ref[:10], prob.xdot_ref[:10] + 1.0,
                      GOOD_START)
    assert not upd.accepted and "min_duration_s" in upd.reason


def test_smoothing_is_symmetric_and_contractive():
    prob = IlcProblem.from_reference(REF, IlcParams(smoothing_s=0.004))
    rng = np.random.default_rng(2)
    x, y = rng.standard_normal((2, prob.n, 2))
    assert np.sum(prob.smooth(x) * y) == pytest.approx(np.sum(x * prob.smooth(y)), rel=1e-12)
    assert np.linalg.norm(prob.smooth(x)) < np.linalg.norm(x)
    np.testing.assert_allclose(prob.smooth(prob.smooth(x, 0.5), 0.5), prob.smooth(x), atol=1e-12)


def test_eq58_on_the_linear_lifted_model_decreases_weighted_error_every_iteration():
    prob = IlcProblem.from_reference(REF, IlcParams(step_method="gradient"))
    rng = np.random.default_rng(4)
    u_true = np.cumsum(rng.standard_normal((prob.n, 2)), axis=0) * [0.05, 1.0]   # unknown U_d
    u_hat = np.zeros((prob.n, 2))
    norms = []
    for _ in range(6):
        xdot = prob.xdot_ref + prob.f_times(u_hat - u_true)                    # eq. 56, exactly linear
        upd = prob.update(u_hat, prob.t_s, prob.state_ref, xdot, GOOD_START)
        norms.append(upd.delta_norm)
        u_hat = upd.u_d_new
    assert np.all(np.diff(norms) < 0.0)


def _fly_mismatched(prob: IlcProblem, u_d: np.ndarray):
    """Open-loop flight of U_ff + U_d_hat on a plant unlike the model (gain, delay, xi, gamma, bias)."""
    true = model2d.Model2dParams(xi_per_s=2.6, gamma_per_s=120.0)
    delay_s, gain_t, gain_tau, bias = 0.003, 0.95, 0.9, 3.0

    def u_plant(t: float) -> np.ndarray:
        tc = max(t - delay_s, 0.0)
        cmd = [np.interp(tc, REF.t_s, REF.u_ff[:, i]) + np.interp(tc, prob.t_s, u_d[:, i]) for i in (0, 1)]
        return np.array([gain_t * cmd[0], gain_tau * cmd[1] + bias])
    t = np.arange(0.0, REF.t_s[-1] + 1e-9, 0.0005)
    xs = model2d.simulate_rk4(REF.state2d[0], t, u_plant, true)[::4]
    ts = t[::4]                                              # the 500 Hz record
    xdot = model2d.derivative(xs, np.array([u_plant(tk) for tk in ts]), true)
    return ts, xs, xdot


def _iterate(prob, fly, n: int):
    """n ILC iterations from U_d = 0, each flight accepted whole: (|delta| per iteration, |X error| at the end)."""
    u_d = np.zeros((prob.n, 2))
    norms, x_err = [], []
    for _ in range(n):
        ts, xs, xdot = fly(u_d)
        upd = prob.update(u_d, ts, xs, xdot, GOOD_START)
        assert upd.accepted and not upd.truncated
        norms.append(upd.delta_norm)
        x_err.append(abs(xs[-1, 0] - REF.state2d[-1, 0]))
        u_d = upd.u_d_new
    return np.array(norms), x_err


def test_open_loop_ilc_converges_on_a_mismatched_open_loop_plant():
    prob = IlcProblem.from_reference(REF, IlcParams(closed_loop=False, step_method="gradient",
                                                    delta_scale=(0.05, 0.5, 0.05, 0.5, 1.0, 10.0, 150.0)))
    norms, x_err = _iterate(prob, lambda u_d: _fly_mismatched(prob, u_d), 9)
    assert np.all(np.diff(norms) < 0.0)                      # eq. 59, every iteration
    assert norms[-1] < 0.35 * norms[0]
    assert np.all(norms[1:] / norms[:-1] < 0.95)
    assert x_err[-1] < 0.3 * x_err[0]                        # terminal X approaches the reference


def _ref_samples(prob: IlcProblem) -> list:
    js = np.hstack([REF.jerk_mps3[:, [0, 2]], REF.snap_mps4[:, [0, 2]]])
    js = np.stack([np.interp(prob.t_s, REF.t_s, c) for c in js.T], axis=1)
    return [ilc.reference_sample(prob.t_s[k], prob.state_ref[k], prob.xdot_ref[k], js[k]) for k in range(prob.n)]


def test_closed_loop_f_is_the_derivative_through_the_real_controller(small):
    """x_{k+1} = x_k + dt dx_k, dx_k = f(X_ref + x, U_c(X_ref + x, u)) - f(X_ref, U_c(X_ref, 0)), U_c the
    tracking controller's law (every grid point is a linearisation point on the 5 ms grid)."""
    prob, f = small
    ctrl = ilc.linearisation_controller(prob.params)
    refs = _ref_samples(prob)
    rng = np.random.default_rng(12)
    du = rng.standard_normal((prob.n, 2)) * [0.1, 1.0]
    u0 = np.array([ilc.planar_control(ctrl, prob.state_ref[k], refs[k], (0.0, 0.0), prob.model)
                   for k in range(prob.n)])
    f0 = model2d.derivative(prob.state_ref, u0, prob.model)

    def lifted(eps: float) -> np.ndarray:
        x, out = np.zeros(7), np.empty((prob.n, 7))
        for k in range(prob.n):
            st = prob.state_ref[k] + x
            uc = ilc.planar_control(ctrl, st, refs[k], eps * du[k], prob.model)
            out[k] = model2d.derivative(st, np.array(uc), prob.model) - f0[k]
            x = x + prob.dt_s * out[k]
        return out
    fd = (lifted(1e-5) - lifted(-1e-5)) / 2e-5
    lin = (f @ du.ravel()).reshape(prob.n, 7)
    assert np.abs(fd - lin).max() <= 1e-4 * np.abs(lin).max()


def test_closed_loop_at_hover_has_the_controller_design_poles():
    """Without drag the linearised loop at hover is (s + K_tau/J)(s^3 + l1 s^2 + l2 s + l3) laterally
    and (s + K_Gamma)(s^2 + L1 s + L2) in altitude (eq. 8, 11, 13, 30)."""
    m0 = model2d.Model2dParams(xi_per_s=0.0)
    n = 20
    p = IlcParams()
    prob = IlcProblem(np.arange(n) * 0.002, np.tile(model2d.hover_state(m0), (n, 1)),
                      np.tile([m0.g_mps2, 0.0], (n, 1)), p, m0, np.zeros((n, 4)))
    got = np.sort_complex(np.linalg.eigvals(prob.a[5]))
    want = np.sort_complex(np.r_[np.roots([1.0, *p.fb_lambda]), -p.fb_k_tau_kgm2ps / p.fb_inertia_kgm2,
                                 np.roots([1.0, *p.fb_big_lambda]), -p.fb_k_gamma_per_s])
    np.testing.assert_allclose(got, want, atol=1e-3)
    np.testing.assert_allclose(prob.g_ff[5], np.eye(2), atol=1e-6)   # no Gamma_dot coupling upright at rest


def _fly_with_feedback(prob: IlcProblem, u_d: np.ndarray, true: model2d.Model2dParams,
                       gain_tau: float = 1.0, bias: float = 0.0, k_tau_scale: float = 1.0):
    """Flight of the closed loop: the tracking law (K_tau scaled by ``k_tau_scale``) plus U_d_hat drives a
    plant ``true`` with torque gain/bias; RK4 at 0.5 ms, recorded at 500 Hz."""
    pp = dataclasses.replace(prob.params, fb_k_tau_kgm2ps=prob.params.fb_k_tau_kgm2ps * k_tau_scale)
    ctrl = ilc.linearisation_controller(pp)
    js = np.hstack([REF.jerk_mps3[:, [0, 2]], REF.snap_mps4[:, [0, 2]]])
    xdr = model2d.derivative(REF.state2d, REF.u_ff, REF.model_params())

    def u_plant(t: float, x: np.ndarray) -> np.ndarray:
        k = min(int(round(t / (REF.t_s[1] - REF.t_s[0]))), REF.t_s.size - 1)
        ref = ilc.reference_sample(t, REF.state2d[k], xdr[k], js[k])
        ff = (np.interp(t, prob.t_s, u_d[:, 0]), np.interp(t, prob.t_s, u_d[:, 1]))
        tc, tb = ilc.planar_control(ctrl, x, ref, ff, true)
        return np.array([tc, gain_tau * tb + bias])
    h = 0.0005
    t = np.arange(0.0, REF.t_s[-1] + 1e-9, h)
    xs = np.empty((t.size, 7))
    x = REF.state2d[0].copy()
    for k in range(t.size):
        xs[k] = x
        if k + 1 == t.size:
            break
        tk = t[k]
        k1 = model2d.derivative(x, u_plant(tk, x), true)
        k2 = model2d.derivative(x + 0.5 * h * k1, u_plant(tk, x + 0.5 * h * k1), true)
        k3 = model2d.derivative(x + 0.5 * h * k2, u_plant(tk, x + 0.5 * h * k2), true)
        k4 = model2d.derivative(x + h * k3, u_plant(tk + h, x + h * k3), true)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    ts, xr = t[::4], xs[::4]
    xdot = model2d.derivative(xr, np.array([u_plant(tk, xk) for tk, xk in zip(ts, xr)]), true)
    return ts, xr, xdot


def test_closed_loop_f_predicts_a_feedback_plant_far_better_than_open_loop_f():
    prob_cl = IlcProblem.from_reference(REF, IlcParams())
    prob_ol = IlcProblem.from_reference(REF, IlcParams(closed_loop=False))
    true = REF.model_params()
    t = prob_cl.t_s
    du = np.zeros((prob_cl.n, 2))
    du[:, 1] = 5.0 * np.exp(-0.5 * ((t - 0.3) / 0.03) ** 2)      # small tau_bar bump [rad/s^2]
    du[:, 0] = 0.3 * np.exp(-0.5 * ((t - 0.2) / 0.03) ** 2)      # small thrust bump [m/s^2]
    _, _, xd0 = _fly_with_feedback(prob_cl, np.zeros_like(du), true)
    _, _, xd1 = _fly_with_feedback(prob_cl, du, true)
    meas = (xd1 - xd0)[:, [0, 2]]                                   # change of X_dot, Z_dot
    err_cl = np.linalg.norm(meas - prob_cl.f_times(du)[:, [0, 2]]) / np.linalg.norm(meas)
    err_ol = np.linalg.norm(meas - prob_ol.f_times(du)[:, [0, 2]]) / np.linalg.norm(meas)
    assert err_cl < 0.1 and err_ol > 10.0 * err_cl


def test_ilc_converges_on_a_mismatched_feedback_plant():
    """Closed-loop plant unlike the model: xi, gamma, torque gain and bias, controller K_tau 20 % off.

    A soft altitude loop (K_Gamma 30, Lambda 20/100) leaves the ILC most to learn; with the stiffer
    default (80, 40/400) the loop tracks Z closely and |delta| only falls 0.98 -> 0.75 in 8 flights."""
    prob = IlcProblem.from_reference(REF, IlcParams(fb_k_gamma_per_s=30.0, fb_big_lambda=(20.0, 100.0)))
    true = model2d.Model2dParams(xi_per_s=2.6, gamma_per_s=120.0)
    norms, x_err = _iterate(prob, lambda u_d: _fly_with_feedback(prob, u_d, true, gain_tau=0.9, bias=3.0,
                                                                 k_tau_scale=1.2), 8)
    assert np.all(np.diff(norms) < 0.0)                      # every iteration
    assert norms[-1] < 0.5 * norms[0]
    assert x_err[-1] < 0.6 * x_err[0]                        # terminal X approaches the reference


def test_grid_too_coarse_for_thrust_lag_is_rejected():
    with pytest.raises(ValueError, match="grid_dt_s"):
        IlcProblem.from_reference(REF, IlcParams(grid_dt_s=0.01))
    with pytest.raises(ValueError, match="start_x_min_m"):
        from_mapping(IlcParams, {"start_x_min_m": 0.02, "start_x_max_m": 0.01})


def test_shapes_are_checked(small):
    prob, _ = small
    with pytest.raises(ValueError, match="u_d_hat"):
        prob.update(np.zeros((3, 2)), prob.t_s, prob.state_ref, prob.xdot_ref, GOOD_START)
    with pytest.raises(ValueError, match="v"):
        prob.ft_times(np.zeros((prob.n, 6)))


def _linear_flights(prob: IlcProblem, u_true: np.ndarray, flights: int) -> list:
    """Weighted |delta| of successive updates on the exactly linear lifted model."""
    u_hat, norms = np.zeros((prob.n, 2)), []
    for _ in range(flights):
        xdot = prob.xdot_ref + prob.f_times(u_hat - u_true)
        upd = prob.update(u_hat, prob.t_s, prob.state_ref, xdot, GOOD_START)
        norms.append(upd.delta_norm)
        u_hat = upd.u_d_new
    return norms


def test_gauss_newton_step_removes_far_more_error_per_flight_than_the_gradient_step():
    rng = np.random.default_rng(4)
    gn = IlcProblem.from_reference(REF, IlcParams(step_method="gauss_newton"))
    gr = IlcProblem.from_reference(REF, IlcParams(step_method="gradient"))
    rng.standard_normal((gn.n, 2))
    # torque-dominated unknown input, as the wing-drag pitching moment of the perch (~100 rad/s^2)
    u_true = np.cumsum(rng.standard_normal((gn.n, 2)), axis=0) * [0.05, 20.0]
    n_gn, n_gr = _linear_flights(gn, u_true, 4), _linear_flights(gr, u_true, 4)
    assert n_gn[0] == pytest.approx(n_gr[0])                 # same first flight
    assert np.all(np.diff(n_gn) < 0.0)                       # still decreasing every flight (eq. 59)
    assert n_gn[1] < 0.6 * n_gr[1] and n_gn[3] < 0.5 * n_gr[3]


def test_gauss_newton_step_is_the_cg_minimiser_of_the_linearised_error(small):
    """One CG iteration = the eq. 57 direction with its exact line search; more iterations do no worse."""
    prob, f = small
    rng = np.random.default_rng(9)
    d = rng.standard_normal((prob.n, 7)) * prob.params.delta_scale
    used = np.ones(prob.n, dtype=bool)
    mask = np.ones((prob.n, 1))
    w = np.tile(prob.weights, prob.n)

    def resid(p: IlcProblem) -> float:
        du = p.gauss_newton_step(d, used, mask)
        r = d.ravel() + f @ du.ravel()
        return float(r @ (w * r))
    one = dataclasses.replace(prob.params, step_method="gauss_newton", cg_iterations=1, input_scale=(1.0, 1.0))
    p1 = IlcProblem.from_reference(REF, one)
    g = f.T @ (w * d.ravel())                                 # gradient direction F^T W d
    step = -(g @ g) / ((f @ g) @ (w * (f @ g))) * g            # exact line search along it
    np.testing.assert_allclose(p1.gauss_newton_step(d, used, mask).ravel(), step, rtol=1e-8, atol=1e-14)
    costs = [resid(IlcProblem.from_reference(REF, dataclasses.replace(one, cg_iterations=k))) for k in (1, 3, 10)]
    assert costs[0] < float(d.ravel() @ (w * d.ravel())) and costs[2] <= costs[1] <= costs[0]


def test_estimate_is_clipped_to_the_correction_limit(small):
    prob, _ = small
    p = IlcProblem(prob.t_s, prob.state_ref, prob.u_ff,
                   dataclasses.replace(prob.params, correction_limit=(0.5, 20.0)), prob.model)
    u0 = np.random.default_rng(2).standard_normal((p.n, 2)) * [1.0, 40.0]
    upd = p.update(u0, p.t_s, p.state_ref, p.xdot_ref, GOOD_START)          # zero error: no step
    assert upd.accepted
    np.testing.assert_allclose(upd.u_d_new, np.clip(u0, [-0.5, -20.0], [0.5, 20.0]), atol=1e-12)
    assert np.any(np.abs(u0[:, 1]) > 20.0)


def test_unknown_step_method_is_rejected():
    with pytest.raises(ValueError, match="step_method"):
        from_mapping(IlcParams, {"step_method": "newton"})


# -- eq. 58-59 for the model in use, and the divergence guard (issue 14) ------------------------
def _linear_flight(prob: IlcProblem, u_hat: np.ndarray, u_true: np.ndarray, gain: float = 1.0):
    """A flight of the exactly linear lifted model whose response to inputs is ``gain`` times F's."""
    return prob.xdot_ref + gain * prob.f_times(u_hat - u_true)


def test_predicted_norm_is_the_next_flights_norm_on_the_linear_model(small):
    prob, _ = small
    rng = np.random.default_rng(5)
    u_true = np.cumsum(rng.standard_normal((prob.n, 2)), axis=0) * [0.02, 5.0]
    u_hat = np.zeros((prob.n, 2))
    upd = prob.update(u_hat, prob.t_s, prob.state_ref, _linear_flight(prob, u_hat, u_true), GOOD_START)
    nxt = prob.update(upd.u_d_new, prob.t_s, prob.state_ref, _linear_flight(prob, upd.u_d_new, u_true), GOOD_START)
    assert upd.predicted_norm == pytest.approx(nxt.delta_norm, rel=1e-9)
    assert upd.predicted_norm < upd.delta_norm


def test_gradient_bound_is_the_contraction_of_the_leading_mode(small):
    """Eq. 58: delta along the leading eigenvector of W^1/2 F F^T W^1/2 is multiplied by |1 - kappa_gain|."""
    prob0, f = small
    prob = IlcProblem.from_reference(REF, dataclasses.replace(prob0.params, kappa_gain=1.5))
    bound = prob.convergence_bound()
    assert bound.monotone and bound.sigma_leading == pytest.approx(0.5)
    w_half = np.sqrt(np.tile(prob.weights, prob.n))
    g = w_half[:, None] * f
    vals, vecs = np.linalg.eigh(g.T @ g)                      # F^T W F: same nonzero spectrum, 2N x 2N
    assert vals[-1] == pytest.approx(prob.lambda_max, rel=1e-3)
    d = ((g @ vecs[:, -1]) / w_half).reshape(prob.n, 7)       # leading eigenvector of W^1/2 F F^T W^1/2
    upd = prob.update(np.zeros((prob.n, 2)), prob.t_s, prob.state_ref, prob.xdot_ref + d, GOOD_START)
    assert upd.predicted_norm / upd.delta_norm == pytest.approx(bound.sigma_leading, abs=2e-3)


def test_gradient_iteration_radius_model_on_itself_and_open_loop_on_closed_loop(small, small_ol):
    """The input-error iteration of eq. 57 is non-expansive when the robot follows the model's F
    (radius 1: the null modes of F are not learned), and expands some modes when the open-loop F
    of eq. 60-62 is used while the robot flies under feedback (the paper's algorithm here)."""
    (cl, f_cl), (ol, f_ol) = small, small_ol
    assert ilc.iteration_radius(cl, cl, f_cl, f_cl) <= 1.0 + 1e-6
    assert ilc.iteration_radius(ol, ol, f_ol, f_ol) <= 1.0 + 1e-6
    assert ilc.iteration_radius(ol, cl, f_ol, f_cl) > 1.0 + 1e-3


def _guard_problem(**kw) -> IlcProblem:
    """The guard does not depend on the model: the open-loop F builds fastest."""
    return IlcProblem.from_reference(REF, IlcParams(grid_dt_s=0.005, closed_loop=False, **kw))


def _guarded_flights(prob: IlcProblem, gain: float, flights: int):
    """Campaign on a linear plant ``gain`` times as responsive as F: (decisions, |delta| per flight)."""
    rng = np.random.default_rng(9)
    u_true = np.cumsum(rng.standard_normal((prob.n, 2)), axis=0) * [0.02, 5.0]
    guard, state, u = ilc.DivergenceGuard(prob), ilc.GuardState(), np.zeros((prob.n, 2))
    decisions, norms = [], []
    for it in range(flights):
        upd = prob.update(u, prob.t_s, prob.state_ref, _linear_flight(prob, u, u_true, gain), GOOD_START)
        dec = guard.decide(state, it, u, upd)
        decisions.append(dec)
        norms.append(upd.delta_norm)
        state, u = dec.state, dec.u_next
    return decisions, norms


def test_guard_shortens_a_step_that_increased_delta_and_keeps_the_shorter_one():
    """A plant 3x as responsive as the model: the full Gauss-Newton step overshoots (|delta| rises),
    half of it lands short of the overshoot and is kept; without the guard |delta| keeps rising."""
    quiet = dict(guard_noise_floor=0.0, guard_margin=0.0)
    prob = _guard_problem(**quiet)
    dec, norms = _guarded_flights(prob, 3.0, 4)
    assert [d.action for d in dec[:3]] == ["step", "backtrack", "step"]
    assert norms[1] > norms[0]                                   # the full step deteriorated
    b = dec[1]
    assert b.state.fraction == 0.5 and b.state.base_iteration == 0
    np.testing.assert_allclose(b.u_next, prob.clip(dec[0].state.base_u + 0.5 * dec[0].state.step))
    assert norms[2] < norms[0]                                   # half a step improves on the base
    _, unguarded = _guarded_flights(_guard_problem(guard=False, **quiet), 3.0, 4)
    assert unguarded[3] > unguarded[1] > unguarded[0]


def test_guard_reverts_to_the_base_after_max_backtracks_then_remeasures_it():
    prob = _guard_problem(guard_noise_floor=0.0, guard_margin=0.0, max_backtracks=2)
    dec, _ = _guarded_flights(prob, 40.0, 5)                    # every step from the base overshoots
    assert [d.action for d in dec] == ["step", "backtrack", "backtrack", "revert", "step"]
    assert [d.state.fraction for d in dec[1:3]] == [0.5, 0.25]
    np.testing.assert_array_equal(dec[3].u_next, dec[0].state.base_u)
    assert dec[3].state.remeasure and dec[4].reason == "base re-measured"


def test_guard_tolerates_a_rise_within_the_noise_of_delta():
    """The tolerance is guard_margin + guard_sigmas * sigma, sigma = n0^2 sqrt(4 T_c / T) / (2 |delta|):
    a rise below it is noise (step kept), above it a deterioration."""
    prob = _guard_problem()
    p = prob.params
    guard = ilc.DivergenceGuard(prob)
    n = 100                                                     # 0.5 s of common data at 5 ms
    sigma = p.guard_noise_floor ** 2 * np.sqrt(4 * p.guard_correlation_s / (n * prob.dt_s)) / (2 * 5.0)
    assert guard.tolerance(n, 5.0) == pytest.approx(p.guard_margin + p.guard_sigmas * sigma)
    assert guard.tolerance(4 * n, 5.0) < guard.tolerance(n, 5.0)  # more data, less noise

    def decide(rise: float) -> str:
        used = np.zeros(prob.n, dtype=bool)
        used[:n] = True
        base_d = np.zeros((prob.n, 7))
        base_d[:n, 1] = 5.0 * p.delta_scale[1]                  # |delta| = 5.0 from X_ddot alone
        state = ilc.GuardState(0, np.zeros((prob.n, 2)), base_d, used, np.ones((prob.n, 2)), 1.0, 0, False)
        d = base_d * (5.0 + rise) / 5.0
        upd = ilc.IlcUpdate(np.ones((prob.n, 2)), 5.0 + rise, np.zeros(7), n, True, True, "full update",
                            delta=d, used=used, step=np.zeros((prob.n, 2)))
        return guard.decide(state, 1, np.ones((prob.n, 2)), upd).action
    tol = guard.tolerance(n, 5.0)
    assert decide(0.9 * tol) == "step" and decide(1.1 * tol) == "backtrack"


def test_guard_compares_flights_only_where_both_have_data():
    """A flight cut short (wall, crash) is compared over its own samples: the base's larger errors
    later in the manoeuvre do not make a deteriorated short flight look good."""
    prob = _guard_problem(guard_noise_floor=0.0, guard_margin=0.0)
    guard = ilc.DivergenceGuard(prob)
    base_used = np.ones(prob.n, dtype=bool)
    base_d = np.zeros((prob.n, 7))
    base_d[:, 0] = np.where(np.arange(prob.n) < 40, 1.0, 20.0) * prob.params.delta_scale[0]
    short = np.arange(prob.n) < 40
    d = np.zeros((prob.n, 7))
    d[short, 0] = 3.0 * prob.params.delta_scale[0]              # 3x worse where both flew
    state = ilc.GuardState(0, np.zeros((prob.n, 2)), base_d, base_used, np.ones((prob.n, 2)), 1.0, 0, False)
    upd = ilc.IlcUpdate(np.ones((prob.n, 2)), 3.0, np.zeros(7), 40, True, True, "partial",
                        delta=d, used=short, step=np.zeros((prob.n, 2)))
    dec = guard.decide(state, 1, np.ones((prob.n, 2)), upd)
    assert dec.action == "backtrack"
    assert dec.norm_flown == pytest.approx(3.0) and dec.norm_base == pytest.approx(1.0)
