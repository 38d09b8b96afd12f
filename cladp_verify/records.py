"""Typed records to and from JSON: dataclasses whose fields are numbers, strings, arrays,
lists, dicts or other such dataclasses.

:func:`to_json` turns a record into JSON-ready values (arrays to lists, non-finite floats
to the strings ``"nan"``, ``"inf"``, ``"-inf"``); :func:`from_json` reads them back into
the same types, guided by the dataclass's type hints, so that what :meth:`Results.save`
writes, :func:`results.load` returns as the same objects. A field made with
:func:`optional` is left out of the JSON while it is None (a key that only some runs have).
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

import numpy as np


def optional(default: Any = None) -> Any:
    """A record field that ``results.json`` has only when it is not None."""
    return dataclasses.field(default=default, metadata={"omit_none": True})


def _written(obj: object, f: dataclasses.Field[Any]) -> bool:
    return bool(f.metadata.get("json", True)) and not (f.metadata.get("omit_none") and getattr(obj, f.name) is None)


def to_json(obj: object) -> Any:
    """JSON-safe values: dataclasses to dicts, arrays to lists, non-finite floats to strings."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_json(getattr(obj, f.name)) for f in dataclasses.fields(obj) if _written(obj, f)}
    if isinstance(obj, dict):
        return {k: to_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_json(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _float(v: object) -> object:
    return float(v) if isinstance(v, (int, float, str)) and not isinstance(v, bool) else v


def from_json(tp: Any, data: Any, strict: bool = False) -> Any:
    """``data`` (as :func:`to_json` wrote it) read back as type ``tp``. Keys a record does
    not have are dropped, or with ``strict`` raise :class:`KeyError` (for records built in
    this process, where an unknown key is a programming error, not an older file)."""
    if data is None:
        return None
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(options) == 1:
            return from_json(options[0], data, strict)
        for a in options:                       # a record among the options takes a dict
            if dataclasses.is_dataclass(a) and isinstance(data, dict):
                return from_json(a, data, strict)
        return data
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
        names = {f.name for f in dataclasses.fields(tp) if f.init}
        if strict and set(data) - names:
            raise KeyError(f"{getattr(tp, '__name__', tp)} has no field(s) {sorted(set(data) - names)}")
        return tp(**{k: from_json(hints[k], v, strict) for k, v in data.items() if k in names})
    if tp is np.ndarray:
        return np.asarray([_float(v) for v in data] if isinstance(data, list) and data and
                          not isinstance(data[0], list) else data, dtype=float)
    if tp is float:
        return _float(data)
    if origin is list and isinstance(data, list):
        (arg,) = typing.get_args(tp) or (typing.Any,)
        return [from_json(arg, v, strict) for v in data]
    if origin is dict and isinstance(data, dict):
        _, arg = typing.get_args(tp) or (str, typing.Any)
        return {k: from_json(arg, v, strict) for k, v in data.items()}
    return data
