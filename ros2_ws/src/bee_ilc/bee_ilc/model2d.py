"""Planar (I-K plane) perching model of section 4.1, eq. (43)-(45), vectorised over samples.

State  X = [X, X_dot, Z, Z_dot, theta, theta_dot, Gamma]   (eq. 43; m, m/s, m, m/s, rad, rad/s, m/s^2)
Input  U = [T, tau_bar]                                     (eq. 44; m/s^2, rad/s^2)

Sign convention (docs/conventions.md): theta is measured about -J, so theta > 0 tilts the thrust
axis k towards -I and eq. (45) holds as printed: X_ddot = -Gamma sin(theta) - xi X_dot.
Every function accepts arrays with any leading shape (..., 7) / (..., 2).  Plain Python, no rclpy.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from bee_common.schema import param

N_STATE = 7
N_INPUT = 2
STATE_NAMES = ("X", "X_dot", "Z", "Z_dot", "theta", "theta_dot", "Gamma")
STATE_UNITS = ("m", "m/s", "m", "m/s", "rad", "rad/s", "m/s^2")


@dataclasses.dataclass(frozen=True)
class Model2dParams:
    """Constants of the planar model (eq. 45)."""

    xi_per_s: float = param(
        2.0, 0.0, 50.0, "1/s",
        "linear lateral damping xi = b_w / m; ~2.0 1/s for the 100 mg perching robot "
        "(robot-parameters.md: b_w ~2.0e-4 N s/m, dd292/Robofly_simulator; estimate E)")
    gamma_per_s: float = param(
        150.0, 1.0, 2000.0, "1/s",
        "thrust envelope lag of eq. 4 (Gamma_dot = -gamma (Gamma - T)); ~150 1/s matches the "
        "6-7 ms envelope lag of the simulated zeta~0.2, 120 Hz resonator (estimate E)")
    g_mps2: float = param(9.81, 9.0, 10.5, "m/s^2", "gravitational acceleration")


def _split(state: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    state = np.asarray(state, dtype=float)
    u = np.asarray(u, dtype=float)
    if state.shape[-1:] != (N_STATE,):
        raise ValueError(f"state must have shape (..., 7), got {state.shape}")
    if u.shape[-1:] != (N_INPUT,):
        raise ValueError(f"u must have shape (..., 2), got {u.shape}")
    return state, u


def derivative(state: np.ndarray, u: np.ndarray, params: Model2dParams) -> np.ndarray:
    """dX/dt = f(X, U) of eq. (45); state (..., 7), u (..., 2) -> (..., 7)."""
    state, u = _split(state, u)
    xd, zd = state[..., 1], state[..., 3]
    th, thd, gam = state[..., 4], state[..., 5], state[..., 6]
    out = np.empty(np.broadcast_shapes(state.shape, u.shape[:-1] + (N_STATE,)))
    # eq. (45): X_ddot = -Gamma sin(theta) - xi X_dot, Z_ddot = Gamma cos(theta) - g,
    #           theta_ddot = tau_bar, Gamma_dot = -gamma (Gamma - T)
    out[..., 0] = xd
    out[..., 1] = -gam * np.sin(th) - params.xi_per_s * xd
    out[..., 2] = zd
    out[..., 3] = gam * np.cos(th) - params.g_mps2
    out[..., 4] = thd
    out[..., 5] = u[..., 1]
    out[..., 6] = -params.gamma_per_s * (gam - u[..., 0])
    return out


def jacobians(state: np.ndarray, u: np.ndarray,
              params: Model2dParams) -> tuple[np.ndarray, np.ndarray]:
    """LTV matrices of eq. (60): A = df/dX (..., 7, 7) and B = df/dU (..., 7, 2)."""
    state, u = _split(state, u)
    lead = np.broadcast_shapes(state.shape[:-1], u.shape[:-1])
    th, gam = state[..., 4], state[..., 6]
    s, c = np.sin(th), np.cos(th)
    a = np.zeros(lead + (N_STATE, N_STATE))
    b = np.zeros(lead + (N_STATE, N_INPUT))
    # eq. (60): A(t) = df/dX along (X, U)
    a[..., 0, 1] = 1.0
    a[..., 1, 1] = -params.xi_per_s
    a[..., 1, 4] = -gam * c
    a[..., 1, 6] = -s
    a[..., 2, 3] = 1.0
    a[..., 3, 4] = -gam * s
    a[..., 3, 6] = c
    a[..., 4, 5] = 1.0
    a[..., 6, 6] = -params.gamma_per_s
    # eq. (60): B(t) = df/dU
    b[..., 5, 1] = 1.0
    b[..., 6, 0] = params.gamma_per_s
    return a, b


def hover_state(params: Model2dParams) -> np.ndarray:
    """Upright hover at the origin: Gamma = g, everything else zero; shape (7,)."""
    x = np.zeros(N_STATE)
    x[6] = params.g_mps2
    return x


def simulate_rk4(x0: np.ndarray, t_s: np.ndarray, u_of_t: Callable[[float], np.ndarray],
                 params: Model2dParams) -> np.ndarray:
    """Integrate eq. (45) with classical RK4 on the grid ``t_s`` (n,); returns states (n, 7).

    ``u_of_t(t_s) -> (2,)`` is evaluated at the step ends and midpoints, so it can model an input
    delay or bias.  A per-step loop: meant for tests and model checks, not for the hot path.
    """
    t_s = np.asarray(t_s, dtype=float)
    if t_s.ndim != 1 or t_s.size < 1:
        raise ValueError(f"t_s must be a non-empty 1-D array, got shape {t_s.shape}")
    x = np.array(x0, dtype=float)
    if x.shape != (N_STATE,):
        raise ValueError(f"x0 must have shape (7,), got {x.shape}")
    out = np.empty((t_s.size, N_STATE))
    out[0] = x
    for k in range(t_s.size - 1):
        t, h = t_s[k], t_s[k + 1] - t_s[k]
        k1 = derivative(x, u_of_t(t), params)
        k2 = derivative(x + 0.5 * h * k1, u_of_t(t + 0.5 * h), params)
        k3 = derivative(x + 0.5 * h * k2, u_of_t(t + 0.5 * h), params)
        k4 = derivative(x + h * k3, u_of_t(t + h), params)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[k + 1] = x
    return out
