"""Sweeps: many variations of one scenario on a Dask cluster, and their distribution.

A sweep is a seeded list of runs, each a set of ``--set`` overrides drawn from the
variation specs (distributions, lists, grids). Runs execute in Dask workers (a local
cluster of single-threaded processes by default, or ``--scheduler ADDRESS``). What a run
needs travels with it (:class:`Bundle`: the scenario's text, the FMU's bytes keyed by
content hash, the SSV files), scattered once to every worker and written once into its
cache, so workers on other machines need nothing but the installed toolkit; a plant given
as ``[[plant.components]]`` ships every component's FMU.

A worker runs its runs one after the other in one supervised child
(:class:`supervisor.Server`) that lives on between them, so imports, loaded libraries and
the bounds that depend only on the model and chi serve every run; a run that crashes the
child (a native crash in the FMU) or passes its time limit fails alone, and the next run
gets a fresh child. Tasks hold batches of runs sized to take about :data:`TASK_SECONDS`;
the scheduler is told not to retry tasks whose worker died (``allowed-failures = 0``):
the run such a batch's worker said it started last (:data:`STARTED`) fails as a crash, the
batch's other runs are run again each alone, and a run that kills its worker alone fails,
so a deterministic kill (or a run that hung and was killed) is not repeated. The jobs are drawn from the seeded plan as
workers take them, and rows are appended to ``runs.csv`` as runs finish and counted in a
:class:`Tally` (no list of rows is kept), so a sweep's memory does not grow with its runs,
an interrupted sweep keeps its rows and ``--resume`` runs only the rest.
"""
from __future__ import annotations

import csv
import itertools
import json
import math
import re
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import gates
from .errors import InputError
from .supervisor import ONE_BLAS_THREAD

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_DIST = re.compile(rf"^(uniform|normal|loguniform|grid)\(\s*({_NUM})\s*,\s*({_NUM})\s*(?:,\s*(\d+)\s*)?\)$")
@dataclass(frozen=True)
class Variation:
    """One ``--vary KEY=SPEC``: ``uniform(a,b)``, ``normal(mu,sigma)``, ``loguniform(a,b)``,
    ``grid(a,b,n)`` (cycled) or a list ``[v1, v2, ...]`` (cycled)."""

    key: str
    kind: str
    args: tuple

    @classmethod
    def parse(cls, text: str) -> Variation:
        if "=" not in text:
            raise InputError(f"--vary expects KEY=SPEC, got {text!r}", key="--vary")
        key, spec = (s.strip() for s in text.split("=", 1))
        m = _DIST.match(spec.replace(" ", ""))
        if m:
            kind, a, b, n = m.group(1), float(m.group(2)), float(m.group(3)), m.group(4)
            if kind == "grid":
                if n is None or int(n) < 1:
                    raise InputError("grid(a, b, n) needs a count n >= 1", key=f"--vary {key}")
                return cls(key, "list", tuple(np.linspace(a, b, int(n)).tolist()))
            if n is not None:
                raise InputError(f"{kind}(a, b) takes two numbers", key=f"--vary {key}")
            if kind == "normal" and b < 0 or kind in ("uniform", "loguniform") and b < a or kind == "loguniform" and a <= 0:
                raise InputError(f"invalid parameters for {kind}: {a}, {b}", key=f"--vary {key}")
            return cls(key, kind, (a, b))
        if spec.startswith("[") and spec.endswith("]"):
            items = [s.strip() for s in spec[1:-1].split(",") if s.strip()]
            if not items or not all(re.fullmatch(_NUM, s) for s in items):
                raise InputError(f"a list must hold numbers, got {spec!r}", key=f"--vary {key}")
            return cls(key, "list", tuple(float(s) for s in items))
        raise InputError(f"unknown variation {spec!r}; use uniform(a,b), normal(mu,sigma), loguniform(a,b), "
                         "grid(a,b,n) or [v1, v2, ...]", key=f"--vary {key}")

    def draw(self, rng: np.random.Generator, run: int, size: int | None = None):
        if self.kind == "list":
            return self.args[run % len(self.args)] if size is None else [self.args[run % len(self.args)]] * size
        a, b = self.args
        f = {"uniform": lambda: rng.uniform(a, b, size), "normal": lambda: rng.normal(a, b, size),
             "loguniform": lambda: np.exp(rng.uniform(math.log(a), math.log(b), size))}[self.kind]
        v = f()
        return float(v) if size is None else [float(x) for x in v]


def plan(scn, variations: list[Variation], runs: int, seed: int) -> list[dict]:
    """The overrides of every run, seeded: run i always gets the same draws."""
    return list(planned(scn, variations, range(runs), seed))


