"""Sweeps on Dask (issue: sweeps at scale)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from shipped import FMUS, SCENARIOS

from cladp_verify import scenario, sweep
from cladp_verify.cli import main
from cladp_verify.errors import InputError
from cladp_verify.report import page_figures


def test_variation_specs():
    rng = np.random.default_rng(0)
    u = sweep.Variation.parse("x0=uniform(-2, 2)")
    assert u.kind == "uniform" and all(-2 <= v <= 2 for v in u.draw(rng, 0, size=100))
    assert sweep.Variation.parse("gains.eta_c2=[0.5,1,5]").args == (0.5, 1.0, 5.0)
    assert sweep.Variation.parse("gains.eta_c2=grid(1,3,3)").args == (1.0, 2.0, 3.0)
    assert [sweep.Variation.parse("k=[1,2]").draw(rng, i) for i in range(4)] == [1, 2, 1, 2]
    for bad in ("x0", "x0=uniform(2,1)", "x0=normal(0,-1)", "x0=poisson(1)", "k=[a,b]", "k=__import__('os')"):
        with pytest.raises(InputError):
            sweep.Variation.parse(bad)


def test_wilson_interval_hand_computed():
    lo, hi = sweep.wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    assert sweep.wilson(0, 20)[0] == pytest.approx(0.0, abs=1e-12)


def test_plan_is_seeded_and_scales_the_true_plant():
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    vs = [sweep.Variation.parse("x0=uniform(-2,2)"), sweep.Variation.parse("plant.theta_scale=normal(1,0.1)")]
    a, b = sweep.plan(scn, vs, 5, seed=3), sweep.plan(scn, vs, 5, seed=3)
    assert a == b and sweep.plan(scn, vs, 5, seed=4) != a
    sets = dict(s.split("=", 1) for s in a[0]["overrides"])
    scale = a[0]["values"]["theta_scale"]
    assert float(sets["plant.parameters.theta1"]) == pytest.approx(-1.0 * scale[0])
    assert json.loads(sets["reference.theta"])[3] == pytest.approx(-0.5 * scale[3])


def test_bad_vary_key_is_exit_2(capsys, tmp_path):
    code = main(["sweep", str(SCENARIOS / "paper_two_state.toml"), "--runs", "2", "--vary", "gains.eta_c9=[1,2]",
                 "--out", str(tmp_path / "s"), "--no-progress"])
    assert code == 2 and "eta_c9" in capsys.readouterr().err
    assert not (tmp_path / "s" / "runs.csv").exists()


def test_a_worker_keeps_the_shared_bounds_its_runs_computed_and_the_rows_do_not_change():
    """Issue 28: each sweep run is a forked child, so the bounds that depend only on the
    model and chi (bounds._MEMO) died with it and every run computed them again. The
    child now sends them back with its row and the worker keeps them for its next
    children. Oracle: the same two runs with the worker's memo cleared before each give
    the same rows (wall times aside)."""
    from cladp_verify import bounds
    path = SCENARIOS / "paper_two_state.toml"
    sets = [['plant.integrator="imex"', "plant.x0=[1.2, -0.7]"], ['plant.integrator="imex"', "plant.x0=[-0.4, 1.1]"]]
    saved = dict(bounds._MEMO)
    try:
        bounds._MEMO.clear()
        kept = [sweep.run_one(str(path), s, None) for s in sets]
        held = dict(bounds._MEMO)
        fresh = []
        for s in sets:
            bounds._MEMO.clear()
            fresh.append(sweep.run_one(str(path), s, None))
    finally:
        bounds._MEMO.clear()
        bounds._MEMO.update(saved)
    assert held and all(name in {k[0] for k in held} for name in ("L_Y", "sup_dsigma")), sorted({k[0] for k in held})
    for a, b in zip(kept, fresh):
        assert a["status"] == "completed" and "shared_bounds" not in a
        a.pop("wall_time"), b.pop("wall_time")
        assert a == b


def test_a_run_whose_reference_fails_is_a_failed_row(tmp_path):
    # the reference cannot fit x1^(4/3) (not finite for x1 < 0): the run fails before its first step and
    # the row says why, with no critic or parameter error (there is no reference to compare with)
    text = (SCENARIOS / "paper_two_state.toml").read_text().replace(
        'fmu = "../fmus/two_state.fmu"', f'fmu = "{FMUS / "two_state.fmu"}"').replace(
        'basis = ["x1^2", "x1*x2", "x2^2"]', 'basis = ["x1^2", "x1*x2", "x1^(4/3)"]')
    path = tmp_path / "s.toml"
    path.write_text(text)
    with np.errstate(invalid="ignore"):
        row = sweep.run_one(path, ["duration=0.5"], None)
    assert row["status"] == "failed" and row["reason"] == "numerical" and not row["passed"]
    assert "x1**(4/3)" in row["detail"] and np.isnan(row["critic_error"]) and row["parameter_error"] is None
    assert row["convergence_time"] is None and not any(row["gates"].values())


def _crasher(make_fmu, tmp_path) -> Path:
    fmu = make_fmu("two_state", "sometimes_crashes", '''
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    const double g = cos(2.0 * x[X_x1]) + 2.0;
    if (p[P_theta1] > 0.0 && t > 0.05) abort();      /* a native crash, deterministic per run */
    dx[X_x1] = p[P_theta1] * x[X_x1] + p[P_theta2] * x[X_x2];
    dx[X_x2] = p[P_theta3] * x[X_x1] + p[P_theta4] * x[X_x2] * (1.0 - g * g) + g * u[U_u];
    return 0;
}
''')
    text = (SCENARIOS / "paper_two_state_published_code.toml").read_text()
    text = text.replace('fmu = "../fmus/two_state.fmu"', f'fmu = "{fmu}"')
    path = tmp_path / "crashy.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_crashing_runs_fail_with_a_reason_and_the_others_complete(make_fmu, tmp_path):
    path = _crasher(make_fmu, tmp_path)
    out = tmp_path / "sweep"
    code = main(["sweep", str(path), "--runs", "6", "--vary", "plant.parameters.theta1=[-1, 0.5]",
                 "--set", "duration=0.5", "--workers", "2", "--out", str(out), "--no-progress"])
    assert code == 0
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert sorted(int(r["run"]) for r in rows) == list(range(6))
    for r in rows:
        crashed = "theta1=0.5" in r["overrides"]
        if crashed:
            assert r["status"] == "failed" and r["reason"] == "crash" and "died" in r["detail"]
        else:
            assert r["status"] == "completed", r
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["failed"] == 3 and summary["failure_reasons"] == {"crash": 3}
    assert any("cladp-verify run" in w["command"] and "theta1=0.5" in w["command"] for w in summary["worst"])
    assert (out / "sweep.html").exists()


@pytest.mark.slow
def test_resume_runs_only_what_is_missing(tmp_path):
    out = tmp_path / "s"
    args = ["sweep", str(SCENARIOS / "paper_two_state_published_code.toml"), "--runs", "4", "--vary", "x0=uniform(-1.5,1.5)",
            "--set", "duration=0.3", "--workers", "2", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    rows = list(csv.DictReader((out / "runs.csv").open()))
    keep = [r for r in rows if int(r["run"]) in (0, 2)]
    with (out / "runs.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=rows[0].keys())
        w.writeheader()
        w.writerows(keep)
    assert main(args + ["--resume"]) == 0
    again = list(csv.DictReader((out / "runs.csv").open()))
    assert sorted(int(r["run"]) for r in again) == [0, 1, 2, 3]
    by_run = {int(r["run"]): r for r in again}
    for r in keep:
        assert by_run[int(r["run"])]["critic_error"] == r["critic_error"]
    # same draws as the first sweep for the re-run rows
    first = {int(r["run"]): r for r in rows}
    assert by_run[1]["overrides"] == first[1]["overrides"] and by_run[1]["critic_error"] == first[1]["critic_error"]
    figs = {f["id"]: f for f in page_figures((out / "sweep.html").read_text())}
    outcome = figs["outcome_by_x0"]["layout"]                                           # the x0 map, axes by state name
    assert outcome["title"]["text"] == "Outcome by initial state" and outcome["xaxis"]["title"]["text"] == "initial x1"
    bad = args[:]
    bad[bad.index("4")] = "5"
    assert main(bad + ["--resume"]) == 2


@pytest.mark.slow
def test_a_sweep_on_a_separately_started_cluster_needs_no_shared_files(tmp_path):
    """A `dask scheduler` and a `dask worker` started as separate processes, the worker in
    a working directory that holds none of the scenario's files and with a cache of its
    own: the scenario (given by a relative path) and the FMU's bytes are shipped to it, and
    every run completes."""
    import os
    import shutil
    import socket
    import subprocess
    import sys
    import time as _time
    project, elsewhere = tmp_path / "project", tmp_path / "elsewhere"
    (project / "fmus").mkdir(parents=True)
    elsewhere.mkdir()
    shutil.copy(SCENARIOS.parent / "fmus" / "two_state.fmu", project / "fmus" / "plant.fmu")
    text = (SCENARIOS / "paper_two_state.toml").read_text().replace('fmu = "../fmus/two_state.fmu"',
                                                                     'fmu = "fmus/plant.fmu"')
    (project / "s.toml").write_text(text)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bindir = Path(sys.executable).parent
    env = {**os.environ, "CLADP_VERIFY_CACHE": str(tmp_path / "worker-cache")}
    sched = subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], cwd=elsewhere, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        _time.sleep(3)
        worker = subprocess.Popen([str(bindir / "dask"), "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1",
                                   "--nworkers", "1", "--no-dashboard"], cwd=elsewhere, env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _time.sleep(4)
        old = os.getcwd()
        os.chdir(project)
        try:
            code = main(["sweep", "s.toml", "--runs", "3", "--vary", "x0=uniform(-1,1)", "--set", "duration=0.3",
                         "--set", "plant.integrator=\"imex\"",
                         "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "sw"), "--no-progress"])
        finally:
            os.chdir(old)
        assert code == 0
        rows = list(csv.DictReader((tmp_path / "sw" / "runs.csv").open()))
        assert len(rows) == 3 and all(r["status"] == "completed" for r in rows), [r["detail"] for r in rows]
        shipped = list((tmp_path / "worker-cache" / "bundles").rglob("plant.fmu"))
        assert len(shipped) == 1                          # the worker ran the FMU bytes it was sent
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                p.wait(timeout=30)
