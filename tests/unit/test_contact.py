"""bee_sim.contact through the plant: perching on the magnetic wall, bounces, misses, floor."""
import dataclasses
import math

import numpy as np
import pytest

from bee_sim.actuation import drive_voltages
from bee_sim.contact import ContactModel, FloorParams, WallParams
from bee_sim.plant import Plant, RobotParams

DT = 1e-4
WALL = WallParams()
ROBOT = dataclasses.replace(RobotParams(), torque_noise_n_m=(0.0, 0.0, 0.0))


def tilted(theta_deg):
    """Planar tilt theta about -J (conventions.md): theta > 0 turns k towards -I (pads to the wall)."""
    a = math.radians(-theta_deg) / 2
    return (0.0, math.sin(a), 0.0, math.cos(a))


def fly(plant, n, amp=0.0):
    """n samples of a symmetric drive of amplitude ``amp`` (0 = wings at rest)."""
    cal = plant.true_calibration()
    vl, vr = drive_voltages(cal, 2 * math.pi * 120.0 * DT * np.arange(n), amp, amp, 0.0, 0.0)
    vl, vr = vl.tolist(), vr.tolist()
    events = []
    for k in range(0, n, 20):
        events += plant.step_block(vl[k:k + 20], vr[k:k + 20])
    return events


def approach(theta_deg, speed, gap_m=0.005, robot=ROBOT, wall=WALL, n=1500):
    """Start ``gap_m`` short of the wall (leading pad) moving at ``speed`` towards it, wings idle."""
    plant = Plant(robot, wall, FloorParams(), dt_s=DT)
    plant.reset((0.0, 0.0, 0.08), tilted(theta_deg), t_s=0.0)
    lead = max(plant.state.rotation[0] * p[0] + plant.state.rotation[2] * p[2]
               for p in np.reshape(robot.pad_positions_m, (4, 3)))
    plant.reset((wall.x_m - gap_m - lead, 0.0, 0.08), tilted(theta_deg), (speed, 0.0, 0.0), t_s=0.0)
    return plant, fly(plant, n)


def pads_x(state, robot=ROBOT):
    rm = np.array(state.rotation).reshape(3, 3)
    return state.position_m[0] + np.reshape(robot.pad_positions_m, (4, 3)) @ rm[0]


@pytest.mark.parametrize("theta_deg", [60.0, 75.0, 90.0])
def test_pads_first_slow_contact_attaches_and_perches(theta_deg):
    plant, events = approach(theta_deg, 0.25)
    kinds = [e.kind for e in events]
    assert kinds == ["contact", "perched"]
    c, p = events
    assert c.tilt_rad == pytest.approx(math.radians(theta_deg), abs=math.radians(3))
    assert 0.2 < c.normal_speed_mps < 0.3
    assert p.t_s - c.t_s == pytest.approx(WALL.settle_s, abs=2 * DT)
    s = plant.state
    assert s.status == "perched"
    np.testing.assert_allclose(pads_x(s), WALL.x_m, atol=3e-4)      # pads flush on the sheet
    assert s.rotation[2] == pytest.approx(-1.0, abs=1e-9)           # k = -I
    # pinned: flapping at full drive does not move it (4 x 230 mg hold vs ~2 mN peak wing force)
    before = s.position_m
    assert fly(plant, 2000, amp=150.0) == []
    assert plant.state.position_m == before and plant.state.status == "perched"


def test_attach_speed_limit_is_the_magnetic_energy_rule():
    # 2 leading pads at 80 deg: v_max = sqrt(2 * 2 * m_disc g * range / m) / e_pad = 0.549 m/s
    v_max = math.sqrt(2 * 2 * WALL.disc_hold_mass_kg * 9.81 * WALL.capture_range_m / ROBOT.mass_kg) / WALL.pad_restitution
    assert v_max == pytest.approx(0.549, abs=1e-3)
    _, slow = approach(80.0, 0.95 * v_max)
    _, fast = approach(80.0, 1.1 * v_max)
    assert slow[0].kind == "contact" and "2 pads attached" in slow[0].detail
    assert fast[0].kind == "bounced" and "too fast for 2 pads" in fast[0].detail


