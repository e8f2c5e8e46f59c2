"""True plant of the robotic insect: rigid body on SO(3) driven by the piezo drive voltages.

Plain Python core (no rclpy), deliberately richer than the controller's model (eq. 1-4, 19-20
with known thrust and torque):

* input = two actuator voltages per 10 kHz sample, through the resonant actuators and
  instantaneous quasi-steady wing forces of :mod:`bee_sim.actuation` (120 Hz force ripple,
  actuation lag, rail saturation; torque offsets, thrust offset and thrust misalignment emerge
  from the true calibration's deviations from the nominal one);
* wing drag at r_w = h_w above the CoM, F = -b_w (v + w x r_w), tau = r_w x F, extra rotational
  damping, an optional wire tether (spring-damper, bee_sim.disturbance), and seeded band-limited
  (Ornstein-Uhlenbeck) torque and force noise (unsteady aerodynamics; mostly yaw by default);
* wall and floor contacts of :mod:`bee_sim.contact`.

Integration per sample dt: the wing wrench is the trapezoid average over the sample; position and
velocity by the constant-acceleration update (exact for that wrench; drag and tether are taken at
the step start, first order in them); body rates by the explicit midpoint rule on eq. (1); the
rotation by the exact exponential R <- R exp([w_mid dt]x) (Rodrigues), re-orthonormalised every
256 steps.

Compiled: the per-sample work (actuators, noise, rigid body, the touch test near a surface, the
held robot's pivot, hold and take-off) is the bee_common.jit kernel :func:`plant_run`, one call per
``step_block`` plus one per contact transition; the touch rules of a free robot (attach, bounce,
slide, land, crash: :meth:`ContactModel.resolve`) and the event texts stay in Python, run at the
samples where a contact point is inside a surface (and every sample of a slide).  BEE_JIT=0 runs
the same source interpreted.  bench/bench_plant.py prints both speeds (20-sample blocks and a
state read per block: ~150x real time per CPU second compiled, ~10x interpreted, 2-core machine).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from bee_common import jit
from bee_common.jit import kernel
from bee_common.rotations import quat_from_rotation, rotation_from_quat
from bee_common.schema import field_info, from_mapping, param, to_mapping
from bee_sim.actuation import (WING_PARAMS_SIZE, Actuation, ActuatorCalibration, drive_for_wrench,
                               drive_voltages, stroke_averaged_body_wrench, wrench_block_kernel)
from bee_sim.contact import (ContactEvent, ContactModel, FloorParams, WallParams, held_sample, rotation_about,
                             touches)
from bee_sim.disturbance import BandLimitedNoise, ou_block_add, tether_kernel, tether_wrench

_CAL = {f.name: f for f in dataclasses.fields(ActuatorCalibration)}


def _nominal(name: str):
    """A RobotParams field mirroring ActuatorCalibration.<name> (the nominal calibration)."""
    f = _CAL[name]
    md = field_info(f)
    return param(f.default, md["lo"], md["hi"], md["unit"], "nominal calibration: " + md["doc"])


_PADS = (1.5e-3, 1.5e-3, -7.0e-3, 1.5e-3, -1.5e-3, -7.0e-3, -1.5e-3, 1.5e-3, -7.0e-3, -1.5e-3, -1.5e-3, -7.0e-3)
_BODY = (0.0, 0.0, 6.0e-3,                     # top of the body
         2.5e-3, 0.0, 0.0, -2.5e-3, 0.0, 0.0,   # front and back of the body at the CoM
         0.0, 14.0e-3, 10.0e-3, 0.0, -14.0e-3, 10.0e-3,        # wing tips at mid-stroke
         11.0e-3, 7.0e-3, 10.0e-3, 11.0e-3, -7.0e-3, 10.0e-3)  # wing tips at full forward stroke


@dataclass(frozen=True)
class RobotParams:
    """The TRUE robot: physical values, nominal actuator calibration, and the true unknowns.

    True calibration = nominal + the ``*_error*`` fields (see :meth:`true_calibration`).
    Status P/C/E as in shared/robot-parameters.md.
    """

    mass_kg: float = param(1.0e-4, 1e-6, 1e-2, "kg", "mass with the 4 steel shims (P: 100 mg, sec. 5.5)")
    inertia_kgm2: tuple = param((2.0e-9, 1.9e-9, 0.5e-9), 1e-13, 1e-6, "kg m^2",
                                "principal inertia (J_ii, J_jj, J_kk) (E: 80 mg C-values + shims; 0.1 uNm -> 50 rad/s^2, sec. 6.1)")
    gravity_mps2: float = param(9.81, 0.0, 20.0, "m/s^2", "gravity")
    drag_coeff_nspm: float = param(2.0e-4, 0.0, 1.0, "N s/m", "stroke-averaged wing drag b_w at r_w = h_w (C: dd292 / Fuller)")
    rot_damping_n_m_s: tuple = param((0.0, 0.0, 1.6e-8), 0.0, 1e-5, "N m s",
                                   "extra rotational damping (i, j, k) beyond r_w x F (E: yaw ~ b_w r_cp^2)")
    tether_stiffness_npm: float = param(0.0, 0.0, 10.0, "N/m", "wire tether spring to tether_anchor_m, 0 = off (E)")
    tether_anchor_m: tuple = param((0.0, 0.0, 0.08), -10.0, 10.0, "m", "tether rest point (world)")
    tether_damping_nspm: float = param(0.0, 0.0, 10.0, "N s/m", "wire tether damping of the attachment point's "
                                       "velocity, 0 = off (E; bee_sim.disturbance.tether_wrench)")
    tether_attach_m: tuple = param((0.0, 0.0, 0.0), -0.05, 0.05, "m",
                                   "where the tether meets the body (body frame); its torque is r_a x F (E)")
    torque_noise_n_m: tuple = param((2.0e-8, 2.0e-8, 5.0e-8), 0.0, 1e-5, "N m",
                                   "std of OU torque noise (i, j, k): unsteady aerodynamics, unreliable yaw (E)")
    torque_noise_tau_s: float = param(0.02, 1e-4, 10.0, "s", "correlation time of the torque and force noise (E); "
                                      "one-sided PSD 4 s^2 tau / (1 + (2 pi f tau)^2), bee_sim.disturbance")
    force_noise_n: tuple = param((0.0, 0.0, 0.0), 0.0, 1e-2, "N",
                                 "std of the body-frame OU force noise (i, j, k): unsteady aerodynamics (E), 0 = off")
    pad_positions_m: tuple = param(_PADS, -0.05, 0.05, "m", "4 landing-gear pads (x, y, z) body frame (E: sec. 5.5, 13 mm body)")
    body_points_m: tuple = param(_BODY, -0.05, 0.05, "m", "body and wing contact points (x, y, z) body frame (E)")
    # nominal calibration (the same names as ActuatorCalibration; the mapper's values)
    v_mid_v: float = _nominal("v_mid_v")
    v_rail_v: float = _nominal("v_rail_v")
    carrier_hz: float = _nominal("carrier_hz")
    gain_rad_per_v: tuple = _nominal("gain_rad_per_v")
    resonance_hz: tuple = _nominal("resonance_hz")
    damping_ratio: tuple = _nominal("damping_ratio")
    lag_s: tuple = _nominal("lag_s")
    stroke_offset_rad: tuple = _nominal("stroke_offset_rad")
    drag_asymmetry: tuple = _nominal("drag_asymmetry")
    lift_coeff_ns2: float = _nominal("lift_coeff_ns2")
    drag_coeff_ns2: float = _nominal("drag_coeff_ns2")
    r_cp_m: float = _nominal("r_cp_m")
    h_w_m: float = _nominal("h_w_m")
    thrust_misalignment_rad: tuple = _nominal("thrust_misalignment_rad")
    # true deviations from the nominal calibration (the unknowns the controller must adapt to)
    gain_error_frac: tuple = param((0.07, -0.02), -0.5, 0.5, "", "true gain = nominal (1 + e) per wing (E: -> roll offset)")
    resonance_error_hz: tuple = param((-1.0, 1.5), -50.0, 50.0, "Hz", "true resonance = nominal + e per wing (E)")
    damping_ratio_error: tuple = param((0.0, 0.0), -0.19, 1.0, "", "true damping ratio = nominal + e per wing, the gain "
                                       "rescaled so that the stroke amplitude at the carrier is unchanged (the lab "
                                       "characterises it, sec. 5.2) (E: sets the true thrust lag, gamma of eq. 4)")
    lag_error_s: tuple = param((1.5e-4, 1.5e-4), 0.0, 0.01, "s", "true piezo lag = nominal + e per wing (E)")
    stroke_offset_error_rad: tuple = param((0.0, -0.01), -0.5, 0.5, "rad", "true mean-stroke offset = nominal + e (E: -> pitch offset)")
    drag_asymmetry_error: tuple = param((0.02, -0.01), -0.5, 0.5, "", "true drag asymmetry = nominal + e (E: -> yaw offset)")
    lift_coeff_error_frac: float = param(-0.05, -0.5, 0.5, "", "true k_L = nominal (1 + e) (E: -> thrust offset)")
    thrust_misalignment_error_rad: tuple = param((0.04, -0.03), -0.5, 0.5, "rad",
                                                 "true (eps_i, eps_j) of eq. 19 = nominal + e (P: ~0.1-0.2 rad, sec. 3.3, 6.1)")
    # between-flight changes (used by Plant.drift / Plant.apply_repair)
    drift_gain_sigma_frac: float = param(0.003, 0.0, 0.5, "", "per-flight random walk of gain_error_frac (E: hinge fatigue)")
    drift_stroke_offset_sigma_rad: float = param(0.002, 0.0, 0.5, "rad", "per-flight random walk of stroke_offset_error_rad (E)")
    drift_resonance_sigma_hz: float = param(0.2, 0.0, 50.0, "Hz", "per-flight random walk of resonance_error_hz (E)")
    repair_gain_sigma_frac: float = param(0.03, 0.0, 0.5, "", "spread of gain_error_frac after a repair (E: sec. 5.6, 6.1)")
    repair_stroke_offset_sigma_rad: float = param(0.03, 0.0, 0.5, "rad", "spread of stroke_offset_error_rad after a repair (E)")
    repair_resonance_sigma_hz: float = param(2.0, 0.0, 50.0, "Hz", "spread of resonance_error_hz after a repair (E)")
    repair_misalignment_sigma_rad: float = param(0.03, 0.0, 0.5, "rad", "spread of thrust_misalignment_error_rad after a repair (E)")

    def validate(self) -> None:
        if len(self.pad_positions_m) != 12:
            raise ValueError("parameter 'pad_positions_m' must hold 4 (x, y, z) triples")
        self.nominal_calibration()
        self.true_calibration()

    def nominal_calibration(self) -> ActuatorCalibration:
        """The nominal ActuatorCalibration (what the mapper assumes)."""
        return from_mapping(ActuatorCalibration, {k: getattr(self, k) for k in _CAL}, prefix="robot.")

    def true_calibration(self) -> ActuatorCalibration:
        """Nominal calibration with the true errors applied (what the plant flies with)."""
        pair = lambda a, b, f: tuple(f(x, y) for x, y in zip(a, b))  # noqa: E731
        d = {k: getattr(self, k) for k in _CAL}
        d.update(gain_rad_per_v=pair(self.gain_rad_per_v, self.gain_error_frac, lambda g, e: g * (1.0 + e)),
                 resonance_hz=pair(self.resonance_hz, self.resonance_error_hz, lambda f, e: f + e),
                 lag_s=pair(self.lag_s, self.lag_error_s, lambda f, e: f + e),
                 damping_ratio=pair(self.damping_ratio, self.damping_ratio_error, lambda f, e: f + e),
                 stroke_offset_rad=pair(self.stroke_offset_rad, self.stroke_offset_error_rad, lambda f, e: f + e),
                 drag_asymmetry=pair(self.drag_asymmetry, self.drag_asymmetry_error, lambda f, e: f + e),
                 lift_coeff_ns2=self.lift_coeff_ns2 * (1.0 + self.lift_coeff_error_frac),
                 thrust_misalignment_rad=pair(self.thrust_misalignment_rad, self.thrust_misalignment_error_rad,
                                              lambda f, e: f + e))
        if any(self.damping_ratio_error):
            # same |H| at the carrier with the true damping as with the nominal one (sec. 5.2)
            w = 2.0 * math.pi * self.carrier_hz
            def mag(fn, z):
                wn = 2.0 * math.pi * fn
                return 1.0 / abs(complex(wn * wn - w * w, 2.0 * z * wn * w))
            d["gain_rad_per_v"] = tuple(
                g * mag(fn, z) / mag(fn, z + e) for g, fn, z, e in zip(
                    d["gain_rad_per_v"], d["resonance_hz"], self.damping_ratio, self.damping_ratio_error))
        return from_mapping(ActuatorCalibration, d, prefix="robot.(true) ")


@dataclass(frozen=True)
class TrueState:
    """Ground truth.  World frame except omega (body); rotation = R row-major (body -> world).

    ``quat_xyzw`` is normalised with w >= 0; ``accel_mps2`` is the kinematic acceleration of the
    last step (gravity included).
    """

    t_s: float
    position_m: tuple
    velocity_mps: tuple
    accel_mps2: tuple
    quat_xyzw: tuple
    rotation: tuple
    omega_body_radps: tuple
    status: str  # 'flying' | 'contact' | 'perched' | 'sliding' | 'on_floor' | 'crashed'


@dataclass(frozen=True)
class HoverTrim:
    """Drive and attitude that hold the TRUE robot in hover (waveform of bee_sim.actuation)."""

    amp_left_v: float
    amp_right_v: float
    bias_v: float
    split: float
    quat_xyzw: tuple        # hover attitude (thrust vertical), minimal rotation from upright
    residual_accel_mps2: float  # |mean acceleration| in the last shooting check


@dataclass(frozen=True)
class TrueOffsets:
    """The unknowns as the paper's controller sees them (sec. 3.3), at the nominal hover drive."""

    torque_offset_n_m: tuple   # tau_o with tau = tau_c - tau_o (eq. 30 text)
    thrust_offset_mps2: float  # T_o with Gamma -> T_c - T_o (eq. 20), normalised by the given mass
    thrust_misalignment_rad: tuple  # (eps_i, eps_j), eq. 19
    nominal_drive: tuple      # (amp_left_v, amp_right_v, bias_v, split)


