"""Drive-signal mapper core: thrust [N] and body torques [N m] -> two piezo voltages at 10 kHz.

Scheme (Ma et al. 2013): on a ~120 Hz carrier, the stroke *amplitude* sets the thrust, the
*differential amplitude* (left vs right) the roll torque, the common *mean offset* (bias) the
pitch torque and the *split cycle* (second harmonic, opposite on the two wings) the yaw torque.
Waveform (the plant's contract, bee_sim/actuation.py), carrier phase p = 2 pi f t + p0:

    V_left  = V_mid + bias + A_left  (sin p + (split/2) sin 2p)
    V_right = V_mid + bias + A_right (sin p - (split/2) sin 2p)

The mapper inverts the *nominal* stroke-averaged model, written here from that contract with
the mapper's own calibration constants (:class:`MapperParams`; no import of the simulator):
per wing w (s_w = +1 left, -1 right), H_1, H_2 the actuator-wing responses at f and 2f,
Phi1 = A |H_1|, Phi2 = A s_w (split/2) |H_2|, beta = arg H_2 - 2 arg H_1, phi_m = phi0 + G bias,

    lift_w  = k_L w^2 (Phi1^2/2 + 2 Phi2^2)
    drag_w  = -k_D (w^2 (8/3pi) Phi1 Phi2 cos beta + a_w lift_w / k_L)
    smean_w = k_L w^2 [sin phi_m Phi1 J1(Phi1) + Phi2 cos phi_m sin beta (Phi1 (J1+3J3)/2 - 8 J2)]
    F = n_z sum lift,  tau_i = sum (s_w r n_z - h n_y) lift_w,
    tau_j = sum (h (n_x lift_w + drag_w) - r n_z smean_w),
    tau_k = sum (r n_y smean_w - s_w r (n_x lift_w + drag_w)).

The inverse is a Gauss-Seidel sweep per sample, warm-started from the previous sample:
thrust and roll fix the two lifts (a 2x2 linear solve) and so the amplitudes; yaw is affine in
the split; pitch is solved for the bias by Newton steps. Hard limits (rail, amplitude, bias,
split, slew per sample) are applied afterwards and flagged.

Safe envelope of the actuator (sec. 2.1: a ground, a 300 V rail and one drive signal per bimorph, so each
piezo layer sees V or V_rail - V): every output voltage lies in [0, V_rail], and so does the waveform the
drive parameters describe, V_mid + bias + A (sin p +- (split/2) sin 2p), not only its clipped samples.
The limits are checked against it at start-up (:class:`MapperParams`): ``max_bias_v`` must not exceed the
rail headroom min(V_mid, V_rail - V_mid); past it the mean would sit beyond a rail and no carrier fits (the
rail limit's headroom would go negative and invert the stroke: the roll torque's sign). ``max_amplitude_v``
and ``max_split`` above what the rail admits are not refused: they bound the stroke (wing hinge), and
the rail limit reduces the amplitude per sample to (headroom - |bias|) / carrier_peak(split), which is
the guard that keeps the waveform inside [0, V_rail] at today's limits (150 V amplitude, 40 V bias and
0.6 split cannot all be reached at once). The slew limit and a final clip to [0, V_rail] act on the
samples (a clip toward an interval holding the previous sample never lengthens a step). Tested as a
property over random limits and commands (tests/unit/test_mapper.py).
"""
from __future__ import annotations

import cmath
import dataclasses
import math
from typing import Sequence

import numpy as np

from bee_common import jit
from bee_common.jit import kernel
from bee_common.schema import param
from bee_common.timegrid import block_grid, sample_time

# limit bits of DriveBlock.limit_flags
LIMIT_RAIL = 1          # waveform would leave [0, V_rail]: amplitude reduced
LIMIT_AMPLITUDE = 2     # amplitude above max_amplitude_v
LIMIT_BIAS = 4          # bias beyond +/- max_bias_v
LIMIT_SPLIT = 8         # split beyond +/- max_split
LIMIT_SLEW = 16         # voltage step beyond slew_limit_v_per_sample
LIMIT_THRUST = 32       # negative thrust requested (zero used)
LIMIT_TORQUE = 64       # torque not reachable at this thrust (a wing lift < 0, pitch saturated)
LIMIT_NONFINITE = 128   # non-finite command (zero thrust and torque used)
LIMIT_NAMES = {LIMIT_RAIL: "rail", LIMIT_AMPLITUDE: "amplitude", LIMIT_BIAS: "bias",
               LIMIT_SPLIT: "split", LIMIT_SLEW: "slew", LIMIT_THRUST: "thrust",
               LIMIT_TORQUE: "torque", LIMIT_NONFINITE: "nonfinite"}

