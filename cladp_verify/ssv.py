"""SSV parameter files (System Structure and Parameterization, Parameter Values, SSP 1.0):
``plant.parameter_files`` takes the real and integer parameters of an ``ssv:ParameterSet``
as FMU parameters of the true plant."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from .errors import InputError

NS = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
MAX_BYTES = 10_000_000


def read(path: Path, key: str) -> dict[str, float]:
    """``{name: value}`` of the ``Real`` and ``Integer`` parameters in the SSV file."""
    try:
        if path.stat().st_size > MAX_BYTES:
            raise InputError(f"the SSV file is larger than {MAX_BYTES} bytes", file=str(path), key=key)
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise InputError("SSV parameter file not found", file=str(path), key=key) from None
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
                try:
                    out[name] = float(v.get("value", ""))    # no value: a ValueError
                except (TypeError, ValueError):
                    raise InputError(f"parameter {name!r} has no numeric value", file=str(path), key=key) from None
    return out
