"""VICON-like motion-capture emulator core (sec. 5.1: 500 Hz, 4 markers, sub-mm noise).

Plain Python core.  Per frame: gaussian position noise, a small random rotation as orientation
noise, a fixed latency, occlusion dropouts (optionally in bursts), extra tracking losses near the
wall (the paper's fig. 14 shows tracking jumps at the wall) and rare outliers.

Quaternion sign: every delivered quaternion is normalised and kept in the hemisphere of the
previously delivered one (q . q_prev >= 0), the first of a seed with w >= 0 - continuous through
w = 0 during tumbles, so derivative filters downstream never see a sign flip.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from bee_common.rotations import quat_exp, quat_mul
from bee_common.schema import param


@dataclass(frozen=True)
class MocapParams:
    """Motion-capture model.  P paper, E estimate."""

    period_s: float = param(2.0e-3, 1e-4, 1.0, "s", "frame period (P: 500 Hz VICON, sec. 5.1)")
    latency_s: float = param(2.0e-3, 0.0, 0.1, "s", "delivery = capture + latency (E: VICON + bridge)")
    unmodelled_latency_s: float = param(0.0, 0.0, 0.1, "s",
                                        "part of the latency the capture stamp does not show: the pose is this much "
                                        "older than its stamp, so the controller's latency compensation falls short "
                                        "by it (sec. 6.1 'latency'; E); <= latency_s")
    position_noise_m: float = param(1.5e-4, 0.0, 0.01, "m", "std of the position noise per axis (E: sub-mm, 0.3 m volume)")
    orientation_noise_rad: float = param(5.0e-3, 0.0, 0.5, "rad",
                                         "std per axis of the small noise rotation (E: 4 markers on a 3 cm span)")
    dropout_prob: float = param(0.01, 0.0, 0.99, "", "long-run fraction of frames lost to occlusion (E)")
    dropout_burst_frames: float = param(3.0, 1.0, 1000.0, "frames", "mean length of an occlusion burst, 1 = isolated losses (E)")
    near_wall_distance_m: float = param(0.015, 0.0, 1.0, "m", "closer than this to the wall counts as near the wall (E)")
    near_wall_loss_prob: float = param(0.2, 0.0, 1.0, "", "extra per-frame loss probability near the wall (E: fig. 14 tracking jumps)")
    outlier_prob: float = param(1e-3, 0.0, 1.0, "", "probability that a delivered frame is an outlier (E)")
    outlier_size_m: float = param(0.01, 0.0, 1.0, "m", "position jump of an outlier (random direction) (E)")

    def validate(self) -> None:
        if self.unmodelled_latency_s > self.latency_s:
            raise ValueError(f"parameter 'unmodelled_latency_s' = {self.unmodelled_latency_s} must not exceed "
                             f"latency_s = {self.latency_s} (a pose cannot be stamped after its delivery)")
        if self.dropout_prob > 0.0 and self.dropout_prob >= self.dropout_burst_frames / (self.dropout_burst_frames + 1.0):
            raise ValueError(f"parameter 'dropout_prob' = {self.dropout_prob} is too large for bursts of "
                             f"{self.dropout_burst_frames} frames (must be < L/(L+1))")


@dataclass(frozen=True)
class MocapSample:
    """One delivered frame: world-frame pose, xyzw quaternion (normalised, sign-continuous)."""

    capture_time_s: float     # the stamp: true capture instant + unmodelled_latency_s
    delivery_time_s: float
    position_m: tuple
    quat_xyzw: tuple
    outlier: bool  # ground-truth label for tests and diagnostics; consumers must not use it


class MocapEmulator:
    """Frames on the grid t = k * period_s; ``capture`` returns a sample, or None when lost."""

    def __init__(self, params: MocapParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._reset_state()

    def _reset_state(self) -> None:
        self._next_frame = -math.inf
        self._in_burst = False
        self._prev_q: tuple | None = None
        self.frames = 0   # frames due so far
        self.dropped = 0  # of which lost (occlusion, near-wall loss)

    def reseed(self, seed: int) -> None:
        """Fresh generator from ``seed`` and a fresh frame schedule / burst / sign state."""
        self._rng = np.random.default_rng(int(seed))
        self._reset_state()

    def _lost(self, near_wall: bool) -> bool:
        p = self.params
        burst = False
        if p.dropout_prob > 0.0:
            leave = 1.0 / p.dropout_burst_frames
            enter = p.dropout_prob * leave / (1.0 - p.dropout_prob)
            u = float(self._rng.random())
            self._in_burst = (u >= leave) if self._in_burst else (u < enter)
            burst = self._in_burst
        wall = near_wall and p.near_wall_loss_prob > 0.0 and float(self._rng.random()) < p.near_wall_loss_prob
        return burst or wall

    def capture(self, t_s: float, position_m: Sequence[float], quat_xyzw: Sequence[float],
                near_wall: bool) -> MocapSample | None:
        """The frame due at ``t_s`` (true pose at t_s), None when no frame is due or it is lost.

        A frame is due when t_s reaches the next grid instant k * period_s (to 1e-6 of a period);
        calling every frame instant or every plant step both work.  ``near_wall``: the caller's
        test (distance to the wall < ``near_wall_distance_m``).
        """
        p = self.params
        if len(position_m) != 3 or len(quat_xyzw) != 4:
            raise ValueError("position_m must have 3 and quat_xyzw 4 elements")
        k = math.floor(t_s / p.period_s + 1e-6)
        if k * p.period_s < self._next_frame - 1e-6 * p.period_s:
            return None
        self._next_frame = (k + 1) * p.period_s
        self.frames += 1
        if self._lost(near_wall):
            self.dropped += 1
            return None
        rng = self._rng
        noise = rng.standard_normal(6).tolist()
        pos = [float(c) + p.position_noise_m * e for c, e in zip(position_m, noise[:3])]
        outlier = p.outlier_prob > 0.0 and float(rng.random()) < p.outlier_prob
        if outlier:
            d = rng.standard_normal(3)
            d *= p.outlier_size_m / max(float(np.linalg.norm(d)), 1e-12)
            pos = [c + float(e) for c, e in zip(pos, d)]
        s = p.orientation_noise_rad
        q = quat_mul(quat_xyzw, quat_exp(s * noise[3], s * noise[4], s * noise[5]))
        n = math.sqrt(sum(c * c for c in q))
        q = tuple(c / n for c in q)
        ref = self._prev_q if self._prev_q is not None else (0.0, 0.0, 0.0, 1.0)
        if sum(a * b for a, b in zip(q, ref)) < 0.0:
            q = tuple(-c for c in q)
        self._prev_q = q
        return MocapSample(capture_time_s=float(t_s) + p.unmodelled_latency_s, delivery_time_s=float(t_s) + p.latency_s,
                           position_m=tuple(pos), quat_xyzw=q, outlier=bool(outlier))
