"""Speed of the true plant: 10 kHz steps per wall second and real-time factor (goal >= 20x).

Usage (from the repo root):
    PYTHONPATH=ros2_ws/src/bee_control:ros2_ws/src/bee_sim python bench/bench_plant.py [--seconds 5]

Flies the default (noisy) robot open loop on its hover trim in 20-sample blocks, as the
lockstep simulator node does (one ``step_block`` and one ``state`` read per 2 ms truth period), and
also times the actuator model alone.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from bee_sim.actuation import Actuation, drive_voltages
from bee_sim.contact import FloorParams, WallParams
from bee_sim.plant import Plant, RobotParams


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--block", type=int, default=20, help="samples per step_block call")
    args = ap.parse_args()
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
        t0 = time.perf_counter()
        for bl, br in blocks:
            plant.step_block(bl, br)
            plant.state
        rate = n / (time.perf_counter() - t0)
        print(f"plant step_block, {label} ({args.block}-sample blocks, noise on): {rate:,.0f} steps/s, "
              f"real-time factor {rate * dt:.1f}x (goal >= 20x); final status {plant.state.status}")
        return rate

    plant.reset((-1.0, 0.0, 0.0), trim.quat_xyzw, t_s=0.0)
    rate = timed("free flight")
    # perch with the wings at rest, then flap while held on the wall
    plant.reset((WallParams().x_m - 0.0075, 0.0, 0.5), (0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5)), (0.05, 0.0, 0.0))
    plant.step_block([cal.v_mid_v] * 1000, [cal.v_mid_v] * 1000)
    assert plant.state.status == "perched", plant.state.status
    timed("perched (held)")

    act = Actuation(cal, dt)
    t0 = time.perf_counter()
    for bl, br in blocks:
        act.wrench_block(bl, br)
    rate_a = n / (time.perf_counter() - t0)
    print(f"actuators alone: {rate_a:,.0f} samples/s ({1e6 / rate_a:.2f} us/sample); "
          f"rigid body + contact checks: {1e6 / rate - 1e6 / rate_a:.2f} us/step")


if __name__ == "__main__":
    main()
