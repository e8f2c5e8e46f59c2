"""Values that must agree between the parameter files of different nodes, checked once when a graph starts.

Each node checks its own parameters (types, ranges: bee_common.schema); a value that only makes sense
together with another node's cannot be checked there. Example: the ILC server's closed-loop F (bee_ilc.ilc,
``ilc.fb_*``) models the tracking controller's feedback, so its gains are the controller's
(``tracking.*``); with one file edited and not the other, the ILC learns through a controller that does not
fly, silently. :data:`AGREEMENTS` lists such pairs; :func:`disagreements` gives one line per pair that
disagrees, naming both parameters, their values and where each value came from.

Plain Python, no rclpy. A parameter missing from every file takes its schema default, named in the table
as ``module:Class`` of its parameter group (imported only when needed).
"""
from __future__ import annotations

import dataclasses
import importlib
import math
from pathlib import Path
from typing import Mapping, Sequence

import yaml

TRACKING = "bee_control.adaptive_tracking:TrackingParams"
ILC = "bee_ilc.ilc:IlcParams"
SERVER = "bee_ilc.ilc_server_node:ServerParams"
CAMPAIGN = "bee_experiments.experiments:CampaignParams"   # the experiment, as a pseudo-node "campaign"


@dataclasses.dataclass(frozen=True)
class Side:
    node: str               # node name in the graph
    key: str                # full parameter name, e.g. "tracking.lambda_1_per_s"
    schema: str             # "module:Class" of the parameter's group: its default
    index: int | None = None   # element of a list parameter

    def label(self) -> str:
        return f"{self.node} {self.key}" + (f"[{self.index}]" if self.index is not None else "")


@dataclasses.dataclass(frozen=True)
class Agreement:
    a: Side
    b: Side
    why: str
    only_if: tuple[Side, object] | None = None    # checked only while this parameter has this value
    files: bool = False     # the values are paths (relative to the repository root): their contents must agree


def _fb(ctrl_key: str, ilc_key: str, index_c: int | None = None, index_i: int | None = None) -> Agreement:
    return Agreement(Side("controller", f"tracking.{ctrl_key}", TRACKING, index_c),
                     Side("ilc_server", f"ilc.{ilc_key}", ILC, index_i),
                     "the ILC's closed-loop F models the controller's feedback (config/ilc.yaml, fb_*)",
                     (Side("ilc_server", "ilc.closed_loop", ILC), True))


AGREEMENTS: tuple[Agreement, ...] = (
    _fb("gamma_per_s", "fb_gamma_per_s"),
    _fb("k_gamma_per_s", "fb_k_gamma_per_s"),
    _fb("big_lambda_1_per_s", "fb_big_lambda", None, 0),
    _fb("big_lambda_2_per_s2", "fb_big_lambda", None, 1),
    _fb("lambda_1_per_s", "fb_lambda", None, 0),
    _fb("lambda_2_per_s2", "fb_lambda", None, 1),
    _fb("lambda_3_per_s3", "fb_lambda", None, 2),
    _fb("inertia_kgm2", "fb_inertia_kgm2", 1, None),       # J_j: the pitch axis of the planar model
    _fb("k_tau_kgm2ps", "fb_k_tau_kgm2ps", 1, None),
    _fb("r33_min", "fb_r33_min"),
    Agreement(Side("campaign", "campaign.hover_setpoint_m", CAMPAIGN, 0),
              Side("ilc_server", "server.hover_setpoint_x_m", SERVER),
              "the ILC's discard rule judges each attempt's start X from the hover setpoint (sec. 4.4)"),
    Agreement(Side("campaign", "campaign.reference_path", CAMPAIGN),
              Side("ilc_server", "server.reference_path", SERVER),
              "the ILC server learns for the reference the controller flies", files=True),
)


def _flatten(d: Mapping, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def node_parameters(name: str, param_files: Sequence[str | Path], root: Path,
                    sets: Sequence[tuple[str, Mapping[str, object]]] = ()) -> dict[str, tuple[object, str]]:
    """A node's parameters as its files and overrides give them: full name -> (value, where from). Files in
    order (later wins; the sections ``<name>`` and ``/**``, as ROS reads them), then each ``(source, values)``
    of ``sets``. A file that cannot be read is skipped (the node itself refuses it, naming it)."""
    out: dict[str, tuple[object, str]] = {}
    for f in param_files:
        path = Path(f) if Path(f).is_absolute() else Path(root) / f
        try:
            doc = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        if not isinstance(doc, Mapping):
            continue
        for section in ("/**", name, f"/{name}"):
            body = doc.get(section)
            if isinstance(body, Mapping) and isinstance(body.get("ros__parameters"), Mapping):
                out.update({k: (v, str(f)) for k, v in _flatten(body["ros__parameters"]).items()})
    for source, values in sets:
        out.update({k: (v, source) for k, v in values.items()})
    return out


def _default(side: Side):
    module, cls = side.schema.split(":")
    group = importlib.import_module(module).__dict__[cls]()
    return getattr(group, side.key.split(".", 1)[1]), f"default of {cls}"


def _value(side: Side, params: Mapping[str, Mapping[str, tuple[object, str]]]):
    v, src = params[side.node].get(side.key) or _default(side)
    if side.index is not None:
        v = list(v)[side.index]
    return v, src


def _file_digest(root: Path, p) -> str | None:
    import hashlib
    path = Path(str(p)) if Path(str(p)).is_absolute() else Path(root) / str(p)
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None       # a missing file: the node (or the campaign's own check) names it


def _same(x, y) -> bool:
    try:
        return math.isclose(float(x), float(y), rel_tol=1e-9, abs_tol=0.0)
    except (TypeError, ValueError):
        return x == y


def _show(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def disagreements(params: Mapping[str, Mapping[str, tuple[object, str]]],
                  agreements: Sequence[Agreement] = AGREEMENTS, root: Path = Path(".")) -> list[str]:
    """One line per pair of :data:`AGREEMENTS` whose nodes are both in ``params`` (node -> node_parameters)
    and whose values differ (relative 1e-9: the same number written twice; paths: the files' contents,
    relative to ``root``)."""
    lines = []
    for ag in agreements:
        if ag.a.node not in params or ag.b.node not in params:
            continue
        if ag.only_if is not None and not _same(_value(ag.only_if[0], params)[0], ag.only_if[1]):
            continue
        try:
            (va, sa), (vb, sb) = _value(ag.a, params), _value(ag.b, params)
        except (IndexError, TypeError, KeyError, ImportError):
            continue      # a malformed value: the node's own schema check names it
        if ag.files:
            da, db = _file_digest(root, va), _file_digest(root, vb)
            if da is None or db is None or da == db:
                continue
        elif _same(va, vb):
            continue
        what = "files differ" if ag.files else "make them equal"
        lines.append(f"{ag.b.label()} = {_show(vb)} ({sb}) disagrees with {ag.a.label()} = {_show(va)} ({sa}): "
                     f"{ag.why}; {what}")
    return lines
