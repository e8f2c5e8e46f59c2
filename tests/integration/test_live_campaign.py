"""./bee perch --live against a running rehearsal graph (config/graphs/sim_rehearsal.yaml): the campaign
uses no simulator service or event; the operator hook puts the simulated robot on its stand; outcomes come
from mocap alone and are checked here against the simulator's own events in the same records."""
from __future__ import annotations

import json
import os
import re
import subprocess

import numpy as np
import pytest
from conftest import ROOT, _all_procs, _kill

from bee_ilc import flight_data

HOOK = "python3 -m bee_sim.rehearsal_operator"


# a rehearsal's flights depend on the wall clock (time on the stand, the campaign's pose stream), so its
# learning differs run to run: perched at 2-5 before pacing, at 5, 6, 7 and once not within 8 (a starved
# campaign, 400-800 poses lost per attempt) in this session's runs; 12 is the second bound (sec. 5.6:
# the paper's robot perched at iteration 8)
MAX_ITERATIONS = 12


@pytest.mark.graph
def test_live_campaign_learns_and_perches_judged_like_the_simulator_on_the_rehearsal_graph(ros_env, tmp_path):
    """A run to the perch (issue 13, 'done when'): one open-loop and one closed-loop trimming flight,
    then attempts with the ILC between them until the robot perches (iteration 2-5: 65-79 s of test at
    load 5-10 on the shared 2-core machine; at most MAX_ITERATIONS). Checked: the live machinery end to
    end, every mocap outcome against the simulator's events in the same record, and the mocap-derived
    truncation the ILC learned from against the simulator's contact."""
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
                            "--out", str(out), "--max-iterations", str(MAX_ITERATIONS),
                            "--set", "campaign.open_loop_trim_flights=1", "--set", "campaign.trim_flights_max=1",
                            "--set", "campaign.trim_flights_min=1"],
                           capture_output=True, text=True, timeout=1500, env=env, cwd=ROOT)
    finally:
        _kill(graph, grace_s=15.0)
    print(r.stdout[-4000:])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:] + (tmp_path / "graph.log").read_text()[-3000:]
    assert "SUCCESS" in r.stdout, r.stdout[-3000:]
    # paced as the real robot (sim.max_real_time_factor 1): a flight's sim time at most its wall time, plus the
    # one window (4 ms) the simulator may run ahead of the cap, plus the log's rounding to 0.01
    paced = re.findall(r"ended: .*\(([0-9.]+) s sim, real-time factor ([0-9.]+)\)", (tmp_path / "graph.log").read_text())
    assert paced and all(float(f) <= 1.0 + 0.004 / float(t) + 0.005 for t, f in paced), paced
    summary = json.loads((out / "summary.json").read_text())
    attempts = summary["attempts"]
    assert summary["trim"] and summary["open_loop_trim"]       # trimming flew (open loop, then closed loop)
    assert attempts[-1]["perched"] and not any(a["perched"] for a in attempts[:-1])
    assert attempts[-1]["iteration"] >= 1                       # perched on what the ILC server learned
    for a in attempts:
        assert a["outcome_source"] == "mocap" and a["mocap_outcome"] == a["outcome"] and a["mocap_evidence"]
        rec = flight_data.read_flight(a["record_path"])
        sim = [e for e in rec.events if e.source == "plant_simulator"]
        if not sim:     # the simulator reports contacts and the end; its ARMED came before the record opened
            assert a["outcome"] == "aborted", (a["record_path"], a["outcome"], a["mocap_evidence"])
            continue    # an attempt that never reached a surface (e.g. stopped before the perch): nothing to compare
        # a rehearsal: the simulator's events are in the record ...
        sim_perched = any(e.kind == "perched" for e in sim)
        assert a["perched"] == sim_perched, (a["record_path"], a["mocap_evidence"],
                                             [(e.kind, e.reason) for e in sim])
        # ... and the campaign closed every flight itself (ARMED / ENDED of its own)
        assert {e.kind for e in rec.events if e.source == "campaign"} >= {"armed"}
        # ... on the graph's clock, as every event in the record (sim time here; not the campaign's wall clock)
        span = (rec.mocap_t_s.min(), rec.mocap_t_s.max())       # within the poses' span, widened by its length
        width = span[1] - span[0]
        assert all(span[0] - width <= e.t_s <= span[1] + width for e in rec.events), (
            a["record_path"], span, [(e.source, e.kind, e.t_s) for e in rec.events])
        _check_mocap_truncation(rec, a["record_path"], a["mocap_poses_lost"])


