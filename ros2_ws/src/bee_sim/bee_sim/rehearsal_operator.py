"""The operator's hands in a rehearsal (``./bee perch --live --operator-hook ...`` against a simulated graph).

Run by the live campaign after the operator said 'fly' (environment: BEE_FLIGHT_ID, BEE_START_M,
BEE_SEED, BEE_SCATTER_M, BEE_DURATION_S, BEE_REPAIR_SEED): it puts the simulated robot back on its
stand at the start position, as an operator does between attempts, by calling the simulator's
``/bee/sim/start_flight`` (with ``sim.hold_until_drive`` the robot then waits there until the
controller switches the drive on). The campaign itself calls no simulator service and reads no
simulator event; this hook is the simulator's side of the bench.

    python3 -m bee_sim.rehearsal_operator [--linger-s 1.0] [--margin-s 3.0] [--timeout-s 60]

Exit 0 when the robot is on its stand, 1 with the simulator's reason otherwise.
"""
from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--linger-s", type=float, default=1.0, help="simulate this long after perched / crashed")
    ap.add_argument("--margin-s", type=float, default=3.0, help="sim flight = BEE_DURATION_S + this")
    ap.add_argument("--timeout-s", type=float, default=60.0, help="give up after this long (wall)")
    args = ap.parse_args(argv)
    try:
        flight_id = os.environ["BEE_FLIGHT_ID"]
        start = [float(v) for v in os.environ["BEE_START_M"].split()]
        seed = int(os.environ.get("BEE_SEED", "0"))
        scatter = float(os.environ.get("BEE_SCATTER_M", "0"))
        duration = float(os.environ.get("BEE_DURATION_S", "5")) + args.margin_s
        repair = int(os.environ.get("BEE_REPAIR_SEED", "0"))
    except (KeyError, ValueError) as exc:
        print(f"rehearsal_operator: bad or missing environment: {exc}", file=sys.stderr)
        return 2
    import rclpy
    from rclpy.context import Context
    from bee_msgs.srv import StartFlight
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("rehearsal_operator", context=ctx)
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    cli = node.create_client(StartFlight, "/bee/sim/start_flight")
    deadline = time.monotonic() + args.timeout_s
    why = "no simulator service"
    try:
        while time.monotonic() < deadline:
            if not cli.service_is_ready():
                ex.spin_once(timeout_sec=0.05)
                continue
            req = StartFlight.Request(flight_id=flight_id, scatter_m=scatter, seed=seed, duration_s=duration,
                                      linger_s=args.linger_s, repair_seed=repair)
            req.start_position_m.x, req.start_position_m.y, req.start_position_m.z = start
            fut = cli.call_async(req)
            while not fut.done() and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
            r = fut.result() if fut.done() else None
            if r is not None and r.accepted:
                print(f"robot on its stand for '{flight_id}'")
                return 0
            why = r.reason if r is not None else "no answer"
            if r is not None and not ("still running" in why or why.startswith("lockstep graph not connected")):
                break
            t_retry = time.monotonic() + 0.1     # the previous flight is still lingering: wait for it
            while time.monotonic() < t_retry:
                ex.spin_once(timeout_sec=0.02)
        print(f"rehearsal_operator: the simulator refused '{flight_id}': {why}", file=sys.stderr)
        return 1
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


if __name__ == "__main__":
    raise SystemExit(main())
