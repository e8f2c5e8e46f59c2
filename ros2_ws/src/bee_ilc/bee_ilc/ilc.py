"""Lifted iterative learning control of section 4.3 (eq. 51-62) with the discard rule of sec. 4.4.

The plant sees U* = U_c* - U_d*, the command is U_c* = U_ff* + U_d_hat* (eq. 53), and each flight
gives delta_j = X_dot_j* - X_dot_ref* (eq. 56) on the ILC grid.  The update (eq. 57) is
U_d_hat_{j+1} = U_d_hat_j - S F^T kappa delta_j, S an optional zero-phase smoothing (S = I when off).

F (eq. 61) is the lifted derivative of X_dot* with respect to U*, derived from the clean
discretisation of the LTV model (eq. 60) along the reference, x_{k+1} = x_k + dt (A_k x_k + B_k u_k),
x_0 = 0 (every flight starts at the reference's initial state), y_k = A_k x_k + B_k u_k:
    F_(m,m) = B_m,    F_(m,n) = A_m Phi(m, n+1) B_n dt  (n < m),    Phi(m, k) = prod_{i=k}^{m-1} (I + dt A_i).
Eq. (62) as printed writes B(t_n) on the left of a 7x7 product (read: on the right) and uses
sum_{j=n+1}^m prod_{i=j}^m A_i dt in place of A_m Phi(m, n+1) dt.  Expanding Phi, the exact
expression is the sum of *all* ordered sub-chains A_m A_{i1} A_{i2} ... dt^k (n < ... < i2 < i1 < m);
the printed one keeps only the contiguous chains (no skipped samples, hence no binomial
multiplicities, no "1" of I + dt A).  Both agree for m - n <= 2 and differ beyond: e.g. the thrust lag
(1 - gamma dt)^k becomes (-gamma dt)^k and the tau -> theta -> X integrator ramps are lost; at the
5 ms grid ||F_printed - F|| ~ 2.7 ||F||.  Here the exact derivative of the discretisation is used.
Closed loop (``closed_loop``, default): the robot flies under the single-loop tracking controller,
which rejects most of a correction (the K_tau / J ~ 35 1/s rate loop on torque), so F is taken
through the feedback: U = U_c(X, U_ilc) with the controller's law, linearised along the reference,
dU = K x + G u (K (2x7), G (2x2); G_10 != 0 through the law's Gamma_dot terms). Then
A_cl = A + B K and B_cl = B G replace A and B in every formula above. K and G are central finite
differences of the real ``AdaptiveTrackingController.update`` (a fresh controller with zero estimates,
no limits, Gamma filter at the measured Gamma) about reference points, the 2D state mapped to a 3D
Estimate (rotation about J by -theta, omega_j = -theta_dot) and the body torque projected on -J / J_j;
faithful to every term of eq. (22)-(30), with no hand derivation to get wrong.
Step rule (``step_method``): the fixed gradient step of eq. (57), or (default) a Gauss-Newton step, a
few conjugate-gradient iterations on min ||W^1/2 (delta + F dU)||^2 (the quantity eq. 58 decreases),
preconditioned by ``input_scale``; the estimate is clipped to ``correction_limit`` (the actuator range).
F (7N x 2N, ~4.7 GB dense at N = 6500) is never formed: F u is a forward recursion and F^T v the
adjoint (backward) recursion, both O(N); :func:`dense_f` exists as a test oracle for small N.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Union

import numpy as np
import scipy.fft
from scipy.sparse.linalg import LinearOperator, eigsh

from bee_control.adaptive_tracking import AdaptiveEstimates, AdaptiveTrackingController, TrackingParams
from bee_control.estimator import Estimate
from bee_control.reference import Feedforward2D, ReferenceSample
from bee_common.schema import param
from bee_ilc import model2d
from bee_ilc.model2d import Model2dParams
from bee_ilc.trajectory import ReferenceTrajectory, load_reference


@dataclasses.dataclass(frozen=True)
class IlcParams:
    """ILC gains, grid and discard thresholds (config/ilc.yaml, group ``ilc``)."""

    grid_dt_s: float = param(0.002, 1e-5, 0.05, "s",
                             "ILC grid; 2 ms = the 500 Hz motion-capture rate (sec. 5.1), where measurements exist")
    delta_scale: tuple = param((0.05, 0.5, 0.05, 0.5, 10.0, 1000.0, 1500.0), 1e-9, None,
                               "m/s, m/s^2, m/s, m/s^2, rad/s, rad/s^2, m/s^3",
                               "size of a significant error in each X_dot component; kappa_i ~ 1/scale_i^2")
    kappa_gain: float = param(1.0, 1e-6, 1.9, "",
                              "step as a fraction of 1/lambda_max(kappa^1/2 F S F^T kappa^1/2); < 2 for eq. 59")
    smoothing_s: float = param(0.004, 0.0, 0.1, "s", "sigma of the zero-phase Gaussian smoothing S (0 = off)")
    start_x_min_m: float = param(-0.01, -1.0, 1.0, "m", "discard if X at start (from hover setpoint) below (sec. 5.6)")
    start_x_max_m: float = param(0.01, -1.0, 1.0, "m", "discard if X at start above (sec. 5.6)")
    start_s_tau_max: float = param(3.0, 0.0, None, "rad/s", "discard if |S_tau_hat| (eq. 27) at start above, "
                                   "weighted by the controller's modes.s_tau_weights")
    start_speed_max_mps: float = param(0.1, 0.0, None, "m/s", "discard if the start speed is above")
    start_tilt_max_rad: float = param(0.2, 0.0, 3.2, "rad", "discard if |tilt| at start is above")
    min_duration_s: float = param(0.1, 0.0, None, "s", "discard flights with less usable data than this")
    step_method: str = param("gauss_newton", doc="'gradient': the fixed step of eq. 57; 'gauss_newton': a few "
                             "conjugate-gradient iterations on the weighted least-squares problem of eq. 58")
    cg_iterations: int = param(5, 1, 200, "", "CG iterations of the Gauss-Newton step (few = regularised)")
    input_scale: tuple = param((0.1, 100.0), 1e-9, None, "m/s^2, rad/s^2",
                               "size of a unit correction [T, tau_bar] in the Gauss-Newton step (preconditioner)")
    correction_limit: tuple = param((5.0, 500.0), 0.0, None, "m/s^2, rad/s^2",
                                    "|U_d_hat| is clipped to this [T, tau_bar]; 500 rad/s^2 = 1 uNm / J (sec. 6.1)")
    closed_loop: bool = param(True, doc="F through the tracking controller's feedback (True) or the open-loop "
                                        "model of eq. 60-62 (False)")
    # divergence guard (sec. 5.6: deteriorated flights are not learned from): see :class:`DivergenceGuard`
    guard: bool = param(True, doc="detect a step that increased |delta| and retry it shorter from the base estimate")
    guard_noise_floor: float = param(3.25, 0.0, None, "",
                                     "|delta| of a perfect flight: the X_ddot, Z_ddot terms at the twice-differentiated "
                                     "mocap noise floor, ~2.3 each: sqrt(2.3^2 + 2.3^2)")
    guard_correlation_s: float = param(0.03, 1e-4, 1.0, "s",
                                       "correlation time of the differentiated noise (the Savitzky-Golay window)")
    guard_sigmas: float = param(2.0, 0.0, 100.0, "", "a step deteriorated if |delta| rose by more than this many "
                                "standard deviations of the difference of two flights' |delta| (plus guard_margin)")
    guard_margin: float = param(0.3, 0.0, None, "",
                                "|delta| rise always tolerated: flight-to-flight spread that is not mocap noise "
                                "(start scatter, trim); measured: std 0.24 of |delta| over 10 flights of one estimate")
    backtrack_factor: float = param(0.5, 0.01, 0.99, "", "a deteriorated step is retried this much shorter")
    max_backtracks: int = param(2, 0, 20, "", "shorter retries of one step before reverting to the base estimate")
    # feedback of the closed-loop F: the controller's values (config/controller.yaml, group tracking)
    fb_gamma_per_s: float = param(150.0, 1.0, 1e4, "1/s", "controller thrust constant gamma (eq. 4, 23)")
    fb_k_gamma_per_s: float = param(80.0, 0.0, 1e4, "1/s", "K_Gamma (eq. 11)")
    fb_big_lambda: tuple = param((40.0, 400.0), 0.0, 1e6, "1/s, 1/s^2", "Lambda_1, Lambda_2 (eq. 8)")
    fb_lambda: tuple = param((8.5, 200.0, 1150.0), 0.0, 1e8, "1/s, 1/s^2, 1/s^3", "lambda_1..3 (eq. 13)")
    fb_inertia_kgm2: float = param(2.0e-9, 1e-12, 1e-6, "kg m^2", "J_j, pitch inertia of the controller")
    fb_k_tau_kgm2ps: float = param(70e-9, 0.0, 1e-3, "kg m^2/s", "K_tau on pitch (eq. 30)")
    fb_r33_min: float = param(0.2, 1e-3, 1.0, "", "floor of R33 in the thrust law (eq. 23)")
    fb_linearise_dt_s: float = param(0.001, 1e-5, 0.05, "s",
                                     "spacing of the linearisation points of K, G (interpolated between)")

    def validate(self) -> None:
        if self.step_method not in ("gradient", "gauss_newton"):
            raise ValueError(f"parameter 'step_method' must be 'gradient' or 'gauss_newton', got {self.step_method!r}")
        if len(self.input_scale) != 2 or len(self.correction_limit) != 2:
            raise ValueError("parameters 'input_scale' and 'correction_limit' must have 2 elements [T, tau_bar]")
        if self.start_x_min_m > self.start_x_max_m:
            raise ValueError("parameter 'start_x_min_m' must not exceed 'start_x_max_m'")


@dataclasses.dataclass(frozen=True)
class StartConditions:
    """State at the start of a perching attempt, measured by the caller (sec. 4.4)."""

    x_m: float              # X relative to the hover setpoint, world frame
    s_tau_norm: float       # weighted l2 norm of S_tau_hat (eq. 27), rad/s
    speed_mps: float        # |velocity|
    tilt_rad: float         # |angle of k from vertical|
    # discard threshold of |S_tau_hat| for this attempt: ilc.start_s_tau_max in its ratio to the hover gate the
    # attempt flew with (bee_control.hover_gate.discard_s_tau_max); nan: start_s_tau_max itself
    s_tau_max_radps: float = float("nan")


@dataclasses.dataclass(frozen=True)
class IlcUpdate:
    """Result of :meth:`IlcProblem.update`."""

    u_d_new: np.ndarray     # (N, 2) next U_d_hat [T m/s^2, tau_bar rad/s^2]; = input when refused
    delta_norm: float       # RMS over used samples of |delta_i / scale_i| (dimensionless); nan if refused early
    delta_rms: np.ndarray   # (7,) RMS of each delta component over used samples (SI)
    n_used: int             # grid samples with data
    truncated: bool         # data ended before the reference did (partial update)
    accepted: bool
    reason: str
    delta: np.ndarray | None = None      # (N, 7) delta_j on the grid, zero where unused
    used: np.ndarray | None = None       # (N,) bool, grid samples with data
    step: np.ndarray | None = None       # (N, 2) the correction before clipping (u_d_new = clip(u_d_hat + step))
    predicted_norm: float = float("nan")  # |delta| after the step predicted by the linear model (eq. 58)


def check_start(start: StartConditions, p: IlcParams) -> tuple[bool, str]:
    """Discard rule of sec. 4.4 / 5.6: update only from attempts that began in a stable hover."""
    if not all(np.isfinite([start.x_m, start.s_tau_norm, start.speed_mps, start.tilt_rad])):
        return False, "start conditions not finite"
    if not p.start_x_min_m <= start.x_m <= p.start_x_max_m:
        return False, f"start X {start.x_m:+.4f} m outside [{p.start_x_min_m}, {p.start_x_max_m}] m"
    s_max = start.s_tau_max_radps if math.isfinite(start.s_tau_max_radps) else p.start_s_tau_max
    if start.s_tau_norm > s_max:
        return False, f"start |S_tau| {start.s_tau_norm:.3g} rad/s > {s_max:.3g} (attitude not settled)"
    if start.speed_mps > p.start_speed_max_mps:
        return False, f"start speed {start.speed_mps:.3g} m/s > {p.start_speed_max_mps} m/s"
    if abs(start.tilt_rad) > p.start_tilt_max_rad:
        return False, f"start tilt {abs(start.tilt_rad):.3g} rad > {p.start_tilt_max_rad} rad"
    return True, "ok"


class IlcProblem:
    """The lifted LTV model along one reference on the ILC grid, and the eq. (57) update."""

    def __init__(self, t_s: np.ndarray, state_ref: np.ndarray, u_ff: np.ndarray,
                 params: IlcParams, model: Model2dParams, jerk_snap: np.ndarray | None = None):
        """``jerk_snap`` (N, 4): reference [X^(3), Z^(3), X^(4), Z^(4)] for the feedback law; default
        from the model's acceleration by finite differences."""
        t_s = np.asarray(t_s, dtype=float)
        n = t_s.size
        if t_s.ndim != 1 or n < 2:
            raise ValueError(f"t_s must be 1-D with >= 2 samples, got shape {t_s.shape}")
        if np.asarray(state_ref).shape != (n, 7) or np.asarray(u_ff).shape != (n, 2):
            raise ValueError("state_ref must be (N, 7) and u_ff (N, 2) on t_s")
        self.params, self.model = params, model
        self.t_s, self.n = t_s, n
        self.dt_s = float(t_s[1] - t_s[0])
        if not np.allclose(np.diff(t_s), self.dt_s, rtol=1e-6, atol=1e-12):
            raise ValueError("t_s must be uniformly spaced")
        if model.gamma_per_s * self.dt_s >= 1.0:
            raise ValueError(f"grid_dt_s = {self.dt_s} s is too coarse for gamma = {model.gamma_per_s} 1/s: "
                             "the Euler discretisation of the thrust lag needs gamma * dt < 1")
        self.state_ref = np.array(state_ref, dtype=float)
        self.u_ff = np.array(u_ff, dtype=float)
        # eq. (52): X_dot_ref* = f*(U_ff*)
        self.xdot_ref = model2d.derivative(self.state_ref, self.u_ff, model)
        # eq. (60): A_k, B_k along the reference (open loop)
        self.a_ol, self.b_ol = model2d.jacobians(self.state_ref, self.u_ff, model)
        if params.closed_loop:
            if jerk_snap is None:
                jerk = np.gradient(self.xdot_ref[:, [1, 3]], self.dt_s, axis=0)
                jerk_snap = np.hstack([jerk, np.gradient(jerk, self.dt_s, axis=0)])
            jerk_snap = np.asarray(jerk_snap, dtype=float)
            if jerk_snap.shape != (n, 4):
                raise ValueError(f"jerk_snap must have shape ({n}, 4), got {jerk_snap.shape}")
            self.k_fb, self.g_ff = feedback_jacobians(self.t_s, self.state_ref, jerk_snap, params, model)
            # closed loop: x' = A x + B (K x + G u)
            self.a = self.a_ol + self.b_ol @ self.k_fb
            self.b = self.b_ol @ self.g_ff
        else:
            self.k_fb = np.zeros((n, 2, 7))
            self.g_ff = np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
            self.a, self.b = self.a_ol, self.b_ol
        self._m = np.eye(7) + self.dt_s * self.a            # I + dt A_k
        self._mt = np.ascontiguousarray(np.swapaxes(self._m, 1, 2))
        self.weights = 1.0 / np.asarray(params.delta_scale) ** 2
        freq = np.pi * np.arange(n) / (n * self.dt_s)      # DCT-II frequencies, rad/s
        self._smooth = np.exp(-0.5 * (freq * params.smoothing_s) ** 2)
        self.lambda_max = self._lambda_max()
        # eq. (57): kappa = positive diagonal, per state component
        self.kappa = params.kappa_gain / self.lambda_max * self.weights

    @classmethod
    def from_reference(cls, reference: Union[str, ReferenceTrajectory], params: IlcParams,
                       model: Model2dParams | None = None) -> "IlcProblem":
        """Resample a reference (path or object) onto the ILC grid; the model defaults to the reference's."""
        ref = load_reference(reference) if isinstance(reference, str) else reference
        model = model or ref.model_params()
        t_f = float(ref.t_s[-1] - ref.t_s[0])
        t = ref.t_s[0] + np.arange(int(np.floor(t_f / params.grid_dt_s + 1e-9)) + 1) * params.grid_dt_s
        def interp(y: np.ndarray) -> np.ndarray:
            return np.stack([np.interp(t, ref.t_s, c) for c in y.T], axis=1)
        js = np.hstack([ref.jerk_mps3[:, [0, 2]], ref.snap_mps4[:, [0, 2]]])
        return cls(t - ref.t_s[0], interp(ref.state2d), interp(ref.u_ff), params, model, interp(js))

    # -- lifted operators ------------------------------------------------------------------------
    def f_times(self, u: np.ndarray) -> np.ndarray:
        """F u (eq. 56, 61) by forward recursion: u (N, 2) -> (N, 7)."""
        u = self._check(u, 2, "u")
        bu = np.einsum("kij,kj->ki", self.b, u)
        x = np.zeros((self.n, 7))
        xk = np.zeros(7)
        m, dt = self._m, self.dt_s
        for k in range(self.n - 1):
            xk = m[k] @ xk + dt * bu[k]
            x[k + 1] = xk
        return np.einsum("kij,kj->ki", self.a, x) + bu

    def ft_times(self, v: np.ndarray) -> np.ndarray:
        """F^T v by the adjoint (backward) recursion, O(N): v (N, 7) -> (N, 2).

        lam_k = A_k^T v_k + (I + dt A_k)^T lam_{k+1}, lam_N = 0;  (F^T v)_n = B_n^T (v_n + dt lam_{n+1}).
        """
        v = self._check(v, 7, "v")
        w = np.einsum("kji,kj->ki", self.a, v)
        nxt = np.zeros((self.n, 7))                        # nxt[n] = lam_{n+1}
        lam = np.zeros(7)
        mt = self._mt
        for k in range(self.n - 1, 0, -1):
            lam = w[k] + mt[k] @ lam
            nxt[k - 1] = lam
        return np.einsum("kji,kj->ki", self.b, v + self.dt_s * nxt)

    def smooth(self, u: np.ndarray, power: float = 1.0) -> np.ndarray:
        """S^power u: zero-phase Gaussian smoothing along time (DCT-II diagonal, symmetric, 0 < eig <= 1)."""
        if self.params.smoothing_s == 0.0:
            return np.array(u, dtype=float)
        c = scipy.fft.dct(np.asarray(u, dtype=float), type=2, norm="ortho", axis=0)
        return scipy.fft.idct(c * (self._smooth ** power)[:, None], type=2, norm="ortho", axis=0)

    def _lambda_max(self) -> float:
        """Largest eigenvalue of W^1/2 F S F^T W^1/2 (= of S^1/2 F^T W F S^1/2), by Lanczos."""
        n2 = 2 * self.n

        def mv(x: np.ndarray) -> np.ndarray:
            u = self.smooth(x.reshape(self.n, 2), 0.5)
            return self.smooth(self.ft_times(self.weights * self.f_times(u)), 0.5).ravel()
        op = LinearOperator((n2, n2), matvec=mv, dtype=float)
        v0 = np.cos(np.linspace(0.0, 3.0, n2)) + 1.0       # deterministic start vector
        return float(eigsh(op, k=1, which="LA", v0=v0, tol=1e-4, return_eigenvectors=False)[0])

    def resample(self, u_d: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """U_d_hat (N, 2) on the ILC grid, linearly interpolated to reference times ``t_s`` (n,) -> (n, 2)."""
        u_d = self._check(u_d, 2, "u_d")
        t_s = np.asarray(t_s, dtype=float)
        return np.stack([np.interp(t_s, self.t_s, u_d[:, i]) for i in (0, 1)], axis=-1)

    def _check(self, x: np.ndarray, cols: int, name: str) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n, cols):
            raise ValueError(f"{name} must have shape ({self.n}, {cols}), got {x.shape}")
        return x

    # -- eq. (56)-(57) ---------------------------------------------------------------------------
    def delta(self, measured_t_s: np.ndarray, measured_xdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """delta_j (eq. 56) on the grid, zero where there is no data; returns (delta (N, 7), used (N,) bool).

        Data end at the first non-finite sample or at the last measured time; grid samples after
        that are unavailable, which truncates the rows of F (sec. 4.3, last paragraph).
        """
        t = np.asarray(measured_t_s, dtype=float)
        xd = np.asarray(measured_xdot, dtype=float)
        if t.ndim != 1 or xd.shape != (t.size, 7):
            raise ValueError(f"measured_t_s must be (n,) and measured_Xdot (n, 7), got {t.shape}, {xd.shape}")
        bad = ~np.all(np.isfinite(xd), axis=1) | ~np.isfinite(t)
        end = int(np.argmax(bad)) if bad.any() else t.size
        t, xd = t[:end], xd[:end]
        if t.size >= 2 and np.any(np.diff(t) <= 0.0):
            raise ValueError("measured_t_s must be strictly increasing")
        out = np.zeros((self.n, 7))
        if t.size < 2:
            return out, np.zeros(self.n, dtype=bool)
        tol = 1e-6 * self.dt_s
        avail = (self.t_s >= t[0] - tol) & (self.t_s <= t[-1] + tol)
        for i in range(7):
            out[avail, i] = np.interp(self.t_s[avail], t, xd[:, i]) - self.xdot_ref[avail, i]
        return out, avail

    def update(self, u_d_hat: np.ndarray, measured_t_s: np.ndarray, measured_x: np.ndarray,
               measured_xdot: np.ndarray, start: StartConditions) -> IlcUpdate:
        """One ILC iteration (eq. 57) from a flight record resampled by the caller.

        ``u_d_hat`` (N, 2) is the estimate flown; ``measured_t_s`` (n,) is reference time (s);
        ``measured_x``/``measured_xdot`` (n, 7) are the eq. 43 state and its time derivative.
        """
        u_d_hat = self._check(u_d_hat, 2, "u_d_hat")
        mx = np.asarray(measured_x, dtype=float)
        if mx.shape != (np.asarray(measured_t_s).size, 7):
            raise ValueError(f"measured_X must have shape (n, 7), got {mx.shape}")
        xdot = np.where(np.all(np.isfinite(mx), axis=1)[:, None], measured_xdot, np.nan)
        nan7 = np.full(7, np.nan)
        ok, reason = check_start(start, self.params)
        if not ok:
            return IlcUpdate(u_d_hat.copy(), float("nan"), nan7, 0, False, False, "discarded: " + reason)
        d, used = self.delta(measured_t_s, xdot)
        n_used = int(used.sum())
        truncated = not bool(used[-1])
        if n_used * self.dt_s < self.params.min_duration_s:
            return IlcUpdate(u_d_hat.copy(), float("nan"), nan7, n_used, truncated, False,
                             f"discarded: {n_used * self.dt_s:.3f} s of data < min_duration_s "
                             f"{self.params.min_duration_s} s")
        rms = np.sqrt(np.mean(d[used] ** 2, axis=0))
        norm = float(np.sqrt(np.mean(np.sum(d[used] ** 2 * self.weights, axis=1))))
        # eq. (57): U_d_hat_{j+1} = U_d_hat_j - S F^T kappa delta_j  (rows without data are zero:
        # F truncated to the available samples). A flight joined at t0' > 0 (eq. 63) never flew the
        # inputs before its first sample: those columns of F are zero (mask M, step M S M F^T kappa delta).
        mask = (np.arange(self.n) >= int(np.argmax(used)))[:, None].astype(float)
        if self.params.step_method == "gauss_newton":
            step = self.gauss_newton_step(d, used, mask)
        else:
            step = -mask * self.smooth(mask * self.ft_times(self.kappa * d))
        u_new = self.clip(u_d_hat + step)
        # eq. (58) for the model in use: the linear model's |delta| after the (clipped) step
        pred = d + used[:, None] * self.f_times(u_new - u_d_hat)
        pred_norm = self.weighted_norm(pred, used)
        return IlcUpdate(u_new, norm, rms, n_used, truncated, True,
                         "partial update (truncated F)" if truncated else "full update",
                         delta=d, used=used, step=step, predicted_norm=pred_norm)

    def clip(self, u_d: np.ndarray) -> np.ndarray:
        """U_d_hat clipped to ``correction_limit`` (the actuator range)."""
        lim = np.asarray(self.params.correction_limit, dtype=float)
        return np.clip(u_d, -lim, lim)

    def weighted_norm(self, d: np.ndarray, used: np.ndarray) -> float:
        """|delta|: RMS over the ``used`` samples of sqrt(sum_i (d_i / scale_i)^2); nan if none used."""
        used = np.asarray(used, dtype=bool)
        if not used.any():
            return float("nan")
        return float(np.sqrt(np.mean(np.sum(d[used] ** 2 * self.weights, axis=1))))

    def convergence_bound(self) -> "ConvergenceBound":
        """Eq. (58)-(59) for the model in use (closed-loop or open-loop F, see the module docstring)."""
        return convergence_bound(self)


    def gauss_newton_step(self, d: np.ndarray, used: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Correction dU (N, 2) that approximately minimises ||W^1/2 (d + F dU)||^2 over the used rows.

        eq. (58) with the step chosen by least squares instead of the fixed kappa of eq. (57):
        dU = M S M D z, D = diag(input_scale), z from ``cg_iterations`` conjugate-gradient iterations on
        the normal equations (D M S M F^T W F M S M D) z = -D M S M F^T W d, started at z = 0. The first
        iteration is a line-searched eq. (57) step; stopping early regularises the ill-conditioned
        directions (CG on the normal equations converges along the large singular values first).
        ``d`` (N, 7) is delta (zero where unused), ``used`` (N,) bool, ``mask`` (N, 1) the columns flown.
        """
        w = self.weights * np.asarray(used, dtype=float)[:, None]
        scale = np.asarray(self.params.input_scale, dtype=float)

        def to_u(z: np.ndarray) -> np.ndarray:
            return mask * self.smooth(mask * (scale * z))

        def normal(z: np.ndarray) -> np.ndarray:
            return scale * (mask * self.smooth(mask * self.ft_times(w * self.f_times(to_u(z)))))
        r = -scale * (mask * self.smooth(mask * self.ft_times(w * d)))
        z, p, rr = np.zeros_like(r), r.copy(), float(np.sum(r * r))
        for _ in range(self.params.cg_iterations):
            if rr <= 1e-30:
                break
            ap = normal(p)
            alpha = rr / float(np.sum(p * ap))
            z += alpha * p
            r -= alpha * ap
            rr_new = float(np.sum(r * r))
            p = r + (rr_new / rr) * p
            rr = rr_new
        return to_u(z)


# -- eq. (58)-(59): the convergence condition for the model in use ------------------------------
@dataclasses.dataclass(frozen=True)
class ConvergenceBound:
    """Eq. (58)-(59) for one problem; the figures go into ComputeFeedforward's reason and the logs.

    With the whitened error e = W^1/2 delta and kappa = (kappa_gain / lambda_max) W, the gradient step of
    eq. (57) gives e_{j+1} = (I - kappa_gain P) e_j, P = W^1/2 F S F^T W^1/2 / lambda_max, eigenvalues
    mu in [0, 1]: each mode is multiplied by 1 - kappa_gain mu, so |e| never increases iff
    0 < kappa_gain < 2 and the leading mode contracts by |1 - kappa_gain|. F is 7N x 2N, so F F^T is
    *not* positive definite (rank <= 2N of 7N, unlike the paper's claim): sigma of eq. (59) is < 1
    only on range(F); the rest of delta (mocap noise, initial conditions) is untouched (sigma = 1).
    The Gauss-Newton step (conjugate gradients on the normal equations from dU = 0) minimises the
    model's |e + W^1/2 F dU| over a Krylov space that contains dU = 0, so it never increases it
    (sigma <= 1 for any kappa); each update reports the model's predicted ratio.
    Both hold for the *model*: a flight obeys them only as far as the robot follows F (the guard of
    :class:`DivergenceGuard` checks the measured |delta|).
    """

    model: str               # "closed-loop F" or "open-loop F (eq. 60-62)"
    step_method: str
    lambda_max: float        # of W^1/2 F S F^T W^1/2
    kappa_gain: float
    monotone: bool           # eq. (59) with sigma <= 1 guaranteed for the model
    sigma_leading: float     # contraction of the leading mode (gradient step); nan for Gauss-Newton

    def text(self) -> str:
        if self.step_method == "gradient":
            cond = (f"eq. 59 {'holds' if self.monotone else 'VIOLATED'} for the model: kappa_gain "
                    f"{self.kappa_gain:g} {'<' if self.monotone else '>='} 2, leading mode x{self.sigma_leading:.3g}")
        else:
            cond = "eq. 59 holds for the model (CG from dU = 0 never increases the model residual)"
        return f"{self.model}, lambda_max {self.lambda_max:.4g}, {self.step_method}: {cond}"


def convergence_bound(problem: IlcProblem) -> ConvergenceBound:
    p = problem.params
    g = float(p.kappa_gain)
    model = "closed-loop F" if p.closed_loop else "open-loop F (eq. 60-62)"
    if p.step_method == "gradient":
        return ConvergenceBound(model, p.step_method, problem.lambda_max, g, 0.0 < g < 2.0, abs(1.0 - g))
    return ConvergenceBound(model, p.step_method, problem.lambda_max, g, True, float("nan"))


def iteration_radius(model: IlcProblem, plant: IlcProblem, f_model: np.ndarray | None = None,
                     f_plant: np.ndarray | None = None) -> float:
    """Spectral radius of the input-error iteration U~_{j+1} = (I - S F_model^T kappa F_plant) U~_j of the
    gradient step (eq. 57) when the robot follows ``plant``'s F but the update uses ``model``'s
    (e.g. the paper's open-loop F while the robot flies in closed loop). <= 1: no input error grows
    (= 1: the null modes of F are not learned); > 1: some error grows from flight to flight.
    Dense (``f_model``/``f_plant``: their dense F if already computed), small N only."""
    if model.n != plant.n:
        raise ValueError("model and plant must share the grid")
    fm = dense_f(model) if f_model is None else f_model
    fp = dense_f(plant) if f_plant is None else f_plant
    kw = np.tile(model.kappa, model.n)                     # kappa per row of the lifted delta
    sm = np.stack([model.smooth(e.reshape(model.n, 2)).ravel() for e in np.eye(2 * model.n)], axis=1)
    m = np.eye(2 * model.n) - sm @ (fm.T * kw) @ fp
    return float(np.max(np.abs(np.linalg.eigvals(m))))


# -- divergence guard: a step that increased |delta| is undone and retried shorter --------------
@dataclasses.dataclass(frozen=True)
class GuardState:
    """What the divergence guard carries from flight to flight (stored with each estimate).

    The *base* is the last estimate whose flight did not deteriorate, with that flight's delta;
    the estimate flown next is clip(base_u + fraction * step)."""

    base_iteration: int = 0
    base_u: np.ndarray | None = None      # (N, 2); None: no flight measured yet
    base_delta: np.ndarray | None = None  # (N, 7), zero where unused
    base_used: np.ndarray | None = None   # (N,) bool
    step: np.ndarray | None = None        # (N, 2) full step computed from the base's flight
    fraction: float = 1.0
    backtracks: int = 0
    remeasure: bool = False               # the next flight flies the base again (after a revert)

    def arrays(self) -> dict:
        """The arrays to store (none before the first measured flight)."""
        if self.base_u is None:
            return {}
        return {"guard_base_u": self.base_u, "guard_base_delta": self.base_delta,
                "guard_base_used": self.base_used.astype(np.uint8), "guard_step": self.step}

    def scalars(self) -> dict:
        return {"base_iteration": int(self.base_iteration), "fraction": float(self.fraction),
                "backtracks": int(self.backtracks), "remeasure": bool(self.remeasure)}

    @classmethod
    def restore(cls, scalars: dict | None, arrays: dict) -> "GuardState":
        """Inverse of :meth:`scalars` / :meth:`arrays`; an estimate stored without them starts fresh."""
        if not scalars or "guard_base_u" not in arrays:
            return cls()
        return cls(int(scalars["base_iteration"]), np.array(arrays["guard_base_u"], dtype=float),
                   np.array(arrays["guard_base_delta"], dtype=float),
                   np.array(arrays["guard_base_used"], dtype=bool), np.array(arrays["guard_step"], dtype=float),
                   float(scalars["fraction"]), int(scalars["backtracks"]), bool(scalars["remeasure"]))


@dataclasses.dataclass(frozen=True)
class GuardDecision:
    u_next: np.ndarray          # (N, 2) the estimate to fly next
    state: GuardState
    action: str                 # "step" (learned from this flight), "backtrack" (shorter retry), "revert"
    norm_flown: float           # |delta| of this flight over the samples both flights have
    norm_base: float            # |delta| of the base's flight over the same samples (nan: no base)
    tolerance: float            # the rise of |delta| tolerated as noise
    reason: str


class DivergenceGuard:
    """Detects a step that increased |delta| and retries it shorter from the base (backtracking).

    After a flight with estimate U_flown = clip(U_base + f dU): if its |delta| exceeds the base
    flight's by more than the noise of |delta| (both over the samples the two flights share: a
    flight cut short by the wall or a crash is compared where both have data), the step is
    deteriorated: the next estimate is U_base + backtrack_factor f dU (the same direction, shorter);
    after ``max_backtracks`` shorter tries the base itself is flown again (revert), and its new
    flight becomes the base measurement. Otherwise the flight is the new base and its own update
    step dU' is flown at full length. The paper discarded deteriorated flights (sec. 5.6).

    Noise of |delta| (derivation): |delta|^2 = s^2 + n^2, n^2 the mocap-noise part, floor n0 ~ 3.25
    (X_ddot and Z_ddot at ~2.3 each). Over T seconds of data with correlation time T_c the mean of
    the squared noise has relative standard deviation sqrt(2 T_c / T); the difference of two
    independent flights' |delta|^2 then has std sqrt(2) n0^2 sqrt(2 T_c / T), i.e. in |delta|
    sigma = n0^2 sqrt(4 T_c / T) / (2 |delta|). Flight-to-flight spread that is not mocap noise
    (start scatter, hover trim) is ``guard_margin``. Tolerance = guard_margin + guard_sigmas sigma.
    """

    def __init__(self, problem: IlcProblem) -> None:
        self.problem = problem
        self.p = problem.params

    def tolerance(self, n_common: int, norm_base: float) -> float:
        p = self.p
        t = max(n_common, 1) * self.problem.dt_s
        ref = max(norm_base, p.guard_noise_floor, 1e-9)
        sigma = p.guard_noise_floor ** 2 * np.sqrt(4.0 * p.guard_correlation_s / t) / (2.0 * ref)
        return float(p.guard_margin + p.guard_sigmas * sigma)

    def decide(self, state: GuardState, flown_iteration: int, u_flown: np.ndarray,
               upd: IlcUpdate) -> GuardDecision:
        """The next estimate after an *accepted* update ``upd`` of a flight with ``u_flown``."""
        if not upd.accepted or upd.delta is None:
            raise ValueError("the guard decides only on accepted updates")
        pr = self.problem
        norm_all = pr.weighted_norm(upd.delta, upd.used)
        fresh = GuardState(flown_iteration, np.array(u_flown, dtype=float), upd.delta, upd.used,
                           upd.step, 1.0, 0, False)
        if not self.p.guard or state.base_u is None or state.remeasure:
            why = ("base re-measured" if state.remeasure else "first measured flight") if self.p.guard \
                else "guard off"
            return GuardDecision(upd.u_d_new, fresh, "step", norm_all, float("nan"), float("nan"), why)
        common = upd.used & state.base_used
        norm_f = pr.weighted_norm(upd.delta, common)
        norm_b = pr.weighted_norm(state.base_delta, common)
        tol = self.tolerance(int(common.sum()), norm_b)
        if not common.any() or norm_f <= norm_b + tol:
            return GuardDecision(upd.u_d_new, fresh, "step", norm_f, norm_b, tol,
                                 f"|delta| {norm_f:.3g} vs base (iteration {state.base_iteration}) "
                                 f"{norm_b:.3g} + {tol:.2g}: step kept")
        if state.backtracks < self.p.max_backtracks:
            f = state.fraction * self.p.backtrack_factor
            nxt = dataclasses.replace(state, fraction=f, backtracks=state.backtracks + 1)
            return GuardDecision(pr.clip(state.base_u + f * state.step), nxt, "backtrack", norm_f, norm_b, tol,
                                 f"deteriorated: |delta| {norm_f:.3g} > base (iteration {state.base_iteration}) "
                                 f"{norm_b:.3g} + {tol:.2g}; step retried at {f:.3g} of its length")
        nxt = dataclasses.replace(state, fraction=1.0, backtracks=0, remeasure=True)
        return GuardDecision(state.base_u.copy(), nxt, "revert", norm_f, norm_b, tol,
                             f"deteriorated: |delta| {norm_f:.3g} > base (iteration {state.base_iteration}) "
                             f"{norm_b:.3g} + {tol:.2g} after {state.backtracks} shorter tries; "
                             f"reverted to the base estimate")


# -- the controller's feedback in the I-K plane --------------------------------------------------
def linearisation_controller(params: IlcParams) -> AdaptiveTrackingController:
    """The tracking controller with the feedback gains of ``params``, zero estimates and no limits."""
    base = TrackingParams()
    tp = dataclasses.replace(
        base, gamma_per_s=params.fb_gamma_per_s, k_gamma_per_s=params.fb_k_gamma_per_s,
        big_lambda_1_per_s=params.fb_big_lambda[0], big_lambda_2_per_s2=params.fb_big_lambda[1],
        lambda_1_per_s=params.fb_lambda[0], lambda_2_per_s2=params.fb_lambda[1],
        lambda_3_per_s3=params.fb_lambda[2],
        inertia_kgm2=(base.inertia_kgm2[0], params.fb_inertia_kgm2, base.inertia_kgm2[2]),
        k_tau_kgm2ps=(base.k_tau_kgm2ps[0], params.fb_k_tau_kgm2ps, base.k_tau_kgm2ps[2]),
        r33_min=params.fb_r33_min, thrust_max_mps2=100.0, torque_max_n_m=(1e-3, 1e-3, 1e-3),
        heading_control=False)
    return AdaptiveTrackingController(tp, AdaptiveEstimates())


def planar_control(ctrl: AdaptiveTrackingController, state: np.ndarray, ref: ReferenceSample,
                   u_ilc: tuple[float, float], model: Model2dParams) -> tuple[float, float]:
    """The controller's instantaneous law at a 2D state (7,): returns (T_c m/s^2, tau_bar rad/s^2).

    The state maps to a noise-free 3D estimate in the I-K plane (eq. 45 acceleration, R a rotation
    about J by -theta, omega_j = -theta_dot); the controller is reset (zero estimates, its Gamma filter
    at the measured Gamma, as in the 2D model) and the body torque is projected on -J and divided by J_j.
    """
    x, xd, z, zd, th, thd, gam = (float(v) for v in state)
    s, c = np.sin(th), np.cos(th)
    ax = -gam * s - model.xi_per_s * xd
    az = gam * c - model.g_mps2
    est = Estimate(ref.t_s, (x, 0.0, z), (xd, 0.0, zd), (ax, 0.0, az), (c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c),
                   (0.0, -float(np.sin(0.5 * th)), 0.0, float(np.cos(0.5 * th))), (0.0, -thd, 0.0), 0.0, True)
    ctrl.reset()
    out = ctrl.update(ref.t_s, est, ref, Feedforward2D(float(u_ilc[0]), float(u_ilc[1])))
    if out.abort_reason:
        raise ValueError(f"controller refused the linearisation point: {out.abort_reason}")
    # world torque R tau_body; tau_bar about -J: -(R21 t0 + R22 t1 + R23 t2) / J_j with R2* = (0, 1, 0)
    return out.thrust_norm_mps2, -out.torque_n_m[1] / ctrl.params.inertia_kgm2[1]


def reference_sample(t_s: float, state: np.ndarray, xdot: np.ndarray, jerk_snap: np.ndarray) -> ReferenceSample:
    """World-frame reference sample (Y = 0) from a 2D state (7,), its derivative (7,) and [jX, jZ, sX, sZ]."""
    return ReferenceSample(float(t_s), (float(state[0]), 0.0, float(state[2])),
                           (float(state[1]), 0.0, float(state[3])), (float(xdot[1]), 0.0, float(xdot[3])),
                           (float(jerk_snap[0]), 0.0, float(jerk_snap[1])),
                           (float(jerk_snap[2]), 0.0, float(jerk_snap[3])))


_FD_STEP = np.array([1e-6, 1e-5, 1e-6, 1e-5, 1e-6, 1e-5, 1e-5, 1e-5, 1e-5])   # X (7), then U_ilc (2)


def feedback_jacobians(t_s: np.ndarray, state_ref: np.ndarray, jerk_snap: np.ndarray, params: IlcParams,
                       model: Model2dParams) -> tuple[np.ndarray, np.ndarray]:
    """K = dU_c/dX (N, 2, 7) and G = dU_c/dU_ilc (N, 2, 2) of the tracking law along the reference.

    Central differences of :func:`planar_control` (the real controller core) at points every
    ``fb_linearise_dt_s`` (and the last), linearly interpolated to the grid ``t_s`` (N,).
    """
    n = t_s.size
    dt = float(t_s[1] - t_s[0])
    stride = max(1, int(round(params.fb_linearise_dt_s / dt)))
    idx = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    zeros = np.zeros((n, 2))
    xdot = model2d.derivative(state_ref, zeros, model)        # accelerations do not depend on U
    ctrl = linearisation_controller(params)
    jac = np.empty((idx.size, 2, 9))
    for row, k in enumerate(idx):
        ref = reference_sample(t_s[k], state_ref[k], xdot[k], jerk_snap[k])
        for col in range(9):
            h = _FD_STEP[col]
            pt = np.r_[state_ref[k], 0.0, 0.0]
            pt[col] += h
            up = planar_control(ctrl, pt[:7], ref, pt[7:], model)
            pt[col] -= 2.0 * h
            dn = planar_control(ctrl, pt[:7], ref, pt[7:], model)
            jac[row, :, col] = (np.subtract(up, dn)) / (2.0 * h)
    full = np.empty((n, 2, 9))
    for i in range(2):
        for j in range(9):
            full[:, i, j] = np.interp(t_s, t_s[idx], jac[:, i, j])
    return full[:, :, :7], full[:, :, 7:]


def dense_f(problem: IlcProblem) -> np.ndarray:
    """Dense F (7N x 2N) of eq. (61) from the block formula; a test oracle, O(N^2) memory."""
    n, dt = problem.n, problem.dt_s
    f = np.zeros((7 * n, 2 * n))
    for col in range(n):
        f[7 * col:7 * col + 7, 2 * col:2 * col + 2] = problem.b[col]       # F_(n,n) = B_n
        phi = dt * problem.b[col]                                          # Phi(n+1, n+1) B_n dt
        for row in range(col + 1, n):
            f[7 * row:7 * row + 7, 2 * col:2 * col + 2] = problem.a[row] @ phi
            phi = problem._m[row] @ phi
    return f
