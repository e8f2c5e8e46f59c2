"""The graph split over two "hosts" (network namespaces joined by a veth pair), and who can see it.

Each namespace has its own loopback and one veth end; DDS traffic between them crosses the veth
over UDP (FASTDDS_BUILTIN_TRANSPORTS=UDPv4: no shared-memory shortcut through the common /dev/shm,
which two real machines would not have). Needs root (CI runs as root) for `ip netns`.
"""
from __future__ import annotations

import importlib
import itertools
import json
import os
import subprocess
import sys
import time

import pytest

from conftest import ROOT

from rclpy.serialization import deserialize_message

from bee_record.bag_read import open_bag

pytestmark = pytest.mark.graph

SPLIT = ROOT / "tests" / "integration" / "split_hover.py"
PLANT_HOST_NODES = "plant_simulator,mocap_emulator"     # the mocap/plant "host"; the rest on the control host
_ns_counter = itertools.count()


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def two_hosts(ros_env):
    """Two network namespaces (plant, ctrl) joined by a veth pair, 10.x.y.1 and 10.x.y.2; always deleted."""
    tag = f"{os.getpid() % 10000}{next(_ns_counter)}"
    plant, ctrl = f"bfplant{tag}", f"bfctrl{tag}"
    octet = int(ros_env["ROS_DOMAIN_ID"])          # unique per test (domain lock): no address clash
    addr = {plant: f"10.{octet}.77.1", ctrl: f"10.{octet}.77.2"}
    made = []
    try:
        for ns in (plant, ctrl):
            _ip("netns", "add", ns)
            made.append(ns)
        _ip("link", "add", f"v{tag}p", "type", "veth", "peer", "name", f"v{tag}c")
        for ns, dev in ((plant, f"v{tag}p"), (ctrl, f"v{tag}c")):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", addr[ns] + "/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
        yield plant, ctrl, addr
    finally:
        for ns in made:      # deleting a namespace deletes its veth end and with it the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _env(ros_env, **kw):
    env = dict(os.environ)
    env.update(ros_env)
    env.pop("ROS_STATIC_PEERS", None)
    env.update(kw)
    return env


def _fly(out, env, netns=None, other_ns="none", remote="", seed=5, duration_s=0.6, mode="hover"):
    """split_hover.py's hover: (outcome, record path); in mode perch also the perching attempt's outcome,
    record path and the ILC server's answer (dict)."""
    cmd = [sys.executable, str(SPLIT), str(out), other_ns, remote, str(seed), str(duration_s), mode]
    if netns:
        cmd = ["ip", "netns", "exec", netns] + cmd
    p = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    lines = p.stdout.strip().splitlines()
    if mode == "hover":
        return tuple(lines[-2:])
    return lines[-5], lines[-4], lines[-3], lines[-2], json.loads(lines[-1])


def _value(v):
    """A message's content as nested tuples of field names and reprs (floats exactly: repr round-trips)."""
    if hasattr(v, "get_fields_and_field_types"):
        return tuple((f, _value(getattr(v, f))) for f in v.get_fields_and_field_types())
    if isinstance(v, (str, bytes, int, float, bool)):
        return repr(v)
    if hasattr(v, "item") and not hasattr(v, "__len__"):       # a numpy scalar
        return repr(v.item())
    return tuple(_value(x) for x in v)


def _payloads(record, topic):
    """Every message of ``topic`` in ``record``, deserialised, field by field. Not the raw CDR bytes: their
    alignment padding is not written by the serialiser (a padding byte after a string held 'e' in one record
    and 0 in the other, same message content)."""
    bag = open_bag(record)
    pkg, kind, name = bag.topics()[topic].split("/")
    cls = getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    return [_value(deserialize_message(m.data, cls)) for m in bag.messages([topic])]


_one_host: dict = {}     # the one-host reference hover, flown once per test session (lockstep: deterministic)
HOVER_TOPICS = ("/bee/truth/odom", "/bee/mocap/pose", "/bee/control/wrench", "/bee/drive")
PERCH_TOPICS = HOVER_TOPICS + ("/bee/control/state", "/bee/flight/event", "/bee/ilc/feedforward")


def _same_records(one, split, topics, what):
    for topic in topics:
        a, b = _payloads(one, topic), _payloads(split, topic)
        assert len(a) > (100 if topic in HOVER_TOPICS else 0), (what, topic, len(a))
        assert a == b, f"{what}: {topic}: split graph differs from one host ({len(a)} vs {len(b)} messages)"


