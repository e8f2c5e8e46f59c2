"""The suite's guard (tests/conftest.py): a test that leaves the pytest process ignoring or blocking Ctrl-C
fails, naming itself; every later test's children would inherit it (issue 10: ./bee up deaf to Ctrl-C)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parents[1]

CASES = '''
import signal

def test_ignores_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)

def test_blocks_sigterm():
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})

def test_restores_what_it_changed():
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGINT, old)
'''


@pytest.mark.process
def test_a_test_that_leaves_stop_signals_changed_fails_by_name(tmp_path):
    (tmp_path / "test_cases.py").write_text(CASES)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    from bee_common.graph_runner import accept_stop_signals
    # the inner run starts with SIGINT/SIGTERM at their defaults whatever this run inherited (a suite started as
    # a shell's background job ignores SIGINT: then "ignoring it" would change nothing)
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "conftest", "-q", "-p", "no:cacheprovider",
                        "test_cases.py"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
                       preexec_fn=accept_stop_signals)
    out = r.stdout
    assert r.returncode == 1, out + r.stderr
    assert "ERROR test_cases.py::test_ignores_sigint" in out and "ERROR test_cases.py::test_blocks_sigterm" in out
    assert "test_restores_what_it_changed" not in out.split("short test summary")[-1]
    assert "3 passed, 2 errors" in out, out
