"""Facts about an FMU, read once from its model description: what ``fmu inspect`` prints
and what the plant adapters need (value references, array sizes, state order)."""
from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FMUError, InputError
from .build import read_model_description_checked

_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<index>\d+)\]$")

_FLOAT_TYPES = ("Real", "Float64")


@dataclass(frozen=True)
class VariableInfo:
    name: str
    vr: int
    causality: str
    variability: str
    size: int = 1
    start: str | None = None
    unit: str | None = None
    description: str | None = None
    nominal: float | None = None
    initial: str | None = None

    @property
    def accepts_start(self) -> bool:
        """Whether a start value may be set before initialization."""
        return self.causality in ("parameter", "input") or self.initial in ("exact", "approx")


@dataclass(frozen=True)
class FMUInfo:
    path: Path
    model_name: str
    fmi_version: str
    kinds: tuple[str, ...]
    model_identifier: dict[str, str]
    generation_tool: str | None
    guid: str
    variables: dict[str, VariableInfo] = field(repr=False)
    states: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    parameters: tuple[str, ...] = ()

    @property
    def file_name(self) -> str:
        return self.path.name

    @property
    def n_states(self) -> int:
        return len(self.states)

    def resolve(self, name: str, key: str | None = None) -> tuple[VariableInfo, int | None]:
        """The variable and 1-based element (None for scalars) that ``name`` denotes:
        ``"x1"`` or, for FMI 3.0 arrays, ``"y[2]"``. Raises :class:`InputError` naming
        ``key`` and listing the FMU's variables when there is no such variable."""
        base, element = name, None
        m = _ELEMENT.match(name)
        if m and m.group("base") in self.variables:
            base, element = m.group("base"), int(m.group("index"))
        var = self.variables.get(base)
        where = dict(file=str(self.path), key=key or name)
        if var is None:
            near = difflib.get_close_matches(name, list(self.variables), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise InputError(f"the FMU has no variable {name!r}{hint}; it has: {', '.join(sorted(self.variables))}",
                             **where)
        if element is not None and not 1 <= element <= var.size:
            raise InputError(f"{base!r} has {var.size} element(s); {name!r} is out of range (indices are 1-based)",
                             **where)
        if element is None and var.size != 1:
            raise InputError(f"{name!r} is an array of {var.size}; name one element as {name}[k]", **where)
        return var, element

    def as_dict(self) -> dict:
        """JSON-ready facts, as recorded in results and printed by ``fmu inspect``."""
        v = self.variables
        return {
            "path": str(self.path), "model_name": self.model_name, "fmi_version": self.fmi_version,
            "kinds": list(self.kinds), "generation_tool": self.generation_tool, "guid": self.guid,
            "states": list(self.states), "inputs": list(self.inputs), "outputs": list(self.outputs),
            "parameters": [{"name": p, "start": v[p].start, "unit": v[p].unit, "size": v[p].size,
                            "description": v[p].description} for p in self.parameters],
        }


def _size(var, origin: Path) -> int:
    size = 1
    for dim in getattr(var, "dimensions", None) or []:
        if dim.start is None:
            raise FMUError(f"array {var.name!r} has a dimension set by another variable, "
                           "which cladp-verify does not support", file=str(origin))
        size *= int(dim.start)
    return size


def read_info(folder: str | Path, origin: str | Path) -> FMUInfo:
    """Read :class:`FMUInfo` from an unzipped FMU ``folder``; ``origin`` names it in errors."""
    origin = Path(origin)
    md = read_model_description_checked(Path(folder), origin)
    kinds, ident = [], {}
    if md.modelExchange is not None:
        kinds.append("ME"); ident["ME"] = md.modelExchange.modelIdentifier
    if md.coSimulation is not None:
        kinds.append("CS"); ident["CS"] = md.coSimulation.modelIdentifier
    if not kinds:
        raise FMUError("the FMU offers neither Model Exchange nor Co-Simulation", file=str(origin))
    variables = {}
    for var in md.modelVariables:
        if var.type not in _FLOAT_TYPES or var.causality == "independent":
            continue
        variables[var.name] = VariableInfo(var.name, var.valueReference, var.causality or "local",
                                           var.variability or "continuous", _size(var, origin),
                                           var.start, var.unit or None, var.description,
                                           float(var.nominal) if getattr(var, 'nominal', None) else None,
                                           var.initial)
    states = tuple(d.variable.derivative.name for d in md.derivatives if d.variable.derivative is not None)
    by_causality = lambda c: tuple(n for n, v in variables.items() if v.causality == c)
    return FMUInfo(path=origin, model_name=md.modelName, fmi_version=md.fmiVersion, kinds=tuple(kinds),
                   model_identifier=ident, generation_tool=md.generationTool,
                   guid=md.guid if md.fmiVersion.startswith("2") else md.instantiationToken,
                   variables=variables, states=states, inputs=by_causality("input"),
                   outputs=by_causality("output"), parameters=by_causality("parameter"))