def test_a_hover_and_one_ilc_iteration_split_over_two_hosts_are_the_one_host_run(ros_env, two_hosts, tmp_path):
    """Simulator + mocap emulator on one host, controller + mapper + recorder + ILC server and the campaign's
    client on the other, discovery range SUBNET (multicast over the veth). One graph flies the hover, then one
    ILC iteration as the campaign does: a perching attempt with no feedforward and the ILC server's update
    from its record. Compared exactly with the same lockstep flights on one host (lockstep is deterministic
    within one machine): every recorded message field by field (_payloads); the ILC server then computes on this
    machine from identical input, so its answer is identical, the U_d file of iteration 1 (a reproducible .npz,
    ilc_state.npz_bytes) has the same sha256, and the index entry the same content but for its wall-clock time
    and record path."""
    plant, ctrl, _ = two_hosts
    one = _fly(tmp_path / "one_host", _env(ros_env), mode="perch")
    _one_host.setdefault("outcome", one[0])
    _one_host.setdefault("record", one[1])
    net = _env(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    split = _fly(tmp_path / "split", net, netns=ctrl, other_ns=plant, remote=PLANT_HOST_NODES, mode="perch")
    (h1, hrec1, o1, rec1, ilc1), (h2, hrec2, o2, rec2, ilc2) = one, split
    assert h1 == h2 == "timeout", (h1, h2)                                  # both flew the whole hover
    _same_records(hrec1, hrec2, HOVER_TOPICS, "hover")
    assert o1 == o2 and o1 in ("crashed", "bounced", "landed", "timeout"), (o1, o2)   # failed: learnt from
    assert ilc1["accepted"] and ilc1["iteration"] == 1 and ilc1["entries"] == 1, ilc1
    assert ilc1["samples_used"] > 100 and ilc1["ud_sha256"], ilc1
    assert ilc2 == ilc1, (ilc1, ilc2)            # same answer, same committed U_d file and index entry
    _same_records(rec1, rec2, PERCH_TOPICS, "perching attempt")


def test_a_hover_split_over_two_hosts_found_by_static_peers_is_the_one_host_hover(ros_env, two_hosts, tmp_path,
                                                                               tmp_path_factory):
    """The other way of joining the network: discovery range LOCALHOST with the other host named in
    ROS_STATIC_PEERS (unicast). Fresh namespaces (stale discovery entries of one graph would make the next
    refuse its domain); the one-host hover is the one the test above flew, when it ran."""
    plant, ctrl, addr = two_hosts
    if "record" not in _one_host:
        _one_host["outcome"], _one_host["record"] = _fly(tmp_path_factory.mktemp("one_host"), _env(ros_env))
    net = _env(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
               ROS_STATIC_PEERS=f"{addr[plant]};{addr[ctrl]}")
    outcome, record = _fly(tmp_path / "split", net, netns=ctrl, other_ns=plant, remote=PLANT_HOST_NODES)
    assert _one_host["outcome"] == outcome == "timeout", (_one_host, outcome)   # both flew the whole hover
    _same_records(_one_host["record"], record, HOVER_TOPICS, "static peers")


_OBSERVER = r"""
import sys, time, rclpy
rclpy.init()
n = rclpy.create_node("bf_observer")
want, other, hold_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
deadline, seen_at = time.monotonic() + 60.0, None
while time.monotonic() < deadline:
    rclpy.spin_once(n, timeout_sec=0.1)
    names = set(n.get_node_names())
    if other in names:
        print("SEEN", other); sys.exit(0)
    if want in names and seen_at is None:
        seen_at = time.monotonic(); print("SEEN", want, flush=True)
    if seen_at is not None and time.monotonic() - seen_at > hold_s:
        sys.exit(0)
print("NOT SEEN", want); sys.exit(0)
"""


def test_a_node_started_by_bee_run_is_not_discoverable_from_another_host_unless_opted_in(ros_env, two_hosts):
    """./bee run with the default environment stays on its host; the same node with
    ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (the explicit opt-in) is seen from the other host, which
    bounds how long the default one had to show up."""
    plant, ctrl, _ = two_hosts
    base = _env(ros_env, FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    base.pop("ROS_AUTOMATIC_DISCOVERY_RANGE")           # what a user's shell has: nothing set
    procs = []
    try:
        for name, extra in (("bf_private", {}), ("bf_shared", {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})):
            procs.append(subprocess.Popen(
                ["ip", "netns", "exec", plant, str(ROOT / "bee"), "run", "bee_sim", "mocap_emulator_node",
                 "--ros-args", "-r", f"__node:={name}", "-p", "use_sim_time:=true"],
                env={**base, **extra}, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True))
        obs = subprocess.run(["ip", "netns", "exec", ctrl, sys.executable, "-c", _OBSERVER,
                              "bf_shared", "bf_private", "3.0"],
                             env=_env(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
                                      FASTDDS_BUILTIN_TRANSPORTS="UDPv4"),
                             capture_output=True, text=True, timeout=120)
        assert obs.returncode == 0, obs.stderr[-2000:]
        assert "SEEN bf_shared" in obs.stdout, obs.stdout       # the opted-in node crosses the veth
        assert "SEEN bf_private" not in obs.stdout, obs.stdout  # the default one does not
    finally:
        for p in procs:
            try:
                os.killpg(p.pid, 9)
            except ProcessLookupError:
                pass
            p.wait(10)
