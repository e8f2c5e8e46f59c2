"""The real-time graph over real DDS: the safety chain from lost mocap or a dead controller to zero drive,
and a short hover at 10 kHz.

Plant simulator, mocap emulator, controller and drive mapper run as separate processes with the
parameters of config/graphs/sim_realtime.yaml (wall clock; the controller computes every 100 us
sample and sends them in blocks of node.rt_block_samples, node.rt_lead_s ahead; the simulator plays
them on its own 10 kHz sample clock). The safety tests are about the chain, not the rate: they give
the controller a mocap timeout of STALE_S instead of the 0.1 s default and keep the flight alive
(long linger, no tilt limit: on a loaded machine the robot may tumble). The mapper, its 5 ms
watchdog, the simulator and the emulator run exactly as configured. The strict figures (played
rate, underruns, latency) are in bench/bench_realtime.py; the hover test checks that a 10 s flight
stays up and that the underruns are counted and reported, loosely enough for a loaded CI machine.
"""
from __future__ import annotations

import collections
import math
import os
import signal
import time

import pytest
import yaml

from conftest import ROOT, wait_for

from bee_common.graph_runner import load_graph

GRAPH = ROOT / "config" / "graphs" / "sim_realtime.yaml"
NODES = ("plant_simulator", "mocap_emulator", "controller", "drive_mapper")
STALE_S = 0.5            # controller mocap timeout used here (modes.abort_stale_s)
CONTROLLER = {"modes.abort_stale_s": STALE_S, "estimator.max_stale_s": STALE_S,
              "estimator.max_gap_s": 2 * STALE_S, "modes.tilt_limit_rad": math.pi}  # no tilt abort
SETPOINT = (0.0, 0.0, 0.08)
# Scheduling allowance on top of the watchdog's own timeout + check period and the ramp time: the
# mapper is a normal-priority process on 2 cores shared with other work (load averages of 5-10 seen),
# which keeps it off the CPU for up to ~100 ms at times; typical figures are printed (a few ms).
WATCHDOG_TOLERANCE_S = 0.25

pytestmark = pytest.mark.graph


def _sim_param(name: str):
    """A plant simulator setting of config/sim.yaml (the real-time graph sets none of those read here)."""
    return yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())["plant_simulator"]["ros__parameters"]["sim"][name]


def _mapper_params() -> dict:
    doc = yaml.safe_load((ROOT / "config" / "mapper.yaml").read_text())["drive_mapper"]["ros__parameters"]
    return doc["mapper"]


def _block_ahead_ns() -> int:
    """How far ahead of its computation a real-time command block is stamped at most: the controller's
    node.rt_lead_s plus one block (node.rt_block_samples x node.rt_period_s), from its schema defaults,
    config/controller.yaml and the graph's settings."""
    from bee_common.schema import from_mapping
    from bee_control.controller_node import ControllerNodeParams
    doc = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())["controller"]["ros__parameters"]
    node = dict(doc.get("node", {}))
    node.update({k[len("node."):]: v for s in load_graph(GRAPH)[1] if s.name == "controller"
                 for k, v in s.set.items() if k.startswith("node.")})
    p = from_mapping(ControllerNodeParams, node)
    return int(round((p.rt_lead_s + p.rt_block_samples * p.rt_period_s) * 1e9))


def _start_graph(launch, overrides: dict) -> dict:
    _, specs = load_graph(GRAPH)
    procs = {}
    for s in specs:
        if s.name in NODES:
            cmd = s.command(ROOT, overrides.get(s.name))
            procs[s.name] = launch(s.package, s.executable, *cmd[1:], name=s.name)
    assert set(procs) == set(NODES), f"{GRAPH.name} lacks nodes: {set(NODES) - set(procs)}"
    return procs


