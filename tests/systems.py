"""Systems of FMUs for the tests: SSP files written from components and connections, and
the flagship's two-state plant split into one FMU per state equation."""
from __future__ import annotations

import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

SSD = ('<?xml version="1.0" encoding="UTF-8"?>\n'
       '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
       'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="{name}">\n'
       '  <ssd:System name="{name}">\n{bindings}    <ssd:Elements>\n{elements}    </ssd:Elements>\n'
       '    <ssd:Connections>\n{connections}    </ssd:Connections>\n  </ssd:System>\n'
       '</ssd:SystemStructureDescription>\n')


def write_ssp(target: Path, components: dict[str, Path], connections: list[tuple[str, str]],
              parameters: dict[str, float] | None = None) -> Path:
    """An SSP 1.0 archive: ``components`` (name -> FMU) under ``resources/``, each
    connection ``("a.y", "b.u")``, and ``parameters`` (``component.variable`` -> value) as a
    system-level SSV parameter binding."""
    elements = "".join(f'      <ssd:Component name="{n}" source="resources/{n}.fmu" '
                       'type="application/x-fmu-sharedlibrary"/>\n' for n in components)
    conns = ""
    for a, b in connections:
        (ae, ac), (be, bc) = a.split(".", 1), b.split(".", 1)
        conns += (f'      <ssd:Connection startElement="{ae}" startConnector={quoteattr(ac)} endElement="{be}" '
                  f'endConnector={quoteattr(bc)}/>\n')
    bindings = ""
    files: dict[str, bytes] = {}
    if parameters:
        bindings = ('    <ssd:ParameterBindings>\n      <ssd:ParameterBinding source="resources/values.ssv"/>\n'
                    '    </ssd:ParameterBindings>\n')
        rows = "".join(f'    <ssv:Parameter name={quoteattr(k)}><ssv:Real value="{float(v)!r}"/></ssv:Parameter>\n'
                       for k, v in parameters.items())
        files["resources/values.ssv"] = (
            '<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet '
            'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="values">\n'
            f'  <ssv:Parameters>\n{rows}  </ssv:Parameters>\n</ssv:ParameterSet>\n').encode()
    files["SystemStructure.ssd"] = SSD.format(name=target.stem, bindings=bindings, elements=elements,
                                              connections=conns).encode()
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
        for n, p in components.items():
            z.write(p, f"resources/{n}.fmu")
    return target


# the gemseo-fmu mass-spring subsystems wired as OpenModelica's MassSpringSystem is, and
# values for the parameters they export as inputs (MassSpringSystem's names without the prefix)
MASS_SPRING = [("sub1.x1", "sub2.x1"), ("sub2.x2", "sub1.x2")]
MASS_SPRING_VALUES = {"sub1.k1": 1.0, "sub1.k2": 2.0, "sub1.m1": 1.0, "sub2.k2": 2.0, "sub2.k3": 1.5, "sub2.m2": 0.5}

# the flagship's plant as two FMUs (tests/fmus/two_state_x1, two_state_x2) and its wiring
SPLIT = [("a.x1", "b.x1"), ("b.x2", "a.x2")]
SPLIT_VARIABLES = {"x1": "a.x1", "x2": "b.x2", "u": "b.u"}


def split_scenario(base: dict, a: Path, b: Path, **plant) -> dict:
    """The flagship scenario ``base`` (a TOML table) with its plant the two FMUs ``a``
    and ``b`` connected (:data:`SPLIT`), the verification off (the tests that want it turn it on)."""
    data = {**base, "plant": {k: v for k, v in base["plant"].items() if k != "fmu"}}
    data["plant"].update(components=[{"name": "a", "fmu": str(a)}, {"name": "b", "fmu": str(b)}],
                         connections=[list(c) for c in SPLIT], variables=SPLIT_VARIABLES, **plant)
    data["verification"] = {"enabled": False}
    data["gates"] = [g for g in base["gates"] if g["kind"] in ("critic_weights", "parameters")]
    return data
