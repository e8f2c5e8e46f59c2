"""Single-loop adaptive tracking controller (paper section 3, eq. 5-42).

Model (eq. 1, 2, 19, 20): J w_dot = tau_c - tau_o - w x J w, R_dot = R [w x],
r_ddot = Gamma (k + eps_i i - eps_j j) + (0, 0, -g), Gamma_dot = gamma (T_c - T_o - Gamma).
Unknowns a = [T_o, eps_i, eps_j] and tau_o; estimation errors are x_tilde = x_hat - x.

Altitude law eq. (8)-(11), (21)-(25); tracking law eq. (13)-(18), (26)-(32); predictor
eq. (33)-(35); adaptive laws eq. (36)-(41); optional heading eq. (42). Every step
(dt ~ 1e-4 s) runs the continuous laws; estimates and filters are integrated with
plain-float Euler / zero-order-hold steps.

Choices where the paper is terse (see also the parameter docs):

* derivatives: d/dt Z_r_ddot (eq. 11) from the reference jerk and the estimated
  acceleration and velocity; d/dt r_r^(3) by eq. (28) from the reference snap, r_hat^(3)
  (eq. 26), acceleration and velocity; e_hat_dot from the adaptive law of this step;
  omega_k_dot from the estimator (filtered derivative) or the model;
  Gamma_dot = gamma (T_c - f_gamma(T_c)) (model; noise-free, exact in the nominal model).
* Gamma: the projection (r_ddot - g).k (exact under eq. 19 whatever eps) or the norm
  |r_ddot - g| of the eq. (11) text (parameter ``gamma_measurement``).
* eq. (23)-(24): the exact inverse 1/(R33 + eps_i R31 - eps_j R32) by default (the printed
  first-order expansion on request); eq. (25)'s regressor uses the same factor times
  (mu + K_Gamma S_Gamma) (the print keeps mu only, a second-order difference).
* eq. (27)-(32): the Gamma_dot terms the paper neglects are kept in tau_c and in Y_tau
  (``gamma_dot_terms``), which makes eq. (31) exact for S_tau_hat as defined by eq. (27)
  without its last term. (That term, which the paper also drops, means S_tau_hat = 0 leaves
  e ~ eps Gamma_dot: ~0.1 mm on figure 9 with eps = 0.08.)
* eq. (34): the eps columns use Gamma_hat = f_gamma(T_c) - T_o_hat (the print uses
  f_alpha(T_c)); this removes the O(eps T_o) bias of eq. (33) at convergence. The
  smoothing filter f_alpha has its own corner ``alpha_per_s``; Gamma = f_gamma(T_c - T_o)
  uses the thrust constant gamma.
* eq. (40): Sigma must pair T_o with eps_i and eps_j to cancel the cross term
  gamma S_Gamma T_o_tilde (-R31 eps_i_tilde + R32 eps_j_tilde) of eq. (25)/(37); the print
  puts the R32 entries at (2,3)/(3,2) (a typo); here they sit at (1,3)/(3,1).
* eq. (42): tau_c gains -J_k lambda_h theta_h_dot and the q x J w terms of the full
  derivation (the print abbreviates them).
* ``ControlOutput.lyapunov_v`` is the measurable part of eq. (36); the parameter-error terms
  need the true values (:func:`lyapunov_v`, for simulation and tests).
* Guards: an invalid estimate, non-finite input or output returns zero thrust and torque with
  ``abort_reason``; the state is then not advanced (the flight manager latches the abort).

The law is one kernel (:func:`track_kernel`, bee_common.jit: numba-compiled, interpreted with
``BEE_JIT=0``) on a float64 state array and a parameter array packed once; it reads the estimate,
reference and feedforward from a sample row (layout R_*) and writes its output into the same row.
:class:`AdaptiveTrackingController` holds the arrays; the flight manager's block loop calls the same
kernel on the same arrays.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from bee_control.estimator import E_N, Estimate, estimate_to_row
from bee_control.reference import RS_N, Feedforward2D, ReferenceSample, reference_to_row
from bee_common import jit
from bee_common.schema import param

Vec3 = tuple[float, float, float]
_ZERO3: Vec3 = (0.0, 0.0, 0.0)

# saturation / guard bits of ControlOutput.saturation_flags
SAT_THRUST_MAX = 1
SAT_THRUST_MIN = 2
SAT_TORQUE = 4
SAT_GAMMA_FLOOR = 8
SAT_R33_FLOOR = 16
SAT_ESTIMATE_BOUND = 32

# ---- the sample row: estimate (bee_control.estimator E_*), reference (bee_control.reference RS_*:
# position, velocity, acceleration, jerk, snap, its time), feedforward, controller output
R_EST = 0
R_REF = R_EST + E_N
R_FF = R_REF + RS_N          # [has feedforward, d_thrust, d_tau_bar]
R_OUT = R_FF + 3
O_THRUST_N = R_OUT           # thrust [N]
O_TORQUE = R_OUT + 1         # 3 torques [N m]
O_T_C = R_OUT + 4
O_S_GAMMA = R_OUT + 5
O_S_TAU = R_OUT + 6          # 3
O_V = R_OUT + 9
O_FLAGS = R_OUT + 10
O_EST = R_OUT + 11           # estimates after the step: T_o, eps_i, eps_j, tau_o (3)
R_N = R_OUT + 17
# ---- controller state array
C_A = 0          # T_o, eps_i, eps_j
C_TAU = 3        # tau_o
C_T_PREV = 6
C_HAS_PREV = 7
C_T_START = 8
C_F_THRUST = 9
C_Y_ON = 10      # filters started
C_Y = 11         # 24 states of the four f_alpha^2 filters
C_DTC = 35       # dt cache: dt, 1 - exp(-alpha dt), 1 - exp(-gamma dt)
C_N = 38
# ---- parameter array (packed once from TrackingParams)
K_G, K_GAMMA, K_J, K_KG, K_BL1, K_BL2, K_L1, K_L2, K_L3 = 0, 1, 2, 5, 6, 7, 8, 9, 10
K_KT, K_UPS, K_DL, K_PS, K_TMAX, K_TM, K_GMIN = 11, 14, 17, 20, 23, 24, 27
K_PROJ, K_R33MIN, K_EXACT, K_GDOT, K_YAWEST, K_MAXDT, K_MASS = 28, 29, 30, 31, 32, 33, 34
K_HEAD, K_LH, K_HRAD, K_ALPHA, K_WARM, K_FREEZE, K_BND = 35, 36, 37, 38, 39, 40, 41
K_N = 47
# ---- codes of track_kernel
TRACK_OK = 0
TRACK_INVALID = 1
TRACK_T_NONFINITE = 2
TRACK_BACKWARDS = 3
TRACK_NONFINITE = 4


@dataclasses.dataclass(frozen=True)
class TrackingParams:
    """Parameters of :class:`AdaptiveTrackingController` (YAML group ``tracking``)."""
    mass_kg: float = param(1.0e-4, 1e-6, 1e-2, "kg",
                           "nominal mass: 100 mg perching robot with shims (sec. 5.5)")
    inertia_kgm2: tuple = param((2.0e-9, 2.0e-9, 0.6e-9), 1e-12, 1e-6, "kg m^2",
                                "J_i, J_j, J_k of the shimmed robot (robot-parameters.md, E)")
    gravity_mps2: float = param(9.81, 9.0, 10.0, "m/s^2", "g")
    gamma_per_s: float = param(150.0, 1.0, 1e4, "1/s",
                               "thrust constant (eq. 4); nominal 100, the true envelope "
                               "lag is ~6-7 ms so ~150")
    k_gamma_per_s: float = param(80.0, 0.0, 1e4, "1/s",
                                 "K_Gamma (eq. 11): S_Gamma decays in 12.5 ms, ~2x slower than "
                                 "the thrust lag, 4x faster than the altitude poles")
    big_lambda_1_per_s: float = param(40.0, 0.0, 1e4, "1/s",
                                      "Lambda_1 (eq. 8): altitude double pole at 20 rad/s")
    big_lambda_2_per_s2: float = param(400.0, 0.0, 1e6, "1/s^2", "Lambda_2 (eq. 8)")
    lambda_1_per_s: float = param(8.5, 0.0, 1e4, "1/s", "lambda_1 (eq. 13, sec. 6.1)")
    lambda_2_per_s2: float = param(200.0, 0.0, 1e6, "1/s^2", "lambda_2 (eq. 13, sec. 6.1)")
    lambda_3_per_s3: float = param(1150.0, 0.0, 1e8, "1/s^3", "lambda_3 (eq. 13, sec. 6.1)")
    k_tau_kgm2ps: tuple = param((70e-9, 70e-9, 20e-9), 0.0, 1e-3, "kg m^2/s",
                                "K_tau (eq. 30): 70e-9 (sec. 6.1) on pitch/roll; yaw scaled "
                                "to J_k for the same 35 1/s rate decay")
    upsilon: tuple = param((3e-3, 1e-2, 1e-2), 0.0, 1e6, "",
                           "Upsilon (eq. 39), adaptive gain for [T_o, eps_i, eps_j]")
    psi: tuple = param((7.0e-8, 7.0e-8, 2.0e-8), 0.0, 1.0, "N m s / rad",
                       "Psi (eq. 38): Psi/K_tau = 1 1/s torque-offset adaptation, 6x "
                       "below the slowest lateral pole")
    delta: tuple = param((700.0, 100.0, 100.0), 0.0, 1e8, "",
                         "Delta (eq. 39): predictor rates Upsilon*Delta = 2.1, 1, 1 1/s")
    alpha_per_s: float = param(20.0, 0.1, 1e4, "1/s",
                               "f_alpha corner of the predictor (eq. 34), well below the 100 "
                               "rad/s estimator bandwidth, above the adaptation rates")
    predictor_warmup_s: float = param(0.25, 0.0, 10.0, "s",
                                      "predictor term off until the f_alpha^2 filters, "
                                      "started from a steady-state guess, have settled (5/alpha)")
    t_o_bounds_mps2: tuple = param((-4.0, 4.0), -50.0, 50.0, "m/s^2",
                                   "projection bounds of T_o_hat")
    eps_bound_rad: float = param(0.3, 0.0, 1.0, "rad", "projection bound |eps_hat| (sec. 6.1 ~0.2)")
    tau_o_bound_n_m: tuple = param((2.0e-6, 2.0e-6, 1.0e-6), 0.0, 1e-3, "N m",
                                  "projection bound |tau_o_hat| (offsets ~1 uNm, sec. 6.1)")
    gamma_min_mps2: float = param(2.0, 1e-3, 50.0, "m/s^2", "floor of the measured Gamma")
    r33_min: float = param(0.2, 1e-3, 1.0, "", "floor of R33 (and of R33+eps terms) in eq. 23")
    thrust_max_mps2: float = param(18.0, 0.0, 100.0, "m/s^2",
                                   "max commanded normalised thrust (~1.8 g, sec. 2.1 / C)")
    torque_max_n_m: tuple = param((1.0e-6, 1.0e-6, 0.5e-6), 0.0, 1e-3, "N m",
                                 "per-axis torque limit (~1 uNm, sec. 6.1)")
    exact_thrust_inverse: bool = param(True, doc="eq. 23 with the exact inverse; False: eq. 24")
    gamma_dot_terms: bool = param(True, doc="keep the Gamma_dot terms of eq. 26-30")
    gamma_measurement: str = param("projection", doc="'projection' (r_ddot-g).k or 'norm'")
    yaw_accel_from_estimate: bool = param(True, doc="omega_k_dot from the estimator, else model")
    heading_control: bool = param(False, doc="eq. 42 heading term")
    lambda_h_per_s: float = param(2.0, 0.0, 100.0, "1/s", "lambda_h (eq. 42)")
    heading_rad: float = param(0.0, -math.pi, math.pi, "rad", "heading of I_h about K")
    freeze_adaptation_on_saturation: bool = param(
        True, doc="hold the estimates while thrust or torque saturate (anti wind-up)")
    max_dt_s: float = param(0.01, 1e-6, 1.0, "s", "longer steps are integrated as this long")

    def validate(self) -> None:
        if self.gamma_measurement not in ("projection", "norm"):
            raise ValueError(f"parameter 'gamma_measurement' must be 'projection' or 'norm', "
                             f"got {self.gamma_measurement!r}")
        lo, hi = self.t_o_bounds_mps2
        if lo > hi:
            raise ValueError("parameter 't_o_bounds_mps2' must be (lo, hi) with lo <= hi")

    def __post_init__(self) -> None:
        self.validate()


@dataclasses.dataclass(frozen=True, slots=True)
class AdaptiveEstimates:
    """Estimates of the unknowns (section 3.3): thrust offset T_o [m/s^2], thrust
    misalignment eps_i, eps_j [rad] and body torque offsets tau_o [N m]."""
    t_o_mps2: float = 0.0
    eps_i: float = 0.0
    eps_j: float = 0.0
    tau_o_n_m: Vec3 = _ZERO3


@dataclasses.dataclass(frozen=True, slots=True)
class ControlOutput:
    """One control step. Thrust as a force with the nominal mass and as the normalised
    T_c; torques in the body frame; composite variables; the measurable part of eq. (36)
    (``lyapunov_v`` = S_Gamma^2/2 + S_tau^T J S_tau/2, see :func:`lyapunov_v`)."""
    thrust_n: float
    torque_n_m: Vec3
    thrust_norm_mps2: float
    s_gamma: float
    s_tau: Vec3
    lyapunov_v: float
    estimates: AdaptiveEstimates
    abort_reason: str = ""
    saturation_flags: int = 0


def zero_output(estimates: AdaptiveEstimates, reason: str) -> ControlOutput:
    """Zero thrust and torque with an abort reason."""
    return ControlOutput(0.0, _ZERO3, 0.0, 0.0, _ZERO3, 0.0, estimates, reason, 0)


def lyapunov_v(s_gamma: float, s_tau: Vec3, inertia_kgm2: Vec3, estimates: AdaptiveEstimates,
               truth: AdaptiveEstimates, upsilon: Vec3, psi: Vec3) -> float:
    """Eq. (36): V = S_G^2/2 + S^T J S/2 + a~^T U^-1 a~/2 + tau~^T Psi^-1 tau~/2 (needs truth)."""
    a_t = (estimates.t_o_mps2 - truth.t_o_mps2, estimates.eps_i - truth.eps_i,
           estimates.eps_j - truth.eps_j)
    t_t = [e - t for e, t in zip(estimates.tau_o_n_m, truth.tau_o_n_m)]
    v = 0.5 * s_gamma * s_gamma + 0.5 * sum(j * s * s for j, s in zip(inertia_kgm2, s_tau))
    v += 0.5 * sum(x * x / u for x, u in zip(a_t, upsilon) if u > 0.0)
    v += 0.5 * sum(x * x / p for x, p in zip(t_t, psi) if p > 0.0)
    return v


# ----------------------------------------------------------------------------------------
# equation groups (plain floats)
# ----------------------------------------------------------------------------------------
@jit.kernel
def altitude_composite(z: float, zd: float, zdd: float, ref_z: tuple[float, float, float, float],
                       lam1: float, lam2: float) -> tuple[float, float]:
    """Eq. (8) and d/dt Z_r_ddot of eq. (11): returns (S_Gamma, dZr_ddot/dt).
    ``ref_z`` = (Z_d, Z_d_dot, Z_d_ddot, Z_d^(3))."""
    e0, e1, e2 = z - ref_z[0], zd - ref_z[1], zdd - ref_z[2]
    # eq. (8): S_Gamma = (Z_ddot - Z_d_ddot) + Lambda_1 (Z_dot - Z_d_dot) + Lambda_2 (Z - Z_d)
    s = e2 + lam1 * e1 + lam2 * e0
    # d/dt Z_r_ddot, Z_r_ddot = Z_d_ddot - Lambda_1 e_dot - Lambda_2 e
    return s, ref_z[3] - lam1 * e2 - lam2 * e1


@jit.kernel
def thrust_command(gam: float, r: tuple, w: Vec3, eps_i: float, eps_j: float, t_o: float,
                   s_gamma: float, dzr: float, gamma: float, k_gamma: float, r33_min: float,
                   exact: bool) -> tuple[float, float, float, int]:
    """Eq. (22)-(24): returns (T_c, mu, inverse factor, flags)."""
    r31, r32, r33 = r[6], r[7], r[8]
    wi, wj, wk = w
    # eq. (22)
    mu = (gam * eps_i * (-r33 * wj + r32 * wk) + gam * eps_j * (-r33 * wi + r31 * wk)
          + gam * (-r32 * wi + r31 * wj) - dzr)
    flags = 0
    if exact:
        c = r33 + eps_i * r31 - eps_j * r32
        if c < r33_min:
            c, flags = r33_min, SAT_R33_FLOOR
        inv = 1.0 / c
    else:
        # eq. (24): first-order expansion of 1 / (R33 + eps_i R31 - eps_j R32)
        r33f = r33
        if r33f < r33_min:
            r33f, flags = r33_min, SAT_R33_FLOOR
        inv = (1.0 - eps_i * r31 / r33f + eps_j * r32 / r33f) / r33f
    # eq. (23): T_c = T_o_hat + Gamma - gamma^-1 (...) (mu + K_Gamma S_Gamma)
    return t_o + gam - inv * (mu + k_gamma * s_gamma) / gamma, mu, inv, flags


@jit.kernel
def altitude_regressor(gam: float, r: tuple, w: Vec3, eps_i: float, eps_j: float, mu: float,
                       inv: float, s_gamma: float, gamma: float, k_gamma: float) -> Vec3:
    """Eq. (25): Y_Gamma with S_Gamma_dot = -K_Gamma S_Gamma + Y_Gamma^T a~ + ..."""
    r31, r32, r33 = r[6], r[7], r[8]
    wi, wj, wk = w
    m = inv * (mu + k_gamma * s_gamma)
    return (gamma * (r33 + r31 * eps_i - r32 * eps_j),
            gam * r33 * wj - gam * r32 * wk + r31 * m,
            gam * r33 * wi - gam * r31 * wk - r32 * m)


@jit.kernel
def reference_jerk(e0: Vec3, e1: Vec3, e2: Vec3, jd: Vec3, l1: float, l2: float,
                   l3: float) -> Vec3:
    """Eq. (13): r_r^(3) = r_d^(3) - lambda_1 e_ddot - lambda_2 e_dot - lambda_3 e."""
    return (jd[0] - l1 * e2[0] - l2 * e1[0] - l3 * e0[0],
            jd[1] - l1 * e2[1] - l2 * e1[1] - l3 * e0[1],
            jd[2] - l1 * e2[2] - l2 * e1[2] - l3 * e0[2])


@jit.kernel
def estimated_jerk(gam: float, gam_dot: float, r: tuple, w: Vec3, eps_i: float,
                   eps_j: float) -> Vec3:
    """Eq. (26): r_hat^(3) = Gamma d/dt(k + e_i i - e_j j) + Gamma_dot (k + e_i i - e_j j)."""
    wi, wj, wk = w
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = r
    # eq. (2): i_dot = w_k j - w_j k, j_dot = w_i k - w_k i, k_dot = w_j i - w_i j, so
    # k_dot + e_i i_dot - e_j j_dot = (w_j + e_j w_k) i + (e_i w_k - w_i) j - (e_i w_j + e_j w_i) k
    ci = gam * (wj + eps_j * wk) + gam_dot * eps_i
    cj = gam * (eps_i * wk - wi) - gam_dot * eps_j
    ck = gam_dot - gam * (eps_i * wj + eps_j * wi)
    return (ci * r11 + cj * r12 + ck * r13, ci * r21 + cj * r22 + ck * r23,
            ci * r31 + cj * r32 + ck * r33)


@jit.kernel
def reference_jerk_rate(snap_d: Vec3, r3_hat: Vec3, jd: Vec3, e2: Vec3, e1: Vec3, l1: float,
                        l2: float, l3: float) -> Vec3:
    """Eq. (28): d/dt r_r^(3) with r^(3) replaced by r_hat^(3) (no unknowns)."""
    return (snap_d[0] - l1 * (r3_hat[0] - jd[0]) - l2 * e2[0] - l3 * e1[0],
            snap_d[1] - l1 * (r3_hat[1] - jd[1]) - l2 * e2[1] - l3 * e1[1],
            snap_d[2] - l1 * (r3_hat[2] - jd[2]) - l2 * e2[2] - l3 * e1[2])


@jit.kernel
def heading_error(r: tuple, w: Vec3, heading_rad: float) -> tuple[float, float]:
    """Eq. (42): theta_h (heading of i in the I-J plane minus that of I_h, about +K) and its
    rate from R_dot = R [w x]."""
    r11, r12, r13, r21, r22, r23 = r[0], r[1], r[2], r[3], r[4], r[5]
    wj, wk = w[1], w[2]
    th = math.atan2(r21, r11) - heading_rad
    th = (th + math.pi) % (2.0 * math.pi) - math.pi
    n2 = r11 * r11 + r21 * r21
    if n2 < 1e-6:
        return th, 0.0
    dr11 = r12 * wk - r13 * wj
    dr21 = r22 * wk - r23 * wj
    return th, (r11 * dr21 - r21 * dr11) / n2


@jit.kernel
def _filter2_step(y, x, c, base):
    """Eq. (34)'s f_alpha^2 on a 3-vector: two cascaded first-order lags, zero-order-hold
    step with factor ``c`` = 1 - exp(-alpha dt); states y[base:base+6]; returns the output."""
    a = y[base] + c * (x[0] - y[base])
    b = y[base + 1] + c * (x[1] - y[base + 1])
    d = y[base + 2] + c * (x[2] - y[base + 2])
    e = y[base + 3] + c * (a - y[base + 3])
    f = y[base + 4] + c * (b - y[base + 4])
    h = y[base + 5] + c * (d - y[base + 5])
    y[base], y[base + 1], y[base + 2], y[base + 3], y[base + 4], y[base + 5] = a, b, d, e, f, h
    return (e, f, h)


@jit.kernel
def _solve3(c1, c2, c3, b):
    """Solve [c1 c2 c3] x = b (columns) by Cramer's rule; (False, ...) when singular."""
    a11, a21, a31 = c1
    a12, a22, a32 = c2
    a13, a23, a33 = c3
    m1 = a22 * a33 - a23 * a32
    m2 = a21 * a33 - a23 * a31
    m3 = a21 * a32 - a22 * a31
    det = a11 * m1 - a12 * m2 + a13 * m3
    if abs(det) < 1e-9:
        return False, 0.0, 0.0, 0.0
    b1, b2, b3 = b
    x1 = (b1 * m1 - a12 * (b2 * a33 - a23 * b3) + a13 * (b2 * a32 - a22 * b3)) / det
    x2 = (a11 * (b2 * a33 - a23 * b3) - b1 * m2 + a13 * (a21 * b3 - b2 * a31)) / det
    x3 = (a11 * (a22 * b3 - b2 * a32) - a12 * (a21 * b3 - b2 * a31) + b1 * m3) / det
    return True, x1, x2, x3


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class AdaptiveTrackingController:
    """The single-loop adaptive tracking controller (figure 5)."""

    def __init__(self, params: TrackingParams | None = None,
                 initial: AdaptiveEstimates | None = None) -> None:
        self.params = params or TrackingParams()
        p = self.params
        self._p = np.array(
            (p.gravity_mps2, p.gamma_per_s, *p.inertia_kgm2, p.k_gamma_per_s, p.big_lambda_1_per_s,
             p.big_lambda_2_per_s2, p.lambda_1_per_s, p.lambda_2_per_s2, p.lambda_3_per_s3,
             *p.k_tau_kgm2ps, *p.upsilon, *p.delta, *p.psi, p.thrust_max_mps2, *p.torque_max_n_m,
             p.gamma_min_mps2, float(p.gamma_measurement == "projection"), p.r33_min,
             float(p.exact_thrust_inverse), float(p.gamma_dot_terms), float(p.yaw_accel_from_estimate),
             p.max_dt_s, p.mass_kg, float(p.heading_control), p.lambda_h_per_s, p.heading_rad,
             p.alpha_per_s, p.predictor_warmup_s, float(p.freeze_adaptation_on_saturation),
             p.t_o_bounds_mps2[0], p.t_o_bounds_mps2[1], p.eps_bound_rad, *p.tau_o_bound_n_m),
            dtype=np.float64)
        assert self._p.size == K_N
        self._s = np.zeros(C_N)
        self._row = np.zeros(R_N)
        self.reset(initial)

    def reset(self, initial: AdaptiveEstimates | None = None) -> None:
        """Restart the filters; estimates from ``initial`` (or zeros), clipped to the bounds."""
        p = self.params
        e = initial or AdaptiveEstimates()
        vals = (e.t_o_mps2, e.eps_i, e.eps_j) + tuple(e.tau_o_n_m)
        if len(e.tau_o_n_m) != 3 or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"initial estimates must be finite with 3 torques, got {e!r}")
        eb = p.eps_bound_rad
        s = self._s
        s[:] = 0.0
        s[C_A:C_A + 3] = (_clip(e.t_o_mps2, *p.t_o_bounds_mps2), _clip(e.eps_i, -eb, eb),
                          _clip(e.eps_j, -eb, eb))
        s[C_TAU:C_TAU + 3] = tuple(_clip(t, -b, b) for t, b in zip(e.tau_o_n_m, p.tau_o_bound_n_m))
        s[C_DTC] = -1.0

    @property
    def estimates(self) -> AdaptiveEstimates:
        """Current estimates (those the next step will use)."""
        v = self._s[C_A:C_A + 6].tolist()
        return AdaptiveEstimates(v[0], v[1], v[2], (v[3], v[4], v[5]))

    # ------------------------------------------------------------------------------------
    def update(self, t_s: float, est: Estimate, ref: ReferenceSample,
               ff: Feedforward2D | None = None) -> ControlOutput:
        """One control step at ``t_s`` [s]; never returns non-finite numbers (abort instead).

        ``est``: state estimate; ``ref``: reference sample (world frame, with derivatives up
        to snap); ``ff``: optional ILC feedforward (section 4.5).
        """
        return update_on_row(self, track_kernel, t_s, est, ref, ff)

    @staticmethod
    def abort_reason(code: int, t_s: float, est: Estimate, ref: ReferenceSample,
                     ff: Feedforward2D | None) -> str:
        """The text of a non-OK code of :func:`track_kernel`."""
        if code == TRACK_INVALID:
            return "estimate not valid"
        if code == TRACK_T_NONFINITE:
            return "non-finite input: t_s"
        if code == TRACK_BACKWARDS:
            return "time went backwards"
        return check_inputs(t_s, est, ref, ff) or "non-finite control output"


