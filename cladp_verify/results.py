"""Results of a run: a named, structured object that is saved, verified and reported.

A :class:`Results` is made of typed records (:class:`Final`, :class:`Failure`,
:class:`Settings`, :class:`GateResult`, :class:`OptimalControl`, and the verification's
:class:`~cladp_verify.findings.Verification`);
:meth:`Results.save` writes ``results.json`` (the summary), the time series
(``timeseries.npz`` or ``.csv``, one array or column group per recorded quantity) and the
value and policy maps (``maps.npz``), and :func:`load` reads a results folder back into the
same types. Its ``plot``, ``report``, ``to_pandas`` and ``_repr_html_`` hand the record to
the modules that present one run (:mod:`plots`, :mod:`report`, :mod:`timeseries`), which
sit below this one and never import it (the layers of ``docs/architecture.md``).
"""
from __future__ import annotations

import json
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .files import atomic_path, claim, mark, write_text
from .findings import Verification
from .records import from_json, to_json
from .reference import Reference
from .timeseries import SERIES as SERIES  # the recorded quantities, named in timeseries; read here too
from .timeseries import Names

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass
class HistoryStackSummary:
    """The history stack of `eq:RankCond` at the end of the run."""

    count: int = 0
    size: int = 0
    replacements: int = 0
    lambda_min: float = 0.0


@dataclass
class Final:
    """The last recorded values (None where the run recorded nothing)."""

    time: float | None = None
    state: np.ndarray | None = None
    critic_weights: np.ndarray | None = None
    actor_weights: np.ndarray | None = None
    parameters: np.ndarray | None = None
    observer_state: np.ndarray | None = None
    gamma_norm: float | None = None
    excitation: float | None = None
    history_stack: HistoryStackSummary = field(default_factory=HistoryStackSummary)
    events: int = 0                   # FMU events handled (Model Exchange)


@dataclass
class Failure:
    """Why a run did not complete: ``reason`` is ``fmu_error``, ``diverged``,
    ``numerical`` or ``crash``; ``quantity`` names what diverged, ``call`` the FMI call."""

    reason: str
    message: str
    time: float | None = None
    last_good_state: list[float] | None = None
    quantity: str | None = None
    call: str | None = None


@dataclass
class Settings:
    """How the run was made."""

    dt: float | None = None
    duration: float | None = None
    steps: int | None = None
    record_every: int | None = None
    kind: str | None = None
    integrator: str | None = None
    laws: str | None = None
    actor: str | None = None
    derivatives: str | None = None
    identifier: str | None = None     # controller.identifier: "derivative" or "integral"
    sampling: dict[str, Any] | None = None      # how the history stack's samples were made (stepper.Sampler)
    extrapolation_points: int | None = None
    point_design: dict[str, Any] | None = None
    toolkit_version: str | None = None
    overrides: list[str] = field(default_factory=list)
    isolated: bool = False
    run_id: str | None = None         # ties results.json, the series, the maps and the report to one run
    x0_written: dict[str, Any] | None = None    # which x0 entries took effect as start values, which as states,
                                                # and which start values the FMU ignored (then set as states)
    kernel: str | None = None         # "c" (compiled) or "numpy", the one the run used
    fast_loop: bool | None = None     # whether the master loop ran its allocation-free path (raw FMI calls)
    learning: bool | None = None      # False: a frozen policy (controller.learning = false)
    algorithm: str | None = None      # the law that ran (controller.algorithm, cladp_verify.laws)


@dataclass
class GateResult:
    """One gate's verdict: ``value`` compared with ``limit`` by ``relation``
    (``<=``, ``<``, ``>``, ``==`` or ``never``)."""

    name: str
    kind: str
    passed: bool = False
    value: float | str | None = None
    limit: float | str | None = None
    relation: str = "<="
    detail: str = ""
    evaluated: bool = True            # False when it could not be judged (the run failed, no verification)


@dataclass
class OptimalControl:
    """The optimal-control reference (:mod:`cladp_verify.optimal`): one row per initial state."""

    method: str
    model: str
    horizon: float
    rows: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class ScenarioInfo:
    name: str
    path: str = ""
    sha256: str = ""
    description: str = ""


