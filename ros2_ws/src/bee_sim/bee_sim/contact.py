"""Wall (magnetic sheet) and floor contact of the true plant: geometry, attach rule, impulses.

Plain Python core; the per-sample equations of a held robot and the touch test are bee_common.jit
kernels (:func:`held_sample`, :func:`touches`), the touch rules stay Python.  The wall is the vertical plane X = ``wall.x_m`` (sec. 5.6: 10.4 cm from the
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

from bee_common.jit import kernel, on_warm_up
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


@kernel
def rodrigues(ax, ay, az, angle):
    """Row-major 9-tuple of the rotation about the unit axis (ax, ay, az) by ``angle`` rad:
    I + sin(angle) K + (1 - cos(angle)) K^2, K = [axis x]."""
    s, c = math.sin(angle), 1.0 - math.cos(angle)
    return (1.0 - c * (ay * ay + az * az), -s * az + c * ax * ay, s * ay + c * ax * az,
            s * az + c * ax * ay, 1.0 - c * (ax * ax + az * az), -s * ax + c * ay * az,
            -s * ay + c * ax * az, s * ax + c * ay * az, 1.0 - c * (ax * ax + ay * ay))


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix (3, 3) about the unit vector ``axis`` by ``angle`` rad."""
    return np.array(rodrigues(float(axis[0]), float(axis[1]), float(axis[2]), float(angle))).reshape(3, 3)


def pad_facing_angle(rotation: Sequence[float]) -> float:
    """Angle between the pads' outward normal -k and the wall normal +I (rad); 0 = flush."""
    return math.acos(max(-1.0, min(1.0, -rotation[2])))


@kernel
def point_offsets(points, s, out):
    """World offsets out[i] = R points[i] of body points (m, 3); R = s[6:15] row-major."""
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        out[i, 0] = s[6] * x + s[7] * y + s[8] * z
        out[i, 1] = s[9] * x + s[10] * y + s[11] * z
        out[i, 2] = s[12] * x + s[13] * y + s[14] * z


# contact status codes (the kernels' status; ContactModel.status names them)
STATUS_NAMES = ("flying", "sliding", "contact", "perched", "on_floor", "crashed")
FLYING, SLIDING, CONTACT, PERCHED, ON_FLOOR, CRASHED = range(6)
# contact state vector (float64): status, counters, attach pivot, scratch value of the last event
CS_STATUS, CS_NO_TOUCH, CS_LAST_TOUCH_T, CS_REST_Z, CS_T_C = 0, 1, 2, 3, 4
CS_PIVOT, CS_R_C, CS_P_C, CS_AXIS, CS_ANGLE, CS_N_HOLD, CS_VALUE = 5, 8, 17, 20, 23, 24, 25
CONTACT_STATE_SIZE = 26
# contact parameter vector (float64), packed once per model
(CP_WALL_ON, CP_WALL_X, CP_DISC_HOLD, CP_G, CP_SETTLE, CP_N_PADS, CP_FLOOR_ON, CP_FLOOR_Z, CP_LIFTOFF,
 CP_MASS, CP_X_NEAR, CP_Z_NEAR) = range(12)
CONTACT_PARAMS_SIZE = 12
# codes of held_sample: what changed at this sample (the event is made in Python)
HELD_PULLED_OFF, HELD_PERCHED, HELD_TOOK_OFF = 1, 2, 3


@kernel
def touches(cp, s, points):
    """True when any contact point of the pose in ``s`` is inside the wall or the floor (the test
    of :meth:`ContactModel.resolve`: depth > 0)."""
    wall_on, floor_on = cp[0] > 0.0, cp[6] > 0.0
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if wall_on and s[0] + (s[6] * x + s[7] * y + s[8] * z) - cp[1] > 0.0:
            return True
        if floor_on and cp[7] - (s[2] + (s[12] * x + s[13] * y + s[14] * z)) > 0.0:
            return True
    return False


