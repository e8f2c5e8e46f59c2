"""Speed and memory of the ILC update at N = 6501 (0.65 s at 10 kHz) and of the trajectory optimiser.

    PYTHONPATH=ros2_ws/src/bee_control:ros2_ws/src/bee_ilc python bench/bench_ilc.py

Goals: ILC update < 1 s and < 200 MB at N ~ 6500 (a dense F would be 45500 x 13000 doubles, ~4.7 GB).
"""
from __future__ import annotations

import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "ros2_ws/src/bee_control"), str(ROOT / "ros2_ws/src/bee_ilc")]

from bee_ilc import ilc, make_trajectory, trajectory as tr  # noqa: E402


def _timed(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ref = tr.load_reference(str(ROOT / "config" / "perch_reference.npz"))
    params = ilc.IlcParams(grid_dt_s=1e-4)
    t_build, prob = _timed(lambda: ilc.IlcProblem.from_reference(ref, params), 1)
    tracemalloc.start()
    ilc.IlcProblem.from_reference(ref, params)
    _, peak_build = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    n = prob.n
    rng = np.random.default_rng(0)
    xdot = prob.xdot_ref + rng.standard_normal((n, 7)) * params.delta_scale
    start = ilc.StartConditions(0.0, 0.1, 0.0, 0.0)
    u0 = np.zeros((n, 2))
    t_upd, _ = _timed(lambda: prob.update(u0, prob.t_s, prob.state_ref, xdot, start), 5)
    t_ft, _ = _timed(lambda: prob.ft_times(xdot), 5)
    tracemalloc.start()
    prob.update(u0, prob.t_s, prob.state_ref, xdot, start)
    _, peak_upd = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    dense_gb = 7 * n * 2 * n * 8 / 1e9
    print(f"ILC N = {n} samples (grid {params.grid_dt_s:g} s); dense F would be {7 * n} x {2 * n} = {dense_gb:.1f} GB")
    print(f"  problem build (A, B, Lanczos lambda_max): {t_build:.3f} s, peak traced {peak_build / 1e6:.1f} MB")
    print(f"  update (eq. 57, structured F^T):           {t_upd * 1e3:.1f} ms, peak traced {peak_upd / 1e6:.1f} MB")
    print(f"  F^T v alone:                               {t_ft * 1e3:.1f} ms")
    prob500 = ilc.IlcProblem.from_reference(ref, ilc.IlcParams())
    x500 = prob500.xdot_ref + 0.01
    t500, _ = _timed(lambda: prob500.update(np.zeros((prob500.n, 2)), prob500.t_s, prob500.state_ref, x500, start), 5)
    print(f"  default 500 Hz grid: N = {prob500.n}, update {t500 * 1e3:.2f} ms")
    cfg = make_trajectory.load_config(str(ROOT / "config" / "trajectory.yaml"))
    t_opt, gen = _timed(lambda: tr.generate(cfg), 1)
    s = tr.summarise(gen.reference.state2d)
    print(f"trajectory optimisation (N = {gen.reference.t_s.size}, {gen.result.steps_accepted} steps): {t_opt:.2f} s; "
          f"length {100 * s['length_m']:.2f} cm, tilt {np.degrees(s['terminal_tilt_rad']):.1f} deg, "
          f"X_dot {s['terminal_x_velocity_mps']:+.3f} m/s")
    print(f"process max RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB")


if __name__ == "__main__":
    main()
