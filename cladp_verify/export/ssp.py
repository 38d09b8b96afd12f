"""The closed loop as an SSP file (System Structure and Parameterization, SSP 1.0): the
plant FMU and an exported controller FMU (the frozen policy of a run, or the learning
controller of a scenario) as two Co-Simulation components, wired, with the scenario's
initial state and plant parameters, so that an SSP-capable master runs the closed loop as
it is."""
from __future__ import annotations

import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from .. import __version__
from .archive import write_zip


def closed_loop_ssp(scn, controller: Path, what: str, out: str | Path, component: str = "policy",
                    observed: tuple = ()) -> Path:
    """The SSP file ``out`` of the plant of ``scn`` (its FMU, with a binary for this
    platform) and the exported ``controller`` FMU (component ``component``; ``what`` says
    which controller it is): the plant's state variables wired to the controller's inputs
    and the controller's outputs to the plant's inputs, ``plant.x0`` and
    ``plant.parameters`` in ``resources/run.ssv`` (bound at the system level, names
    ``plant.<variable>``), the duration in ``DefaultExperiment`` and the step in an
    annotation. ``observed`` names more outputs of the controller to declare as connectors
    (not connected), so that a master records them (the learning controller's weights)."""
    from ..fmu import build
    cfg = scn.config
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        plant = build.build_fmu(scn.fmu_path, tmp / "plant.fmu")
        values = {**dict(cfg.plant.parameters), **dict(zip(scn.state_vars, cfg.plant.x0 or []))}
        ssv = "\n".join(['<?xml version="1.0" encoding="UTF-8"?>',
                         '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
                         'version="1.0" name="run">', "  <ssv:Parameters>",
                         *[f'    <ssv:Parameter name={quoteattr("plant." + k)}><ssv:Real value="{float(v)!r}"/>'
                           "</ssv:Parameter>" for k, v in values.items()],
                         "  </ssv:Parameters>", "</ssv:ParameterSet>", ""])
        conn = lambda name, kind: f'          <ssd:Connector name={quoteattr(name)} kind="{kind}"><ssc:Real/></ssd:Connector>'
        wires = ([(("plant", v), (component, v)) for v in scn.state_vars]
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
            *[conn(v, "output") for v in scn.state_vars], *[conn(v, "input") for v in scn.input_vars],
            "        </ssd:Connectors>",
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
        return write_zip(out, [("SystemStructure.ssd", ssd), ("resources/run.ssv", ssv),
                                ("resources/plant.fmu", plant), (f"resources/{component}.fmu", Path(controller))], "SSP")
