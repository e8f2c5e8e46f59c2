"""bee_sim.plant: rigid body on SO(3), open-loop hover, offsets, drift/repair, determinism."""
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from bee_sim.actuation import drive_for_wrench, drive_voltages, max_thrust_n
from bee_sim.contact import FloorParams, WallParams
from bee_common.rotations import quat_from_rotation, rotation_from_quat
from bee_sim.plant import Plant, RobotParams

DT = 1e-4
NO_WALL, NO_FLOOR = WallParams(enabled=False), FloorParams(enabled=False)
QUIET = dataclasses.replace(RobotParams(), torque_noise_n_m=(0.0, 0.0, 0.0))
BALLISTIC = dataclasses.replace(QUIET, drag_coeff_nspm=0.0, rot_damping_n_m_s=(0.0, 0.0, 0.0))
HOVER_Z = 0.08


def idle(n, plant):
    """Drive at mid-rail: the wings stay at rest, no aerodynamic force."""
    v = [plant.true_calibration().v_mid_v] * n
    return v, v


def run_blocks(plant, vl, vr, block=20):
    events = []
    for k in range(0, len(vl), block):
        events += plant.step_block(vl[k:k + block], vr[k:k + block])
    return events


def test_free_fall_and_projectile_match_closed_form():
    plant = Plant(BALLISTIC, NO_WALL, NO_FLOOR, dt_s=DT)
    p0, v0 = np.array([0.01, -0.02, 0.5]), np.array([0.3, -0.1, 1.0])
    for vel in (np.zeros(3), v0):
        plant.reset(p0, (0.1, -0.2, 0.3, 0.9), vel, t_s=0.0)
        r0 = plant.state.rotation
        run_blocks(plant, *idle(3000, plant))
        s = plant.state
        t = 0.3
        np.testing.assert_allclose(s.position_m, p0 + vel * t - [0.0, 0.0, 0.5 * 9.81 * t * t], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.velocity_mps, vel - [0.0, 0.0, 9.81 * t], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.accel_mps2, (0.0, 0.0, -9.81), atol=1e-12)
        np.testing.assert_allclose(s.rotation, r0, atol=1e-14)
        assert s.t_s == pytest.approx(t)


@pytest.mark.parametrize("omega0", [(1.0, 6.0, 2.0), (0.5, 20.0, 0.3)])
def test_torque_free_rotation_conserves_momentum_and_energy(omega0):
    # 10 s at 10 kHz; (0.5, 20, 0.3) spins near the intermediate axis and flips (Dzhanibekov).
    plant = Plant(BALLISTIC, NO_WALL, NO_FLOOR, dt_s=DT)
    plant.reset((0.0, 0.0, 0.0), omega_body_radps=omega0, t_s=0.0)
    jd = np.array(BALLISTIC.inertia_kgm2)

    def invariants():
        s = plant.state
        rm, w = np.array(s.rotation).reshape(3, 3), np.array(s.omega_body_radps)
        return rm @ (jd * w), 0.5 * w @ (jd * w)

    l0, e0 = invariants()
    worst_l = worst_e = 0.0
    flips = set()
    for _ in range(100):
        run_blocks(plant, *idle(1000, plant), block=1000)
        l, e = invariants()
        worst_l = max(worst_l, np.linalg.norm(l - l0) / np.linalg.norm(l0))
        worst_e = max(worst_e, abs(e - e0) / e0)
        flips.add(plant.state.omega_body_radps[1] > 0)
    assert worst_l < 1e-6 and worst_e < 1e-6  # stated tolerance: 1e-6 relative over 10 s
    if omega0[1] == 20.0:
        assert flips == {True, False}  # it really tumbled


def test_rotation_stays_orthonormal_over_a_long_fast_tumble():
    plant = Plant(BALLISTIC, NO_WALL, NO_FLOOR, dt_s=DT)
    plant.reset((0.0, 0.0, 0.0), (0.3, 0.1, -0.5, 0.8), omega_body_radps=(20.0, 35.0, 50.0))
    worst = 0.0
    for _ in range(100):
        run_blocks(plant, *idle(997, plant), block=997)  # 997: not aligned with the 256-step re-orthonormalisation
        rm = np.array(plant.state.rotation).reshape(3, 3)
        worst = max(worst, np.abs(rm.T @ rm - np.eye(3)).max())
    assert worst < 1e-12
    assert np.linalg.det(rm) == pytest.approx(1.0, abs=1e-12)


