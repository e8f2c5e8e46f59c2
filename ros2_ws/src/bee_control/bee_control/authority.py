"""Torque authority at hover: how much roll / pitch / yaw torque the drive can still give, in each
direction, once the torque offsets are cancelled (plain Python core, no rclpy).

The paper's robot produces ~1 uNm at most, its inherent offsets can be as large, and a regular hover
needs < +-0.3 uNm (sec. 6.1). Cancelling an offset moves the hover drive (pitch: the bias, which eats
the rail headroom of the amplitude; roll: the differential amplitude), so the torque left for
control in one direction can be far below the maximum. A build without enough of it cannot hover
and must be refused before a closed-loop flight, not flown into the floor.

* :func:`torque_margins` is the search, given a feasibility test of a wrench (one implementation,
  used with any calibration): per axis and direction the largest extra torque t >= 0 such that the
  drive for (thrust, offset + t e_axis) stays within the drive limits (bisection; the feasible set
  along an axis is an interval here).
* :func:`stack_margins` is what the STACK can know: the mapper's nominal model
  (:class:`bee_control.mapper.DriveMapper`, its hard limits) at the hover thrust m (g + T_o_hat)
  with the estimated offsets tau_o_hat cancelled (tau_c = tau_o_hat, eq. 30 text).
* the plant's TRUE margins use the same search with the true calibration
  (bee_sim.robot_family.true_margins).
* :func:`perch_pitch_need_n_m` and :func:`perch_authority`: what the perching REFERENCE needs. Hovering is not
  enough: on the approach the wing drag b_w (v + w x r_w) acts h_w above the CoM, and its moment, h_w b_w (v_i -
  h_w theta_dot) about +j, grows with the approach speed (0.7 uNm at the reference's 0.47 m/s with b_w = xi m =
  2e-4 N s/m, h_w = 1 cm), on top of J theta_ddot. A build whose offset cancelling has eaten that direction (a
  positive pitch offset spends the +pitch authority) runs the mapper into its rail on the approach, loses thrust,
  and falls short of the wall every iteration; the ILC's feedforward adds no drive authority. The check flies the
  reference through the mapper's nominal model with the trimmed estimates and refuses the perch (not the hover)
  when the drive cannot give enough of that torque (``perch_verdict``).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np

from bee_control.mapper import (LIMIT_AMPLITUDE, LIMIT_BIAS, LIMIT_RAIL, LIMIT_SPLIT, LIMIT_TORQUE, DriveMapper,
                                MapperParams)

AXES = ("roll", "pitch", "yaw")


@dataclasses.dataclass(frozen=True)
class TorqueMargins:
    """Extra torque [N m] available beyond the cancelled offset: ``plus[i]`` towards +axis i,
    ``minus[i]`` towards -axis i (i = roll, pitch, yaw); ``offset_n_m`` the cancelled offset;
    ``feasible`` False when the hover itself (offset cancelled) is beyond the drive limits."""
    offset_n_m: tuple
    plus: tuple
    minus: tuple
    feasible: bool
    hover_drive: tuple = ()      # (A_left, A_right, bias, split) at the cancelled offset, if feasible
    detail: str = ""

    def margin(self, axis: int) -> float:
        return min(self.plus[axis], self.minus[axis])

    def smallest(self, axes: Sequence[int] = (0, 1)) -> tuple[float, int, str]:
        """(margin [N m], axis, '+'/'-') of the weakest direction among ``axes``."""
        best = (math.inf, 0, "+")
        for a in axes:
            for v, sign in ((self.plus[a], "+"), (self.minus[a], "-")):
                if v < best[0]:
                    best = (v, a, sign)
        return best

    def authority(self, axis: int, sign: str) -> float:
        """Largest torque [N m] in that direction (offset included) at the hover amplitude."""
        o = self.offset_n_m[axis]
        return (o + self.plus[axis]) if sign == "+" else (self.minus[axis] - o)

    def diagnosis(self, axes: Sequence[int] = (0, 1)) -> str:
        """One line: the weakest direction, e.g. 'roll offset -1.20 uNm, authority 1.00 uNm (-roll) at the hover
        amplitude: 0.00 uNm left'."""
        if not self.feasible:
            return f"hover not reachable within the drive limits ({self.detail})"
        m, a, sign = self.smallest(axes)
        return (f"{AXES[a]} offset {self.offset_n_m[a] * 1e6:+.2f} uNm, authority {self.authority(a, sign) * 1e6:.2f} uNm "
                f"({sign}{AXES[a]}) at the hover amplitude: {m * 1e6:.2f} uNm left")


def torque_margins(feasible: Callable[[tuple], bool], offset_n_m: Sequence[float], t_max_n_m: float = 3e-6,
                   tol_n_m: float = 2e-9, detail: str = "") -> TorqueMargins:
    """The search of the module docstring; ``feasible(tau)`` tests one torque vector at hover thrust."""
    off = tuple(float(v) for v in offset_n_m)
    if not feasible(off):
        return TorqueMargins(off, (0.0,) * 3, (0.0,) * 3, False, (), detail or "offsets cancelled")
    plus, minus = [], []
    for a in range(3):
        for sign, out in ((1.0, plus), (-1.0, minus)):
            def ok(t: float) -> bool:
                tau = list(off)
                tau[a] += sign * t
                return feasible(tuple(tau))
            lo, hi = 0.0, t_max_n_m
            if ok(hi):
                out.append(hi)
                continue
            while hi - lo > tol_n_m:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if ok(mid) else (lo, mid)
            out.append(lo)
    return TorqueMargins(off, tuple(plus), tuple(minus), True)