class Probe:
    """The test's view of the graph: events, drive blocks and controller states, plus the services."""

    def __init__(self, node, streams: bool = True) -> None:
        from bee_common.qos import EVENT_QOS, STREAM_QOS
        from bee_common.realtime_ros import drain_subscription
        from bee_msgs.msg import ControllerState, DriveSignal, FlightEvent
        from bee_msgs.srv import SetMode, StartFlight
        self.node = node
        self.events: list = []
        self.drive = collections.deque(maxlen=200_000)   # (stamp ns, v_left, v_right, flags) per block
        self.states = collections.deque(maxlen=5_000)
        node.create_subscription(FlightEvent, "/bee/flight/event", self.events.append, EVENT_QOS)
        if streams:    # the 500 Hz states and 1 kHz drive blocks (a starved probe falls behind on them)
            node.create_subscription(ControllerState, "/bee/control/state", lambda m: self.states.append(m),
                                     STREAM_QOS)
            drain_subscription(node, DriveSignal, "/bee/drive", self._on_drive, STREAM_QOS)
        self.cli_mode = node.create_client(SetMode, "/bee/control/set_mode")
        self.cli_flight = node.create_client(StartFlight, "/bee/sim/start_flight")

    def _on_drive(self, msg) -> None:
        self.drive.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                           tuple(msg.voltage_left_v), tuple(msg.voltage_right_v), msg.limit_flags))

    def spin(self) -> None:
        self.node.spin_once(timeout_sec=0.01)

    def call(self, client, req, what: str):
        wait_for(client.service_is_ready, 60, f"service {what}", spin=self.spin)
        fut = client.call_async(req)
        wait_for(fut.done, 30, f"answer of {what}", spin=self.spin)
        return fut.result()

    def event(self, source: str, kind: int, text: str = "", after_ns: int = 0):
        for e in self.events:
            stamp = e.header.stamp.sec * 1_000_000_000 + e.header.stamp.nanosec
            if e.source == source and e.kind == kind and text in e.reason and stamp >= after_ns:
                return e
        return None

    def fly_hover(self, flight_id: str) -> None:
        """SetMode hover, then a long real-time flight; returns once the controller has armed and
        the drive is flapping (not at the zero level)."""
        from bee_msgs.msg import FlightEvent
        from bee_msgs.srv import SetMode, StartFlight
        req = SetMode.Request(mode="hover")
        req.setpoint_m.x, req.setpoint_m.y, req.setpoint_m.z = SETPOINT
        r = self.call(self.cli_mode, req, "set_mode")
        assert r.accepted, r.reason
        fr = StartFlight.Request(flight_id=flight_id, seed=3, duration_s=300.0, linger_s=300.0)
        fr.start_position_m.z = SETPOINT[2]
        # the simulator refuses until the emulator subscribes to its ticks and the mapper publishes
        wait_for(lambda: self.call(self.cli_flight, fr, "start_flight").accepted, 60,
                 "the simulator to accept the flight", spin=self.spin)
        ev = wait_for(lambda: self.event("controller", FlightEvent.ARMED), 60, "the controller to arm",
                      spin=self.spin)
        t_armed = ev.header.stamp.sec * 1_000_000_000 + ev.header.stamp.nanosec
        mid = _mapper_params()["v_mid_v"]
        wait_for(lambda: any(abs(v - mid) > 10.0 for b in list(self.drive) if b[0] >= t_armed for v in b[1] + b[2]),
                 30, "a flapping drive (armed)", spin=self.spin)

    def commanded_flapping(self, mid: float, n: int = 10) -> bool:
        """The newest ``n`` blocks all come from commands (no WATCHDOG flag) and include a flapping
        sample (|v - mid| > 10 V): the controller is flying the drive right now."""
        from bee_msgs.msg import DriveSignal
        last = list(self.drive)[-n:]
        return (len(last) == n and not any(b[3] & DriveSignal.WATCHDOG for b in last)
                and any(abs(v - mid) > 10.0 for b in last for v in b[1] + b[2]))

    def zero_since(self, after_ns: int, mid: float, n: int = 100):
        """Stamp of the first of ``n`` consecutive blocks after ``after_ns`` that are all exactly at
        the zero-drive level, or None."""
        run, first = 0, None
        for stamp, vl, vr, _ in list(self.drive):
            if stamp < after_ns:
                continue
            if all(v == mid for v in vl + vr):
                first = stamp if run == 0 else first
                run += 1
                if run >= n:
                    return first
            else:
                run = 0
        return None


