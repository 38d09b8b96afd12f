"""Export a run's learned policy as an FMU, so that it can go back into the FMI tool the
plant came from.

:func:`policy_fmu` writes an FMI 2.0 FMU, Model Exchange and Co-Simulation, with its C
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
from .archive import build_fmu, guid

IDENTIFIER = "policy"


def policy_fmu(results_dir: str | Path, out: str | Path) -> Path:
    """The learned policy of the run in ``results_dir`` as ``out`` (an FMI 2.0 ``.fmu``).

    The scenario is loaded from the path the run recorded, with the run's overrides; it must
    still have the hash the run recorded (an :class:`InputError` otherwise)."""
    return write_policy(*run(results_dir), out)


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


def write_policy(res, scn, Wa: np.ndarray, out) -> Path:
    """The policy FMU ``out`` of the run ``res`` of ``scn`` with its final ``Wa``."""
    verdict = "passed" if res.passed else ("failed gates" if res.status == "completed" else f"run {res.status}")
    return build_fmu(_files(scn, Wa, verdict), out)


def _files(scn, Wa: np.ndarray, verdict: str) -> dict[str, bytes]:
    model, n, m = scn.model, scn.model.n, scn.model.m
    R = np.asarray(scn.R, float)
    starts = [0.0] * (1 + n + m) + list(map(float, Wa)) + list(map(float, R.ravel()))
    c_source = "\n".join([
        kernel.terms_source(model),
        f'#define CV_GUID "{_guid(scn, Wa)}"',
        f"#define CV_START_VALUES {', '.join(repr(v) for v in starts)}",
        kernel.template("inverse.c"), kernel.template("policy_fmi2.c")])
    return {"modelDescription.xml": _description(scn, Wa, R, verdict).encode(),
            f"sources/{IDENTIFIER}.c": c_source.encode()}


def _guid(scn, Wa) -> str:
    return guid(scn.sha256, Wa.tobytes().hex())


def _description(scn, Wa, R, verdict: str) -> str:
    n, m, L = scn.model.n, scn.model.m, scn.model.L
    var = lambda name, vr, attrs, real: (f'    <ScalarVariable name={quoteattr(name)} valueReference="{vr}" {attrs}>'
                                         f"{real}</ScalarVariable>")
    rows = [var(v, 1 + i, 'causality="input" variability="continuous"', '<Real start="0"/>')
            for i, v in enumerate(scn.state_vars)]
    rows += [var(v, 1 + n + j, 'causality="output" variability="continuous" initial="calculated"', "<Real/>")
             for j, v in enumerate(scn.input_vars)]
    basis = [str(b) for b in scn.config.system.basis]
    rows += [var(f"Wa_{k + 1}", 1 + n + m + k, 'causality="parameter" variability="fixed" initial="exact"',
                 f'<Real start="{float(Wa[k])!r}"/>').replace(">", f" description={quoteattr('actor weight of ' + basis[k])}>", 1)
             for k in range(L)]
    rows += [var(f"R_{a + 1}_{b + 1}", 1 + n + m + L + a * m + b,
                 'causality="parameter" variability="fixed" initial="exact"', f'<Real start="{float(R[a, b])!r}"/>')
             for a in range(m) for b in range(m)]
    inputs = " ".join(str(1 + i) for i in range(n))
    every = " ".join(str(1 + i) for i in list(range(n)) + list(range(n + m, n + m + L + m * m)))
    outputs = "\n".join(f'      <Unknown index="{1 + n + j}" dependencies="{inputs}"/>' for j in range(m))
    initial = "\n".join(f'      <Unknown index="{1 + n + j}" dependencies="{every}"/>' for j in range(m))
    desc = (f"The learned policy u = -1/2 R^-1 g(x)' sigma'(x)' Wa of scenario {scn.name} "
            f"(sha256 {scn.sha256}), exported from a run whose verdict is: {verdict}")
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName={quoteattr("policy of " + scn.name)} guid="{_guid(scn, Wa)}"
  description={quoteattr(desc)} generationTool="cladp-verify {__version__}" variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="{IDENTIFIER}" canNotUseMemoryManagementFunctions="true"/>
  <CoSimulation modelIdentifier="{IDENTIFIER}" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true"/>
  <VendorAnnotations>
    <Tool name="cladp-verify">
      <Run scenario={quoteattr(scn.name)} scenarioSha256="{scn.sha256}" verdict={quoteattr(verdict)}/>
    </Tool>
  </VendorAnnotations>
  <ModelVariables>
{chr(10).join(rows)}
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
