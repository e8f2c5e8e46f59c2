"""Small conversions between ROS messages and the cores' plain tuples (no per-sample numpy)."""
from __future__ import annotations



def time_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_time(ns: int, msg_type=None):
    """Integer nanoseconds -> builtin_interfaces/Time."""
    if msg_type is None:
        from builtin_interfaces.msg import Time as msg_type
    return msg_type(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def s_to_ns(t_s: float) -> int:
    """Seconds (float) -> nanoseconds, rounded to the nearest nanosecond."""
    return int(round(t_s * 1e9))


def ns_to_s(ns: int) -> float:
    return ns * 1e-9


def set_point(p, xyz) -> None:
    p.x, p.y, p.z = float(xyz[0]), float(xyz[1]), float(xyz[2])


def set_quat(q, xyzw) -> None:
    q.x, q.y, q.z, q.w = float(xyzw[0]), float(xyzw[1]), float(xyzw[2]), float(xyzw[3])
