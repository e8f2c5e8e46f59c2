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
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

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
