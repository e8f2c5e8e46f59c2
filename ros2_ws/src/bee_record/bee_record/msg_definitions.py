"""Full ``ros2msg`` definitions of ROS 2 message types, as rosbag2 (Jazzy) stores them in MCAP.

The schema data of a rosbag2 MCAP channel is the root type's ``.msg`` text followed, for every
message type it depends on (found from the field types, in sorted order, depth-first, each type
once), by a newline, a line of 80 ``=``, ``MSG: pkg/Type`` and that type's ``.msg`` text.
This matches ``rosbag2_cpp::LocalMessageDefinitionSource::get_full_text`` (dependencies kept in a
sorted set), so e.g. ``geometry_msgs/msg/PoseStamped`` gives
PoseStamped, geometry_msgs/Pose, geometry_msgs/Point, geometry_msgs/Quaternion, std_msgs/Header,
builtin_interfaces/Time.

Files are looked up as ``<prefix>/share/<pkg>/msg/<Type>.msg`` under the prefixes of
``AMENT_PREFIX_PATH`` (first match wins, like the ament index) or, when it is unset, under
``sys.prefix`` (where the PyPI ROS wheels install them).  The RIHS01 type hash is read from the
``<Type>.json`` beside the ``.msg`` (written by rosidl_generator_type_description).

Plain Python, no rclpy.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
from pathlib import Path
from typing import Iterable, Sequence

SCHEMA_ENCODING = "ros2msg"
SEPARATOR = "=" * 80

# Every rosidl primitive type (a bounded string "string<=N" is reduced to "string" first).
PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring"})

_TYPE_NAME = re.compile(r"^([A-Za-z0-9_]+)/(?:msg/)?([A-Za-z0-9_]+)$")
_ARRAY_SUFFIX = re.compile(r"\[[^\]]*\]$")
_STRING_BOUND = re.compile(r"<=\d+$")
_MAX_DEPTH = 50


class DefinitionNotFoundError(ValueError):
    """A message type's ``.msg`` file was not found under any prefix."""


@dataclasses.dataclass(frozen=True)
class MessageDefinition:
    """The full definition of one message type.

    type_name: ``pkg/msg/Type`` (the MCAP schema name).
    encoding: ``ros2msg``.
    text: root ``.msg`` text followed by every dependency (see module docstring).
    type_hash: ``RIHS01_<hex>`` from the ``.json`` beside the ``.msg``, or ``""`` if absent.
    dependencies: ``pkg/Type`` of every appended dependency, in the order appended.
    """

    type_name: str
    encoding: str
    text: str
    type_hash: str
    dependencies: tuple[str, ...]


def split_type_name(type_name: str) -> tuple[str, str]:
    """``(package, Type)`` of ``pkg/msg/Type`` or ``pkg/Type``; ValueError naming ``type_name``."""
    if not isinstance(type_name, str):
        raise ValueError(f"type_name must be a string like 'pkg/msg/Type', got {type_name!r}")
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"type_name {type_name!r} is not of the form 'pkg/msg/Type' or 'pkg/Type'")
    return match.group(1), match.group(2)


def normalize_type_name(type_name: str) -> str:
    """``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``."""
    package, name = split_type_name(type_name)
    return f"{package}/msg/{name}"


def default_prefixes() -> tuple[Path, ...]:
    """Install prefixes searched by default: ``AMENT_PREFIX_PATH`` entries, else ``sys.prefix``."""
    env = os.environ.get("AMENT_PREFIX_PATH", "")
    prefixes = tuple(Path(p) for p in env.split(os.pathsep) if p)
    return prefixes if prefixes else (Path(sys.prefix),)


def _resolve_prefixes(prefixes: Iterable[str | Path] | None) -> tuple[Path, ...]:
    if prefixes is None:
        return default_prefixes()
    if isinstance(prefixes, (str, Path)):
        raise ValueError("prefixes must be a sequence of install prefixes, not a single path")
    return tuple(Path(p) for p in prefixes)


def find_interface_file(type_name: str, suffix: str = ".msg",
                        prefixes: Iterable[str | Path] | None = None) -> Path | None:
    """Path of ``share/<pkg>/msg/<Type><suffix>`` under the first prefix holding it, else None."""
    package, name = split_type_name(type_name)
    for prefix in _resolve_prefixes(prefixes):
        candidate = prefix / "share" / package / "msg" / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def parse_dependencies(text: str, package: str) -> tuple[str, ...]:
    """Sorted ``pkg/Type`` names of the non-primitive field types in ``.msg`` text.

    ``package`` qualifies bare type names (``Point`` in geometry_msgs -> ``geometry_msgs/Point``);
    ``pkg/msg/Type`` is reduced to ``pkg/Type``.  Comments, constants and array or string bounds
    are handled; a constant's type is always primitive.
    """
    found: set[str] = set()
    for raw_line in text.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        field_type = line.split(None, 1)[0]
        field_type = _ARRAY_SUFFIX.sub("", field_type)
        field_type = _STRING_BOUND.sub("", field_type)
        if field_type in PRIMITIVE_TYPES:
            continue
        if "/" in field_type:
            dep_package, dep_name = split_type_name(field_type)
        else:
            dep_package, dep_name = package, field_type
        found.add(f"{dep_package}/{dep_name}")
    return tuple(sorted(found))


def read_type_hash(type_name: str, prefixes: Iterable[str | Path] | None = None) -> str:
    """RIHS01 type hash of ``type_name`` from its ``.json`` file, or ``""`` if there is none."""
    path = find_interface_file(type_name, ".json", prefixes)
    if path is None:
        return ""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return ""
    wanted = normalize_type_name(type_name)
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == wanted:
            return str(entry.get("hash_string", ""))
    return ""


def message_definition(type_name: str,
                       prefixes: Sequence[str | Path] | None = None) -> MessageDefinition:
    """Full ``ros2msg`` definition of ``type_name`` (``pkg/msg/Type`` or ``pkg/Type``).

    Raises DefinitionNotFoundError (a ValueError) naming the type, the type that needs it and
    the prefixes searched when a ``.msg`` file is missing.
    """
    resolved = _resolve_prefixes(prefixes)
    root = normalize_type_name(type_name)
    texts: dict[str, str] = {}

    def load(dep: str, needed_by: str | None) -> str:
        if dep not in texts:
            path = find_interface_file(dep, ".msg", resolved)
            if path is None:
                package, name = split_type_name(dep)
                why = f" (needed by {needed_by})" if needed_by else ""
                raise DefinitionNotFoundError(
                    f"no definition for message type {dep!r}{why}: share/{package}/msg/{name}.msg "
                    f"not found under {', '.join(str(p) for p in resolved)}")
            texts[dep] = path.read_text(encoding="utf-8")
        return texts[dep]

    seen: set[str] = set()
    order: list[str] = []
    parts: list[str] = []

    def append(dep: str, needed_by: str | None, depth: int) -> None:
        if depth > _MAX_DEPTH:
            raise ValueError(f"type_name {root!r}: dependency depth exceeds {_MAX_DEPTH}")
        text = load(dep, needed_by)
        parts.append(text)
        for child in parse_dependencies(text, split_type_name(dep)[0]):
            if child in seen:
                continue
            seen.add(child)
            order.append(child)
            parts.append(f"\n{SEPARATOR}\nMSG: {child}\n")
            append(child, dep, depth + 1)

    package, name = split_type_name(root)
    append(f"{package}/{name}", None, 0)
    return MessageDefinition(type_name=root, encoding=SCHEMA_ENCODING, text="".join(parts),
                             type_hash=read_type_hash(root, resolved),
                             dependencies=tuple(order))
