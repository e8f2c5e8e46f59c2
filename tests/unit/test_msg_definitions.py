"""Full ros2msg definitions: rosbag2's layout, lookup on install prefixes, custom packages."""
from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2McapWriter
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.msg import get_types_from_msg

from bee_record import msg_definitions as md

SHARE = Path(sys.prefix) / "share"
SEP = "\n" + "=" * 80 + "\n"
POSE_STAMPED_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"


def msg_text(pkg: str, name: str) -> str:
    return (SHARE / pkg / "msg" / f"{name}.msg").read_text()


def expected_pose_stamped() -> str:
    # rosbag2 keeps each type's dependencies in a sorted set and appends them depth-first:
    # PoseStamped -> {geometry_msgs/Pose, std_msgs/Header}; Pose -> {Point, Quaternion};
    # Header -> {builtin_interfaces/Time}.
    return (msg_text("geometry_msgs", "PoseStamped")
            + SEP + "MSG: geometry_msgs/Pose\n" + msg_text("geometry_msgs", "Pose")
            + SEP + "MSG: geometry_msgs/Point\n" + msg_text("geometry_msgs", "Point")
            + SEP + "MSG: geometry_msgs/Quaternion\n" + msg_text("geometry_msgs", "Quaternion")
            + SEP + "MSG: std_msgs/Header\n" + msg_text("std_msgs", "Header")
            + SEP + "MSG: builtin_interfaces/Time\n" + msg_text("builtin_interfaces", "Time"))


def make_prefix(root: Path, files: dict[str, str]) -> Path:
    """An install prefix with share/<pkg>/msg/<file> for each 'pkg/File.ext' key."""
    for rel, text in files.items():
        pkg, fname = rel.split("/")
        path = root / "share" / pkg / "msg" / fname
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


OUTER = """# Outer: a custom type. Words like Fake/Type in comments are not fields.
uint8 MODE_A = 1            # constant
string<=10 label
Inner[] items               # same-package type, unbounded sequence
Inner[2] pair
test_pkg/Inner qualified
geometry_msgs/Point[<=2] points
float64[] values
"""
INNER = "float64 value\nbuiltin_interfaces/Time stamp\n"


@pytest.fixture()
def custom_prefix(tmp_path: Path) -> Path:
    return make_prefix(tmp_path / "install", {"test_pkg/Outer.msg": OUTER,
                                              "test_pkg/Inner.msg": INNER})


def test_pose_stamped_matches_rosbag2_layout_and_hash():
    d = md.message_definition("geometry_msgs/msg/PoseStamped", prefixes=[sys.prefix])
    assert d.text == expected_pose_stamped()
    assert d.type_name == "geometry_msgs/msg/PoseStamped"
    assert d.encoding == "ros2msg"
    assert d.dependencies == ("geometry_msgs/Pose", "geometry_msgs/Point",
                              "geometry_msgs/Quaternion", "std_msgs/Header",
                              "builtin_interfaces/Time")
    assert d.type_hash == POSE_STAMPED_HASH


def test_short_type_name_gives_same_definition():
    a = md.message_definition("geometry_msgs/PoseStamped")
    b = md.message_definition("geometry_msgs/msg/PoseStamped")
    assert a == b


def test_type_without_dependencies_is_its_file():
    d = md.message_definition("std_msgs/msg/String")
    assert d.text == msg_text("std_msgs", "String")
    assert d.dependencies == ()
    assert d.type_hash.startswith("RIHS01_")


def test_shared_dependency_appears_once():
    d = md.message_definition("diagnostic_msgs/msg/DiagnosticArray")
    assert d.dependencies == ("diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue",
                              "std_msgs/Header", "builtin_interfaces/Time")
    for dep in d.dependencies:
        assert d.text.count(f"MSG: {dep}\n") == 1


def test_parse_dependencies_handles_comments_constants_bounds_and_primitives():
    deps = md.parse_dependencies(OUTER + "wstring w\nchar c\nbyte[4] b\n", "test_pkg")
    assert deps == ("geometry_msgs/Point", "test_pkg/Inner")


def test_custom_package_definition_order(custom_prefix: Path):
    d = md.message_definition("test_pkg/msg/Outer", prefixes=[custom_prefix, sys.prefix])
    assert d.dependencies == ("geometry_msgs/Point", "test_pkg/Inner", "builtin_interfaces/Time")
    assert d.text == (OUTER
                      + SEP + "MSG: geometry_msgs/Point\n" + msg_text("geometry_msgs", "Point")
                      + SEP + "MSG: test_pkg/Inner\n" + INNER
                      + SEP + "MSG: builtin_interfaces/Time\n"
                      + msg_text("builtin_interfaces", "Time"))
    assert d.type_hash == ""  # no .json beside the .msg


