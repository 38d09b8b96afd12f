"""The closed loop as an SSP file (System Structure and Parameterization, SSP 1.0): the
plant (one FMU, or every component FMU of a plant made of several, with the system's own
connections) and an exported controller FMU (the frozen policy of a run, or the learning
controller of a scenario) as Co-Simulation components, wired, with the scenario's initial
state and plant parameters, so that an SSP-capable master runs the closed loop as it is.

Where the masters tried apply the start values (measured, ``tests/test_export.py`` and
``tests/test_system_export.py``): fmpy takes a parameter set the caller reads from
``resources/run.ssv`` (system level, names ``plant.<variable>``, or for a system
``<component>.<variable>``); ecos applies each plant component's own binding
(``resources/plant.ssv``, or for a system ``resources/components/<component>.ssv``, names
``<variable>``) when initialized with its set's name ``run``; libcosim applies that
component binding to parameters and inputs only (its SSP loader drops a start value of an
output or local variable with a warning), so a state's start value goes to libcosim
through its initial-value call (``cosim_execution_set_real_initial_value``), or through
the archive's ``OspSystemStructure.xml`` (libcosim's own format, :func:`osp_structure`),
loaded from the unzipped folder. libcosim connects outputs only: each state is wired from
the plant output that carries it (:func:`plant_outputs`)."""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from .. import __version__
from ..errors import InputError
from .archive import write_zip

Wire = tuple[tuple[str, str], tuple[str, str]]       # ((component, output), (component, input))


def plant_outputs(scn) -> list[str]:
    """The plant output wired to the controller for each state of ``scn``: the state's FMU
    variable where it is an output; else an output on the same value reference (an alias),
    or the output ``y`` that OpenModelica's local ``_D_outputAlias_y`` state is copied to.
    For a plant made of several FMUs each is ``component.output``, of the state's
    component. A state no output carries is refused (``plant.variables.<state>``): SSP
    masters such as libcosim take connections from outputs only."""
    from ..fmu.info import read_info
    system = getattr(scn, "system", None)
    infos = ({n: read_info(p, p) for n, p in system.components.items()} if system is not None
             else {"": read_info(scn.fmu_path, scn.fmu_path)})
    for comp, inf in infos.items():
        if system is not None and "CS" not in inf.kinds:
            raise InputError(f"component {comp!r} offers only Model Exchange; the SSP's masters (libcosim, ecos, "
                             "fmpy) step every component in Co-Simulation, so export --ssp needs a Co-Simulation "
                             "side of each", key=_component_key(scn, comp))
    found = []
    for name, full in zip(scn.config.system.states, scn.state_vars):
        comp, var = full.split(".", 1) if system is not None else ("", full)
        out = _carrier(infos[comp], var, name, "the plant FMU" if system is None else f"component {comp!r}")
        found.append(f"{comp}.{out}" if system is not None else out)
    return found


def _component_key(scn, comp: str) -> str:
    if scn.config.plant.ssp:
        return "plant.ssp"
    return f"plant.components.{[c.name for c in scn.config.plant.components].index(comp)}.fmu"


def _carrier(info, var: str, name: str, what: str) -> str:
    """The output of ``info`` that carries its variable ``var`` (state ``name`` of the scenario)."""
    v = info.variables[var]
    alias = [o for o in info.outputs if info.variables[o].vr == v.vr]
    om = var.removeprefix("_D_outputAlias_")
    if v.causality == "output":
        return var
    if alias or (om != var and om in info.outputs):
        return alias[0] if alias else om
    raise InputError(f"the state {var!r} is a {v.causality} variable of {what} and no output carries "
                     f"it; an SSP connects outputs (libcosim refuses other sources), so export --ssp needs "
                     f"an output of the state (outputs: {', '.join(info.outputs) or 'none'})",
                     key=f"plant.variables.{name}")


def parameter_set(values: dict, prefix: str = "") -> str:
    """An SSV parameter set named ``run`` of ``values`` (variable name -> number), each
    name preceded by ``prefix``."""
    return "\n".join(['<?xml version="1.0" encoding="UTF-8"?>',
                      '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
                      'version="1.0" name="run">', "  <ssv:Parameters>",
                      *[f'    <ssv:Parameter name={quoteattr(prefix + k)}><ssv:Real value="{float(v)!r}"/>'
                        "</ssv:Parameter>" for k, v in values.items()],
                      "  </ssv:Parameters>", "</ssv:ParameterSet>", ""])


