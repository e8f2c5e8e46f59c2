"""The live progress table the campaign prints on the console, one line per perching attempt."""
from __future__ import annotations

from bee_experiments.report.records import NAN, AttemptResult, finite

_COLS = (("iter", 4), ("att", 4), ("Xmax[cm]", 9), ("gap[cm]", 8), ("tilt@c[deg]", 12), ("v@c[m/s]", 9),
         ("outcome", 9), ("|delta|", 8))


def _num(v: float, width: int, fmt: str) -> str:
    return (format(v, fmt) if finite(v) else "-").rjust(width)


def table_header() -> str:
    """Header of the live table (matches :func:`attempt_line`)."""
    return " ".join(name.rjust(w) if name != "outcome" else name.ljust(w) for name, w in _COLS) + "  ILC"


def attempt_line(a: AttemptResult, wall_x_m: float = NAN) -> str:
    """One line of the live table: iteration, attempt, closest X (cm), gap to the wall (cm), contact tilt (deg),
    contact speed (m/s), outcome, |delta|, ILC decision. Unknown (NaN) numbers print as '-'."""
    ilc = "accepted" if a.ilc_accepted else (f"not used: {a.ilc_reason}" if a.ilc_reason else "-")
    cells = (str(a.iteration).rjust(4), str(a.attempt).rjust(4), _num(100.0 * a.closest_x_m, 9, ".2f"),
             _num(100.0 * a.gap_to_wall_m(wall_x_m), 8, ".2f"), _num(a.contact_tilt_deg, 12, ".1f"),
             _num(a.contact_speed_mps, 9, ".3f"), a.outcome.ljust(9), _num(a.delta_norm, 8, ".3f"))
    return " ".join(cells) + "  " + ilc