@kernel
def held_sample(cp, cs, s, fwx, fwz, t_s, dt_s):
    """One sample of a held robot ('contact', 'perched', 'on_floor', 'crashed'), in place.

    ``s``: plant state (p 0:3, v 3:6, R 6:15 row-major, w 15:18); ``cs``: contact state;
    (fwx, fwz): the wing force's world X and Z (N), for detaching and take-off; ``t_s``: time at
    the sample's end.  Returns 0, or HELD_PULLED_OFF (cs[CS_VALUE] = the pull, N), HELD_PERCHED,
    HELD_TOOK_OFF (the status is then 'flying' or 'perched').
    """
    status = int(cs[0])
    if status == 2 or status == 3:   # contact, perched
        n_hold = float(cp[5]) if status == 3 else float(cs[24])
        pull = -fwx
        s[3], s[4], s[5] = 0.0, 0.0, 0.0
        if pull > n_hold * float(cp[2]) * float(cp[3]):
            cs[0] = 0.0
            cs[25] = pull
            s[15], s[16], s[17] = 0.0, 0.0, 0.0
            return 1
        if status == 2:
            settle, t_c, angle = cp[4], cs[4], cs[23]
            f = 1.0 if settle <= 0.0 else min(1.0, (t_s - t_c) / settle)
            ux, uy, uz = cs[20], cs[21], cs[22]
            q = rodrigues(ux, uy, uz, f * angle)
            bx, by, bz = cs[5], cs[6], cs[7]
            dx, dy, dz = cs[17] - bx, cs[18] - by, cs[19] - bz
            s[0] = bx + (q[0] * dx + q[1] * dy + q[2] * dz)
            s[1] = by + (q[3] * dx + q[4] * dy + q[5] * dz)
            s[2] = bz + (q[6] * dx + q[7] * dy + q[8] * dz)
            for r in range(3):   # R = q R_c
                for c in range(3):
                    s[6 + 3 * r + c] = (q[3 * r] * cs[8 + c] + q[3 * r + 1] * cs[11 + c]
                                        + q[3 * r + 2] * cs[14 + c])
            if f >= 1.0:
                cs[0] = 3.0
                s[15], s[16], s[17] = 0.0, 0.0, 0.0
                return 2
            rate = angle / settle
            for c in range(3):   # body rates of the pivoting: R^T (axis rate)
                s[15 + c] = (s[6 + c] * ux + s[9 + c] * uy + s[12 + c] * uz) * rate
            return 0
        s[15], s[16], s[17] = 0.0, 0.0, 0.0
        return 0
    if status == 4:   # on the floor
        vz = s[5]
        az = fwz / cp[9] - cp[3]
        pz = s[2]
        rest = cs[3]
        if vz > 0.0 or az > 0.0:
            pz += vz * dt_s + 0.5 * az * dt_s * dt_s
            vz += az * dt_s
            if pz <= rest:
                pz, vz = rest, 0.0
        s[2] = pz
        s[3], s[4], s[5] = 0.0, 0.0, vz
        s[15], s[16], s[17] = 0.0, 0.0, 0.0
        if pz > rest + cp[8]:
            cs[0] = 0.0
            return 3
        return 0
    s[3], s[4], s[5] = 0.0, 0.0, 0.0   # crashed
    s[15], s[16], s[17] = 0.0, 0.0, 0.0
    return 0


