"""Facts about an FMU, read once from its model description: what ``fmu inspect`` prints
and what the plant adapters need (value references, array sizes, state order, events).

FMI 3.0 array dimensions are either fixed or set by a structural parameter; sizes are
evaluated with the structural parameters' start values, or with the values a scenario
gives them (``plant.structural``). Array-valued continuous states are expanded element by
element: the state vector of an FMU with ``x[3]`` is ``x[1], x[2], x[3]``.
"""
from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FMUError, InputError
from .build import read_model_description_checked

_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<index>\d+)\]$")

_FLOAT_TYPES = ("Real", "Float64", "Float32")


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
    type: str = "Float64"
    dims: tuple = ()              # each an int, or the name of the structural parameter that sets it

    @property
    def accepts_start(self) -> bool:
        """Whether a start value may be set before initialization (FMI: ``initial`` is
        ``exact`` or ``approx``, or the variable is a parameter or an input)."""
        return self.causality in ("parameter", "input", "structuralParameter") or self.initial in ("exact", "approx")

    @property
    def settable_before_init(self) -> bool:
        """Whether :meth:`Plant.setup` may set it (a parameter, input or start value)."""
        return self.accepts_start and self.variability != "constant"


@dataclass(frozen=True)
class FMUInfo:
    path: Path
    model_name: str
    fmi_version: str
    kinds: tuple[str, ...]
    model_identifier: dict[str, str]
    generation_tool: str | None
    guid: str
    variables: dict[str, VariableInfo] = field(repr=False)   # the float variables, by name
    states: tuple[str, ...] = ()                               # continuous states, array elements expanded
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    parameters: tuple[str, ...] = ()
    structural: dict[str, VariableInfo] = field(default_factory=dict, repr=False)
    others: dict[str, VariableInfo] = field(default_factory=dict, repr=False)  # non-float variables
    event_indicators: int = 0
    has_sources: bool = False
    binaries: tuple[str, ...] = ()

    @property
    def file_name(self) -> str:
        return self.path.name

    @property
    def n_states(self) -> int:
        return len(self.states)

    def resolve(self, name: str, key: str | None = None) -> tuple[VariableInfo, int | None]:
        """The variable and 1-based element (None for scalars) that ``name`` denotes:
        ``"x1"`` or, for FMI 3.0 arrays, ``"y[2]"`` (row-major for matrices). Raises
        :class:`InputError` naming ``key`` and listing the FMU's variables when there is no
        such variable."""
        base, element = name, None
        m = _ELEMENT.match(name)
        if m and m.group("base") in self.variables:
            base, element = m.group("base"), int(m.group("index"))
        var = self.variables.get(base)
        file, key = str(self.path), key or name
        if var is None:
            near = difflib.get_close_matches(name, list(self.variables), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise InputError(f"the FMU has no variable {name!r}{hint}; it has: {', '.join(sorted(self.variables))}",
                             file=file, key=key)
        if element is not None and not 1 <= element <= var.size:
            raise InputError(f"{base!r} has {var.size} element(s); {name!r} is out of range (indices are 1-based)",
                             file=file, key=key)
        if element is None and var.size != 1:
            raise InputError(f"{name!r} is an array of {var.size}; name one element as {name}[k]", file=file, key=key)
        return var, element

    def start_like_parameters(self, state: str) -> list[str]:
        """Parameters whose names look like the start value of ``state`` (``x1_start``,
        ``x0``, ``x_init``, ...), for messages about states that take no start value."""
        base = _ELEMENT.sub(r"\g<base>", state)
        pats = [f"{base}_start", f"{base}0", f"{base}_0", f"{base}_init", f"{base}_initial", f"{base}start",
                "x0", "x_start", "x_init"]
        return [p for p in self.parameters if p in pats or p.endswith("_start") and p.startswith(base)]

    def expanded(self, names) -> list[str]:
        """``names`` with every array variable expanded into its elements ``name[k]``."""
        return [e for n in names for e in _elements(n, self.variables[n].size)]

    def element(self, name: str) -> VariableInfo:
        """The variable of ``name`` or of the array element ``name[k]``."""
        return self.resolve(name)[0]

    def describe(self) -> list[str]:
        """What ``fmu inspect`` prints: the facts a user needs to write a scenario for it."""
        kinds = ", ".join("Model Exchange" if k == "ME" else "Co-Simulation" for k in self.kinds)
        out = [f"{self.model_name}  ({self.path.name})", f"  FMI version      {self.fmi_version}",
               f"  kinds            {kinds}", f"  generation tool  {self.generation_tool}",
               f"  GUID / token     {self.guid}",
               f"  binaries         {', '.join(self.binaries) or 'none'}; sources: {'yes' if self.has_sources else 'no'}",
               f"  event indicators {self.event_indicators}"]
        if self.structural:
            out.append("  structural parameters (plant.structural, set in Configuration Mode)")
            out += [f"    {s.name:<14} = {s.start}   {s.description or ''}".rstrip() for s in self.structural.values()]
        out.append("  continuous states (plant.variables maps system.states to these or to outputs)")
        for name in self.states:
            v = self.element(name)
            how = "takes a start value" if v.accepts_start else (
                "no start value (initial = calculated): plant.x0 is written with SetContinuousStates in ME"
                + (f"; start-like parameters: {', '.join(self.start_like_parameters(name))}"
                   if self.start_like_parameters(name) else ""))
            out.append(f"    {name:<14}{' ' + v.unit if v.unit else ''}   {how}")
        for title, names in (("inputs", self.inputs), ("outputs", self.outputs)):
            out.append(f"  {title:<16} " + (", ".join(f"{n}{_shape(self.variables[n])}{_unit(self.variables[n])}"
                                                      for n in names) or "none"))
        out.append("  parameters (plant.parameters)")
        for n in self.parameters:
            p = self.variables[n]
            out.append(f"    {n + _shape(p):<14} = {p.start}{' ' + p.unit if p.unit else ''}   {p.description or ''}"
                       .rstrip())
        out.append("  all variables: name, type, causality, variability, initial, settable before initialization")
        for x in list(self.variables.values()) + list(self.others.values()):
            out.append(f"    {x.name + _shape(x):<22} {x.type:<8} {x.causality:<20} {x.variability:<11} "
                       f"{x.initial or '-':<11} {'yes' if x.settable_before_init else 'no'}")
        return out

    def as_dict(self) -> dict:
        """JSON-ready facts, as recorded in results and printed by ``fmu inspect``."""
        v = self.variables
        return {
            "path": str(self.path), "model_name": self.model_name, "fmi_version": self.fmi_version,
            "kinds": list(self.kinds), "generation_tool": self.generation_tool, "guid": self.guid,
            "states": list(self.states), "inputs": list(self.inputs), "outputs": list(self.outputs),
            "parameters": [{"name": p, "start": v[p].start, "unit": v[p].unit, "size": v[p].size,
                            "description": v[p].description} for p in self.parameters],
            "structural_parameters": [{"name": s.name, "start": s.start, "type": s.type,
                                       "description": s.description} for s in self.structural.values()],
            "event_indicators": self.event_indicators, "has_sources": self.has_sources,
            "binaries": list(self.binaries),
            "variables": [_variable_dict(x) for x in list(v.values()) + list(self.others.values())],
        }


def _shape(x: VariableInfo) -> str:
    if not x.dims:
        return ""
    return "[" + ", ".join(str(d) for d in x.dims) + "]" + (f" ({x.size} elements)" if any(
        isinstance(d, str) for d in x.dims) else "")


def _unit(x: VariableInfo) -> str:
    return f" {x.unit}" if x.unit else ""


def _variable_dict(x: VariableInfo) -> dict:
    return {"name": x.name, "type": x.type, "causality": x.causality, "variability": x.variability,
            "initial": x.initial, "start": x.start, "unit": x.unit, "size": x.size,
            "dimensions": list(x.dims), "accepts_start": x.accepts_start}


def _dims(var, by_vr: dict) -> tuple:
    out = []
    for dim in getattr(var, "dimensions", None) or []:
        if dim.start is not None:
            out.append(int(dim.start))
        else:
            ref = by_vr.get(dim.valueReference)
            if ref is None:
                raise FMUError(f"array {var.name!r} has a dimension set by value reference {dim.valueReference}, "
                               "which is not a variable of the FMU", file=None)
            out.append(ref.name)
    return tuple(out)


def _size(dims: tuple, structural: dict[str, int], origin: Path, name: str) -> int:
    size = 1
    for d in dims:
        if isinstance(d, str):
            if d not in structural:
                raise FMUError(f"array {name!r} has a dimension set by {d!r}, which has no start value; set it "
                               "in plant.structural", file=str(origin))
            size *= int(structural[d])
        else:
            size *= d
    return size


def _elements(name: str, size: int) -> list[str]:
    return [name] if size == 1 else [f"{name}[{k}]" for k in range(1, size + 1)]


MAX_READ = 64
"""Model descriptions :func:`read_info` keeps in a process (a sweep's worker opens the same
FMU a few times in every run: the simulation, the verification's true rates and its
linearization)."""
_READ: dict[tuple, FMUInfo] = {}


def _signature(folder: Path) -> tuple | None:
    """What identifies the model description's bytes on disk: the description file's (or the
    archive's) device, inode, size and modification time in nanoseconds; None when it
    cannot be read (the read then reports why)."""
    try:
        st = (folder / "modelDescription.xml" if folder.is_dir() else folder).stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def read_info(folder: str | Path, origin: str | Path, structural: dict[str, int] | None = None) -> FMUInfo:
    """Read :class:`FMUInfo` from an unzipped FMU ``folder`` (or an archive); ``origin``
    names it in errors; ``structural`` overrides structural parameters' start values.

    Read once per process for each description (validated by fmpy against the FMI schema,
    about 5 ms): the result is kept while the file's :func:`_signature` is unchanged, so
    an FMU rewritten in place is read again. :class:`FMUInfo` is frozen and its callers
    only read it."""
    origin, folder = Path(origin), Path(folder)
    sig = _signature(folder)
    key = (str(folder), str(origin), tuple(sorted((structural or {}).items())), sig)
    if sig is not None and key in _READ:
        return _READ[key]
    info = _read_info(folder, origin, structural)
    if sig is not None:
        if len(_READ) >= MAX_READ:
            _READ.clear()
        _READ[key] = info
    return info


def _read_info(folder: Path, origin: Path, structural: dict[str, int] | None) -> FMUInfo:
    md = read_model_description_checked(folder, origin)
    kinds, ident = [], {}
    if md.modelExchange is not None:
        kinds.append("ME"); ident["ME"] = md.modelExchange.modelIdentifier
    if md.coSimulation is not None:
        kinds.append("CS"); ident["CS"] = md.coSimulation.modelIdentifier
    if not kinds:
        raise FMUError("the FMU offers neither Model Exchange nor Co-Simulation", file=str(origin))
    by_vr = {var.valueReference: var for var in md.modelVariables}
    struct = {var.name: var for var in md.modelVariables if var.causality == "structuralParameter"}
    values = {name: int(float(var.start)) for name, var in struct.items() if var.start is not None}
    values.update(structural or {})
    variables: dict[str, VariableInfo] = {}
    others: dict[str, VariableInfo] = {}
    for var in md.modelVariables:
        if var.causality == "independent":
            continue
        try:
            dims = _dims(var, by_vr)
        except FMUError as e:
            raise FMUError(e.message, file=str(origin)) from None
        info = VariableInfo(var.name, var.valueReference, var.causality or "local", var.variability or "continuous",
                            _size(dims, values, origin, var.name), var.start, getattr(var, "unit", None) or None,
                            var.description, float(var.nominal) if getattr(var, "nominal", None) else None,
                            var.initial, var.type, dims)
        (variables if var.type in _FLOAT_TYPES else others)[var.name] = info
    states = []
    for d in md.derivatives:
        state = d.variable.derivative
        if state is not None:
            states += _elements(state.name, variables[state.name].size if state.name in variables else 1)
    by_causality = lambda c: tuple(n for n, v in variables.items() if v.causality == c)
    binaries = folder / "binaries"
    return FMUInfo(path=origin, model_name=md.modelName, fmi_version=md.fmiVersion, kinds=tuple(kinds),
                   model_identifier=ident, generation_tool=md.generationTool,
                   guid=md.guid if md.fmiVersion.startswith("2") else md.instantiationToken,
                   variables=variables, states=tuple(states), inputs=by_causality("input"),
                   outputs=by_causality("output"), parameters=by_causality("parameter"),
                   structural={n: others.get(n) or variables[n] for n in struct}, others=others,
                   event_indicators=int(md.numberOfEventIndicators or 0),
                   has_sources=(folder / "sources").is_dir() if folder.is_dir() else False,
                   binaries=tuple(sorted(p.name for p in binaries.iterdir())) if folder.is_dir() and binaries.is_dir()
                   else ())
