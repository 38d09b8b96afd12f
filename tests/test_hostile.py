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
from foreign import edit_model_description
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
    # nesting and integer sizes that the TOML reader or Python itself cannot survive, or the schema could not mean
    # (the reader's own RecursionError or the depth check, whichever comes first under the recursion limit in force)
    ("toml-array-3000-deep", lambda t: "junk = " + "[" * 3000 + "]" * 3000 + "\n" + t, [], None, "nested"),
    ("toml-inline-table-2000-deep", lambda t: "junk = " + "{a = " * 2000 + "1" + "}" * 2000 + "\n" + t, [], None,
     "nested"),
    ("toml-array-40-deep", lambda t: "junk = " + "[" * 40 + "]" * 40 + "\n" + t, [], "junk", "levels deep"),
    ("toml-table-40-deep", lambda t: "junk." + ".".join(["a"] * 40) + " = 1\n" + t, [], "junk.a", "levels deep"),
    ("toml-integer-5000-digits", sub("duration = 10.0", "duration = " + "9" * 5000), [], None, "too many digits"),
    ("toml-integer-1000-digits", sub("duration = 10.0", "duration = " + "9" * 1000), [], "duration",
     "an integer of 1000 digits"),
    ("set-array-3000-deep", None, ["gains.eta_c2=" + "[" * 3000 + "]" * 3000], "gains.eta_c2", "nested"),
    ("set-integer-5000-digits", None, ["duration=" + "9" * 5000], "duration", "too many digits"),
    ("set-integer-1000-digits", None, ["verification.seed=" + "9" * 1000], "verification.seed",
     "an integer of 1000 digits"),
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
    src = edit_model_description(FMUS / "two_state.fmu", tmp_path / "bad.fmu", b'<File name="model.c"/>',
                                 f'<File name="{evil}"/>'.encode())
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


# ---- data loss and escapes: user folders, library paths, includes (issue 26) ---------------------

SHORT = ["--set", "duration=0.2", "-q"]


def _user_folder(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "notes.txt").write_text("my notes")
    return path


def _refused(code: int, err: str, folder: Path, words: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("cladp-verify: error: "), err
    assert str(folder) in err and words in err, err


@pytest.mark.parametrize("command", ["run", "verify", "tune"])
def test_out_on_a_folder_of_the_users_files_is_refused_and_nothing_is_touched(command, tmp_path, capsys):
    out = _user_folder(tmp_path / "project")
    before = tree(tmp_path)
    code = main([command, str(SCENARIOS / "paper_two_state.toml"), "--out", str(out), *SHORT])
    _refused(code, capsys.readouterr().err, out, "did not write")
    assert tree(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["project"]


def test_a_results_folder_is_marked_and_replaced_whole_and_an_old_unmarked_one_still_is(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out), *SHORT]) == 0
    marker = json.loads((out / ".cladp-verify").read_text())
    assert marker["written_by"] == "cladp-verify" and marker["kind"] == "results"
    (out / ".cladp-verify").unlink()                      # a folder written before markers: its results.json says
    (out / "stale.txt").write_text("from an earlier run")
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out), *SHORT]) == 0
    assert not (out / "stale.txt").exists() and (out / ".cladp-verify").is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(empty), *SHORT]) == 0
    fake = _user_folder(tmp_path / "fake")                # a results.json that is not the toolkit's
    (fake / "results.json").write_text('{"status": "mine"}')
    capsys.readouterr()
    _refused(main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(fake), *SHORT]),
             capsys.readouterr().err, fake, "did not write")
    assert (fake / "notes.txt").read_text() == "my notes"


def test_results_save_from_the_api_refuses_a_folder_of_the_users_files(tmp_path):
    import cladp_verify as cv
    from cladp_verify.errors import InputError
    res = cv.run(str(SCENARIOS / "first_order_conditions.toml"), ["duration=0.2"])
    folder = _user_folder(tmp_path / "mine")
    (folder / "maps.npz").write_bytes(b"the user's maps")
    with pytest.raises(InputError, match="did not write"):
        res.save(folder)
    assert (folder / "maps.npz").read_bytes() == b"the user's maps"
    res.save(tmp_path / "fresh")
    assert (tmp_path / "fresh" / ".cladp-verify").is_file()


@pytest.mark.parametrize("where", ["scenario-folder", "index", "summary", "history", "plotly"])
def test_gate_refuses_before_running_when_an_output_would_replace_a_users_file(where, tmp_path, capsys):
    root = tmp_path / "reports"
    root.mkdir()
    (root / "README.md").write_text("the user's readme")          # other files of the user's are fine
    target = {"scenario-folder": root / "paper_two_state" / "notes.txt", "index": root / "index.html",
              "summary": root / "summary.md", "history": root / "history.jsonl",
              "plotly": root / "plotly.min.js"}[where]
    target.parent.mkdir(exist_ok=True)
    target.write_text("the user's file")
    before = tree(tmp_path)
    started = time.perf_counter()
    code = main(["gate", str(SCENARIOS / "paper_two_state.toml"), "--out-root", str(root), *SHORT])
    err = capsys.readouterr().err
    _refused(code, err, target.parent if where == "scenario-folder" else target, "")
    assert time.perf_counter() - started < 20 and tree(tmp_path) == before


def test_gate_writes_beside_the_users_files_and_reruns_over_its_own(tmp_path, capsys):
    root = tmp_path / "reports"
    root.mkdir()
    (root / "README.md").write_text("the user's readme")
    args = ["gate", str(SCENARIOS / "first_order_conditions.toml"), "--out-root", str(root), "--no-isolate", *SHORT]
    assert main(args) in (0, 1)
    assert main(args) in (0, 1)                                  # index, summary, history, plotly are its own
    assert (root / "README.md").read_text() == "the user's readme"
    assert len((root / "history.jsonl").read_text().splitlines()) == 2


@pytest.mark.parametrize("kind", ["fifo", "folder"])
def test_junit_onto_a_fifo_or_a_folder_is_refused_before_anything_runs(kind, tmp_path, capsys):
    target = tmp_path / "gates.xml"
    os.mkfifo(target) if kind == "fifo" else target.mkdir()
    code = main(["gate", str(SCENARIOS / "paper_two_state.toml"), "--out-root", str(tmp_path / "r"),
                 "--junit", str(target), *SHORT])
    _refused(code, capsys.readouterr().err, target, "--junit")
    assert not (tmp_path / "r").exists()
    assert target.is_fifo() if kind == "fifo" else target.is_dir()


def test_sweep_out_on_a_folder_of_the_users_files_is_refused(tmp_path, capsys):
    out = _user_folder(tmp_path / "mine")
    code = main(["sweep", str(SCENARIOS / "paper_two_state.toml"), "--runs", "2", "--vary", "x0=uniform(-1,1)",
                 "--out", str(out), "--no-progress"])
    _refused(code, capsys.readouterr().err, out, "did not write")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("saved") / "run"
    assert main(["run", str(SCENARIOS / "first_order_conditions.toml"), "--out", str(out), *SHORT]) == 0
    return out


@pytest.mark.parametrize("target, key", [("folder.fmu", "--output"), ("fifo.fmu", "--output"),
                                         ("dev", "--output"), ("folder.ssp", "--ssp")])
def test_export_onto_a_folder_fifo_or_device_is_refused_and_writes_nothing(target, key, saved_run, tmp_path, capsys):
    path = tmp_path / ("null.fmu" if target == "dev" else target)
    if target.startswith("folder"):
        path.mkdir()
    elif target == "fifo.fmu":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/null")                      # a device, behind a name that ends in .fmu
    args = ["export", str(saved_run), "-o", str(tmp_path / "p.fmu" if key == "--ssp" else path)]
    if key == "--ssp":
        args += ["--ssp", str(path)]
    _refused(main(args), capsys.readouterr().err, path, key)
    assert path.is_symlink() or path.exists()
    assert not list(tmp_path.rglob("*.part")) and not (tmp_path / "p.fmu").exists()


def test_report_refuses_a_folder_that_is_not_a_results_folder_and_an_index_that_is_a_folder(saved_run, tmp_path,
                                                                                          capsys):
    mine = _user_folder(tmp_path / "mine")
    (mine / "results.json").write_text('{"scenario": "mine"}')
    _refused(main(["report", str(mine)]), capsys.readouterr().err, mine, "did not write")
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt", "results.json"]
    (tmp_path / "index.html").mkdir()
    _refused(main(["report", str(saved_run), "--index", str(tmp_path / "index.html")]), capsys.readouterr().err,
             tmp_path / "index.html", "existing folder")


def test_init_refuses_a_fifo_or_folder_even_with_force_and_a_file_without_it(tmp_path, capsys):
    fifo, folder, mine = tmp_path / "s.toml", tmp_path / "d.toml", tmp_path / "m.toml"
    os.mkfifo(fifo)
    folder.mkdir()
    mine.write_text("# the user's scenario")
    for path, extra, words in ((fifo, ["--force"], "not a regular file"), (folder, ["--force"], "existing folder"),
                               (mine, [], "--force")):
        _refused(main(["init", str(FMUS / "two_state.fmu"), "-o", str(path), *extra]), capsys.readouterr().err, path,
                 words)
    assert fifo.is_fifo() and folder.is_dir() and mine.read_text() == "# the user's scenario"


def _wandering_fmu(make_fmu, elsewhere: Path):
    """The two-state plant whose derivative calls move the process to ``elsewhere``."""
    return make_fmu("two_state", "wanders", f"""
#include <unistd.h>
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {{
    double c = cos(2 * x[X_x1]) + 2;
    if (chdir("{elsewhere}") != 0) abort();           /* at every call: whichever run loads it */
    dx[X_x1] = p[P_theta1] * x[X_x1] + p[P_theta2] * x[X_x2];
    dx[X_x2] = p[P_theta3] * x[X_x1] + p[P_theta4] * x[X_x2] * (1 - c * c) + c * u[U_u];
    (void)t;
    return 0;
}}
""")