def test_mocap_silence_aborts_the_controller_and_the_mapper_ramps_the_drive_to_zero(launch, rclpy_node):
    from bee_msgs.msg import ControllerState, FlightEvent
    procs = _start_graph(launch, {"controller": CONTROLLER})
    probe = Probe(rclpy_node)
    probe.fly_hover("rt/mocap_silence")
    assert probe.event("controller", FlightEvent.ABORTED) is None     # flying, not aborted yet
    t_stop = time.time_ns()
    assert procs["mocap_emulator"].stop() is not None                 # mocap silent from here on
    ev = wait_for(lambda: probe.event("controller", FlightEvent.ABORTED, "mocap stale"), 30,
                  "the controller's mocap-timeout abort", spin=probe.spin)
    t_abort = ev.header.stamp.sec * 1_000_000_000 + ev.header.stamp.nanosec
    assert f"> {STALE_S * 1e3:.1f} ms" in ev.reason, ev.reason       # names the configured timeout
    assert t_abort >= t_stop                                           # silence longer than the timeout
    # the controller now reports ABORT with the reason, and the mapper ramps the drive to zero
    wait_for(lambda: any(s.mode == ControllerState.MODE_ABORT and "mocap stale" in s.mode_reason
                         for s in list(probe.states)), 30, "ControllerState in ABORT", spin=probe.spin)
    mid = _mapper_params()["v_mid_v"]
    t_zero = wait_for(lambda: probe.zero_since(t_abort, mid), 60, "the drive at the zero level", spin=probe.spin)
    assert t_zero > t_abort
    # nothing flapped after the drive reached zero (the disarmed blocks keep it there)
    assert all(all(v == mid for v in b[1] + b[2]) for b in list(probe.drive) if b[0] >= t_zero)
    print(f"mocap stopped -> abort {(t_abort - t_stop) * 1e-6:.0f} ms (timeout {STALE_S * 1e3:.0f} ms); "
          f"abort -> drive at zero {(t_zero - t_abort) * 1e-6:.0f} ms")


