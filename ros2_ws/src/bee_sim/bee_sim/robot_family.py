"""A robot family: builds drawn from documented spreads by a seed, and their TRUE torque authority.

Plain Python core. ``family_robot(base, spreads, seed)`` perturbs a base robot (config/robot.yaml by
default) with the spreads of :class:`FamilySpreads` (config/robots/family.yaml says where each comes
from); the same seed always gives the same build. ``true_margins`` is the torque authority at hover
with the plant's own true calibration (the truth the stack's estimate, bee_control.authority.
stack_margins, is validated against).

    python -m bee_sim.robot_family --seed 7 --out runs/robot7.yaml [--base config/robot.yaml]

writes a preset for ``./bee ... --robot runs/robot7.yaml`` (``--robot-seed 7`` does this itself).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import yaml

from bee_control.authority import TorqueMargins, torque_margins
from bee_control.mapper import MapperParams, carrier_peak
from bee_common.schema import field_info, from_mapping, param, to_mapping
from bee_sim.actuation import ActuatorCalibration, drive_for_wrench
from bee_sim.plant import RobotParams
from bee_sim.robot_file import RobotPreset, load_preset


@dataclasses.dataclass(frozen=True)
class FamilySpreads:
    """Standard deviations (normal draws) of a build around the base robot. E unless noted."""
    mass_frac: float = param(0.04, 0.0, 0.5, "", "relative mass spread (glue, shims, wire stubs)")
    inertia_frac: float = param(0.08, 0.0, 0.5, "", "relative spread of each principal inertia")
    drag_frac: float = param(0.15, 0.0, 0.5, "", "relative spread of the wing drag b_w (R: xi 2.0-2.5 1/s)")
    gain_error_frac: float = param(0.04, 0.0, 0.5, "", "per-wing actuator gain error (roll offset)")
    resonance_error_hz: float = param(1.5, 0.0, 20.0, "Hz", "per-wing resonance error")
    damping_ratio_error: float = param(0.02, 0.0, 0.1, "", "per-wing damping-ratio error (thrust lag)")
    lag_error_s: float = param(1.0e-4, 0.0, 1e-3, "s", "per-wing piezo lag spread (around the base's)")
    stroke_offset_error_rad: float = param(0.015, 0.0, 0.2, "rad", "per-wing mean-stroke offset (pitch offset)")
    drag_asymmetry_error: float = param(0.015, 0.0, 0.2, "", "per-wing half-stroke asymmetry (yaw offset)")
    lift_coeff_error_frac: float = param(0.05, 0.0, 0.3, "", "lift coefficient error (thrust offset)")
    thrust_misalignment_rad: float = param(0.04, 0.0, 0.3, "rad", "eps_i, eps_j spread (P: ~0.1-0.2 rad, sec. 3.3, "
                                           "6.1; the main source of torque offsets here: eps m g h_w)")
    torque_noise_frac: float = param(0.3, 0.0, 2.0, "", "relative spread of the torque noise level")


def _clip(name: str, value):
    f = {f.name: f for f in dataclasses.fields(RobotParams)}[name]
    md = field_info(f)
    lo = -math.inf if md["lo"] is None else md["lo"]
    hi = math.inf if md["hi"] is None else md["hi"]
    if isinstance(value, (tuple, list, np.ndarray)):
        return tuple(float(min(hi, max(lo, v))) for v in value)
    return float(min(hi, max(lo, value)))


def family_robot(base: RobotParams, spreads: FamilySpreads, seed: int) -> RobotParams:
    """The build of ``seed``: every true property of ``base`` perturbed by its spread (seeded)."""
    rng = np.random.default_rng([20261216, int(seed)])
    b, s = base, spreads
    n2 = lambda sd: rng.normal(0.0, sd, size=2)  # noqa: E731
    ch = dict(
        mass_kg=b.mass_kg * (1.0 + rng.normal(0.0, s.mass_frac)),
        inertia_kgm2=np.asarray(b.inertia_kgm2) * (1.0 + rng.normal(0.0, s.inertia_frac, size=3)),
        drag_coeff_nspm=b.drag_coeff_nspm * (1.0 + rng.normal(0.0, s.drag_frac)),
        gain_error_frac=n2(s.gain_error_frac),
        resonance_error_hz=n2(s.resonance_error_hz),
        damping_ratio_error=n2(s.damping_ratio_error),
        lag_error_s=np.maximum(0.0, np.asarray(b.lag_error_s) + n2(s.lag_error_s)),
        stroke_offset_error_rad=n2(s.stroke_offset_error_rad),
        drag_asymmetry_error=n2(s.drag_asymmetry_error),
        lift_coeff_error_frac=rng.normal(0.0, s.lift_coeff_error_frac),
        thrust_misalignment_error_rad=n2(s.thrust_misalignment_rad),
        torque_noise_n_m=np.asarray(b.torque_noise_n_m) * max(0.1, 1.0 + rng.normal(0.0, s.torque_noise_frac)),
    )
    return dataclasses.replace(b, **{k: _clip(k, v) for k, v in ch.items()})


def true_feasible(cal: ActuatorCalibration, limits: MapperParams, thrust_n: float):
    """Feasibility of a TRUE wrench (thrust, tau) with the true calibration and the drive's hard limits
    (the mapper's amplitude, bias, split limits and the rail: bee_control.mapper.DriveMapper._limit)."""
    def feasible(tau: tuple) -> bool:
        try:
            a_l, a_r, bias, split = drive_for_wrench(cal, thrust_n, *tau)
        except ValueError:
            return False
        if max(a_l, a_r) > limits.max_amplitude_v or abs(bias) > limits.max_bias_v or abs(split) > limits.max_split:
            return False
        head = min(cal.v_mid_v + bias, cal.v_rail_v - cal.v_mid_v - bias) / carrier_peak(split)
        return max(a_l, a_r) <= head
    return feasible


def true_margins(robot: RobotParams, limits: MapperParams) -> TorqueMargins:
    """The TRUE torque authority at hover: true weight, zero net true torque, the true calibration.
    ``offset_n_m`` is reported as zero (the true net torque); margins are in true torque."""
    cal = robot.true_calibration()
    return torque_margins(true_feasible(cal, limits, robot.mass_kg * robot.gravity_mps2), (0.0, 0.0, 0.0),
                          detail="true weight with zero net torque, true calibration")


def preset_document(preset: RobotPreset) -> dict:
    """The ROS parameter document of a preset (as config/robot.yaml)."""
    def plain(d):
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
    doc = {"plant_simulator": {"ros__parameters": {"robot": plain(to_mapping(preset.robot)),
                                                   "wall": plain(to_mapping(preset.wall)),
                                                   "floor": plain(to_mapping(preset.floor))}}}
    if preset.mocap_overrides:
        doc["mocap_emulator"] = {"ros__parameters": {"mocap": dict(preset.mocap_overrides)}}
    return doc


def load_spreads(path: str | Path) -> FamilySpreads:
    doc = yaml.safe_load(Path(path).read_text())
    return from_mapping(FamilySpreads, doc["family"]["spreads"], prefix="family.spreads.")


def family_preset(seed: int, base_path: str | Path, spreads_path: str | Path) -> RobotPreset:
    base = load_preset(base_path)
    return dataclasses.replace(base, robot=family_robot(base.robot, load_spreads(spreads_path), seed))


def write_family_preset(seed: int, out: str | Path, base_path: str | Path, spreads_path: str | Path) -> RobotPreset:
    preset = family_preset(seed, base_path, spreads_path)
    text = (f"# Robot of the family, seed {seed}: {base_path} perturbed by {spreads_path}\n"
            f"# (python -m bee_sim.robot_family --seed {seed}). Generated, do not edit.\n")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(text + yaml.safe_dump(preset_document(preset), sort_keys=False))
    return preset


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bee_sim.robot_family", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--out", required=True, help="preset file to write")
    ap.add_argument("--base", default="config/robot.yaml")
    ap.add_argument("--spreads", default="config/robots/family.yaml")
    args = ap.parse_args(argv)
    try:
        write_family_preset(args.seed, args.out, args.base, args.spreads)
    except (ValueError, OSError, KeyError) as exc:
        print(f"robot_family: {exc}", file=sys.stderr)
        return 2
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
