"""Sweeps near the loop's speed, in bounded memory (issue 28), and sweeps of a plant given
as ``[[plant.components]]`` (issue 30): a worker's runs share one long-lived supervised
child (``supervisor.Server``), the plan is drawn lazily, rows stream to ``runs.csv`` and
the summary is gathered one row at a time. Oracles: the same runs alone (a plain
``cladp-verify run`` in its own process, or one child per run), hand-counted summaries,
and the list-based plan and extremes the lazy ones replace."""
from __future__ import annotations

import csv
import json
import os
import signal
import time

import numpy as np
import pytest
import tomli_w
from foreign import own
from shipped import FMUS, SCENARIOS
from systems import split_scenario

from cladp_verify import pipeline, scenario, supervisor, sweep
from cladp_verify.cli import main
from cladp_verify.records import to_json

FLAGSHIP = SCENARIOS / "paper_two_state.toml"
IMEX = ['plant.integrator="imex"']

# ---- the long-lived supervised child ------------------------------------------------------

_CALLS: list[int] = []


def _count(x):
    _CALLS.append(x)
    return os.getpid(), list(_CALLS)


def _crash():
    os.kill(os.getpid(), signal.SIGKILL)


def _hang():
    time.sleep(60)


def _fail():
    raise ValueError("bad value")


def test_a_server_keeps_its_child_between_calls_and_a_crash_or_hang_ends_only_that_call():
    server = supervisor.Server(max_calls=3)
    try:
        (pid, seen), (pid2, seen2) = server.call(_count, (1,)), server.call(_count, (2,))
        assert pid == pid2 != os.getpid() and seen == [1] and seen2 == [1, 2] and _CALLS == []   # the child's state
        died = server.call(_crash)
        assert isinstance(died, supervisor.Ended) and died.reason == "crash" and died.how == "signal 9"
        pid3, seen3 = server.call(_count, (3,))
        assert pid3 != pid and seen3 == [3]                 # a fresh child, forked from this process
        raised = server.call(_fail)
        assert isinstance(raised, supervisor.Raised) and str(raised.error) == "bad value"
        t0 = time.monotonic()
        hung = server.call(_hang, time_limit=0.5)
        assert isinstance(hung, supervisor.Ended) and hung.reason == "timeout" and time.monotonic() - t0 < 10
        pids = {server.call(_count, (k,))[0] for k in range(4)}
        assert len(pids) == 2 and server.started == 4       # max_calls=3: replaced after its third call
    finally:
        server.close()
    assert not server.alive()


# ---- a row in a batch is the run alone ----------------------------------------------------

def _verification(path, overrides):
    res = pipeline.run(scenario.load(path, overrides))
    return json.loads(json.dumps(to_json(res.verification))), [g.passed for g in res.gates]


def test_runs_batched_in_one_child_give_the_rows_and_verification_of_each_run_alone(tmp_path):
    """Three flagship `imex` runs of a seeded plan in one worker child, one after the
    other (the shared bounds, SymPy's caches, the loaded FMU and kernel carried over): each
    row's figures are those of a plain `cladp-verify run` of the same overrides in its
    own process, and each verification record, computed in that child after the other
    runs, is the standalone run's results.json record."""
    vary = ["x0=uniform(-2,2)", "plant.theta_scale=normal(1,0.1)", "gains.eta_c2=[0.5,1,5]"]
    _, _, jobs, _, _ = sweep._jobs(str(FLAGSHIP), IMEX, vary, 6, 11)
    jobs = [j for j in jobs][:3]
    rows = sweep.run_many(str(FLAGSHIP), [j["overrides"] for j in jobs], None)
    try:
        again = [sweep._server().call(_verification, (str(FLAGSHIP), j["overrides"])) for j in jobs]
    finally:
        sweep._server().close()
    completed = 0
    for k, (job, row, (record, gates)) in enumerate(zip(jobs, rows, again)):
        out = tmp_path / f"r{k}"
        code = main(["run", str(FLAGSHIP), *[a for s in job["overrides"] for a in ("--set", s)], "--out", str(out),
                     "-q"])
        alone = json.loads((out / "results.json").read_text())
        assert code == 0                                  # gate failures exit 1 only with --strict
        assert row["status"] == alone["status"] and row["passed"] == alone["passed"]
        assert row["gates"] == {g["name"]: g["passed"] for g in alone["gates"]} and gates == list(row["gates"].values())
        if alone["status"] != "completed":
            continue
        completed += 1
        W = np.asarray(alone["reference"]["critic_weights"])
        final = alone["final"]
        assert row["critic_error"] == float(np.max(np.abs(np.asarray(final["critic_weights"]) - W)))
        assert row["final_state_norm"] == float(np.linalg.norm(final["state"]))
        assert record == alone["verification"]
        assert record["region_of_attraction"]["certificate"]["certified"] is not None
    assert completed >= 2, [r["status"] for r in rows]