def test_step_block_integrates_the_continuous_model():
    # step_block vs a tight ODE solve of derivative() with the same held drive samples, 25 ms.
    rb = dataclasses.replace(QUIET, tether_stiffness_npm=0.01)
    plant = Plant(rb, NO_WALL, NO_FLOOR, dt_s=DT)
    cal = plant.true_calibration()
    n = 250
    vl, vr = drive_voltages(cal, 2 * math.pi * 120.0 * DT * np.arange(n), 120.0, 110.0, 10.0, 0.3)
    plant.reset((0.01, 0.02, HOVER_Z), (0.1, 0.05, 0.02, 1.0), (0.1, -0.2, 0.05), omega_body_radps=(1.0, -2.0, 3.0))
    x = plant.state_vector()
    for k in range(n):
        x = solve_ivp(plant.derivative, (k * DT, (k + 1) * DT), x, args=((vl[k], vr[k]),),
                      method="DOP853", rtol=1e-11, atol=1e-14).y[:, -1]
    plant.step_block(vl.tolist(), vr.tolist())
    y = plant.state_vector()
    np.testing.assert_allclose(y[18:], x[18:], rtol=0, atol=1e-9)     # actuators: exact ZOH
    np.testing.assert_allclose(y[0:3], x[0:3], rtol=0, atol=1e-6)     # m
    np.testing.assert_allclose(y[3:6], x[3:6], rtol=0, atol=1e-4)     # m/s
    np.testing.assert_allclose(y[6:15], x[6:15], rtol=0, atol=5e-4)
    # rad/s: O(dt^2) quadrature of the +-12 rad/s, 120 Hz rate ripple
    np.testing.assert_allclose(y[15:18], x[15:18], rtol=0, atol=2e-2)


def hover_run(plant, drive, quat, duration_s=0.5):
    """Spin up on a stand at the hover point, release, fly open loop; max distance and final state."""
    cal = plant.true_calibration()
    per = plant.period_samples()
    n_spin, n = 5 * per, int(round(duration_s / DT))
    vl, vr = drive_voltages(cal, 2 * math.pi * cal.carrier_hz * DT * np.arange(n_spin + n), *drive)
    plant.reset((0.0, 0.0, HOVER_Z), quat, t_s=0.0)
    plant.spin_up(vl[:n_spin].tolist(), vr[:n_spin].tolist(), window=per)
    vl, vr = vl[n_spin:].tolist(), vr[n_spin:].tolist()
    worst = 0.0
    for k in range(0, n, 20):
        plant.step_block(vl[k:k + 20], vr[k:k + 20])
        worst = max(worst, math.dist(plant.state.position_m, (0.0, 0.0, HOVER_Z)))
    return worst, plant.state


def test_open_loop_hover_with_true_trim_holds_and_nominal_drive_diverges():
    plant = Plant(QUIET, WallParams(), FloorParams(), dt_s=DT)
    trim = plant.hover_trim()
    worst, s = hover_run(plant, plant.hover_trim_drive(), trim.quat_xyzw)
    assert worst < 2e-3                       # stated bound: 2 mm over 0.5 s (measured ~0.3 mm)
    assert s.status == "flying"
    # The trimmed attitude tilts the body by ~|eps| so that the misaligned thrust is vertical (eq. 19).
    eps = math.hypot(*plant.true_calibration().thrust_misalignment_rad)
    assert math.acos(rotation_from_quat(trim.quat_xyzw)[8]) == pytest.approx(eps, rel=0.1)
    # Nominal drive (what an untrimmed controller would send) on the robot with offsets: unstable.
    nominal = drive_for_wrench(plant.nominal_calibration(), QUIET.mass_kg * 9.81, 0.0, 0.0, 0.0)
    worst_n, s_n = hover_run(plant, nominal, (0.0, 0.0, 0.0, 1.0))
    assert worst_n > 20 * worst and worst_n > 0.02
    assert s_n.status == "crashed" or math.acos(s_n.rotation[8]) > math.radians(60)


def test_true_offsets_follow_the_calibration_errors():
    perfect = dataclasses.replace(QUIET, gain_error_frac=(0.0, 0.0), resonance_error_hz=(0.0, 0.0), lag_error_s=(0.0, 0.0),
                                  stroke_offset_error_rad=(0.0, 0.0), drag_asymmetry_error=(0.0, 0.0),
                                  lift_coeff_error_frac=0.0, thrust_misalignment_error_rad=(0.0, 0.0))
    off = Plant(perfect, NO_WALL, NO_FLOOR).true_offsets()
    np.testing.assert_allclose(off.torque_offset_n_m, 0.0, atol=1e-15)
    assert off.thrust_offset_mps2 == pytest.approx(0.0, abs=1e-9)
    # weaker left wing -> less left lift -> true roll torque negative -> tau_o = -tau > 0
    weak_left = Plant(dataclasses.replace(perfect, gain_error_frac=(-0.05, 0.0)), NO_WALL, NO_FLOOR).true_offsets()
    assert weak_left.torque_offset_n_m[0] > 1e-7 and weak_left.thrust_offset_mps2 > 0.1
    # 5 % weaker lift coefficient: thrust 5 % short of m g -> T_o ~ 0.05 g
    weak_lift = Plant(dataclasses.replace(perfect, lift_coeff_error_frac=-0.05), NO_WALL, NO_FLOOR).true_offsets()
    assert weak_lift.thrust_offset_mps2 == pytest.approx(0.05 * 9.81, rel=1e-6)
    # the default robot has sec.-6.1-sized offsets and T/W within 1.5-1.9 at the rail
    plant = Plant(QUIET, NO_WALL, NO_FLOOR)
    tau_o = np.abs(plant.true_offsets().torque_offset_n_m)
    assert 0.1e-6 < max(tau_o[:2]) < 1.0e-6
    assert 1.5 < max_thrust_n(plant.true_calibration()) / (QUIET.mass_kg * 9.81) < 1.9


