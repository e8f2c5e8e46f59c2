"""Robot preset files (config/robot.yaml, config/robots/*.yaml): loading, plain Python.

A preset is a ROS parameter file: ``plant_simulator.ros__parameters.{robot, wall, floor}`` (the true
robot, bee_sim.plant.RobotParams, and its arena) and optionally
``mocap_emulator.ros__parameters.mocap`` (the lab's motion-capture truth, bee_sim.mocap_emulator.
MocapParams keys that override config/mocap.yaml; e.g. a latency the controller does not know).
The graph passes the file to both nodes (bee_experiments.session); in-process studies load it here.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml

from bee_common.schema import from_mapping
from bee_sim.contact import FloorParams, WallParams
from bee_sim.mocap_emulator import MocapParams
from bee_sim.plant import RobotParams


@dataclasses.dataclass(frozen=True)
class RobotPreset:
    robot: RobotParams
    wall: WallParams
    floor: FloorParams
    mocap_overrides: dict   # MocapParams keys of the preset (may be empty)

    def mocap(self, base: dict) -> MocapParams:
        """MocapParams of ``base`` (config/mocap.yaml's group) with this preset's overrides."""
        return from_mapping(MocapParams, {**base, **self.mocap_overrides}, prefix="mocap.")


def preset_from_mapping(doc: dict, where: str = "robot file") -> RobotPreset:
    try:
        sim = doc["plant_simulator"]["ros__parameters"]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{where}: no plant_simulator.ros__parameters section") from exc
    mocap = ((doc.get("mocap_emulator") or {}).get("ros__parameters") or {}).get("mocap") or {}
    unknown = set(mocap) - {f.name for f in dataclasses.fields(MocapParams)}
    if unknown:
        raise ValueError(f"{where}: unknown mocap_emulator.mocap parameter(s) {sorted(unknown)}")
    return RobotPreset(robot=from_mapping(RobotParams, sim.get("robot", {}), prefix="robot."),
                       wall=from_mapping(WallParams, sim.get("wall", {}), prefix="wall."),
                       floor=from_mapping(FloorParams, sim.get("floor", {}), prefix="floor."),
                       mocap_overrides=dict(mocap))


def load_preset(path: str | Path) -> RobotPreset:
    """The preset in ``path``; ValueError naming the file and parameter when it is bad."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"robot file {p}: {exc}") from exc
    return preset_from_mapping(doc, f"robot file {p}")
