"""Start ROS executables and whole node graphs without the ros2 CLI (plain Python, no rclpy).

* :func:`resolve_executable` does what ``ros2 run`` does: find ``<pkg>`` in the ament index
  of the prefixes in ``AMENT_PREFIX_PATH`` and return ``<prefix>/lib/<pkg>/<exe>``.
* :class:`Graph` starts every node of a graph description (``config/graphs/*.yaml``) as its
  own OS process with its parameter files, prefixes each output line with the node name,
  stops everything on Ctrl-C, and stops the graph when a required node dies, naming it and
  its exit code. Every node gets SIGTERM when the process that started it dies, even by SIGKILL
  (:func:`dies_with_parent`): nodes run in sessions of their own (Ctrl-C reaches them only through
  :meth:`Graph.stop`), so nothing else would stop them.

Graph description::

    graph: sim_lockstep
    description: ...
    nodes:
      - name: plant_simulator          # ROS node name (remapped with __node:=)
        package: bee_sim
        executable: plant_simulator_node
        params: [config/robot.yaml, config/sim.yaml]   # relative to the repo root
        set: {use_sim_time: true}      # -p overrides
        required: true                 # default true
        enabled: false                 # optional node, started only when asked (--enable NAME)
        nice: 10                       # CPU niceness 0-19 (default 0): off-chain nodes (recorder, ILC
                                       # server, Foxglove) yield the cores to the flight chain under load
        fifo: 10                       # SCHED_FIFO priority 1-99 of the whole process (default 0: normal
                                       # scheduling); needs CAP_SYS_NICE or an rtprio limit, else the node
                                       # runs normally and the graph log says so
"""
from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Callable, Mapping, Sequence

import yaml


def _load_prctl():
    """libc's prctl, resolved once in the parent: the child between fork and exec must not import or
    load anything (other threads of the parent may hold locks that are never released in the child)."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()
_PR_SET_PDEATHSIG = 1


def dies_with_parent(sig: int = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child get ``sig`` when its parent dies (Linux PR_SET_PDEATHSIG,
    kept across exec): a SIGKILLed ``./bee`` takes its graph with it instead of leaving nodes that drive
    the robot. The signal follows the death of the parent *thread* that forked, so start children from a
    thread that lives as long as they should (the main one). A parent that died before the call is caught
    by comparing the parent pid with the one at fork time. None where prctl is unavailable."""
    if _PRCTL is None:
        return None
    parent = os.getpid()
    sig = int(sig)

    def preexec() -> None:
        if _PRCTL(_PR_SET_PDEATHSIG, sig, 0, 0, 0) != 0:
            os._exit(126)                      # refuse to run a node that could outlive us
        if os.getppid() != parent:             # the parent died between fork and prctl
            os._exit(126)
        accept_stop_signals()                  # the graph is stopped with SIGINT: never inherit it ignored
    return preexec


def child_setup(sig: int = signal.SIGTERM, fifo: int = 0) -> Callable[[], None] | None:
    """The ``preexec_fn`` of a graph node: :func:`dies_with_parent`, then SCHED_FIFO at priority ``fifo``
    (> 0) for the process before it starts any thread (every thread inherits it; refused silently,
    the caller checks with :func:`scheduler_of`)."""
    base = dies_with_parent(sig)
    if not fifo:
        return base

    def preexec() -> None:
        if base is not None:
            base()
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(fifo)))
        except OSError:
            pass
    return preexec


def fifo_of(spec: NodeSpec) -> int:
    """The node's ``fifo`` priority, 0 when the environment sets ``BEE_FIFO=0`` (every node of the graph
    at normal scheduling: for comparisons, a debugger, a machine where SCHED_FIFO misbehaves)."""
    from bee_common.realtime import fifo_allowed
    return spec.fifo if fifo_allowed() else 0


def scheduler_of(pid: int) -> int | None:
    """The scheduling policy of process ``pid`` (None if it is gone)."""
    try:
        return os.sched_getscheduler(pid)
    except OSError:
        return None


