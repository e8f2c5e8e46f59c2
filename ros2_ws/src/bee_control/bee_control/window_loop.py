"""The controller's 10 kHz loop over one block of samples (plain Python, no rclpy).

Used by the controller node (one lockstep window per MocapSync) and by the in-process closed
loop (``bee_sim.closed_loop``), so both run exactly the same sequence per 100 us step:

1. deliver the mocap poses due at this step to the estimator;
2. arm a pending mode request as soon as the estimate is valid (an ``idle`` request at once: it
   needs no estimate);
3. ``FlightManager.step`` -> one thrust/torque sample.

While a flying request waits for a valid estimate (the first ~50 ms of a flight) the output is the
open-loop trim command: thrust m (g + T_o_hat) and torque tau_o_hat, the command whose net effect
on the controller's model is zero (tau = tau_c - tau_o, Gamma = T_c - T_o). A pending ``idle``
never drives: a live campaign's 'idle' that its flight ended before could take otherwise spun the
next flight's robot off its stand (sim_rehearsal: drive on at 0 s, 124 V, robot on the floor).

While the manager is on its compiled path with nothing pending, the samples up to the next pose
delivery (or deferred request) run as one block (``FlightManager.run_block``); a sample at which
the block stops is resolved by the manager exactly as ``step`` would, so the numbers are those of
the per-sample path.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Container, Sequence

import numpy as np

from bee_control.adaptive_tracking import O_THRUST_N, O_TORQUE, R_N
from bee_control.flight_manager import FM_OK, FlightManager, Step
from bee_common.timegrid import block_grid, sample_time


@dataclasses.dataclass(frozen=True)
class ModeRequest:
    mode: str
    setpoint_m: tuple | None = None
    reference: Any = None
    feedforward: Any = None
    ff_iteration: int = 0
    start_delay_s: float = 0.0   # trajectory: hover at its first point this long, then fly it
    s_tau_gate_radps: float | None = None   # perch: the hover gate's |S_tau_hat| threshold (None: configured)


@dataclasses.dataclass(frozen=True)
class WindowResult:
    thrust_n: list
    torque_x_n_m: list
    torque_y_n_m: list
    torque_z_n_m: list
    armed: bool
    last: Step | None
    events: tuple          # (kind, reason, t_s)
    kept: tuple = ()       # (step index, Step) at the indices asked for with ``keep``


class WindowLoop:
    """Owns the FlightManager of the current flight and the pending mode request."""

    def __init__(self, manager_factory: Callable[[], FlightManager], mass_kg: float,
                 gravity_mps2: float) -> None:
        self._factory = manager_factory
        self.mass_kg = mass_kg
        self.gravity_mps2 = gravity_mps2
        self.manager: FlightManager | None = None
        self.pending: ModeRequest | None = None
        self.deferred: tuple[float, ModeRequest] | None = None
        self.ff_iteration = 0

    def new_flight(self) -> None:
        """A new flight: fresh estimator and controller (estimates from the manager factory)."""
        self.manager = self._factory()
        self.deferred = None
        self.ff_iteration = 0

    def request(self, req: ModeRequest) -> None:
        self.pending = req

    def run(self, t0_s: float, n: int, dt_s: float,
            deliveries: Sequence[tuple[int, float, tuple, tuple]], keep: Container[int] = ()) -> WindowResult:
        """``deliveries``: (step index, capture time [s], position, quat xyzw), sorted by step;
        ``keep``: step indices whose ``Step`` is returned in ``kept`` (e.g. for ControllerState)."""
        if self.manager is None:
            self.new_flight()
        m = self.manager
        thrust, tx, ty, tz = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
        events = []
        di, nd = 0, len(deliveries)
        step = None
        armed = False
        kept = []
        k0, r0 = block_grid(t0_s, dt_s)
        rows = None
        j = 0
        while j < n:
            t = sample_time(k0, r0, j, dt_s)
            while di < nd and deliveries[di][0] <= j:
                _, cap, pos, quat = deliveries[di]
                m.on_mocap(cap, pos, quat)
                di += 1
            if self.pending is not None and (self.pending.mode == "idle" or m.estimator.estimate(t).valid):
                pm, self.pending = self.pending, None
                if pm.mode == "trajectory" and pm.start_delay_s > 0.0:
                    # hover at the trajectory's first point first (sec. 5.3: "initially set to hover
                    # at the starting position")
                    self.deferred = (t + pm.start_delay_s, pm)
                    pm = ModeRequest("hover", pm.reference.sample(0.0).position_m)
                self._arm(pm, t, events)
            elif self.deferred is not None and t >= self.deferred[0]:
                pm, self.deferred = self.deferred[1], None
                self._arm(pm, t, events)
            if self.pending is None and self.deferred is None and m.block_ready and m.mode in ("idle", "abort"):
                # disarmed (between flights, after an abort): every sample's output is the same until a
                # pose or a request arrives, so one Step gives the samples up to the next delivery; the
                # ones asked for with ``keep`` still get their own Step (their estimate at their time)
                end = deliveries[di][0] if di < nd and deliveries[di][0] < n else n
                end = max(end, j + 1)
                step = m.step(t)
                o = step.output
                thrust[j:end] = [o.thrust_n] * (end - j)
                tx[j:end] = [o.torque_n_m[0]] * (end - j)
                ty[j:end] = [o.torque_n_m[1]] * (end - j)
                tz[j:end] = [o.torque_n_m[2]] * (end - j)
                for kind, reason in step.events:
                    events.append((kind, reason, t))
                for jj in range(j, end):
                    if jj in keep:
                        kept.append((jj, step if jj == j else m.step(sample_time(k0, r0, jj, dt_s))))
                j = end
                continue
            if self.pending is None and m.block_ready:
                # a block up to the next delivery / deferred request (none of them inside it)
                end = deliveries[di][0] if di < nd and deliveries[di][0] < n else n
                if self.deferred is not None:
                    due, e = self.deferred[0], j + 1
                    while e < end and sample_time(k0, r0, e, dt_s) < due:
                        e += 1
                    end = e
                if rows is None:
                    rows = np.empty((n, R_N))
                code, js = m.run_block(k0, r0, dt_s, j, end, rows)
                if js > j:
                    thrust[j:js] = rows[j:js, O_THRUST_N].tolist()
                    tx[j:js] = rows[j:js, O_TORQUE].tolist()
                    ty[j:js] = rows[j:js, O_TORQUE + 1].tolist()
                    tz[j:js] = rows[j:js, O_TORQUE + 2].tolist()
                    armed = True
                    mode, reason, pr, hf = m.mode, m.mode_reason, m.perch_running, m.feedforward_on
                    for jj in range(j, js):
                        if jj in keep:
                            kept.append((jj, Step.from_row(rows[jj], mode, reason, (), pr, hf)))
                    step = Step.from_row(rows[js - 1], mode, reason, (), pr, hf)
                if code == FM_OK:
                    j = js
                    continue
                j = js      # the sample the block stopped at: the manager decides
                t = sample_time(k0, r0, j, dt_s)
                step = m.resolve(code, t, rows[j].copy(), [])
            else:
                step = m.step(t)
            if self.pending is not None and step.mode == "idle":
                e = m.trim_estimates
                thrust[j] = self.mass_kg * (self.gravity_mps2 + e.t_o_mps2)
                tx[j], ty[j], tz[j] = e.tau_o_n_m
                armed = True
            else:
                o = step.output
                thrust[j] = o.thrust_n
                tx[j], ty[j], tz[j] = o.torque_n_m
                armed = armed or step.mode not in ("idle", "abort")
            for kind, reason in step.events:
                events.append((kind, reason, t))
            if j in keep:
                kept.append((j, step))
            j += 1
        return WindowResult(thrust, tx, ty, tz, armed, step, tuple(events), tuple(kept))

    def _arm(self, pm: ModeRequest, t: float, events: list) -> None:
        try:
            self.manager.set_mode(pm.mode, t, pm.setpoint_m, pm.reference, pm.feedforward, pm.s_tau_gate_radps)
            self.ff_iteration = pm.ff_iteration
        except ValueError as exc:
            events.append(("aborted", f"mode '{pm.mode}' refused: {exc}", t))
