"""bee_sim.actuation: waveform, stroke-averaged model and its inverse, time-domain actuators."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.special import jv

from bee_common.schema import from_mapping
from bee_sim import actuation as act
from bee_sim.actuation import (Actuation, ActuatorCalibration, drive_for_wrench, drive_voltages,
                               make_wing_wrench, max_thrust_n, stroke_averaged_body_wrench,
                               stroke_averaged_wrench, stroke_kinematics)

DT = 1e-4
MG = 1e-4 * 9.81  # 100 mg robot
NOMINAL = ActuatorCalibration()
# a calibration with every deviation the true robot can have (lag, gains, resonances, offsets...)
SKEWED = dataclasses.replace(
    NOMINAL, lag_s=(2e-4, 1e-4), gain_rad_per_v=(2.9e-3, 2.7e-3), resonance_hz=(118.0, 123.0),
    stroke_offset_rad=(0.05, 0.03), drag_asymmetry=(0.03, -0.01), thrust_misalignment_rad=(0.05, -0.03))
# steady drives inside the rail (the closed form assumes no clipping)
DRIVES = [(115.0, 115.0, 0.0, 0.0), (120.0, 100.0, 20.0, 0.0), (110.0, 110.0, -20.0, 0.5), (110.0, 125.0, 10.0, -0.4)]


def time_average(calib, drive, settle_s=0.2, average_s=1.0):
    """Mean body wrench of the time-domain actuators under the steady waveform (whole cycles)."""
    a = Actuation(calib, DT)
    n0, n1 = int(round(settle_s / DT)), int(round(average_s / DT))  # 1 s = 120 whole cycles
    phase = 2 * math.pi * calib.carrier_hz * DT * np.arange(n0 + n1)
    vl, vr = drive_voltages(calib, phase, *drive)
    a.wrench_block(vl[:n0].tolist(), vr[:n0].tolist())
    return np.array(a.wrench_block(vl[n0:].tolist(), vr[n0:].tolist())).mean(axis=1)


def quadrature_average(calib, drive, m=4096):
    """Dense quadrature of the instantaneous wrench over the exact steady-state stroke."""
    om = 2 * math.pi * calib.carrier_hz
    f = make_wing_wrench(calib)
    p = np.arange(m) * 2 * math.pi / m
    phi, rate = [], []
    for w, amp in ((0, drive[0]), (1, drive[1])):
        k = stroke_kinematics(calib, w, amp, drive[2], drive[3])
        th = p + k.alpha1_rad
        phi.append(k.mean_rad + k.amp1_rad * np.sin(th) + k.amp2_rad * np.sin(2 * th + k.beta_rad))
        rate.append(om * (k.amp1_rad * np.cos(th) + 2 * k.amp2_rad * np.cos(2 * th + k.beta_rad)))
    return np.array([f(phi[0][i], rate[0][i], phi[1][i], rate[1][i]) for i in range(m)]).mean(axis=0)


def test_bessel_series_matches_scipy():
    for n in range(4):
        for x in (1e-3, 0.3, 0.8, 1.05, 2.0, 3.5):
            assert act._bessel_j(n, x) == pytest.approx(jv(n, x), rel=1e-13, abs=1e-16)


def test_closed_form_matches_quadrature_of_exact_stroke():
    # Exact in the fundamental; first order in the second stroke harmonic (|split| <= 0.5 here).
    for calib in (NOMINAL, SKEWED):
        for drive in DRIVES:
            a = np.array(stroke_averaged_body_wrench(calib, *drive))
            q = quadrature_average(calib, drive)
            np.testing.assert_allclose(a[:3], q[:3], rtol=0, atol=2e-3 * MG)
            np.testing.assert_allclose(a[3:], q[3:], rtol=0, atol=5e-9)  # 0.005 uNm (max torque ~1 uNm)


def test_time_domain_average_reproduces_stroke_averaged_wrench():
    # Tolerance: thrust 0.1 % (the 10 kHz zero-order hold alone lowers the fundamental by
    # sinc(w dt / 2): -0.047 % thrust), torques 0.003 uNm (0.3 % of the ~1 uNm authority, sec. 6.1).
    for calib in (NOMINAL, SKEWED):
        for drive in DRIVES:
            assert act.drive_within_rail(calib, *drive)
            t = time_average(calib, drive)
            a = np.array(stroke_averaged_wrench(calib, *drive))
            assert t[2] == pytest.approx(a[0], rel=1e-3)
            np.testing.assert_allclose(t[3:], a[1:], rtol=0, atol=3e-9)


def test_thrust_to_weight_at_the_rail_and_saturation():
    t_w = time_average(NOMINAL, (150.0, 150.0, 0.0, 0.0))[2] / MG
    assert 1.5 <= t_w <= 1.9
    assert max_thrust_n(NOMINAL) / MG == pytest.approx(t_w, rel=1e-3)
    # Over-driving is clipped by the 0-300 V rail: at most a square wave's fundamental (4/pi).
    over = time_average(NOMINAL, (600.0, 600.0, 0.0, 0.0))[2] / MG
    assert t_w < over < (4 / math.pi) ** 2 * t_w * 1.02
    assert over < 0.5 * (600 / 150) ** 2 * t_w  # an unclipped drive would give 16x


def test_torque_signs_follow_the_body_frame():
    base = np.array(stroke_averaged_wrench(NOMINAL, 115.0, 115.0, 0.0, 0.0))
    np.testing.assert_allclose(base[1:], 0.0, atol=1e-15)
    # more left stroke -> left side (+j) up -> positive roll about +i
    assert stroke_averaged_wrench(NOMINAL, 120.0, 110.0, 0.0, 0.0)[1] > 1e-7
    # positive bias -> mean stroke forward -> lift ahead of the CoM -> k tilts back (negative about j)
    assert stroke_averaged_wrench(NOMINAL, 115.0, 115.0, 20.0, 0.0)[2] < -1e-7
    # split cycle: yaw torque, odd in split, no thrust or roll change to first order
    yp, yn = (stroke_averaged_wrench(NOMINAL, 115.0, 115.0, 0.0, s) for s in (0.3, -0.3))
    assert yp[3] == pytest.approx(-yn[3], rel=1e-9) and abs(yp[3]) > 1e-8
    assert yp[0] == pytest.approx(base[0], rel=2e-3)


def test_inverse_round_trip_and_errors():
    for calib in (NOMINAL, SKEWED):
        for target in ((MG, 0.0, 0.0, 0.0), (1.2 * MG, 3e-7, -2e-7, 5e-8), (0.8 * MG, -5e-7, 4e-7, -1e-7)):
            d = drive_for_wrench(calib, *target)
            np.testing.assert_allclose(stroke_averaged_wrench(calib, *d), target, rtol=0, atol=1e-12 * MG)
    rough = drive_for_wrench(NOMINAL, MG, 2e-7, 0.0, 0.0, iterations=0)
    assert stroke_averaged_wrench(NOMINAL, *rough)[0] == pytest.approx(MG, rel=0.02)
    with pytest.raises(ValueError, match="thrust_n"):
        drive_for_wrench(NOMINAL, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="not reachable"):
        drive_for_wrench(NOMINAL, MG, 0.0, 3e-5, 0.0)  # 30 uNm pitch: beyond any stroke offset
    with pytest.raises(ValueError, match="amp_left_v"):
        stroke_averaged_wrench(NOMINAL, -1.0, 100.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="split"):
        stroke_averaged_wrench(NOMINAL, 100.0, 100.0, 0.0, 1.5)


def test_waveform_and_rail_helpers():
    for s in (0.0, 0.3, -0.7, 1.0):
        p = np.linspace(0, 2 * math.pi, 200001)
        assert act.carrier_peak(s) == pytest.approx(np.max(np.abs(act.carrier(p, s))), rel=1e-8)
    vl, vr = drive_voltages(NOMINAL, np.array([math.pi / 4]), 100.0, 80.0, 10.0, 0.4)
    assert vl[0] == pytest.approx(160.0 + 100.0 * (math.sin(math.pi / 4) + 0.2))
    assert vr[0] == pytest.approx(160.0 + 80.0 * (math.sin(math.pi / 4) - 0.2))
    assert act.drive_within_rail(NOMINAL, 140.0, 140.0, 10.0, 0.0)
    assert not act.drive_within_rail(NOMINAL, 145.0, 140.0, 10.0, 0.0)


def test_discretisation_is_exact_for_a_step():
    # No lag: phi(t) = phi0 + G u (1 - e^{-z wn t} (cos wd t + z / sqrt(1 - z^2) sin wd t)).
    calib = dataclasses.replace(NOMINAL, stroke_offset_rad=(0.02, -0.01))
    a = Actuation(calib, DT)
    n, u = 300, 40.0
    phi = []
    for _ in range(n):
        a.wrench_block([calib.v_mid_v + u], [calib.v_mid_v + u])
        phi.append(a.stroke[0])
    t = DT * np.arange(1, n + 1)
    wn, z, g = 2 * math.pi * 120.0, 0.2, calib.gain_rad_per_v[0]
    wd = wn * math.sqrt(1 - z * z)
    exact = 0.02 + g * u * (1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)))
    np.testing.assert_allclose(phi, exact, rtol=0, atol=1e-13)


def test_calibration_from_mapping_rejects_bad_values():
    c = from_mapping(ActuatorCalibration, {"gain_rad_per_v": [3e-3, 2.9e-3]}, prefix="mapper.")
    assert c.gain_rad_per_v == (3e-3, 2.9e-3)
    with pytest.raises(ValueError, match="mapper.bogus"):
        from_mapping(ActuatorCalibration, {"bogus": 1.0}, prefix="mapper.")
    with pytest.raises(ValueError, match="v_mid_v"):
        from_mapping(ActuatorCalibration, {"v_mid_v": 400.0})
    with pytest.raises(ValueError, match="resonance_hz"):
        from_mapping(ActuatorCalibration, {"resonance_hz": [120.0]})
    with pytest.raises(ValueError, match="v_left_v"):
        Actuation(NOMINAL, DT).wrench_block([150.0], [])
