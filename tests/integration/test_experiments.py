"""The lab's experiments as users run them (./bee track | trim), and the ILC server's refusals."""
from __future__ import annotations

import pytest
import json
import shutil
import subprocess

import numpy as np

from conftest import ROOT, true_offsets, wait_for

pytestmark = pytest.mark.graph   # every test here starts node processes over DDS


def _bee(args, env, timeout_s=900):
    out = subprocess.run([str(ROOT / "bee"), *args], capture_output=True, text=True, timeout=timeout_s,
                         env=env, cwd=ROOT)
    return out


def _env(ros_env):
    import os
    e = dict(os.environ)
    e.update(ros_env)
    return e


def test_track_single_loop_beats_cascaded(ros_env, tmp_path):
    out = _bee(["track", "--out", str(tmp_path / "track"), "--set", "campaign.track_flights=1"], _env(ros_env))
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    d = json.loads((tmp_path / "track" / "summary.json").read_text())
    single = np.array(d["controllers"]["single"]["rms_error_m"])
    cascaded = np.array(d["controllers"]["cascaded"]["rms_error_m"])
    print("track RMS single", single * 1e3, "mm; cascaded", cascaded * 1e3, "mm")
    # the trajectory moves in X and Z: there the single loop (jerk/snap feedforward) must be better;
    # in Y (reference constant) both hold the hover noise level, equal within a few percent
    assert single[0] < cascaded[0] and single[2] < cascaded[2]
    assert single[1] <= 1.05 * cascaded[1]
    assert (tmp_path / "track" / "track.png").stat().st_size > 10_000


def test_trimming_flights_converge_and_error_falls(ros_env, tmp_path):
    out = _bee(["trim", "--out", str(tmp_path / "trim"), "--set", "campaign.trim_flights_max=3",
                "--set", "campaign.controllers=single_loop"], _env(ros_env))
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    d = json.loads((tmp_path / "trim" / "summary.json").read_text())
    flights = d["trim"]["flights"]
    assert len(flights) == 3
    rms = [f["rms_error_norm_m"] for f in flights]
    print("trim RMS per flight [mm]:", [round(r * 1e3, 2) for r in rms])
    assert rms[-1] < rms[0]
    # the estimates move from the 0.2 uNm-off open-loop trim towards the robot's true offsets
    # (Plant.true_offsets of config/robot.yaml) and settle: the last flight moves them least
    moves = [abs(f["tau_o_y_end_nm"] - f["tau_o_y_start_nm"]) for f in flights]
    assert moves[-1] < moves[0]
    assert abs(flights[-1]["tau_o_y_end_nm"] - true_offsets().torque_offset_nm[1]) < 0.05e-6


def test_ilc_server_refuses_bad_records_and_keeps_its_state(launch, rclpy_node, tmp_path):
    from bee_msgs.srv import ComputeFeedforward
    root = tmp_path / "flights"
    (root / "empty").mkdir(parents=True)
    outside = tmp_path / "outside"
    outside.mkdir()
    (root / "link").symlink_to(outside)
    truncated = root / "truncated"
    truncated.mkdir()
    (truncated / "truncated_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    (root / "zero").mkdir()
    (root / "zero" / "zero_0.mcap").write_bytes(b"")
    (outside / "stolen_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    (root / "filelink").mkdir()
    (root / "filelink" / "filelink_0.mcap").symlink_to(outside / "stolen_0.mcap")
    from bee_record.bag import BagWriter, qos_profile_dict
    hi = bytes.fromhex("00010000" "03000000" "68690000")           # std_msgs/String "hi" in CDR
    for name, topic in (("wrong_topics", "/chatter"), ("wrong_types", "/bee/drive")):
        with BagWriter(root / name) as w:                            # complete, valid bags
            w.add_topic(topic, "std_msgs/msg/String", [qos_profile_dict()])
            w.write(topic, hi, 10, 10)
    state = tmp_path / "ilc_state"
    node = launch("bee_ilc", "ilc_server_node", "--ros-args", "--params-file", str(ROOT / "config" / "ilc.yaml"),
                  "-p", f"server.flights_root:={root}", "-p", f"server.state_dir:={state}",
                  "-p", f"server.reference_path:={ROOT / 'config' / 'perch_reference.npz'}")
    cli = rclpy_node.create_client(ComputeFeedforward, "/bee/ilc/compute_feedforward")
    wait_for(cli.service_is_ready, 60, "ILC service", spin=rclpy_node.spin_once)
    index = state / "index.json"
    wait_for(index.exists, 10, "ILC state index")
    before = index.read_bytes()
    cases = {"../outside": "'..'", str(outside): "outside the flights root", "link": "outside the flights root",
             "missing": "does not exist", "empty": "record refused", "truncated": "record refused",
             "empty/../../outside": "'..'", str(root / ".." / "outside"): "'..'",
             "filelink": "links outside the flights root", "zero": "record refused",
             "wrong_topics": "record refused", "wrong_types": "record refused"}
    for path, expect in cases.items():
        fut = cli.call_async(ComputeFeedforward.Request(record_path=path))
        wait_for(fut.done, 30, f"answer for {path}", spin=rclpy_node.spin_once)
        r = fut.result()
        assert not r.accepted, path
        assert expect in r.reason, (path, r.reason)
        assert r.iteration == 0
    assert index.read_bytes() == before
    assert node.proc.poll() is None
