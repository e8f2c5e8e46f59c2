"""./bee: start nodes and graphs without the ros2 CLI, run the lab's flight experiments and in-process studies."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FLIGHT_COMMANDS = {
    "perch": "the perching campaign: trim, then attempt / record / learn until perched (section 5.6)",
    "hover": "hover flights, single-loop vs cascaded baseline (figure 8)",
    "track": "trajectory following, 1.5 s three-setpoint trajectory (figures 9-11)",
    "trim": "closed-loop trimming flights until the adaptive estimates settle (figure 16)",
}

STUDY_COMMANDS = {
    "study": "in-process ILC campaigns over seeds x robots x settings on Dask (table, plots; resumable)",
}

LAB_COMMANDS = {
    "topic": "list | info TOPIC | echo TOPIC | hz TOPIC: look at a running graph (ros2 topic ...)",
    "service": "list | call NAME TYPE 'YAML' (ros2 service ...)",
    "bag": "info DIR: a record's topics, counts, times; metadata.yaml vs the MCAP file (ros2 bag info)",
    "preflight": "mocap rate/staleness, controller loop rate, watchdog, drive at zero, disk: PASS/FAIL",
}


def main(argv: list[str] | None = None) -> int:
    """Every outcome is an exit status and at most a line on stderr: an unexpected exception becomes one line,
    its traceback goes to a log file (the output folder's error.log for the flight commands)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        return _main(argv)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:      # noqa: BLE001 - the last line of defence; details in the log
        from bee_experiments.experiments import report_internal_error
        out = None
        if argv and (argv[0] in FLIGHT_COMMANDS or argv[0] in STUDY_COMMANDS):
            for flag in ("--out", "--resume"):
                if flag in argv[:-1]:
                    out = argv[argv.index(flag) + 1]
        return report_internal_error(out, f"./bee {argv[0] if argv else ''}".strip(), exc)


def _main(argv: list[str]) -> int:
    if argv and argv[0] == "run":
        return cmd_run(argv[1:])
    if argv and argv[0] in FLIGHT_COMMANDS:
        from bee_experiments import experiments
        return experiments.main(argv)
    if argv and argv[0] in STUDY_COMMANDS:
        from bee_experiments import study
        return study.main(argv[1:])
    if argv and argv[0] in LAB_COMMANDS:
        from bee_tools import cli
        return cli.main(argv)
    parser = argparse.ArgumentParser(prog="./bee", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_run = sub.add_parser("run", help="like `ros2 run <pkg> <exe> [--ros-args ...]`")
    p_run.add_argument("package")
    p_run.add_argument("executable")
    p_up = sub.add_parser("up", help="start a node graph (config/graphs/*.yaml); Ctrl-C stops all")
    p_up.add_argument("graph")
    p_up.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                      help="override a node parameter (repeatable)")
    p_up.add_argument("--enable", action="append", default=[], metavar="NODE",
                      help="also start an optional node of the graph (enabled: false), e.g. foxglove_bridge")
    p_up.add_argument("--domain-check-s", type=float, default=2.0, metavar="S",
                      help="listen this long for nodes with the graph's names already on ROS_DOMAIN_ID "
                           "and refuse to start if there are (0 = no check; default 2)")
    for name, help_text in {**FLIGHT_COMMANDS, **STUDY_COMMANDS, **LAB_COMMANDS}.items():
        sub.add_parser(name, help=help_text, add_help=False)
    args = parser.parse_args(argv)
    if args.cmd == "up":
        from bee_common.graph_runner import GraphError, run_graph
        graph = Path(args.graph)
        if not graph.exists() and (ROOT / "config" / "graphs" / args.graph).exists():
            graph = ROOT / "config" / "graphs" / args.graph
        try:
            return run_graph(graph, ROOT, args.set, args.domain_check_s, args.enable)
        except GraphError as exc:
            print(f"./bee up: {exc}", file=sys.stderr)
            return 2
    return 2


def cmd_run(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print("usage: ./bee run <package> <executable> [args ...] [--ros-args ...]")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    from bee_common.graph_runner import GraphError, resolve_executable
    try:
        exe = resolve_executable(argv[0], argv[1])
    except GraphError as exc:
        print(f"./bee run: {exc}", file=sys.stderr)
        return 1
    os.execv(str(exe), [str(exe)] + argv[2:])
    return 1  # not reached


if __name__ == "__main__":
    sys.exit(main())
