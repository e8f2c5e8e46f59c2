"""Command line: generate the perching reference .npz from config/trajectory.yaml (sec. 4.2, 5.4).

    make_trajectory --config config/trajectory.yaml --output config/perch_reference.npz

Prints the hand design's and the optimised trajectory's length, terminal tilt and terminal X velocity.
The output is byte-reproducible from the config (``--check`` regenerates and compares with an existing file).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

import yaml

from bee_ilc import trajectory as tr
from bee_ilc.ilc_state import sha256_file

NODE_KEY = "make_trajectory"


def load_config(path: str) -> tr.TrajectoryConfig:
    """TrajectoryConfig from a ROS-style YAML (``make_trajectory: ros__parameters: {groups}``)."""
    with open(path, "r", encoding="utf-8") as fh:
        doc = yaml.safe_load(fh) or {}
    try:
        params = doc[NODE_KEY]["ros__parameters"]
    except (KeyError, TypeError):
        raise ValueError(f"{path}: expected top-level '{NODE_KEY}: ros__parameters:'") from None
    return tr.TrajectoryConfig.from_mapping(params)


def _line(name: str, s: dict) -> str:
    return (f"{name:<10} length {100.0 * s['length_m']:6.2f} cm   terminal tilt "
            f"{math.degrees(s['terminal_tilt_rad']):6.1f} deg   terminal X velocity "
            f"{s['terminal_x_velocity_mps']:+.3f} m/s   terminal Z {100.0 * s['terminal_z_m']:+.2f} cm")


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    ap = argparse.ArgumentParser(prog="make_trajectory", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="config/trajectory.yaml", help="trajectory YAML")
    ap.add_argument("--output", default="config/perch_reference.npz", help="reference .npz to write")
    ap.add_argument("--check", action="store_true",
                    help="do not write; regenerate and compare with the existing --output file")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    t0 = time.perf_counter()
    gen = tr.generate(cfg)
    elapsed = time.perf_counter() - t0
    ref, res = gen.reference, gen.result
    print(f"grid: {ref.t_s.size} samples, dt {cfg.poly.dt_s:g} s, duration {ref.t_s[-1]:.4f} s")
    print(_line("hand", tr.summarise(gen.hand_state2d)))
    print(_line("optimised", tr.summarise(ref.state2d)))
    print(f"optimiser: {res.steps_accepted} accepted / {res.steps_rejected} rejected steps, "
          f"J {res.cost_history[0]:.5g} -> {res.cost_history[-1]:.5g}, {elapsed:.2f} s")
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            digest = tr.save_reference(os.path.join(tmp, "ref.npz"), ref)
        existing = sha256_file(args.output)
        same = digest == existing
        print(f"check: regenerated sha256 {digest} {'==' if same else '!='} {args.output} {existing}")
        return 0 if same else 1
    digest = tr.save_reference(args.output, ref)
    print(f"wrote {args.output} (sha256 {digest})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
