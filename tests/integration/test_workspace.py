"""The workspace as users see it: built executables, ./bee run, parameter refusal, a graph."""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT, wait_for

PACKAGES = ["bee_control", "bee_sim", "bee_ilc"]


def entry_points(pkg: str) -> list[str]:
    """Console-script names declared in the package's setup.py (parsed, not imported)."""
    tree = ast.parse((ROOT / "ros2_ws" / "src" / pkg / "setup.py").read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and " = " in node.value \
                and ":" in node.value:
            names.append(node.value.split(" = ")[0].strip())
    assert names, f"no console_scripts found in {pkg}/setup.py"
    return names


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_entry_point_is_installed_and_answers_help(pkg):
    install = ROOT / "ros2_ws" / "install" / pkg / "lib" / pkg
    for exe in entry_points(pkg):
        path = install / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
        out = subprocess.run([str(path), "--help"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, f"{exe} --help failed:\n{out.stdout}\n{out.stderr}"
        assert "Usage" in out.stdout or "usage" in out.stdout, f"{exe} --help printed no usage"


def test_bee_run_resolves_through_the_ament_index():
    out = subprocess.run([str(ROOT / "bee"), "run", "bee_control", "drive_mapper_node", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "mapper.rail_v" in out.stdout or "mapper." in out.stdout
    bad = subprocess.run([str(ROOT / "bee"), "run", "bee_control", "no_such_node"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0
    assert "no executable 'no_such_node'" in bad.stderr


def test_out_of_range_parameter_is_refused_with_its_name(launch):
    node = launch("bee_sim", "plant_simulator_node", "--ros-args",
                  "--params-file", str(ROOT / "config" / "robot.yaml"),
                  "--params-file", str(ROOT / "config" / "sim.yaml"),
                  "-p", "sim.dt_s:=5.0")
    code = node.wait_exit(60)
    assert code == 2
    assert "sim.dt_s" in node.output()
    assert "range" in node.output()


def test_unknown_parameter_is_refused_with_its_name(launch):
    node = launch("bee_control", "drive_mapper_node", "--ros-args",
                  "--params-file", str(ROOT / "config" / "mapper.yaml"),
                  "-p", "mapper.rail_voltz:=300.0")
    code = node.wait_exit(60)
    assert code == 2
    assert "mapper.rail_voltz" in node.output()


def test_custom_topic_and_service_between_packages(launch, rclpy_node, tmp_path):
    """bee_control's mapper answers WrenchBlock with DriveSignal; bee_ilc's recorder records it
    after a StartRecording service call; the bag read back holds exactly what was sent."""
    from bee_msgs.msg import DriveSignal, WrenchBlock
    from bee_msgs.srv import StartRecording
    from std_srvs.srv import Trigger
    from bee_control.qos import STREAM_QOS
    from bee_ilc.bag_read import open_bag

    launch("bee_control", "drive_mapper_node", "--ros-args",
           "--params-file", str(ROOT / "config" / "mapper.yaml"))
    launch("bee_ilc", "recorder_node", "--ros-args", "-p", f"recorder.root:={tmp_path}",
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
    fut = start.call_async(StartRecording.Request(name="skeleton/flight_000"))
    wait_for(fut.done, 10, "StartRecording response", spin=rclpy_node.spin_once)
    assert fut.result().success, fut.result().message
    n_blocks = 25
    for k in range(n_blocks):
        msg = WrenchBlock(dt_s=1e-4, armed=True, sequence=k)
        msg.header.stamp.nanosec = k * 2_000_000
        msg.thrust_n = [1.0e-3] * 20
        msg.torque_x_nm = [0.0] * 20
        msg.torque_y_nm = [0.0] * 20
        msg.torque_z_nm = [0.0] * 20
        pub.publish(msg)
    wait_for(lambda: len(got) >= n_blocks, 20, "drive blocks from the mapper", spin=rclpy_node.spin_once)
    assert all(len(d.voltage_left_v) == 20 for d in got)
    assert all(0.0 <= v <= 300.0 for d in got for v in d.voltage_left_v + d.voltage_right_v)
    result = {}

    def stopped():
        f = stop.call_async(Trigger.Request())
        wait_for(f.done, 10, "stop response", spin=rclpy_node.spin_once)
        result["r"] = f.result()
        return f.result().success
    wait_for(stopped, 20, "the recorder to close the bag", poll_s=0.05)
    bag = open_bag(result["r"].message)
    counts = bag.counts()
    assert counts["/bee/control/wrench"] == n_blocks
    assert counts["/bee/drive"] == n_blocks
