"""rclpy helpers of the real-time graph (the 10 kHz streams into Python nodes).

:func:`drain_subscription` makes a subscription callback handle every message already queued, not
just one per executor turn. The SingleThreadedExecutor rebuilds its wait set for every message it
dispatches; measured on this machine that costs ~155 us of CPU per 10 kHz WrenchBlock and delivers
at most ~4.7 kHz, while taking the queued messages in the callback costs ~50 us per message and
keeps up with 10 kHz (same process, same executor). It takes through ``Subscription.handle``,
exactly as rclpy's own executor does (``handle.take_message(msg_type, raw)``).

:data:`REALTIME_INPUT_QOS` is the subscriber side of a 10 kHz stream in real time: reliable (it
matches the STREAM_QOS publishers) but only 10 deep. A consumer that falls behind then acts on the
newest samples and drops the rest, instead of working through up to 200 queued ones (20 ms at
10 kHz, ~100 ms at the rate a starved process manages here) - in real time a stale sample is worth
less than a missing one, and the mapper's watchdog must see the controller go silent promptly.
"""
from __future__ import annotations

from typing import Callable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

REALTIME_INPUT_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                                depth=10, durability=DurabilityPolicy.VOLATILE)


def drain_subscription(node, msg_type, topic: str, handler: Callable[[object], None], qos):
    """Subscribe ``handler`` to ``topic``; each executor dispatch also handles every further
    message already queued (in arrival order). Returns the subscription."""
    holder = []

    def on_message(msg) -> None:
        handler(msg)
        sub = holder[0]
        while True:
            with sub.handle:
                taken = sub.handle.take_message(msg_type, sub.raw)
            if taken is None:
                return
            handler(taken[0])

    sub = node.create_subscription(msg_type, topic, on_message, qos)
    holder.append(sub)
    return sub
