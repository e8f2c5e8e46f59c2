"""Tests of the report machinery (summary.json, report.md, paper-style figures) with synthetic flights."""
import dataclasses
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg

from bee_common import atomic_io
from bee_experiments import report
from bee_ilc.flight_data import FlightRecord
from bee_experiments.report import (AttemptResult, AttemptTrajectory, CampaignSummary, ExperimentSummary, FlightSeries,
                            TrimFlightResult)
from bee_ilc.trajectory import ReferenceTrajectory

ROOT = Path(__file__).resolve().parents[2]
WALL_X_M = 0.104
HOVER = (0.0, 0.0, 0.0)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _reference(n: int = 131, t_f: float = 0.65) -> ReferenceTrajectory:
    t = np.linspace(0.0, t_f, n)
    s = t / t_f
    x = 0.114 * s * s * (3 - 2 * s)
    z = 0.025 * np.sin(np.pi * s) ** 2
    tilt = np.radians(90.0) * s ** 3 - np.radians(20.0) * np.sin(np.pi * s)
    pos = np.stack([x, np.zeros(n), z], axis=1)
    zero3 = np.zeros((n, 3))
    return ReferenceTrajectory(t_s=t, position_m=pos, velocity_mps=zero3, accel_mps2=zero3, jerk_mps3=zero3,
                               snap_mps4=zero3, tilt_rad=tilt, u_ff=np.zeros((n, 2)),
                               state2d=np.zeros((n, 7)), meta={})


def _attempts(ref: ReferenceTrajectory) -> list[AttemptResult]:
    """Three iterations: 0 and 1 fall short, iteration 2 perches twice out of three; |delta| falls."""
    out = []
    t = np.arange(-0.04, 0.8, 0.004)
    tr = np.clip(t, 0.0, ref.t_s[-1])
    for it, scale in ((0, 0.6), (1, 0.8), (2, 1.0)):
        for att in range(1, 4 if it == 2 else 3):
            perched = it == 2 and att != 2
            x = np.minimum(np.interp(tr, ref.t_s, ref.position_m[:, 0]) * scale - 0.010, WALL_X_M)
            z = np.interp(tr, ref.t_s, ref.position_m[:, 2]) - (0.0 if perched else 3.0 * np.maximum(t - 0.5, 0) ** 2)
            traj = AttemptTrajectory(t, x, z, np.interp(tr, ref.t_s, ref.tilt_rad) * scale)
            out.append(AttemptResult(
                "synthetic", it, att, f"it{it}_att{att}", "perched" if perched else "crashed", float(x.max()),
                contact_tilt_deg=44.0 if perched else math.nan, contact_speed_mps=0.31 if perched else math.nan,
                delta_norm=math.nan if perched else 1.5 * 0.5 ** it + 0.01 * att,
                ilc_accepted=(att == 1 and not perched), ilc_reason="" if att == 1 else "start X outside the gate",
                start_x_m=0.002, duration_s=0.8, end_wall_clock_s=10.0 * len(out), traj=traj))
    return out


def _trims(n: int = 3) -> list[TrimFlightResult]:
    out = []
    for i in range(n):
        t = np.linspace(0.0, 2.0, 50)
        out.append(TrimFlightResult(i, t, 1e-7 + 0.5e-7 * i + 0.1e-7 * t, -0.5e-7 * i - 0.1e-7 * t,
                                    np.array([0.03, 0.02, 0.01]) / (1 + i), f"trim_{i}"))
    return out


SUMMARY = CampaignSummary("synthetic", "2025-01-01T00:00:00Z", 151.0, True, "2 perches at iteration 2", 2, 8, 7,
                          "config/robot.yaml", trim_wall_clock_s=21.5, reference_path="config/perch_reference.npz",
                          reference_sha256="a" * 64, config={"iterations.max": 8, "noise.mocap_m": 1e-4})


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    ref = _reference()
    attempts = _attempts(ref)
    out = tmp_path_factory.mktemp("campaign")
    paths = report.write_campaign_report(out, SUMMARY, attempts, ref, _trims(), WALL_X_M, HOVER, open_loop=OPEN_LOOP)
    return out, paths, attempts, ref


