"""``./bee topic | service | bag | preflight``: the lab's look at a running graph without the ros2 CLI.

    topic list                          names and types (ros2 topic list -t)
    topic info TOPIC                    type, publishers, subscribers and their QoS (ros2 topic info -v)
    topic echo TOPIC [--once|-n N] [--full] [--field A.B]  messages as YAML, long arrays shortened (ros2 topic echo)
    topic hz TOPIC [--window N] [--duration S]  rate, min/max/std of the periods (ros2 topic hz)
    service list                        names and types (ros2 service list -t)
    service call NAME TYPE ['YAML']     (ros2 service call)
    bag info DIR                        metadata.yaml and the MCAP file, and where they disagree (ros2 bag info)
    preflight [--config FILE] [--set key=value]  one PASS/FAIL table; exit 1 if any check fails

Exit codes: 0 ok, 1 the graph did not answer / a check failed / the bag is inconsistent,
2 bad input (unknown topic, service or type, bad YAML, not a bag), 130 Ctrl-C.
Also installed as ``ros2 run bee_tools bee_tool ...``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import yaml

EXIT_OK, EXIT_FAIL, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
COMMANDS = ("topic", "service", "bag", "preflight")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="./bee", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    topic = sub.add_parser("topic", help="list | echo | hz").add_subparsers(dest="verb", required=True)
    t_list = topic.add_parser("list", help="topics and their types (ros2 topic list -t)")
    t_list.add_argument("--wait-s", type=float, default=3.0, help="discovery: at most this long (default 3)")
    t_echo = topic.add_parser("echo", help="print messages as YAML (ros2 topic echo)")
    t_echo.add_argument("topic")
    t_echo.add_argument("--once", action="store_true", help="one message, then exit")
    t_echo.add_argument("-n", "--count", type=int, default=None, metavar="N", help="N messages, then exit")
    t_echo.add_argument("--full", action="store_true", help="print arrays whole (default: first 10 entries)")
    t_echo.add_argument("--field", default=None, metavar="A.B", help="only this field, e.g. pose.position")
    t_echo.add_argument("--timeout-s", type=float, default=5.0, help="wait this long for a publisher (default 5)")
    t_info = topic.add_parser("info", help="type, publishers and subscribers with their QoS (ros2 topic info -v)")
    t_info.add_argument("topic")
    t_info.add_argument("--timeout-s", type=float, default=5.0, help="wait this long for a publisher (default 5)")
    t_hz = topic.add_parser("hz", help="message rate (ros2 topic hz)")
    t_hz.add_argument("topic")
    t_hz.add_argument("--window", type=int, default=10000, metavar="N", help="periods over the last N messages")
    t_hz.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    t_hz.add_argument("--timeout-s", type=float, default=5.0, help="wait this long for a publisher (default 5)")
    service = sub.add_parser("service", help="list | call").add_subparsers(dest="verb", required=True)
    s_list = service.add_parser("list", help="services and their types (ros2 service list -t)")
    s_list.add_argument("--wait-s", type=float, default=3.0, help="discovery: at most this long (default 3)")
    s_call = service.add_parser("call", help="call a service (ros2 service call NAME TYPE 'YAML')")
    s_call.add_argument("name")
    s_call.add_argument("type", help="e.g. bee_msgs/srv/ComputeFeedforward")
    s_call.add_argument("values", nargs="?", default="", help="the request as YAML, e.g. \"{record_path: x}\"")
    s_call.add_argument("--timeout-s", type=float, default=10.0, help="wait this long for the server and "
                        "again for the answer (default 10)")
    bag = sub.add_parser("bag", help="info").add_subparsers(dest="verb", required=True)
    b_info = bag.add_parser("info", help="a record's duration, times, topics (ros2 bag info)")
    b_info.add_argument("path", help="bag directory (or one .mcap file)")
    pre = sub.add_parser("preflight", help="mocap, controller, watchdog, drive, disk: PASS/FAIL table")
    pre.add_argument("--config", default=None, help="thresholds file (default: preflight.yaml of the stack's "
                     "config/, bee_common.config)")
    pre.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a threshold, e.g. --set mocap_rate_min_hz=90 (repeatable)")
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    from bee_tools.ros_tools import NoAnswer, ToolError
    try:
        from rclpy.exceptions import InvalidServiceNameException, InvalidTopicNameException
    except ImportError:  # pragma: no cover - rclpy is a dependency
        InvalidServiceNameException = InvalidTopicNameException = ToolError
    try:
        return _run(args)
    except (InvalidServiceNameException, InvalidTopicNameException) as exc:
        print(f"./bee {args.cmd}: {str(exc).splitlines()[0].rstrip(':').lower()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ToolError as exc:
        print(f"./bee {args.cmd}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except NoAnswer as exc:
        print(f"./bee {args.cmd}: {exc}", file=sys.stderr)
        return EXIT_FAIL
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:       # `./bee topic echo X | head`
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_OK


def _run(args) -> int:
    if args.cmd == "bag":
        return _bag_info(args.path)
    if args.cmd == "preflight":
        return _preflight(args)
    from bee_tools import ros_tools
    out = sys.stdout
    if args.cmd == "service" and args.verb == "call":
        srv, request = ros_tools.service_request(args.type, args.values)
    with ros_tools.Probe() as probe:
        if args.cmd == "topic" and args.verb == "list":
            for name, types in ros_tools.topic_list(probe, max_s=args.wait_s):
                out.write(f"{name} [{', '.join(types)}]\n")
            return EXIT_OK
        if args.cmd == "topic" and args.verb == "echo":
            count = 1 if args.once else args.count
            if count is not None and count < 1:
                raise ros_tools.ToolError("-n must be >= 1")
            return ros_tools.echo(probe, args.topic, count, args.full, args.timeout_s, out, args.field)
        if args.cmd == "topic" and args.verb == "info":
            return ros_tools.topic_info(probe, args.topic, args.timeout_s, out)
        if args.cmd == "service" and args.verb == "list":
            for name, types in ros_tools.service_list(probe, max_s=args.wait_s):
                out.write(f"{name} [{', '.join(types)}]\n")
            return EXIT_OK
        if args.cmd == "topic" and args.verb == "hz":
            return ros_tools.hz(probe, args.topic, args.window, args.duration, args.timeout_s, out)
        if args.cmd == "service" and args.verb == "call":
            return ros_tools.service_call(probe, args.name, args.type, srv, request, args.timeout_s, out)
    return EXIT_BAD_INPUT  # pragma: no cover - argparse requires a verb


def _bag_info(path: str) -> int:
    from bee_tools.bag_info import BagInfoError, format_info, inspect
    try:
        info = inspect(path)
    except BagInfoError as exc:
        print(f"./bee bag info: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(format_info(info))
    return EXIT_OK if info.ok else EXIT_FAIL


def _preflight(args) -> int:
    from bee_common import config as bee_config
    from bee_tools import preflight, ros_tools
    try:
        root = bee_config.config_root()
        config = Path(args.config) if args.config else bee_config.config_dir() / "preflight.yaml"
    except bee_config.ConfigNotFound as exc:
        raise ros_tools.ToolError(str(exc)) from None
    overrides = {}
    for item in args.set:
        if "=" not in item:
            raise ros_tools.ToolError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        overrides[k.removeprefix("preflight.")] = yaml.safe_load(v)
    try:
        params = preflight.load_params(config, overrides)
    except ValueError as exc:
        raise ros_tools.ToolError(str(exc)) from None
    with ros_tools.Probe("bee_preflight") as probe:
        m = ros_tools.measure(probe, params, root)
    rows = preflight.verdicts(m, params)
    print(preflight.format_table(rows))
    return EXIT_OK if all(r.ok for r in rows) else EXIT_FAIL


if __name__ == "__main__":
    raise SystemExit(main())