def planned(scn, variations: list[Variation], numbers: Iterable[int], seed: int) -> Iterator[dict]:
    """The jobs of runs ``numbers``, drawn one at a time as they are asked for (a plan of
    10^5 runs is never held whole); run i's draws come from ``default_rng([seed, i])``."""
    cfg = scn.config
    info = None                                   # the FMU's parameters, read once for every run
    for i in numbers:
        rng = np.random.default_rng([seed, i])
        sets, values = [], {}
        for v in variations:
            if v.key == "x0":
                x0 = v.draw(rng, i, size=scn.model.n)
                sets.append(f"plant.x0={json.dumps(x0)}")
                values["x0"] = x0
            elif v.key == "plant.theta_scale":
                # scale the true plant: the FMU parameters named like the unknown parameters
                names = [p for p in cfg.system.parameters]
                scales = v.draw(rng, i, size=len(names))
                info = info if info is not None else _fmu_parameters(scn)
                for name, s in zip(names, scales):
                    if name not in info:
                        raise InputError(f"plant.theta_scale scales FMU parameters named like system.parameters; "
                                         f"the FMU has no parameter {name!r}", key="--vary plant.theta_scale")
                    nominal = cfg.plant.parameters.get(name, float(info[name]))
                    sets.append(f"plant.parameters.{name}={nominal * s!r}")
                if cfg.reference.theta is not None:
                    theta = [t * s for t, s in zip(cfg.reference.theta, scales)]
                    sets.append(f"reference.theta={json.dumps(theta)}")
                values["theta_scale"] = scales
            else:
                value = v.draw(rng, i)
                sets.append(f"{v.key}={value!r}")
                values[v.key] = value
        yield {"run": i, "seed": seed, "overrides": sets, "values": values}


@dataclass(frozen=True)
class Plan:
    """A sweep's seeded jobs, each with the sweep's ``--set`` items first: drawn anew each
    time it is iterated (:func:`planned`), so that its memory does not grow with ``runs``."""

    scn: Any
    variations: tuple
    runs: int
    seed: int
    sets: tuple = ()

    def __len__(self) -> int:
        return self.runs

    def __iter__(self) -> Iterator[dict]:
        for job in planned(self.scn, list(self.variations), range(self.runs), self.seed):
            job["overrides"] = [*self.sets, *job["overrides"]]
            yield job


def _fmu_parameters(scn) -> dict:
    from .fmu.info import read_info
    if scn.system is not None:
        from .fmu.system import facts
        info = facts(scn.system).info
    else:
        info = read_info(scn.fmu_path, scn.fmu_path)
    return {p: info.variables[p].start for p in info.parameters}


def _packed(path: Path) -> tuple[bytes, str]:
    """An FMU's (or an SSP's) bytes and file name as they travel: an archive as it is, an
    unzipped FMU folder zipped (nothing but files in it; within the archive limits)."""
    import io
    import zipfile

    from .files import read_input
    from .fmu.build import MAX_ARCHIVE, FMUError, checked_fmu
    listed = checked_fmu(path)
    if listed is None:
        return read_input(path, what="FMU archive", limit=MAX_ARCHIVE, error=FMUError), path.name
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for f in listed:
            z.write(f, f.relative_to(path.absolute()).as_posix())
    return buf.getvalue(), path.name + ".fmu"


def plant_hash(scn) -> str:
    """The content hash of the scenario's plant: its FMU's (or SSP file's), or for a plant
    given as ``[[plant.components]]`` one over every component's name and content hash."""
    import hashlib

    from .fmu.build import content_hash
    if scn.system is None or scn.config.plant.ssp:
        return content_hash(scn.fmu_path)
    h = hashlib.sha256()
    for name, path in scn.system.components.items():
        h.update(f"{name}\0{content_hash(path)}\0".encode())
    return h.hexdigest()


@dataclass(frozen=True)
class Bundle:
    """What a worker needs for the runs of a sweep, shipped to it so that workers on other
    machines need nothing but the installed toolkit: the scenario's text, the plant's files
    (its FMU or SSP file, or every component's FMU of a plant given as
    ``[[plant.components]]``: ``(component name or "", file name, bytes)``, keyed together
    by the plant's content hash) and the SSV parameter files."""

    name: str
    scenario: bytes
    plant_sha256: str
    plant: tuple                          # (component name, or "" for the one FMU or SSP file; file name; bytes)
    parameter_files: tuple = ()          # (key, file name, bytes)

    @classmethod
    def of(cls, scn) -> Bundle:
        from .files import read_input
        if scn.system is not None and not scn.config.plant.ssp:        # components: each FMU travels
            plant = tuple((name, f"{k}_{name}_" + packed[1], packed[0])
                          for k, (name, path) in enumerate(scn.system.components.items())
                          for packed in [_packed(Path(path))])
        else:                                 # an FMU, or an SSP file with its components inside
            data, name = _packed(scn.fmu_path)
            plant = (("", name, data),)
        files = tuple((i, Path(f).name, read_input(scn.path.parent / f, f"plant.parameter_files.{i}",
                                                   "SSV parameter file"))
                      for i, f in enumerate(scn.config.plant.parameter_files))
        return cls(scn.path.name, read_input(scn.path, what="scenario file"), plant_hash(scn), plant, files)

    def materialize(self) -> tuple[Path, list[str]]:
        """The scenario and its files on this worker (written once, in the worker's cache,
        under the plant's content hash), and the overrides that point the scenario at them."""
        import hashlib
        import json as json_mod

        from .fmu.build import cache_root
        key = hashlib.sha256(self.scenario + self.plant_sha256.encode()).hexdigest()[:24]
        folder = cache_root() / "bundles" / key
        scenario = folder / self.name
        if not scenario.exists():
            folder.mkdir(parents=True, exist_ok=True)
            for _, name, data in self.plant:
                if not (folder / name).exists():
                    (folder / name).write_bytes(data)
            for _, name, data in self.parameter_files:
                (folder / name).write_bytes(data)
            tmp = folder / f".{self.name}.{time.time_ns()}"
            tmp.write_bytes(self.scenario)
            tmp.replace(scenario)
        component, name, _ = self.plant[0]
        if component:
            from .scenario import override_items
            sets = override_items({"plant.components": [{"name": c, "fmu": str(folder / n)} for c, n, _ in self.plant]})
        else:
            sets = [f"{'plant.ssp' if name.endswith('.ssp') else 'plant.fmu'}={json_mod.dumps(str(folder / name))}"]
        if self.parameter_files:
            sets.append("plant.parameter_files=" + json_mod.dumps([str(folder / n) for _, n, _ in self.parameter_files]))
        return scenario, sets


