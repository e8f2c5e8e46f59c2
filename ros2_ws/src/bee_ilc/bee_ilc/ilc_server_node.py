"""ILC server node: ``/bee/ilc/compute_feedforward`` turns a flight record into the next U_d estimate.

For each call: the record path must lie under ``server.flights_root`` (no ``..``, no symlink out);
the bag is read (a missing, truncated or wrong-topic record is refused, state unchanged); a record it
cannot learn from is refused naming why (``flight_data.unlearnable``: no ENDED event, aborted before its
free flight ended, non-finite poses, flown for another reference; ``flight_data.not_flown_with``: flown with
another estimate than the one in force), as is a request naming another iteration than the server holds
(``flown_iteration``: a stale campaign), unless the server committed the answer to that very request before
(``ilc_state.committed_answer``: a campaign that died before noting the answer asks again and gets it again,
nothing computed twice); the mocap
trajectory is turned into the eq. 43 state and its derivative (``bee_ilc.flight_data``); the
section 4.4 discard rule and the eq. 57 update run in the ``bee_ilc.ilc`` core; the result is
committed atomically with its provenance to the campaign's ILC state (``bee_ilc.ilc_state``) and
the estimate in force is published latched on ``/bee/ilc/feedforward``. A restarted server resumes
from the stored state; it never resets silently.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np
from rclpy.node import Node

from bee_common.node_support import (Diagnostics, Group, ParameterError, declare_groups,
                                      reject_unknown_parameters, run_node)
from bee_common.qos import LATCHED_QOS
from bee_common.schema import param
from bee_msgs.msg import Feedforward
from bee_msgs.srv import ComputeFeedforward

from bee_control.hover_gate import discard_s_tau_max
from bee_ilc import flight_data
from bee_record.bag_read import BagError
from bee_ilc.ilc import DivergenceGuard, GuardState, IlcParams, IlcProblem
from bee_ilc.ilc_state import IlcStateError, IlcStore, committed_answer, sha256_file
from bee_ilc.trajectory import load_reference


@dataclasses.dataclass(frozen=True)
class ServerParams:
    flights_root: str = param("runs/flights", doc="records are only read from below this directory")
    state_dir: str = param("runs/ilc_state", doc="campaign ILC state directory (U_d estimates + provenance)")
    reference_path: str = param("config/perch_reference.npz", doc="the perching reference the estimates belong to")
    campaign: str = param("default", doc="campaign name, carried in the Feedforward message")
    hover_setpoint_x_m: float = param(0.0, -1.0, 1.0, "m", "hover setpoint X, for the start-condition rule (sec. 5.6)")
    smoothing_window_s: float = param(0.03, 0.004, 0.5, "s", "Savitzky-Golay window for derivatives of the record")
    ignored_event_sources: str = param("", doc="comma-separated node names whose flight events in a record are "
                                       "not used (config/graphs/sim_rehearsal.yaml: plant_simulator, so that the "
                                       "ILC truncates at the live campaign's mocap contact as on the real robot)")


def resolve_record(root: Path, record_path: str) -> Path:
    """The record directory if it is inside ``root`` (after resolving symlinks), else ValueError."""
    if not record_path:
        raise ValueError("empty record path")
    raw = Path(record_path)
    if ".." in raw.parts:
        raise ValueError(f"record path {record_path!r} contains '..'")
    candidate = raw if raw.is_absolute() else root / raw
    real_root = root.resolve()
    real = candidate.resolve()
    if real != real_root and real_root not in real.parents:
        raise ValueError(f"record path {record_path!r} is outside the flights root {root}")
    if not real.is_dir():
        raise ValueError(f"record {record_path!r} does not exist or is not a bag directory")
    for f in real.iterdir():          # a file of the bag linked out of the root is out as well
        rf = f.resolve()
        if real_root not in rf.parents:
            raise ValueError(f"record path {record_path!r}: {f.name} links outside the flights root {root}")
    return real


class IlcServerNode(Node):
    def __init__(self) -> None:
        super().__init__("ilc_server")
        groups = declare_groups(self, GROUPS)
        self.p = groups["server"]
        self.ilc_params = groups["ilc"]
        reject_unknown_parameters(self)
        ref_path = self.p.reference_path
        if not os.path.isfile(ref_path):
            raise ParameterError(f"{self.get_name()}: parameter 'server.reference_path' = {ref_path!r}: no such file")
        self.reference = load_reference(ref_path)
        self.ref_sha = sha256_file(ref_path)
        self.problem = IlcProblem.from_reference(self.reference, self.ilc_params)
        try:   # the discard rule weighs S_tau_hat as the controller's hover gate does (one source)
            modes = flight_data.controller_modes()
            self.s_tau_weights = tuple(float(v) for v in modes.s_tau_weights)
            self.configured_gate_radps = float(modes.s_tau_gate_radps)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ParameterError(f"{self.get_name()}: the controller's modes.s_tau_weights "
                                 f"(config/controller.yaml) unusable: {exc}") from None
        try:
            self.store = IlcStore(self.p.state_dir, self.ref_sha, ref_path)
        except IlcStateError as exc:
            raise ParameterError(f"{self.get_name()}: ILC state in 'server.state_dir' = "
                                 f"{self.p.state_dir!r} refused: {exc}") from None
        snap = self.store.latest()
        self.iteration = snap.iteration
        self.u_d = snap.u_d if snap.u_d is not None else np.zeros((self.problem.n, 2))
        self.last_norm = snap.provenance.delta_norm if snap.provenance else math.nan
        self.guard = DivergenceGuard(self.problem)
        self.guard_state = GuardState.restore(snap.provenance.guard if snap.provenance else None,
                                              self.store.latest_arrays())
        self.bound = self.problem.convergence_bound()
        self.stats = {"calls": 0, "accepted": 0, "refused": 0, "replayed": 0}
        self.pub = self.create_publisher(Feedforward, "/bee/ilc/feedforward", LATCHED_QOS)
        self.create_service(ComputeFeedforward, "/bee/ilc/compute_feedforward", self.on_compute)
        self.diag = Diagnostics(self, "ilc_server", lambda: dict(self.stats, iteration=self.iteration))
        self.publish_feedforward()
        self.get_logger().info(f"ILC server: campaign '{self.p.campaign}', iteration {self.iteration}, "
                               f"grid {self.problem.n} x {self.problem.dt_s * 1e3:.1f} ms; {self.bound.text()}; "
                               f"divergence guard {'on' if self.ilc_params.guard else 'off'}")

    def _ref_xz(self, t_ref: float) -> tuple[float, float]:
        r = self.reference
        return (float(np.interp(t_ref, r.t_s, r.state2d[:, 0])), float(np.interp(t_ref, r.t_s, r.state2d[:, 2])))

    def publish_feedforward(self) -> None:
        msg = Feedforward()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.campaign = self.p.campaign
        msg.iteration = int(self.iteration)
        msg.reference_sha256 = self.ref_sha
        msg.t0_s = float(self.problem.t_s[0])
        msg.dt_s = float(self.problem.dt_s)
        msg.thrust_mps2 = self.u_d[:, 0].tolist()
        msg.tau_bar_radps2 = self.u_d[:, 1].tolist()
        self.pub.publish(msg)

    def on_compute(self, req: ComputeFeedforward.Request, resp: ComputeFeedforward.Response):
        self.stats["calls"] += 1
        resp.iteration = int(self.iteration)
        resp.delta_norm = math.nan
        resp.delta_norm_previous = float(self.last_norm)
        resp.mocap_outliers_rejected = -1
        try:
            path = resolve_record(Path(self.p.flights_root), req.record_path)
        except (ValueError, OSError) as exc:
            return self._refuse(resp, f"record refused: {exc}")
        if req.flown_iteration >= 0:
            done = committed_answer(self.store.history(), str(path), req.flown_iteration, self.iteration)
            if done is not None:       # asked again (the caller lost the answer): the same answer, not recomputed
                return self._replay(resp, done)
            if req.flown_iteration != self.iteration:
                return self._refuse(resp, f"request refused: it names iteration {req.flown_iteration}, this server "
                                          f"holds iteration {self.iteration} ({self.p.state_dir}): the caller's "
                                          f"campaign state and this ILC state disagree (a stale campaign after a "
                                          f"restart?)")
        try:
            rec = flight_data.read_flight(path)
        except (ValueError, OSError) as exc:  # BagError is a ValueError
            return self._refuse(resp, f"record refused: {exc}")
        rec = flight_data.without_event_sources(rec, [v.strip() for v in self.p.ignored_event_sources.split(",")])
        why = flight_data.unlearnable(rec, self.ref_sha, self.problem.n, float(self.problem.t_s[-1]),
                                      float(self.problem.dt_s))
        why = why or flight_data.not_flown_with(rec, self.iteration)
        if why:
            return self._refuse(resp, f"record refused: {why}")
        meas = flight_data.measured_2d(rec, self._ref_xz, self.problem.dt_s, self.p.smoothing_window_s)
        if meas is None:
            return self._refuse(resp, "record has no perching segment (no PERCH mode in the controller states)")
        resp.mocap_outliers_rejected = int(meas.mocap_outliers)
        gate = float(req.hover_gate_s_tau_radps)
        if not (math.isfinite(gate) and gate >= 0.0):
            return self._refuse(resp, f"request refused: hover_gate_s_tau_radps {gate} is not 0 (configured) or a "
                                      f"positive threshold [rad/s]")
        start = flight_data.start_conditions(rec, self.p.hover_setpoint_x_m, self.s_tau_weights)
        # sec. 4.4's discard rule keeps its ratio to the gate the record was flown with (bee_control.hover_gate)
        start = dataclasses.replace(start, s_tau_max_radps=discard_s_tau_max(
            self.ilc_params.start_s_tau_max, self.configured_gate_radps, gate if gate > 0.0 else math.nan))
        try:
            upd = self.problem.update(self.u_d, meas.t_ref_s, meas.x, meas.xdot, start)
        except ValueError as exc:
            return self._refuse(resp, f"ILC update failed: {exc}")
        resp.delta_norm = float(upd.delta_norm)
        resp.delta_rms = [float(v) for v in upd.delta_rms] if math.isfinite(upd.delta_norm) else []
        resp.samples_used = int(upd.n_used)
        resp.truncated = bool(upd.truncated)
        u_next, reason, guard, arrays, state = None, upd.reason, None, None, self.guard_state
        if upd.accepted:
            # sec. 5.6: a flight that deteriorated is not stepped from; the guard shortens or reverts
            dec = self.guard.decide(self.guard_state, self.iteration, self.u_d, upd)
            u_next, state = dec.u_next, dec.state
            reason = (f"{upd.reason}; {dec.reason}; eq. 58 predicted |delta| {upd.predicted_norm:.3g} "
                      f"({self.bound.model})")
            guard = dict(action=dec.action, norm_flown=dec.norm_flown, norm_base=dec.norm_base,
                         tolerance=dec.tolerance, predicted_norm=upd.predicted_norm, **state.scalars())
            arrays = state.arrays()
        try:
            self.store.commit(u_next, accepted=upd.accepted,
                              reason=reason, record_path=str(path), delta_norm=upd.delta_norm,
                              n_used=upd.n_used, truncated=upd.truncated, time_s=time.time(),
                              reference_path=self.p.reference_path, flown_iteration=self.iteration,
                              guard=guard, extra_arrays=arrays, delta_rms=resp.delta_rms,
                              mocap_outliers_rejected=resp.mocap_outliers_rejected)
        except (IlcStateError, ValueError, OSError) as exc:
            return self._refuse(resp, f"ILC state not updated: {exc}")
        if upd.accepted:
            self.u_d = u_next
            self.guard_state = state
            self.iteration = self.store.latest().iteration
            self.last_norm = upd.delta_norm
            self.stats["accepted"] += 1
            self.publish_feedforward()
        else:
            self.stats["refused"] += 1
        resp.accepted = bool(upd.accepted)
        resp.reason = reason
        resp.iteration = int(self.iteration)
        self.get_logger().info(f"{path.name}: {reason}; |delta| {upd.delta_norm:.4g}, "
                               f"iteration {self.iteration}; {meas.mocap_outliers} mocap outlier(s) dropped")
        return resp

    def _replay(self, resp, e):
        """The committed answer ``e`` (ilc_state.Provenance) again, from the index: nothing computed or committed."""
        self.stats["replayed"] += 1
        prior = [p for p in self.store.history() if p.accepted and p.attempt < e.attempt]
        resp.accepted = bool(e.accepted)
        resp.reason = (f"answered before (ILC state attempt {e.attempt}, flown with iteration {e.flown_iteration}), "
                       f"not computed again: {e.reason}")
        resp.iteration = int(self.iteration)
        resp.delta_norm = float(e.delta_norm)
        resp.delta_norm_previous = float(prior[-1].delta_norm) if prior else math.nan
        resp.delta_rms = [math.nan if v is None else float(v) for v in (e.delta_rms or [])]
        resp.samples_used = int(e.n_used)
        resp.truncated = bool(e.truncated)
        resp.mocap_outliers_rejected = -1 if e.mocap_outliers_rejected is None else int(e.mocap_outliers_rejected)
        self.get_logger().info(resp.reason)
        return resp

    def _refuse(self, resp, reason: str):
        self.stats["refused"] += 1
        resp.accepted = False
        resp.reason = reason
        self.get_logger().warning(reason)
        return resp


DESCRIPTION = "ILC server: flight record -> next feedforward (section 4.3), latched on /bee/ilc/feedforward."
# the node's parameter groups: declared from this table and listed by --help
GROUPS = [Group("server.", ServerParams, "server"), Group("ilc.", IlcParams, "ILC core")]


def main(args=None) -> int:
    return run_node(IlcServerNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
