"""A running simulated flight graph plus the campaign's client of it (used by every experiment).

:class:`Session` brings up the lockstep graph (``config/graphs/sim_lockstep.yaml``), or with
``--realtime`` the wall-clock graph (``config/graphs/sim_realtime.yaml``: same parameter files and
seeds), with the experiment's overrides (records, ILC state and trim file inside the experiment's
directory), waits until it is connected, and offers one method per kind of flight. Every wait also
checks that no required node has died (the error names it and its exit code). In the real-time
graph each flight's outcome also carries the loop figures the nodes report on /diagnostics after
it (:func:`realtime_figures`: played rate, underruns, latency percentiles, deadline misses).
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Mapping

from bee_common.graph_runner import Graph, GraphError, load_graph
from bee_common.node_support import EXIT_PARAMETER_ERROR
from bee_common.schema import param

from bee_common.events import name_of
from bee_experiments.flight_client import FlightClient, FlightGraphError


@dataclasses.dataclass(frozen=True)
class FlightOutcome:
    """What the campaign learns from the events of one flight."""
    flight_id: str
    record_path: str
    outcome: str                 # reason of the ENDED event: perched | crashed | landed | timeout | ...
    closest_x_m: float           # max X reached (world)
    contact_tilt_rad: float      # nan without wall contact
    contact_speed_mps: float     # normal speed at first contact, nan without contact
    perch_started: bool
    aborted_reason: str
    wall_s: float                # wall-clock duration of the flight
    sim_s: float                 # simulated duration
    outcome_source: str = "simulator"   # simulator (contact events) | mocap (bee_experiments.mocap_outcome) | operator
    mocap_outcome: str = ""      # live: the classifier's outcome (kept when the operator corrects it)
    mocap_evidence: str = ""     # live: the classifier's evidence line
    mocap_poses_lost: int | None = None   # live: poses in the record the campaign's own stream lacked; None: no record
    loop: Mapping = dataclasses.field(default_factory=dict)   # real time: realtime_figures() of the flight

    @property
    def perched(self) -> bool:
        return self.outcome == "perched"


# summary.json name -> (node, /diagnostics key) of the real-time loop figures of one flight
REALTIME_FIGURES = {
    "played_rate_hz": ("plant_simulator", "flight_played_rate_hz"),
    "sample_clock_hz": ("plant_simulator", "flight_step_rate_hz"),
    "underruns": ("plant_simulator", "rt_underruns"),
    "blocks": ("plant_simulator", "rt_blocks_in"),
    "underrun_share": ("plant_simulator", "flight_underrun_share"),
    "held_steps": ("plant_simulator", "rt_held_steps"),
    "ramp_steps": ("plant_simulator", "rt_ramp_steps"),
    "steps": ("plant_simulator", "rt_steps"),
    "pipeline_latency_p50_us": ("controller", "flight_pipeline_latency_p50_us"),
    "pipeline_latency_p99_us": ("controller", "flight_pipeline_latency_p99_us"),
    "capture_to_drive_p50_us": ("controller", "flight_pose_age_p50_us"),
    "capture_to_drive_p99_us": ("controller", "flight_pose_age_p99_us"),
    "deadline_miss_share": ("controller", "flight_deadline_miss_share"),
    "skipped_samples": ("controller", "flight_skipped_samples"),
    "block_samples": ("controller", "block_samples"),
    "lead_us": ("controller", "lead_us"),
    "compute_p99_us": ("controller", "flight_compute_p99_us"),
    "mapper_late_blocks": ("drive_mapper", "flight_late_blocks"),
    "watchdog_trips": ("drive_mapper", "watchdog_trips"),
}
REALTIME_NODES = ("plant_simulator", "controller", "drive_mapper")


def realtime_figures(diags: Mapping[str, Mapping[str, str]]) -> dict:
    """The REALTIME_FIGURES of one flight from the nodes' /diagnostics values (strings); a figure a
    node did not report is NaN."""
    out = {}
    for name, (node, key) in REALTIME_FIGURES.items():
        try:
            out[name] = float(diags.get(node, {}).get(key, "nan"))
        except ValueError:
            out[name] = math.nan
    return out


def _parameter_error(log: Path) -> str:
    """': <the refusal>' from a node's log when it exited refusing its parameters (node_support.run_node
    writes one '[ERROR] ' line), else ''."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    errors = [x[len("[ERROR] "):] for x in lines if x.startswith("[ERROR] ")]
    return f": {errors[-1]}" if errors else ""


