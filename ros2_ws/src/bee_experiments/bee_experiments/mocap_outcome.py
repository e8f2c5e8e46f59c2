"""Outcome of a flight from motion capture alone (issue 13): perched, bounced, crashed, fell short, aborted.

Plain core (numbers in, numbers out): the capture-stamped pose stream (positions, xyzw
quaternions; dropouts, noise and rare outliers as delivered), the wall and floor planes, the
robot's contact points (pads and body/wing points in the body frame, robot.yaml) and the mocap
noise. No simulator fact is used, so the live campaign can tell a real robot's outcome; the
simulator's contact events only validate it (bench/outcome_validation.py, README).

Evidence (all from a 5-sample running median of the stream, which no isolated outlier passes):

* **gap to the wall** per sample: ``wall_x - max_i (p + R r_i)_x`` over every contact point;
  the wall was *touched* when the smallest gap is within ``touch_tol`` = 4 sigma of one sample's
  reach (position noise + orientation noise times the robot's reach) plus the distance the robot
  can travel unseen around its closest sample (speed there x the sample spacing, dropouts
  included). A near miss turns at its closest point (speed ~ 0 there), so 1-2 mm stays a miss.
* **at rest**: over the last ``rest_s`` the delivered samples stay within ``still_tol`` (5 sigma)
  of their median.
* **on the wall**: at rest, the pads' plane is on the wall (gap within ``touch_tol``), the point
  nearest the wall is a pad, the pads face the wall (angle -k vs +I under ``max_pad_facing_rad``)
  and the lowest contact point is clear of the floor (a robot fallen onto the floor beside the
  wall is not perched).
* **on the floor**: the lowest contact point is within ``touch_tol`` of the floor.
* **surface reached** (the ILC's truncation on a real robot, where nothing reports contact): the
  capture time of the first sample at which a contact point is within reach of the wall plane or the
  floor: its gap is within 4 sigma of one sample's reach plus the distance it can travel before the
  next sample (its speed into the surface x the sample spacing). The free flight ends between that
  sample and the next one; see :func:`surface_time_tolerance_s` for how far from the true contact.

Decision: aborted (the controller aborted before the perch started, or the stream ended long
before the flight did: tracking lost) > perched (touched, at rest on the wall) > crashed (a
body/wing point was nearest the wall when it touched) > bounced (pads touched, not held) >
fell short (never touched). ``perch_started`` False (a hover flight) gives 'landed'/'crashed'
on the floor or 'flying' at the end.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from bee_common.rotations import rotations_from_quats

OUTCOMES = ("perched", "bounced", "crashed", "fell_short", "aborted", "landed", "flying")


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Wall / floor planes and the robot's contact points (body frame)."""
    wall_x_m: float
    floor_z_m: float
    pads_m: np.ndarray          # (k, 3)
    body_points_m: np.ndarray   # (m, 3)

    @staticmethod
    def from_robot(wall_x_m: float, floor_z_m: float, pad_positions_m: Sequence[float],
                   body_points_m: Sequence[float]) -> "Geometry":
        return Geometry(float(wall_x_m), float(floor_z_m), np.asarray(pad_positions_m, float).reshape(-1, 3),
                        np.asarray(body_points_m, float).reshape(-1, 3))

    @property
    def reach_m(self) -> float:
        return float(np.max(np.linalg.norm(np.vstack([self.pads_m, self.body_points_m]), axis=1)))


@dataclasses.dataclass(frozen=True)
class NoiseModel:
    """What the classifier knows of the motion capture (config/mocap.yaml for the emulator,
    the lab's measured values for a VICON)."""
    position_noise_m: float = 1.5e-4
    orientation_noise_rad: float = 5e-3
    period_s: float = 2e-3
    rest_s: float = 0.1                 # 'motion stopped for some time'
    max_pad_facing_rad: float = math.radians(50.0)
    tracking_lost_s: float = 0.1        # stream ended this long before the flight's end: tracking lost