def _strict_json(path: Path) -> dict:
    def bad(c):
        raise AssertionError(f"non-JSON constant {c} in {path}")
    return json.loads(path.read_text(), parse_constant=bad)


def _check_png(path: Path, min_w: int = 500, min_h: int = 300) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path
    assert len(data) > 20_000, (path, len(data))
    img = mpimg.imread(str(path))
    assert img.shape[1] >= min_w and img.shape[0] >= min_h, (path, img.shape)
    assert float(img[..., :3].std()) > 0.05, f"{path} looks blank"


# ----------------------------------------------------------------------------------------------
# numbers

def test_rms_per_axis_against_hand_computation():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    ref = np.zeros((4, 3))
    pos = np.array([[9.0, 0.0, 5.0], [1.0, 3.0, 0.0], [2.0, -3.0, 0.0], [2.0, 3.0, 6.0]])
    # samples t >= 1: X errors 1, 2, 2 -> sqrt(9/3); Y 3, -3, 3 -> 3; Z 0, 0, 6 -> sqrt(36/3)
    want = np.array([math.sqrt(3.0), 3.0, math.sqrt(12.0)])
    np.testing.assert_allclose(report.rms_per_axis(t, pos, ref, 1.0), want)
    np.testing.assert_allclose(report.rms_per_axis(t, pos + 0.5, ref + 0.5, 1.0), want)
    # a constant setpoint (3,) is broadcast
    np.testing.assert_allclose(report.rms_per_axis(t, pos + [1, 2, 3], np.array([1.0, 2.0, 3.0]), 1.0), want)
    # without a window every sample counts
    np.testing.assert_allclose(report.rms_per_axis(t, pos, ref)[0], math.sqrt((81 + 1 + 4 + 4) / 4))


def test_rms_per_axis_rejects_bad_input():
    t = np.arange(4.0)
    with pytest.raises(ValueError, match="t_from_s"):
        report.rms_per_axis(t, np.zeros((4, 3)), np.zeros((4, 3)), 10.0)
    with pytest.raises(ValueError, match="pos"):
        report.rms_per_axis(t, np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="ref"):
        report.rms_per_axis(t, np.zeros((4, 3)), np.zeros((4, 2)))


def test_error_stats_mean_std_rms_are_consistent():
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 200)
    e = rng.normal([0.01, -0.02, 0.0], [0.005, 0.01, 0.002], size=(200, 3))
    s = report.error_stats(t, e, np.zeros(3), 0.5)
    tail = e[t >= 0.5]
    np.testing.assert_allclose(s.mean_m, tail.mean(axis=0))
    np.testing.assert_allclose(s.rms_m ** 2, s.mean_m ** 2 + s.std_m ** 2)
    assert s.n_samples == tail.shape[0]


# ----------------------------------------------------------------------------------------------
# live table

def test_attempt_line_formats_values_and_nan():
    a = AttemptResult("c", 0, 1, "r", "crashed", 0.063, delta_norm=1.23456, ilc_accepted=True)
    line = report.attempt_line(a, WALL_X_M)
    assert line.split() == ["0", "1", "6.30", "4.10", "-", "-", "crashed", "1.235", "accepted"]
    b = AttemptResult("c", 8, 3, "r", "perched", 0.104, contact_tilt_deg=45.04, contact_speed_mps=0.3123,
                      ilc_reason="perched: no update")
    assert report.attempt_line(b, WALL_X_M).split() == ["8", "3", "10.40", "0.00", "45.0", "0.312", "perched", "-",
                                                        "not", "used:", "perched:", "no", "update"]
    c = AttemptResult("c", 1, 1, "r", "timeout", math.nan)
    assert report.attempt_line(c).split()[:9] == ["1", "1", "-", "-", "-", "-", "timeout", "-", "-"]


