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

Compiled path: with a :class:`StateEstimator`, an :class:`AdaptiveTrackingController` and a
reference/feedforward of this package, a flying sample (estimate -> safety -> reference ->
feedforward -> control law -> saturation -> hover gate) is one kernel call on the objects' own
state arrays (:func:`fm_block`, bee_common.jit); :meth:`FlightManager.run_block` runs a block of
samples in one call and stops at the first sample where Python must decide (safety abort,
trajectory end, controller abort, hover gate reached), which :meth:`FlightManager.resolve` then
handles exactly as :meth:`FlightManager.step` would. ``step`` itself is that kernel for one sample;
other estimators/controllers run the same safety and gate kernels through the Python path.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Sequence

import numpy as np

from bee_control.adaptive_tracking import (K_N, O_S_TAU, R_EST, R_FF, R_N, R_REF, TRACK_OK,
                                           AdaptiveEstimates, AdaptiveTrackingController,
                                           ControlOutput, output_from_row, track_kernel,
                                           zero_output)
from bee_control.cascaded import Q_N, CascadedController, cascaded_kernel
from bee_control.estimator import (P_N, Estimate, StateEstimator, estimate_from_row,
                                   estimate_kernel, estimate_to_row)
from bee_control.reference import (REF_CONST, REF_OTHER, RS_T, Feedforward2D, FeedforwardTable,
                                   Reference, ReferenceSample, SampledTrajectory, Setpoint,
                                   feedforward_kernel, perch_start_time, reference_from_row,
                                   reference_kernel)
from bee_common import jit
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


def _from_row(slot: str) -> property:
    """A :class:`Step` attribute read from ``slot``, built first from the compiled path's row if still held."""
    def get(self):
        if self._row is not None:
            self._build()
        return getattr(self, slot)
    return property(get)


class Step:
    """Result of one :meth:`FlightManager.step`. ``reference`` is None when not flying;
    ``traj_time_s`` is the trajectory time (0 outside trajectory/perch flight);
    ``events`` holds (kind, reason) pairs raised during this step; ``perch_running``: in perch mode,
    the perching trajectory is being flown (False while hovering for the gate); ``feedforward``: the
    ILC correction applied at this step (None without one).

    A step of the compiled path holds its sample row and builds ``output``, ``estimate``,
    ``reference`` and ``feedforward`` on first access (most steps are never looked at).
    Treat it as read-only."""
    __slots__ = ("mode", "mode_reason", "events", "perch_running", "_output", "_estimate",
                 "_reference", "_traj_time_s", "_feedforward", "_row", "_has_ff")

    def __init__(self, output: ControlOutput, mode: str, mode_reason: str, estimate: Estimate,
                 reference: ReferenceSample | None, traj_time_s: float,
                 events: tuple[tuple[str, str], ...] = (), perch_running: bool = False,
                 feedforward: Feedforward2D | None = None) -> None:
        self._output, self.mode, self.mode_reason, self._estimate = output, mode, mode_reason, estimate
        self._reference, self._traj_time_s, self.events = reference, traj_time_s, events
        self.perch_running, self._feedforward, self._row = perch_running, feedforward, None

    @classmethod
    def from_row(cls, row: np.ndarray, mode: str, mode_reason: str, events: tuple,
                 perch_running: bool, has_ff: bool) -> "Step":
        """A flying step of the compiled path from its sample row (kept, not copied)."""
        st = cls.__new__(cls)
        st.mode, st.mode_reason, st.events, st.perch_running = mode, mode_reason, events, perch_running
        st._row, st._has_ff = row, has_ff
        return st

    def _build(self) -> None:
        v = self._row.tolist()
        self._row = None
        self._output = output_from_row(v)
        self._estimate = estimate_from_row(v, R_EST)
        self._reference = reference_from_row(v, R_REF)
        self._traj_time_s = v[R_REF + RS_T]
        self._feedforward = Feedforward2D(v[R_FF + 1], v[R_FF + 2]) if self._has_ff else None

    # built from the compiled path's row on first access (a step nobody looks at costs no objects)
    output: ControlOutput = _from_row("_output")
    estimate: Estimate = _from_row("_estimate")
    reference: ReferenceSample | None = _from_row("_reference")
    traj_time_s: float = _from_row("_traj_time_s")
    feedforward: Feedforward2D | None = _from_row("_feedforward")

    def __repr__(self) -> str:
        return (f"Step(mode={self.mode!r}, mode_reason={self.mode_reason!r}, output={self.output!r}, "
                f"events={self.events!r})")


