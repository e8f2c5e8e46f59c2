"""Real-time hover with the whole graph on this machine: control rate, deadline misses, jitter, latency.

Usage (from the repo root, workspace environment sourced: ``source tools/env.sh``):
    python bench/bench_realtime.py [--seconds 10] [--without flight_recorder,ilc_server]
                                   [--set controller.rt.spin_s=0 ...]

Brings up ``config/graphs/sim_realtime.yaml`` (every node its own process, real DDS, an isolated
domain), flies one hover of ``--seconds`` of wall time and prints, from the nodes' own /diagnostics
(per-flight statistics, see bee_common.realtime.LoopStats):

* controller 10 kHz loop: achieved rate, deadline misses (share of periods > 150 us), period jitter
  p50/p99/max, wake-up lateness, compute time per step;
* end-to-end latency mocap capture -> drive output, in two measured pieces: capture -> the control
  step that applies the pose (controller: step time - capture stamp; includes the emulated VICON
  latency ``mocap.latency_s`` and the DDS hop) and command -> drive out (mapper: publish time -
  command stamp; controller compute + publish + DDS hop + mapping); then drive -> plant (simulator:
  step time - sample stamp when a sample takes effect);
* the simulator's integrator (rate, held / late samples), the emulator's delivery error;
* CPU use per node process over the flight, and the hover RMS error from /bee/truth/odom.
No assertions; numbers only.
"""
from __future__ import annotations

