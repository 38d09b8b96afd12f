"""Export a run's learned policy as an FMU, so that it can go back into the FMI tool the
plant came from.

:func:`policy_fmu` writes an FMI 2.0 or 3.0 FMU, Model Exchange and Co-Simulation, with its C
sources and a binary for this platform. It computes ``u = -1/2 R^-1 g(x)' sigma'(x)' Wa``
(`eq:Vu`). Its inputs are the controller's states under the plant's variable names, its
outputs the control inputs, and its parameters the run's final ``Wa`` and ``R``. ``g`` and
the basis are the same C that the controller kernel compiles (:func:`kernel.terms_source`).
The model description names the scenario, its SHA-256 and the run's verdict.
"""
from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .. import __version__, kernel, results, scenario
from ..errors import InputError
from .archive import build_description, build_fmu, guid, scalar

IDENTIFIER = "policy"


def policy_fmu(results_dir: str | Path, out: str | Path, fmi: int = 2) -> Path:
    """The learned policy of the run in ``results_dir`` as ``out`` (an FMI 2.0 or, with
    ``fmi=3``, FMI 3.0 ``.fmu``).

    The scenario is loaded from the path the run recorded, with the run's overrides; it must
    still have the hash the run recorded (an :class:`InputError` otherwise)."""
    return write_policy(*run(results_dir), out, fmi)


def scenario_of(results_dir) -> tuple:
    """The run's results and its scenario, loaded from the path the run recorded with the
    run's overrides and checked against the recorded hash."""
    res = results.load(results_dir)
    path = Path(res.scenario.path)
    if not path.is_file():
        raise InputError("the run's scenario file is not there any more", file=str(path))
    scn = scenario.load(path, list(res.settings.overrides or []))
    if scn.sha256 != res.scenario.sha256:
        raise InputError("the scenario changed since the run (its SHA-256 differs from the one in results.json)",
                         file=str(path))
    return res, scn


def run(results_dir) -> tuple:
    """The run's results, its scenario (:func:`scenario_of`) and its final Wa."""
    res, scn = scenario_of(results_dir)
    Wa = np.asarray(res.final.actor_weights if res.final.actor_weights is not None else [], float)
    if Wa.shape != (scn.model.L,) or not np.all(np.isfinite(Wa)):
        raise InputError("the run has no finite final actor weights to export", file=str(Path(results_dir) / "results.json"))
    return res, scn, Wa


def write_policy(res, scn, Wa: np.ndarray, out, fmi: int = 2) -> Path:
    """The policy FMU ``out`` (FMI ``fmi``: 2 or 3) of the run ``res`` of ``scn`` with its final ``Wa``."""
    verdict = "passed" if res.passed else ("failed gates" if res.status == "completed" else f"run {res.status}")
    return build_fmu(_files(scn, Wa, verdict, fmi), out)


def _files(scn, Wa: np.ndarray, verdict: str, fmi: int) -> dict[str, bytes]:
    model, n, m = scn.model, scn.model.n, scn.model.m
    R = np.asarray(scn.R, float)
    starts = [0.0] * (1 + n + m) + list(map(float, Wa)) + list(map(float, R.ravel()))
    token = _guid(scn, Wa, fmi)
    c_source = "\n".join([
        kernel.terms_source(model),
        f'#define CV_GUID "{token}"',
        f"#define CV_START_VALUES {', '.join(repr(v) for v in starts)}",
        kernel.template("inverse.c"), kernel.template("policy.c"), kernel.template(f"policy_fmi{fmi}.c"),
        *([kernel.template("fmi3_unsupported.c")] if fmi == 3 else [])])
    files = {"modelDescription.xml": _description(scn, Wa, R, verdict, token, fmi).encode(),
             f"sources/{IDENTIFIER}.c": c_source.encode()}
    if fmi == 3:
        files["sources/buildDescription.xml"] = build_description(IDENTIFIER)
    return files


def _guid(scn, Wa, fmi: int = 2) -> str:
    return guid(scn.sha256, Wa.tobytes().hex(), *(["fmi3"] if fmi == 3 else []))