# ---- the flight manager's work array (float64): mode, timing, tables' scalars, parameters
F_MODE = 0           # FM_* below
F_T_TRAJ0 = 1
F_T0P = 2
F_GATE_SINCE = 3     # nan: gate not holding
F_REF_KIND = 4
F_REF_DUR = 5
F_REF_DT = 6
F_FF_ON = 7
F_FF_T0 = 8
F_FF_DT = 9
F_SP = 10            # setpoint (3)
F_ABORT_STALE = 13
F_COS_TILT = 14
F_COS_PERCH = 15
F_GATE_X = 16
F_GATE_R = 17
F_GATE_S = 18
F_GATE_W = 19        # 3 weights
F_DWELL = 22
F_GATE_D0 = 23       # last gate check: |X - X_sp| and the weighted |S_tau| (for the event text)
F_GATE_SN = 24
F_K0 = 25            # block grid: sample j at (k0 + j) dt + r0
F_R0 = 26
F_DT = 27
F_CTRL = 28          # 0: AdaptiveTrackingController, 1: CascadedController
F_EP = 29            # estimator parameters (P_N)
F_CP = F_EP + P_N    # controller parameters (K_N or Q_N)
F_N = F_CP + max(K_N, Q_N)
FM_HOVER, FM_TRAJECTORY, FM_PERCH_WAIT, FM_PERCH_RUN = 1.0, 2.0, 3.0, 4.0
# ---- codes of fm_sample / fm_block (controller codes: FM_CONTROLLER + TRACK_* code)
FM_OK = 0
FM_SAFETY = 1        # a safety check failed (nothing advanced)
FM_TRAJ_END = 2      # the trajectory time reached its end (nothing advanced)
FM_GATE = 3          # hover gate held for the dwell (the sample's control step is done)
FM_CONTROLLER = 10
# ---- codes of safety_kernel
SAFE_OK, SAFE_STALE, SAFE_INVALID, SAFE_NONFINITE, SAFE_TILT = 0, 1, 2, 3, 4


@jit.kernel
def safety_kernel(row, o, stale_limit_s, cos_tilt_limit):
    """Checks of an estimate row at ``o``: SAFE_* code."""
    if row[o + 28] > stale_limit_s:        # E_STALE
        return SAFE_STALE
    if row[o + 29] == 0.0:                 # E_VALID
        return SAFE_INVALID
    total = 0.0
    for i in range(18):                    # position .. rotation
        total += row[o + i]
    for i in range(3):
        total += row[o + 22 + i]           # body rates
    if not math.isfinite(total):
        return SAFE_NONFINITE
    if row[o + 17] < cos_tilt_limit:       # R33
        return SAFE_TILT
    return SAFE_OK


@jit.kernel
def gate_kernel(w, row, t_s):
    """Sections 4.4/5.6 hover gate on the estimate and S_tau_hat of ``row``: near the setpoint with
    a small weighted S_tau_hat for the dwell time. Updates w[F_GATE_SINCE]; True when it fired."""
    d0 = row[R_EST] - w[F_SP]
    d1 = row[R_EST + 1] - w[F_SP + 1]
    d2 = row[R_EST + 2] - w[F_SP + 2]
    s0, s1, s2 = row[O_S_TAU], row[O_S_TAU + 1], row[O_S_TAU + 2]
    s_norm = math.sqrt(w[F_GATE_W] * s0 * s0 + w[F_GATE_W + 1] * s1 * s1 + w[F_GATE_W + 2] * s2 * s2)
    w[F_GATE_D0] = abs(d0)
    w[F_GATE_SN] = s_norm
    ok = (abs(d0) <= w[F_GATE_X] and math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) <= w[F_GATE_R]
          and s_norm <= w[F_GATE_S])
    if not ok:
        w[F_GATE_SINCE] = math.nan
        return False
    if math.isnan(w[F_GATE_SINCE]):
        w[F_GATE_SINCE] = t_s
    return not t_s - w[F_GATE_SINCE] < w[F_DWELL]


