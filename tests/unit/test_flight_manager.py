"""Flight manager: modes, hover gate (sec. 4.4 / 5.6), eq. 63 start, abort reasons, trim."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bee_control.adaptive_tracking import (AdaptiveEstimates, AdaptiveTrackingController,
                                           ControlOutput, TrackingParams)
from bee_common.rotations import quat_exp, quat_to_rotation
from bee_control.estimator import Estimate, StateEstimator
from bee_control.flight_manager import FlightManager, FlightManagerParams
from bee_control.reference import (FeedforwardTable, PolynomialTrajectory, SampledTrajectory,
                                   perch_start_time)
from bee_common.schema import override
from nominal_model import ModelTruth, NominalModel

DT = 1e-4
EST = AdaptiveEstimates(0.5, 0.01, -0.02, (1e-7, -2e-7, 0.0))


class FakeEstimator:
    """Returns a settable state; ``stale`` adds to stale_s."""

    def __init__(self, position=(0.0, 0.0, 0.0), tilt_rad=0.0, valid=True) -> None:
        self.set(position, tilt_rad, valid)
        self.samples = 0

    def set(self, position=(0.0, 0.0, 0.0), tilt_rad=0.0, valid=True, stale_s=0.0,
            nan=False) -> None:
        q = quat_exp(0.0, tilt_rad, 0.0)
        pos = (math.nan, 0.0, 0.0) if nan else tuple(position)
        self.template = Estimate(0.0, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                 quat_to_rotation(q), q, (0.0, 0.0, 0.0), stale_s, valid)

    def estimate(self, t_s: float) -> Estimate:
        return dataclasses.replace(self.template, t_s=t_s)

    def update_mocap(self, t, p, q) -> bool:
        self.samples += 1
        return True


class FakeController:
    """Records calls; returns a fixed S_tau and a settable abort reason."""

    def __init__(self, initial=None) -> None:
        self.initial = initial
        self.s_tau = (0.0, 0.0, 0.0)
        self.abort = ""
        self.calls = []
        self.resets = 0

    @property
    def estimates(self):
        return self.initial or AdaptiveEstimates()

    def reset(self, initial=None):
        self.initial = initial
        self.resets += 1

    def update(self, t_s, est, ref, ff=None):
        self.calls.append((t_s, ref, ff))
        return ControlOutput(1e-3, (1e-7, 0.0, 0.0), 9.81, 0.0, self.s_tau, 0.0,
                             self.estimates, self.abort, 0)


def _small_perch_ref(duration_s=0.2):
    traj = PolynomialTrajectory(((0, 0, 0), (0.01, 0, 0), (0.03, 0, 0)), duration_s=duration_s)
    t = np.arange(0.0, duration_s + 5e-4, 1e-3)
    cols = [np.array([getattr(traj.sample(x), k) for x in t]) for k in
            ("position_m", "velocity_mps", "accel_mps2", "jerk_mps3", "snap_mps4")]
    return SampledTrajectory(t, *cols, origin_m=(-0.010, 0.0, 0.0))


def _run(fm, t0, t1):
    steps = []
    t = t0
    while t < t1 - 1e-12:
        steps.append(fm.step(t))
        t += DT
    return steps


def _events(steps):
    return [e for s in steps for e in s.events]


def test_modes_arming_and_idle_output():
    est = FakeEstimator()
    ctrl = FakeController()
    fm = FlightManager(FlightManagerParams(), ctrl, est, EST)
    s = fm.step(0.0)
    assert s.mode == "idle" and s.output.thrust_n == 0.0 and s.reference is None
    fm.set_mode("hover", 0.0, setpoint_m=(0.0, 0.0, 0.1))
    assert ctrl.initial == EST and ctrl.resets == 1  # armed with the trim
    s = fm.step(DT)
    assert s.mode == "hover" and s.events == (("armed", "hover"),)
    assert s.output.thrust_n == 1e-3 and s.reference.position_m == (0.0, 0.0, 0.1)
    assert fm.on_mocap(0.0, (0, 0, 0), (0, 0, 0, 1)) and est.samples == 1
    fm.set_mode("idle", 2 * DT)
    s = fm.step(3 * DT)
    assert s.mode == "idle" and s.output.torque_n_m == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("setup,reason", [
    (dict(stale_s=0.15), "mocap stale"), (dict(valid=False), "estimate invalid"),
    (dict(nan=True), "non-finite estimate"), (dict(tilt_rad=1.2), "tilt 69 deg")])
def test_abort_reasons_and_latch(setup, reason):
    est = FakeEstimator()
    fm = FlightManager(FlightManagerParams(), FakeController(), est)
    fm.set_mode("hover", 0.0, setpoint_m=(0.0, 0.0, 0.0))
    assert fm.step(0.0).mode == "hover"
    est.set(**setup)
    s = fm.step(DT)
    assert s.mode == "abort" and s.mode_reason.startswith(reason)
    assert ("aborted", s.mode_reason) in s.events
    assert s.output.thrust_n == 0.0 and s.output.torque_n_m == (0.0, 0.0, 0.0)
    assert s.output.abort_reason == s.mode_reason
    est.set()  # all fine again: still latched
    s = fm.step(2 * DT)
    assert s.mode == "abort" and s.events == () and s.output.thrust_n == 0.0
    with pytest.raises(ValueError, match="abort"):
        fm.set_mode("hover", 3 * DT, setpoint_m=(0.0, 0.0, 0.0))
    fm.set_mode("idle", 3 * DT)
    fm.set_mode("hover", 4 * DT, setpoint_m=(0.0, 0.0, 0.0))
    assert fm.step(5 * DT).mode == "hover"


def test_controller_abort_and_operator_abort():
    ctrl = FakeController()
    fm = FlightManager(FlightManagerParams(), ctrl, FakeEstimator())
    fm.set_mode("hover", 0.0, setpoint_m=(0.0, 0.0, 0.0))
    ctrl.abort = "non-finite input: estimate.position_m"
    s = fm.step(0.0)
    assert s.mode == "abort" and s.mode_reason == "controller: non-finite input: estimate.position_m"
    fm.set_mode("idle", DT)
    ctrl.abort = ""
    fm.set_mode("hover", DT, setpoint_m=(0.0, 0.0, 0.0))
    fm.set_mode("abort", 2 * DT)
    assert fm.step(2 * DT).mode_reason == "operator request"


def _perch_fm(position, s_tau, params=None):
    est = FakeEstimator(position)
    ctrl = FakeController()
    ctrl.s_tau = s_tau
    fm = FlightManager(params or FlightManagerParams(), ctrl, est)
    ref = _small_perch_ref()
    ff = FeedforwardTable(0.0, 1e-3, np.linspace(0, 1, 201), np.linspace(0, 50, 201))
    fm.set_mode("perch", 0.0, setpoint_m=(0.0, 0.0, 0.0), reference=ref, feedforward=ff)
    return fm, ctrl, est, ref


@pytest.mark.parametrize("position,s_tau,starts", [
    ((0.009, 0.0, 0.0), (0.0, 0.0, 5.0), True),    # S norm sqrt(0.2*25) = 2.24 <= 2.5
    ((-0.009, 0.005, 0.0), (0.5, 0.5, 0.0), True),
    ((0.011, 0.0, 0.0), (0.0, 0.0, 0.0), False),   # |X - X_sp| > 1 cm
    ((0.0, 0.0, 0.0), (0.0, 0.0, 6.0), False),     # S norm sqrt(0.2*36) = 2.68 > 2.5
    ((0.0, 0.029, 0.0), (0.0, 0.0, 0.0), True),    # 2.9 cm in Y: inside the 3 cm radius
    ((0.0, 0.0, 0.031), (0.0, 0.0, 0.0), False)])  # 3.1 cm in Z: outside
def test_hover_gate(position, s_tau, starts):
    fm, ctrl, est, ref = _perch_fm(position, s_tau)
    steps = _run(fm, 0.0, 0.5)
    kinds = [k for k, _ in _events(steps)]
    assert (("perch_start" in kinds) == starts), kinds
    if starts:
        i = next(i for i, s in enumerate(steps) if any(k == "perch_start" for k, _ in s.events))
        assert i * DT == pytest.approx(fm.params.hover_dwell_s, abs=2 * DT)
        assert kinds.index("hover_ready") < kinds.index("perch_start")
    else:
        assert all(s.mode == "perch" and s.mode_reason == "waiting for hover gate" for s in steps)
        assert all(c[1].position_m == (0.0, 0.0, 0.0) and c[2] is None for c in ctrl.calls)


def test_gate_threshold_of_a_mode_request_applies_to_that_mode_only():
    # S norm sqrt(0.2*36) = 2.68: above the configured 2.5, below a derived 3.0 (bee_control.hover_gate)
    fm, ctrl, est, ref = _perch_fm((0.0, 0.0, 0.0), (0.0, 0.0, 6.0))
    fm.set_mode("perch", 0.0, setpoint_m=(0.0, 0.0, 0.0), reference=ref, s_tau_gate_radps=3.0)
    events = _events(_run(fm, 0.0, 0.5))
    assert [k for k, _ in events if k in ("hover_ready", "perch_start")] == ["hover_ready", "perch_start"]
    assert "(gate 3.00)" in dict(events)["hover_ready"]
    fm.set_mode("idle", 0.5)
    fm.set_mode("perch", 0.5, setpoint_m=(0.0, 0.0, 0.0), reference=ref)      # no threshold: the configured
    assert "perch_start" not in [k for k, _ in _events(_run(fm, 0.5, 1.0))]
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="s_tau_gate_radps"):
            fm.set_mode("perch", 1.0, setpoint_m=(0.0, 0.0, 0.0), reference=ref, s_tau_gate_radps=bad)


def test_gate_must_hold_for_the_dwell():
    fm, ctrl, est, ref = _perch_fm((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert not _events(_run(fm, 0.0, 0.2))[1:]
    est.set((0.02, 0.0, 0.0))  # leaves the gate before the dwell has passed
    assert not _events(_run(fm, 0.2, 0.25))
    est.set((0.0, 0.0, 0.0))
    steps = _run(fm, 0.25, 0.7)
    i = next(i for i, s in enumerate(steps) if s.events)
    assert 0.25 + i * DT == pytest.approx(0.25 + fm.params.hover_dwell_s, abs=2 * DT)


def test_perch_starts_at_eq63_time_with_feedforward_and_ends_idle():
    fm, ctrl, est, ref = _perch_fm((0.004, 0.0, 0.0), (0.0, 0.0, 0.0))
    steps = _run(fm, 0.0, 0.8)
    ev = _events(steps)
    start = next(r for k, r in ev if k == "perch_start")
    t0p = perch_start_time(ref, 0.004)
    assert f"{t0p:.4f}" in start and t0p > 0.0
    i = next(i for i, s in enumerate(steps) if ("perch_start", start) in s.events)
    nxt = steps[i + 1]
    assert nxt.mode_reason == "perching"
    assert nxt.traj_time_s == pytest.approx(t0p + DT, abs=1e-9)
    assert np.allclose(nxt.reference.position_m, ref.sample(t0p + DT).position_m)
    t_call, r_call, ff_call = ctrl.calls[i + 1]
    assert ff_call.d_tau_bar_radps2 == pytest.approx(50.0 * (t0p + DT) / 0.2, rel=1e-6)
    kinds = [k for k, _ in ev]
    assert kinds == ["armed", "hover_ready", "perch_start", "trajectory_done"]
    done = next(j for j, s in enumerate(steps) if ("trajectory_done", "perch") in s.events)
    assert (done - i) * DT == pytest.approx(ref.duration_s - t0p, abs=2 * DT)
    assert steps[done].mode == "idle" and steps[done].mode_reason == "perch complete"
    assert steps[-1].output.thrust_n == 0.0


def test_perch_tilt_limit_is_larger_while_perching():
    fm, ctrl, est, ref = _perch_fm((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    _run(fm, 0.0, 0.31)
    est.set((0.0, 0.0, 0.0), tilt_rad=1.4)  # 80 deg: fine while perching
    assert fm.step(0.31).mode == "perch"
    est.set((0.0, 0.0, 0.0), tilt_rad=2.1)  # 120 deg: beyond the perch limit
    assert fm.step(0.3101).mode == "abort"


def test_trajectory_mode_ends_in_hover_at_the_end_point():
    ctrl = FakeController()
    fm = FlightManager(FlightManagerParams(), ctrl, FakeEstimator())
    traj = PolynomialTrajectory(((0, 0, 0), (0.01, 0, 0), (0.02, 0, 0)), duration_s=0.1)
    fm.set_mode("trajectory", 1.0, reference=traj)
    steps = _run(fm, 1.0, 1.2)
    assert steps[500].traj_time_s == pytest.approx(0.05) and steps[500].mode == "trajectory"
    done = [s for s in steps if ("trajectory_done", "trajectory") in s.events]
    assert len(done) == 1 and done[0].mode == "hover"
    assert np.allclose(steps[-1].reference.position_m, (0.02, 0.0, 0.0))


def test_trim_carries_over_between_flights_with_a_factory():
    made = []

    def factory(initial):
        c = AdaptiveTrackingController(TrackingParams(), initial)
        made.append(c)
        return c

    est = StateEstimator()
    for k in range(30):
        est.update_mocap(k * 0.002, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    fm = FlightManager(FlightManagerParams(), factory, est, EST)
    fm.set_mode("hover", 0.058, setpoint_m=(0.0, 0.0, 0.0))
    assert made[0].estimates == EST
    made[0].reset(AdaptiveEstimates(0.7, 0.02, -0.01, EST.tau_o_n_m))  # as if adapted in flight
    assert fm.trim_estimates.t_o_mps2 == 0.7
    fm.set_mode("idle", 0.059)
    fm.set_mode("hover", 0.059, setpoint_m=(0.0, 0.0, 0.0))
    assert len(made) == 2 and made[1].estimates.t_o_mps2 == 0.7


def test_set_mode_argument_errors():
    fm = FlightManager(FlightManagerParams(), FakeController(), FakeEstimator())
    with pytest.raises(ValueError, match="mode must be one of"):
        fm.set_mode("land", 0.0)
    with pytest.raises(ValueError, match="setpoint_m"):
        fm.set_mode("hover", 0.0)
    with pytest.raises(ValueError, match="reference"):
        fm.set_mode("trajectory", 0.0)
    with pytest.raises(ValueError, match="SampledTrajectory"):
        fm.set_mode("perch", 0.0, setpoint_m=(0, 0, 0), reference=PolynomialTrajectory())
    bad = FlightManager(FlightManagerParams(), FakeController(), FakeEstimator(valid=False))
    with pytest.raises(ValueError, match="valid state estimate"):
        bad.set_mode("hover", 0.0, setpoint_m=(0, 0, 0))
    with pytest.raises(ValueError, match="perch_end_mode"):
        override(FlightManagerParams(), perch_end_mode="land")


def test_closed_loop_perch_with_estimator_and_nominal_model():
    # mocap at 500 Hz from the controller's own model -> estimator -> manager -> controller
    truth = AdaptiveEstimates(0.3, 0.0, 0.0, (0.0, 0.0, 0.0))
    model = NominalModel(ModelTruth(unknowns=truth), position_m=(0.014, 0.0, 0.0))
    est = StateEstimator()
    for k in range(30):  # sitting still before take-off
        est.update_mocap(-0.06 + k * 0.002, model.position_m, tuple(model.x[6:10]))
    fm = FlightManager(FlightManagerParams(), AdaptiveTrackingController(TrackingParams()), est,
                       truth)
    ref = _small_perch_ref(0.8)  # 3 cm in 0.8 s: within the torque limits
    fm.set_mode("perch", 0.0, setpoint_m=(0.0, 0.0, 0.0), reference=ref)
    events = []
    gate_in = None
    for k in range(int(3.0 / DT)):
        t = k * DT
        if k % 20 == 0:
            fm.on_mocap(t, model.position_m, tuple(model.x[6:10]))
        s = fm.step(t)
        events += [(t, e) for e in s.events]
        if s.mode == "idle":
            break
        if gate_in is None and abs(model.position_m[0]) <= 0.01:
            gate_in = t
        model.step(DT, s.output.thrust_norm_mps2, s.output.torque_n_m)
    kinds = [e[0] for _, e in events]
    assert kinds == ["armed", "hover_ready", "perch_start", "trajectory_done"], events
    t_start = next(t for t, e in events if e[0] == "perch_start")
    # not before the dwell inside the gate (judged on the estimate: within a mocap period of truth)
    assert t_start >= gate_in + 0.3 - 2e-3
    # the robot flew the shifted reference and ends near its end point
    assert abs(model.position_m[0] - ref.position_m[-1, 0]) < 3e-3


# ---------------------------------------------------------------------------- trim store
def test_trim_store_roundtrip_and_atomic_replace(tmp_path):
    from bee_control.trim_store import load_trim, load_trim_or, save_trim
    path = tmp_path / "trim" / "robot7.json"
    assert load_trim_or(path, EST) == EST
    save_trim(path, EST, note="flight 3")
    first = path.read_text()
    assert load_trim(path) == EST
    new = AdaptiveEstimates(0.6, 0.03, -0.01, (2e-7, 1e-7, -1e-8))
    save_trim(path, new)
    assert load_trim(path) == new and path.read_text() != first
    assert sorted(p.name for p in path.parent.iterdir()) == ["robot7.json"]  # no temp left


def test_trim_store_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    from bee_common import atomic_io
    from bee_control import trim_store
    path = tmp_path / "trim.json"
    trim_store.save_trim(path, EST)

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(atomic_io.os, "fsync", boom)   # the temp file's data never reaches the disk
    with pytest.raises(OSError, match="disk full"):
        trim_store.save_trim(path, AdaptiveEstimates(1.0))
    monkeypatch.undo()
    assert trim_store.load_trim(path) == EST
    assert [p.name for p in tmp_path.iterdir()] == ["trim.json"]
    with pytest.raises(ValueError, match="finite"):
        trim_store.save_trim(path, AdaptiveEstimates(math.nan))


@pytest.mark.parametrize("text,match", [
    ('{"format": "beeflight-trim", "version": 2, "t_o_mps2": 0.1', "corrupt JSON"),
    ('[1, 2]', "not a beeflight-trim file"),
    ('{"format": "beeflight-trim", "version": 9}', "unsupported version"),
    ('{"format": "beeflight-trim", "version": 2, "t_o_mps2": 0.1, "eps_i": 0, "eps_j": 0}',
     "missing tau_o_n_m"),
    ('{"format": "beeflight-trim", "version": 2, "t_o_mps2": NaN, "eps_i": 0, "eps_j": 0, '
     '"tau_o_n_m": [0, 0, 0]}', "t_o_mps2 must be a finite number"),
    ('{"format": "beeflight-trim", "version": 2, "t_o_mps2": 0, "eps_i": 0, "eps_j": 0, '
     '"tau_o_n_m": [0, 0]}', "list of 3 numbers"),
    ('{"format": "beeflight-trim", "version": 2, "t_o_mps2": 0, "eps_i": "x", "eps_j": 0, '
     '"tau_o_n_m": [0, 0, 0]}', "eps_i must be a finite number")])
def test_trim_store_rejects_corrupt_files(tmp_path, text, match):
    from bee_control.trim_store import TrimStoreError, load_trim, load_trim_or
    path = tmp_path / "trim.json"
    path.write_text(text)
    with pytest.raises(TrimStoreError, match=match):
        load_trim(path)
    with pytest.raises(TrimStoreError):
        load_trim_or(path, EST)  # a corrupt file is never silently replaced by the default


# ---------------------------------------------------------------------------- config files
def test_config_files_match_the_parameter_dataclasses():
    from pathlib import Path

    import yaml

    from bee_control.cascaded import CascadedParams
    from bee_control.estimator import EstimatorParams
    from bee_control.mapper import MapperParams
    from bee_common.schema import from_mapping
    root = Path(__file__).resolve().parents[2] / "config"
    ctrl = yaml.safe_load((root / "controller.yaml").read_text())["controller"]["ros__parameters"]
    for group, cls in (("estimator", EstimatorParams), ("tracking", TrackingParams),
                       ("cascaded", CascadedParams), ("modes", FlightManagerParams)):
        # every field present, in range, and equal to the code's default
        assert from_mapping(cls, ctrl[group], f"{group}.", require_all=True) == cls(), group
    mapper = yaml.safe_load((root / "mapper.yaml").read_text())["drive_mapper"]["ros__parameters"]
    assert from_mapping(MapperParams, mapper["mapper"], "mapper.", require_all=True) == MapperParams()


def test_open_loop_mode_cancels_the_offset_estimate_without_feedback_then_idles():
    """Sec. 5.2 open-loop trimming: thrust factor * m g and tau_c = tau_o_hat whatever the state
    (no feedback), for open_loop_duration_s; then idle with an open_loop_done event."""
    tp = TrackingParams()
    params = FlightManagerParams(open_loop_duration_s=0.05, open_loop_thrust_factor=1.1)
    est = FakeEstimator()
    fm = FlightManager(params, lambda init: AdaptiveTrackingController(tp, init), est, EST)
    fm.set_mode("open_loop", 0.0)
    first = _run(fm, 0.0, 0.02)
    est.set(position=(0.03, 0.0, 0.0), tilt_rad=0.3)          # far off and tilted: no reaction
    later = _run(fm, 0.02, 0.0499)
    for s in first + later:
        assert s.mode == "open_loop"
        assert s.output.thrust_n == pytest.approx(1.1 * tp.mass_kg * tp.gravity_mps2)
        assert s.output.torque_n_m == EST.tau_o_n_m
    end = _run(fm, 0.05, 0.06)
    assert end[0].mode == "idle" and end[0].output.thrust_n == 0.0
    assert ("open_loop_done", "0.050 s") in _events(end)
    assert fm.trim_estimates == EST                           # nothing was adapted
    fm.set_mode("hover", 0.06, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="only from idle"):
        fm.set_mode("open_loop", 0.07)


def test_a_pending_idle_request_never_drives_and_a_pending_flight_request_spins_up():
    """WindowLoop before the first pose of a flight (no valid estimate yet): a pending hover request
    outputs the open-loop trim command (thrust m (g + T_o_hat), armed); a pending idle request is
    taken at once and outputs nothing (the live campaign's 'idle' left pending when its flight ended
    first spun the next flight's robot off its stand at hover thrust)."""
    from bee_control.window_loop import ModeRequest, WindowLoop
    g, mass = 9.81, 1e-4
    for mode, drives in (("hover", True), ("idle", False)):
        loop = WindowLoop(lambda: FlightManager(None, AdaptiveTrackingController(), StateEstimator()), mass, g)
        loop.request(ModeRequest(mode, (0.0, 0.0, 0.08)))
        r = loop.run(0.0, 40, 1e-4, [])                  # a window without any pose
        assert r.armed == drives, mode
        if drives:
            e = loop.manager.trim_estimates
            assert r.thrust_n == pytest.approx([mass * (g + e.t_o_mps2)] * 40, rel=1e-12)
            assert loop.pending is not None               # still waiting for the estimate
        else:
            assert max(map(abs, (*r.thrust_n, *r.torque_x_n_m, *r.torque_y_n_m, *r.torque_z_n_m))) == 0.0
            assert loop.pending is None and loop.manager.mode == "idle"
