"""Perching trajectory optimiser of section 4.2 (eq. 46-50) and the reference file it writes.

Inputs are polynomials (eq. 47): Gamma(t) = (sum_i a_i t^i)^2 (i <= N_Gamma) and
tau_bar(t) = Gamma(t) sum_i b_i t^i (i <= N_tau, b_0 = 0).  The thrust input of eq. 44 is then
T = Gamma + Gamma_dot / gamma (the inverse of eq. 4), so the Gamma state follows the polynomial exactly.

Numerics (choices where the paper is silent):
* The polynomials are held in a Chebyshev basis on [0, t_f] that spans exactly the same space as
  the monomials of eq. 47 with the same fixed coefficients (b_0 = 0; optionally a_0 = sqrt(g),
  a_1 = 0 so the reference starts at the hover equilibrium).  A Gauss-Newton step is invariant
  under this linear change of parameters; only the conditioning improves (the monomial Gram
  matrix on [0, 1] is a Hilbert matrix, cond ~1e18 at degree 12).  Monomial a_i, b_i in SI are
  written to the reference meta.
* RTRL (eq. 48): because A(t) of eq. 45 is a cascade (tau -> theta -> X, Z, with the scalar xi on
  X_dot), eq. 48 is integrated forward in time by cumulative trapezoid quadrature, vectorised over
  the samples, for the state and all sensitivities P together.  P is the exact derivative of the
  discretised state, so the gradient (eq. 49) is exact for the discretised cost.
* eq. 50 step with Levenberg-Marquardt damping: delta_alpha = -eta (H + mu diag(H))^-1 dJ/dalpha,
  accepted only if J decreases (else mu grows x10; after a success mu shrinks /3).
"""
from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Mapping

import numpy as np
from numpy.polynomial import Chebyshev, Polynomial

from bee_common.schema import from_mapping, param
from bee_ilc import model2d
from bee_ilc.model2d import Model2dParams

GENERATOR_VERSION = "bee_ilc.trajectory/1"
RUN_NAMES = ("X", "X_dot", "Z", "Z_dot", "theta", "theta_dot", "Gamma", "T", "tau_bar")


@dataclasses.dataclass(frozen=True)
class PolyParams:
    """Time grid and polynomial structure (eq. 47)."""

    duration_s: float = param(0.65, 0.05, 5.0, "s", "trajectory duration t_f - t_i (sec. 5.4)")
    dt_s: float = param(1e-4, 1e-5, 1e-2, "s", "integration/output grid; 1e-4 s = the 10 kHz controller")
    n_gamma: int = param(8, 2, 20, "", "N_Gamma: degree of the sqrt-thrust polynomial (sec. 5.4)")
    n_tau: int = param(12, 2, 24, "", "N_tau: degree of the torque polynomial, b_0 = 0 (sec. 5.4)")
    fix_hover_start: bool = param(True, doc="also fix a_0 = sqrt(g), a_1 = 0: Gamma(0) = g, Gamma_dot(0) = 0")


@dataclasses.dataclass(frozen=True)
class HandDesignParams:
    """Hand-designed start (sec. 5.4): tilt 0 -> -tilt -> +terminal tilt; Gamma = g / cos(theta), capped."""

    tilt_rad: float = param(0.16, 0.0, 1.0, "rad", "forward tilt magnitude (theta < 0 accelerates towards +I)")
    tilt_ramp_s: float = param(0.2, 0.01, 5.0, "s", "duration of the quintic ramp 0 -> -tilt")
    swing_start_s: float = param(0.5, 0.0, 5.0, "s", "start of the quintic swing to the terminal tilt")
    terminal_tilt_rad: float = param(1.5708, 0.0, 3.0, "rad", "tilt at t_f")
    thrust_max_mps2: float = param(11.77, 0.0, 30.0, "m/s^2", "cap of Gamma = g / cos(theta)")