def _check_mocap_truncation(rec, path: str, poses_lost: int) -> None:
    """The ILC's truncation on a real robot: the campaign's CONTACT event (first pose at the wall or the
    floor, from mocap alone) against the simulator's first wall/floor event in the same record.

    Tolerance: the classifier's own bounds. Late by one sample spacing; early by its steady-approach
    bound (surface_time_tolerance_s: 8 sigma of reach / speed + one spacing) widened by one lockstep
    window (sim.window_steps x sim.dt_s = 4 ms: the simulator stamps its events at the end of the window
    in which the contact step fell, not at the step) -- or, for an approach that slowed after the sample
    (a robot rotating into the wall), the true gap there within surface_gap_bound_m."""
    import yaml

    from bee_experiments.experiments import live_judgement
    from bee_experiments.mocap_outcome import classify, surface_gap_bound_m, surface_time_tolerance_s
    sim_doc = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())["plant_simulator"]["ros__parameters"]["sim"]
    window_s = sim_doc["window_steps"] * sim_doc["dt_s"]
    sim = [e for e in rec.events if e.source == "plant_simulator" and e.kind in flight_data.TERMINAL_KINDS]
    mocap = [e for e in rec.events if e.source == "campaign" and e.kind == "contact"]
    if not sim:
        return
    assert len(mocap) == 1 and mocap[0].reason.startswith("mocap: "), (path, [(e.kind, e.source) for e in rec.events])
    geom, noise = live_judgement("config/robot.yaml", 0.104)
    m = classify(rec.mocap_t_s, rec.mocap_pos, rec.mocap_quat, geom, noise)
    # the campaign judged the poses it received; the record holds the same stream unless the campaign's
    # process was starved past its reader's depth (then it says how many it lacked, and its mark, a recorded
    # pose's stamp, is from a gappy stream: the bounds below are the classifier's on a complete one; the CI
    # machine keeps up, one loaded to 20-50 by other work did not)
    assert poses_lost is not None, path
    assert np.min(np.abs(rec.mocap_t_s - mocap[0].t_s)) < 1e-6, (path, mocap[0].t_s)
    if poses_lost:
        return
    assert abs(mocap[0].t_s - m.t_surface_s) <= noise.period_s + 1e-6, (path, mocap[0].t_s, m.t_surface_s)
    early, late = surface_time_tolerance_s(m)
    dt = mocap[0].t_s - sim[0].t_s
    sim_wall = sim[0].kind in ("contact", "bounced", "perched")
    if m.surface == "wall" and not sim_wall:
        # a near miss read as a touch: allowed only within the classifier's resolution (the true gap
        # within the band a touch is read in: 8 sigma of reach + speed x spacing) and before the
        # simulator's floor event (the window then ends at the closest approach: early, the safe side)
        t_true, gap_true = _true_gap_m(rec, geom)
        assert gap_true.min() <= surface_gap_bound_m(m), (path, m.evidence())
        assert dt < 0, (path, dt)
        return
    assert (m.surface == "wall") == sim_wall, (path, m.surface, sim[0].kind, m.evidence())
    assert dt <= late + 1e-6, (path, sim[0].kind, dt, late, m.evidence())
    if dt < -early - window_s - 1e-6 and m.surface == "wall":
        t_true, gap_true = _true_gap_m(rec, geom)       # linear between truth samples: over, not under, a
        gap_there = float(np.interp(mocap[0].t_s, t_true, gap_true))   # convex approach's gap
        assert gap_there <= surface_gap_bound_m(m), (path, dt, early, gap_there, m.evidence())
    else:
        assert -early - window_s - 1e-6 <= dt, (path, sim[0].kind, dt, early, late, m.evidence())
    # the ILC server (server.ignored_event_sources: plant_simulator) truncates there
    live = flight_data.without_event_sources(rec, ["plant_simulator"])
    assert flight_data.usable_end_s(live) <= mocap[0].t_s + 1e-9


def _true_gap_m(rec, geom):
    """(t, gap): the true gap of the contact point nearest the wall at each of the simulator's
    /bee/truth/odom samples in the record."""
    from bee_common.rotations import rotations_from_quats
    r = rotations_from_quats(rec.truth_quat)
    pts = np.vstack([geom.pads_m, geom.body_points_m])
    reach = rec.truth_pos[:, 0] + np.max(np.einsum("nj,kj->nk", r[:, 0, :], pts), axis=1)
    return np.asarray(rec.truth_t_s, float), geom.wall_x_m - reach
