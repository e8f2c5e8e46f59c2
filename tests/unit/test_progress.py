"""The perching campaign's progress (``progress.json``, what ``--resume`` reads): one dataclass, one serialiser."""
import json
import math

import pytest

from bee_experiments.progress import PROGRESS_FORMAT, CampaignProgress, ProgressError
from bee_experiments.report import AttemptResult

WALL_X_M = 0.104


def _progress() -> CampaignProgress:
    """Every field away from its default, attempts with NaN (unknown) numbers among the known ones."""
    attempts = [
        AttemptResult("c", 0, 1, "flights/iter00/attempt01", "crashed", 0.0871, delta_norm=1.25,
                      ilc_accepted=True, ilc_reason="accepted", start_x_m=0.002, duration_s=0.61,
                      end_wall_clock_s=42.0, delta_rms=tuple(0.1 * k for k in range(7))),
        AttemptResult("c", 1, 1, "flights/iter01/attempt01", "perched", 0.1035, contact_tilt_deg=61.0,
                      contact_speed_mps=0.42, ilc_reason="perched: estimate kept", outcome_source="mocap",
                      mocap_outcome="perched", mocap_evidence="pads on the wall for 0.2 s"),
    ]
    return CampaignProgress(
        iteration=1, attempt_in_iteration=1, perches_this_iteration=1, trim_done=True, repaired=True,
        trim_flown=4, trim_phase_start=2, open_loop_flown=3, open_loop_left=1,
        trim_tau_next_n_m=[1.5e-7, -2.5e-7, 0.0],
        open_loop_results=[{"index": 0, "record_path": "trim/open_loop00", "usable": False, "reason": "short"}],
        seed=7, robot="config/robots/paper.yaml", reference_sha256="ab" * 32, attempts=attempts,
        trim_records=["trim/flight00", "trim/flight01"])


def test_saved_progress_loads_back_to_the_same_state(tmp_path):
    st = _progress()
    path = tmp_path / "progress.json"
    st.save(path, WALL_X_M)
    back = CampaignProgress.load(path)
    assert back.to_json_dict(WALL_X_M) == st.to_json_dict(WALL_X_M)
    for name in ("iteration", "attempt_in_iteration", "perches_this_iteration", "trim_done", "repaired",
                 "trim_flown", "trim_phase_start", "open_loop_flown", "open_loop_left", "trim_tau_next_n_m",
                 "open_loop_results", "seed", "robot", "reference_sha256", "trim_records"):
        assert getattr(back, name) == getattr(st, name), name
    assert [type(a) for a in back.attempts] == [AttemptResult, AttemptResult]
    assert back.attempts[1].perched and back.attempts[1].mocap_evidence == "pads on the wall for 0.2 s"
    assert math.isnan(back.attempts[1].delta_norm) and back.attempts[0].delta_rms == st.attempts[0].delta_rms
    again = tmp_path / "again.json"
    back.save(again, WALL_X_M)
    assert again.read_bytes() == path.read_bytes()          # a resumed campaign saves what it read
    d = json.loads(path.read_text())
    assert d["format"] == PROGRESS_FORMAT
    assert d["attempts"][0]["gap_to_wall_m"] == pytest.approx(WALL_X_M - 0.0871, abs=1e-12)


def _saved(tmp_path, **changes) -> str:
    d = _progress().to_json_dict(WALL_X_M)
    d.update(changes)
    for k in [k for k, v in changes.items() if v is ...]:
        del d[k]
    path = tmp_path / "progress.json"
    path.write_text(json.dumps(d))
    return str(path)


@pytest.mark.parametrize("changes, message", [
    ({"format": "beeflight.perch_progress/0"}, "format 'beeflight.perch_progress/0'"),
    ({"format": ...}, "format None"),
    ({"iteration": ...}, "no 'iteration'"),
    ({"seed": ...}, "no 'seed'"),
    ({"iteration": "1"}, "'iteration' = '1' is not int"),
    ({"trim_done": 1}, "'trim_done' = 1 is not bool"),
    ({"seed": True}, "'seed' = True is not int"),
    ({"attempts": [{"iteration": 0}]}, "an attempt cannot be read back"),
])
def test_a_progress_file_that_cannot_be_resumed_is_refused_naming_the_field(tmp_path, changes, message):
    path = _saved(tmp_path, **changes)
    with pytest.raises(ProgressError) as exc:
        CampaignProgress.load(path)
    assert str(exc.value).startswith(path) and message in str(exc.value), str(exc.value)


def test_missing_or_broken_file_is_refused(tmp_path):
    with pytest.raises(ProgressError, match="no such file"):
        CampaignProgress.load(tmp_path / "progress.json")
    (tmp_path / "progress.json").write_text('{"format": "beeflight.perch_progress/3", ')
    with pytest.raises(ProgressError, match="not readable as JSON"):
        CampaignProgress.load(tmp_path / "progress.json")
    (tmp_path / "progress.json").write_text("[1, 2]")
    with pytest.raises(ProgressError, match="not a JSON object"):
        CampaignProgress.load(tmp_path / "progress.json")


def test_a_file_of_the_earlier_seed_arithmetic_is_refused_saying_why(tmp_path):
    """progress.json format /1: its flights were seeded seed * 1000 + k; resuming it would mix two derivations."""
    d = _progress().to_json_dict(WALL_X_M)
    d["format"] = "beeflight.perch_progress/1"
    (tmp_path / "progress.json").write_text(json.dumps(d))
    with pytest.raises(ProgressError) as exc:
        CampaignProgress.load(tmp_path / "progress.json")
    msg = str(exc.value)
    assert "'beeflight.perch_progress/1'" in msg and "SeedSequence" in msg and "start a new campaign" in msg, msg
