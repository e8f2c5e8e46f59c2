"""Motion-capture bridge core: libmotioncapture frames -> capture-stamped poses (plain Python, no rclpy).

What the PyPI binding ``motioncapture`` 1.1 offers (inspected, not assumed):

* ``motioncapture.connect(type, cfg: dict[str, str]) -> MotionCapture``.  It holds the GIL while it
  runs, and VICON's connect loops ``while not connected: Connect(host)`` forever (OptiTrack waits
  too): a worker thread cannot bound it (the thread waiting for it never gets the GIL back), so the
  reader runs in a child process (:class:`ReaderProcess`) that is killed at the deadline.
* ``MotionCapture.waitForNextFrame()`` releases the GIL; VICON's spins on ``GetFrame()`` for ever
  when the server goes away, so a silent stream is also ended by killing the child.
* ``MotionCapture.rigidBodies`` -> ``dict[name, RigidBody]``, rebuilt per frame; VICON leaves out
  occluded subjects (a missing subject = occluded).  No frame timestamp and no latency.
* ``RigidBody.position``: numpy float32 (3,), metres (VICON's millimetres are divided by 1000 in the
  library); ``RigidBody.rotation``: a ``Quaternion`` with read-only float properties ``w, x, y, z``
  (Eigen; VICON's x, y, z, w is reordered there).  Not normalised (the mock passes its input on).
* ``mock``: cfg ``rigid_bodies = "name(x,y,z,qw,qx,qy,qz);name2(...)"`` (``;``-separated; parsing
  silently stops at the first malformed entry, so :func:`parse_mock_bodies` checks it first) and
  ``frequency`` (int Hz, default 100; each frame sleeps int(1000/frequency) ms).
* Ports: vicon and vrpn take ``hostname = "host:port"`` (defaults 801, 3883), qualisys cfg ``port``
  (22222), optitrack cfg ``port_command`` (1510).

Published pose, as the mocap emulator: stamp = capture time = arrival - ``system_latency_s``
(arrival taken in the reader right after ``waitForNextFrame`` returns, system clock), position in
metres, quaternion xyzw = (rotation.x, .y, .z, .w), normalised and kept in the hemisphere of the
previous one (the first after a (re)connect with w >= 0).  Time is injected everywhere except in the
reader child (:func:`reader_main`), which is the clock edge.
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import os
import re
import select
import signal
import struct
import subprocess
import sys
import time
from typing import Callable, Protocol, Sequence

from bee_common.schema import param

MOCAP_TYPES = ("vicon", "optitrack", "qualisys", "vrpn", "mock")
DEFAULT_PORTS = {"vicon": 801, "optitrack": 1510, "qualisys": 22222, "vrpn": 3883}
_MOCK_BODY = re.compile(r"^\s*([^(;]+?)\s*\(([^()]*)\)\s*$")


@dataclasses.dataclass(frozen=True)
class BridgeParams:
    """Bridge configuration (``bridge.*`` parameters of mocap_bridge_node).  E estimate."""

    type: str = param("vicon", doc="mocap system: vicon | optitrack | qualisys | vrpn | mock")
    hostname: str = param("localhost", doc="mocap server host name or IP (unused by mock)")
    port: int = param(0, 0, 65535, "", "server port; 0 = the library default (vicon 801, optitrack 1510, "
                                        "qualisys 22222, vrpn 3883)")
    subject: str = param("bee", doc="rigid body (VICON subject) to publish")
    frame_id: str = param("world", doc="frame id of the published poses (mocap world frame)")
    system_latency_s: float = param(2.0e-3, 0.0, 0.5, "s",
                                    "camera capture -> arrival at this host; stamp = arrival - this "
                                    "(E: 2 ms, as the emulator; VICON Tracker reports it)")
    rate_min_hz: float = param(450.0, 0.0, 1e4, "Hz", "pose rate band, lower edge (P: 500 Hz VICON, sec. 5.1)")
    rate_max_hz: float = param(550.0, 0.0, 1e4, "Hz", "pose rate band, upper edge")
    stats_window_s: float = param(1.0, 0.05, 60.0, "s", "window of the rate statistics")
    stale_warn_s: float = param(0.02, 1e-3, 10.0, "s", "no pose for this long -> diagnostics WARN")
    frame_timeout_s: float = param(0.5, 0.01, 60.0, "s", "no frame at all for this long -> reconnect")
    connect_timeout_s: float = param(5.0, 0.1, 120.0, "s", "bounded connect: first frame within this")
    backoff_initial_s: float = param(0.5, 0.0, 60.0, "s", "first reconnect delay (doubles per failure)")
    backoff_max_s: float = param(10.0, 0.0, 600.0, "s", "cap of the reconnect delay")
    rigid_bodies: str = param("", doc="mock only: 'name(x,y,z,qw,qx,qy,qz);...' (m, unit quaternion wxyz)")
    mock_frequency_hz: int = param(100, 1, 1000, "Hz", "mock only: frame rate (library sleeps int(1000/f) ms)")

    def validate(self) -> None:
        if self.type not in MOCAP_TYPES:
            raise ValueError(f"parameter 'type' = {self.type!r} is not one of {', '.join(MOCAP_TYPES)}")
        if not self.subject:
            raise ValueError("parameter 'subject' must not be empty")
        if self.type != "mock" and not self.hostname:
            raise ValueError("parameter 'hostname' must not be empty")
        if self.type != "mock" and ":" in self.hostname:
            raise ValueError(f"parameter 'hostname' = {self.hostname!r}: give the port in 'port'")
        if self.rate_min_hz > self.rate_max_hz:
            raise ValueError(f"parameter 'rate_min_hz' = {self.rate_min_hz} exceeds 'rate_max_hz' = "
                             f"{self.rate_max_hz}")
        if self.backoff_initial_s > self.backoff_max_s:
            raise ValueError(f"parameter 'backoff_initial_s' = {self.backoff_initial_s} exceeds "
                             f"'backoff_max_s' = {self.backoff_max_s}")
        if self.type == "mock":
            parse_mock_bodies(self.rigid_bodies)


def parse_mock_bodies(spec: str) -> dict[str, tuple[float, ...]]:
    """Check the mock's ``rigid_bodies`` string; returns {name: (x, y, z, qw, qx, qy, qz)}."""
    out: dict[str, tuple[float, ...]] = {}
    for entry in (e for e in spec.split(";") if e.strip()):
        m = _MOCK_BODY.match(entry)
        nums = m.group(2).split(",") if m else []
        try:
            vals = tuple(float(v) for v in nums)
        except ValueError:
            vals = ()
        if not m or len(vals) != 7 or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"parameter 'rigid_bodies': entry {entry.strip()!r} is not "
                             f"name(x,y,z,qw,qx,qy,qz)")
        out[m.group(1)] = vals
    return out