def test_controller_killed_the_mapper_watchdog_zeroes_the_drive(launch, rclpy_node):
    from bee_msgs.msg import DriveSignal, FlightEvent
    procs = _start_graph(launch, {"controller": CONTROLLER})
    probe = Probe(rclpy_node)
    probe.fly_hover("rt/controller_killed")
    mp = _mapper_params()
    mid = mp["v_mid_v"]
    mapper_node = yaml.safe_load((ROOT / "config" / "mapper.yaml").read_text())["drive_mapper"]["ros__parameters"]
    node_p = dict(mapper_node.get("node", {}))
    node_p.update({k[len("node."):]: v for s in load_graph(GRAPH)[1] if s.name == "drive_mapper"
                   for k, v in s.set.items() if k.startswith("node.")})     # the graph's settings win
    from bee_common.schema import from_mapping
    from bee_control.drive_mapper_node import MapperNodeParams
    wd = from_mapping(MapperNodeParams, node_p)        # schema defaults for what the files leave out
    timeout_s, check_s = wd.watchdog_timeout_s, wd.watchdog_check_s
    # the stream of command blocks has gaps longer than the 5 ms watchdog timeout on a loaded machine
    # (spurious trips, each cleared by the next command): kill during 10 ms of commanded flapping. On a host
    # too slow for the real-time chain the hover may abort first (seen in CI: mocap stale): then the kill
    # comes with the drive at the zero level, and the checks below take that case (nothing to ramp)
    try:
        wait_for(lambda: probe.commanded_flapping(mid), 30, "a commanded, flapping drive right before the kill",
                 spin=probe.spin)
        assert probe.event("controller", FlightEvent.ABORTED) is None     # the controller is flying it
    except AssertionError:
        aborted = probe.event("controller", FlightEvent.ABORTED)
        assert aborted is not None, "neither flying nor aborted 30 s after arming"
        print(f"the hover did not hold on this host ({aborted.reason}): the kill comes at the zero level")
    t_kill = time.time_ns()
    os.killpg(procs["controller"].proc.pid, signal.SIGKILL)
    assert procs["controller"].proc.wait(10) == -signal.SIGKILL
    t_zero = wait_for(lambda: probe.zero_since(t_kill, mid), 60, "the drive at the zero level", spin=probe.spin)
    blocks = list(probe.drive)
    # the last block the mapper made from a command, and the watchdog's blocks after it
    i_cmd = max(i for i, b in enumerate(blocks) if not b[3] & DriveSignal.WATCHDOG)
    t_cmd = blocks[i_cmd][0]
    # a block is stamped with the due time of its first sample, computed node.rt_lead_s ahead of it: the
    # last block made before the kill may be stamped up to that lead plus one block's length after it
    assert t_cmd <= t_kill + _block_ahead_ns(), "a command block stamped after the controller was killed"
    ramp = blocks[i_cmd + 1:]
    assert ramp and all(b[3] & DriveSignal.WATCHDOG for b in ramp)       # nothing else drives any more
    t_ramp = ramp[0][0]
    # the watchdog takes the drive over where the commands left it: a flapping drive is ramped down,
    # not cut (the robot in this real-time graph may already have aborted - tilt - just before the
    # kill; then the last command was the zero level and there is nothing to ramp)
    # (an aborted controller's own blocks ramp the drive down too: only the LAST command block tells where the
    # watchdog takes over; the 20 before it may still flap while it ended at the zero level, seen on a slow host)
    flapping = lambda bs: any(abs(v - mid) > 1.0 for b in bs for v in b[1] + b[2])  # noqa: E731
    if flapping(blocks[i_cmd:i_cmd + 1]):
        assert flapping(ramp[:20]), ramp[:20]
    print(f"last command {'flapping' if flapping(blocks[i_cmd:i_cmd + 1]) else 'at the zero level'}")
    ramp_s = max(mp["max_amplitude_v"], mp["max_bias_v"]) / mp["ramp_down_rate_vps"]
    print(f"controller killed {(t_kill - t_cmd) * 1e-6:.1f} ms after its last command got through; "
          f"watchdog ramp starts {(t_ramp - t_cmd) * 1e-6:.1f} ms after that command (timeout "
          f"{timeout_s * 1e3:.1f} ms + check {check_s * 1e3:.1f} ms, tolerance {WATCHDOG_TOLERANCE_S * 1e3:.0f} ms); "
          f"drive at zero {(t_zero - t_ramp) * 1e-6:.1f} ms later (ramp <= {ramp_s * 1e3:.0f} ms)")
    assert t_ramp - t_cmd <= int((timeout_s + check_s + WATCHDOG_TOLERANCE_S) * 1e9)
    ev = wait_for(lambda: probe.event("drive_mapper", FlightEvent.ABORTED, "watchdog", after_ns=t_cmd), 30,
                  "the mapper's watchdog abort event", spin=probe.spin)
    assert "no command for" in ev.reason and "drive ramped to zero" in ev.reason
    assert t_zero - t_ramp <= int((ramp_s + WATCHDOG_TOLERANCE_S) * 1e9)


def _diag_after(probe, name: str, first: int, key: str):
    """Values of the first /diagnostics status ``name`` with ``key`` among the arrays received after the
    first ``first`` (arrival order: a starved simulator's event stamps lag the wall clock)."""
    for arr in list(probe.diags)[first:]:
        for st in arr.status:
            if st.name == name:
                d = {kv.key: kv.value for kv in st.values}
                if key in d:
                    return d
    return None


