"""Hostile and careless input, failing FMUs (issue: reliability under hostile input and
failing FMUs). Every case asserts the exit code, a one-line message naming the file and
key, and that nothing outside the output folder changed."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from shipped import FMUS, SCENARIOS

from cladp_verify.cli import main

BASE = (SCENARIOS / "paper_two_state.toml").read_text().replace(
    'fmu = "../fmus/two_state.fmu"', f'fmu = "{FMUS / "two_state.fmu"}"')
DEF = 'definitions = { c = "cos(2*x1) + 2" }'


def sub(old: str, new: str):
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)
    return edit


def tree(root: Path) -> dict:
    """Every file under ``root`` with its size and mtime, except the output folder."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*")
            if p.is_file() and p.relative_to(root).parts[0] not in ("out", "reports")}


# (id, edit of the flagship text, --set overrides, key in the message, words in the message)
CASES = [
    ("constant-growth", sub(DEF, 'definitions = { c = "((((2**64)**64)**64)**64)**64 * 0 + cos(2*x1) + 2" }'), [],
     "system.definitions.c", "larger than 1e300"),
    ("constant-product-growth", sub(DEF, 'definitions = { c = "1e308*1e308*x1 + 2" }'), [],
     "system.definitions.c", "larger than 1e300"),
    ("inf-constant", sub(DEF, 'definitions = { c = "1e999*x1 + 2" }'), [], "system.definitions.c", "not a finite double"),
    ("division-by-zero-constant", sub(DEF, 'definitions = { c = "x1**(1/0) + 2" }'), [], "system.definitions.c",
     "not finite"),
    ("duration-inf", None, ["duration=inf"], "duration", "finite number"),
    ("duration-nan", None, ["duration=nan"], "duration", "finite number"),
    ("Q-inf", sub("Q = [[1, 0], [0, 1]]", "Q = [[inf, 0], [0, 1]]"), [], "system.Q", "finite number"),
    ("R-denormal", sub("R = [[1]]", "R = [[1e-320]]"), [], "system.R", "badly conditioned"),
    ("eta-c1-inf", None, ["gains.eta_c1=inf"], "gains.eta_c1", "finite number"),
    ("k-theta-nan", None, ["gains.k_theta=nan"], "gains.k_theta", "finite number"),
    ("Gamma0-nan", None, ["gains.Gamma0=nan"], "gains.Gamma0", "finite number"),
    ("x0-nan", None, ["plant.x0=[nan, 0]"], "plant.x0.0", "finite number"),
    ("Wc-inf", None, ["initial.Wc=[inf, 0, 1]"], "initial.Wc.0", "finite number"),
    ("theta-ref-inf", None, ["reference.theta=[inf, 1, -0.5, -0.5]"], "reference.theta.0", "finite number"),
    ("parameter-nan", None, ["plant.parameters.theta1=nan"], "plant.parameters.theta1", "finite number"),
    ("radius-inf", None, ["verification.radius=inf"], "verification.radius", "finite number"),
    ("probing-inf", None, ["probing.amplitudes=[inf]", "probing.frequencies=[1.0]"], "probing.amplitudes.0",
     "finite number"),
    ("dt-longer-than-duration", None, ["dt=20"], "dt", "no step"),
    ("too-many-steps", None, ["duration=1e9"], "duration", "more than the limit"),
    ("too-many-points", None, ["extrapolation.per_axis=100000"], "extrapolation.per_axis", "more than the limit"),
    ("too-many-box-points", None, ['extrapolation.kind="box"', "extrapolation.count=1000000"],
     "extrapolation.count", "more than the limit"),
    ("history-huge", None, ["history.size=1000000000"], "history.size", "less than or equal"),
    ("optimal-mesh-tiny", None, ["optimal_control.enabled=true", "optimal_control.initial_states=[[1, 0]]",
                                 "optimal_control.mesh=1e-7"], "optimal_control.mesh", "more than the limit"),
    ("per-axis-wrong-length", None, ["extrapolation.per_axis=[5, 5, 5]"], "extrapolation.per_axis",
     "expected 2 values"),
    ("sweep-time-limit-negative", None, ["sweep.time_limit=-5"], "sweep.time_limit", "greater than 0"),
    ("fmu-dev-zero", sub(f'fmu = "{FMUS / "two_state.fmu"}"', 'fmu = "/dev/zero"'), [], "plant.fmu",
     "neither a regular file nor a folder"),
    ("gate-tol-inf", None, ["gates.0.tol=inf"], "gates.0.tol", "finite number"),
    ("within-nan", None, ["gates.0.within=nan"], "gates.0.within", "finite number"),
    ("divergence-limit-inf", None, ["plant.divergence_limit=inf"], "plant.divergence_limit", "finite number"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_hostile_scenarios_are_refused_at_load(case, tmp_path, capsys, monkeypatch):
    name, edit, sets, key, words = case
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "scenario.toml"
    path.write_text(edit(BASE) if edit else BASE)
    before = tree(tmp_path)
    started = time.perf_counter()
    code = main(["run", str(path), "--out", str(tmp_path / "out"), *[a for s in sets for a in ("--set", s)]])
    err = capsys.readouterr().err.strip()
    assert time.perf_counter() - started < 30                 # refused quickly, nothing ran
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("cladp-verify: error: ") and str(path) in err
    if key:
        assert f"[{key}" in err, err                            # the key, or an element of it
    assert words in err, err
    assert not (tmp_path / "out").exists() and tree(tmp_path) == before


def test_a_fifo_as_fmu_is_refused_without_hanging(tmp_path, capsys):
    fifo = tmp_path / "plant.fmu"
    os.mkfifo(fifo)
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{fifo}"'))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "neither a regular file nor a folder" in capsys.readouterr().err


def test_an_fmu_archive_with_too_many_entries_is_refused_before_extraction(tmp_path, capsys):
    bomb = tmp_path / "many.fmu"
    with zipfile.ZipFile(bomb, "w") as z:
        for k in range(20001):
            z.writestr(f"resources/f{k}", b"")
    assert main(["fmu", "inspect", str(bomb)]) == 2
    err = capsys.readouterr().err
    assert "more than the limit of 20000" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("args, key", [
    (["--time-limit", "-5"], "--time-limit"), (["--workers", "-1"], "--workers"), (["--runs", "0"], "--runs"),
    (["--min-success", "2"], "--min-success")])
def test_bad_sweep_options_are_exit_2_before_anything_runs(args, key, tmp_path, capsys):
    code = main(["sweep", str(SCENARIOS / "paper_two_state.toml"), "--out", str(tmp_path / "s"), *args])
    err = capsys.readouterr().err
    assert code == 2 and key in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()


def test_run_time_limit_must_be_positive(tmp_path, capsys):
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--time-limit", "-5", "--out", str(tmp_path / "o")]) == 2
    assert "[--time-limit]" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["/abs/path", "../../escape", "javascript:alert(document.domain)//",
                                  "a\nb|<script>x</script>"])
@pytest.mark.slow
def test_scenario_names_never_choose_a_path(name, tmp_path, monkeypatch):
    """The name becomes one sanitized folder under --out-root; links and summaries escape it."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace('name = "paper_two_state"', f"name = {json.dumps(name)}"))
    before = {p for p in Path("/").glob("abs*")} | {p for p in tmp_path.parent.glob("*")}
    main(["gate", str(path), "--set", "duration=0.2", "--out-root", str(tmp_path / "reports"), "-q"])
    folders = [p for p in (tmp_path / "reports").iterdir() if p.is_dir()]
    assert len(folders) == 1 and folders[0].parent == tmp_path / "reports"
    assert ({p for p in Path("/").glob("abs*")} | {p for p in tmp_path.parent.glob("*")}) == before
    index = (tmp_path / "reports" / "index.html").read_text()
    assert 'href="javascript:' not in index and "<script>x</script>" not in index
    md = (tmp_path / "reports" / "summary.md").read_text()
    assert len(md.strip().splitlines()) == 3 and "<script>" not in md


def test_names_that_collide_in_one_gate_are_an_error_before_anything_runs(tmp_path, capsys):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(BASE.replace('name = "paper_two_state"', 'name = "same name"'))
    b.write_text(BASE.replace('name = "paper_two_state"', 'name = "same/name"'))
    assert main(["gate", str(a), str(b), "--out-root", str(tmp_path / "r")]) == 2
    assert "same folder" in capsys.readouterr().err and not (tmp_path / "r").exists()


def test_out_that_is_a_file_fails_before_the_run(tmp_path, capsys):
    out = tmp_path / "file"
    out.write_text("keep me")
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out)]) == 2
    assert "existing file" in capsys.readouterr().err and out.read_text() == "keep me"


def test_report_on_a_truncated_results_json_is_exit_2(tmp_path, capsys):
    out = tmp_path / "r"
    main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=0.2", "--out", str(out), "-q"])
    text = (out / "results.json").read_text()
    (out / "results.json").write_text(text[: len(text) // 2])
    capsys.readouterr()
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "results.json cannot be read" in err and len(err.strip().splitlines()) == 1


def test_fmu_build_into_an_unwritable_folder_is_exit_2(tmp_path, capsys):
    assert main(["fmu", "build", str(FMUS / "two_state.fmu"), "-o", str(tmp_path / "missing" / "x.fmu")]) == 2
    assert "cannot write the FMU" in capsys.readouterr().err


def test_rerun_with_another_series_format_leaves_no_stale_series(tmp_path):
    out = tmp_path / "r"
    args = ["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=0.2", "--out", str(out), "-q"]
    main(args)
    assert (out / "timeseries.npz").exists()
    main(args + ["--format", "csv"])
    assert (out / "timeseries.csv").exists() and not (out / "timeseries.npz").exists()
    assert out.stat().st_mode & 0o755 == 0o755                 # an ordinary folder, readable by others
    assert not list(tmp_path.glob(".r.*"))                   # no temporary folders left


@pytest.mark.parametrize("expr, x0", [("x2*sin(x1)/x1", "[0.0, 1.0]"), ("x1^(4/3)", "[-1.0, 1.0]")])
def test_expressions_that_fail_at_run_time_are_a_failed_run_naming_time_and_point(expr, x0, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace('basis = ["x1^2", "x1*x2", "x2^2"]', f'basis = ["x1^2", "x1*x2", "{expr}"]'))
    out = tmp_path / "o"
    code = main(["run", str(path), "--set", f"plant.x0={x0}", "--set", "duration=0.5", "--out", str(out), "-q"])
    assert code == 1
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "failed" and res["failure"]["reason"] == "numerical"
    message = res["failure"]["message"]
    assert "t = " in message and "x = [" in message and expr.split("^")[0].split("*")[-1][:3] in message, message


def _exiting_fmu(make_fmu, name: str, body: str):
    return make_fmu("two_state", name, body)


@pytest.mark.slow
def test_an_fmu_that_exits_the_process_is_a_failed_run_and_gate_goes_on(make_fmu, tmp_path):
    """exit(0) at t = 0.2 inside the FMU: the gate records a crash for that scenario, runs
    the next one, writes JUnit and the index, and exits 1; it never reads as a pass."""
    fmu = _exiting_fmu(make_fmu, "exits", """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    double c = cos(2 * x[X_x1]) + 2;
    if (t > 0.2) exit(0);
    dx[X_x1] = p[P_theta1] * x[X_x1] + p[P_theta2] * x[X_x2];
    dx[X_x2] = p[P_theta3] * x[X_x1] + p[P_theta4] * x[X_x2] * (1 - c * c) + c * u[U_u];
    return 0;
}
""")
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{fmu}"').replace(
        'name = "paper_two_state"', 'name = "exits"'))
    root = tmp_path / "r"
    code = main(["gate", str(bad), str(SCENARIOS / "mass_spring_damper_lqr.toml"), "--set", "duration=1",
                 "--out-root", str(root), "--junit", str(root / "j.xml"), "-q"])
    assert code == 1
    res = json.loads((root / "exits" / "results.json").read_text())
    assert res["status"] == "failed" and res["failure"]["reason"] == "crash" and not res["passed"]
    assert (root / "mass_spring_damper_lqr" / "results.json").exists() and (root / "index.html").exists()
    assert "<error" in (root / "j.xml").read_text()


@pytest.mark.slow
def test_an_fmu_that_hangs_is_stopped_at_the_time_limit_and_reaped(make_fmu, tmp_path):
    fmu = _exiting_fmu(make_fmu, "hangs", """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    volatile double s = 0;
    if (t > 0.1) for (;;) s += 1;
    dx[X_x1] = -x[X_x1]; dx[X_x2] = -x[X_x2] + u[U_u]; (void)p;
    return 0;
}
""")
    path = tmp_path / "h.toml"
    path.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{fmu}"'))
    out = tmp_path / "o"
    started = time.perf_counter()
    code = main(["run", str(path), "--time-limit", "8", "--out", str(out), "-q"])
    assert code == 1 and time.perf_counter() - started < 40
    res = json.loads((out / "results.json").read_text())
    assert res["failure"]["reason"] == "timeout"
    import multiprocessing
    assert not multiprocessing.active_children()               # the child was reaped


@pytest.mark.slow
def test_killed_runs_leave_complete_folders_or_marked_partial_ones(tmp_path):
    """Kill `cladp-verify run` at random moments: the results folder is then absent, or
    complete and consistent (one run id in results.json, the report and the series), and
    anything else is a hidden ``.<name>.partial-*`` folder that says what it is."""
    import random
    rng = random.Random(4)
    out = tmp_path / "o"
    for _ in range(6):
        proc = subprocess.Popen([sys.executable, "-m", "cladp_verify", "run", str(SCENARIOS / "paper_two_state.toml"),
                                 "--set", "duration=1", "--out", str(out), "-q"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(1.0, 5.0))
        proc.kill()
        proc.wait()
        for p in tmp_path.iterdir():
            assert p == out or p.name.startswith((".o.partial-", ".o.old-")), p
        if out.exists():
            res = json.loads((out / "results.json").read_text())
            run_id = res["settings"]["run_id"]
            assert run_id and (out / "report.html").exists() and (out / "timeseries.npz").exists()
            assert run_id in (out / "report.html").read_text()


# ---- the FMU cache ------------------------------------------------------------------------------

def test_symlinks_in_an_fmu_folder_are_refused(tmp_path, capsys):
    import shutil
    folder = tmp_path / "two_state_folder"
    with zipfile.ZipFile(FMUS / "two_state.fmu") as z:
        z.extractall(folder)
    (folder / "resources").mkdir(exist_ok=True)
    (folder / "resources" / "secret").symlink_to("/etc/passwd")
    assert main(["fmu", "inspect", str(folder)]) == 2
    assert "symbolic link" in capsys.readouterr().err
    shutil.rmtree(folder)


def test_source_files_outside_the_archive_are_not_compiled(tmp_path, capsys):
    """A model description whose <SourceFiles> names an absolute path outside the FMU."""
    evil = tmp_path / "evil.c"
    evil.write_text("__attribute__((constructor)) static void f(void) { }\n")
    src = tmp_path / "bad.fmu"
    with zipfile.ZipFile(FMUS / "two_state.fmu") as zin, zipfile.ZipFile(src, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'<File name="model.c"/>', f'<File name="{evil}"/>'.encode())
            zout.writestr(item, data)
    assert main(["fmu", "build", str(src), "-o", str(tmp_path / "out.fmu")]) == 2
    assert "is not a file inside the FMU's sources" in capsys.readouterr().err


def test_a_damaged_cache_entry_is_rebuilt_and_stale_builds_are_cleaned(tmp_path):
    from cladp_verify.fmu import build
    folder, _ = build.prepare(FMUS / "first_order.fmu")
    so = next((folder / "binaries").rglob("*.so"))
    so.write_bytes(b"damaged")
    stale = folder.parent / "deadbeef0000.killed"
    stale.mkdir()
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    again, compiled = build.prepare(FMUS / "first_order.fmu")
    assert compiled and so.read_bytes() != b"damaged" and not stale.exists()
    assert build.prepare(FMUS / "first_order.fmu") == (again, False)


# ---- sweeps ---------------------------------------------------------------------------------------

def test_every_vary_value_is_checked_before_a_sweep_runs(tmp_path, capsys):
    code = main(["sweep", str(SCENARIOS / "paper_two_state.toml"), "--runs", "3", "--vary", "gains.eta_c2=[1, 2, -1]",
                 "--out", str(tmp_path / "s"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "gains.eta_c2" in err and not (tmp_path / "s" / "runs.csv").exists()


@pytest.mark.slow
def test_resume_refuses_a_changed_fmu_and_recovers_a_damaged_last_row(tmp_path, capsys):
    import shutil
    work = tmp_path / "w"
    (work / "fmus").mkdir(parents=True)
    shutil.copy(FMUS / "two_state.fmu", work / "fmus" / "plant.fmu")
    scn = work / "s.toml"
    scn.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', 'fmu = "fmus/plant.fmu"'))
    out = tmp_path / "sw"
    args = ["sweep", str(scn), "--runs", "3", "--vary", "x0=uniform(-1,1)", "--set", "duration=0.2", "--workers", "1",
            "--out", str(out), "--no-progress"]
    assert main(args) == 0
    rows = (out / "runs.csv").read_text().splitlines()
    (out / "runs.csv").write_text("\n".join(rows[:-1]) + "\n" + rows[-1][: len(rows[-1]) // 3])   # a cut last row
    capsys.readouterr()
    assert main(args + ["--resume"]) == 0
    assert "damaged row" in capsys.readouterr().err
    import csv
    assert sorted(int(r["run"]) for r in csv.DictReader((out / "runs.csv").open())) == [0, 1, 2]
    with zipfile.ZipFile(work / "fmus" / "plant.fmu", "a") as z:          # the same path, other content
        z.writestr("documentation/changed.txt", "a rebuilt plant")
    assert main(args + ["--resume"]) == 2
    assert "FMU (content)" in capsys.readouterr().err
