"""The rclpy shells of ``./bee topic | service | preflight``: discovery, subscriptions, a service client.

Each command makes one short-lived node in its own context (Ctrl-C stays Python's
KeyboardInterrupt), waits for discovery with a deadline, and hands what it saw to the plain
cores (:mod:`bee_tools.msg_types`, :mod:`bee_tools.rate`, :mod:`bee_tools.preflight`).
Bad input raises :class:`ToolError` (exit 2), a graph that does not answer :class:`NoAnswer`
(exit 1); both carry a one-line message.
"""
from __future__ import annotations

import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import IO, Callable

from bee_tools import msg_types, preflight
from bee_tools.rate import RateWindow, format_stats


class ToolError(ValueError):
    """Bad input: unknown topic, service or type, bad YAML (exit 2)."""


class NoAnswer(RuntimeError):
    """The graph did not answer in time (exit 1)."""


class Probe:
    """One rclpy node in a context of its own, with an executor; use as a context manager."""

    def __init__(self, name: str = "bee_tool") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self.ctx = Context()
        rclpy.init(context=self.ctx, args=[], signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"{name}_{os.getpid()}", context=self.ctx,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin(self, timeout_s: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def spin_until(self, cond: Callable[[], object], timeout_s: float, step_s: float = 0.05):
        deadline = time.monotonic() + timeout_s
        while True:
            v = cond()
            if v or time.monotonic() >= deadline:
                return v
            self.spin(min(step_s, max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        import rclpy
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def __enter__(self) -> "Probe":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _own_topic(name: str) -> bool:
    return name in ("/rosout", "/parameter_events")


def _settled(probe: Probe, names_and_types, settle_s: float, max_s: float) -> list[tuple[str, list[str]]]:
    """``names_and_types()`` once it has not changed for ``settle_s`` (discovery has no "done"), at most
    ``max_s``; sorted (name, sorted types)."""
    last, since = None, time.monotonic()
    deadline = since + max_s
    while time.monotonic() < deadline:
        now = sorted((n, sorted(t)) for n, t in names_and_types())
        if now != last:
            last, since = now, time.monotonic()
        elif now and time.monotonic() - since >= settle_s:
            break
        probe.spin(0.05)
    return last or []


def topic_list(probe: Probe, settle_s: float = 0.5, max_s: float = 3.0) -> list[tuple[str, list[str]]]:
    """Topics and types on the domain; waits until the list has not changed for ``settle_s``
    (discovery has no "done"), at most ``max_s``."""
    return _settled(probe, lambda: probe.node.get_topic_names_and_types(), settle_s, max_s)


def topic_info(probe: Probe, topic: str, timeout_s: float, out: IO[str]) -> int:
    """``ros2 topic info -v``: type, then each publisher and subscriber with its QoS."""
    topic = topic if topic.startswith("/") else "/" + topic
    type_name = topic_type(probe, topic, timeout_s)

    def endpoints():
        pubs = probe.node.get_publishers_info_by_topic(topic)
        subs = [i for i in probe.node.get_subscriptions_info_by_topic(topic) if i.node_name != probe.node.get_name()]
        return pubs, subs
    # an endpoint can be discovered before its participant's node names: wait (bounded) for those
    probe.spin_until(lambda: all(i.node_name != "_NODE_NAME_UNKNOWN_" for ep in endpoints() for i in ep),
                     timeout_s)
    pubs, subs = endpoints()
    out.write(f"Type: {type_name}\nPublisher count: {len(pubs)}\nSubscription count: {len(subs)}\n")
    for kind, infos in (("Publisher", pubs), ("Subscription", subs)):
        for i in infos:
            q = i.qos_profile
            history = "" if q.history.name == "UNKNOWN" else f", history {q.history.name.lower()} {q.depth}"
            out.write(f"{kind}: {i.node_namespace.rstrip('/')}/{i.node_name}  reliability {q.reliability.name.lower()}, "
                      f"durability {q.durability.name.lower()}{history}\n")
    return 0


def service_list(probe: Probe, settle_s: float = 0.5, max_s: float = 3.0) -> list[tuple[str, list[str]]]:
    """Services and types (``ros2 service list -t``), without every node's parameter services."""
    hidden = ("/describe_parameters", "/get_parameters", "/get_parameter_types", "/list_parameters",
              "/set_parameters", "/set_parameters_atomically", "/get_type_description")
    return _settled(probe, lambda: [(n, t) for n, t in probe.node.get_service_names_and_types()
                                    if not n.endswith(hidden)], settle_s, max_s)


def topic_type(probe: Probe, topic: str, timeout_s: float) -> str:
    """The type of ``topic`` (published by someone); ToolError naming the known topics if none
    appears within ``timeout_s``."""
    if not topic.startswith("/"):
        topic = "/" + topic

    def found():
        for name, types in probe.node.get_topic_names_and_types():
            if name == topic and probe.node.get_publishers_info_by_topic(topic):
                return types[0]
        return None
    t = probe.spin_until(found, timeout_s)
    if not t:
        known = [n for n, _ in probe.node.get_topic_names_and_types() if not _own_topic(n)]
        raise ToolError(f"unknown topic {topic!r}: no publisher within {timeout_s:g} s "
                        f"(topics: {', '.join(sorted(known)) or 'none'})")
    return t


def matching_qos(probe, topic: str, depth: int = 100):
    """A subscription QoS every current publisher of ``topic`` can serve (as ros2 topic echo):
    reliable only if all are, transient local only if all are (latched topics replay).
    ``probe``: a Probe or an rclpy node."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    node = getattr(probe, "node", probe)
    pubs = node.get_publishers_info_by_topic(topic)
    reliable = bool(pubs) and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
    latched = bool(pubs) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
    return QoSProfile(depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _resolve_msg(type_name: str):
    try:
        return msg_types.resolve(type_name, "msg")
    except msg_types.MsgError as exc:
        raise ToolError(str(exc)) from None


def echo(probe: Probe, topic: str, count: int | None, full: bool, timeout_s: float, out: IO[str],
         field: str | None = None) -> int:
    """Print ``count`` messages (None: until Ctrl-C) of ``topic`` as YAML, '---' after each;
    ``field`` ('pose.position'): only that part of each message."""
    topic = topic if topic.startswith("/") else "/" + topic
    cls = _resolve_msg(topic_type(probe, topic, timeout_s))
    if field:
        try:
            msg_types.field_of(cls(), field)
        except msg_types.MsgError as exc:
            raise ToolError(str(exc)) from None
    got = [0]

    def on_msg(msg) -> None:
        if count is not None and got[0] >= count:
            return
        got[0] += 1
        out.write(msg_types.to_yaml(msg, full=full, field=field))
        out.write("---\n")
        out.flush()
    probe.node.create_subscription(cls, topic, on_msg, matching_qos(probe, topic))
    while count is None or got[0] < count:
        probe.spin(0.1)
    return 0


def hz(probe: Probe, topic: str, window: int, duration_s: float | None, timeout_s: float,
       out: IO[str], report_s: float = 1.0) -> int:
    """Print the rate of ``topic`` every ``report_s`` (receive times, as ros2 topic hz) until
    Ctrl-C or ``duration_s``; exit 1 if nothing arrived."""
    topic = topic if topic.startswith("/") else "/" + topic
    cls = _resolve_msg(topic_type(probe, topic, timeout_s))
    try:
        rates = RateWindow(window)
    except ValueError as exc:
        raise ToolError(f"--window: {exc}") from None
    probe.node.create_subscription(cls, topic, lambda _m: rates.add(time.monotonic()),
                                   matching_qos(probe, topic, depth=1000), raw=True)
    start = time.monotonic()
    next_report, last_count = start + report_s, 0
    while duration_s is None or time.monotonic() - start < duration_s:
        probe.spin(0.02)
        if time.monotonic() >= next_report:
            next_report += report_s
            out.write((format_stats(rates.stats()) if rates.count > last_count else "no new messages") + "\n")
            out.flush()
            last_count = rates.count
    return 0 if rates.count >= 2 else 1


def service_request(type_name: str, values_yaml: str):
    """(service class, filled request) for ``service call``; ToolError for an unknown type or bad YAML.
    Needs no graph, so bad input is refused before any discovery."""
    try:
        srv = msg_types.resolve(type_name, "srv")
        return srv, msg_types.fill(srv.Request(), msg_types.parse_yaml_mapping(values_yaml, "request"))
    except msg_types.MsgError as exc:
        raise ToolError(str(exc)) from None


def service_call(probe: Probe, name: str, type_name: str, srv, request, timeout_s: float,
                 out: IO[str]) -> int:
    """``ros2 service call NAME TYPE 'YAML'``: wait for the server, call, print request and response."""
    name = name if name.startswith("/") else "/" + name
    client = probe.node.create_client(srv, name)
    if not probe.spin_until(client.service_is_ready, timeout_s):
        served = [f"{n} [{t[0]}]" for n, t in probe.node.get_service_names_and_types()
                  if not n.rsplit("/", 1)[-1].endswith(("parameters", "parameter_types", "type_description"))]
        types_of = dict(probe.node.get_service_names_and_types())
        pkg, kind, typ = msg_types.split_type_name(type_name, "srv")
        if name in types_of and f"{pkg}/{kind}/{typ}" not in types_of[name]:
            raise ToolError(f"service {name!r} has type {types_of[name][0]}, not {type_name}")
        raise NoAnswer(f"service {name!r} not available within {timeout_s:g} s "
                       f"(services: {', '.join(sorted(served)) or 'none'})")
    out.write("request:\n" + _indent(msg_types.to_yaml(request, full=True)))
    out.flush()
    future = client.call_async(request)
    if not probe.spin_until(future.done, timeout_s):
        raise NoAnswer(f"service {name!r} did not answer within {timeout_s:g} s")
    out.write("response:\n" + _indent(msg_types.to_yaml(future.result(), full=True)))
    out.flush()
    return 0


def _indent(text: str) -> str:
    return "".join("  " + line + "\n" for line in text.splitlines())


def measure(probe: Probe, p: preflight.PreflightParams, root: Path) -> preflight.Measurements:
    """Listen ``p.listen_s`` to the graph: mocap poses, the controller's /diagnostics, the drive,
    the mapper's watchdog parameters; plus the free space below the records root."""
    from bee_msgs.msg import DriveSignal
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    m = preflight.Measurements(listen_s=p.listen_s)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)  # any publisher serves it
    rates = RateWindow(100000)
    last_stamp_ns = [None]

    def on_pose(msg) -> None:
        rates.add(time.monotonic())
        last_stamp_ns[0] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.name == p.controller_node:
                m.controller_seen = True
                values = {kv.key: kv.value for kv in st.values}
                if "sample_rate_hz" in values:      # samples of the 10 kHz law computed per second
                    try:
                        m.controller_rate_hz = float(values["sample_rate_hz"])
                    except ValueError:
                        pass

    drive_extremes = [math.inf, -math.inf]

    def on_drive(msg) -> None:
        m.drive_count += 1
        volts = list(msg.voltage_left_v) + list(msg.voltage_right_v)
        if volts:
            drive_extremes[0] = min(drive_extremes[0], min(volts))
            drive_extremes[1] = max(drive_extremes[1], max(volts))
        if msg.limit_flags & DriveSignal.WATCHDOG:
            m.drive_watchdog_blocks += 1

    probe.node.create_subscription(PoseStamped, p.mocap_topic, on_pose, qos)
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)   # reliable, as published
    probe.node.create_subscription(DriveSignal, p.drive_topic, on_drive, qos)
    client = probe.node.create_client(GetParameters, f"/{p.mapper_node.lstrip('/')}/get_parameters")
    future = None
    start = time.monotonic()
    while time.monotonic() - start < p.listen_s or (future is not None and not future.done()
                                                    and time.monotonic() - start < 2 * p.listen_s):
        if future is None and client.service_is_ready():
            future = client.call_async(GetParameters.Request(
                names=["node.realtime", "node.watchdog_timeout_s", "mapper.v_mid_v"]))
        probe.spin(0.02)
    m.listen_s = time.monotonic() - start
    if future is not None and future.done() and future.result() is not None:
        values = future.result().values
        if len(values) == 3 and values[0].type == ParameterType.PARAMETER_BOOL:
            m.mapper_realtime = bool(values[0].bool_value)
            if values[1].type == ParameterType.PARAMETER_DOUBLE:
                m.mapper_watchdog_timeout_s = float(values[1].double_value)
            if values[2].type == ParameterType.PARAMETER_DOUBLE:
                m.drive_zero_v = float(values[2].double_value)
    if m.drive_count and drive_extremes[0] <= drive_extremes[1]:
        m.drive_min_v, m.drive_max_v = drive_extremes
    m.mocap_count = rates.count
    m.mocap_rate = rates.stats()
    if last_stamp_ns[0] is not None:
        m.mocap_stale_s = (time.time_ns() - last_stamp_ns[0]) * 1e-9
    records = Path(p.records_root)
    records = records if records.is_absolute() else root / records
    m.records_path = str(p.records_root)
    try:
        m.free_bytes = shutil.disk_usage(preflight.existing_parent(records)).free
    except OSError:
        m.free_bytes = None
    return m


def stderr_line(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
