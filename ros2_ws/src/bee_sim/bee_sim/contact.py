"""Wall (magnetic sheet) and floor contact of the true plant: geometry, attach rule, impulses.

Plain Python core.  The wall is the vertical plane X = ``wall.x_m`` (sec. 5.6: 10.4 cm from the
hover setpoint); the floor is Z = ``floor.z_m``.  The robot touches them with body-frame contact
points: the four landing-gear pads (steel shim discs, sec. 5.5) and a set of body/wing points
(top of the body, its front and back, wing tips) so that a head-on or wing-first hit is a bounce.

Attach rule (sec. 5.5-5.6), checked at the first touch of a free-flying or sliding robot:

1. only pads touch (no body or wing point) and at least ``wall.min_pads`` of them;
2. the pads face the wall: the angle between the pads' outward normal -k and the wall normal +I
   is <= ``wall.max_pad_facing_rad`` (sec. 5.6: the robot first touched at ~45 deg tilt and
   stayed; a disc touching edge-on cannot be pulled flush);
3. the magnet can absorb the rebound: 1/2 m (e_pad v_n)^2 <= n_pads * m_disc g * capture_range
   (one disc holds 230 mg, sec. 5.5; the sheet's field decays faster than r^-3, so it acts only
   within ``capture_range_m`` of contact; no magnetic force before contact).

Then the robot is 'contact' (pads pinned; it rotates about the pads until flush over
``settle_s``, as gravity and momentum do after a 45-deg first touch) and then 'perched' (pinned
to the wall; 4 x 230 mg hold vs a 100 mg robot).  Otherwise the touch is an impulse with
restitution and Coulomb friction: 'bounced' when it separates faster than
``bounce_min_speed_mps``, else 'sliding' along the wall until it leaves ('detached') or attaches.
Floor: touching it upright (tilt <= ``landing_max_tilt_rad``), slowly, on the pads = 'landed'
(status 'on_floor', may take off again), anything else = 'crashed'; both stop the body.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from bee_common.rotations import tilt_of_rotation
from bee_common.schema import param

G_STD = 9.81


@dataclass(frozen=True)
class WallParams:
    """Magnetic wall (sec. 5.5-5.6).  P paper, E estimate."""

    enabled: bool = param(True, doc="false: no wall at all")
    x_m: float = param(0.104, -10.0, 10.0, "m", "wall plane X (P: 10.4 cm from the hover setpoint, sec. 5.6)")
    disc_hold_mass_kg: float = param(230e-6, 0.0, 1e-2, "kg", "mass one steel-shim disc holds on the sheet (P: 230 mg, sec. 5.5)")
    capture_range_m: float = param(3e-4, 0.0, 1e-2, "m",
                                   "range over which the sheet pulls a touching disc (E: ~2 shim thicknesses, field decays > r^-3)")
    pad_restitution: float = param(0.3, 0.0, 1.0, "", "coefficient of restitution of a pad hit (E)")
    body_restitution: float = param(0.4, 0.0, 1.0, "", "coefficient of restitution of a body or wing hit (E)")
    friction_coeff: float = param(0.5, 0.0, 5.0, "", "Coulomb friction coefficient on the sheet (E)")
    max_pad_facing_rad: float = param(math.radians(50.0), 0.0, math.pi, "rad",
                                      "max angle between -k and +I for attaching (E: > the 45 deg first contact of sec. 5.6)")
    min_pads: int = param(1, 1, 4, "", "pads that must touch at once to attach (E: one disc holds 2.3x the robot)")
    settle_s: float = param(0.04, 0.0, 1.0, "s", "time from first pad contact to flush 'perched' (E: gravity pivot ~40 ms)")
    bounce_min_speed_mps: float = param(0.02, 0.0, 10.0, "m/s", "separation speed below which a touch is 'sliding', not 'bounced' (E)")
    detach_steps: int = param(50, 1, 100000, "",
                              "steps without touching that end a slide (detached) or an impact (next touch = new bounce)")


@dataclass(frozen=True)
class FloorParams:
    """Floor of the arena."""

    enabled: bool = param(True, doc="false: no floor")
    z_m: float = param(0.0, -10.0, 10.0, "m", "floor plane Z (hover setpoint 5-10 cm above)")
    landing_max_tilt_rad: float = param(math.radians(30.0), 0.0, math.pi, "rad", "max tilt (k vs K) for a landing (E)")
    landing_max_speed_mps: float = param(0.5, 0.0, 100.0, "m/s", "max CoM speed for a landing (E)")
    liftoff_clearance_m: float = param(5e-4, 0.0, 0.1, "m", "height above the resting pose at which the robot counts as airborne")


@dataclass(frozen=True)
class ContactEvent:
    """A contact transition.  World frame; tilt = angle between body k and world K (rad)."""

    t_s: float
    kind: str            # 'contact' | 'perched' | 'bounced' | 'detached' | 'crashed' | 'landed'
    position_m: tuple
    velocity_mps: tuple  # CoM velocity just before the transition
    tilt_rad: float
    normal_speed_mps: float  # approach speed of the contact point along the surface normal (>= 0)
    detail: str


def _mat(r: Sequence[float]) -> np.ndarray:
    return np.asarray(r, dtype=float).reshape(3, 3)


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix (3, 3) about the unit vector ``axis`` by ``angle`` rad."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def pad_facing_angle(rotation: Sequence[float]) -> float:
    """Angle between the pads' outward normal -k and the wall normal +I (rad); 0 = flush."""
    return math.acos(max(-1.0, min(1.0, -rotation[2])))