def test_attempt_line_columns_line_up_with_header():
    header = report.table_header()
    line = report.attempt_line(AttemptResult("c", 12, 10, "r", "bounced", 0.1, 33.3, 0.5, 0.7), WALL_X_M)
    # right-aligned numeric columns end where their header ends; the outcome starts where its header starts
    for name, value in (("Xmax[cm]", "10.00"), ("gap[cm]", "0.40"), ("tilt@c[deg]", "33.3"), ("|delta|", "0.700")):
        assert header.index(name) + len(name) == line.index(value) + len(value), name
    assert header.index("outcome") == line.index("bounced")


# ----------------------------------------------------------------------------------------------
# campaign report

def test_campaign_report_writes_files_and_valid_pngs(campaign):
    out, paths, _, _ = campaign
    names = [p.name for p in paths]
    assert names == ["perch_xz_paths.png", "perch_time_series.png", "perch_progress.png", "trim_estimates.png",
                     "report.md", "summary.json"]
    for p in paths:
        assert p.parent == out and p.is_file()
    for p in paths[:4]:
        _check_png(p)
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]


def test_summary_json_round_trips(campaign):
    out, _, attempts, _ = campaign
    d = report.load_summary(out / "summary.json")
    _strict_json(out / "summary.json")
    assert "NaN" not in (out / "summary.json").read_text()
    assert CampaignSummary.from_json_dict(d) == SUMMARY
    back = report.attempts_from_summary(d)
    assert len(back) == len(attempts)
    for a, b in zip(attempts, back):
        assert b.traj is None
        for f in dataclasses.fields(AttemptResult):
            if f.name == "traj":
                continue
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if isinstance(va, float) and math.isnan(va):
                assert math.isnan(vb), f.name
            else:
                assert va == vb, f.name


def test_summary_json_content(campaign):
    out, _, attempts, ref = campaign
    d = report.load_summary(out / "summary.json")
    assert d["kind"] == "campaign" and d["files"][-1] == "summary.json"
    assert all((out / f).is_file() for f in d["files"])
    assert d["geometry"] == {"wall_x_m": WALL_X_M, "hover_setpoint_m": [0.0, 0.0, 0.0],
                             "reference_origin_m": [-0.01, 0.0, 0.0]}
    assert d["reference"]["end_x_m"] == pytest.approx(0.104)
    assert d["totals"]["attempts"] == 7 and d["totals"]["perched"] == 2
    assert d["totals"]["first_perch"] == {"iteration": 2, "attempt": 1}
    assert d["totals"]["ilc_updates_accepted"] == 2 and d["totals"]["delta_norm_falls"] is True
    it0 = d["iterations"][0]
    assert it0["iteration"] == 0 and it0["perched"] == 0 and it0["outcomes"] == {"crashed": 2}
    best0 = max(a.closest_x_m for a in attempts if a.iteration == 0)
    assert it0["best_gap_to_wall_m"] == pytest.approx(WALL_X_M - best0)
    assert it0["delta_norm"] == pytest.approx(np.mean([1.51, 1.52]))
    assert d["iterations"][2]["outcomes"] == {"perched": 2, "crashed": 1}
    perched = d["attempts"][4]
    assert perched["perched"] and perched["delta_norm"] is None and perched["contact_tilt_deg"] == 44.0
    assert d["trim"]["rms_error_norm_last_m"] == pytest.approx(math.sqrt(0.03 ** 2 + 0.02 ** 2 + 0.01 ** 2) / 3)
    # first flight starts at 1e-7, last (index 2) ends at 1e-7 + 2 * 0.5e-7 + 2 s * 0.1e-7/s
    assert d["trim"]["tau_o_x_change_n_m"] == pytest.approx(1.2e-7)


def _documented_fields() -> set[str]:
    text = (ROOT / "docs" / "summary-json.md").read_text()
    fields = set(re.findall(r"^\| `([a-z_0-9]+)` \|", text, flags=re.M))
    # controllers.<name> lists its fields in prose
    fields |= set(re.findall(r"`([a-z_]+)`", text.split("`controllers.<name>`")[1].split("\n\n")[0]))
    return fields