def server_address(p: BridgeParams) -> str:
    """``host:port`` of the server as used, default port filled in (for messages)."""
    if p.type == "mock":
        return "mock"
    return f"{p.hostname}:{p.port or DEFAULT_PORTS[p.type]}"


def describe_server(p: BridgeParams) -> str:
    """'vicon server at host:port' (or 'mock backend'), for messages."""
    return "mock backend" if p.type == "mock" else f"{p.type} server at {server_address(p)}"


def library_config(p: BridgeParams) -> tuple[str, dict[str, str]]:
    """Arguments of ``motioncapture.connect(type, cfg)`` for these parameters."""
    if p.type == "mock":
        return "mock", {"rigid_bodies": ";".join(e.strip() for e in p.rigid_bodies.split(";") if e.strip()),
                        "frequency": str(p.mock_frequency_hz)}
    if p.type in ("vicon", "vrpn"):
        return p.type, {"hostname": server_address(p)}
    if p.type == "qualisys":
        return p.type, {"hostname": p.hostname, "port": str(p.port or DEFAULT_PORTS["qualisys"])}
    return p.type, {"hostname": p.hostname, "port_command": str(p.port or DEFAULT_PORTS["optitrack"])}


def rigid_body_pose(rb) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """A library ``RigidBody`` -> (position_m (x, y, z), quaternion (x, y, z, w)), raw floats."""
    pos = rb.position
    q = rb.rotation
    return (float(pos[0]), float(pos[1]), float(pos[2])), (float(q.x), float(q.y), float(q.z), float(q.w))


