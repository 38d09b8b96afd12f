"""The closed loop as an SSP file (System Structure and Parameterization, SSP 1.0): the
plant FMU and an exported controller FMU (the frozen policy of a run, or the learning
controller of a scenario) as two Co-Simulation components, wired, with the scenario's
initial state and plant parameters, so that an SSP-capable master runs the closed loop as
it is.

Where the masters tried apply the start values (measured, ``tests/test_export.py``): fmpy
takes a parameter set the caller reads from ``resources/run.ssv`` (system level, names
``plant.<variable>``); ecos applies the plant component's own binding
(``resources/plant.ssv``, names ``<variable>``) when initialized with its set's name
``run``; libcosim applies that component binding to parameters and inputs only (its SSP
loader drops a start value of an output or local variable with a warning), so a state's
start value goes to libcosim through its initial-value call
(``cosim_execution_set_real_initial_value``), or through the archive's
``OspSystemStructure.xml`` (libcosim's own format, :func:`osp_structure`), loaded from the
unzipped folder. libcosim connects outputs only: each state
is wired from the plant output that carries it (:func:`plant_outputs`)."""
from __future__ import annotations

import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from .. import __version__
from ..errors import InputError
from .archive import write_zip


def plant_outputs(scn) -> list[str]:
    """The plant output wired to the controller for each state of ``scn``: the state's FMU
    variable where it is an output; else an output on the same value reference (an alias),
    or the output ``y`` that OpenModelica's local ``_D_outputAlias_y`` state is copied to.
    A state no output carries is refused (``plant.variables.<state>``): SSP masters such
    as libcosim take connections from outputs only."""
    from ..fmu.info import read_info
    from ..fmu.system import refuse_system
    refuse_system(scn, "export --ssp (the closed loop's SSP holds the plant FMU and the controller)")
    info = read_info(scn.fmu_path, scn.fmu_path)
    found = []
    for name, var in zip(scn.config.system.states, scn.state_vars):
        v = info.variables[var]
        alias = [o for o in info.outputs if info.variables[o].vr == v.vr]
        om = var.removeprefix("_D_outputAlias_")
        if v.causality == "output":
            found.append(var)
        elif alias or (om != var and om in info.outputs):
            found.append(alias[0] if alias else om)
        else:
            raise InputError(f"the state {var!r} is a {v.causality} variable of the plant FMU and no output carries "
                             f"it; an SSP connects outputs (libcosim refuses other sources), so export --ssp needs "
                             f"an output of the state (outputs: {', '.join(info.outputs) or 'none'})",
                             key=f"plant.variables.{name}")
    return found


def parameter_set(values: dict, prefix: str = "") -> str:
    """An SSV parameter set named ``run`` of ``values`` (variable name -> number), each
    name preceded by ``prefix``."""
    return "\n".join(['<?xml version="1.0" encoding="UTF-8"?>',
                      '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
                      'version="1.0" name="run">', "  <ssv:Parameters>",
                      *[f'    <ssv:Parameter name={quoteattr(prefix + k)}><ssv:Real value="{float(v)!r}"/>'
                        "</ssv:Parameter>" for k, v in values.items()],
                      "  </ssv:Parameters>", "</ssv:ParameterSet>", ""])


def osp_structure(values: dict, wires: list, component: str, dt: float) -> str:
    """``OspSystemStructure.xml`` (libcosim's OSP-IS format, fixed step ``dt``) of the
    same two FMUs, wires and start values: its ``InitialValues`` reach a state that is an
    output, which libcosim's SSP loader does not bind, so the unzipped SSP folder runs
    from ``x0`` in libcosim (``CosimExecution.from_osp_config_file``)."""
    side = lambda c: f"resources/{c}.fmu"
    var = lambda c, v: f"<Variable simulator={quoteattr(c)} name={quoteattr(v)}/>"
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">',
        f"  <BaseStepSize>{dt!r}</BaseStepSize>", "  <Algorithm>fixedStep</Algorithm>", "  <Simulators>",
        f'    <Simulator name="plant" source="{side("plant")}">',
        *(["      <InitialValues>",
           *[f'        <InitialValue variable={quoteattr(k)}><Real value="{float(v)!r}"/></InitialValue>'
             for k, v in values.items()],
           "      </InitialValues>"] if values else []), "    </Simulator>",
        f'    <Simulator name="{component}" source="{side(component)}"/>', "  </Simulators>", "  <Connections>",
        *[f"    <VariableConnection>{var(a, ac)}{var(b, bc)}</VariableConnection>" for (a, ac), (b, bc) in wires],
        "  </Connections>", "</OspSystemStructure>", ""])


