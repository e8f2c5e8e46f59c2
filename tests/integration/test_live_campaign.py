"""./bee perch --live against a running rehearsal graph (config/graphs/sim_rehearsal.yaml): the campaign
uses no simulator service or event; the operator hook puts the simulated robot on its stand; outcomes come
from mocap alone and are checked here against the simulator's own events in the same records."""
from __future__ import annotations

import json
import os
import subprocess

import pytest
from conftest import ROOT, _all_procs, _kill

from bee_ilc import flight_data

HOOK = "python3 -m bee_sim.rehearsal_operator"


@pytest.mark.graph
def test_live_campaign_flies_learns_and_judges_like_the_simulator_on_the_rehearsal_graph(ros_env, tmp_path):
    """Kept short (iterations 0 and 1: ~4 min on the shared 2-core machine): perching takes 3-8
    iterations (a run to the perch: README, 'Rehearsal'); what is checked is the live machinery
    end to end and that every mocap outcome agrees with the simulator's events."""
    env = dict(os.environ)
    env.update(ros_env)
    lab = tmp_path / "lab"          # the running graph's own directories, not the campaign's
    sets = [f"flight_recorder.recorder.root={lab / 'flights'}", f"ilc_server.server.flights_root={lab / 'flights'}",
            f"ilc_server.server.state_dir={lab / 'ilc_state'}", f"controller.node.trim_file={lab / 'trim.yaml'}"]
    with open(tmp_path / "graph.log", "w") as log:
        graph = subprocess.Popen([str(ROOT / "bee"), "up", "config/graphs/sim_rehearsal.yaml",
                                  *[a for s in sets for a in ("--set", s)]], stdout=log, stderr=subprocess.STDOUT,
                                 env=env, cwd=ROOT, start_new_session=True)
    _all_procs.append(graph)
    out = tmp_path / "campaign"
    try:
        r = subprocess.run([str(ROOT / "bee"), "perch", "--live", "--yes", "--operator-hook", HOOK,
                            "--out", str(out), "--max-iterations", "1",
                            "--set", "campaign.open_loop_trim_flights=1", "--set", "campaign.trim_flights_max=1",
                            "--set", "campaign.trim_flights_min=1"],
                           capture_output=True, text=True, timeout=1500, env=env, cwd=ROOT)
    finally:
        _kill(graph, grace_s=15.0)
    print(r.stdout[-4000:])
    assert r.returncode in (0, 1), r.stdout[-3000:] + r.stderr[-3000:] + (tmp_path / "graph.log").read_text()[-3000:]
    assert "SUCCESS" in r.stdout or "no success within 1 iterations" in r.stdout, r.stdout[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    attempts = summary["attempts"]
    assert summary["trim"] and summary["open_loop_trim"]       # trimming flew (open loop, then closed loop)
    assert attempts and attempts[-1]["iteration"] == 1          # the ILC server learned between attempts
    for a in attempts:
        assert a["outcome_source"] == "mocap" and a["mocap_outcome"] == a["outcome"] and a["mocap_evidence"]
        rec = flight_data.read_flight(a["record_path"])
        sim = [e for e in rec.events if e.source == "plant_simulator"]
        assert sim, a["record_path"]          # a rehearsal: the simulator's events are in the record ...
        sim_perched = any(e.kind == "perched" for e in sim)
        assert a["perched"] == sim_perched, (a["record_path"], a["mocap_evidence"],
                                             [(e.kind, e.reason) for e in sim])
        # ... and the campaign closed every flight itself (ARMED / ENDED of its own)
        assert {e.kind for e in rec.events if e.source == "campaign"} >= {"armed"}
