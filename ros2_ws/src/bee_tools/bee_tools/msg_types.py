"""ROS interface types by name, messages filled from YAML, messages shown as YAML (no rclpy).

What ``rosidl_runtime_py`` does for the ros2 CLI (it is not among the PyPI wheels here):

* :func:`resolve` imports ``pkg/msg/Type`` / ``pkg/srv/Type`` (also ``pkg/Type``, ``pkg.msg.Type``)
  from the generated Python module and returns the class.
* :func:`fill` sets a message's fields from a mapping (the parsed YAML of ``./bee service call``),
  recursively, checking names and types; :func:`parse_yaml_mapping` parses the argument text.
* :func:`to_plain` / :func:`to_yaml` turn a message into plain data / block YAML as
  ``ros2 topic echo`` prints it, with long arrays shortened unless ``full``.

Every problem raises :class:`MsgError` (a ValueError) with a one-line message naming the field.
Works on the generated classes only (``get_fields_and_field_types``), so any interface package
on ``AMENT_PREFIX_PATH`` / ``PYTHONPATH`` resolves.
"""
from __future__ import annotations

import importlib
import math
import re
from typing import Any, Mapping

import yaml


class MsgError(ValueError):
    """Unknown type, unknown field or a value of the wrong type (one line, names the field)."""


_FLOATS = {"float", "double", "long double", "float32", "float64"}
_INTS = {"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "byte", "octet", "char"}
_INT_RANGE = {"int8": (-2 ** 7, 2 ** 7 - 1), "uint8": (0, 2 ** 8 - 1), "int16": (-2 ** 15, 2 ** 15 - 1),
              "uint16": (0, 2 ** 16 - 1), "int32": (-2 ** 31, 2 ** 31 - 1), "uint32": (0, 2 ** 32 - 1),
              "int64": (-2 ** 63, 2 ** 63 - 1), "uint64": (0, 2 ** 64 - 1), "byte": (0, 255),
              "octet": (0, 255), "char": (0, 255)}
_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)[/.](?:(msg|srv|action)[/.])?([A-Z][A-Za-z0-9_]*)$")


def split_type_name(name: str, default_kind: str = "msg") -> tuple[str, str, str]:
    """'pkg/msg/Type' | 'pkg/Type' | 'pkg.msg.Type' -> (pkg, kind, Type); MsgError if malformed."""
    m = _NAME.match(name.strip()) if isinstance(name, str) else None
    if not m:
        raise MsgError(f"malformed type name {name!r} (expected pkg/{default_kind}/Type)")
    return m.group(1), m.group(2) or default_kind, m.group(3)


def resolve(name: str, kind: str = "msg") -> type:
    """The generated class of interface ``name`` (``kind`` is the default for 'pkg/Type')."""
    pkg, kind, typ = split_type_name(name, kind)
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
    except ImportError:
        try:
            importlib.import_module(f"{pkg}.msg")
            why = f"package {pkg!r} has no {kind} types"
        except ImportError:
            why = f"no interface package {pkg!r} (is the workspace built and sourced? ./bee does both)"
        raise MsgError(f"unknown type {name!r}: {why}") from None
    cls = getattr(module, typ, None)
    if cls is None or not isinstance(cls, type):
        known = sorted(n for n in dir(module) if n[:1].isupper()
                       and not n.endswith(("_Request", "_Response", "_Event", "_Goal", "_Result", "_Feedback")))
        raise MsgError(f"unknown type {name!r}: package {pkg!r} has no {kind} {typ!r} "
                       f"(it has: {', '.join(known) or 'none'})")
    if kind == "srv" and not (hasattr(cls, "Request") and hasattr(cls, "Response")):
        raise MsgError(f"{name!r} is not a service type")
    if kind == "msg" and not hasattr(cls, "get_fields_and_field_types"):
        raise MsgError(f"{name!r} is not a message type")
    return cls


def type_name_of(cls_or_msg: Any) -> str:
    """'pkg/msg/Type' of a generated message class or instance."""
    cls = cls_or_msg if isinstance(cls_or_msg, type) else type(cls_or_msg)
    parts = cls.__module__.split(".")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


# --------------------------------------------------------------------------- field type strings
def _element(ftype: str) -> tuple[str, bool]:
    """('element type', is_array) of a field type string from get_fields_and_field_types."""
    if ftype.startswith("sequence<") and ftype.endswith(">"):
        return ftype[len("sequence<"):-1].split(",")[0].strip(), True
    m = re.match(r"^(.*)\[\d*\]$", ftype)
    if m:
        return m.group(1), True
    return ftype, False


def _is_string(t: str) -> bool:
    return t in ("string", "wstring") or t.startswith("string<") or t.startswith("wstring<")


def _message_class(t: str) -> type:
    pkg, typ = t.split("/")
    return resolve(f"{pkg}/msg/{typ}")