# ----------------------------------------------------------------------------- rotation helpers
@kernel
def orthonormalize_in_place(s, k):
    """Nearest rotation to the row-major R = s[k:k+9] by one Newton step of the polar
    decomposition, R <- (R / 2) (3 I - R^T R), in place."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = (s[k], s[k + 1], s[k + 2], s[k + 3], s[k + 4], s[k + 5],
                                                   s[k + 6], s[k + 7], s[k + 8])
    # B = 3 I - R^T R (symmetric)
    b00 = 3.0 - (m00 * m00 + m10 * m10 + m20 * m20)
    b11 = 3.0 - (m01 * m01 + m11 * m11 + m21 * m21)
    b22 = 3.0 - (m02 * m02 + m12 * m12 + m22 * m22)
    b01 = -(m00 * m01 + m10 * m11 + m20 * m21)
    b02 = -(m00 * m02 + m10 * m12 + m20 * m22)
    b12 = -(m01 * m02 + m11 * m12 + m21 * m22)
    for r in range(3):
        h0, h1, h2 = 0.5 * s[k + 3 * r], 0.5 * s[k + 3 * r + 1], 0.5 * s[k + 3 * r + 2]
        s[k + 3 * r] = h0 * b00 + h1 * b01 + h2 * b02
        s[k + 3 * r + 1] = h0 * b01 + h1 * b11 + h2 * b12
        s[k + 3 * r + 2] = h0 * b02 + h1 * b12 + h2 * b22


def orthonormalize(r: Sequence[float]) -> tuple:
    """Nearest rotation by one Newton step of the polar decomposition, R <- R (3 I - R^T R) / 2."""
    m = np.array(r, dtype=float).reshape(9)
    orthonormalize_in_place(m, 0)
    return tuple(m.tolist())


def _period_samples(dt_s: float, carrier_hz: float) -> int:
    """Fewest samples spanning a whole number of carrier cycles (<= 64 cycles), else ~12 cycles."""
    spc = 1.0 / (dt_s * carrier_hz)
    for cycles in range(1, 65):
        n = spc * cycles
        if abs(n - round(n)) < 1e-6 * n:
            return int(round(n))
    return int(round(12 * spc))


STATE_SIZE = 24  # p(3) v(3) R(9, row-major) w(3) actuators (y, e, e_dot) x 2

# The kernels' plant state (float64, one vector per Plant): p v R w a, counters, noise, actuators
_S_P, _S_V, _S_R, _S_W, _S_A = 0, 3, 6, 15, 18
_S_STEPS, _S_SINCE_ORTHO, _S_T0 = 21, 22, 23          # samples since t0, samples since re-orthonormalising
_S_TNOISE, _S_FNOISE, _S_ACT = 24, 27, 30             # OU torque / force noise (3 each), Actuation.x (12)
_S_SIZE = 42
# plant parameters (float64), packed once per robot
_P_DT, _P_IM, _P_G, _P_IJ, _P_KJ, _P_BW, _P_HW, _P_ROTD = 0, 1, 2, 3, 6, 9, 10, 11
_P_TETHER, _P_ANCHOR, _P_ATTACH, _P_TK, _P_TC = 14, 15, 18, 21, 22
_P_TN_A, _P_TN_Q, _P_FN_A, _P_FN_Q, _P_WING = 23, 24, 27, 28, 31
_P_SIZE = _P_WING + WING_PARAMS_SIZE
_RESOLVE = -1   # plant_run code: a free robot's contact rules (ContactModel.resolve) are due
_NO_DRAWS = np.zeros((0, 3))


@kernel
def plant_run(pp, s, cp, cs, points, v_left_v, v_right_v, t_draws, f_draws, cols, k0):
    """Samples k0.. of a block, in place on the state ``s`` and the contact state ``cs``.

    At k0 = 0 first the block's wing wrench (actuators, trapezoid mean per sample) plus the OU
    torque and force noise (``t_draws``/``f_draws``: rows of 3 standard normals, or none) into
    ``cols`` (n, 6).  Then the rigid body while the contact status stays as it is.  Returns
    (k, code): k = samples done; code 0 at the block's end, _RESOLVE when a free robot is within
    reach of a surface touching it (or slides): the contact rules are due after sample k - 1; or
    a held_sample code (a held robot's status changed at sample k - 1).
    """
    n = v_left_v.shape[0]
    if k0 == 0:
        wrench_block_kernel(pp[31:], s[30:42], v_left_v, v_right_v, cols)
        if t_draws.shape[0] > 0:
            ou_block_add(pp[23], pp[24:27], s[24:27], t_draws, cols, 3)
        if f_draws.shape[0] > 0:
            ou_block_add(pp[27], pp[28:31], s[27:30], f_draws, cols, 0)
    if cs[0] < 1.5:   # flying or sliding
        return _free_run(pp, s, cp, cs, points, cols, k0, n)
    dt = float(pp[0])
    for i in range(k0, n):   # held: the contact model moves the body
        s[21] += 1.0
        fx, fy, fz = float(cols[i, 0]), float(cols[i, 1]), float(cols[i, 2])
        fwx = float(s[6]) * fx + float(s[7]) * fy + float(s[8]) * fz
        fwz = float(s[12]) * fx + float(s[13]) * fy + float(s[14]) * fz
        vz0 = float(s[5])
        code = held_sample(cp, cs, s, fwx, fwz, float(s[23] + s[21] * dt), dt)
        s[18], s[19], s[20] = 0.0, 0.0, (s[5] - vz0) / dt
        if code != 0:
            return i + 1, code
    return n, 0


@kernel
def _free_run(pp, s, cp, cs, points, cols, k0, n):
    """Free flight from sample k0 (see :func:`plant_run`); the integration of the module docstring.

    Loads are wrapped in float(): Python floats when interpreted, a no-op when compiled.
    """
    dt = float(pp[0])
    hdt, hdt2 = 0.5 * dt, 0.5 * dt * dt
    im, g = float(pp[1]), float(pp[2])
    ijx, ijy, ijz = float(pp[3]), float(pp[4]), float(pp[5])
    kx, ky, kz = float(pp[6]), float(pp[7]), float(pp[8])
    bw, hw = float(pp[9]), float(pp[10])
    ci, cj, ck = float(pp[11]), float(pp[12]), float(pp[13])
    tether = float(pp[14]) > 0.0
    x_near, z_near = float(cp[10]), float(cp[11])
    sliding = cs[0] > 0.5
    px, py, pz = float(s[0]), float(s[1]), float(s[2])
    vx, vy, vz = float(s[3]), float(s[4]), float(s[5])
    r00, r01, r02 = float(s[6]), float(s[7]), float(s[8])
    r10, r11, r12 = float(s[9]), float(s[10]), float(s[11])
    r20, r21, r22 = float(s[12]), float(s[13]), float(s[14])
    wx, wy, wz = float(s[15]), float(s[16]), float(s[17])
    ax, ay, az = float(s[18]), float(s[19]), float(s[20])
    steps, since = float(s[21]), float(s[22])
    tfx = tfy = tfz = 0.0
    code = 0
    i = k0
    while i < n:
        fx, fy, fz = float(cols[i, 0]), float(cols[i, 1]), float(cols[i, 2])
        tx, ty, tz = float(cols[i, 3]), float(cols[i, 4]), float(cols[i, 5])
        if tether:   # wire tether at the step start (bee_sim.disturbance.tether_wrench)
            tfx, tfy, tfz, ttx, tty, ttz = tether_kernel(
                px, py, pz, vx, vy, vz, r00, r01, r02, r10, r11, r12, r20, r21, r22, wx, wy, wz,
                pp[15], pp[16], pp[17], pp[18], pp[19], pp[20], pp[21], pp[22])
            tx += ttx
            ty += tty
            tz += ttz
        # drag at r_w = (0, 0, h_w): F = -b_w (v_body + w x r_w), tau = r_w x F
        dfx = -bw * (r00 * vx + r10 * vy + r20 * vz + wy * hw)
        dfy = -bw * (r01 * vx + r11 * vy + r21 * vz - wx * hw)
        dfz = -bw * (r02 * vx + r12 * vy + r22 * vz)
        fx += dfx
        fy += dfy
        fz += dfz
        tx += -hw * dfy - ci * wx
        ty += hw * dfx - cj * wy
        tz -= ck * wz
        # eq. (3) (thrust direction and offsets are inside the wing wrench)
        ax = (r00 * fx + r01 * fy + r02 * fz) * im
        ay = (r10 * fx + r11 * fy + r12 * fz) * im
        az = (r20 * fx + r21 * fy + r22 * fz) * im - g
        if tether:
            ax += tfx * im
            ay += tfy * im
            az += tfz * im
        px += vx * dt + ax * hdt2
        py += vy * dt + ay * hdt2
        pz += vz * dt + az * hdt2
        vx += ax * dt
        vy += ay * dt
        vz += az * dt
        # eq. (1) by the explicit midpoint rule: J w_dot = tau - w x J w
        mx = wx + hdt * (tx * ijx - kx * wy * wz)
        my = wy + hdt * (ty * ijy - ky * wz * wx)
        mz = wz + hdt * (tz * ijz - kz * wx * wy)
        wx += dt * (tx * ijx - kx * my * mz)
        wy += dt * (ty * ijy - ky * mz * mx)
        wz += dt * (tz * ijz - kz * mx * my)
        # eq. (2) exactly over the step: R <- R exp([a x]), a = w_mid dt (Rodrigues)
        qx, qy, qz = mx * dt, my * dt, mz * dt
        th2 = qx * qx + qy * qy + qz * qz
        if th2 < 1e-4:
            s1 = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
            s2 = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
        else:
            th = math.sqrt(th2)
            s1 = math.sin(th) / th
            s2 = (1.0 - math.cos(th)) / th2
        e00 = 1.0 - s2 * (qy * qy + qz * qz)
        e11 = 1.0 - s2 * (qx * qx + qz * qz)
        e22 = 1.0 - s2 * (qx * qx + qy * qy)
        sxy, sxz, syz = s2 * qx * qy, s2 * qx * qz, s2 * qy * qz
        e01, e10 = sxy - s1 * qz, sxy + s1 * qz
        e02, e20 = sxz + s1 * qy, sxz - s1 * qy
        e12, e21 = syz - s1 * qx, syz + s1 * qx
        r00, r01, r02 = (r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21,
                         r00 * e02 + r01 * e12 + r02 * e22)
        r10, r11, r12 = (r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21,
                         r10 * e02 + r11 * e12 + r12 * e22)
        r20, r21, r22 = (r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21,
                         r20 * e02 + r21 * e12 + r22 * e22)
        steps += 1.0
        since += 1.0
        i += 1
        if since >= 256.0:
            s[6], s[7], s[8], s[9], s[10], s[11], s[12], s[13], s[14] = r00, r01, r02, r10, r11, r12, r20, r21, r22
            orthonormalize_in_place(s, 6)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (float(s[6]), float(s[7]), float(s[8]), float(s[9]),
                                                           float(s[10]), float(s[11]), float(s[12]),
                                                           float(s[13]), float(s[14]))
            since = 0.0
        if px > x_near or pz < z_near or sliding:
            s[0], s[1], s[2] = px, py, pz
            s[6], s[7], s[8], s[9], s[10], s[11], s[12], s[13], s[14] = r00, r01, r02, r10, r11, r12, r20, r21, r22
            if sliding or touches(cp, s, points):
                code = -1
                break
    s[0], s[1], s[2] = px, py, pz
    s[3], s[4], s[5] = vx, vy, vz
    s[6], s[7], s[8], s[9], s[10], s[11], s[12], s[13], s[14] = r00, r01, r02, r10, r11, r12, r20, r21, r22
    s[15], s[16], s[17] = wx, wy, wz
    s[18], s[19], s[20] = ax, ay, az
    s[21], s[22] = steps, since
    return i, code


class Plant:
    """The true robot.  ``step_block`` advances one sample per drive voltage pair."""

    def __init__(self, robot: RobotParams, wall: WallParams, floor: FloorParams, dt_s: float = 1e-4,
                 rng: np.random.Generator | None = None) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a positive finite number, got {dt_s}")
        self.wall, self.floor = wall, floor
        self._dt = float(dt_s)
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._s = np.zeros(_S_SIZE)   # the kernels' state vector (_S_* indices)
        self._s[_S_R:_S_R + 9] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        self._cols: dict[int, np.ndarray] = {}   # wrench columns per block length (scratch)
        self._cached_state: TrueState | None = None
        self._set_robot(robot)
        self.reset((0.0, 0.0, floor.z_m), on_floor=floor.enabled)  # standing at the origin until reset

    # ------------------------------------------------------------------ parameters
    @property
    def robot(self) -> RobotParams:
        return self._robot

    @property
    def dt_s(self) -> float:
        return self._dt

    def _set_robot(self, robot: RobotParams) -> None:
        self._robot = robot
        self._true = robot.true_calibration()
        self._act = Actuation(self._true, self._dt)
        self._contact = ContactModel(self.wall, self.floor, robot.mass_kg, robot.inertia_kgm2,
                                     robot.pad_positions_m, robot.body_points_m, robot.gravity_mps2, self._dt)
        self._tnoise = BandLimitedNoise(robot.torque_noise_n_m, robot.torque_noise_tau_s, self._dt)
        self._fnoise = BandLimitedNoise(robot.force_noise_n, robot.torque_noise_tau_s, self._dt)
        # the actuator and noise states live in the plant's state vector (views)
        st = self._s
        for obj, k in ((self._act, _S_ACT), (self._tnoise, _S_TNOISE), (self._fnoise, _S_FNOISE)):
            st[k:k + len(obj.x)] = obj.x
            obj.x = st[k:k + len(obj.x)]
        jx, jy, jz = robot.inertia_kgm2
        pp = np.zeros(_P_SIZE)
        pp[_P_DT], pp[_P_IM], pp[_P_G] = self._dt, 1.0 / robot.mass_kg, robot.gravity_mps2
        pp[_P_IJ:_P_IJ + 3] = (1.0 / jx, 1.0 / jy, 1.0 / jz)
        pp[_P_KJ:_P_KJ + 3] = ((jz - jy) / jx, (jx - jz) / jy, (jy - jx) / jz)
        pp[_P_BW], pp[_P_HW] = robot.drag_coeff_nspm, self._true.h_w_m
        pp[_P_ROTD:_P_ROTD + 3] = robot.rot_damping_n_m_s
        pp[_P_TETHER] = float(robot.tether_stiffness_npm > 0.0 or robot.tether_damping_nspm > 0.0)
        pp[_P_ANCHOR:_P_ANCHOR + 3], pp[_P_ATTACH:_P_ATTACH + 3] = robot.tether_anchor_m, robot.tether_attach_m
        pp[_P_TK], pp[_P_TC] = robot.tether_stiffness_npm, robot.tether_damping_nspm
        pp[_P_TN_A], pp[_P_TN_Q:_P_TN_Q + 3] = self._tnoise.a, self._tnoise.q
        pp[_P_FN_A], pp[_P_FN_Q:_P_FN_Q + 3] = self._fnoise.a, self._fnoise.q
        pp[_P_WING:] = self._act.params
        self._pp = pp
        self._cached_state = None

    def true_calibration(self) -> ActuatorCalibration:
        return self._true

    def nominal_calibration(self) -> ActuatorCalibration:
        return self._robot.nominal_calibration()

    def _changed(self, **changes) -> RobotParams:
        """Apply changes clipped to each field's range, rebuild; returns the new params."""
        fields = {f.name: f for f in dataclasses.fields(RobotParams)}
        values = to_mapping(self._robot)
        for k, v in changes.items():
            md = field_info(fields[k])
            lo = -math.inf if md["lo"] is None else md["lo"]
            hi = math.inf if md["hi"] is None else md["hi"]
            values[k] = [min(hi, max(lo, float(c))) for c in v] if isinstance(v, (tuple, list)) else min(hi, max(lo, v))
        robot = from_mapping(RobotParams, values, prefix="robot.")
        state = self.state
        self._set_robot(robot)
        self.reset(state.position_m, state.quat_xyzw, on_floor=state.status == "on_floor")
        return robot

    def drift(self, rng: np.random.Generator, scale: float = 1.0) -> RobotParams:
        """Between flights: random walk of the true gain, stroke-offset and resonance errors.

        Also resets the robot at its current pose, at rest.  Returns the new RobotParams.
        """
        r = self._robot
        n = lambda s: tuple(rng.normal(0.0, s * scale, size=2).tolist())  # noqa: E731
        return self._changed(
            gain_error_frac=np.add(r.gain_error_frac, n(r.drift_gain_sigma_frac)).tolist(),
            stroke_offset_error_rad=np.add(r.stroke_offset_error_rad, n(r.drift_stroke_offset_sigma_rad)).tolist(),
            resonance_error_hz=np.add(r.resonance_error_hz, n(r.drift_resonance_sigma_hz)).tolist())

    def apply_repair(self, rng: np.random.Generator, scale: float = 1.0) -> RobotParams:
        """Between flights: new wings and hinges (sec. 5.6) - the true errors are redrawn.

        Step change of the operating point: gain, stroke-offset, resonance and misalignment
        errors become fresh zero-mean draws with the repair spreads.  Returns the new params.
        """
        r = self._robot
        n = lambda s: rng.normal(0.0, s * scale, size=2).tolist()  # noqa: E731
        return self._changed(gain_error_frac=n(r.repair_gain_sigma_frac),
                             stroke_offset_error_rad=n(r.repair_stroke_offset_sigma_rad),
                             resonance_error_hz=n(r.repair_resonance_sigma_hz),
                             thrust_misalignment_error_rad=n(r.repair_misalignment_sigma_rad))

    # ------------------------------------------------------------------ state
    def reset(self, position_m: Sequence[float], quat_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
              velocity_mps: Sequence[float] = (0.0, 0.0, 0.0), on_floor: bool = False,
              omega_body_radps: Sequence[float] = (0.0, 0.0, 0.0), t_s: float | None = None) -> None:
        """Place the robot; actuators at rest at mid-rail.  Time continues unless ``t_s`` is given.

        ``on_floor``: the robot stands on the floor at rest (Z is adjusted so that its lowest
        contact point touches it; X, Y as given).
        """
        for name, vec in (("position_m", position_m), ("velocity_mps", velocity_mps),
                          ("omega_body_radps", omega_body_radps)):
            if len(vec) != 3 or not all(math.isfinite(float(c)) for c in vec):
                raise ValueError(f"{name} must be 3 finite numbers, got {tuple(vec)}")
        st = self._s
        if t_s is not None:
            st[_S_T0], st[_S_STEPS] = float(t_s), 0.0
        rot = rotation_from_quat(quat_xyzw)
        st[_S_R:_S_R + 9] = rot
        st[_S_P:_S_P + 3] = [float(c) for c in position_m]
        st[_S_V:_S_V + 3] = [float(c) for c in velocity_mps]
        st[_S_W:_S_W + 3] = [float(c) for c in omega_body_radps]
        st[_S_A:_S_A + 3] = 0.0
        st[_S_SINCE_ORTHO] = 0.0
        self._act.reset()
        self._tnoise.reset()
        self._fnoise.reset()
        self._cached_state = None
        if on_floor:
            st[_S_P + 2] = self.floor.z_m - self._contact.lowest_offset_z(rot)
            st[_S_V:_S_V + 3] = 0.0
            st[_S_W:_S_W + 3] = 0.0
            self._contact.reset("on_floor", rest_z_m=float(st[_S_P + 2]))
        else:
            self._contact.reset("flying")

    @property
    def t_s(self) -> float:
        return float(self._s[_S_T0] + self._s[_S_STEPS] * self._dt)

    @property
    def state(self) -> TrueState:
        if self._cached_state is None:
            x = self._s.tolist()
            r = tuple(x[6:15])
            self._cached_state = TrueState(
                t_s=x[_S_T0] + x[_S_STEPS] * self._dt, position_m=tuple(x[0:3]), velocity_mps=tuple(x[3:6]),
                accel_mps2=tuple(x[18:21]), quat_xyzw=quat_from_rotation(r), rotation=r,
                omega_body_radps=tuple(x[15:18]), status=self._contact.status)
        return self._cached_state

    def state_vector(self) -> np.ndarray:
        """Flat state (24,): p, v, R row-major, omega_body, actuators (y, e, e_dot) left/right."""
        return np.concatenate([self._s[0:18], self._s[_S_ACT:_S_ACT + 6]])

    def set_state_vector(self, x: Sequence[float]) -> None:
        """Inverse of :meth:`state_vector` (free flight; contacts unchanged)."""
        if len(x) != STATE_SIZE:
            raise ValueError(f"state must have {STATE_SIZE} elements, got {len(x)}")
        x = [float(c) for c in x]
        self._s[0:18] = x[0:18]
        self._act.set_state(x[18:24])
        self._cached_state = None

    # ------------------------------------------------------------------ continuous model
    def derivative(self, t_s: float, state: Sequence[float], drive: Sequence[float]) -> np.ndarray:
        """x_dot = f(t, x, u) of the free-flight plant (no contacts, no noise); x as state_vector.

        ``drive`` = (V_left, V_right) held constant, volts.  Slow; for tests and analysis.
        """
        x = np.asarray(state, dtype=float)
        if x.shape != (STATE_SIZE,):
            raise ValueError(f"state must have shape ({STATE_SIZE},), got {x.shape}")
        if len(drive) != 2:
            raise ValueError(f"drive must be (V_left, V_right), got {drive}")
        rb, cal = self._robot, self._true
        p, v, rm, w, act = x[0:3], x[3:6], x[6:15].reshape(3, 3), x[15:18], x[18:24]
        dx = np.zeros(STATE_SIZE)
        for s, vin in ((0, drive[0]), (1, drive[1])):
            u = min(max(float(vin), 0.0), cal.v_rail_v) - cal.v_mid_v
            y, e, ed = act[3 * s:3 * s + 3]
            wn = 2.0 * math.pi * cal.resonance_hz[s]
            lag = cal.lag_s[s]
            drive_y = y if lag > 0.0 else u
            dx[18 + 3 * s] = (u - y) / lag if lag > 0.0 else 0.0
            dx[19 + 3 * s] = ed
            # sec. 2.1: second-order actuator + transmission + wing
            dx[20 + 3 * s] = wn * wn * (cal.gain_rad_per_v[s] * drive_y - e) - 2.0 * cal.damping_ratio[s] * wn * ed
        p0 = cal.stroke_offset_rad
        fb = np.array(self._act.wing_wrench(act[1] + p0[0], act[2], act[4] + p0[1], act[5]))
        h = cal.h_w_m
        r_w = np.array([0.0, 0.0, h])
        f_drag = -rb.drag_coeff_nspm * (rm.T @ v + np.cross(w, r_w))
        force = fb[:3] + f_drag
        torque = fb[3:] + np.cross(r_w, f_drag) - np.asarray(rb.rot_damping_n_m_s) * w
        jd = np.asarray(rb.inertia_kgm2)
        # eq. (3) with the true wrench, + tether
        acc = rm @ force / rb.mass_kg - np.array([0.0, 0.0, rb.gravity_mps2])
        if self._pp[_P_TETHER] > 0.0:   # as in the kernel: no tether term without a tether
            f_t, tau_t = tether_wrench(p, v, x[6:15], w, rb.tether_anchor_m, rb.tether_attach_m,
                                       rb.tether_stiffness_npm, rb.tether_damping_nspm)
            acc += np.asarray(f_t) / rb.mass_kg
            torque = torque + np.asarray(tau_t)
        wx = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        dx[0:3] = v
        dx[3:6] = acc
        dx[6:15] = (rm @ wx).ravel()  # eq. (2)
        dx[15:18] = (torque - np.cross(w, jd * w)) / jd  # eq. (1)
        return dx

    # ------------------------------------------------------------------ stepping
    def step_block(self, v_left_v: Sequence[float], v_right_v: Sequence[float]) -> list[ContactEvent]:
        """Advance one sample of dt per voltage pair; returns the contact events of the block.

        One :func:`plant_run` kernel call per block, plus one per contact transition (at the
        samples where a touch's rules or a status change need Python).  Noise: standard normals
        drawn per block from the plant's generator, (n, 3) for the torque, then (n, 3) for the
        force (a channel set that is off draws nothing), as before the kernels.
        """
        n = len(v_left_v)
        if len(v_right_v) != n:
            raise ValueError(f"v_left_v and v_right_v must have the same length ({n} vs {len(v_right_v)})")
        vl = np.asarray(v_left_v, dtype=float).reshape(n)
        vr = np.asarray(v_right_v, dtype=float).reshape(n)
        cols = self._cols.get(n)
        if cols is None:
            cols = self._cols[n] = np.empty((n, 6))
        td = self._rng.standard_normal((n, 3)) if self._tnoise.on else _NO_DRAWS
        fd = self._rng.standard_normal((n, 3)) if self._fnoise.on else _NO_DRAWS
        self._cached_state = None
        st, cm = self._s, self._contact
        pp, cp, cs, pts = self._pp, cm.params, cm.cs, cm.points
        events: list[ContactEvent] = []
        k, code = plant_run(pp, st, cp, cs, pts, vl, vr, td, fd, cols, 0)
        while code != 0:
            if code == _RESOLVE:
                x = st[0:18].tolist()
                p, v, rot, w, ev = cm.resolve(self.t_s, x[0:3], x[3:6], x[6:15], x[15:18])
                st[0:3], st[3:6], st[6:15], st[15:18] = p, v, rot, w
                events.extend(ev)
            else:
                events.append(cm.held_event(code, self.t_s, st))
            if k >= n:
                break
            k, code = plant_run(pp, st, cp, cs, pts, vl, vr, td, fd, cols, k)
        self._cached_state = None   # (the kernels release the GIL: drop a state read meanwhile)
        return events

    # ------------------------------------------------------------------ start-up and trim
    def spin_up(self, v_left_v: Sequence[float], v_right_v: Sequence[float], window: int) -> None:
        """Run the actuators with the body held, then release it on its periodic wingbeat orbit.

        As if the robot sat in an ideal stand before t_s: the actuators take the samples (time
        does not advance); the stand then lets go so that, over the last ``window`` samples (a
        whole number of carrier cycles), the body's mean pose is the reset pose and its mean
        velocity and rates are zero, with the 120 Hz ripple already in phase.  The ripple orbit
        is the periodic solution of the plant's discrete update linearised about the reset
        attitude (wing ripple + drag; gravity and gyroscopic terms are second order).  The drive
        after this call must continue the waveform's phase.
        """
        n = len(v_left_v)
        if not 1 <= window <= n:
            raise ValueError(f"window must lie in [1, {n}], got {window}")
        if self._contact.status not in ContactModel.FREE:
            raise ValueError(f"spin_up needs a free robot, status is {self._contact.status!r}")
        self._cached_state = None
        rb, dt = self._robot, self._dt
        wr = np.array(self._act.wrench_block(v_left_v, v_right_v)).T[-window:]
        u = wr - wr.mean(axis=0)
        jd = np.asarray(rb.inertia_kgm2)
        h, b = self._true.h_w_m, rb.drag_coeff_nspm
        # linear body-frame velocity-level map y+ = M y + dt B u, y = (v_body, omega)
        a_lin = np.zeros((6, 6))
        drag = -b * np.array([[1, 0, 0, 0, h, 0], [0, 1, 0, -h, 0, 0], [0, 0, 1, 0, 0, 0]], dtype=float)
        a_lin[0:3] = drag / rb.mass_kg
        torque = np.vstack([-h * drag[1], h * drag[0], np.zeros(6)])
        torque -= np.diag(np.concatenate([np.zeros(3), rb.rot_damping_n_m_s]))[3:]
        a_lin[3:6] = torque / jd[:, None]
        m_map = np.eye(6) + dt * a_lin
        bu = u / np.concatenate([[rb.mass_kg] * 3, jd])
        # y_k = M^k y0 + s_k; periodic (y_N = y0) with zero mean over the window.  The map has
        # an undamped mode (rotation about the drag point), so solve both conditions together.
        s_k = np.zeros((window + 1, 6))
        m_k = np.empty((window + 1, 6, 6))
        m_k[0] = np.eye(6)
        for k in range(window):
            s_k[k + 1] = m_map @ s_k[k] + dt * bu[k]
            m_k[k + 1] = m_map @ m_k[k]
        lhs = np.vstack([m_k[window] - np.eye(6), m_k[:window].mean(axis=0)])
        rhs = -np.concatenate([s_k[window], s_k[:window].mean(axis=0)])
        y0 = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        ys = np.empty((window, 6))
        rates = np.empty((window, 6))
        y = y0
        for k in range(window):
            ys[k] = y
            rates[k] = a_lin @ y + bu[k]
            y = m_map @ y + dt * bu[k]
        # position / attitude increments of the plant's update: dt * y_k + dt^2/2 * y_dot_k
        inc = dt * ys + 0.5 * dt * dt * rates
        pos = np.vstack([np.zeros(6), np.cumsum(inc, axis=0)[:-1]])
        start = -pos.mean(axis=0)
        st = self._s
        rm = st[_S_R:_S_R + 9].reshape(3, 3).copy()
        st[_S_P:_S_P + 3] = st[_S_P:_S_P + 3] + rm @ start[0:3]
        st[_S_V:_S_V + 3] = rm @ y0[0:3]
        st[_S_W:_S_W + 3] = y0[3:6]
        ang = float(np.linalg.norm(start[3:6]))
        if ang > 0.0:
            rm = rm @ rotation_about(start[3:6] / ang, ang)
        st[_S_R:_S_R + 9] = rm.ravel()
        st[_S_A:_S_A + 3] = 0.0

    def period_samples(self) -> int:
        """Samples in the shortest whole number of carrier cycles (250 = 3 cycles at 120 Hz, 10 kHz)."""
        return _period_samples(self._dt, self._true.carrier_hz)

    def hover_trim(self, refine_iterations: int = 3) -> HoverTrim:
        """The drive and attitude that hold the TRUE robot in hover (zero mean acceleration).

        First the true stroke-averaged model (4 drive unknowns for |F| = m g and zero torque; the
        attitude turns the mean force vertical), then shooting refinements on a noise-free copy
        of this plant (spin-up, then the mean acceleration and angular acceleration over whole
        wingbeats), which add what the closed form lacks: rectified ripple (body pitching in phase
        with the wing drag), drag of the ripple, discretisation.
        """
        rb, cal = self._robot, self._true
        mg = rb.mass_kg * rb.gravity_mps2
        r_f, r_t = np.zeros(3), np.zeros(3)
        residual = math.nan
        drive, rot = (0.0, 0.0, 0.0, 0.0), np.eye(3)
        for it in range(refine_iterations + 1):
            fz = mg
            for _ in range(4):
                drive = drive_for_wrench(cal, fz - r_f[2], -r_t[0], -r_t[1], -r_t[2])
                f = np.array(stroke_averaged_body_wrench(cal, *drive)[:3]) + r_f
                fz *= mg / float(np.linalg.norm(f))
            rot = _rotation_onto_k(f / np.linalg.norm(f))
            if it == refine_iterations:
                break
            f_meas, t_meas, residual = self._measure_hover(drive, rot)
            model = np.array(stroke_averaged_body_wrench(cal, *drive))
            r_f, r_t = f_meas - model[:3], t_meas - model[3:]
        return HoverTrim(amp_left_v=drive[0], amp_right_v=drive[1], bias_v=drive[2], split=drive[3],
                         quat_xyzw=quat_from_rotation(tuple(rot.ravel().tolist())), residual_accel_mps2=residual)

    def hover_trim_drive(self) -> tuple[float, float, float, float]:
        """(amp_left_v, amp_right_v, bias_v, split) of :meth:`hover_trim`."""
        t = self.hover_trim()
        return (t.amp_left_v, t.amp_right_v, t.bias_v, t.split)

    def _measure_hover(self, drive, rot) -> tuple[np.ndarray, np.ndarray, float]:
        """Mean body force and J * mean angular acceleration of a noise-free copy under ``drive``."""
        rb = dataclasses.replace(self._robot, torque_noise_n_m=(0.0, 0.0, 0.0), force_noise_n=(0.0, 0.0, 0.0),
                                 tether_stiffness_npm=0.0, tether_damping_nspm=0.0)
        pl = Plant(rb, dataclasses.replace(self.wall, enabled=False),
                   dataclasses.replace(self.floor, enabled=False), dt_s=self._dt)
        per = pl.period_samples()
        n_spin, n_meas = 5 * per, 2 * per
        phase = 2.0 * math.pi * self._true.carrier_hz * self._dt * np.arange(n_spin + n_meas)
        vl, vr = drive_voltages(self._true, phase, *drive)
        pl.reset((0.0, 0.0, 0.0), quat_from_rotation(tuple(rot.ravel().tolist())))
        pl.spin_up(vl[:n_spin].tolist(), vr[:n_spin].tolist(), window=per)
        s0 = pl.state
        pl.step_block(vl[n_spin:].tolist(), vr[n_spin:].tolist())
        s1 = pl.state
        span = n_meas * self._dt
        acc = (np.asarray(s1.velocity_mps) - np.asarray(s0.velocity_mps)) / span
        f_world = rb.mass_kg * (acc + np.array([0.0, 0.0, rb.gravity_mps2]))
        alpha = (np.asarray(s1.omega_body_radps) - np.asarray(s0.omega_body_radps)) / span
        return rot.T @ f_world, np.asarray(rb.inertia_kgm2) * alpha, float(np.linalg.norm(acc))

    def true_offsets(self, nominal_mass_kg: float | None = None) -> TrueOffsets:
        """The true unknowns at the nominal hover drive, in the paper's conventions (sec. 3.3).

        The nominal drive is the nominal model's inverse for thrust m g, zero torque; tau_o and
        T_o are what the true stroke-averaged model then does differently (tau = tau_c - tau_o,
        Gamma -> T_c - T_o, normalised by ``nominal_mass_kg``, default the true mass).
        """
        rb = self._robot
        m = rb.mass_kg if nominal_mass_kg is None else float(nominal_mass_kg)
        if not m > 0.0:
            raise ValueError(f"nominal_mass_kg must be > 0, got {nominal_mass_kg}")
        t_c = rb.mass_kg * rb.gravity_mps2
        drive = drive_for_wrench(rb.nominal_calibration(), t_c, 0.0, 0.0, 0.0)
        w = stroke_averaged_body_wrench(self._true, *drive)
        thrust = float(np.linalg.norm(w[:3]))
        return TrueOffsets(torque_offset_n_m=(-w[3], -w[4], -w[5]), thrust_offset_mps2=(t_c - thrust) / m,
                           thrust_misalignment_rad=self._true.thrust_misalignment_rad, nominal_drive=drive)


def _rotation_onto_k(f_hat: np.ndarray) -> np.ndarray:
    """Minimal rotation R with R f_hat = K (body direction f_hat made vertical)."""
    k = np.array([0.0, 0.0, 1.0])
    axis = np.cross(f_hat, k)
    s = float(np.linalg.norm(axis))
    c = float(f_hat @ k)
    if s < 1e-15:
        return np.eye(3)
    return rotation_about(axis / s, math.atan2(s, c))


@jit.on_warm_up("bee_sim.plant")
def _warm_up() -> None:
    """Compile the plant's kernels: a free block, a perch on the wall (touch, pivot, perched), a fall."""
    rb = dataclasses.replace(RobotParams(), force_noise_n=(1e-6, 1e-6, 1e-6))
    pl = Plant(rb, WallParams(), FloorParams(), dt_s=1e-4, rng=np.random.default_rng(0))
    pl.reset((WallParams().x_m - 0.0075, 0.0, 0.5), (0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5)), (0.05, 0.0, 0.0))
    mid = pl.true_calibration().v_mid_v
    for _ in range(3):
        pl.step_block([mid] * 20, [mid] * 20)
    orthonormalize((1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))
    pl.state