class ContactModel:
    """Contact bookkeeping and rules for one robot (status, attach pivot, impulses).

    The state lives in the float64 vector ``cs`` (CS_* indices) that the plant's kernels update;
    the touch rules of a free robot (:meth:`resolve`) stay in Python (they run at the samples of a
    touch, and every sample of a slide).
    """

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
        self.points = np.ascontiguousarray(np.vstack([self.pads, self.body]))
        self.n_pads = len(self.pads)
        self.reach_m = float(np.max(np.linalg.norm(self.points, axis=1)))
        reach = self.reach_m + 1e-3   # the plant checks touches within this distance of a surface
        cp = np.zeros(CONTACT_PARAMS_SIZE)
        cp[CP_WALL_ON], cp[CP_WALL_X] = float(wall.enabled), wall.x_m
        cp[CP_DISC_HOLD], cp[CP_G], cp[CP_SETTLE] = wall.disc_hold_mass_kg, self.g, wall.settle_s
        cp[CP_N_PADS], cp[CP_FLOOR_ON], cp[CP_FLOOR_Z] = self.n_pads, float(floor.enabled), floor.z_m
        cp[CP_LIFTOFF], cp[CP_MASS] = floor.liftoff_clearance_m, self.mass_kg
        cp[CP_X_NEAR] = wall.x_m - reach if wall.enabled else math.inf
        cp[CP_Z_NEAR] = floor.z_m + reach if floor.enabled else -math.inf
        self.params = cp
        self.cs = np.zeros(CONTACT_STATE_SIZE)
        self.reset("flying")

    @property
    def status(self) -> str:
        return STATUS_NAMES[int(self.cs[CS_STATUS])]

    @status.setter
    def status(self, name: str) -> None:
        self.cs[CS_STATUS] = STATUS_NAMES.index(name)

    @property
    def rest_z_m(self) -> float:
        return float(self.cs[CS_REST_Z])

    @rest_z_m.setter
    def rest_z_m(self, z: float) -> None:
        self.cs[CS_REST_Z] = z

    def reset(self, status: str, rest_z_m: float = 0.0) -> None:
        if status not in ("flying", "on_floor"):
            raise ValueError(f"status must be 'flying' or 'on_floor', got {status!r}")
        self.cs[:] = 0.0
        self.status = status
        self.rest_z_m = rest_z_m
        self.cs[CS_LAST_TOUCH_T] = -math.inf

    def lowest_offset_z(self, rotation: Sequence[float]) -> float:
        """Lowest contact point's Z relative to the CoM for this attitude (m)."""
        return float(np.min(self._offsets(rotation)[:, 2]))

    def _offsets(self, rotation: Sequence[float]) -> np.ndarray:
        """World offsets (m, 3) of all contact points (kernel :func:`point_offsets`)."""
        s = np.zeros(15)
        s[6:15] = rotation
        out = np.empty((len(self.points), 3))
        point_offsets(self.points, s, out)
        return out

    # ------------------------------------------------------------------ helpers
    def _event(self, t, kind, p, v, rot, vn, detail) -> ContactEvent:
        return ContactEvent(t_s=float(t), kind=kind, position_m=tuple(float(c) for c in p),
                            velocity_mps=tuple(float(c) for c in v), tilt_rad=tilt_of_rotation(rot),
                            normal_speed_mps=max(0.0, float(vn)), detail=detail)

    def held_event(self, code: int, t_s: float, s: np.ndarray) -> ContactEvent:
        """The event of a :func:`held_sample` code, from the plant state ``s`` after that sample."""
        p, rot = s[0:3].tolist(), s[6:15].tolist()
        if code == HELD_PULLED_OFF:
            return self._event(t_s, "detached", p, (0.0, 0.0, 0.0), rot, 0.0,
                               f"pulled off the wall by {float(self.cs[CS_VALUE]) * 1e3:.2f} mN")
        if code == HELD_PERCHED:
            return self._event(t_s, "perched", p, (0.0, 0.0, 0.0), rot, 0.0,
                               f"flush on the wall after {t_s - float(self.cs[CS_T_C]):.3f} s")
        if code == HELD_TOOK_OFF:
            return self._event(t_s, "detached", p, (0.0, 0.0, float(s[5])), rot, 0.0, "took off from the floor")
        raise ValueError(f"no event for held-sample code {code}")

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
        offs = self._offsets(rotation)  # world offsets of all contact points
        if self.wall.enabled:
            depth = p[0] + offs[:, 0] - self.wall.x_m
            touching = np.nonzero(depth > 0.0)[0]
            if touching.size:
                p, v, w, rotation = self._wall_touch(t_s, p, v, rm, w, offs, depth, touching, events)
                rm = _mat(rotation)
                offs = self._offsets(rotation)
            elif self.status == "sliding":
                self.cs[CS_NO_TOUCH] += 1.0
                if self.cs[CS_NO_TOUCH] >= self.wall.detach_steps:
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
        self.cs[CS_NO_TOUCH] = 0.0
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
            cs = self.cs
            cs[CS_T_C], cs[CS_PIVOT:CS_PIVOT + 3], cs[CS_R_C:CS_R_C + 9] = t_s, pivot, rm.ravel()
            cs[CS_P_C:CS_P_C + 3], cs[CS_AXIS:CS_AXIS + 3] = p, axis
            cs[CS_ANGLE], cs[CS_N_HOLD] = facing, len(pads_t)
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
            elif t_s - float(self.cs[CS_LAST_TOUCH_T]) > self.wall.detach_steps * self.dt_s:  # one impact, one event
                events.append(self._event(t_s, "bounced", p, v, rotation, vn, "; ".join(reasons)))
        self.cs[CS_LAST_TOUCH_T] = t_s
        return p, v_new, w_new, rotation


@on_warm_up("bee_sim.contact")
def _warm_up() -> None:
    m = ContactModel(WallParams(), FloorParams(), 1e-4, (2e-9, 2e-9, 1e-9), (0.0, 0.0, -7e-3) * 4, (0.0, 0.0, 6e-3))
    st = np.zeros(18)
    st[6:15] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    touches(m.params, st, m.points)
    held_sample(m.params, m.cs, st, 0.0, 0.0, 0.0, 1e-4)
    m.lowest_offset_z(tuple(st[6:15]))
