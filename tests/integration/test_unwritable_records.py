"""A records root that is read-only or fills up: the recorder process says so naming the path, never leaves
a half-written record, keeps the records it closed before, and stays up (it owns no drive, but the campaign
needs its answer). The file systems are made in a mount namespace of the recorder only (CI runs as root, and
root ignores permission bits); the test reads them through /proc/<pid>/root."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
from pathlib import Path

import pytest

from conftest import ROOT, _all_procs, _kill, processes_on_domain, wait_for

pytestmark = pytest.mark.graph

SAMPLES = 1000            # one DriveSignal: 3 x 1000 float64 = 24 kB uncompressed (the recorder writes raw)
TMPFS_BYTES = 1 << 20     # the full case: 1 MiB holds the first record (10 messages) but not 200


def _start_recorder(ros_env, root: Path, mount: str, log: Path) -> subprocess.Popen:
    from bee_common.graph_runner import resolve_executable
    exe = resolve_executable("bee_record", "flight_recorder_node")
    script = f'{mount} && exec "$@"'
    cmd = ["unshare", "-m", "sh", "-c", script, "sh", str(exe), "--ros-args", "-r", "__node:=flight_recorder",
           "--params-file", str(ROOT / "config" / "recorder.yaml"),
           "-p", f"recorder.root:={root}", "-p", "recorder.compression:=none", "-p", "recorder.topics:=/bee/drive"]
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
                                env={**os.environ, **ros_env, "R": str(root)})
    _all_procs.append(proc)
    return proc


class _Client:
    def __init__(self, node):
        from bee_common.qos import STREAM_QOS
        from bee_msgs.msg import DriveSignal
        from bee_msgs.srv import StartRecording
        from std_srvs.srv import Trigger
        self.node, self.DriveSignal, self.StartRecording, self.Trigger = node, DriveSignal, StartRecording, Trigger
        self.pub = node.create_publisher(DriveSignal, "/bee/drive", STREAM_QOS)
        self.start_cli = node.create_client(StartRecording, "/bee/recorder/start")
        self.stop_cli = node.create_client(Trigger, "/bee/recorder/stop")

    def call(self, cli, req):
        wait_for(cli.service_is_ready, 30, cli.srv_name, spin=self.node.spin_once)
        fut = cli.call_async(req)
        wait_for(fut.done, 10, f"answer of {cli.srv_name}", spin=self.node.spin_once)
        return fut.result()

    def start(self, name: str):
        r = {}

        def answered():
            r["r"] = self.call(self.start_cli, self.StartRecording.Request(name=name))
            return not r["r"].message.startswith("discovering")
        wait_for(answered, 30, "the recorder to match the publisher", poll_s=0.1)
        return r["r"]

    def stop(self):
        r = {}

        def answered():
            r["r"] = self.call(self.stop_cli, self.Trigger.Request())
            return r["r"].message != "draining"
        wait_for(answered, 30, "the recorder to finish", poll_s=0.05)
        return r["r"]

    def publish(self, n: int) -> None:
        for k in range(n):
            m = self.DriveSignal(dt_s=1e-4, sequence=k)
            m.voltage_left_v = [float(k + i) for i in range(SAMPLES)]
            m.voltage_right_v = m.voltage_left_v
            m.carrier_phase_rad = m.voltage_left_v
            self.pub.publish(m)
            self.node.spin_once(timeout_sec=0.0)


def _digest(d: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}


def _stop(proc: subprocess.Popen) -> None:
    _kill(proc)
    assert proc.returncode is not None


def test_a_records_root_that_fills_up_loses_only_the_record_being_written(ros_env, rclpy_node, tmp_path):
    from bee_record.bag_read import open_bag
    root = tmp_path / "flights"
    root.mkdir()
    proc = _start_recorder(ros_env, root, f'mount -t tmpfs -o size={TMPFS_BYTES} tmpfs "$R"',
                           tmp_path / "recorder.log")
    try:
        seen = lambda p: Path(f"/proc/{proc.pid}/root") / p.relative_to("/")   # noqa: E731 - inside its namespace
        c = _Client(rclpy_node)
        assert c.start("f0").success
        c.publish(10)
        first = c.stop()
        assert first.success, first.message
        f0 = seen(Path(first.message))
        before = _digest(f0)
        n0 = sum(open_bag(f0).counts().values())
        assert n0 > 0 and "metadata.yaml" in before

        assert c.start("f1").success           # room for the header, not for the flight
        c.publish(200)
        r = c.stop()
        assert not r.success, r.message
        f1 = root / "f1"
        assert r.message.startswith(f"record failed: cannot write {f1}: No space left on device"), r.message
        assert "was removed" in r.message
        assert not seen(f1).exists()           # nothing half-written
        assert _digest(f0) == before and sum(open_bag(f0).counts().values()) == n0   # the earlier record intact
        assert proc.poll() is None, "the recorder died"
        # the space is free again: the next record opens and closes as before
        assert c.start("f2").success
        c.publish(5)
        assert c.stop().success
    finally:
        _stop(proc)
        if proc.returncode not in (0, -signal.SIGINT):
            print((tmp_path / "recorder.log").read_text()[-3000:])


def test_a_read_only_records_root_refuses_the_record_naming_the_path(ros_env, rclpy_node, tmp_path):
    from bee_record.bag import BagWriter
    from bee_record.bag_read import open_bag
    root = tmp_path / "flights"
    with BagWriter(root / "earlier") as w:    # a record of an earlier session, before the root went read-only
        w.add_topic("/bee/drive", "bee_msgs/msg/DriveSignal", [])
        w.write("/bee/drive", b"\0\1\0\0" + bytes(60), 1, 1)
    before = _digest(root / "earlier")
    proc = _start_recorder(ros_env, root, 'mount --bind -o ro "$R" "$R"', tmp_path / "recorder.log")
    try:
        c = _Client(rclpy_node)
        r = c.start("f1")
        assert not r.success and r.path == ""
        assert "Read-only file system" in r.message and str(root / "f1") in r.message, r.message
        assert sorted(p.name for p in root.iterdir()) == ["earlier"]
        assert _digest(root / "earlier") == before and sum(open_bag(root / "earlier").counts().values()) == 1
        assert proc.poll() is None
    finally:
        _stop(proc)


def test_a_hover_whose_output_folder_fills_up_ends_with_the_record_failure_named(ros_env, tmp_path):
    """./bee hover into a 384 KiB file system: room for the graph's logs and ILC state, not for the 2.5 s
    flight's record (~1 MB). The flight flies to its end unrecorded, ./bee exits 1 with one line naming the
    record and the reason, no half-written record is left, and nothing is left running."""
    import sys
    d = tmp_path / "out"
    d.mkdir()
    script = ('mount -t tmpfs -o size=384k tmpfs "$D" && { "$@"; rc=$?; find "$D" -type f | sort > "$D.files"; '
              'exit $rc; }')
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", sys.executable,
                           str(ROOT / "tools" / "bee_cli.py"), "hover", "--duration", "2.5", "--out", str(d / "h")],
                          capture_output=True, text=True, timeout=600, cwd=ROOT,
                          env={**os.environ, **ros_env, "D": str(d)})
    err = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert proc.returncode == 1, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert len(err) == 1 and "record failed: cannot write" in err[0] and "No space left on device" in err[0], err
    assert "Traceback" not in proc.stdout + proc.stderr
    files = (tmp_path / "out.files").read_text().split()
    assert not [f for f in files if "/flights/" in f], files            # nothing half-written
    assert processes_on_domain(ros_env["ROS_DOMAIN_ID"]) == []
