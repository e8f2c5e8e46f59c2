"""A flight record (bag directory) -> the arrays the ILC and the reports need.

* :func:`read_flight` reads mocap poses, controller states, truth and flight events of one bag
  (deserialised with rclpy's serialiser; no node needed).
* :func:`measured_2d` turns the *motion-capture* poses (what the lab has; truth is never used for
  learning) into the 2D state of eq. 43 and its time derivative on the ILC grid, in reference
  time: uniform resampling, then Savitzky-Golay smoothing/differentiation (section 4.3: "states and
  their derivatives, smoothed from the record"). Isolated mocap outliers (marker swaps, ghost
  reconstructions: single frames several mm off) are dropped first, :func:`mocap_outliers`.
* :func:`start_conditions` gives the section 4.4 start state for the discard rule.

Tilt convention: theta about -J (docs/conventions.md), theta = atan2(-k_x, k_z) with k the body
thrust axis in the world frame.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from bee_common.rotations import pitch_theta
from bee_record.bag_read import BagError, open_bag

G_MPS2 = 9.81
TERMINAL_KINDS = ("contact", "bounced", "crashed", "landed", "perched")


@dataclasses.dataclass(frozen=True)
class Event:
    kind: str
    t_s: float
    reason: str
    position_m: tuple
    tilt_rad: float
    normal_speed_mps: float
    closest_x_m: float
    source: str


@dataclasses.dataclass(frozen=True)
class FlightRecord:
    path: str
    flight_id: str
    events: tuple                # Event, in time order
    mocap_t_s: np.ndarray        # (n,) capture stamps
    mocap_pos: np.ndarray        # (n, 3)
    mocap_quat: np.ndarray       # (n, 4) xyzw
    state_t_s: np.ndarray        # (m,) controller state stamps
    state_mode: np.ndarray       # (m,) int
    state_traj_time_s: np.ndarray  # (m,) NaN when no reference
    state_s_tau: np.ndarray      # (m, 3)
    state_ref_pos: np.ndarray    # (m, 3)
    state_est: dict              # name -> (m,) arrays: tau_o_x/y/z, eps_i, eps_j, t_o, pos x/y/z
    truth_t_s: np.ndarray        # (k,)
    truth_pos: np.ndarray        # (k, 3)
    truth_quat: np.ndarray       # (k, 4)
    # the ILC feedforwards in force during the flight (latched /bee/ilc/feedforward), in record order
    feedforwards: tuple = ()     # FeedforwardSeen
    # (m,) the controller's ControllerState.ff_iteration: the estimate it flew (0 = none)
    state_ff_iteration: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=int))

    def first(self, *kinds: str) -> Event | None:
        for ev in self.events:
            if ev.kind in kinds:
                return ev
        return None

    @property
    def outcome(self) -> str:
        ended = self.first("ended")
        return ended.reason if ended else "unknown (no ENDED event: crashed recorder?)"




@dataclasses.dataclass(frozen=True)
class FeedforwardSeen:
    """What a record says about the U_d estimate it was flown with."""
    reference_sha256: str
    iteration: int
    n_samples: int
    dt_s: float


def _stamp(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def read_flight(bag_dir: str | Path) -> FlightRecord:
    """Read one flight record; BagError (a ValueError) when the bag is missing/truncated/wrong."""
    from rclpy.serialization import deserialize_message
    from bee_common.events import name_of
    from bee_msgs.msg import ControllerState, Feedforward, FlightEvent
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    bag = open_bag(bag_dir)
    topics = bag.topics()
    for needed in ("/bee/mocap/pose", "/bee/control/state", "/bee/flight/event"):
        if needed not in topics:
            raise BagError(f"{bag_dir}: record has no topic {needed} (topics: {sorted(topics)})")
    mt, mp, mq, st, smode, stt, sst, sref, truth_t, truth_p, truth_q, events, sff = ([] for _ in range(13))
    est = {k: [] for k in ("tau_o_x", "tau_o_y", "tau_o_z", "eps_i", "eps_j", "t_o", "x", "y", "z")}
    flight_id = ""
    feedforwards = []
    optional = [t for t in ("/bee/truth/odom", "/bee/ilc/feedforward") if t in topics]   # no truth on a robot
    for m in bag.messages(["/bee/mocap/pose", "/bee/control/state", "/bee/flight/event", *optional]):
        if m.topic == "/bee/mocap/pose":
            p = deserialize_message(m.data, PoseStamped)
            mt.append(_stamp(p.header))
            mp.append((p.pose.position.x, p.pose.position.y, p.pose.position.z))
            o = p.pose.orientation
            mq.append((o.x, o.y, o.z, o.w))
        elif m.topic == "/bee/control/state":
            s = deserialize_message(m.data, ControllerState)
            st.append(_stamp(s.header))
            smode.append(s.mode)
            sff.append(s.ff_iteration)
            stt.append(s.traj_time_s)
            sst.append((s.s_tau.x, s.s_tau.y, s.s_tau.z))
            sref.append((s.ref_position_m.x, s.ref_position_m.y, s.ref_position_m.z))
            for k, v in (("tau_o_x", s.tau_o_n_m.x), ("tau_o_y", s.tau_o_n_m.y), ("tau_o_z", s.tau_o_n_m.z),
                         ("eps_i", s.eps_i), ("eps_j", s.eps_j), ("t_o", s.t_o_mps2),
                         ("x", s.position_m.x), ("y", s.position_m.y), ("z", s.position_m.z)):
                est[k].append(v)
        elif m.topic == "/bee/flight/event":
            e = deserialize_message(m.data, FlightEvent)
            flight_id = flight_id or e.flight_id
            events.append(Event(name_of(e.kind), _stamp(e.header), e.reason,
                                (e.position_m.x, e.position_m.y, e.position_m.z), e.tilt_rad,
                                e.normal_speed_mps, e.closest_x_m, e.source))
        elif m.topic == "/bee/ilc/feedforward":
            f = deserialize_message(m.data, Feedforward)
            feedforwards.append(FeedforwardSeen(f.reference_sha256, int(f.iteration), len(f.thrust_mps2),
                                                float(f.dt_s)))
        else:
            o = deserialize_message(m.data, Odometry)
            truth_t.append(_stamp(o.header))
            pp = o.pose.pose
            truth_p.append((pp.position.x, pp.position.y, pp.position.z))
            truth_q.append((pp.orientation.x, pp.orientation.y, pp.orientation.z, pp.orientation.w))
    events.sort(key=lambda e: e.t_s)
    arr = lambda x, w=None: np.asarray(x, dtype=float).reshape((-1,) if w is None else (-1, w))  # noqa: E731
    order = np.argsort(arr(mt), kind="stable")
    return FlightRecord(
        path=str(bag_dir), flight_id=flight_id, events=tuple(events),
        mocap_t_s=arr(mt)[order], mocap_pos=arr(mp, 3)[order], mocap_quat=arr(mq, 4)[order],
        state_t_s=arr(st), state_mode=np.asarray(smode, dtype=int), state_traj_time_s=arr(stt),
        state_s_tau=arr(sst, 3), state_ref_pos=arr(sref, 3),
        state_est={k: arr(v) for k, v in est.items()},
        truth_t_s=arr(truth_t), truth_pos=arr(truth_p, 3), truth_quat=arr(truth_q, 4),
        feedforwards=tuple(feedforwards), state_ff_iteration=np.asarray(sff, dtype=int))


PERCH_MODE = 4
HOVER_MODE = 1     # bee_msgs ControllerState.MODE_HOVER


def hover_s_tau(rec: FlightRecord, s_tau_weights) -> tuple[np.ndarray, np.ndarray]:
    """(state stamps, weighted |S_tau_hat|) of the controller states in hover mode: what the hover gate would have
    judged (bee_control.hover_gate derives the gate's threshold from a robot's trimming flights with it)."""
    from bee_control.hover_gate import weighted_norm
    sel = rec.state_mode == HOVER_MODE
    return rec.state_t_s[sel], weighted_norm(rec.state_s_tau[sel], s_tau_weights)

# The controller's flight-state limit (bee_control.flight_manager's safety check: "tilt 115 deg beyond 115 deg"):
# the robot itself left its envelope, an outcome of the attempt like a crash (learnt from up to there). Every
# other abort is the chain failing (mocap stale, estimate invalid, drive watchdog, malformed commands, operator).
_LIMIT_ABORT = re.compile(r"tilt \d+ deg beyond \d+ deg")


def is_flight_limit_abort(ev: Event) -> bool:
    """An ABORTED event that the robot's own motion tripped (the tilt limit), not a failure of the chain."""
    return ev.kind == "aborted" and ev.source == "controller" and bool(_LIMIT_ABORT.fullmatch(ev.reason))