# ---- the plan, its extremes and the summary, one job and one row at a time ----------------

def test_the_lazy_plan_is_the_listed_plan_and_its_extremes_are_the_listed_ones():
    scn = scenario.load(FLAGSHIP)
    vs = [sweep.Variation.parse("x0=uniform(-2,2)"), sweep.Variation.parse("plant.theta_scale=normal(1,0.1)"),
          sweep.Variation.parse("gains.eta_c2=[0.5,1,5]")]
    listed = sweep.plan(scn, vs, 40, seed=5)
    lazy = sweep.Plan(scn, tuple(vs), 40, 5, ("duration=1",))
    assert len(lazy) == 40 and list(lazy) == [{**j, "overrides": ["duration=1", *j["overrides"]]} for j in listed]
    assert list(lazy) == list(lazy)                       # drawn anew, the same each time
    # the oracle: every numeric value of every key, smallest and largest, with the first and last job
    values: dict[str, list[tuple[float, int]]] = {}
    for k, job in enumerate(listed):
        for item in job["overrides"]:
            key, _, text = item.partition("=")
            nums = json.loads(text)
            for v in nums if isinstance(nums, list) else [nums]:
                values.setdefault(key, []).append((float(v), k))
    want = {0, 39} | {min(v)[1] for v in values.values()} | {max(v)[1] for v in values.values()}
    assert [j["run"] for j in sweep._extremes(iter(listed))] == sorted(want)


def _r(run, status="completed", passed=True, gates=None, err=None, reason=""):
    return {"run": run, "status": status, "passed": passed, "gates": gates or {}, "critic_error": err,
            "reason": reason, "detail": "", "overrides": [f"k={run}"]}


def test_the_tally_counts_what_a_hand_count_gives_and_ranks_the_worst_runs():
    rows = [_r(0, gates={"a": True, "b": True}, err=0.01),
            _r(1, passed=False, gates={"a": True, "b": False}, err=0.5),
            _r(2, status="failed", passed=False, gates={"a": False, "b": False}, reason="diverged"),
            _r(3, gates={"a": True, "b": True}, err=0.02),
            _r(4, status="failed", passed=False, reason="crash"),
            _r(5, status="failed", passed=False, gates={"a": False}, err=float("nan"), reason="diverged")]
    rows += [_r(6 + k, gates={"a": True, "b": True}, err=1e-3 * k) for k in range(20)]
    s = sweep.summarize(rows, "s.toml", {"x": 1})
    assert s["runs"] == 26 and s["failed"] == 3 and s["failure_reasons"] == {"diverged": 2, "crash": 1}
    assert {g: r["passed"] for g, r in s["success"].items()} == {"completed": 23, "a": 23, "b": 22, "all gates": 22}
    assert list(s["success"]) == ["completed", "a", "b", "all gates"]
    lo, hi = sweep.wilson(23, 26)
    assert s["success"]["a"]["ci95"] == [lo, hi] and s["success"]["a"]["rate"] == 23 / 26
    # failed runs first (no critic error, or nan, counts as the largest; ties by run), then the largest errors
    assert [w["run"] for w in s["worst"]] == [2, 4, 5, 1, 3, 25, 24, 23, 22, 21]
    assert s["worst"][0]["command"] == "cladp-verify run s.toml --set k=2"
    assert sweep.summarize(reversed(rows), "s.toml", {"x": 1}) == s     # the order rows come in does not matter