@dataclasses.dataclass(frozen=True)
class CostParams:
    """Weights of eq. (46); running terms over [X U] = [X, X_dot, Z, Z_dot, theta, theta_dot, Gamma, T, tau_bar]."""

    running_weights: tuple = param((0.0, 0.0, 300.0, 0.0, 0.0, 0.0, 0.0, 3e-2, 1e-4), 0.0, None, "SI^-2 / s",
                                   "diag Lambda_g")
    running_offset: tuple = param((0.0,) * 7 + (5.0, 0.0), None, None, "SI",
                                  "centre of the running quadratic (eq. 46 as printed: 0; T centred on "
                                  "5 m/s^2 keeps thrust, hence torque authority, at the end)")
    lambda_g: float = param(0.0, 0.0, None, "1/m", "reward on integral of X_dot")
    terminal_weights: tuple = param((1e4, 10.0, 1e3, 0.0, 100.0, 0.0, 0.0), 0.0, None, "SI^-2",
                                    "diag Lambda_gtf")
    terminal_ref: tuple = param((0.114, 0.0, 0.0, 0.0, 1.5708, 0.0, 9.81), None, None, "SI",
                                "X_tf,ref")
    lambda_gtf: float = param(2.0, 0.0, None, "s/m", "reward on terminal X_dot")


@dataclasses.dataclass(frozen=True)
class OptimiserParams:
    """Gauss-Newton / Levenberg-Marquardt settings (eq. 50)."""

    eta: float = param(1.0, 1e-3, 1.0, "", "step size eta of eq. 50")
    iterations: int = param(100, 0, 10000, "", "maximum accepted + rejected steps")
    damping_init: float = param(1e-3, 0.0, 1e6, "", "initial Levenberg-Marquardt mu (relative to diag H)")
    rel_tol: float = param(1e-9, 0.0, 1.0, "", "stop when a step improves J by less than rel_tol |J|")


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """All optimiser inputs, grouped as in config/trajectory.yaml."""

    model: Model2dParams = Model2dParams()
    poly: PolyParams = PolyParams()
    hand: HandDesignParams = HandDesignParams()
    cost: CostParams = CostParams()
    optimiser: OptimiserParams = OptimiserParams()

    @staticmethod
    def from_mapping(values: Mapping[str, Any] | None) -> "TrajectoryConfig":
        """Build from {'model': {...}, 'poly': {...}, ...}; unknown groups or keys raise ValueError."""
        values = dict(values or {})
        groups = {"model": Model2dParams, "poly": PolyParams, "hand": HandDesignParams,
                  "cost": CostParams, "optimiser": OptimiserParams}
        unknown = sorted(set(values) - set(groups))
        if unknown:
            raise ValueError(f"unknown parameter group(s) {unknown}; known: {sorted(groups)}")
        return TrajectoryConfig(**{k: from_mapping(cls, values.get(k), prefix=k + ".")
                                   for k, cls in groups.items()})


def cumtrapz(y: np.ndarray, dt_s: float) -> np.ndarray:
    """Cumulative trapezoid integral along axis 0, starting at 0; same shape as ``y``."""
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * dt_s * (y[1:] + y[:-1]), axis=0)
    return out


class InputBasis:
    """Basis of eq. (47) on the grid: sqrt(Gamma) = p_a0 + Phi_a a, tau/Gamma = Phi_b b."""

    def __init__(self, poly: PolyParams, model: Model2dParams):
        self.poly, self.model = poly, model
        self.n_samples = int(round(poly.duration_s / poly.dt_s)) + 1
        self.t_s = np.arange(self.n_samples) * poly.dt_s
        self.t_f = float(self.t_s[-1])
        dom = [0.0, self.t_f]
        s = Chebyshev([0.5, 0.5], domain=dom)           # s = t / t_f
        m_a = 2 if poly.fix_hover_start else 0
        self.a_fixed = Chebyshev([math.sqrt(model.g_mps2) if m_a else 0.0], domain=dom)
        self.a_funcs = [Chebyshev.basis(k, domain=dom) * s ** m_a for k in range(poly.n_gamma + 1 - m_a)]
        self.b_funcs = [Chebyshev.basis(k, domain=dom) * s for k in range(poly.n_tau)]
        self.n_a, self.n_b = len(self.a_funcs), len(self.b_funcs)
        self.n_params = self.n_a + self.n_b
        t = self.t_s
        self.phi_a = np.stack([[f(t), f.deriv(1)(t), f.deriv(2)(t)] for f in self.a_funcs], axis=-1)
        self.pa0 = np.stack([self.a_fixed(t), self.a_fixed.deriv(1)(t), self.a_fixed.deriv(2)(t)])
        self.phi_b = np.stack([f(t) for f in self.b_funcs], axis=-1)

    def polynomials(self, alpha: np.ndarray) -> tuple[Chebyshev, Chebyshev]:
        """(sqrt-thrust polynomial p_a, torque-ratio polynomial p_b) as functions of t_s."""
        a, b = alpha[:self.n_a], alpha[self.n_a:]
        pa = self.a_fixed + sum((c * f for c, f in zip(a, self.a_funcs)), Chebyshev([0.0], domain=self.a_fixed.domain))
        pb = sum((c * f for c, f in zip(b, self.b_funcs)), Chebyshev([0.0], domain=self.a_fixed.domain))
        return pa, pb

    def monomials(self, alpha: np.ndarray) -> tuple[list[float], list[float]]:
        """eq. (47) coefficients in SI: a_i (sqrt(m/s^2)/s^i, i <= N_Gamma), b_i (rad/m/s^i, b_0 = 0)."""
        pa, pb = self.polynomials(alpha)
        a = pa.convert(kind=Polynomial).coef.tolist()
        b = pb.convert(kind=Polynomial).coef.tolist()
        a += [0.0] * (self.poly.n_gamma + 1 - len(a))
        b += [0.0] * (self.poly.n_tau + 1 - len(b))
        b[0] = 0.0                                         # exactly zero by construction of the basis
        return a, b


