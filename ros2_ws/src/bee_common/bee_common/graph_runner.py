"""Start ROS executables and whole node graphs without the ros2 CLI (plain Python, no rclpy).

* :func:`resolve_executable` does what ``ros2 run`` does: find ``<pkg>`` in the ament index
  of the prefixes in ``AMENT_PREFIX_PATH`` and return ``<prefix>/lib/<pkg>/<exe>``.
* :class:`Graph` starts every node of a graph description (``config/graphs/*.yaml``) as its
  own OS process with its parameter files, prefixes each output line with the node name,
  stops everything on Ctrl-C, and stops the graph when a required node dies, naming it and
  its exit code.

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
        specs.append(NodeSpec(**entry))
    unknown = sorted(set(enable) - names)
    if unknown:
        raise GraphError(f"graph {path}: --enable names node(s) not in the graph: {unknown} "
                         f"(optional nodes: {sorted(s.name for s in specs if not s.enabled) or 'none'})")
    specs = [s for s in specs if s.enabled or s.name in enable]
    return str(doc.get("graph", path.stem)), specs


class Graph:
    """A running set of node processes."""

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
                                    errors="replace")
            self.procs[spec.name] = proc
            if spec.nice:
                try:   # before the node's interpreter starts its threads: they inherit it
                    os.setpriority(os.PRIO_PROCESS, proc.pid, spec.nice)
                except OSError as exc:
                    print(f"[graph] {spec.name}: niceness {spec.nice} not applied ({exc})", file=self.out, flush=True)
            t = threading.Thread(target=self._pump, args=(spec.name.ljust(width), proc), daemon=True)
            t.start()
            self._threads.append(t)

    def _pump(self, label: str, proc: subprocess.Popen) -> None:
        log = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log = open(self.log_dir / f"{label.strip()}.log", "a", encoding="utf-8")
        try:
            for line in proc.stdout:
                with self._lock:
                    self.out.write(f"[{label}] {line}" if line.endswith("\n") else f"[{label}] {line}\n")
                    self.out.flush()
                if log:
                    log.write(line)
        finally:
            if log:
                log.close()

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

    def domain_clash() -> bool:   # a graph-cache lookup: cheap at the wait's poll period
        clash[:] = watch.duplicates() if watch is not None else []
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