def test_a_sweep_of_short_runs_streams_every_row_once_in_batches(tmp_path):
    """40 runs of 0.1 s on 2 workers (tasks of several runs once the first rows are
    timed): every run has one row, and the summary written is the one a list-based
    summary of runs.csv's rows gives."""
    out = tmp_path / "s"
    assert main(["sweep", str(FLAGSHIP), "--runs", "40", "--vary", "x0=uniform(-1,1)", "--set", "duration=0.1",
                 "--workers", "2", "--out", str(out), "--no-progress", "-q"]) == 0
    rows = sweep.read_rows(out / "runs.csv")
    assert sorted(r["run"] for r in rows) == list(range(40))
    assert {r["status"] for r in rows} <= {"completed", "failed"} and all(r["wall_time"] > 0 for r in rows)
    summary = json.loads((out / "sweep.json").read_text())
    want = sweep.summarize(rows, str(FLAGSHIP), summary["spec"])
    assert {k: summary[k] for k in want} == json.loads(json.dumps(want))
    assert (out / "sweep.html").exists()


# ---- a plant given as [[plant.components]] ------------------------------------------------

def test_a_sweep_ships_every_component_of_a_plant_given_in_the_scenario(tmp_path):
    """The flagship's plant split into two FMUs given as [[plant.components]] (paths
    relative to the scenario): the sweep's worker gets both components' bytes and runs the
    system; each row is the plain run of the same overrides."""
    import tomllib
    base = tomllib.loads(FLAGSHIP.read_text())
    base["plant"]["fmu"] = str(FMUS / "two_state.fmu")
    project = tmp_path / "project"
    (project / "parts").mkdir(parents=True)
    a, b = own("two_state_x1", project / "parts"), own("two_state_x2", project / "parts")
    data = split_scenario(base, a.relative_to(project), b.relative_to(project), x0=[-1.0, -1.0])
    path = project / "split.toml"
    path.write_text(tomli_w.dumps(data))
    out = tmp_path / "sw"
    assert main(["sweep", str(path), "--runs", "2", "--vary", "x0=[-1, 0.5]", "--set", "duration=2",
                 "--workers", "1", "--out", str(out), "--no-progress", "-q"]) == 0
    rows = {int(r["run"]): r for r in csv.DictReader((out / "runs.csv").open())}
    assert sorted(rows) == [0, 1] and json.loads(rows[1]["values"])["x0"] == [0.5, 0.5]
    assert rows[0]["status"] == "completed", rows[0]["detail"]
    for r in rows.values():                               # (from x0 = [0.5, 0.5] the flagship's estimates diverge)
        alone = pipeline.run(scenario.load(path, json.loads(r["overrides"])))
        assert r["status"] == alone.status and r["detail"] == (alone.failure.message if alone.failure else "")
        W = alone.reference.critic_weights
        assert float(r["critic_error"]) == float(np.max(np.abs(alone.final.critic_weights - W)))
        assert float(r["final_state_norm"]) == float(np.linalg.norm(alone.final.state))
    spec = json.loads((out / "sweep.json").read_text())["spec"]
    assert spec["fmu_sha256"] == sweep.plant_hash(scenario.load(path))
    # a component's archive changed (a file added): another plant, so --resume would refuse the old sweep
    import zipfile
    members = {i.filename: zipfile.ZipFile(a).read(i) for i in zipfile.ZipFile(a).infolist()}
    with zipfile.ZipFile(a, "w") as z:
        for name, blob in {**members, "documentation/note.txt": b"changed"}.items():
            z.writestr(name, blob)
    assert scenario.load(path).system is not None and sweep.plant_hash(scenario.load(path)) != spec["fmu_sha256"]


