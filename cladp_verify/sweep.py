"""Sweeps: many variations of one scenario on a Dask cluster, and their distribution.

A sweep is a seeded list of runs, each a set of ``--set`` overrides drawn from the
variation specs (distributions, lists, grids). Runs execute in Dask workers (a local
cluster of single-threaded processes by default, or ``--scheduler ADDRESS``). What a run
needs travels with it (:class:`Bundle`: the scenario's text, the FMU's bytes keyed by
content hash, the SSV files), scattered once to every worker and written once into its
cache, so workers on other machines need nothing but the installed toolkit. A worker that
dies (a native crash in the FMU) fails only its run: the scheduler is told not to retry
tasks whose worker died (``allowed-failures = 0``), so a deterministic crash is not
repeated. Rows are appended to ``runs.csv`` as runs finish, so an interrupted sweep keeps
them and ``--resume`` runs only the rest.
"""
from __future__ import annotations

import csv
import json
import math
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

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
    cfg = scn.config
    out = []
    info = None                                   # the FMU's parameters, read once for every run
    for i in range(runs):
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
        out.append({"run": i, "seed": seed, "overrides": sets, "values": values})
    return out


def _fmu_parameters(scn) -> dict:
    from .fmu.info import read_info
    from .fmu.system import refuse_system
    refuse_system(scn, "a sweep (it ships the plant's file to its workers)", ssp=True)
    if scn.system is not None:
        from .fmu.system import facts
        info = facts(scn.system).info
    else:
        info = read_info(scn.fmu_path, scn.fmu_path)
    return {p: info.variables[p].start for p in info.parameters}


@dataclass(frozen=True)
class Bundle:
    """What a worker needs for the runs of a sweep, shipped to it so that workers on other
    machines need nothing but the installed toolkit: the scenario's text, the FMU's bytes
    (keyed by content hash) and the SSV parameter files."""

    name: str
    scenario: bytes
    fmu_sha256: str
    fmu_name: str
    fmu: bytes
    parameter_files: tuple = ()          # (key, file name, bytes)

    @classmethod
    def of(cls, scn) -> Bundle:
        import io
        import zipfile

        from .files import read_input
        from .fmu.build import MAX_ARCHIVE, FMUError, checked_fmu, content_hash
        from .fmu.system import refuse_system
        refuse_system(scn, "a sweep (it ships the plant's file to its workers)", ssp=True)
        path = scn.fmu_path                # an FMU, or an SSP file with its components inside
        listed = checked_fmu(path)        # nothing but files in a folder; an archive within the limits
        if listed is not None:            # an unzipped FMU travels as an archive
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for f in listed:
                    z.write(f, f.relative_to(path.absolute()).as_posix())
            data, name = buf.getvalue(), path.name + ".fmu"
        else:
            data, name = read_input(path, what="FMU archive", limit=MAX_ARCHIVE, error=FMUError), path.name
        files = tuple((i, Path(f).name, read_input(scn.path.parent / f, f"plant.parameter_files.{i}",
                                                   "SSV parameter file"))
                      for i, f in enumerate(scn.config.plant.parameter_files))
        return cls(scn.path.name, read_input(scn.path, what="scenario file"), content_hash(path), name, data, files)

    def materialize(self) -> tuple[Path, list[str]]:
        """The scenario and its files on this worker (written once, in the worker's cache,
        under the FMU's content hash), and the overrides that point the scenario at them."""
        import hashlib
        import json as json_mod

        from .fmu.build import cache_root
        key = hashlib.sha256(self.scenario + self.fmu_sha256.encode()).hexdigest()[:24]
        folder = cache_root() / "bundles" / key
        scenario = folder / self.name
        if not scenario.exists():
            folder.mkdir(parents=True, exist_ok=True)
            fmu = folder / self.fmu_name
            if not fmu.exists():
                fmu.write_bytes(self.fmu)
            for _, name, data in self.parameter_files:
                (folder / name).write_bytes(data)
            tmp = folder / f".{self.name}.{time.time_ns()}"
            tmp.write_bytes(self.scenario)
            tmp.replace(scenario)
        plant = "plant.ssp" if self.fmu_name.endswith(".ssp") else "plant.fmu"
        sets = [f"{plant}={json_mod.dumps(str(folder / self.fmu_name))}"]
        if self.parameter_files:
            sets.append("plant.parameter_files=" + json_mod.dumps([str(folder / n) for _, n, _ in self.parameter_files]))
        return scenario, sets