def _keys(d, free=("config", "outcomes", "controllers")) -> set[str]:
    out = set()
    if isinstance(d, dict):
        for k, v in d.items():
            out.add(k)
            if k in free:
                if k == "controllers":
                    for agg in v.values():
                        out |= _keys(agg)
                continue
            out |= _keys(v)
    elif isinstance(d, list):
        for v in d:
            out |= _keys(v)
    return out


def test_every_summary_field_is_documented_and_every_documented_field_is_written(campaign, tmp_path):
    documented = _documented_fields()
    produced = _keys(report.load_summary(campaign[0] / "summary.json"))
    for kind, writer, data in (("hover", report.write_hover_report, _series(hover=True)),
                               ("trim", report.write_trim_report, _trims(2))):
        s = ExperimentSummary(kind, kind, "2025", 1.0, True, "ok", 1, "robot.yaml", 0.2)
        writer(tmp_path / kind, s, data)
        produced |= _keys(report.load_summary(tmp_path / kind / "summary.json"))
    # a real-time run: every loop figure the session collects (names as Session.flight makes them)
    from bee_experiments.session import REALTIME_FIGURES
    loop = {"flight_id": "hover/single_loop/flight00", **{k: 1.0 for k in REALTIME_FIGURES}}
    s = ExperimentSummary("hover", "rt", "2025", 1.0, True, "ok", 1, "robot.yaml", 0.2, clock="realtime",
                          realtime_loop=[loop])
    report.write_hover_report(tmp_path / "rt", s, _series(hover=True))
    produced |= _keys(report.load_summary(tmp_path / "rt" / "summary.json"))
    assert "## Real-time loop" in (tmp_path / "rt" / "report.md").read_text()
    assert produced - documented == set()
    assert documented - produced == set()


def test_report_md_tells_the_story(campaign):
    out, _, attempts, _ = campaign
    md = (out / "report.md").read_text()
    gap0 = WALL_X_M - max(a.closest_x_m for a in attempts if a.iteration == 0)
    assert f"Iteration 0 (no feedforward) reached X = {100 * (WALL_X_M - gap0):.1f} cm" in md
    assert f"fell short of the wall by {100 * gap0:.1f} cm" in md
    assert "First perch: iteration 2, attempt 1" in md
    m = re.search(r"it falls from ([0-9.]+) to ([0-9.]+) \(decreasing in 2 of 2 steps\)", md)
    assert m, md
    assert float(m[1]) == pytest.approx(1.515, abs=0.006) and float(m[2]) == pytest.approx(0.395, abs=0.001)
    assert "Wall-clock time: 2 min 31 s (trimming 21.5 s)" in md
    table = md.split("## Attempts")[1].split("## Iterations")[0]
    assert table.count("\n| 2 | ") == 3                    # the three attempts of iteration 2
    for f in ("perch_xz_paths.png", "perch_time_series.png", "perch_progress.png", "trim_estimates.png"):
        assert f"]({f})" in md


def test_interrupted_summary_write_keeps_the_previous_summary(campaign, tmp_path, monkeypatch):
    out, _, attempts, ref = campaign
    d = tmp_path / "run"
    d.mkdir()
    (d / "summary.json").write_bytes((out / "summary.json").read_bytes())
    before = (d / "summary.json").read_bytes()
    real_replace = os.replace

    def ctrl_c_on_summary(src, dst):
        if str(dst).endswith("summary.json"):
            raise KeyboardInterrupt
        return real_replace(src, dst)
    monkeypatch.setattr(atomic_io.os, "replace", ctrl_c_on_summary)
    with pytest.raises(KeyboardInterrupt):
        report.write_campaign_report(d, SUMMARY, attempts[:2], ref, (), WALL_X_M, HOVER, figures=False)
    assert (d / "summary.json").read_bytes() == before
    assert not [f for f in os.listdir(d) if f.endswith(".tmp")]


