"""cladp-verify: verification of concurrent-learning approximate optimal regulation
controllers (Kamalapurkar, Walters, Dixon) on plants delivered as FMUs.

The Python API::

    import cladp_verify as cv
    scn = cv.load("scenarios/paper_two_state.toml", ["duration=5"])
    res = cv.run(scn)                 # gates and verification evaluated; nothing written
    res.to_pandas()                   # named columns with units
    res.plot()                        # matplotlib, names and units on the axes
    res.save("reports/flagship")      # results.json, series, maps, report.html
    res.report("flagship.html")       # one self-contained HTML report
    cv.export_policy("reports/flagship", "policy.fmu")              # the learned policy as an FMU
    cv.export_controller(scn, "controller.fmu", ssp="loop.ssp")     # the learning controller
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .results import Results
    from .scenario import Scenario

__version__ = "0.1.0"

__all__ = ["load", "run", "export_policy", "export_controller", "Results", "__version__"]


def load(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Read and validate a scenario file (``overrides``: ``--set`` items such as
    ``"gains.eta_c2=2.0"``); returns a :class:`cladp_verify.scenario.Scenario`."""
    from .scenario import load as _load
    return _load(path, overrides)


def run(scenario: Scenario | str | Path, overrides: list[str] | None = None, verification: bool | None = None,
        progress: Callable[[int, int], object] | None = None) -> Results:
    """Run a scenario (a :class:`Scenario` or a path, with ``overrides`` applied either
    way; ``results.settings.overrides`` lists every override the run's scenario had) and judge it: the reference, the
    simulation, the verification engine (when enabled, or ``verification=True``), the
    optimal-control reference, every gate. Returns :class:`Results`; nothing is written.
    ``progress(k, n_steps)`` is called every 1000 steps (it may raise to stop the run)."""
    from . import pipeline
    return pipeline.run(_scenario(scenario, overrides), verification=verification, progress=progress)


def _scenario(scenario: Scenario | str | Path, overrides: list[str] | None) -> Scenario:
    """The scenario file at that path loaded with ``overrides``, or a loaded scenario with
    ``overrides`` applied (its file loaded again with its own overrides and these, checked
    against its hash: :func:`cladp_verify.scenario.with_overrides`)."""
    from .scenario import Scenario, with_overrides
    return with_overrides(scenario, overrides) if isinstance(scenario, Scenario) else load(scenario, overrides)


def export_policy(results_dir: str | Path, out: str | Path, fmi: int = 2, ssp: str | Path | None = None) -> Path:
    """The learned policy of the run saved in ``results_dir`` as the FMU ``out`` (FMI 2.0,
    or 3.0 with ``fmi=3``; Model Exchange and Co-Simulation), and with ``ssp`` the closed
    loop with the plant as that SSP file. Returns the FMU's path."""
    from . import export
    loaded = export.run(results_dir)
    res, scn, Wa = loaded
    path = export.write_policy(res, scn, Wa, out, fmi=fmi)
    if ssp is not None:
        export.policy_ssp(loaded, ssp, policy=path if fmi == 2 else None)
    return path


def export_controller(scenario: Scenario | str | Path, out: str | Path, fmi: int = 2, ssp: str | Path | None = None,
                      overrides: list[str] | None = None) -> Path:
    """The learning controller of a scenario (a :class:`Scenario` or a path, with
    ``overrides``) as the Co-Simulation FMU ``out`` (FMI 2.0, or 3.0 with ``fmi=3``), and
    with ``ssp`` the closed loop with the plant as that SSP file. Returns the FMU's path."""
    from . import export
    scenario = _scenario(scenario, overrides)
    path = export.learning_fmu(scenario, out, fmi=fmi)
    if ssp is not None:
        export.learning_ssp(scenario, ssp, controller=path if fmi == 2 else None)
    return path


def __getattr__(name: str) -> Any:
    if name == "Results":
        from .results import Results
        return Results
    raise AttributeError(f"module 'cladp_verify' has no attribute {name!r}")
