"""Sample times of a block on the 10 kHz grid, independent of how a run is cut into blocks."""
from __future__ import annotations


_SNAP = 1e-9   # residual below this many sample periods counts as on the grid


def block_grid(t0_s: float, dt_s: float) -> tuple[int, float]:
    """(k0, r0) with t0_s = k0 dt_s + r0: r0 = 0 when t0_s is on the grid (lockstep), else the offset
    (real-time stamps)."""
    k0 = round(t0_s / dt_s)
    r0 = t0_s - k0 * dt_s
    return k0, (0.0 if abs(r0) < _SNAP * dt_s else r0)


def sample_time(k0: int, r0: float, k: int, dt_s: float) -> float:
    """Time of sample ``k`` of a block starting at grid index ``k0`` (+ ``r0``): the same float for the
    same instant whether it is sample 20 of one 4 ms block or sample 0 of the second 2 ms block."""
    return (k0 + k) * dt_s + r0


__all__ = ["block_grid", "sample_time"]