_EIGHT_3PI = 8.0 / (3.0 * math.pi)
_TWO_PI = 2.0 * math.pi


@dataclasses.dataclass(frozen=True)
class MapperParams:
    """Nominal calibration and limits of :class:`DriveMapper` (YAML group ``mapper``).

    The calibration fields mirror bee_sim's ActuatorCalibration one to one (same names,
    units and meaning); pairs are (left, right). Sources as in robot-parameters.md.
    """
    v_mid_v: float = param(150.0, 0.0, 1000.0, "V", "mid-rail, zero of the drive (P: 300 V rail)")
    v_rail_v: float = param(300.0, 1.0, 1000.0, "V", "rail voltage (P: sec. 2.1)")
    carrier_hz: float = param(120.0, 1.0, 1000.0, "Hz", "flapping frequency (P: 120 Hz)")
    gain_rad_per_v: tuple = param((2.8e-3, 2.8e-3), 0.0, 0.1, "rad/V", "static stroke gain (E)")
    resonance_hz: tuple = param((120.0, 120.0), 1.0, 1000.0, "Hz", "wing resonance (P)")
    damping_ratio: tuple = param((0.2, 0.2), 0.01, 2.0, "", "damping ratio (C: ~0.2)")
    lag_s: tuple = param((0.0, 0.0), 0.0, 0.01, "s", "first-order piezo lag (E)")
    stroke_offset_rad: tuple = param((0.0, 0.0), -0.5, 0.5, "rad", "mean-stroke offset (E)")
    drag_asymmetry: tuple = param((0.0, 0.0), -0.5, 0.5, "", "half-stroke drag asymmetry (E)")
    lift_coeff_ns2: float = param(2.661e-9, 0.0, 1e-6, "N s^2", "k_L (E: T/W 1.7 at 100 mg)")
    drag_coeff_ns2: float = param(2.5e-9, 0.0, 1e-6, "N s^2", "k_D (E)")
    r_cp_m: float = param(9.0e-3, 0.0, 0.05, "m", "spanwise centre of pressure (E)")
    h_w_m: float = param(1.0e-2, -0.05, 0.05, "m", "centre of pressure above the CoM (C/E)")
    thrust_misalignment_rad: tuple = param((0.0, 0.0), -0.5, 0.5, "rad", "(eps_i, eps_j) (E)")
    carrier_phase0_rad: float = param(0.0, -math.pi, math.pi, "rad", "phase at t = 0")
    max_amplitude_v: float = param(150.0, 0.0, 1000.0, "V", "largest drive amplitude")
    max_bias_v: float = param(40.0, 0.0, 500.0, "V", "largest |bias| (pitch)")
    max_split: float = param(0.6, 0.0, 1.0, "", "largest |split| (yaw)")
    slew_limit_v_per_sample: float = param(
        30.0, 0.1, 1000.0, "V", "largest voltage step per sample; the 150 V carrier itself "
        "moves 11.3 V per 100 us sample")
    ramp_down_rate_vps: float = param(3000.0, 1.0, 1e7, "V/s",
                                      "watchdog ramp of amplitude and bias (150 V in 50 ms)")
    trim_torque_n_m: tuple = param((0.0, 0.0, 0.0), -1e-5, 1e-5, "N m",
                                  "open-loop trim added to the commanded torques")
    trim_amp_diff_v: float = param(0.0, -100.0, 100.0, "V",
                                   "open-loop trim: + on A_left, - on A_right after the inverse")
    trim_bias_v: float = param(0.0, -100.0, 100.0, "V", "open-loop trim added to the bias")
    trim_split: float = param(0.0, -1.0, 1.0, "", "open-loop trim added to the split")
    solver_sweeps: int = param(1, 1, 20, "", "Gauss-Seidel sweeps per sample; warm-started "
                               "from the previous sample, one sweep settles a step command "
                               "to 1e-8 relative within 2 samples")

    def __post_init__(self) -> None:
        if not 0.0 < self.v_mid_v < self.v_rail_v:
            raise ValueError(f"parameter 'v_mid_v' = {self.v_mid_v} must lie inside "
                             f"(0, v_rail_v = {self.v_rail_v})")
        head = self.rail_headroom_v
        if self.max_bias_v > head:
            raise ValueError(
                f"parameter 'max_bias_v' = {self.max_bias_v:g} V is outside the actuator's safe envelope: the drive's "
                f"mean v_mid_v + bias must stay inside the rail [0, v_rail_v = {self.v_rail_v:g}] V, so |bias| <= "
                f"min(v_mid_v, v_rail_v - v_mid_v) = {head:g} V (beyond it no carrier fits and the rail limit "
                f"would invert the stroke)")

    @property
    def rail_headroom_v(self) -> float:
        """min(v_mid_v, v_rail_v - v_mid_v): the largest |bias|, and the largest amplitude at zero bias and
        split, whose waveform stays inside [0, v_rail_v]."""
        return min(self.v_mid_v, self.v_rail_v - self.v_mid_v)


