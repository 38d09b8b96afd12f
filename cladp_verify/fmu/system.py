"""A plant made of several FMUs: an SSP 1.0 system, or components and connections named
in the scenario, presented to the co-simulation master as one :class:`~.plant.Plant`.

A :class:`System` has the plant contract of one FMU: its variables are named
``component.variable``; in Model Exchange its continuous states are the components'
states concatenated (in the order the components are declared) and every evaluation
(a read of an output, of the derivatives or of the event indicators after a state or an
input changed) first resolves the connections in dependency order: an output is read
only once every input it depends on (the model structure's ``dependencies``; an output
that declares none depends on every input) has been written. A cycle of such
dependencies is an algebraic loop and is refused with the cycle named. Events from any
component are handled as for one FMU: the system's event indicators are the components'
concatenated, its next time event the earliest, and an event runs every component's event
iteration in dependency order. In Co-Simulation a master step steps every component with
its inputs held, in a stated schedule (:data:`SCHEDULES`). A mixed system (Co-Simulation
with some components in Model Exchange, :func:`with_kinds`) integrates those components'
states together inside each master step with the plant's integrator, the connections
between them resolved at every evaluation and their inputs from the stepped components
held over the step; in the schedule they are one unit, at the place of the first of them.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast
from xml.etree import ElementTree

import numpy as np

from ..errors import FMUCallError, FMUError, InputError
from .info import FMUInfo, VariableInfo, read_info
from .plant import Exchange, Plant, Selection

SCHEDULES = {
    "gauss-seidel": "the components in dependency order (a cycle through states broken in declaration order), each "
                    "stepped with the outputs its predecessors reached at the end of the step",
    "jacobi": "every component stepped from the outputs all reached at the start of the step",
}
_SHIFT = 32                                  # a component's value references: (index << _SHIFT) | vr
_SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"


@dataclass(frozen=True)
class Connection:
    """An output of one component wired to an input of another."""

    start: str
    start_var: str
    end: str
    end_var: str

    def __str__(self) -> str:
        return f"{self.start}.{self.start_var} -> {self.end}.{self.end_var}"


@dataclass
class SystemSpec:
    """What a system is made of: components (name -> FMU), connections, parameter values
    (``component.variable`` -> value), where it was described (``origin``, ``key``)."""

    name: str
    components: dict[str, Path]
    connections: tuple[Connection, ...]
    parameters: dict[str, float] = field(default_factory=dict)
    origin: Path = Path(".")
    key: str = "plant.components"
    schedule: str = "gauss-seidel"
    inputs: tuple[str, ...] = ()             # the inputs the scenario drives (``component.variable``)
    kinds: dict[str, str] = field(default_factory=dict)   # a mixed system: component -> "ME" (or "CS")
    integrator: str = "euler"                # a mixed system's Model Exchange components are integrated so
    rtol: float = 1e-8
    atol: float = 1e-10


# ---- reading -------------------------------------------------------------------------


def read_ssp(path: str | Path, key: str = "plant.ssp") -> SystemSpec:
    """An SSP 1.0 file (zip archive or unzipped folder): its top-level system's components
    (FMUs under ``resources/``), connections and parameter bindings (SSV files, at the
    system level with names ``component.variable``, at a component with ``variable``)."""
    from .. import ssv
    path = Path(path)
    root = _unpacked(path, key)
    ssd = root / "SystemStructure.ssd"
    if not ssd.is_file():
        raise InputError("no SystemStructure.ssd in the SSP", file=str(path), key=key)
    try:
        tree = ElementTree.parse(ssd).getroot()
    except ElementTree.ParseError as e:
        raise InputError(f"SystemStructure.ssd is not XML: {e}", file=str(path), key=key) from None
    system = tree.find(f"{_SSD}System")
    if system is None:
        raise InputError("SystemStructure.ssd has no ssd:System", file=str(path), key=key)
    components: dict[str, Path] = {}
    parameters: dict[str, float] = {}
    for comp in system.iterfind(f"{_SSD}Elements/{_SSD}Component"):
        name, source = comp.get("name", ""), comp.get("source", "")
        if comp.get("type", "application/x-fmu-sharedlibrary") != "application/x-fmu-sharedlibrary":
            raise InputError(f"component {name!r} is of type {comp.get('type')}; only FMUs are supported",
                             file=str(path), key=key)
        fmu = (root / source).resolve()
        if not name.isidentifier() or not fmu.is_relative_to(root.resolve()) or not fmu.exists():
            raise InputError(f"component {name!r}: source {source!r} is not an FMU inside the SSP", file=str(path),
                             key=key)
        components[name] = fmu
        for binding in comp.iterfind(f"{_SSD}ParameterBindings/{_SSD}ParameterBinding"):
            values = ssv.read(_inside(root, binding.get("source", ""), path, key), key)
            parameters.update({f"{name}.{k}": v for k, v in values.items()})
    for binding in system.iterfind(f"{_SSD}ParameterBindings/{_SSD}ParameterBinding"):
        parameters.update(ssv.read(_inside(root, binding.get("source", ""), path, key), key))
    connections = tuple(Connection(c.get("startElement", ""), c.get("startConnector", ""), c.get("endElement", ""),
                                   c.get("endConnector", ""))
                        for c in system.iterfind(f"{_SSD}Connections/{_SSD}Connection"))
    return SystemSpec(tree.get("name", path.stem), components, connections, parameters, path, key)


def from_scenario(components: list[tuple[str, str]], connections: list[tuple[str, str]], base: Path,
                  schedule: str = "gauss-seidel") -> SystemSpec:
    """The system of ``[[plant.components]]`` (name, FMU path relative to ``base``) and
    ``plant.connections`` (``"component.output"``, ``"component.input"``)."""
    comps: dict[str, Path] = {}
    for i, (name, fmu) in enumerate(components):
        p = Path(fmu) if Path(fmu).is_absolute() else (base / fmu).resolve()
        if name in comps or not name.isidentifier():
            raise InputError(f"component name {name!r} is {'taken' if name in comps else 'not an identifier'}",
                             key=f"plant.components.{i}.name")
        if not p.exists():
            raise InputError(f"FMU not found: {p}", key=f"plant.components.{i}.fmu")
        comps[name] = p
    conns = []
    for i, (a, b) in enumerate(connections):
        ends = [s.split(".", 1) for s in (a, b)]
        if any(len(e) != 2 or e[0] not in comps for e in ends):
            raise InputError(f"{a!r} -> {b!r}: each end is component.variable, components: {', '.join(comps)}",
                             key=f"plant.connections.{i}")
        conns.append(Connection(ends[0][0], ends[0][1], ends[1][0], ends[1][1]))
    return SystemSpec(base.name, comps, tuple(conns), {}, base, "plant.connections", schedule)


def with_kinds(spec: SystemSpec, plant: Any, kinds: dict[str, str], key) -> SystemSpec:
    """``spec`` with its components' own kinds (``kinds``, component -> ``"ME"`` or
    ``"CS"``; ``key(component)`` the scenario key that gave it) and the plant's integrator
    (``plant``: the scenario's ``[plant]``). A component in Model Exchange in a
    Co-Simulation system makes it mixed; a component in Co-Simulation in a Model Exchange
    system is refused (the master integrates every component's states there)."""
    for name, k in kinds.items():
        if name not in spec.components:
            raise InputError(f"no component {name!r} (components: {', '.join(spec.components)})", key=key(name))
        if k == "CS" and plant.kind == "ME":
            raise InputError(f'component {name!r} runs in CS, in a system run in Model Exchange (plant.kind = "ME"), '
                             'which integrates every component: set plant.kind = "CS" for a mixed system',
                             key=key(name))
    spec.kinds = {n: k for n, k in kinds.items() if k != plant.kind}
    spec.integrator, spec.rtol, spec.atol = plant.integrator, plant.rtol, plant.atol
    return spec


def _unpacked(path: Path, key: str) -> Path:
    """The SSP's folder: itself, or the archive extracted once into the cache by content
    hash (the limits and the member check of FMU archives, :mod:`.build`)."""
    import os
    import shutil

    from . import build
    try:
        build.checked_fmu(path)
        if path.is_dir():
            return path
        target = build.cache_root() / "ssp" / build.content_hash(path)
        if not (target / "SystemStructure.ssd").is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=".partial-"))
            build.safe_extract(path, tmp)
            try:
                os.replace(tmp, target)
            except OSError:                              # another process extracted it first
                shutil.rmtree(tmp, ignore_errors=True)
    except FMUError as e:
        raise InputError(f"not a readable SSP: {e.message}", file=str(path), key=key) from None
    return target


