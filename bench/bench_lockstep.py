"""Real-time factor of the lockstep graph (goal >= 2x) and CPU per simulated second per node (goal <= 1 s).

Usage (from the repo root, workspace environment sourced: ``source tools/env.sh``):
    python bench/bench_lockstep.py [--seconds 5] [--window-steps 40] [--controller single_loop]
                                   [--out DIR] [--root REPO]

For each window length, brings up ``config/graphs/sim_lockstep.yaml`` (six node processes, real DDS, an
isolated domain), flies one hover of ``--seconds`` of simulated time and prints:

* the real-time factor (simulated / wall time of the flight, its start and stop included) and the
  simulator's own figure;
* per node process: CPU-seconds per simulated second, message deliveries per simulated second
  (messages of every topic the node subscribes to: counted from the flight's record and, for /clock
  and the recorder progress, by this process's own subscription), and CPU per delivery (all of the
  node's CPU over the flight divided by its deliveries: an upper bound on the cost of one message);
  and the totals.

Every run writes its records and node logs to a new folder below ``--out`` (default: the system temp
dir). ``--root`` runs another checkout's config (same script, e.g. for a before/after comparison).
The window only changes how the 10 kHz samples are cut into messages (the flight is the same,
tested in tests/integration/test_lockstep_graph.py). No assertions; numbers only.
"""
from __future__ import annotations

import argparse
import os
import random
import re
import tempfile
import time
from pathlib import Path

from bench_realtime import cpu_s

SETPOINT = (0.0, 0.0, 0.08)
COUNTED_HERE = ("/clock", "/bee/recorder/progress")   # not in the record


def deliveries_per_node(client, record_counts: dict[str, int], counted: dict[str, int]) -> dict[str, int]:
    """Messages delivered to each node: for each topic it subscribes to, the topic's message count."""
    out: dict[str, int] = {}
    me = client.node.get_name()
    for topic, n in list(record_counts.items()) + list(counted.items()):
        for info in client.node.get_subscriptions_info_by_topic(topic):
            if info.node_name != me:
                out[info.node_name] = out.get(info.node_name, 0) + n
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="hover duration (simulated time)")
    ap.add_argument("--window-steps", default="40", help="comma-separated sim.window_steps to compare")
    ap.add_argument("--controller", default="single_loop", help="single_loop | cascaded")
    ap.add_argument("--out", default=tempfile.gettempdir(),
                    help="a new folder for this run's records and node logs is made below this one")
    ap.add_argument("--root", default=str(Path(__file__).resolve().parents[1]),
                    help="repository whose config/ and graph to run (default: this one)")
    args = ap.parse_args()
    root = Path(args.root).resolve()
    os.environ["ROS_DOMAIN_ID"] = os.environ.get("BENCH_ROS_DOMAIN_ID") or str(
        random.Random(os.getpid()).randint(101, 200))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)

    from bee_experiments.session import Session, SessionParams
    from bee_record.bag_read import open_bag
    from rclpy.qos import qos_profile_system_default
    from rosgraph_msgs.msg import Clock
    from bee_common.qos import EVENT_QOS
    from bee_msgs.msg import RecorderProgress

    run_dir = Path(tempfile.mkdtemp(prefix="bench_lockstep_", dir=args.out))
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; domain {os.environ['ROS_DOMAIN_ID']}; "
          f"{args.seconds:g} s hover, {args.controller}; executor {os.environ.get('BEE_EXECUTOR', 'default')}; "
          f"output {run_dir}")
    for w in (int(x) for x in args.window_steps.split(",") if x):
        out = run_dir / f"window{w}"
        overrides = {"plant_simulator": {"sim.window_steps": w}}
        with Session(root, out, SessionParams(), overrides, log=lambda *_: None) as s:
            counted = {t: 0 for t in COUNTED_HERE}

            def counter(topic):
                def cb(_msg) -> None:
                    counted[topic] += 1
                return cb
            s.client.node.create_subscription(Clock, "/clock", counter("/clock"), qos_profile_system_default)
            s.client.node.create_subscription(RecorderProgress, "/bee/recorder/progress",
                                              counter("/bee/recorder/progress"), EVENT_QOS)
            s.client.pause(1.0)
            counted = {t: 0 for t in COUNTED_HERE}
            cpu0 = {n: cpu_s(p.pid) for n, p in s.graph.procs.items()}
            t0 = time.monotonic()
            o = s.flight(f"bench/window{w}", "hover", setpoint=SETPOINT, start_m=SETPOINT,
                         duration_s=args.seconds, seed=1, linger_s=0.0, controller_type=args.controller)
            wall = time.monotonic() - t0
            cpu1 = {n: cpu_s(p.pid) for n, p in s.graph.procs.items()}
            rec = open_bag(o.record_path).counts() if o.record_path else {}
            deliv = deliveries_per_node(s.client, rec, counted)
        log = (out / "logs" / "plant_simulator.log")
        m = re.findall(r"real-time factor ([0-9.]+)", log.read_text()) if log.exists() else []
        print(f"window {w} steps ({w * 0.1:g} ms): outcome {o.outcome}; sim {o.sim_s:.2f} s in {wall:.2f} s wall "
              f"(incl. start/stop of the flight) -> real-time factor {o.sim_s / wall:.2f}x; simulator's own "
              f"figure {m[-1] if m else '?'}x")
        print(f"  {'node':16s} {'% core':>7s} {'CPU-s/sim-s':>12s} {'deliveries/sim-s':>17s} {'us CPU/delivery':>16s}")
        tot_cpu = tot_del = 0.0
        for name in cpu0:
            c = cpu1[name] - cpu0[name]
            d = deliv.get(name, 0)
            tot_cpu += c
            tot_del += d
            per = f"{1e6 * c / d:16.0f}" if d else f"{'-':>16s}"
            print(f"  {name:16s} {100 * c / wall:7.0f} {c / o.sim_s:12.2f} {d / o.sim_s:17.0f} {per}")
        per = f"{1e6 * tot_cpu / tot_del:16.0f}" if tot_del else f"{'-':>16s}"
        print(f"  {'all nodes':16s} {100 * tot_cpu / wall:7.0f} {tot_cpu / o.sim_s:12.2f} {tot_del / o.sim_s:17.0f} {per}")
        print(f"  messages in the record: {sum(rec.values())} "
              f"({', '.join(f'{t} {n}' for t, n in sorted(rec.items()))}); counted here: "
              f"{', '.join(f'{t} {n}' for t, n in counted.items())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