def accept_stop_signals() -> None:
    """SIGINT and SIGTERM unblocked and at their default disposition in this process (a Python program
    then turns SIGINT into KeyboardInterrupt). Dispositions set to 'ignore' and blocked signals are
    inherited across fork and exec - a shell's background job ignores SIGINT, and a parent may block
    it - and a graph that ignores Ctrl-C keeps driving the robot."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class GraphError(RuntimeError):
    """A graph description is invalid, an executable is missing, or a required node died."""


def resolve_executable(package: str, executable: str, prefixes: Sequence[str] | None = None) -> Path:
    """``ros2 run`` resolution: the executable of ``package`` in the ament index."""
    if prefixes is None:
        prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        marker = Path(prefix, "share", "ament_index", "resource_index", "packages", package)
        if marker.is_file():
            exe = Path(prefix, "lib", package, executable)
            if exe.is_file() and os.access(exe, os.X_OK):
                return exe
            available = sorted(p.name for p in Path(prefix, "lib", package).glob("*")
                               if p.is_file() and os.access(p, os.X_OK))
            raise GraphError(f"package '{package}' has no executable '{executable}' "
                             f"(available: {', '.join(available) or 'none'})")
    raise GraphError(f"package '{package}' not found in AMENT_PREFIX_PATH (is the workspace built "
                     f"and its environment sourced? ./bee does both)")


def _ros_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_ros_value(x) for x in v) + "]"
    return str(v)


@dataclasses.dataclass
class NodeSpec:
    name: str
    package: str
    executable: str
    params: list[str] = dataclasses.field(default_factory=list)
    set: dict = dataclasses.field(default_factory=dict)
    required: bool = True
    env: dict = dataclasses.field(default_factory=dict)
    enabled: bool = True
    nice: int = 0
    fifo: int = 0

    def command(self, root: Path, extra_set: Mapping[str, object] | None = None) -> list[str]:
        exe = resolve_executable(self.package, self.executable)
        cmd = [str(exe), "--ros-args", "-r", f"__node:={self.name}"]
        for p in self.params:
            path = Path(p) if Path(p).is_absolute() else root / p
            if not path.is_file():
                raise GraphError(f"node '{self.name}': parameter file not found: {p}")
            cmd += ["--params-file", str(path)]
        merged = dict(self.set)
        merged.update(extra_set or {})
        for k, v in merged.items():
            cmd += ["-p", f"{k}:={_ros_value(v)}"]
        return cmd


_NODE_KEYS = {f.name for f in dataclasses.fields(NodeSpec)}


def load_graph(path: str | Path, enable: Sequence[str] = ()) -> tuple[str, list[NodeSpec]]:
    """Parse and check a graph description; errors name the file and the offending entry.
    Nodes marked ``enabled: false`` are left out unless named in ``enable``."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise GraphError(f"cannot read graph {path}: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("nodes"), list) or not doc["nodes"]:
        raise GraphError(f"graph {path}: needs a non-empty 'nodes' list")
    unknown_top = set(doc) - {"graph", "description", "nodes"}
    if unknown_top:
        raise GraphError(f"graph {path}: unknown key(s) {sorted(unknown_top)}")
    specs, names = [], set()
    for i, entry in enumerate(doc["nodes"]):
        if not isinstance(entry, dict):
            raise GraphError(f"graph {path}: node #{i} is not a mapping")
        unknown = set(entry) - _NODE_KEYS
        if unknown:
            raise GraphError(f"graph {path}: node #{i}: unknown key(s) {sorted(unknown)}")
        for key in ("name", "package", "executable"):
            if not isinstance(entry.get(key), str) or not entry[key]:
                raise GraphError(f"graph {path}: node #{i}: '{key}' must be a non-empty string")
        if entry["name"] in names:
            raise GraphError(f"graph {path}: duplicate node name '{entry['name']}'")
        names.add(entry["name"])
        if not isinstance(entry.get("enabled", True), bool):
            raise GraphError(f"graph {path}: node '{entry['name']}': 'enabled' must be true or false")
        nice = entry.get("nice", 0)
        if isinstance(nice, bool) or not isinstance(nice, int) or not 0 <= nice <= 19:
            raise GraphError(f"graph {path}: node '{entry['name']}': 'nice' must be an integer 0-19, got {nice!r}")
        fifo = entry.get("fifo", 0)
        if isinstance(fifo, bool) or not isinstance(fifo, int) or not 0 <= fifo <= 99:
            raise GraphError(f"graph {path}: node '{entry['name']}': 'fifo' must be an integer 0-99, got {fifo!r}")
        specs.append(NodeSpec(**entry))
    unknown = sorted(set(enable) - names)
    if unknown:
        raise GraphError(f"graph {path}: --enable names node(s) not in the graph: {unknown} "
                         f"(optional nodes: {sorted(s.name for s in specs if not s.enabled) or 'none'})")
    specs = [s for s in specs if s.enabled or s.name in enable]
    return str(doc.get("graph", path.stem)), specs