def output_from_row(v: list) -> ControlOutput:
    """The :class:`ControlOutput` of a sample row (a list of floats) after an OK step."""
    e = v[O_EST:O_EST + 6]
    return ControlOutput(v[O_THRUST_N], (v[O_TORQUE], v[O_TORQUE + 1], v[O_TORQUE + 2]), v[O_T_C],
                         v[O_S_GAMMA], (v[O_S_TAU], v[O_S_TAU + 1], v[O_S_TAU + 2]), v[O_V],
                         AdaptiveEstimates(e[0], e[1], e[2], (e[3], e[4], e[5])), "", int(v[O_FLAGS]))


@jit.kernel
def track_kernel(c, k, t_s, row):
    """One step of the law at ``t_s`` [s]: state ``c`` (C_*), parameters ``k`` (K_*), inputs and
    output in the sample ``row`` (R_*). Returns a TRACK_* code; the state is not advanced unless
    TRACK_OK (after TRACK_NONFINITE the filters restart)."""
    if row[R_EST + 29] == 0.0:     # E_VALID
        return TRACK_INVALID
    if not math.isfinite(t_s):
        return TRACK_T_NONFINITE
    has_prev = c[C_HAS_PREV] != 0.0
    t_prev = c[C_T_PREV]
    if has_prev and t_s < t_prev:
        return TRACK_BACKWARDS
    g, gamma = k[K_G], k[K_GAMMA]
    ji, jj, jk = k[K_J], k[K_J + 1], k[K_J + 2]
    k_g, big_l1, big_l2 = k[K_KG], k[K_BL1], k[K_BL2]
    l1, l2, l3 = k[K_L1], k[K_L2], k[K_L3]
    t_max, gam_min = k[K_TMAX], k[K_GMIN]
    r33_min, exact = k[K_R33MIN], k[K_EXACT] != 0.0
    gdot_on, yaw_est = k[K_GDOT] != 0.0, k[K_YAWEST] != 0.0
    max_dt, mass = k[K_MAXDT], k[K_MASS]
    o = R_EST
    r = (row[o + 9], row[o + 10], row[o + 11], row[o + 12], row[o + 13], row[o + 14],
         row[o + 15], row[o + 16], row[o + 17])
    w = (row[o + 22], row[o + 23], row[o + 24])
    wi, wj, wk = w
    pos = (row[o], row[o + 1], row[o + 2])
    vel = (row[o + 3], row[o + 4], row[o + 5])
    acc = (row[o + 6], row[o + 7], row[o + 8])
    t_o, eps_i, eps_j = c[C_A], c[C_A + 1], c[C_A + 2]
    flags = 0

    # measured normalised thrust (eq. 11 text)
    ax, ay, az = acc[0], acc[1], acc[2] + g
    if k[K_PROJ] != 0.0:
        gam = r[2] * ax + r[5] * ay + r[8] * az
    else:
        gam = math.sqrt(ax * ax + ay * ay + az * az)
    if gam < gam_min:
        gam, flags = gam_min, SAT_GAMMA_FLOOR
    if not has_prev:
        t_start = t_s
        f_thr = t_o + gam
        dt = 0.0
    else:
        t_start = c[C_T_START]
        f_thr = c[C_F_THRUST]
        dt = t_s - t_prev
        if dt > max_dt:
            dt = max_dt

    # ---- altitude: eq. (8), (11), (22)-(25)
    q0 = R_REF
    rp = (row[q0], row[q0 + 1], row[q0 + 2])
    rv = (row[q0 + 3], row[q0 + 4], row[q0 + 5])
    ra = (row[q0 + 6], row[q0 + 7], row[q0 + 8])
    rj = (row[q0 + 9], row[q0 + 10], row[q0 + 11])
    rs = (row[q0 + 12], row[q0 + 13], row[q0 + 14])
    s_g, dzr = altitude_composite(pos[2], vel[2], acc[2], (rp[2], rv[2], ra[2], rj[2]),
                                  big_l1, big_l2)
    t_c_raw, mu, inv, fl = thrust_command(gam, r, w, eps_i, eps_j, t_o, s_g, dzr, gamma,
                                          k_g, r33_min, exact)
    flags |= fl
    has_ff = row[R_FF] != 0.0
    if has_ff:
        t_c_raw += row[R_FF + 1]
    t_c = t_c_raw
    if t_c > t_max:
        t_c, flags = t_max, flags | SAT_THRUST_MAX
    elif t_c < 0.0:
        t_c, flags = 0.0, flags | SAT_THRUST_MIN
    y_g = altitude_regressor(gam, r, w, eps_i, eps_j, mu, inv, s_g, gamma, k_g)

    # ---- tracking: eq. (13), (26)-(28)
    e1 = (vel[0] - rv[0], vel[1] - rv[1], vel[2] - rv[2])
    e2 = (acc[0] - ra[0], acc[1] - ra[1], acc[2] - ra[2])
    rr3 = reference_jerk((pos[0] - rp[0], pos[1] - rp[1], pos[2] - rp[2]), e1, e2, rj,
                         l1, l2, l3)
    gdot = gamma * (t_c - f_thr) if (gdot_on and not flags & SAT_GAMMA_FLOOR) else 0.0
    r3h = estimated_jerk(gam, gdot, r, w, eps_i, eps_j)
    drr3 = reference_jerk_rate(rs, r3h, rj, e2, e1, l1, l2, l3)
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = r
    rr_i = rr3[0] * r11 + rr3[1] * r21 + rr3[2] * r31
    rr_j = rr3[0] * r12 + rr3[1] * r22 + rr3[2] * r32
    ginv = 1.0 / gam
    # eq. (27) without the Gamma_dot/Gamma term the paper neglects; q = S_tau_hat - omega
    q1 = rr_j * ginv - eps_i * wk
    q2 = -rr_i * ginv + eps_j * wk
    q3 = 0.0
    dq3 = 0.0
    if k[K_HEAD] != 0.0:
        lh = k[K_LH]
        th, thd = heading_error(r, w, k[K_HRAD])
        q3, dq3 = lh * th, lh * thd
    s1, s2, s3 = wi + q1, wj + q2, wk + q3

    # ---- predictor eq. (33)-(35)
    if abs(dt - c[C_DTC]) > 1e-12:
        c[C_DTC] = dt
        c[C_DTC + 1] = -math.expm1(-k[K_ALPHA] * dt)
        c[C_DTC + 2] = -math.expm1(-gamma * dt)
    ca = c[C_DTC + 1]
    cg = c[C_DTC + 2]
    gam_hat = f_thr - t_o
    u_lhs = (acc[0] - f_thr * r13, acc[1] - f_thr * r23, acc[2] + g - f_thr * r33)
    k_ax = (r13, r23, r33)
    c_i = (-gam_hat * r11, -gam_hat * r21, -gam_hat * r31)
    c_j = (gam_hat * r12, gam_hat * r22, gam_hat * r32)
    # the filters: states c[C_Y:C_Y + 24], advanced in place (restarted below when not finite)
    y = c[C_Y:C_Y + 24]
    if c[C_Y_ON] == 0.0:  # start the filters at the steady state of the current inputs
        for i in range(3):
            y[i] = y[3 + i] = u_lhs[i]
            y[6 + i] = y[9 + i] = k_ax[i]
            y[12 + i] = y[15 + i] = c_i[i]
            y[18 + i] = y[21 + i] = c_j[i]
    # eq. (34): f^2(r_ddot - f(T_c) k - g) = -W a,  W = f^2([k, -Gamma i, Gamma j])
    yl = _filter2_step(y, u_lhs, ca, 0)
    w1 = _filter2_step(y, k_ax, ca, 6)
    w2 = _filter2_step(y, c_i, ca, 12)
    w3 = _filter2_step(y, c_j, ca, 18)
    # eq. (35): epsilon = f^2(...) + W a_hat = W a~
    eps_v = (yl[0] + w1[0] * t_o + w2[0] * eps_i + w3[0] * eps_j,
             yl[1] + w1[1] * t_o + w2[1] * eps_i + w3[1] * eps_j,
             yl[2] + w1[2] * t_o + w2[2] * eps_i + w3[2] * eps_j)

    # ---- adaptive laws eq. (38)-(41)
    # eq. (32): Y_tau = lambda_1 [[0, J_i w_k, -J_i Gd/G], [0, -J_j Gd/G, -J_j w_k], 0]
    # (the Gamma_dot/Gamma entries come from the Gamma_dot (e_i i - e_j j) part of
    # eq. 26 that the print neglects; zero with gamma_dot_terms off)
    ups0, ups1, ups2 = k[K_UPS], k[K_UPS + 1], k[K_UPS + 2]
    gr = gdot * ginv
    yt1, yt2 = l1 * ji * s1, l1 * jj * s2
    da0 = -ups0 * y_g[0] * s_g
    da1 = -ups1 * (y_g[1] * s_g + yt1 * wk - yt2 * gr)
    da2 = -ups2 * (y_g[2] * s_g - yt1 * gr - yt2 * wk)
    if t_s - t_start >= k[K_WARM]:
        ok, p0, p1, p2 = _solve3(w1, w2, w3, eps_v)  # (W^T W)^-1 W^T eps = W^-1 eps (W is 3x3)
        if ok:
            # eq. (39)-(40): - Upsilon (Delta + Sigma S_Gamma) a~ with
            # Sigma = gamma/2 [[0,-R31,R32],[-R31,0,0],[R32,0,0]]
            hs = 0.5 * gamma * s_g
            da0 -= ups0 * (k[K_DL] * p0 + hs * (-r31 * p1 + r32 * p2))
            da1 -= ups1 * (k[K_DL + 1] * p1 - hs * r31 * p0)
            da2 -= ups2 * (k[K_DL + 2] * p2 + hs * r32 * p0)
    # eq. (38): tau_o_hat_dot = -Psi S_tau_hat
    dt0, dt1, dt2 = -k[K_PS] * s1, -k[K_PS + 1] * s2, -k[K_PS + 2] * s3

    # ---- torque: eq. (30) (+ eq. 42 and the ILC term of section 4.5)
    kt0, kt1, kt2 = k[K_KT], k[K_KT + 1], k[K_KT + 2]
    jw0, jw1, jw2 = ji * wi, jj * wj, jk * wk
    tau_o0, tau_o1, tau_o2 = c[C_TAU], c[C_TAU + 1], c[C_TAU + 2]
    # third row first: omega_k_dot of the model needs it
    tau2 = tau_o2 - (q1 * jw1 - q2 * jw0) - jk * dq3 - kt2 * s3
    if yaw_est:
        wk_dot = row[o + 27]       # E_WD + 2
    else:
        wk_dot = (tau2 - tau_o2 - (wi * jw1 - wj * jw0)) / jk
    # d/dt (r_r^(3) . j), d/dt (r_r^(3) . i) with eq. (2): i_dot = w_k j - w_j k,
    # j_dot = w_i k - w_k i
    d_rr_j = (drr3[0] * r12 + drr3[1] * r22 + drr3[2] * r32
              + wi * (rr3[0] * r13 + rr3[1] * r23 + rr3[2] * r33) - wk * rr_i)
    d_rr_i = (drr3[0] * r11 + drr3[1] * r21 + drr3[2] * r31
              + wk * rr_j - wj * (rr3[0] * r13 + rr3[1] * r23 + rr3[2] * r33))
    gg = gdot * ginv * ginv
    dq1 = d_rr_j * ginv - gg * rr_j - da1 * wk - eps_i * wk_dot
    dq2 = -d_rr_i * ginv + gg * rr_i + da2 * wk + eps_j * wk_dot
    # eq. (30): tau_c = tau_o_hat - q x J w - J q_hat_dot - K_tau S_tau_hat
    tau0 = tau_o0 - (q2 * jw2 - q3 * jw1) - ji * dq1 - kt0 * s1
    tau1 = tau_o1 - (q3 * jw0 - q1 * jw2) - jj * dq2 - kt1 * s2
    if has_ff and row[R_FF + 2] != 0.0:
        # section 4.5: tau_bar about world -J -> body R^T (0,-1,0) = -(R21, R22, R23)
        dtb = row[R_FF + 2]
        tau0 -= ji * dtb * r21
        tau1 -= jj * dtb * r22
    v_s = 0.5 * s_g * s_g + 0.5 * (ji * s1 * s1 + jj * s2 * s2 + jk * s3 * s3)
    if not math.isfinite(t_c_raw + tau0 + tau1 + tau2 + v_s + da0 + da1 + da2 + dt0 + dt1
                         + dt2 + eps_v[0] + eps_v[1] + eps_v[2]):
        c[C_Y_ON] = 0.0  # filter states may hold the bad value: restart them
        c[C_HAS_PREV] = 0.0
        return TRACK_NONFINITE
    m0, m1, m2 = k[K_TM], k[K_TM + 1], k[K_TM + 2]
    if tau0 > m0:
        tau0, flags = m0, flags | SAT_TORQUE
    elif tau0 < -m0:
        tau0, flags = -m0, flags | SAT_TORQUE
    if tau1 > m1:
        tau1, flags = m1, flags | SAT_TORQUE
    elif tau1 < -m1:
        tau1, flags = -m1, flags | SAT_TORQUE
    if tau2 > m2:
        tau2, flags = m2, flags | SAT_TORQUE
    elif tau2 < -m2:
        tau2, flags = -m2, flags | SAT_TORQUE

    # ---- commit: Euler steps of the estimates with projection, ZOH step of f_gamma(T_c)
    c[C_Y_ON] = 1.0
    c[C_T_START] = t_start
    if dt > 0.0:
        if not (flags & (SAT_THRUST_MAX | SAT_THRUST_MIN | SAT_TORQUE)
                and k[K_FREEZE] != 0.0):
            flags |= _integrate(c, k, dt, da0, da1, da2, dt0, dt1, dt2)
        c[C_F_THRUST] = f_thr + cg * (t_c - f_thr)
    else:
        c[C_F_THRUST] = f_thr
    c[C_T_PREV] = t_s
    c[C_HAS_PREV] = 1.0
    row[O_THRUST_N] = mass * t_c
    row[O_TORQUE], row[O_TORQUE + 1], row[O_TORQUE + 2] = tau0, tau1, tau2
    row[O_T_C] = t_c
    row[O_S_GAMMA] = s_g
    row[O_S_TAU], row[O_S_TAU + 1], row[O_S_TAU + 2] = s1, s2, s3
    row[O_V] = v_s
    row[O_FLAGS] = flags
    for i in range(6):
        row[O_EST + i] = c[C_A + i]
    return TRACK_OK


