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
    single = np.array(d["controllers"]["single_loop"]["rms_error_m"])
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
    moves = [abs(f["tau_o_y_end_n_m"] - f["tau_o_y_start_n_m"]) for f in flights]
    assert moves[-1] < moves[0]
    assert abs(flights[-1]["tau_o_y_end_n_m"] - true_offsets().torque_offset_n_m[1]) < 0.05e-6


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


T0_S = 1.0          # synthetic flight: armed; hovers at the origin until the perch start
T_PERCH_S = 1.5     # perch start, reference time 0
ORIGIN_M = (0.0, 0.0, 0.08)


def _write_record(path, reference, *, sha: str, ff_samples: int, nan_poses: bool = False,
                  abort_at_s: float | None = None, ended: bool = True, traj_end_s: float | None = None,
                  outlier_at_s: float | None = None, ff_iteration: int = 0):
    """A perching attempt as the graph records it (mocap poses, controller states, events, the latched
    feedforward), flown along ``reference`` with a 2 mm Z error: learnable unless one defect is asked for."""
    import math
    from rclpy.serialization import serialize_message
    from bee_msgs.msg import ControllerState, Feedforward, FlightEvent
    from geometry_msgs.msg import PoseStamped
    from bee_record.bag import BagWriter, qos_profile_dict
    t_ref, s2 = reference.t_s, reference.state2d
    end = traj_end_s if traj_end_s is not None else float(t_ref[-1]) - 0.01
    stamp = lambda msg, t: (setattr(msg.header.stamp, "sec", int(t)),                  # noqa: E731
                            setattr(msg.header.stamp, "nanosec", int(round((t - int(t)) * 1e9))))
    msgs = []
    for k in range(int(round((T_PERCH_S + end - T0_S) / 0.002)) + 1):
        t = T0_S + k * 0.002
        tau = min(max(t - T_PERCH_S, 0.0), float(t_ref[-1]))
        x, z, th = (float(np.interp(tau, t_ref, s2[:, i])) for i in (0, 2, 4))
        dz = 0.002 * math.sin(math.pi * tau / 0.65) if t >= T_PERCH_S else 0.0
        p = PoseStamped()
        stamp(p, t)
        p.pose.position.x, p.pose.position.z = ORIGIN_M[0] + x, ORIGIN_M[2] + z + dz
        p.pose.orientation.y, p.pose.orientation.w = math.sin(-th / 2), math.cos(-th / 2)   # theta about -J
        if nan_poses and 1.7 <= t < 1.72:
            p.pose.position.x = math.nan
        if outlier_at_s is not None and abs(t - outlier_at_s) < 1e-3:
            p.pose.position.x += 0.005                # one frame 5 mm off (a marker swap / ghost)
        s = ControllerState(mode=4 if t >= T_PERCH_S else 3, ff_iteration=ff_iteration if t >= T_PERCH_S else 0)
        stamp(s, t)
        s.traj_time_s = (t - T_PERCH_S) if t >= T_PERCH_S else math.nan
        s.ref_position_m.x, s.ref_position_m.z = ORIGIN_M[0] + x, ORIGIN_M[2] + z
        msgs += [("/bee/mocap/pose", p, t), ("/bee/control/state", s, t)]
    events = [(FlightEvent.ARMED, T0_S, "plant_simulator", ""), (FlightEvent.PERCH_START, T_PERCH_S, "controller", ""),
              (FlightEvent.TRAJECTORY_DONE, T_PERCH_S + end, "controller", "")]
    if abort_at_s is not None:
        events.append((FlightEvent.ABORTED, abort_at_s, "drive_mapper", "watchdog: no command for 5 ms"))
    if ended:
        events.append((FlightEvent.ENDED, T_PERCH_S + end + 0.01, "plant_simulator", "timeout"))
    for kind, t, source, reason in events:
        e = FlightEvent(kind=kind, source=source, flight_id="f", reason=reason)
        stamp(e, t)
        msgs.append(("/bee/flight/event", e, t))
    ff = Feedforward(campaign="c", iteration=0, reference_sha256=sha, t0_s=0.0, dt_s=0.002,
                     thrust_mps2=[0.0] * ff_samples, tau_bar_radps2=[0.0] * ff_samples)
    msgs.append(("/bee/ilc/feedforward", ff, T0_S))
    types = {"/bee/mocap/pose": "geometry_msgs/msg/PoseStamped", "/bee/control/state": "bee_msgs/msg/ControllerState",
             "/bee/flight/event": "bee_msgs/msg/FlightEvent", "/bee/ilc/feedforward": "bee_msgs/msg/Feedforward"}
    with BagWriter(path) as w:
        for topic, type_name in types.items():
            w.add_topic(topic, type_name, [qos_profile_dict()])
        for topic, msg, t in sorted(msgs, key=lambda m: m[2]):
            w.write(topic, serialize_message(msg), int(t * 1e9), int(t * 1e9))


