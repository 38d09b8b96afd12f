"""One pipeline for every way of running a scenario: the CLI's ``run``, ``gate``,
``verify`` and ``tune``, the sweeps' workers and the Python API all call :func:`run`.

Data flows one way: scenario -> reference -> simulation -> verification -> optimal-control
reference -> gates -> maps, all in :func:`run`, which writes nothing; :func:`save` then
writes the results folder and its report.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Concatenate, ParamSpec

import numpy as np

from . import gates, reference, scenario, simulation
from .errors import FMUCallError
from .results import Failure, OptimalControl, Results
from .scenario import Scenario

Progress = Callable[[int, int], object]
"""``progress(k, n_steps)``, called every 1000 steps; it may raise to stop the run."""

Phase = Callable[[str, float | None], object]
"""``phase(name, None)`` as each phase of a run starts and ``phase(name, seconds)`` as it
ends (the progress bar names the phase; ``cladp-verify -v`` prints each one's seconds)."""

_P = ParamSpec("_P")


@contextmanager
def _timed(phase: Phase | None, name: str) -> Iterator[None]:
    """Time the block and tell ``phase`` its name as it starts and its seconds when it ends."""
    if phase is not None:
        phase(name, None)
    start = time.perf_counter()
    yield
    if phase is not None:
        phase(name, time.perf_counter() - start)


def _keeps_cwd(func: Callable[Concatenate[Scenario, _P], Results]) -> Callable[Concatenate[Scenario, _P], Results]:
    """Run ``func`` and give the process back its working folder if an FMU moved it
    (``chdir()`` in C), said in the run's warnings: relative paths the caller uses after
    the run (``res.save("out")``) mean what they meant before it."""
    import functools
    import os

    def where() -> str:
        try:
            return os.getcwd()
        except OSError:                           # moved into a folder that was then removed
            return "a removed folder"

    @functools.wraps(func)
    def wrapper(scn: Scenario, /, *args: _P.args, **kwargs: _P.kwargs) -> Results:
        cwd, moved = where(), None
        try:
            res = func(scn, *args, **kwargs)
        finally:
            now = where()
            if now != cwd and os.path.isdir(cwd):
                os.chdir(cwd)
                moved = now
        if moved is not None:
            res.warnings.append(f"{scn.fmu_path}: the FMU changed the working folder to {moved}; it was restored to "
                                f"{cwd} after the run")
        return res
    return wrapper


@_keeps_cwd
def run(scn: Scenario, *, verification: bool | None = None, progress: Progress | None = None,
        phase: Phase | None = None) -> Results:
    """Run ``scn`` and judge it: the reference, the simulation, the verification engine
    (when the scenario enables it, or ``verification``), the optimal-control reference
    (when enabled and the run completed), every gate, and the value and policy maps.

    ``progress(k, n_steps)`` is called every 1000 steps (it may raise to stop the run);
    ``phase(name, seconds)`` as each phase ends.
    Nothing is written; see :func:`save`. The run records the overrides ``scn`` was
    loaded with; a scenario changed in memory after loading is refused
    (:func:`cladp_verify.scenario.check_unchanged`).
    """
    scenario.check_unchanged(scn)
    try:
        with _timed(phase, "reference"):
            ref = reference.resolve(scn)
    except FMUCallError as e:                   # the FMU fails while it is linearized: a failed run
        return _without_reference(scn, Failure("fmu_error", f"the LQR reference could not linearize the FMU: {e}",
                                               e.time, call=e.call), progress)
    except (ArithmeticError, np.linalg.LinAlgError, ValueError, TypeError) as e:
        return _without_reference(scn, Failure("numerical", "the reference could not be computed (the basis or the "
                                               f"reference value is not finite on the fit box?): {type(e).__name__}: "
                                               f"{e}", 0.0), progress)
    with _timed(phase, "simulation"):
        res = simulation.simulate(scn, progress=progress)
    if ref.detail.get("equilibrium") is False:
        res.warnings.append(f"{scn.file} [reference.source]: the plant's derivatives at the origin are "
                            f"{np.round(ref.detail['derivative_at_origin'], 6).tolist()}, not zero: the origin is not an "
                            "equilibrium, so the LQR reference (and regulation to the origin) describe another problem")
    res.settings.overrides = list(scn.overrides)
    res.reference = ref
    if verification or (verification is None and scn.config.verification.enabled):
        from .verify import verify
        with _timed(phase, "verification"):
            res.verification = verify(scn, res, ref)
    oc = scn.config.optimal_control
    if oc.enabled and res.status == "completed":
        from .optimal import reference_table
        with _timed(phase, "optimal control"):
            res.optimal_control = OptimalControl(**reference_table(
                scn, res.final.critic_weights, res.final.actor_weights, ref.theta, oc.initial_states, oc.horizon,
                oc.mesh, oc.refinements))
    with _timed(phase, "gates"):
        res.gates = gates.evaluate_all(scn.config.gates, res)
    with _timed(phase, "maps"):
        res.maps = _maps(scn, res)
    return res


def _without_reference(scn: Scenario, failure: Failure, progress: Progress | None) -> Results:
    """A run whose reference could not be computed: the simulation's own outcome where it
    failed too, else ``failure``; judged as failed."""
    res = simulation.simulate(scn, progress=progress)
    res.settings.overrides = list(scn.overrides)
    if res.status == "completed":
        res.status, res.failure = "failed", failure
    res.gates = gates.evaluate_all(scn.config.gates, res)
    return res


def _maps(scn: Scenario, res: Results) -> dict[str, np.ndarray] | None:
    """Value and policy maps for the report (None when the final weights are not finite)."""
    f = res.final
    if f.critic_weights is None or f.actor_weights is None or res.reference is None or not (
            np.all(np.isfinite(f.critic_weights)) and np.all(np.isfinite(f.actor_weights))):
        return None
    from . import maps
    x = res.series["x"]
    return maps.compute(scn, f.critic_weights, f.actor_weights, res.reference, x[np.all(np.isfinite(x), axis=1)])


def folder_name(name: str) -> str:
    """A scenario's name made safe as one folder name: letters, digits, ``. _ -`` only,
    no leading dot, at most 100 characters; the scenario's text never chooses a path."""
    import re
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._-")[:100]
    return safe or "scenario"


def default_out(scn: Scenario) -> Path:
    """``reports/<scenario name>`` under the current folder, as an absolute path (an FMU
    that calls ``chdir()`` cannot move it), the name made safe (:func:`folder_name`)."""
    return Path("reports").absolute() / folder_name(scn.name)


def save(res: Results, out: str | Path, fmt: str = "npz", standalone: bool = False,
         shared: str | Path | None = None) -> Path:
    """Write the results folder ``out`` (``results.json``, series, maps) and its
    ``report.html``, self-contained (plotly.js packed into it, plain with ``standalone``;
    ``shared`` is ignored: see :func:`~cladp_verify.overview.write_report`); returns ``out``."""
    from .files import fresh_folder
    from .overview import write_report
    out = Path(out)
    with fresh_folder(out) as tmp:            # written beside out, renamed into place
        res.save(tmp, fmt)                    # gives res its run id, so the report matches the folder
        write_report(tmp, standalone=standalone, shared=shared if shared is not None else tmp, res=res)
    return out


def run_file(path: str | Path, overrides: list[str] | None = None, out: str | Path | None = None,
             fmt: str | None = None, verification: bool | None = None, progress: Progress | None = None,
             standalone: bool = False, shared: str | Path | None = None, phase: Phase | None = None,
             scn: Scenario | None = None) -> tuple[Results, Path]:
    """Load the scenario at ``path`` (with ``--set`` overrides; ``scn`` when the caller
    loaded it so already), :func:`run` it and :func:`save` it into ``out`` (default
    ``reports/<name>``); ``phase`` as in :func:`run`, with ``load`` and ``save`` too."""
    from .files import check_writable
    if scn is None:
        with _timed(phase, "load"):
            scn = scenario.load(path, overrides)
    out_dir = Path(out).absolute() if out is not None else default_out(scn)
    check_writable(out_dir)                   # refused before the run: a file, or a folder of the user's
    res = run(scn, verification=verification, progress=progress, phase=phase)
    with _timed(phase, "save"):
        save(res, out_dir, fmt or scn.config.output.format, standalone=standalone, shared=shared)
    return res, out_dir