def normalised_quat(q: Sequence[float]) -> tuple[float, float, float, float] | None:
    """Unit quaternion (xyzw) or None when the input is not finite or has norm < 1e-6."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not math.isfinite(n) or n < 1e-6:
        return None
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


class QuatContinuity:
    """Keeps successive quaternions in one hemisphere (q . q_prev >= 0); the first with w >= 0."""

    def __init__(self) -> None:
        self._prev: tuple[float, float, float, float] | None = None

    def reset(self) -> None:
        self._prev = None

    def apply(self, q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        ref = self._prev
        flip = (q[3] < 0.0) if ref is None else (q[0] * ref[0] + q[1] * ref[1] + q[2] * ref[2] + q[3] * ref[3] < 0.0)
        if flip:
            q = (-q[0], -q[1], -q[2], -q[3])
        self._prev = q
        return q


def capture_stamp_ns(arrival_ns: int, latency_s: float) -> int:
    """Capture time [ns] = arrival time [ns] - system latency [s]."""
    return int(arrival_ns) - int(round(latency_s * 1e9))


class Backoff:
    """Reconnect delays: initial, 2x initial, 4x ... capped at ``max_s``; ``reset`` after a success."""

    def __init__(self, initial_s: float, max_s: float, factor: float = 2.0) -> None:
        if initial_s < 0.0 or max_s < initial_s:
            raise ValueError(f"Backoff: need 0 <= initial_s <= max_s, got {initial_s}, {max_s}")
        if factor < 1.0:
            raise ValueError(f"Backoff: factor must be >= 1, got {factor}")
        self.initial_s, self.max_s, self.factor = initial_s, max_s, factor
        self.failures = 0

    def next_s(self) -> float:
        d = min(self.max_s, self.initial_s * self.factor ** self.failures)
        self.failures += 1
        return d

    def reset(self) -> None:
        self.failures = 0


class SlidingWindow:
    """Events (t_s, value) of the last ``window_s``: rate [Hz], mean and max of the values."""

    def __init__(self, window_s: float) -> None:
        if not window_s > 0.0:
            raise ValueError(f"SlidingWindow: window_s must be > 0, got {window_s}")
        self.window_s = window_s
        self._ev: collections.deque = collections.deque()
        self._first_s: float | None = None
        self.last_s: float | None = None

    def add(self, t_s: float, value: float = 0.0) -> None:
        if self._first_s is None:
            self._first_s = t_s
        self.last_s = t_s
        self._ev.append((t_s, value))
        self._trim(t_s)

    def _trim(self, now_s: float) -> None:
        while self._ev and self._ev[0][0] <= now_s - self.window_s:
            self._ev.popleft()

    def rate_hz(self, now_s: float) -> float:
        """Events in (now - window, now] over the window (over the time since the first event while
        that is shorter)."""
        self._trim(now_s)
        if self._first_s is None:
            return 0.0
        span = min(self.window_s, now_s - self._first_s)
        return len(self._ev) / span if span > 0.0 else 0.0

    def mean_max(self, now_s: float) -> tuple[float, float]:
        self._trim(now_s)
        if not self._ev:
            return 0.0, 0.0
        vals = [v for _t, v in self._ev]
        return sum(vals) / len(vals), max(vals)


class BandWatch:
    """Rate band [min_hz, max_hz]: ``update`` returns a message when the rate leaves or re-enters it."""

    def __init__(self, min_hz: float, max_hz: float) -> None:
        self.min_hz, self.max_hz = min_hz, max_hz
        self.inside: bool | None = None

    def update(self, rate_hz: float) -> str | None:
        inside = self.min_hz <= rate_hz <= self.max_hz
        was, self.inside = self.inside, inside
        if inside and was is False:
            return f"pose rate {rate_hz:.1f} Hz back inside [{self.min_hz:g}, {self.max_hz:g}] Hz"
        if not inside and was is not False:
            return f"pose rate {rate_hz:.1f} Hz outside [{self.min_hz:g}, {self.max_hz:g}] Hz"
        return None


# ---------------------------------------------------------------- records of the reader child
@dataclasses.dataclass(frozen=True)
class Frame:
    """One frame as read by the child: arrival times (system / monotonic clock, ns), subject pose."""
    arrival_ns: int
    arrival_mono_ns: int
    n_bodies: int
    found: bool
    position_m: tuple
    quat_xyzw: tuple


@dataclasses.dataclass(frozen=True)
class Connected:
    arrival_ns: int


@dataclasses.dataclass(frozen=True)
class BodyNames:
    names: tuple


@dataclasses.dataclass(frozen=True)
class ReaderError:
    message: str


_HDR = struct.Struct("<BH")
_FRAME = struct.Struct("<qqI?7d")
_CONNECTED = struct.Struct("<q")
_K_FRAME, _K_CONNECTED, _K_NAMES, _K_ERROR = 1, 2, 3, 4


def encode_record(rec) -> bytes:
    """One record as bytes (header kind, payload length; then the payload)."""
    if isinstance(rec, Frame):
        kind, payload = _K_FRAME, _FRAME.pack(rec.arrival_ns, rec.arrival_mono_ns, rec.n_bodies, rec.found,
                                              *rec.position_m, *rec.quat_xyzw)
    elif isinstance(rec, Connected):
        kind, payload = _K_CONNECTED, _CONNECTED.pack(rec.arrival_ns)
    elif isinstance(rec, BodyNames):
        kind, payload = _K_NAMES, "\n".join(rec.names).encode()[:60000]
    elif isinstance(rec, ReaderError):
        kind, payload = _K_ERROR, rec.message.encode()[:60000]
    else:
        raise ValueError(f"encode_record: unknown record {rec!r}")
    return _HDR.pack(kind, len(payload)) + payload


class RecordDecoder:
    """Reassembles records from the bytes of the pipe (``feed`` returns the complete ones)."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list:
        self._buf += data
        out = []
        while len(self._buf) >= _HDR.size:
            kind, n = _HDR.unpack_from(self._buf)
            if len(self._buf) < _HDR.size + n:
                break
            payload = bytes(self._buf[_HDR.size:_HDR.size + n])
            del self._buf[:_HDR.size + n]
            if kind == _K_FRAME:
                v = _FRAME.unpack(payload)
                out.append(Frame(v[0], v[1], v[2], v[3], v[4:7], v[7:11]))
            elif kind == _K_CONNECTED:
                out.append(Connected(_CONNECTED.unpack(payload)[0]))
            elif kind == _K_NAMES:
                out.append(BodyNames(tuple(n for n in payload.decode().split("\n") if n)))
            elif kind == _K_ERROR:
                out.append(ReaderError(payload.decode(errors="replace")))
            else:
                raise ValueError(f"RecordDecoder: unknown record kind {kind}")
        return out


