"""Torque authority at hover (bee_control.authority) and its truth (bee_sim.robot_family.true_margins)."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from bee_control.authority import (PerchAuthority, approach_samples, authority_verdict, perch_authority,
                                   perch_pitch_need_n_m, perch_verdict, reference_perch_authority, stack_margins,
                                   torque_margins)
from bee_control.mapper import MapperParams
from bee_ilc.trajectory import load_reference
from bee_sim.contact import FloorParams, WallParams
from bee_sim.plant import Plant, RobotParams
from bee_sim.robot_family import true_margins

MG = 1e-4 * 9.81
REFERENCE = Path(__file__).resolve().parents[2] / "config" / "perch_reference.npz"


def test_search_finds_the_box_edges_from_any_offset():
    lim = (1.0e-6, 0.6e-6, 0.3e-6)
    box = lambda tau: all(abs(t) <= l for t, l in zip(tau, lim))  # noqa: E731
    m = torque_margins(box, (0.2e-6, -0.4e-6, 0.0), tol_n_m=1e-10)
    assert m.plus == pytest.approx((0.8e-6, 1.0e-6, 0.3e-6), abs=2e-10)
    assert m.minus == pytest.approx((1.2e-6, 0.2e-6, 0.3e-6), abs=2e-10)
    assert m.smallest() == (pytest.approx(0.2e-6, abs=2e-10), 1, "-")
    assert m.authority(1, "-") == pytest.approx(0.6e-6, abs=2e-10)
    assert "pitch offset -0.40 uNm, authority 0.60 uNm (-pitch)" in m.diagnosis()
    assert not torque_margins(box, (0.0, 0.7e-6, 0.0)).feasible


def test_nominal_hover_is_symmetric_and_a_pitch_offset_eats_one_direction():
    p = MapperParams()
    m0 = stack_margins(p, 1e-4, 9.81, 0.0, (0.0, 0.0, 0.0))
    assert m0.feasible
    assert m0.plus[1] == pytest.approx(m0.minus[1], rel=0.02)     # mirror-symmetric nominal wings
    assert m0.plus[0] == pytest.approx(m0.minus[0], rel=0.02)
    m1 = stack_margins(p, 1e-4, 9.81, 0.0, (0.0, -0.3e-6, 0.0))
    # cancelling -0.3 uNm of pitch offset leaves 0.3 less towards -pitch, 0.3 more towards +pitch
    assert m1.minus[1] == pytest.approx(m0.minus[1] - 0.3e-6, abs=0.02e-6)
    assert m1.plus[1] == pytest.approx(m0.plus[1] + 0.3e-6, abs=0.02e-6)
    # a heavier thrust estimate (more amplitude) leaves less rail headroom for the pitch bias
    m2 = stack_margins(p, 1e-4, 9.81, 2.0, (0.0, 0.0, 0.0))
    assert m2.minus[1] < m0.minus[1]


def test_verdict_refuses_below_the_threshold_with_the_diagnosis():
    p = MapperParams()
    m = stack_margins(p, 1e-4, 9.81, 0.0, (0.0, -0.3e-6, 0.0))
    need = m.minus[1] + 0.05e-6
    ok, msg = authority_verdict(m, need, "after open-loop trimming")
    assert not ok and msg.startswith("refused after open-loop trimming: pitch offset -0.30 uNm, authority")
    ok, msg = authority_verdict(m, m.minus[1] - 0.05e-6, "after open-loop trimming")
    assert ok and "pitch offset -0.30 uNm" in msg
    ok, msg = authority_verdict(stack_margins(p, 1e-4, 9.81, 9.0, (0.0, 0.0, 0.0)), 0.1e-6, "now")
    assert not ok and "hover not reachable" in msg


def test_true_margins_of_a_robot_built_exactly_to_the_nominal_model_equal_the_stacks():
    # no true errors, mass = the controller's: the truth and the stack use the same equations and limits
    # (the mapper's series Bessel terms vs the plant's, the Gauss-Seidel vs Newton inverse: ~1e-9 N m)
    zero2 = (0.0, 0.0)
    robot = dataclasses.replace(RobotParams(), gain_error_frac=zero2, resonance_error_hz=zero2, lag_error_s=zero2,
                                stroke_offset_error_rad=zero2, drag_asymmetry_error=zero2, lift_coeff_error_frac=0.0,
                                thrust_misalignment_error_rad=zero2)
    t = true_margins(robot, MapperParams())
    s = stack_margins(MapperParams(), robot.mass_kg, robot.gravity_mps2, 0.0, (0.0, 0.0, 0.0))
    for a in range(3):
        assert t.plus[a] == pytest.approx(s.plus[a], abs=0.02e-6)
        assert t.minus[a] == pytest.approx(s.minus[a], abs=0.02e-6)


def test_default_robot_keeps_about_a_third_of_a_micronewton_metre_of_pitch_towards_minus():
    # issue 14 measured 0.35 uNm with the plant's own inverse; the search reproduces it
    t = true_margins(RobotParams(), MapperParams())
    assert t.smallest() == (pytest.approx(0.35e-6, abs=0.03e-6), 1, "-")


# ------------------------------------------------------------------ the perch's pitch torque need (issue 14)
def _rot_about_minus_j(theta: float) -> np.ndarray:
    """World-from-body rotation about -J by theta (the planar model's convention, docs/conventions.md)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def test_perch_need_is_minus_the_plants_drag_moment_plus_j_theta_ddot():
    """The need is what cancels the plant's own drag moment (bee_sim.plant.Plant.derivative, drive at mid-rail and
    the wings at rest: the only torque is the drag's) and gives J omega_dot, for states across the approach and
    the swing: a wrong sign, frame or lever arm in the need fails here."""
    robot = dataclasses.replace(RobotParams(), rot_damping_n_m_s=(0.0, 0.0, 0.0))
    plant = Plant(robot, WallParams(), FloorParams(), 1e-4)
    cal_h = robot.true_calibration().h_w_m
    j = robot.inertia_kgm2[1]
    for theta, xd, zd, thd, tau_bar in ((0.0, 0.47, 0.0, 0.0, 0.0), (-0.2, 0.3, 0.05, -2.0, 0.0),
                                        (1.2, 0.2, -0.3, 9.0, 40.0), (0.5, -0.1, 0.2, 3.0, -12.0)):
        x = np.zeros(24)
        x[3:6] = (xd, 0.0, zd)
        x[6:15] = _rot_about_minus_j(theta).ravel()
        x[15:18] = (0.0, -thd, 0.0)                                   # omega about -J at theta_dot
        dx = plant.derivative(0.0, x, (robot.v_mid_v, robot.v_mid_v))
        drag_moment_j = j * dx[16]                                    # omega along j only: no gyroscopic term
        st = np.array([[0.0, xd, 0.0, zd, theta, thd, 9.81]])
        need = perch_pitch_need_n_m(st, np.array([[9.81, tau_bar]]), j, cal_h, robot.drag_coeff_nspm)[0]
        assert need == pytest.approx(-drag_moment_j - j * tau_bar, rel=1e-9, abs=1e-15), (theta, xd, zd, thd)
    # the reference's approach: ~0.7 uNm towards +pitch at its top speed, from the drag (h_w b_w v = 0.94 uNm/(m/s))
    ref = load_reference(str(REFERENCE))
    n = approach_samples(ref.state2d)
    need = perch_pitch_need_n_m(ref.state2d[:n], ref.u_ff[:n], 2e-9, 0.01, 2e-4)
    assert ref.state2d[n - 1, 1] == pytest.approx(ref.state2d[:, 1].max())
    assert 0.6e-6 < need.max() < 0.8e-6 and need.min() > -0.05e-6


def test_perch_authority_share_is_the_largest_part_of_the_need_the_drive_gives():
    p = MapperParams()
    t = np.linspace(0.0, 0.1, 11)
    thrust = np.full(11, 9.81)
    ok = perch_authority(p, 1e-4, 0.0, (0.0, 0.0, 0.0), t, thrust, np.full(11, 0.1e-6), stride=5)
    assert ok.share == 1.0 and ok.short_samples == 0 and ok.samples == 3 and "gives all of it" in ok.diagnosis()
    need = np.full(11, 0.1e-6)
    need[7] = 3.0e-6                                              # beyond any build's authority: short at one sample
    pa = perch_authority(p, 1e-4, 0.0, (0.0, 0.0, 0.0), t, thrust, need, stride=1)
    assert pa.short_samples == 1 and pa.t_s == pytest.approx(t[7]) and 0.0 < pa.share < 1.0
    hover = stack_margins(p, 1e-4, 9.81, 0.0, (0.0, 0.0, 0.0))
    # the share that fits is the +pitch margin at this thrust (the same search, to the bisection's tolerances)
    assert pa.available_n_m == pytest.approx(hover.plus[1], abs=3.0e-6 * 1e-3 + 4e-9)
    # the mechanism of docs/robots.md: a positive pitch offset spends the +pitch authority the approach needs
    plus = perch_authority(p, 1e-4, 0.0, (0.0, +0.4e-6, 0.0), t, thrust, need, stride=1)
    minus = perch_authority(p, 1e-4, 0.0, (0.0, -0.4e-6, 0.0), t, thrust, need, stride=1)
    assert plus.available_n_m == pytest.approx(pa.available_n_m - 0.4e-6, abs=0.03e-6)
    assert minus.available_n_m == pytest.approx(pa.available_n_m + 0.4e-6, abs=0.03e-6)
    with pytest.raises(ValueError):
        perch_authority(p, 1e-4, 0.0, (0.0, 0.0, 0.0), t, thrust[:3], need)


def test_perch_verdict_refuses_the_perch_below_the_share_with_the_diagnosis():
    pa = PerchAuthority(share=0.5, t_s=0.46, need_n_m=0.7e-6, available_n_m=0.35e-6, thrust_n=1.02e-3, samples=50,
                        short_samples=15, peak_need_n_m=0.7e-6)
    ok, msg = perch_verdict(pa, 0.75, "after trimming")
    assert not ok and msg.startswith("perch refused after trimming: the perch needs 0.70 uNm of +pitch torque")
    assert "the drive gives 0.35 uNm there (50 %" in msg and "below the 75 %" in msg
    ok, msg = perch_verdict(pa, 0.5, "after trimming")
    assert ok and msg.startswith("perch authority after trimming")


def test_reference_check_separates_the_default_robot_from_a_build_with_a_positive_pitch_offset():
    """The default robot (pitch offset -0.37 uNm) keeps the approach's +pitch need; the same robot with the offset
    mirrored (+0.37, as the family builds that fall short) gives about half of it: the check, not a table, says so."""
    ref = load_reference(str(REFERENCE))
    p = MapperParams()
    good = reference_perch_authority(p, 1e-4, 2e-9, 0.0, (-0.30e-6, -0.37e-6, -0.11e-6), ref)
    bad = reference_perch_authority(p, 1e-4, 2e-9, 0.0, (-0.30e-6, +0.37e-6, -0.11e-6), ref)
    assert good.share == 1.0
    assert bad.share < 0.75 and bad.need_n_m > 0.5e-6
