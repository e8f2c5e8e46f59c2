"""Piezo actuator + transmission + wing: drive voltages -> stroke angles -> body-frame wing wrench.

Plain Python core (no rclpy; numba kernels on the same source).  Two parts share one calibration (:class:`ActuatorCalibration`):

* the **time-domain model** (:class:`Actuation`; its per-sample equations are the bee_common.jit
  kernels :func:`wing_wrench_kernel`, :func:`wrench_block_kernel`), used by the plant at 10 kHz: per wing a linear
  second-order system (sec. 2.1) with an optional first-order piezo lag, integrated exactly per
  drive sample (zero-order hold), and instantaneous quasi-steady wing forces;
* the **stroke-averaged model** (:func:`stroke_averaged_wrench`, :func:`stroke_averaged_body_wrench`)
  and its inverse (:func:`drive_for_wrench`): closed forms for a steady drive, which the drive mapper
  mirrors with its own *nominal* calibration.

Conventions (body frame, docs/conventions.md): i forward (roll axis), j left (pitch axis), k up.
Wing ``0`` is the left wing (root towards +j), wing ``1`` the right wing.  The stroke angle phi_w
is mirror-symmetric: phi_w > 0 moves that wing's centre of pressure forward (+i); a positive
voltage above mid-rail moves both wings forward.

Drive waveform (what the mapper must generate), carrier phase p = 2 pi f_c t + p0:

    V_left  = V_mid + bias_v + A_left  * (sin p + (split/2) sin 2p)
    V_right = V_mid + bias_v + A_right * (sin p - (split/2) sin 2p)

clipped by the amplifier to [0, V_rail].  The second harmonic makes the forward and backward
half-strokes of a wing differ in speed (split cycle); it has opposite signs on the two wings, so
the mean drag forces form a yaw couple.  |split| <= 1; the waveform peak is
``A * carrier_peak(split)`` (1 at split = 0, 1.299 at |split| = 1).

Wing model per wing w (s_w = +1 left, -1 right; n = unit thrust direction of eq. 19,
n ~ k + eps_i i - eps_j j):

    u_w       = clip(V_w, 0, V_rail) - V_mid                        input (V)
    y_w'      = (u_w - y_w) / lag_w              (y_w = u_w when lag_w = 0)
    phi_w''   = wn_w^2 (G_w y_w - (phi_w - phi0_w)) - 2 zeta_w wn_w phi_w'     (sec. 2.1)
    L_w       = k_L phi_w'^2                  lift, along n
    D_w       = -k_D phi_w' (|phi_w'| + a_w phi_w')   drag along i (a_w: up/down-stroke asymmetry)
    p_w       = (r_cp sin phi_w, s_w r_cp, h_w)        centre of pressure (body frame)
    F = sum_w (L_w n + D_w i),   tau = sum_w p_w x (L_w n + D_w i)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from bee_common.jit import kernel, on_warm_up
from bee_common.schema import param

WING_SIGN = (1.0, -1.0)  # s_w: left wing at +j, right wing at -j
_8_OVER_3PI = 8.0 / (3.0 * math.pi)


@dataclass(frozen=True)
class ActuatorCalibration:
    """Drive -> wing-wrench calibration of one robot (pairs are (left, right)).

    The plant builds the TRUE calibration (nominal + the robot's errors); the mapper loads its
    own nominal copy.  Status letters refer to shared/robot-parameters.md (P paper, C public
    RoboBee-lineage code, E estimate).
    """

    v_mid_v: float = param(150.0, 0.0, 1000.0, "V", "mid-rail voltage, the zero of the drive (P: half the 300 V rail, sec. 2.1)")
    v_rail_v: float = param(300.0, 1.0, 1000.0, "V", "rail voltage; drive clipped to [0, rail] (P: sec. 2.1)")
    carrier_hz: float = param(120.0, 1.0, 1000.0, "Hz", "flapping (carrier) frequency (P: 120 Hz resonance, sec. 2.1)")
    gain_rad_per_v: tuple = param((2.8e-3, 2.8e-3), 0.0, 0.1, "rad/V",
                                  "static stroke gain G per wing (E: 150 V at resonance, zeta 0.2 -> 60 deg stroke amplitude)")
    resonance_hz: tuple = param((120.0, 120.0), 1.0, 1000.0, "Hz", "natural frequency per wing (P: ~120 Hz, sec. 2.1)")
    damping_ratio: tuple = param((0.2, 0.2), 0.01, 2.0, "", "damping ratio per wing (C: ~0.2, pathyun/drake)")
    lag_s: tuple = param((0.0, 0.0), 0.0, 0.01, "s", "first-order piezo/amplifier lag per wing, 0 = none (E)")
    stroke_offset_rad: tuple = param((0.0, 0.0), -0.5, 0.5, "rad", "mechanical mean-stroke offset per wing, + forward (E)")
    drag_asymmetry: tuple = param((0.0, 0.0), -0.5, 0.5, "",
                                  "forward/backward half-stroke drag asymmetry a_w per wing (E; source of a yaw offset)")
    lift_coeff_ns2: float = param(2.661e-9, 0.0, 1e-6, "N s^2",
                                  "k_L: lift = k_L phi_dot^2 per wing (E: max T/W = 1.7 at 100 mg, 150 V amplitude)")
    drag_coeff_ns2: float = param(2.5e-9, 0.0, 1e-6, "N s^2",
                                  "k_D: drag = k_D phi_dot^2 per wing (E: C_D/C_L ~ 0.94 at 45 deg angle of attack)")
    r_cp_m: float = param(9.0e-3, 0.0, 0.05, "m", "spanwise centre of pressure from the body axis (E: 3 cm span, r2 ~ 0.6 R)")
    h_w_m: float = param(1.0e-2, -0.05, 0.05, "m",
                         "height of the wing centre of pressure above the CoM (C: ~9 mm; E: +1 mm for the shims' CoM shift)")
    thrust_misalignment_rad: tuple = param((0.0, 0.0), -0.5, 0.5, "rad",
                                           "(eps_i, eps_j) of eq. 19: thrust along k + eps_i i - eps_j j")

    def validate(self) -> None:
        if not 0.0 < self.v_mid_v < self.v_rail_v:
            raise ValueError(f"parameter 'v_mid_v' = {self.v_mid_v} must lie strictly inside (0, v_rail_v = {self.v_rail_v})")

    def thrust_direction(self) -> tuple[float, float, float]:
        """Unit vector n of eq. 19 in the body frame."""
        ei, ej = self.thrust_misalignment_rad
        s = 1.0 / math.sqrt(1.0 + ei * ei + ej * ej)
        return (ei * s, -ej * s, s)


# ----------------------------------------------------------------------------- waveform
def carrier(phase_rad, split: float):
    """Normalised carrier sin p + (split/2) sin 2p (float or ndarray; left wing uses +split)."""
    return np.sin(phase_rad) + 0.5 * split * np.sin(2.0 * phase_rad)


def carrier_peak(split: float) -> float:
    """max_p |sin p + (s/2) sin 2p| (1 at s = 0)."""
    s = abs(float(split))
    if s < 1e-12:
        return 1.0
    c = (-1.0 + math.sqrt(1.0 + 8.0 * s * s)) / (4.0 * s)
    return math.sqrt(1.0 - c * c) * (1.0 + s * c)


def drive_voltages(calib: ActuatorCalibration, phase_rad, amp_left_v: float, amp_right_v: float,
                   bias_v: float, split: float):
    """(V_left, V_right) of the documented waveform at carrier phase(s) ``phase_rad``, rail-clipped.

    ``phase_rad`` is a float or an ndarray (shape (N,)); returns the same shape twice.
    """
    c = calib.v_mid_v + bias_v
    vl = np.clip(c + amp_left_v * carrier(phase_rad, split), 0.0, calib.v_rail_v)
    vr = np.clip(c + amp_right_v * carrier(phase_rad, -split), 0.0, calib.v_rail_v)
    return vl, vr


def drive_within_rail(calib: ActuatorCalibration, amp_left_v: float, amp_right_v: float,
                      bias_v: float, split: float) -> bool:
    """True when the unclipped waveform stays inside [0, V_rail] (no amplifier saturation)."""
    head = min(calib.v_mid_v + bias_v, calib.v_rail_v - calib.v_mid_v - bias_v)
    return max(amp_left_v, amp_right_v) * carrier_peak(split) <= head + 1e-9


# ----------------------------------------------------------------------------- stroke-averaged model
def _bessel_j(n: int, x: float) -> float:
    """Bessel function of the first kind J_n(x), power series (|x| <~ 4 here)."""
    half = 0.5 * x
    term = half ** n / math.factorial(n)
    total = term
    q = -half * half
    for k in range(1, 40):
        term *= q / (k * (k + n))
        total += term
        if abs(term) < 1e-17 * abs(total) + 1e-300:
            break
    return total


def _wing_response(calib: ActuatorCalibration, w: int, omega_radps: float) -> complex:
    """Complex frequency response H_w(j omega) from (V - V_mid) to phi_w, rad/V."""
    wn = 2.0 * math.pi * calib.resonance_hz[w]
    z = calib.damping_ratio[w]
    h = calib.gain_rad_per_v[w] * wn * wn / complex(wn * wn - omega_radps * omega_radps, 2.0 * z * wn * omega_radps)
    return h / complex(1.0, omega_radps * calib.lag_s[w])


@dataclass(frozen=True)
class StrokeKinematics:
    """Steady stroke of one wing: phi = phi_m + Phi1 sin(th) + Phi2 sin(2 th + beta), th = p + alpha1 (rad)."""

    mean_rad: float
    amp1_rad: float
    amp2_rad: float
    beta_rad: float
    alpha1_rad: float


def stroke_kinematics(calib: ActuatorCalibration, w: int, amp_v: float, bias_v: float,
                      split: float) -> StrokeKinematics:
    """Exact steady-state stroke of wing ``w`` (0 left, 1 right) under the documented waveform."""
    om = 2.0 * math.pi * calib.carrier_hz
    h1 = _wing_response(calib, w, om)
    h2 = _wing_response(calib, w, 2.0 * om)
    a1 = math.atan2(h1.imag, h1.real)
    a2 = math.atan2(h2.imag, h2.real)
    sigma = WING_SIGN[w] * split
    return StrokeKinematics(
        mean_rad=calib.stroke_offset_rad[w] + calib.gain_rad_per_v[w] * bias_v,
        amp1_rad=amp_v * abs(h1), amp2_rad=amp_v * 0.5 * sigma * abs(h2),
        beta_rad=a2 - 2.0 * a1, alpha1_rad=a1)


def _check_drive(amp_left_v: float, amp_right_v: float, split: float) -> None:
    if not (amp_left_v >= 0.0 and math.isfinite(amp_left_v)):
        raise ValueError(f"amp_left_v must be finite and >= 0, got {amp_left_v}")
    if not (amp_right_v >= 0.0 and math.isfinite(amp_right_v)):
        raise ValueError(f"amp_right_v must be finite and >= 0, got {amp_right_v}")
    if not abs(split) <= 1.0:
        raise ValueError(f"split must lie in [-1, 1], got {split}")


def stroke_averaged_body_wrench(calib: ActuatorCalibration, amp_left_v: float, amp_right_v: float,
                                bias_v: float, split: float) -> tuple[float, ...]:
    """Wingbeat-averaged body-frame wrench (Fx, Fy, Fz, tau_i, tau_j, tau_k) in N and N m.

    Closed form for the steady documented waveform without rail clipping; exact in the
    fundamental, first order in the (small, resonance-attenuated) second stroke harmonic Phi2.
    Means over th (J_n Bessel functions of Phi1):
      <phi'^2>        = w^2 (Phi1^2/2 + 2 Phi2^2)
      <phi'|phi'|>    = w^2 (8/(3 pi)) Phi1 Phi2 cos(beta)
      <sin(phi) phi'^2> = w^2 [sin(phi_m) Phi1 J1 + Phi2 cos(phi_m) sin(beta) (Phi1 (J1 + 3 J3)/2 - 8 J2)]
    """
    _check_drive(amp_left_v, amp_right_v, split)
    nx, ny, nz = calib.thrust_direction()
    om2 = (2.0 * math.pi * calib.carrier_hz) ** 2
    r, h = calib.r_cp_m, calib.h_w_m
    fx = fy = fz = tx = ty = tz = 0.0
    for w, amp in ((0, amp_left_v), (1, amp_right_v)):
        k = stroke_kinematics(calib, w, amp, bias_v, split)
        p1, p2, b, pm = k.amp1_rad, k.amp2_rad, k.beta_rad, k.mean_rad
        sq = om2 * (0.5 * p1 * p1 + 2.0 * p2 * p2)
        lift = calib.lift_coeff_ns2 * sq
        drag = -calib.drag_coeff_ns2 * (om2 * _8_OVER_3PI * p1 * p2 * math.cos(b) + calib.drag_asymmetry[w] * sq)
        j1, j2, j3 = _bessel_j(1, p1), _bessel_j(2, p1), _bessel_j(3, p1)
        s_mean = calib.lift_coeff_ns2 * om2 * (
            math.sin(pm) * p1 * j1 + p2 * math.cos(pm) * math.sin(b) * (0.5 * p1 * (j1 + 3.0 * j3) - 8.0 * j2))
        s = WING_SIGN[w]
        fxw = nx * lift + drag
        fx += fxw
        fy += ny * lift
        fz += nz * lift
        # tau = p_w x F_w with p_w = (r sin phi, s r, h)
        tx += s * r * nz * lift - h * ny * lift
        ty += h * fxw - r * nz * s_mean
        tz += r * ny * s_mean - s * r * fxw
    return (fx, fy, fz, tx, ty, tz)


def stroke_averaged_wrench(calib: ActuatorCalibration, amp_left_v: float, amp_right_v: float,
                           bias_v: float, split: float) -> tuple[float, float, float, float]:
    """(thrust_n along k, torque_roll_n_m, torque_pitch_n_m, torque_yaw_n_m), wingbeat-averaged.

    The mapper's nominal model: see :func:`stroke_averaged_body_wrench` (this returns its Fz and
    torques).
    """
    w = stroke_averaged_body_wrench(calib, amp_left_v, amp_right_v, bias_v, split)
    return (w[2], w[3], w[4], w[5])


def max_thrust_n(calib: ActuatorCalibration) -> float:
    """Stroke-averaged thrust at the largest symmetric drive the rail allows (bias 0, split 0), N."""
    amp = min(calib.v_mid_v, calib.v_rail_v - calib.v_mid_v)
    return stroke_averaged_wrench(calib, amp, amp, 0.0, 0.0)[0]


def drive_for_wrench(calib: ActuatorCalibration, thrust_n: float, torque_roll_n_m: float,
                     torque_pitch_n_m: float, torque_yaw_n_m: float, iterations: int = 8,
                     tol: float = 1e-12) -> tuple[float, float, float, float]:
    """Inverse of :func:`stroke_averaged_wrench`: (amp_left_v, amp_right_v, bias_v, split).

    Starts from the decoupled small-signal inverse (thrust and roll from the two amplitudes,
    pitch from the bias, yaw from the split; ``iterations = 0`` returns it) and refines with
    Newton steps on the full closed form (finite-difference Jacobian).  Does not enforce the rail;
    check with :func:`drive_within_rail`.  ValueError when the request is not reachable.
    """
    if not thrust_n > 0.0:
        raise ValueError(f"thrust_n must be > 0, got {thrust_n}")
    target = np.array([thrust_n, torque_roll_n_m, torque_pitch_n_m, torque_yaw_n_m], dtype=float)
    om = 2.0 * math.pi * calib.carrier_hz
    nz = calib.thrust_direction()[2]
    # decoupled initial guess
    c = [0.5 * calib.lift_coeff_ns2 * om * om * abs(_wing_response(calib, w, om)) ** 2 * nz for w in (0, 1)]
    roll_lift = torque_roll_n_m / calib.r_cp_m if calib.r_cp_m > 0 else 0.0
    ll, lr = 0.5 * (thrust_n + roll_lift), 0.5 * (thrust_n - roll_lift)
    if ll <= 0.0 or lr <= 0.0:
        raise ValueError(f"torque_roll_n_m = {torque_roll_n_m} is not reachable with thrust_n = {thrust_n}")
    amp = [math.sqrt(ll / c[0]), math.sqrt(lr / c[1])]
    g_mean = 0.5 * sum(calib.gain_rad_per_v)
    phi0 = 0.5 * sum(calib.stroke_offset_rad)
    pj = sum(amp[w] * abs(_wing_response(calib, w, om)) * _bessel_j(1, amp[w] * abs(_wing_response(calib, w, om)))
             for w in (0, 1))
    arm = calib.r_cp_m * calib.lift_coeff_ns2 * om * om * pj * nz
    sin_m = max(-0.9, min(0.9, -torque_pitch_n_m / arm)) if arm > 0 else 0.0
    bias = (math.asin(sin_m) - phi0) / g_mean if g_mean > 0 else 0.0
    x = np.array([amp[0], amp[1], bias, 0.0])
    # yaw sensitivity for the split guess
    eps = 0.01
    yaw = [stroke_averaged_wrench(calib, x[0], x[1], x[2], s)[3] for s in (-eps, 0.0, eps)]
    dyaw = (yaw[2] - yaw[0]) / (2.0 * eps)
    if abs(dyaw) > 0.0:
        x[3] = max(-0.9, min(0.9, (torque_yaw_n_m - yaw[1]) / dyaw))
    scale = np.array([1.0, calib.r_cp_m, calib.r_cp_m, calib.r_cp_m])
    steps = np.array([1e-3, 1e-3, 1e-3, 1e-4])
    for _ in range(iterations):
        f = np.array(stroke_averaged_wrench(calib, *x)) - target
        if np.max(np.abs(f / scale)) <= tol * thrust_n:
            break
        jac = np.empty((4, 4))
        for m in range(4):
            xp, xm = x.copy(), x.copy()
            xp[m] += steps[m]
            xm[m] -= steps[m]
            if m == 3:  # keep the split inside [-1, 1]
                xp[m], xm[m] = min(xp[m], 1.0), max(xm[m], -1.0)
            elif m < 2:  # and the amplitudes >= 0
                xm[m] = max(xm[m], 0.0)
            jac[:, m] = (np.array(stroke_averaged_wrench(calib, *xp))
                         - np.array(stroke_averaged_wrench(calib, *xm))) / (xp[m] - xm[m])
        try:
            dx = np.linalg.solve(jac, f)
        except np.linalg.LinAlgError as exc:
            raise ValueError(f"wrench ({thrust_n}, {torque_roll_n_m}, {torque_pitch_n_m}, {torque_yaw_n_m}) not reachable") from exc
        x = x - dx
        x[0], x[1] = max(x[0], 0.0), max(x[1], 0.0)
        x[3] = max(-1.0, min(1.0, x[3]))
    if iterations > 0:
        f = np.array(stroke_averaged_wrench(calib, *x)) - target
        if not np.max(np.abs(f / scale)) <= 1e-6 * thrust_n:
            raise ValueError(f"wrench ({thrust_n}, {torque_roll_n_m}, {torque_pitch_n_m}, {torque_yaw_n_m}) "
                             f"not reachable with this calibration (residual {f.tolist()})")
    return (float(x[0]), float(x[1]), float(x[2]), float(x[3]))


# ----------------------------------------------------------------------------- time-domain model
def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small dense matrices)."""
    norm = float(np.max(np.sum(np.abs(m), axis=1)))
    sq = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    a = m / (2.0 ** sq)
    out = np.eye(m.shape[0])
    term = np.eye(m.shape[0])
    for k in range(1, 30):
        term = term @ a / k
        out = out + term
        if np.max(np.abs(term)) < 1e-18:
            break
    for _ in range(sq):
        out = out @ out
    return out


