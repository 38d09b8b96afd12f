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

import numpy as np

from .. import kernel, results, scenario
from ..errors import InputError
from .archive import Variable, build_fmu, fmu_files, guid, overrides_annotation, overrides_note

IDENTIFIER = "policy"


def policy_fmu(results_dir: str | Path, out: str | Path, fmi: int = 2) -> Path:
    """The learned policy of the run in ``results_dir`` as ``out`` (an FMI 2.0 or, with
    ``fmi=3``, FMI 3.0 ``.fmu``).

    The scenario is loaded from the path the run recorded, with the run's overrides; it must
    still have the hash the run recorded (an :class:`InputError` otherwise)."""
    return write_policy(*run(results_dir), out, fmi)


def scenario_of(results_dir) -> tuple[results.Results, scenario.Scenario]:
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


def run(results_dir) -> tuple[results.Results, scenario.Scenario, np.ndarray]:
    """The run's results, its scenario (:func:`scenario_of`) and its final Wa."""
    res, scn = scenario_of(results_dir)
    Wa = np.asarray(res.final.actor_weights if res.final.actor_weights is not None else [], float)
    if Wa.shape != (scn.model.L,) or not np.all(np.isfinite(Wa)):
        raise InputError("the run has no finite final actor weights to export", file=str(Path(results_dir) / "results.json"))
    return res, scn, Wa


def write_policy(res, scn, Wa: np.ndarray, out, fmi: int = 2) -> Path:
    """The policy FMU ``out`` (FMI ``fmi``: 2 or 3) of the run ``res`` of ``scn`` with its final ``Wa``."""
    return build_fmu(_files(scn, Wa, run_verdict(res), fmi), out)


def run_verdict(res) -> str:
    """The run's verdict in words: ``passed``, ``failed gates`` (a gate was judged and
    failed), ``gates not evaluated`` (none failed, but some could not be judged) or ``run
    failed``."""
    if res.passed:
        return "passed"
    if res.status != "completed":
        return f"run {res.status}"
    return "failed gates" if any(g.evaluated and not g.passed for g in res.gates) else "gates not evaluated"


def _files(scn, Wa: np.ndarray, verdict: str, fmi: int) -> dict[str, bytes]:
    R = np.asarray(scn.R, float)
    rows = _variables(scn, Wa, R)
    starts = [0.0] + [v.start or 0.0 for v in rows]              # v[vr], 0 the time
    source = [kernel.terms_source(scn.model), f"#define CV_START_VALUES {', '.join(repr(v) for v in starts)}",
              kernel.template("inverse.c"), kernel.template("policy.c")]
    desc = (f"The learned policy u = -1/2 R^-1 g(x)' sigma'(x)' Wa of scenario {scn.name} "
            f"(sha256 {scn.sha256}{overrides_note(scn)}), exported from a run whose verdict is: {verdict}")
    return fmu_files(fmi, rows, source, identifier=IDENTIFIER, token=_guid(scn, Wa, fmi), me=True,
                     model_name="policy of " + scn.name, description=desc, tag="Run",
                     annotation={"scenario": scn.name, "scenarioSha256": scn.sha256, "verdict": verdict,
                                 **overrides_annotation(scn)})


def _guid(scn, Wa, fmi: int = 2) -> str:
    return guid(scn.sha256, Wa.tobytes().hex(), *(["fmi3"] if fmi == 3 else []))


def _variables(scn, Wa, R) -> list[Variable]:
    """In value-reference order (from 1), in the blocks ``policy.c`` reads their value
    references by."""
    m, L = scn.model.m, scn.model.L
    basis = [str(b) for b in scn.config.system.basis]
    rows = [Variable(v, "input", "continuous", start=0.0, block="x") for v in scn.state_vars]
    rows += [Variable(v, "output", "continuous", feedthrough=True, block="u") for v in scn.input_vars]
    rows += [Variable(f"Wa_{k + 1}", "parameter", "fixed", float(Wa[k]), "actor weight of " + basis[k], block="wa")
             for k in range(L)]
    rows += [Variable(f"R_{a + 1}_{b + 1}", "parameter", "fixed", float(R[a, b]), block="r")
             for a in range(m) for b in range(m)]
    return rows
