"""The configured flight stack, read from config/*.yaml as its nodes read it, for the unit tests that fly the
cores in-process (bee_sim.closed_loop: plant -> mocap emulator -> WindowLoop -> DriveMapper -> plant).
One copy of that set-up for every such test."""
from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import yaml

from bee_common.schema import from_mapping
from bee_control.adaptive_tracking import AdaptiveEstimates, AdaptiveTrackingController, TrackingParams
from bee_control.cascaded import CascadedController, CascadedParams
from bee_control.estimator import EstimatorParams, StateEstimator
from bee_control.flight_manager import FlightManager, FlightManagerParams
from bee_control.mapper import MapperParams
from bee_control.window_loop import WindowLoop
from bee_sim.contact import FloorParams, WallParams
from bee_sim.mocap_emulator import MocapEmulator, MocapParams
from bee_sim.plant import RobotParams

CFG = Path(__file__).resolve().parents[2] / "config"


def group(name: str, node: str, group: str) -> dict:
    """The parameter group ``group`` of node ``node`` in config/``name``."""
    return yaml.safe_load((CFG / name).read_text())[node]["ros__parameters"][group]


@dataclasses.dataclass(frozen=True)
class ConfiguredStack:
    robot: RobotParams
    wall: WallParams
    floor: FloorParams
    mocap: MocapParams
    track: TrackingParams
    cascaded: CascadedParams
    modes: FlightManagerParams
    estimator: EstimatorParams
    mapper: MapperParams
    trim: AdaptiveEstimates       # controller.yaml node.initial_*: the estimates a flight starts from

    def window_loop(self, trim: AdaptiveEstimates | None = None, cascaded: bool = False) -> WindowLoop:
        """The controller node's loop: a FlightManager per flight with this stack's law (the cascaded
        baseline when ``cascaded``), a fresh estimator and ``trim`` (default: the configured one)."""
        law = ((lambda i: CascadedController(self.cascaded, i)) if cascaded
               else (lambda i: AdaptiveTrackingController(self.track, i)))
        start = self.trim if trim is None else trim
        return WindowLoop(lambda: FlightManager(self.modes, law, StateEstimator(self.estimator), start),
                          self.track.mass_kg, self.track.gravity_mps2)

    def mocap_emulator(self, seed: int) -> MocapEmulator:
        emu = MocapEmulator(self.mocap, np.random.default_rng(0))
        emu.reseed(seed)
        return emu


@functools.lru_cache(maxsize=1)
def configured_stack() -> ConfiguredStack:
    ctrl = yaml.safe_load((CFG / "controller.yaml").read_text())["controller"]["ros__parameters"]
    nd = ctrl["node"]
    return ConfiguredStack(
        robot=from_mapping(RobotParams, group("robot.yaml", "plant_simulator", "robot")),
        wall=from_mapping(WallParams, group("robot.yaml", "plant_simulator", "wall")),
        floor=from_mapping(FloorParams, group("robot.yaml", "plant_simulator", "floor")),
        mocap=from_mapping(MocapParams, group("mocap.yaml", "mocap_emulator", "mocap")),
        track=from_mapping(TrackingParams, ctrl["tracking"]),
        cascaded=from_mapping(CascadedParams, ctrl["cascaded"]),
        modes=from_mapping(FlightManagerParams, ctrl["modes"]),
        estimator=from_mapping(EstimatorParams, ctrl["estimator"]),
        mapper=from_mapping(MapperParams, group("mapper.yaml", "drive_mapper", "mapper")),
        trim=AdaptiveEstimates(nd["initial_t_o_mps2"], *nd["initial_eps"], tuple(nd["initial_tau_o_n_m"])))