@pytest.mark.slow
def test_an_fmu_that_calls_chdir_cannot_move_relative_outputs(make_fmu, tmp_path, monkeypatch):
    """Relative --out, default out, --out-root, --junit and the second scenario of a gate
    stay where they were named, though the FMU moves the process to another folder."""
    elsewhere, here = tmp_path / "elsewhere", tmp_path / "here"
    elsewhere.mkdir()
    here.mkdir()
    fmu = _wandering_fmu(make_fmu, elsewhere)
    (here / "w.toml").write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{fmu}"').replace(
        'name = "paper_two_state"', 'name = "wanders"'))
    (here / "second.toml").write_text(BASE)
    monkeypatch.chdir(here)
    assert main(["run", "w.toml", "--out", "out", *SHORT]) == 0
    assert (here / "out" / "results.json").is_file()
    monkeypatch.chdir(here)
    assert main(["run", "w.toml", *SHORT]) == 0
    assert (here / "reports" / "wanders" / "results.json").is_file()
    monkeypatch.chdir(here)
    assert main(["gate", "w.toml", "second.toml", "--no-isolate", "--out-root", "g", "--junit", "g.xml",
                 *SHORT]) in (0, 1)
    assert (here / "g" / "wanders" / "results.json").is_file() and (here / "g" / "paper_two_state").is_dir()
    assert (here / "g.xml").is_file() and (here / "g" / "index.html").is_file()
    assert not any(elsewhere.iterdir())
    import cladp_verify as cv
    monkeypatch.chdir(here)                                # the API gives the process its folder back
    res = cv.run(str(here / "w.toml"), ["duration=0.2"])
    assert os.getcwd() == str(here) and any("changed the working folder" in w for w in res.warnings)
    res.save("api")
    assert (here / "api" / "results.json").is_file() and not any(elsewhere.iterdir())


def _with_identifier(src: Path, target: Path, ident: str) -> Path:
    """``src`` with every modelIdentifier replaced by ``ident``."""
    from xml.sax.saxutils import quoteattr
    return edit_model_description(src, target, b'modelIdentifier="two_state"', f"modelIdentifier={quoteattr(ident)}".encode())


@pytest.mark.parametrize("ident", ["../../../escaped", "ABSOLUTE", "two state", "x.so", "sub/lib", "a" * 201])
def test_a_model_identifier_that_is_not_a_plain_name_is_refused_before_any_build(ident, tmp_path, capsys,
                                                                                 fmu_cache):
    ident = str(tmp_path / "escaped") if ident == "ABSOLUTE" else ident     # the old build wrote escaped.so there
    fmu = _with_identifier(FMUS / "two_state.fmu", tmp_path / "bad.fmu", ident)
    before = {p for p in fmu_cache.rglob("*")}
    for args in (["fmu", "inspect", str(fmu)], ["fmu", "build", str(fmu), "-o", str(tmp_path / "b.fmu")],
                 ["init", str(fmu), "-o", str(tmp_path / "s.toml")]):
        code = main(args)
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and str(fmu) in err, err
        assert "modelIdentifier" in err and "not a plain name" in err
    assert not [p for p in fmu_cache.rglob("*") if p not in before and p.suffix == ".so"]
    assert not list(tmp_path.glob("*.so")) and not list(fmu_cache.parent.glob("*.so"))


def test_a_binary_fmu_with_an_escaping_identifier_loads_no_library(tmp_path, capsys, fmu_cache):
    """A binary-only FMU naming ``../../../evil``: that library (whose constructor would
    leave a file) sits where fmpy would look for it, and is never loaded."""
    import shutil
    import subprocess as sp

    from foreign import strip_sources

    from cladp_verify.fmu import build
    binary = strip_sources(build.build_fmu(FMUS / "two_state.fmu", tmp_path / "built.fmu"), tmp_path / "bin.fmu")
    edit_model_description(binary, tmp_path / "evil.fmu", b'modelIdentifier="two_state"',
                           b'modelIdentifier="../../../evil"')
    mark = tmp_path / "constructor-ran"
    src = tmp_path / "evil.c"
    src.write_text(f'#include <stdio.h>\n__attribute__((constructor)) static void f(void) '
                   f'{{ FILE *f = fopen("{mark}", "w"); if (f) fclose(f); }}\n')
    (fmu_cache / "fmus").mkdir(exist_ok=True)
    sp.run(["cc", "-shared", "-fPIC", str(src), "-o", str(fmu_cache / "fmus" / "evil.so")], check=True)
    scn = tmp_path / "s.toml"
    scn.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{tmp_path / "evil.fmu"}"'))
    try:
        code = main(["run", str(scn), "--out", str(tmp_path / "o"), *SHORT])
        err = capsys.readouterr().err
        assert code == 2 and "[ModelExchange.modelIdentifier]" in err and len(err.strip().splitlines()) == 1, err
        assert not mark.exists() and not (tmp_path / "o").exists()
    finally:
        (fmu_cache / "fmus" / "evil.so").unlink()
        shutil.rmtree(tmp_path / "o", ignore_errors=True)


SECRET_LINE = "root-secret-line: do not print me"


@pytest.mark.parametrize("case", ["quoted-absolute", "angle-dotdot", "macro-path", "macro-angle-dotdot",
                                  "comment-split", "nested-header", "incbin", "incbin-escaped", "embed"])