def _inside(root: Path, source: str, path: Path, key: str) -> Path:
    p = (root / source).resolve()
    if not p.is_relative_to(root.resolve()) or not p.is_file():
        raise InputError(f"parameter binding {source!r} is not a file inside the SSP", file=str(path), key=key)
    return p


# ---- the system's facts, and its validation ------------------------------------------


def _model_structure(fmu: Path) -> tuple[dict[str, list[str] | None], dict[str, str]]:
    """Each output's inputs it depends on (None: not declared, so every input), and each
    variable's unit, its own or its declared type's."""
    from fmpy import read_model_description
    md = read_model_description(str(fmu), validate=False)
    out: dict[str, list[str] | None] = {}
    for unknown in md.outputs:
        deps = unknown.dependencies
        out[unknown.variable.name] = None if deps is None else [d.name for d in deps if d.causality == "input"]
    units = {v.name: v.unit or getattr(v.declaredType, "unit", None) or "" for v in md.modelVariables}
    return out, units


_TYPE = {"Real": "Float64"}                  # FMI 2.0's Real is FMI 3.0's Float64


@dataclass
class SystemFacts:
    """A system checked: its components' facts, the system's as one :class:`FMUInfo`, the
    connections in dependency order and the components in schedule order."""

    spec: SystemSpec
    infos: dict[str, FMUInfo]
    info: FMUInfo
    order: list[Connection]
    components: list[str]


