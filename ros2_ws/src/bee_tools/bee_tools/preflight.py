"""``./bee preflight``: verdicts on what was measured of a live graph (plain Python, no rclpy).

The shell (:mod:`bee_tools.ros_tools`) listens to the graph for ``listen_s`` and fills a
:class:`Measurements`; :func:`verdicts` turns it and the thresholds (:class:`PreflightParams`,
``config/preflight.yaml``) into one :class:`Row` per check, each PASS or FAIL with the value and
the threshold it was held to; :func:`format_table` prints them. Nothing measured counts as FAIL
(a check that could not be made is not a pass).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Sequence

import yaml

from bee_common.schema import from_mapping, param
from bee_tools.rate import RateStats


@dataclasses.dataclass(frozen=True)
class PreflightParams:
    listen_s: float = param(3.0, 0.5, 60.0, "s", "listen this long to the graph before judging")
    mocap_topic: str = param("/bee/mocap/pose", doc="the robot's pose stream (PoseStamped, capture stamps)")
    mocap_rate_min_hz: float = param(450.0, 0.0, 1e5, "Hz", "lowest acceptable pose rate (500 Hz VICON, sec. 5.1)")
    mocap_rate_max_hz: float = param(550.0, 0.0, 1e5, "Hz", "highest acceptable pose rate")
    mocap_stale_max_s: float = param(0.02, 1e-4, 10.0, "s",
                                     "latest pose's capture stamp at most this old at the end (10 frames)")
    controller_node: str = param("controller", doc="the controller's /diagnostics status name")
    controller_rate_min_hz: float = param(9500.0, 0.0, 1e6, "Hz",
                                          "lowest acceptable achieved loop rate (10 kHz nominal, sec. 5.1)")
    mapper_node: str = param("drive_mapper", doc="the drive mapper's node name (its parameters are read)")
    watchdog_timeout_max_s: float = param(0.01, 1e-4, 1.0, "s",
                                          "the mapper's watchdog must cut the drive within this")
    drive_topic: str = param("/bee/drive", doc="the drive stream (DriveSignal)")
    drive_idle_max_v: float = param(1e-3, 0.0, 300.0, "V", "largest deviation of the drive from its zero (the mapper's mid-rail v_mid_v) before a flight")
    records_root: str = param("runs/flights", doc="where records go (recorder.root; relative: to the directory holding config/)")
    records_min_free_mb: float = param(1000.0, 0.0, 1e9, "MB",
                                       "free space needed below records_root (a 10 s record is ~10-30 MB)")


def load_params(path: str | Path | None, overrides: dict[str, Any] | None = None) -> PreflightParams:
    """Thresholds from ``path`` (``preflight: ros__parameters: preflight: {...}``, like the node
    parameter files) with ``overrides`` on top; ValueError naming the file or the parameter."""
    values: dict[str, Any] = {}
    if path is not None:
        try:
            doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError) as exc:
            raise ValueError(f"cannot read preflight config {str(path)!r}: {str(exc).splitlines()[0]}") from None
        try:
            values = dict(doc["preflight"]["ros__parameters"]["preflight"] or {})
        except (KeyError, TypeError):
            raise ValueError(f"preflight config {str(path)!r} needs preflight: ros__parameters: "
                             "preflight: {...}") from None
    values.update(overrides or {})
    return from_mapping(PreflightParams, values, prefix="preflight.")


@dataclasses.dataclass
class Measurements:
    """What the shell saw in ``listen_s`` (None: not seen / not reachable)."""
    listen_s: float = 0.0
    mocap_count: int = 0
    mocap_rate: RateStats | None = None
    mocap_stale_s: float | None = None          # wall now - capture stamp of the latest pose
    controller_rate_hz: float | None = None     # latest sample_rate_hz (samples computed per second) in the controller's /diagnostics
    controller_seen: bool = False               # any /diagnostics status from the controller
    mapper_realtime: bool | None = None         # drive_mapper node.realtime (the watchdog runs only then)
    mapper_watchdog_timeout_s: float | None = None
    drive_count: int = 0                        # DriveSignal blocks received
    drive_min_v: float | None = None            # lowest / highest voltage in them
    drive_max_v: float | None = None
    drive_zero_v: float | None = None           # the mapper's mapper.v_mid_v: the drive's zero (mid-rail)
    drive_watchdog_blocks: int = 0              # blocks flagged WATCHDOG (commands did not arrive in time)
    records_path: str = ""
    free_bytes: int | None = None


@dataclasses.dataclass(frozen=True)
class Row:
    check: str
    value: str
    threshold: str
    ok: bool


def _fmt(v: float | None, unit: str, spec: str = ".1f") -> str:
    return "none" if v is None else f"{v:{spec}} {unit}"


def verdicts(m: Measurements, p: PreflightParams) -> list[Row]:
    rows = []
    rate = m.mocap_rate.rate_hz if m.mocap_rate else None
    rows.append(Row(f"mocap pose rate ({p.mocap_topic})",
                    _fmt(rate, "Hz") + f" ({m.mocap_count} poses in {m.listen_s:.1f} s)",
                    f"{p.mocap_rate_min_hz:g}-{p.mocap_rate_max_hz:g} Hz",
                    rate is not None and p.mocap_rate_min_hz <= rate <= p.mocap_rate_max_hz))
    rows.append(Row("mocap staleness (latest capture stamp)",
                    _fmt(None if m.mocap_stale_s is None else m.mocap_stale_s * 1e3, "ms"),
                    f"<= {p.mocap_stale_max_s * 1e3:g} ms",
                    m.mocap_stale_s is not None and m.mocap_stale_s <= p.mocap_stale_max_s))
    if m.controller_rate_hz is None:
        value = "no sample_rate_hz in its /diagnostics (not real time?)" if m.controller_seen else "no /diagnostics"
    else:
        value = _fmt(m.controller_rate_hz, "Hz")
    rows.append(Row(f"controller loop rate ({p.controller_node})", value, f">= {p.controller_rate_min_hz:g} Hz",
                    m.controller_rate_hz is not None and m.controller_rate_hz >= p.controller_rate_min_hz))
    if m.mapper_realtime is None:
        value, ok = "parameters not readable (node not running?)", False
    elif not m.mapper_realtime:
        value, ok = "not armed (node.realtime false: no watchdog)", False
    else:
        t = m.mapper_watchdog_timeout_s
        value = f"armed, timeout {_fmt(None if t is None else t * 1e3, 'ms')}"
        ok = t is not None and t <= p.watchdog_timeout_max_s
    rows.append(Row(f"mapper watchdog ({p.mapper_node})", value, f"armed, <= {p.watchdog_timeout_max_s * 1e3:g} ms", ok))
    if m.drive_count == 0 or m.drive_min_v is None:
        value, ok = f"no {p.drive_topic} message in {m.listen_s:.1f} s", False
    elif m.drive_zero_v is None:
        value, ok = "zero unknown (mapper.v_mid_v not readable)", False
    else:
        dev = max(abs(m.drive_max_v - m.drive_zero_v), abs(m.drive_min_v - m.drive_zero_v))
        value = f"max |V - {m.drive_zero_v:g} V| = {dev:.3g} V over {m.drive_count} blocks"
        ok = dev <= p.drive_idle_max_v
    rows.append(Row(f"drive at zero ({p.drive_topic}, mid-rail)", value, f"<= {p.drive_idle_max_v:g} V", ok))
    rows.append(Row("commands reach the mapper (no watchdog ramp)",
                    f"{m.drive_watchdog_blocks} of {m.drive_count} blocks flagged WATCHDOG",
                    "0 flagged", m.drive_count > 0 and m.drive_watchdog_blocks == 0))
    free_mb = None if m.free_bytes is None else m.free_bytes / 1e6
    rows.append(Row(f"disk space for records ({m.records_path or p.records_root})",
                    _fmt(free_mb, "MB free", ".0f"), f">= {p.records_min_free_mb:g} MB",
                    free_mb is not None and free_mb >= p.records_min_free_mb))
    return rows


def format_table(rows: Sequence[Row]) -> str:
    head = ("check", "value", "threshold", "verdict")
    table = [head] + [(r.check, r.value, r.threshold, "PASS" if r.ok else "FAIL") for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    failed = sum(not r.ok for r in rows)
    lines.append(f"preflight: {'PASS' if not failed else f'FAIL ({failed} of {len(rows)} checks)'}")
    return "\n".join(lines)


def existing_parent(path: Path) -> Path:
    """``path`` or its nearest existing ancestor (disk space of a records root not yet created)."""
    path = Path(path).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path
