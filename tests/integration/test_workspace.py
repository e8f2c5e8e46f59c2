"""The workspace as users see it: built executables, ./bee run, parameter refusal, a graph."""
from __future__ import annotations

import ast
import importlib
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT, processes_on_domain, wait_for

PACKAGES = ["bee_control", "bee_sim", "bee_record", "bee_ilc", "bee_experiments", "bee_tools"]  # bee_common: none


def entry_points(pkg: str) -> dict[str, str]:
    """Console-script name -> module of the package's setup.py (parsed, not imported)."""
    tree = ast.parse((ROOT / "ros2_ws" / "src" / pkg / "setup.py").read_text())
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and " = " in node.value \
                and ":" in node.value:
            name, target = node.value.split(" = ")
            names[name.strip()] = target.split(":")[0].strip()
    assert names, f"no console_scripts found in {pkg}/setup.py"
    return names


@pytest.mark.process
@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_entry_point_is_installed_and_answers_help(pkg):
    install = ROOT / "ros2_ws" / "install" / pkg / "lib" / pkg
    for exe, module in entry_points(pkg).items():
        path = install / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
        out = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, f"{exe} --help failed:\n{out.stdout}\n{out.stderr}"
        assert "Usage" in out.stdout or "usage" in out.stdout, f"{exe} --help printed no usage"
        for group in getattr(importlib.import_module(module), "GROUPS", ()):   # nodes: every group they declare
            assert f"{group.prefix}" in out.stdout, f"{exe} --help does not list the {group.prefix} parameters"