def closed_loop_ssp(scn, controller: Path, what: str, out: str | Path, component: str = "policy",
                    observed: tuple = ()) -> Path:
    """The SSP file ``out`` of the plant of ``scn`` (its FMU, with a binary for this
    platform) and the exported ``controller`` FMU (component ``component``; ``what`` says
    which controller it is): the plant's state variables wired to the controller's inputs
    (from the outputs that carry them, :func:`plant_outputs`) and the controller's outputs
    to the plant's inputs, ``plant.x0`` and ``plant.parameters`` in ``resources/run.ssv``
    (bound at the system level, names ``plant.<variable>``) and in ``resources/plant.ssv``
    (bound to the plant component, names ``<variable>``), both sets named ``run``, the
    duration in ``DefaultExperiment`` and the step in an annotation; beside them the same
    closed loop as libcosim's own format (:func:`osp_structure`). ``observed`` names more
    outputs of the controller to declare as connectors (not connected), so that a master
    records them (the learning controller's weights)."""
    from ..fmu import build
    cfg = scn.config
    outputs = plant_outputs(scn)
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        plant = build.build_fmu(scn.fmu_path, tmp / "plant.fmu")
        values = {**dict(cfg.plant.parameters), **dict(zip(scn.state_vars, cfg.plant.x0 or []))}
        conn = lambda name, kind: f'          <ssd:Connector name={quoteattr(name)} kind="{kind}"><ssc:Real/></ssd:Connector>'
        wires = ([(("plant", o), (component, v)) for o, v in zip(outputs, scn.state_vars)]
                 + [((component, v), ("plant", v)) for v in scn.input_vars])
        ssd = "\n".join([
            '<?xml version="1.0" encoding="UTF-8"?>',
            '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
            '  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0"',
            f'  name={quoteattr(scn.name + "_closed_loop")} generationTool="cladp-verify {__version__}">',
            f'  <ssd:System name="closed_loop" description={quoteattr(f"the plant and the {what} of {scn.name}")}>',
            "    <ssd:ParameterBindings>",
            '      <ssd:ParameterBinding source="resources/run.ssv"/>',
            "    </ssd:ParameterBindings>",
            "    <ssd:Elements>",
            '      <ssd:Component name="plant" source="resources/plant.fmu" type="application/x-fmu-sharedlibrary">',
            "        <ssd:Connectors>",
            *[conn(v, "output") for v in outputs], *[conn(v, "input") for v in scn.input_vars],
            "        </ssd:Connectors>",
            "        <ssd:ParameterBindings>",
            '          <ssd:ParameterBinding source="resources/plant.ssv"/>',
            "        </ssd:ParameterBindings>",
            "      </ssd:Component>",
            f'      <ssd:Component name="{component}" source="resources/{component}.fmu" type="application/x-fmu-sharedlibrary">',
            "        <ssd:Connectors>",
            *[conn(v, "input") for v in scn.state_vars], *[conn(v, "output") for v in scn.input_vars],
            *[conn(v, "output") for v in observed],
            "        </ssd:Connectors>",
            "      </ssd:Component>",
            "    </ssd:Elements>",
            "    <ssd:Connections>",
            *[f'      <ssd:Connection startElement="{a}" startConnector={quoteattr(ac)} endElement="{b}" '
              f"endConnector={quoteattr(bc)}/>" for (a, ac), (b, bc) in wires],
            "    </ssd:Connections>",
            "  </ssd:System>",
            f'  <ssd:DefaultExperiment startTime="0" stopTime="{float(cfg.duration)!r}">',
            "    <ssd:Annotations>",
            f'      <ssc:Annotation type="org.cladp-verify.step"><step size="{float(cfg.dt)!r}"/></ssc:Annotation>',
            "    </ssd:Annotations>",
            "  </ssd:DefaultExperiment>",
            "</ssd:SystemStructureDescription>", ""])
        return write_zip(out, [("SystemStructure.ssd", ssd), ("resources/run.ssv", parameter_set(values, "plant.")),
                                ("OspSystemStructure.xml", osp_structure(values, wires, component, float(cfg.dt))),
                                ("resources/plant.ssv", parameter_set(values)),
                                ("resources/plant.fmu", plant), (f"resources/{component}.fmu", Path(controller))], "SSP")