def osp_structure(values: dict[str, dict], wires: list[Wire], component: str, dt: float) -> str:
    """``OspSystemStructure.xml`` (libcosim's OSP-IS format, fixed step ``dt``) of the
    same FMUs (the plant's, ``values`` their start values by component, then the
    controller ``component``), wires and start values: its ``InitialValues`` reach a state
    that is an output, which libcosim's SSP loader does not bind, so the unzipped SSP
    folder runs from ``x0`` in libcosim (``CosimExecution.from_osp_config_file``)."""
    side = lambda c: f"resources/{c}.fmu"
    var = lambda c, v: f"<Variable simulator={quoteattr(c)} name={quoteattr(v)}/>"
    simulators = []
    for name, vals in values.items():
        simulators += [f"    <Simulator name={quoteattr(name)} source={quoteattr(side(name))}>",
                       *(["      <InitialValues>",
                          *[f'        <InitialValue variable={quoteattr(k)}><Real value="{float(v)!r}"/></InitialValue>'
                            for k, v in vals.items()],
                          "      </InitialValues>"] if vals else []), "    </Simulator>"]
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">',
        f"  <BaseStepSize>{dt!r}</BaseStepSize>", "  <Algorithm>fixedStep</Algorithm>", "  <Simulators>",
        *simulators, f'    <Simulator name="{component}" source="{side(component)}"/>', "  </Simulators>",
        "  <Connections>",
        *[f"    <VariableConnection>{var(a, ac)}{var(b, bc)}</VariableConnection>" for (a, ac), (b, bc) in wires],
        "  </Connections>", "</OspSystemStructure>", ""])


@dataclass
class _Loop:
    """What the closed loop's SSP holds: the plant's components (name -> FMU, in the
    system's order), each one's start values (variable -> value), every wire (the
    system's own connections, the states to the controller, its control to the plant),
    the controller's component name and where each component's parameter set goes."""

    components: dict[str, Path]
    values: dict[str, dict[str, float]]
    wires: list[Wire]
    controller: str
    bindings: dict[str, str]                  # component -> its SSV file in the archive
    prefix: dict[str, str]                    # component -> its names' prefix in the system-level set


def _loop(scn, component: str) -> _Loop:
    """The plant of ``scn`` as the SSP's components: one FMU named ``plant``, or a
    system's components under their names (the controller named ``component``, or with
    ``_`` appended while a component has that name)."""
    cfg = scn.config
    outputs = plant_outputs(scn)
    x0 = dict(zip(scn.state_vars, cfg.plant.x0 or []))
    system = getattr(scn, "system", None)
    if system is None:
        values = {"plant": {**dict(cfg.plant.parameters), **x0}}
        wires = ([(("plant", o), (component, v)) for o, v in zip(outputs, scn.state_vars)]
                 + [((component, v), ("plant", v)) for v in scn.input_vars])
        return _Loop({"plant": scn.fmu_path}, values, wires, component, {"plant": "resources/plant.ssv"},
                     {"plant": "plant."})
    while component in system.components:
        component += "_"
    values = {n: {} for n in system.components}
    for full, v in {**system.parameters, **x0}.items():
        comp, var = full.split(".", 1)
        values[comp][var] = v
    split = lambda full: tuple(full.split(".", 1))
    wires = [((c.start, c.start_var), (c.end, c.end_var)) for c in system.connections]
    wires += [(split(o), (component, v)) for o, v in zip(outputs, scn.state_vars)]
    wires += [((component, v), split(v)) for v in scn.input_vars]
    return _Loop(dict(system.components), values, wires, component,
                 {n: f"resources/components/{n}.ssv" for n in system.components}, {n: f"{n}." for n in system.components})