@dataclasses.dataclass(frozen=True)
class Rollout:
    """Discretised trajectory and RTRL sensitivities on the grid (N samples, n parameters)."""

    t_s: np.ndarray          # (N,)
    state: np.ndarray        # (N, 7) eq. 43
    u: np.ndarray            # (N, 2) eq. 44: [T, tau_bar]
    gamma_dot: np.ndarray    # (N,) m/s^3, analytic
    gamma_ddot: np.ndarray   # (N,) m/s^4, analytic
    p: np.ndarray            # (N, 7, n) dX/dalpha (eq. 48)
    q: np.ndarray            # (N, 2, n) dU/dalpha


def rollout(basis: InputBasis, alpha: np.ndarray) -> Rollout:
    """Integrate eq. (45) and eq. (48) forward on the grid for parameters ``alpha`` (n,)."""
    alpha = np.asarray(alpha, dtype=float)
    if alpha.shape != (basis.n_params,):
        raise ValueError(f"alpha must have shape ({basis.n_params},), got {alpha.shape}")
    m, dt, t = basis.model, basis.poly.dt_s, basis.t_s
    n, n_a = basis.n_params, basis.n_a
    a, b = alpha[:n_a], alpha[n_a:]
    pa, pa_d, pa_dd = basis.pa0 + basis.phi_a @ a
    # eq. (47): Gamma = p_a^2, tau_bar = Gamma p_b
    gam = pa * pa
    gam_d = 2.0 * pa * pa_d
    gam_dd = 2.0 * pa_d * pa_d + 2.0 * pa * pa_dd
    pb = basis.phi_b @ b
    tau = gam * pb
    # eq. (4) inverted: T = Gamma + Gamma_dot / gamma
    thrust = gam + gam_d / m.gamma_per_s
    g_al = np.zeros((t.size, n))
    gd_al = np.zeros((t.size, n))
    g_al[:, :n_a] = 2.0 * pa[:, None] * basis.phi_a[0]
    gd_al[:, :n_a] = 2.0 * (pa_d[:, None] * basis.phi_a[0] + pa[:, None] * basis.phi_a[1])
    tau_al = g_al * pb[:, None]
    tau_al[:, n_a:] = gam[:, None] * basis.phi_b
    # eq. (45) and eq. (48), cascade order: theta, then Z and X given theta and Gamma
    thd, thd_al = cumtrapz(tau, dt), cumtrapz(tau_al, dt)
    th, th_al = cumtrapz(thd, dt), cumtrapz(thd_al, dt)
    s, c = np.sin(th), np.cos(th)
    zdd_al = g_al * c[:, None] - (gam * s)[:, None] * th_al
    zd, zd_al = cumtrapz(gam * c - m.g_mps2, dt), cumtrapz(zdd_al, dt)
    z, z_al = cumtrapz(zd, dt), cumtrapz(zd_al, dt)
    # X_ddot = -Gamma sin(theta) - xi X_dot  ->  X_dot = e^{-xi t} int e^{xi s} (-Gamma sin theta) ds
    ex = np.exp(m.xi_per_s * t)
    f_al = -g_al * s[:, None] - (gam * c)[:, None] * th_al
    xd = cumtrapz(ex * (-gam * s), dt) / ex
    xd_al = cumtrapz(ex[:, None] * f_al, dt) / ex[:, None]
    x, x_al = cumtrapz(xd, dt), cumtrapz(xd_al, dt)
    state = np.stack([x, xd, z, zd, th, thd, gam], axis=1)
    p = np.stack([x_al, xd_al, z_al, zd_al, th_al, thd_al, g_al], axis=1)
    q = np.stack([g_al + gd_al / m.gamma_per_s, tau_al], axis=1)
    return Rollout(t, state, np.stack([thrust, tau], axis=1), gam_d, gam_dd, p, q)


