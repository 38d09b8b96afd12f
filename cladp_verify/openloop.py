"""``cladp-verify simulate``: an FMU alone, without a controller, as ``fmpy simulate`` runs it.

The run goes through the toolkit's one ME loop and one CS loop
(:func:`cladp_verify.simulation.open_loop`); this module turns the command's words into its
arguments and its rows into a result: start values (``name=value``), the stop time, the
master step and the output interval (a multiple of it), inputs from a CSV file in fmpy's
format (``time`` first, then one column per input variable; read with fmpy's ``read_csv``
and interpolated with fmpy's own ``Input.interpolate``, so the input at a time is the one
fmpy sets), and the result as fmpy's structured array (``time`` and one field per recorded
variable), written as fmpy's ``write_csv`` writes it. Where the two overlap (Co-Simulation;
Model Exchange with ``euler``, fmpy's ``Euler``, one step per output interval) the result
is fmpy's ``simulate_fmu``'s.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .fmu.info import FMUInfo

INTEGRATORS = ("euler", "rk4")          # fixed-step: the output grid is the master step's multiple


@dataclass
class Request:
    """What ``simulate`` was asked: every field as the command line gave it (None: the default)."""

    fmu: Path
    kind: str | None = None
    stop_time: float | None = None
    step_size: float | None = None
    output_interval: float | None = None
    start: dict[str, float] = field(default_factory=dict)
    inputs: Path | None = None
    outputs: list[str] | None = None
    integrator: str = "rk4"


def start_values(items: list[str]) -> dict[str, float]:
    """``--start name=value`` items as ``{name: value}``; the value is a number (``float``,
    never evaluated)."""
    out: dict[str, float] = {}
    for item in items:
        name, eq, value = item.partition("=")
        try:
            if not eq or not name.strip():
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise InputError(f"expects NAME=NUMBER, got {item!r}", key="--start") from None
    return out


def _positive(value: float | None, key: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise InputError(f"must be a positive number of seconds, not {value!r}", key=key)


def _steps(total: float, step: float, key: str, what: str) -> int:
    """``total / step`` as a whole number, or an input error naming ``key``."""
    n = round(total / step)
    if n < 1 or abs(n * step - total) > 1e-9 * max(total, step):
        raise InputError(f"{what} ({total:g} s) is not a whole multiple of the step ({step:g} s)", key=key)
    return int(n)


def read_inputs(path: Path, info: FMUInfo) -> np.ndarray:
    """The input table at ``path`` (fmpy's CSV format), checked: a ``time`` column first, finite and
    non-decreasing, and every other column an input variable of the FMU."""
    from fmpy.util import read_csv
    try:
        table = read_csv(path)
    except FileNotFoundError:
        raise InputError("no such file", file=str(path), key="--input-file") from None
    except (OSError, ValueError, IndexError, UnicodeDecodeError) as e:
        raise InputError(f"not a CSV table of numbers in fmpy's format ({type(e).__name__}: {e})",
                         file=str(path), key="--input-file") from None
    names = table.dtype.names or ()
    if not names or names[0] != "time" or len(table) < 1:
        raise InputError("the first column must be 'time', with at least one row", file=str(path), key="--input-file")
    t = table["time"]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise InputError("the times must be finite and non-decreasing", file=str(path), key="--input-file")
    for name in names[1:]:
        if name not in info.inputs:
            raise InputError(f"column {name!r} is not an input of the FMU (its inputs: {', '.join(info.inputs) or 'none'})",
                             file=str(path), key="--input-file")
        if table[name].ndim != 1 or not np.all(np.isfinite(table[name])):
            raise InputError(f"column {name!r} must hold one finite number per row", file=str(path), key="--input-file")
    return table


def signal(table: np.ndarray) -> tuple[list[str], Callable[[float], np.ndarray]]:
    """The input names of ``table`` and ``u(t)``: fmpy's interpolation of continuous inputs (linear
    between rows, the first and last values held outside them)."""
    from fmpy.simulation import Input
    names = list((table.dtype.names or ())[1:])
    t = np.asarray(table["time"], float)
    values = np.stack([np.asarray(table[n], float) for n in names]) if names else np.zeros((0, len(t)))
    out = np.zeros(len(names))

    def u(time: float) -> np.ndarray:
        out[:] = np.asarray(Input.interpolate(time=time, t=t, table=values)[0], float).ravel()
        return out.copy()
    return names, u


def simulate(req: Request) -> np.ndarray:
    """Run ``req``: the FMU open loop through :func:`~cladp_verify.simulation.open_loop`. Returns the
    structured array of fmpy's ``simulate_fmu`` (``time``, then the recorded variables)."""
    from fmpy import read_model_description

    from .fmu.build import prepare
    from .fmu.info import read_info
    from .simulation import open_loop
    folder, _ = prepare(req.fmu)
    info = read_info(folder, req.fmu)
    kind = req.kind or ("CS" if "CS" in info.kinds else "ME")      # fmpy's choice
    if kind not in info.kinds:
        raise InputError(f"the FMU offers {', '.join(info.kinds)} but not {kind}", file=str(req.fmu), key="--fmi-type")
    experiment = read_model_description(str(folder)).defaultExperiment
    for value, key in ((req.stop_time, "--stop-time"), (req.step_size, "--step-size"),
                       (req.output_interval, "--output-interval")):
        _positive(value, key)
    stop = req.stop_time or (float(experiment.stopTime) if experiment is not None and experiment.stopTime else 1.0)
    step = req.step_size or req.output_interval or (
        float(experiment.stepSize) if experiment is not None and experiment.stepSize else 10 ** (round(math.log10(stop)) - 3))
    interval = req.output_interval or step
    n_steps = _steps(stop, step, "--stop-time", "the stop time")
    every = _steps(interval, step, "--output-interval", "the output interval")
    for name in req.start:
        if not info.resolve(name, "--start")[0].accepts_start:
            raise InputError(f"{name!r} takes no start value (it is calculated by the FMU)", file=str(req.fmu),
                             key="--start")
    names = list(req.outputs) if req.outputs else info.expanded(info.outputs or info.states)
    for name in names:
        info.resolve(name, "--output-variables")
    inputs, u = ({}, None) if req.inputs is None else _inputs(req.inputs, info)
    rows = open_loop(req.fmu, kind, n_steps * step, step, parameters=req.start, inputs=inputs,
                     integrator=req.integrator, record=names, signal=u, every=every)
    t = np.asarray(rows["t"], float)
    out = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    out["time"] = t
    for n in names:
        out[n] = rows[n]
    return out


def _inputs(path: Path, info: FMUInfo) -> tuple[dict[str, float], Callable[[float], np.ndarray]]:
    names, u = signal(read_inputs(path, info))
    return dict.fromkeys(names, 0.0), u


def write_csv(result: np.ndarray, path: Path) -> Path:
    """``result`` as fmpy's ``write_csv`` writes it (quoted names, ``str`` of each value), written
    beside ``path`` and renamed onto it."""
    from fmpy.util import write_csv as fmpy_write_csv

    from .files import atomic_path
    with atomic_path(path) as tmp:
        fmpy_write_csv(str(tmp), result)
    return Path(path)