@dataclass(repr=False)
class Results:
    """A run: its summary records, the recorded time series and the maps.

    Returned by :func:`cladp_verify.run` and read back by :func:`load`; its ``repr`` is
    one line (name, status, simulated and wall time, final critic weights, gate verdicts),
    its ``_repr_html_`` the summary table a notebook shows.

    Attributes
    ----------
    scenario : ScenarioInfo
        The scenario's name, file, hash and description.
    status : {"completed", "failed"}
        Whether the run reached its duration.
    series : dict of str to numpy.ndarray
        The recorded time series by key (``t``, ``x``, ``u``, ``Wc``, ... of
        :data:`SERIES`), one row per recorded step; :attr:`timeseries` and
        :meth:`to_pandas` name their columns.
    final : Final
        The last recorded values (state, weights, estimates, history stack).
    settings : Settings
        How the run was made (step, duration, integrator, laws, overrides, ...).
    fmu : dict
        The plant FMU's facts (model name, FMI version, kind used, ...).
    failure : Failure or None
        Why the run did not complete; None when it did.
    wall_time : float
        Wall-clock seconds of the simulation.
    warnings : list of str
        What the scenario or the run warned about.
    reference : Reference or None
        The reference the gates compare with (the LQR or the scenario's optimum).
    gates : list of GateResult
        Each gate's value, limit and verdict.
    verification : Verification or None
        The verification engine's findings, when it ran.
    optimal_control : OptimalControl or None
        The optimal-control reference, when enabled.
    maps : dict of str to numpy.ndarray or None
        The value and policy maps over the state grid.
    names : Names
        The names and units of the recorded columns.
    """

    scenario: ScenarioInfo
    status: str                       # "completed" | "failed"
    series: dict[str, np.ndarray]
    final: Final
    settings: Settings
    fmu: dict[str, Any]
    failure: Failure | None = None
    wall_time: float = 0.0
    warnings: list[str] = field(default_factory=list)
    reference: Reference | None = None
    gates: list[GateResult] = field(default_factory=list)
    verification: Verification | None = None
    optimal_control: OptimalControl | None = None
    maps: dict[str, np.ndarray] | None = None
    names: Names = field(default_factory=Names)

    @property
    def passed(self) -> bool:
        """True when the run completed and every gate passed (a gate that could not be
        judged does not pass)."""
        return self.status == "completed" and all(g.passed for g in self.gates)

    def __repr__(self) -> str:
        from .gatekinds import NOT_EVALUATED, overall, tally
        f, st = self.final, self.settings
        reached = "?" if f.time is None else f"{f.time:.4g}"
        of = f" of {st.duration:.4g}" if st.duration is not None else ""
        c = tally(self.gates)
        gates = f"gates {c['pass']} pass, {c['FAIL']} FAIL, {c[NOT_EVALUATED]} not evaluated" if self.gates else "no gates"
        status = f"{self.status} ({self.failure.reason})" if self.failure is not None else self.status
        return (f"<Results {self.scenario.name!r}: {status}, t = {reached}{of} s, {self.wall_time:.3g} s wall; "
                f"final Wc {_brief(f.critic_weights)}; {gates}; {overall(self.status, self.gates).split(' ')[0]}>")

    def as_dict(self) -> dict[str, Any]:
        """The content of ``results.json``.

        Returns
        -------
        dict
            JSON-ready records (arrays as lists, non-finite values as strings); the series
            and maps are saved apart and only named here.
        """
        return cast("dict[str, Any]", to_json({
            "scenario": self.scenario, "status": self.status, "passed": self.passed,
            "failure": self.failure, "final": self.final,
            "reference": self.reference.as_dict() if self.reference is not None else None,
            "gates": self.gates, "verification": self.verification, "optimal_control": self.optimal_control,
            "settings": self.settings, "fmu": self.fmu, "wall_time": self.wall_time, "warnings": self.warnings,
            "series": sorted(self.series), "names": self.names,
        }))

    @classmethod
    def from_dict(cls, d: dict[str, Any], series: dict[str, np.ndarray] | None = None,
                  maps: dict[str, np.ndarray] | None = None) -> Results:
        """The inverse of :meth:`as_dict`.

        Parameters
        ----------
        d : dict
            The content of ``results.json``.
        series : dict of str to numpy.ndarray, optional
            The time series, read separately.
        maps : dict of str to numpy.ndarray, optional
            The value and policy maps, read separately.

        Returns
        -------
        Results
        """
        return cls(scenario=from_json(ScenarioInfo, d["scenario"]), status=d["status"], series=series or {},
                   final=from_json(Final, d.get("final") or {}), settings=from_json(Settings, d.get("settings") or {}),
                   fmu=d.get("fmu") or {}, failure=from_json(Failure, d.get("failure")),
                   wall_time=float(d.get("wall_time") or 0.0), warnings=list(d.get("warnings") or []),
                   reference=Reference.from_dict(d["reference"]) if d.get("reference") else None,
                   gates=from_json(list[GateResult], d.get("gates") or []),
                   verification=from_json(Verification, d.get("verification")),
                   optimal_control=from_json(OptimalControl, d.get("optimal_control")), maps=maps,
                   names=from_json(Names, d.get("names") or {}))

    # ---- the Python API ------------------------------------------------------------

    @property
    def timeseries(self) -> np.ndarray:
        """The recorded series as a NumPy structured array with named fields (``time``,
        ``x.x1``, ``u.u``, ``theta.k_over_m``, ``Wc.x1^2``, ...), as fmpy returns results."""
        from .timeseries import structured
        return structured(self.series, self.names)

    def to_pandas(self) -> Any:
        """The recorded series as a pandas DataFrame.

        Returns
        -------
        pandas.DataFrame
            The columns of :attr:`timeseries`; ``df.attrs["units"]`` maps the state and
            input columns to the FMU's units.

        Raises
        ------
        ImportError
            pandas is not installed (``pip install 'cladp-verify[frames]'``).
        """
        from .timeseries import to_pandas
        return to_pandas(self.series, self.names)

    def plot(self, keys: Sequence[str] | str | None = None) -> Figure:
        """A matplotlib figure of the time series, one axis per quantity.

        Legends carry the scenario's names and the FMU's units; each axis label the units
        of its columns in their order; weights and parameters have their reference values
        dashed.

        Parameters
        ----------
        keys : sequence of str or str, optional
            The quantities to plot, each a recorded series key (``"x"``, ``"u"``,
            ``"Wc"``, ``"theta"``, ``"bellman_error"``, ...) or one column of
            :attr:`timeseries` (``"x.x1"``). Default: those of ``x``, ``u``, ``Wc`` and
            ``theta`` the run recorded.

        Returns
        -------
        matplotlib.figure.Figure

        Raises
        ------
        ValueError
            A key names nothing this run recorded (the message lists what it did), no key
            is given, or the run recorded no time series.
        """
        from .plots import plot_results
        return plot_results(self, keys)

    def report(self, path: str | Path) -> Path:
        """Write this run's HTML report as one self-contained file (plots packed).

        Parameters
        ----------
        path : str or pathlib.Path
            The HTML file to write.

        Returns
        -------
        pathlib.Path
            The path written.
        """
        from .report import render_report
        return write_text(path, render_report(self))

    def _repr_html_(self) -> str:
        from .report import summary_html
        return summary_html(self)

    def save(self, out: str | Path, fmt: str = "npz") -> Path:
        """Write the run into a results folder, which :func:`load` reads back.

        The folder gets ``results.json``, the time series, ``maps.npz`` and the
        certificate when the verification certified a level; files of the other series
        formats, or maps of an earlier run, are removed so that the folder describes this
        run only.

        Parameters
        ----------
        out : str or pathlib.Path
            The folder: absent, empty or one the toolkit wrote (the user's files are never
            overwritten or removed).
        fmt : {"npz", "csv", "parquet"}, default "npz"
            The format of the time series (``parquet`` needs pyarrow).

        Returns
        -------
        pathlib.Path
            The path of ``results.json``.

        Raises
        ------
        ValueError
            ``fmt`` is none of the three.
        cladp_verify.errors.InputError
            ``out`` is a file, or a folder with files the toolkit did not write.
        """
        from . import timeseries as ts
        files = {"npz": "timeseries.npz", "csv": "timeseries.csv", "parquet": "timeseries.parquet"}
        if fmt not in files:
            raise ValueError(f"save: unknown series format {fmt!r}; known: {', '.join(files)}")
        out = claim(out)
        out.mkdir(parents=True, exist_ok=True)
        mark(out, "results")
        self.settings.run_id = self.settings.run_id or uuid.uuid4().hex
        with atomic_path(out / files[fmt]) as tmp:
            if fmt == "csv":
                ts.write_csv(tmp, self.series, self.names)
            elif fmt == "parquet":
                ts.write_parquet(tmp, self.series, self.names)
            else:
                with tmp.open("wb") as f:
                    np.savez_compressed(f, **self.series)  # type: ignore[arg-type]  # numpy's stub: a name could be allow_pickle
        for other in set(files.values()) - {files[fmt]}:
            (out / other).unlink(missing_ok=True)
        (out / "maps.npz").unlink(missing_ok=True)
        self._save_certificate(out)
        if self.maps:
            with atomic_path(out / "maps.npz") as tmp, tmp.open("wb") as f:
                np.savez_compressed(f, **self.maps)  # type: ignore[arg-type]  # numpy's stub: a name could be allow_pickle
        return write_text(out / "results.json", json.dumps(self.as_dict(), indent=2))

    def _save_certificate(self, out: Path) -> None:
        """``verification/region_of_attraction.json``: the certificate a separate checker
        re-checks (``cladp-verify check``), when the verification certified a level."""
        doc = self.verification.certificate_file if self.verification is not None else None
        path = out / CERTIFICATE_FILE
        if doc is None:
            path.unlink(missing_ok=True)
            return
        write_text(path, json.dumps(doc, separators=(",", ":")))