@dataclasses.dataclass(frozen=True)
class SessionParams:
    graph: str = param("config/graphs/sim_lockstep.yaml", doc="graph description to bring up")
    robot_file: str = param("config/robot.yaml", doc="true robot of the simulator (--robot FILE)")
    connect_timeout_s: float = param(90.0, 1.0, 600.0, "s", "time allowed for the graph to come up")
    duplicate_wait_s: float = param(25.0, 0.0, 600.0, "s", "time allowed for node names to become unique on "
                                    "the domain before refusing it (stale entries of a killed graph expire)")


class SimulatedFlights:
    """How a simulated flight starts and ends: ``/bee/sim/start_flight`` places the robot, the
    simulator's contact events and its ENDED event tell the outcome. The other implementation
    of the same three methods is :class:`bee_experiments.live.LiveFlights` (a running graph, no simulator)."""

    starts_graph = True
    ilc_timeout_s = 120.0          # wall time for compute_feedforward's answer
    feedforward_timeout_s = 30.0   # wall time for the new estimate on /bee/ilc/feedforward

    def wait_graph(self, s: "Session") -> None:
        if s.realtime:
            s.client.watch_diagnostics()
        s.client.wait_graph(s.params.connect_timeout_s, s.has_recorder, s.has_ilc, s.alive,
                            realtime=s.realtime)
        s.client.check_domain_is_ours([spec.name for spec in s.graph.specs], s.params.duplicate_wait_s,
                                      s.alive, s.params.connect_timeout_s)

    def fly(self, s: "Session", flight_id: str, mode: str, *, setpoint, start_m, duration_s: float, seed: int,
            scatter_m: float, linger_s: float, reference_path: str, ff_iteration: int, controller_type: str,
            start_delay_s: float, record: bool, trim_tau_o_n_m, trim_t_o_mps2=(),
            hover_gate_s_tau_radps: float = 0.0) -> FlightOutcome:
        c = s.client
        c.refuse_shared_domain()
        c.set_mode(mode, setpoint, reference_path, ff_iteration, controller_type, start_delay_s,
                   alive=s.alive, trim_tau_o_n_m=trim_tau_o_n_m, trim_t_o_mps2=trim_t_o_mps2,
                   hover_gate_s_tau_radps=hover_gate_s_tau_radps)
        if record and s.has_recorder:
            s.set_aside_record(flight_id)
            c.start_recording(flight_id, alive=s.alive)
        t0 = time.monotonic()
        try:
            events = c.fly(flight_id, start_m, scatter_m, seed, duration_s, linger_s, alive=s.alive,
                           repair_seed=s.repair_seed)
            seq_end = c.diag_seq     # /diagnostics received before the end of the flight was seen
        finally:
            path = c.stop_recording(alive=s.alive) if record and s.has_recorder else ""
        wall = time.monotonic() - t0
        o = summarise_events(flight_id, path, events, wall)
        if s.realtime:
            # the nodes' per-flight statistics, from their /diagnostics after the flight ended (1 Hz)
            try:
                diags = c.diagnostics_after(REALTIME_NODES, seq_end, 5.0, s.alive)
            except FlightGraphError as exc:     # a node silent on /diagnostics: its figures are NaN
                s.log(f"{flight_id}: {exc}; its real-time figures are missing")
                diags = {n: c.diagnostics[n][1] for n in REALTIME_NODES if n in c.diagnostics
                         and c.diagnostics[n][0] > seq_end}
            o = dataclasses.replace(o, loop={"flight_id": flight_id, **realtime_figures(diags)})
            s.flight_loops.append(dict(o.loop))
        return o


