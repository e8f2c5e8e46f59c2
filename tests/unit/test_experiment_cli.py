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


def test_bee_hover_refuses_an_unknown_controller_before_the_graph_starts(tmp_path):
    out = subprocess.run([str(ROOT / "bee"), "hover", "--controller", "pid", "--out", str(tmp_path / "h")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "'pid'" in out.stderr
    assert "graph up" not in out.stdout
    assert not (tmp_path / "h").exists()