def test_drift_and_repair_change_the_operating_point():
    plant = Plant(QUIET, NO_WALL, NO_FLOOR)
    base = plant.robot
    drifted = plant.drift(np.random.default_rng(1))
    d_gain = np.subtract(drifted.gain_error_frac, base.gain_error_frac)
    assert 0 < np.abs(d_gain).max() < 5 * base.drift_gain_sigma_frac
    assert plant.robot is drifted and drifted.thrust_misalignment_error_rad == base.thrust_misalignment_error_rad
    again = Plant(QUIET, NO_WALL, NO_FLOOR).drift(np.random.default_rng(1))
    assert again == drifted  # seeded
    before = np.array(plant.true_offsets().torque_offset_n_m)
    repaired = plant.apply_repair(np.random.default_rng(2))
    after = np.array(plant.true_offsets().torque_offset_n_m)
    assert repaired.thrust_misalignment_error_rad != base.thrust_misalignment_error_rad
    assert np.abs(after - before).max() > 0.05e-6  # a step change, unlike a drift
    assert plant.state.status == "flying"


def test_noise_is_seeded_and_block_size_invariant():
    rb = RobotParams()
    finals = []
    for seed, block in ((5, 20), (5, 7), (6, 20)):
        plant = Plant(rb, NO_WALL, NO_FLOOR, rng=np.random.default_rng(seed))
        plant.reset((0.0, 0.0, 1.0), t_s=0.0)
        cal = plant.true_calibration()
        vl, vr = drive_voltages(cal, 2 * math.pi * 120.0 * DT * np.arange(1400), 115.0, 115.0, 0.0, 0.0)
        run_blocks(plant, vl.tolist(), vr.tolist(), block=block)
        finals.append(plant.state_vector())
    np.testing.assert_array_equal(finals[0], finals[1])
    assert np.abs(finals[0][15:18] - finals[2][15:18]).max() > 1e-4


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q *= np.sign(q[3])
        np.testing.assert_allclose(quat_from_rotation(rotation_from_quat(q)), q, atol=1e-12)


def test_public_boundaries_raise_value_error():
    with pytest.raises(ValueError, match="dt_s"):
        Plant(QUIET, NO_WALL, NO_FLOOR, dt_s=0.0)
    plant = Plant(QUIET, NO_WALL, NO_FLOOR)
    with pytest.raises(ValueError, match="position_m"):
        plant.reset((0.0, 0.0))
    with pytest.raises(ValueError, match="quat_xyzw"):
        plant.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="same length"):
        plant.step_block([150.0, 150.0], [150.0])
    with pytest.raises(ValueError, match="state"):
        plant.derivative(0.0, np.zeros(5), (150.0, 150.0))
    with pytest.raises(ValueError, match="robot.mass_kg"):
        from bee_common.schema import from_mapping
        from_mapping(RobotParams, {"mass_kg": -1.0}, prefix="robot.")


def _ros_typed(group: dict, cls) -> None:
    """ROS types a parameter by its YAML literal: float fields must be written as floats."""
    for f in dataclasses.fields(cls):
        v = group[f.name]
        if isinstance(f.default, float):
            assert isinstance(v, float), f"{f.name} must be written as a float, got {v!r}"
        elif isinstance(f.default, tuple):
            assert all(isinstance(c, float) for c in v), f"{f.name} must be a list of floats, got {v!r}"


def test_robot_yaml_is_complete_typed_and_matches_the_defaults():
    import pathlib

    import yaml

    from bee_common.schema import from_mapping
    path = pathlib.Path(__file__).resolve().parents[2] / "config" / "robot.yaml"
    cfg = yaml.safe_load(path.read_text())["plant_simulator"]["ros__parameters"]
    robot = from_mapping(RobotParams, cfg["robot"], prefix="robot.", require_all=True)
    wall = from_mapping(WallParams, cfg["wall"], prefix="wall.", require_all=True)
    floor = from_mapping(FloorParams, cfg["floor"], prefix="floor.", require_all=True)
    assert robot == RobotParams()
    for got, ref in ((wall, WallParams()), (floor, FloorParams())):
        for f in dataclasses.fields(ref):
            assert getattr(got, f.name) == pytest.approx(getattr(ref, f.name), rel=1e-4)
    for name, cls in (("robot", RobotParams), ("wall", WallParams), ("floor", FloorParams)):
        _ros_typed(cfg[name], cls)