class Session:
    def __init__(self, root: Path, out_dir: Path, params: SessionParams,
                 node_overrides: Mapping[str, Mapping[str, object]] | None = None,
                 log=print, flights=None) -> None:
        self.root = Path(root)
        self.out_dir = Path(out_dir)
        self.params = params
        self.log = log
        self.flights = flights or SimulatedFlights()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.client: FlightClient | None = None
        self.repair_seed = 0   # nonzero: every flight asks for the robot repaired with this seed (sec. 5.6)
        self.flight_loops: list[dict] = []   # real time: the loop figures of every flight flown, in order
        self.realtime = False
        if not self.flights.starts_graph:   # live: attach to the graph already running on the domain
            self.graph = None
            self.has_recorder = self.has_ilc = True
            return
        name, specs = load_graph(self.root / params.graph)
        # the wall-clock graph: the simulator integrates on the system clock
        self.realtime = any(s.name == "plant_simulator" and bool(s.set.get("sim.realtime")) for s in specs)
        for s in specs:
            if s.name == "plant_simulator":
                s.params = [params.robot_file if p == "config/robot.yaml" else p for p in s.params]
            elif s.name == "mocap_emulator" and params.robot_file != "config/robot.yaml":
                # a robot preset may also carry its lab's motion-capture truth (config/robots/*.yaml:
                # mocap_emulator.mocap.*), read after config/mocap.yaml so that it overrides it
                s.params = list(s.params) + [params.robot_file]
        overrides = {
            "flight_recorder": {"recorder.root": str(self.out_dir / "flights")},
            "ilc_server": {"server.flights_root": str(self.out_dir / "flights"),
                           "server.state_dir": str(self.out_dir / "ilc_state")},
            "controller": {"node.trim_file": str(self.out_dir / "trim_estimates.yaml")},
        }
        present = {s.name for s in specs}
        overrides = {k: v for k, v in overrides.items() if k in present}
        for node, kv in (node_overrides or {}).items():
            overrides.setdefault(node, {}).update(kv)
        self.graph = Graph(specs, self.root, overrides=overrides, out=open(self.out_dir / "graph.log", "a"),
                           log_dir=self.out_dir / "logs")
        self.has_recorder = "flight_recorder" in present
        self.has_ilc = "ilc_server" in present

    def set_aside_record(self, flight_id: str) -> None:
        """A record of ``flight_id`` left by a run that stopped during that flight (a node died, Ctrl-C;
        ``--resume`` flies it again) is renamed ``<flight>.interrupted[-N]``: kept readable, and the recorder,
        which never overwrites, can open the new one."""
        old = self.out_dir / "flights" / flight_id
        if not old.exists():
            return
        n, aside = 1, old.with_name(old.name + ".interrupted")
        while aside.exists():
            n += 1
            aside = old.with_name(f"{old.name}.interrupted-{n}")
        old.rename(aside)
        self.log(f"  {flight_id}: the record of the interrupted earlier try is kept as {aside.name}")

    def alive(self) -> None:
        if self.graph is None:
            return
        dead = self.graph.dead_required()
        if dead:
            log = self.out_dir / "logs" / (dead[0] + ".log")
            why = _parameter_error(log) if dead[1] == EXIT_PARAMETER_ERROR else ""
            raise GraphError(f"required node '{dead[0]}' exited with code {dead[1]}{why} (see {log})")

    def __enter__(self) -> "Session":
        self.out_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        if self.graph is not None:
            self.graph.start()
        try:
            self.client = FlightClient()
            self.flights.wait_graph(self)
        except BaseException:
            self.close()
            raise
        if self.graph is not None:
            self.log(f"graph up in {time.monotonic() - t0:.1f} s ({len(self.graph.specs)} node processes)")
        else:
            self.log(f"attached to the running graph in {time.monotonic() - t0:.1f} s")
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.graph is not None:
            self.graph.stop()

    # ------------------------------------------------------------------ flights
    def flight(self, flight_id: str, mode: str, *, setpoint, start_m, duration_s: float,
               seed: int, scatter_m: float = 0.0, linger_s: float = 0.3, reference_path: str = "",
               ff_iteration: int = 0, controller_type: str = "", start_delay_s: float = 0.0,
               record: bool = True, trim_tau_o_n_m=(), trim_t_o_mps2=(),
               hover_gate_s_tau_radps: float = 0.0) -> FlightOutcome:
        """One flight; ``trim_tau_o_n_m`` (3 values) sets the controller's torque offset estimates first,
        ``trim_t_o_mps2`` (1 value) its thrust offset estimate; ``hover_gate_s_tau_radps`` (perch, > 0) the hover
        gate's |S_tau_hat| threshold of this flight.
        How it starts and how its outcome is known: ``self.flights`` (simulated or live)."""
        return self.flights.fly(self, flight_id, mode, setpoint=setpoint, start_m=start_m, duration_s=duration_s,
                                seed=seed, scatter_m=scatter_m, linger_s=linger_s, reference_path=reference_path,
                                ff_iteration=ff_iteration, controller_type=controller_type,
                                start_delay_s=start_delay_s, record=record, trim_tau_o_n_m=trim_tau_o_n_m,
                                trim_t_o_mps2=trim_t_o_mps2, hover_gate_s_tau_radps=hover_gate_s_tau_radps)

    def compute_feedforward(self, record_path: str, flown_iteration: int = -1, hover_gate_s_tau_radps: float = 0.0):
        """The ILC server's update from ``record_path``, flown with estimate ``flown_iteration`` (the server
        refuses when it holds another; -1: not stated) and the hover gate ``hover_gate_s_tau_radps`` (0: the
        configured one)."""
        return self.client.compute_feedforward(record_path, alive=self.alive, timeout_s=self.flights.ilc_timeout_s,
                                               flown_iteration=flown_iteration,
                                               hover_gate_s_tau_radps=hover_gate_s_tau_radps)

    def wait_feedforward(self, iteration: int) -> None:
        self.client.wait_feedforward(iteration, alive=self.alive, timeout_s=self.flights.feedforward_timeout_s)

    def held_feedforward(self) -> int:
        """The iteration the ILC server holds (its latched estimate)."""
        return self.client.held_feedforward(alive=self.alive, timeout_s=self.flights.feedforward_timeout_s)