# ---------------------------------------------------------------- frame handling and statistics
@dataclasses.dataclass(frozen=True)
class PoseOut:
    """A pose to publish: capture stamp [ns, system clock], position_m (mocap world), quat_xyzw (unit)."""
    stamp_ns: int
    position_m: tuple
    quat_xyzw: tuple


@dataclasses.dataclass(frozen=True)
class BridgeStats:
    connected: bool
    frame_rate_hz: float      # frames from the server (subject seen or not)
    pose_rate_hz: float       # poses published
    staleness_s: float        # now - arrival of the last published pose (inf: none yet)
    handoff_mean_s: float     # reader child -> bridge thread delay, mean over the window
    handoff_max_s: float
    frames_total: int
    poses_total: int
    occluded_total: int       # frames without the subject (occluded or not tracked)
    invalid_total: int        # frames with a non-finite or zero quaternion
    reconnects_total: int
    connect_failures_total: int


class BridgeCore:
    """Per-frame logic: occlusion counting, capture stamping, quaternion hygiene, statistics."""

    def __init__(self, params: BridgeParams) -> None:
        self.p = params
        self.frames = SlidingWindow(params.stats_window_s)
        self.poses = SlidingWindow(params.stats_window_s)
        self.quat = QuatContinuity()
        self.connected = False
        self.frames_total = self.poses_total = self.occluded_total = self.invalid_total = 0
        self.reconnects_total = self.connect_failures_total = 0

    def on_connected(self) -> None:
        self.connected = True
        self.quat.reset()

    def on_disconnected(self) -> None:
        self.connected = False

    def on_frame(self, f: Frame, rx_mono_s: float) -> PoseOut | None:
        """Count the frame; the pose to publish, or None (subject missing or invalid)."""
        arrival_s = f.arrival_mono_ns * 1e-9
        self.frames_total += 1
        self.frames.add(arrival_s, max(0.0, rx_mono_s - arrival_s))
        if not f.found:
            self.occluded_total += 1
            return None
        q = normalised_quat(f.quat_xyzw)
        if q is None or not all(math.isfinite(v) for v in f.position_m):
            self.invalid_total += 1
            return None
        self.poses_total += 1
        self.poses.add(arrival_s)
        return PoseOut(capture_stamp_ns(f.arrival_ns, self.p.system_latency_s),
                       tuple(f.position_m), self.quat.apply(q))

    def stats(self, now_mono_s: float) -> BridgeStats:
        mean, mx = self.frames.mean_max(now_mono_s)
        last = self.poses.last_s
        return BridgeStats(self.connected, self.frames.rate_hz(now_mono_s), self.poses.rate_hz(now_mono_s),
                           math.inf if last is None else max(0.0, now_mono_s - last), mean, mx,
                           self.frames_total, self.poses_total, self.occluded_total, self.invalid_total,
                           self.reconnects_total, self.connect_failures_total)

    def level(self, s: BridgeStats) -> tuple[int, str]:
        """Diagnostic level (0 OK, 1 WARN, 2 ERROR) and message."""
        where = describe_server(self.p)
        if not s.connected:
            return 2, f"not connected to {where}"
        if s.staleness_s > self.p.frame_timeout_s:
            return 2, f"no pose of '{self.p.subject}' for {s.staleness_s:.2f} s"
        if s.staleness_s > self.p.stale_warn_s:
            return 1, f"no pose of '{self.p.subject}' for {s.staleness_s * 1e3:.0f} ms"
        if not self.p.rate_min_hz <= s.pose_rate_hz <= self.p.rate_max_hz:
            return 1, (f"pose rate {s.pose_rate_hz:.1f} Hz outside [{self.p.rate_min_hz:g}, "
                       f"{self.p.rate_max_hz:g}] Hz")
        return 0, f"{s.pose_rate_hz:.1f} Hz from {where}"