def run_one(scenario_path, overrides: list[str], time_limit: float | None) -> dict:
    """One run of a sweep, in a worker: the same :func:`pipeline.run` as a plain ``run``
    (reference, verification, optimal-control reference, gates), as a row of plain values.
    ``scenario_path`` is a path, or a :class:`Bundle` that brings the files along.

    The run is supervised (:func:`supervisor.call`), as ``gate``'s are: it runs in a child
    process that is killed at ``time_limit`` (a hang inside the FMU's C code is stopped
    too) and whose crash fails this run only, never the worker or the runs queued on it."""
    from . import supervisor
    t0 = time.perf_counter()
    if isinstance(scenario_path, Bundle):
        scenario_path, sets = scenario_path.materialize()
        overrides = list(overrides) + sets
    _warm(scenario_path, overrides)
    outcome = supervisor.call(_row, (scenario_path, overrides), time_limit, interruptible=False)
    wall = time.perf_counter() - t0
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
        _shared_bounds().update(found)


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
    import io
    import sys

    from .files import read_input
    if not path.exists():
        return []
    with io.StringIO(read_input(path, "--resume", "runs.csv", limit=2 ** 30).decode("utf-8", "replace"),
                     newline="") as f:
        rows = []
        for line, r in enumerate(csv.DictReader(f), start=2):
            try:
                r["run"] = int(r["run"])
                r["gates"] = json.loads(r["gates"] or "{}")
                r["overrides"] = json.loads(r["overrides"] or "[]")
                r["values"] = json.loads(r.get("values") or "{}")
                r["passed"] = r["passed"] == "True"
                for k in ("critic_error", "parameter_error", "final_state_norm", "convergence_time", "wall_time"):
                    r[k] = float(r[k]) if r.get(k) not in (None, "", "None") else None
            except (TypeError, ValueError, KeyError):
                print(f"{path}:{line}: a damaged row (cut short by a kill?) is left out and its run done again",
                      file=sys.stderr)
                continue
            rows.append(r)
        return rows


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


def execute(scenario_path, jobs: list[dict], out: Path, workers: int | None = None,
            scheduler: str | None = None, time_limit: float | None = None, progress: bool = True) -> list[dict]:
    """Run ``jobs`` on Dask, appending each finished row to ``out/runs.csv``.
    ``scenario_path`` is a path or a :class:`Bundle`; a bundle is scattered to every worker
    once, so the FMU's bytes cross the wire once per worker, not once per run."""
    _require_dask()
    import dask
    from dask.distributed import Client, LocalCluster, as_completed
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker
    from tqdm import tqdm

    csv_path = out / "runs.csv"
    rows: list[dict] = []
    closing: list = []
    dask.config.set({"distributed.scheduler.allowed-failures": 0,
                     "distributed.worker.daemon": False})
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
        import sys

        from .text import raw_stream
        bar = tqdm(total=len(jobs), disable=not progress, unit="run", desc="sweep", file=raw_stream(sys.stderr))
        closing.append(bar.close)
        finished = as_completed(runs.submit())
        for fut in finished:
            job = runs.futures.pop(fut)
            try:
                row = fut.result()
            except KilledWorker:
                row = {"status": "failed", "reason": "crash", "passed": False,
                       "detail": "the worker process died while running this run (killed, or out of memory?)"}
            except FutureCancelledError as e:
                if runs.again(job):                # it never ran: its bundle was on a worker that died
                    row = None
                else:
                    row = {"status": "failed", "reason": "error", "passed": False, "detail": f"cancelled: {e}"}
            except Exception as e:  # noqa: BLE001 - recorded in the row, the sweep goes on
                row = {"status": "failed", "reason": "error", "passed": False, "detail": f"{type(e).__name__}: {e}"}
            if row is not None:
                row.update(run=job["run"], seed=job["seed"], overrides=job["overrides"], values=job["values"])
                _append(csv_path, row)
                rows.append(row)
                failures += row["status"] != "completed"
                bar.set_postfix(failed=failures)
                bar.update()
            for new in runs.submit():
                finished.add(new)
    finally:
        for close in closing:
            close()
        client.close()
        if cluster is not None:
            cluster.close()
    return rows


