"""SSV parameter files (System Structure and Parameterization, Parameter Values, SSP 1.0):
``plant.parameter_files`` takes the real and integer parameters of an ``ssv:ParameterSet``
as FMU parameters of the true plant."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from .errors import InputError
from .files import read_input

NS = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
MAX_BYTES = 10_000_000


def read(path: Path, key: str) -> dict[str, float]:
    """``{name: value}`` of the ``Real`` and ``Integer`` parameters in the SSV file. The
    file must be a regular file (a FIFO, a folder or a device is refused before it is
    read) of at most :data:`MAX_BYTES`; every value must be a finite number (``inf``,
    ``nan`` and ``1e999`` are refused, as everywhere else)."""
    data = read_input(path, key, what="SSV parameter file", limit=MAX_BYTES)
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise InputError(f"not a valid SSV file ({e})", file=str(path), key=key) from None
    if root.tag != f"{NS}ParameterSet":
        raise InputError("not an SSV file: the root element is not ssv:ParameterSet", file=str(path), key=key)
    out = {}
    for p in root.iter(f"{NS}Parameter"):
        name = p.get("name")
        for kind in ("Real", "Integer"):
            v = p.find(f"{NS}{kind}")
            if v is not None and name:
                out[name] = _value(v.get("value", ""), name, path, key)
    return out


def _value(text: str, name: str, path: Path, key: str) -> float:
    """The finite number ``text`` is, or an :class:`InputError` naming the parameter."""
    try:
        value = float(text)                     # no value: a ValueError
    except (TypeError, ValueError):
        raise InputError(f"parameter {name!r} has no numeric value", file=str(path), key=key) from None
    if not math.isfinite(value):
        raise InputError(f"parameter {name!r} has the value {text.strip()!r}, which is not a finite number "
                         "(inf and nan are refused everywhere)", file=str(path), key=key)
    return value
