"""The hover gate's |S_tau_hat| threshold derived from the robot's own settled hover (sec. 4.4, issue 14).

The perch starts when the robot is near the setpoint and "the attitude dynamics are stable as measured by the
weighted l2 norm of S_tau_hat" (sec. 4.4; the paper gives no number) for ``modes.hover_dwell_s``. A fixed
threshold measured on one robot (config/controller.yaml ``modes.s_tau_gate_radps``, 2.5 rad/s from the default
robot's noise) never holds for a full dwell on a noisier build: its settled hover is noisier, not less settled.

Rule (:func:`derive_gate`): from closed-loop hover flights of the robot itself (its trimming flights), take the
weighted |S_tau_hat| samples from ``settle_s`` after the start of each flight, and for every sample the largest
value over the dwell before it (``dwell_max``: the gate holds at that sample exactly when this is below the
threshold). The derived threshold stays the configured one while that would have held at ``keep_fraction`` of these samples or more (the
gate opens on this robot: loosening it only lets the perch start from a less settled hover); otherwise it is the
``open_fraction`` quantile of the dwell maxima: the level under which the robot's own settled hover stayed for a
full dwell at that fraction of its samples, i.e. "as settled as the calmest part of its own hover". It is never
below the configured threshold and never above ``max_radps`` (beyond that the hover is not settled by any measure;
the campaign then flies with ``max_radps`` and says so).

The discard rule of sec. 4.4 (``ilc.start_s_tau_max``, judged on the last hover sample the gate judged) keeps
its ratio to the gate in force (:func:`discard_s_tau_max`), so an attempt that passed a derived gate is not
discarded for the |S_tau_hat| the gate accepted.

Numbers in, numbers out: no ROS.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import Sequence

import numpy as np

from bee_common.schema import param


@dataclasses.dataclass(frozen=True)
class HoverGateRuleParams:
    """How the campaign derives the hover gate's |S_tau_hat| threshold (config/campaign.yaml, ``hover_gate_*``)."""
    enabled: bool = param(True, doc="derive the threshold from the trimming flights (false: the configured one)")
    flights: int = param(2, 1, 50, "", "the last this many trimming flights of the phase that held the hover")
    settle_s: float = param(1.0, 0.0, 60.0, "s", "use samples from this long after the flight's first sample "
                            "(the trimming flight's transient excluded)")
    keep_fraction: float = param(0.1, 0.0, 1.0, "", "keep the configured threshold while it would have held at this "
                                 "fraction of the settled hover's samples or more (it opens: do not loosen it)")
    open_fraction: float = param(0.25, 0.01, 0.99, "", "else the quantile of the dwell maxima: the gate would have "
                                 "held at this fraction of the settled hover's samples")
    max_radps: float = param(6.0, 0.0, 100.0, "rad/s", "never above this (a hover this unsettled is not settled)")
    min_samples: int = param(100, 1, 1_000_000, "", "fewer dwell maxima than this: keep the configured threshold")


@dataclasses.dataclass(frozen=True)
class DerivedGate:
    """The threshold to fly with and how it came about (for the campaign's log and report)."""
    s_tau_gate_radps: float      # the threshold to fly with
    derived_radps: float         # the quantile before clipping (nan: not enough samples)
    configured_radps: float
    samples: int                 # dwell maxima used
    median_radps: float          # median weighted |S_tau_hat| of the settled samples (nan: none)
    basis: str                   # one line: why this threshold

    @property
    def changed(self) -> bool:
        return self.s_tau_gate_radps != self.configured_radps


def weighted_norm(s_tau: np.ndarray, weights: Sequence[float]) -> np.ndarray:
    """sqrt(sum_i w_i S_i^2) of each row of ``s_tau`` (N, 3): the gate's norm (flight_manager.gate_kernel)."""
    s = np.asarray(s_tau, dtype=float).reshape(-1, 3)
    return np.sqrt(np.sum(np.asarray(weights, dtype=float) * s * s, axis=1))


