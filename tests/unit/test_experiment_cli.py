"""The experiment command line: controller names as the lab types them, refusals before any graph starts."""
import subprocess

import pytest

from bee_experiments.experiments import parse_controllers

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("text, expected", [
    ("single", ["single_loop"]),
    ("single_loop", ["single_loop"]),
    ("cascaded", ["cascaded"]),
    ("both", ["single_loop", "cascaded"]),
    ("cascaded,single", ["cascaded", "single_loop"]),
    ("single, single_loop", ["single_loop"]),
])
def test_controller_names(text, expected):
    assert parse_controllers(text) == expected


@pytest.mark.parametrize("text", ["pid", "single,lqr", " , "])
def test_unknown_controller_is_refused_by_name(text):
    with pytest.raises(ValueError, match="--controller"):
        parse_controllers(text)


@pytest.mark.process
def test_bee_hover_refuses_an_unknown_controller_before_the_graph_starts(tmp_path):
    out = subprocess.run([str(ROOT / "bee"), "hover", "--controller", "pid", "--out", str(tmp_path / "h")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "'pid'" in out.stderr
    assert "graph up" not in out.stdout
    assert not (tmp_path / "h").exists()


@pytest.mark.parametrize("sets, named", [
    (["live.stale_pose_s=-1"], "'live.stale_pose_s'"),                  # out of range
    (["live.settle_s=fast"], "'live.settle_s'"),                         # wrong type
    (["live.settle_s=0.05"], "'live.settle_s'"),                         # shorter than live.rest_s
    (["live.wait_s=3"], "live.wait_s"),                                  # unknown
])
def test_live_timing_is_checked_at_start_up_naming_the_parameter(tmp_path, capsys, sets, named):
    from bee_experiments.experiments import main
    argv = ["perch", "--live", "--yes", "--out", str(tmp_path / "p")] + [a for s in sets for a in ("--set", s)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert named in err and err.count("\n") == 1, err
    assert not (tmp_path / "p").exists()


def test_live_timing_applies_to_the_live_campaign_only(tmp_path, capsys):
    from bee_experiments.experiments import main
    assert main(["perch", "--set", "live.settle_s=2", "--out", str(tmp_path / "p")]) == 2
    assert "--live only" in capsys.readouterr().err


@pytest.mark.parametrize("argv, named", [
    (["perch", "--set", "hover_gate.open_fraction=1.5"], "'hover_gate.open_fraction'"),     # out of range
    (["perch", "--set", "hover_gate.flights=two"], "'hover_gate.flights'"),                # wrong type
    (["hover", "--set", "hover_gate.enabled=false"], "./bee perch only"),                   # not a perch
])
def test_hover_gate_rule_is_checked_at_start_up(tmp_path, capsys, argv, named):
    from bee_experiments.experiments import main
    assert main(argv + ["--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert named in err and err.count("\n") == 1, err
    assert not (tmp_path / "p").exists()


def test_every_live_timing_parameter_is_in_the_config_file_within_its_range():
    """config/campaign.yaml documents each LiveParams field (group 'live') and its values load."""
    import dataclasses

    import yaml

    from bee_experiments.live import LiveParams, load_live_params
    doc = yaml.safe_load((ROOT / "config" / "campaign.yaml").read_text())
    assert set(doc["campaign"]["ros__parameters"]["live"]) == {f.name for f in dataclasses.fields(LiveParams)}
    p = load_live_params(sets={"stale_pose_s": 3})
    assert p.stale_pose_s == 3.0 and p.settle_s == doc["campaign"]["ros__parameters"]["live"]["settle_s"]


def test_an_ilc_state_ahead_of_the_campaign_is_refused_before_an_attempt_flies():
    """After a lost answer (the server committed iteration 2, progress.json says 1) the latched estimate of 2
    never becomes 1: the campaign says so at once instead of waiting out its timeout or flying the wrong one;
    an older estimate may still be in transit (the service answer can overtake it) and is waited for."""
    from types import SimpleNamespace
    from bee_experiments.flight_client import FlightClient, FlightGraphError
    c = FlightClient.__new__(FlightClient)          # no ROS: the estimate seen so far is set by hand
    c.feedforward = SimpleNamespace(iteration=2, campaign="c")
    with pytest.raises(FlightGraphError, match="holds iteration 2 .*this campaign is at iteration 1"):
        c.wait_feedforward(1, timeout_s=5.0)
    c.wait_feedforward(2, timeout_s=5.0)            # the one in force: returns at once
    spins = []
    c.executor = SimpleNamespace(spin_once=lambda timeout_sec: spins.append(1) or setattr(
        c, "feedforward", SimpleNamespace(iteration=3, campaign="c")))
    c.wait_feedforward(3, timeout_s=5.0)            # 2 -> 3 arrives while waiting
    assert spins == [1]
