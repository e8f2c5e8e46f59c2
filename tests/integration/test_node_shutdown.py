"""bee_common.node_support.run_node: a node's close() runs to its end even when more signals arrive while it
closes (a second Ctrl-C, the graph runner's SIGINT/SIGTERM to the process group): a recorder cut short inside
its final fsync left a record without metadata.yaml."""
from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import ROOT

NODE = r'''
import os, signal, sys
from rclpy.node import Node
from bee_common.node_support import run_node

class Closing(Node):
    def __init__(self):
        super().__init__("closing")
        self.create_timer(0.2, lambda: os.kill(os.getpid(), signal.SIGINT))   # Ctrl-C while spinning

    def close(self):
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):   # more signals while closing (a signal to
            os.kill(os.getpid(), sig)                                  # itself is handled before the next line)
        open(sys.argv[1], "w").write("closed")

sys.exit(run_node(Closing, "a node that takes its time to close", [], args=["closing"]))
'''


@pytest.mark.graph
def test_signals_during_close_do_not_cut_it_short(ros_env, tmp_path):
    import os
    env = dict(os.environ, **ros_env)
    marker = tmp_path / "closed"
    r = subprocess.run([sys.executable, "-c", NODE, str(marker)], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=120)
    assert marker.exists() and marker.read_text() == "closed", r.stdout[-2000:] + r.stderr[-2000:]
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