@jit.kernel
def fm_sample(es, cs, w, reft, fft, row, t_s):
    """One flying sample at ``t_s``: estimate, safety, reference, feedforward, control law, gate.
    Returns an FM_* code."""
    estimate_kernel(es, w[F_EP:F_EP + P_N], t_s, row, R_EST)
    mode = w[F_MODE]
    cos_lim = w[F_COS_PERCH] if mode == FM_PERCH_RUN else w[F_COS_TILT]
    if safety_kernel(row, R_EST, w[F_ABORT_STALE], cos_lim) != SAFE_OK:
        return FM_SAFETY
    if mode == FM_HOVER or mode == FM_PERCH_WAIT:
        for i in range(3):
            row[R_REF + i] = w[F_SP + i]
        for i in range(3, 16):
            row[R_REF + i] = 0.0
        for i in range(3):
            row[R_FF + i] = 0.0
    else:
        tau = w[F_T0P] + (t_s - w[F_T_TRAJ0])
        if tau >= w[F_REF_DUR]:
            return FM_TRAJ_END
        reference_kernel(int(w[F_REF_KIND]), reft, w[F_REF_DUR], w[F_REF_DT], tau, row, R_REF)
        if w[F_FF_ON] != 0.0:
            feedforward_kernel(fft, w[F_FF_T0], w[F_FF_DT], tau, row, R_FF)
        else:
            for i in range(3):
                row[R_FF + i] = 0.0
    if w[F_CTRL] == 0.0:
        code = track_kernel(cs, w[F_CP:F_CP + K_N], t_s, row)
    else:
        code = cascaded_kernel(cs, w[F_CP:F_CP + Q_N], t_s, row)
    if code != TRACK_OK:
        return FM_CONTROLLER + code
    if mode == FM_PERCH_WAIT and gate_kernel(w, row, t_s):
        return FM_GATE
    return FM_OK


@jit.kernel
def fm_block(es, cs, w, reft, fft, rows, j0, j1):
    """Samples j0 <= j < j1 at (k0 + j) dt + r0 into rows[j]; returns (code, j) of the first
    sample that is not FM_OK, or (FM_OK, j1)."""
    k0, r0, dt = w[F_K0], w[F_R0], w[F_DT]
    for j in range(j0, j1):
        code = fm_sample(es, cs, w, reft, fft, rows[j], (k0 + j) * dt + r0)
        if code != FM_OK:
            return code, j
    return FM_OK, j1


