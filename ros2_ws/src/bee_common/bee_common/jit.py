"""Compiled numerical kernels: numba on the same Python source (one implementation of each equation).

A kernel is a plain Python function written in the subset numba compiles (floats, ints, booleans,
tuples and 1-D/2-D float64 NumPy arrays; no objects, no dicts, no exceptions with formatted text).
:func:`kernel` compiles it with ``numba.njit`` (no fastmath: IEEE arithmetic as in CPython, so results
agree with the interpreted source to the last few ulps; ``nogil``: another thread of the node, e.g.
its executor, runs while a kernel computes; ``cache``: compiled once per machine and source version,
in :func:`cache_dir`).
The interpreted source stays reachable as ``fn.py_func`` (tests compare both), and the environment
variable ``BEE_JIT=0`` (or numba missing) runs every kernel interpreted.

Compilation happens on a kernel's first call (seconds; from the on-disk cache after the first time,
tens of ms). Real-time code must not pay it inside its loop: register a warm-up with
:func:`on_warm_up` next to the kernels and call :func:`warm_up` when the node starts
(``python -m bee_common.jit`` compiles everything, e.g. after ``make setup``).
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

#: modules whose import registers warm-ups (``python -m bee_common.jit`` imports them all)
KERNEL_MODULES: list[str] = []   # each kernel module appends its name here in its own package's list below
KERNEL_MODULES += ["bee_control.mapper"]
KERNEL_MODULES += ["bee_sim.plant"]   # with bee_sim.actuation, .contact, .disturbance
KERNEL_MODULES += ["bee_sim.drive_playout"]   # the real-time drive output buffer
# the controller's 10 kHz path: estimator, reference tables, both control laws, flight-manager blocks
KERNEL_MODULES += ["bee_control.estimator", "bee_control.reference", "bee_control.adaptive_tracking",
                   "bee_control.cascaded", "bee_control.flight_manager"]


def sources_key(dirs: Iterable[Path]) -> str:
    """Hash of the directories ``dirs`` and of every ``*.py`` in them except ``*_node.py`` (nodes hold no
    kernels).

    numba's own cache checks only the file of the kernel it loads, not the kernels it calls in
    other files: an edited callee would leave a stale compiled caller. Keying the whole cache
    directory by this hash recompiles everything after any change to a file that can hold a kernel."""
    h = hashlib.sha256()
    for d in sorted({Path(d) for d in dirs}):
        h.update(str(d).encode() + b"\0")    # one cache per checkout: numba's index holds the files' mtimes
        for f in sorted(d.glob("*.py")):
            if not f.name.endswith("_node.py"):
                h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _package_dirs() -> list[Path]:
    out = [Path(__file__).resolve().parent]
    for pkg in {m.split(".")[0] for m in KERNEL_MODULES}:
        spec = importlib.util.find_spec(pkg)
        if spec is not None and spec.submodule_search_locations:
            out += [Path(p).resolve() for p in spec.submodule_search_locations]
    return out


def cache_dir() -> Path:
    """``$BEE_JIT_CACHE_DIR`` (default ``$XDG_CACHE_HOME/beeflight/numba``, i.e. ``~/.cache/...``)
    / :func:`sources_key` of the kernel packages: the directory numba caches into."""
    base = os.environ.get("BEE_JIT_CACHE_DIR") or Path(os.environ.get("XDG_CACHE_HOME")
                                                        or Path.home() / ".cache") / "beeflight" / "numba"
    return Path(base) / sources_key(_package_dirs())


if os.environ.get("BEE_JIT", "1") != "0":
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir())   # read by numba at import
try:  # numba is a pinned dependency (requirements.txt); without it kernels run interpreted
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only on installs without numba
    _numba = None

ENABLED = _numba is not None and os.environ.get("BEE_JIT", "1") != "0"

_warm_ups: list[tuple[str, Callable[[], None]]] = []


def kernel(fn: Callable | None = None, **options) -> Callable:
    """Decorator: ``numba.njit(cache=True, nogil=True, **options)`` when enabled, else ``fn`` itself
    (with ``fn.py_func = fn``, so ``kernel.py_func`` always names the interpreted source)."""
    def wrap(f: Callable) -> Callable:
        if not ENABLED:
            f.py_func = f
            return f
        opts = {"cache": True, "nogil": True}
        opts.update(options)
        return _numba.njit(**opts)(f)
    return wrap(fn) if fn is not None else wrap


def on_warm_up(name: str) -> Callable[[Callable[[], None]], Callable[[], None]]:
    """Decorator: register ``f()`` (calls the module's kernels once with typical arguments)."""
    def reg(f: Callable[[], None]) -> Callable[[], None]:
        _warm_ups.append((name, f))
        return f
    return reg


_warmed: set[str] = set()


def warm_up(names: tuple[str, ...] | None = None, again: bool = True) -> list[tuple[str, float]]:
    """Run the registered warm-ups (all, or those in ``names``); returns (name, seconds) each.
    ``again=False`` skips the groups already warmed in this process (e.g. a node's second call after
    it imported more modules while it was built)."""
    done = []
    for name, f in _warm_ups:
        if (names is None or name in names) and (again or name not in _warmed):
            t0 = time.perf_counter()
            f()
            _warmed.add(name)
            done.append((name, time.perf_counter() - t0))
    return done


def report_late_compiles(log: Callable[[str], None]) -> None:
    """From now on, call ``log`` with a line for every kernel compiled (or loaded from the cache) in this
    process: after :func:`warm_up` that means a call with argument types no warm-up covered, which
    stalls whatever loop made it for tens to hundreds of ms. A no-op when the kernels run interpreted."""
    if not ENABLED:
        return
    from numba.core import event

    class _Late(event.Listener):
        def on_start(self, ev) -> None:
            pass

        def on_end(self, ev) -> None:
            d = ev.data or {}
            log(f"kernel {getattr(d.get('dispatcher'), '__qualname__', d.get('dispatcher'))} compiled after the "
                f"warm-up for {d.get('args')} (a stall of the caller; add these types to its warm-up)")

    event.register("numba:compile", _Late())


def main(argv: list[str] | None = None) -> int:
    """``python -m bee_common.jit``: compile (or load from cache) every kernel, print the times."""
    for mod in KERNEL_MODULES:
        importlib.import_module(mod)
    if not ENABLED:
        print("bee_common.jit: kernels run interpreted (BEE_JIT=0 or numba missing)")
        return 0
    total = 0.0
    for name, s in warm_up():
        total += s
        print(f"  {name:<32s} {s:6.2f} s")
    print(f"bee_common.jit: {len(_warm_ups)} kernel groups ready in {total:.1f} s (numba {_numba.__version__})")
    return 0


if __name__ == "__main__":
    # run as a script this file is ``__main__``, a second module: the kernel modules register their
    # warm-ups with ``bee_common.jit``, so run that module's main
    sys.exit(importlib.import_module("bee_common.jit").main(sys.argv[1:]))