def _variables(scn, Wa, R) -> list[tuple]:
    """``(name, vr, kind, start, description)`` in value-reference order (from 1)."""
    n, m, L = scn.model.n, scn.model.m, scn.model.L
    basis = [str(b) for b in scn.config.system.basis]
    rows = [(v, 1 + i, "input", 0.0, None) for i, v in enumerate(scn.state_vars)]
    rows += [(v, 1 + n + j, "output", None, None) for j, v in enumerate(scn.input_vars)]
    rows += [(f"Wa_{k + 1}", 1 + n + m + k, "parameter", float(Wa[k]), "actor weight of " + basis[k]) for k in range(L)]
    rows += [(f"R_{a + 1}_{b + 1}", 1 + n + m + L + a * m + b, "parameter", float(R[a, b]), None)
             for a in range(m) for b in range(m)]
    return rows


def _description(scn, Wa, R, verdict: str, token: str, fmi: int) -> str:
    n, m, L = scn.model.n, scn.model.m, scn.model.L
    rows = _variables(scn, Wa, R)
    desc = (f"The learned policy u = -1/2 R^-1 g(x)' sigma'(x)' Wa of scenario {scn.name} "
            f"(sha256 {scn.sha256}), exported from a run whose verdict is: {verdict}")
    tool = (f'  <VendorAnnotations>\n    <Tool name="cladp-verify">\n      <Run scenario={quoteattr(scn.name)} '
            f'scenarioSha256="{scn.sha256}" verdict={quoteattr(verdict)}/>\n    </Tool>\n  </VendorAnnotations>')
    if fmi == 3:
        attrs = {"input": 'causality="input" variability="continuous"',
                 "output": 'causality="output" variability="continuous"',
                 "parameter": 'causality="parameter" variability="fixed"'}
        lines = ['    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>']
        lines += [scalar(name, vr, attrs[kind] + ("" if start is None else f' start="{start!r}"'), "Float64", d, fmi=3)
                  for name, vr, kind, start, d in rows]
        inputs = " ".join(str(1 + i) for i in range(n))
        structure = "\n".join(
            [f'    <Output valueReference="{1 + n + j}" dependencies="{inputs}"/>' for j in range(m)]
            + [f'    <InitialUnknown valueReference="{1 + n + j}"/>' for j in range(m)])
        return f'''<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName={quoteattr("policy of " + scn.name)} instantiationToken="{token}"
  description={quoteattr(desc)} generationTool="cladp-verify {__version__}" variableNamingConvention="flat">
  <ModelExchange modelIdentifier="{IDENTIFIER}" canGetAndSetFMUState="false"/>
  <CoSimulation modelIdentifier="{IDENTIFIER}" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUState="false"/>
  <ModelVariables>
{chr(10).join(lines)}
  </ModelVariables>
  <ModelStructure>
{structure}
  </ModelStructure>
  <Annotations>
    <Annotation type="org.cladp-verify"><Run scenario={quoteattr(scn.name)} scenarioSha256="{scn.sha256}"
      verdict={quoteattr(verdict)}/></Annotation>
  </Annotations>
</fmiModelDescription>
'''
    attrs = {"input": 'causality="input" variability="continuous"',
             "output": 'causality="output" variability="continuous" initial="calculated"',
             "parameter": 'causality="parameter" variability="fixed" initial="exact"'}
    lines = [scalar(name, vr, attrs[kind], "<Real/>" if start is None else f'<Real start="{start!r}"/>', d)
             for name, vr, kind, start, d in rows]
    inputs = " ".join(str(1 + i) for i in range(n))
    every = " ".join(str(1 + i) for i in list(range(n)) + list(range(n + m, n + m + L + m * m)))
    outputs = "\n".join(f'      <Unknown index="{1 + n + j}" dependencies="{inputs}"/>' for j in range(m))
    initial = "\n".join(f'      <Unknown index="{1 + n + j}" dependencies="{every}"/>' for j in range(m))
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName={quoteattr("policy of " + scn.name)} guid="{token}"
  description={quoteattr(desc)} generationTool="cladp-verify {__version__}" variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="{IDENTIFIER}" canNotUseMemoryManagementFunctions="true"/>
  <CoSimulation modelIdentifier="{IDENTIFIER}" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
{tool}
  <ModelVariables>
{chr(10).join(lines)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{outputs}
    </Outputs>
    <InitialUnknowns>
{initial}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
'''