def unlearnable(rec: FlightRecord, reference_sha256: str, grid_n: int, t_ref_end_s: float,
                tol_s: float) -> str | None:
    """Why the ILC must not learn from ``rec``, or None. The record must be of a flight that ended (an
    ENDED event: without one the flight, a node or the recorder crashed and the record is incomplete),
    not aborted before its free flight ended (an ABORTED event before the first contact / landing /
    crash: the drive was not the controller's plan; the tilt limit is the attempt's outcome, not a failure,
    :func:`is_flight_limit_abort`), with finite mocap poses (the measured state comes
    from them; a NaN there is a corrupt record, not a tracking loss), and flown for this reference: the
    feedforward in force carries this reference's sha256 and ``grid_n`` samples, and the controller's
    reference time in the free flight stays within the reference's end ``t_ref_end_s`` (+ ``tol_s``)."""
    if rec.first("ended") is None:
        return ("the flight has no ENDED event: it (or a node, or the recorder) crashed before the flight "
                "ended, the record is incomplete")
    free_end = rec.first(*TERMINAL_KINDS)
    for ev in rec.events:
        if free_end is not None and ev.t_s > free_end.t_s:
            break
        if is_flight_limit_abort(ev):          # the attempt's own outcome: the free flight ends there
            break
        if ev.kind == "aborted":
            return (f"the flight was aborted by {ev.source or 'an unknown node'} at t = {ev.t_s:.3f} s "
                    f"({ev.reason or 'no reason given'}) before its free flight ended")
    for name, a in (("positions", rec.mocap_pos), ("orientations", rec.mocap_quat)):
        bad = ~np.all(np.isfinite(a), axis=1) if a.size else np.zeros(0, bool)
        if bad.any():
            return (f"{int(bad.sum())} of {bad.size} mocap {name} are not finite (NaN/inf), the first at "
                    f"t = {float(rec.mocap_t_s[np.flatnonzero(bad)[0]]):.3f} s")
    if not np.all(np.isfinite(rec.mocap_t_s)):
        return "mocap capture stamps are not finite (NaN/inf)"
    perch = rec.state_mode == PERCH_MODE
    for name, a in (("S_tau", rec.state_s_tau[perch]), ("reference positions", rec.state_ref_pos[perch])):
        if a.size and not np.all(np.isfinite(a)):
            return f"controller states of the perching segment have non-finite {name} (NaN/inf)"
    if not rec.feedforwards:
        return ("no /bee/ilc/feedforward in the record: which reference and estimate it was flown with is "
                "unknown")
    for ff in rec.feedforwards:
        if ff.reference_sha256 != reference_sha256:
            return (f"flown with the feedforward of another reference (sha256 {ff.reference_sha256[:12] or 'empty'}"
                    f"..., this server's reference {reference_sha256[:12]}...)")
        if ff.n_samples != grid_n:
            return (f"flown with a feedforward of {ff.n_samples} samples, this server's reference grid has "
                    f"{grid_n}")
    tt = rec.state_traj_time_s[perch & (rec.state_t_s <= usable_end_s(rec))]   # the free flight learnt from
    tt = tt[np.isfinite(tt)]
    if tt.size and float(tt.max()) > t_ref_end_s + tol_s:
        return (f"the controller flew reference time up to {float(tt.max()):.3f} s, this server's reference "
                f"ends at {t_ref_end_s:.3f} s (a record of another reference)")
    return None


