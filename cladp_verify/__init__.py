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
    scn2 = scn.replace(duration=1, gains={"eta_c2": 2.0})          # a changed copy, validated again
    scn3 = cv.Scenario.from_dict({...}, base_dir="models")          # a scenario built in code, no TOML
    scn3.to_toml("motor.toml")        # the file that loads as the same scenario
    cv.export_policy("reports/flagship", "policy.fmu")              # the learned policy as an FMU
    cv.export_controller(scn, "controller.fmu", ssp="loop.ssp")     # the learning controller
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .results import Results
    from .scenario import Scenario

__version__ = "0.1.0"

__all__ = ["load", "run", "export_policy", "export_controller", "Results", "Scenario", "__version__"]

_Overrides = list[str] | Mapping[str, Any] | None


def load(path: str | Path, overrides: _Overrides = None) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or pathlib.Path
        The scenario file (TOML).
    overrides : list of str or dict, optional
        ``--set`` items applied after reading, each ``"KEY=VALUE"`` with a dotted key and a
        TOML value, such as ``"gains.eta_c2=2.0"`` or ``"plant.x0=[1, -1]"``; or a dict of
        dotted keys and Python values, ``{"gains.eta_c2": 2.0, "plant.x0": [1, -1]}``
        (recorded as the same ``--set`` items).

    Returns
    -------
    Scenario
        The validated scenario: its settings (``scn.config``), the plant's and the
        controller's names, its file's hash and the overrides it was loaded with.

    Raises
    ------
    cladp_verify.errors.InputError
        The file cannot be read, is not TOML, or a key or an override is unknown or out of
        range; the message is one line naming the file and the key.
    """
    from .scenario import load as _load
    return _load(path, overrides)


def run(scenario: Scenario | str | Path, overrides: _Overrides = None, verification: bool | None = None,
        progress: Callable[[int, int], object] | None = None) -> Results:
    """Run a scenario and judge it; nothing is written.

    The run is the one ``cladp-verify run`` makes: the reference (LQR or the scenario's),
    the closed-loop simulation, the verification engine (when enabled), the
    optimal-control reference and every gate. A failure of the FMU or of the numerics
    during the run does not raise: it ends the run, and the results say so
    (``res.status == "failed"``, ``res.failure``).

    Parameters
    ----------
    scenario : Scenario or str or pathlib.Path
        A scenario returned by :func:`load` or built by :meth:`Scenario.from_dict`, or the
        path of a scenario file.
    overrides : list of str or dict, optional
        ``--set`` items (``"duration=1"``) or a dict (``{"duration": 1}``) applied either
        way; a loaded scenario's file is read again with its own overrides and these (a
        scenario built in code has them applied to its data). ``res.settings.overrides`` lists
        every override the run's scenario had.
    verification : bool, optional
        True runs the verification engine, False skips it; None (the default) does what
        the scenario's ``[verification] enabled`` says.
    progress : callable, optional
        ``progress(k, n_steps)``, called every 1000 simulation steps with the steps done
        and the steps in all, e.g. to drive a progress bar. Raising ``KeyboardInterrupt``
        from it stops the run: the results then hold the series so far, with
        ``res.failure.reason == "interrupted"``.

    Returns
    -------
    Results
        The run's records, series and gate verdicts (``res.passed``).

    Raises
    ------
    cladp_verify.errors.InputError
        Bad scenario input, an FMU that cannot be used (:class:`~cladp_verify.errors.FMUError`),
        or a loaded scenario whose file changed since :func:`load`.
    """
    from . import pipeline
    return pipeline.run(_scenario(scenario, overrides), verification=verification, progress=progress)


def _scenario(scenario: Scenario | str | Path, overrides: _Overrides) -> Scenario:
    """The scenario file at that path loaded with ``overrides``, or a loaded scenario with
    ``overrides`` applied (its file loaded again with its own overrides and these, checked
    against its hash: :func:`cladp_verify.scenario.with_overrides`)."""
    from .scenario import Scenario, with_overrides
    return with_overrides(scenario, overrides) if isinstance(scenario, Scenario) else load(scenario, overrides)


def export_policy(results_dir: str | Path, out: str | Path, fmi: int = 2, ssp: str | Path | None = None) -> Path:
    """Export the learned policy of a saved run as an FMU with a binary.

    The FMU computes the policy ``u = -1/2 R^-1 g' sigma'' Wa`` (`eq:Vu`) with the run's
    final actor weights ``Wa``, for Model Exchange and Co-Simulation.

    Parameters
    ----------
    results_dir : str or pathlib.Path
        A results folder written by :meth:`Results.save`, ``cladp-verify run`` or ``gate``.
    out : str or pathlib.Path
        The ``.fmu`` file to write.
    fmi : {2, 3}, default 2
        The FMI version of the FMU.
    ssp : str or pathlib.Path, optional
        Also write the closed loop (the plant FMU and this policy, wired) as this SSP
        file; its policy is always an FMI 2.0 FMU.

    Returns
    -------
    pathlib.Path
        The path of the FMU written.

    Raises
    ------
    cladp_verify.errors.InputError
        ``results_dir`` is not a results folder, or its run has no finite final actor
        weights, or ``out`` or ``ssp`` cannot be written; :class:`~cladp_verify.errors.BuildError` when the
        FMU's binary does not compile.
    """
    from . import export
    loaded = export.run(results_dir)
    res, scn, Wa = loaded
    path = export.write_policy(res, scn, Wa, out, fmi=fmi)
    if ssp is not None:
        export.policy_ssp(loaded, ssp, policy=path if fmi == 2 else None)
    return path


def export_controller(scenario: Scenario | str | Path, out: str | Path, fmi: int = 2, ssp: str | Path | None = None,
                      overrides: _Overrides = None) -> Path:
    """Export the learning controller of a scenario as a Co-Simulation FMU.

    The FMU holds the whole learning controller (observer, identifier, critic and actor
    with their update laws), to run beside the plant in another tool.

    Parameters
    ----------
    scenario : Scenario or str or pathlib.Path
        A scenario returned by :func:`load` or :meth:`Scenario.from_dict`, or the path of
        a scenario file.
    out : str or pathlib.Path
        The ``.fmu`` file to write.
    fmi : {2, 3}, default 2
        The FMI version of the FMU.
    ssp : str or pathlib.Path, optional
        Also write the closed loop (the plant FMU and this controller, wired) as this SSP
        file; its controller is always an FMI 2.0 FMU.
    overrides : list of str or dict, optional
        ``--set`` items applied to the scenario, as in :func:`run`.

    Returns
    -------
    pathlib.Path
        The path of the FMU written.

    Raises
    ------
    cladp_verify.errors.InputError
        Bad scenario input, or ``out`` or ``ssp`` cannot be written;
        :class:`~cladp_verify.errors.BuildError` when the FMU's binary does not compile.
    """
    from . import export
    scenario = _scenario(scenario, overrides)
    path = export.learning_fmu(scenario, out, fmi=fmi)
    if ssp is not None:
        export.learning_ssp(scenario, ssp, controller=path if fmi == 2 else None)
    return path


def __dir__() -> list[str]:
    """The public names (``__all__``, ``Results`` and ``Scenario`` too although they are imported lazily) and
    the module's own dunder and private names; not the helpers it imports for its hints."""
    return sorted(set(__all__) | {name for name in globals() if name.startswith("_")})


def __getattr__(name: str) -> Any:
    if name == "Results":
        from .results import Results
        return Results
    if name == "Scenario":
        from .scenario import Scenario
        return Scenario
    if name == "results":                       # cv.results.load(folder), as the user guide has it, in a fresh process
        import importlib
        return importlib.import_module(".results", __name__)
    raise AttributeError(f"module 'cladp_verify' has no attribute {name!r}")