class ContactModel:
    """Contact bookkeeping and rules for one robot (status, attach pivot, impulses)."""

    FREE = ("flying", "sliding")

    def __init__(self, wall: WallParams, floor: FloorParams, mass_kg: float,
                 inertia_kgm2: Sequence[float], pads_m: Sequence[float], body_points_m: Sequence[float],
                 gravity_mps2: float = G_STD, dt_s: float = 1e-4) -> None:
        if len(pads_m) % 3 or len(body_points_m) % 3:
            raise ValueError("pads_m and body_points_m must hold (x, y, z) triples")
        self.wall, self.floor = wall, floor
        self.mass_kg, self.g, self.dt_s = float(mass_kg), float(gravity_mps2), float(dt_s)
        self.inv_inertia = np.diag([1.0 / float(j) for j in inertia_kgm2])
        self.pads = np.asarray(pads_m, dtype=float).reshape(-1, 3)
        self.body = np.asarray(body_points_m, dtype=float).reshape(-1, 3)
        self.points = np.vstack([self.pads, self.body])
        self.n_pads = len(self.pads)
        self.reach_m = float(np.max(np.linalg.norm(self.points, axis=1)))
        self.reset("flying")

    def reset(self, status: str, rest_z_m: float = 0.0) -> None:
        if status not in ("flying", "on_floor"):
            raise ValueError(f"status must be 'flying' or 'on_floor', got {status!r}")
        self.status = status
        self.rest_z_m = rest_z_m
        self._no_touch = 0
        self._last_touch_t = -math.inf
        self._attach = None  # (t_s, pivot, R_c, p_c, axis, angle, n_pads)

    def lowest_offset_z(self, rotation: Sequence[float]) -> float:
        """Lowest contact point's Z relative to the CoM for this attitude (m)."""
        return float(np.min(self.points @ _mat(rotation)[2]))

    # ------------------------------------------------------------------ helpers
    def _event(self, t, kind, p, v, rot, vn, detail) -> ContactEvent:
        return ContactEvent(t_s=float(t), kind=kind, position_m=tuple(float(c) for c in p),
                            velocity_mps=tuple(float(c) for c in v), tilt_rad=tilt_of_rotation(rot),
                            normal_speed_mps=max(0.0, float(vn)), detail=detail)

    def _impulse(self, v, w_body, rm, r_w, n, restitution):
        """Impulse at world offset r_w with surface normal n (into the robot's side); returns v, w."""
        iw = rm @ self.inv_inertia @ rm.T
        w_w = rm @ w_body
        u = v + np.cross(w_w, r_w)
        un = float(u @ n)
        if un >= 0.0:
            return v, w_body
        m_inv = 1.0 / self.mass_kg
        kn = m_inv + float(n @ np.cross(iw @ np.cross(r_w, n), r_w))
        jn = -(1.0 + restitution) * un / kn
        v = v + jn * n * m_inv
        w_w = w_w + iw @ np.cross(r_w, jn * n)
        ut = u - un * n
        sp = float(np.linalg.norm(ut))
        if sp > 1e-12 and self.wall.friction_coeff > 0.0:
            t = ut / sp
            kt = m_inv + float(t @ np.cross(iw @ np.cross(r_w, t), r_w))
            jt = min(self.wall.friction_coeff * jn, sp / kt)
            v = v - jt * t * m_inv
            w_w = w_w - iw @ np.cross(r_w, jt * t)
        return v, rm.T @ w_w

    # ------------------------------------------------------------------ free robot
    def resolve(self, t_s: float, p, v, rotation, w_body) -> tuple:
        """Wall and floor contacts of a free ('flying'/'sliding') robot after a step.

        Arguments and results: position (3), velocity (3, world), rotation (9, row-major), body
        rates (3).  Returns (p, v, rotation, w_body, events).
        """
        events: list[ContactEvent] = []
        rm = _mat(rotation)
        p = np.asarray(p, dtype=float)
        v = np.asarray(v, dtype=float)
        w = np.asarray(w_body, dtype=float)
        offs = self.points @ rm.T  # world offsets of all contact points
        if self.wall.enabled:
            depth = p[0] + offs[:, 0] - self.wall.x_m
            touching = np.nonzero(depth > 0.0)[0]
            if touching.size:
                p, v, w, rotation = self._wall_touch(t_s, p, v, rm, w, offs, depth, touching, events)
                rm = _mat(rotation)
                offs = self.points @ rm.T
            elif self.status == "sliding":
                self._no_touch += 1
                if self._no_touch >= self.wall.detach_steps:
                    self.status = "flying"
                    events.append(self._event(t_s, "detached", p, v, rotation, 0.0, "left the wall after sliding"))
        if self.floor.enabled and self.status in self.FREE:
            depth = self.floor.z_m - (p[2] + offs[:, 2])
            touching = np.nonzero(depth > 0.0)[0]
            if touching.size:
                vn = -float(min((v + np.cross(rm @ w, offs[i]))[2] for i in touching))
                pads_only = bool(np.all(touching < self.n_pads))
                tilt = tilt_of_rotation(rotation)
                speed = float(np.linalg.norm(v))
                ok = (pads_only and tilt <= self.floor.landing_max_tilt_rad
                      and speed <= self.floor.landing_max_speed_mps)
                kind = "landed" if ok else "crashed"
                detail = (f"{'pads' if pads_only else 'body'} on the floor at tilt {math.degrees(tilt):.1f} deg, "
                          f"speed {speed:.3f} m/s")
                events.append(self._event(t_s, kind, p, v, rotation, vn, detail))
                p = p.copy()
                p[2] += float(np.max(depth))
                self.status = "on_floor" if ok else "crashed"
                self.rest_z_m = float(p[2])
                v = np.zeros(3)
                w = np.zeros(3)
        return (tuple(p.tolist()), tuple(v.tolist()), tuple(rotation), tuple(w.tolist()), events)

    def _wall_touch(self, t_s, p, v, rm, w, offs, depth, touching, events):
        rotation = tuple(rm.ravel().tolist())
        self._no_touch = 0
        deepest = int(touching[np.argmax(depth[touching])])
        u = v + np.cross(rm @ w, offs[deepest])
        vn = float(u[0])
        pads_t = [i for i in touching if i < self.n_pads]
        body_t = [i for i in touching if i >= self.n_pads]
        facing = pad_facing_angle(rotation)
        hold_j = len(pads_t) * self.wall.disc_hold_mass_kg * self.g * self.wall.capture_range_m
        rebound_j = 0.5 * self.mass_kg * (self.wall.pad_restitution * max(vn, 0.0)) ** 2
        reasons = []
        if body_t:
            reasons.append("body/wing point touched first")
        elif len(pads_t) < self.wall.min_pads:
            reasons.append(f"{len(pads_t)} pads < {self.wall.min_pads}")
        else:
            if facing > self.wall.max_pad_facing_rad:
                reasons.append(f"pads at {math.degrees(facing):.1f} deg from flush")
            if rebound_j > hold_j:
                reasons.append(f"too fast for {len(pads_t)} pads ({vn:.3f} m/s)")
        p = p.copy()
        p[0] -= float(np.max(depth[touching]))
        if not reasons:
            pivot = np.mean(p + offs[pads_t], axis=0)
            minus_k = -rm[:, 2]
            axis = np.cross(minus_k, np.array([1.0, 0.0, 0.0]))
            na = float(np.linalg.norm(axis))
            axis = axis / na if na > 1e-12 else np.array([0.0, 1.0, 0.0])
            self._attach = (t_s, pivot, rm.copy(), p.copy(), axis, facing, len(pads_t))
            self.status = "contact"
            events.append(self._event(t_s, "contact", p, v, rotation, vn,
                                      f"{len(pads_t)} pads attached at {math.degrees(facing):.1f} deg from flush, "
                                      f"{vn:.3f} m/s"))
            return p, np.zeros(3), np.zeros(3), rotation
        restitution = self.wall.body_restitution if body_t else self.wall.pad_restitution
        if self.status == "sliding":
            restitution = 0.0
        v_new, w_new = self._impulse(v, w, rm, offs[deepest], np.array([-1.0, 0.0, 0.0]), restitution)
        sep = -float((v_new + np.cross(rm @ w_new, offs[deepest]))[0])
        if self.status == "flying":
            if sep < self.wall.bounce_min_speed_mps:
                self.status = "sliding"
                events.append(self._event(t_s, "contact", p, v, rotation, vn, "sliding: " + "; ".join(reasons)))
            elif t_s - self._last_touch_t > self.wall.detach_steps * self.dt_s:  # one impact, one event
                events.append(self._event(t_s, "bounced", p, v, rotation, vn, "; ".join(reasons)))
        self._last_touch_t = t_s
        return p, v_new, w_new, rotation

    # ------------------------------------------------------------------ held robot
    def held_step(self, t_s: float, dt_s: float, p, v, rotation, force_world) -> tuple:
        """One sample of a held robot ('contact', 'perched', 'on_floor', 'crashed').

        ``force_world``: the wing force in the world frame (N), for detaching and take-off.
        Returns (p, v, rotation, w_body, events).
        """
        events: list[ContactEvent] = []
        zero = (0.0, 0.0, 0.0)
        if self.status in ("contact", "perched"):
            t_c, pivot, r_c, p_c, axis, angle, n_hold = self._attach
            n_hold = self.n_pads if self.status == "perched" else n_hold
            pull = -float(force_world[0])
            if pull > n_hold * self.wall.disc_hold_mass_kg * self.g:
                self.status = "flying"
                events.append(self._event(t_s, "detached", p, zero, rotation, 0.0,
                                          f"pulled off the wall by {pull * 1e3:.2f} mN"))
                return p, zero, rotation, zero, events
            if self.status == "contact":
                f = 1.0 if self.wall.settle_s <= 0.0 else min(1.0, (t_s - t_c) / self.wall.settle_s)
                q = rotation_about(axis, f * angle)
                p = tuple((pivot + q @ (p_c - pivot)).tolist())
                rotation = tuple((q @ r_c).ravel().tolist())
                if f >= 1.0:
                    self.status = "perched"
                    events.append(self._event(t_s, "perched", p, zero, rotation, 0.0,
                                              f"flush on the wall after {t_s - t_c:.3f} s"))
                    return p, zero, rotation, zero, events
                rate = angle / self.wall.settle_s
                w = tuple(((q @ r_c).T @ (axis * rate)).tolist())  # body rates of the pivoting
                return p, zero, rotation, w, events
            return p, zero, rotation, zero, events
        if self.status == "on_floor":
            vz = float(v[2])
            az = float(force_world[2]) / self.mass_kg - self.g
            pz = float(p[2])
            if vz > 0.0 or az > 0.0:
                pz += vz * dt_s + 0.5 * az * dt_s * dt_s
                vz += az * dt_s
                if pz <= self.rest_z_m:
                    pz, vz = self.rest_z_m, 0.0
            p = (p[0], p[1], pz)
            if pz > self.rest_z_m + self.floor.liftoff_clearance_m:
                self.status = "flying"
                events.append(self._event(t_s, "detached", p, (0.0, 0.0, vz), rotation, 0.0, "took off from the floor"))
            return p, (0.0, 0.0, vz), rotation, zero, events
        return p, zero, rotation, zero, events