# ---------------------------------------------------------------- the reader child process
class MocapConnectError(RuntimeError):
    """The mocap server could not be reached (message names type, host and port)."""


class Source(Protocol):
    def read(self, timeout_s: float) -> list: ...
    def alive(self) -> bool: ...
    def close(self) -> None: ...


class ReaderProcess:
    """The library in a child process (killable when connect or waitForNextFrame hangs); records
    arrive over a pipe.  The child dies with this process (PR_SET_PDEATHSIG)."""

    def __init__(self, params: BridgeParams, python: str = sys.executable) -> None:
        kind, cfg = library_config(params)
        r, w = os.pipe()
        cmd = [python, "-m", "bee_control.mocap_bridge", "--reader", "--fd", str(w), "--type", kind,
               "--config", json.dumps(cfg), "--subject", params.subject, "--parent", str(os.getpid())]
        try:
            self._proc = subprocess.Popen(cmd, pass_fds=(w,), stdin=subprocess.DEVNULL)
        finally:
            os.close(w)
        self._fd = r
        self._decoder = RecordDecoder()
        self._eof = False
        self.pending: list = []

    @property
    def pid(self) -> int:
        return self._proc.pid

    def exit_code(self) -> int | None:
        return self._proc.poll()

    def read(self, timeout_s: float) -> list:
        """Records that arrived within ``timeout_s`` (those kept back by the connect wait first)."""
        if self.pending:
            out, self.pending = self.pending, []
            return out
        if self._eof or self._fd < 0:
            return []
        ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout_s))
        if not ready:
            return []
        data = os.read(self._fd, 65536)
        if not data:
            self._eof = True
            return []
        return self._decoder.feed(data)

    def alive(self) -> bool:
        return not self._eof and self._proc.poll() is None

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()  # SIGKILL: the child may be stuck inside the library
        self._proc.wait()
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def connect_bounded(params: BridgeParams, timeout_s: float | None = None,
                    should_abort: Callable[[], bool] | None = None,
                    clock: Callable[[], float] = time.monotonic,
                    factory: Callable[[BridgeParams], ReaderProcess] = ReaderProcess) -> ReaderProcess:
    """Start a reader and wait until its first frame arrives, at most ``timeout_s`` (default
    ``params.connect_timeout_s``); raises MocapConnectError naming type, host and port."""
    timeout_s = params.connect_timeout_s if timeout_s is None else timeout_s
    where = f"cannot reach {describe_server(params)}"
    reader = factory(params)
    deadline = clock() + timeout_s
    got: list = []
    connected = False
    try:
        while True:
            recs = reader.read(min(0.05, max(0.0, deadline - clock())))
            got += recs
            for r in recs:
                if isinstance(r, ReaderError):
                    raise MocapConnectError(f"{where}: {r.message}")
                connected = connected or isinstance(r, Connected)
            if any(isinstance(r, Frame) for r in recs):
                reader.pending = got
                return reader
            if not reader.alive():
                raise MocapConnectError(f"{where}: reader exited with code {reader.exit_code()}")
            if should_abort is not None and should_abort():
                raise MocapConnectError(f"{where}: connect cancelled")
            if clock() >= deadline:
                stage = "connected but no frame arrived" if connected else "the library's connect did not return"
                raise MocapConnectError(f"{where} within {timeout_s:g} s ({stage})")
    except BaseException:
        reader.close()
        raise