def test_too_fast_bounces_back():
    plant, events = approach(80.0, 1.5, n=60)
    assert [e.kind for e in events] == ["bounced"]
    assert plant.state.velocity_mps[0] < -0.2      # rebounds (restitution 0.3 of the pad speed)
    assert plant.state.status == "flying"


def test_wrong_tilt_hits_body_or_wings_first_and_bounces():
    # k towards the wall (theta < 0, the start of a perching manoeuvre): wings/head hit first.
    plant = Plant(ROBOT, WALL, FloorParams(), dt_s=DT)
    plant.reset((WALL.x_m - 0.020, 0.0, 0.08), tilted(-30.0), (0.3, 0.0, 0.0), t_s=0.0)
    events = fly(plant, 400)
    assert events[0].kind == "bounced" and "body/wing" in events[0].detail
    assert all(e.kind not in ("contact", "perched") for e in events)
    # a grazing pad touch (pads 55 deg from flush) does not attach either
    _, graze = approach(35.0, 0.05, gap_m=1e-3, n=400)
    assert graze[0].kind == "contact" and graze[0].detail.startswith("sliding: pads at")
    assert "perched" not in [e.kind for e in graze[:2]]


def test_miss_by_1_5_mm_never_touches():
    # Coasting at tilt 90 deg without gravity: linear drag stops it after v0 m / b_w, 1.5 mm short
    # of the wall (the failed attempts of sec. 5.6 missed by 1-2 mm); no force before contact.
    robot = dataclasses.replace(ROBOT, gravity_mps2=0.0)
    v0 = 0.02
    stop = v0 * robot.mass_kg / robot.drag_coeff_nspm
    plant, events = approach(90.0, v0, gap_m=stop + 1.5e-3, robot=robot, n=30000)
    assert events == []
    assert plant.state.status == "flying"
    gap = WALL.x_m - max(pads_x(plant.state))
    xi = robot.drag_coeff_nspm / robot.mass_kg
    assert gap == pytest.approx(1.5e-3 + stop * math.exp(-xi * 3.0), abs=2e-6)


def test_floor_crash_landing_and_takeoff():
    plant = Plant(ROBOT, WALL, FloorParams(), dt_s=DT)
    plant.reset((0.0, 0.0, 0.05), tilted(60.0), t_s=0.0)
    events = fly(plant, 2000)
    assert [e.kind for e in events] == ["crashed"]
    assert events[0].normal_speed_mps == pytest.approx(math.sqrt(2 * 9.81 * 0.045), rel=0.1)
    frozen = plant.state
    fly(plant, 500, amp=150.0)
    assert plant.state.position_m == frozen.position_m and plant.state.status == "crashed"

    plant.reset((0.0, 0.0, 0.0), on_floor=True)
    rest_z = plant.state.position_m[2]
    assert rest_z == pytest.approx(7e-3)   # pads 7 mm below the CoM stand on Z = 0
    plant.reset((0.0, 0.0, rest_z + 2e-3), t_s=0.0)
    events = fly(plant, 500)
    assert [e.kind for e in events] == ["landed"] and plant.state.status == "on_floor"
    assert plant.state.position_m[2] == pytest.approx(rest_z, abs=1e-4)
    events = fly(plant, 500, amp=150.0)   # T/W ~1.7: takes off
    assert [e.kind for e in events] == ["detached"] and "took off" in events[0].detail
    assert events[0].velocity_mps[2] > 0.0 and plant.state.status == "flying"


def test_weak_magnet_is_pulled_off_by_the_thrust():
    wall = dataclasses.replace(WALL, disc_hold_mass_kg=20e-6)  # 4 x 20 mg < the wing force
    plant, events = approach(90.0, 0.05, gap_m=1e-3, wall=wall)
    assert [e.kind for e in events] == ["contact", "perched"]
    events = fly(plant, 2000, amp=150.0)
    assert events and events[0].kind == "detached" and "pulled off" in events[0].detail


def test_contact_model_validates_geometry():
    with pytest.raises(ValueError, match="triples"):
        ContactModel(WALL, FloorParams(), 1e-4, (1e-9, 1e-9, 1e-9), (0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="status"):
        ContactModel(WALL, FloorParams(), 1e-4, (1e-9, 1e-9, 1e-9), (0.0,) * 12, (0.0,) * 3).reset("perched")