@dataclasses.dataclass(frozen=True)
class MocapOutcome:
    outcome: str
    touched: bool
    min_gap_m: float            # smallest gap of any contact point to the wall (median stream)
    t_closest_s: float
    touch_tol_m: float
    nearest_point: str          # 'pad' | 'body' at the closest approach
    closest_x_m: float          # CoM X at the closest approach
    approach_speed_mps: float   # X speed into the wall around the closest approach
    tilt_at_closest_rad: float
    at_rest: bool
    rest_spread_m: float
    still_tol_m: float
    end_gap_m: float            # gap at the end (rest position)
    end_pad_facing_rad: float
    end_floor_clearance_m: float
    end_height_m: float         # CoM Z at the end
    samples: int
    outliers_rejected: int
    last_sample_s: float
    reason: str
    # first sample at a surface (nan / '' when none): the free flight ends there (ILC truncation)
    t_surface_s: float = math.nan
    surface: str = ""              # 'wall' | 'floor' | ''
    surface_speed_mps: float = math.nan    # speed into that surface around the sample
    surface_spacing_s: float = math.nan    # sample spacing there (dropouts included)
    sigma_reach_m: float = math.nan        # 1 sigma of one sample's contact-point reach

    @property
    def perched(self) -> bool:
        return self.outcome == "perched"

    def evidence(self) -> str:
        """One line for the operator."""
        return (f"closest gap {self.min_gap_m * 1e3:+.2f} mm (touch <= {self.touch_tol_m * 1e3:.2f} mm, "
                f"{self.nearest_point} nearest, {self.approach_speed_mps:.2f} m/s, tilt "
                f"{math.degrees(self.tilt_at_closest_rad):.0f} deg); end: "
                f"{'at rest' if self.at_rest else 'moving'} (spread {self.rest_spread_m * 1e3:.2f} mm), "
                f"gap {self.end_gap_m * 1e3:+.2f} mm, pads {math.degrees(self.end_pad_facing_rad):.0f} deg from "
                f"flush, {self.end_floor_clearance_m * 1e3:.1f} mm above the floor; {self.samples} samples; "
                f"{self.reason}")

    def to_json_dict(self) -> dict:
        return {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                for k, v in dataclasses.asdict(self).items()}


def _running_median(a: np.ndarray, half: int = 2) -> np.ndarray:
    n = len(a)
    if n <= 2 * half:
        return np.median(a, axis=0, keepdims=True).repeat(n, axis=0)
    pad = np.concatenate([a[:1].repeat(half, 0), a, a[-1:].repeat(half, 0)])
    win = np.stack([pad[i:i + n] for i in range(2 * half + 1)], axis=0)
    return np.median(win, axis=0)


def still_tolerance_m(noise: NoiseModel) -> float:
    """Samples within this of their median over ``rest_s``: the robot is at rest (5 sigma)."""
    return 5.0 * noise.position_noise_m + 1e-6


def surface_gap_bound_m(m: MocapOutcome) -> float:
    """The true gap to the surface at the mocap's first sample there (``m.t_surface_s``) is at most this.

    A sample counts as 'at the surface' when its measured gap is within 4 sigma of reach plus one sample
    spacing of travel (speed x spacing); the measured gap lies within 4 sigma of the true one, so the true
    gap is at most 8 sigma + speed x spacing. This holds whatever the robot does next."""
    if not math.isfinite(m.t_surface_s):
        return math.nan
    return 8.0 * m.sigma_reach_m + max(m.surface_speed_mps, 0.0) * m.surface_spacing_s


def surface_time_tolerance_s(m: MocapOutcome) -> tuple[float, float]:
    """How far the mocap's first sample at a surface (``m.t_surface_s``) can lie from the true first
    contact in a steady approach: (early, late) bounds in seconds.

    Early: the true gap there is at most :func:`surface_gap_bound_m` (8 sigma + speed x spacing); at the
    speed into the surface ``v``, kept to the contact, that is ``8 sigma_reach / v + spacing`` before it
    (a slow touch is ambiguous for longer). An approach that slows down after the sample (the reach of a
    robot that rotates into the wall, a controller braking) touches later: only the gap bound holds then.
    Late: the previous sample was not within reach, so the contact came after it had travelled about one
    spacing: at most one sample spacing before this sample. (The 5-sample running median does not lag a
    monotonic approach.)
    """
    if not math.isfinite(m.t_surface_s):
        return math.nan, math.nan
    v = max(m.surface_speed_mps, 1e-3)
    return 8.0 * m.sigma_reach_m / v + m.surface_spacing_s, m.surface_spacing_s


