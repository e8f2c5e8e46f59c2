"""bee_common.jit: a kernel is compiled when numba is there and runs the same source interpreted."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from bee_common import jit


@jit.kernel
def _rotate(x, y, th):
    c, s = math.cos(th), math.sin(th)
    return c * x - s * y, s * x + c * y


def test_kernel_agrees_with_its_interpreted_source():
    for th in np.linspace(-3.0, 3.0, 13):
        a = _rotate(0.3, -1.7, th)
        b = _rotate.py_func(0.3, -1.7, th)
        # same IEEE operations in the same order: equal to a few ulps (libm may differ in the last bit)
        assert abs(a[0] - b[0]) <= 4 * np.spacing(2.0) and abs(a[1] - b[1]) <= 4 * np.spacing(2.0)


@pytest.mark.process
def test_kernels_are_compiled_unless_disabled():
    assert jit.ENABLED == (os.environ.get("BEE_JIT", "1") != "0")
    if jit.ENABLED:
        assert _rotate is not _rotate.py_func and hasattr(_rotate, "signatures")
    code = "from bee_common import jit; print(jit.ENABLED)"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "BEE_JIT": "0"},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"


def test_warm_up_runs_registered_groups_by_name():
    calls = []
    f = jit.on_warm_up("test_group")(lambda: calls.append(1))
    try:
        assert [n for n, _ in jit.warm_up(("test_group",))] == ["test_group"] and calls == [1]
    finally:
        jit._warm_ups.remove(("test_group", f))


def test_cache_key_changes_with_any_kernel_source_but_not_with_node_files(tmp_path):
    (tmp_path / "core.py").write_text("x = 1\n")
    (tmp_path / "helper.py").write_text("y = 2\n")
    (tmp_path / "thing_node.py").write_text("z = 3\n")
    k0 = jit.sources_key([tmp_path])
    (tmp_path / "thing_node.py").write_text("z = 4\n")
    assert jit.sources_key([tmp_path]) == k0
    (tmp_path / "helper.py").write_text("y = 3\n")      # a callee in another file
    k1 = jit.sources_key([tmp_path])
    assert k1 != k0
    assert jit.cache_dir().name == jit.sources_key(jit._package_dirs())
    if jit.ENABLED:
        assert os.environ["NUMBA_CACHE_DIR"] == str(jit.cache_dir())


_FLIGHT_AFTER_WARM_UP = r'''
import importlib, sys
import numpy as np
from bee_common import jit
for m in jit.KERNEL_MODULES:
    importlib.import_module(m)
jit.warm_up()
late = []
jit.report_late_compiles(late.append)
sys.path.insert(0, sys.argv[1])
from test_realtime_blocks import _hover                     # a closed-loop hover in blocks of 20 (real time's path)
status, _ = _hover(20, 1.5e-3)
from bee_control.adaptive_tracking import AdaptiveTrackingController
from bee_control.cascaded import CascadedController
from bee_control.estimator import StateEstimator
from bee_control.flight_manager import FlightManager
from bee_control.window_loop import ModeRequest, WindowLoop
aborts = []
for law in (AdaptiveTrackingController, CascadedController):   # both laws: hover, a tilt abort, a stale abort
    for kind in ("tilt", "stale"):
        loop = WindowLoop(lambda: FlightManager(None, law(), StateEstimator()), 1e-4, 9.81)
        loop.request(ModeRequest("hover", (0.0, 0.0, 0.08)))
        t, k, tilt = 0.0, 0, 0.0
        while t < 0.6:
            n = (20, 23, 17)[k % 3]
            k += 1
            poses = []
            if not (kind == "stale" and t > 0.3):
                if kind == "tilt" and t > 0.3:
                    tilt += 0.03                     # 1.7 deg per pose: inside the estimator's gate
                q = (np.sin(tilt / 2), 0.0, 0.0, np.cos(tilt / 2))
                poses = [(0, t - 2e-3, (0.0, 0.0, 0.08), q)]
            r = loop.run(t, n, 1e-4, poses, keep=range(3, n, 20))
            aborts += [reason for kind_, reason, _ in r.events if kind_ == "aborted"]
            t += n * 1e-4
from bee_control.mapper import DriveMapper
m = DriveMapper()
m.map_block(0.0, 1e-4, [1e-3] * 23, [1e-7] * 23, [0.0] * 23, [0.0] * 23, hold_ahead=20)
m.ramp_down_block(3e-3, 1e-4, 7)
from bee_sim.drive_playout import DriveHold
h = DriveHold(0, 100_000, (150.0, 150.0), 1_000_000)
h.put(0, 100_000, -1, np.full(43, 151.0), np.full(43, 149.0), 20)
h.play(20)
print(status, len(late), len(aborts))
print(aborts)
for line in late:
    print(line)
'''


@pytest.mark.process
def test_a_flight_after_the_warm_up_compiles_nothing():
    """Every call a node makes in flight (the real-time controller's blocks of any length, both control
    laws, the abort paths, the mapper's look-ahead, the drive output buffer) uses argument types a
    warm-up covered: a compile inside a real-time loop stalls it for 0.1-0.2 s (seen: the Python-side
    abort check, a robot down). Run in a fresh interpreter so no earlier test has compiled anything."""
    if not jit.ENABLED:
        return
    here = os.path.dirname(os.path.abspath(__file__))
    r = subprocess.run([sys.executable, "-c", _FLIGHT_AFTER_WARM_UP, here], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert lines[0].split() == ["flying", "0", "4"], "\n".join(lines)   # both aborts with both laws
