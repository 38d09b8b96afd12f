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

import hashlib
import shutil
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from . import __version__, kernel, results, scenario
from .errors import InputError

IDENTIFIER = "policy"


def policy_fmu(results_dir: str | Path, out: str | Path) -> Path:
    """The learned policy of the run in ``results_dir`` as ``out`` (an FMI 2.0 ``.fmu``).

    The scenario is loaded from the path the run recorded, with the run's overrides; it must
    still have the hash the run recorded (an :class:`InputError` otherwise)."""
    return _policy(*_run(results_dir), out)


def _run(results_dir) -> tuple:
    """The run's results, its scenario (checked against the recorded hash) and final Wa."""
    res = results.load(results_dir)
    path = Path(res.scenario.path)
    if not path.is_file():
        raise InputError("the run's scenario file is not there any more", file=str(path))
    scn = scenario.load(path, list(res.settings.overrides or []))
    if scn.sha256 != res.scenario.sha256:
        raise InputError("the scenario changed since the run (its SHA-256 differs from the one in results.json)",
                         file=str(path))
    Wa = np.asarray(res.final.actor_weights if res.final.actor_weights is not None else [], float)
    if Wa.shape != (scn.model.L,) or not np.all(np.isfinite(Wa)):
        raise InputError("the run has no finite final actor weights to export", file=str(Path(results_dir) / "results.json"))
    return res, scn, Wa


def _policy(res, scn, Wa: np.ndarray, out) -> Path:
    from .fmu import build
    verdict = "passed" if res.passed else ("failed gates" if res.status == "completed" else f"run {res.status}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "fmu"
        for name, data in _files(scn, Wa, verdict).items():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            (folder / name).write_bytes(data)
        md = build.read_model_description_checked(folder, Path(out))
        build.compile_binaries(folder, md)
        return _write_zip(out, [(f.relative_to(folder).as_posix(), f)
                                for f in sorted(p for p in folder.rglob("*") if p.is_file())], "FMU")


def _write_zip(out, members: list, what: str) -> Path:
    """The archive ``out`` of ``(name, bytes or file)`` members, written beside it and moved
    into place, so a failed write leaves no partial file."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        part = out.with_name(out.name + ".part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in members:
                if isinstance(data, (bytes, str)):
                    z.writestr(name, data)
                else:
                    z.write(data, name)
        shutil.move(part, out)
    except OSError as e:
        raise InputError(f"cannot write the {what} ({e.strerror})", file=str(out)) from None
    return out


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
    h = hashlib.sha256(f"{scn.sha256}\0{Wa.tobytes().hex()}\0{__version__}".encode()).hexdigest()
    return "{" + str(uuid.UUID(h[:32])) + "}"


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


def closed_loop_ssp(results_dir: str | Path, out: str | Path) -> Path:
    """The closed loop of the run in ``results_dir`` as an SSP file (``out``, ``.ssp``):
    the plant FMU (with a binary for this platform) and the :func:`policy_fmu` as two
    Co-Simulation components, the plant's state variables wired to the policy's inputs and
    the policy's outputs to the plant's inputs, the run's ``plant.x0`` and
    ``plant.parameters`` in ``resources/run.ssv`` (bound at the system level, names
    ``plant.<variable>``), and the run's duration and step in ``DefaultExperiment`` and an
    annotation. An SSP-capable master runs the frozen policy on the plant as it is."""
    from .fmu import build
    res, scn, Wa = _run(results_dir)
    cfg = scn.config
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        policy = _policy(res, scn, Wa, tmp / "policy.fmu")
        plant = build.build_fmu(scn.fmu_path, tmp / "plant.fmu")
        values = {**dict(cfg.plant.parameters), **dict(zip(scn.state_vars, cfg.plant.x0 or []))}
        ssv = "\n".join(['<?xml version="1.0" encoding="UTF-8"?>',
                         '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
                         'version="1.0" name="run">', "  <ssv:Parameters>",
                         *[f'    <ssv:Parameter name={quoteattr("plant." + k)}><ssv:Real value="{float(v)!r}"/>'
                           "</ssv:Parameter>" for k, v in values.items()],
                         "  </ssv:Parameters>", "</ssv:ParameterSet>", ""])
        conn = lambda name, kind: f'          <ssd:Connector name={quoteattr(name)} kind="{kind}"><ssc:Real/></ssd:Connector>'
        wires = ([(("plant", v), ("policy", v)) for v in scn.state_vars]
                 + [(("policy", v), ("plant", v)) for v in scn.input_vars])
        ssd = "\n".join([
            '<?xml version="1.0" encoding="UTF-8"?>',
            '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
            '  xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0"',
            f'  name={quoteattr(scn.name + "_closed_loop")} generationTool="cladp-verify {__version__}">',
            f'  <ssd:System name="closed_loop" description={quoteattr("the plant and the learned policy of " + scn.name)}>',
            "    <ssd:ParameterBindings>",
            '      <ssd:ParameterBinding source="resources/run.ssv"/>',
            "    </ssd:ParameterBindings>",
            "    <ssd:Elements>",
            '      <ssd:Component name="plant" source="resources/plant.fmu" type="application/x-fmu-sharedlibrary">',
            "        <ssd:Connectors>",
            *[conn(v, "output") for v in scn.state_vars], *[conn(v, "input") for v in scn.input_vars],
            "        </ssd:Connectors>",
            "      </ssd:Component>",
            '      <ssd:Component name="policy" source="resources/policy.fmu" type="application/x-fmu-sharedlibrary">',
            "        <ssd:Connectors>",
            *[conn(v, "input") for v in scn.state_vars], *[conn(v, "output") for v in scn.input_vars],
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
        return _write_zip(out, [("SystemStructure.ssd", ssd), ("resources/run.ssv", ssv),
                                ("resources/plant.fmu", plant), ("resources/policy.fmu", policy)], "SSP")
