"""Shared fixtures: node processes over real DDS, isolated per test, never left behind.

Every test gets its own ROS_DOMAIN_ID and localhost-only discovery, so parallel or leftover
nodes never cross-talk; node processes start through the same resolution `./bee run` uses
and are stopped (SIGINT, then SIGKILL) when the test ends, passes or fails.
"""
from __future__ import annotations

import atexit
import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

# One BLAS thread for the tests and every process they start (set before numpy is imported; an explicit
# setting wins). The suite's matrices are small (the largest, the trajectory optimiser's Gauss-Newton
# product, 58509 x 19): OpenBLAS's second thread spins waiting for work, which on a loaded machine cost 10x
# the CPU time of one thread (make_trajectory: 8.9 s user vs 0.9 s, and 35 s wall vs 7 s). Results differ
# from threaded BLAS only in the last bits, as between machines (the tolerances already allow that); all
# processes of a run use the same setting, so byte-identity within one run holds.
for _blas in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_blas, "1")

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

_domain_counter = itertools.count()
_all_procs: list[subprocess.Popen] = []


def wait_for(cond: Callable[[], object], timeout_s: float, what: str, poll_s: float = 0.01,
             spin: Callable[[], None] | None = None):
    """Poll ``cond`` until truthy or the deadline passes (AssertionError naming ``what``)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if spin is not None:
            spin()
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.1f} s waiting for {what}")
        if spin is None:
            time.sleep(poll_s)


def _kill(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()


@atexit.register
def _kill_all() -> None:
    for p in _all_procs:
        _kill(p, grace_s=1.0)


DOMAINS = range(1, 101)          # 0 stays the default of manual runs


def _claim_domain() -> tuple[int, object]:
    """A ROS domain no other test on this machine holds: an exclusive lock per domain in the system
    temp directory, so concurrent pytest runs (two clones, a CI run beside a developer's) never share
    one. Starts after the last one used, so a domain just released (stale DDS entries of killed nodes
    live ~20 s) is not reused at once. A domain on which processes still run (orphans of a killed test
    run, which hold no lock) is passed over."""
    import fcntl
    import tempfile
    lock_dir = Path(tempfile.gettempdir()) / "beeflight-ros-domains"
    lock_dir.mkdir(exist_ok=True)
    start = os.getpid() * 7 + next(_domain_counter)
    for k in range(len(DOMAINS)):
        domain = DOMAINS[(start + k) % len(DOMAINS)]
        f = open(lock_dir / f"{domain}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        if processes_on_domain(str(domain)):   # nodes a killed run left behind (no lock, still talking)
            f.close()
            continue
        return domain, f
    raise RuntimeError(f"all ROS domains {DOMAINS.start}-{DOMAINS.stop - 1} are held by other tests")


@pytest.fixture
def ros_env(monkeypatch):
    """A DDS domain of its own with localhost-only discovery for this test (also for this process)."""
    domain, lock = _claim_domain()
    env = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "PYTHONUNBUFFERED": "1"}
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)   # deprecated in Jazzy; the range replaces it
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    try:
        yield env
    finally:
        lock.close()       # releases the domain


class NodeProcess:
    """One node started like `./bee run <pkg> <exe> --ros-args ...`, output captured to a log file."""

    def __init__(self, proc: subprocess.Popen, log_path: Path, name: str) -> None:
        self.proc, self.log_path, self.name = proc, log_path, name

    def output(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def wait_exit(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.name} did not exit within {timeout_s} s; output:\n"
                                 f"{self.output()[-3000:]}") from None

    def stop(self) -> int | None:
        _kill(self.proc)
        return self.proc.returncode


@pytest.fixture
def launch(ros_env, tmp_path, request):
    """launch(pkg, exe, *args, name=None) -> NodeProcess; every process is stopped at teardown."""
    from bee_common.graph_runner import resolve_executable
    started: list[NodeProcess] = []

    def _launch(package: str, executable: str, *args: str, name: str | None = None,
                env: dict | None = None) -> NodeProcess:
        exe = resolve_executable(package, executable)
        label = name or executable
        log_path = tmp_path / f"{label}-{len(started)}.log"
        full_env = dict(os.environ)
        full_env.update(ros_env)
        full_env.update(env or {})
        with open(log_path, "w") as log:
            proc = subprocess.Popen([str(exe), *args], stdout=log, stderr=subprocess.STDOUT,
                                    env=full_env, cwd=ROOT, start_new_session=True)
        _all_procs.append(proc)
        np_ = NodeProcess(proc, log_path, label)
        started.append(np_)
        return np_

    yield _launch
    failed = getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed
    for np_ in reversed(started):
        np_.stop()
        if failed:
            sys.stderr.write(f"\n----- output of {np_.name} -----\n{np_.output()[-4000:]}\n")


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


@pytest.fixture
def rclpy_node(ros_env):
    """An rclpy node in this test process, on the test's domain, with an executor to spin."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("test_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    node.spin_once = lambda timeout_sec=0.01: ex.spin_once(timeout_sec=timeout_sec)
    yield node
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def stop_signal_state() -> tuple:
    """How this process treats Ctrl-C and SIGTERM: their Python handlers and whether the main thread blocks
    them. Children inherit 'ignored' and 'blocked' (./bee up unblocks and restores both, but a node started
    otherwise would not)."""
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    return tuple((s.name, signal.getsignal(s), s in blocked) for s in (signal.SIGINT, signal.SIGTERM))


@pytest.fixture(autouse=True)
def _stop_signals_left_as_found():
    """Each test leaves SIGINT / SIGTERM handled and unblocked as it found them (a few microseconds): a test
    that ignored or blocked them in this process would leave every later test's children deaf to Ctrl-C."""
    before = stop_signal_state()
    yield
    after = stop_signal_state()
    assert after == before, f"this test changed the pytest process's stop signals {before} -> {after}: restore them"


def pytest_report_header(config):
    """Say so when pytest itself started with Ctrl-C ignored or blocked: inherited from how it was launched
    (a background job of a non-interactive shell, ``cmd &`` in a script, ignores SIGINT; Python keeps that)."""
    odd = [f"{name} {'ignored' if h == signal.SIG_IGN else 'blocked'}" for name, h, blk in stop_signal_state()
           if h == signal.SIG_IGN or blk]
    if odd:
        return (f"note: this pytest process started with {', '.join(odd)} (inherited from its launcher); its "
                f"child processes inherit it")
    return None


DDS_FIXTURES = {"launch", "ros_env", "rclpy_node"}


def pytest_collection_modifyitems(config, items):
    """Every test that uses a DDS fixture carries ``@pytest.mark.graph`` (``make test-fast`` skips them)."""
    unmarked = [i.nodeid for i in items if DDS_FIXTURES & set(getattr(i, "fixturenames", ()))
                and i.get_closest_marker("graph") is None]
    if unmarked:
        raise pytest.UsageError("tests using DDS fixtures without @pytest.mark.graph: " + ", ".join(unmarked))


# Child processes started while a test runs (its setup, call and teardown, module fixtures included): a test
# that starts one carries @pytest.mark.graph (DDS nodes) or @pytest.mark.process (./bee, an installed
# executable, a second interpreter), so `make test-fast` (-m "not graph and not process") is the in-process
# cores only. Recorded in this process, not in the children (their own starts are theirs).
_children: list[str] = []
_PARENT_PID = os.getpid()
_popen_execute_child = subprocess.Popen._execute_child
_os_fork = os.fork


def _recording_execute_child(self, args, *rest, **kw):
    if os.getpid() == _PARENT_PID:
        _children.append(args if isinstance(args, (str, bytes)) else " ".join(map(str, args)))
    return _popen_execute_child(self, args, *rest, **kw)


def _recording_fork():
    if os.getpid() == _PARENT_PID:
        _children.append("os.fork()")
    return _os_fork()


subprocess.Popen._execute_child = _recording_execute_child
os.fork = _recording_fork


def pytest_runtest_setup(item):
    _children.clear()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """An unmarked test that started a child process fails at teardown, naming the first child."""
    outcome = yield
    rep = outcome.get_result()
    if (rep.when == "teardown" and _children and rep.passed and item.get_closest_marker("graph") is None
            and item.get_closest_marker("process") is None):
        rep.outcome = "failed"
        rep.longrepr = (f"{item.nodeid} started {len(_children)} child process(es) (first: {_children[0][:200]}) "
                        f"without @pytest.mark.process or @pytest.mark.graph: `make test-fast` runs in-process "
                        f"tests only")


def assert_record_on_one_clock(record_path, flight_wall_s: float) -> None:
    """A record's log times are one clock, the wall clock (docs/interfaces.md): metadata.yaml's start and
    duration are its messages' first log time and span, the start is now-ish (not sim time near 0), and
    the duration is the flight's (the client's wall time from StartRecording to the drained stop) within a
    second."""
    import yaml
    from bee_record.bag_read import open_bag
    info = yaml.safe_load((Path(record_path) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    start_ns = int(info["starting_time"]["nanoseconds_since_epoch"])
    dur_ns = int(info["duration"]["nanoseconds"])
    times = {}
    for m in open_bag(record_path).messages():
        lo, hi = times.get(m.topic, (m.log_time_ns, m.log_time_ns))
        times[m.topic] = (min(lo, m.log_time_ns), max(hi, m.log_time_ns))
    first, last = min(lo for lo, _ in times.values()), max(hi for _, hi in times.values())
    assert (start_ns, dur_ns) == (first, last - first), (record_path, start_ns, dur_ns, first, last)
    assert abs(start_ns - time.time_ns()) < 3600e9, f"{record_path}: starts at {start_ns} ns: not the wall clock"
    assert abs(dur_ns * 1e-9 - flight_wall_s) <= 1.0, (
        f"{record_path}: metadata duration {dur_ns * 1e-9:.3f} s, flight {flight_wall_s:.3f} s; per topic "
        f"(first, last) log times: {times}")


def processes_on_domain(domain: str) -> list[str]:
    """Command lines of the processes (any parent: grandchildren too) running on this ROS domain, except
    this test process."""
    out = []
    for pid in (d for d in os.listdir("/proc") if d.isdigit() and int(d) != os.getpid()):
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue                                            # exited meanwhile, or not ours to read
        if f"ROS_DOMAIN_ID={domain}".encode() in env:
            out.append(f"{pid}: {cmd[:160]}")
    return out


def true_offsets(robot_file: str | Path = "config/robot.yaml"):
    """The simulated robot's true unknowns (``Plant.true_offsets``: tau_o in N m, T_o normalised by the
    controller's nominal mass): what trimming must find, derived from the robot file, never copied from it."""
    import yaml
    from bee_sim.plant import Plant
    from bee_sim.robot_file import load_preset
    preset = load_preset(ROOT / robot_file)
    ctrl = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())["controller"]["ros__parameters"]
    return Plant(preset.robot, preset.wall, preset.floor).true_offsets(float(ctrl["tracking"]["mass_kg"]))