@dataclasses.dataclass(frozen=True)
class DriveBlock:
    """One block of drive samples. Voltages [V] and carrier phase [rad, in [0, 2 pi)] per
    sample; the drive parameters per sample (amplitudes and bias [V], split [-]);
    ``limit_flags``: OR of the LIMIT_* bits over the block; ``limit_hits``: samples limited."""
    v_left_v: tuple
    v_right_v: tuple
    carrier_phase_rad: tuple
    limit_flags: int
    limit_hits: int
    amp_left_v: tuple = ()
    amp_right_v: tuple = ()
    bias_v: tuple = ()
    split: tuple = ()


# ---------------------------------------------------------------------------------------- packed vectors
# parameters (DriveMapper._pk, packed once at construction): the nominal model, trims, limits, waveform
_NX, _NY, _NZ, _KL, _KD, _R, _H, _OM2 = range(8)
_M1, _M2, _CB, _SB, _OFF, _GAIN, _ASYM = 8, 10, 12, 14, 16, 18, 20   # pairs (left, right)
_SWEEPS, _TT = 22, 23                                                # _TT: 3 trim torques
_TRIM_AMP, _TRIM_BIAS, _TRIM_SPLIT = 26, 27, 28
_MAX_SPLIT, _MAX_BIAS, _MAX_AMP, _V_MID, _V_RAIL, _SLEW = 29, 30, 31, 32, 33, 34
_OMEGA, _PHASE0, _RAMP = 35, 36, 37
_N_PARAMS = 38
# state (DriveMapper._st): warm start, last applied drive, last voltages, limited samples per bit, in all
_SOL, _DRIVE, _V_PREV, _COUNT, _HITS = 0, 4, 8, 10, 18   # _COUNT: one per LIMIT_* bit (bit b at 10 + b)
_N_STATE = 19
_SINGULAR = 256          # kernel code (never in a DriveBlock): the nominal model cannot be inverted


def _vector(values) -> np.ndarray | list:
    """A packed vector: float64 array for the compiled kernels, a list of floats when they run
    interpreted (the kernels index either; a list keeps the interpreted path at Python-float speed)."""
    return np.array(values, dtype=np.float64) if jit.ENABLED else [float(v) for v in values]


_sample_time = kernel(sample_time)   # the 10 kHz grid's own formula (bee_common.timegrid), compiled


@kernel
def carrier_peak(split: float) -> float:
    """max over p of |sin p + (split/2) sin 2p| (1 at split 0)."""
    s = abs(split)
    if s < 1e-12:
        return 1.0
    c = (math.sqrt(1.0 + 8.0 * s * s) - 1.0) / (4.0 * s)  # cos p at the extremum
    return math.sqrt(1.0 - c * c) * (1.0 + s * c)


def _series(n: int, terms: int = 12) -> tuple[float, ...]:
    """Coefficients c_k = (-1)^k / (k! (k+n)!) of J_n(x) = (x/2)^n sum_k c_k u^k, u = x^2/4,
    highest power first (Horner)."""
    return tuple((-1.0) ** k / (math.factorial(k) * math.factorial(k + n))
                 for k in range(terms - 1, -1, -1))


_J1, _J2, _J3 = _series(1), _series(2), _series(3)
_N_TERMS = len(_J1)


@kernel
def _bessel123(x: float) -> tuple[float, float, float]:
    """J1, J2, J3 of x: 12-term power series (error < 1e-14 for |x| <= 3; Phi1 ~ 1 rad)."""
    h = 0.5 * x
    u = h * h
    a = b = c = 0.0
    for i in range(_N_TERMS):
        a = a * u + _J1[i]
        b = b * u + _J2[i]
        c = c * u + _J3[i]
    return h * a, h * h * b, h * h * h * c