def test_ilc_server_refuses_records_it_cannot_learn_from_naming_why(launch, rclpy_node, tmp_path):
    """NaN poses, a record of another reference (hash, grid length, reference time), an aborted flight, one
    that never ended and one flown with another estimate than the server's are refused with the reason and the
    state unchanged; the same record without the defect is learnt from (so each refusal is for its defect)."""
    from bee_msgs.srv import ComputeFeedforward
    from bee_ilc.ilc_state import sha256_file
    from bee_ilc.trajectory import load_reference
    ref_file = ROOT / "config" / "perch_reference.npz"
    reference, sha = load_reference(ref_file), sha256_file(ref_file)
    n = 326                                   # the server's grid: 0.65 s at 2 ms
    root = tmp_path / "flights"
    cases = {
        # 571 poses: 1.0 s to the trajectory end 2.14 s every 2 ms; 10 NaN from 1.70 s
        "nan_poses": (dict(nan_poses=True), "10 of 571 mocap positions are not finite (NaN/inf), the first at t = 1.700 s"),
        "other_hash": (dict(sha="0" * 64), "feedforward of another reference (sha256 000000000000"),
        "other_length": (dict(ff_samples=401), "a feedforward of 401 samples, this server's reference grid has 326"),
        "longer_reference": (dict(traj_end_s=0.8), "reference time up to 0.8"),
        "aborted": (dict(abort_at_s=1.8), "aborted by drive_mapper at t = 1.800 s (watchdog: no command for 5 ms)"),
        "never_ended": (dict(ended=False), "no ENDED event"),
        "flown_with_1": (dict(ff_iteration=1), "flown with the estimate of iteration 1, this server holds iteration 0"),
    }
    for name, (kw, _) in cases.items():
        _write_record(root / name, reference, **{"sha": sha, "ff_samples": n, **kw})
    _write_record(root / "good", reference, sha=sha, ff_samples=n)
    _write_record(root / "good_outlier", reference, sha=sha, ff_samples=n, outlier_at_s=T_PERCH_S + 0.3,
                  ff_iteration=2)      # asked when the server holds iteration 2
    state = tmp_path / "ilc_state"
    node = launch("bee_ilc", "ilc_server_node", "--ros-args", "--params-file", str(ROOT / "config" / "ilc.yaml"),
                  "-p", f"server.flights_root:={root}", "-p", f"server.state_dir:={state}",
                  "-p", f"server.reference_path:={ref_file}")
    cli = rclpy_node.create_client(ComputeFeedforward, "/bee/ilc/compute_feedforward")
    wait_for(cli.service_is_ready, 60, "ILC service", spin=rclpy_node.spin_once)
    index = state / "index.json"
    wait_for(index.exists, 10, "ILC state index")
    before = index.read_bytes()

    def ask(name, flown_iteration=-1):
        fut = cli.call_async(ComputeFeedforward.Request(record_path=name, flown_iteration=flown_iteration))
        wait_for(fut.done, 60, f"answer for {name}", spin=rclpy_node.spin_once)
        return fut.result()
    for name, (_, expect) in cases.items():
        r = ask(name)
        assert not r.accepted and r.iteration == 0, (name, r.reason)
        assert r.reason.startswith("record refused: ") and expect in r.reason, (name, r.reason)
        assert r.mocap_outliers_rejected == -1, name         # not measured
    assert index.read_bytes() == before
    r = ask("good", flown_iteration=0)
    assert r.accepted and r.iteration == 1, r.reason
    assert r.mocap_outliers_rejected == 0
    good = r
    # the estimate in force is now iteration 1: a campaign that names another, or a record flown with another
    # (the same one again), is refused by name, state unchanged; the record flown with 1 is now learnt from
    after_1 = index.read_bytes()
    for name, flown, expect in (("good", -1, "record refused: flown with the estimate of iteration 0, this server "
                                 "holds iteration 1"),
                                ("flown_with_1", 0, "request refused: it names iteration 0, this server holds "
                                 "iteration 1"),
                                ("flown_with_1", 2, "it names iteration 2")):
        r = ask(name, flown)
        assert not r.accepted and r.iteration == 1 and expect in r.reason, (name, flown, r.reason)
    assert index.read_bytes() == after_1
    # ... but the same request again (a campaign that died before noting the answer) gets the committed answer,
    # not computed again: ilc_state.committed_answer
    r = ask("good", 0)
    assert r.accepted and r.iteration == 1, r.reason
    assert r.reason == f"answered before (ILC state attempt 1, flown with iteration 0), not computed again: " \
                       f"{good.reason}", r.reason
    assert (r.delta_norm, list(r.delta_rms), r.samples_used, r.truncated, r.mocap_outliers_rejected) == \
        (good.delta_norm, list(good.delta_rms), good.samples_used, good.truncated, good.mocap_outliers_rejected)
    assert index.read_bytes() == after_1
    r = ask("flown_with_1", flown_iteration=1)
    assert r.accepted and r.iteration == 2, r.reason
    r = ask("good", 0)            # the server has moved on from that answer: a stale request again
    assert not r.accepted and r.iteration == 2 and "it names iteration 0, this server holds iteration 2" in r.reason
    r = ask("good_outlier", flown_iteration=2)              # the same flight with one frame 5 mm off
    assert r.accepted and r.iteration == 3 and r.mocap_outliers_rejected == 1, r.reason
    assert node.proc.poll() is None