class _InFlight:
    """The runs of :func:`execute` in flight, at most one per worker thread: a worker holds
    only the run it executes, so a worker that dies (killed) fails that run only, none
    queued behind it. A :class:`Bundle` is scattered to every worker once, and again when
    the workers that held it died (the runs that were waiting for it are submitted again)."""

    def __init__(self, client, scenario_path, jobs: list[dict], time_limit: float | None):
        self.client, self.bundle, self.time_limit = client, scenario_path, time_limit
        self.queue: list[dict] = list(reversed(jobs))
        self.futures: dict = {}                   # future -> job
        self.retried: set[int] = set()
        self.shipped = client.scatter(scenario_path, broadcast=True) if isinstance(scenario_path, Bundle) else None

    def again(self, job: dict) -> bool:
        """Queue ``job`` once more (once only), after its input was lost; whether it was."""
        if job["run"] in self.retried:
            return False
        self.retried.add(job["run"])
        self.queue.append(job)
        return True

    def submit(self) -> list:
        """Submit queued jobs up to the number of worker threads; the new futures."""
        new, slots = [], max(1, sum(self.client.nthreads().values()))
        while len(self.futures) < slots and self.queue:
            if self.shipped is not None and self.shipped.status != "finished":
                self.shipped = self.client.scatter(self.bundle, broadcast=True)
            job = self.queue.pop()
            fut = self.client.submit(run_one, self.shipped if self.shipped is not None else self.bundle,
                                     job["overrides"], self.time_limit, pure=False,
                                     key=f"cladp-run-{job['run']}-{time.time_ns()}")
            self.futures[fut] = job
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


def summarize(rows: list[dict], scenario_path: str, spec: dict) -> dict:
    n = len(rows)
    names = sorted({g for r in rows for g in (r.get("gates") or {})})
    rates = {}
    names = [g for g in names if g != "completed"]
    for g in ["completed"] + names + ["all gates"]:
        if g == "completed":
            k = sum(1 for r in rows if r["status"] == "completed")
        elif g == "all gates":
            k = sum(1 for r in rows if r["passed"])
        else:          # a run that failed fails every gate
            k = sum(1 for r in rows if (r.get("gates") or {}).get(g))
        lo, hi = wilson(k, n)
        rates[g] = {"passed": k, "runs": n, "rate": k / n if n else float("nan"), "ci95": [lo, hi]}
    failed = [r for r in rows if r["status"] != "completed"]
    reasons: dict[str, int] = {}
    for r in failed:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1

    def rerun(r):
        import shlex
        return shlex.join(["cladp-verify", "run", scenario_path, *[a for s in r["overrides"] for a in ("--set", s)]])
    ranked = sorted(rows, key=lambda r: (r["status"] == "completed", -(r.get("critic_error") or math.inf)))
    worst = [{"run": r["run"], "status": r["status"], "reason": r.get("reason"), "critic_error": r.get("critic_error"),
              "detail": r.get("detail"), "command": rerun(r)} for r in ranked[:10]]
    return {"spec": spec, "runs": n, "failed": len(failed), "failure_reasons": reasons, "success": rates,
            "worst": worst}


class Interrupted(Exception):
    """Ctrl-C during a sweep; ``rows`` is the ``runs.csv`` that keeps the finished runs."""

    def __init__(self, rows: Path):
        super().__init__(str(rows))
        self.rows = rows


def _jobs(scenario_path: str, sets: list[str], vary: list[str], runs: int | None, seed: int | None):
    """The scenario, the variations' specs, the seeded jobs and the run count and seed."""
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
    jobs = plan(scn, variations, runs, seed)
    for job in _extremes(jobs):               # every key and every value's range, before anything runs
        scenario.load(scenario_path, sets + job["overrides"])
    for job in jobs:
        job["overrides"] = list(sets) + job["overrides"]
    return scn, specs, jobs, runs, seed


