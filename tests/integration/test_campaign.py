"""The main job end to end: ./bee perch through the real multi-process graph, stopped and resumed."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import time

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


def _perch_keeping_progress_before(args, ros_env, record_dir, timeout_s=900):
    """_perch, and progress.json as it was when ``record_dir`` appeared (the recorder opens an attempt's record
    after the last save before it; the next save follows the ILC server's answer, seconds of flight later)."""
    env = dict(os.environ)
    env.update(ros_env)
    progress = record_dir.parents[2] / "progress.json"
    proc = subprocess.Popen([str(ROOT / "bee"), "perch", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=ROOT)
    try:
        wait_for(record_dir.exists, timeout_s, f"{record_dir} opened", poll_s=0.02)
        before = progress.read_bytes()
        stdout, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), before


def _lost_answer_is_adopted(out, short, ros_env, progress_before: bytes) -> None:
    """The campaign died after the ILC server committed iteration 1 from iter00/attempt01 and before it noted
    that in progress.json (made through the real files: progress.json put back to what it was while that attempt
    flew; the record and the server's ILC state are those it left). --resume asks the server again, which answers
    from its committed state: the campaign adopts iteration 1 and notes the attempt as the first run did,
    nothing flown again (no record set aside, none added) and nothing computed again (ILC state byte-identical)."""
    noted = json.loads((out / "progress.json").read_text())
    ilc = _digests(out / "ilc_state")
    records = sorted(p.relative_to(out) for p in (out / "flights").rglob("*") if p.is_dir())
    (out / "progress.json").write_bytes(progress_before)
    lost = json.loads(progress_before)
    assert lost["iteration"] == 0 and lost["attempts"] == [] and lost["trim_done"], lost
    t0 = time.monotonic()
    r = _perch(["--resume", str(out), "--max-iterations", "0", *short], ros_env)
    up = [ln for ln in r.stdout.splitlines() if ln.startswith("graph up in")]
    print(f"the lost answer adopted in {time.monotonic() - t0:.1f} s (./bee perch --resume, no flight; {up})")
    assert r.returncode == 1 and "no success within 0 iterations" in r.stdout, r.stdout[-3000:] + r.stderr[-3000:]
    assert "iter00/attempt01: the ILC server committed iteration 1 from this attempt's record" in r.stdout, r.stdout
    assert _digests(out / "ilc_state") == ilc                      # not recomputed: index.json and ud_0001 as left
    assert sorted(p.relative_to(out) for p in (out / "flights").rglob("*") if p.is_dir()) == records  # not re-flown
    resumed = json.loads((out / "progress.json").read_text())
    index = json.loads((out / "ilc_state" / "index.json").read_text())
    committed = index["entries"][-1]
    assert resumed["iteration"] == committed["result_iteration"] == 1      # the server's committed iteration
    assert committed["u_d_sha256"] == hashlib.sha256((out / "ilc_state" / "ud_0001.npz").read_bytes()).hexdigest()
    (a,), (b,) = noted["attempts"], resumed["attempts"]
    assert b["ilc_reason"] == f"answered before (ILC state attempt 1, flown with iteration 0), not computed " \
                              f"again: {a['ilc_reason']}", (a["ilc_reason"], b["ilc_reason"])
    # as text (NaN, e.g. a contact speed without contact, never equals itself)
    same = lambda d, drop: json.dumps({k: v for k, v in d.items() if k not in drop}, sort_keys=True)  # noqa: E731
    assert same(b, ("ilc_reason", "end_wall_clock_s")) == same(a, ("ilc_reason", "end_wall_clock_s"))  # outcome,
    assert same(resumed, ("attempts",)) == same(noted, ("attempts",))    # |delta|, its RMS, ...: as first noted


def _digests(d) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir()) if p.is_file()}


def _killed_mid_attempt(out, short, ros_env) -> None:
    """--resume, then kill -9 the plant simulator during iteration 1's first attempt: one line naming it, no
    traceback; progress.json and the ILC state are byte-identical to what the last completed flight left."""
    progress, ilc = (out / "progress.json").read_bytes(), _digests(out / "ilc_state")
    env = dict(os.environ)
    env.update(ros_env)
    # normal scheduling for this graph: under SCHED_FIFO at ~2.4x real time a loaded machine starved this test's
    # poll past the attempt's end once, and the kill then missed the flight it is about
    env["BEE_FIFO"] = "0"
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
    first, progress_before = _perch_keeping_progress_before(["--out", str(out), "--max-iterations", "0", *short],
                                                            ros_env, out / "flights" / "iter00" / "attempt01")
    assert first.returncode == 1, first.stdout[-3000:] + first.stderr[-3000:]
    assert "no success within 0 iterations" in first.stdout
    first_stdout = first.stdout
    progress = json.loads((out / "progress.json").read_text())
    print("iteration 0:", [(a.get("closest_x_m"), a.get("delta_norm")) for a in progress["attempts"]])
    flown = [(a["iteration"], a["outcome"]) for a in progress["attempts"]]
    assert flown == [(0, "crashed")], flown                 # iteration 0 falls short of the wall
    assert progress["iteration"] == 1                       # the estimate in force after one update
    # 2. the ILC server's answer to that attempt lost (the campaign died before noting it): --resume adopts it
    _lost_answer_is_adopted(out, short, ros_env, progress_before)
    # 3. a node killed during iteration 1's attempt stops the campaign, naming it
    ud_1 = np.load(out / "ilc_state" / "ud_0001.npz")["u_d"]
    _killed_mid_attempt(out, short, ros_env)
    # 4. --resume continues from the saved ILC state (never resets) until it perches; the attempt cut short is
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
    # 5. every attempt's record is a readable bag with every lockstep window recorded once
    for a in attempts:
        bag = open_bag(a["record_path"])
        counts = bag.counts()
        for topic in ("/bee/mocap/pose", "/bee/truth/odom", "/bee/flight/event", "/bee/ilc/feedforward"):
            assert counts.get(topic, 0) > 0, (a["record_path"], topic)
        windows = {counts[t] for t in LOCKSTEP_TOPICS}
        assert len(windows) == 1, (a["record_path"], {t: counts[t] for t in LOCKSTEP_TOPICS})
        assert counts["/bee/control/state"] == 2 * windows.pop()     # 500 Hz in 4 ms windows
    # 6. open-loop trimming (sec. 5.2) found the default robot's roll/pitch offsets (Plant.true_offsets)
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