def facts(spec: SystemSpec, kind: str | None = None, scenario_inputs: tuple[str, ...] = (),
          driven: bool = True) -> SystemFacts:
    """Read and check ``spec``: every connection joins an output to an input of the same
    type and unit, no input is wired twice, every input is driven (connected, a control
    input of the scenario, ``scenario_inputs``, or given a value in ``spec.parameters``: an
    input left at its start value would be a silent part of the system, as the parameters
    OpenModelica exports as inputs are), and no cycle of direct dependencies (an algebraic
    loop; ``driven = False`` skips the inputs' check, for a description). Each refusal names
    the component and the variable."""
    file = str(spec.origin)
    infos = {name: read_info(p, p) for name, p in spec.components.items()}
    if kind is not None:
        for name, inf in infos.items():
            want = component_kind(spec, name, kind)
            if want not in inf.kinds:
                raise InputError(f"component {name!r} offers {', '.join(inf.kinds)}, not {want}", file=file,
                                 key="plant.kind" if want == kind else _kind_key(spec, name))
    structure = {name: _model_structure(p) for name, p in spec.components.items()}
    wired: dict[tuple[str, str], Connection] = {}
    for c in spec.connections:
        a, b = _variable(infos, spec, c.start, c.start_var), _variable(infos, spec, c.end, c.end_var)
        ua, ub = structure[c.start][1].get(c.start_var, ""), structure[c.end][1].get(c.end_var, "")
        if a.causality != "output" or b.causality != "input":
            raise InputError(f"connection {c}: {c.start}.{c.start_var} is {a.causality} and {c.end}.{c.end_var} is "
                             f"{b.causality}; a connection runs from an output to an input", file=file, key=spec.key)
        if _TYPE.get(a.type, a.type) != _TYPE.get(b.type, b.type) or a.size != b.size:
            raise InputError(f"connection {c}: {c.start}.{c.start_var} is {a.type}[{a.size}], {c.end}.{c.end_var} "
                             f"is {b.type}[{b.size}]", file=file, key=spec.key)
        if ua != ub:
            raise InputError(f"connection {c}: unit mismatch, {c.start}.{c.start_var} in {ua or 'no unit'} and "
                             f"{c.end}.{c.end_var} in {ub or 'no unit'}", file=file, key=spec.key)
        if f"{c.end}.{c.end_var}" in scenario_inputs + spec.inputs:
            raise InputError(f"input {c.end}.{c.end_var} is connected ({c}) and a control input of the scenario",
                             file=file, key=spec.key)
        if (c.end, c.end_var) in wired:
            raise InputError(f"input {c.end}.{c.end_var} is connected twice ({wired[c.end, c.end_var]} and {c})",
                             file=file, key=spec.key)
        wired[c.end, c.end_var] = c
    for name, inf in infos.items():
        for v in inf.inputs:
            full = f"{name}.{v}"
            if (driven and (name, v) not in wired and full not in scenario_inputs + spec.inputs
                    and full not in spec.parameters):
                raise InputError(f"input {full} of component {name!r} is not connected, not a control input and not "
                                 "given a value: connect it, set it in plant.parameters (or an SSP parameter binding), "
                                 "or make it a control input", file=file, key=spec.key)
    order = _connection_order(spec, infos, {n: d for n, (d, _) in structure.items()}, wired, file)
    return SystemFacts(spec, infos, _system_info(spec, infos, order), order, _schedule_order(spec))


def component_kind(spec: SystemSpec, name: str, kind: str) -> str:
    """The kind component ``name`` runs in when the system runs in ``kind``: its own
    (``spec.kinds``) in Co-Simulation, Model Exchange for all in Model Exchange."""
    return spec.kinds.get(name, kind) if kind == "CS" else kind