@jit.kernel
def _integrate(c, k, dt, da0, da1, da2, dt0, dt1, dt2):
    """Euler step of the estimates with projection onto the bounds; returns flags."""
    lo, hi, eb = k[K_BND], k[K_BND + 1], k[K_BND + 2]
    tb0, tb1, tb2 = k[K_BND + 3], k[K_BND + 4], k[K_BND + 5]
    x0, x1, x2 = c[C_A] + dt * da0, c[C_A + 1] + dt * da1, c[C_A + 2] + dt * da2
    y0, y1, y2 = c[C_TAU] + dt * dt0, c[C_TAU + 1] + dt * dt1, c[C_TAU + 2] + dt * dt2
    hit = 0
    if not lo <= x0 <= hi:
        x0, hit = (lo if x0 < lo else hi), SAT_ESTIMATE_BOUND
    if not -eb <= x1 <= eb:
        x1, hit = (-eb if x1 < 0.0 else eb), SAT_ESTIMATE_BOUND
    if not -eb <= x2 <= eb:
        x2, hit = (-eb if x2 < 0.0 else eb), SAT_ESTIMATE_BOUND
    if not -tb0 <= y0 <= tb0:
        y0, hit = (-tb0 if y0 < 0.0 else tb0), SAT_ESTIMATE_BOUND
    if not -tb1 <= y1 <= tb1:
        y1, hit = (-tb1 if y1 < 0.0 else tb1), SAT_ESTIMATE_BOUND
    if not -tb2 <= y2 <= tb2:
        y2, hit = (-tb2 if y2 < 0.0 else tb2), SAT_ESTIMATE_BOUND
    c[C_A], c[C_A + 1], c[C_A + 2] = x0, x1, x2
    c[C_TAU], c[C_TAU + 1], c[C_TAU + 2] = y0, y1, y2
    return hit