def _scalar(path: str, t: str, value: Any) -> Any:
    if t == "boolean":
        if isinstance(value, bool):
            return value
        raise MsgError(f"field '{path}' is a boolean, got {value!r}")
    if t in _FLOATS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MsgError(f"field '{path}' is a {t}, got {value!r}")
        return float(value)
    if t in _INTS:
        if t in ("byte", "octet") and isinstance(value, (bytes, bytearray)) and len(value) == 1:
            return bytes(value)
        if t == "char" and isinstance(value, str) and len(value) == 1:
            value = ord(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise MsgError(f"field '{path}' is a {t} (integer), got {value!r}")
        lo, hi = _INT_RANGE[t]
        if not lo <= value <= hi:
            raise MsgError(f"field '{path}' is a {t}: {value} is outside [{lo}, {hi}]")
        return bytes([value]) if t in ("byte", "octet") else value
    if _is_string(t):
        if not isinstance(value, str):
            raise MsgError(f"field '{path}' is a string, got {value!r}")
        return value
    raise MsgError(f"field '{path}': unsupported type {t!r}")  # pragma: no cover - all IDL basics above


def fill(msg: Any, values: Mapping[str, Any] | None, path: str = "") -> Any:
    """Set the fields of ``msg`` named in ``values`` (nested mappings for nested messages, lists for
    arrays); returns ``msg``. Fields not named keep their defaults."""
    if values is None:
        return msg
    if not isinstance(values, Mapping):
        raise MsgError(f"{('field ' + repr(path)) if path else type_name_of(msg)} is a message "
                       f"({type_name_of(msg)}): give a mapping {{field: value, ...}}, got {values!r}")
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        fpath = f"{path}.{key}" if path else str(key)
        if key not in fields:
            raise MsgError(f"{type_name_of(msg)} has no field '{fpath}' (fields: {', '.join(fields)})")
        ftype = fields[key]
        elem, is_array = _element(ftype)
        if is_array:
            if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
                raise MsgError(f"field '{fpath}' is a {ftype}: give a list, got {value!r}")
            if "/" in elem:
                cls = _message_class(elem)
                items = [fill(cls(), v, f"{fpath}[{i}]") for i, v in enumerate(value)]
            else:
                items = [_scalar(f"{fpath}[{i}]", elem, v) for i, v in enumerate(value)]
                if elem in ("byte", "octet"):
                    items = [b[0] for b in items] if ftype.startswith("sequence") else items
        elif "/" in elem:
            fill(getattr(msg, key), value, fpath)
            continue
        else:
            items = _scalar(fpath, elem, value)
        try:
            setattr(msg, key, items)
        except (AssertionError, TypeError, ValueError) as exc:
            raise MsgError(f"field '{fpath}' ({ftype}) refused {value!r}: "
                           f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    return msg


def parse_yaml_mapping(text: str | None, what: str = "values") -> dict:
    """The YAML argument of ``service call`` / ``topic pub`` as a mapping ('' or None -> {})."""
    if text is None or not text.strip():
        return {}
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        first = " ".join(str(exc).split())
        raise MsgError(f"{what}: not valid YAML ({first})") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise MsgError(f"{what}: expected a YAML mapping like \"{{field: value}}\", got {doc!r}")
    return doc


# --------------------------------------------------------------------------- message -> YAML
class _Elided(str):
    """The marker that replaces the tail of a shortened array."""


def to_plain(msg: Any, max_items: int | None = 10) -> dict:
    """The message as nested dicts/lists of Python scalars. Arrays longer than ``max_items``
    keep their first ``max_items`` entries plus a marker string '... (N more, T in all)'
    (``max_items`` None: everything)."""
    out = {}
    for key, ftype in msg.get_fields_and_field_types().items():
        value = getattr(msg, key)
        elem, is_array = _element(ftype)
        if is_array:
            items = list(value)
            total = len(items)
            if max_items is not None and total > max_items:
                items = items[:max_items]
            conv = [to_plain(v, max_items) if "/" in elem else _plain_scalar(v) for v in items]
            if len(conv) < total:
                conv.append(_Elided(f"... ({total - len(conv)} more, {total} in all)"))
            out[key] = conv
        elif "/" in elem:
            out[key] = to_plain(value, max_items)
        else:
            out[key] = _plain_scalar(value)
    return out


def _plain_scalar(v: Any) -> Any:
    if isinstance(v, (bytes, bytearray)):
        return v[0] if len(v) == 1 else list(v)
    if hasattr(v, "item"):      # numpy scalar
        return v.item()
    return v


class _Dumper(yaml.SafeDumper):
    pass


def _float_repr(dumper: yaml.SafeDumper, value: float):
    if math.isnan(value):
        text = ".nan"
    elif math.isinf(value):
        text = ".inf" if value > 0 else "-.inf"
    else:
        text = repr(value)
    return dumper.represent_scalar("tag:yaml.org,2002:float", text)


_Dumper.add_representer(float, _float_repr)
_Dumper.add_representer(_Elided, lambda d, v: d.represent_scalar("tag:yaml.org,2002:str", str(v), style="'"))


def field_of(msg: Any, field: str) -> Any:
    """The part of ``msg`` at the dotted ``field`` ('pose.position.z'; no array indices);
    MsgError naming the first unknown name."""
    value = msg
    for part in field.split("."):
        if not hasattr(value, "get_fields_and_field_types") or part not in value.get_fields_and_field_types():
            known = ", ".join(value.get_fields_and_field_types()) if hasattr(value, "get_fields_and_field_types") \
                else "none (not a message)"
            raise MsgError(f"{type_name_of(msg)} has no field '{field}' (at '{part}'; fields there: {known})")
        value = getattr(value, part)
    return value


def to_yaml(msg: Any, full: bool = False, max_items: int = 10, field: str | None = None) -> str:
    """Block YAML of ``msg`` as ``ros2 topic echo`` shows it (long arrays shortened unless ``full``);
    ``field``: only that part (as ``ros2 topic echo --field``)."""
    data = to_plain(msg, None if full else max_items)
    if field:
        field_of(msg, field)                      # names the unknown part
        for part in field.split("."):
            data = data[part]
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True, width=100)