def cost(r: Rollout, cp: CostParams, dt_s: float, with_derivatives: bool = True
         ) -> tuple[float, np.ndarray | None, np.ndarray | None]:
    """J of eq. (46), dJ/dalpha of eq. (49) and the Gauss-Newton Hessian (sec. 4.2) -> (J, g (n,), H (n, n))."""
    w = np.full(r.t_s.size, dt_s)
    w[0] = w[-1] = 0.5 * dt_s                                  # trapezoid weights
    lam = np.asarray(cp.running_weights)
    lam_tf = np.asarray(cp.terminal_weights)
    res = np.concatenate([r.state, r.u], axis=1) - np.asarray(cp.running_offset)
    e_tf = r.state[-1] - np.asarray(cp.terminal_ref)
    # eq. (46)
    j = float(w @ (res * res @ lam - cp.lambda_g * r.state[:, 1])
              + e_tf @ (lam_tf * e_tf) - cp.lambda_gtf * r.state[-1, 1])
    if not with_derivatives:
        return j, None, None
    sens = np.concatenate([r.p, r.q], axis=1)                  # (N, 9, n)
    # eq. (49)
    grad = np.einsum("k,ki,kin->n", 2.0 * w, res * lam, sens) - cp.lambda_g * (w @ r.p[:, 1])
    grad += 2.0 * (lam_tf * e_tf) @ r.p[-1] - cp.lambda_gtf * r.p[-1, 1]
    # eq. (50) Hessian with the d2P/dalpha2, d2Q/dalpha2 terms neglected (Gauss-Newton)
    root = np.sqrt(2.0 * w[:, None] * lam[None, :])[:, :, None] * sens
    root = root.reshape(-1, sens.shape[-1])
    tf_root = np.sqrt(2.0 * lam_tf)[:, None] * r.p[-1]
    hess = root.T @ root + tf_root.T @ tf_root
    return j, grad, hess