def _kind_key(spec: SystemSpec, name: str) -> str:
    if spec.key == "plant.connections":
        return f"plant.components.{list(spec.components).index(name)}.kind"
    return f"plant.kinds.{name}"


def _variable(infos: dict[str, FMUInfo], spec: SystemSpec, comp: str, var: str) -> VariableInfo:
    if comp not in infos:
        raise InputError(f"no component {comp!r} (components: {', '.join(infos)})", file=str(spec.origin),
                         key=spec.key)
    if var not in infos[comp].variables:
        raise InputError(f"component {comp!r} has no real variable {var!r}", file=str(spec.origin), key=spec.key)
    return infos[comp].variables[var]


def _connection_order(spec: SystemSpec, infos: dict[str, FMUInfo], deps: dict[str, dict[str, list[str] | None]],
                      wired: dict[tuple[str, str], Connection], file: str) -> list[Connection]:
    """The connections in dependency order: a connection from ``a.y`` comes after every
    connection into an input of ``a`` that ``y`` depends on (an output that is a continuous
    state depends on none: the master sets it; one that declares no dependencies, on every
    input, as FMI says). A cycle is an algebraic loop, refused with its variables named."""

    def before(c: Connection) -> list[Connection]:
        inf = infos[c.start]
        d = [] if c.start_var in inf.states else deps[c.start].get(c.start_var, [])
        ins = list(inf.inputs) if d is None else d
        return [wired[c.start, i] for i in ins if (c.start, i) in wired]

    done: list[Connection] = []
    state: dict[Connection, int] = {}

    def visit(c: Connection, path: list[Connection]) -> None:
        if state.get(c) == 2:
            return
        if state.get(c) == 1:
            cycle = path[path.index(c):] + [c]
            raise InputError("algebraic loop: " + " -> ".join(f"{x.end}.{x.end_var}" for x in cycle)
                             + " (each output depends directly on the input before it); break it with a state or a "
                             "delay", file=file, key=spec.key)
        state[c] = 1
        for b in before(c):
            visit(b, path + [c])
        state[c] = 2
        done.append(c)

    for c in spec.connections:
        visit(c, [])
    return done


def _schedule_order(spec: SystemSpec) -> list[str]:
    """The components in dependency order (a component after those it takes inputs from),
    a cycle broken at its first-declared component."""
    names = list(spec.components)
    preds = {n: {c.start for c in spec.connections if c.end == n and c.start != n} for n in names}
    order: list[str] = []
    while len(order) < len(names):
        left = [n for n in names if n not in order]
        ready = [n for n in left if preds[n] <= set(order)]
        order.append(ready[0] if ready else left[0])
    return order


@dataclass(frozen=True)
class SystemInfo(FMUInfo):
    """The facts of a system as one FMU's, with its components, connections (in dependency
    order) and schedule, which :meth:`as_dict` records too (results, reports)."""

    components: dict[str, FMUInfo] = field(default_factory=dict, repr=False)
    connections: tuple[str, ...] = ()
    schedule: str = ""

    def as_dict(self) -> dict:
        return {**super().as_dict(), "schedule": self.schedule, "connections": list(self.connections),
                "components": [{"name": n, "model_name": inf.model_name, "path": str(inf.path),
                                "fmi_version": inf.fmi_version, "generation_tool": inf.generation_tool,
                                "guid": inf.guid} for n, inf in self.components.items()]}


def _system_info(spec: SystemSpec, infos: dict[str, FMUInfo], order: list[Connection]) -> FMUInfo:
    """The system as one :class:`FMUInfo`: every variable named ``component.variable``
    with its value reference made unique (``index << 32 | vr``)."""
    variables: dict[str, VariableInfo] = {}
    lists: dict[str, list[str]] = {"states": [], "inputs": [], "outputs": [], "parameters": []}
    for i, (name, inf) in enumerate(infos.items()):
        for v in inf.variables.values():
            variables[f"{name}.{v.name}"] = replace(v, name=f"{name}.{v.name}", vr=(i << _SHIFT) | v.vr)
        for k in lists:
            lists[k] += [f"{name}.{v}" for v in getattr(inf, k)]
    kinds = tuple(k for k in ("ME", "CS") if all(component_kind(spec, n, k) in inf.kinds for n, inf in infos.items()))
    first = next(iter(infos.values()))
    return SystemInfo(path=spec.origin, model_name=spec.name, fmi_version=first.fmi_version, kinds=kinds,
                   model_identifier={}, generation_tool="system of " + ", ".join(infos), guid="", variables=variables,
                   states=tuple(lists["states"]), inputs=tuple(lists["inputs"]), outputs=tuple(lists["outputs"]),
                   parameters=tuple(lists["parameters"]),
                   event_indicators=sum(inf.event_indicators for inf in infos.values()),
                   has_sources=all(inf.has_sources for inf in infos.values()), components=dict(infos),
                   connections=tuple(str(c) for c in order),
                   schedule=f"{spec.schedule}: {', '.join(_schedule_order(spec))}" + (
                       "; integrated in Model Exchange inside each step: " + ", ".join(me) if (me := [
                           n for n in infos if spec.kinds.get(n) == "ME"]) else ""))