_HARD = LIMIT_AMPLITUDE | LIMIT_BIAS | LIMIT_RAIL | LIMIT_SPLIT | LIMIT_TORQUE


def mapper_feasible(params: MapperParams, thrust_n: float) -> Callable[[tuple], bool]:
    """Feasibility in the mapper's nominal model: its inverse converges without a torque, amplitude, bias,
    split or rail limit (the limits of :meth:`DriveMapper._limit`)."""
    mapper = DriveMapper(dataclasses.replace(params, trim_torque_n_m=(0.0, 0.0, 0.0), trim_amp_diff_v=0.0,
                                             trim_bias_v=0.0, trim_split=0.0))

    def feasible(tau: tuple) -> bool:
        mapper.reset()
        flags = 0
        for _ in range(4):   # warm-started sweeps from rest: converge the Gauss-Seidel inverse
            sol, flags = mapper.solve(thrust_n, tau[0], tau[1], tau[2], sweeps=10)
        _, lim = mapper._limit(*sol)
        return not ((flags | lim) & _HARD)
    return feasible


def stack_margins(params: MapperParams, mass_kg: float, gravity_mps2: float, t_o_hat_mps2: float,
                  tau_o_hat_n_m: Sequence[float]) -> TorqueMargins:
    """The margins the stack can compute: nominal model, hover thrust m (g + T_o_hat), tau_c = tau_o_hat."""
    thrust = mass_kg * (gravity_mps2 + t_o_hat_mps2)
    m = torque_margins(mapper_feasible(params, thrust), tau_o_hat_n_m,
                       detail=f"thrust {thrust * 1e3:.3f} mN with the offsets cancelled, nominal model")
    if m.feasible:
        mapper = DriveMapper(params)
        for _ in range(4):
            sol, _ = mapper.solve(thrust, *tau_o_hat_n_m, sweeps=10)
        m = dataclasses.replace(m, hover_drive=tuple(sol))
    return m


def authority_verdict(margins: TorqueMargins, min_margin_n_m: float, when: str) -> tuple[bool, str]:
    """(flyable, message): refused when the weakest roll/pitch direction keeps less than ``min_margin_n_m``
    (yaw is only damped, sec. 3, and is reported, not required)."""
    if not margins.feasible:
        return False, f"refused {when}: {margins.diagnosis()}; not flown"
    m, a, sign = margins.smallest((0, 1))
    line = margins.diagnosis((0, 1))
    if m < min_margin_n_m:
        return False, (f"refused {when}: {line}, below the {min_margin_n_m * 1e6:.2f} uNm needed to hover; "
                       f"not flown")
    return True, f"torque authority {when}: {line} (>= {min_margin_n_m * 1e6:.2f} uNm needed)"


def perch_pitch_need_n_m(state2d: np.ndarray, u_ff: np.ndarray, inertia_j_kgm2: float, h_w_m: float,
                         drag_nspm: float) -> np.ndarray:
    """Body pitch torque (about +j) [N m] the planar reference (eq. 43-44: state [X, X_dot, Z, Z_dot, theta,
    theta_dot, Gamma], input [T, tau_bar]; theta about -J) needs beyond the cancelled offset, per sample:
    J_j omega_dot_j plus the moment of the wing drag that acts h_w above the CoM (the plant's drag law, F = -b_w
    (v + w x r_w), r_w = h_w k: its moment about +j is -h_w b_w (v_i - h_w theta_dot)), with omega_j = -theta_dot,
    v_i = X_dot cos theta + Z_dot sin theta the body-i velocity."""
    st = np.asarray(state2d, dtype=float)
    u = np.asarray(u_ff, dtype=float)
    xd, zd, th, thd = st[:, 1], st[:, 3], st[:, 4], st[:, 5]
    v_i = xd * np.cos(th) + zd * np.sin(th)
    return -inertia_j_kgm2 * u[:, 1] + h_w_m * drag_nspm * (v_i - h_w_m * thd)


def approach_samples(state2d: np.ndarray) -> int:
    """Samples of the reference's approach: up to its largest speed towards the wall (X_dot). After it the
    reference brakes and swings up at low thrust, a rotation that no build's drive follows in the nominal model
    (the contact ends it); the drag moment that decides whether the robot reaches the wall peaks here."""
    return int(np.argmax(np.asarray(state2d, dtype=float)[:, 1])) + 1