def hand_design_profile(t_s: np.ndarray, hand: HandDesignParams,
                        model: Model2dParams) -> tuple[np.ndarray, np.ndarray]:
    """Hand-designed tilt theta(t) (rad) and thrust Gamma(t) (m/s^2) on ``t_s``."""
    def quintic(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
    t_f = float(t_s[-1])
    if not 0.0 <= hand.swing_start_s < t_f:
        raise ValueError(f"hand.swing_start_s must lie in [0, {t_f}), got {hand.swing_start_s}")
    th = (-hand.tilt_rad * quintic(t_s / hand.tilt_ramp_s)
          + (hand.terminal_tilt_rad + hand.tilt_rad) * quintic((t_s - hand.swing_start_s) / (t_f - hand.swing_start_s)))
    gam = np.minimum(model.g_mps2 / np.maximum(np.cos(th), 1e-3), hand.thrust_max_mps2)
    return th, gam


def fit_hand_design(basis: InputBasis, hand: HandDesignParams) -> np.ndarray:
    """Least-squares parameters (n,) of the hand design: p_a on sqrt(Gamma), then p_b on theta(t)."""
    th_h, gam_h = hand_design_profile(basis.t_s, hand, basis.model)
    a, *_ = np.linalg.lstsq(basis.phi_a[0], np.sqrt(gam_h) - basis.pa0[0], rcond=None)
    pa = basis.pa0[0] + basis.phi_a[0] @ a
    dt = basis.poly.dt_s
    # theta is linear in b once Gamma is fixed: theta = C C (Gamma Phi_b) b
    design = cumtrapz(cumtrapz((pa * pa)[:, None] * basis.phi_b, dt), dt)
    b, *_ = np.linalg.lstsq(design, th_h, rcond=None)
    return np.concatenate([a, b])


@dataclasses.dataclass(frozen=True)
class OptimisationResult:
    """Outcome of :func:`optimise`."""

    alpha: np.ndarray        # (n,) final parameters
    cost_history: tuple      # J after every accepted step, starting with the initial J
    steps_accepted: int
    steps_rejected: int


def optimise(basis: InputBasis, alpha0: np.ndarray, cp: CostParams,
             op: OptimiserParams) -> OptimisationResult:
    """Minimise eq. (46) from ``alpha0`` with damped Gauss-Newton steps (eq. 50)."""
    alpha = np.array(alpha0, dtype=float)
    dt = basis.poly.dt_s
    j, g, h = cost(rollout(basis, alpha), cp, dt)
    mu, hist, acc, rej = op.damping_init, [j], 0, 0
    for _ in range(op.iterations):
        d = np.diag(h).copy()
        d[d <= 0.0] = max(float(d.max()), 1.0) * 1e-12
        # eq. (50): delta_alpha = -eta H^-1 dJ/dalpha, with Levenberg-Marquardt damping mu diag(H)
        step = -op.eta * np.linalg.solve(h + mu * np.diag(d), g)
        j_new, _, _ = cost(rollout(basis, alpha + step), cp, dt, with_derivatives=False)
        if np.isfinite(j_new) and j_new < j:
            improvement = j - j_new
            alpha = alpha + step
            j, g, h = cost(rollout(basis, alpha), cp, dt)
            hist.append(j)
            acc += 1
            mu = max(mu / 3.0, 1e-12)
            if improvement < op.rel_tol * abs(j):
                break
        else:
            rej += 1
            mu = max(mu * 10.0, 1e-9)
            if mu > 1e12:
                break
    return OptimisationResult(alpha, tuple(hist), acc, rej)


# ----------------------------------------------------------------------------------------------
# Reference file (docs/conventions.md, "Reference trajectory file")

REFERENCE_ARRAYS = ("t_s", "position_m", "velocity_mps", "accel_mps2", "jerk_mps3", "snap_mps4",
                    "tilt_rad", "u_ff", "state2d")


@dataclasses.dataclass(frozen=True)
class ReferenceTrajectory:
    """The perching reference on a uniform grid, trajectory-relative (X = Z = 0 at t = 0), Y = 0.

    Vectors are world-frame [X, Y, Z]; ``u_ff`` = [T (m/s^2), tau_bar (rad/s^2)];
    ``state2d`` = eq. 43 state; ``meta`` = model constants, cost weights, optimiser record.
    """

    t_s: np.ndarray           # (N,)
    position_m: np.ndarray    # (N, 3)
    velocity_mps: np.ndarray  # (N, 3)
    accel_mps2: np.ndarray    # (N, 3)
    jerk_mps3: np.ndarray     # (N, 3)
    snap_mps4: np.ndarray     # (N, 3)
    tilt_rad: np.ndarray      # (N,) about -J
    u_ff: np.ndarray          # (N, 2)
    state2d: np.ndarray       # (N, 7)
    meta: dict

    def model_params(self) -> Model2dParams:
        """The model constants the reference was generated with."""
        return Model2dParams(xi_per_s=float(self.meta["xi_per_s"]),
                             gamma_per_s=float(self.meta["gamma_per_s"]),
                             g_mps2=float(self.meta["g_mps2"]))


def input_functions(basis: InputBasis, alpha: np.ndarray):
    """u_of_t(t_s) -> [T, tau_bar] (2,) evaluated analytically from the polynomials (eq. 47, eq. 4)."""
    pa, pb = basis.polynomials(alpha)
    pa_d = pa.deriv(1)
    gamma = basis.model.gamma_per_s

    def u_of_t(t_s: float) -> np.ndarray:
        a = pa(t_s)
        gam = a * a
        return np.array([gam + 2.0 * a * pa_d(t_s) / gamma, gam * pb(t_s)])
    return u_of_t


def build_reference(basis: InputBasis, alpha: np.ndarray, meta: Mapping[str, Any]) -> ReferenceTrajectory:
    """Reference arrays from the polynomials and the model (derivatives to snap analytically)."""
    r = rollout(basis, alpha)
    xi = basis.model.xi_per_s
    _, xd, _, zd, th, thd, gam = r.state.T
    gd, gdd, thdd = r.gamma_dot, r.gamma_ddot, r.u[:, 1]
    s, c = np.sin(th), np.cos(th)
    f = model2d.derivative(r.state, r.u, basis.model)
    xdd, zdd = f[:, 1], f[:, 3]
    # time derivatives of eq. (45)
    x3 = -gd * s - gam * c * thd - xi * xdd
    x4 = -gdd * s - 2.0 * gd * c * thd + gam * s * thd ** 2 - gam * c * thdd - xi * x3
    z3 = gd * c - gam * s * thd
    z4 = gdd * c - 2.0 * gd * s * thd - gam * c * thd ** 2 - gam * s * thdd
    zero = np.zeros_like(xd)

    def vec(xv: np.ndarray, zv: np.ndarray) -> np.ndarray:
        return np.stack([xv, zero, zv], axis=1)
    return ReferenceTrajectory(
        t_s=r.t_s.copy(), position_m=vec(r.state[:, 0], r.state[:, 2]), velocity_mps=vec(xd, zd),
        accel_mps2=vec(xdd, zdd), jerk_mps3=vec(x3, z3), snap_mps4=vec(x4, z4), tilt_rad=th.copy(),
        u_ff=r.u.copy(), state2d=r.state.copy(), meta=dict(meta))


def summarise(state2d: np.ndarray) -> dict:
    """Length X(t_f) - X(0) (m), terminal tilt (rad), terminal X velocity (m/s), terminal Z (m)."""
    return {"length_m": float(state2d[-1, 0] - state2d[0, 0]), "terminal_tilt_rad": float(state2d[-1, 4]),
            "terminal_x_velocity_mps": float(state2d[-1, 1]), "terminal_z_m": float(state2d[-1, 2])}


@dataclasses.dataclass(frozen=True)
class GeneratedTrajectory:
    """Output of :func:`generate`: the reference plus the hand design it started from."""

    reference: ReferenceTrajectory
    hand_state2d: np.ndarray     # (N, 7) rollout of the fitted hand design
    result: OptimisationResult


def generate(cfg: TrajectoryConfig) -> GeneratedTrajectory:
    """Fit the hand design, optimise (eq. 46-50) and build the reference; deterministic."""
    basis = InputBasis(cfg.poly, cfg.model)
    alpha0 = fit_hand_design(basis, cfg.hand)
    hand = rollout(basis, alpha0)
    res = optimise(basis, alpha0, cfg.cost, cfg.optimiser)
    a_i, b_i = basis.monomials(res.alpha)
    meta = {
        "generator_version": GENERATOR_VERSION,
        "xi_per_s": cfg.model.xi_per_s, "gamma_per_s": cfg.model.gamma_per_s, "g_mps2": cfg.model.g_mps2,
        "poly": dataclasses.asdict(cfg.poly), "hand_design": dataclasses.asdict(cfg.hand),
        "cost": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg.cost).items()},
        "cost_order_running": list(RUN_NAMES),
        "optimiser": dataclasses.asdict(cfg.optimiser),
        "optimiser_steps_accepted": res.steps_accepted, "optimiser_steps_rejected": res.steps_rejected,
        "cost_initial": res.cost_history[0], "cost_final": res.cost_history[-1],
        "a_i_monomial_si": a_i, "b_i_monomial_si": b_i,
        "hand_design_summary": summarise(hand.state), "summary": summarise(rollout(basis, res.alpha).state),
    }
    return GeneratedTrajectory(build_reference(basis, res.alpha, meta), hand.state, res)