def test_campaign_report_without_attempts_writes_summary_only(tmp_path):
    s = dataclasses_replace(SUMMARY, success=False, stop_reason="interrupted during trimming")
    paths = report.write_campaign_report(tmp_path, s, [], _reference(), [], WALL_X_M, HOVER)
    assert [p.name for p in paths] == ["report.md", "summary.json"]
    # figures=False: attempts and trimming recorded, no figure rendered
    paths = report.write_campaign_report(tmp_path / "quick", SUMMARY, _attempts(_reference())[:2], _reference(),
                                         _trims(1), WALL_X_M, HOVER, figures=False)
    assert [p.name for p in paths] == ["report.md", "summary.json"]
    assert len(report.load_summary(paths[-1])["attempts"]) == 2
    d = report.load_summary(tmp_path / "summary.json")
    assert d["attempts"] == [] and d["totals"]["first_perch"] is None and not d["success"]
    assert "No attempt perched." in (tmp_path / "report.md").read_text()


def dataclasses_replace(obj, **kw):
    return dataclasses.replace(obj, **kw)


def test_inputs_are_validated():
    with pytest.raises(ValueError, match="iteration"):
        AttemptResult("c", -1, 1, "r", "crashed", 0.05)
    with pytest.raises(ValueError, match="outcome"):
        AttemptResult("c", 0, 1, "r", "", 0.05)
    with pytest.raises(ValueError, match="x_m"):
        AttemptTrajectory(np.arange(3.0), np.arange(4.0), np.arange(3.0), np.arange(3.0))
    with pytest.raises(ValueError, match="rms_error_m"):
        TrimFlightResult(0, np.arange(3.0), np.zeros(3), np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="experiment"):
        ExperimentSummary("circle", "x", "", 0.0, True, "", 0, "")
    with pytest.raises(ValueError, match="wall_x_m"):
        report.write_campaign_report("/nonexistent/never", SUMMARY, [], _reference(), [], math.nan, HOVER)
    with pytest.raises(ValueError, match="flights"):
        report.write_hover_report("/nonexistent/never", ExperimentSummary("hover", "h", "", 0, True, "", 0, ""), [])
    with pytest.raises(ValueError, match="format"):
        report.attempts_from_summary({"format": "other"})


# ----------------------------------------------------------------------------------------------
# hover / track / trim reports

def _series(hover: bool) -> list[FlightSeries]:
    rng = np.random.default_rng(11)
    out = []
    for c, amp in (("cascaded", 0.02), ("single_loop", 0.008)):
        for i in range(3):
            t = np.arange(0.0, 1.5, 0.004)
            ref = np.zeros((t.size, 3)) if hover else np.stack(
                [0.05 * np.sin(2 * np.pi * t / 1.5), 0.02 * np.sin(4 * np.pi * t / 1.5), 0.02 * t], axis=1)
            pos = ref + amp * rng.standard_normal((t.size, 3)) + [0.002 * i, 0.0, -0.001]
            out.append(FlightSeries(c, i, t, pos, np.zeros(3) if hover else ref, f"{c}_{i}"))
    return out


@pytest.mark.parametrize("kind", ["hover", "track"])
def test_hover_and_track_reports(kind, tmp_path):
    flights = _series(hover=kind == "hover")
    s = ExperimentSummary(kind, f"{kind}-test", "2025", 12.0, True, "6 flights", 5, "robot.yaml", t_from_s=0.3)
    write = report.write_hover_report if kind == "hover" else report.write_track_report
    paths = write(tmp_path, s, flights)
    assert [p.name for p in paths] == [f"{kind}.png", "report.md", "summary.json"]
    _check_png(paths[0])
    d = _strict_json(tmp_path / "summary.json")
    assert d["kind"] == kind and d["t_from_s"] == 0.3 and len(d["flights"]) == 6
    for c in ("single_loop", "cascaded"):
        fl = [f for f in flights if f.controller == c]
        e = np.concatenate([(f.position_m - f.reference_m)[f.t_s >= 0.3] for f in fl])
        np.testing.assert_allclose(d["controllers"][c]["rms_error_m"], np.sqrt(np.mean(e ** 2, axis=0)))
        assert d["controllers"][c]["flights"] == 3
    f0 = flights[0]
    np.testing.assert_allclose(d["flights"][0]["rms_error_m"],
                               report.rms_per_axis(f0.t_s, f0.position_m, f0.reference_m, 0.3))
    md = (tmp_path / "report.md").read_text()
    assert "single-loop (proposed)" in md and f"]({kind}.png)" in md


