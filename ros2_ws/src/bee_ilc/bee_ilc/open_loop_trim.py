"""Open-loop trimming (sec. 5.2): the residual torque offset from a short open-loop flight.

In the controller's ``open_loop`` mode the robot flies with constant thrust and tau_c = tau_o_hat,
no feedback, so eq. 2 (J w_dot = tau_c - tau_o - w x J w) gives, while the rates are small,
    tau_o = tau_o_hat - J w_dot.
The flight is open loop from its first sample: until the controller arms (a few mocap samples for a
valid estimate) its window loop already commands thrust m (g + T_o_hat) and tau_o_hat
(:mod:`bee_control.window_loop`). w_dot comes from the mocap attitude: the rotation vector phi of
R0^T R (R0 the first pose used) is fitted by a quadratic in time per body axis from the start until
the robot has rotated by ``max_tilt_rad`` (at most ``max_fit_s``); w_dot ~ phi_ddot = 2 c2. Roll and pitch, and
yaw when ``inertia_yaw_kgm2`` is given: the yaw offset is small (~0.1 uNm) but so is J_k (a third of J_i), and a
yaw error of 0.3 uNm spins the robot by 0.2 rad in ~30 ms, which ends the fit window of every flight after ~15
samples and leaves roll and pitch to a noisy fit; corrected, the next flights fit the full window. The lab repeats such flights, each with the corrected
estimate, until the robot lifts off without tipping (sec. 5.2: 'short, unstable open-loop flights
that last less than 0.4 s each').
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from bee_common.schema import param

MODE_OPEN_LOOP = 6   # bee_msgs/ControllerState.MODE_OPEN_LOOP


@dataclasses.dataclass(frozen=True)
class OpenLoopTrimParams:
    skip_s: float = param(0.0, 0.0, 0.3, "s", "ignore this long after the first sample (a take-off transient)")
    max_tilt_rad: float = param(0.2, 0.05, 1.5, "rad", "use the flight until it has rotated this far ...")
    max_fit_s: float = param(0.1, 0.01, 0.4, "s", "... or for this long (later, drag and the lateral motion "
                             "it causes dominate the rotation)")
    min_samples: int = param(8, 4, 1000, "", "mocap samples needed for the fit")
    inertia_kgm2: tuple = param((2.0e-9, 2.0e-9), 1e-12, 1e-6, "kg m^2", "J_i, J_j (the controller's)")
    inertia_yaw_kgm2: float = param(0.0, 0.0, 1e-6, "kg m^2", "J_k (the controller's); 0: yaw not trimmed")
    gain: float = param(1.0, 0.0, 1.5, "", "fraction of the measured residual applied to tau_o_hat")


@dataclasses.dataclass(frozen=True)
class OpenLoopTrimResult:
    tau_o_hat_flown_n_m: tuple   # (3,) the estimate the flight cancelled
    residual_n_m: tuple          # (2,) tau_o - tau_o_hat about body i, j
    tau_o_hat_new_n_m: tuple     # (3,) corrected estimate (yaw unchanged)
    alpha_radps2: tuple         # (2,) fitted body angular acceleration
    samples: int
    window_s: tuple             # (start, end) of the fitted samples, sim time
    thrust_offset_mps2: float = math.nan   # T_o from the vertical acceleration (nan without positions)
    yaw_residual_n_m: float = math.nan      # tau_o - tau_o_hat about body k (nan: yaw not trimmed)
    yaw_alpha_radps2: float = math.nan


class OpenLoopTrimError(ValueError):
    """The flight cannot be used (no open-loop segment, too few samples)."""


def residual_torque(mocap_t_s, mocap_quat_xyzw, state_t_s, state_mode, state_tau_o_n_m,
                    params: OpenLoopTrimParams = OpenLoopTrimParams(), mocap_pos_m=None,
                    thrust_mps2: float = math.nan, gravity_mps2: float = 9.81) -> OpenLoopTrimResult:
    """The residual torque of one open-loop flight (arrays as in a flight record, times in s).

    With the mocap positions and the flight's constant commanded normalised thrust ``thrust_mps2``
    (T_c of eq. 20) also the thrust offset over the same samples: eq. 3 along K while the tilt is
    small, Z_ddot = Gamma cos(tilt) - g with Gamma = T_c - T_o, so T_o = T_c - (Z_ddot + g) / cos(tilt)
    (Z_ddot = 2 c2 of a quadratic fit; the thrust lag of eq. 4, a few ms, is short against the fit)."""
    state_mode = np.asarray(state_mode)
    sel = np.flatnonzero(state_mode == MODE_OPEN_LOOP)
    if sel.size == 0:
        raise OpenLoopTrimError("no open-loop segment (controller mode open_loop) in the record")
    st = np.asarray(state_t_s, dtype=float)
    t1 = float(st[sel[-1]])
    flown = tuple(float(v) for v in np.asarray(state_tau_o_n_m, dtype=float)[sel[0]])
    mt = np.asarray(mocap_t_s, dtype=float)
    mq = np.asarray(mocap_quat_xyzw, dtype=float)
    if mt.size == 0:
        raise OpenLoopTrimError("no mocap samples in the record")
    use = np.flatnonzero((mt >= mt[0] + params.skip_s) & (mt <= min(t1, mt[0] + params.skip_s + params.max_fit_s)))
    if use.size < params.min_samples:
        raise OpenLoopTrimError(f"{use.size} mocap samples in the open-loop flight after {params.skip_s} s "
                                f"(need {params.min_samples})")
    from scipy.spatial.transform import Rotation   # here: scipy.spatial costs ~0.8 s to import
    rot = Rotation.from_quat(mq[use])
    phi = (rot[0].inv() * rot).as_rotvec()          # body-frame rotation since the first sample
    angle = np.linalg.norm(phi, axis=1)
    beyond = np.flatnonzero(angle > params.max_tilt_rad)
    n = int(beyond[0]) if beyond.size else use.size
    if n < params.min_samples:
        raise OpenLoopTrimError(f"the robot rotated {math.degrees(params.max_tilt_rad):.0f} deg within "
                                f"{n} samples (need {params.min_samples}): start from a closer estimate")
    t = mt[use[:n]] - mt[use[0]]
    alpha = tuple(float(2.0 * np.polyfit(t, phi[:n, k], 2)[0]) for k in (0, 1))
    res = tuple(-j * a for j, a in zip(params.inertia_kgm2, alpha))     # tau_o - tau_o_hat = -J w_dot
    yaw_alpha, yaw_res, yaw_new = math.nan, math.nan, flown[2]
    if params.inertia_yaw_kgm2 > 0.0:
        yaw_alpha = float(2.0 * np.polyfit(t, phi[:n, 2], 2)[0])
        yaw_res = -params.inertia_yaw_kgm2 * yaw_alpha
        yaw_new = flown[2] + params.gain * yaw_res
    new = (flown[0] + params.gain * res[0], flown[1] + params.gain * res[1], yaw_new)
    t_o = math.nan
    if mocap_pos_m is not None and math.isfinite(thrust_mps2):
        z = np.asarray(mocap_pos_m, dtype=float)[use[:n], 2]
        zdd = float(2.0 * np.polyfit(t, z, 2)[0])
        cos_tilt = float(np.mean(rot[:n].as_matrix()[:, 2, 2]))
        t_o = float(thrust_mps2 - (zdd + gravity_mps2) / max(cos_tilt, 0.5))
    return OpenLoopTrimResult(flown, res, new, alpha, n, (float(mt[use[0]]), float(mt[use[n - 1]])), t_o,
                              yaw_res, yaw_alpha)


def residual_torque_from_record(rec, params: OpenLoopTrimParams = OpenLoopTrimParams(),
                                thrust_mps2: float = math.nan, gravity_mps2: float = 9.81) -> OpenLoopTrimResult:
    """:func:`residual_torque` of a :class:`bee_ilc.flight_data.FlightRecord` (with ``thrust_mps2``, the
    flight's commanded T_c, also its thrust offset)."""
    tau = np.stack([rec.state_est["tau_o_x"], rec.state_est["tau_o_y"], rec.state_est["tau_o_z"]], axis=1)
    return residual_torque(rec.mocap_t_s, rec.mocap_quat, rec.state_t_s, rec.state_mode, tau, params,
                           rec.mocap_pos, thrust_mps2, gravity_mps2)