def _first_at_surface(t, gap, towards, sig_reach: float, period_s: float):
    """Index of the first sample within reach of a surface (gap <= 4 sigma + speed x spacing) after one
    clear of it, its speed into the surface (3-sample slope up to it of ``towards``, the coordinate that
    grows towards the surface) and the sample spacing there; (None, nan, nan) when none."""
    n = len(t)
    idx = np.arange(n)
    dt_prev = np.diff(t, prepend=t[0] - period_s)
    dt_next = np.diff(t, append=t[-1] + period_s)
    spacing = np.maximum(dt_prev, dt_next)
    lo = np.maximum(idx - 3, 0)
    hi = np.minimum(idx + 3, n - 1)
    before = np.where(idx > lo, (towards - towards[lo]) / np.maximum(t - t[lo], 1e-9), 0.0)
    after = np.where(hi > idx, (towards[hi] - towards) / np.maximum(t[hi] - t, 1e-9), 0.0)
    speed = np.maximum(np.maximum(before, after), 0.0)
    near = gap <= 4.0 * sig_reach + speed * spacing
    clear = np.flatnonzero(~near)            # a robot that starts on a surface reaches it when it comes back
    if clear.size == 0:
        return None, math.nan, math.nan
    hit = np.flatnonzero(near[clear[0]:])
    if hit.size == 0:
        return None, math.nan, math.nan
    i = int(clear[0] + hit[0])
    return i, float(speed[i]), float(spacing[i])


