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
"""
from __future__ import annotations

import cmath
import dataclasses
import math
from typing import Sequence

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
    trim_torque_nm: tuple = param((0.0, 0.0, 0.0), -1e-5, 1e-5, "N m",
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


def _bessel123(x: float) -> tuple[float, float, float]:
    """J1, J2, J3 of x: 12-term power series (error < 1e-14 for |x| <= 3; Phi1 ~ 1 rad)."""
    h = 0.5 * x
    u = h * h
    a = b = c = 0.0
    for c1, c2, c3 in zip(_J1, _J2, _J3):
        a = a * u + c1
        b = b * u + c2
        c = c * u + c3
    return h * a, h * h * b, h * h * h * c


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

    def _response(self, w: int, om: float) -> complex:
        p = self.p
        wn = _TWO_PI * p.resonance_hz[w]
        h = p.gain_rad_per_v[w] * wn * wn / complex(wn * wn - om * om,
                                                    2.0 * p.damping_ratio[w] * wn * om)
        return h / complex(1.0, om * p.lag_s[w])

    def wrench(self, amp_left_v: float, amp_right_v: float, bias_v: float,
               split: float) -> tuple[float, float, float, float]:
        """(thrust along k [N], tau_i, tau_j, tau_k [N m]) for a steady drive."""
        p = self.p
        nx, ny, nz = self.n
        kl, kd, r, h = p.lift_coeff_ns2, p.drag_coeff_ns2, p.r_cp_m, p.h_w_m
        f = tx = ty = tz = 0.0
        for w, amp, s in ((0, amp_left_v, 1.0), (1, amp_right_v, -1.0)):
            p1 = amp * self.m1[w]
            p2 = amp * s * 0.5 * split * self.m2[w]
            lift = kl * self.om2 * (0.5 * p1 * p1 + 2.0 * p2 * p2)
            drag = -kd * self.om2 * (_EIGHT_3PI * p1 * p2 * self.cb[w] + p.drag_asymmetry[w]
                                     * (0.5 * p1 * p1 + 2.0 * p2 * p2))
            j1, j2, j3 = _bessel123(p1)
            pm = p.stroke_offset_rad[w] + p.gain_rad_per_v[w] * bias_v
            sm = kl * self.om2 * (math.sin(pm) * p1 * j1 + p2 * math.cos(pm) * self.sb[w]
                                  * (0.5 * p1 * (j1 + 3.0 * j3) - 8.0 * j2))
            fx = nx * lift + drag
            f += nz * lift
            tx += (s * r * nz - h * ny) * lift
            ty += h * fx - r * nz * sm
            tz += r * ny * sm - s * r * fx
        return f, tx, ty, tz


class DriveMapper:
    """Maps wrench commands to drive voltages, sample by sample, with hard limits."""

    def __init__(self, params: MapperParams | None = None) -> None:
        self.params = params or MapperParams()
        self.model = NominalModel(self.params)
        self.total_limit_hits = 0  # limited samples since construction
        self.flag_counts = {name: 0 for name in LIMIT_NAMES.values()}  # samples per limit
        self.reset()

    def reset(self) -> None:
        """Drive at rest: zero amplitude, bias and split, voltages at mid-rail (the limit
        counters keep counting)."""
        self._sol = [0.0, 0.0, 0.0, 0.0]  # inverse solution (A_left, A_right, bias, split)
        self._drive = (0.0, 0.0, 0.0, 0.0)  # last applied drive parameters
        v0 = self.params.v_mid_v
        self._v_prev = (v0, v0)

    # ------------------------------------------------------------------------------------
    def solve(self, thrust_n: float, tau_i: float, tau_j: float, tau_k: float,
              sweeps: int | None = None) -> tuple[tuple[float, float, float, float], int]:
        """Inverse of the nominal model, warm-started: ((A_l, A_r, bias, split), flags)."""
        p, m = self.params, self.model
        nx, ny, nz = m.n
        kl, kd, r, h, om2 = p.lift_coeff_ns2, p.drag_coeff_ns2, p.r_cp_m, p.h_w_m, m.om2
        m1, m2, cb, sb = m.m1, m.m2, m.cb, m.sb
        off, gain, asym = p.stroke_offset_rad, p.gain_rad_per_v, p.drag_asymmetry
        flags = 0
        if thrust_n <= 0.0:
            if thrust_n < 0.0:
                flags |= LIMIT_THRUST
            self._sol = [0.0, 0.0, self._sol[2], 0.0]
            return (0.0, 0.0, 0.0, 0.0), flags
        a_l, a_r, bias, split = self._sol
        total = thrust_n / nz
        lift_l = (tau_i + (r * nz + h * ny) * total) / (2.0 * r * nz)
        lift_r = total - lift_l
        if lift_l < 0.0 or lift_r < 0.0:
            flags |= LIMIT_TORQUE
            lift_l, lift_r = max(lift_l, 0.0), max(lift_r, 0.0)
        lifts = (lift_l, lift_r)
        split_max = 1.0
        for _ in range(sweeps or p.solver_sweeps):
            # thrust + roll -> amplitudes (lift = k_L w^2 A^2 (m1^2 + split^2 m2^2) / 2)
            amps = [math.sqrt(lifts[w] / (0.5 * kl * om2 * (m1[w] * m1[w]
                                                              + split * split * m2[w] * m2[w])))
                    for w in (0, 1)]
            # Bessel terms, phi1, and the per-unit-split Phi2 of each wing
            terms = []
            for w, s in ((0, 1.0), (1, -1.0)):
                p1 = amps[w] * m1[w]
                j1, j2, j3 = _bessel123(p1)
                terms.append((p1, p1 * j1, sb[w] * (0.5 * p1 * (j1 + 3.0 * j3) - 8.0 * j2),
                              amps[w] * s * 0.5 * m2[w]))
            # yaw: tau_k = c0 + c1 split
            c0 = c1 = 0.0
            for w, s in ((0, 1.0), (1, -1.0)):
                p1, pj, qc, u2 = terms[w]
                pm = off[w] + gain[w] * bias
                sp_, cp_ = math.sin(pm), math.cos(pm)
                c0 += r * ny * kl * om2 * sp_ * pj - s * r * (nx * lifts[w]
                                                              - kd * asym[w] * lifts[w] / kl)
                c1 += r * ny * kl * om2 * cp_ * u2 * qc + s * r * kd * om2 * _EIGHT_3PI * p1 \
                    * u2 * cb[w]
            if abs(c1) > 1e-30:
                split = (tau_k - c0) / c1
                if not -split_max <= split <= split_max:
                    split = math.copysign(split_max, split)
            # pitch: sum smean_w(bias) = (h sum fx_w - tau_j) / (r n_z), Newton in the bias
            fx_sum = 0.0
            for w in (0, 1):
                p1, pj, qc, u2 = terms[w]
                fx_sum += nx * lifts[w] - kd * om2 * _EIGHT_3PI * p1 * u2 * split * cb[w] \
                    - kd * asym[w] * lifts[w] / kl
            target = (h * fx_sum - tau_j) / (r * nz * kl * om2)
            for _k in range(2):
                g = dg = 0.0
                for w in (0, 1):
                    p1, pj, qc, u2 = terms[w]
                    pm = off[w] + gain[w] * bias
                    sp_, cp_ = math.sin(pm), math.cos(pm)
                    g += sp_ * pj + cp_ * u2 * split * qc
                    dg += gain[w] * (cp_ * pj - sp_ * u2 * split * qc)
                if dg <= 0.0:
                    break
                step = (g - target) / dg
                bias -= step
                lim = 0.5 * math.pi / max(gain[0], gain[1], 1e-12)
                if abs(bias) > lim:
                    bias = math.copysign(lim, bias)
                    flags |= LIMIT_TORQUE
        a_l, a_r = (math.sqrt(lifts[w] / (0.5 * kl * om2 * (m1[w] * m1[w]
                                                             + split * split * m2[w] * m2[w])))
                    for w in (0, 1))
        self._sol = [a_l, a_r, bias, split]
        return (a_l, a_r, bias, split), flags

    def _limit(self, a_l: float, a_r: float, bias: float, split: float):
        """Trims, then the amplitude, bias, split and rail limits: (drive, flags)."""
        p = self.params
        flags = 0
        a_l += p.trim_amp_diff_v
        a_r -= p.trim_amp_diff_v
        bias += p.trim_bias_v
        split += p.trim_split
        if abs(split) > p.max_split:
            split, flags = math.copysign(p.max_split, split), flags | LIMIT_SPLIT
        if abs(bias) > p.max_bias_v:
            bias, flags = math.copysign(p.max_bias_v, bias), flags | LIMIT_BIAS
        a_l, a_r = max(a_l, 0.0), max(a_r, 0.0)
        if a_l > p.max_amplitude_v or a_r > p.max_amplitude_v:
            flags |= LIMIT_AMPLITUDE
            a_l, a_r = min(a_l, p.max_amplitude_v), min(a_r, p.max_amplitude_v)
        head = min(p.v_mid_v + bias, p.v_rail_v - p.v_mid_v - bias) / carrier_peak(split)
        if a_l > head or a_r > head:
            flags |= LIMIT_RAIL
            a_l, a_r = min(a_l, head), min(a_r, head)
        return (a_l, a_r, bias, split), flags

    def _emit(self, t0_s: float, dt_s: float, drives: list, flags_list: list) -> DriveBlock:
        """Voltages of the waveform for each sample, slew-limited and rail-clipped."""
        p = self.params
        w = _TWO_PI * p.carrier_hz
        vmid, rail, slew = p.v_mid_v, p.v_rail_v, p.slew_limit_v_per_sample
        vl_prev, vr_prev = self._v_prev
        vls, vrs, phases = [], [], []
        block_flags = hits = 0
        k0, r0 = block_grid(t0_s, dt_s)
        for k, ((a_l, a_r, bias, split), fl) in enumerate(zip(drives, flags_list)):
            ph = math.fmod(w * sample_time(k0, r0, k, dt_s) + p.carrier_phase0_rad, _TWO_PI)
            if ph < 0.0:
                ph += _TWO_PI
            s1, s2 = math.sin(ph), 0.5 * split * math.sin(2.0 * ph)
            c = vmid + bias
            vl = c + a_l * (s1 + s2)
            vr = c + a_r * (s1 - s2)
            if vl - vl_prev > slew or vl_prev - vl > slew:
                vl, fl = vl_prev + math.copysign(slew, vl - vl_prev), fl | LIMIT_SLEW
            if vr - vr_prev > slew or vr_prev - vr > slew:
                vr, fl = vr_prev + math.copysign(slew, vr - vr_prev), fl | LIMIT_SLEW
            if not (vl == vl and vr == vr):                  # last line of defence: never a NaN out
                vl, vr, fl = vl_prev, vr_prev, fl | LIMIT_NONFINITE
            vl = 0.0 if vl < 0.0 else rail if vl > rail else vl
            vr = 0.0 if vr < 0.0 else rail if vr > rail else vr
            vls.append(vl)
            vrs.append(vr)
            phases.append(ph)
            vl_prev, vr_prev = vl, vr
            if fl:
                hits += 1
                block_flags |= fl
                for bit, name in LIMIT_NAMES.items():
                    if fl & bit:
                        self.flag_counts[name] += 1
        self._v_prev = (vl_prev, vr_prev)
        self.total_limit_hits += hits
        if drives:
            self._drive = drives[-1]
        cols = list(zip(*drives)) if drives else [(), (), (), ()]
        return DriveBlock(tuple(vls), tuple(vrs), tuple(phases), block_flags, hits,
                          tuple(cols[0]), tuple(cols[1]), tuple(cols[2]), tuple(cols[3]))

    # ------------------------------------------------------------------------------------
    def map_block(self, t0_s: float, dt_s: float, thrust_n: Sequence[float],
                  torque_x_nm: Sequence[float], torque_y_nm: Sequence[float],
                  torque_z_nm: Sequence[float]) -> DriveBlock:
        """Map N commands (thrust [N], body torques [N m]) at t0_s + k dt_s to N samples."""
        n = len(thrust_n)
        if not (len(torque_x_nm) == len(torque_y_nm) == len(torque_z_nm) == n):
            raise ValueError(f"thrust_n and torque_*_nm must be equally long, got {n}, "
                             f"{len(torque_x_nm)}, {len(torque_y_nm)}, {len(torque_z_nm)}")
        _check_time(t0_s, dt_s)
        tt = self.params.trim_torque_nm
        drives, flags = [], []
        for f, tx, ty, tz in zip(thrust_n, torque_x_nm, torque_y_nm, torque_z_nm):
            fl = 0
            if not math.isfinite(f + tx + ty + tz):
                f = tx = ty = tz = 0.0
                fl = LIMIT_NONFINITE
            try:
                sol, f1 = self.solve(f, tx + tt[0], ty + tt[1], tz + tt[2])
                d, f2 = self._limit(*sol) if f > 0.0 else ((0.0, 0.0, 0.0, 0.0), 0)
            except (ArithmeticError, ValueError):        # overflow / 0-division of an absurd command
                d, f1, f2 = (0.0, 0.0, 0.0, 0.0), LIMIT_NONFINITE, 0
            if not math.isfinite(d[0] + d[1] + d[2] + d[3]):   # e.g. 1e300 N: the inverse overflows to NaN
                d, f1, f2 = (0.0, 0.0, 0.0, 0.0), LIMIT_NONFINITE, 0
                self._sol = [0.0, 0.0, 0.0, 0.0]           # no NaN warm start for the next sample
            drives.append(d)
            flags.append(fl | f1 | f2)
        return self._emit(t0_s, dt_s, drives, flags)

    def ramp_down_block(self, t0_s: float, dt_s: float, n: int) -> DriveBlock:
        """N samples ramping amplitude and bias to zero at ``ramp_down_rate_vps`` (split to 0
        at the same fraction), e.g. when commands stop; the warm start is reset."""
        _check_time(t0_s, dt_s)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        step = self.params.ramp_down_rate_vps * dt_s
        a_l, a_r, bias, split = self._drive
        drives = []
        for _ in range(int(n)):
            big = max(a_l, a_r, abs(bias))
            frac = max(0.0, big - step) / big if big > 0.0 else 0.0
            a_l, a_r = max(0.0, a_l - step), max(0.0, a_r - step)
            bias = math.copysign(max(0.0, abs(bias) - step), bias)
            split *= frac
            drives.append((a_l, a_r, bias, split))
        self._sol = [0.0, 0.0, 0.0, 0.0]
        return self._emit(t0_s, dt_s, drives, [0] * len(drives))


def _check_time(t0_s: float, dt_s: float) -> None:
    if not math.isfinite(t0_s):
        raise ValueError(f"t0_s must be finite, got {t0_s!r}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be positive, got {dt_s!r}")