def run_one(scenario_path, overrides: list[str], time_limit: float | None) -> dict:
    """One run of a sweep, in a worker: the same :func:`pipeline.run` as a plain ``run``
    (reference, verification, optimal-control reference, gates), as a row of plain values.
    ``scenario_path`` is a path, or a :class:`Bundle` that brings the files along.

    The run is supervised (:func:`supervisor.call`), as ``gate``'s are: it runs in a child
    process that is killed at ``time_limit`` (a hang inside the FMU's C code is stopped
    too) and whose crash fails this run only, never the worker or the runs queued on it.
    A sweep's workers run theirs with :func:`run_many` instead (one child for many runs)."""
    from . import supervisor
    t0 = time.perf_counter()
    if isinstance(scenario_path, Bundle):
        scenario_path, sets = scenario_path.materialize()
        overrides = list(overrides) + sets
    _warm(scenario_path, overrides)
    outcome = supervisor.call(_row, (scenario_path, overrides), time_limit, interruptible=False)
    return _outcome_row(outcome, time_limit, time.perf_counter() - t0)


def run_many(scenario_path, overrides: list[list[str]], time_limit: float | None) -> list[dict]:
    """Runs of one scenario in a worker (a sweep's task), one row each, as :func:`run_one`
    gives them, one after the other in this worker thread's supervised child
    (:class:`supervisor.Server`): that child lives on between runs, so the imports, the
    FMU's and the kernel's loaded libraries, SymPy's caches and the bounds that depend only
    on the model and chi (``bounds._MEMO``) serve every run after the first, where a child
    per run rebuilt them each time (1.7 s a run instead of 0.6 s for the flagship). Each
    run is still supervised: killed at ``time_limit``, and a crash (or that kill) fails
    that run only; the next run gets a fresh child, forked from the worker with the shared
    bounds the runs before sent back (:func:`_keep_shared`)."""
    extra: list[str] = []
    if isinstance(scenario_path, Bundle):
        scenario_path, extra = scenario_path.materialize()
    rows = []
    server = _server()
    started = _start_reporter()
    for i, sets in enumerate(overrides):
        started(i)
        t0 = time.perf_counter()
        sets = list(sets) + extra
        if not server.alive():
            _warm(scenario_path, sets)
        rows.append(_outcome_row(server.call(_row, (scenario_path, sets), time_limit), time_limit,
                                 time.perf_counter() - t0))
    return rows


_LOCAL = threading.local()
STARTED = "cladp-verify-run-started"
"""The Dask event topic on which a worker says which run of its task it starts
(``{"key": task key, "index": i}``): when the worker dies, the run it was running is the
one that failed, and the others of its task are run again."""


def _start_reporter():
    """``started(i)``: in a Dask worker, log on :data:`STARTED` that run ``i`` of this task
    starts; elsewhere nothing."""
    try:
        from distributed import get_worker
        worker = get_worker()
        key = str(worker.get_current_task())
    except (ImportError, ValueError):
        return lambda i: None
    return lambda i: worker.log_event(STARTED, {"key": key, "index": i})


def _server():
    """This worker thread's :class:`supervisor.Server` for its runs (a worker with several
    threads runs one child per thread)."""
    from . import supervisor
    server = getattr(_LOCAL, "server", None)
    if server is None:
        server = _LOCAL.server = supervisor.Server(interruptible=False)
    return server


def _outcome_row(outcome, time_limit: float | None, wall: float) -> dict:
    """A run's row from what its supervised child gave: the row, or why it failed."""
    from . import supervisor
    if isinstance(outcome, dict):
        _keep_shared(outcome.pop("shared_bounds", {}))
        return {**outcome, "wall_time": wall}
    if isinstance(outcome, supervisor.Raised):
        e = outcome.error
        reason, detail = (("input_error", e.one_line()) if isinstance(e, InputError)
                          else ("error", f"{type(e).__name__}: {e}"))
    elif outcome.reason == "timeout":
        reason, detail = "timeout", f"run exceeded the time limit of {time_limit:g} s and was stopped"
    else:
        reason, detail = "crash", (f"the run's process died ({outcome.how}) while running this run (a native "
                                   "crash in the FMU, or it exited)")
    return {"status": "failed", "reason": reason, "passed": False, "detail": detail, "wall_time": wall}