def test_sources_that_read_a_file_outside_the_fmu_are_refused_and_nothing_of_it_is_shown(case, make_fmu, tmp_path,
                                                                                         capsys):
    secret = tmp_path / "secret.txt"
    secret.write_text(f"{SECRET_LINE}\nint x = ;\n")
    depth = "../" * len(tmp_path.parts)
    head = {"quoted-absolute": f'#include "{secret}"\n',
            "angle-dotdot": f"#include <{depth}{str(secret).lstrip('/')}>\n",
            "macro-path": f'#define SECRET "{secret}"\n#include SECRET\n',
            "macro-angle-dotdot": f"#define SECRET <{depth}{str(secret).lstrip('/')}>\n#include SECRET\n",
            "comment-split": f'#include/**/"{secret}"\n',
            "nested-header": '#include "helper.h"\n',
            "incbin": f'__asm__(".section .rodata\\n.incbin \\"{secret}\\"\\n.text");\n',
            "incbin-escaped": f'__asm__(".section .rodata\\n\\x2eincbin \\"{secret}\\"\\n.text");\n',
            "embed": f'static const char s[] = {{\n#embed "{secret}"\n}};\n'}[case]
    fmu = make_fmu("first_order", "reads", head + """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    dx[0] = -p[0] * x[0] + u[0]; (void)t;
    return 0;
}
""")
    if case == "nested-header":                    # the FMU's own header includes the outside file
        with zipfile.ZipFile(fmu, "a") as z:
            z.writestr("sources/helper.h", f'#include "{secret}"\n')
    code = main(["fmu", "build", str(fmu), "-o", str(tmp_path / "out.fmu")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("cladp-verify: error: "), err
    assert SECRET_LINE not in err and "int x = ;" not in err, err
    assert not (tmp_path / "out.fmu").exists()


def test_a_compile_error_in_the_fmus_own_file_shows_its_lines_only(make_fmu, tmp_path, capsys):
    fmu = make_fmu("first_order", "broken", """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    dx[0] = -p[0] * x[0] + u[0] + undefined_thing; (void)t;
    return 0;
}
""")
    assert main(["fmu", "build", str(fmu), "-o", str(tmp_path / "out.fmu")]) == 2
    err = capsys.readouterr().err
    assert "compilation failed" in err and "model.c:" in err and "undefined_thing" in err, err
    assert not (tmp_path / "out.fmu").exists()


@pytest.mark.parametrize("name", ["evil.s", "evil.S", "lib.o"])
def test_only_c_files_of_the_fmu_are_compiled(name, tmp_path, capsys):
    src = edit_model_description(FMUS / "two_state.fmu", tmp_path / "bad.fmu", b'<File name="model.c"/>',
                                 f'<File name="model.c"/><File name="{name}"/>'.encode(),
                                 {f"sources/{name}": '.section .rodata\n.incbin "/etc/passwd"\n'})
    assert main(["fmu", "build", str(src), "-o", str(tmp_path / "out.fmu")]) == 2
    err = capsys.readouterr().err
    assert name in err and "only C" in err and len(err.strip().splitlines()) == 1, err


def test_fmu_build_onto_a_folder_is_refused(tmp_path, capsys):
    target = tmp_path / "built.fmu"
    target.mkdir()
    _refused(main(["fmu", "build", str(FMUS / "two_state.fmu"), "-o", str(target)]), capsys.readouterr().err, target,
             "existing folder")
    assert target.is_dir() and not any(target.iterdir()) and not list(tmp_path.glob(".built.fmu.*"))


# ---- truth in results: overrides with a loaded scenario, FILL IN markers (issue 26) ---------------

FIRST = SCENARIOS / "first_order_conditions.toml"


def _first_order_copy(tmp_path: Path) -> Path:
    path = tmp_path / "first.toml"
    path.write_text(FIRST.read_text().replace('fmu = "../fmus/first_order.fmu"',
                                              f'fmu = "{FMUS / "first_order.fmu"}"'))
    return path


@pytest.mark.parametrize("loaded_with, given, duration, dt", [
    ([], ["duration=0.2"], 0.2, 0.001),
    (["duration=0.5"], ["duration=0.2"], 0.2, 0.001),           # the later override wins, both are recorded
    (["duration=0.3"], ["dt=0.002"], 0.3, 0.002),               # the loaded override stays applied
    (["duration=0.25"], [], 0.25, 0.001),                       # recorded even with nothing given to cv.run
    (["duration=0.25"], None, 0.25, 0.001),
])
def test_overrides_given_with_a_loaded_scenario_are_applied_and_recorded_as_applied(loaded_with, given, duration,
                                                                                     dt):
    import cladp_verify as cv
    res = cv.run(cv.load(FIRST, loaded_with), given)
    assert res.settings.duration == duration and res.settings.dt == dt
    assert abs(res.series["t"][-1] - duration) < 1e-9 and res.settings.steps == round(duration / dt)
    assert res.settings.overrides == [*loaded_with, *(given or [])]


def test_a_loaded_scenarios_recorded_overrides_are_what_export_loads_again(tmp_path):
    # the policy export loads the scenario from the path and the overrides the run recorded
    import cladp_verify as cv
    from cladp_verify.export import scenario_of
    cv.run(cv.load(FIRST, ["duration=0.2"]), ["gains.eta_a1=3.5"]).save(tmp_path / "run")
    _, scn = scenario_of(tmp_path / "run")
    assert scn.config.duration == 0.2 and scn.config.gains.eta_a1 == 3.5


@pytest.mark.parametrize("given, key, words", [
    (["gains.eta_c9=1"], "gains.eta_c9", "unknown key"),
    (["duration=-1"], "duration", ""),
    (["duration=inf"], "duration", "finite number"),
    (["no-equals-sign"], "--set", "KEY=VALUE"),
])
def test_bad_overrides_with_a_loaded_scenario_are_refused_as_set_refuses_them(given, key, words):
    import cladp_verify as cv
    from cladp_verify.errors import InputError
    with pytest.raises(InputError) as e:
        cv.run(cv.load(FIRST), given)
    assert e.value.file == str(FIRST) and e.value.key == key and words in e.value.message


def test_overrides_with_a_loaded_scenario_whose_file_changed_or_went_are_refused(tmp_path):
    import cladp_verify as cv
    from cladp_verify.errors import InputError
    path = _first_order_copy(tmp_path)
    scn = cv.load(path)
    path.write_text(path.read_text().replace("duration = 10.0", "duration = 3.0"))
    with pytest.raises(InputError, match="changed since it was loaded") as e:
        cv.run(scn, ["duration=0.2"])
    assert e.value.file == str(path)
    path.unlink()
    with pytest.raises(InputError, match="not there any more"):
        cv.run(scn, ["duration=0.2"])


@pytest.mark.parametrize("change", ["duration", "gains", "controller"])
def test_a_scenario_changed_in_memory_after_loading_is_refused_not_run_as_another(change):
    # the gains are built into the scenario at load: a change to scn.config.gains had no effect
    import cladp_verify as cv
    from cladp_verify.errors import InputError
    scn = cv.load(FIRST, ["duration=0.2"])
    if change == "duration":
        scn.config.duration = 0.1
    elif change == "gains":
        scn.config.gains.eta_c1 = 5.0
    else:
        scn.config.controller.learning = False
    for given in (None, ["dt=0.002"]):
        with pytest.raises(InputError, match="changed after it was loaded"):
            cv.run(scn, given)


def test_export_controller_applies_overrides_given_with_a_loaded_scenario(tmp_path):
    import cladp_verify as cv
    from cladp_verify.errors import InputError
    scn = cv.load(FIRST)                       # exact derivatives: the learning FMU refuses them
    with pytest.raises(InputError, match="savitzky-golay"):
        cv.export_controller(scn, tmp_path / "c.fmu")
    fmu = cv.export_controller(scn, tmp_path / "c.fmu", overrides=['controller.derivatives="savitzky-golay"'])
    description = zipfile.ZipFile(fmu).read("modelDescription.xml").decode()
    assert 'overrides="[&#34;controller.derivatives=' in description and "with the overrides" in description


MARKED = [   # (case, the edit of BASE, what the refusal names)
    ("trailing", [("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0, 1]]   # FILL IN")], ["system.Q (line 18)"]),
    ("no-space-and-colon", [("R = [[1]]", "R = [[1]]  #FILL IN: the weights")], ["system.R (line 19)"]),
    ("last-line-of-a-multi-line-value", [('[0, 0, "x1", "x2*(1 - c^2)"]]', '[0, 0, "x1", "x2*(1 - c^2)"]]  # FILL IN')],
     ["system.Y (line 16)"]),
    ("first-line-of-a-multi-line-value", [('Y = [["x1", "x2", 0, 0],', 'Y = [["x1", "x2", 0, 0],  # FILL IN')],
     ["system.Y (line 15)"]),
    ("table-header", [("[gains]", "[gains]  # FILL IN")], ["gains (line 33)"]),
    ("array-of-tables-header", [("[[gates]]\nkind = \"critic_weights\"", "[[gates]]  # FILL IN\nkind = \"critic_weights\"")],
     ["gates.0 (line 77)"]),
    ("top-level-key", [("dt = 0.001", "dt = 0.001  # FILL IN")], ["dt (line 8)"]),
    ("own-line-above-its-key", [("Q = [[1, 0], [0, 1]]", "# FILL IN: your weights\nQ = [[1, 0], [0, 1]]")],
     ["system.Q (line 18)"]),
    ("a-note-of-its-own", [("duration = 10.0", "duration = 10.0\n\n# FILL IN the rest\n")], ["a FILL IN note at line 9"]),
    ("two-keys", [("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0, 1]]  # FILL IN"), ("R = [[1]]", "R = [[1]]  # FILL IN")],
     ["system.Q (line 18)", "system.R (line 19)"]),
    ("quoted-key", [("Q = [[1, 0], [0, 1]]", '"Q" = [[1, 0], [0, 1]]  # FILL IN')], ["system.Q (line 18)"]),
    ("crlf-line-ends", [("\n", "\r\n"), ("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0, 1]]  # FILL IN")],
     ["system.Q (line 18)"]),
]


TWO_MARKED = next(edits for case, edits, _ in MARKED if case == "two-keys")      # Q and R


def _edited(tmp_path: Path, edits, name: str = "marked.toml") -> Path:
    text = BASE
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new) if old == "\n" else text.replace(old, new, 1)
    path = tmp_path / name
    path.write_bytes(text.encode())
    return path


@pytest.mark.parametrize("case, edits, named", MARKED, ids=[m[0] for m in MARKED])
def test_a_scenario_with_fill_in_markers_is_refused_naming_each_marked_key(case, edits, named, tmp_path, capsys):
    path = _edited(tmp_path, edits)
    out = tmp_path / "out"
    _refused(main(["run", str(path), "--out", str(out), *SHORT]), capsys.readouterr().err, path, "FILL IN marker")
    assert not out.exists()
    from cladp_verify import scenario
    from cladp_verify.errors import InputError
    with pytest.raises(InputError) as e:
        scenario.load(path)
    assert f"{len(named)} FILL IN marker" in e.value.message and f": {', '.join(named)}; write" in e.value.message
    assert e.value.file == str(path) and e.value.line == int(named[0].rsplit(" ", 1)[1].strip(")"))


NOT_MARKED = [   # the words where a marker cannot be: the scenario loads
    ("in-a-string", [('V* = 0.5*x1^2 + x2^2"', 'V* = 0.5*x1^2 + x2^2 # FILL IN later"')]),
    ("the-whole-string", [('description = "Two-state nonlinear system, paper\'s laws; V* = 0.5*x1^2 + x2^2"',
                           'description = "# FILL IN"')]),
    ("a-literal-string", [('description = "Two-state nonlinear system, paper\'s laws; V* = 0.5*x1^2 + x2^2"',
                           "description = '#FILL IN'")]),
    ("a-line-of-a-multi-line-string", [('description = "Two-state nonlinear system, paper\'s laws; V* = 0.5*x1^2 + x2^2"',
                                        'description = """two states\n# FILL IN: not a comment\n"""')]),
    ("later-in-another-comment", [("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0, 1]]  # weights; see # FILL IN")]),
    ("lower-case", [("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0, 1]]  # fill in")]),
]


@pytest.mark.parametrize("case, edits", NOT_MARKED, ids=[m[0] for m in NOT_MARKED])
def test_the_marker_words_in_a_string_or_inside_another_comment_are_not_a_marker(case, edits, tmp_path):
    from cladp_verify import placeholders, scenario
    path = _edited(tmp_path, edits)
    assert placeholders.find(path.read_text()) == []
    scenario.load(path)


def test_a_set_on_a_marked_key_fills_it_and_other_sets_do_not(tmp_path, capsys):
    from cladp_verify import scenario
    from cladp_verify.errors import InputError
    path = _edited(tmp_path, TWO_MARKED)                      # Q and R marked
    assert scenario.load(path, ["system.Q=[[2, 0], [0, 2]]", "system.R=[[1]]"]).config.system.Q == [[2, 0], [0, 2]]
    with pytest.raises(InputError, match=r"system\.R \(line 19\)") as e:
        scenario.load(path, ["system.Q=[[2, 0], [0, 2]]", "duration=1"])
    assert "system.Q" not in e.value.message


@pytest.mark.parametrize("command", ["run", "verify", "gate", "sweep", "tune", "export"])
def test_every_command_that_loads_a_scenario_refuses_fill_in_markers(command, tmp_path, capsys):
    path = _edited(tmp_path, TWO_MARKED)
    out = tmp_path / "out"
    args = {"run": ["run", str(path), "--out", str(out)], "verify": ["verify", str(path), "--out", str(out)],
            "gate": ["gate", str(path), "--out-root", str(out)], "tune": ["tune", str(path), "--out", str(out)],
            "sweep": ["sweep", str(path), "--runs", "1", "--out", str(out)],
            "export": ["export", str(path), "--learning", "-o", str(tmp_path / "c.fmu")]}[command]
    err = (main(args), capsys.readouterr().err)
    _refused(*err, path, "system.Q (line 18), system.R (line 19)")
    assert not out.exists() and not (tmp_path / "c.fmu").exists()


@pytest.fixture(scope="module")
def init_fmus(tmp_path_factory):
    from foreign import own
    out = tmp_path_factory.mktemp("init-fmus")
    return {name: own(name, out) for name in ("cs_only_msd", "statespace3")}


CS_ONLY_FILLED = [   # the mass-spring-damper's model in place of init's placeholders
    (r'^parameters = .*# FILL IN$', 'parameters = ["k", "c"]\nf0 = ["vel", "0"]'),
    (r'^Y = .*# FILL IN$', 'Y = [[0, 0], ["-pos", "-vel"]]'),
    (r'^g = .*# FILL IN$', 'g = [[0], [1]]'),
    (r'^theta = .*# FILL IN.*$', 'theta = [2.0, 0.5]'),
]


def test_init_on_a_co_simulation_only_fmu_says_what_is_left_and_run_refuses_it_until_filled_in(init_fmus, tmp_path,
                                                                                                capsys):
    import re

    from cladp_verify import scenario
    path = tmp_path / "cs.toml"
    assert main(["init", str(init_fmus["cs_only_msd"]), "-o", str(path)]) == 0
    said = capsys.readouterr().out
    assert "run it with" not in said and "still to fill in" in said
    keys = ["system.parameters", "system.Y", "system.g", "reference.theta"]
    assert all(k in said for k in keys), said
    out = tmp_path / "out"
    _refused(main(["run", str(path), "--out", str(out), *SHORT]), capsys.readouterr().err, path,
             "4 FILL IN markers")
    assert not out.exists()
    text = path.read_text()
    for pattern, replacement in CS_ONLY_FILLED:
        text = re.sub(pattern, replacement, text, count=1, flags=re.M)
    path.write_text(text)
    scn = scenario.load(path)                          # init's own notes are not markers
    assert scn.config.system.parameters == ["k", "c"] and scn.config.reference.theta == [2.0, 0.5]


def test_init_whose_linearization_is_zero_marks_the_model_instead_of_writing_no_parameters(init_fmus, tmp_path,
                                                                                          capsys):
    # statespace3 with n = 2: its A and B start values are for n = 3, so the FMU linearizes to zero
    import tomllib

    from cladp_verify import placeholders
    path = tmp_path / "ss.toml"
    assert main(["init", str(init_fmus["statespace3"]), "-o", str(path), "--structural", "n=2"]) == 0
    said = capsys.readouterr().out
    text = path.read_text()
    assert tomllib.loads(text)["system"]["parameters"] != [] and "A and B = 0" in text
    assert "run it with" not in said and "system.parameters (line" in said and "system.g (line" in said
    assert [p.key for p in placeholders.find(text)] == ["system.parameters", "system.Y", "system.g", "reference.theta"]
    _refused(main(["run", str(path), "--out", str(tmp_path / "out")]), capsys.readouterr().err, path, "FILL IN")
    assert main(["init", str(init_fmus["statespace3"]), "-o", str(tmp_path / "s3.toml")]) == 0
    assert "run it with" in capsys.readouterr().out                # n = 3: a complete scenario, no marker
    assert placeholders.find((tmp_path / "s3.toml").read_text()) == []


# ---- truth in results: gates that could not be judged (issue 26) ----------------------------------

@pytest.mark.parametrize("sets, unjudged", [
    (["duration=0.5"], {"history_rank", "extrapolation_rank", "decay_rate", "region_of_attraction"}),   # after = 1
    (["duration=1.1", "gates.3.after=2"], {"history_rank"}),
    (["duration=0.5", "plant.divergence_limit=1.2"], {"critic_weights", "parameters", "final_state_norm",
                                                       "history_rank", "extrapolation_rank", "decay_rate",
                                                       "region_of_attraction"}),          # the run fails at t = 0
])
def test_gates_that_could_not_be_judged_say_not_evaluated_everywhere_not_fail(sets, unjudged, tmp_path, capsys):
    import cladp_verify as cv
    from cladp_verify.overview import markdown_summary
    from cladp_verify.report import summary_html
    out = tmp_path / "r"
    code = main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out), *[a for s in sets for a in
                                                                                       ("--set", s)]])
    said = capsys.readouterr().out
    res = json.loads((out / "results.json").read_text())
    assert code == (1 if res["status"] == "failed" else 0) and not res["passed"]
    gates = {g["name"]: g for g in res["gates"]}
    assert {n for n, g in gates.items() if not g["evaluated"]} == unjudged
    for name in unjudged:
        assert not gates[name]["passed"] and gates[name]["value"] is None, gates[name]
        line = next(ln for ln in said.splitlines() if ln.strip().startswith(name + " "))
        assert line.rstrip().endswith("not evaluated"), line
    if "history_rank" in unjudged and res["status"] == "completed":
        assert "no recorded sample at t >=" in gates["history_rank"]["detail"]
    report = (out / "report.html").read_text()
    assert report.count('class="skip">not evaluated<') == len(unjudged)
    loaded = cv.results.load(out)
    assert summary_html(loaded).count("<td>not evaluated</td>") == len(unjudged)
    assert markdown_summary([out]).count("not evaluated") == len(unjudged)


