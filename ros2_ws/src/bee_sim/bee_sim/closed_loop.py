"""The whole flight loop in one process, window by window, exactly as the lockstep graph runs it.

plant (true dynamics) -> mocap emulator (capture at window starts, delivery step) ->
``bee_control.window_loop.WindowLoop`` (estimator, modes, control law) -> ``DriveMapper`` -> plant.

Used by tests, tuning and benchmarks (no DDS); the nodes call the same functions, so a flight here
and a flight through the graph see the same numbers.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from bee_sim.actuation import drive_for_wrench, drive_voltages
from bee_sim.mocap_emulator import MocapEmulator
from bee_sim.plant import Plant


def spin_up_hover(plant: Plant, t_s: float, dt_s: float) -> None:
    """Start an in-air flight already flapping: the robot leaves an ideal stand on its wingbeat
    orbit, driven with the nominal hover drive (what the mapper gives for m g with the nominal
    calibration), its carrier phase continuing into the flight (phase = 2 pi f t)."""
    robot = plant.robot
    cal = robot.nominal_calibration()
    drive = drive_for_wrench(cal, robot.mass_kg * robot.gravity_mps2, 0.0, 0.0, 0.0)
    n = 4 * plant.period_samples()
    t = t_s - dt_s * np.arange(n, 0, -1)
    v_l, v_r = drive_voltages(cal, 2.0 * np.pi * cal.carrier_hz * t, *drive)
    plant.spin_up(v_l.tolist(), v_r.tolist(), plant.period_samples())


def delivery_step(delivery_time_s: float, window_start_s: float, dt_s: float, steps: int) -> int:
    """Index of the step of a window at which a pose delivered at ``delivery_time_s`` is applied."""
    k = math.ceil((delivery_time_s - window_start_s) / dt_s - 1e-6)
    return min(max(0, k), steps - 1)


@dataclasses.dataclass
class Trace:
    """Per-window samples of a closed-loop run (window start times)."""
    t_s: list = dataclasses.field(default_factory=list)
    position_m: list = dataclasses.field(default_factory=list)
    quat_xyzw: list = dataclasses.field(default_factory=list)
    ref_m: list = dataclasses.field(default_factory=list)
    mode: list = dataclasses.field(default_factory=list)
    tau_o_n_m: list = dataclasses.field(default_factory=list)
    # controller state at the last step of each window (what the node publishes per window)
    mode_reason: list = dataclasses.field(default_factory=list)
    traj_time_s: list = dataclasses.field(default_factory=list)
    s_tau: list = dataclasses.field(default_factory=list)
    # the mapper's DriveBlock per window: samples limited and the OR of its LIMIT_* bits
    limit_hits: list = dataclasses.field(default_factory=list)
    limit_flags: list = dataclasses.field(default_factory=list)
    events: list = dataclasses.field(default_factory=list)
    status: str = ""
    # delivered motion-capture samples (bee_sim.mocap_emulator.MocapSample) and the plant's
    # bee_sim.contact.ContactEvent objects, in order
    mocap: list = dataclasses.field(default_factory=list)
    contacts: list = dataclasses.field(default_factory=list)

    def arrays(self) -> dict:
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), list) and f.name not in ("events", "mocap", "contacts")}


def run_flight(plant: Plant, emulator: MocapEmulator, loop, mapper, *, duration_s: float,
               window_steps: int = 20, t0_s: float = 0.0, wall_x_m: float = 0.104,
               near_wall_m: float | None = None, stop: Callable[[str], bool] | None = None,
               lead_s: float | None = None) -> Trace:
    """Fly ``duration_s`` (or until ``stop(plant_status)``); the plant must already be reset.

    ``lead_s`` None: lockstep (each pose applied at its delivery step within the window). A number:
    the real-time block protocol with ideal transport (docs/interfaces.md) - a window is a block
    computed ``lead_s`` before its first sample is due, from the poses delivered by then, all applied
    before its first sample (the estimator predicts to each sample's time)."""
    dt = plant.dt_s
    period_steps = int(round(emulator.params.period_s / dt))
    if period_steps % window_steps:
        raise ValueError("mocap period must be a multiple of the window")
    near = emulator.params.near_wall_distance_m if near_wall_m is None else near_wall_m
    queue = []
    trace = Trace()
    n_windows = int(round(duration_s / (dt * window_steps)))
    for k in range(n_windows):
        t = t0_s + k * window_steps * dt
        st = plant.state
        if (k * window_steps) % period_steps == 0:
            s = emulator.capture(t, st.position_m, st.quat_xyzw, (wall_x_m - st.position_m[0]) < near)
            if s is not None:
                queue.append(s)
        end = t + window_steps * dt - 1e-12 if lead_s is None else t - lead_s + 1e-12
        due = [s for s in queue if s.delivery_time_s < end]
        queue = [s for s in queue if s.delivery_time_s >= end]
        deliveries = [(delivery_step(s.delivery_time_s, t, dt, window_steps) if lead_s is None else 0,
                       s.capture_time_s, s.position_m, s.quat_xyzw) for s in due]
        r = loop.run(t, window_steps, dt, deliveries)
        if r.armed:
            block = mapper.map_block(t, dt, r.thrust_n, r.torque_x_n_m, r.torque_y_n_m, r.torque_z_n_m)
        else:
            block = mapper.ramp_down_block(t, dt, window_steps)
        events = plant.step_block(block.v_left_v, block.v_right_v)
        trace.t_s.append(t)
        trace.position_m.append(st.position_m)
        trace.quat_xyzw.append(st.quat_xyzw)
        last = r.last
        trace.ref_m.append(last.reference.position_m if last is not None and last.reference is not None
                           else (math.nan,) * 3)
        trace.mode.append(last.mode if last is not None else "")
        trace.tau_o_n_m.append(last.output.estimates.tau_o_n_m if last is not None else (0.0,) * 3)
        trace.mode_reason.append(last.mode_reason if last is not None else "")
        trace.traj_time_s.append(last.traj_time_s if last is not None else 0.0)
        trace.s_tau.append(tuple(last.output.s_tau) if last is not None else (0.0,) * 3)
        trace.limit_hits.append(int(block.limit_hits))
        trace.limit_flags.append(int(block.limit_flags))
        trace.mocap.extend(due)
        trace.contacts.extend(events)
        trace.events.extend([(kind, reason, tt) for kind, reason, tt in r.events])
        trace.events.extend([(e.kind, e.detail, e.t_s) for e in events])
        if stop is not None and stop(plant.state.status):
            break
    trace.status = plant.state.status
    return trace