MEMO_LIMIT = 256     # shared bounds a worker keeps (bounds._memo's own limit)
_WARMED: set[str] = set()


def _warm(scenario_path, overrides: list[str]) -> None:
    """Load the scenario once in this worker (not the FMU: only its description) before the
    first run is forked: the modules SymPy and fmpy import lazily, and SymPy's caches, are
    then inherited by every run's child instead of being rebuilt in each (0.3 s a run)."""
    if str(scenario_path) in _WARMED:
        return
    _WARMED.add(str(scenario_path))
    from . import scenario
    try:
        scenario.load(scenario_path, overrides)
    except InputError:
        pass                                      # the run's child reports it


def _shared_bounds() -> dict:
    """The verification's bounds that depend only on the model and chi, memoized in this
    process (``bounds._MEMO``, keyed by the expressions' exact form and chi)."""
    from . import bounds
    return bounds._MEMO


def _keep_shared(found: dict) -> None:
    """Keep in this worker the shared bounds a run's child computed (:func:`_row` sends
    them back): the worker's next children are forked with them, as one process running
    the runs one after the other would have them, instead of each child computing them
    again and losing them when it exits."""
    if found:
        memo = _shared_bounds()
        if len(memo) + len(found) > MEMO_LIMIT:         # as bounds._memo does: per-run bounds (L_f of each
            memo.clear()                                # run's theta direction) must not pile up in a long sweep
        memo.update(found)


def _row(scenario_path, overrides: list[str]) -> dict:
    """The work of :func:`run_one`, in its supervised child: load, run, and the row, with
    the shared bounds this run computed (``shared_bounds``, for :func:`_keep_shared`)."""
    from . import pipeline, scenario
    inherited = set(_shared_bounds()) if "cladp_verify.bounds" in sys.modules else set()
    scn = scenario.load(scenario_path, overrides)
    res = pipeline.run(scn)
    f, s, ref = res.final, res.series, res.reference
    err, conv = np.array([np.nan]), None        # without steps, or without a reference (it failed, so did the run)
    if ref is not None and len(s["t"]):
        W = np.asarray(ref.critic_weights, float)
        err = np.max(np.abs(s["Wc"] - W), axis=1)
        conv = gates.convergence_time(s["t"], s["Wc"], W)
    theta = ref.theta if ref is not None else None
    par_err = float(np.max(np.abs(f.parameters - theta))) if theta is not None and f.parameters is not None else None
    return {"status": res.status, "reason": res.failure.reason if res.failure else "", "passed": res.passed,
            "detail": res.failure.message if res.failure else "",
            "critic_error": float(err[-1]) if len(err) else None,
            "parameter_error": par_err,
            "final_state_norm": float(np.linalg.norm(f.state)) if f.state is not None else None,
            "convergence_time": conv, "gates": {g.name: bool(g.passed) for g in res.gates},
            "shared_bounds": _new_bounds(inherited)}


def _new_bounds(inherited: set) -> dict:
    """The shared bounds computed in this process since ``inherited`` (their keys), those
    that pickle (one that does not stays here: the row must reach the worker)."""
    import pickle
    if "cladp_verify.bounds" not in sys.modules:
        return {}
    out = {}
    for key, bound in _shared_bounds().items():
        if key not in inherited:
            try:
                pickle.dumps(bound)
            except Exception:  # noqa: BLE001 - any pickling failure: that bound is not sent
                continue
            out[key] = bound
    return out


def read_rows(path: Path) -> list[dict]:
    """The rows of a ``runs.csv`` written by :func:`execute`; a row cut short by a kill is
    left out (its run is run again on ``--resume``) and said so on stderr."""
    return list(iter_rows(path))


def iter_rows(path: Path, quiet: bool = False) -> Iterator[dict]:
    """The rows of :func:`read_rows`, read one at a time (a ``runs.csv`` of 10^5 rows is
    never held whole); none when there is no file. ``quiet``: a damaged row is left out
    without a word (it was said when the sweep read it)."""
    from .files import input_file
    if not path.exists():
        return
    with open(input_file(path, "--resume", "runs.csv"), newline="", encoding="utf-8", errors="replace") as f:
        for line, r in enumerate(csv.DictReader(f), start=2):
            try:
                r["run"] = int(r["run"])
                r["gates"] = json.loads(r["gates"] or "{}")
                r["overrides"] = json.loads(r["overrides"] or "[]")
                r["values"] = json.loads(r.get("values") or "{}")
                r["passed"] = r["passed"] == "True"
                for k in ("critic_error", "parameter_error", "final_state_norm", "convergence_time", "wall_time"):
                    r[k] = float(r[k]) if r.get(k) not in (None, "", "None") else None
            except (TypeError, ValueError, KeyError, AttributeError):
                if not quiet:
                    print(f"{path}:{line}: a damaged row (cut short by a kill?) is left out and its run done again",
                          file=sys.stderr)
                continue
            yield r