@kernel
def _wrench(pk, amp_left_v: float, amp_right_v: float, bias_v: float,
            split: float) -> tuple[float, float, float, float]:
    """The forward nominal model (module docstring): (F, tau_i, tau_j, tau_k) of a steady drive."""
    nx, ny, nz = pk[_NX], pk[_NY], pk[_NZ]
    kl, kd, r, h, om2 = pk[_KL], pk[_KD], pk[_R], pk[_H], pk[_OM2]
    f = tx = ty = tz = 0.0
    for w in range(2):
        amp = amp_left_v if w == 0 else amp_right_v
        s = 1.0 - 2.0 * w
        p1 = amp * pk[_M1 + w]
        p2 = amp * s * 0.5 * split * pk[_M2 + w]
        lift = kl * om2 * (0.5 * p1 * p1 + 2.0 * p2 * p2)
        drag = -kd * om2 * (_EIGHT_3PI * p1 * p2 * pk[_CB + w] + pk[_ASYM + w]
                            * (0.5 * p1 * p1 + 2.0 * p2 * p2))
        j1, j2, j3 = _bessel123(p1)
        pm = pk[_OFF + w] + pk[_GAIN + w] * bias_v
        sm = kl * om2 * (math.sin(pm) * p1 * j1 + p2 * math.cos(pm) * pk[_SB + w]
                         * (0.5 * p1 * (j1 + 3.0 * j3) - 8.0 * j2))
        fx = nx * lift + drag
        f += nz * lift
        tx += (s * r * nz - h * ny) * lift
        ty += h * fx - r * nz * sm
        tz += r * ny * sm - s * r * fx
    return f, tx, ty, tz


@kernel
def _wing_terms(pk, w: int, amp: float) -> tuple[float, float, float, float]:
    """Per wing at amplitude ``amp``: (Phi1, Phi1 J1, sin beta (Phi1 (J1 + 3 J3) / 2 - 8 J2),
    Phi2 per unit split)."""
    p1 = amp * pk[_M1 + w]
    j1, j2, j3 = _bessel123(p1)
    return (p1, p1 * j1, pk[_SB + w] * (0.5 * p1 * (j1 + 3.0 * j3) - 8.0 * j2),
            amp * (1.0 - 2.0 * w) * 0.5 * pk[_M2 + w])


@kernel
def _solve(pk, st, thrust_n: float, tau_i: float, tau_j: float, tau_k: float,
           sweeps: int) -> tuple[float, float, float, float, int]:
    """Inverse of the nominal model warm-started from ``st[_SOL:]`` (which it updates):
    (A_l, A_r, bias, split, flags); flags has _SINGULAR (state untouched) where a division by zero
    would follow (a zero lift coefficient, stroke gain or r_cp)."""
    flags = 0
    if thrust_n <= 0.0:
        if thrust_n < 0.0:
            flags |= LIMIT_THRUST
        st[_SOL] = 0.0
        st[_SOL + 1] = 0.0
        st[_SOL + 3] = 0.0
        return 0.0, 0.0, 0.0, 0.0, flags
    nx, ny, nz = pk[_NX], pk[_NY], pk[_NZ]
    kl, kd, r, h, om2 = pk[_KL], pk[_KD], pk[_R], pk[_H], pk[_OM2]
    g_l, g_r = pk[_GAIN], pk[_GAIN + 1]
    if r * nz == 0.0 or r * nz * kl * om2 == 0.0:
        return 0.0, 0.0, 0.0, 0.0, _SINGULAR
    bias, split = st[_SOL + 2], st[_SOL + 3]
    total = thrust_n / nz
    lift_l = (tau_i + (r * nz + h * ny) * total) / (2.0 * r * nz)
    lift_r = total - lift_l
    if lift_l < 0.0 or lift_r < 0.0:
        flags |= LIMIT_TORQUE
        lift_l, lift_r = max(lift_l, 0.0), max(lift_r, 0.0)
    split_max = 1.0
    lim = 0.5 * math.pi / max(g_l, g_r, 1e-12)
    for _ in range(sweeps):
        # thrust + roll -> amplitudes (lift = k_L w^2 A^2 (m1^2 + split^2 m2^2) / 2)
        den_l = 0.5 * kl * om2 * (pk[_M1] * pk[_M1] + split * split * pk[_M2] * pk[_M2])
        den_r = 0.5 * kl * om2 * (pk[_M1 + 1] * pk[_M1 + 1] + split * split * pk[_M2 + 1] * pk[_M2 + 1])
        if den_l == 0.0 or den_r == 0.0:
            return 0.0, 0.0, 0.0, 0.0, _SINGULAR
        # Bessel terms, phi1, and the per-unit-split Phi2 of each wing
        t_l = _wing_terms(pk, 0, math.sqrt(lift_l / den_l))
        t_r = _wing_terms(pk, 1, math.sqrt(lift_r / den_r))
        # yaw: tau_k = c0 + c1 split (sin, cos of each wing's mean stroke phi_m at this bias)
        pm_l, pm_r = pk[_OFF] + g_l * bias, pk[_OFF + 1] + g_r * bias
        sc = (math.sin(pm_l), math.cos(pm_l), math.sin(pm_r), math.cos(pm_r))
        c0 = c1 = 0.0
        for w in range(2):
            p1, pj, qc, u2 = t_l if w == 0 else t_r
            lift = lift_l if w == 0 else lift_r
            s = 1.0 - 2.0 * w
            sp_, cp_ = sc[2 * w], sc[2 * w + 1]
            c0 += r * ny * kl * om2 * sp_ * pj - s * r * (nx * lift - kd * pk[_ASYM + w] * lift / kl)
            c1 += r * ny * kl * om2 * cp_ * u2 * qc + s * r * kd * om2 * _EIGHT_3PI * p1 * u2 * pk[_CB + w]
        if abs(c1) > 1e-30:
            split = (tau_k - c0) / c1
            if not -split_max <= split <= split_max:
                split = math.copysign(split_max, split)
        # pitch: sum smean_w(bias) = (h sum fx_w - tau_j) / (r n_z), Newton in the bias
        fx_sum = 0.0
        for w in range(2):
            p1, pj, qc, u2 = t_l if w == 0 else t_r
            lift = lift_l if w == 0 else lift_r
            fx_sum += nx * lift - kd * om2 * _EIGHT_3PI * p1 * u2 * split * pk[_CB + w] \
                - kd * pk[_ASYM + w] * lift / kl
        target = (h * fx_sum - tau_j) / (r * nz * kl * om2)
        for _k in range(2):
            if _k > 0:   # the first step is at the yaw step's bias: its sin, cos
                pm_l, pm_r = pk[_OFF] + g_l * bias, pk[_OFF + 1] + g_r * bias
                sc = (math.sin(pm_l), math.cos(pm_l), math.sin(pm_r), math.cos(pm_r))
            g = dg = 0.0
            for w in range(2):
                p1, pj, qc, u2 = t_l if w == 0 else t_r
                sp_, cp_ = sc[2 * w], sc[2 * w + 1]
                g += sp_ * pj + cp_ * u2 * split * qc
                dg += pk[_GAIN + w] * (cp_ * pj - sp_ * u2 * split * qc)
            if dg <= 0.0:
                break
            bias -= (g - target) / dg
            if abs(bias) > lim:
                bias = math.copysign(lim, bias)
                flags |= LIMIT_TORQUE
    den_l = 0.5 * kl * om2 * (pk[_M1] * pk[_M1] + split * split * pk[_M2] * pk[_M2])
    den_r = 0.5 * kl * om2 * (pk[_M1 + 1] * pk[_M1 + 1] + split * split * pk[_M2 + 1] * pk[_M2 + 1])
    if den_l == 0.0 or den_r == 0.0:
        return 0.0, 0.0, 0.0, 0.0, _SINGULAR
    a_l, a_r = math.sqrt(lift_l / den_l), math.sqrt(lift_r / den_r)
    st[_SOL] = a_l
    st[_SOL + 1] = a_r
    st[_SOL + 2] = bias
    st[_SOL + 3] = split
    return a_l, a_r, bias, split, flags


