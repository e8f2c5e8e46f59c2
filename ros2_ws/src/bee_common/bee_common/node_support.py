"""The thin ROS shell shared by every beeflight node: parameters, diagnostics, main().

* :func:`declare_group` declares every field of a core's parameter dataclass
  (:mod:`bee_common.schema`) as a typed ROS parameter with description and range, and
  builds the dataclass from the values; a bad value raises :class:`ParameterError`
  naming the parameter and the allowed range.
* :func:`reject_unknown_parameters` refuses keys of the parameter file that no
  declaration claims (a typo must not be silently ignored).
* :func:`run_node` is the Jazzy ``main()``: init, build, spin, clean shutdown, with
  ``--help`` printing the node's parameters and a parameter error exiting with code 2.
"""
from __future__ import annotations

import dataclasses
import gc
import math
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable, Sequence

from bee_common import schema

EXIT_PARAMETER_ERROR = 2


class ParameterError(ValueError):
    """A node parameter is missing, unknown, mistyped or out of range."""


@dataclasses.dataclass(frozen=True)
class Group:
    """A parameter group: every field of ``cls`` is declared as ``prefix + field``."""
    prefix: str
    cls: type
    title: str = ""


def _descriptor(name: str, f: dataclasses.Field):
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    ParameterType)
    md = schema.field_info(f)
    d = f.default
    if isinstance(d, bool):
        ptype = ParameterType.PARAMETER_BOOL
    elif isinstance(d, int):
        ptype = ParameterType.PARAMETER_INTEGER
    elif isinstance(d, float):
        ptype = ParameterType.PARAMETER_DOUBLE
    elif isinstance(d, str):
        ptype = ParameterType.PARAMETER_STRING
    elif isinstance(d, tuple):
        ptype = ParameterType.PARAMETER_DOUBLE_ARRAY
    else:  # pragma: no cover - schema.param only allows the types above
        raise TypeError(f"{name}: unsupported parameter type {type(d).__name__}")
    unit = f" [{md['unit']}]" if md["unit"] else ""
    desc = ParameterDescriptor(
        name=name, type=ptype, read_only=bool(md["read_only"]),
        description=f"{md['doc']}{unit}", additional_constraints=f"range {schema.describe_range(f)}")
    lo, hi = md["lo"], md["hi"]
    if ptype == ParameterType.PARAMETER_DOUBLE and (lo is not None or hi is not None):
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(-math.inf if lo is None else lo),
            to_value=float(math.inf if hi is None else hi), step=0.0)]
    elif ptype == ParameterType.PARAMETER_INTEGER and (lo is not None or hi is not None):
        desc.integer_range = [IntegerRange(
            from_value=int(-(2 ** 63) if lo is None else lo),
            to_value=int(2 ** 63 - 1 if hi is None else hi), step=1)]
    return ptype, desc


def declare_group(node, prefix: str, cls: type) -> Any:
    """Declare all fields of ``cls`` as ROS parameters ``prefix + name``; return the instance."""
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.parameter import Parameter
    values = {}
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        _ptype, desc = _descriptor(name, f)
        default = list(f.default) if isinstance(f.default, tuple) else f.default
        try:
            p = node.declare_parameter(name, default, desc)
        except (InvalidParameterValueException, InvalidParameterTypeException, TypeError) as exc:
            override = node._parameter_overrides.get(name)  # noqa: SLF001 - rclpy has no public getter
            given = override.value if override is not None else "?"
            raise ParameterError(
                f"{node.get_name()}: parameter '{name}' = {given!r} refused: expected "
                f"{type(f.default).__name__} in {schema.describe_range(f)}"
                f"{(' ' + schema.field_info(f)['unit']) if schema.field_info(f)['unit'] else ''} "
                f"({exc})") from None
        v = p.value
        if p.type_ == Parameter.Type.INTEGER and isinstance(f.default, float):
            v = float(v)
        values[f.name] = v
    try:
        return schema.from_mapping(cls, values, prefix=prefix)
    except ValueError as exc:
        raise ParameterError(f"{node.get_name()}: {exc}") from None


def declare_groups(node, groups: Iterable[Group]) -> dict[str, Any]:
    """Declare several groups; returns {prefix-without-dot: instance}."""
    return {g.prefix.rstrip("."): declare_group(node, g.prefix, g.cls) for g in groups}


def reject_unknown_parameters(node) -> None:
    """Raise ParameterError if the parameter files/overrides hold keys nobody declared."""
    declared = set(node._parameters)  # noqa: SLF001
    unknown = sorted(k for k in node._parameter_overrides  # noqa: SLF001
                     if k not in declared and not k.startswith("qos_overrides."))
    renamed = schema.renamed_message(unknown)
    if renamed:
        raise ParameterError(f"{node.get_name()}: {renamed}")
    if unknown:
        raise ParameterError(
            f"{node.get_name()}: unknown parameter(s) {', '.join(repr(u) for u in unknown)} "
            f"(check the spelling in the parameter file; `--help` lists the known ones)")