def graph_parameters(specs: Sequence[NodeSpec], root: Path,
                     overrides: Mapping[str, Mapping[str, object]] | None = None) -> dict:
    """node -> {parameter: (value, where from)} as the graph would start them (files, the graph's ``set``,
    then the overrides)."""
    from bee_common.config_checks import node_parameters
    overrides = overrides or {}
    return {s.name: node_parameters(s.name, s.params, root, [("the graph's set", s.set),
                                                             ("--set", overrides.get(s.name, {}))])
            for s in specs}


def config_disagreements(specs: Sequence[NodeSpec], root: Path,
                         overrides: Mapping[str, Mapping[str, object]] | None = None) -> list[str]:
    """Values that must agree across the nodes' files and do not (bee_common.config_checks), one line each."""
    from bee_common.config_checks import disagreements
    return disagreements(graph_parameters(specs, root, overrides), root=root)


class Graph:
    """A running set of node processes. Refuses (GraphError, before anything starts) a graph whose nodes'
    parameters disagree where they must agree (:func:`config_disagreements`)."""

    def __init__(self, specs: Sequence[NodeSpec], root: Path, *,
                 overrides: Mapping[str, Mapping[str, object]] | None = None,
                 env: Mapping[str, str] | None = None, out: IO[str] | None = None,
                 log_dir: Path | None = None) -> None:
        self.specs = list(specs)
        self.root = Path(root)
        self.overrides = {k: dict(v) for k, v in (overrides or {}).items()}
        unknown = set(self.overrides) - {s.name for s in self.specs}
        if unknown:
            raise GraphError(f"--set names node(s) not in the graph: {sorted(unknown)}")
        problems = config_disagreements(self.specs, self.root, self.overrides)
        if problems:
            raise GraphError(problems[0] + (f" (and {len(problems) - 1} more such pair(s))" if len(problems) > 1 else ""))
        self.env = dict(os.environ if env is None else env)
        self.out = out if out is not None else sys.stdout
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.killed: list[str] = []
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    def start(self) -> None:
        width = max(len(s.name) for s in self.specs)
        for spec in self.specs:
            cmd = spec.command(self.root, self.overrides.get(spec.name))
            env = dict(self.env)
            env.update({k: str(v) for k, v in spec.env.items()})
            env.setdefault("PYTHONUNBUFFERED", "1")
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    env=env, cwd=self.root, start_new_session=True, text=True,
                                    errors="replace", preexec_fn=child_setup(signal.SIGTERM, fifo_of(spec)))
            self.procs[spec.name] = proc
            if fifo_of(spec) and scheduler_of(proc.pid) != os.SCHED_FIFO:
                print(f"[graph] {spec.name}: SCHED_FIFO {spec.fifo} refused (needs CAP_SYS_NICE or an rtprio "
                      f"limit); normal scheduling", file=self.out, flush=True)
            if spec.nice:
                try:   # before the node's interpreter starts its threads: they inherit it
                    os.setpriority(os.PRIO_PROCESS, proc.pid, spec.nice)
                except OSError as exc:
                    print(f"[graph] {spec.name}: niceness {spec.nice} not applied ({exc})", file=self.out, flush=True)
            t = threading.Thread(target=self._pump, args=(spec.name.ljust(width), proc), daemon=True)
            t.start()
            self._threads.append(t)

    def _pump(self, label: str, proc: subprocess.Popen) -> None:
        """Copy a node's output to ``out`` and its log file. A write that fails (disk full, closed stream)
        stops that copy, never the draining: a node blocked on a full pipe would stop flying."""
        log, out = None, self.out
        if self.log_dir is not None:
            try:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                log = open(self.log_dir / f"{label.strip()}.log", "a", encoding="utf-8")
            except OSError:
                log = None
        try:
            for line in proc.stdout:
                if out is not None:
                    try:
                        with self._lock:
                            out.write(f"[{label}] {line}" if line.endswith("\n") else f"[{label}] {line}\n")
                            out.flush()
                    except (OSError, ValueError):
                        out = None
                if log is not None:
                    try:
                        log.write(line)
                    except (OSError, ValueError):
                        log = self._close_quietly(log)
        finally:
            self._close_quietly(log)

    @staticmethod
    def _close_quietly(f) -> None:
        if f is not None:
            try:
                f.close()
            except OSError:
                pass
        return None

    def dead_required(self) -> tuple[str, int] | None:
        """(name, exit code) of the first required node that has exited, else None."""
        for spec in self.specs:
            p = self.procs.get(spec.name)
            if spec.required and p is not None and p.poll() is not None:
                return spec.name, p.returncode
        return None

    def wait(self, until: Callable[[], bool] | None = None, poll_s: float = 0.05) -> None:
        """Block until ``until()`` is true or a required node dies (GraphError naming it)."""
        while True:
            dead = self.dead_required()
            if dead:
                raise GraphError(f"required node '{dead[0]}' exited with code {dead[1]}")
            if until is not None and until():
                return
            time.sleep(poll_s)

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        """SIGINT every node, then SIGKILL what is still running after ``timeout_s`` (named in
        ``self.killed``: a killed node stays listed on the ROS graph until its DDS lease expires)."""
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.killed.append(next(n for n, q in self.procs.items() if q is p))
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
        for t in self._threads:
            t.join(timeout=1.0)
        return {n: p.returncode for n, p in self.procs.items()}

    def __enter__(self) -> "Graph":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def parse_sets(items: Sequence[str]) -> dict[str, dict[str, object]]:
    """``node.param=value`` items -> {node: {param: value}} (values parsed as YAML scalars)."""
    out: dict[str, dict[str, object]] = {}
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise GraphError(f"--set expects node.param=value, got {item!r}")
        key, value = item.split("=", 1)
        node, param = key.split(".", 1)
        out.setdefault(node, {})[param] = yaml.safe_load(value)
    return out