@kernel
def _limit(pk, a_l: float, a_r: float, bias: float,
           split: float) -> tuple[float, float, float, float, int]:
    """Trims, then the amplitude, bias, split and rail limits: (A_l, A_r, bias, split, flags)."""
    flags = 0
    a_l += pk[_TRIM_AMP]
    a_r -= pk[_TRIM_AMP]
    bias += pk[_TRIM_BIAS]
    split += pk[_TRIM_SPLIT]
    max_split, max_bias, max_amp = pk[_MAX_SPLIT], pk[_MAX_BIAS], pk[_MAX_AMP]
    if abs(split) > max_split:
        split = math.copysign(max_split, split)
        flags |= LIMIT_SPLIT
    if abs(bias) > max_bias:
        bias = math.copysign(max_bias, bias)
        flags |= LIMIT_BIAS
    a_l, a_r = max(a_l, 0.0), max(a_r, 0.0)
    if a_l > max_amp or a_r > max_amp:
        flags |= LIMIT_AMPLITUDE
        a_l, a_r = min(a_l, max_amp), min(a_r, max_amp)
    v_mid = pk[_V_MID]
    head = min(v_mid + bias, pk[_V_RAIL] - v_mid - bias) / carrier_peak(split)
    if a_l > head or a_r > head:
        flags |= LIMIT_RAIL
        a_l, a_r = min(a_l, head), min(a_r, head)
    return a_l, a_r, bias, split, flags