class Rows:
    """The rows of a ``runs.csv`` as a collection read anew from the file each time it is
    iterated (:func:`iter_rows`), each with only what the sweep's page draws (:data:`PAGE`,
    and of the values the initial state): what the page is drawn from, without a list of
    every row in memory."""

    PAGE = ("run", "status", "passed", "detail", "critic_error", "parameter_error", "convergence_time")

    def __init__(self, path: Path):
        self.path = path

    def __iter__(self) -> Iterator[dict]:
        for r in iter_rows(self.path, quiet=True):
            x0 = (r.get("values") or {}).get("x0")
            yield {**{k: r.get(k) for k in self.PAGE}, "values": {"x0": x0} if x0 else {}}


FIELDS = ("run", "seed", "status", "reason", "passed", "critic_error", "parameter_error", "final_state_norm",
          "convergence_time", "wall_time", "values", "overrides", "gates", "detail")


def _append(path: Path, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        if new:
            w.writeheader()
        w.writerow({k: json.dumps(row.get(k)) if k in ("gates", "overrides", "values") else row.get(k) for k in FIELDS})
        f.flush()


#: Dask's diagnostics a sweep does without, as defaults (a user's Dask configuration still
#: decides): the statistical profiler samples each worker thread every 10 ms and the GIL
#: monitor wakes every 1 ms, for a dashboard a sweep does not show; on a machine whose
#: every core runs a worker, their CPU comes out of the runs.
QUIET_WORKERS = {"distributed": {"worker": {"profile": {"enabled": False}},
                                 "admin": {"system-monitor": {"gil": {"enabled": False}}}}}

#: What every local worker imports once, in the fork server it is forked from.
WORKER_PRELOAD = ("distributed", "numpy", "scipy.linalg", "cvxpy", "control", "cladp_verify.pipeline",
                  "cladp_verify.verify", "cladp_verify.bounds")


def start_worker_server() -> bool:
    """Start the fork server that local workers are forked from, now, with the modules of
    :data:`WORKER_PRELOAD` imported once and BLAS single-threaded (one thread per worker is
    what a sweep wants on a shared machine). It imports while the caller plans the sweep,
    each worker then starts warm in milliseconds instead of importing for about 2 s, and
    workers close at once. Without ``fork`` (Windows) workers are spawned as before.
    Returns whether workers will be forked."""
    import multiprocessing
    import os
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    import dask
    from distributed.utils import get_mp_context
    dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})
    ctx = get_mp_context()                # dask's own preload first, then ours (it sets it once)
    from multiprocessing import forkserver
    if getattr(forkserver._forkserver, "_forkserver_pid", None) is None:
        ctx.set_forkserver_preload(list(WORKER_PRELOAD))
        saved = {k: os.environ.get(k) for k in ONE_BLAS_THREAD}
        os.environ.update(ONE_BLAS_THREAD)
        try:
            forkserver.ensure_running()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    return True


def execute(scenario_path, jobs: Iterable[dict], out: Path, workers: int | None = None,
            scheduler: str | None = None, time_limit: float | None = None, progress: bool = True,
            tally: Tally | None = None, total: int | None = None) -> Tally:
    """Run ``jobs`` on Dask, appending each finished row to ``out/runs.csv`` and to
    ``tally`` (what the summary needs, returned); no row is kept otherwise, and the jobs
    are taken from the iterable as workers become free, so memory does not grow with the
    number of runs (``total``: how many there are, for the progress bar).
    ``scenario_path`` is a path or a :class:`Bundle`; a bundle is scattered to every worker
    once, so the plant's bytes cross the wire once per worker, not once per run."""
    _require_dask()
    import dask
    from dask.distributed import Client, LocalCluster, as_completed
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker
    from tqdm import tqdm

    csv_path = out / "runs.csv"
    tally = tally if tally is not None else Tally()
    closing: list = []
    dask.config.set({"distributed.scheduler.allowed-failures": 0,
                     "distributed.worker.daemon": False})
    dask.config.update_defaults(QUIET_WORKERS)
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        import os
        start_worker_server()
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address="127.0.0.1:0", silence_logs=40)   # a free port: no
        # "port 8787 is already in use" warning when another sweep runs (dask always starts its HTTP server)
        client = Client(cluster)
        client.register_plugin(_ignore_ctrl_c_plugin(), name="cladp-ignore-ctrl-c")
    try:
        runs = _InFlight(client, scenario_path, jobs, time_limit)
        failures = 0

        from .text import raw_stream
        bar = tqdm(total=total, disable=not progress, unit="run", desc="sweep", file=raw_stream(sys.stderr))
        closing.append(bar.close)
        finished = as_completed(runs.submit())
        for fut in finished:
            batch = runs.futures.pop(fut)
            try:
                rows: list[dict | None] = list(fut.result())
            except KilledWorker:                   # the run it was running fails; the others run again, alone
                running = runs.running(fut.key)
                rows = [None if len(batch) > 1 and i != running and runs.again(job) else {
                    "status": "failed", "reason": "crash", "passed": False,
                    "detail": "the worker process died while running this run (killed, or out of memory?)"}
                    for i, job in enumerate(batch)]
            except FutureCancelledError as e:
                rows = [None if runs.again(job) else {"status": "failed", "reason": "error", "passed": False,
                                                      "detail": f"cancelled: {e}"} for job in batch]
            except Exception as e:  # noqa: BLE001 - recorded in the rows, the sweep goes on
                rows = [{"status": "failed", "reason": "error", "passed": False,
                         "detail": f"{type(e).__name__}: {e}"}] * len(batch)
            done = [(job, dict(row)) for job, row in zip(batch, rows) if row is not None]
            if done:
                runs.measured([row for _, row in done])
            for job, row in done:
                row.update(run=job["run"], seed=job["seed"], overrides=job["overrides"], values=job["values"])
                _append(csv_path, row)
                tally.add(row)
                failures += row["status"] != "completed"
            if done:
                bar.set_postfix(failed=failures)
                bar.update(len(done))
            for new in runs.submit():
                finished.add(new)
    finally:
        for close in closing:
            close()
        client.close()
        if cluster is not None:
            cluster.close()
    return tally


