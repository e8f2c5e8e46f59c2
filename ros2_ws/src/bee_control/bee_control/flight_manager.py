"""Flight mode logic as a core the controller node steps every 100 us.

Modes: ``idle`` (zero command), ``hover`` (setpoint), ``trajectory`` (a reference from its
start), ``perch`` (hover at the setpoint until the hover gate of sections 4.4/5.6 holds,
then fly the sampled perching reference from t0' of eq. 63 with the ILC feedforward),
``open_loop`` (sec. 5.2 open-loop trimming: constant thrust and the torque that cancels the current
offset estimate tau_o_hat, no feedback, for ``open_loop_duration_s``; then idle) and
``abort`` (zero thrust and torque, latched until ``idle``).

Abort reasons: mocap stale beyond ``abort_stale_s``, estimate invalid, non-finite
estimate, tilt beyond the limit (a larger limit while perching: the perch ends near
90 deg), the controller's own abort (non-finite numbers), or an operator request.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Sequence

from bee_control.adaptive_tracking import AdaptiveEstimates, ControlOutput, zero_output
from bee_control.estimator import Estimate, StateEstimator
from bee_control.reference import (Feedforward2D, FeedforwardTable, Reference, ReferenceSample,
                                   SampledTrajectory, Setpoint, perch_start_time)
from bee_common.schema import param

MODES = ("idle", "hover", "trajectory", "perch", "open_loop", "abort")


@dataclasses.dataclass(frozen=True)
class FlightManagerParams:
    """Parameters of :class:`FlightManager` (YAML group ``modes``)."""
    hover_gate_x_m: float = param(0.01, 0.0, 1.0, "m",
                                  "perch may start when |X - X_sp| <= this (sec. 5.6: 1 cm)")
    hover_gate_radius_m: float = param(0.03, 0.0, 10.0, "m",
                                       "... and the 3-D distance to the setpoint <= this")
    s_tau_gate_radps: float = param(2.5, 0.0, 100.0, "rad/s",
                                    "... and the weighted norm of S_tau_hat <= this (sec. 4.4)")
    s_tau_weights: tuple = param((1.0, 1.0, 0.2), 0.0, 100.0, "",
                                 "weights of sqrt(sum w_i S_i^2); yaw (S_3 = w_k) weighs less "
                                 "because yaw is only damped")
    hover_dwell_s: float = param(0.3, 0.0, 60.0, "s", "the gate must hold this long")
    abort_stale_s: float = param(0.1, 0.0, 10.0, "s", "abort when mocap is older than this")
    tilt_limit_rad: float = param(1.0, 0.05, math.pi, "rad",
                                  "abort beyond this tilt (angle of k from K) in hover/trajectory")
    perch_tilt_limit_rad: float = param(2.0, 0.05, math.pi, "rad",
                                        "tilt limit while flying the perching reference")
    perch_xi_per_s: float = param(0.0, 0.0, 100.0, "1/s",
                                  "lateral damping in the eq. 63 shift (0 = the paper's form)")
    perch_end_mode: str = param("idle", doc="mode after the perching reference ends: "
                                "'idle' (stop flapping: on the wall or failed) or 'hover'")
    open_loop_duration_s: float = param(0.15, 0.01, 0.4, "s",
                                        "open-loop trimming flight: this long, then idle (sec. 5.2: < 0.4 s)")
    open_loop_thrust_factor: float = param(1.05, 0.0, 2.0, "", "open-loop thrust as a multiple of m g")
    keep_estimates_after_abort: bool = param(
        True, doc="carry the estimates of an aborted flight into the next (sec. 5.6: "
        "estimates kept across attempts)")

    def __post_init__(self) -> None:
        if self.perch_end_mode not in ("idle", "hover"):
            raise ValueError("parameter 'perch_end_mode' must be 'idle' or 'hover', "
                             f"got {self.perch_end_mode!r}")


@dataclasses.dataclass(frozen=True)
class Step:
    """Result of one :meth:`FlightManager.step`. ``reference`` is None when not flying;
    ``traj_time_s`` is the trajectory time (0 outside trajectory/perch flight);
    ``events`` holds (kind, reason) pairs raised during this step; ``perch_running``: in perch mode,
    the perching trajectory is being flown (False while hovering for the gate); ``feedforward``: the
    ILC correction applied at this step (None without one)."""
    output: ControlOutput
    mode: str
    mode_reason: str
    estimate: Estimate
    reference: ReferenceSample | None
    traj_time_s: float
    events: tuple[tuple[str, str], ...] = ()
    perch_running: bool = False
    feedforward: Feedforward2D | None = None


class FlightManager:
    """Mode logic around a controller and a state estimator.

    ``controller``: an object with ``update(t_s, est, ref, ff) -> ControlOutput``,
    ``reset(initial)`` and ``estimates``, or a factory ``f(AdaptiveEstimates) -> controller``
    (called at every arming). ``initial_estimates``: the trim of the first flight.
    """

    def __init__(self, params: FlightManagerParams | None, controller: Any,
                 estimator: StateEstimator,
                 initial_estimates: AdaptiveEstimates | None = None) -> None:
        self.params = params or FlightManagerParams()
        if hasattr(controller, "update"):
            self._factory: Callable | None = None
            self._controller = controller
        elif callable(controller):
            self._factory = controller
            self._controller = None
        else:
            raise ValueError("controller must have update() or be a factory callable")
        self.estimator = estimator
        self._trim = initial_estimates or AdaptiveEstimates()
        self._mode = "idle"
        self._reason = "idle"
        self._pending: list[tuple[str, str]] = []
        self._setpoint: Setpoint | None = None
        self._reference: Reference | None = None
        self._feedforward: FeedforwardTable | None = None
        self._t_traj0 = 0.0      # wall time at which trajectory time t0' was flown
        self._t0_prime = 0.0
        self._perch_running = False
        self._gate_since: float | None = None
        self._cos_tilt = math.cos(self.params.tilt_limit_rad)
        self._cos_perch_tilt = math.cos(self.params.perch_tilt_limit_rad)
        self._hover_ref: ReferenceSample | None = None
        self._open_loop_out: ControlOutput | None = None   # constant for an open-loop flight

    # ------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    @property
    def trim_estimates(self) -> AdaptiveEstimates:
        """Estimates to start the next flight with (save them with trim_store)."""
        if self._mode in ("hover", "trajectory", "perch") and self._controller is not None:
            return self._controller.estimates
        return self._trim

    @property
    def controller(self) -> Any:
        return self._controller

    def on_mocap(self, capture_time_s: float, position_m: Sequence[float],
                 quat_xyzw: Sequence[float]) -> bool:
        """Feed a motion-capture pose to the estimator; True when accepted."""
        return self.estimator.update_mocap(capture_time_s, position_m, quat_xyzw)

    def set_mode(self, mode: str, t_s: float, setpoint_m: Sequence[float] | None = None,
                 reference: Reference | None = None,
                 feedforward: FeedforwardTable | None = None) -> None:
        """Request a mode at ``t_s``. Raises ValueError for an unknown mode, a missing
        argument, arming without a valid estimate, or leaving ``abort`` other than to idle."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if self._mode == "abort" and mode not in ("idle", "abort"):
            raise ValueError("mode: in abort; set 'idle' first")
        if mode == "idle":
            if self._mode in ("hover", "trajectory", "perch"):
                self._trim = self._controller.estimates
            self._enter("idle", "idle")
            return
        if mode == "abort":
            self._abort("operator request")
            return
        if mode in ("hover", "perch") and setpoint_m is None:
            raise ValueError(f"setpoint_m is required for mode '{mode}'")
        if mode in ("trajectory", "perch") and reference is None:
            raise ValueError(f"reference is required for mode '{mode}'")
        if mode == "open_loop" and self._mode not in ("idle", "open_loop"):
            raise ValueError("mode: 'open_loop' only from idle (it is a flight of its own)")
        if mode == "perch" and not isinstance(reference, SampledTrajectory):
            raise ValueError("reference for 'perch' must be a SampledTrajectory (eq. 63)")
        if reference is not None and not hasattr(reference, "sample"):
            raise ValueError("reference must have sample(t_traj_s)")
        sp = Setpoint(setpoint_m) if setpoint_m is not None else None
        if self._mode == "idle":
            est = self.estimator.estimate(t_s)
            if not est.valid:
                raise ValueError("mode: cannot arm without a valid state estimate")
            if self._factory is not None:
                self._controller = self._factory(self._trim)
            else:
                self._controller.reset(self._trim)
            self._pending.append(("armed", mode))
        self._setpoint, self._reference, self._feedforward = sp, reference, feedforward
        self._t_traj0, self._t0_prime = t_s, 0.0
        self._perch_running = False
        self._gate_since = None
        if mode == "open_loop":
            cp = self._controller.params
            t_c = self.params.open_loop_thrust_factor * cp.gravity_mps2
            self._open_loop_out = ControlOutput(cp.mass_kg * t_c, tuple(self._trim.tau_o_nm), t_c, 0.0,
                                                (0.0, 0.0, 0.0), 0.0, self._trim)
        self._enter(mode, {"hover": "holding setpoint", "trajectory": "following trajectory",
                           "perch": "waiting for hover gate", "open_loop": "open-loop trimming"}[mode])

    # ------------------------------------------------------------------------------------
    def step(self, t_s: float) -> Step:
        """One control step at ``t_s`` [s]."""
        est = self.estimator.estimate(t_s)
        events = self._pending
        self._pending = []
        if self._mode in ("idle", "abort"):
            out = zero_output(self._trim, self._reason if self._mode == "abort" else "")
            return Step(out, self._mode, self._reason, est, None, 0.0, tuple(events))
        reason = self._safety(est)
        if reason:
            return self._abort_step(reason, est, events)
        if self._mode == "open_loop":
            return self._open_loop_step(t_s, est, events)
        ref, ff, traj_t = self._reference_now(t_s, events)
        if ref is None:  # the mode changed inside (trajectory end, eq. 63 failure)
            if self._mode == "abort":
                return self._abort_step(self._reason, est, events)
            if self._mode == "idle":
                out = zero_output(self._trim, "")
                return Step(out, "idle", self._reason, est, None, 0.0, tuple(events))
            ref, ff, traj_t = self._reference_now(t_s, events)
        out = self._controller.update(t_s, est, ref, ff)
        if out.abort_reason:
            return self._abort_step(f"controller: {out.abort_reason}", est, events)
        if self._mode == "perch" and not self._perch_running:
            self._check_gate(t_s, est, out, events)
            if self._mode == "abort":
                return Step(zero_output(self._trim, self._reason), "abort", self._reason, est,
                            None, 0.0, tuple(events))
        return Step(out, self._mode, self._reason, est, ref, traj_t, tuple(events),
                    perch_running=self._mode == "perch" and self._perch_running, feedforward=ff)

    # ------------------------------------------------------------------------------------
    def _safety(self, est: Estimate) -> str:
        p = self.params
        if est.stale_s > p.abort_stale_s:
            return f"mocap stale ({est.stale_s * 1e3:.1f} ms > {p.abort_stale_s * 1e3:.1f} ms)"
        if not est.valid:
            return "estimate invalid"
        if not math.isfinite(sum(est.position_m) + sum(est.velocity_mps) + sum(est.accel_mps2)
                             + sum(est.rotation) + sum(est.omega_body_radps)):
            return "non-finite estimate"
        perching = self._mode == "perch" and self._perch_running
        if est.rotation[8] < (self._cos_perch_tilt if perching else self._cos_tilt):
            limit = p.perch_tilt_limit_rad if perching else p.tilt_limit_rad
            tilt = math.acos(max(-1.0, min(1.0, est.rotation[8])))
            return f"tilt {math.degrees(tilt):.0f} deg beyond {math.degrees(limit):.0f} deg"
        return ""

    def _reference_now(self, t_s: float, events: list):
        """(reference sample, feedforward, trajectory time) for the current mode."""
        mode = self._mode
        if mode == "hover" or (mode == "perch" and not self._perch_running):
            if self._hover_ref is None or self._hover_ref.position_m != self._setpoint.position_m:
                self._hover_ref = self._setpoint.sample(0.0)
            return self._hover_ref, None, 0.0
        tau = self._t0_prime + (t_s - self._t_traj0)
        if tau >= self._reference.duration_s:
            events.append(("trajectory_done", mode))
            final = self._reference.sample(self._reference.duration_s).position_m
            if mode == "perch" and self.params.perch_end_mode == "idle":
                self._trim = self._controller.estimates
                self._enter("idle", "perch complete")
                return None, None, 0.0
            target = self._setpoint if mode == "perch" else Setpoint(final)
            self._setpoint, self._reference, self._feedforward = target, None, None
            self._enter("hover", "holding setpoint")
            return None, None, 0.0
        ff = self._feedforward.sample(tau) if self._feedforward is not None else None
        return self._reference.sample(tau), ff, tau

    def _open_loop_step(self, t_s: float, est: Estimate, events: list) -> Step:
        """Sec. 5.2: thrust factor * m g along body k and tau_c = tau_o_hat (eq. 30 with no feedback:
        the torque that cancels the estimated offset), so that the robot's rotation measures the
        residual offset tau_o - tau_o_hat (eq. 2: J w_dot = tau_c - tau_o - w x J w)."""
        if t_s - self._t_traj0 >= self.params.open_loop_duration_s:
            events.append(("open_loop_done", f"{self.params.open_loop_duration_s:.3f} s"))
            self._enter("idle", "open-loop flight done")
            return Step(zero_output(self._trim, ""), "idle", self._reason, est, None, 0.0, tuple(events))
        return Step(self._open_loop_out, "open_loop", self._reason, est, None, t_s - self._t_traj0,
                    tuple(events))

    def _check_gate(self, t_s: float, est: Estimate, out: ControlOutput, events: list) -> None:
        """Sections 4.4/5.6: start perching when near the setpoint with a small S_tau_hat."""
        p = self.params
        sp = self._setpoint.position_m
        d = [a - b for a, b in zip(est.position_m, sp)]
        s = out.s_tau
        s_norm = math.sqrt(sum(w * x * x for w, x in zip(p.s_tau_weights, s)))
        ok = (abs(d[0]) <= p.hover_gate_x_m and math.sqrt(sum(x * x for x in d))
              <= p.hover_gate_radius_m and s_norm <= p.s_tau_gate_radps)
        if not ok:
            self._gate_since = None
            return
        if self._gate_since is None:
            self._gate_since = t_s
        if t_s - self._gate_since < p.hover_dwell_s:
            return
        x0 = est.position_m[0]
        events.append(("hover_ready", f"|X - X_sp| = {abs(d[0]) * 1e3:.1f} mm, "
                                      f"|S_tau| = {s_norm:.2f} rad/s"))
        try:
            t0p = perch_start_time(self._reference, x0, p.perch_xi_per_s)
        except ValueError as exc:
            self._abort(f"eq. 63 start time: {exc}")
            events.append(("aborted", self._reason))
            return
        self._t0_prime, self._t_traj0 = t0p, t_s
        self._perch_running = True
        self._reason = "perching"
        events.append(("perch_start", f"t0' = {t0p:.4f} s from X0 = {x0 * 1e3:.1f} mm"))

    def _enter(self, mode: str, reason: str) -> None:
        self._mode, self._reason = mode, reason

    def _abort(self, reason: str) -> None:
        if self._mode in ("hover", "trajectory", "perch") and \
                self.params.keep_estimates_after_abort:
            self._trim = self._controller.estimates
        self._enter("abort", reason)

    def _abort_step(self, reason: str, est: Estimate, events: list) -> Step:
        if self._mode != "abort":
            self._abort(reason)
            events.append(("aborted", reason))
        out = zero_output(self._trim, self._reason)
        return Step(out, "abort", self._reason, est, None, 0.0, tuple(events))