@kernel
def _emit(pk, st, out, k: int, t_s: float, a_l: float, a_r: float, bias: float,
          split: float, fl: int) -> int:
    """Sample ``k`` of the waveform at time ``t_s`` into column ``k`` of ``out`` (rows v_left, v_right,
    phase, A_l, A_r, bias, split), slew-limited and rail-clipped; the last drive and voltages and the
    limit counts into ``st``. Returns the sample's flags."""
    ph = (pk[_OMEGA] * t_s + pk[_PHASE0]) % _TWO_PI   # floor modulo: C fmod, + 2 pi when negative
    s1, s2 = math.sin(ph), 0.5 * split * math.sin(2.0 * ph)
    c = pk[_V_MID] + bias
    vl = c + a_l * (s1 + s2)
    vr = c + a_r * (s1 - s2)
    vl_prev, vr_prev, slew, rail = st[_V_PREV], st[_V_PREV + 1], pk[_SLEW], pk[_V_RAIL]
    if vl - vl_prev > slew or vl_prev - vl > slew:
        vl = vl_prev + math.copysign(slew, vl - vl_prev)
        fl |= LIMIT_SLEW
    if vr - vr_prev > slew or vr_prev - vr > slew:
        vr = vr_prev + math.copysign(slew, vr - vr_prev)
        fl |= LIMIT_SLEW
    if not (vl == vl and vr == vr):                  # last line of defence: never a NaN out
        vl, vr = vl_prev, vr_prev
        fl |= LIMIT_NONFINITE
    vl = 0.0 if vl < 0.0 else rail if vl > rail else vl
    vr = 0.0 if vr < 0.0 else rail if vr > rail else vr
    out[0, k] = vl
    out[1, k] = vr
    out[2, k] = ph
    out[3, k] = a_l
    out[4, k] = a_r
    out[5, k] = bias
    out[6, k] = split
    st[_V_PREV] = vl
    st[_V_PREV + 1] = vr
    st[_DRIVE] = a_l
    st[_DRIVE + 1] = a_r
    st[_DRIVE + 2] = bias
    st[_DRIVE + 3] = split
    if fl:
        st[_HITS] += 1.0
        for b in range(8):
            if fl & (1 << b):
                st[_COUNT + b] += 1.0
    return fl


@kernel
def _map_block(pk, st, out, cmd, k0: int, r0: float, dt_s: float) -> tuple[int, int]:
    """DriveMapper.map_block's numbers: the commands ``cmd`` (rows thrust, torque x, y, z) of every
    sample into ``out`` (7 rows, see _emit); returns (OR of flags, samples limited)."""
    sweeps = int(pk[_SWEEPS])
    block_flags = hits = 0
    for k in range(cmd.shape[1]):
        f, tx, ty, tz = float(cmd[0, k]), float(cmd[1, k]), float(cmd[2, k]), float(cmd[3, k])
        fl = 0
        if not math.isfinite(f + tx + ty + tz):
            f = tx = ty = tz = 0.0
            fl = LIMIT_NONFINITE
        a_l, a_r, bias, split, f1 = _solve(pk, st, f, tx + pk[_TT], ty + pk[_TT + 1], tz + pk[_TT + 2],
                                           sweeps)
        f2 = 0
        bad = (f1 & _SINGULAR) != 0
        if not bad:
            if f > 0.0:
                a_l, a_r, bias, split, f2 = _limit(pk, a_l, a_r, bias, split)
            else:
                a_l = a_r = bias = split = 0.0
            bad = not math.isfinite(a_l + a_r + bias + split)   # e.g. 1e300 N: the inverse overflows
        if bad:
            a_l = a_r = bias = split = 0.0
            f1, f2 = LIMIT_NONFINITE, 0
            for i in range(4):                                # no NaN warm start for the next sample
                st[_SOL + i] = 0.0
        fl = _emit(pk, st, out, k, _sample_time(k0, r0, k, dt_s), a_l, a_r, bias, split, fl | f1 | f2)
        if fl:
            hits += 1
            block_flags |= fl
    return block_flags, hits


@kernel
def _ramp_block(pk, st, out, k0: int, r0: float, dt_s: float) -> tuple[int, int]:
    """DriveMapper.ramp_down_block's numbers, one sample per column of ``out``; returns (OR of flags,
    samples limited)."""
    step = pk[_RAMP] * dt_s
    a_l, a_r, bias, split = st[_DRIVE], st[_DRIVE + 1], st[_DRIVE + 2], st[_DRIVE + 3]
    block_flags = hits = 0
    for k in range(out.shape[1]):
        big = max(a_l, a_r, abs(bias))
        frac = max(0.0, big - step) / big if big > 0.0 else 0.0
        a_l, a_r = max(0.0, a_l - step), max(0.0, a_r - step)
        bias = math.copysign(max(0.0, abs(bias) - step), bias)
        split *= frac
        fl = _emit(pk, st, out, k, _sample_time(k0, r0, k, dt_s), a_l, a_r, bias, split, 0)
        if fl:
            hits += 1
            block_flags |= fl
    for i in range(4):
        st[_SOL + i] = 0.0
    return block_flags, hits