def format_help(description: str, groups: Sequence[Group]) -> str:
    lines = [description.strip(), "", "Parameters (name, type, default, range, unit: description):"]
    for g in groups:
        if g.title:
            lines.append(f"  # {g.title}")
        for f in dataclasses.fields(g.cls):
            md = schema.field_info(f)
            unit = f" {md['unit']}" if md["unit"] else ""
            lines.append(f"  {g.prefix}{f.name} ({type(f.default).__name__}, default {f.default!r}, "
                         f"range {schema.describe_range(f)}{unit}): {md['doc']}")
    lines += ["", "Usage: <exe> [--ros-args --params-file FILE -p name:=value ...]"]
    return "\n".join(lines)


SPIN_PERIOD_S = 0.1   # longest a node's main loop stays in the executor without looking at signals


def events_executor_selected() -> bool:
    """True when :func:`make_executor` gives the EventsExecutor. Under it (rclpy 7.1) a subscription
    callback must take the message alone: a callback that also takes the message info crashes the
    executor (``SystemError: null argument to internal routine``)."""
    import os
    return os.environ.get("BEE_EXECUTOR", "events") != "single"


def make_executor():
    """The executor every node spins: rclpy's EventsExecutor (``BEE_EXECUTOR=single``: the
    SingleThreadedExecutor, for comparisons).

    The EventsExecutor dispatches each message from its event queue instead of rebuilding a wait set
    per message: measured in the lockstep graph (docs/performance.md) it roughly halves the CPU per
    delivery. Its ``spin()`` (rclpy 7.1) never returns control to Python while it waits: timers, service
    requests and SIGINT/SIGTERM then go unhandled. :func:`spin` therefore spins it with
    ``spin_once(timeout)``, under which services, timers and signals all work (tested in
    tests/integration/test_executor.py).
    """
    if not events_executor_selected():
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


def spin(executor, period_s: float = SPIN_PERIOD_S) -> None:
    """Spin until the context shuts down (rclpy's SIGINT/SIGTERM handler shuts it down). The loop
    returns to Python at least every ``period_s``, so a signal is acted on within that time."""
    import rclpy
    while rclpy.ok(context=executor.context):
        executor.spin_once(timeout_sec=period_s)


def run_node(factory: Callable[[], Any], description: str, groups: Sequence[Group],
             args: list[str] | None = None, executor_factory: Callable[[], Any] = make_executor) -> int:
    """Jazzy main(): ``--help``, init, build the node, spin, shut down cleanly; returns the exit code."""
    argv = list(sys.argv if args is None else args)
    user_args = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in user_args or "--help" in user_args:
        print(format_help(description, groups))
        return 0
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from bee_common import jit
    # compile (or load from the cache) the kernels of every core this node imported, before any
    # timer or real-time loop runs: compilation never happens inside a loop
    warmed = jit.warm_up()
    rclpy.init(args=argv)
    node = None
    code = 0
    try:
        node = factory()
        warmed += jit.warm_up(again=False)   # the kernels of modules the node imported while it was built
        # everything built so far (modules, numba, rclpy, the node) lives as long as the process: move it out
        # of the cyclic collector's reach, so a full collection during a flight scans only what the flight
        # allocated (with ~10^6 start-up objects one took 10-30 ms of a real-time loop's time)
        gc.collect()
        gc.freeze()
        jit.report_late_compiles(node.get_logger().warning)
        if warmed:
            node.get_logger().info("compiled kernels ready: " + ", ".join(f"{n} {s:.2f} s" for n, s in warmed))
        executor = executor_factory()
        executor.add_node(node)
        spin(executor)
    except ParameterError as exc:
        print(f"[ERROR] {exc}", file=sys.stderr, flush=True)
        code = EXIT_PARAMETER_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # a take interrupted by the shutdown (rclpy: "Unable to convert call argument '0' to Python object",
        # seen at the end of real-time runs): not an error once Ctrl-C has shut the context down
        if rclpy.ok():
            raise
    finally:
        # a second Ctrl-C, or the graph runner's SIGINT/SIGTERM to the process group, must not cut the close
        # short: a recorder hit inside its final fsync left a record without metadata.yaml. SIGKILL still works.
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