@pytest.mark.process
def test_bee_run_resolves_through_the_ament_index():
    out = subprocess.run([str(ROOT / "bee"), "run", "bee_control", "drive_mapper_node", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "mapper.v_rail_v" in out.stdout
    bad = subprocess.run([str(ROOT / "bee"), "run", "bee_control", "no_such_node"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0
    assert "no executable 'no_such_node'" in bad.stderr


@pytest.mark.graph
def test_out_of_range_parameter_is_refused_with_its_name(launch):
    node = launch("bee_sim", "plant_simulator_node", "--ros-args",
                  "--params-file", str(ROOT / "config" / "robot.yaml"),
                  "--params-file", str(ROOT / "config" / "sim.yaml"),
                  "-p", "sim.dt_s:=5.0")
    code = node.wait_exit(60)
    assert code == 2
    assert "sim.dt_s" in node.output()
    assert "range" in node.output()


@pytest.mark.graph
def test_window_off_the_truth_grid_is_refused_with_its_name(launch):
    node = launch("bee_sim", "plant_simulator_node", "--ros-args",
                  "--params-file", str(ROOT / "config" / "robot.yaml"),
                  "--params-file", str(ROOT / "config" / "sim.yaml"),
                  "-p", "sim.window_steps:=30")
    assert node.wait_exit(60) == 2
    assert "sim.window_steps" in node.output() and "sim.truth_period_steps" in node.output()


@pytest.mark.graph
def test_unknown_parameter_is_refused_with_its_name(launch):
    node = launch("bee_control", "drive_mapper_node", "--ros-args",
                  "--params-file", str(ROOT / "config" / "mapper.yaml"),
                  "-p", "mapper.rail_voltz:=300.0")
    code = node.wait_exit(60)
    assert code == 2
    assert "mapper.rail_voltz" in node.output()


@pytest.mark.graph
def test_custom_topic_and_service_between_packages(launch, rclpy_node, tmp_path):
    """bee_control's mapper answers WrenchBlock with DriveSignal; bee_ilc's recorder records it
    after a StartRecording service call; the bag read back holds exactly what was sent."""
    from bee_msgs.msg import DriveSignal, WrenchBlock
    from bee_msgs.srv import StartRecording
    from std_srvs.srv import Trigger
    from bee_common.qos import STREAM_QOS
    from bee_record.bag_read import open_bag

    launch("bee_control", "drive_mapper_node", "--ros-args",
           "--params-file", str(ROOT / "config" / "mapper.yaml"))
    launch("bee_record", "flight_recorder_node", "--ros-args", "-p", f"recorder.root:={tmp_path}",
           "-p", "recorder.topics:=/bee/control/wrench,/bee/drive")
    got = []
    rclpy_node.create_subscription(DriveSignal, "/bee/drive", got.append, STREAM_QOS)
    pub = rclpy_node.create_publisher(WrenchBlock, "/bee/control/wrench", STREAM_QOS)
    start = rclpy_node.create_client(StartRecording, "/bee/recorder/start")
    stop = rclpy_node.create_client(Trigger, "/bee/recorder/stop")
    wait_for(lambda: start.service_is_ready() and stop.service_is_ready()
             and pub.get_subscription_count() >= 2                        # mapper + recorder
             and rclpy_node.count_subscribers("/bee/drive") >= 2          # this probe + recorder
             and rclpy_node.count_publishers("/bee/drive") >= 1, 30, "mapper and recorder discovery",
             spin=rclpy_node.spin_once)
    # Discovery seen from this probe is not the mapper's writer having matched the recorder's
    # reader (CI once lost the whole burst that way): feed warm-up blocks, before recording, until
    # the recorder's own diagnostics say drive signals from the mapper reach it.
    from diagnostic_msgs.msg import DiagnosticArray
    recorder_drive = []

    def on_diag(arr):
        for st in arr.status:
            if st.name == "flight_recorder":
                recorder_drive.extend(int(kv.value) for kv in st.values if kv.key == "received_bee_drive")
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)

    last_warm = [0.0]

    def warm_up_reached_recorder():
        if time.monotonic() - last_warm[0] > 0.05:
            warm = WrenchBlock(dt_s=1e-4, armed=False)     # one sample: told apart from the flight's 20
            warm.thrust_n = warm.torque_x_n_m = warm.torque_y_n_m = warm.torque_z_n_m = [0.0]
            pub.publish(warm)
            last_warm[0] = time.monotonic()
        return any(n > 0 for n in recorder_drive)
    wait_for(warm_up_reached_recorder, 30, "mapper output reaching the recorder",
             spin=rclpy_node.spin_once)
    answers = []

    def started():
        fut = start.call_async(StartRecording.Request(name="skeleton/flight_000"))
        wait_for(fut.done, 10, "StartRecording response", spin=rclpy_node.spin_once)
        answers.append(fut.result().message)
        return fut.result().success or not fut.result().message.startswith("discovering")
    wait_for(started, 20, "the recorder to accept the recording", poll_s=0.05)
    assert answers[-1] == "recording", answers
    n_blocks = 25
    for k in range(n_blocks):
        msg = WrenchBlock(dt_s=1e-4, armed=True, sequence=k)
        msg.header.stamp.nanosec = k * 2_000_000
        msg.thrust_n = [1.0e-3] * 20
        msg.torque_x_n_m = [0.0] * 20
        msg.torque_y_n_m = [0.0] * 20
        msg.torque_z_n_m = [0.0] * 20
        pub.publish(msg)
    flight = lambda: [d for d in got if len(d.voltage_left_v) == 20]     # noqa: E731
    wait_for(lambda: len(flight()) >= n_blocks, 20, "drive blocks from the mapper",
             spin=rclpy_node.spin_once)
    assert len(flight()) == n_blocks
    assert all(0.0 <= v <= 300.0 for d in flight() for v in d.voltage_left_v + d.voltage_right_v)
    result = {}

    def stopped():
        f = stop.call_async(Trigger.Request())
        wait_for(f.done, 10, "stop response", spin=rclpy_node.spin_once)
        result["r"] = f.result()
        return f.result().success
    wait_for(stopped, 20, "the recorder to close the bag", poll_s=0.05)
    bag = open_bag(result["r"].message)
    from rclpy.serialization import deserialize_message
    sizes = {"/bee/control/wrench": [], "/bee/drive": []}
    for m in bag.messages():
        cls = WrenchBlock if m.topic == "/bee/control/wrench" else DriveSignal
        msg = deserialize_message(m.data, cls)
        sizes[m.topic].append(len(msg.thrust_n if cls is WrenchBlock else msg.voltage_left_v))
    # every flight block recorded on both topics; at most a straggling warm-up block besides
    assert sizes["/bee/control/wrench"].count(20) == n_blocks
    assert sizes["/bee/drive"].count(20) == n_blocks
    assert set(sizes["/bee/drive"]) <= {1, 20} and set(sizes["/bee/control/wrench"]) <= {1, 20}
    assert sum(bag.counts().values()) == sum(len(v) for v in sizes.values())


def _bee_up(ros_env, *args, preexec_fn=None):
    env = dict(os.environ)
    env.update(ros_env)
    return subprocess.Popen([str(ROOT / "bee"), "up", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=ROOT, start_new_session=True, preexec_fn=preexec_fn)


def _sigint_ignored_and_blocked() -> None:
    """What ./bee up may inherit: a shell's background job ignores SIGINT, a parent may block it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


def _listed(node):
    return [n for n, _ in node.get_node_names_and_namespaces()]


def _listed_fresh(ros_env, probe) -> list[str]:
    """Node names as a new participant sees them once discovery has run (it has found ``probe``, a live
    node of this test). A long-lived observer's graph cache can keep the nodes of a participant that left
    for good: rmw_fastrtps adds a participant's nodes from its ros_discovery_info samples without checking
    that the participant is still there, so a sample taken after the participant's removal (the taking
    thread starved, the writer's last, empty update lost with the writer) re-adds nodes that nothing will
    ever remove again. A fresh participant only hears live writers: what `ros2 node list --no-daemon`
    shows a user."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node(f"fresh_observer_{os.getpid()}", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        wait_for(lambda: probe.get_name() in _listed(node), 30, "a fresh observer to discover the probe",
                 spin=lambda: ex.spin_once(timeout_sec=0.05))
        deadline = time.monotonic() + 1.0                       # answers of other live participants
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        names = _listed(node)
        ex.shutdown()
        node.destroy_node()
        return names
    finally:
        ctx.try_shutdown()


GRAPH_NODES = ["plant_simulator", "mocap_emulator", "controller", "drive_mapper", "flight_recorder", "ilc_server"]


@pytest.mark.graph
def test_bee_up_starts_the_graph_and_ctrl_c_stops_every_node(ros_env, rclpy_node):
    # started with SIGINT ignored and blocked (inherited by ./bee and, without care, by every node): Ctrl-C
    # must still stop the graph (two fresh-clone runs saw ./bee up ignore it for 60 s inside the full suite)
    proc = _bee_up(ros_env, "sim_lockstep.yaml", preexec_fn=_sigint_ignored_and_blocked)
    try:
        wait_for(lambda: set(GRAPH_NODES) <= set(_listed(rclpy_node)), 90, "the six nodes of the graph",
                 spin=rclpy_node.spin_once)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, out + err
        assert "Ctrl-C stops all" in out and "stopping" in out
        assert "did not stop on SIGINT" not in err, err   # every node stopped within its 10 s grace
        # no process of the graph outlived ./bee up (children, or grandchildren outside its process groups)
        assert processes_on_domain(ros_env["ROS_DOMAIN_ID"]) == [], err
        # every node left the graph, as a new participant sees it (see _listed_fresh for why not this
        # test's long-lived probe); a node that had to be killed (said on stderr) stays listed for other
        # participants until its DDS lease expires (20 s), hence the deadline
        wait_for(lambda: not set(GRAPH_NODES) & set(_listed_fresh(ros_env, rclpy_node)), 60,
                 f"the nodes to leave (bee up said: {err.strip()!r})", poll_s=1.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


@pytest.mark.graph
def test_a_sigkilled_bee_up_takes_every_node_with_it(ros_env, rclpy_node):
    """SIGKILL leaves ./bee no chance to stop its graph, and the nodes run in sessions of their own: only
    the parent-death signal (SIGTERM) set before exec stops them. Deadline: a node exits within ~1.5 s of
    SIGTERM (test_executor allows 10 s under load), plus the time for /proc to show it gone."""
    proc = _bee_up(ros_env, "sim_lockstep.yaml", "--domain-check-s", "0")
    try:
        wait_for(lambda: set(GRAPH_NODES) <= set(_listed(rclpy_node)), 90, "the six nodes of the graph",
                 spin=rclpy_node.spin_once)
        children = [p for p in processes_on_domain(ros_env["ROS_DOMAIN_ID"])
                    if int(p.split(":")[0]) != proc.pid]
        assert len(children) >= len(GRAPH_NODES), children
        os.kill(proc.pid, signal.SIGKILL)        # ./bee execs python: this is the graph runner itself
        proc.wait(10)
        try:
            wait_for(lambda: processes_on_domain(ros_env["ROS_DOMAIN_ID"]) == [], 15,
                     "every node of the killed runner to exit", poll_s=0.1)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; still running: {processes_on_domain(ros_env['ROS_DOMAIN_ID'])}")
    finally:
        for line in processes_on_domain(ros_env["ROS_DOMAIN_ID"]):   # never leave a graph behind
            try:
                os.killpg(int(line.split(":")[0]), signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _stray_mapper(launch):
    launch("bee_control", "drive_mapper_node", "--ros-args", "--params-file", str(ROOT / "config" / "mapper.yaml"),
           "-r", "__node:=drive_mapper")


@pytest.mark.graph
def test_bee_up_refuses_a_domain_with_a_graph_on_it(launch, ros_env, rclpy_node):
    _stray_mapper(launch)
    wait_for(lambda: "drive_mapper" in _listed(rclpy_node), 30, "the stray mapper", spin=rclpy_node.spin_once)
    # the probe stops at its first hit; a long listen makes the outcome independent of discovery speed
    proc = _bee_up(ros_env, "sim_lockstep.yaml", "--domain-check-s", "60")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, out + err
    assert f"drive_mapper already run on ROS_DOMAIN_ID {ros_env['ROS_DOMAIN_ID']}" in err
    assert "nothing started" in err and "Ctrl-C stops all" not in out
    assert _listed(rclpy_node).count("drive_mapper") == 1


@pytest.mark.graph
def test_bee_up_stops_its_graph_when_another_appears_on_the_domain(launch, ros_env, rclpy_node):
    """Discovery can miss a running graph for seconds (or it starts later): the watch during the run
    stops this graph instead of letting two mappers drive one robot."""
    proc = _bee_up(ros_env, "sim_lockstep.yaml")
    try:
        wait_for(lambda: set(GRAPH_NODES) <= set(_listed(rclpy_node)), 90, "the six nodes of the graph",
                 spin=rclpy_node.spin_once)
        _stray_mapper(launch)
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 1, out + err
        assert "Ctrl-C stops all" in out
        assert f"drive_mapper already run on ROS_DOMAIN_ID {ros_env['ROS_DOMAIN_ID']}" in err
        assert "stopping this graph" in err
        # the graph's nodes left; the stray one (not ours to stop) is still there
        try:
            wait_for(lambda: (lambda names: names.count("drive_mapper") == 1
                              and not (set(GRAPH_NODES) - {"drive_mapper"}) & set(names))(
                         _listed_fresh(ros_env, rclpy_node)), 60, "the graph's nodes to leave", poll_s=1.0)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; still listed: {sorted(_listed_fresh(ros_env, rclpy_node))}; "
                                 f"bee up said: {err!r}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
