"""Foxglove bridge: serves the graph's topics to Foxglove over its WebSocket protocol (watch a flight live).

Uses the ``foxglove-sdk`` package's WebSocket server (``foxglove.websocket.v1``). Every selected
topic becomes one channel with message encoding ``cdr`` and its full ``ros2msg`` schema (the same
text the recorder writes into MCAP files, :mod:`bee_record.msg_definitions`), so Foxglove decodes the
raw DDS bytes itself; nothing is deserialised here. Topics are found by discovery
(``bridge.topics`` empty = all of them, re-checked every ``bridge.discovery_period_s``), each
subscribed with a QoS its publishers serve (latched topics replay). ``bridge.max_rate_hz`` caps
what goes to clients per topic (the 10 kHz drive blocks would swamp a browser; recorded flights
keep every sample). Open ``ws://<host>:<port>`` in Foxglove (Open connection -> Foxglove WebSocket)
and load ``config/foxglove_layout.json``.

Off by default in the graphs (``enabled: false``): ``./bee up hardware.yaml --enable foxglove_bridge``.
"""
from __future__ import annotations

import dataclasses
import time

from bee_common.node_support import Diagnostics, Group, declare_group, reject_unknown_parameters, run_node
from bee_common.schema import param

try:
    from rclpy.node import Node
except ImportError:  # pragma: no cover - plain-core use without ROS
    Node = object


@dataclasses.dataclass(frozen=True)
class BridgeParams:
    host: str = param("127.0.0.1", doc="address to listen on (0.0.0.0: every interface, e.g. a lab laptop)")
    port: int = param(8765, 0, 65535, "", "WebSocket port (Foxglove's default 8765; 0 = any free port, logged)")
    topics: str = param("", doc="comma-separated topics to serve; empty = every topic on the graph")
    exclude: str = param("/rosout,/parameter_events", doc="comma-separated topics never served")
    max_rate_hz: float = param(200.0, 0.0, 1e5, "Hz", "per topic, at most this many messages per second "
                                                      "to clients (0 = every message)")
    discovery_period_s: float = param(1.0, 0.05, 60.0, "s", "look for new topics this often")


def topic_set(text: str) -> set[str]:
    """'a, /b' -> {'/a', '/b'}."""
    return {t if t.startswith("/") else "/" + t for t in (x.strip() for x in text.split(",")) if t}


def select_topics(available: dict[str, list[str]], wanted: set[str], exclude: set[str],
                  served: set[str]) -> list[tuple[str, str]]:
    """(topic, type) pairs to start serving: on the graph, wanted (or all when ``wanted`` is empty),
    not excluded, not served yet, with exactly one type (a topic with two types is ambiguous)."""
    out = []
    for name, types in sorted(available.items()):
        if name in served or name in exclude or (wanted and name not in wanted) or len(types) != 1:
            continue
        out.append((name, types[0]))
    return out


class Throttle:
    """At most ``rate_hz`` messages per second (0 = no limit); time passed in [ns]."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = int(1e9 / rate_hz) if rate_hz > 0 else 0
        self._next_ns: int | None = None

    def allow(self, now_ns: int) -> bool:
        if self.period_ns == 0:
            return True
        if self._next_ns is not None and now_ns < self._next_ns:
            return False
        self._next_ns = now_ns + self.period_ns
        return True


class FoxgloveBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("foxglove_bridge")
        import foxglove
        self.p = declare_group(self, "bridge.", BridgeParams)
        reject_unknown_parameters(self)
        self._fox = foxglove
        self._ctx = foxglove.Context()
        self.server = foxglove.start_server(name="beeflight", host=self.p.host, port=self.p.port,
                                            context=self._ctx)
        self.get_logger().info(f"foxglove: serving ws://{self.p.host}:{self.server.port} "
                               f"(Foxglove -> Open connection -> Foxglove WebSocket)")
        self._wanted, self._exclude = topic_set(self.p.topics), topic_set(self.p.exclude)
        self._channels: dict[str, object] = {}
        self._subs = []
        self.stats = {"channels": 0, "forwarded_total": 0, "throttled_total": 0, "schema_errors": 0}
        self._bad_types: set[str] = set()
        self.create_timer(self.p.discovery_period_s, self._discover)
        self.diag = Diagnostics(self, "foxglove_bridge", lambda: dict(self.stats, port=self.server.port))
        self._discover()

    def _discover(self) -> None:
        from bee_record import msg_definitions
        from bee_tools.ros_tools import matching_qos
        from rclpy.qos import QoSProfile
        available = {n: t for n, t in self.get_topic_names_and_types() if self.get_publishers_info_by_topic(n)}
        for topic, type_name in select_topics(available, self._wanted, self._exclude, set(self._channels)):
            if type_name in self._bad_types:
                continue
            try:
                definition = msg_definitions.message_definition(type_name)
                cls = _import_type(type_name)
            except (ValueError, ImportError, AttributeError) as exc:
                self._bad_types.add(type_name)
                self.stats["schema_errors"] += 1
                self.get_logger().warning(f"not serving {topic}: {exc}")
                continue
            channel = self._fox.Channel(topic, message_encoding="cdr", context=self._ctx,
                                        schema=self._fox.Schema(name=type_name, encoding="ros2msg",
                                                                data=definition.text.encode("utf-8")))
            self._channels[topic] = channel
            qos = matching_qos(self, topic, depth=10)
            throttle = Throttle(self.p.max_rate_hz)
            self._subs.append(self.create_subscription(cls, topic, self._forwarder(channel, throttle),
                                                       QoSProfile(depth=qos.depth, reliability=qos.reliability,
                                                                  durability=qos.durability), raw=True))
            self.stats["channels"] = len(self._channels)
            self.get_logger().info(f"serving {topic} [{type_name}]")

    def _forwarder(self, channel, throttle: Throttle):
        stats = self.stats

        def forward(data: bytes) -> None:
            now = time.time_ns()
            if not throttle.allow(now):
                stats["throttled_total"] += 1
                return
            channel.log(data, log_time=now)
            stats["forwarded_total"] += 1
        return forward

    def close(self) -> None:
        self.server.stop()


def _import_type(type_name: str):
    from bee_tools import msg_types
    return msg_types.resolve(type_name)


DESCRIPTION = __doc__.split("\n\n")[0]
GROUPS = [Group("bridge.", BridgeParams, "Foxglove WebSocket bridge")]


def main(args=None) -> int:
    return run_node(FoxgloveBridgeNode, DESCRIPTION, GROUPS, args)


if __name__ == "__main__":
    raise SystemExit(main())