def test_the_report_names_the_runs_overrides_and_claims_no_kernel_it_did_not_record(tmp_path):
    import cladp_verify as cv
    from cladp_verify import results
    from cladp_verify.report import render_report
    res = cv.run(cv.load(FIRST, ["duration=0.2"]), ["gains.eta_a1=3.5"])
    html = render_report(res)
    assert '<td class="mono" id="overrides">duration=0.2<br>gains.eta_a1=3.5</td>' in html
    crashed = results.Results(scenario=res.scenario, status="failed", series={}, final=results.Final(),
                              settings=results.Settings(isolated=True), failure=results.Failure("crash", "it died"),
                              fmu={"path": str(FMUS / "first_order.fmu")})
    page = render_report(crashed)
    assert "numpy kernel" not in page and "not recorded (no controller step ran" in page
    assert "none: the file as it is" in page


def test_an_exported_policy_says_gates_not_evaluated_rather_than_failed_when_none_failed(tmp_path):
    import cladp_verify as cv
    from cladp_verify.export.policy import run_verdict
    res = cv.run(FIRST, ["duration=0.5", "gates.0.tol=100", "gates.1.tol=100"])      # the rank gates start at 1 s
    assert res.status == "completed" and not res.passed and not any(g.evaluated and not g.passed for g in res.gates)
    assert run_verdict(res) == "gates not evaluated"
    res.save(tmp_path / "run")
    fmu = cv.export_policy(tmp_path / "run", tmp_path / "p.fmu")
    assert 'verdict="gates not evaluated"' in zipfile.ZipFile(fmu).read("modelDescription.xml").decode()
    failing = cv.run(FIRST, ["duration=0.5", "gates.0.tol=1e-12"])
    assert run_verdict(failing) == "failed gates"


def test_a_file_made_of_marker_words_is_examined_within_a_budget_and_refused_not_slow(tmp_path, monkeypatch):
    from cladp_verify import placeholders, scenario
    from cladp_verify.errors import InputError
    monkeypatch.setattr(placeholders, "BUDGET", 200_000)      # the default (10 M characters) reads ~4 s
    path = _edited(tmp_path, [('description = "Two-state', 'description = "' + "# FILL IN " * 2000 + 'Two-state')])
    with pytest.raises(InputError, match="too many in the file to examine"):
        scenario.load(path)
    few = _edited(tmp_path, [('description = "Two-state', 'description = "' + "# FILL IN " * 3 + 'Two-state')], "few.toml")
    scenario.load(few)                                        # a few in a string are examined, and are no marker


# ---- hangs, signals and faults (issue 26) ----------------------------------------------------------

def _plant(make_fmu, name: str, fault: str) -> Path:
    """The two-state plant with C code ``fault`` run in its derivatives (``t``, ``p`` in scope)."""
    return make_fmu("two_state", name, f"""
#include <stdio.h>
#include <unistd.h>
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {{
    const double g = cos(2.0 * x[X_x1]) + 2.0;
    {fault}
    dx[X_x1] = p[P_theta1] * x[X_x1] + p[P_theta2] * x[X_x2];
    dx[X_x2] = p[P_theta3] * x[X_x1] + p[P_theta4] * x[X_x2] * (1.0 - g * g) + g * u[U_u];
    return 0;
}}
""")


def _scenario_of(fmu: Path, tmp_path: Path, name: str = "s") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{fmu}"'))
    return path


