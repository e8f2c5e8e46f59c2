"""A robot without the torque authority to hover is refused with the diagnosis after open-loop
trimming, before any closed-loop flight (issue 14), through the real graph (./bee perch)."""
from __future__ import annotations

import json
import os
import re
import subprocess

import pytest
import yaml

from conftest import ROOT, true_offsets


@pytest.mark.graph
def test_robot_without_pitch_authority_is_refused_before_closed_loop(ros_env, tmp_path):
    doc = yaml.safe_load((ROOT / "config" / "robot.yaml").read_text())
    # thrust tilted 0.06 rad forward: +0.6 uNm pitch offset, 0.1 uNm of +pitch left at the hover amplitude
    doc["plant_simulator"]["ros__parameters"]["robot"]["thrust_misalignment_error_rad"] = [-0.06, -0.03]
    robot = tmp_path / "weak.yaml"
    robot.write_text(yaml.safe_dump(doc))
    out_dir = tmp_path / "perch"
    env = dict(os.environ)
    env.update(ros_env)
    out = subprocess.run([str(ROOT / "bee"), "perch", "--robot", str(robot), "--out", str(out_dir),
                          "--set", "campaign.open_loop_trim_flights=2"], capture_output=True, text=True,
                         timeout=600, env=env, cwd=ROOT)
    text = out.stdout + out.stderr
    assert out.returncode == 1, text[-3000:]
    # the refusal names the measured pitch offset: the robot's true one (Plant.true_offsets, about +0.6 uNm)
    # within 0.1 uNm, half the 0.2 uNm margin the verdict needs, so the measurement error cannot flip it
    m = re.search(r"refused after open-loop trimming \(measured offsets\): pitch offset ([+-][0-9.]+) uNm", text)
    assert m, text[-3000:]
    assert abs(float(m.group(1)) * 1e-6 - true_offsets(robot).torque_offset_n_m[1]) < 0.1e-6, m.group(0)
    assert "authority" in text and "at the hover amplitude" in text
    progress = json.loads((out_dir / "progress.json").read_text())
    assert progress["open_loop_flown"] == 2
    assert progress["trim_records"] == [] and progress["attempts"] == []     # no closed-loop flight
    assert not list((out_dir / "flights").glob("trim/flight*"))


@pytest.mark.graph
def test_robot_that_hovers_but_cannot_fly_the_perchs_approach_is_refused_the_perch(ros_env, tmp_path):
    """A build with a positive pitch offset keeps enough torque to hover (0.39 uNm, the check needs 0.20) but not the
    +pitch torque the reference's approach needs against the wing drag (bee_control.authority: about half of its
    0.7 uNm): ./bee perch trims it, then refuses the perch with that diagnosis before any attempt."""
    doc = yaml.safe_load((ROOT / "config" / "robot.yaml").read_text())
    # thrust tilted 0.03 rad forward instead of 0.04 back: about +0.31 uNm pitch offset (Plant.true_offsets)
    doc["plant_simulator"]["ros__parameters"]["robot"]["thrust_misalignment_error_rad"] = [-0.03, -0.03]
    robot = tmp_path / "nose_heavy.yaml"
    robot.write_text(yaml.safe_dump(doc))
    assert 0.25e-6 < true_offsets(robot).torque_offset_n_m[1] < 0.37e-6
    out_dir = tmp_path / "perch"
    env = dict(os.environ)
    env.update(ros_env)
    out = subprocess.run([str(ROOT / "bee"), "perch", "--robot", str(robot), "--out", str(out_dir),
                          "--set", "campaign.open_loop_trim_flights=2", "--set", "campaign.trim_flights_max=1",
                          "--set", "campaign.trim_flights_min=1", "--set", "campaign.trim_flight_s=1.5"],
                         capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    text = out.stdout + out.stderr
    assert out.returncode == 1, text[-3000:]
    assert "torque authority after open-loop trimming" in text, text[-3000:]      # the hover check passed
    m = re.search(r"perch refused after trimming \(trimmed estimates\): the perch needs ([0-9.]+) uNm of \+pitch "
                  r"torque .* the drive gives ([0-9.]+) uNm there \(([0-9]+) %", text)
    assert m, text[-3000:]
    # the need is the reference's (0.6-0.8 uNm at its top speed); with 0.1 uNm of estimate error the share stays
    # well below the 75 % the campaign needs (0.49 with the true offsets)
    assert 0.6 <= float(m.group(1)) <= 0.8 and int(m.group(3)) < 70, m.group(0)
    progress = json.loads((out_dir / "progress.json").read_text())
    assert len(progress["trim_records"]) == 1 and progress["attempts"] == []        # trimmed, no perch flown