class NominalModel:
    """The stroke-averaged model with the mapper's calibration (forward, plain floats)."""

    def __init__(self, p: MapperParams) -> None:
        self.p = p
        om = _TWO_PI * p.carrier_hz
        self.om2 = om * om
        self.m1, self.m2, self.cb, self.sb = [], [], [], []
        for w in (0, 1):
            h1, h2 = self._response(w, om), self._response(w, 2.0 * om)
            beta = cmath.phase(h2) - 2.0 * cmath.phase(h1)
            self.m1.append(abs(h1))
            self.m2.append(abs(h2))
            self.cb.append(math.cos(beta))
            self.sb.append(math.sin(beta))
        ei, ej = p.thrust_misalignment_rad
        s = 1.0 / math.sqrt(1.0 + ei * ei + ej * ej)
        self.n = (ei * s, -ej * s, s)
        self.packed = _vector(self._pack())

    def _response(self, w: int, om: float) -> complex:
        p = self.p
        wn = _TWO_PI * p.resonance_hz[w]
        h = p.gain_rad_per_v[w] * wn * wn / complex(wn * wn - om * om,
                                                    2.0 * p.damping_ratio[w] * wn * om)
        return h / complex(1.0, om * p.lag_s[w])

    def _pack(self) -> list[float]:
        """The kernels' parameter vector (layout: the _NX ... _RAMP indices)."""
        p = self.p
        v = [0.0] * _N_PARAMS
        v[_NX], v[_NY], v[_NZ] = self.n
        v[_KL], v[_KD], v[_R], v[_H], v[_OM2] = (p.lift_coeff_ns2, p.drag_coeff_ns2, p.r_cp_m, p.h_w_m,
                                                 self.om2)
        for at, pair in ((_M1, self.m1), (_M2, self.m2), (_CB, self.cb), (_SB, self.sb),
                         (_OFF, p.stroke_offset_rad), (_GAIN, p.gain_rad_per_v), (_ASYM, p.drag_asymmetry)):
            v[at], v[at + 1] = pair
        v[_SWEEPS] = p.solver_sweeps
        v[_TT:_TT + 3] = p.trim_torque_n_m
        v[_TRIM_AMP], v[_TRIM_BIAS], v[_TRIM_SPLIT] = p.trim_amp_diff_v, p.trim_bias_v, p.trim_split
        v[_MAX_SPLIT], v[_MAX_BIAS], v[_MAX_AMP] = p.max_split, p.max_bias_v, p.max_amplitude_v
        v[_V_MID], v[_V_RAIL], v[_SLEW] = p.v_mid_v, p.v_rail_v, p.slew_limit_v_per_sample
        v[_OMEGA], v[_PHASE0], v[_RAMP] = _TWO_PI * p.carrier_hz, p.carrier_phase0_rad, p.ramp_down_rate_vps
        return v

    def wrench(self, amp_left_v: float, amp_right_v: float, bias_v: float,
               split: float) -> tuple[float, float, float, float]:
        """(thrust along k [N], tau_i, tau_j, tau_k [N m]) for a steady drive."""
        return _wrench(self.packed, float(amp_left_v), float(amp_right_v), float(bias_v), float(split))


