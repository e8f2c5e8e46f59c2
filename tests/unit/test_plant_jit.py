"""bee_sim's compiled plant (bee_common.jit kernels) against the same source interpreted (BEE_JIT=0).

One flight of the default noisy robot through every path of Plant.step_block: free flight on the
hover trim, a pads-first approach that attaches and perches on the wall, flapping while perched,
a body-first hit that bounces, grazing pads that slide, a landing, a take-off, and a fall that
crashes on the floor.  The interpreted run is a
child process with BEE_JIT=0 (kernels are chosen at import).
"""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from bee_sim.actuation import drive_voltages
from bee_sim.contact import FloorParams, WallParams
from bee_sim.plant import Plant, RobotParams

DT = 1e-4


def _tilted(theta_deg):
    a = math.radians(-theta_deg) / 2
    return (0.0, math.sin(a), 0.0, math.cos(a))


def flight(block=20):
    """(state rows per block, events) of the scripted flight; rows: t, p, v, a, R, w (22 floats)."""
    pl = Plant(RobotParams(), WallParams(), FloorParams(), dt_s=DT, rng=np.random.default_rng(7))
    cal = pl.true_calibration()
    trim = pl.hover_trim()
    rows, events = [], []

    def fly(n, amp, bias=0.0):
        vl, vr = drive_voltages(cal, 2 * math.pi * cal.carrier_hz * DT * np.arange(n), amp, amp, bias, 0.0)
        for k in range(0, n, block):
            events.extend(pl.step_block(vl[k:k + block].tolist(), vr[k:k + block].tolist()))
            s = pl.state
            rows.append([s.t_s, *s.position_m, *s.velocity_mps, *s.accel_mps2, *s.rotation, *s.omega_body_radps])

    wall = WallParams()
    pl.reset((0.0, 0.0, 0.3), trim.quat_xyzw, t_s=0.0)
    fly(1000, trim.amp_left_v, trim.bias_v)                               # free flight, noise on
    pl.reset((wall.x_m - 0.012, 0.0, 0.3), _tilted(75.0), (0.25, 0.0, 0.0))
    fly(1500, 0.0)                                                        # attach, pivot, perch
    fly(1000, 150.0)                                                      # flapping, held
    pl.reset((wall.x_m - 0.020, 0.0, 0.3), _tilted(-30.0), (0.3, 0.0, 0.0))
    fly(400, 0.0)                                                         # wings hit first: bounce
    pl.reset((0.0, 0.0, 0.3), _tilted(35.0))
    r = pl.state.rotation
    lead = max(r[0] * p[0] + r[1] * p[1] + r[2] * p[2] for p in np.reshape(pl.robot.pad_positions_m, (4, 3)))
    pl.reset((wall.x_m - 1e-3 - lead, 0.0, 0.3), _tilted(35.0), (0.05, 0.0, 0.0))
    fly(600, 0.0)                                                         # grazing pads: slides
    pl.reset((0.0, 0.0, 0.0), on_floor=True)
    pl.reset((0.0, 0.0, pl.state.position_m[2] + 2e-3))
    fly(500, 0.0)                                                         # lands on the pads
    fly(600, 150.0)                                                       # takes off
    pl.reset((0.0, 0.0, 0.05), _tilted(60.0))
    fly(2000, 80.0)                                                       # falls, crashes
    ev = [[e.kind, e.t_s, *e.position_m, *e.velocity_mps, e.tilt_rad, e.normal_speed_mps, e.detail] for e in events]
    return rows, ev


def _interpreted():
    code = ("import json, sys; sys.path.insert(0, %r); import test_plant_jit as t; "
            "print(json.dumps(t.flight()))" % os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "BEE_JIT": "0"},
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)


@pytest.mark.process
def test_compiled_plant_flies_the_interpreted_flight():
    rows, ev = flight()
    rows_i, ev_i = _interpreted()
    # the same contact transitions at the same samples, with the same text
    assert [(e[0], e[-1]) for e in ev] == [(e[0], e[-1]) for e in ev_i]
    assert [e[0] for e in ev] == ["contact", "perched", "bounced", "contact", "detached", "bounced", "landed",
                                  "detached", "crashed"]
    assert ev[3][-1].startswith("sliding") and ev[7][-1] == "took off from the floor"
    assert [round(e[1] / DT) for e in ev] == [round(e[1] / DT) for e in ev_i]
    # Both runs do the same IEEE operations in the same order (no fastmath, no FMA contraction);
    # only libm's sin/cos may differ in the last bit between numba and CPython (on the machine
    # this was written on the two runs were bit-identical).  A last-bit difference (1e-16
    # relative) grows at most by the open-loop instability over a free segment (<= 0.2 s between
    # resets and holds, rates < 30 rad/s: e^(30 x 0.2) ~ 400), so 1e-12 of each quantity's scale
    # (m, m/s, m/s^2, -, rad/s) is the tolerance.  Event values likewise.
    a, b = np.array(rows), np.array(rows_i)
    assert a.shape == b.shape == (380, 22)
    scale = np.maximum(np.max(np.abs(a), axis=0), 1.0)
    np.testing.assert_array_less(np.abs(a - b) / scale, 1e-12, err_msg=(
        "compiled and interpreted plants differ: a stale numba cache? (numba does not recompile a kernel "
        "when a kernel it calls changed in another file: delete ros2_ws/src/bee_sim/bee_sim/__pycache__/*.nb?)"))
    ea = np.array([e[1:-1] for e in ev], dtype=float)
    eb = np.array([e[1:-1] for e in ev_i], dtype=float)
    np.testing.assert_array_less(np.abs(ea - eb) / np.maximum(np.abs(ea), 1.0), 1e-12)


def test_block_length_does_not_change_the_flight():
    # the kernel stops and resumes at contact samples: 100-sample blocks give the same bytes at
    # every 100th sample as 20-sample blocks, and the same events
    rows, ev = flight(block=20)
    rows100, ev100 = flight(block=100)
    assert ev == ev100
    assert np.array_equal(np.array(rows)[4::5], np.array(rows100))
