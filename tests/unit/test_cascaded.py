"""The cascaded baseline (figure 4, Chirarattananon et al. 2014a) against the nominal model."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bee_control.adaptive_tracking import (AdaptiveEstimates, AdaptiveTrackingController,
                                           TrackingParams)
from bee_control.cascaded import CascadedController, CascadedParams
from bee_common.rotations import quat_exp, quat_to_rotation
from bee_control.estimator import Estimate
from bee_control.reference import ReferenceSample, Setpoint
from nominal_model import ModelTruth, NominalModel, hover_attitude, run_closed_loop

TRUTH = AdaptiveEstimates(0.8, 0.0, 0.0, (0.3e-6, -0.2e-6, 0.05e-6))


def _state(quat=(0.0, 0.0, 0.0, 1.0), omega=(0.0, 0.0, 0.0), position=(0.0, 0.0, 0.0)):
    return Estimate(0.0, position, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), quat_to_rotation(quat),
                    quat, omega, 0.0, True)


def test_hover_holds_and_offsets_adapt_from_wrong_start():
    ctrl = CascadedController(CascadedParams(), AdaptiveEstimates())
    model = NominalModel(ModelTruth(unknowns=TRUTH))
    ts, pos, outs, _ = run_closed_loop(model, ctrl, Setpoint((0.0, 0.0, 0.0)), 6.0,
                                       record_every=100)
    est = ctrl.estimates
    assert est.t_o_mps2 == pytest.approx(0.8, abs=1e-3)
    for e, t in zip(est.tau_o_n_m, TRUTH.tau_o_n_m):
        assert e == pytest.approx(t, abs=0.02e-6)
    assert np.linalg.norm(pos[-1]) < 2e-3
    assert max(abs(s) for s in outs[-1].s_tau) < 0.05


def test_no_jerk_or_snap_feedforward():
    # the baseline tracks position (and velocity/acceleration): the reference jerk and snap
    # never reach its torque, whereas the single loop turns them into a rate setpoint
    state = _state()
    a = ReferenceSample(0.0, (0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.5, 0.0, 0.0))
    b = ReferenceSample(0.0, (0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.5, 0.0, 0.0),
                        (3.0, 1.0, 0.0), (20.0, -5.0, 0.0))
    ca, cb = CascadedController(initial=TRUTH), CascadedController(initial=TRUTH)
    assert ca.update(0.0, state, a).torque_n_m == cb.update(0.0, state, b).torque_n_m
    sa = AdaptiveTrackingController(TrackingParams(), TRUTH).update(0.0, state, a)
    sb = AdaptiveTrackingController(TrackingParams(), TRUTH).update(0.0, state, b)
    assert sa.torque_n_m != sb.torque_n_m


def test_attitude_loop_damps_rates_towards_zero():
    p = CascadedParams()
    ctrl = CascadedController(p, AdaptiveEstimates())
    w = (1.0, -0.5, 2.0)
    out = ctrl.update(0.0, _state(omega=w), Setpoint((0.0, 0.0, 0.0)).sample(0.0))
    j = p.inertia_kgm2
    assert out.torque_n_m[0] == pytest.approx(-p.attitude_kd_per_s * j[0] * w[0])
    assert out.torque_n_m[1] == pytest.approx(-p.attitude_kd_per_s * j[1] * w[1])
    assert out.torque_n_m[2] == pytest.approx(-p.yaw_kd_per_s * j[2] * w[2])


def test_lateral_error_tilts_the_attitude_setpoint_towards_the_target():
    ctrl = CascadedController(CascadedParams(), AdaptiveEstimates())
    # robot 1 cm behind the target in X: k must tilt towards +I, i.e. a positive pitch (about
    # +j) torque for an upright robot
    out = ctrl.update(0.0, _state(position=(-0.01, 0.0, 0.0)), Setpoint((0, 0, 0)).sample(0.0))
    assert out.torque_n_m[1] > 0.0 and abs(out.torque_n_m[0]) < 1e-15
    # the same error seen by a robot yawed by 90 deg (i = J, j = -I): now a roll torque,
    # positive about i (i x k = -j = +I)
    q = quat_exp(0.0, 0.0, math.pi / 2)
    ctrl.reset(AdaptiveEstimates())
    out = ctrl.update(0.0, _state(quat=q, position=(-0.01, 0.0, 0.0)),
                      Setpoint((0, 0, 0)).sample(0.0))
    assert out.torque_n_m[0] > 0.0 and abs(out.torque_n_m[1]) < 1e-15


def test_eps_compensation_keeps_hover_upright_thrust_vertical():
    truth = AdaptiveEstimates(0.0, 0.08, -0.05, (0.0, 0.0, 0.0))
    ctrl = CascadedController(CascadedParams(), truth)  # eps known (fixed estimates)
    q, g0 = hover_attitude(truth)
    model = NominalModel(ModelTruth(unknowns=truth), quat_xyzw=q, gamma_mps2=g0)
    run_closed_loop(model, ctrl, Setpoint((0.0, 0.0, 0.0)), 2.0, record_every=1000)
    assert np.linalg.norm(model.position_m) < 1e-3


def test_non_finite_input_aborts_with_zero_output():
    ctrl = CascadedController()
    bad = Estimate(0.0, (0.0, math.nan, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                   quat_to_rotation((0, 0, 0, 1)), (0, 0, 0, 1), (0.0, 0.0, 0.0), 0.0, True)
    out = ctrl.update(0.0, bad, Setpoint((0, 0, 0)).sample(0.0))
    assert out.abort_reason == "non-finite input: estimate.position_m"
    assert out.thrust_n == 0.0 and out.torque_n_m == (0.0, 0.0, 0.0)


def test_limits():
    p = CascadedParams()
    ctrl = CascadedController(p)
    out = ctrl.update(0.0, _state(position=(0.5, 0.5, -0.5)), Setpoint((0, 0, 0)).sample(0.0))
    assert all(abs(t) <= m for t, m in zip(out.torque_n_m, p.torque_max_n_m))
    assert 0.0 <= out.thrust_norm_mps2 <= p.thrust_max_mps2