def outcome_from_record(flight_id: str, record_path: str) -> FlightOutcome:
    """What :meth:`SimulatedFlights.fly` learnt of a flight, read back from its record's /bee/flight/event (the
    flight's events, as the client keeps them); the wall time is not in a record (NaN). BagError (a ValueError)
    when the record is unreadable."""
    from rclpy.serialization import deserialize_message
    from bee_msgs.msg import FlightEvent
    from bee_record.bag_read import open_bag
    events = [deserialize_message(m.data, FlightEvent) for m in open_bag(record_path).messages(["/bee/flight/event"])]
    return summarise_events(flight_id, record_path, [e for e in events if e.flight_id in (flight_id, "")], math.nan)


def summarise_events(flight_id: str, record_path: str, events, wall_s: float) -> FlightOutcome:
    by_kind = {}
    for e in events:
        by_kind.setdefault(name_of(e.kind), []).append(e)
    ended = by_kind.get("ended", [None])[-1]
    armed = by_kind.get("armed", [None])[0]
    contact = (by_kind.get("contact") or [None])[0]
    t = lambda e: e.header.stamp.sec + e.header.stamp.nanosec * 1e-9  # noqa: E731
    aborted = by_kind.get("aborted")
    return FlightOutcome(
        flight_id=flight_id, record_path=record_path,
        outcome=ended.reason if ended else "unknown",
        closest_x_m=float(ended.closest_x_m) if ended else math.nan,
        contact_tilt_rad=float(contact.tilt_rad) if contact else math.nan,
        contact_speed_mps=float(contact.normal_speed_mps) if contact else math.nan,
        perch_started="perch_start" in by_kind,
        aborted_reason=aborted[0].reason if aborted else "",
        wall_s=wall_s, sim_s=(t(ended) - t(armed)) if ended and armed else math.nan)


__all__ = ["Session", "SessionParams", "SimulatedFlights", "FlightOutcome", "FlightGraphError", "GraphError",
           "outcome_from_record"]