def dwell_max(t_s: np.ndarray, values: np.ndarray, dwell_s: float) -> np.ndarray:
    """For every sample i with t_i >= t_0 + dwell_s: max of ``values`` over the samples with
    t_i - dwell_s <= t <= t_i (the gate with this threshold holds at i exactly when it is <= the threshold).
    ``t_s`` ascending. Non-finite values count as +inf (the gate does not hold over them)."""
    t = np.asarray(t_s, dtype=float)
    v = np.where(np.isfinite(values), np.asarray(values, dtype=float), math.inf)
    out = []
    q: collections.deque = collections.deque()     # indices with decreasing values
    lo = 0
    for i in range(t.size):
        while q and v[q[-1]] <= v[i]:
            q.pop()
        q.append(i)
        while t[lo] < t[i] - dwell_s:
            lo += 1
        while q[0] < lo:
            q.popleft()
        if t[i] - t[0] >= dwell_s:
            out.append(v[q[0]])
    return np.asarray(out, dtype=float)


def derive_gate(flights: Sequence[tuple[np.ndarray, np.ndarray]], configured_radps: float, dwell_s: float,
                p: HoverGateRuleParams) -> DerivedGate:
    """The threshold from hover flights ``(t_s, weighted |S_tau_hat|)`` (each one flight of the robot in closed-loop
    hover, samples in time order); ``configured_radps``, ``dwell_s``: the controller's ``modes.s_tau_gate_radps`` and
    ``modes.hover_dwell_s``."""
    flights = list(flights)[-p.flights:]
    maxima, settled = [], []
    for t, s in flights:
        t = np.asarray(t, dtype=float)
        s = np.asarray(s, dtype=float)
        if t.size == 0:
            continue
        sel = t >= t[0] + p.settle_s
        if sel.sum() < 2:
            continue
        settled.append(s[sel])
        maxima.append(dwell_max(t[sel], s[sel], dwell_s))
    m = np.concatenate(maxima) if maxima else np.zeros(0)
    med = float(np.median(np.concatenate(settled))) if settled else math.nan
    if not p.enabled:
        return DerivedGate(configured_radps, math.nan, configured_radps, int(m.size), med,
                           f"configured {configured_radps:.2f} rad/s (derivation off)")
    if m.size < p.min_samples:
        return DerivedGate(configured_radps, math.nan, configured_radps, int(m.size), med,
                           f"configured {configured_radps:.2f} rad/s ({m.size} dwell maxima from {len(flights)} "
                           f"hover flight(s), fewer than {p.min_samples})")
    held = float(np.mean(m <= configured_radps))
    if held >= p.keep_fraction:
        return DerivedGate(configured_radps, math.nan, configured_radps, int(m.size), med,
                           f"configured {configured_radps:.2f} rad/s: it would have held at {held:.0%} of the settled "
                           f"hover in {len(maxima)} trimming flight(s) (keep at >= {p.keep_fraction:.0%}; median "
                           f"sample {med:.2f})")
    derived = float(np.quantile(m, p.open_fraction))
    gate = min(max(derived, configured_radps), max(p.max_radps, configured_radps))
    how = (f"the configured {configured_radps:.2f} would have held at {held:.0%} of the settled hover; the "
           f"{p.open_fraction:.0%} quantile of the {dwell_s:g}-s maxima of weighted |S_tau| in {len(maxima)} "
           f"trimming flight(s) is {derived:.2f} rad/s (median sample {med:.2f})")
    if gate == derived:
        basis = f"derived {gate:.2f} rad/s: {how}"
    elif derived < configured_radps:
        basis = f"configured {gate:.2f} rad/s: {how}, below it"
    else:
        basis = f"capped at {gate:.2f} rad/s: {how}, above hover_gate_max_radps (the hover is not settled)"
    return DerivedGate(gate, derived, configured_radps, int(m.size), med, basis)


def discard_s_tau_max(start_s_tau_max: float, configured_gate_radps: float, gate_radps: float) -> float:
    """Sec. 4.4 discard threshold for an attempt flown with the gate ``gate_radps``: ``ilc.start_s_tau_max`` keeps
    its ratio to the configured gate (3.0 / 2.5 in config/), never below ``start_s_tau_max`` itself."""
    if not (math.isfinite(gate_radps) and gate_radps > 0.0) or configured_gate_radps <= 0.0:
        return start_s_tau_max
    return start_s_tau_max * max(1.0, gate_radps / configured_gate_radps)