#: Seconds of runs a task aims at: tasks of several short runs (one Dask round trip for
#: many), yet few enough that a worker that dies loses little and the bar moves.
TASK_SECONDS = 2.0
#: The most runs in one task.
MAX_BATCH = 64


class _InFlight:
    """The runs of :func:`execute` in flight, at most one task per worker thread: a worker
    holds only the task it executes, so a worker that dies (killed) fails that task's runs
    only, none queued behind it. A task is a batch of runs (:func:`run_many`), sized from
    the rows' measured run time to take about :data:`TASK_SECONDS` (one run at first); when
    a batch's worker dies, the run it said it started last (:data:`STARTED`) fails as a
    crash and the batch's other runs are run again, each alone (every run, when no word
    arrived); a run that kills its worker alone fails (a deterministic kill is not
    repeated). A :class:`Bundle` is scattered to every worker once, and again when the
    workers that held it died (the runs that were waiting for it are submitted again, once)."""

    def __init__(self, client, scenario_path, jobs: Iterable[dict], time_limit: float | None):
        from collections import deque
        self.client, self.bundle, self.time_limit = client, scenario_path, time_limit
        self.jobs = iter(jobs)
        self.retry: deque[dict] = deque()         # jobs to run again, each alone
        self.futures: dict = {}                   # future -> its batch of jobs
        self.retried: set[int] = set()
        self.size = 1                             # runs per task
        self.shipped = client.scatter(scenario_path, broadcast=True) if isinstance(scenario_path, Bundle) else None

    def running(self, key) -> int | None:
        """The run of task ``key`` its worker last said it started (:data:`STARTED`), or
        None when no word of it arrived."""
        try:
            said = [msg["index"] for _, msg in self.client.get_events(STARTED) if msg.get("key") == str(key)]
        except Exception:  # noqa: BLE001 - no events: every run of the task runs again
            return None
        return max(said) if said else None

    def again(self, job: dict) -> bool:
        """Queue ``job`` once more (once only), alone, after its input was lost or its
        worker died; whether it was."""
        if job["run"] in self.retried:
            return False
        self.retried.add(job["run"])
        self.retry.append(job)
        return True

    def measured(self, rows: list[dict]) -> None:
        """Size the next tasks from the run time of these rows."""
        times = [r["wall_time"] for r in rows if isinstance(r.get("wall_time"), float) and r["wall_time"] > 0]
        if times:
            per = sum(times) / len(times)
            self.size = max(1, min(MAX_BATCH, int(TASK_SECONDS / per)))

    def submit(self) -> list:
        """Submit tasks up to the number of worker threads; the new futures."""
        new, slots = [], max(1, sum(self.client.nthreads().values()))
        while len(self.futures) < slots:
            batch = [self.retry.popleft()] if self.retry else list(itertools.islice(self.jobs, self.size))
            if not batch:
                break
            if self.shipped is not None and self.shipped.status != "finished":
                self.shipped = self.client.scatter(self.bundle, broadcast=True)
            fut = self.client.submit(run_many, self.shipped if self.shipped is not None else self.bundle,
                                     [job["overrides"] for job in batch], self.time_limit, pure=False,
                                     key=f"cladp-runs-{batch[0]['run']}-{time.time_ns()}")
            self.futures[fut] = batch
            new.append(fut)
        return new


def _ignore_ctrl_c_plugin():
    from distributed import WorkerPlugin

    class IgnoreCtrlC(WorkerPlugin):
        """Local workers ignore SIGINT: Ctrl-C reaches the whole process group, and the
        sweep's own process decides (it stops the sweep and closes the cluster), instead
        of every worker printing a ``KeyboardInterrupt`` traceback as it dies mid-run."""

        def setup(self, worker):
            import signal
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    return IgnoreCtrlC()


