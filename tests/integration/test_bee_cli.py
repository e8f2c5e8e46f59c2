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
    (["hover", "--set", "campaign.min_torque_margin_nm=1e-7"],       # renamed (bee_common.schema.RENAMED)
     "'campaign.min_torque_margin_nm' is now 'campaign.min_torque_margin_n_m'"),
    (["hover", "--set", "campaign.rms_from_s=-1"], "campaign.rms_from_s"),
    (["hover", "--set", "nosuchnode.x=1"], "no node 'nosuchnode'"),
    (["hover", "--set", "novalue"], "--set expects node.param=value"),
    (["hover", "--robot", "no/such/robot.yaml"], "--robot no/such/robot.yaml"),
    (["hover", "--robot", "config/mapper.yaml"], "--robot config/mapper.yaml"),
    (["hover", "--set", "plant_simulator.robot.mass_kg=-1"], "robot.mass_kg"),
    (["hover", "--bogus"], "--bogus"),
    # values that must agree across files (bee_common.config_checks): one line naming both parameters
    (["hover", "--set", "controller.tracking.lambda_2_per_s2=300"],
     "ilc_server ilc.fb_lambda[1] = 200 (config/ilc.yaml) disagrees with controller tracking.lambda_2_per_s2 = 300 "
     "(--set): the ILC's closed-loop F models the controller's feedback"),
    (["perch", "--set", "ilc_server.ilc.fb_inertia_kgm2=2.5e-9"],
     "ilc_server ilc.fb_inertia_kgm2 = 2.5e-09 (--set) disagrees with controller tracking.inertia_kgm2[1] = 2e-09 "
     "(config/controller.yaml)"),
    (["perch", "--set", "campaign.hover_setpoint_m=[0.005,0.0,0.08]"],
     "ilc_server server.hover_setpoint_x_m = 0 (default of ServerParams) disagrees with campaign "
     "campaign.hover_setpoint_m[0] = 0.005 (--set)"),
]


@pytest.mark.process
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


# a file system as a user may meet it, made in a mount namespace of the command only (CI runs as root, and
# root ignores permission bits): $D read-only, or a 64 KiB tmpfs already full
UNWRITABLE = {
    "read-only": ('mount --bind -o ro "$D" "$D"', "Read-only file system"),
    "full": ('mount -t tmpfs -o size=64k tmpfs "$D" && cp "$D.keep/earlier" "$D/" && '
             '(cat /dev/urandom > "$D/filler" 2>/dev/null; true)', "No space left on device"),
}


@pytest.mark.process
@pytest.mark.parametrize("kind", sorted(UNWRITABLE))
def test_an_output_folder_that_cannot_be_written_is_refused_before_any_flight(tmp_path, kind):
    """Records, ILC state and progress go to the output folder: read-only or full, ./bee refuses it in one line
    naming the folder and the reason, starts nothing, and leaves what is there untouched."""
    d = tmp_path / "runs"
    d.mkdir()
    (d / "earlier").write_bytes(b"an earlier record\n" * 100)
    (tmp_path / "runs.keep").mkdir()
    (tmp_path / "runs.keep" / "earlier").write_bytes((d / "earlier").read_bytes())
    mount, why = UNWRITABLE[kind]
    script = (f'{mount} && ls -a "$D" > "$D.before" 2>&1; "$@"; rc=$?; ls -a "$D" > "$D.after"; '
              f'cmp -s "$D/earlier" "$D.keep/earlier" || echo changed > "$D.changed"; exit $rc')
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", sys.executable,
                           str(ROOT / "tools" / "bee_cli.py"), "hover", "--out", str(d / "hover-1")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT, env={**os.environ, "D": str(d)})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert len(lines) == 1 and f"--out {d / 'hover-1'}:" in lines[0] and why in lines[0], proc.stderr
    assert "graph up" not in proc.stdout
    # nothing made there, the earlier file unchanged (seen inside the namespace)
    assert (tmp_path / "runs.before").read_text() == (tmp_path / "runs.after").read_text()
    assert not (tmp_path / "runs.changed").exists()


@pytest.mark.process
def test_a_campaign_reference_the_ilc_server_does_not_learn_for_is_refused(tmp_path):
    """campaign.reference_path is what the controller flies; the ILC server loads its own file: another
    reference there (same format, other numbers) would have every record refused, or learnt for the wrong one."""
    import numpy as np
    ref = dict(np.load(ROOT / "config" / "perch_reference.npz", allow_pickle=False))
    ref["position_m"] = ref["position_m"] * 1.01
    other = tmp_path / "other_reference.npz"
    np.savez(other, **ref)
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "bee_cli.py"), "perch", "--out", str(tmp_path / "out"),
                           "--set", f"campaign.reference_path={other}"], capture_output=True, text=True, timeout=300,
                          cwd=ROOT)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, proc.stderr)
    assert ("ilc_server server.reference_path = config/perch_reference.npz (default of ServerParams) disagrees "
            f"with campaign campaign.reference_path = {other} (--set)") in lines[0] and "files differ" in lines[0], lines
    assert not (tmp_path / "out").exists()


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
def test_a_parameter_file_with_a_renamed_key_stops_the_run_naming_the_old_and_the_new_name(ros_env, tmp_path):
    """controller.yaml still saying torque_max_nm (before the _n_m rename): the controller node refuses it at
    start-up, and ./bee's one line says which key and its new name (not only "see the log")."""
    import shutil
    cfg = tmp_path / "root" / "config"
    shutil.copytree(ROOT / "config", cfg, symlinks=False)
    text = (cfg / "controller.yaml").read_text()
    assert "      torque_max_n_m:" in text
    (cfg / "controller.yaml").write_text(text.replace("      torque_max_n_m:", "      torque_max_nm:"))
    env = {**os.environ, **ros_env, "BEE_CONFIG_DIR": str(cfg)}
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "bee_cli.py"), "hover", "--out", str(tmp_path / "h")],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert res.returncode == 1, res.stdout[-3000:] + res.stderr[-3000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stdout + res.stderr, res.stderr
    assert "required node 'controller' exited with code 2" in lines[0], lines
    assert "'tracking.torque_max_nm' is now 'tracking.torque_max_n_m'" in lines[0], lines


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
