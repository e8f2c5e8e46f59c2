"""./bee study (bee_experiments.study): in-process ILC campaigns as Dask tasks on a local cluster of two worker
processes. The table's rows must equal the same campaigns run one after the other in this process (same
machine: byte-identical, the campaigns are deterministic for a spec), a resumed study must not run a finished
campaign again, and bad arguments are refused in one line."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from bee_experiments import study

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, str(ROOT / "tools" / "bee_cli.py"), "study"]

# a trimmed-down campaign: no trimming phase, one estimate, one attempt of 3 s (the hover gate, the perching
# reference, the fall; the ILC update runs on what was flown) -- about a second of CPU (2026-12, shared machine)
TINY = dict(trim=False, max_iterations=0, attempts_per_iteration=1, attempt_s=3.0)


def _specs(seeds, setting="ours", ilc=()) -> list[study.CampaignSpec]:
    return [study.CampaignSpec(setting=setting, ilc=ilc, robot="default", seed=s, **TINY) for s in seeds]


def test_a_study_on_two_dask_workers_equals_the_campaigns_run_serially_and_resumes(tmp_path):
    specs = _specs([1]) + _specs([1], "paper-k1", (("closed_loop", False), ("kappa_gain", 1.0),
                                                   ("step_method", "gradient")))
    out = tmp_path / "study"
    w0 = time.perf_counter()
    res = study.run_study(specs, out, workers=2, say=lambda text: None)
    wall = time.perf_counter() - w0
    print(f"study of {len(specs)} tiny campaigns on 2 local Dask workers: {wall:.1f} s wall, "
          f"{sum(d['cpu_s'] for d in res['docs']):.1f} s CPU in the campaigns")
    assert sorted(res["ran"]) == sorted(s.key() for s in specs) and res["skipped"] == []
    # the same campaigns, one after the other in this process
    serial = [study.run_campaign(s) for s in specs]
    table = json.loads((out / "table.json").read_text())
    assert json.dumps(table["campaigns"]) == json.dumps([study.campaign_row(d) for d in serial])
    for d, s in zip(res["docs"], serial):
        assert json.dumps(d["result"]) == json.dumps(s["result"])
        assert d["result"]["rows"], "every tiny campaign flew an attempt"
    # the paper's step and ours learn differently from the same first flight (the setting reached the workers)
    assert [r["attempts"] for r in table["campaigns"]] == [1, 1]
    d_ours, d_paper = res["docs"][0]["result"]["rows"][0], res["docs"][1]["result"]["rows"][0]
    assert d_ours["delta"] == d_paper["delta"] and d_ours["predicted"] != d_paper["predicted"]
    assert [g["setting"] for g in table["groups"]] == ["ours", "paper-k1"] and table["groups"][0]["n"] == 1
    md = (out / "table.md").read_text()
    # the summary line of each setting x robot, then one line per campaign
    assert md.count("\n| ours | default |") == 1 + 1 and md.count("\n| paper-k1 | default |") == 1 + 1
    for png in ("success.png", "iterations.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # resumed: the finished campaigns are read, not flown (their files untouched); only the new one runs
    files = {p.name: p.stat().st_mtime_ns for p in (out / "campaigns").glob("*.json")}
    assert len(files) == 2
    more = specs + _specs([2])
    again = study.run_study(more, out, serial=True, say=lambda text: None)
    assert again["ran"] == [more[-1].key()] and sorted(again["skipped"]) == sorted(s.key() for s in specs)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "campaigns").glob("*.json") if p.name in files} == files
    assert len(json.loads((out / "table.json").read_text())["campaigns"]) == 3
    # another bound is another campaign (not mistaken for a finished one)
    longer = study.CampaignSpec(**{**specs[0].__dict__, "attempt_s": 3.1})
    assert longer.key() != specs[0].key() and study.load_finished(out, longer) is None


def test_a_half_written_campaign_file_is_run_again(tmp_path):
    spec = _specs([1])[0]
    out = tmp_path / "s"
    (out / "campaigns").mkdir(parents=True)
    study.campaign_path(out, spec).write_text('{"spec": ')
    assert study.load_finished(out, spec) is None


def test_help_and_bad_arguments_are_refused_in_one_line(tmp_path, capsys):
    """Through the real command line (tools/bee_cli.py, what ./bee execs): --help, and bad arguments refused with
    exit status 2 and one stderr line naming the problem, no traceback, nothing started; the other refusals
    in-process through the same main()."""
    h = subprocess.run(CLI + ["--help"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert h.returncode == 0 and "--scheduler" in h.stdout and "--robot-seeds" in h.stdout, h.stderr
    through_cli = [
        (["--robot-seeds", "x"], "argument --robot-seeds"),
        (["--setting", "k:kappa_gain=-1"], "kappa_gain"),
        ([], "--out"),
    ]
    procs = [subprocess.Popen(CLI + ([] if not args else ["--out", str(tmp_path / f"o{k}")]) + args,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
             for k, (args, _) in enumerate(through_cli)]
    for (args, want), proc in zip(through_cli, procs):
        stdout, stderr = proc.communicate(timeout=120)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 2, (args, proc.returncode, stdout, stderr)
        assert len(lines) == 1 and want in lines[0], (args, stderr)
        assert "Traceback" not in stdout + stderr, (args, stderr)
    in_process = [
        (["--seeds", "5-2"], "empty range"),
        (["--setting", "nope"], "--setting 'nope': not in config/study.yaml"),
        (["--setting", "k:no_such_key=1"], "no_such_key"),
        (["--setting", "k:kappa_gain"], "expected KEY=VALUE"),
        (["--robot", "nosuchrobot"], "--robot nosuchrobot: no such preset"),
        (["--workers", "0"], "--workers 0"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not allowed with argument"),
        (["--serial", "--workers", "3"], "not allowed with argument"),
        (["--attempt-s", "-1"], "--attempt-s"),
        (["--max-iterations", "-1"], "--max-iterations -1"),
    ]
    for k, (args, want) in enumerate(in_process):
        out = tmp_path / f"p{k}"
        try:
            rc = study.main(["--out", str(out), *args])
        except SystemExit as exc:        # argparse's refusals
            rc = exc.code
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1 and want in err, (args, rc, err)
        assert "Traceback" not in err and not out.exists(), (args, err)