def _require_dask() -> None:
    import importlib.util
    if importlib.util.find_spec("distributed") is None:
        raise InputError("sweeps run on Dask, which is not installed: pip install 'cladp-verify[sweep]'", key="sweep")


def wilson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate ``k / n`` (95 % by default), from
    scipy's ``binomtest(k, n).proportion_ci(method="wilson")``; nan for no runs."""
    if n == 0:
        return (float("nan"), float("nan"))
    from scipy.stats import binomtest
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


class Tally:
    """What a sweep's summary needs of its rows, gathered one row at a time (a sweep of
    10^5 runs keeps no list of rows): the runs, those completed and those that passed every
    gate, each gate's passes, the failures' reasons, and the :data:`WORST` worst runs."""

    WORST = 10

    def __init__(self):
        self.runs = self.completed = self.passed = 0
        self.gates: dict[str, int] = {}
        self.reasons: dict[str, int] = {}
        self.worst: list[tuple] = []

    def add(self, row: dict) -> None:
        self.runs += 1
        completed = row["status"] == "completed"
        self.completed += completed
        self.passed += bool(row["passed"])
        for g, ok in (row.get("gates") or {}).items():
            self.gates[g] = self.gates.get(g, 0) + bool(ok)
        if not completed:
            self.reasons[row["reason"]] = self.reasons.get(row["reason"], 0) + 1
        self.worst.append((_rank(row), {k: row.get(k) for k in ("run", "status", "reason", "critic_error", "detail",
                                                               "overrides")}))
        if len(self.worst) > 10 * self.WORST:
            self._trim()

    def _trim(self) -> None:
        self.worst.sort(key=lambda w: w[0])
        del self.worst[self.WORST:]

    def summary(self, scenario_path: str, spec: dict) -> dict:
        """The sweep's summary (``sweep.json``): success rates with their Wilson intervals,
        failures by reason, and the worst runs with the command that re-runs each."""
        import shlex
        n = self.runs
        rates = {}
        for g in ["completed"] + sorted(g for g in self.gates if g != "completed") + ["all gates"]:
            k = self.completed if g == "completed" else self.passed if g == "all gates" else self.gates[g]
            lo, hi = wilson(k, n)          # a run that failed fails every gate (it has no verdict, counted as 0)
            rates[g] = {"passed": k, "runs": n, "rate": k / n if n else float("nan"), "ci95": [lo, hi]}
        self._trim()
        worst = [{"run": r["run"], "status": r["status"], "reason": r.get("reason"), "critic_error": r.get("critic_error"),
                  "detail": r.get("detail"), "command": shlex.join(["cladp-verify", "run", scenario_path,
                                                                     *[a for s in r["overrides"] for a in ("--set", s)]])}
                 for _, r in self.worst]
        return {"spec": spec, "runs": n, "failed": n - self.completed, "failure_reasons": dict(self.reasons),
                "success": rates, "worst": worst}


def _rank(row: dict) -> tuple:
    """Worst first: failed runs, then the largest final critic error (none, or not a
    number, counts as the largest), ties by run number."""
    err = row.get("critic_error")
    err = math.inf if err is None or not math.isfinite(err) else err
    return (row["status"] == "completed", -err, row.get("run", 0))


def summarize(rows: Iterable[dict], scenario_path: str, spec: dict) -> dict:
    """:meth:`Tally.summary` of ``rows``."""
    tally = Tally()
    for r in rows:
        tally.add(r)
    return tally.summary(scenario_path, spec)


class Interrupted(Exception):
    """Ctrl-C during a sweep; ``rows`` is the ``runs.csv`` that keeps the finished runs."""

    def __init__(self, rows: Path):
        super().__init__(str(rows))
        self.rows = rows


def _jobs(scenario_path: str, sets: list[str], vary: list[str], runs: int | None, seed: int | None):
    """The scenario, the variations' specs, the seeded jobs (a :class:`Plan`, drawn as it is
    iterated), and the run count and seed. Every drawn value is checked before anything
    runs: the jobs holding each key's extremes are loaded (:func:`_extremes`)."""
    from . import scenario
    scn = scenario.load(scenario_path, sets)
    sc = scn.config.sweep
    specs = dict(sc.vary)
    for item in vary:
        v = Variation.parse(item)
        specs[v.key] = item.split("=", 1)[1].strip()
    variations = [Variation.parse(f"{k}={v}") for k, v in specs.items()]
    runs = runs or sc.runs
    seed = sc.seed if seed is None else seed
    if runs < 1:
        raise InputError("--runs must be at least 1", key="--runs")
    for job in _extremes(planned(scn, variations, range(runs), seed)):
        scenario.load(scenario_path, sets + job["overrides"])
    return scn, specs, Plan(scn, tuple(variations), runs, seed, tuple(sets)), runs, seed


