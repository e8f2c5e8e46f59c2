"""Typed, range-checked parameter groups shared by the cores and the ROS nodes.

A core declares its parameters as a frozen dataclass whose fields are made with
:func:`param` (default, range, unit, description).  The same declaration is used

* by the core itself (``from_mapping`` rejects unknown keys and out-of-range values,
  raising ``ValueError`` that names the parameter), and
* by the nodes (``bee_common.node_support.declare_group`` turns every field into a
  declared ROS parameter with type, description and range).

Plain Python, no rclpy.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, TypeVar

T = TypeVar("T")

_SCALARS = (bool, int, float, str)

# Names that were renamed (old -> new), the one table of them. ``_nm`` (newton metres) read as nanometres on a
# millimetre robot: torques are ``_n_m`` (N m), the rotational damping ``_n_m_s`` (N m s). A parameter file, a
# ``--set`` or a node override with an old name is refused naming the new one (:func:`from_mapping`,
# ``node_support.reject_unknown_parameters``); files written before the rename (progress.json, summary.json,
# trim files) are read through :func:`rename_old_keys`. Message fields were renamed too: CDR carries no field
# names, so records written before decode unchanged (docs/interfaces.md, "Record compatibility").
RENAMED = {
    # parameters (config/*.yaml)
    "tau_o_bound_nm": "tau_o_bound_n_m", "torque_max_nm": "torque_max_n_m",
    "initial_tau_o_nm": "initial_tau_o_n_m", "trim_torque_nm": "trim_torque_n_m",
    "min_torque_margin_nm": "min_torque_margin_n_m", "trim_settled_nm": "trim_settled_n_m",
    "rot_damping_nms": "rot_damping_n_m_s", "torque_noise_nm": "torque_noise_n_m",
    # keys of progress.json, summary.json and trim files
    "trim_tau_next_nm": "trim_tau_next_n_m", "residual_nm": "residual_n_m",
    "tau_o_hat_flown_nm": "tau_o_hat_flown_n_m", "tau_o_hat_new_nm": "tau_o_hat_new_n_m",
    "tau_o_x_start_nm": "tau_o_x_start_n_m", "tau_o_x_end_nm": "tau_o_x_end_n_m",
    "tau_o_y_start_nm": "tau_o_y_start_n_m", "tau_o_y_end_nm": "tau_o_y_end_n_m",
    "tau_o_x_change_nm": "tau_o_x_change_n_m", "tau_o_y_change_nm": "tau_o_y_change_n_m",
    # keys of trim files and fields of bee_msgs messages and services
    "tau_o_nm": "tau_o_n_m", "torque_cmd_nm": "torque_cmd_n_m", "torque_x_nm": "torque_x_n_m",
    "torque_y_nm": "torque_y_n_m", "torque_z_nm": "torque_z_n_m", "trim_tau_o_nm": "trim_tau_o_n_m",
}


def renamed_note(key: str) -> str | None:
    """"'a.b_old' is now 'a.b_new'" when the last part of the dotted ``key`` is an old name of
    :data:`RENAMED`, else None."""
    head, dot, leaf = key.rpartition(".")
    new = RENAMED.get(leaf)
    return None if new is None else f"'{key}' is now '{head}{dot}{new}'"


def renamed_message(keys, what: str = "parameter") -> str | None:
    """The refusal of old names among ``keys`` (one sentence naming each old and new name), or None."""
    notes = [n for n in (renamed_note(k) for k in keys) if n is not None]
    if not notes:
        return None
    return (f"renamed {what}(s): {'; '.join(notes)} (`_nm` newton metres read as nanometres; "
            f"rename it where it is set)")


def rename_old_keys(doc: Any, source: str = "") -> Any:
    """``doc`` (parsed JSON/YAML) with every mapping key that is an old name of :data:`RENAMED` replaced by its
    new name, at any depth; ValueError (naming ``source``) when a mapping holds both an old and its new name."""
    if isinstance(doc, Mapping):
        out = {}
        for k, v in doc.items():
            new = RENAMED.get(k, k) if isinstance(k, str) else k
            if new != k and new in doc:
                raise ValueError(f"{source or 'document'}: both '{k}' and its new name '{new}'")
            out[new] = rename_old_keys(v, source)
        return out
    if isinstance(doc, list):
        return [rename_old_keys(v, source) for v in doc]
    return doc


def param(default: Any, lo: float | None = None, hi: float | None = None,
          unit: str = "", doc: str = "", read_only: bool = True) -> Any:
    """A dataclass field with a default, an inclusive range [lo, hi], a unit and a description.

    ``default`` is a bool, int, float, str or a tuple of floats (a vector parameter;
    the range then applies to every element).
    """
    if isinstance(default, list):
        default = tuple(default)
    return dataclasses.field(default=default, metadata={
        "lo": lo, "hi": hi, "unit": unit, "doc": doc, "read_only": read_only})


def field_info(f: dataclasses.Field) -> dict:
    """Metadata of a field made with :func:`param` (empty values for plain fields)."""
    md = dict(f.metadata) if f.metadata else {}
    md.setdefault("lo", None)
    md.setdefault("hi", None)
    md.setdefault("unit", "")
    md.setdefault("doc", "")
    md.setdefault("read_only", True)
    return md


def describe_range(f: dataclasses.Field) -> str:
    md = field_info(f)
    lo = "-inf" if md["lo"] is None else repr(md["lo"])
    hi = "+inf" if md["hi"] is None else repr(md["hi"])
    return f"[{lo}, {hi}]"


def _coerce(name: str, default: Any, value: Any) -> Any:
    """Coerce ``value`` to the type of ``default`` or raise ValueError naming ``name``."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ValueError(f"parameter '{name}' must be a bool, got {value!r}")
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"parameter '{name}' must be an integer, got {value!r}")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"parameter '{name}' must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ValueError(f"parameter '{name}' must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise ValueError(f"parameter '{name}' must be a list of numbers, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"parameter '{name}' must be a list of numbers, got {value!r}")
            out.append(float(v))
        if default and len(out) != len(default):
            raise ValueError(f"parameter '{name}' must have {len(default)} elements, got {len(out)}")
        return tuple(out)
    raise TypeError(f"parameter '{name}': unsupported default type {type(default).__name__}")


def check_value(name: str, f: dataclasses.Field, value: Any) -> Any:
    """Type-coerce and range-check one value for field ``f``; returns the coerced value."""
    value = _coerce(name, f.default, value)
    md = field_info(f)
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"parameter '{name}' = {value!r} is not finite")
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if (md["lo"] is not None and v < md["lo"]) or (md["hi"] is not None and v > md["hi"]):
                unit = f" {md['unit']}" if md["unit"] else ""
                raise ValueError(
                    f"parameter '{name}' = {value!r} is outside the allowed range "
                    f"{describe_range(f)}{unit}")
    return value


def from_mapping(cls: type[T], values: Mapping[str, Any] | None, prefix: str = "",
                 require_all: bool = False) -> T:
    """Build ``cls`` from a mapping, rejecting unknown keys and out-of-range values.

    ``prefix`` only decorates error messages (e.g. ``"robot."``).  With ``require_all``
    every field must be given (used for physical parameter files, where a silent
    default would hide a missing measurement).
    """
    values = dict(values or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    renamed = renamed_message(prefix + u for u in unknown)
    if renamed:
        raise ValueError(renamed)
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(prefix + u for u in unknown)}; "
            f"known: {', '.join(prefix + k for k in sorted(fields))}")
    kwargs = {}
    for name, f in fields.items():
        if name in values:
            kwargs[name] = check_value(prefix + name, f, values[name])
        elif require_all:
            raise ValueError(f"missing parameter '{prefix}{name}'")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def to_mapping(obj: Any) -> dict:
    """The dataclass as a plain dict (tuples become lists, for YAML/JSON)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def override(obj: T, **changes: Any) -> T:
    """A copy of a frozen parameter dataclass with ``changes`` applied and checked."""
    merged = to_mapping(obj)
    merged.update(changes)
    return from_mapping(type(obj), merged)