def update_on_row(ctrl, kernel, t_s: float, est: Estimate, ref: ReferenceSample,
                  ff: Feedforward2D | None) -> ControlOutput:
    """One ``update`` of a row-kernel controller (this one, the cascaded baseline): its inputs into the
    sample row, the kernel, the output (or the abort reason) from the row."""
    row = ctrl._row
    estimate_to_row(est, row, R_EST)
    reference_to_row(ref, row, R_REF)
    if ff is None:
        row[R_FF:R_FF + 3] = 0.0
    else:
        row[R_FF:R_FF + 3] = (1.0, ff.d_thrust_mps2, ff.d_tau_bar_radps2)
    code = kernel(ctrl._s, ctrl._p, t_s, row)
    if code != TRACK_OK:
        return zero_output(ctrl.estimates, AdaptiveTrackingController.abort_reason(code, t_s, est, ref, ff))
    return output_from_row(row.tolist())


def warm_up_controller(ctrl) -> None:
    """Three updates of ``ctrl`` (with and without feedforward) at hover: compiles its kernels."""
    est = Estimate(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                   (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0),
                   (0.0, 0.0, 0.0), 0.0, True)
    ref = ReferenceSample(0.0, (0.0, 0.0, 0.01))
    for k in range(3):
        ctrl.update(k * 1e-4, est, ref, Feedforward2D(0.1, 0.1) if k else None)