def test_trim_report(tmp_path):
    s = ExperimentSummary("trim", "trim-test", "2025", 12.0, True, "3 flights", 5, "robot.yaml")
    paths = report.write_trim_report(tmp_path, s, _trims(3))
    assert [p.name for p in paths] == ["trim_estimates.png", "report.md", "summary.json"]
    _check_png(paths[0])
    d = _strict_json(tmp_path / "summary.json")
    assert [f["index"] for f in d["trim"]["flights"]] == [0, 1, 2]
    assert d["trim"]["flights"][1]["tau_o_y_end_n_m"] == pytest.approx(-0.5e-7 - 0.2e-7)
    assert "RMS position error 3.7 cm -> 1.2 cm over 3 flights" in (tmp_path / "report.md").read_text()


# ----------------------------------------------------------------------------------------------
# from flight records

def _record() -> FlightRecord:
    """Perch segment from sim time 2.0 s (reference time 0); pitched by theta about -J; hovering at (0, 0, 0.1)."""
    tm = np.arange(1.5, 3.0, 0.002)
    theta = 0.5 * np.clip(tm - 2.0, 0.0, None)
    quat = np.stack([np.zeros_like(theta), -np.sin(theta / 2), np.zeros_like(theta), np.cos(theta / 2)], axis=1)
    pos = np.stack([0.1 * (tm - 1.5), 0.01 * np.ones_like(tm), 0.1 + 0.0 * tm], axis=1)
    ts = np.arange(1.0, 3.0, 0.01)
    perch = ts >= 2.0
    n = ts.size
    est = {k: np.zeros(n) for k in ("tau_o_z", "eps_i", "eps_j", "t_o", "x", "y", "z")}
    est["tau_o_x"] = 1e-7 + 1e-8 * ts
    est["tau_o_y"] = -2e-8 * ts
    return FlightRecord(
        path="rec", flight_id="f", events=(), mocap_t_s=tm, mocap_pos=pos, mocap_quat=quat, state_t_s=ts,
        state_mode=np.where(perch, 4, 3), state_traj_time_s=np.where(perch, ts - 2.0, np.nan),
        state_s_tau=np.zeros((n, 3)), state_ref_pos=np.tile([0.0, 0.0, 0.1], (n, 1)), state_est=est,
        truth_t_s=np.empty(0), truth_pos=np.empty((0, 3)), truth_quat=np.empty((0, 4)))


def test_trajectory_and_trim_flight_from_record():
    rec = _record()
    tr = report.attempt_trajectory_from_record(rec, before_s=0.05, t_ref_max_s=0.5)
    assert tr.t_ref_s[0] == pytest.approx(-0.05, abs=0.0021) and tr.t_ref_s[-1] == pytest.approx(0.5, abs=0.0021)
    assert tr.t_ref_s[0] >= -0.05 and tr.t_ref_s[-1] <= 0.5
    np.testing.assert_allclose(tr.x_m, 0.1 * (tr.t_ref_s + 0.5), atol=1e-12)
    np.testing.assert_allclose(tr.tilt_rad, 0.5 * np.clip(tr.t_ref_s, 0.0, None), atol=1e-12)
    assert report.attempt_trajectory_from_record(rec, source="truth") is None
    trim = report.trim_flight_from_record(rec, 4, t_from_s=0.5)
    assert trim.index == 4 and trim.t_s[0] == 0.0
    sel = rec.mocap_t_s - 1.0 >= 0.5
    want = np.sqrt(np.mean((rec.mocap_pos[sel] - [0.0, 0.0, 0.1]) ** 2, axis=0))
    np.testing.assert_allclose(trim.rms_error_m, want)
    np.testing.assert_allclose(trim.tau_o_x_n_m, rec.state_est["tau_o_x"])