class DomainWatch:
    """Watches the ROS domain for nodes with the graph's names (``./bee up``). Discovery has no "done":
    a participant whose first announcements were missed shows up only at its next periodic one (Fast DDS:
    every few seconds), so a probe before start can miss a running graph. Hence two checks: ``probe``
    before anything starts, and ``duplicates`` polled for as long as the graph runs (a name seen twice)."""

    def __init__(self, names: Sequence[str]) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        self.names = set(names)
        self._ctx = Context()
        # Ctrl-C must stay Python's KeyboardInterrupt: it stops the graph
        rclpy.init(context=self._ctx, args=[], signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node(f"bee_up_watch_{os.getpid()}", context=self._ctx)

    def _listed(self) -> list[str]:
        return [n for n, _ in self._node.get_node_names_and_namespaces()]

    def probe(self, listen_s: float) -> list[str]:
        """Graph names already in use; listens up to ``listen_s`` (stops at the first hit)."""
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=self._ctx)
        executor.add_node(self._node)
        found: set[str] = set()
        deadline = time.monotonic() + listen_s
        try:
            while not found and time.monotonic() < deadline:
                found = set(self._listed()) & self.names
                executor.spin_once(timeout_sec=0.05)      # graph events wake it; else the poll period
        finally:
            executor.remove_node(self._node)
            executor.shutdown()
        return sorted(found)

    def duplicates(self) -> list[str]:
        """Our nodes' names that more than one node uses (ours plus another graph's); the rmw's graph
        cache is updated by its own discovery thread, so no spinning is needed."""
        from bee_common.node_support import duplicate_node_names
        return [n for n in duplicate_node_names(self._node) if n.rsplit("/", 1)[-1] in self.names]

    def close(self) -> None:
        import rclpy
        self._node.destroy_node()
        rclpy.try_shutdown(context=self._ctx)