@dataclasses.dataclass(frozen=True)
class PerchAuthority:
    """The reference's pitch torque need against the drive, at the sample where the smallest share of it fits:
    ``share`` (1 = all of it at every sample checked), at reference time ``t_s``, with ``need_n_m`` (signed, +j)
    there, ``available_n_m`` the part of it the drive gives (same sign), at ``thrust_n``; ``samples`` checked,
    ``short_samples`` of them where not all of the need fits."""
    share: float
    t_s: float
    need_n_m: float
    available_n_m: float
    thrust_n: float
    samples: int
    short_samples: int
    peak_need_n_m: float

    def diagnosis(self) -> str:
        if self.short_samples == 0:
            sign = "+" if self.peak_need_n_m >= 0.0 else "-"
            return (f"the perch needs at most {abs(self.peak_need_n_m) * 1e6:.2f} uNm of {sign}pitch torque beyond "
                    f"the offset on the approach; the drive gives all of it at all {self.samples} samples checked")
        sign = "+" if self.need_n_m >= 0.0 else "-"
        return (f"the perch needs {abs(self.need_n_m) * 1e6:.2f} uNm of {sign}pitch torque beyond the offset at "
                f"{self.t_s:.2f} s of the reference (J theta_ddot and the wing drag's moment at the approach speed), "
                f"the drive gives {abs(self.available_n_m) * 1e6:.2f} uNm there ({self.share * 100:.0f} %, at "
                f"{self.thrust_n * 1e3:.2f} mN); short on {self.short_samples} of {self.samples} samples checked")


def perch_authority(params: MapperParams, mass_kg: float, t_o_hat_mps2: float, tau_o_hat_n_m: Sequence[float],
                    t_s: np.ndarray, thrust_mps2: np.ndarray, need_n_m: np.ndarray, stride: int = 100,
                    tol: float = 1e-3) -> PerchAuthority:
    """For every ``stride``-th sample of the reference: thrust m (T + T_o_hat), pitch torque tau_o_hat + need in
    the mapper's nominal model (:func:`mapper_feasible`); where the drive cannot give it all, the largest share
    of the need it can give (bisection to ``tol``). Returns the worst sample (the first of equal ones)."""
    t_s, thrust_mps2, need_n_m = (np.asarray(a, dtype=float) for a in (t_s, thrust_mps2, need_n_m))
    if not (len(t_s) == len(thrust_mps2) == len(need_n_m)) or len(t_s) == 0:
        raise ValueError("t_s, thrust_mps2 and need_n_m must be equally long and not empty")
    off = tuple(float(v) for v in tau_o_hat_n_m)
    idx = list(range(0, len(t_s), max(1, int(stride))))
    if idx[-1] != len(t_s) - 1:
        idx.append(len(t_s) - 1)
    worst, short = None, 0
    for i in idx:
        thrust = mass_kg * (float(thrust_mps2[i]) + t_o_hat_mps2)
        feasible = mapper_feasible(params, thrust)
        need = float(need_n_m[i])

        def ok(frac: float) -> bool:
            return feasible((off[0], off[1] + frac * need, off[2]))
        if ok(1.0):
            share = 1.0
        else:
            short += 1
            lo, hi = 0.0, 1.0
            if not ok(0.0):
                hi = 0.0                 # not even the hover with the offset cancelled, at this thrust
            while hi - lo > tol:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if ok(mid) else (lo, mid)
            share = lo
        if worst is None or share < worst[0]:
            worst = (share, i, thrust)
    share, i, thrust = worst
    k = int(np.argmax(np.abs(need_n_m)))
    return PerchAuthority(share, float(t_s[i]), float(need_n_m[i]), share * float(need_n_m[i]), thrust, len(idx),
                          short, float(need_n_m[k]))


def reference_perch_authority(params: MapperParams, mass_kg: float, inertia_j_kgm2: float, t_o_hat_mps2: float,
                              tau_o_hat_n_m: Sequence[float], reference, stride: int = 100) -> PerchAuthority:
    """:func:`perch_authority` over the approach (:func:`approach_samples`) of a perching reference (an object
    with ``t_s``, ``state2d``, ``u_ff`` and ``meta['xi_per_s']``, bee_ilc.trajectory.ReferenceTrajectory), the drag
    b_w = xi m of the model the reference was made with, h_w of the mapper's model, J_j of the controller's."""
    n = approach_samples(reference.state2d)
    need = perch_pitch_need_n_m(reference.state2d[:n], reference.u_ff[:n], inertia_j_kgm2, params.h_w_m,
                                float(reference.meta["xi_per_s"]) * mass_kg)
    return perch_authority(params, mass_kg, t_o_hat_mps2, tau_o_hat_n_m, reference.t_s[:n], reference.u_ff[:n, 0],
                           need, stride)


def perch_verdict(pa: PerchAuthority, min_share: float, when: str) -> tuple[bool, str]:
    """(perch?, message): the perch is refused (the robot may still hover) when less than ``min_share`` of the
    reference's pitch torque need fits the drive at some sample."""
    line = pa.diagnosis()
    if pa.share < min_share:
        return False, (f"perch refused {when}: {line}, below the {min_share * 100:.0f} % needed to reach the wall; "
                       f"the robot hovers but cannot fly this reference (the ILC adds no drive authority)")
    return True, f"perch authority {when}: {line} (>= {min_share * 100:.0f} % needed)"