def test_custom_definition_round_trips_through_both_independent_parsers(custom_prefix: Path):
    d = md.message_definition("test_pkg/msg/Outer", prefixes=[custom_prefix, sys.prefix])
    inner = lambda v: {"value": v, "stamp": {"sec": 7, "nanosec": 9}}  # noqa: E731
    msg = {"label": "abc", "items": [inner(1.5), inner(-2.0), inner(3.25)],
           "pair": [inner(4.0), inner(5.0)], "qualified": inner(6.0),
           "points": [{"x": 1.0, "y": 2.0, "z": 3.0}], "values": [0.5, 0.25]}
    buf = io.BytesIO()
    writer = Ros2McapWriter(buf)  # mcap_ros2's encoder parses our schema text
    writer.write_message("/outer", writer.register_msgdef(d.type_name, d.text), msg,
                         log_time=1, publish_time=1)
    writer.finish()
    buf.seek(0)
    (_, _, raw, decoded), = make_reader(buf, decoder_factories=[DecoderFactory()]) \
        .iter_decoded_messages()
    assert decoded.label == "abc"
    assert [i.value for i in decoded.items] == [1.5, -2.0, 3.25]
    assert decoded.qualified.stamp.nanosec == 9
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(d.text, d.type_name))
    other = store.deserialize_cdr(raw.data, d.type_name)
    assert [i.value for i in other.items] == [1.5, -2.0, 3.25]
    assert [p.value for p in other.pair] == [4.0, 5.0]
    assert other.points[0].z == 3.0 and list(other.values) == [0.5, 0.25]
    assert other.MODE_A == 1


def test_type_hash_is_read_from_json_beside_msg(custom_prefix: Path):
    json_path = custom_prefix / "share" / "test_pkg" / "msg" / "Inner.json"
    json_path.write_text(json.dumps({"type_hashes": [
        {"type_name": "test_pkg/msg/Inner", "hash_string": "RIHS01_" + "ab" * 32},
        {"type_name": "builtin_interfaces/msg/Time", "hash_string": "RIHS01_" + "cd" * 32}]}))
    d = md.message_definition("test_pkg/msg/Inner", prefixes=[custom_prefix, sys.prefix])
    assert d.type_hash == "RIHS01_" + "ab" * 32


def test_ament_prefix_path_is_searched_in_order(tmp_path: Path, monkeypatch):
    first = make_prefix(tmp_path / "a", {"test_pkg/Inner.msg": "float64 first\n"})
    second = make_prefix(tmp_path / "b", {"test_pkg/Inner.msg": "float64 second\n",
                                          "test_pkg/Other.msg": "int32 only_in_b\n"})
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{first}:{second}")
    assert md.default_prefixes() == (first, second)
    assert md.message_definition("test_pkg/msg/Inner").text == "float64 first\n"
    assert md.message_definition("test_pkg/msg/Other").text == "int32 only_in_b\n"
    with pytest.raises(md.DefinitionNotFoundError):  # sys.prefix is not searched when set
        md.message_definition("std_msgs/msg/String")


def test_sys_prefix_is_the_default_when_ament_prefix_path_is_unset(monkeypatch):
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    assert md.default_prefixes() == (Path(sys.prefix),)


def test_missing_definitions_are_reported_with_what_needed_them(tmp_path: Path):
    prefix = make_prefix(tmp_path / "p", {"test_pkg/Broken.msg": "test_pkg/Gone g\n"})
    with pytest.raises(md.DefinitionNotFoundError, match="no_such_pkg/msg/Thing"):
        md.message_definition("no_such_pkg/msg/Thing", prefixes=[prefix])
    with pytest.raises(ValueError, match=r"'test_pkg/Gone' \(needed by test_pkg/Broken\)"):
        md.message_definition("test_pkg/msg/Broken", prefixes=[prefix])


@pytest.mark.parametrize("bad", ["PoseStamped", "a/b/c/d", "", "geometry_msgs/srv/X", 3])
def test_malformed_type_names_are_refused(bad):
    with pytest.raises(ValueError, match="type_name"):
        md.message_definition(bad)
