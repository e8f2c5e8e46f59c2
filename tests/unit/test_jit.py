"""bee_common.jit: a kernel is compiled when numba is there and runs the same source interpreted."""
import math
import os
import subprocess
import sys

import numpy as np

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
