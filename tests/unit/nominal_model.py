"""The controller's own model (paper eq. 1, 2, 19, 20) as a small simulator for the tests.

J w_dot = tau_c - tau_o - w x J w          (eq. 1 with tau = tau_c - tau_o)
q_dot = q (x) (w, 0) / 2                   (eq. 2 as a quaternion)
r_ddot = Gamma (k + eps_i i - eps_j j) - g K   (eq. 19)
Gamma_dot = gamma (T_c - T_o - Gamma)      (eq. 20)

with the true unknowns eps_i, eps_j, tau_o, T_o. Inputs are held over each step (zero-order
hold, like the 10 kHz controller) and the state is integrated with one RK4 step of 1e-4 s.
``estimate()`` returns the exact state as an :class:`Estimate` (no mocap, no noise).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from bee_control.adaptive_tracking import AdaptiveEstimates
from bee_common.rotations import quat_to_rotation
from bee_control.estimator import Estimate


@dataclass
class ModelTruth:
    inertia_kgm2: tuple = (2.0e-9, 2.0e-9, 0.6e-9)
    gamma_per_s: float = 150.0
    gravity_mps2: float = 9.81
    unknowns: AdaptiveEstimates = field(default_factory=AdaptiveEstimates)


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def hover_attitude(unknowns: AdaptiveEstimates, gravity_mps2: float = 9.81):
    """(quat_xyzw, Gamma) of the equilibrium hover: thrust direction k + eps_i i - eps_j j
    vertical (the smallest rotation from upright), Gamma = g / |(eps_i, -eps_j, 1)|."""
    dx, dy, dz = unknowns.eps_i, -unknowns.eps_j, 1.0
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx / n, dy / n, dz / n
    # rotation taking body d to world z: axis d x z = (dy, -dx, 0), angle acos(dz)
    s = math.hypot(dx, dy)
    if s < 1e-15:
        return (0.0, 0.0, 0.0, 1.0), gravity_mps2
    ang = math.atan2(s, dz)
    ax, ay = dy / s, -dx / s
    h = 0.5 * ang
    return (ax * math.sin(h), ay * math.sin(h), 0.0, math.cos(h)), gravity_mps2 / n


class NominalModel:
    """State: position, velocity (world), quaternion xyzw, body rates, Gamma."""

    def __init__(self, truth: ModelTruth, position_m=(0.0, 0.0, 0.0), quat_xyzw=(0, 0, 0, 1),
                 omega_radps=(0.0, 0.0, 0.0), velocity_mps=(0.0, 0.0, 0.0),
                 gamma_mps2: float | None = None) -> None:
        self.truth = truth
        self.t_s = 0.0
        u = truth.unknowns
        g0 = truth.gravity_mps2 if gamma_mps2 is None else gamma_mps2
        qn = math.sqrt(sum(v * v for v in quat_xyzw))
        quat = [v / qn for v in quat_xyzw]
        self.x = list(position_m) + list(velocity_mps) + quat + list(omega_radps) + [g0]
        # hold: inputs that realise hover for this attitude with the true offsets
        self.thrust_cmd = g0 + u.t_o_mps2
        self.torque_cmd = tuple(u.tau_o_n_m)

    def _deriv(self, x, t_c, tau_c):
        tr = self.truth
        u = tr.unknowns
        ji, jj, jk = tr.inertia_kgm2
        q = (x[6], x[7], x[8], x[9])
        wi, wj, wk = x[10], x[11], x[12]
        gam = x[13]
        r = quat_to_rotation(q)
        # thrust direction k + eps_i i - eps_j j (columns of R)
        dx = r[2] + u.eps_i * r[0] - u.eps_j * r[1]
        dy = r[5] + u.eps_i * r[3] - u.eps_j * r[4]
        dz = r[8] + u.eps_i * r[6] - u.eps_j * r[7]
        tq = [tau_c[n] - u.tau_o_n_m[n] for n in range(3)]
        jw = (ji * wi, jj * wj, jk * wk)
        cx = (wj * jw[2] - wk * jw[1], wk * jw[0] - wi * jw[2], wi * jw[1] - wj * jw[0])
        dq = _qmul(q, (0.5 * wi, 0.5 * wj, 0.5 * wk, 0.0))
        return [x[3], x[4], x[5], gam * dx, gam * dy, gam * dz - tr.gravity_mps2,
                dq[0], dq[1], dq[2], dq[3],
                (tq[0] - cx[0]) / ji, (tq[1] - cx[1]) / jj, (tq[2] - cx[2]) / jk,
                tr.gamma_per_s * (t_c - u.t_o_mps2 - gam)]

    def step(self, dt_s: float, thrust_norm_mps2: float, torque_n_m) -> None:
        """Advance by ``dt_s`` with the inputs held (one RK4 step)."""
        self.thrust_cmd = float(thrust_norm_mps2)
        self.torque_cmd = tuple(torque_n_m)
        x = self.x
        k1 = self._deriv(x, self.thrust_cmd, self.torque_cmd)
        x2 = [a + 0.5 * dt_s * b for a, b in zip(x, k1)]
        k2 = self._deriv(x2, self.thrust_cmd, self.torque_cmd)
        x3 = [a + 0.5 * dt_s * b for a, b in zip(x, k2)]
        k3 = self._deriv(x3, self.thrust_cmd, self.torque_cmd)
        x4 = [a + dt_s * b for a, b in zip(x, k3)]
        k4 = self._deriv(x4, self.thrust_cmd, self.torque_cmd)
        x = [a + dt_s / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
        n = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        x[6:10] = [v / n for v in x[6:10]]
        self.x = x
        self.t_s += dt_s

    def estimate(self) -> Estimate:
        """The exact state (acceleration and angular acceleration for the held inputs)."""
        x = self.x
        d = self._deriv(x, self.thrust_cmd, self.torque_cmd)
        q = (x[6], x[7], x[8], x[9])
        return Estimate(self.t_s, (x[0], x[1], x[2]), (x[3], x[4], x[5]), (d[3], d[4], d[5]),
                        quat_to_rotation(q), q, (x[10], x[11], x[12]), 0.0, True,
                        (d[10], d[11], d[12]))

    @property
    def position_m(self):
        return tuple(self.x[0:3])


def run_closed_loop(model: NominalModel, controller, reference, t_end_s: float,
                    dt_s: float = 1e-4, record_every: int = 1, on_step=None):
    """Run controller + model; returns lists (t, position, ControlOutput, estimates_before)."""
    ts, pos, outs, est_before = [], [], [], []
    n = int(round(t_end_s / dt_s))
    for k in range(n):
        t = model.t_s
        est = model.estimate()
        before = controller.estimates
        ref = reference.sample(t)
        out = controller.update(t, est, ref, None)
        if on_step is not None:
            on_step(k, t, est, ref, out, before)
        if k % record_every == 0:
            ts.append(t)
            pos.append(model.position_m)
            outs.append(out)
            est_before.append(before)
        model.step(dt_s, out.thrust_norm_mps2, out.torque_n_m)
    return ts, pos, outs, est_before