def save_reference(path: str, ref: ReferenceTrajectory) -> str:
    """Write ``ref`` as .npz (byte-reproducible, atomic); returns the file's sha256 hex digest."""
    from bee_ilc.ilc_state import write_npz_atomic
    arrays = {k: np.ascontiguousarray(getattr(ref, k), dtype=float) for k in REFERENCE_ARRAYS}
    arrays["meta"] = np.array(json.dumps(ref.meta, sort_keys=True))
    return write_npz_atomic(path, arrays)


def load_reference(path: str) -> ReferenceTrajectory:
    """Read and validate a reference .npz (no pickle)."""
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in REFERENCE_ARRAYS + ("meta",) if k not in z.files]
        if missing:
            raise ValueError(f"reference file {path!r} lacks arrays {missing}")
        data = {k: np.array(z[k], dtype=float) for k in REFERENCE_ARRAYS}
        meta = json.loads(str(z["meta"]))
    n = data["t_s"].shape[0]
    shapes = {"t_s": (n,), "tilt_rad": (n,), "u_ff": (n, 2), "state2d": (n, 7)}
    for k in REFERENCE_ARRAYS:
        want = shapes.get(k, (n, 3))
        if data[k].shape != want:
            raise ValueError(f"reference file {path!r}: {k} has shape {data[k].shape}, expected {want}")
    return ReferenceTrajectory(meta=meta, **data)