import argparse
import math
import os
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETPOINT = (0.0, 0.0, 0.08)
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """utime + stime of a process [s] (all its threads)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return math.nan
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="hover duration (wall time)")
    ap.add_argument("--without", default="", help="comma-separated nodes of the graph not to start")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="parameter override, e.g. controller.rt.spin_s=0 (repeatable)")
    ap.add_argument("--fifo", action="store_true",
                    help="SCHED_FIFO for the graph (controller 50/49, mapper 48, emulator 47, simulator 46/45): "
                         "the graph then preempts every other process of the machine")
    ap.add_argument("--graph", default="config/graphs/sim_realtime.yaml")
    ap.add_argument("--out", default="/tmp/bench_realtime", help="directory for the node logs")
    args = ap.parse_args()

    # an isolated DDS domain on localhost for the graph and this process
    os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(101, 200))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry

    from bee_msgs.msg import FlightEvent

    from bee_common.graph_runner import Graph, load_graph, parse_sets
    from bee_common.qos import STREAM_QOS
    from bee_experiments.flight_client import FlightClient

    _, specs = load_graph(ROOT / args.graph)
    drop = {n for n in args.without.split(",") if n}
    specs = [s for s in specs if s.name not in drop]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sets = list(args.set)
    if args.fifo:
        sets = ["controller.rt.fifo_priority=50", "drive_mapper.node.rt_fifo_priority=48",
                "mocap_emulator.emulator.rt_fifo_priority=47", "plant_simulator.rt.fifo_priority=46"] + sets
    graph = Graph(specs, ROOT, overrides=parse_sets(sets), out=open(out / "graph.log", "w"),
                  log_dir=out / "logs")
    print(f"graph: {', '.join(s.name for s in specs)} (logs in {out}); domain {os.environ['ROS_DOMAIN_ID']}; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    graph.start()
    client = None
    try:
        client = FlightClient("bench")
        diags: dict[str, list[tuple[float, dict]]] = {}
        odom: list[tuple] = []

        def on_diag(msg: DiagnosticArray) -> None:
            for st in msg.status:
                diags.setdefault(st.name, []).append((time.monotonic(), {kv.key: kv.value for kv in st.values}))

        def on_odom(msg: Odometry) -> None:
            p = msg.pose.pose.position
            odom.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, p.x, p.y, p.z))

        client.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
        client.node.create_subscription(Odometry, "/bee/truth/odom", on_odom, STREAM_QOS)
        alive = lambda: (_ for _ in ()).throw(RuntimeError(f"node died: {graph.dead_required()}")) \
            if graph.dead_required() else None  # noqa: E731
        for c in (client.cli_mode, client.cli_flight):
            client.spin_until(c.service_is_ready, 120, f"service {c.srv_name}", alive)
        client.spin_until(lambda: client.node.count_publishers("/bee/drive") >= 1
                          and client.node.count_subscribers("/bee/sim/tick") >= 1, 60, "graph links", alive)
        client.pause(2.0, alive)   # let every node settle (the controller's loop is already streaming)
        client.set_mode("hover", SETPOINT, alive=alive)
        from bee_msgs.srv import StartFlight
        first = len(client.events)
        # linger = the whole duration: the loops run the full time even if the robot comes down
        req = StartFlight.Request(flight_id="bench/hover", seed=1, duration_s=args.seconds, linger_s=args.seconds)
        req.start_position_m.x, req.start_position_m.y, req.start_position_m.z = SETPOINT
        cpu0 = {n: cpu_s(p.pid) for n, p in graph.procs.items()}
        t0 = time.monotonic()
        r = client.call(client.cli_flight, req, alive=alive)
        if not r.accepted:
            raise RuntimeError(f"simulator refused the flight: {r.reason}")
        # the statistics are per flight and cumulative: read them after --seconds of wall time
        # (a starved simulator would take longer to reach its own end of flight)
        client.pause(args.seconds, alive)
        wall = time.monotonic() - t0
        cpu1 = {n: cpu_s(p.pid) for n, p in graph.procs.items()}
        t_end = time.monotonic()
        events = client.events[first:]
        want = {"controller", "drive_mapper", "plant_simulator", "mocap_emulator"} - drop
        client.spin_until(lambda: all(any(t > t_end + 0.05 for t, _ in diags.get(n, [])) for n in want),
                          10, "diagnostics after the flight", alive)
    finally:
        if client is not None:
            client.close()
        graph.stop()

    last = {n: v[-1][1] for n, v in diags.items()}
    f = lambda d, k: float(d.get(k, "nan"))  # noqa: E731
    kinds = {1: "armed", 7: "aborted", 8: "ended", 6: "crashed", 10: "landed"}
    t_armed = next((e.header.stamp.sec + e.header.stamp.nanosec * 1e-9 for e in events if e.kind == FlightEvent.ARMED), math.nan)
    shown = [e for e in events if not (e.kind == FlightEvent.ABORTED and e.source == "drive_mapper")]
    trips = len(events) - len(shown)
    print(f"\nflight: {wall:.1f} s wall; events (t from start): "
          + "; ".join(f"{e.header.stamp.sec + e.header.stamp.nanosec * 1e-9 - t_armed:.2f} s "
                      f"{kinds.get(e.kind, e.kind)} ({e.source}: {e.reason[:60]})" for e in shown)
          + f"; mapper watchdog trips (aborted events): {trips}")
    c = last.get("controller", {})
    n = f(c, "flight_periods")
    print(f"\ncontroller 10 kHz loop over the flight ({n:.0f} periods):")
    print(f"  achieved rate        {f(c, 'flight_rate_hz'):10.0f} Hz   (goal 10000)")
    print(f"  deadline misses      {100 * f(c, 'flight_deadline_miss_share'):10.3f} %    of periods > 150 us "
          f"(goal < 0.1 %); skipped periods {f(c, 'flight_skipped_periods'):.0f}")
    print(f"  period               p50 {f(c, 'flight_period_p50_us'):7.1f}  p99 {f(c, 'flight_period_p99_us'):7.1f}  "
          f"max {f(c, 'flight_period_max_us'):9.1f} us")
    print(f"  wake-up lateness     p50 {f(c, 'flight_late_p50_us'):7.1f}  p99 {f(c, 'flight_late_p99_us'):7.1f}  "
          f"max {f(c, 'flight_late_max_us'):9.1f} us")
    print(f"  compute per step     p50 {f(c, 'flight_compute_p50_us'):7.1f}  p99 {f(c, 'flight_compute_p99_us'):7.1f}  "
          f"max {f(c, 'flight_compute_max_us'):9.1f} us")
    print(f"  last 1 s window      rate {f(c, 'rate_hz'):7.0f} Hz, misses {100 * f(c, 'deadline_miss_share'):.3f} %, "
          f"period p50 {f(c, 'period_p50_us'):.1f} p99 {f(c, 'period_p99_us'):.1f} max {f(c, 'period_max_us'):.1f} us")
    m = last.get("drive_mapper", {})
    print("\nlatency, mocap capture -> drive output:")
    print(f"  capture -> pose arrives at controller  p50 {f(c, 'flight_pose_transport_p50_us'):7.0f}  "
          f"p99 {f(c, 'flight_pose_transport_p99_us'):7.0f}  max {f(c, 'flight_pose_transport_max_us'):7.0f} us"
          f"  (includes the emulated VICON latency)")
    print(f"  capture -> control step applying it   p50 {f(c, 'flight_pose_age_p50_us'):7.0f}  "
          f"p99 {f(c, 'flight_pose_age_p99_us'):7.0f}  max {f(c, 'flight_pose_age_max_us'):7.0f} us")
    print(f"  command stamp -> drive out (mapper)   p50 {f(m, 'flight_cmd_age_p50_us'):7.0f}  "
          f"p99 {f(m, 'flight_cmd_age_p99_us'):7.0f}  max {f(m, 'flight_cmd_age_max_us'):7.0f} us")
    e2e50 = f(c, "flight_pose_age_p50_us") + f(m, "flight_cmd_age_p50_us")
    e2e99 = f(c, "flight_pose_age_p99_us") + f(m, "flight_cmd_age_p99_us")
    print(f"  capture -> drive out (sum)            p50 ~{e2e50:6.0f}  p99 <= {e2e99:6.0f} us")
    s = last.get("plant_simulator", {})
    print(f"  drive stamp -> takes effect in plant  p50 {f(s, 'flight_drive_age_p50_us'):7.0f}  "
          f"p99 {f(s, 'flight_drive_age_p99_us'):7.0f}  max {f(s, 'flight_drive_age_max_us'):7.0f} us")
    steps = f(s, "rt_steps")
    print(f"\nplant simulator integrator: rate {f(s, 'flight_rate_hz'):.0f} Hz wake-ups, {steps:.0f} steps; "
          f"held (no fresh sample) {100 * f(s, 'rt_held_steps') / max(steps, 1):.1f} % of steps; "
          f"late (> rt_late_after_s) {100 * f(s, 'rt_late') / max(f(s, 'rt_applied'), 1):.1f} % of applied samples; "
          f"superseded {f(s, 'rt_superseded'):.0f}; deadline misses {100 * f(s, 'flight_deadline_miss_share'):.2f} %")
    e = last.get("mocap_emulator", {})
    print(f"mocap emulator: published {f(e, 'published'):.0f}, late {f(e, 'late'):.0f}, delivery error "
          f"p50 {f(e, 'delivery_error_p50_us'):.0f} p99 {f(e, 'delivery_error_p99_us'):.0f} us")
    print(f"drive mapper: blocks in {f(m, 'blocks_in'):.0f}, watchdog trips {f(m, 'watchdog_trips'):.0f}")
    print("\nCPU over the flight (share of one core):")
    for name in graph.procs:
        print(f"  {name:16s} {100 * (cpu1[name] - cpu0[name]) / wall:6.0f} %")
    if len(odom) > 100:
        t_first = odom[0][0]
        pts = [o for o in odom if o[0] - t_first >= 2.0]
        if pts:
            rms = [math.sqrt(sum((o[1 + k] - SETPOINT[k]) ** 2 for o in pts) / len(pts)) for k in range(3)]
            print(f"\nhover RMS after 2 s (truth): X {rms[0] * 1e3:.2f}  Y {rms[1] * 1e3:.2f}  Z {rms[2] * 1e3:.2f} mm "
                  f"({len(odom)} odom messages)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