_NO_TABLE = np.zeros((1, 15))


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
        p = self.params
        self._cos_tilt = math.cos(p.tilt_limit_rad)
        self._cos_perch_tilt = math.cos(p.perch_tilt_limit_rad)
        self._hover_ref: ReferenceSample | None = None
        self._open_loop_out: ControlOutput | None = None   # constant for an open-loop flight
        w = self._w = np.zeros(F_N)
        w[F_GATE_SINCE] = math.nan
        w[F_ABORT_STALE], w[F_COS_TILT], w[F_COS_PERCH] = p.abort_stale_s, self._cos_tilt, \
            self._cos_perch_tilt
        w[F_GATE_X], w[F_GATE_R], w[F_GATE_S] = p.hover_gate_x_m, p.hover_gate_radius_m, \
            p.s_tau_gate_radps
        w[F_GATE_W:F_GATE_W + 3] = p.s_tau_weights
        w[F_DWELL] = p.hover_dwell_s
        self._est_compiled = isinstance(estimator, StateEstimator)
        if self._est_compiled:
            w[F_EP:F_EP + P_N] = estimator._p
        self._fast = False       # the compiled path applies to the current mode and objects
        self._reft = self._fft = _NO_TABLE
        self._cs = None
        self._row_scratch = np.zeros(R_N)

    # ------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    @property
    def mode_reason(self) -> str:
        return self._reason

    @property
    def perch_running(self) -> bool:
        """In perch mode: the perching trajectory is being flown."""
        return self._mode == "perch" and self._perch_running

    @property
    def feedforward_on(self) -> bool:
        """The compiled path applies a feedforward table at the current samples."""
        return self._w[F_FF_ON] != 0.0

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
                 feedforward: FeedforwardTable | None = None,
                 s_tau_gate_radps: float | None = None) -> None:
        """Request a mode at ``t_s``. Raises ValueError for an unknown mode, a missing
        argument, arming without a valid estimate, or leaving ``abort`` other than to idle.
        ``s_tau_gate_radps``: the hover gate's |S_tau_hat| threshold for this mode (None: the configured
        ``s_tau_gate_radps``; the campaign derives one from the robot's trimming flights, bee_control.hover_gate)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if s_tau_gate_radps is not None and not (math.isfinite(s_tau_gate_radps) and s_tau_gate_radps > 0.0):
            raise ValueError(f"s_tau_gate_radps must be a positive finite number [rad/s], got {s_tau_gate_radps!r}")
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
        self._w[F_GATE_SINCE] = math.nan
        self._w[F_GATE_S] = self.params.s_tau_gate_radps if s_tau_gate_radps is None else float(s_tau_gate_radps)
        if mode == "open_loop":
            cp = self._controller.params
            t_c = self.params.open_loop_thrust_factor * cp.gravity_mps2
            self._open_loop_out = ControlOutput(cp.mass_kg * t_c, tuple(self._trim.tau_o_n_m), t_c, 0.0,
                                                (0.0, 0.0, 0.0), 0.0, self._trim)
        self._enter(mode, {"hover": "holding setpoint", "trajectory": "following trajectory",
                           "perch": "waiting for hover gate", "open_loop": "open-loop trimming"}[mode])

    # ------------------------------------------------------------------------------------
    def step(self, t_s: float) -> Step:
        """One control step at ``t_s`` [s]."""
        if self._fast:
            w = self._w
            w[F_K0] = w[F_DT] = 0.0
            w[F_R0] = t_s
            rows = np.empty((1, R_N))
            code, _ = fm_block(self.estimator._s, self._cs, w, self._reft, self._fft, rows, 0, 1)
            events = self._pending
            self._pending = []
            return self.resolve(code, t_s, rows[0], events)
        return self._step_py(t_s)

    @property
    def block_ready(self) -> bool:
        """True when :meth:`run_block` may run the next samples (compiled path, no event pending)."""
        return self._fast and not self._pending

    def run_block(self, k0: int, r0_s: float, dt_s: float, j0: int, j1: int,
                  rows: np.ndarray) -> tuple[int, int]:
        """Samples j0 <= j < j1 at ``sample_time(k0, r0_s, j, dt_s)`` in one kernel call, rows[j] the
        sample rows; stops at the first sample that needs Python: returns (code, j) - FM_OK and j1,
        or the code of sample j, which the caller hands to :meth:`resolve` (only if block_ready)."""
        w = self._w
        w[F_K0], w[F_R0], w[F_DT] = k0, r0_s, dt_s
        return fm_block(self.estimator._s, self._cs, w, self._reft, self._fft, rows, j0, j1)

    def resolve(self, code: int, t_s: float, row: np.ndarray, events: list) -> Step:
        """The Step of a sample the kernel computed (``row``) with its code: the mode logic in Python."""
        if code == FM_OK:
            return Step.from_row(row, self._mode, self._reason, tuple(events),
                                 self._perch_running, self._w[F_FF_ON] != 0.0)
        if code == FM_SAFETY or code == FM_TRAJ_END:   # nothing advanced: the Python path decides
            self._pending = events + self._pending
            return self._step_py(t_s)
        v = row.tolist()
        est = estimate_from_row(v, R_EST)
        if code == FM_GATE:
            self._gate_fired(t_s, est, events)
            if self._mode == "abort":
                return Step(zero_output(self._trim, self._reason), "abort", self._reason, est,
                            None, 0.0, tuple(events))
            return Step(output_from_row(v), self._mode, self._reason, est, reference_from_row(v, R_REF),
                        0.0, tuple(events), perch_running=self._mode == "perch" and self._perch_running,
                        feedforward=None)
        ff = Feedforward2D(v[R_FF + 1], v[R_FF + 2]) if v[R_FF] != 0.0 else None
        reason = AdaptiveTrackingController.abort_reason(code - FM_CONTROLLER, t_s, est,
                                                         reference_from_row(v, R_REF), ff)
        return self._abort_step(f"controller: {reason}", est, events)

    def _step_py(self, t_s: float) -> Step:
        """One control step through the objects' own methods (any estimator and controller)."""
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
        row = self._row_scratch
        estimate_to_row(est, row, 0)
        perching = self._mode == "perch" and self._perch_running
        code = safety_kernel(row, 0, p.abort_stale_s,
                             self._cos_perch_tilt if perching else self._cos_tilt)
        if code == SAFE_OK:
            return ""
        if code == SAFE_STALE:
            return f"mocap stale ({est.stale_s * 1e3:.1f} ms > {p.abort_stale_s * 1e3:.1f} ms)"
        if code == SAFE_INVALID:
            return "estimate invalid"
        if code == SAFE_NONFINITE:
            return "non-finite estimate"
        limit = p.perch_tilt_limit_rad if perching else p.tilt_limit_rad
        tilt = math.acos(max(-1.0, min(1.0, est.rotation[8])))
        return f"tilt {math.degrees(tilt):.0f} deg beyond {math.degrees(limit):.0f} deg"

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
        row = self._row_scratch
        estimate_to_row(est, row, R_EST)
        row[O_S_TAU:O_S_TAU + 3] = out.s_tau
        self._w[F_SP:F_SP + 3] = self._setpoint.position_m
        if gate_kernel(self._w, row, t_s):
            self._gate_fired(t_s, est, events)

    def _gate_fired(self, t_s: float, est: Estimate, events: list) -> None:
        p = self.params
        x0 = est.position_m[0]
        events.append(("hover_ready", f"|X - X_sp| = {self._w[F_GATE_D0] * 1e3:.1f} mm, "
                                      f"|S_tau| = {self._w[F_GATE_SN]:.2f} rad/s (gate {self._w[F_GATE_S]:.2f})"))
        try:
            t0p = perch_start_time(self._reference, x0, p.perch_xi_per_s)
        except ValueError as exc:
            self._abort(f"eq. 63 start time: {exc}")
            events.append(("aborted", self._reason))
            return
        self._t0_prime, self._t_traj0 = t0p, t_s
        self._perch_running = True
        self._reason = "perching"
        self._sync()
        events.append(("perch_start", f"t0' = {t0p:.4f} s from X0 = {x0 * 1e3:.1f} mm"))

    def _sync(self) -> None:
        """Mirror the mode, timing and tables into the work array; decide the compiled path."""
        mode, w = self._mode, self._w
        ctrl = self._controller
        fast = self._est_compiled and type(ctrl) in (AdaptiveTrackingController, CascadedController) \
            and mode in ("hover", "trajectory", "perch")
        if not fast:
            self._fast = False
            return
        if mode == "hover":
            w[F_MODE] = FM_HOVER
        elif mode == "trajectory":
            w[F_MODE] = FM_TRAJECTORY
        else:
            w[F_MODE] = FM_PERCH_RUN if self._perch_running else FM_PERCH_WAIT
        if self._setpoint is not None:
            w[F_SP:F_SP + 3] = self._setpoint.position_m
        w[F_T_TRAJ0], w[F_T0P] = self._t_traj0, self._t0_prime
        self._reft = _NO_TABLE
        w[F_REF_KIND] = REF_CONST
        if mode != "hover":
            table = getattr(self._reference, "kernel_table", None)
            if table is None:
                fast = False
            else:
                kind, self._reft, w[F_REF_DUR], w[F_REF_DT] = table()
                w[F_REF_KIND] = kind
                fast = kind != REF_OTHER
        ff = self._feedforward
        self._fft = _NO_TABLE
        w[F_FF_ON] = 0.0
        if ff is not None and mode != "hover":
            if isinstance(ff, FeedforwardTable):
                self._fft, w[F_FF_T0], w[F_FF_DT] = ff.kernel_table()
                w[F_FF_ON] = 1.0 if (mode == "trajectory" or w[F_MODE] == FM_PERCH_RUN) else 0.0
            else:
                fast = False
        w[F_CTRL] = 0.0 if type(ctrl) is AdaptiveTrackingController else 1.0
        w[F_CP:F_CP + ctrl._p.size] = ctrl._p
        self._cs = ctrl._s
        self._fast = fast

    def _enter(self, mode: str, reason: str) -> None:
        self._mode, self._reason = mode, reason
        self._sync()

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


@jit.on_warm_up("bee_control.flight_manager")
def _warm_up() -> None:
    est = StateEstimator()
    for k in range(30):
        est.update_mocap(k * 0.002, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    fm = FlightManager(None, AdaptiveTrackingController(), est)
    fm.set_mode("hover", 0.058, setpoint_m=(0.0, 0.0, 0.0))
    fm.step(0.0581)
    fm._safety(est.estimate(0.0581))    # the abort checks made from Python (tilt, stale, invalid)
    rows = np.empty((4, R_N))
    fm.run_block(581, 0.0, 1e-4, 1, 4, rows)
    fm = FlightManager(None, CascadedController(), est)
    fm.set_mode("hover", 0.058, setpoint_m=(0.0, 0.0, 0.0))
    fm.step(0.0581)