@pytest.mark.parametrize("n", [1, 3])
def test_bundle_materializes_components_as_overrides_that_load(tmp_path, n):
    """A bundle's components land in the worker's cache and its overrides point the
    scenario at them (a path is as TOML writes it, so any folder name loads)."""
    import tomllib
    base = tomllib.loads(FLAGSHIP.read_text())
    base["plant"]["fmu"] = str(FMUS / "two_state.fmu")
    a, b = own("two_state_x1", tmp_path), own("two_state_x2", tmp_path)
    path = tmp_path / "split.toml"
    path.write_text(tomli_w.dumps(split_scenario(base, a, b)))
    bundle = sweep.Bundle.of(scenario.load(path))
    assert [c for c, _, _ in bundle.plant] == ["a", "b"] and bundle.plant[0][2] == a.read_bytes()
    for _ in range(n):                                     # written once, found again
        where, sets = bundle.materialize()
    scn = scenario.load(where, sets)
    assert [p.read_bytes() for p in scn.system.components.values()] == [a.read_bytes(), b.read_bytes()]
    assert all(str(where.parent) in str(p) for p in scn.system.components.values())


# ---- a run that kills its worker ----------------------------------------------------------

def test_a_run_that_kills_its_worker_fails_alone_and_the_rest_of_its_batch_completes(make_fmu, tmp_path):
    """An FMU that kills the Dask worker its run's child was forked from (as an out-of-memory
    kill would): the batch that held it is lost with the worker, its runs are run again
    each alone, and only the killing runs fail (a deterministic kill is not repeated more
    than once alone); every run has one row."""
    fmu = make_fmu("two_state", "kills_its_worker", '''
#include <signal.h>
#include <unistd.h>
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    const double g = cos(2.0 * x[X_x1]) + 2.0;
    if (p[P_theta1] > 0.0 && t > 0.05) kill(getppid(), SIGKILL);    /* the worker, not the run's child */
    dx[X_x1] = p[P_theta1] * x[X_x1] + p[P_theta2] * x[X_x2];
    dx[X_x2] = p[P_theta3] * x[X_x1] + p[P_theta4] * x[X_x2] * (1.0 - g * g) + g * u[U_u];
    return 0;
}
''')
    text = (SCENARIOS / "paper_two_state_published_code.toml").read_text()
    path = tmp_path / "killer.toml"
    path.write_text(text.replace('fmu = "../fmus/two_state.fmu"', f'fmu = "{fmu}"'))
    out = tmp_path / "sweep"
    assert main(["sweep", str(path), "--runs", "6", "--vary", "plant.parameters.theta1=[-1, -1, 0.5]",
                 "--set", "duration=0.3", "--workers", "2", "--out", str(out), "--no-progress", "-q"]) == 0
    rows = {int(r["run"]): r for r in csv.DictReader((out / "runs.csv").open())}
    assert sorted(rows) == list(range(6))
    for k, r in rows.items():
        if k % 3 == 2:
            assert r["status"] == "failed" and r["reason"] == "crash" and "worker process died" in r["detail"], r
        else:
            assert r["status"] == "completed", r["detail"]


def _second_run_hangs(n: int) -> int:
    """A task of ``n`` runs whose second one hangs (the worker is killed during it)."""
    started = sweep._start_reporter()
    for i in range(n):
        started(i)
        if i == 1:
            time.sleep(600)
    return n


def test_when_a_worker_dies_the_run_it_was_running_is_the_one_that_failed():
    """A batched task says on a Dask event topic which of its runs it starts; when its worker
    is killed during run 1 of 3, the sweep knows run 1 was running (it fails, as a crash),
    so runs 0 and 2 are run again alone instead of every run of the task, run 1 included,
    which would hang again (a kill in CI found the sweep hung on its re-run)."""
    import dask
    from dask.distributed import Client, LocalCluster
    from distributed.scheduler import KilledWorker
    dask.config.set({"distributed.scheduler.allowed-failures": 0})
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                      silence_logs=40) as cluster, Client(cluster) as client:
        flight = sweep._InFlight(client, "unused", iter(()), None)
        fut = client.submit(_second_run_hangs, 3, pure=False)
        deadline = time.monotonic() + 60
        while flight.running(fut.key) != 1:
            assert time.monotonic() < deadline, "no word of run 1 starting"
            time.sleep(0.05)
        (pid,) = client.run(os.getpid).values()
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(KilledWorker):
            fut.result(timeout=60)
        assert flight.running(fut.key) == 1
        assert flight.running("another task") is None
