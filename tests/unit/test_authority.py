"""Torque authority at hover (bee_control.authority) and its truth (bee_sim.robot_family.true_margins)."""
import dataclasses

import pytest

from bee_control.authority import authority_verdict, stack_margins, torque_margins
from bee_control.mapper import MapperParams
from bee_sim.plant import RobotParams
from bee_sim.robot_family import true_margins

MG = 1e-4 * 9.81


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