def not_flown_with(rec: FlightRecord, iteration: int) -> str | None:
    """Why ``rec`` was not flown with estimate ``iteration`` (the one the ILC server holds), or None. What was
    flown is the controller's ff_iteration over the perching segment (ControllerState): an update computed
    from another estimate's flight would step from the wrong base (eq. 57: U_d_{j+1} = U_d_j + L delta_j,
    delta_j of the flight of U_d_j), e.g. a stale campaign's record after a restart, or one submitted twice."""
    flown = sorted({int(v) for v in rec.state_ff_iteration[rec.state_mode == PERCH_MODE]})
    if not flown or flown == [int(iteration)]:
        return None                      # no perching segment: refused later, naming that
    return (f"flown with the estimate of iteration {', '.join(map(str, flown))}, this server holds iteration "
            f"{int(iteration)} (an update must start from the estimate the flight used)")


def perch_time_map(rec: FlightRecord) -> tuple[float, float] | None:
    """(sim time of the perch start, reference time there) from the controller states, or None."""
    sel = (rec.state_mode == PERCH_MODE) & np.isfinite(rec.state_traj_time_s)
    if not sel.any():
        return None
    offset = float(np.median(rec.state_t_s[sel] - rec.state_traj_time_s[sel]))
    t_start = float(rec.state_t_s[sel][0])
    return t_start, t_start - offset


