"""Fly lockstep flights with some graph nodes started in another network namespace.

Run by tests/integration/test_multihost.py inside the "control host" namespace
(``ip netns exec CTRL python split_hover.py OUT NS_OTHER NODE,NODE... SEED DURATION [MODE]``): the named
nodes are started through ``ip netns exec NS_OTHER`` (the "plant/mocap host"), every other node and the
flight client stay in this process's namespace. ``NS_OTHER`` ``none`` (with no nodes): all on one host.

A hover at the setpoint of DURATION s; prints its outcome and record path. MODE ``perch`` (default ``hover``):
then one ILC iteration as the campaign flies it (``bee_experiments.experiments.PerchCampaign``): a perching
attempt with no feedforward (iteration 0), then ``/bee/ilc/compute_feedforward`` from its record,
flown_iteration 0; prints its outcome, record path and one JSON line with the ILC server's answer and the
sha256 of what it committed (the U_d file of iteration 1; the index entries without wall-clock time and
record path).
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from bee_experiments.session import Session, SessionParams

ROOT = Path(__file__).resolve().parents[2]
SETPOINT_M = (0.0, 0.0, 0.08)          # config/campaign.yaml hover_setpoint_m (sec. 5.6)
PERCH_ATTEMPT_S = 5.0                  # config/campaign.yaml attempt_timeout_s (ends earlier: contact + linger)


class _InNetns:
    """A NodeSpec whose command runs in another network namespace (``ip netns exec`` execs, so the
    process id, its group and the graph's kill-by-group stay those of the node itself)."""

    def __init__(self, spec, netns: str) -> None:
        self._spec, self._netns = spec, netns

    def __getattr__(self, name):
        return getattr(self._spec, name)

    def command(self, root, extra_set=None):
        return ["ip", "netns", "exec", self._netns] + self._spec.command(root, extra_set)


def _ilc_answer(s: Session, out: Path, record_path: str) -> dict:
    r = s.compute_feedforward(record_path, flown_iteration=0)
    state = out / "ilc_state"
    index = json.loads((state / "index.json").read_text())
    # the index entries without what differs between two runs by design: time_s (wall clock), record_path
    entries = [{k: v for k, v in e.items() if k not in ("time_s", "record_path")} for e in index["entries"]]
    ud = state / "ud_0001.npz"
    return {"accepted": bool(r.accepted), "iteration": int(r.iteration), "reason": r.reason,
            "delta_norm": repr(float(r.delta_norm)), "samples_used": int(r.samples_used),
            "entries": len(entries),
            "entry_sha256": hashlib.sha256(json.dumps(entries, sort_keys=True).encode()).hexdigest(),
            "ud_sha256": hashlib.sha256(ud.read_bytes()).hexdigest() if ud.exists() else ""}


if __name__ == "__main__":
    out, other_ns, nodes, seed, duration = (Path(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4]),
                                            float(sys.argv[5]))
    mode = sys.argv[6] if len(sys.argv) > 6 else "hover"
    remote = set(nodes.split(",")) if nodes else set()
    s = Session(ROOT, out, SessionParams(), log=lambda *_: None)
    s.graph.specs = [_InNetns(sp, other_ns) if sp.name in remote else sp for sp in s.graph.specs]
    with s:
        o = s.flight("split/flight", "hover", setpoint=SETPOINT_M, start_m=SETPOINT_M,
                     duration_s=duration, seed=seed, scatter_m=0.003, linger_s=0.0)
        if mode == "perch":
            s.wait_feedforward(0)
            perch = s.flight("split/perch", "perch", setpoint=SETPOINT_M, start_m=SETPOINT_M,
                             duration_s=PERCH_ATTEMPT_S, seed=seed + 1, scatter_m=0.003, linger_s=0.3,
                             reference_path="config/perch_reference.npz", ff_iteration=0)
            answer = _ilc_answer(s, out, perch.record_path)
    print(o.outcome)
    print(o.record_path)
    if mode == "perch":
        print(perch.outcome)
        print(perch.record_path)
        print(json.dumps(answer, sort_keys=True))