def _extremes(jobs: Iterable[dict]) -> list[dict]:
    """The jobs holding each override key's smallest and largest value (the first of equal
    smallest, the last of equal largest) and the first and last job, in one pass that keeps
    only those: validating these checks every drawn value against the schema's bounds."""
    low: dict[str, tuple[float, int, dict]] = {}
    high: dict[str, tuple[float, int, dict]] = {}
    first: tuple[int, dict] | None = None
    last: tuple[int, dict] | None = None
    for k, job in enumerate(jobs):
        first = first or (k, job)
        last = (k, job)
        for item in job["overrides"]:
            key, _, value = item.partition("=")
            try:
                nums = json.loads(value)
            except ValueError:
                continue
            for v in (nums if isinstance(nums, list) else [nums]):
                if isinstance(v, (int, float)):
                    v = float(v)
                    if key not in low or v < low[key][0]:
                        low[key] = (v, k, job)
                    if key not in high or v >= high[key][0]:
                        high[key] = (v, k, job)
    picked: dict[int, dict] = dict(e for e in (first, last) if e is not None)
    for _, k, job in [*low.values(), *high.values()]:
        picked[k] = job
    return [picked[k] for k in sorted(picked)]


def _previous(out: Path, spec: dict, resume: bool) -> tuple[Tally, set[int]]:
    """What an interrupted sweep in ``out`` kept (``--resume``), after checking that it is
    the same sweep: its rows in a :class:`Tally` and their run numbers; without
    ``--resume`` an old ``runs.csv`` is removed."""
    from .files import output_file, read_input
    for name in ("runs.csv", "sweep.json"):         # a FIFO or a folder here would hang or break the sweep
        output_file(out / name, "--out")
    tally, finished = Tally(), set[int]()
    if not resume:
        (out / "runs.csv").unlink(missing_ok=True)
        return tally, finished
    old = out / "sweep.json"
    if not old.exists():
        raise InputError("nothing to resume: no sweep.json", file=str(out), key="--resume")
    try:
        previous = json.loads(read_input(old, "--resume", "sweep.json"))["spec"]
    except (ValueError, TypeError, KeyError):
        raise InputError("nothing to resume: sweep.json is not a sweep's", file=str(old), key="--resume") from None
    if previous != spec:
        raise InputError("--resume needs the same scenario and FMU (content), toolkit version, runs, seed, "
                         "variations and --set as the interrupted sweep", file=str(old), key="--resume")
    for r in iter_rows(out / "runs.csv"):
        if r["run"] not in finished:
            finished.add(r["run"])
            tally.add(r)
    return tally, finished


def run(scenario_path: str, sets: list[str], vary: list[str], runs: int | None = None, seed: int | None = None,
        out: str | Path | None = None, resume: bool = False, workers: int | None = None,
        scheduler: str | None = None, time_limit: float | None = None, progress: bool = True):
    """Plan, run (or resume) and summarize a sweep into ``out`` (``runs.csv``,
    ``sweep.json``, ``sweep.html``); returns ``(scenario, out, summary)``. The jobs are
    drawn as workers take them and each row goes to ``runs.csv`` and a :class:`Tally`, so
    the sweep's memory does not grow with its runs; the page is drawn from ``runs.csv``."""
    import hashlib

    from .files import write_text
    from .overview import write_sweep_report
    _require_dask()                               # before anything is planned or written
    if scheduler is None:
        start_worker_server()                     # workers import while the sweep is planned
    scn, specs, jobs, runs, seed = _jobs(scenario_path, list(sets), vary, runs, seed)
    from .files import claim, mark
    from .pipeline import folder_name
    out = claim(out or Path("reports") / f"sweep_{folder_name(scn.name)}")     # new, empty or a sweep's: refused else
    from . import __version__
    from .files import read_input
    spec = {"scenario": str(scenario_path), "sha256": hashlib.sha256(read_input(scenario_path,
                                                                                what="scenario file")).hexdigest(),
            "fmu_sha256": plant_hash(scn), "toolkit_version": __version__,
            "runs": runs, "seed": seed, "vary": specs, "set": list(sets)}
    tally, finished = _previous(out, spec, resume)
    out.mkdir(parents=True, exist_ok=True)
    mark(out, "sweep")
    write_text(out / "sweep.json", json.dumps({"spec": spec}, indent=2))
    t0 = time.perf_counter()
    try:
        execute(Bundle.of(scn), (j for j in jobs if j["run"] not in finished), out, workers=workers,
                scheduler=scheduler, time_limit=time_limit or scn.config.sweep.time_limit, progress=progress,
                tally=tally, total=runs - len(finished))
    except KeyboardInterrupt:
        kept = sum(1 for _ in iter_rows(out / "runs.csv", quiet=True))
        write_text(out / "sweep.json", json.dumps({"spec": spec, "interrupted": True, "finished_runs": kept,
                                                   "runs": runs}, indent=2))
        raise Interrupted(out / "runs.csv") from None
    summary = tally.summary(str(scenario_path), spec)
    summary["wall_time"] = time.perf_counter() - t0
    write_text(out / "sweep.json", json.dumps(summary, indent=2, default=float))
    write_sweep_report(out, summary, Rows(out / "runs.csv"), list(scn.config.system.states))   # type: ignore[arg-type]
    return scn, out, summary
