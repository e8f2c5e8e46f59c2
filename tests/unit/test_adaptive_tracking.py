"""Single-loop adaptive tracking controller against its own nominal model (eq. 1, 2, 19, 20).

Perfect state from the model (no mocap, no noise), 10 kHz, RK4 plant with held inputs.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bee_control.adaptive_tracking import (SAT_GAMMA_FLOOR, SAT_R33_FLOOR, SAT_THRUST_MAX,
                                           SAT_TORQUE, AdaptiveEstimates,
                                           AdaptiveTrackingController, TrackingParams,
                                           estimated_jerk, lyapunov_v)
from bee_control.cascaded import CascadedController, CascadedParams
from bee_common.rotations import quat_to_rotation
from bee_control.estimator import Estimate
from bee_control.reference import Feedforward2D, PolynomialTrajectory, ReferenceSample, Setpoint
from bee_common.schema import override
from nominal_model import ModelTruth, NominalModel, hover_attitude, run_closed_loop

TRUTH = AdaptiveEstimates(0.8, 0.08, -0.06, (0.3e-6, -0.2e-6, 0.05e-6))
WRONG = AdaptiveEstimates()  # all-zero start
DT = 1e-4


class Shifted:
    """A reference started at ``t0_s`` (held at its start before)."""

    def __init__(self, ref, t0_s: float) -> None:
        self.ref, self.t0_s = ref, t0_s

    def sample(self, t_s: float) -> ReferenceSample:
        return self.ref.sample(t_s - self.t0_s)


def _lyapunov_run(controller, reference, t_end_s: float, truth=TRUTH):
    model = NominalModel(ModelTruth(unknowns=truth))
    p = controller.params
    v = []

    def on_step(k, t, est, ref, out, before):
        v.append(lyapunov_v(out.s_gamma, out.s_tau, p.inertia_kgm2, before, truth,
                            p.upsilon, p.psi))

    ts, pos, outs, _ = run_closed_loop(model, controller, reference, t_end_s, on_step=on_step)
    return np.array(v), outs, np.array(pos), controller.estimates


@pytest.fixture(scope="module")
def hover_run():
    ctrl = AdaptiveTrackingController(TrackingParams(), WRONG)
    return _lyapunov_run(ctrl, Setpoint((0.0, 0.0, 0.0)), 7.0)


def _assert_non_increasing(v: np.ndarray) -> None:
    # Tolerance: the controller integrates with explicit Euler over a zero-order-held
    # 1e-4 s step, so one step changes V by dt*V_dot + O(dt^2 S_dot^2); at the start
    # S_Gamma_dot = gamma * T_o_tilde * R33 ~ 120 m/s^4, i.e. increments of ~7e-5 on
    # V(0) ~ 107 (7e-7 relative). Allowed: 1e-6 V(0) per step, 2e-5 V(0) in total.
    inc = np.diff(v)
    assert inc.max() <= 1e-6 * v[0], f"V increased by {inc.max():.3g} (V0 {v[0]:.3g})"
    assert v.max() <= v[0] * (1.0 + 2e-5)


def test_lyapunov_non_increasing_in_hover_from_wrong_estimates(hover_run):
    v, outs, pos, est = hover_run
    _assert_non_increasing(v)
    assert v[-1] < 1e-4 * v[0]


def test_composite_variables_go_to_zero(hover_run):
    v, outs, pos, est = hover_run
    assert abs(outs[0].s_tau[0]) > 0.1  # the wrong torque offsets excite them
    last = outs[-1]
    assert abs(last.s_gamma) < 1e-6
    assert max(abs(s) for s in last.s_tau) < 0.02


def test_estimates_converge_to_truth_from_wrong_start(hover_run):
    v, outs, pos, est = hover_run
    assert est.t_o_mps2 == pytest.approx(TRUTH.t_o_mps2, abs=1e-4)
    assert est.eps_i == pytest.approx(TRUTH.eps_i, abs=1e-3)
    assert est.eps_j == pytest.approx(TRUTH.eps_j, abs=1e-3)
    for e, t in zip(est.tau_o_n_m, TRUTH.tau_o_n_m):
        assert e == pytest.approx(t, abs=0.01e-6)  # 0.01 uNm of 0.3 uNm offsets


def test_hover_holds_setpoint(hover_run):
    v, outs, pos, est = hover_run
    err = np.linalg.norm(pos[-5000:], axis=1)  # last 0.5 s
    assert err.max() < 1e-3
    assert not any(o.abort_reason for o in outs)


def test_lyapunov_non_increasing_on_trajectory():
    ctrl = AdaptiveTrackingController(TrackingParams(), WRONG)
    v, outs, pos, est = _lyapunov_run(ctrl, PolynomialTrajectory(), 1.6)
    _assert_non_increasing(v)
    assert v[-1] < 0.05 * v[0]


@pytest.mark.parametrize("waypoints,factor", [
    (((0.0, 0.0, 0.0), (0.03, 0.0, 0.02), (0.05, 0.0, 0.0)), 1.0),
    (((0.0, 0.0, 0.0), (0.03, 0.015, 0.02), (0.05, 0.03, 0.0)), 0.5)])
def test_single_loop_tracks_better_than_cascaded_in_every_axis(waypoints, factor):
    # The figure-9 trajectory (3 waypoints, 1.5 s, derivatives 1-4 zero at the ends): the
    # default X-Z one (Y errors then come only from the eps coupling) and one with a Y
    # excursion so that all three axes are driven. Both controllers start from the true
    # estimates at the equilibrium hover attitude, so only the structure differs.
    traj = PolynomialTrajectory(waypoints)
    rms = {}
    for name, ctrl in (("single", AdaptiveTrackingController(TrackingParams(), TRUTH)),
                       ("cascaded", CascadedController(CascadedParams(), TRUTH))):
        q, g0 = hover_attitude(TRUTH)
        model = NominalModel(ModelTruth(unknowns=TRUTH), quat_xyzw=q, gamma_mps2=g0)
        errs = []

        def on_step(k, t, est, ref, out, before):
            if t >= 0.2:
                errs.append([a - b for a, b in zip(est.position_m, ref.position_m)])

        run_closed_loop(model, ctrl, Shifted(traj, 0.2), 2.0, on_step=on_step)
        rms[name] = np.sqrt(np.mean(np.square(errs), axis=0))
    for axis in range(3):
        assert rms["single"][axis] < factor * rms["cascaded"][axis], rms
    assert rms["cascaded"].max() > 2e-4  # the baseline visibly lags (> 0.2 mm)


def test_estimated_jerk_matches_numerical_derivative_of_model():
    # eq. (26) with the true eps against a central difference of the model's acceleration
    truth = TRUTH
    model = NominalModel(ModelTruth(unknowns=truth), quat_xyzw=(0.1, -0.2, 0.05, 0.97),
                         omega_radps=(1.5, -2.0, 3.0), gamma_mps2=9.0)
    t_c, tau = 11.0, (0.2e-6, 0.1e-6, 0.0)
    model.step(1e-9, t_c, tau)
    e0 = model.estimate()
    x0 = list(model.x)
    h = 1e-5
    model.step(h, t_c, tau)
    ap = model.estimate().accel_mps2
    model.x = list(x0)
    model.step(-h, t_c, tau)
    am = model.estimate().accel_mps2
    fd = [(a - b) / (2 * h) for a, b in zip(ap, am)]
    gam = x0[13]
    gdot = 150.0 * (t_c - truth.t_o_mps2 - gam)
    r3 = estimated_jerk(gam, gdot, e0.rotation, e0.omega_body_radps, truth.eps_i, truth.eps_j)
    assert np.allclose(r3, fd, rtol=1e-6, atol=1e-6)


def test_composite_dynamics_eq31():
    # J dS/dt = -K S - S x J w + tau_o~ + Y_tau a~ (eq. 31), by a central difference of the
    # controller's own S_tau over two steps, in a rotating, tilted, mistrimmed state.
    p = override(TrackingParams(), torque_max_n_m=[1e-3, 1e-3, 1e-3], thrust_max_mps2=100.0,
                 predictor_warmup_s=10.0, upsilon=[0.0, 0.0, 0.0], psi=[0.0, 0.0, 0.0])
    est0 = AdaptiveEstimates(0.8, 0.05, -0.03, (0.25e-6, -0.15e-6, 0.1e-6))
    ctrl = AdaptiveTrackingController(p, est0)
    model = NominalModel(ModelTruth(unknowns=TRUTH), quat_xyzw=(0.05, -0.04, 0.2, 0.98),
                         omega_radps=(0.3, -0.2, 4.0))
    ref = Setpoint((0.002, -0.001, 0.001))
    outs = []
    for k in range(8):
        out = ctrl.update(model.t_s, model.estimate(), ref.sample(model.t_s))
        outs.append((out, model.estimate(), model.x[13]))
        model.step(DT, out.thrust_norm_mps2, out.torque_n_m)
    # central difference around step 5 (the first steps see the switch from the model's
    # initial inputs to the controller's, where dS/dt jumps)
    (o0, _, _), (o1, e1, gam), (o2, _, _) = outs[4:7]
    j = p.inertia_kgm2
    lhs = [j[n] * (o2.s_tau[n] - o0.s_tau[n]) / (2 * DT) for n in range(3)]
    s, w = o1.s_tau, e1.omega_body_radps
    jw = [j[n] * w[n] for n in range(3)]
    sxjw = (s[1] * jw[2] - s[2] * jw[1], s[2] * jw[0] - s[0] * jw[2], s[0] * jw[1] - s[1] * jw[0])
    tau_t = [a - b for a, b in zip(est0.tau_o_n_m, TRUTH.tau_o_n_m)]
    l1 = p.lambda_1_per_s
    # Gamma and Gamma_dot of the middle step (exact, from the model)
    gr = (150.0 * (o1.thrust_norm_mps2 - TRUTH.t_o_mps2 - gam)) / gam
    et_i, et_j = est0.eps_i - TRUTH.eps_i, est0.eps_j - TRUTH.eps_j
    # eq. (32) with the Gamma_dot entries (see the module docstring)
    y_a = (l1 * j[0] * (w[2] * et_i - gr * et_j), -l1 * j[1] * (w[2] * et_j + gr * et_i), 0.0)
    rhs = [-p.k_tau_kgm2ps[n] * s[n] - sxjw[n] + tau_t[n] + y_a[n] for n in range(3)]
    scale = max(abs(x) for x in rhs)
    assert scale > 1e-8
    assert np.allclose(lhs, rhs, atol=0.01 * scale), (lhs, rhs)  # ZOH bias ~0.2 %


def _state(accel=(0.0, 0.0, 0.0), quat=(0.0, 0.0, 0.0, 1.0), valid=True, **kw) -> Estimate:
    fields = dict(t_s=0.0, position_m=(0.0, 0.0, 0.0), velocity_mps=(0.0, 0.0, 0.0),
                  accel_mps2=accel, rotation=quat_to_rotation(quat), quat_xyzw=quat,
                  omega_body_radps=(0.0, 0.0, 0.0), stale_s=0.0, valid=valid)
    fields.update(kw)
    return Estimate(**fields)


@pytest.mark.parametrize("field,value", [
    ("position_m", (math.nan, 0.0, 0.0)), ("velocity_mps", (0.0, math.inf, 0.0)),
    ("accel_mps2", (0.0, 0.0, -math.inf)), ("omega_body_radps", (math.nan, 0.0, 0.0)),
    ("rotation", (math.nan,) * 9)])
def test_non_finite_input_aborts_and_never_outputs_nan(field, value):
    ctrl = AdaptiveTrackingController(TrackingParams(), TRUTH)
    ref = Setpoint((0.0, 0.0, 0.0))
    good = ctrl.update(0.0, _state(), ref.sample(0.0))
    assert good.abort_reason == ""
    bad = ctrl.update(DT, _state(**{field: value}), ref.sample(DT))
    assert bad.abort_reason.startswith("non-finite input")
    assert field in bad.abort_reason
    assert bad.thrust_n == 0.0 and bad.torque_n_m == (0.0, 0.0, 0.0)
    assert bad.estimates == ctrl.estimates == good.estimates
    again = ctrl.update(2 * DT, _state(), ref.sample(2 * DT))
    vals = (again.thrust_n, *again.torque_n_m, again.s_gamma, *again.s_tau, again.lyapunov_v)
    assert again.abort_reason == "" and all(math.isfinite(x) for x in vals)


def test_non_finite_reference_feedforward_and_time_abort():
    ctrl = AdaptiveTrackingController(TrackingParams(), TRUTH)
    ref = ReferenceSample(0.0, (0.0, 0.0, 0.0), snap_mps4=(0.0, math.nan, 0.0))
    assert "reference.snap_mps4" in ctrl.update(0.0, _state(), ref).abort_reason
    ok = ReferenceSample(0.0, (0.0, 0.0, 0.0))
    out = ctrl.update(0.0, _state(), ok, Feedforward2D(math.inf, 0.0))
    assert "feedforward" in out.abort_reason and out.thrust_n == 0.0
    assert ctrl.update(math.nan, _state(), ok).abort_reason == "non-finite input: t_s"
    assert ctrl.update(0.0, _state(valid=False), ok).abort_reason == "estimate not valid"
    ctrl.update(1.0, _state(), ok)
    assert ctrl.update(0.5, _state(), ok).abort_reason == "time went backwards"


def test_guards_gamma_and_r33_floors_and_limits():
    p = TrackingParams()
    ctrl = AdaptiveTrackingController(p, TRUTH)
    ref = Setpoint((0.0, 0.0, 0.0))
    # free fall: measured Gamma = 0 -> floored, finite
    out = ctrl.update(0.0, _state(accel=(0.0, 0.0, -9.81)), ref.sample(0.0))
    assert out.saturation_flags & SAT_GAMMA_FLOOR and math.isfinite(out.torque_n_m[0])
    # lying on its side (tilt 90 deg, R33 = 0): floored, thrust clipped to the maximum
    side = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))
    ctrl.reset(TRUTH)
    out = ctrl.update(0.0, _state(quat=side, accel=(-9.81, 0.0, -9.81)), ref.sample(0.0))
    assert out.saturation_flags & SAT_R33_FLOOR
    assert 0.0 <= out.thrust_norm_mps2 <= p.thrust_max_mps2
    assert out.saturation_flags & SAT_THRUST_MAX
    # a large position error saturates the torques at their limits
    ctrl.reset(TRUTH)
    out = ctrl.update(0.0, _state(position_m=(0.3, -0.3, 0.0)), ref.sample(0.0))
    assert out.saturation_flags & SAT_TORQUE
    assert all(abs(t) <= m for t, m in zip(out.torque_n_m, p.torque_max_n_m))
    # thrust never negative: far above the setpoint and climbing
    ctrl.reset(TRUTH)
    out = ctrl.update(0.0, _state(position_m=(0.0, 0.0, 0.5), velocity_mps=(0.0, 0.0, 2.0)),
                      ref.sample(0.0))
    assert out.thrust_norm_mps2 == 0.0


def test_projection_keeps_estimates_within_bounds():
    p = override(TrackingParams(), eps_bound_rad=0.02, tau_o_bound_n_m=[0.1e-6, 0.1e-6, 0.02e-6])
    ctrl = AdaptiveTrackingController(p, AdaptiveEstimates(0.0, 0.5, -0.5, (1e-6, -1e-6, 1e-6)))
    e = ctrl.estimates
    assert (e.eps_i, e.eps_j, e.tau_o_n_m) == (0.02, -0.02, (0.1e-6, -0.1e-6, 0.02e-6))
    _, outs, _, est = _lyapunov_run(ctrl, Setpoint((0.0, 0.0, 0.0)), 1.0)
    for o in outs:
        x = o.estimates
        assert abs(x.eps_i) <= 0.02 and abs(x.eps_j) <= 0.02
        assert all(abs(t) <= b for t, b in zip(x.tau_o_n_m, p.tau_o_bound_n_m))
    # the truth (tau_o 0.3 uNm) lies outside: the estimate sits on the bound
    assert est.tau_o_n_m[0] == pytest.approx(0.1e-6)


def test_ilc_feedforward_adds_thrust_and_maps_planar_torque():
    quat = (0.1, -0.15, 0.3, 0.94)
    n = math.sqrt(sum(q * q for q in quat))
    quat = tuple(q / n for q in quat)
    state = _state(quat=quat, omega_body_radps=(0.2, -0.1, 0.5))
    ref = Setpoint((0.0, 0.0, 0.0)).sample(0.0)
    base = AdaptiveTrackingController(TrackingParams(), TRUTH).update(0.0, state, ref)
    thr = AdaptiveTrackingController(TrackingParams(), TRUTH).update(
        0.0, state, ref, Feedforward2D(0.7, 0.0))
    assert thr.thrust_norm_mps2 - base.thrust_norm_mps2 == pytest.approx(0.7)
    with_ff = AdaptiveTrackingController(TrackingParams(), TRUTH).update(
        0.0, state, ref, Feedforward2D(0.0, 40.0))
    assert with_ff.thrust_norm_mps2 == base.thrust_norm_mps2
    r = quat_to_rotation(quat)
    minus_j_body = (-r[3], -r[4], -r[5])  # R^T (0, -1, 0)
    j = TrackingParams().inertia_kgm2
    for axis in range(2):
        assert with_ff.torque_n_m[axis] - base.torque_n_m[axis] == pytest.approx(
            j[axis] * 40.0 * minus_j_body[axis], rel=1e-9)
    assert with_ff.torque_n_m[2] == base.torque_n_m[2]


def test_heading_control_turns_to_commanded_heading():
    p = override(TrackingParams(), heading_control=True, heading_rad=0.6, lambda_h_per_s=4.0)
    ctrl = AdaptiveTrackingController(p, TRUTH)
    q, g0 = hover_attitude(TRUTH)
    model = NominalModel(ModelTruth(unknowns=TRUTH), quat_xyzw=q, gamma_mps2=g0)
    run_closed_loop(model, ctrl, Setpoint((0.0, 0.0, 0.0)), 2.5, record_every=1000)
    r = quat_to_rotation(model.x[6:10])
    assert math.atan2(r[3], r[0]) == pytest.approx(0.6, abs=0.02)
    assert np.linalg.norm(model.position_m) < 2e-3


def test_printed_eq24_expansion_also_stabilises():
    p = override(TrackingParams(), exact_thrust_inverse=False, gamma_measurement="norm")
    ctrl = AdaptiveTrackingController(p, TRUTH)
    q, g0 = hover_attitude(TRUTH)
    model = NominalModel(ModelTruth(unknowns=TRUTH), quat_xyzw=q, gamma_mps2=g0,
                         position_m=(0.01, -0.01, -0.01))
    run_closed_loop(model, ctrl, Setpoint((0.0, 0.0, 0.0)), 2.0, record_every=1000)
    assert np.linalg.norm(model.position_m) < 2e-3


def test_params_reject_bad_values():
    from bee_common.schema import from_mapping
    with pytest.raises(ValueError, match="gamma_measurement"):
        from_mapping(TrackingParams, {"gamma_measurement": "mean"})
    with pytest.raises(ValueError, match="lambda_1_per_s"):
        from_mapping(TrackingParams, {"lambda_1_per_s": -1.0})
    with pytest.raises(ValueError, match="initial estimates"):
        AdaptiveTrackingController(TrackingParams(), AdaptiveEstimates(math.nan))
