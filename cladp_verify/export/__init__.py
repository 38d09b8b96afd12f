"""Export to FMI, so that what was verified here goes back into the FMI tool the plant came
from.

- :func:`policy_fmu` (:mod:`.policy`): a run's learned policy ``u = -1/2 R^-1 g' sigma'' Wa``
  (`eq:Vu`, the run's final ``Wa``) as an FMI 2.0 FMU, Model Exchange and Co-Simulation.
- :func:`learning_fmu` (:mod:`.learning`): a scenario's learning controller (observer,
  identifier with its history stack, critic, actor) as an FMI 2.0 Co-Simulation FMU that
  learns online inside any master.
- :func:`closed_loop_ssp` (:mod:`.ssp`): the plant FMU and either of them wired as an SSP.

Each FMU carries its C sources (the controller kernel's generated ``cv_terms`` under a fixed
FMI layer in ``templates/``) and a binary for this platform (:mod:`.archive`).
"""
from __future__ import annotations

from pathlib import Path

from .learning import learning_fmu
from .policy import policy_fmu, run, scenario_of, write_policy
from .ssp import closed_loop_ssp

__all__ = ["learning_fmu", "policy_fmu", "policy_ssp", "learning_ssp", "closed_loop_ssp", "run", "scenario_of",
           "write_policy"]


def policy_ssp(results_dir: str | Path, out: str | Path) -> Path:
    """The closed loop of the run in ``results_dir``, the plant and its frozen policy, as an SSP."""
    import tempfile
    res, scn, Wa = run(results_dir)
    with tempfile.TemporaryDirectory() as tmp:
        policy = write_policy(res, scn, Wa, Path(tmp) / "policy.fmu")
        return closed_loop_ssp(scn, policy, "learned policy", out)


def learning_ssp(scn, out: str | Path) -> Path:
    """The closed loop of scenario ``scn``, the plant and its learning controller, as an SSP."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        controller = learning_fmu(scn, Path(tmp) / "controller.fmu")
        L, p = scn.model.L, scn.model.p
        observed = [f"{w}_{i + 1}" for w in ("Wc", "Wa") for i in range(L)] + [f"theta_{i + 1}" for i in range(p)]
        return closed_loop_ssp(scn, controller, "learning controller", out, component="controller",
                               observed=tuple(observed))
