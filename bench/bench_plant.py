"""Speed of the true plant: 10 kHz steps per wall second and real-time factor (goal >= 100x compiled).

Usage (from the repo root, after ``source tools/env.sh``):
    python bench/bench_plant.py [--seconds 5]

Flies the default (noisy) robot open loop on its hover trim in 20-sample blocks, as the
lockstep simulator node does (one ``step_block`` and one ``state`` read per 2 ms truth period), and
also times the actuator model alone.  The compiled kernels (bee_common.jit, warmed up before the
clock starts) are timed in this process, the same source interpreted (BEE_JIT=0) in a child
process right after; the last lines compare the two.
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time

import numpy as np

from bee_common import jit
from bee_sim.actuation import Actuation, drive_voltages
from bee_sim.contact import FloorParams, WallParams
from bee_sim.plant import Plant, RobotParams


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--block", type=int, default=20, help="samples per step_block call")
    ap.add_argument("--single", action="store_true", help="time this process's mode only (no child run)")
    args = ap.parse_args()
    mode = "compiled" if jit.ENABLED else "interpreted"
    jit.warm_up()
    dt = 1e-4
    # no floor: the open-loop robot tumbles but stays in free flight for the whole run
    plant = Plant(RobotParams(), WallParams(), FloorParams(enabled=False), dt_s=dt, rng=np.random.default_rng(0))
    trim = plant.hover_trim()
    cal = plant.true_calibration()
    n = int(round(args.seconds / dt))
    vl, vr = drive_voltages(cal, 2 * math.pi * cal.carrier_hz * dt * np.arange(n),
                            trim.amp_left_v, trim.amp_right_v, trim.bias_v, trim.split)
    blocks = [(vl[k:k + args.block].tolist(), vr[k:k + args.block].tolist()) for k in range(0, n, args.block)]

    def timed(label: str) -> float:
        t0, c0 = time.perf_counter(), time.process_time()
        for bl, br in blocks:
            plant.step_block(bl, br)
            plant.state
        rate, rate_cpu = n / (time.perf_counter() - t0), n / (time.process_time() - c0)
        print(f"{mode}: plant step_block, {label} ({args.block}-sample blocks, noise on): {rate:,.0f} steps/s, "
              f"real-time factor {rate * dt:.1f}x (goal >= 100x compiled; per CPU second "
              f"{rate_cpu * dt:.1f}x); final status {plant.state.status}", flush=True)
        return rate

    plant.reset((-1.0, 0.0, 0.0), trim.quat_xyzw, t_s=0.0)
    rate = timed("free flight")
    # perch with the wings at rest, then flap while held on the wall
    plant.reset((WallParams().x_m - 0.0075, 0.0, 0.5), (0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5)), (0.05, 0.0, 0.0))
    plant.step_block([cal.v_mid_v] * 1000, [cal.v_mid_v] * 1000)
    assert plant.state.status == "perched", plant.state.status
    rate_p = timed("perched (held)")

    act = Actuation(cal, dt)
    t0 = time.perf_counter()
    for bl, br in blocks:
        act.wrench_block(bl, br)
    rate_a = n / (time.perf_counter() - t0)
    print(f"{mode}: actuators alone: {rate_a:,.0f} samples/s ({1e6 / rate_a:.2f} us/sample); "
          f"rigid body + contact checks: {1e6 / rate - 1e6 / rate_a:.2f} us/step", flush=True)
    print(f"RESULT {mode} {rate:.6g} {rate_p:.6g} {rate_a:.6g}", flush=True)
    if args.single or not jit.ENABLED:
        return
    child = subprocess.run([sys.executable, __file__, "--single", "--seconds", str(args.seconds),
                            "--block", str(args.block)], env={**os.environ, "BEE_JIT": "0"},
                           capture_output=True, text=True, check=True).stdout
    print(child, end="")
    res = [ln.split() for ln in child.splitlines() if ln.startswith("RESULT interpreted")][0]
    r_free, r_perch, r_act = (float(x) for x in res[2:5])
    print(f"compiled / interpreted (same run, shared machine): free flight {rate / r_free:.1f}x, "
          f"perched {rate_p / r_perch:.1f}x, actuators {rate_a / r_act:.1f}x")


if __name__ == "__main__":
    main()