class RateStats:
    """Loop-rate statistics for /diagnostics: achieved rate, deadline misses, period jitter."""

    def __init__(self, nominal_period_s: float, miss_threshold_s: float) -> None:
        self.nominal_period_s = nominal_period_s
        self.miss_threshold_s = miss_threshold_s
        self._last = None
        self.count = 0
        self.misses = 0
        self._periods: list[float] = []

    def tick(self, now_s: float | None = None) -> None:
        now_s = time.perf_counter() if now_s is None else now_s
        if self._last is not None:
            p = now_s - self._last
            self._periods.append(p)
            if p > self.miss_threshold_s:
                self.misses += 1
        self._last = now_s
        self.count += 1

    def drain(self) -> dict[str, float]:
        """Statistics since the last drain (rate, jitter percentiles) plus cumulative counts."""
        ps = sorted(self._periods)
        self._periods = []
        out = {"ticks_total": float(self.count), "deadline_misses_total": float(self.misses)}
        if ps:
            mean = sum(ps) / len(ps)
            out.update(rate_hz=1.0 / mean if mean > 0 else 0.0,
                       period_p50_us=ps[len(ps) // 2] * 1e6,
                       period_p99_us=ps[min(len(ps) - 1, int(0.99 * len(ps)))] * 1e6,
                       period_max_us=ps[-1] * 1e6)
        return out


class Diagnostics:
    """Publishes one DiagnosticStatus on /diagnostics every ``period_s`` of wall time, stamped on the system
    (wall) clock in every node, sim-time or not (the period is wall time; one clock for all diagnostics)."""

    def __init__(self, node, name: str, values: Callable[[], dict[str, Any]],
                 period_s: float = 1.0, level: Callable[[], tuple[int, str]] | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType
        self._node = node
        self._name = name
        self._values = values
        self._level = level
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._timer = node.create_timer(period_s, self.publish,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._stamp_clock = Clock(clock_type=ClockType.SYSTEM_TIME)

    def publish(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        level, message = self._level() if self._level else (0, "ok")
        st = DiagnosticStatus(level=bytes([level]), name=self._name, message=message,
                              hardware_id=self._node.get_fully_qualified_name())
        st.values = [KeyValue(key=str(k), value=(f"{v:.6g}" if isinstance(v, float) else str(v)))
                     for k, v in self._values().items()]
        arr = DiagnosticArray()
        arr.header.stamp = self._stamp_clock.now().to_msg()
        arr.status = [st]
        self._pub.publish(arr)


def duplicate_node_names(node) -> list[str]:
    """Fully qualified node names that the graph this node sees lists more than once (two graphs on
    one ROS domain would answer each other's messages)."""
    names = [(ns.rstrip("/") + "/" + n) for n, ns in node.get_node_names_and_namespaces()]
    return sorted({x for x in names if names.count(x) > 1})


def consumer_missing(node, topic: str, consumer_publishes: str) -> str:
    """'' when the graph this node sees has a subscriber of ``topic`` that also publishes
    ``consumer_publishes`` (the next stage of the lockstep chain, whatever it is named); else why not.
    :func:`discovery_pending` only waits for peers already discovered: a stage not yet seen at all
    (the emulator behind the recorder, both subscribing to the ticks) would pass it."""
    subs = {(i.node_namespace, i.node_name) for i in node.get_subscriptions_info_by_topic(topic)}
    pubs = {(i.node_namespace, i.node_name) for i in node.get_publishers_info_by_topic(consumer_publishes)}
    if subs & pubs:
        return ""
    return f"{topic} (its consumer, the publisher of {consumer_publishes}, not discovered yet)"


def discovery_pending(node, publishers: Sequence[Any] = (), subscriptions: Sequence[Any] = ()) -> list[str]:
    """Endpoints of ``node`` that have not yet matched every QoS-compatible peer the graph shows:
    'topic (matched m of n ...)' for each. What another process sees of discovery says nothing
    about this node's own matching, and a reliable volatile writer drops what it publishes before
    a reader has matched; nodes refuse to start flights or records while this is not empty."""
    from rclpy.qos import QoSCompatibility, qos_check_compatible

    def compatible(pub_qos, sub_qos) -> bool:
        return qos_check_compatible(pub_qos, sub_qos)[0] != QoSCompatibility.ERROR
    rows = [(p.topic_name, p.get_subscription_count(), "subscribers",
             sum(compatible(p.qos_profile, i.qos_profile) for i in node.get_subscriptions_info_by_topic(p.topic_name)))
            for p in publishers]
    rows += [(s.topic_name, s.get_publisher_count(), "publishers",
              sum(compatible(i.qos_profile, s.qos_profile) for i in node.get_publishers_info_by_topic(s.topic_name)))
             for s in subscriptions]
    return [f"{topic} (matched {matched} of {known} {kind})" for topic, matched, kind, known in rows if matched < known]