def load_facts(source: Path | SystemSpec, driven: bool = True) -> SystemFacts:
    return facts(source if isinstance(source, SystemSpec) else read_ssp(source), driven=driven)


def describe(f: SystemFacts) -> list[str]:
    """The system's components, connections and schedule, above its variables as one FMU's
    (``fmu inspect`` on an SSP)."""
    lines = [f"system {f.spec.name} ({f.spec.origin})", "components:"]
    lines += [f"  {n}: {inf.model_name} (FMI {inf.fmi_version}, {', '.join(inf.kinds)}, {inf.n_states} states)"
              for n, inf in f.infos.items()]
    lines += ["connections, in dependency order:"] + [f"  {c}" for c in f.order]
    lines += ["Co-Simulation schedule (gauss-seidel): " + ", ".join(f.components)]
    if f.spec.kinds:
        lines += ["in Model Exchange inside each Co-Simulation step: " + ", ".join(
            n for n, k in f.spec.kinds.items() if k == "ME")]
    if f.spec.parameters:
        lines += ["parameter bindings: " + ", ".join(f"{k} = {v:g}" for k, v in f.spec.parameters.items())]
    wired = {f"{c.end}.{c.end_var}" for c in f.spec.connections}
    free = [v for v in f.info.inputs if v not in wired and v not in f.spec.parameters]
    lines += ["inputs to drive (a control input of the scenario, or a value in plant.parameters): "
              + (", ".join(free) or "none")]
    return lines + f.info.describe()


def refuse_system(scn: Any, what: str, ssp: bool = False) -> None:
    """:class:`InputError` for a command that takes one plant FMU (or, ``ssp``, an SSP
    file too), on a scenario whose plant is a system (given as components)."""
    if getattr(scn, "system", None) is not None and not (ssp and scn.config.plant.ssp):
        key = "plant.ssp" if scn.config.plant.ssp else "plant.components"
        raise InputError(f"{what} takes a plant of one FMU{' or an SSP file' if ssp else ''}; a plant made of "
                         f"several FMUs {'given as plant.components' if ssp else ''} is not supported there yet"
                         .replace("  ", " "), file=str(scn.path), key=key)


def open_plant(source: str | Path | SystemSpec, kind: str = "ME", instance_name: str = "plant",
               structural: dict[str, int] | None = None, driven: tuple[str, ...] = ()) -> Plant:
    """A :class:`Plant` for an FMU, a :class:`System` for an SSP file or a :class:`SystemSpec`
    (``driven``: the inputs and parameters the caller sets, ``component.variable``). A
    system has the plant's interface without being one (typed as a plant for its callers)."""
    if isinstance(source, SystemSpec) or Path(source).suffix == ".ssp":
        spec = source if isinstance(source, SystemSpec) else read_ssp(source)
        return cast(Plant, System(spec, kind, instance_name, driven))
    return Plant(source, kind, instance_name=instance_name, structural=structural)


# ---- the system as a plant -----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SystemSelection:
    """Variables of a system resolved once: per component, its :class:`Selection` and the
    positions of its variables in the requested order."""

    names: tuple[str, ...]
    parts: tuple[tuple[int, Selection, np.ndarray], ...]

    def __len__(self) -> int:
        return len(self.names)