@jit.on_warm_up("bee_control.adaptive_tracking")
def _warm_up() -> None:
    warm_up_controller(AdaptiveTrackingController())
    est = Estimate(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                   (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0),
                   (0.0, 0.0, 0.0), 0.0, True)
    estimated_jerk(9.81, 0.0, est.rotation, (0.0, 0.0, 0.0), 0.0, 0.0)



def check_inputs(t_s: float, est: Estimate, ref: ReferenceSample,
                  ff: Feedforward2D | None) -> str:
    """'' when every number is finite and the estimate valid, else the reason."""
    if not est.valid:
        return "estimate not valid"
    total = t_s + sum(est.position_m) + sum(est.velocity_mps) + sum(est.accel_mps2) \
        + sum(est.rotation) + sum(est.omega_body_radps) + sum(est.omega_dot_body_radps2) \
        + sum(ref.position_m) + sum(ref.velocity_mps) + sum(ref.accel_mps2) \
        + sum(ref.jerk_mps3) + sum(ref.snap_mps4)
    if ff is not None:
        total += ff.d_thrust_mps2 + ff.d_tau_bar_radps2
    if math.isfinite(total):
        return ""
    named = [("t_s", (t_s,)), ("estimate.position_m", est.position_m),
             ("estimate.velocity_mps", est.velocity_mps), ("estimate.accel_mps2", est.accel_mps2),
             ("estimate.rotation", est.rotation), ("estimate.omega_body_radps",
                                                   est.omega_body_radps),
             ("estimate.omega_dot_body_radps2", est.omega_dot_body_radps2),
             ("reference.position_m", ref.position_m), ("reference.velocity_mps",
                                                        ref.velocity_mps),
             ("reference.accel_mps2", ref.accel_mps2), ("reference.jerk_mps3", ref.jerk_mps3),
             ("reference.snap_mps4", ref.snap_mps4)]
    if ff is not None:
        named.append(("feedforward", (ff.d_thrust_mps2, ff.d_tau_bar_radps2)))
    for name, vals in named:
        if not all(math.isfinite(v) for v in vals):
            return f"non-finite input: {name}"
    return "non-finite input (overflow)"