def closed_loop_ssp(scn, controller: Path, what: str, out: str | Path, component: str = "policy",
                    observed: tuple = ()) -> Path:
    """The SSP file ``out`` of the plant of ``scn`` (its FMU, or every component FMU of a
    plant made of several, each with a binary for this platform) and the exported
    ``controller`` FMU (component ``component``; ``what`` says which controller it is):
    a system's own connections, the plant's state variables wired to the controller's
    inputs (from the outputs that carry them, :func:`plant_outputs`) and the controller's
    outputs to the plant's inputs, ``plant.x0`` and the plant's parameter values
    (``plant.parameters``, and a system's parameter bindings) in ``resources/run.ssv``
    (bound at the system level, names ``plant.<variable>``, or ``<component>.<variable>``)
    and in a binding of each plant component (``resources/plant.ssv``, or
    ``resources/components/<component>.ssv``, names ``<variable>``), every set named
    ``run``, the duration in ``DefaultExperiment`` and the step in an annotation; beside
    them the same closed loop as libcosim's own format (:func:`osp_structure`).
    ``observed`` names more outputs of the controller to declare as connectors (not
    connected), so that a master records them (the learning controller's weights). Only
    connected variables are connectors: a master such as fmpy's sets every input
    connector from its connection, so an input held at a value (a parameter exported as
    an input) is left to the bindings."""
    from ..fmu import build
    cfg = scn.config
    loop = _loop(scn, component)
    component = loop.controller
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        fmus = {n: build.build_fmu(p, tmp / f"{n}.fmu") for n, p in loop.components.items()}
        conn = lambda name, kind: f'          <ssd:Connector name={quoteattr(name)} kind="{kind}"><ssc:Real/></ssd:Connector>'

        def connectors(comp: str) -> list[str]:
            outs = list(dict.fromkeys(v for (c, v), _ in loop.wires if c == comp))
            ins = list(dict.fromkeys(v for _, (c, v) in loop.wires if c == comp))
            extra = list(observed) if comp == component else []
            return [*(conn(v, "output") for v in outs if comp != component), *(conn(v, "input") for v in ins),
                    *(conn(v, "output") for v in outs if comp == component), *(conn(v, "output") for v in extra)]

        elements = []
        for n in loop.components:
            elements += [f'      <ssd:Component name="{n}" source="resources/{n}.fmu" type="application/x-fmu-sharedlibrary">',
                         "        <ssd:Connectors>", *connectors(n), "        </ssd:Connectors>",
                         "        <ssd:ParameterBindings>",
                         f'          <ssd:ParameterBinding source="{loop.bindings[n]}"/>',
                         "        </ssd:ParameterBindings>", "      </ssd:Component>"]
        elements += [f'      <ssd:Component name="{component}" source="resources/{component}.fmu" '
                     'type="application/x-fmu-sharedlibrary">', "        <ssd:Connectors>", *connectors(component),
                     "        </ssd:Connectors>", "      </ssd:Component>"]
        ssd = "\n".join([
            '<?xml version="1.0" encoding="UTF-8"?>',
            '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
            '  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0"',
            f'  name={quoteattr(scn.name + "_closed_loop")} generationTool="cladp-verify {__version__}">',
            f'  <ssd:System name="closed_loop" description={quoteattr(f"the plant and the {what} of {scn.name}")}>',
            "    <ssd:ParameterBindings>",
            '      <ssd:ParameterBinding source="resources/run.ssv"/>',
            "    </ssd:ParameterBindings>",
            "    <ssd:Elements>", *elements, "    </ssd:Elements>",
            "    <ssd:Connections>",
            *[f'      <ssd:Connection startElement="{a}" startConnector={quoteattr(ac)} endElement="{b}" '
              f"endConnector={quoteattr(bc)}/>" for (a, ac), (b, bc) in loop.wires],
            "    </ssd:Connections>",
            "  </ssd:System>",
            f'  <ssd:DefaultExperiment startTime="0" stopTime="{float(cfg.duration)!r}">',
            "    <ssd:Annotations>",
            f'      <ssc:Annotation type="org.cladp-verify.step"><step size="{float(cfg.dt)!r}"/></ssc:Annotation>',
            "    </ssd:Annotations>",
            "  </ssd:DefaultExperiment>",
            "</ssd:SystemStructureDescription>", ""])
        system_set = {f"{loop.prefix[n]}{k}": v for n, vals in loop.values.items() for k, v in vals.items()}
        members: list = [("SystemStructure.ssd", ssd), ("resources/run.ssv", parameter_set(system_set)),
                         ("OspSystemStructure.xml", osp_structure(loop.values, loop.wires, component, float(cfg.dt)))]
        members += [(loop.bindings[n], parameter_set(loop.values[n])) for n in loop.components]
        members += [(f"resources/{n}.fmu", f) for n, f in fmus.items()]
        members += [(f"resources/{component}.fmu", Path(controller))]
        return write_zip(out, members, "SSP")
