"""The real-time block protocol in one process (bee_sim.closed_loop.run_flight with ``lead_s``): a block of
B samples computed ``lead`` before its first sample is due, from the poses delivered by then, hovers as
well as lockstep - the estimator predicts each sample to its due time, so the lead is compensated.

Ideal transport (no DDS, no scheduling): this checks the control side of the protocol; what the graph
achieves on a machine is measured by bench/bench_realtime.py.
"""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from bee_control.adaptive_tracking import AdaptiveEstimates, AdaptiveTrackingController, TrackingParams
from bee_control.estimator import EstimatorParams, StateEstimator
from bee_control.flight_manager import FlightManager, FlightManagerParams
from bee_control.mapper import DriveMapper, MapperParams
from bee_common.schema import from_mapping
from bee_control.window_loop import ModeRequest, WindowLoop
from bee_sim.closed_loop import run_flight, spin_up_hover
from bee_sim.contact import FloorParams, WallParams
from bee_sim.mocap_emulator import MocapEmulator, MocapParams
from bee_sim.plant import Plant, RobotParams

from test_open_loop_trim import CFG, _group

SETPOINT = (0.0, 0.0, 0.08)
DURATION_S, RMS_FROM_S = 2.0, 1.0


def _hover(window_steps: int, lead_s: float | None, seed: int = 1) -> tuple[str, np.ndarray]:
    robot = from_mapping(RobotParams, _group("robot.yaml", "plant_simulator", "robot"))
    wall = from_mapping(WallParams, _group("robot.yaml", "plant_simulator", "wall"))
    floor = from_mapping(FloorParams, _group("robot.yaml", "plant_simulator", "floor"))
    mocap = from_mapping(MocapParams, _group("mocap.yaml", "mocap_emulator", "mocap"))
    ctrl = yaml.safe_load((CFG / "controller.yaml").read_text())["controller"]["ros__parameters"]
    track = from_mapping(TrackingParams, ctrl["tracking"])
    modes = from_mapping(FlightManagerParams, ctrl["modes"])
    est_p = from_mapping(EstimatorParams, ctrl["estimator"])
    mapper = from_mapping(MapperParams, _group("mapper.yaml", "drive_mapper", "mapper"))
    nd = ctrl["node"]
    trim = AdaptiveEstimates(nd["initial_t_o_mps2"], *nd["initial_eps"], tuple(nd["initial_tau_o_n_m"]))
    plant = Plant(robot, wall, floor, 1e-4, np.random.default_rng(seed))
    plant.reset(SETPOINT)
    spin_up_hover(plant, 0.0, 1e-4)
    emu = MocapEmulator(mocap, np.random.default_rng(0))
    emu.reseed(seed)
    loop = WindowLoop(lambda: FlightManager(modes, lambda i: AdaptiveTrackingController(track, i),
                                            StateEstimator(est_p), trim), track.mass_kg, track.gravity_mps2)
    loop.request(ModeRequest("hover", SETPOINT))
    tr = run_flight(plant, emu, loop, DriveMapper(mapper), duration_s=DURATION_S, window_steps=window_steps,
                    wall_x_m=wall.x_m, lead_s=lead_s)
    a = tr.arrays()
    sel = a["t_s"] >= RMS_FROM_S
    return tr.status, np.sqrt(np.mean((a["position_m"][sel] - np.array(SETPOINT)) ** 2, axis=0))


@pytest.fixture(scope="module")
def lockstep():
    return _hover(20, None)


@pytest.mark.parametrize("block, lead_s", [(10, 1e-3), (20, 2e-3)])
def test_blocks_computed_a_lead_ahead_hover_within_the_goal_of_lockstep(lockstep, block, lead_s):
    """Issue 12's goal for the graph: hover RMS within 1.5x of lockstep for the same seed (here with
    ideal transport, for the configured 1 ms blocks and 1 ms lead and for 2 ms / 2 ms)."""
    status0, rms0 = lockstep
    status, rms = _hover(block, lead_s)
    assert status0 == "flying" and status == "flying"
    print(f"B={block} lead={lead_s * 1e3:.0f} ms: RMS {np.round(rms * 1e3, 2)} mm vs lockstep "
          f"{np.round(rms0 * 1e3, 2)} mm")
    assert np.linalg.norm(rms) <= 1.5 * np.linalg.norm(rms0)
