"""Real-time hover with the whole graph on this machine: played rate, underruns, latency, jitter.

Usage (from the repo root, workspace environment sourced: ``source tools/env.sh``):
    python bench/bench_realtime.py [--seconds 60] [--without flight_recorder,ilc_server] [--no-fifo]
                                   [--set controller.node.rt_lead_s=0.002 ...] [--no-record]

Brings up ``config/graphs/sim_realtime.yaml`` (every node its own process, real DDS, an isolated
domain), flies one hover of ``--seconds`` of wall time with the flight recorder writing the record
(unless ``--no-record``) and prints, from the nodes' own /diagnostics (per-flight statistics):

* controller: a block per pose (B samples, ``lead`` after the pose's arrival); wake-up rate, misses
  (wake-up periods > 1.5 mocap periods), samples skipped (a wake-up so late that they were nearly due),
  compute per block;
* latency: pose arrival -> due time of the first drive sample computed with it (the pipeline
  latency), capture -> that sample (includes the emulated VICON latency), how far ahead of due
  the drive leaves the mapper and reaches the simulator;
* the drive output (simulator): its sample clock, samples played at their own step per second
  (goal 10 kHz), underruns (blocks whose first sample arrived after it was due; goal < 0.1 %),
  held / ramped steps; the emulator's delivery error;
* CPU use per node process over the flight, and the hover RMS error from /bee/truth/odom.
Every run writes to a fresh folder (``--out``, default a new ``bench_realtime-*`` temp folder).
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
    ap.add_argument("--seconds", type=float, default=60.0, help="hover duration (wall time)")
    ap.add_argument("--no-record", action="store_true", help="do not record the flight (the recorder still "
                    "subscribes to every topic)")
    ap.add_argument("--seed", type=int, default=1, help="flight seed (start scatter, sensor noise)")
    ap.add_argument("--without", default="", help="comma-separated nodes of the graph not to start")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="parameter override, e.g. controller.rt.spin_s=0 (repeatable)")
    ap.add_argument("--no-fifo", action="store_true",
                    help="normal scheduling for the whole graph (the graph file gives the chain SCHED_FIFO: "
                         "controller 50/49, mapper 48, emulator 47, simulator 46/45)")
    ap.add_argument("--graph", default="config/graphs/sim_realtime.yaml")
    ap.add_argument("--out", default="", help="new directory for the node logs and the record "
                    "(default: a fresh temporary one)")
    args = ap.parse_args()

    # an isolated DDS domain on localhost for the graph and this process (ROS_DOMAIN_ID above 100 if
    # given, e.g. one reserved for you on a shared machine; else a random one in 101-200)
    if int(os.environ.get("ROS_DOMAIN_ID", "0") or 0) <= 100:
        os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(101, 200))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry

    from bee_msgs.msg import FlightEvent

    from bee_common.graph_runner import Graph, load_graph, parse_sets
    from bee_common.qos import STREAM_QOS
    from bee_experiments.flight_client import FlightClient, FlightGraphError

    _, specs = load_graph(ROOT / args.graph)
    drop = {n for n in args.without.split(",") if n}
    specs = [s for s in specs if s.name not in drop]
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=False)   # a fresh folder each run: never mix two runs' records
    else:
        import tempfile
        out = Path(tempfile.mkdtemp(prefix="bench_realtime-"))
    sets = [f"flight_recorder.recorder.root={out / 'flights'}"] + list(args.set)
    if args.no_fifo:
        sets = ["controller.rt.fifo_priority=0", "drive_mapper.node.rt_fifo_priority=0",
                "mocap_emulator.emulator.rt_fifo_priority=0", "plant_simulator.rt.fifo_priority=0"] + sets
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
        req = StartFlight.Request(flight_id="bench/hover", seed=args.seed, duration_s=args.seconds,
                                  linger_s=args.seconds)
        req.start_position_m.x, req.start_position_m.y, req.start_position_m.z = SETPOINT
        recording = "flight_recorder" in graph.procs and not args.no_record
        if recording:
            client.start_recording("bench/hover", alive=alive)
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
        record = ""
        if recording:
            try:
                record = client.stop_recording(alive=alive)
            except FlightGraphError as exc:      # a starved recorder: still print the loop figures
                record = f"(not closed: {exc})"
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
    m = last.get("drive_mapper", {})
    s = last.get("plant_simulator", {})
    n = f(c, "flight_periods")
    bs = f(c, "block_samples")
    print(f"\ncontroller: blocks of {bs:.0f} samples ({bs * 0.1:.1f} ms), lead {f(c, 'lead_us') / 1e3:.2f} ms; "
          f"{n:.0f} wake-ups over the flight:")
    print(f"  wake-up rate         {f(c, 'flight_rate_hz'):10.0f} Hz   (= {f(c, 'flight_rate_hz') * bs:.0f} samples/s)")
    print(f"  misses               {100 * f(c, 'flight_deadline_miss_share'):10.3f} %    of wake-up periods > 1.5 blocks; "
          f"samples skipped (already due) {f(c, 'flight_skipped_samples'):.0f}")
    print(f"  wake-up period       p50 {f(c, 'flight_period_p50_us'):7.1f}  p99 {f(c, 'flight_period_p99_us'):7.1f}  "
          f"max {f(c, 'flight_period_max_us'):9.1f} us")
    print(f"  wake-up lateness     p50 {f(c, 'flight_late_p50_us'):7.1f}  p99 {f(c, 'flight_late_p99_us'):7.1f}  "
          f"max {f(c, 'flight_late_max_us'):9.1f} us")
    print(f"  compute per block    p50 {f(c, 'flight_compute_p50_us'):7.1f}  p99 {f(c, 'flight_compute_p99_us'):7.1f}  "
          f"max {f(c, 'flight_compute_max_us'):9.1f} us")
    print("\nlatency (system clock):")
    print(f"  pose arrival -> first drive sample using it  p50 {f(c, 'flight_pipeline_latency_p50_us'):7.0f}  "
          f"p99 {f(c, 'flight_pipeline_latency_p99_us'):7.0f}  max {f(c, 'flight_pipeline_latency_max_us'):7.0f} us"
          f"  (goal p99 <= 2000)")
    print(f"  capture -> first drive sample using it       p50 {f(c, 'flight_pose_age_p50_us'):7.0f}  "
          f"p99 {f(c, 'flight_pose_age_p99_us'):7.0f}  max {f(c, 'flight_pose_age_max_us'):7.0f} us"
          f"  (includes the emulated VICON latency)")
    print(f"  capture -> pose arrives at the controller    p50 {f(c, 'flight_pose_transport_p50_us'):7.0f}  "
          f"p99 {f(c, 'flight_pose_transport_p99_us'):7.0f}  max {f(c, 'flight_pose_transport_max_us'):7.0f} us")
    print(f"  drive leaves the mapper, ahead of due        p50 {f(m, 'flight_drive_headroom_p50_us'):7.0f}  "
          f"p99 {f(m, 'flight_drive_headroom_p99_us'):7.0f} us; already due: {f(m, 'flight_late_blocks'):.0f} blocks")
    print(f"  drive reaches the simulator, ahead of due    p50 {f(s, 'flight_arrival_headroom_p50_us'):7.0f}  "
          f"p99 {f(s, 'flight_arrival_headroom_p99_us'):7.0f} us (late ones count as 0)")
    print(f"  drive stamp -> takes effect in the plant     p50 {f(s, 'flight_drive_age_p50_us'):7.0f}  "
          f"p99 {f(s, 'flight_drive_age_p99_us'):7.0f}  max {f(s, 'flight_drive_age_max_us'):7.0f} us (0 = on time)")
    steps = f(s, "rt_steps")
    blocks = f(s, "rt_blocks_in")
    print(f"\ndrive output (simulator): sample clock {f(s, 'flight_step_rate_hz'):.0f} Hz, {steps:.0f} steps; "
          f"played at their own step {f(s, 'flight_played_rate_hz'):.0f} samples/s (goal 10000)")
    print(f"  underruns            {f(s, 'rt_underruns'):.0f} of {blocks:.0f} blocks = "
          f"{100 * f(s, 'flight_underrun_share'):.3f} % (goal < 0.1 %); blocks played late {f(s, 'rt_late_blocks'):.0f}")
    print(f"  played from look-ahead samples (the next block late) {100 * f(s, 'rt_lookahead_steps') / max(steps, 1):.2f} % "
          f"of steps; longest run without a sample {f(s, 'rt_longest_hold_steps'):.0f} steps")
    print(f"  held steps {100 * f(s, 'rt_held_steps') / max(steps, 1):.2f} %, ramped {f(s, 'rt_ramp_steps'):.0f}, "
          f"late samples {f(s, 'rt_late_samples'):.0f}, superseded {f(s, 'rt_superseded'):.0f}; integrator wake-ups "
          f"{f(s, 'flight_rate_hz'):.0f} Hz, misses {100 * f(s, 'flight_deadline_miss_share'):.2f} %")
    e = last.get("mocap_emulator", {})
    print(f"mocap emulator: published {f(e, 'published'):.0f}, late {f(e, 'late'):.0f}, delivery error "
          f"p50 {f(e, 'delivery_error_p50_us'):.0f} p99 {f(e, 'delivery_error_p99_us'):.0f} us")
    print(f"drive mapper: blocks in {f(m, 'blocks_in'):.0f}, watchdog trips {f(m, 'watchdog_trips'):.0f}")
    print(f"record: {record or '(none)'}; logs in {out}")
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