class System:
    """Several FMUs as one plant (the interface of :class:`~.plant.Plant` that the loops,
    the linearization and the open loop use).

    Parameters
    ----------
    spec : SystemSpec
        Components, connections, parameter values.
    kind : {"ME", "CS"}
        Every component is driven in this kind, but in ``"CS"`` those that ``spec.kinds``
        puts in Model Exchange (a mixed system).
    """

    def __init__(self, spec: SystemSpec, kind: str = "ME", instance_name: str = "plant",
                 scenario_inputs: tuple[str, ...] = ()):
        self.spec, self.kind = spec, kind
        self.facts = facts(spec, kind, scenario_inputs)
        self.info = self.facts.info
        self.path = spec.origin
        self.names = list(spec.components)
        self.kinds = [component_kind(spec, n, kind) for n in self.names]
        self.parts = [Plant(p, k, instance_name=f"{instance_name}.{n}")
                      for (n, p), k in zip(spec.components.items(), self.kinds)]
        self._index = {n: i for i, n in enumerate(self.names)}
        self._offsets = np.cumsum([0] + [p.n_states for p in self.parts])
        self._schedule = [self._index[n] for n in self.facts.components]
        self._me = [i for i in self._schedule if self.kinds[i] == "ME"] if kind == "CS" else []
        self._units: list[int | None] = []      # the schedule's units: a component, or None for the ME ones
        for i in self._schedule:
            unit = None if i in self._me else i
            if unit is not None or None not in self._units:
                self._units.append(unit)
        if self._me:
            for i in self._me:
                if self.facts.infos[self.names[i]].event_indicators:
                    raise InputError(f"component {self.names[i]!r} has event indicators; in a mixed system its "
                                     "Model Exchange side is integrated inside the master step, where no event is "
                                     "located: run it in CS, or the whole system in Model Exchange",
                                     file=str(spec.origin), key=_kind_key(spec, self.names[i]))
            from .. import integrators
            name = "euler" if spec.integrator == "imex" else spec.integrator   # imex: Euler on a plant's states
            self._integrator = integrators.make(name, spec.rtol, spec.atol)
        self.time = 0.0
        self.events = 0
        self._dirty = True
        self._links: list[tuple[Exchange, Exchange, int]] | None = None
        self._feed_links: list[tuple[Exchange, Exchange, int | None]] | None = None
        self._initialized = False

    # ---- variables -------------------------------------------------------

    def _split(self, name: str, key: str | None) -> tuple[int, str]:
        comp, _, var = name.partition(".")
        if comp not in self._index or not var:
            raise InputError(f"{name!r} is not component.variable (components: {', '.join(self.names)})", key=key)
        return self._index[comp], var

    def select(self, names: list[str] | tuple[str, ...], key: str | None = None) -> SystemSelection:
        by: dict[int, list[tuple[int, str]]] = {}
        for pos, name in enumerate(names):
            i, var = self._split(name, key)
            by.setdefault(i, []).append((pos, var))
        parts = tuple((i, self.parts[i].select([v for _, v in items], key), np.array([p for p, _ in items], int))
                      for i, items in sorted(by.items()))
        return SystemSelection(tuple(names), parts)

    def get(self, sel: SystemSelection) -> np.ndarray:
        self.settle()
        out = np.empty(len(sel))
        for i, s, pos in sel.parts:
            out[pos] = self.parts[i].get(s)
        return out

    def set(self, sel: SystemSelection, values) -> None:
        values = np.asarray(values, dtype=float).reshape(-1)
        for i, s, pos in sel.parts:
            self.parts[i].set(s, values[pos])
        self._dirty = True

    def settle(self) -> None:
        """Resolve the connections in dependency order, when a state or an input changed."""
        if not self._dirty:
            return
        for reader, writer, _ in self._bound():
            reader.read_x()
            writer.write_u()
        self._dirty = False

    def _bound(self) -> list[tuple[Exchange, Exchange, int]]:
        """The connections bound to their calls, in dependency order (made once a set-up)."""
        if self._links is None:
            self._links = [self._link(c) for c in self.facts.order]
        return self._links

    def _feeds(self) -> list[tuple[Exchange, Exchange, int | None]]:
        """The connections a Gauss-Seidel step resolves before each unit of the schedule,
        in dependency order, each with the unit it feeds (None: the Model Exchange
        components of a mixed system, whose connections among themselves :meth:`integrate`
        resolves)."""
        if self._feed_links is None:
            me = set(self._me)
            self._feed_links = [(r, w, None if end in me else end) for (r, w, end), c in zip(self._bound(), self.facts.order)
                                if not (end in me and self._index[c.start] in me)]
        return self._feed_links

    def _link(self, c: Connection) -> tuple[Exchange, Exchange, int]:
        """A connection as two bound calls sharing one buffer: get the output, set the input."""
        a, b = self.parts[self._index[c.start]], self.parts[self._index[c.end]]
        buf, none = np.zeros(1), np.zeros(0)
        me = lambda p: (np.zeros(p.n_states), np.zeros(p.n_states)) if p.kind == "ME" else (None, None)
        reader = a.exchange(a.select([c.start_var]), a.select([]), buf, none, *me(a))
        writer = b.exchange(b.select([]), b.select([c.end_var]), none, buf, *me(b))
        return reader, writer, self._index[c.end]

    # ---- life cycle --------------------------------------------------------

    def setup(self, values: dict[str, float] | None = None, start_time: float = 0.0) -> None:
        """Every component set up with its parameter values (the system's, then ``values``),
        in schedule order; then the connections resolved."""
        per: list[dict[str, float]] = [{} for _ in self.parts]
        for name, v in {**self.spec.parameters, **(values or {})}.items():
            i, var = self._split(name, "plant.parameters")
            per[i][var] = v
        self.time = start_time
        for i in self._schedule:
            self.parts[i].setup(per[i], start_time)
        self._initialized = True
        self._dirty = True
        self.settle()

    def reset(self) -> None:
        for p in self.parts:
            p.reset()
        self._links, self._feed_links, self._initialized = None, None, False

    def close(self) -> None:
        for p in self.parts:
            p.close()
        self._links, self._feed_links, self._initialized = None, None, False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- Model Exchange ----------------------------------------------------

    @property
    def n_states(self) -> int:
        return int(self._offsets[-1])

    @property
    def next_event_time(self) -> float | None:
        times = [p.next_event_time for p in self.parts if p.next_event_time is not None]
        return min(times) if times else None

    def _slices(self):
        return [slice(int(a), int(b)) for a, b in zip(self._offsets[:-1], self._offsets[1:])]

    def get_states(self) -> np.ndarray:
        return np.concatenate([p.get_states() for p in self.parts]) if self.parts else np.zeros(0)

    def set_states(self, x, time: float | None = None) -> None:
        if time is not None:
            self.time = time
        for p, s in zip(self.parts, self._slices()):
            p.set_states(np.asarray(x, float)[s], time)
        self._dirty = True

    def derivatives(self) -> np.ndarray:
        self.settle()
        return np.concatenate([p.derivatives() for p in self.parts])

    def non_finite_derivatives(self, time: float | None = None) -> FMUCallError:
        return FMUCallError(self.info.file_name, "GetDerivatives", self.time if time is None else time,
                            "derivatives are not finite")

    def state_order(self, names: list[str]) -> np.ndarray | None:
        order = list(self.info.states)
        return np.array([order.index(v) for v in names]) if all(v in order for v in names) else None

    def rates_at(self, order: np.ndarray, inputs: SystemSelection, x, u) -> np.ndarray:
        full = np.empty(self.n_states)
        full[order] = x
        self.set_states(full)
        self.set(inputs, u)
        return self.derivatives()[order]

    def rates_many(self, order, inputs, X, U, rows=None) -> np.ndarray:
        return np.array([self.rates_at(order, inputs, x, u) for x, u in zip(X, U)])

    def exchange(self, xsel: SystemSelection, usel: SystemSelection, x: np.ndarray, u: np.ndarray,
                 states: np.ndarray | None = None, ders: np.ndarray | None = None) -> SystemExchange:
        return SystemExchange(self, xsel, usel, x, u, states, ders)

    def completed_step(self) -> bool:
        return any([p.completed_step() for p in self.parts])

    def event_indicators(self) -> np.ndarray:
        self.settle()
        return np.concatenate([p.event_indicators() for p in self.parts]) if self.parts else np.zeros(0)

    def handle_event(self) -> bool:
        """Every component's event iteration, in schedule order, the connections resolved
        before each."""
        changed = False
        for i in self._schedule:
            self.settle()
            changed |= self.parts[i].handle_event()
            self._dirty = True
        self.settle()
        self.events += 1
        return changed

    # ---- Co-Simulation -----------------------------------------------------

    def advance(self, h: float, t: float | None = None) -> None:
        t = self.time if t is None else t
        self.step_components(t, h, lambda i, tt, hh: self.parts[i].advance(hh, tt))
        self.time = t + h

    def step_components(self, t: float, h: float, step) -> None:
        """One communication step of every component (``step(i, t, h)``) in the schedule;
        a mixed system's Model Exchange components integrated together in their place
        (:meth:`integrate`)."""
        if self.spec.schedule == "jacobi":
            self.settle()
            for i in self._units:
                step(i, t, h) if i is not None else self.integrate(t, h)
        else:                                 # each component's inputs from its sources' outputs as they are now
            feeds = self._feeds()
            for i in self._units:
                for reader, writer, unit in feeds:
                    if unit == i:
                        reader.read_x()
                        writer.write_u()
                step(i, t, h) if i is not None else self.integrate(t, h)
        self._dirty = True

    def integrate(self, t: float, h: float) -> None:
        """A mixed system's Model Exchange components from ``t`` to ``t + h``, as one ODE
        of their states concatenated, with the plant's integrator (one step of it, as the
        Model Exchange loop takes one per master step): at every evaluation the connections
        between them are resolved in dependency order; their inputs from the stepped
        components stay as they were set before the step. A step event
        (``completedIntegratorStep``) runs their event iteration at ``t + h``; a time
        event inside the step is an error (no event is located inside a mixed step)."""
        parts = [self.parts[i] for i in self._me]
        ends = np.cumsum([0] + [p.n_states for p in parts])
        slices = [slice(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:])]
        inner = [link for link, c in zip(self._bound(), self.facts.order)
                 if self._index[c.start] in self._me and self._index[c.end] in self._me]

        def fun(tt: float, yy: np.ndarray) -> np.ndarray:
            for p, sl in zip(parts, slices):
                p.set_states(yy[sl], tt)
            for reader, writer, _ in inner:
                reader.read_x()
                writer.write_u()
            return np.concatenate([p.derivatives() for p in parts])

        for p in parts:
            te = p.next_event_time
            if te is not None and te < t + h:
                raise FMUCallError(p.info.file_name, "time event", t, f"a time event at {te:g} inside a master "
                                   "step of a mixed system (its Model Exchange components are integrated over the "
                                   "step without stopping): run the component in CS or the system in Model Exchange")
        y = np.concatenate([p.get_states() for p in parts])
        y1 = self._integrator.step(fun, t, y, h, fun(t, y))
        for p, sl in zip(parts, slices):
            p.set_states(y1[sl], t + h)
        if any([p.completed_step() for p in parts]):
            for reader, writer, _ in inner:
                reader.read_x()
                writer.write_u()
            for p in parts:
                p.handle_event()