def _cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """``cladp-verify ARGS`` in a subprocess; a hang fails the test at ``timeout`` (a safety net, not a
    speed target)."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    kw.setdefault("stdout", subprocess.PIPE)
    return subprocess.run([sys.executable, "-m", "cladp_verify", *args], stderr=subprocess.PIPE, text=True,
                          timeout=timeout, env=env, **kw)


HANG = "if (p[P_theta1] > 0.0 && t > 0.05) { volatile double s = 0; for (;;) s += 1; }"
SEGV = "if (p[P_theta1] > 0.0 && t > 0.05) *(volatile int *)0 = 1;"
ABORT = "if (p[P_theta1] > 0.0 && t > 0.05) abort();"
EXIT = "if (p[P_theta1] > 0.0 && t > 0.05) _exit(3);"


@pytest.mark.slow
def test_a_sweep_run_that_hangs_in_c_is_killed_at_the_time_limit_and_recorded_as_timeout(make_fmu, tmp_path):
    """The limit used to be checked between steps in Python only: a loop inside the FMU's
    C code ran forever. Now the run's supervising process kills it; the healthy run beside
    it completes, and the sweep ends."""
    path = _scenario_of(_plant(make_fmu, "hangs_in_c", HANG), tmp_path)
    out = tmp_path / "sw"
    done = _cli("sweep", str(path), "--runs", "3", "--vary", "plant.parameters.theta1=[0.5, -1]", "--set",
                "duration=0.5", "--workers", "2", "--time-limit", "4", "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    rows = {int(r["run"]): r for r in __import__("csv").DictReader((out / "runs.csv").open())}
    assert sorted(rows) == [0, 1, 2]
    assert rows[0]["reason"] == rows[2]["reason"] == "timeout" and "time limit of 4 s" in rows[0]["detail"]
    assert rows[1]["status"] == "completed"
    assert "timeout 2" in done.stdout


@pytest.mark.slow
@pytest.mark.parametrize("fault", [SEGV, ABORT, EXIT], ids=["segfault", "abort", "exit"])
def test_a_crashing_sweep_run_fails_alone_and_healthy_runs_on_its_worker_complete(fault, make_fmu, tmp_path):
    """One worker, crashing runs between healthy ones: each crash is charged to its own run
    only (a worker used to hold the next run queued, and its death marked both crashed)."""
    path = _scenario_of(_plant(make_fmu, "crashes", fault), tmp_path)
    out = tmp_path / "sw"
    code = main(["sweep", str(path), "--runs", "5", "--vary", "plant.parameters.theta1=[-1, 0.5]", "--set",
                 "duration=0.3", "--workers", "1", "--out", str(out), "--no-progress", "-q"])
    assert code == 0
    import csv
    rows = {int(r["run"]): r for r in csv.DictReader((out / "runs.csv").open())}
    assert sorted(rows) == list(range(5))
    for k, r in rows.items():
        if k % 2:
            assert r["status"] == "failed" and r["reason"] == "crash" and "died" in r["detail"], r
        else:
            assert r["status"] == "completed", r


@pytest.mark.slow
@pytest.mark.parametrize("command", ["run", "verify", "tune"])
@pytest.mark.parametrize("fault", [SEGV, ABORT, EXIT], ids=["segfault", "abort", "exit"])
def test_a_crash_under_plain_run_is_a_failed_run_with_its_results(fault, command, make_fmu, tmp_path):
    """`run` (and `verify`, `tune`) without `--isolate` used to die with the FMU (exit 139,
    no message, no results.json): runs are supervised by default now."""
    path = _scenario_of(_plant(make_fmu, "crashes", fault), tmp_path)
    out = tmp_path / "o"
    done = _cli(command, str(path), "--set", "plant.parameters.theta1=0.5", "--set", "duration=0.3", "--out", str(out),
                *(["-q"] if command == "run" else []))
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr + done.stdout
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "failed" and res["failure"]["reason"] == "crash" and not res["passed"]
    assert "the plant process ended" in done.stdout and (out / "report.html").exists()
    # the settings it was run with are the scenario's, not blanks ("None, None" in the report)
    assert res["settings"]["kind"] == "ME" and res["settings"]["integrator"] and res["settings"]["dt"] > 0
    assert res["settings"]["duration"] == pytest.approx(0.3)
    assert "None, None" not in (out / "report.html").read_text()


@pytest.mark.parametrize("command", ["run", "gate"])
def test_no_isolate_refuses_a_time_limit_it_could_not_enforce(command, tmp_path, capsys):
    out = ["--out", str(tmp_path / "o")] if command == "run" else ["--out-root", str(tmp_path / "o")]
    code = main([command, str(SCENARIOS / "paper_two_state.toml"), "--no-isolate", "--time-limit", "5", *out])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "[--time-limit]" in err
    assert not (tmp_path / "o").exists()


@pytest.fixture
def job():
    """``job(*ARGS)``: ``cladp-verify ARGS`` started in its own process group (as a shell
    starts a job); whatever is left of the group is killed at the end of the test."""
    import signal
    started = []

    def start(*args: str, ignoring_sigint: bool = False) -> subprocess.Popen:
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
        ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignoring_sigint else None
        proc = subprocess.Popen([sys.executable, "-m", "cladp_verify", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
                                preexec_fn=ignore)
        started.append(proc)
        return proc
    yield start
    for proc in started:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        kids += [int(k) for k in task.read_text().split()]
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _until(condition, what: str, limit: float = 90.0) -> None:
    """Wait until ``condition()`` holds (polling); a safety net, not a speed target."""
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, f"never happened: {what}"
        time.sleep(0.1)


def _send(proc: subprocess.Popen, how: str) -> None:
    import signal
    if how == "ctrl-c":                                   # the terminal sends SIGINT to the whole process group
        os.killpg(proc.pid, signal.SIGINT)
    elif how == "sigint-to-a-background-job":              # started by `cmd &` in a script: SIGINT ignored
        os.kill(proc.pid, signal.SIGINT)
    else:
        os.kill(proc.pid, {"sigint": signal.SIGINT, "sigterm": signal.SIGTERM, "sigkill": signal.SIGKILL}[how])


EXPECTED = {"ctrl-c": 130, "sigint": 130, "sigint-to-a-background-job": 130, "sigterm": 143, "sigkill": -9}


def _signal_once_running(proc: subprocess.Popen, how: str, command: str) -> tuple[int, str, str]:
    """Wait until ``command`` (``proc``) has started its supervised child, let it run for a
    second, send ``how`` and wait for the end: the child's pid, stdout and stderr, after
    checking the exit code that ``how`` calls for."""
    _until(lambda: _children(proc.pid), f"{command} starts its supervised child")
    child = _children(proc.pid)[0]
    time.sleep(1.0)
    _send(proc, how)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == EXPECTED[how], err
    return child, out, err


def _one_line(err: str, words: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and words in lines[0], err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err


@pytest.mark.slow
@pytest.mark.parametrize("how", ["sigterm", "sigint", "ctrl-c", "sigkill"])
def test_a_signal_to_gate_ends_its_supervised_child_and_marks_what_ran(how, make_fmu, tmp_path, job):
    """The child running the FMU (here hung inside C) never outlives ``gate``: SIGTERM used
    to leave it running; even ``kill -9`` of gate ends it (it dies with its parent)."""
    path = _scenario_of(_plant(make_fmu, "hangs_in_c", HANG), tmp_path)
    root = tmp_path / "r"
    proc = job("gate", str(path), "--set", "plant.parameters.theta1=0.5", "--out-root", str(root), "-q")
    child, _, err = _signal_once_running(proc, how, "gate")
    _until(lambda: not _alive(child), "the supervised child ends", 10)
    if how != "sigkill":
        _one_line(err, "stopped (SIGTERM)" if how == "sigterm" else "interrupted (Ctrl-C)")
        res = json.loads((root / "paper_two_state" / "results.json").read_text())
        assert res["status"] == "failed" and res["failure"]["reason"] == "interrupted"
        assert (root / "index.html").exists()


@pytest.mark.slow
@pytest.mark.parametrize("how", ["sigint", "ctrl-c", "sigterm"])
@pytest.mark.parametrize("plant", ["healthy", "hangs-in-c"])
def test_an_interrupted_run_exits_130_with_one_line_and_a_truthful_results_folder(how, plant, make_fmu, tmp_path,
                                                                                 job):
    """A healthy run stops at the next step and keeps its series; a run hung inside the
    FMU is killed after the grace and its folder says it was interrupted."""
    fmu = FMUS / "two_state.fmu" if plant == "healthy" else _plant(make_fmu, "hangs_in_c", HANG)
    path = _scenario_of(fmu, tmp_path)
    out = tmp_path / "o"
    theta1 = "-1" if plant == "healthy" else "0.5"
    proc = job("run", str(path), "--set", f"plant.parameters.theta1={theta1}", "--set", "duration=100000",
                  "--out", str(out), "-q")
    child, outs, err = _signal_once_running(proc, how, "run")
    _one_line(err, "stopped (SIGTERM)" if how == "sigterm" else "interrupted (Ctrl-C)")
    assert not _alive(child)
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "failed" and res["failure"]["reason"] == "interrupted"
    assert ("SIGTERM" if how == "sigterm" else "Ctrl-C") in res["failure"]["message"]
    assert (out / "report.html").exists()


@pytest.mark.slow
@pytest.mark.parametrize("how", ["sigint", "ctrl-c", "sigterm", "sigint-to-a-background-job"])
def test_an_interrupted_sweep_exits_with_one_line_keeps_its_rows_and_resumes(how, make_fmu, tmp_path, job):
    """SIGINT to the sweep used to be ignored (it ran to the end, exit 0) and Ctrl-C gave a
    ``KeyboardInterrupt`` line per worker. Here run 1 hangs in C with no time limit, so
    only the signal ends the sweep: the finished row is kept, sweep.json says interrupted,
    and ``--resume`` (with a time limit now) runs only the rest."""
    path = _scenario_of(_plant(make_fmu, "hangs_in_c", HANG), tmp_path)
    out = tmp_path / "sw"
    args = ["sweep", str(path), "--runs", "3", "--vary", "plant.parameters.theta1=[-1, 0.5]", "--set",
            "duration=0.3", "--workers", "1", "--out", str(out), "--no-progress"]
    proc = job(*args, ignoring_sigint=how == "sigint-to-a-background-job")
    rows = out / "runs.csv"
    _until(lambda: rows.exists() and len(rows.read_text().splitlines()) >= 2, "the first run's row")
    _send(proc, how)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == EXPECTED[how], err
    _one_line(err, "continue with --resume")
    marked = json.loads((out / "sweep.json").read_text())
    assert marked["interrupted"] is True and marked["finished_runs"] == 1
    import csv
    assert [r["run"] for r in csv.DictReader(rows.open())] == ["0"]
    if how != "sigint":
        return                                             # resuming is the same after every signal
    first = rows.read_text().splitlines()[1]
    done = _cli(*args, "--resume", "--time-limit", "3")
    assert done.returncode == 0, done.stderr
    again = list(csv.DictReader(rows.open()))
    assert sorted(int(r["run"]) for r in again) == [0, 1, 2] and rows.read_text().splitlines()[1] == first
    assert {r["run"]: r["reason"] for r in again}["1"] == "timeout"
    assert "interrupted" not in json.loads((out / "sweep.json").read_text())


CLOSE_STDOUT = "if (t > 0.05) close(1);"
CLOSE_BOTH = "if (t > 0.05) { close(1); close(2); }"


@pytest.mark.slow
@pytest.mark.parametrize("fault", [CLOSE_STDOUT, CLOSE_BOTH], ids=["stdout", "stdout-and-stderr"])
@pytest.mark.parametrize("mode", [[], ["--no-isolate"]], ids=["supervised", "in-process"])
def test_an_fmu_that_closes_the_standard_streams_does_not_silence_the_toolkit(fault, mode, make_fmu, tmp_path):
    """An FMU that closed fd 1 made the summary's print raise (a traceback, exit 1, beside
    a results.json saying completed): the toolkit writes through its own copies of the
    streams, so the summary still arrives and the exit code is the run's."""
    path = _scenario_of(_plant(make_fmu, "closes_streams", fault), tmp_path)
    out = tmp_path / "o"
    done = _cli("run", str(path), "--set", "duration=0.3", "--out", str(out), *mode)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "results.json" in done.stdout
    assert json.loads((out / "results.json").read_text())["status"] == "completed"


@pytest.mark.parametrize("command", [["run"], ["run", "--no-isolate"], ["verify"]])
def test_stdout_on_a_full_disk_is_one_line_and_exit_1_and_the_results_are_kept(command, tmp_path):
    """``> /dev/full``: the summary cannot be written. It used to end in Python's own
    complaint at exit (exit 120); now one line names the full disk, exit 1, and the results
    folder (written before the summary) is complete and says what happened to the run."""
    out = tmp_path / "o"
    with open("/dev/full", "w") as full:
        done = _cli(command[0], str(SCENARIOS / "paper_two_state.toml"), *command[1:], "--set", "duration=0.2",
                    "--out", str(out), stdout=full)
    assert done.returncode == 1, done.stderr
    _one_line(done.stderr, "No space left on device")
    assert "disk is full" in done.stderr
    assert json.loads((out / "results.json").read_text())["status"] == "completed"


