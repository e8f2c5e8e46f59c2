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
"""
from __future__ import annotations

import dataclasses
import math

from bee_control.adaptive_tracking import (SAT_ESTIMATE_BOUND, SAT_R33_FLOOR, SAT_THRUST_MAX,
                                           SAT_THRUST_MIN, SAT_TORQUE, AdaptiveEstimates,
                                           ControlOutput, check_inputs, zero_output)
from bee_control.estimator import Estimate
from bee_control.reference import Feedforward2D, ReferenceSample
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
    tau_o_bound_nm: tuple = param((2.0e-6, 2.0e-6, 1.0e-6), 0.0, 1e-3, "N m",
                                  "bounds of |tau_o_hat|")
    r33_min: float = param(0.2, 1e-3, 1.0, "", "floor of R33 in the altitude law")
    thrust_max_mps2: float = param(18.0, 0.0, 100.0, "m/s^2", "max normalised thrust")
    torque_max_nm: tuple = param((1.0e-6, 1.0e-6, 0.5e-6), 0.0, 1e-3, "N m", "torque limits")
    max_dt_s: float = param(0.01, 1e-6, 1.0, "s", "longer steps are integrated as this long")


class CascadedController:
    """Lateral -> attitude cascade with a separate altitude loop (figure 4)."""

    def __init__(self, params: CascadedParams | None = None,
                 initial: AdaptiveEstimates | None = None) -> None:
        self.params = params or CascadedParams()
        self.reset(initial)

    def reset(self, initial: AdaptiveEstimates | None = None) -> None:
        e = initial or AdaptiveEstimates()
        if not all(math.isfinite(v) for v in (e.t_o_mps2, e.eps_i, e.eps_j, *e.tau_o_nm)):
            raise ValueError(f"initial estimates must be finite, got {e!r}")
        self._t_o = e.t_o_mps2
        self._eps = (e.eps_i, e.eps_j)
        self._tau = tuple(e.tau_o_nm)
        self._t_prev: float | None = None

    @property
    def estimates(self) -> AdaptiveEstimates:
        return AdaptiveEstimates(self._t_o, self._eps[0], self._eps[1], self._tau)

    def update(self, t_s: float, est: Estimate, ref: ReferenceSample,
               ff: Feedforward2D | None = None) -> ControlOutput:
        """One control step; ``ff`` is added like in the single-loop controller."""
        reason = check_inputs(t_s, est, ref, ff)
        if reason:
            return zero_output(self.estimates, reason)
        if self._t_prev is not None and t_s < self._t_prev:
            return zero_output(self.estimates, "time went backwards")
        p = self.params
        g = p.gravity_mps2
        ji, jj, jk = p.inertia_kgm2
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = est.rotation
        wi, wj, wk = est.omega_body_radps
        pos, vel = est.position_m, est.velocity_mps
        rp = ref.position_m
        use_ff = p.reference_feedforward
        rv = ref.velocity_mps if use_ff else (0.0, 0.0, 0.0)
        ra = ref.accel_mps2 if use_ff else (0.0, 0.0, 0.0)
        flags = 0

        # lateral controller: desired acceleration -> desired thrust direction k_d
        kp, kd = p.lateral_kp_per_s2, p.lateral_kd_per_s
        ax = ra[0] - kd * (vel[0] - rv[0]) - kp * (pos[0] - rp[0])
        ay = ra[1] - kd * (vel[1] - rv[1]) - kp * (pos[1] - rp[1])
        az = g + ra[2]
        if az < 0.2 * g:
            az = 0.2 * g
        lim = math.tan(p.max_tilt_rad) * az
        h = math.hypot(ax, ay)
        if h > lim:
            ax, ay = ax * lim / h, ay * lim / h
        # thrust along k + eps_i i - eps_j j: aim k at k_d - eps_i i + eps_j j
        n = math.sqrt(ax * ax + ay * ay + az * az)
        ei, ej = self._eps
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
        akp, akd = p.attitude_kp_per_s2, p.attitude_kd_per_s
        c = akp / akd if akd > 0.0 else 0.0
        s_att = (wi - c * ex, wj - c * ey, wk)
        tau = [self._tau[0] - akd * ji * s_att[0], self._tau[1] - akd * jj * s_att[1],
               self._tau[2] - p.yaw_kd_per_s * jk * wk]
        if ff is not None and ff.d_tau_bar_radps2 != 0.0:
            tau[0] -= ji * ff.d_tau_bar_radps2 * r21
            tau[1] -= jj * ff.d_tau_bar_radps2 * r22

        # altitude controller (separate), first-order thrust assumed
        lam, kz_ = p.altitude_lambda_per_s, p.altitude_k_per_s
        ez, ezd = pos[2] - rp[2], vel[2] - rv[2]
        s_z = ezd + lam * ez
        r33f = r33
        if r33f < p.r33_min:
            r33f, flags = p.r33_min, flags | SAT_R33_FLOOR
        t_c = self._t_o + (g + ra[2] - lam * ezd - kz_ * s_z) / r33f
        if ff is not None:
            t_c += ff.d_thrust_mps2
        if not math.isfinite(t_c + tau[0] + tau[1] + tau[2]):
            return zero_output(self.estimates, "non-finite control output")
        if t_c > p.thrust_max_mps2:
            t_c, flags = p.thrust_max_mps2, flags | SAT_THRUST_MAX
        elif t_c < 0.0:
            t_c, flags = 0.0, flags | SAT_THRUST_MIN
        for k in range(3):
            m = p.torque_max_nm[k]
            if abs(tau[k]) > m:
                tau[k], flags = math.copysign(m, tau[k]), flags | SAT_TORQUE

        # adaptation (Euler): tau_o_hat_dot = -Psi S_att, T_o_hat_dot = -psi R33 S_z
        if self._t_prev is not None:
            dt = min(t_s - self._t_prev, p.max_dt_s)
            ps = p.psi_torque
            tb = p.tau_o_bound_nm
            new = []
            for k in range(3):
                v = self._tau[k] - dt * ps[k] * s_att[k]
                if abs(v) > tb[k]:
                    v, flags = math.copysign(tb[k], v), flags | SAT_ESTIMATE_BOUND
                new.append(v)
            self._tau = tuple(new)
            lo, hi = p.t_o_bounds_mps2
            v = self._t_o - dt * p.psi_thrust * r33 * s_z
            if not lo <= v <= hi:
                v, flags = min(max(v, lo), hi), flags | SAT_ESTIMATE_BOUND
            self._t_o = v
        self._t_prev = t_s
        v_s = 0.5 * s_z * s_z + 0.5 * (ji * s_att[0] ** 2 + jj * s_att[1] ** 2 + jk * wk * wk)
        return ControlOutput(p.mass_kg * t_c, (tau[0], tau[1], tau[2]), t_c, s_z, s_att, v_s,
                             self.estimates, "", flags)