def _extremes(jobs: list[dict]) -> list[dict]:
    """The jobs holding each override key's smallest and largest value (and the first and
    last job): validating these checks every drawn value against the schema's bounds."""
    pick = {0, len(jobs) - 1}
    by_key: dict[str, list[tuple[float, int]]] = {}
    for k, job in enumerate(jobs):
        for item in job["overrides"]:
            key, _, value = item.partition("=")
            try:
                nums = json.loads(value)
            except ValueError:
                continue
            for v in (nums if isinstance(nums, list) else [nums]):
                if isinstance(v, (int, float)):
                    by_key.setdefault(key, []).append((float(v), k))
    for values in by_key.values():
        pick |= {min(values)[1], max(values)[1]}
    return [jobs[k] for k in sorted(pick) if 0 <= k < len(jobs)]


def _previous(out: Path, spec: dict, resume: bool) -> list[dict]:
    """The rows an interrupted sweep in ``out`` kept (``--resume``), after checking that it
    is the same sweep; without ``--resume`` an old ``runs.csv`` is removed."""
    from .files import output_file, read_input
    for name in ("runs.csv", "sweep.json"):         # a FIFO or a folder here would hang or break the sweep
        output_file(out / name, "--out")
    if not resume:
        (out / "runs.csv").unlink(missing_ok=True)
        return []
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
    return read_rows(out / "runs.csv")


def run(scenario_path: str, sets: list[str], vary: list[str], runs: int | None = None, seed: int | None = None,
        out: str | Path | None = None, resume: bool = False, workers: int | None = None,
        scheduler: str | None = None, time_limit: float | None = None, progress: bool = True):
    """Plan, run (or resume) and summarize a sweep into ``out`` (``runs.csv``,
    ``sweep.json``, ``sweep.html``); returns ``(scenario, out, summary)``."""
    import hashlib

    from .files import write_text
    from .overview import write_sweep_report
    _require_dask()                               # before anything is planned or written
    if scheduler is None:
        start_worker_server()                     # workers import while the sweep is planned
    scn, specs, jobs, runs, seed = _jobs(scenario_path, list(sets), vary, runs, seed)
    from .fmu.system import refuse_system
    refuse_system(scn, "a sweep (it ships the plant's file to its workers)", ssp=True)
    from .files import claim, mark
    from .pipeline import folder_name
    out = claim(out or Path("reports") / f"sweep_{folder_name(scn.name)}")     # new, empty or a sweep's: refused else
    from . import __version__
    from .files import read_input
    from .fmu.build import content_hash
    spec = {"scenario": str(scenario_path), "sha256": hashlib.sha256(read_input(scenario_path,
                                                                                what="scenario file")).hexdigest(),
            "fmu_sha256": content_hash(scn.fmu_path), "toolkit_version": __version__,
            "runs": runs, "seed": seed, "vary": specs, "set": list(sets)}
    done = _previous(out, spec, resume)
    out.mkdir(parents=True, exist_ok=True)
    mark(out, "sweep")
    write_text(out / "sweep.json", json.dumps({"spec": spec}, indent=2))
    finished = {r["run"] for r in done}
    t0 = time.perf_counter()
    try:
        rows = done + execute(Bundle.of(scn), [j for j in jobs if j["run"] not in finished], out,
                              workers=workers, scheduler=scheduler,
                              time_limit=time_limit or scn.config.sweep.time_limit, progress=progress)
    except KeyboardInterrupt:
        kept = len(read_rows(out / "runs.csv"))
        write_text(out / "sweep.json", json.dumps({"spec": spec, "interrupted": True, "finished_runs": kept,
                                                   "runs": runs}, indent=2))
        raise Interrupted(out / "runs.csv") from None
    rows.sort(key=lambda r: r["run"])
    summary = summarize(rows, str(scenario_path), spec)
    summary["wall_time"] = time.perf_counter() - t0
    write_text(out / "sweep.json", json.dumps(summary, indent=2, default=float))
    write_sweep_report(out, summary, rows, list(scn.config.system.states))
    return scn, out, summary