class BridgeLoop:
    """Supervision of one source: frames -> ``publish``; silence or a dead reader -> close, then
    reconnect with exponential backoff (``connect`` raises MocapConnectError on failure).

    ``clock()`` is a monotonic time [s]; ``wait(d)`` waits ``d`` seconds and returns True when the
    loop must stop; ``log(level, message)`` with level 'info' | 'warn' | 'error'.  ``lock`` guards the
    core against a concurrent ``stats`` reader (the node's diagnostics timer).
    """

    def __init__(self, core: BridgeCore, source: Source | None, connect: Callable[[], Source],
                 publish: Callable[[PoseOut], None], log: Callable[[str, str], None],
                 clock: Callable[[], float], wait: Callable[[float], bool], lock=None) -> None:
        self.core, self.source, self.connect = core, source, connect
        self.publish, self.log, self.clock, self.wait = publish, log, clock, wait
        self.lock = lock if lock is not None else _NoLock()
        p = core.p
        self.backoff = Backoff(p.backoff_initial_s, p.backoff_max_s)
        self.read_timeout_s = min(0.05, 0.5 * p.frame_timeout_s)
        self._where = describe_server(p)
        self._last_rx_s = clock()
        self._warned_missing = False
        if source is not None:
            with self.lock:
                core.on_connected()

    def step(self) -> None:
        """One read (or one reconnect attempt)."""
        if self.source is None:
            self._reconnect()
            return
        recs = self.source.read(self.read_timeout_s)
        now = self.clock()
        for r in recs:
            if isinstance(r, Frame):
                self._last_rx_s = now
                with self.lock:
                    pose = self.core.on_frame(r, now)
                if pose is not None:
                    self.publish(pose)
            elif isinstance(r, BodyNames):
                missing = self.core.p.subject not in r.names
                if missing:
                    self.log("warn", f"subject '{self.core.p.subject}' not tracked by the {self._where}; "
                                     f"it tracks: {', '.join(r.names) or 'nothing'}")
                elif self._warned_missing:
                    self.log("info", f"subject '{self.core.p.subject}' tracked again")
                self._warned_missing = missing
            elif isinstance(r, ReaderError):
                self.log("error", f"{self._where}: {r.message}")
        silent_s = now - self._last_rx_s
        if not self.source.alive() or silent_s > self.core.p.frame_timeout_s:
            why = "reader exited" if not self.source.alive() else f"no frame for {silent_s:.2f} s"
            self.log("error", f"lost the {self._where} ({why}); reconnecting")
            self.source.close()
            self.source = None
            with self.lock:
                self.core.on_disconnected()

    def _reconnect(self) -> None:
        delay_s = self.backoff.next_s()
        if self.wait(delay_s):
            return
        try:
            source = self.connect()
        except MocapConnectError as exc:
            with self.lock:
                self.core.connect_failures_total += 1
            self.log("warn", f"{exc}; next attempt in {min(self.backoff.max_s, delay_s * self.backoff.factor):g} s")
            return
        self.source = source
        self.backoff.reset()
        self._last_rx_s = self.clock()
        with self.lock:
            self.core.reconnects_total += 1
            self.core.on_connected()
        self.log("info", f"reconnected to the {self._where}")

    def run(self, stopped: Callable[[], bool]) -> None:
        while not stopped():
            self.step()

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
            self.source = None


