"""bee_ilc.open_loop_trim: the residual torque offset of a short open-loop flight (sec. 5.2)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bee_control.mapper import DriveMapper
from bee_control.window_loop import ModeRequest
from bee_ilc.open_loop_trim import MODE_OPEN_LOOP, OpenLoopTrimError, OpenLoopTrimParams, residual_torque
from bee_sim.closed_loop import run_flight, spin_up_hover
from bee_sim.plant import Plant

from configured_stack import configured_stack

FLOWN = (1e-7, -2e-7, 3e-8)


def _synthetic(alpha, omega0=(1.0, -0.5), t_end=0.15, noise_rad=0.0, seed=0):
    t = np.arange(0.0, 0.3, 0.002)
    ax, ay = alpha
    phi = np.stack([omega0[0] * t + 0.5 * ax * t ** 2, omega0[1] * t + 0.5 * ay * t ** 2, 0.0 * t], axis=1)
    phi += np.random.default_rng(seed).normal(0.0, noise_rad, phi.shape)
    r0 = Rotation.from_euler("z", 0.7)                       # any heading: the fit is in the body frame
    quat = (r0 * Rotation.from_rotvec(phi)).as_quat()
    st = np.arange(0.0, 0.3, 0.002)
    mode = np.where(st <= t_end, MODE_OPEN_LOOP, 0)
    return t, quat, st, mode, np.tile(FLOWN, (st.size, 1))


def test_residual_is_minus_inertia_times_angular_acceleration():
    r = residual_torque(*_synthetic((-100.0, 60.0), noise_rad=1e-4))
    assert r.alpha_radps2 == pytest.approx((-100.0, 60.0), rel=0.05)
    assert r.residual_n_m == pytest.approx((2.0e-7, -1.2e-7), rel=0.05)      # tau_o - tau_o_hat = -J w_dot
    assert r.tau_o_hat_new_n_m[:2] == pytest.approx((FLOWN[0] + 2.0e-7, FLOWN[1] - 1.2e-7), rel=0.05)
    assert r.tau_o_hat_new_n_m[2] == FLOWN[2] and r.tau_o_hat_flown_n_m == FLOWN
    # the fit stops at max_tilt_rad (0.2 rad: |phi| = 0.5 * 117 t^2 -> t ~ 0.055 s, 28 samples)
    assert 20 <= r.samples <= 35 and r.window_s[1] < 0.07


def test_yaw_residual_only_with_the_yaw_inertia():
    t, _, st, mode, tau = _synthetic((-100.0, 60.0))
    phi = np.stack([0.5 * -100.0 * t ** 2, 0.5 * 60.0 * t ** 2, 0.5 * 150.0 * t ** 2], axis=1)
    quat = (Rotation.from_euler("z", 0.7) * Rotation.from_rotvec(phi)).as_quat()
    r = residual_torque(t, quat, st, mode, tau, OpenLoopTrimParams(inertia_yaw_kgm2=6e-10))
    assert r.yaw_alpha_radps2 == pytest.approx(150.0, rel=0.05)
    assert r.yaw_residual_n_m == pytest.approx(-6e-10 * 150.0, rel=0.05)
    assert r.tau_o_hat_new_n_m[2] == pytest.approx(FLOWN[2] - 6e-10 * 150.0, rel=0.05)
    off = residual_torque(t, quat, st, mode, tau)                  # default: yaw not trimmed
    assert off.tau_o_hat_new_n_m[2] == FLOWN[2] and math.isnan(off.yaw_residual_n_m)


def test_unusable_flights_are_refused_by_name():
    t, q, st, mode, tau = _synthetic((-100.0, 60.0))
    with pytest.raises(OpenLoopTrimError, match="no open-loop segment"):
        residual_torque(t, q, st, np.zeros_like(mode), tau)
    with pytest.raises(OpenLoopTrimError, match="rotated 11 deg within"):
        residual_torque(*_synthetic((-5000.0, 0.0)))
    with pytest.raises(OpenLoopTrimError, match="mocap samples"):
        residual_torque(t[:3], q[:3], st, mode, tau)


def _open_loop_flight(robot, trim, params, plant_seed, mocap_seed, repair_seed=None):
    """One open-loop flight of 0.2 s through the true plant: (result, the plant's true offsets)."""
    cs = configured_stack()
    setpoint = (0.0, 0.0, 0.08)
    plant = Plant(robot, cs.wall, cs.floor, 1e-4, np.random.default_rng(plant_seed))
    if repair_seed is not None:
        plant.apply_repair(np.random.default_rng(repair_seed))
    true = plant.true_offsets(cs.track.mass_kg).torque_offset_n_m
    plant.reset(setpoint)
    spin_up_hover(plant, 0.0, 1e-4)
    emu = cs.mocap_emulator(mocap_seed)
    loop = cs.window_loop(trim)
    loop.request(ModeRequest("open_loop", setpoint))
    tr = run_flight(plant, emu, loop, DriveMapper(cs.mapper), duration_s=0.2, window_steps=20, wall_x_m=cs.wall.x_m)
    mt = np.array([m.capture_time_s for m in tr.mocap])
    mq = np.array([m.quat_xyzw for m in tr.mocap])
    st = np.asarray(tr.t_s) + 19e-4
    mode = np.array([MODE_OPEN_LOOP if m == "open_loop" else 0 for m in tr.mode])
    return residual_torque(mt, mq, st, mode, np.asarray(tr.tau_o_n_m), params), true


def test_three_open_loop_flights_find_a_repaired_robots_offsets():
    """Through the true plant (actuators, drag, mocap noise), from the configured initial trim: a
    repair that moved the offsets by ~1 uNm (closed-loop trimming alone tips over, sec. 6.1) is found
    to within 0.2 uNm (what closed-loop trimming needs, sec. 6.1: 0.2-0.3 uNm) after three flights,
    each starting from the previous estimate (over 5 repairs x 2 noise seeds: 0.014-0.17 uNm)."""
    cs = configured_stack()
    robot, track, trim = cs.robot, cs.track, cs.trim
    params = OpenLoopTrimParams(inertia_kgm2=tuple(track.inertia_kgm2[:2]))
    errors = []
    for flight in range(3):
        r, true = _open_loop_flight(robot, trim, params, 10 + flight, 20 + flight, repair_seed=3)
        errors.append(np.abs(np.subtract(r.tau_o_hat_flown_n_m[:2], true[:2])).max())
        trim = dataclasses.replace(trim, tau_o_n_m=r.tau_o_hat_new_n_m)
    errors.append(np.abs(np.subtract(trim.tau_o_n_m[:2], true[:2])).max())
    assert errors[0] > 0.7e-6, errors                  # the repair moved the offsets far
    assert errors[-1] < 0.2e-6, errors


def test_yaw_trimming_lets_the_next_flights_fit_roll_and_pitch_over_a_longer_window():
    """A build whose yaw offset (+0.22 uNm, from its half-stroke drag asymmetry) is 0.33 uNm from the
    configured initial estimate spins 0.2 rad in ~28 ms (J_k = 6e-10 kg m^2): every fit ends after ~14
    samples. With yaw trimmed, the first flight's yaw residual (large, so well measured) corrects it, and
    flights 2 and 3 fit 23-51 samples (without: 14-16). Measured over these noise seeds 1-3: errors after three
    flights yaw 0.007-0.039 uNm (untrimmed: 0.333), roll/pitch <= 0.058 uNm (without yaw trimming 0.089-0.182);
    bounds 0.1 uNm for yaw and roll/pitch (closed-loop trimming needs 0.2-0.3, sec. 6.1)."""
    cs = configured_stack()
    track, trim0 = cs.track, cs.trim
    robot = dataclasses.replace(cs.robot, drag_asymmetry_error=(-0.03, 0.015))
    params = OpenLoopTrimParams(inertia_kgm2=tuple(track.inertia_kgm2[:2]), inertia_yaw_kgm2=track.inertia_kgm2[2])
    for seed in (1, 2, 3):
        trim, samples = trim0, []
        for flight in range(3):
            r, true = _open_loop_flight(robot, trim, params, 100 * seed + flight, 100 * seed + 50 + flight)
            samples.append(r.samples)
            assert r.yaw_residual_n_m == pytest.approx(-track.inertia_kgm2[2] * r.yaw_alpha_radps2)
            trim = dataclasses.replace(trim, tau_o_n_m=r.tau_o_hat_new_n_m)
        assert abs(true[2] - trim0.tau_o_n_m[2]) > 0.3e-6                 # the build's yaw is far from the start
        assert samples[0] < 16 and min(samples[1:]) >= 20, samples
        assert abs(trim.tau_o_n_m[2] - true[2]) < 0.1e-6, (seed, trim.tau_o_n_m, true)
        assert np.abs(np.subtract(trim.tau_o_n_m[:2], true[:2])).max() < 0.1e-6, (seed, trim.tau_o_n_m, true)


def test_thrust_offset_from_the_vertical_acceleration_of_a_level_flight():
    t, quat, st, mode, tau = _synthetic((0.0, 0.0), omega0=(0.0, 0.0))
    g, t_c, t_o = 9.81, 1.05 * 9.81, 0.8
    z = 0.08 + 0.5 * (t_c - t_o - g) * t ** 2                  # eq. 3 along K, Gamma = T_c - T_o, level
    pos = np.stack([0.0 * t, 0.0 * t, z + np.random.default_rng(1).normal(0.0, 1.5e-4, t.size)], axis=1)
    r = residual_torque(t, quat, st, mode, tau, OpenLoopTrimParams(), pos, t_c, g)
    # 50 samples over 0.1 s with 0.15 mm noise: the fitted Z_ddot has ~0.1 m/s^2 std
    assert r.thrust_offset_mps2 == pytest.approx(t_o, abs=0.4)
    assert math.isnan(residual_torque(t, quat, st, mode, tau).thrust_offset_mps2)