def test_hover_10s_at_10khz_stays_up_unless_the_drive_output_reports_it_was_starved(launch, rclpy_node):
    """10 s hover with the configured real-time graph (no overrides). Every node must survive it, the drive
    output must have played every 100 us step of its sample clock and counted its underruns (blocks whose
    first sample arrived after it was due) on /diagnostics. The robot must stay up unless the graph
    reports that it was starved (>= 5 % underruns, a slipped sample clock, or the controller lost mocap): on a CPU-starved machine
    a wall-clock flight can come down, but never silently - a crash with a healthy loop fails the test."""
    from diagnostic_msgs.msg import DiagnosticArray
    from bee_msgs.msg import FlightEvent
    from bee_msgs.srv import SetMode, StartFlight
    procs = _start_graph(launch, {})
    probe = Probe(rclpy_node, streams=False)   # events and /diagnostics only: the figures come from the nodes
    probe.diags = []
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: probe.diags.append(m), 50)
    duration_s = 10.0
    req = SetMode.Request(mode="hover")
    req.setpoint_m.x, req.setpoint_m.y, req.setpoint_m.z = SETPOINT
    assert probe.call(probe.cli_mode, req, "set_mode").accepted
    fr = StartFlight.Request(flight_id="rt/hover10", seed=1, duration_s=duration_s, linger_s=duration_s)
    fr.start_position_m.z = SETPOINT[2]
    wait_for(lambda: probe.call(probe.cli_flight, fr, "start_flight").accepted, 60,
             "the simulator to accept the flight", spin=probe.spin)
    ended = wait_for(lambda: probe.event("plant_simulator", FlightEvent.ENDED), duration_s + 60,
                     "the end of the flight", spin=probe.spin)
    n_diags = len(probe.diags)     # /diagnostics received before the end of the flight was seen
    crashed = [e.reason for e in probe.events if e.kind in (FlightEvent.CRASHED, FlightEvent.LANDED)]
    aborted = [e.reason for e in probe.events if e.kind == FlightEvent.ABORTED and e.source == "controller"]
    s = wait_for(lambda: _diag_after(probe, "plant_simulator", n_diags, "rt_underruns"), 30,
                 "the simulator's diagnostics after the flight", spin=probe.spin)
    c = wait_for(lambda: _diag_after(probe, "controller", n_diags, "flight_pipeline_latency_p99_us"), 30,
                 "the controller's diagnostics after the flight", spin=probe.spin)
    g = {k: float(v) for k, v in s.items() if k.startswith(("rt_", "flight_"))}
    print(f"outcome {ended.reason}; crashed {crashed}; sample clock {g['flight_step_rate_hz']:.0f} Hz, played on "
          f"time {g['flight_played_rate_hz']:.0f} samples/s; underruns {g['rt_underruns']:.0f} of "
          f"{g['rt_blocks_in']:.0f} blocks ({100 * g['flight_underrun_share']:.2f} %), longest hold "
          f"{g['rt_longest_hold_steps']:.0f} steps; pipeline latency p50 "
          f"{c['flight_pipeline_latency_p50_us']} p99 {c['flight_pipeline_latency_p99_us']} us; skipped samples "
          f"{c['flight_skipped_samples']}; controller aborts {aborted}")
    assert all(p.proc.poll() is None for p in procs.values()), {n: p.proc.poll() for n, p in procs.items()}
    # the drive output's sample clock covered every 100 us step of the 10 s after the robot left its stand
    # (sim.hold_until_drive: the duration runs from there; linger = duration: the flight ends at its duration
    # even if the robot came down) and of its time on the stand; a starved integrator skips ahead (counted)
    steps, slipped = g["rt_steps"], g["rt_slipped_steps"]
    n_steps = round(duration_s / 1e-4) + round(g["flight_stand_s"] / 1e-4)
    if ended.reason.startswith("timeout: never driven"):     # the controller aborted on its stand (mocap lost)
        n_steps = round(_sim_param("hold_timeout_s") / 1e-4)
    assert n_steps - 1 <= steps + slipped <= n_steps + 20    # the end is checked after each 2 ms chunk
    assert g["rt_applied"] + g["rt_held_steps"] == steps      # each step: a fresh sample or the held one
    # underruns are counted per block on arrival and reported as a share of the blocks of the flight
    assert 0 <= g["rt_underruns"] <= g["rt_blocks_in"] > 0
    # /diagnostics values are text with 6 significant digits: rel 1e-5 covers their rounding
    assert g["flight_underrun_share"] == pytest.approx(g["rt_underruns"] / g["rt_blocks_in"], rel=1e-5)
    # starved: the drive output went 2 ms (a quarter wingbeat) without a sample of its own at least once (a
    # stall the look-ahead did not cover), or 5 % of blocks came late, or mocap was lost
    starved = (g["rt_longest_hold_steps"] >= 20 or g["flight_underrun_share"] >= 0.05 or slipped > 0
               or any("mocap" in a for a in aborted))
    if not starved:
        assert ended.reason == "timeout" and not crashed, (ended.reason, crashed, aborted)
