"""Fly one lockstep hover with some graph nodes started in another network namespace.

Run by tests/integration/test_multihost.py inside the "control host" namespace
(``ip netns exec CTRL python split_hover.py OUT NS_OTHER NODE,NODE...``): the named nodes are
started through ``ip netns exec NS_OTHER`` (the "plant/mocap host"), every other node and the
flight client stay in this process's namespace. Prints the record path on the last line.
"""
from __future__ import annotations

import sys
from pathlib import Path

from bee_experiments.session import Session, SessionParams

ROOT = Path(__file__).resolve().parents[2]


class _InNetns:
    """A NodeSpec whose command runs in another network namespace (``ip netns exec`` execs, so the
    process id, its group and the graph's kill-by-group stay those of the node itself)."""

    def __init__(self, spec, netns: str) -> None:
        self._spec, self._netns = spec, netns

    def __getattr__(self, name):
        return getattr(self._spec, name)

    def command(self, root, extra_set=None):
        return ["ip", "netns", "exec", self._netns] + self._spec.command(root, extra_set)


if __name__ == "__main__":
    out, other_ns, nodes, seed, duration = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5])
    remote = set(nodes.split(",")) if nodes else set()
    s = Session(ROOT, Path(out), SessionParams(), log=lambda *_: None)
    s.graph.specs = [_InNetns(sp, other_ns) if sp.name in remote else sp for sp in s.graph.specs]
    with s:
        o = s.flight("split/flight", "hover", setpoint=(0.0, 0.0, 0.08), start_m=(0.0, 0.0, 0.08),
                     duration_s=duration, seed=seed, scatter_m=0.003, linger_s=0.0)
    print(o.outcome)
    print(o.record_path)