def discrete_wing_model(calib: ActuatorCalibration, w: int, dt_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Exact ZOH discretisation of wing ``w``: x+ = Ad x + Bd u, x = (y, phi - phi0, phi_dot).

    Returns (Ad row-major 9-tuple, Bd 3-tuple).  With lag_s = 0 the y state is unused (row and
    column zero) and phi is driven by the held input directly.
    """
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    wn = 2.0 * math.pi * calib.resonance_hz[w]
    z = calib.damping_ratio[w]
    g = calib.gain_rad_per_v[w]
    lag = calib.lag_s[w]
    big = np.zeros((4, 4))
    if lag > 0.0:
        big[0, 0] = -1.0 / lag
        big[0, 3] = 1.0 / lag
        big[2, 0] = wn * wn * g
    else:
        big[2, 3] = wn * wn * g
    big[1, 2] = 1.0
    big[2, 1] = -wn * wn
    big[2, 2] = -2.0 * z * wn
    e = _expm(big * dt_s)
    ad = e[:3, :3]
    bd = e[:3, 3]
    return tuple(float(v) for v in ad.ravel()), tuple(float(v) for v in bd)


# wing parameter vector of the kernels (float64, packed once per calibration and sample period)
_WP_AD_L, _WP_BD_L, _WP_AD_R, _WP_BD_R = 0, 9, 12, 21        # ZOH matrices Ad (9, row-major), Bd (3)
_WP_P0L, _WP_P0R, _WP_VMID, _WP_VRAIL = 24, 25, 26, 27
_WP_KL, _WP_KD, _WP_AL, _WP_AR, _WP_R, _WP_H, _WP_N = 28, 29, 30, 31, 32, 33, 34   # n: 3 values
WING_PARAMS_SIZE = 37


def wing_params(calib: ActuatorCalibration, dt_s: float | None = None) -> np.ndarray:
    """The packed float64 parameters of :func:`wing_wrench_kernel` and :func:`wrench_block_kernel`
    (the ZOH matrices only when ``dt_s`` is given)."""
    wp = np.zeros(WING_PARAMS_SIZE)
    if dt_s is not None:
        for w, (ia, ib) in enumerate(((_WP_AD_L, _WP_BD_L), (_WP_AD_R, _WP_BD_R))):
            ad, bd = discrete_wing_model(calib, w, dt_s)
            wp[ia:ia + 9], wp[ib:ib + 3] = ad, bd
    wp[_WP_P0L], wp[_WP_P0R] = calib.stroke_offset_rad
    wp[_WP_VMID], wp[_WP_VRAIL] = calib.v_mid_v, calib.v_rail_v
    wp[_WP_KL], wp[_WP_KD] = calib.lift_coeff_ns2, calib.drag_coeff_ns2
    wp[_WP_AL], wp[_WP_AR] = calib.drag_asymmetry
    wp[_WP_R], wp[_WP_H] = calib.r_cp_m, calib.h_w_m
    wp[_WP_N:_WP_N + 3] = calib.thrust_direction()
    return wp


@kernel
def wing_wrench_kernel(k_l, k_d, a_l, a_r, r, h, nx, ny, nz, phi_l, w_l, phi_r, w_r):
    """Instantaneous body wrench (Fx, Fy, Fz, ti, tj, tk) of both wings (the module docstring's
    model; parameters as packed by :func:`wing_params` from index 28 on)."""
    lift_l = k_l * w_l * w_l
    lift_r = k_l * w_r * w_r
    drag_l = -k_d * w_l * ((w_l if w_l >= 0.0 else -w_l) + a_l * w_l)
    drag_r = -k_d * w_r * ((w_r if w_r >= 0.0 else -w_r) + a_r * w_r)
    lift = lift_l + lift_r
    ms = math.sin(phi_l) * lift_l + math.sin(phi_r) * lift_r
    fxl = nx * lift_l + drag_l
    fxr = nx * lift_r + drag_r
    fx = fxl + fxr
    return (fx, ny * lift, nz * lift,
            r * nz * (lift_l - lift_r) - h * ny * lift,
            h * fx - r * nz * ms,
            r * ny * ms - r * (fxl - fxr))


@kernel
def wrench_block_kernel(wp, x, v_left_v, v_right_v, out):
    """Advance both actuators one ZOH sample per drive pair; out[k] = trapezoid-mean wrench of sample k.

    ``x`` (12,): actuator state (y, e, e_dot) left, right, then the wrench at the current state
    (updated in place); ``out`` (n, >= 6) receives (Fx, Fy, Fz, ti, tj, tk) in columns 0-5.
    """
    # float(): Python floats when interpreted (NumPy scalars are slow), a no-op when compiled
    a00, a01, a02 = float(wp[0]), float(wp[1]), float(wp[2])
    a10, a11, a12 = float(wp[3]), float(wp[4]), float(wp[5])
    a20, a21, a22 = float(wp[6]), float(wp[7]), float(wp[8])
    b0, b1, b2 = float(wp[9]), float(wp[10]), float(wp[11])
    c00, c01, c02 = float(wp[12]), float(wp[13]), float(wp[14])
    c10, c11, c12 = float(wp[15]), float(wp[16]), float(wp[17])
    c20, c21, c22 = float(wp[18]), float(wp[19]), float(wp[20])
    d0, d1, d2 = float(wp[21]), float(wp[22]), float(wp[23])
    p0l, p0r, vmid, vrail = float(wp[24]), float(wp[25]), float(wp[26]), float(wp[27])
    k_l, k_d, a_l, a_r = float(wp[28]), float(wp[29]), float(wp[30]), float(wp[31])
    r, h = float(wp[32]), float(wp[33])
    nx, ny, nz = float(wp[34]), float(wp[35]), float(wp[36])
    yl, el, wl, yr, er, wr = float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5])
    fx, fy, fz, tx, ty, tz = float(x[6]), float(x[7]), float(x[8]), float(x[9]), float(x[10]), float(x[11])
    for k in range(v_left_v.shape[0]):
        vl, vr = float(v_left_v[k]), float(v_right_v[k])
        ul = (0.0 if vl < 0.0 else (vrail if vl > vrail else vl)) - vmid
        ur = (0.0 if vr < 0.0 else (vrail if vr > vrail else vr)) - vmid
        yl, el, wl = (a00 * yl + a01 * el + a02 * wl + b0 * ul,
                      a10 * yl + a11 * el + a12 * wl + b1 * ul,
                      a20 * yl + a21 * el + a22 * wl + b2 * ul)
        yr, er, wr = (c00 * yr + c01 * er + c02 * wr + d0 * ur,
                      c10 * yr + c11 * er + c12 * wr + d1 * ur,
                      c20 * yr + c21 * er + c22 * wr + d2 * ur)
        gx, gy, gz, hx, hy, hz = wing_wrench_kernel(k_l, k_d, a_l, a_r, r, h, nx, ny, nz,
                                                    el + p0l, wl, er + p0r, wr)
        out[k, 0] = 0.5 * (fx + gx)
        out[k, 1] = 0.5 * (fy + gy)
        out[k, 2] = 0.5 * (fz + gz)
        out[k, 3] = 0.5 * (tx + hx)
        out[k, 4] = 0.5 * (ty + hy)
        out[k, 5] = 0.5 * (tz + hz)
        fx, fy, fz, tx, ty, tz = gx, gy, gz, hx, hy, hz
    x[0], x[1], x[2], x[3], x[4], x[5] = yl, el, wl, yr, er, wr
    x[6], x[7], x[8], x[9], x[10], x[11] = fx, fy, fz, tx, ty, tz


def make_wing_wrench(calib: ActuatorCalibration) -> Callable[[float, float, float, float], tuple[float, ...]]:
    """f(phi_l, phidot_l, phi_r, phidot_r) -> instantaneous body wrench (Fx, Fy, Fz, ti, tj, tk).

    Angles in rad, rates in rad/s, forces N, torques N m (the wing model in the module docstring;
    :func:`wing_wrench_kernel`).
    """
    c = tuple(wing_params(calib)[_WP_KL:].tolist())

    def wing_wrench(phi_l: float, w_l: float, phi_r: float, w_r: float) -> tuple[float, ...]:
        return wing_wrench_kernel(*c, float(phi_l), float(w_l), float(phi_r), float(w_r))

    return wing_wrench


class Actuation:
    """Time-domain actuators of both wings at a fixed sample period (kernel :func:`wrench_block_kernel`)."""

    def __init__(self, calib: ActuatorCalibration, dt_s: float) -> None:
        self.calib = calib
        self.dt_s = float(dt_s)
        self.params = wing_params(calib, self.dt_s)
        self.x = np.zeros(12)   # kernel state: (y, e, e_dot) left, right; wrench at that state
        self.wing_wrench = make_wing_wrench(calib)
        self.reset()

    def reset(self) -> None:
        """Both wings at rest at mid-rail (y = 0, phi = phi0, phi_dot = 0)."""
        self.set_state((0.0,) * 6)

    @property
    def stroke(self) -> tuple[float, float, float, float]:
        """(phi_left, phidot_left, phi_right, phidot_right) now, rad and rad/s."""
        x = self.x.tolist()
        p0 = self.calib.stroke_offset_rad
        return (x[1] + p0[0], x[2], x[4] + p0[1], x[5])

    def get_state(self) -> tuple[float, ...]:
        """Internal state (y_l, e_l, edot_l, y_r, e_r, edot_r)."""
        return tuple(self.x[:6].tolist())

    def set_state(self, x: Sequence[float]) -> None:
        """Set the internal state (see :meth:`get_state`)."""
        if len(x) != 6:
            raise ValueError(f"actuator state must have 6 elements, got {len(x)}")
        s = [float(v) for v in x]  # (y, e, e_dot) left, then right; e = phi - phi0
        p0 = self.calib.stroke_offset_rad
        self.x[:6] = s
        self.x[6:] = self.wing_wrench(s[1] + p0[0], s[2], s[4] + p0[1], s[5])

    def wrench_block(self, v_left_v: Sequence[float], v_right_v: Sequence[float]) -> tuple[list, ...]:
        """Advance len(samples) drive samples; returns 6 lists (Fx, Fy, Fz, ti, tj, tk), body frame.

        Entry k is the wrench averaged over sample k by the trapezoid rule (mean of the wrench at
        the sample's start and end states; the actuator state itself is exact at sample
        boundaries), which the plant applies as constant over that sample: O(dt^2) in the force
        timing, where holding the start value would shift the 120 Hz forces by dt/2.
        """
        if len(v_left_v) != len(v_right_v):
            raise ValueError(f"v_left_v and v_right_v differ in length ({len(v_left_v)} vs {len(v_right_v)})")
        vl = np.asarray(v_left_v, dtype=float).reshape(-1)
        vr = np.asarray(v_right_v, dtype=float).reshape(-1)
        out = np.empty((vl.shape[0], 6))
        wrench_block_kernel(self.params, self.x, vl, vr, out)
        return tuple(out.T.tolist())


@on_warm_up("bee_sim.actuation")
def _warm_up() -> None:
    a = Actuation(ActuatorCalibration(), 1e-4)
    a.wrench_block([150.0, 160.0], [150.0, 140.0])
