"""./bee as a user meets it: arguments that cannot work are refused before anything starts (one line naming
the option, no traceback), a flight that crashes gets a report saying so, an internal error is one line."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from conftest import ROOT

BEE = str(ROOT / "bee")

# (command line after ./bee, text the one line must contain)
BAD_ARGUMENTS = [
    (["hover", "--duration", "2"], "--duration 2: must exceed campaign.rms_from_s = 2"),
    (["hover", "--duration", "0.5", "--set", "campaign.rms_from_s=0.2"], "--duration 0.5"),
    (["hover", "--duration", "nan"], "--duration nan"),
    (["hover", "--duration", "1000"], "--duration 1000"),
    (["hover", "--duration", "x"], "argument --duration"),
    (["trim", "--duration", "1.5"], "--duration 1.5: must exceed campaign.rms_from_s"),
    (["hover", "--set", "campaign.rms_from_s=30"], "campaign.hover_flight_s = 10 s: must exceed campaign.rms_from_s"),
    (["trim", "--set", "campaign.rms_from_s=3"], "campaign.trim_flight_s = 3 s: must exceed campaign.rms_from_s"),
    (["hover", "--seed", "-1"], "--seed -1"),
    (["hover", "--seed", "1.5"], "argument --seed"),
    (["hover", "--controller", "pid"], "--controller: unknown controller 'pid'"),
    (["track", "--duration", "3"], "--duration applies to ./bee hover / trim only"),
    (["perch", "--controller", "single"], "--controller applies to ./bee hover / track only"),
    (["hover", "--max-iterations", "2"], "--max-iterations applies to ./bee perch only"),
    (["perch", "--max-iterations", "-1"], "--max-iterations -1"),
    (["perch", "--resume", str(ROOT / "config")], "--resume"),
    (["perch", "--set", "campaign.perches_required=5"], "campaign.perches_required = 5"),
    (["perch", "--set", "controller.modes.s_tau_weights=[1.0,1.0,0.3]"], "controller.modes.s_tau_weights"),
    (["perch", "--set", "campaign.wall_x_m=0.2"], "campaign.wall_x_m = 0.2 m"),
    (["perch", "--set", "campaign.reference_path=config/robot.yaml"], "campaign.reference_path config/robot.yaml"),
    (["perch", "--set", "campaign.linger_s=5", "--set", "campaign.attempt_timeout_s=2"], "campaign.linger_s"),
    (["trim", "--set", "campaign.trim_flights_min=9"], "campaign.trim_flights_min = 9"),
    (["hover", "--set", "campaign.no_such_key=1"], "campaign.no_such_key"),
    (["hover", "--set", "campaign.rms_from_s=-1"], "campaign.rms_from_s"),
    (["hover", "--set", "nosuchnode.x=1"], "no node 'nosuchnode'"),
    (["hover", "--set", "novalue"], "--set expects node.param=value"),
    (["hover", "--robot", "no/such/robot.yaml"], "--robot no/such/robot.yaml"),
    (["hover", "--robot", "config/mapper.yaml"], "--robot config/mapper.yaml"),
    (["hover", "--set", "plant_simulator.robot.mass_kg=-1"], "robot.mass_kg"),
    (["hover", "--bogus"], "--bogus"),
]


def test_bad_arguments_are_refused_in_one_line_before_anything_starts(tmp_path):
    """Through the real ./bee: non-zero exit, one stderr line naming the option, no output folder (no graph)."""
    first = subprocess.run([BEE, "hover", "--duration", "2"], capture_output=True, text=True, timeout=300,
                           cwd=ROOT)
    assert first.returncode == 2 and first.stderr.strip().splitlines() == [
        "./bee hover: --duration 2: must exceed campaign.rms_from_s = 2 s (the RMS window starts there) and lie "
        "in [1, 120] s"], first.stderr
    # the rest in parallel through what ./bee execs after its `make setup` (tools/bee_cli.py in this
    # environment): 29 concurrent `make setup`s would all rebuild at once whenever the build is stale
    procs = []
    for k, (args, _) in enumerate(BAD_ARGUMENTS):
        out = tmp_path / f"out{k}"
        extra = [] if "--resume" in args else ["--out", str(out)]
        procs.append((subprocess.Popen([sys.executable, str(ROOT / "tools" / "bee_cli.py"), *args, *extra],
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT), out))
    for (args, want), (proc, out) in zip(BAD_ARGUMENTS, procs):
        stdout, stderr = proc.communicate(timeout=300)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 2, (args, proc.returncode, stdout, stderr)
        assert len(lines) == 1 and want in lines[0], (args, stderr)
        assert "Traceback" not in stdout + stderr and "graph up" not in stdout, (args, stdout)
        assert not out.exists(), (args, "an output folder was made: something started")


def test_an_internal_error_is_one_line_with_the_traceback_in_the_output_folder(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(ROOT / "tools"))
    import bee_cli
    from bee_experiments import experiments

    def boom(self):
        raise RuntimeError("something nobody expected\nsecond line")
    monkeypatch.setattr(experiments.FlightsExperiment, "run", boom)
    monkeypatch.chdir(ROOT)
    code = bee_cli.main(["hover", "--out", str(tmp_path / "h")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == experiments.INTERNAL_ERROR_EXIT
    assert len(err) == 1 and "internal error: RuntimeError: something nobody expected" in err[0], err
    log = (tmp_path / "h" / "error.log").read_text()
    assert str(tmp_path / "h" / "error.log") in err[0] and "Traceback" in log and "def boom" not in err[0]
    assert "second line" in log

    # before the output folder is known (e.g. while building the experiment): the temp dir's log
    monkeypatch.setattr(experiments, "FlightsExperiment", lambda *a: (_ for _ in ()).throw(KeyError("k")))
    assert bee_cli.main(["hover", "--out", str(tmp_path / "g")]) == experiments.INTERNAL_ERROR_EXIT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "internal error: KeyError" in err[0] and "Traceback" not in err[0]


@pytest.mark.graph
def test_a_flight_that_crashes_at_once_gets_a_report_saying_it_crashed(ros_env, tmp_path):
    """A robot 10x heavier than its drive can lift falls 8 cm to the floor in ~0.13 s, long before the RMS
    window (0.5 s here): exit 1, no traceback, the report and summary.json name the crash and give no RMS."""
    env = dict(os.environ)
    env.update(ros_env)
    out = tmp_path / "hover"
    res = subprocess.run([BEE, "hover", "--controller", "single", "--duration", "1", "--out", str(out),
                          "--set", "campaign.rms_from_s=0.5", "--set", "plant_simulator.robot.mass_kg=0.001"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert res.returncode == 1, res.stdout[-3000:] + res.stderr[-3000:]
    assert "Traceback" not in res.stdout + res.stderr
    assert "crashed" in res.stdout
    d = json.loads((out / "summary.json").read_text())
    assert d["success"] is False and "crashed" in d["message"]
    assert d["flights"] == [] and d["controllers"] == {}
    (u,) = d["unusable_flights"]
    assert u["outcome"] == "crashed" and u["flight"] == "hover/single_loop/flight00"
    assert 0.0 < u["flown_s"] < 0.5
    md = (out / "report.md").read_text()
    assert "FAILED" in md and "crashed" in md and "RMS X" not in md