def without_event_sources(rec: FlightRecord, sources) -> FlightRecord:
    """The record without the flight events of the nodes named in ``sources`` (e.g. a rehearsal's
    simulator: the ILC then learns from what a real robot's record has, the controller's events and the
    campaign's mocap-derived contact)."""
    drop = {s for s in sources if s}
    if not drop:
        return rec
    return dataclasses.replace(rec, events=tuple(e for e in rec.events if e.source not in drop))


def usable_end_s(rec: FlightRecord) -> float:
    """Sim time where the flight stops being free flight along the reference (sec. 4.3 truncation): the first
    contact, abort, trajectory end or flight end. Contact comes from the simulator's events, or on a real robot
    from the live campaign's CONTACT event at the first pose at the wall or the floor (bee_experiments.live,
    source 'campaign', reason 'mocap: ...'); with neither it falls back to the trajectory's end."""
    ends = [e.t_s for e in rec.events if e.kind in TERMINAL_KINDS + ("aborted", "trajectory_done", "ended")]
    sel = rec.state_mode == PERCH_MODE
    if sel.any():
        ends.append(float(rec.state_t_s[sel][-1]))
    if rec.mocap_t_s.size:
        ends.append(float(rec.mocap_t_s[-1]))
    return min(ends) if ends else math.inf


@dataclasses.dataclass(frozen=True)
class Measured2D:
    t_ref_s: np.ndarray   # (n,) reference time
    x: np.ndarray         # (n, 7) [X, X_dot, Z, Z_dot, theta, theta_dot, Gamma], reference-relative X, Z
    xdot: np.ndarray      # (n, 7)
    origin_m: tuple       # world position of the reference's X = Z = 0
    mocap_outliers: int = 0   # mocap frames dropped as outliers (mocap_outliers) among those used


# Outlier test (mocap_outliers): a frame is an outlier when its standardised 3D residual exceeds OUTLIER_K.
# For Gaussian noise the squared residual is chi^2 with 3 degrees of freedom, P(chi^2_3 > 6.7^2) = 1e-9
# per frame: ~1e-6 per 1000-frame record, so noise alone practically never drops a frame (and a dropped
# frame costs only an interpolated sample), while a 4 mm jump against 0.15 mm noise is ~20 sigma.
OUTLIER_K = 6.7
# The noise scale's floor (m), for records quieter than any motion capture (synthetic ones): there the test
# would judge the local cubic's own model error (an acceleration step of 20 m/s^2 leaves 0.05 mm). With it a
# frame must be >= 6.7 x 0.05 = 0.34 mm off to be dropped; a jump that small moves the 30 ms Savitzky-Golay
# X_ddot by <= 1.25 m/s^2 (largest weight 3676 /s^2), the acceleration noise floor of a real record anyway.
OUTLIER_SCALE_FLOOR_M = 5e-5


