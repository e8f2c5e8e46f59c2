"""Table of ILC campaigns written by ``bench/ilc_study.py --json`` or ``./bee study`` (bee_experiments.study: the
same table, ``OUT/table.md``), one file or study folder each.

    python bench/study_table.py RUN1.json RUN2.json STUDY_DIR ...

Per setting x robot preset: campaigns, refused, trimming failed, perched within 8 and 12 iterations (of the
trimmed), median iterations to perch (no perch = inf), median |delta| per iteration. Per campaign: the robot's
true offsets and TRUE torque margin (bee_sim.robot_family.true_margins; in brackets towards +pitch, which the
perch needs), the stack's margin after open-loop trimming, the true thrust-to-weight ratio at the rail, the
trimming flights' RMS (x = crashed), the hover RMS, the iteration it perched at, else the best |delta| and the
closest approach to the wall, and what its attempts ended in (bee_experiments.study._why). Markdown on stdout.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from bee_experiments import study


def docs_of(path: str) -> list[dict]:
    p = Path(path)
    if p.is_dir():
        return [json.loads(f.read_text()) for f in sorted((p / "campaigns").glob("*.json"))]
    return json.loads(p.read_text())["campaigns"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    args = ap.parse_args()
    rows = [study.campaign_row(d) for f in args.files for d in docs_of(f)]
    print(study.markdown(rows, study.groups_of(rows)))


if __name__ == "__main__":
    main()