OPEN_LOOP = [{"index": 0, "record_path": "r0", "usable": True, "reason": "", "samples": 30,
           "residual_n_m": [-1.1e-7, -1.4e-7], "tau_o_hat_flown_n_m": [-1e-7, -1.7e-7, -1.1e-7],
           "tau_o_hat_new_n_m": [-2.1e-7, -3.1e-7, -1.1e-7]},
          {"index": 1, "record_path": "r1", "usable": False, "reason": "no open-loop segment"}]


def test_open_loop_trimming_flights_reach_summary_and_story(tmp_path):
    ol = OPEN_LOOP
    attempts = _attempts(_reference())[:2]
    attempts[0] = dataclasses_replace(attempts[0], delta_rms=(0.12, 1.0, 0.02, 1.1, 0.5, 200.0, 150.0))
    report.write_campaign_report(tmp_path, SUMMARY, attempts, _reference(), (), WALL_X_M,
                                 HOVER, figures=False, open_loop=ol)
    d = _strict_json(tmp_path / "summary.json")
    assert d["open_loop_trim"] == ol
    assert d["attempts"][0]["delta_rms"] == [0.12, 1.0, 0.02, 1.1, 0.5, 200.0, 150.0]
    assert d["attempts"][1]["delta_rms"] == []
    assert report.AttemptResult.from_json_dict(d["attempts"][0]).delta_rms[0] == 0.12
    md = (tmp_path / "report.md").read_text()
    assert "Open-loop trimming (sec. 5.2): 2 flights, 1 usable: residual roll / pitch torque -0.110 / -0.140 uNm, " \
           "estimate then -0.210 / -0.310 uNm." in md
    assert f"RMS X_dot error vs the reference" in md and f"{attempts[0].iteration}.{attempts[0].attempt}: 12.0 cm/s" in md


def test_a_run_without_usable_flights_still_reports_its_facts_and_loop_figures(tmp_path):
    from bee_experiments.session import REALTIME_FIGURES
    loop = {"flight_id": "hover/single_loop/flight00", **{k: float("nan") for k in REALTIME_FIGURES}}
    loop.update(underruns=85.0, blocks=85.0, underrun_share=1.0)
    unusable = [{"flight": "hover/single_loop/flight00", "outcome": "crashed", "reason": "no controller reference "
                 "recorded", "flown_s": 0.13, "record_path": ""}]
    s = ExperimentSummary("hover", "rt", "2025", 1.0, False, "hover/single_loop/flight00: crashed", 1,
                          "robot.yaml", 0.2, clock="realtime", realtime_loop=[loop], unusable_flights=unusable)
    report.write_hover_report(tmp_path, s, [])
    d = report.load_summary(tmp_path / "summary.json")
    assert d["flights"] == [] and d["success"] is False and d["clock"] == "realtime"
    assert d["realtime_loop"][0]["underruns"] == 85 and d["realtime_loop"][0]["played_rate_hz"] is None
    md = (tmp_path / "report.md").read_text()
    assert "FAILED" in md and "85 / 85" in md and "100.000" in md


def test_mocap_outliers_the_ilc_dropped_reach_summary_json(tmp_path):
    """ComputeFeedforward.mocap_outliers_rejected per attempt: an integer when the ILC measured the record,
    null when it did not (a perch is not sent to it); read back as written; nonsense refused."""
    attempts = _attempts(_reference())[:2]
    attempts[0] = dataclasses_replace(attempts[0], mocap_outliers_rejected=3)
    report.write_campaign_report(tmp_path, SUMMARY, attempts, _reference(), (), WALL_X_M, HOVER, figures=False)
    d = _strict_json(tmp_path / "summary.json")
    assert [a["mocap_outliers_rejected"] for a in d["attempts"]] == [3, None]
    assert [report.AttemptResult.from_json_dict(a).mocap_outliers_rejected for a in d["attempts"]] == [3, None]
    for bad in (-1, 1.5):
        with pytest.raises(ValueError, match="mocap_outliers_rejected"):
            dataclasses_replace(attempts[0], mocap_outliers_rejected=bad)
