"""Real-time factor of the lockstep graph (goal >= 1x), per lockstep window length, with CPU per node.

Usage (from the repo root, workspace environment sourced: ``source tools/env.sh``):
    python bench/bench_lockstep.py [--seconds 10] [--window-steps 40,20] [--controller single_loop]

For each window length, brings up ``config/graphs/sim_lockstep.yaml`` (six node processes, real DDS, an
isolated domain), flies one hover of ``--seconds`` of simulated time and prints the simulated / wall
time of the flight, the simulator's own real-time factor, and each node process's CPU share over the
flight. The window only changes how the 10 kHz samples are cut into messages (the flight is the same,
tested in tests/integration/test_lockstep_graph.py). No assertions; numbers only.
"""
from __future__ import annotations

import argparse
import os
import random
import re
import time
from pathlib import Path

from bench_realtime import cpu_s

ROOT = Path(__file__).resolve().parents[1]
SETPOINT = (0.0, 0.0, 0.08)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="hover duration (simulated time)")
    ap.add_argument("--window-steps", default="40,20", help="comma-separated sim.window_steps to compare")
    ap.add_argument("--controller", default="single_loop", help="single_loop | cascaded")
    ap.add_argument("--out", default="/tmp/bench_lockstep", help="directory for records and node logs")
    args = ap.parse_args()
    os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(101, 200))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)

    from bee_experiments.session import Session, SessionParams

    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; domain {os.environ['ROS_DOMAIN_ID']}; "
          f"{args.seconds:g} s hover, {args.controller}")
    for w in (int(x) for x in args.window_steps.split(",") if x):
        out = Path(args.out) / f"window{w}"
        overrides = {"plant_simulator": {"sim.window_steps": w}}
        with Session(ROOT, out, SessionParams(), overrides, log=lambda *_: None) as s:
            cpu0 = {n: cpu_s(p.pid) for n, p in s.graph.procs.items()}
            t0 = time.monotonic()
            o = s.flight(f"bench/window{w}", "hover", setpoint=SETPOINT, start_m=SETPOINT,
                         duration_s=args.seconds, seed=1, linger_s=0.0, controller_type=args.controller)
            wall = time.monotonic() - t0
            cpu1 = {n: cpu_s(p.pid) for n, p in s.graph.procs.items()}
        log = (out / "logs" / "plant_simulator.log")
        m = re.findall(r"real-time factor ([0-9.]+)", log.read_text()) if log.exists() else []
        print(f"window {w} steps ({w * 0.1:g} ms): outcome {o.outcome}; sim {o.sim_s:.2f} s in {wall:.2f} s wall "
              f"(incl. start/stop of the flight) -> {o.sim_s / wall:.2f}x; simulator's own figure "
              f"{m[-1] if m else '?'}x")
        for name in cpu0:
            print(f"  {name:16s} {100 * (cpu1[name] - cpu0[name]) / wall:5.0f} % of a core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