def classify(t_s, position_m, quat_xyzw, geom: Geometry, noise: NoiseModel = NoiseModel(), *,
             perch_started: bool = True, aborted_before_perch: bool = False,
             flight_end_s: float | None = None) -> MocapOutcome:
    """Outcome of one flight from its delivered poses (capture stamps ``t_s``, any order)."""
    t = np.asarray(t_s, float).reshape(-1)
    p = np.asarray(position_m, float).reshape(-1, 3)
    q = np.asarray(quat_xyzw, float).reshape(-1, 4)
    ok = np.isfinite(t) & np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    t, p, q = t[ok], p[ok], q[ok]
    order = np.argsort(t, kind="stable")
    t, p, q = t[order], p[order], q[order]
    n = len(t)
    sig_p = noise.position_noise_m
    sig_reach = math.hypot(sig_p, noise.orientation_noise_rad * geom.reach_m)
    still_tol = still_tolerance_m(noise)
    nan = math.nan
    if n < 5:
        return MocapOutcome("aborted", False, nan, nan, 4 * sig_reach, "", nan, nan, nan, False, nan, still_tol,
                            nan, nan, nan, nan, n, 0, float(t[-1]) if n else nan,
                            "fewer than 5 poses delivered: tracking lost")
    # robust stream: the 5-sample running median of the positions; outliers are far from it
    pm = _running_median(p)
    outliers = int(np.sum(np.linalg.norm(p - pm, axis=1) > 10.0 * sig_p + 1e-3))
    r = rotations_from_quats(q)
    pts = np.vstack([geom.pads_m, geom.body_points_m])
    n_pads = len(geom.pads_m)
    world = pm[:, None, :] + np.einsum("nij,kj->nki", r, pts)           # (n, k, 3)
    reach_x = _running_median(world[:, :, 0].max(axis=1))
    gap = geom.wall_x_m - reach_x
    k = int(np.argmin(gap))
    nearest = "pad" if int(np.argmax(world[k, :, 0])) < n_pads else "body"
    # travel unseen around the closest sample: its X speed (3-sample slopes each side) x spacing
    lo, hi = max(0, k - 3), min(n - 1, k + 3)
    v_before = (pm[k, 0] - pm[lo, 0]) / (t[k] - t[lo]) if k > lo else 0.0
    v_after = (pm[hi, 0] - pm[k, 0]) / (t[hi] - t[k]) if hi > k else 0.0
    spacing = max(t[k] - t[k - 1] if k > 0 else noise.period_s, t[k + 1] - t[k] if k < n - 1 else noise.period_s)
    speed = max(abs(v_before), abs(v_after))
    touch_tol = 4.0 * sig_reach + speed * spacing
    touched = bool(gap[k] <= touch_tol)
    tilt_k = math.acos(max(-1.0, min(1.0, r[k, 2, 2])))
    # end state over the last rest_s
    end = t >= t[-1] - noise.rest_s
    spread = float(np.max(np.linalg.norm(p[end] - np.median(p[end], axis=0), axis=1)[
        np.argsort(np.linalg.norm(p[end] - np.median(p[end], axis=0), axis=1))[:max(1, int(0.9 * end.sum()))]]))
    enough = end.sum() >= max(5, int(0.3 * noise.rest_s / noise.period_s))
    at_rest = bool(enough and spread <= still_tol)
    end_world = np.median(world[end], axis=0)                            # (k, 3)
    end_gap = float(geom.wall_x_m - end_world[:, 0].max())
    end_nearest_pad = int(np.argmax(end_world[:, 0])) < n_pads
    tilt_end = math.acos(max(-1.0, min(1.0, float(np.median(r[end][:, 2, 2])))))
    facing = math.acos(max(-1.0, min(1.0, -float(np.median(r[end][:, 0, 2])))))
    clearance = float(end_world[:, 2].min() - geom.floor_z_m)
    height = float(np.median(pm[end, 2]))
    on_wall = (at_rest and end_gap <= 4.0 * sig_reach and end_nearest_pad and facing <= noise.max_pad_facing_rad
               and clearance > 4.0 * sig_reach + 1e-3)
    on_floor = clearance <= 4.0 * sig_reach + 1e-3
    lost = flight_end_s is not None and flight_end_s - t[-1] > noise.tracking_lost_s and not at_rest
    if aborted_before_perch and perch_started is False:
        outcome, why = "aborted", "the controller aborted the flight"
    elif aborted_before_perch:
        outcome, why = "aborted", "the controller aborted before the perch started"
    elif touched and on_wall:
        outcome, why = "perched", "touched the wall and came to rest on its pads"
    elif lost:
        outcome, why = "aborted", f"tracking lost {flight_end_s - t[-1]:.2f} s before the flight ended"
    elif not perch_started:
        outcome = "landed" if on_floor and tilt_end < math.radians(30.0) and at_rest else \
            ("crashed" if on_floor else "flying")
        why = "no perch: " + ("on the floor" if on_floor else "off the floor at the end")
    elif touched and nearest == "body":
        outcome, why = "crashed", "a body/wing point hit the wall"
    elif touched:
        outcome, why = "bounced", "the pads touched the wall, the robot did not stay"
    else:
        outcome, why = "fell_short", "never reached the wall"
    # first sample at the wall plane (only when the wall was touched) or the floor
    surf = []
    if touched:
        i, v, sp = _first_at_surface(t, gap, reach_x, sig_reach, noise.period_s)
        if i is not None:
            surf.append((float(t[i]), "wall", v, sp))
    low_z = _running_median(world[:, :, 2].min(axis=1))
    i, v, sp = _first_at_surface(t, low_z - geom.floor_z_m, -low_z, sig_reach, noise.period_s)
    if i is not None:
        surf.append((float(t[i]), "floor", v, sp))
    t_surf, surface, v_surf, sp_surf = min(surf) if surf else (nan, "", nan, nan)
    return MocapOutcome(outcome, touched, float(gap[k]), float(t[k]), float(touch_tol), nearest, float(pm[k, 0]),
                        float(max(v_before, v_after, 0.0)), float(tilt_k), at_rest, spread, still_tol, end_gap,
                        facing, clearance, height, n, outliers, float(t[-1]), why, t_surf, surface, v_surf,
                        sp_surf, float(sig_reach))


def geometry_from_robot_file(path: str, wall_x_m: float | None = None) -> Geometry:
    """Wall, floor and contact points from a robot parameter file (config/robot.yaml layout)."""
    import yaml
    doc = yaml.safe_load(open(path))["plant_simulator"]["ros__parameters"]
    robot, wall, floor = doc.get("robot", {}), doc.get("wall", {}), doc.get("floor", {})
    from bee_sim.plant import RobotParams
    from bee_sim.contact import WallParams, FloorParams
    d = RobotParams()
    return Geometry.from_robot(wall.get("x_m", WallParams().x_m) if wall_x_m is None else wall_x_m,
                               floor.get("z_m", FloorParams().z_m),
                               robot.get("pad_positions_m", d.pad_positions_m),
                               robot.get("body_points_m", d.body_points_m))
