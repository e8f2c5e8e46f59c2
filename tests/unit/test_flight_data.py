"""bee_ilc.flight_data.measured_2d: the eq. 43 state and its derivative from a mocap record."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bee_ilc.flight_data import Event, FlightRecord, measured_2d

T_START_S = 2.0      # perch start (sim time); reference time 0 there
T_CONTACT_S = 2.4    # contact with the wall: free flight ends
GRID_S = 0.002
WINDOW_S = 0.03


def _x(t):       # a smooth manoeuvre in X (m), from the perch start
    tau = np.clip(t - T_START_S, 0.0, None)
    return 0.05 * tau ** 3 / (0.1 + tau)


def _xddot(t, h=1e-5):
    return (_x(t + h) - 2 * _x(t) + _x(t - h)) / h ** 2


def _record(noise_m: float, seed: int = 3) -> FlightRecord:
    rng = np.random.default_rng(seed)
    tm = np.arange(1.5, 2.8, GRID_S)                      # mocap goes on after the contact (bounce)
    x = _x(tm) + np.where(tm > T_CONTACT_S, -2.0 * (tm - T_CONTACT_S) ** 2 * 50.0, 0.0)
    pos = np.stack([x, np.zeros_like(tm), 0.1 + np.zeros_like(tm)], axis=1)
    pos += rng.normal(0.0, noise_m, pos.shape)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (tm.size, 1))
    ts = np.arange(1.0, 2.8, 0.002)
    perch = ts >= T_START_S
    n = ts.size
    contact = Event("contact", T_CONTACT_S, "", (0.1, 0.0, 0.1), 0.0, 0.1, 0.1, "plant_simulator")
    return FlightRecord(
        path="rec", flight_id="f", events=(contact,), mocap_t_s=tm, mocap_pos=pos, mocap_quat=quat,
        state_t_s=ts, state_mode=np.where(perch, 4, 3), state_traj_time_s=np.where(perch, ts - T_START_S, np.nan),
        state_s_tau=np.zeros((n, 3)), state_ref_pos=np.tile([0.0, 0.0, 0.1], (n, 1)),
        state_est={}, truth_t_s=np.empty(0), truth_pos=np.empty((0, 3)), truth_quat=np.empty((0, 4)))


def _measure(rec):
    return measured_2d(rec, lambda t_ref: (0.0, 0.0), GRID_S, window_s=WINDOW_S)


def test_state_and_derivatives_of_a_clean_record():
    m = _measure(_record(noise_m=0.0))
    t = T_START_S + m.t_ref_s
    assert m.t_ref_s[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(m.x[:, 0], _x(t), atol=2e-6)                 # X, reference-relative
    np.testing.assert_allclose(m.x[:, 2], 0.0, atol=1e-12)                  # Z at the reference height
    np.testing.assert_allclose(m.xdot[:, 1], _xddot(t), atol=0.05)          # X_ddot [m/s^2]
    np.testing.assert_allclose(m.x[:, 6], 9.81, atol=0.1)                   # Gamma = |r_ddot - g|


def test_data_end_half_a_window_before_the_contact():
    """Free flight ends at the contact (sec. 4.3 truncation), and the filter's last half window is not
    used: its end-point second derivative is much noisier than inside."""
    m = _measure(_record(noise_m=1.5e-4))
    half = (int(round(WINDOW_S / GRID_S)) | 1) // 2
    assert T_START_S + m.t_ref_s[-1] <= T_CONTACT_S - half * GRID_S + 1e-9
    assert T_START_S + m.t_ref_s[-1] >= T_CONTACT_S - (half + 1) * GRID_S - 1e-9


def test_last_samples_are_as_accurate_as_the_inside():
    """With the mocap noise of config/mocap.yaml the filter's end point has ~6x the X_ddot error of the
    inside (RMS over 30 noise draws: 7.2 vs 1.15 m/s^2); the samples kept must not."""
    last, inner = [], []
    for seed in range(30):
        m = _measure(_record(noise_m=1.5e-4, seed=seed))
        err = m.xdot[:, 1] - _xddot(T_START_S + m.t_ref_s)
        last.append(err[-1])
        inner.append(err[40:-40])
    rms_last = float(np.sqrt(np.mean(np.square(last))))
    rms_inner = float(np.sqrt(np.mean(np.square(np.concatenate(inner)))))
    assert rms_last < 1.5 * rms_inner, (rms_last, rms_inner)


def test_start_s_tau_is_the_hover_before_the_reference_switch():
    """Sec. 4.4 discard rule: |S_tau_hat| of the settled hover the gate judged, not the first sample after
    the switch to t0', where the reference's jump in velocity and position enters S_tau_hat."""
    from bee_ilc.flight_data import start_conditions
    rec = _record(noise_m=0.0)
    s_tau = np.zeros((rec.state_t_s.size, 3))
    s_tau[rec.state_t_s < T_START_S] = (1.0, 0.5, 0.0)      # settled hover: weighted norm 1.118
    s_tau[rec.state_t_s >= T_START_S] = (3.5, 0.0, 0.0)     # the reference jump at and after the switch
    rec = dataclasses.replace(rec, state_s_tau=s_tau)
    start = start_conditions(rec, setpoint_x_m=0.0)
    assert start.s_tau_norm == pytest.approx(np.hypot(1.0, 0.5), rel=1e-12)


def _ended(rec, *extra):
    from bee_ilc.flight_data import FeedforwardSeen
    ended = Event("ended", 2.7, "crashed", (0.1, 0.0, 0.0), 0.0, 0.0, 0.1, "plant_simulator")
    return dataclasses.replace(rec, events=tuple(sorted(rec.events + extra + (ended,), key=lambda e: e.t_s)),
                               feedforwards=(FeedforwardSeen("ab" * 32, 3, 326, 0.002),))


def test_what_happens_after_the_free_flight_does_not_make_a_record_unlearnable():
    """Failed attempts feed the ILC (the campaign's every non-perch): a crash on the floor or an abort after the
    contact ends nothing the ILC uses (its data end at the contact), so only defects before it refuse."""
    from bee_ilc.flight_data import unlearnable
    ev = lambda kind, t, src="controller": Event(kind, t, "tilt limit", (0, 0, 0), 0.0, 0.0, 0.1, src)  # noqa: E731
    check = lambda rec: unlearnable(rec, "ab" * 32, 326, 0.65, 0.002)  # noqa: E731
    base = _record(noise_m=0.0)
    assert check(_ended(base)) is None
    assert check(_ended(base, ev("crashed", 2.5, "plant_simulator"), ev("aborted", 2.45))) is None
    assert "aborted by controller at t = 2.300 s (tilt limit)" in check(_ended(base, ev("aborted", 2.3)))
    assert "no ENDED event" in check(dataclasses.replace(_ended(base), events=base.events))


@pytest.mark.parametrize("setup,limit", [
    (dict(tilt_rad=1.2), True), (dict(stale_s=0.15), False), (dict(valid=False), False), (dict(nan=True), False)])
def test_only_the_controllers_tilt_limit_counts_as_the_attempts_outcome(setup, limit):
    """The abort reasons as the flight manager words them (the ILC reads them from the record's events): a
    robot beyond its tilt limit lost control by itself, like a crash; a stale mocap or a bad estimate is the
    chain failing, and a flight flown on it is not learnt from."""
    from bee_control.flight_manager import FlightManager, FlightManagerParams
    from bee_ilc.flight_data import is_flight_limit_abort, unlearnable
    from test_flight_manager import DT, FakeController, FakeEstimator
    est = FakeEstimator()
    fm = FlightManager(FlightManagerParams(), FakeController(), est)
    fm.set_mode("hover", 0.0, setpoint_m=(0.0, 0.0, 0.0))
    fm.step(0.0)
    est.set(**setup)
    reason = next(r for k, r in fm.step(DT).events if k == "aborted")
    ev = Event("aborted", 2.3, reason, (0, 0, 0), 0.0, 0.0, 0.1, "controller")
    assert is_flight_limit_abort(ev) is limit
    why = unlearnable(_ended(_record(noise_m=0.0), ev), "ab" * 32, 326, 0.65, 0.002)
    assert (why is None) if limit else ("aborted by controller" in why and reason in why), why


def test_a_real_robots_record_truncates_at_the_campaigns_mocap_contact_not_at_the_trajectory_end():
    """The live campaign's CONTACT event (source 'campaign', from mocap) ends the learning window when the
    simulator's events are dropped (a rehearsal's ILC server: server.ignored_event_sources)."""
    from bee_ilc.flight_data import usable_end_s, without_event_sources
    rec = _record(noise_m=0.0)
    done = Event("trajectory_done", 2.7, "", (0.0,) * 3, 0.0, 0.0, 0.0, "controller")
    mocap = Event("contact", T_CONTACT_S + 0.002, "mocap: wall reached", (0.1, 0.0, 0.1), 0.0, 0.3, 0.0, "campaign")
    rec = dataclasses.replace(rec, events=rec.events + (done, mocap))
    assert usable_end_s(rec) == T_CONTACT_S                                   # the simulator's contact first
    live = without_event_sources(rec, ["plant_simulator", ""])
    assert {e.source for e in live.events} == {"controller", "campaign"}
    assert usable_end_s(live) == T_CONTACT_S + 0.002                          # the mocap's contact
    robot = dataclasses.replace(live, events=(done,))                         # nothing marks the contact
    assert usable_end_s(robot) == 2.7                                         # the old fallback: trajectory end
    m_live, m_sim = _measure(live), _measure(rec)
    assert m_live.t_ref_s[-1] == pytest.approx(m_sim.t_ref_s[-1] + 0.002, abs=1e-9)
    assert without_event_sources(rec, []) is rec


def test_start_s_tau_is_weighted_as_the_controllers_hover_gate():
    """One source for the S_tau_hat weights: the discard rule uses the controller's modes.s_tau_weights
    (config/controller.yaml, plus a session's --set controller.modes.s_tau_weights override)."""
    import yaml
    from bee_common import config
    from bee_ilc.flight_data import controller_s_tau_weights, start_conditions
    doc = yaml.safe_load((config.config_dir() / "controller.yaml").read_text())
    w_yaml = tuple(doc["controller"]["ros__parameters"]["modes"]["s_tau_weights"])
    assert controller_s_tau_weights() == w_yaml
    assert controller_s_tau_weights({"modes.s_tau_weights": [1.0, 1.0, 0.5]}) == (1.0, 1.0, 0.5)
    with pytest.raises(ValueError, match="controller.modes.s_tau_weights"):
        controller_s_tau_weights({"modes.s_tau_weights": [1.0, -1.0, 0.5]})
    rec = _record(noise_m=0.0)
    s_tau = np.zeros((rec.state_t_s.size, 3))
    s_tau[:] = (0.0, 0.0, 2.0)                                 # yaw only: the weight decides the norm
    rec = dataclasses.replace(rec, state_s_tau=s_tau)
    assert start_conditions(rec, 0.0).s_tau_norm == pytest.approx(2.0 * np.sqrt(w_yaml[2]), rel=1e-12)
    assert start_conditions(rec, 0.0, (1.0, 1.0, 0.5)).s_tau_norm == pytest.approx(2.0 * np.sqrt(0.5), rel=1e-12)


def test_a_record_is_learnt_from_only_with_the_estimate_it_was_flown_with():
    """The controller's ff_iteration over the perching segment is the estimate flown; an update from a record of
    another (a stale campaign, a record submitted twice) would step from the wrong base."""
    from bee_ilc.flight_data import not_flown_with
    rec = _record(noise_m=0.0)
    perch = rec.state_mode == 4
    flown_2 = dataclasses.replace(rec, state_ff_iteration=np.where(perch, 2, 0))   # hover before: no estimate
    assert not_flown_with(flown_2, 2) is None
    assert "flown with the estimate of iteration 2, this server holds iteration 3" in not_flown_with(flown_2, 3)
    assert "iteration 2, this server holds iteration 0" in not_flown_with(flown_2, 0)
    mixed = dataclasses.replace(rec, state_ff_iteration=np.where(perch & (rec.state_t_s > 2.2), 2, 1))
    assert "iteration 1, 2, this server holds iteration 2" in not_flown_with(mixed, 2)
    no_perch = dataclasses.replace(flown_2, state_mode=np.full(rec.state_mode.shape, 3))
    assert not_flown_with(no_perch, 5) is None          # no perching segment: refused for that, elsewhere


# ---- isolated mocap outliers (flight_data.mocap_outliers, applied by measured_2d) ----------------------
MOCAP_NOISE_M = 1.5e-4     # config/mocap.yaml position_noise_m


def _fast_perch(t):
    """A perching-like flight more violent than the perch: X accelerates at up to 83 m/s^2 (the reference
    config/perch_reference.npz peaks at 3.6 in X, 9.8 in Z), Y and Z swing at 30 Hz with 25-30 m/s^2, and
    X's acceleration steps by 20 m/s^2 at t = 0.5 s (a jerk impulse: the hardest motion for a local cubic)."""
    x = 0.1 * np.sin(2 * np.pi * 4 * t) + 10.0 * np.clip(t - 0.5, 0.0, None) ** 2
    y = 7e-4 * np.sin(2 * np.pi * 30 * t)
    z = 0.02 * np.cos(2 * np.pi * 3 * t) + 7e-4 * np.cos(2 * np.pi * 30 * t + 1.0)
    return np.stack([x, y, z], axis=1)


def _mocap(seed, n_s=1.2, dropout=0.01):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, n_s, GRID_S)
    t = t[rng.random(t.size) > dropout]                     # dropped frames: uneven spacing
    return t, _fast_perch(t) + rng.normal(0.0, MOCAP_NOISE_M, (t.size, 3)), rng


def _jumps(rng, k):
    """k outlier jumps of 4-10 mm (config/mocap.yaml outlier_size_m 10 mm; the real-time record: 4-10 mm)
    in random directions."""
    d = rng.normal(size=(k, 3))
    return d * (rng.uniform(4e-3, 1e-2, k) / np.linalg.norm(d, axis=1))[:, None]


def test_a_clean_record_loses_no_frame():
    """Noise alone must practically never trip the test (6.7 sigma in 3D: 1e-9 per frame, so over these
    200 x ~590 frames the chance of one false rejection is 1e-4), also with fast real motion."""
    from bee_ilc.flight_data import mocap_outliers
    rejected = sum(int(mocap_outliers(*_mocap(seed)[:2]).sum()) for seed in range(200))
    assert rejected == 0


def test_noise_free_fast_motion_is_not_an_outlier():
    """Without noise the residuals are the local cubic's model error alone: spread over the record (the 30 Hz
    swings: up to 0.23 mm) it sets the scale itself; local (the acceleration step: 0.05 mm at 20 m/s^2) it
    stays below 6.7 x the scale's floor (0.34 mm). Neither is mistaken for an outlier, nor is the slow
    manoeuvre of the other tests (there the floor is the scale)."""
    from bee_ilc.flight_data import mocap_outliers
    t = np.arange(0.0, 1.2, GRID_S)
    for scale in (1.0, 3.0):                        # and a flight 3x as violent (up to 250 m/s^2)
        assert not mocap_outliers(t, scale * _fast_perch(t)).any()
        step = np.stack([scale * 10.0 * np.clip(t - 0.5, 0.0, None) ** 2, 0 * t, 0 * t], axis=1)
        assert not mocap_outliers(t, step).any()
    rec = _record(noise_m=0.0)
    free = rec.mocap_t_s <= T_CONTACT_S             # what measured_2d judges: the free flight
    assert not mocap_outliers(rec.mocap_t_s[free], rec.mocap_pos[free]).any()
    # the bounce after the contact is a kink (a 200 m/s^2 impact): the frames at it may go, no others
    bad = np.flatnonzero(mocap_outliers(rec.mocap_t_s, rec.mocap_pos))
    assert bad.size <= 4 and np.all(np.abs(rec.mocap_t_s[bad] - T_CONTACT_S) <= 4 * GRID_S), rec.mocap_t_s[bad]


@pytest.mark.parametrize("where", ["single", "adjacent", "ends"])
def test_isolated_outliers_are_found_exactly(where):
    """4-10 mm jumps against 0.15 mm noise are >= 20 sigma inside the record and still > 10 sigma at its
    first and last frames (where the neighbours' cubic extrapolates): each is found, nothing else is."""
    from bee_ilc.flight_data import mocap_outliers
    for seed in range(40):
        t, p, rng = _mocap(1000 + seed)
        n = t.size
        if where == "single":
            idx = np.sort(rng.choice(np.arange(10, n - 10), 3, replace=False))
        elif where == "adjacent":
            k = int(rng.integers(10, n - 12))
            idx = np.array([k, k + 1])                  # two adjacent frames (each pulls the other's fit)
        else:
            idx = np.array([0, 1, n - 2, n - 1][int(seed % 4)]).reshape(1)
        p[idx] += _jumps(rng, idx.size)
        np.testing.assert_array_equal(np.flatnonzero(mocap_outliers(t, p)), idx, err_msg=f"seed {seed}")


def test_measured_2d_drops_outliers_of_the_perching_segment(monkeypatch):
    """Three single-frame outliers inside the segment: without rejection they put ~100 m/s^2 spikes into
    X_ddot (the ILC learnt from them); with it the measurement is that of the record without them (the
    missing frames are interpolated like dropouts) and the count is reported."""
    from bee_ilc import flight_data
    clean = _record(noise_m=MOCAP_NOISE_M, seed=5)
    pos = clean.mocap_pos.copy()
    k = np.searchsorted(clean.mocap_t_s, [2.1, 2.2, 2.3])
    pos[k] += _jumps(np.random.default_rng(5), 3)
    dirty = dataclasses.replace(clean, mocap_pos=pos)

    def err(m):
        return float(np.sqrt(np.mean(np.square(m.xdot[:, 1] - _xddot(T_START_S + m.t_ref_s)))))
    m_clean, m_dirty = _measure(clean), _measure(dirty)
    assert (m_clean.mocap_outliers, m_dirty.mocap_outliers) == (0, 3)
    assert err(m_dirty) < 1.1 * err(m_clean), (err(m_dirty), err(m_clean))
    monkeypatch.setattr(flight_data, "mocap_outliers", lambda t, p, *a: np.zeros(len(t), bool))   # switched off
    m_raw = _measure(dirty)
    assert err(m_raw) > 3.0 * err(m_clean), (err(m_raw), err(m_clean))
