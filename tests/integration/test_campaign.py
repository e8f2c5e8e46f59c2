"""The main job end to end: ./bee perch through the real multi-process graph, stopped and resumed."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess

import numpy as np

import pytest

from conftest import ROOT, true_offsets, wait_for

from bee_ilc import flight_data
from bee_record.bag_read import open_bag

pytestmark = pytest.mark.graph   # every test here starts node processes over DDS

LOCKSTEP_TOPICS = ("/bee/sim/tick", "/bee/sim/mocap_sync", "/bee/control/wrench", "/bee/drive")


def _perch(args, ros_env, timeout_s=900):
    env = dict(os.environ)
    env.update(ros_env)
    return subprocess.run([str(ROOT / "bee"), "perch", *args], capture_output=True, text=True,
                          timeout=timeout_s, env=env, cwd=ROOT)


def _descendant_running(pid: int, needle: bytes) -> int:
    """The pid of the process below ``pid`` (any depth) whose command line contains ``needle``, or 0."""
    children: dict[int, list[int]] = {}
    for d in (d for d in os.listdir("/proc") if d.isdigit()):
        try:
            stat = open(f"/proc/{d}/stat").read()
        except OSError:
            continue
        children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(d))
    todo = list(children.get(pid, []))
    while todo:
        p = todo.pop()
        try:
            if needle in open(f"/proc/{p}/cmdline", "rb").read():
                return p
        except OSError:
            continue
        todo += children.get(p, [])
    return 0


def _digests(d) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.is_file()}


def _killed_mid_attempt(out, short, ros_env) -> None:
    """--resume, then kill -9 the plant simulator during iteration 1's first attempt: one line naming it, no
    traceback; progress.json and the ILC state are byte-identical to what the last completed flight left."""
    progress, ilc = (out / "progress.json").read_bytes(), _digests(out / "ilc_state")
    env = dict(os.environ)
    env.update(ros_env)
    proc = subprocess.Popen([str(ROOT / "bee"), "perch", "--resume", str(out), *short], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        mcap = out / "flights" / "iter01" / "attempt01" / "attempt01_0.mcap"
        wait_for(lambda: mcap.exists() and mcap.stat().st_size > 150_000, 120, "iteration 1's attempt in flight",
                 poll_s=0.02)
        victim = _descendant_running(proc.pid, b"plant_simulator_node")
        assert victim, "no plant simulator below ./bee perch"
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1, stdout[-3000:] + stderr[-3000:]
    assert len(lines) == 1 and "required node 'plant_simulator' exited with code -9" in lines[0], lines
    assert f"./bee perch --resume {out}" in lines[0], lines
    assert "Traceback" not in stdout + stderr
    assert (out / "progress.json").read_bytes() == progress      # the cut-short attempt does not count
    assert _digests(out / "ilc_state") == ilc                     # nothing learnt, nothing changed
    assert open_bag(mcap.parent).counts().get("/bee/drive", 0) > 0    # the record up to the kill is readable


def test_shortened_campaign_stops_resumes_and_perches(ros_env, tmp_path):
    out = tmp_path / "campaign"
    short = ["--set", "campaign.trim_flights_max=1", "--set", "campaign.trim_flights_min=1"]
    # 1. a campaign allowed only iteration 0 (no feedforward): it falls short, learns once -> exit 1
    first = _perch(["--out", str(out), "--max-iterations", "0", *short], ros_env)
    assert first.returncode == 1, first.stdout[-3000:] + first.stderr[-3000:]
    assert "no success within 0 iterations" in first.stdout
    first_stdout = first.stdout
    progress = json.loads((out / "progress.json").read_text())
    print("iteration 0:", [(a.get("closest_x_m"), a.get("delta_norm")) for a in progress["attempts"]])
    flown = [(a["iteration"], a["outcome"]) for a in progress["attempts"]]
    assert flown == [(0, "crashed")], flown                 # iteration 0 falls short of the wall
    assert progress["iteration"] == 1                       # the estimate in force after one update
    # 2. a node killed during iteration 1's attempt stops the campaign, naming it
    ud_1 = np.load(out / "ilc_state" / "ud_0001.npz")["u_d"]
    _killed_mid_attempt(out, short, ros_env)
    # 3. --resume continues from the saved ILC state (never resets) until it perches; the attempt cut short is
    # flown again under its name (its partial record set aside) with exactly iteration 1's estimate
    second = _perch(["--resume", str(out), *short], ros_env)
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    assert "SUCCESS" in second.stdout and "wall-clock time" in second.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is True
    attempts = summary["attempts"]
    assert attempts[0]["iteration"] == 0
    assert attempts[1]["iteration"] == 1                    # resumed, not restarted
    assert attempts[1]["record_path"] == str(out / "flights" / "iter01" / "attempt01")
    assert (out / "flights" / "iter01" / "attempt01.interrupted").is_dir()
    from bee_msgs.msg import Feedforward
    from rclpy.serialization import deserialize_message
    ffs = [deserialize_message(m.data, Feedforward) for m in open_bag(attempts[1]["record_path"]).messages(
        ["/bee/ilc/feedforward"])]
    assert [f.iteration for f in ffs] == [1]
    assert np.array_equal(np.stack([ffs[0].thrust_mps2, ffs[0].tau_bar_radps2], axis=1), ud_1)
    assert attempts[-1]["outcome"] == "perched"
    assert len(attempts) <= 9
    ilc_index = json.loads((out / "ilc_state" / "index.json").read_text())
    # every failed attempt went to the ILC (accepted or discarded with a reason), the perch did not
    assert len(ilc_index["entries"]) == sum(a["outcome"] != "perched" for a in attempts)
    assert sum(e["accepted"] for e in ilc_index["entries"]) == summary["attempts"][-1]["iteration"]
    # 4. every attempt's record is a readable bag with every lockstep window recorded once
    for a in attempts:
        bag = open_bag(a["record_path"])
        counts = bag.counts()
        for topic in ("/bee/mocap/pose", "/bee/truth/odom", "/bee/flight/event", "/bee/ilc/feedforward"):
            assert counts.get(topic, 0) > 0, (a["record_path"], topic)
        windows = {counts[t] for t in LOCKSTEP_TOPICS}
        assert len(windows) == 1, (a["record_path"], {t: counts[t] for t in LOCKSTEP_TOPICS})
        assert counts["/bee/control/state"] == 2 * windows.pop()     # 500 Hz in 4 ms windows
    # 5. open-loop trimming (sec. 5.2) found the default robot's roll/pitch offsets (Plant.true_offsets)
    ol = summary["open_loop_trim"]
    assert [o["usable"] for o in ol] == [True, True, True], ol
    tau_o = true_offsets().torque_offset_n_m
    assert all(abs(ol[-1]["tau_o_hat_new_n_m"][k] - tau_o[k]) < 0.1e-6 for k in (0, 1)), (ol[-1], tau_o)
    # ... and reached the first closed-loop flight whole (SetMode.trim_tau_o_n_m and trim_t_o_mps2): its first
    # controller state carries the last open-loop flight's tau_o_hat and T_o_hat (not controller.yaml's initial)
    first = flight_data.read_flight(progress["trim_records"][0])
    assert [first.state_est[f"tau_o_{a}"][0] for a in "xyz"] == ol[-1]["tau_o_hat_new_n_m"]
    assert first.state_est["t_o"][0] == ol[-1]["thrust_offset_mps2"] != 0.0
    assert all(a["delta_rms"] for a in attempts if a["ilc_accepted"])
    # 6. the hover gate's threshold (bee_control.hover_gate) from the trimming flight reached every attempt
    # (SetMode.hover_gate_s_tau_radps): the controller's hover_ready event names the threshold the campaign said
    said = [ln for ln in (first_stdout + second.stdout).splitlines() if ln.startswith("hover gate: ")]
    assert said, first_stdout[-3000:]
    gate = float(said[-1].split()[3])
    assert gate >= 2.5                                   # never below controller.yaml's modes.s_tau_gate_radps
    for a in attempts:
        ready = flight_data.read_flight(a["record_path"]).first("hover_ready")
        assert ready is not None and f"(gate {gate:.2f})" in ready.reason, (a["record_path"], ready)
    for name in ("report.md", "perch_xz_paths.png", "perch_time_series.png", "trim_estimates.png"):
        assert (out / name).stat().st_size > 1000, name