class _NoLock:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None


def reader_main(argv: Sequence[str] | None = None, clock_ns: Callable[[], int] = time.time_ns,
                mono_ns: Callable[[], int] = time.monotonic_ns) -> int:
    """Child process: connect, then for every frame write a Frame record (arrival stamped first)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--reader", action="store_true")
    ap.add_argument("--fd", type=int, required=True)
    ap.add_argument("--type", required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--subject", required=True)
    ap.add_argument("--parent", type=int, default=0)
    a = ap.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        import ctypes
        ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG: die with the bridge
    except (OSError, AttributeError):  # pragma: no cover - Linux has it
        pass
    if a.parent and os.getppid() != a.parent:
        return 1

    def put(rec) -> None:
        os.write(a.fd, encode_record(rec))

    try:
        import motioncapture
        try:
            mc = motioncapture.connect(a.type, json.loads(a.config))
        except Exception as exc:  # the library raises RuntimeError for unknown types, refused servers
            put(ReaderError(f"{type(exc).__name__}: {exc}"))
            return 1
        put(Connected(clock_ns()))
        names = None
        while True:
            mc.waitForNextFrame()
            t_ns, t_mono = clock_ns(), mono_ns()
            bodies = mc.rigidBodies
            if tuple(bodies) != names:
                names = tuple(bodies)
                put(BodyNames(tuple(sorted(names))))
            rb = bodies.get(a.subject)
            if rb is None:
                put(Frame(t_ns, t_mono, len(bodies), False, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)))
            else:
                pos, q = rigid_body_pose(rb)
                put(Frame(t_ns, t_mono, len(bodies), True, pos, q))
    except (BrokenPipeError, KeyboardInterrupt):
        return 0


if __name__ == "__main__":
    raise SystemExit(reader_main())
