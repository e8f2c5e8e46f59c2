"""The compiled controller path (bee_common.jit kernels) against the same kernels interpreted, and the
block path of WindowLoop against the per-sample path, on in-process closed-loop flights
(bee_sim.closed_loop: plant -> mocap emulator -> WindowLoop -> DriveMapper -> plant)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bee_common import jit
from bee_control.flight_manager import FlightManager
from bee_control.mapper import DriveMapper
from bee_control.reference import FeedforwardTable, PolynomialTrajectory, SampledTrajectory
from bee_control.window_loop import ModeRequest
from bee_sim.closed_loop import run_flight, spin_up_hover
from bee_sim.plant import Plant

from configured_stack import configured_stack

SETPOINT = (0.0, 0.0, 0.08)
FLIGHTS = {"hover": 1.0, "trajectory": 1.0, "perch": 2.6,    # flight -> duration [s] (perch: gate at ~2.2 s)
           "cascaded": 1.0}                                   # a trajectory with the cascaded baseline


def _request(kind: str) -> ModeRequest:
    if kind == "hover":
        return ModeRequest("hover", SETPOINT)
    if kind in ("trajectory", "cascaded"):   # hover 0.1 s at its start (deferred request), fly 0.6 s, hover at its end
        poly = PolynomialTrajectory(((0.0, 0.0, 0.0), (0.01, 0.0, 0.005), (0.02, 0.0, 0.0)), 0.6,
                                    origin_m=SETPOINT)
        return ModeRequest("trajectory", reference=poly, start_delay_s=0.1)
    # perch: hover gate, then a sampled 0.4 s reference 2 cm along X with an ILC feedforward; idle after
    poly = PolynomialTrajectory(((0.0, 0.0, 0.0), (0.01, 0.0, 0.002), (0.02, 0.0, 0.0)), 0.4)
    t = np.arange(0.0, 0.4 + 1e-9, 0.002)
    s = [poly.sample(x) for x in t]
    cols = [np.array([getattr(r, f) for r in s]) for f in
            ("position_m", "velocity_mps", "accel_mps2", "jerk_mps3", "snap_mps4")]
    ref = SampledTrajectory(t, *cols, origin_m=SETPOINT)
    ff = FeedforwardTable(0.0, 0.002, 0.3 * np.sin(10.0 * t), 4.0 * np.sin(7.0 * t))
    return ModeRequest("perch", SETPOINT, ref, ff)


def fly(kind: str, per_sample: bool = False) -> dict:
    """One closed-loop flight; per-window arrays of the trace (``per_sample``: no blocks)."""
    cs = configured_stack()
    plant = Plant(cs.robot, cs.wall, cs.floor, 1e-4, np.random.default_rng(3))
    plant.reset(SETPOINT)
    spin_up_hover(plant, 0.0, 1e-4)
    emu = cs.mocap_emulator(3)
    loop = cs.window_loop(cascaded=kind == "cascaded")
    loop.request(_request(kind))
    saved = FlightManager.block_ready
    if per_sample:   # every sample through FlightManager.step (the same kernel, one sample per call)
        FlightManager.block_ready = property(lambda self: False)
    try:
        tr = run_flight(plant, emu, loop, DriveMapper(cs.mapper), duration_s=FLIGHTS[kind], window_steps=20,
                        wall_x_m=cs.wall.x_m)
    finally:
        FlightManager.block_ready = saved
    a = tr.arrays()
    return {"position_m": a["position_m"].tolist(), "quat_xyzw": a["quat_xyzw"].tolist(),
            "tau_o_n_m": a["tau_o_n_m"].tolist(), "s_tau": a["s_tau"].tolist(), "mode": a["mode"].tolist(),
            "events": [[k, t] for k, _, t in tr.events], "status": tr.status,
            "trim": list(loop.manager.trim_estimates.tau_o_n_m) + [loop.manager.trim_estimates.t_o_mps2]}


@pytest.fixture(scope="module")
def other(tmp_path_factory) -> dict:
    """The three flights in a child process on the other path: interpreted (BEE_JIT=0) when this
    process runs compiled, compiled when it runs with BEE_JIT=0."""
    out = tmp_path_factory.mktemp("interp") / "flights.json"
    code = ("import json, sys; sys.path.insert(0, %r); import test_jit_control as t; "
            "json.dump({k: t.fly(k) for k in t.FLIGHTS}, open(%r, 'w'))" % (str(Path(__file__).parent), str(out)))
    subprocess.run([sys.executable, "-c", code], env={**os.environ, "BEE_JIT": "0" if jit.ENABLED else "1"},
                   check=True, timeout=600)
    return json.loads(out.read_text())


@pytest.mark.process
@pytest.mark.parametrize("kind", list(FLIGHTS))
def test_compiled_flight_matches_the_interpreted_kernels(other, kind):
    """Same IEEE operations in the same order; only libm (exp, expm1, sin, cos, atan2) may differ in the
    last bit. A 1-ulp (1e-16 relative) seed in a stable closed loop grows at most by the loop's gain over
    the flight (~1e4 steps, gains << 1e3 per step into the state): bounded by ~1e-9 relative, i.e. 1e-10 m
    on the ~0.1 m positions and 1e-9 relative on the torque-offset estimates; the modes, events and their
    times must be identical (a decision flipped by rounding would move them by a sample)."""
    c, i = fly(kind), other[kind]
    assert c["status"] == i["status"] and (c["status"] == "flying" or kind == "perch")
    assert c["mode"] == i["mode"] and c["events"] == i["events"]
    np.testing.assert_allclose(c["position_m"], i["position_m"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(c["quat_xyzw"], i["quat_xyzw"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c["tau_o_n_m"], i["tau_o_n_m"], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(c["trim"], i["trim"], rtol=1e-9, atol=1e-18)
    expect = {"hover": {"armed"}, "trajectory": {"armed", "trajectory_done"},
              "cascaded": {"armed", "trajectory_done"},
              "perch": {"armed", "hover_ready", "perch_start", "trajectory_done"}}[kind]
    assert expect <= {k for k, _ in c["events"]}, c["events"]


@pytest.mark.parametrize("kind", ["trajectory", "perch", "cascaded"])
def test_block_path_is_the_per_sample_path_byte_for_byte(kind):
    """WindowLoop's blocks stop where Python decides (deferred request, trajectory end, hover gate) and
    the manager resolves that sample as step() would: the flight is bit-identical to stepping each
    sample (same kernels, same machine). The perch flight ends disarmed (idle after the perch), where
    a block of samples up to the next pose shares one Step's output."""
    blocks = fly(kind)
    if kind == "perch":
        assert blocks["mode"].count("idle") >= 10, "the perch flight must end in idle for this to test it"
    assert blocks == fly(kind, per_sample=True)
