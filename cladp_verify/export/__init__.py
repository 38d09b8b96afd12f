"""Export to FMI, so that what was verified here goes back into the FMI tool the plant came
from.

- :func:`policy_fmu` (:mod:`.policy`): a run's learned policy ``u = -1/2 R^-1 g' sigma'' Wa``
  (`eq:Vu`, the run's final ``Wa``) as an FMI 2.0 FMU, Model Exchange and Co-Simulation.
- :func:`learning_fmu` (:mod:`.learning`): a scenario's learning controller (observer,
  identifier with its history stack, critic, actor) as an FMI 2.0 Co-Simulation FMU that
  learns online inside any master.
- :func:`closed_loop_ssp` (:mod:`.ssp`): the plant (its FMU, or every component FMU of a
  plant made of several, with the system's connections) and either of them wired as an SSP.

Each FMU carries its C sources and a binary for this platform (:mod:`.archive`): the
controller kernel's generated ``cv_terms`` and the FMU's callbacks (``templates/policy.c`` or
``templates/controller.c``, the contract of ``templates/model.h``) under the exported FMUs'
one FMI layer per version (``templates/layer.c`` with ``fmi2.c`` or ``fmi3.c``), its value
references generated from the rows of its model description.
"""
from __future__ import annotations

from pathlib import Path

from .learning import learning_fmu
from .policy import policy_fmu, run, scenario_of, write_policy
from .ssp import closed_loop_ssp, plant_outputs

__all__ = ["learning_fmu", "policy_fmu", "policy_ssp", "learning_ssp", "closed_loop_ssp", "plant_outputs", "run",
           "scenario_of", "write_policy"]


def policy_ssp(loaded: tuple, out: str | Path, policy: Path | None = None) -> Path:
    """The closed loop of a run (``loaded``: :func:`run`'s ``(results, scenario, Wa)``),
    the plant and its frozen policy, as an SSP; ``policy`` the run's FMI 2.0 policy FMU if
    it is already written (else it is made here)."""
    import tempfile
    res, scn, Wa = loaded
    with tempfile.TemporaryDirectory() as tmp:
        policy = policy or write_policy(res, scn, Wa, Path(tmp) / "policy.fmu")
        return closed_loop_ssp(scn, policy, "learned policy", out)


def learning_ssp(scn, out: str | Path, controller: Path | None = None) -> Path:
    """The closed loop of scenario ``scn``, the plant and its learning controller, as an
    SSP; ``controller`` its FMI 2.0 learning FMU if it is already written."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        controller = controller or learning_fmu(scn, Path(tmp) / "controller.fmu")
        L, p = scn.model.L, scn.model.p
        observed = [f"{w}_{i + 1}" for w in ("Wc", "Wa") for i in range(L)] + [f"theta_{i + 1}" for i in range(p)]
        return closed_loop_ssp(scn, controller, "learning controller", out, component="controller",
                               observed=tuple(observed))