def _brief(a: np.ndarray | None, shown: int = 6) -> str:
    """A vector in a few numbers: all of them up to ``shown``, else the first and the last
    few with the count."""
    if a is None:
        return "n/a"
    v = np.asarray(a, float).ravel()
    text = [f"{x:.4g}" for x in v]
    if len(v) <= shown:
        return "[" + ", ".join(text) + "]"
    return "[" + ", ".join(text[:shown // 2]) + ", ..., " + ", ".join(text[-(shown // 2):]) + f"] ({len(v)} weights)"


CERTIFICATE_FILE = "verification/region_of_attraction.json"
json_safe = to_json


def load(out: str | Path) -> Results:
    """Read a results folder back into :class:`Results` (``cv.results.load``).

    Parameters
    ----------
    out : str or pathlib.Path
        A folder written by :meth:`Results.save`, ``cladp-verify run`` or ``gate``: its
        ``results.json``, the series in whichever format was written, and ``maps.npz``
        when present.

    Returns
    -------
    Results
        The same typed records, series and maps as were saved.

    Raises
    ------
    cladp_verify.errors.InputError
        ``results.json`` is missing, unreadable or not the results of a run, or a series
        file is not an ordinary file.
    """
    from . import timeseries as ts
    from .errors import InputError
    from .files import input_file, read_input
    out = Path(out)
    try:
        summary = json.loads(read_input(out / "results.json", limit=2 ** 30))
        if not isinstance(summary, dict) or "scenario" not in summary or "status" not in summary:
            raise ValueError("not the results of a run")
    except InputError as e:
        raise InputError(f"results.json cannot be read ({e.message})", file=str(out / "results.json")) from None
    except ValueError as e:
        raise InputError(f"results.json cannot be read ({e})", file=str(out / "results.json")) from None
    names = from_json(Names, summary.get("names") or {})
    npz, csv_file, pq_file, maps_file = (out / f for f in ("timeseries.npz", "timeseries.csv", "timeseries.parquet",
                                                           "maps.npz"))
    for f in (npz, csv_file, pq_file, maps_file):
        if f.exists() or f.is_symlink():
            input_file(f)                            # a FIFO or a folder of that name is refused, never opened
    if npz.exists():
        series = dict(np.load(npz))
    elif csv_file.exists():
        series = ts.read_csv(csv_file, names)
    elif pq_file.exists():
        series = ts.read_parquet(pq_file)
    else:
        series = {}
    maps = dict(np.load(maps_file)) if maps_file.exists() else None
    return Results.from_dict(summary, series, maps)