class DriveMapper:
    """Maps wrench commands to drive voltages, sample by sample, with hard limits."""

    def __init__(self, params: MapperParams | None = None) -> None:
        self.params = params or MapperParams()
        self.model = NominalModel(self.params)
        self._pk = self.model.packed
        self._st = _vector([0.0] * _N_STATE)   # limit counters start at zero here, never reset
        self.reset()

    def reset(self) -> None:
        """Drive at rest: zero amplitude, bias and split, voltages at mid-rail (the limit
        counters keep counting)."""
        for i in range(_V_PREV):
            self._st[i] = 0.0                   # inverse solution and last applied drive
        self._st[_V_PREV] = self._st[_V_PREV + 1] = self.params.v_mid_v

    @property
    def total_limit_hits(self) -> int:
        """Limited samples since construction."""
        return int(self._st[_HITS])

    @property
    def flag_counts(self) -> dict[str, int]:
        """Limited samples per limit name since construction."""
        return {name: int(self._st[_COUNT + bit.bit_length() - 1]) for bit, name in LIMIT_NAMES.items()}

    @property
    def _drive(self) -> tuple[float, float, float, float]:
        """Last applied drive parameters (A_left, A_right, bias, split)."""
        return tuple(float(x) for x in self._st[_DRIVE:_DRIVE + 4])

    # ------------------------------------------------------------------------------------
    def solve(self, thrust_n: float, tau_i: float, tau_j: float, tau_k: float,
              sweeps: int | None = None) -> tuple[tuple[float, float, float, float], int]:
        """Inverse of the nominal model, warm-started: ((A_l, A_r, bias, split), flags)."""
        a_l, a_r, bias, split, flags = _solve(self._pk, self._st, float(thrust_n), float(tau_i),
                                              float(tau_j), float(tau_k),
                                              int(sweeps or self.params.solver_sweeps))
        if flags & _SINGULAR:
            raise ZeroDivisionError("the nominal model cannot be inverted (zero lift coefficient, "
                                    "stroke gain or r_cp_m)")
        return (a_l, a_r, bias, split), flags

    def _limit(self, a_l: float, a_r: float, bias: float, split: float):
        """Trims, then the amplitude, bias, split and rail limits: (drive, flags)."""
        a_l, a_r, bias, split, flags = _limit(self._pk, float(a_l), float(a_r), float(bias), float(split))
        return (a_l, a_r, bias, split), flags

    @staticmethod
    def _block(out: np.ndarray, flags: int, hits: int) -> DriveBlock:
        v = out.tolist()
        return DriveBlock(tuple(v[0]), tuple(v[1]), tuple(v[2]), int(flags), int(hits),
                          tuple(v[3]), tuple(v[4]), tuple(v[5]), tuple(v[6]))

    # ------------------------------------------------------------------------------------
    def map_block(self, t0_s: float, dt_s: float, thrust_n: Sequence[float],
                  torque_x_n_m: Sequence[float], torque_y_n_m: Sequence[float],
                  torque_z_n_m: Sequence[float], hold_ahead: int = 0) -> DriveBlock:
        """Map N commands (thrust [N], body torques [N m]) at t0_s + k dt_s to N samples.

        ``hold_ahead`` > 0 (real time): append that many samples that hold the last command (the
        carrier, slew and rail limits running on), mapped from a copy of the state: the mapper's
        state and limit counts are those after the N commands, as without them."""
        n = len(thrust_n)
        if not (len(torque_x_n_m) == len(torque_y_n_m) == len(torque_z_n_m) == n):
            raise ValueError(f"thrust_n and torque_*_n_m must be equally long, got {n}, "
                             f"{len(torque_x_n_m)}, {len(torque_y_n_m)}, {len(torque_z_n_m)}")
        if hold_ahead < 0 or (hold_ahead and n == 0):
            raise ValueError(f"hold_ahead must be >= 0 and needs a command to hold, got {hold_ahead!r} after {n}")
        _check_time(t0_s, dt_s)
        k0, r0 = block_grid(t0_s, dt_s)
        cmd = np.array((thrust_n, torque_x_n_m, torque_y_n_m, torque_z_n_m), dtype=np.float64).reshape(4, n)
        out = np.empty((7, n))
        flags, hits = _map_block(self._pk, self._st, out, cmd, k0, float(r0), float(dt_s))
        if hold_ahead:
            m = int(hold_ahead)
            held = np.repeat(cmd[:, n - 1:n], m, axis=1)
            ahead = np.empty((7, m))
            _map_block(self._pk, self._st.copy(), ahead, held, k0 + n, float(r0), float(dt_s))
            out = np.concatenate((out, ahead), axis=1)
        return self._block(out, flags, hits)

    def ramp_down_block(self, t0_s: float, dt_s: float, n: int) -> DriveBlock:
        """N samples ramping amplitude and bias to zero at ``ramp_down_rate_vps`` (split to 0
        at the same fraction), e.g. when commands stop; the warm start is reset."""
        _check_time(t0_s, dt_s)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        n = int(n)
        k0, r0 = block_grid(t0_s, dt_s)
        out = np.empty((7, n))
        flags, hits = _ramp_block(self._pk, self._st, out, k0, float(r0), float(dt_s))
        return self._block(out, flags, hits)


def _check_time(t0_s: float, dt_s: float) -> None:
    if not math.isfinite(t0_s):
        raise ValueError(f"t0_s must be finite, got {t0_s!r}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be positive, got {dt_s!r}")


@jit.on_warm_up("bee_control.mapper")
def _warm_up() -> None:
    """Compile every kernel with the argument types the nodes use (float64 arrays, a 20-sample block)."""
    m = DriveMapper()
    n = 20
    m.map_block(0.0, 1e-4, [1e-3] * n, [1e-7] * n, [1e-7] * n, [1e-8] * n)
    m.map_block(n * 1e-4, 1e-4, [1e-3] * n, [1e-7] * n, [1e-7] * n, [1e-8] * n, hold_ahead=n)
    m.ramp_down_block(n * 1e-4, 1e-4, n)
    sol, _ = m.solve(1e-3, 0.0, 0.0, 0.0, sweeps=2)
    m._limit(*sol)
    m.model.wrench(*sol)
    carrier_peak(0.3)
