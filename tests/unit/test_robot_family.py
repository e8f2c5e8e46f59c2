"""Robot presets (bee_sim.robot_file) and the robot family (bee_sim.robot_family)."""
import dataclasses
import pathlib

import numpy as np
import pytest

from bee_sim.mocap_emulator import MocapEmulator, MocapParams
from bee_sim.plant import RobotParams
from bee_sim.robot_family import (FamilySpreads, family_robot, load_spreads, preset_document, write_family_preset)
from bee_sim.robot_file import load_preset, preset_from_mapping

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_default_preset_is_todays_robot():
    assert load_preset(ROOT / "config" / "robots" / "default.yaml") == load_preset(ROOT / "config" / "robot.yaml")
    assert load_preset(ROOT / "config" / "robots" / "default.yaml").robot == RobotParams()


def test_paper_preset_loads_with_its_mocap_truth():
    pre = load_preset(ROOT / "config" / "robots" / "paper.yaml")
    mp = pre.mocap({})
    assert 0.0 < mp.unmodelled_latency_s <= mp.latency_s
    assert pre.robot.tether_stiffness_npm > 0.0 and any(pre.robot.force_noise_n)


def test_unknown_mocap_key_in_a_preset_is_refused_naming_it():
    doc = {"plant_simulator": {"ros__parameters": {"robot": {}}},
           "mocap_emulator": {"ros__parameters": {"mocap": {"latency_sx": 0.001}}}}
    with pytest.raises(ValueError, match="latency_sx"):
        preset_from_mapping(doc)


def test_unmodelled_latency_stamps_the_pose_later_than_it_was_taken():
    emu = MocapEmulator(MocapParams(latency_s=3e-3, unmodelled_latency_s=1e-3, dropout_prob=0.0, outlier_prob=0.0),
                        np.random.default_rng(0))
    s = emu.capture(0.01, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), False)
    assert s.capture_time_s == pytest.approx(0.011) and s.delivery_time_s == pytest.approx(0.013)
    with pytest.raises(ValueError, match="unmodelled_latency_s"):
        from bee_common.schema import from_mapping
        from_mapping(MocapParams, {"latency_s": 1e-3, "unmodelled_latency_s": 2e-3})


def test_a_seed_is_one_build_and_the_spreads_are_the_documented_ones():
    base, sp = RobotParams(), load_spreads(ROOT / "config" / "robots" / "family.yaml")
    assert family_robot(base, sp, 4) == family_robot(base, sp, 4)
    assert family_robot(base, sp, 4) != family_robot(base, sp, 5)
    eps = np.array([family_robot(base, sp, k).thrust_misalignment_error_rad for k in range(300)])
    # 600 normal draws: the sample std is within ~3 % of the spread (5 sigma: 15 %)
    assert np.std(eps) == pytest.approx(sp.thrust_misalignment_rad, rel=0.15)
    assert abs(np.mean(eps)) < 5 * sp.thrust_misalignment_rad / np.sqrt(eps.size)
    zero = dataclasses.replace(sp, **{f.name: 0.0 for f in dataclasses.fields(FamilySpreads)})
    flat = family_robot(base, zero, 9)
    assert flat.thrust_misalignment_error_rad == (0.0, 0.0) and flat.mass_kg == base.mass_kg


def test_written_family_preset_reads_back_as_the_same_robot(tmp_path):
    out = tmp_path / "r.yaml"
    pre = write_family_preset(11, out, ROOT / "config" / "robots" / "paper.yaml",
                              ROOT / "config" / "robots" / "family.yaml")
    back = load_preset(out)
    assert back.robot == pre.robot and back.mocap_overrides == pre.mocap_overrides
    assert "plant_simulator" in preset_document(pre)