class SystemExchange:
    """The calls of one master step on a system, bound to fixed buffers (as
    :class:`~.plant.Exchange` for one FMU): one exchange per component over its slice of
    the states and derivatives, the measured state and the input gathered and scattered by
    position; every read first resolves the connections."""

    def __init__(self, system: System, xsel: SystemSelection, usel: SystemSelection, x: np.ndarray, u: np.ndarray,
                 states: np.ndarray | None = None, ders: np.ndarray | None = None):
        self.plant, self.x, self.u, self.states, self.ders = system, x, u, states, ders
        self._parts: list[Exchange] = []
        self._xs: list[tuple[np.ndarray, np.ndarray]] = []
        self._us: list[tuple[np.ndarray, np.ndarray]] = []
        xparts = {i: (s, pos) for i, s, pos in xsel.parts}
        uparts = {i: (s, pos) for i, s, pos in usel.parts}
        for i, (p, sl) in enumerate(zip(system.parts, system._slices())):
            xs, xpos = xparts.get(i, (p.select([]), np.zeros(0, int)))
            us, upos = uparts.get(i, (p.select([]), np.zeros(0, int)))
            xb, ub = np.zeros(len(xs)), np.zeros(len(us))
            st = ((states[sl], ders[sl]) if system.kind == "ME" and states is not None and ders is not None else
                  (np.zeros(p.n_states), np.zeros(p.n_states)) if p.kind == "ME" else (None, None))
            self._parts.append(p.exchange(xs, us, xb, ub, *st))
            if len(xpos):
                self._xs.append((xb, xpos))
            if len(upos):
                self._us.append((ub, upos))

    def native(self) -> None:
        """A system's step is not made in C (:meth:`.plant.Exchange.native`)."""
        return None

    def read_x(self) -> np.ndarray:
        self.plant.settle()
        for ex in self._parts:
            ex.read_x()
        for xb, pos in self._xs:
            self.x[pos] = xb
        return self.x

    def write_u(self) -> None:
        for ub, pos in self._us:
            np.take(self.u, pos, out=ub)
        for ex in self._parts:
            ex.write_u()
        self.plant._dirty = True

    def set_states(self, t: float) -> None:
        self.plant.time = t
        for ex in self._parts:
            ex.set_states(t)
        self.plant._dirty = True

    def derivatives(self) -> None:
        self.plant.settle()
        for ex in self._parts:
            ex.derivatives()

    def completed_step(self) -> bool:
        return any([ex.completed_step() for ex in self._parts])

    def do_step(self, t: float, h: float) -> None:
        self.plant.step_components(t, h, lambda i, tt, hh: self._parts[i].do_step(tt, hh))
        self.plant.time = t + h

    def fail(self, role: str, status: int, message: str | None = None) -> Any:
        raise FMUCallError(self.plant.info.file_name, role, self.plant.time, message or f"status {status}")