def _domain_message(names: Sequence[str], tail: str) -> str:
    return (f"bee up: node(s) {', '.join(names)} already run on ROS_DOMAIN_ID "
            f"{os.environ.get('ROS_DOMAIN_ID', '0')}: another graph uses this domain; stop it or set "
            f"another ROS_DOMAIN_ID ({tail})")


def run_graph(graph_file: str | Path, root: Path, sets: Sequence[str] = (), domain_check_s: float = 2.0,
              enable: Sequence[str] = ()) -> int:
    """``./bee up``: run a graph until Ctrl-C or until a required node dies. Refuses (exit 1) a ROS domain
    on which nodes with the graph's names already run: two controllers would both drive the robot. The
    check before start listens ``domain_check_s``; one found later (slow discovery, or a graph started
    afterwards) stops this graph (exit 1). ``domain_check_s`` 0 skips both."""
    # Ctrl-C must stop the graph whatever the parent left ignored or blocked (see accept_stop_signals)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    name, specs = load_graph(graph_file, enable)
    graph = Graph(specs, root, overrides=parse_sets(sets))
    watch = DomainWatch([s.name for s in specs]) if domain_check_s > 0 else None
    try:
        return _run_watched(graph, name, len(specs), watch, domain_check_s)
    finally:
        if watch is not None:
            watch.close()


def _run_watched(graph: Graph, name: str, count: int, watch: DomainWatch | None, domain_check_s: float) -> int:
    if watch is not None:
        taken = watch.probe(domain_check_s)
        if taken:
            print(_domain_message(taken, "nothing started"), file=sys.stderr, flush=True)
            return 1
    clash: list[str] = []
    last = [0.0]

    def domain_clash() -> bool:
        # a graph-cache lookup, once a second (a name clash is no emergency): a lookup runs in the rmw with
        # the GIL held, and Ctrl-C is only acted on between them (one fresh-clone run saw ./bee up ignore it
        # for 60 s right after start, cause not proven)
        now = time.monotonic()
        if watch is not None and now - last[0] >= 1.0:
            last[0] = now
            clash[:] = watch.duplicates()
        return bool(clash)

    print(f"bee up: graph '{name}' with {count} nodes; Ctrl-C stops all", flush=True)
    code = 0
    try:
        graph.start()
        graph.wait(until=domain_clash)
        print(_domain_message(clash, "stopping this graph"), file=sys.stderr, flush=True)
        code = 1
    except KeyboardInterrupt:
        print("bee up: stopping", flush=True)
    except GraphError as exc:
        print(f"bee up: {exc}; stopping the graph", file=sys.stderr, flush=True)
        code = 1
    finally:
        graph.stop()
        if graph.killed:
            print(f"bee up: {', '.join(graph.killed)} did not stop on SIGINT within 10 s: killed",
                  file=sys.stderr, flush=True)
    return code