def _loo_residuals(t: np.ndarray, p: np.ndarray, half_window: int, degree: int):
    """Each sample against a ``degree`` polynomial fitted by least squares to its 2 ``half_window``
    nearest neighbours in index (itself excluded; shifted inwards at the ends): the residual divided by
    sqrt(1 + h), h the fit's variance factor at the sample, so that with white noise sigma every
    standardised residual has variance sigma^2 (ends, where the fit extrapolates, included).
    Returns (standardised residuals (n, 3), neighbour indices (n, 2 half_window + 1) incl. the sample)."""
    n, w = t.size, 2 * half_window + 1
    start = np.clip(np.arange(n) - half_window, 0, n - w)
    idx = start[:, None] + np.arange(w)[None, :]
    dt = t[idx] - t[:, None]
    span = np.maximum(np.abs(dt).max(axis=1, keepdims=True), 1e-12)          # conditioning only
    v = (dt / span)[:, :, None] ** np.arange(degree + 1)                        # (n, w, degree + 1)
    v = v * (idx != np.arange(n)[:, None])[:, :, None]                          # leave the sample out
    a_inv = np.linalg.inv(np.einsum("nwi,nwj->nij", v, v))
    coef = a_inv @ np.einsum("nwi,nwk->nik", v, p[idx])
    return (p - coef[:, 0, :]) / np.sqrt(1.0 + a_inv[:, 0, 0])[:, None], idx


def mocap_outliers(t_s, pos_m, window_s: float = 0.03, degree: int = 3) -> np.ndarray:
    """Boolean mask of the isolated outliers among mocap positions ``pos_m`` (n, 3) at stamps ``t_s``.

    The same local model as the smoothing filter of :func:`measured_2d`: each frame is compared with a
    ``degree`` polynomial fitted to its neighbours within about ``window_s`` (the frame left out), per
    axis; the residuals are scaled by the noise the record itself implies (per axis 1.4826 x the median
    absolute standardised residual, a MAD that a few outliers do not move; floor OUTLIER_SCALE_FLOOR_M),
    and a frame whose 3D standardised residual exceeds OUTLIER_K is an outlier (two-sided: the record is
    judged whole, afterwards, unlike the estimator's innovation gate). An outlier also pulls its
    neighbours' fits, so only the largest residual among its neighbours is dropped per pass, and the
    test is repeated on the frames left until none exceeds the threshold (two adjacent outliers go in
    two passes); only frames beyond it in the first pass can be dropped at all."""
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(pos_m, dtype=float).reshape(-1, 3)
    n = t.size
    bad = np.zeros(n, dtype=bool)
    if n < 2:
        return bad
    period = float(np.median(np.diff(t)))
    half = max(degree, int(round(0.5 * window_s / period))) if period > 0.0 else degree
    kept = np.arange(n)
    scale = candidate = None
    while kept.size >= 2 * half + 1:
        try:
            z, idx = _loo_residuals(t[kept], p[kept], half, degree)
        except np.linalg.LinAlgError:       # repeated stamps: no fit to judge against, nothing dropped
            break
        if scale is None:
            scale = np.maximum(1.4826 * np.median(np.abs(z), axis=0), OUTLIER_SCALE_FLOOR_M)
        d = np.sqrt(np.sum(np.square(z / scale), axis=1))
        if candidate is None:                # only frames beyond the threshold in the first pass can go:
            candidate = d > OUTLIER_K        # no peeling on into the frames beside a real kink (an impact)
        out = candidate[kept] & (d > OUTLIER_K) & (d >= d[idx].max(axis=1))
        if not out.any():
            break
        kept = kept[~out]
    bad[:] = True
    bad[kept] = False
    return bad


