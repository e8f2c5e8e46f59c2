"""Baseline: the earlier cascaded adaptive controller (figure 4, Chirarattananon et al. 2014a).

Reconstructed from the description in section 3 of the paper:

* a *lateral controller* turns the position error into an attitude setpoint: a desired
  acceleration (PD on position and velocity error plus the reference acceleration) gives the
  desired thrust direction k_d; it assumes the closed attitude loop is a fast first-order lag;
* an *attitude controller* realises k_d with a PD law on the attitude error that always
  damps the body rates towards zero (no angular-velocity setpoint, no jerk or snap
  feedforward), plus adaptive torque offsets; yaw is only damped;
* a separate *altitude controller* (sliding variable on Z, adaptive thrust offset, no
  thrust-lag model).

The thrust misalignment eps is compensated with the (fixed) initial estimates; the 2014a
controller adapted six unknowns, here the baseline adapts T_o and tau_o (the quantities
that dominate hover, section 6.1). Same ``update()`` signature and :class:`ControlOutput`
as the single-loop controller: ``s_gamma`` is the altitude sliding variable S_z [m/s],
``s_tau`` the attitude sliding variable omega - (k_p/k_d) e_att [rad/s].

The law is one kernel (:func:`cascaded_kernel`, bee_common.jit) on the sample row of the
single-loop controller (same inputs, same output layout), so the flight manager's compiled path
runs either controller.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from bee_control.adaptive_tracking import (O_EST, O_FLAGS, O_S_GAMMA, O_S_TAU, O_T_C, O_THRUST_N,
                                           O_TORQUE, O_V, R_EST, R_FF, R_N, R_REF, SAT_ESTIMATE_BOUND,
                                           SAT_R33_FLOOR, SAT_THRUST_MAX, SAT_THRUST_MIN, SAT_TORQUE,
                                           TRACK_BACKWARDS, TRACK_INVALID, TRACK_NONFINITE, TRACK_OK,
                                           AdaptiveEstimates, ControlOutput, update_on_row, warm_up_controller)
from bee_control.estimator import Estimate
from bee_control.reference import Feedforward2D, ReferenceSample
from bee_common import jit
from bee_common.schema import param


@dataclasses.dataclass(frozen=True)
class CascadedParams:
    """Parameters of :class:`CascadedController` (YAML group ``cascaded``)."""
    mass_kg: float = param(1.0e-4, 1e-6, 1e-2, "kg", "nominal mass (sec. 5.5)")
    inertia_kgm2: tuple = param((2.0e-9, 2.0e-9, 0.6e-9), 1e-12, 1e-6, "kg m^2", "J (E)")
    gravity_mps2: float = param(9.81, 9.0, 10.0, "m/s^2", "g")
    lateral_kp_per_s2: float = param(30.0, 0.0, 1e4, "1/s^2",
                                     "lateral PD: w_n 5.5 rad/s, zeta 0.8, 4.5x below the "
                                     "attitude loop (the cascade's time-scale assumption)")
    lateral_kd_per_s: float = param(9.0, 0.0, 1e3, "1/s", "lateral velocity gain")
    reference_feedforward: bool = param(True, doc="use the reference velocity and "
                                        "acceleration (never jerk or snap)")
    max_tilt_rad: float = param(0.8, 0.05, 1.5, "rad", "limit of the attitude setpoint tilt")
    attitude_kp_per_s2: float = param(625.0, 0.0, 1e6, "1/s^2",
                                      "attitude PD: w_n 25 rad/s, zeta 0.7")
    attitude_kd_per_s: float = param(35.0, 0.0, 1e4, "1/s",
                                     "rate damping; kd*J = 70e-9 = the K_tau of sec. 6.1")
    yaw_kd_per_s: float = param(33.0, 0.0, 1e4, "1/s", "yaw-rate damping")
    altitude_lambda_per_s: float = param(10.0, 0.0, 1e3, "1/s", "S_z = e_dot + lambda e")
    altitude_k_per_s: float = param(10.0, 0.0, 1e3, "1/s", "S_z decay rate")
    psi_torque: tuple = param((7.0e-8, 7.0e-8, 2.0e-8), 0.0, 1.0, "N m s / rad",
                              "torque-offset adaptation (1 1/s, as the single loop)")
    psi_thrust: float = param(20.0, 0.0, 1e4, "1/s", "thrust-offset adaptation (2 1/s)")
    t_o_bounds_mps2: tuple = param((-4.0, 4.0), -50.0, 50.0, "m/s^2", "bounds of T_o_hat")
    tau_o_bound_n_m: tuple = param((2.0e-6, 2.0e-6, 1.0e-6), 0.0, 1e-3, "N m",
                                  "bounds of |tau_o_hat|")
    r33_min: float = param(0.2, 1e-3, 1.0, "", "floor of R33 in the altitude law")
    thrust_max_mps2: float = param(18.0, 0.0, 100.0, "m/s^2", "max normalised thrust")
    torque_max_n_m: tuple = param((1.0e-6, 1.0e-6, 0.5e-6), 0.0, 1e-3, "N m", "torque limits")
    max_dt_s: float = param(0.01, 1e-6, 1.0, "s", "longer steps are integrated as this long")


class CascadedController:
    """Lateral -> attitude cascade with a separate altitude loop (figure 4)."""

    def __init__(self, params: CascadedParams | None = None,
                 initial: AdaptiveEstimates | None = None) -> None:
        self.params = params or CascadedParams()
        p = self.params
        self._p = np.array(
            (p.mass_kg, *p.inertia_kgm2, p.gravity_mps2, p.lateral_kp_per_s2, p.lateral_kd_per_s,
             float(p.reference_feedforward), p.max_tilt_rad, p.attitude_kp_per_s2, p.attitude_kd_per_s,
             p.yaw_kd_per_s, p.altitude_lambda_per_s, p.altitude_k_per_s, *p.psi_torque, p.psi_thrust,
             *p.t_o_bounds_mps2, *p.tau_o_bound_n_m, p.r33_min, p.thrust_max_mps2, *p.torque_max_n_m,
             p.max_dt_s), dtype=np.float64)
        assert self._p.size == Q_N
        self._s = np.zeros(D_N)
        self._row = np.zeros(R_N)
        self.reset(initial)

    def reset(self, initial: AdaptiveEstimates | None = None) -> None:
        e = initial or AdaptiveEstimates()
        if not all(math.isfinite(v) for v in (e.t_o_mps2, e.eps_i, e.eps_j, *e.tau_o_n_m)):
            raise ValueError(f"initial estimates must be finite, got {e!r}")
        s = self._s
        s[:] = 0.0
        s[D_EST:D_EST + 6] = (e.t_o_mps2, e.eps_i, e.eps_j, *e.tau_o_n_m)

    @property
    def estimates(self) -> AdaptiveEstimates:
        v = self._s[D_EST:D_EST + 6].tolist()
        return AdaptiveEstimates(v[0], v[1], v[2], (v[3], v[4], v[5]))

    def update(self, t_s: float, est: Estimate, ref: ReferenceSample,
               ff: Feedforward2D | None = None) -> ControlOutput:
        """One control step; ``ff`` is added like in the single-loop controller."""
        return update_on_row(self, cascaded_kernel, t_s, est, ref, ff)


# ---- state array: T_o, eps_i, eps_j (fixed), tau_o (3), t_prev, has_prev
D_EST, D_T_PREV, D_HAS_PREV, D_N = 0, 6, 7, 8
# ---- parameter array (packed once from CascadedParams)
Q_MASS, Q_J, Q_G, Q_KP, Q_KD, Q_FF, Q_TILT, Q_AKP, Q_AKD, Q_YKD = 0, 1, 4, 5, 6, 7, 8, 9, 10, 11
Q_LAM, Q_KZ, Q_PSI, Q_PSI_T, Q_TO_BND, Q_TAU_BND, Q_R33MIN, Q_TMAX, Q_TM, Q_MAXDT = \
    12, 13, 14, 17, 18, 20, 23, 24, 25, 28
Q_N = 29


@jit.kernel
def cascaded_kernel(c, k, t_s, row):
    """One step of the cascade: state ``c`` (D_*), parameters ``k`` (Q_*), inputs and output in the
    sample ``row`` (bee_control.adaptive_tracking R_*); TRACK_* code (state advanced only if OK)."""
    if row[R_EST + 29] == 0.0:     # E_VALID
        return TRACK_INVALID
    total = t_s
    for i in range(28):            # estimate: position .. omega_dot (E_POS .. E_WD + 2)
        if i < 18 or i >= 22:
            total += row[R_EST + i]
    for i in range(15):
        total += row[R_REF + i]
    if row[R_FF] != 0.0:
        total += row[R_FF + 1] + row[R_FF + 2]
    if not math.isfinite(total):
        return TRACK_NONFINITE     # the reason names the input (check_inputs)
    has_prev = c[D_HAS_PREV] != 0.0
    if has_prev and t_s < c[D_T_PREV]:
        return TRACK_BACKWARDS
    g = k[Q_G]
    ji, jj, jk = k[Q_J], k[Q_J + 1], k[Q_J + 2]
    o = R_EST
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = (row[o + 9], row[o + 10], row[o + 11], row[o + 12],
                                                   row[o + 13], row[o + 14], row[o + 15], row[o + 16],
                                                   row[o + 17])
    wi, wj, wk = row[o + 22], row[o + 23], row[o + 24]
    pos = (row[o], row[o + 1], row[o + 2])
    vel = (row[o + 3], row[o + 4], row[o + 5])
    q0 = R_REF
    rp = (row[q0], row[q0 + 1], row[q0 + 2])
    if k[Q_FF] != 0.0:
        rv = (row[q0 + 3], row[q0 + 4], row[q0 + 5])
        ra = (row[q0 + 6], row[q0 + 7], row[q0 + 8])
    else:
        rv = (0.0, 0.0, 0.0)
        ra = (0.0, 0.0, 0.0)
    flags = 0

    # lateral controller: desired acceleration -> desired thrust direction k_d
    kp, kd = k[Q_KP], k[Q_KD]
    ax = ra[0] - kd * (vel[0] - rv[0]) - kp * (pos[0] - rp[0])
    ay = ra[1] - kd * (vel[1] - rv[1]) - kp * (pos[1] - rp[1])
    az = g + ra[2]
    if az < 0.2 * g:
        az = 0.2 * g
    lim = math.tan(k[Q_TILT]) * az
    h = math.hypot(ax, ay)
    if h > lim:
        ax, ay = ax * lim / h, ay * lim / h
    # thrust along k + eps_i i - eps_j j: aim k at k_d - eps_i i + eps_j j
    n = math.sqrt(ax * ax + ay * ay + az * az)
    ei, ej = c[D_EST + 1], c[D_EST + 2]
    kx = ax / n - ei * r11 + ej * r12
    ky = ay / n - ei * r21 + ej * r22
    kz = az / n - ei * r31 + ej * r32
    # attitude error: rotation vector in the body frame taking k to k_d
    bx = r11 * kx + r21 * ky + r31 * kz
    by = r12 * kx + r22 * ky + r32 * kz
    bz = r13 * kx + r23 * ky + r33 * kz
    ex, ey = -by, bx
    s = math.hypot(ex, ey)
    if s > 1e-12:
        ang = math.atan2(s, bz) / s
        ex, ey = ex * ang, ey * ang
    # attitude controller: PD that damps the rates to zero + adaptive offsets
    akp, akd = k[Q_AKP], k[Q_AKD]
    cc = akp / akd if akd > 0.0 else 0.0
    sa0, sa1, sa2 = wi - cc * ex, wj - cc * ey, wk
    tau0 = c[D_EST + 3] - akd * ji * sa0
    tau1 = c[D_EST + 4] - akd * jj * sa1
    tau2 = c[D_EST + 5] - k[Q_YKD] * jk * wk
    has_ff = row[R_FF] != 0.0
    if has_ff and row[R_FF + 2] != 0.0:
        tau0 -= ji * row[R_FF + 2] * r21
        tau1 -= jj * row[R_FF + 2] * r22

    # altitude controller (separate), first-order thrust assumed
    lam, kz_ = k[Q_LAM], k[Q_KZ]
    ez, ezd = pos[2] - rp[2], vel[2] - rv[2]
    s_z = ezd + lam * ez
    r33f = r33
    if r33f < k[Q_R33MIN]:
        r33f, flags = k[Q_R33MIN], flags | SAT_R33_FLOOR
    t_c = c[D_EST] + (g + ra[2] - lam * ezd - kz_ * s_z) / r33f
    if has_ff:
        t_c += row[R_FF + 1]
    if not math.isfinite(t_c + tau0 + tau1 + tau2):
        return TRACK_NONFINITE
    if t_c > k[Q_TMAX]:
        t_c, flags = k[Q_TMAX], flags | SAT_THRUST_MAX
    elif t_c < 0.0:
        t_c, flags = 0.0, flags | SAT_THRUST_MIN
    m0, m1, m2 = k[Q_TM], k[Q_TM + 1], k[Q_TM + 2]
    if abs(tau0) > m0:
        tau0, flags = math.copysign(m0, tau0), flags | SAT_TORQUE
    if abs(tau1) > m1:
        tau1, flags = math.copysign(m1, tau1), flags | SAT_TORQUE
    if abs(tau2) > m2:
        tau2, flags = math.copysign(m2, tau2), flags | SAT_TORQUE

    # adaptation (Euler): tau_o_hat_dot = -Psi S_att, T_o_hat_dot = -psi R33 S_z
    if has_prev:
        dt = min(t_s - c[D_T_PREV], k[Q_MAXDT])
        sa = (sa0, sa1, sa2)
        for i in range(3):
            v = c[D_EST + 3 + i] - dt * k[Q_PSI + i] * sa[i]
            tb = k[Q_TAU_BND + i]
            if abs(v) > tb:
                v, flags = math.copysign(tb, v), flags | SAT_ESTIMATE_BOUND
            c[D_EST + 3 + i] = v
        lo, hi = k[Q_TO_BND], k[Q_TO_BND + 1]
        v = c[D_EST] - dt * k[Q_PSI_T] * r33 * s_z
        if not lo <= v <= hi:
            v, flags = min(max(v, lo), hi), flags | SAT_ESTIMATE_BOUND
        c[D_EST] = v
    c[D_T_PREV] = t_s
    c[D_HAS_PREV] = 1.0
    row[O_THRUST_N] = k[Q_MASS] * t_c
    row[O_TORQUE], row[O_TORQUE + 1], row[O_TORQUE + 2] = tau0, tau1, tau2
    row[O_T_C] = t_c
    row[O_S_GAMMA] = s_z
    row[O_S_TAU], row[O_S_TAU + 1], row[O_S_TAU + 2] = sa0, sa1, sa2
    row[O_V] = 0.5 * s_z * s_z + 0.5 * (ji * sa0 ** 2 + jj * sa1 ** 2 + jk * wk * wk)
    row[O_FLAGS] = flags
    for i in range(6):
        row[O_EST + i] = c[D_EST + i]
    return TRACK_OK


@jit.on_warm_up("bee_control.cascaded")
def _warm_up() -> None:
    warm_up_controller(CascadedController())