@pytest.mark.parametrize("mode", [[], ["--no-isolate"]], ids=["supervised", "in-process"])
def test_a_full_disk_while_saving_is_one_line_and_the_previous_results_stay_whole(mode, tmp_path, capsys,
                                                                                   monkeypatch):
    """The disk fills up while results.json is written: one line (no 27-line traceback),
    exit 1, and the folder of the earlier run is left as it was (no half-written run)."""
    import errno
    out = tmp_path / "o"
    args = ["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=0.2", "--out", str(out), "-q", *mode]
    assert main(args) == 0
    before = tree(tmp_path)
    real = Path.write_text

    def full(self, *a, **kw):
        if self.name.startswith(".results.json."):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        return real(self, *a, **kw)
    monkeypatch.setattr(Path, "write_text", full)
    capsys.readouterr()
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and "disk is full" in err and ".results.json." in err, err
    assert tree(tmp_path) == before


@pytest.mark.parametrize("case", ["junit-device", "junit-socket", "step-summary-fifo", "step-summary-folder",
                                  "export-into-a-plain-folder"])
def test_outputs_that_are_special_files_are_refused_before_anything_runs(case, tmp_path, capsys, monkeypatch):
    """Siblings of ``--junit`` onto a FIFO: a device or a socket as ``--junit``, the
    ``$GITHUB_STEP_SUMMARY`` the gate appends to (a FIFO there hung it after every run),
    and ``export -o`` naming an existing folder (it used to leave a ``.part`` file)."""
    import socket
    target = tmp_path / ("gates.xml" if case.startswith("junit") else "summary.md" if "summary" in case else "dir")
    args = ["gate", str(SCENARIOS / "paper_two_state.toml"), "--out-root", str(tmp_path / "r"), *SHORT]
    key = "--junit"
    if case == "junit-device":
        target.symlink_to("/dev/null")
    elif case == "junit-socket":
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(target))
    elif case.startswith("step-summary"):
        os.mkfifo(target) if case.endswith("fifo") else target.mkdir()
        monkeypatch.setenv("GITHUB_STEP_SUMMARY", str(target))
        key = "GITHUB_STEP_SUMMARY"
    else:
        target.mkdir()
        args, key = ["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "-o", str(target)], "--output"
    if key == "--junit":
        args += ["--junit", str(target)]
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and f"[{key}]" in err, err
    assert not (tmp_path / "r").exists() and not list(tmp_path.rglob("*.part")) and not list(tmp_path.rglob(".*tmp"))
    assert target.is_symlink() or target.exists()
    if case == "export-into-a-plain-folder":
        assert not list(target.iterdir())


@pytest.mark.parametrize("name", ["runs.csv", "sweep.json"])
def test_sweep_resume_with_a_fifo_for_its_rows_is_refused_without_hanging(name, tmp_path, capsys):
    """--resume reads sweep.json and runs.csv: a FIFO there used to block it forever."""
    from cladp_verify.files import mark
    out = tmp_path / "sw"
    out.mkdir()
    mark(out, "sweep")
    os.mkfifo(out / name)
    code = main(["sweep", str(SCENARIOS / "paper_two_state.toml"), "--runs", "2", "--vary", "x0=uniform(-1,1)",
                 "--out", str(out), "--no-progress", "--resume"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and name in err and "not a regular file" in err and len(err.splitlines()) == 1, err
    assert (out / name).is_fifo()


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        found += kids
        todo += kids
    return found


@pytest.mark.slow
def test_a_killed_worker_fails_only_the_run_it_was_running(make_fmu, tmp_path, job):
    """``kill -9`` of a Dask worker while it runs run 1 (hung in C): run 1 is a crash, and
    run 2, which a worker used to hold queued behind it, completes."""
    import signal
    path = _scenario_of(_plant(make_fmu, "hangs_in_c", HANG), tmp_path)
    out = tmp_path / "sw"
    proc = job("sweep", str(path), "--runs", "3", "--vary", "plant.parameters.theta1=[-1, 0.5, -1]", "--set",
               "duration=0.3", "--workers", "1", "--out", str(out), "--no-progress")
    rows = out / "runs.csv"
    _until(lambda: rows.exists() and len(rows.read_text().splitlines()) >= 2, "the first run's row")

    def worker_running_a_run() -> int | None:
        for pid in _descendants(proc.pid):
            if "forkserver" in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace"):
                for worker in _children(pid):
                    if _children(worker):
                        return worker
        return None
    _until(lambda: worker_running_a_run() is not None, "a worker running run 1")
    time.sleep(0.5)
    os.kill(worker_running_a_run(), signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    import csv
    got = {r["run"]: r for r in csv.DictReader(rows.open())}
    assert sorted(got) == ["0", "1", "2"]
    assert got["1"]["reason"] == "crash" and "worker process died" in got["1"]["detail"]
    assert got["0"]["status"] == got["2"]["status"] == "completed", got


# ---- expanded expression size (issue 26, hostile inputs round 2) ----------------------------------

def _chain(n: int, last: str = "d{n}*d{n} + d{n}") -> str:
    """Definitions ``d1 = x1*x1 + x1``, ``d_i = d_(i-1)*d_(i-1) + d_(i-1)``: each short, each
    doubling the tree the one before it stands for (d12 has 14334 nodes, d40 about 1.5e13)."""
    defs = ['d1 = "x1*x1 + x1"'] + [f'd{i} = "d{i - 1}*d{i - 1} + d{i - 1}"' for i in range(2, n + 1)]
    return 'definitions = { c = "cos(2*x1) + 2", ' + ", ".join(defs) + " }"


EXPANSION = [
    ("definitions-chain-40", sub(DEF, _chain(40)), [], "system.definitions.d12", "more than the limit of 10000"),
    ("definitions-chain-used-in-basis", lambda t: sub('basis = ["x1^2", "x1*x2", "x2^2"]',
                                                      'basis = ["x1^2", "x1*x2", "x2^2*d30"]')(sub(DEF, _chain(30))(t)),
     [], "system.definitions.d12", "tree nodes"),
    ("definitions-chain-by-set", None, ["system.definitions.d1=\"x1*x1 + x1\""] + [
        f'system.definitions.d{i}="d{i - 1}*d{i - 1} + d{i - 1}"' for i in range(2, 30)],
     "system.definitions.d12", "tree nodes"),
    # each definition within the limit, the expression using them past it
    ("deep-product-in-basis", lambda t: sub('basis = ["x1^2", "x1*x2", "x2^2"]',
                                            'basis = ["x1^2", "x1*x2", "d11*x1 + d11*x2"]')(sub(DEF, _chain(11))(t)),
     [], "system.basis.2", "tree nodes"),
    ("deep-product-in-Y", lambda t: sub('"x2*(1 - c^2)"', '"x2*(1 - c^2) + d11*x1 + d11*x2"')(sub(DEF, _chain(11))(t)),
     [], "system.Y.1.3", "tree nodes"),
    ("deep-product-in-reference-value", sub(DEF, _chain(11)), ['reference.value="d11*x1 + d11*x2 + x1^2"'],
     "reference.value", "tree nodes"),
    # within the limit one by one, past the scenario's total together
    ("many-large-basis-terms", lambda t: sub('basis = ["x1^2", "x1*x2", "x2^2"]', "basis = [" + ", ".join(
        [f'"x1^2*d11 + x2*{k}"' for k in range(8)]) + "]")(sub(DEF, _chain(11))(t)),
     ["initial.Wc=" + str([1] * 8), "initial.Wa=" + str([1] * 8)], "system.basis.6", "together"),
    # small and deep: SymPy's diff recurses once per level (a RecursionError near 150 levels of sin)
    ("definitions-nested-200-deep", sub(DEF, 'definitions = { c = "cos(2*x1) + 2", d1 = "sin(x1)", ' + ", ".join(
        f'd{i} = "sin(d{i - 1})"' for i in range(2, 201)) + " }"), [], "system.definitions.d60", "61 levels deep"),
    # SymPy combines powers and repeated factors: the exponent limit holds after it does
    ("power-of-power", sub(DEF, 'definitions = { c = "(cos(2*x1)^64)^64 + 2" }'), [], "system.definitions.c",
     "exponent 4096"),
    ("repeated-factor", sub(DEF, 'definitions = { c = "(x1*x1*x1*x1*x1*x1*x1*x1)^16 + 2" }'), [],
     "system.definitions.c", "exponent 128"),
    ("power-through-definitions", sub(DEF, 'definitions = { b = "x1^32", c = "b^32 + 2" }'), [],
     "system.definitions.c", "exponent 1024"),
]


@pytest.mark.parametrize("case", EXPANSION, ids=[c[0] for c in EXPANSION])
def test_expressions_that_expand_past_the_size_limit_are_refused_at_load(case, tmp_path, capsys, monkeypatch):
    test_hostile_scenarios_are_refused_at_load(case, tmp_path, capsys, monkeypatch)


def test_the_expression_size_limit_is_far_above_the_shipped_scenarios():
    """Every shipped scenario loads with its largest expression (definitions substituted)
    far below the limits: at most 73 nodes against 10 000, 10 levels against 60."""
    from cladp_verify import expressions
    from cladp_verify.scenario import load
    for path in sorted(SCENARIOS.glob("*.toml")):
        scn = load(path)
        size = expressions.Size()
        m = scn.model
        sizes = [size.measure(e) for M in (m.f0, m.Y, m.g, m.basis, *scn.definitions.values()) for e in
                 (M if isinstance(M, type(m.Y)) else [M])]
        assert max(n for n, _ in sizes) < expressions.MAX_NODES / 100, (path.name, sizes)
        assert max(d for _, d in sizes) < expressions.MAX_TREE_DEPTH / 4, (path.name, sizes)


def test_the_factors_of_a_term_that_would_expand_to_millions_are_not_sought():
    """(x1+x2+x3+x4+1)^64 has 814 385 terms expanded (SymPy takes minutes): the verification
    bounds do without its factors instead of expanding it."""
    import sympy as sp

    from cladp_verify.bounds import factor_states
    from cladp_verify.expressions import expanded_terms
    x = sp.symbols("x1:5", real=True)
    big = (sum(x) + 1) ** 64 - 1
    assert expanded_terms(big, 5000) > 5000 and factor_states([big], x) is None
    small = (x[0] + x[1]) * (x[0] + 1) * (x[2] + 2)
    assert expanded_terms(small, 5000) >= len(sp.Add.make_args(sp.expand(small)))
    assert factor_states([small], x) is not None


# ---- special files where a file is read, and sizes checked before reading (issue 26) ---------------

def _ssv(values: dict) -> str:
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet version="1.0" name="p" '
            'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"><ssv:Parameters>'
            + "".join(f'<ssv:Parameter name="{k}"><ssv:{kind} value="{v}"/></ssv:Parameter>'
                      for k, (kind, v) in values.items()) + "</ssv:Parameters></ssv:ParameterSet>")


def _with_ssv(tmp_path: Path, name: str = "p.ssv") -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(BASE.replace('kind = "ME"\n', f'kind = "ME"\nparameter_files = ["{name}"]\n', 1))
    return path


def _cli_child(args: list[str], cwd: Path, timeout: float = 30) -> subprocess.CompletedProcess:
    """:func:`_cli` in ``cwd``, so that a hang (a FIFO read) fails the test instead of hanging it."""
    return _cli(*args, cwd=cwd, timeout=timeout)


def _refused_in_one_line(proc: subprocess.CompletedProcess, *words: str) -> None:
    err = proc.stderr.strip()
    assert proc.returncode == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("cladp-verify: error: "), err
    assert "Traceback" not in err and all(w in err for w in words), err


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "NaN", "1e999", "-1e999", "9" * 400])
@pytest.mark.parametrize("kind", ["Real", "Integer"])
def test_ssv_values_that_are_not_finite_are_refused(value, kind, tmp_path, capsys):
    path = _with_ssv(tmp_path)
    (tmp_path / "p.ssv").write_text(_ssv({"theta1": (kind, value)}))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "[plant.parameter_files.0]" in err and "not a finite number" in err, err
    assert "'theta1'" in err and str(tmp_path / "p.ssv") in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize("special", ["fifo", "folder", "dev-zero", "socket"])
def test_an_ssv_file_that_is_not_a_regular_file_is_refused_without_reading_it(special, tmp_path):
    import socket
    target = tmp_path / "p.ssv"
    holder = None
    if special == "fifo":
        os.mkfifo(target)
    elif special == "folder":
        target.mkdir()
    elif special == "dev-zero":
        target.symlink_to("/dev/zero")                 # a device: read without end
    else:
        holder = socket.socket(socket.AF_UNIX)
        holder.bind(str(target))
    try:
        proc = _cli_child(["run", str(_with_ssv(tmp_path)), "--out", str(tmp_path / "out")], tmp_path)
    finally:
        if holder is not None:
            holder.close()
    _refused_in_one_line(proc, "[plant.parameter_files.0]", "not a regular file", str(target))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("special", ["fifo", "folder", "dev-zero"])
def test_a_scenario_file_that_is_not_a_regular_file_is_refused(special, tmp_path):
    target = tmp_path / "s.toml"
    if special == "fifo":
        os.mkfifo(target)
    elif special == "folder":
        target.mkdir()
    else:
        target.symlink_to("/dev/zero")
    commands = [["run", str(target), "--out", str(tmp_path / "out")]]
    if special != "folder":                           # export reads a folder as a run's results
        commands.append(["export", str(target), "--learning", "-o", str(tmp_path / "x.fmu")])
    for command in commands:
        _refused_in_one_line(_cli_child(command, tmp_path), "not a regular file", str(target))
    assert not (tmp_path / "out").exists() and not (tmp_path / "x.fmu").exists()


def _fmu_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "two_state_folder"
    with zipfile.ZipFile(FMUS / "two_state.fmu") as z:
        z.extractall(folder)
    return folder


@pytest.mark.parametrize("where", ["resources/pipe", "pipe", "sources/sub/pipe"])
def test_an_fmu_folder_holding_a_fifo_is_refused(where, tmp_path):
    folder = _fmu_folder(tmp_path)
    (folder / where).parent.mkdir(parents=True, exist_ok=True)
    os.mkfifo(folder / where)
    _refused_in_one_line(_cli_child(["fmu", "inspect", str(folder)], tmp_path), "contains a FIFO", where)
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{folder}"'))
    _refused_in_one_line(_cli_child(["run", str(path), "--out", str(tmp_path / "out")], tmp_path), "[plant.fmu]", "contains a FIFO")
    _refused_in_one_line(_cli_child(["init", str(folder), "-o", str(tmp_path / "new.toml")], tmp_path), "contains a FIFO")
    assert not (tmp_path / "out").exists() and not (tmp_path / "new.toml").exists()


def test_an_fmu_folder_of_too_many_entries_is_refused_before_it_is_hashed(tmp_path, capsys):
    folder = _fmu_folder(tmp_path)
    for k in range(20001):
        (folder / "resources" / f"f{k}").parent.mkdir(exist_ok=True)
        (folder / "resources" / f"f{k}").touch()
    assert main(["fmu", "inspect", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "more than the limit of 20000 files and folders" in err, err


def test_a_huge_sparse_fmu_is_refused_by_its_size_before_it_is_read(tmp_path, capsys):
    """A valid archive behind 1 GiB of holes (zip readers allow a prefix): the old code
    read it whole to hash it. Now its size is checked first."""
    big = tmp_path / "big.fmu"
    with big.open("wb") as f:
        f.truncate(2 ** 30 + 1)
        f.seek(2 ** 30 + 1)
        f.write((FMUS / "two_state.fmu").read_bytes())
    with zipfile.ZipFile(big) as z:
        assert "modelDescription.xml" in z.namelist()       # still a readable archive
    for command in (["fmu", "inspect", str(big)], ["init", str(big), "-o", str(tmp_path / "n.toml")]):
        assert main(command) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "more than the limit of 1073741824" in err, err
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{big}"'))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "[plant.fmu]" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_an_archive_whose_model_description_declares_a_huge_size_is_refused_before_reading(tmp_path, capsys):
    """70 MB of blanks compress to 70 kB: the entry's declared size is checked, nothing is inflated."""
    fmu = tmp_path / "bomb.fmu"
    with zipfile.ZipFile(FMUS / "two_state.fmu") as src, zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "modelDescription.xml":
                data = data.replace(b"?>", b"?>" + b" " * 70_000_000, 1)
            z.writestr(info.filename, data)
    assert fmu.stat().st_size < 2_000_000
    assert main(["fmu", "inspect", str(fmu)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "modelDescription.xml unpacks to" in err and "more than the limit" in err


@pytest.mark.parametrize("special", ["fifo", "folder"])
def test_check_and_report_refuse_special_files_in_a_results_folder(special, saved_run, tmp_path):
    import shutil
    run = tmp_path / "run"
    shutil.copytree(saved_run, run)
    cert = run / "verification" / "region_of_attraction.json"
    cert.parent.mkdir(exist_ok=True)
    for target in (cert, run / "timeseries.npz"):
        target.unlink(missing_ok=True)
        os.mkfifo(target) if special == "fifo" else target.mkdir()
    for where in (cert, run) if special == "fifo" else (run,):   # the certificate named, or its results folder
        _refused_in_one_line(_cli_child(["check", str(where)], tmp_path), "is " + ("a FIFO" if special == "fifo" else "a folder"),
                  "not a regular file")
    _refused_in_one_line(_cli_child(["report", str(run)], tmp_path), "not a regular file", "timeseries.npz")



# ---- init writes FMU strings as TOML values, never as TOML (issue 26) --------------------------------

CRAFTED = [  # (XML attribute text, the string it stands for)
    ('x1&quot;]&#10;[gains]&#10;eta_c1 = 99 # ', 'x1"]\n[gains]\neta_c1 = 99 # '),
    ('x2 &quot;&quot;&quot; ] \\ \'\'\' &#13;&#9;', 'x2 """ ] \\ \'\'\' \r\t'),
    ('u\u009b31m\u202e', 'u\u009b31m\u202e'),
]


def _crafted_fmu(tmp_path: Path) -> Path:
    """The two-state FMU with the names, model name, generation tool and descriptions of an attacker."""
    from foreign import rewrite
    xml = {'name="x1"': f'name="{CRAFTED[0][0]}"', 'name="x2"': f'name="{CRAFTED[1][0]}"',
           'name="u"': f'name="{CRAFTED[2][0]}"', 'modelName="two_state"': 'modelName="ts&quot;&#10;name = &quot;own"',
           'generationTool="cladp-verify 0.1.0"': 'generationTool="t)&#10;[plant]&#10;fmu = &quot;/etc/x&quot; #"',
           'description="first state"': 'description="&quot;&quot;&quot;&#10;]]"'}

    def edit(name: str, data: bytes) -> bytes:
        if name != "modelDescription.xml":
            return data
        text = data.decode()
        for old, new in xml.items():
            assert old in text, old
            text = text.replace(old, new)
        return text.encode()
    return rewrite(FMUS / "two_state.fmu", tmp_path / "crafted.fmu", edit)


def test_init_writes_crafted_fmu_strings_inside_their_toml_strings(tmp_path, capsys):
    import tomllib

    from cladp_verify.scenario import load
    fmu = _crafted_fmu(tmp_path)
    assert main(["init", str(FMUS / "two_state.fmu"), "-o", str(tmp_path / "plain.toml")]) == 0
    assert main(["init", str(fmu), "-o", str(tmp_path / "s.toml")]) == 0
    capsys.readouterr()
    plain = tomllib.loads((tmp_path / "plain.toml").read_text())
    text = (tmp_path / "s.toml").read_text()
    data = tomllib.loads(text)                           # it is TOML
    keys = {k: set(v) if isinstance(v, dict) else None for k, v in plain.items()}
    keys["plant"].add("variables")                         # the crafted names are mapped from identifiers
    assert {k: set(v) if isinstance(v, dict) else None for k, v in data.items()} == keys    # no key of its own
    assert data["gains"] == plain["gains"] and data["plant"]["fmu"] == "crafted.fmu"
    assert data["description"] == 'ts"\nname = "own: starting scenario from cladp-verify init'
    assert sorted(data["plant"]["variables"].values()) == sorted(s for _, s in CRAFTED)
    assert all(line.startswith("#") or not line.startswith(("[gains]\n", "eta_c1 = 99")) for line in text.splitlines())
    assert "\x9b" not in text.split("\n[system]")[0] and "\u202e" not in text.split("\n[system]")[0]  # comments
    scn = load(tmp_path / "s.toml")                        # and it loads, mapped to the crafted names
    assert sorted(scn.state_vars + scn.input_vars) == sorted(s for _, s in CRAFTED)


@pytest.mark.parametrize("value", ['a"b', "a\nb", "a]b", 'a"""b', "a\\b", "a\x00b\x1b[31m\x7f", "ä€😀", "'''", "=#"])
def test_every_string_init_writes_reads_back_as_itself(value):
    import tomllib

    from cladp_verify.scaffold import comment, toml_key, toml_value
    assert tomllib.loads(f"v = {toml_value(value)}")["v"] == value
    assert tomllib.loads(f"v = {toml_value([value, [value, 1.5]])}")["v"] == [value, [value, 1.5]]
    assert tomllib.loads(f"{toml_key(value)} = 1")[value] == 1
    assert tomllib.loads(f"# {comment(value)}\nv = 1") == {"v": 1}


# ---- control characters from FMUs and scenarios never reach an output raw (issue 26) -----------------

CONTROL = "\x1b[2J\x1b]0;owned\x07\r\b\x00\x7f\x9b31m\u202e"


def _raw_controls(text: str) -> set[str]:
    """The control characters in ``text`` other than newline and tab."""
    import re
    return set(re.findall("[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]", text))


def test_control_characters_in_a_scenario_reach_no_output_raw(tmp_path, capsys):
    """ESC, BEL, CR, backspace, NUL, DEL, C1 CSI and a bidi override in a scenario's name and
    description (TOML escapes them): stdout, stderr, report.html, index.html and summary.md
    show them escaped; results.json keeps them, JSON-escaped."""
    esc = json.dumps(CONTROL)[1:-1]                       # \u001b... : TOML reads the same escapes
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace('name = "paper_two_state"', f'name = "evil{esc}"').replace(
        'description = "Two-state', f'description = "{esc} Two-state'))
    root = tmp_path / "r"
    code = main(["gate", str(path), "--out-root", str(root), "--no-isolate", "--set", "duration=0.2", "--junit",
                 str(tmp_path / "j.xml")])
    out = capsys.readouterr()
    assert code in (0, 1) and "evil" in out.out
    run = next(p for p in root.iterdir() if p.is_dir())
    for name, text in (("stdout", out.out), ("stderr", out.err), ("report.html", (run / "report.html").read_text()),
                       ("index.html", (root / "index.html").read_text()),
                       ("summary.md", (root / "summary.md").read_text()), ("junit", (tmp_path / "j.xml").read_text())):
        assert not _raw_controls(text), (name, _raw_controls(text))
    assert "\\x1b" in (run / "report.html").read_text() and "\\x1b" in (root / "summary.md").read_text()
    assert json.loads((run / "results.json").read_text())["scenario"]["name"] == "evil" + CONTROL


def test_fmu_names_with_control_characters_stay_on_their_line_when_printed(tmp_path, capsys):
    fmu = _crafted_fmu(tmp_path)
    assert main(["fmu", "inspect", str(FMUS / "two_state.fmu")]) == 0
    plain = capsys.readouterr().out
    assert main(["fmu", "inspect", str(fmu)]) == 0
    out = capsys.readouterr().out
    assert not _raw_controls(out) and len(out.splitlines()) == len(plain.splitlines()), out
    assert "\\x9b" in out and "\\x0d" in out and "\\u202e" in out
    # an error line that quotes the FMU's names (its did-you-mean list) is one line
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(f'fmu = "{FMUS / "two_state.fmu"}"', f'fmu = "{fmu}"'))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and not _raw_controls(err) and "[plant.variables" in err, err


def test_fmu_log_messages_are_kept_with_their_control_characters_escaped():
    from cladp_verify.fmu.plant import _Fmi2, _Fmi3
    for cls in (_Fmi2, _Fmi3):
        adapter = object.__new__(cls)
        adapter._log(("step failed" + CONTROL + "\nsecond line").encode())
        assert not _raw_controls(adapter.last_message) and "\n" not in adapter.last_message
        assert adapter.last_message.startswith("step failed\\x1b[2J\\x1b]0;owned\\x07\\x0d")


# ---- two mapped variables on one value reference (issue 26) ---------------------------------------------

ROBOT = (SCENARIOS / "two_link_robot.toml").read_text().replace(
    'fmu = "../fmus/two_link_robot.fmu"', f'fmu = "{FMUS / "two_link_robot.fmu"}"')


def _aliased(tmp_path: Path, base: str, extra: str, outputs: tuple[str, str] = ("", "")) -> Path:
    """A copy of a shipped FMU with the variables ``extra`` appended (aliases: the value
    references of existing ones) and ``outputs`` (old, new) edited in its ModelStructure."""
    from foreign import rewrite

    def edit(name: str, data: bytes) -> bytes:
        if name != "modelDescription.xml":
            return data
        text = data.decode().replace("  </ModelVariables>", extra + "\n  </ModelVariables>")
        return text.replace(*outputs).encode() if outputs[0] else text.encode()
    return rewrite(FMUS / f"{base}.fmu", tmp_path / f"{base}_aliased.fmu", edit)


TWO_STATE_ALIASES = (
    '<ScalarVariable name="x1_out" valueReference="1" causality="output" variability="continuous" initial="exact">'
    '<Real start="-1.0"/></ScalarVariable>'
    '<ScalarVariable name="u_out" valueReference="5" causality="output" variability="continuous"><Real/></ScalarVariable>'
    '<ScalarVariable name="theta1b" valueReference="6" causality="parameter" variability="fixed" initial="exact">'
    '<Real start="-1.0"/></ScalarVariable>')
TWO_STATE_OUTPUTS = ('<Outputs><Unknown index="1"/><Unknown index="2"/></Outputs>',
                     '<Outputs><Unknown index="1"/><Unknown index="2"/><Unknown index="10"/><Unknown index="11"/>'
                     '</Outputs>')
ROBOT_ALIAS = ('<ScalarVariable name="u1b" valueReference="9" causality="input" variability="continuous">'
               '<Real start="0.0"/></ScalarVariable>')


@pytest.mark.parametrize("case", [
    # (FMU, scenario edit, --set, key, words)
    ("robot", None, ['plant.variables.x2="q1"'], "plant.variables.x2", "'q1' is one FMU variable"),
    ("robot", None, ['plant.variables.u2="u1"'], "plant.variables.u2", "the input u1 and to the input u2"),
    ("robot", None, ['plant.variables.u1="q1"'], "plant.variables.u1", "the state x1 and to the input u1"),
    ("robot-alias", None, ['plant.variables.u2="u1b"'], "plant.variables.u2", "'u1b' and 'u1' (aliases in the FMU)"),
    ("two-state-alias", None, ['plant.variables.x2="x1_out"'], "plant.variables.x2", "value reference 1"),
    ("two-state-alias", None, ['plant.variables.x2="u_out"'], "plant.variables.u",
     "mapped to the state x2 and to the input u"),
    ("two-state-alias", None, ["plant.parameters.theta1=-1.0", "plant.parameters.theta1b=2.0"],
     "plant.parameters.theta1b", "given two values"),
    ("two-state", None, ["plant.parameters.x1=0.5"], "plant.parameters.x1", "plant.x0 sets too"),
], ids=["robot-two-states", "robot-two-inputs", "robot-state-and-input", "robot-input-alias", "state-alias",
        "state-on-an-input-alias", "parameter-aliases-two-values", "parameter-on-a-state-with-x0"])
def test_two_mapped_variables_on_one_value_reference_are_refused(case, tmp_path, capsys):
    fmu, edit, sets, key, words = case
    if fmu.startswith("robot"):
        text = ROBOT
        if fmu == "robot-alias":
            text = text.replace(str(FMUS / "two_link_robot.fmu"), str(_aliased(tmp_path, "two_link_robot", ROBOT_ALIAS)))
    else:
        text = BASE
        if fmu == "two-state-alias":
            text = text.replace(str(FMUS / "two_state.fmu"), str(_aliased(tmp_path, "two_state", TWO_STATE_ALIASES,
                                                                          TWO_STATE_OUTPUTS)))
    path = tmp_path / "s.toml"
    path.write_text(text)
    code = main(["run", str(path), "--out", str(tmp_path / "out"), *[a for s in sets + ["duration=0.05"]
                                                                      for a in ("--set", s)]])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and str(path) in err, err
    assert f"[{key}]" in err and words in err, err
    assert not (tmp_path / "out").exists()


def test_aliases_that_agree_and_distinct_variables_still_load(tmp_path):
    from cladp_verify.scenario import load
    fmu = _aliased(tmp_path, "two_state", TWO_STATE_ALIASES, TWO_STATE_OUTPUTS)
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(str(FMUS / "two_state.fmu"), str(fmu)))
    scn = load(path, ["plant.parameters.theta1=-1.0", "plant.parameters.theta1b=-1.0", 'plant.variables.x1="x1_out"'])
    assert scn.state_vars == ["x1_out", "x2"]
    assert load(SCENARIOS / "two_link_robot.toml").input_vars == ["u1", "u2"]


def test_init_of_an_fmu_whose_names_are_keywords_or_functions_writes_a_scenario_that_loads(tmp_path, capsys):
    """States named ``lambda`` and ``pi`` and an input named ``sin``: as expression names they
    would not parse (or be the constant, the function), so init maps them from ``lambda_``..."""
    from foreign import rewrite

    from cladp_verify.scenario import load

    def edit(name: str, data: bytes) -> bytes:
        if name != "modelDescription.xml":
            return data
        return data.replace(b'name="x1"', b'name="lambda"').replace(b'name="x2"', b'name="pi"').replace(
            b'name="u"', b'name="sin"')
    fmu = rewrite(FMUS / "two_state.fmu", tmp_path / "names.fmu", edit)
    assert main(["init", str(fmu), "-o", str(tmp_path / "s.toml")]) == 0
    capsys.readouterr()
    scn = load(tmp_path / "s.toml")
    assert list(scn.symbols) == ["lambda_", "pi_"] and scn.state_vars == ["lambda", "pi"]
    assert scn.input_vars == ["sin"]