def measured_2d(rec: FlightRecord, reference_state2d_at, grid_dt_s: float,
                window_s: float = 0.03, polyorder: int = 3) -> Measured2D | None:
    """The eq. 43 state and its derivative from the mocap record, on a ``grid_dt_s`` grid.

    ``reference_state2d_at(t_ref)`` gives the reference's (X, Z) relative position, used with the
    controller's recorded reference position to recover where the reference was placed.
    Returns None when the record has no perching segment.
    """
    tm = perch_time_map(rec)
    if tm is None or rec.mocap_t_s.size < 8:
        return None
    t_start, tau_start = tm
    t_end = usable_end_s(rec)
    # where the reference was placed: world ref position minus the reference's relative position
    sel = np.flatnonzero((rec.state_mode == PERCH_MODE) & np.isfinite(rec.state_traj_time_s))
    k = sel[0]
    rel_x, rel_z = reference_state2d_at(float(rec.state_traj_time_s[k]))
    origin = (float(rec.state_ref_pos[k, 0] - rel_x), float(rec.state_ref_pos[k, 1]),
              float(rec.state_ref_pos[k, 2] - rel_z))
    # uniform grid over [t_start, t_end] (+ a margin before the start for the filter)
    margin = window_s
    t0 = t_start - margin
    n = int(math.floor((t_end - t0) / grid_dt_s)) + 1
    if n < 8:
        return None
    t = t0 + np.arange(n) * grid_dt_s
    inside = (rec.mocap_t_s >= t0 - 0.05) & (rec.mocap_t_s <= t_end + 1e-9)
    mt = rec.mocap_t_s[inside]
    if mt.size < 8:
        return None
    outlier = mocap_outliers(mt, rec.mocap_pos[inside], window_s, polyorder)
    mt = mt[~outlier]                       # dropped frames: np.interp bridges them like a dropout
    pos = rec.mocap_pos[inside][~outlier]
    theta = np.unwrap(pitch_theta(rec.mocap_quat[inside][~outlier]))
    x = np.interp(t, mt, pos[:, 0]) - origin[0]
    z = np.interp(t, mt, pos[:, 2]) - origin[2]
    y = np.interp(t, mt, pos[:, 1])
    th = np.interp(t, mt, theta)
    win = max(polyorder + 2, int(round(window_s / grid_dt_s)) | 1)
    if win > n:
        win = n if n % 2 == 1 else n - 1
    if win <= polyorder:
        return None
    from scipy.signal import savgol_filter     # here, not at import: scipy.signal costs ~1.7 s to import
    d = lambda s, k: savgol_filter(s, win, polyorder, deriv=k, delta=grid_dt_s, mode="interp")  # noqa: E731
    xs, xd, xdd = d(x, 0), d(x, 1), d(x, 2)
    zs, zd, zdd = d(z, 0), d(z, 1), d(z, 2)
    ydd = d(y, 2)
    ths, thd, thdd = d(th, 0), d(th, 1), d(th, 2)
    gamma = np.sqrt(xdd ** 2 + ydd ** 2 + (zdd + G_MPS2) ** 2)   # Gamma = |r_ddot - g| (eq. 11 text)
    gamma_s = savgol_filter(gamma, win, polyorder, deriv=0, mode="interp")
    gamma_d = savgol_filter(gamma, win, polyorder, deriv=1, delta=grid_dt_s, mode="interp")
    # The last half window is dropped: there the filter extrapolates its end polynomial, and its
    # second derivative (X_ddot, Z_ddot of delta) is several times noisier than inside; at a contact it
    # also smears the impact into the free-flight data (bench/perch_study.py: spikes of 10-50 m/s^2 in
    # the last samples; without them all of seeds 0-9 perch within 10 attempts, with them one never).
    keep = (t >= t_start - 1e-9) & (np.arange(n) < n - win // 2)
    if not keep.any():
        return None
    state = np.stack([xs, xd, zs, zd, ths, thd, gamma_s], axis=1)[keep]
    deriv = np.stack([xd, xdd, zd, zdd, thd, thdd, gamma_d], axis=1)[keep]
    t_ref = tau_start + (t[keep] - t_start)
    return Measured2D(t_ref, state, deriv, origin, int(outlier.sum()))


def controller_modes(controller_sets: dict | None = None):
    """The controller's ``modes`` parameters (bee_control.flight_manager.FlightManagerParams) from
    ``config/controller.yaml`` with ``controller_sets`` (``--set controller.modes.*``, keys ``modes.<name>``) on top."""
    import yaml
    from bee_common import config
    from bee_common.schema import from_mapping
    from bee_control.flight_manager import FlightManagerParams
    doc = yaml.safe_load((config.config_dir() / "controller.yaml").read_text())
    modes = dict(doc["controller"]["ros__parameters"].get("modes", {}))
    modes.update({k.split(".", 1)[1]: v for k, v in (controller_sets or {}).items() if k.startswith("modes.")})
    return from_mapping(FlightManagerParams, modes, prefix="controller.modes.")


def controller_s_tau_weights(controller_sets: dict | None = None) -> tuple[float, float, float]:
    """The hover gate's weights of |S_tau_hat|: the controller's ``modes.s_tau_weights``.

    One source: ``config/controller.yaml`` (group ``modes``, checked by the controller's own schema,
    ``bee_control.flight_manager.FlightManagerParams``), with ``controller_sets`` the ``--set
    controller.<param>`` overrides of a session (keys ``modes.s_tau_weights`` etc.) applied on top.
    The section 4.4 discard rule judges the same hover sample the gate judged, so it must weigh it
    the same way (it only allows a larger norm, ``ilc.start_s_tau_max``, see :func:`start_conditions`).
    """
    w = controller_modes(controller_sets).s_tau_weights
    return tuple(float(v) for v in w)


def start_conditions(rec: FlightRecord, setpoint_x_m: float,
                     s_tau_weights: tuple[float, float, float] | None = None):
    """Section 4.4 start state: X relative to the hover setpoint, weighted |S_tau_hat|, speed, tilt.

    The weights of |S_tau_hat| are the hover gate's (:func:`controller_s_tau_weights`, read from the
    controller's configuration when ``s_tau_weights`` is None).

    |S_tau_hat| is taken from the last controller state *before* the reference switched to t0'
    (the hover the gate judged). At the first sample after the switch S_tau_hat also carries the
    jump of the reference (about lambda_2 X_dot_ref(t0') / g plus lambda_3 times the position jump,
    eq. 13/27): in-process campaigns measured 0.2-2.1 rad/s in the last hover samples and
    1.9-3.4 rad/s at the switch, so attempts that had passed the 2.5 rad/s gate were discarded at 3.0.
    """
    from bee_ilc.ilc import StartConditions
    tm = perch_time_map(rec)
    if tm is None:
        return StartConditions(math.nan, math.nan, math.nan, math.nan)
    t_start = tm[0]
    i = int(np.searchsorted(rec.state_t_s, t_start)) - 1      # last state strictly before the switch
    i = min(max(i, 0), rec.state_t_s.size - 1)
    s = rec.state_s_tau[i]
    w = np.asarray(controller_s_tau_weights() if s_tau_weights is None else s_tau_weights, dtype=float)
    s_norm = float(np.sqrt(np.sum(w * s * s)))
    j = int(np.searchsorted(rec.mocap_t_s, t_start))
    j0, j1 = max(0, j - 5), min(rec.mocap_t_s.size, j + 1)
    if j1 - j0 < 2:
        return StartConditions(math.nan, s_norm, math.nan, math.nan)
    p = rec.mocap_pos[j0:j1]
    tt = rec.mocap_t_s[j0:j1]
    v = (p[-1] - p[0]) / max(1e-9, tt[-1] - tt[0])
    tilt = float(abs(pitch_theta(rec.mocap_quat[j1 - 1:j1])[0]))
    return StartConditions(float(p[-1, 0] - setpoint_x_m), s_norm, float(np.linalg.norm(v)), tilt)
