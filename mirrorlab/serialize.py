"""Plain-data (de)serialisation of frozen dataclasses with field-naming errors.

Every design, deformation, rig and result in mirrorlab is a frozen dataclass
with ``to_dict`` / ``from_dict``.  The helpers here do the checking that makes
``from_dict`` errors useful: unknown fields, missing fields and wrong types are
reported as ``SOURCE: section.field: message``.
"""

from __future__ import annotations

import base64
import copy
import dataclasses
import json
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import InputError

__all__ = ["dataclass_from_dict", "dataclass_to_dict", "fields_to_dict", "encode_array", "decode_array", "write_json_atomic", "json_text", "read_json",
           "DocumentResult"]


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, field: str, err: type[InputError]) -> Any:
    """Check/convert ``value`` to annotation ``tp`` (float, int, str, bool, tuples, optionals)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        last: InputError | None = None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, field, err)
            except InputError as e:  # try the next alternative
                last = e
        raise last or err(f"unexpected value {value!r}", field=field)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise err(f"expected a number, got {value!r}", field=field)
        v = float(value)
        if not math.isfinite(v):
            raise err(f"expected a finite number, got {value!r}", field=field)
        return v
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise err(f"expected an integer, got {value!r}", field=field)
        return int(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise err(f"expected true or false, got {value!r}", field=field)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise err(f"expected a string, got {value!r}", field=field)
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise err(f"expected a list, got {value!r}", field=field)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{field}[{i}]", err) for i, v in enumerate(value))
        if len(value) != len(args):
            raise err(f"expected {len(args)} values, got {len(value)}", field=field)
        return tuple(_coerce(v, a, f"{field}[{i}]", err) for i, (v, a) in enumerate(zip(value, args)))
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise err(f"expected a table, got {value!r}", field=field)
        args = typing.get_args(tp)
        if len(args) == 2 and dataclasses.is_dataclass(args[1]):
            return {str(k): dataclass_from_dict(args[1], v, prefix=f"{field}.{k}", err=err) for k, v in value.items()}
        return dict(value)
    if dataclasses.is_dataclass(tp):
        return dataclass_from_dict(tp, value, prefix=field, err=err)
    return value


def dataclass_from_dict(
    cls: type,
    data: Any,
    *,
    prefix: str = "",
    err: type[InputError] = InputError,
) -> Any:
    """Build dataclass ``cls`` from ``data``, checking names and types of all fields.

    Raises ``err`` naming the dotted field (``prefix.name``) for unknown,
    missing or ill-typed fields.  Validation of values is the class's own job
    (its ``__post_init__``).
    """
    where = prefix or cls.__name__
    if not isinstance(data, Mapping):
        raise err(f"expected a table of fields, got {type(data).__name__}", field=prefix or None)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        name = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise err(f"unknown field (known fields of {where}: {', '.join(sorted(fields))})", field=name)
    kwargs = {}
    for name, f in fields.items():
        full = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:  # type: ignore[misc]
                raise err("missing required field", field=full)
            continue
        kwargs[name] = _coerce(data[name], hints[name], full, err)
    try:
        return cls(**kwargs)
    except InputError as e:
        # a class validates its own fields by their bare names: give them their place in the file
        if prefix and e.field and not e.field.startswith(prefix + ".") and not e.source:
            raise type(e)(e.message, field=f"{prefix}.{e.field}") from None
        raise


def fields_to_dict(obj: Any) -> dict[str, Any]:
    """:func:`dataclass_to_dict` of ``obj``'s own fields (for use inside an ``obj.to_dict``)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is not None:
            out[f.name] = dataclass_to_dict(v)
    return out


def dataclass_to_dict(obj: Any) -> Any:
    """Plain JSON/TOML-able data from a (nested) dataclass; tuples become lists, None fields are dropped."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if hasattr(obj, "to_dict"):
            return obj.to_dict()
        out = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if v is None:
                continue
            out[f.name] = dataclass_to_dict(v)
        return out
    if isinstance(obj, (list, tuple)):
        return [dataclass_to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): dataclass_to_dict(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def encode_array(a: np.ndarray) -> dict[str, Any]:
    """Exact, compact JSON form of a float64 array (base64 of little-endian bytes)."""
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dtype": "float64", "shape": list(a.shape), "base64": base64.b64encode(a.tobytes()).decode("ascii")}


def decode_array(d: Mapping[str, Any], field: str = "array") -> np.ndarray:
    """Inverse of :func:`encode_array`."""
    try:
        raw = base64.b64decode(d["base64"])
        a = np.frombuffer(raw, dtype="<f8").reshape(d["shape"])
    except Exception as e:  # noqa: BLE001 - any decoding problem is bad input
        raise InputError(f"cannot decode array ({e})", field=field) from e
    return a.astype(float)


def write_json_atomic(path: str | os.PathLike, data: Any) -> Path:
    """Write JSON to ``path`` via a temporary file and rename: never a half-written file."""
    from .atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json_text(data))
    return path


def json_text(data: Any) -> str:
    """The text :func:`write_json_atomic` writes (indented, one trailing newline)."""
    return json.dumps(data, indent=2, sort_keys=False) + "\n"


def read_json(path: str | os.PathLike) -> Any:
    """Read JSON; a syntax error names the file and line."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"invalid JSON at line {e.lineno}: {e.msg}", source=str(path)) from e


class DocumentResult:
    """Base of the frozen stage results that keep the whole JSON document they were written as or read
    from (a ``document`` field of the subclass; typed fields for what callers read): :meth:`to_dict` is
    a copy of that document, so what a stage writes and what it returns cannot disagree."""

    document: Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return copy.deepcopy(dict(self.document))
