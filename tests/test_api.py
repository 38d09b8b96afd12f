"""The Python API, named results with units, outputs, progress and the CLI's CI semantics
(issue: a Python API for notebooks, named results with units, progress, and CI semantics)."""
from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from shipped import FMUS, ROOT, SCENARIOS

import cladp_verify as cv
from cladp_verify import results
from cladp_verify.cli import main
from cladp_verify.report import page_figures

DC = SCENARIOS / "dc_motor_lqr.toml"


@pytest.fixture(scope="module")
def dc_run():
    return cv.run(cv.load(DC, ["duration=2"]))


def test_run_returns_judged_results_and_writes_nothing(dc_run, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = cv.run(str(DC), ["duration=0.5"])
    assert isinstance(res, cv.Results) and res.gates and res.reference is not None
    assert not any(tmp_path.iterdir())                          # nothing written unless asked
    assert dc_run.passed == all(g.passed for g in dc_run.gates) and dc_run.status == "completed"


def test_named_columns_with_the_fmus_units(dc_run):
    """The DC motor FMU declares angle rad, speed rad/s, current A, u V."""
    df = dc_run.to_pandas()
    assert list(df.columns[:5]) == ["time", "x.x1", "x.x2", "x.x3", "u.u"]
    assert df.attrs["units"]["x.x1"] == "rad" and df.attrs["units"]["x.x2"] == "rad/s"
    assert df.attrs["units"]["x.x3"] == "A" and df.attrs["units"]["u.u"] == "V"
    assert "theta.b_over_J" in df.columns and "Wc.x1^2" in df.columns
    ts = dc_run.timeseries
    assert ts.dtype.names[:2] == ("time", "x.x1")
    assert np.array_equal(ts["x.x2"], dc_run.series["x"][:, 1]) and np.array_equal(df["Wc.x1^2"], ts["Wc.x1^2"])
    assert dc_run.names.display("x", 3) == ["x1 (angle)", "x2 (speed)", "x3 (current)"]


def test_plot_has_names_and_units(dc_run):
    fig = dc_run.plot(("x", "u"))
    # the axis's units in the order of the states (x1 angle, x2 speed, x3 current), not sorted
    assert fig.axes[0].get_ylabel() == "states [rad, rad/s, A]" and fig.axes[1].get_ylabel() == "control inputs [V]"
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["x1 (angle) [rad]", "x2 (speed) [rad/s]", "x3 (current) [A]"]
    one = dc_run.plot(("x.x2", "Wc"))                         # a column, named as in the quantity's legend
    assert one.axes[0].get_ylabel() == "states [rad/s]"
    assert [t.get_text() for t in one.axes[0].get_legend().get_texts()] == ["x2 (speed) [rad/s]"]
    assert [a.get_ylabel() for a in dc_run.plot().axes] == ["states [rad, rad/s, A]", "control inputs [V]",
                                                            "critic weights", "parameter estimates"]
    assert len(dc_run.plot("Wc").axes) == 1                   # a string is one key, not its letters


@pytest.mark.parametrize("keys, named", [(("nope",), "unknown quantity 'nope'"),
                                         (("x", "nope", "Wc2"), "unknown quantities 'nope', 'Wc2'"),
                                         ((), "no quantity given")])
def test_plot_names_an_unknown_quantity_and_the_known_ones(dc_run, keys, named):
    with pytest.raises(ValueError) as e:
        dc_run.plot(keys)
    message = str(e.value)
    assert "\n" not in message and named in message
    recorded = message.split("this run recorded ")[1].split(" (")[0].split(", ")
    assert recorded == [k for k in results.SERIES if k in dc_run.series and k != "t"]
    assert {"x", "u", "Wc", "theta", "bellman_error"} <= set(recorded)


def test_repr_is_one_short_line_and_results_is_in_dir(dc_run):
    text = repr(dc_run)
    assert "\n" not in text and len(text) < 300, text           # not the arrays (23575 characters before)
    assert text.startswith("<Results 'dc_motor_lqr': completed, t = 2 of 2 s, ")
    passed = sum(g.passed for g in dc_run.gates)
    failed = sum(g.evaluated and not g.passed for g in dc_run.gates)
    skipped = sum(not g.evaluated for g in dc_run.gates)
    assert f"gates {passed} pass, {failed} FAIL, {skipped} not evaluated" in text
    assert text.endswith("PASS>" if dc_run.passed else "FAIL>")
    Wc = dc_run.final.critic_weights
    assert "final Wc [" + ", ".join(f"{w:.4g}" for w in Wc) + "]" in text and len(Wc) == 6
    assert "Results" in dir(cv) and "Path" not in dir(cv)     # the lazily imported class, not the hints' helpers
    many = results.Results(scenario=results.ScenarioInfo("big"), status="failed", series={},
                           final=results.Final(time=0.5, critic_weights=np.arange(40.0)),
                           settings=results.Settings(duration=3.0), fmu={},
                           failure=results.Failure("diverged", "|x| > 1e6", 0.5))
    assert repr(many) == ("<Results 'big': failed (diverged), t = 0.5 of 3 s, 0 s wall; final Wc [0, 1, 2, ..., 37, "
                          "38, 39] (40 weights); no gates; FAIL>")


def test_save_refuses_an_unknown_format(dc_run, tmp_path):
    with pytest.raises(ValueError, match="unknown series format 'xlsx'; known: npz, csv, parquet"):
        dc_run.save(tmp_path / "r", fmt="xlsx")
    assert not (tmp_path / "r").exists()


def test_repr_html_shows_the_verdict_and_gates(dc_run):
    html = dc_run._repr_html_()
    assert "dc_motor_lqr" in html and ("PASS" in html or "FAIL" in html)
    assert all(g.name in html for g in dc_run.gates) and "&lt;=" in html


def test_save_report_and_load_back(dc_run, tmp_path):
    dc_run.save(tmp_path / "r")
    back = results.load(tmp_path / "r")
    assert back.names == dc_run.names and back.as_dict() == dc_run.as_dict()
    page = dc_run.report(tmp_path / "one.html")
    html = page.read_text()
    assert html.startswith("<!DOCTYPE html>") and "Plotly.newPlot" in html and "src=\"plotly.min.js\"" not in html
    names = [t.get("name") for f in page_figures(html) for t in f["data"]]
    assert "x1 (angle) [rad]" in names and "<math" in html                  # legends with units; MathML


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_csv_and_parquet_read_back_and_report_with_plots(dc_run, tmp_path, fmt):
    out = tmp_path / fmt
    from cladp_verify import pipeline
    pipeline.save(dc_run, out, fmt)
    assert (out / f"timeseries.{fmt}").exists() and not (out / "timeseries.npz").exists()
    back = results.load(out)
    for key in ("t", "x", "Wc", "theta", "gamma_norm"):
        assert np.allclose(back.series[key], dc_run.series[key], rtol=1e-15, atol=0), key
    html = (out / "report.html").read_text()
    names = [t.get("name") for f in page_figures(html) for t in f["data"]]
    assert "plot-states" in html and "x1 (angle) [rad]" in names           # the plots are there


def test_csv_is_what_fmpys_tools_read(dc_run, tmp_path):
    from fmpy.util import read_csv
    dc_run.save(tmp_path / "c", "csv")
    r = read_csv(str(tmp_path / "c" / "timeseries.csv"))
    assert r.dtype.names[0] == "time" and np.allclose(r["x.x1"], dc_run.series["x"][:, 0])


def test_ssv_parameter_files_set_the_true_plant(tmp_path):
    """The DC motor's p[1..5] from an SSV file; plant.parameters wins over it."""
    ssv = tmp_path / "motor.ssv"
    values = {"p[1]": 0.02, "p[2]": 0.1, "p[3]": 0.01, "p[4]": 1.0, "p[5]": 0.5}
    ssv.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet version="1.0" name="motor" '
                   'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"><ssv:Parameters>'
                   + "".join(f'<ssv:Parameter name="{k}"><ssv:Real value="{v}"/></ssv:Parameter>' for k, v in
                             values.items()) + "</ssv:Parameters></ssv:ParameterSet>")
    text = DC.read_text().replace('fmu = "../fmus/dc_motor.fmu"', f'fmu = "{FMUS / "dc_motor.fmu"}"')
    text = text.replace('parameters = { "p[1]" = 0.01, "p[2]" = 0.1, "p[3]" = 0.01, "p[4]" = 1.0, "p[5]" = 0.5 }',
                        f'parameter_files = ["{ssv.name}"]\nparameters = {{ "p[5]" = 0.25 }}')
    path = tmp_path / "dc.toml"
    path.write_text(text)
    scn = cv.load(path)
    assert scn.config.plant.parameters == {**values, "p[5]": 0.25}
    ref = cv.run(scn, ["duration=0.01"]).reference
    assert np.isclose(ref.detail["A"][1][1], -0.1 / 0.02) and np.isclose(ref.detail["B"][2][0], 1 / 0.25)
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(ssv.name, "missing.ssv"))
    from cladp_verify.errors import InputError
    with pytest.raises(InputError, match="not found"):
        cv.load(bad)


# ---- CLI semantics ------------------------------------------------------------------------------

def test_run_strict_exits_1_when_a_gate_fails(tmp_path, capsys):
    args = ["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=0.5", "--out", str(tmp_path / "r")]
    assert main(args) == 0                                        # the run completed
    assert main(args + ["--strict"]) == 1                         # but a gate failed
    out = capsys.readouterr().out
    assert "<= 0.001" in out and "FAIL" in out and "s wall, of which simulation" in out


def test_global_flags_after_the_command_and_help_with_examples(tmp_path, capsys):
    code = main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=0.2", "--out",
                 str(tmp_path / "q"), "-q"])
    assert code == 0 and capsys.readouterr().err == ""
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "examples:" in capsys.readouterr().out


def _verdict_and_gates(out: str, folder: Path) -> tuple[str, list]:
    lines = out.rstrip("\n").splitlines()
    return lines[-1], json.loads((folder / "results.json").read_text())["gates"]


def test_run_ends_its_summary_with_the_overall_verdict(tmp_path, capsys):
    # the counts checked against the gates of results.json
    fail = tmp_path / "fail"                                      # 1 s: the critic has not converged
    assert main(["run", str(DC), "--set", "duration=1", "--out", str(fail)]) == 0
    line, gates = _verdict_and_gates(capsys.readouterr().out, fail)
    failed = sum(not g["passed"] and g["evaluated"] for g in gates)
    assert failed >= 1 and all(g["evaluated"] for g in gates)
    assert line == f"verdict: FAIL ({failed} of {len(gates)} gates failed); exit code 0 without --strict"
    assert main(["run", str(DC), "--set", "duration=1", "--out", str(fail), "--strict", "--no-isolate"]) == 1
    line, _ = _verdict_and_gates(capsys.readouterr().out, fail)
    assert line == f"verdict: FAIL ({failed} of {len(gates)} gates failed)"
    ok = tmp_path / "ok"                                          # its 10 s: every gate passes
    assert main(["run", str(SCENARIOS / "first_order_conditions.toml"), "--out", str(ok), "--no-isolate"]) == 0
    line, gates = _verdict_and_gates(capsys.readouterr().out, ok)
    assert all(g["passed"] for g in gates) and line == f"verdict: PASS ({len(gates)} of {len(gates)} gates passed)"
    short = tmp_path / "short"                                    # 1 s: too short for a gate's `after`
    assert main(["run", str(SCENARIOS / "first_order_conditions.toml"), "--set", "duration=1", "--out", str(short),
                 "--no-isolate"]) == 0
    line, gates = _verdict_and_gates(capsys.readouterr().out, short)
    skipped = sum(not g["evaluated"] for g in gates)
    assert skipped >= 1 and not any(g["evaluated"] and not g["passed"] for g in gates)
    assert line == f"verdict: FAIL ({skipped} of {len(gates)} gates not evaluated); exit code 0 without --strict"


def test_the_overall_verdict_of_a_failed_run_and_of_no_gates():
    from cladp_verify.gatekinds import overall
    gates = [{"passed": True}, {"passed": False, "evaluated": True}, {"passed": False, "evaluated": False}]
    assert overall("failed", gates) == "FAIL (the run failed; 1 of 3 gates passed)"
    assert overall("completed", gates) == "FAIL (1 of 3 gates failed, 1 not evaluated)"
    assert overall("completed", gates[:1]) == "PASS (1 of 1 gate passed)"
    assert overall("completed", []) == "PASS (completed, no gates)"


def _commands(parser, prefix=()):
    """Every command of the parser, the nested ``fmu inspect`` too, as argument lists."""
    import argparse
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from _commands(sub, (*prefix, name))


def test_every_command_takes_the_global_flags_and_has_examples(capsys):
    from cladp_verify.cli import _parser
    commands = list(_commands(_parser()))
    assert {("run",), ("gate",), ("fmu",), ("fmu", "inspect"), ("fmu", "build"), ("simulate",)} <= set(commands)
    for command in commands:
        with pytest.raises(SystemExit) as e:
            main([*command, "--help"])
        out = capsys.readouterr().out
        assert e.value.code == 0 and "\nexamples:\n  cladp-verify " in out, command
        assert "cladp-verify " + " ".join(command) + " " in out.split("\nexamples:\n")[1], command
        assert all(flag in out for flag in ("--debug", "--quiet", "--verbose")), command


def test_fmu_inspect_takes_the_global_flags(capsys):
    from cladp_verify.errors import InputError
    assert main(["fmu", "inspect", str(FMUS / "dc_motor.fmu"), "--debug", "-v"]) == 0
    assert main(["fmu", "--debug", "inspect", str(FMUS / "dc_motor.fmu"), "-q"]) == 0
    assert "dc_motor" in capsys.readouterr().out
    with pytest.raises(InputError):                           # --debug there shows the traceback
        main(["fmu", "inspect", str(FMUS / "missing.fmu"), "--debug"])
    assert main(["fmu", "inspect", str(FMUS / "missing.fmu")]) == 2
    assert "missing.fmu" in capsys.readouterr().err


def test_debug_after_the_subcommand_shows_the_traceback(tmp_path):
    from cladp_verify.errors import InputError
    with pytest.raises(InputError):
        main(["run", str(tmp_path / "missing.toml"), "--debug"])


@pytest.mark.slow
def test_ctrl_c_ends_with_one_line_and_keeps_the_results_so_far(tmp_path, capsys, monkeypatch):
    from cladp_verify import cli

    def interrupting(label):
        def progress(k, n):
            if k >= 2000:
                raise KeyboardInterrupt
        return progress, lambda: None
    monkeypatch.setattr(cli, "progress_bar", interrupting)
    out = tmp_path / "r"
    code = main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out)])
    assert code == 130
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "failed" and res["failure"]["reason"] == "interrupted"
    assert 1.9 < res["final"]["time"] < 2.1 and (out / "report.html").exists()
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.slow
def test_sweep_min_success_exits_1_below_the_rate(tmp_path):
    args = ["sweep", str(SCENARIOS / "paper_two_state.toml"), "--runs", "2", "--set", "duration=0.3",
            "--out", str(tmp_path / "s"), "--workers", "1", "--no-progress"]
    assert main(args) == 0                                        # a sweep reports; it does not judge
    assert main(args + ["--min-success", "0.5"]) == 1             # no run passes every gate in 0.3 s
    assert main(args + ["--min-success", "1.5"]) == 2


@pytest.mark.slow
def test_junit_has_errors_for_failed_runs_skips_and_real_times(tmp_path):
    """A diverged run is one <error> (the run) and its gates <skipped>, not eight failures;
    a completed run's failed gate is a <failure>; suites carry the scenario's wall time."""
    junit = tmp_path / "j.xml"
    bad = ["--set", "initial.Wa=[1, 1, -5]", "--set", "initial.Wc=[1, 1, -5]", "--set", "plant.divergence_limit=50"]
    code = main(["gate", str(SCENARIOS / "paper_two_state.toml"), *bad, "--out-root", str(tmp_path / "g"),
                 "--junit", str(junit)])
    assert code == 1
    suite = ET.parse(junit).getroot().find("testsuite")
    run = suite.find("testcase[@name='run']")
    assert run.find("error") is not None and float(suite.get("time")) > 0
    gates = [c for c in suite.findall("testcase") if c.get("name") != "run"]
    assert gates and all(c.find("skipped") is not None for c in gates)
    assert int(suite.get("errors")) == 1 and int(suite.get("failures")) == 0


@pytest.mark.slow
def test_gate_reports_are_self_contained_and_share_no_script(tmp_path):
    root = tmp_path / "g"
    main(["gate", str(SCENARIOS / "paper_two_state.toml"), str(SCENARIOS / "mass_spring_damper_lqr.toml"),
          "--set", "duration=0.5", "--out-root", str(root), "-q"])
    assert not (root / "plotly.min.js").exists()
    for name in ("paper_two_state", "mass_spring_damper_lqr"):
        html = (root / name / "report.html").read_text()
        assert "<script src=" not in html and 'id="plotly-packed"' in html and len(html.encode()) < 1_000_000
    index = (root / "index.html").read_text()
    assert index.count('class="spark"') >= 2 and "runs passed" in index
    history = [json.loads(line) for line in (root / "history.jsonl").read_text().splitlines()]
    assert {h["name"] for h in history} == {"paper_two_state", "mass_spring_damper_lqr"}


def test_failure_banner_says_the_time_once_and_none_is_na(tmp_path):
    out = tmp_path / "f"
    main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "initial.Wa=[1, 1, -5]", "--set",
          "initial.Wc=[1, 1, -5]", "--set", "plant.divergence_limit=50", "--out", str(out)])
    html = (out / "report.html").read_text()
    banner = html.split('<p class="warn">Run failed', 1)[1].split("</p>", 1)[0]
    assert banner.count("at t =") == 1 and ">None<" not in html


def _executed(name: str):
    """examples/NAME executed top to bottom in a Jupyter kernel (nbclient), from examples/."""
    import nbformat
    from nbclient import NotebookClient
    nb = nbformat.read(ROOT / "examples" / name, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT / "examples")}}
                   ).execute()
    return nb


def _texts(nb) -> str:
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    return "".join(o.get("text", "") + o.get("data", {}).get("text/plain", "") for o in outputs)


@pytest.mark.parametrize("name", ["quickstart.ipynb", "scenario_in_code.ipynb"])
def test_example_notebooks_are_committed_with_their_passing_outputs(name):
    """What GitHub shows of a notebook is its committed outputs: every code cell has run,
    without an error, in order, and the run's verdict shown there is PASS."""
    import nbformat
    nb = nbformat.read(ROOT / "examples" / name, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
    assert not any(o.output_type == "error" for c in code for o in c.outputs)
    assert "gates 4 pass, 0 FAIL, 0 not evaluated; PASS>" in _texts(nb)


@pytest.mark.slow
def test_example_notebook_runs_top_to_bottom_with_names_and_units():
    """examples/quickstart.ipynb, executed in a Jupyter kernel: a plot image, the axes and
    legends with the FMU's names and units from the API alone, and every gate passed (its
    last cell asserts res.passed; the verdict is read here too)."""
    nb = _executed("quickstart.ipynb")
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert any("image/png" in o.get("data", {}) for o in outputs)
    text = _texts(nb)
    assert "x1 (angle) [rad]" in text and "control inputs [V]" in text and "'x.x2': 'rad/s'" in text
    assert any("text/html" in o.get("data", {}) and "gate" in o["data"]["text/html"] for o in outputs)
    assert "gates 4 pass, 0 FAIL, 0 not evaluated; PASS>" in text
    assert "('critic_weights', True), ('parameters', True), ('history_rank', True), ('extrapolation_rank', True)" in text


@pytest.mark.slow
def test_the_notebook_builds_and_runs_a_scenario_without_toml():
    """examples/scenario_in_code.ipynb builds the mass-spring-damper scenario from Python
    values (no TOML file is read), runs it, and every gate passes: the critic weights
    within 2 % of the LQR of the FMU's own linearization (the ARE solution), theta within
    2 % of the true [k/m, c/m]. Its scenario is the shipped mass_spring_damper_lqr.toml's,
    so the final critic weights are the file's run's."""
    nb = _executed("scenario_in_code.ipynb")
    text = _texts(nb)
    assert "cv.load(" not in nb.cells[1].source and "toml" not in nb.cells[1].source.lower()
    assert "<scenario built in code> [gains.eta_c2]: Input should be greater than 0 (got -2.0)" in text
    for gate in ("critic_weights", "parameters", "history_rank", "extrapolation_rank"):
        assert f"{gate:20s} pass" in text, text
    assert "gates 4 pass, 0 FAIL, 0 not evaluated; PASS>" in text and "True True" in text
    wc = [float(w) for w in text.split("final Wc [")[1].split("]")[0].split(", ")]
    file_run = cv.run(SCENARIOS / "mass_spring_damper_lqr.toml", verification=False)
    assert wc == [float(f"{w:.4g}") for w in file_run.final.critic_weights]


def test_progress_bars_only_on_a_terminal_or_with_verbose(capsys, monkeypatch):
    from cladp_verify import cli
    monkeypatch.setitem(cli.OPTIONS, "quiet", False)
    monkeypatch.setitem(cli.OPTIONS, "verbose", False)
    progress, close = cli.progress_bar("x")            # pytest's stderr is not a terminal: no bar
    progress(1000, 4000)
    assert capsys.readouterr().err == ""
    monkeypatch.setitem(cli.OPTIONS, "verbose", True)
    progress, close = cli.progress_bar("x")
    progress(1000, 4000)
    progress(3000, 4000)
    close()
    assert "x" in capsys.readouterr().err
    monkeypatch.setitem(cli.OPTIONS, "quiet", True)
    assert cli.progress_bar("x")[0] is None


def test_the_bar_names_each_phase_and_ends_the_simulation_at_its_last_step(capsys, monkeypatch):
    """Issue 28: the bar covers the whole command: after the simulation's steps (drawn up
    to its last step, though progress is called every 1000) it names the phase the run is
    in, without a step count or rate that would stand still meanwhile."""
    from cladp_verify import cli
    monkeypatch.setitem(cli.OPTIONS, "quiet", False)
    monkeypatch.setitem(cli.OPTIONS, "verbose", True)
    bar, close = cli.progress_bar("x")
    bar.phase("simulation", None)
    bar(0, 4500)
    bar(4000, 4500)
    bar.phase("simulation", 0.1)
    assert bar.tqdm.n == 4500
    bar.phase("verification", None)
    bar.tqdm.refresh()
    close()
    err = capsys.readouterr().err
    assert "x: simulation" in err and "4500/4500" in err
    assert "x: verification [" in err and "step/s" not in err.rsplit("x: verification", 1)[1]


def test_the_simulation_estimate_off_a_terminal_is_within_2x_of_the_measured_length(capsys, monkeypatch):
    """Issue 28: a flagship simulation of 150 s (150 000 steps, no verification, about 2.5 s)
    whose length is measured here around the call: the estimate the progress callback
    prints off a terminal (its clock started at its first call, after the imports and the
    loop's set-up; measured over 0.5 s of stepping instead of the 2 s a run waits) is
    within 2x of it. (Measured over 0.05 s of a 0.6 s simulation, on a machine running the
    suite on both cores, it was 2.04x off.)"""
    import re
    import time

    from cladp_verify import cli, scenario, simulation
    monkeypatch.setitem(cli.OPTIONS, "quiet", False)
    monkeypatch.setitem(cli.OPTIONS, "verbose", False)
    monkeypatch.setattr(cli, "ESTIMATE_AFTER", 0.5)
    monkeypatch.setattr(cli, "ESTIMATE_ABOVE", 0.0)
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=150"])
    simulation.simulate(scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=0.5"]))  # kernel, FMU built
    progress, close = cli.progress_bar("flagship")
    capsys.readouterr()
    t0 = time.perf_counter()
    res = simulation.simulate(scn, progress=progress)
    truth = time.perf_counter() - t0
    close()
    err = capsys.readouterr().err
    said = re.fullmatch(r"flagship: the simulation will take about ([0-9.]+) s \(150000 steps\)\n", err)
    assert res.status == "completed" and said is not None, err
    estimate = float(said.group(1))
    assert max(estimate, 0.05) / truth <= 2 and truth / max(estimate, 0.05) <= 2, (estimate, truth)


def test_a_run_off_a_terminal_prints_only_its_summary(tmp_path):
    """Issue 28: `cladp-verify run` with stdout and stderr pipes (not a terminal): stdout is
    the summary (its first line names the scenario, its last is the verdict) and stderr is
    empty (no bar, no estimate for a short run, no warning for the flagship)."""
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "cladp_verify", "run", str(SCENARIOS / "paper_two_state.toml"),
                        "--set", "duration=2", "--out", str(tmp_path / "r")],
                       capture_output=True, text=True)
    lines = r.stdout.splitlines()
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert lines[0].startswith("scenario  paper_two_state  (completed") and lines[-1].startswith("verdict: ")
    assert not any("will take" in line or "step/s" in line for line in lines)


def test_the_api_exports_the_policy_and_the_learning_controller(tmp_path):
    """cv.export_policy and cv.export_controller write what `cladp-verify export` writes:
    FMUs that fmpy validates, and SSP files that fmpy reads."""
    from fmpy.ssp.ssd import read_ssd
    from fmpy.validation import validate_fmu
    scn = cv.load(SCENARIOS / "paper_two_state.toml", ["duration=1"])
    cv.run(scn).save(tmp_path / "run")
    p = cv.export_policy(tmp_path / "run", tmp_path / "p.fmu", fmi=3, ssp=tmp_path / "p.ssp")
    c = cv.export_controller(SCENARIOS / "paper_two_state.toml", tmp_path / "c.fmu", ssp=tmp_path / "c.ssp",
                             overrides=["history.start=0.001"])
    assert validate_fmu(str(p)) == [] and validate_fmu(str(c)) == []
    assert read_ssd(str(tmp_path / "p.ssp")).name == read_ssd(str(tmp_path / "c.ssp")).name == "paper_two_state_closed_loop"


def test_a_users_type_checker_sees_the_typed_api(tmp_path, monkeypatch):
    # the package ships py.typed (PEP 561): mypy, run on a user's script against the package
    # installed as an editable path (a .pth file, as pip -e does), takes the API's annotations
    # instead of treating the package as untyped (every name Any)
    import sysconfig
    import venv

    from mypy import api
    env = tmp_path / "venv"
    venv.create(env, with_pip=False)
    python = env / "bin" / "python"
    purelib = sysconfig.get_paths(vars={"base": str(env), "platbase": str(env)})["purelib"]
    (Path(purelib) / "cladp.pth").write_text(str(ROOT) + "\n")
    monkeypatch.chdir(tmp_path)                 # mypy also finds modules in the working directory
    script = tmp_path / "user.py"
    script.write_text("import cladp_verify as cv\n"
                      "res = cv.run('s.toml', ['duration=1'])\n"
                      "reveal_type(res)\n"
                      "reveal_type(cv.export_policy)\n"
                      "cv.run(3)\n")
    out, err, status = api.run(["--python-executable", str(python), "--no-incremental", "--cache-dir", os.devnull,
                                str(script)])
    assert 'Revealed type is "cladp_verify.results.Results"' in out, out + err
    assert "def (results_dir: str | pathlib.Path, out: str | pathlib.Path, fmi: int =" in out, out
    assert 'Argument 1 to "run" has incompatible type "int"; expected "Scenario | str | Path"' in out, out
    assert status == 1 and out.count("error:") == 1, out


# ---- scenarios built in code (issue 29) ----------------------------------------

def _dc_data() -> dict:
    import tomllib
    return tomllib.loads(DC.read_text())


def test_a_scenario_built_in_code_is_the_file_scenario():
    """The TOML's keys as a dict (NumPy arrays where the file has lists) validate to the same
    config, the same model and the same run, bit for bit, as the file loaded by cv.load."""
    data = _dc_data()
    data["system"]["Q"] = np.eye(3)                           # NumPy arrays and scalars are taken as lists and numbers
    data["gains"]["eta_c2"] = np.float64(2.0)
    scn = cv.Scenario.from_dict(data, base_dir=DC.parent)
    ref = cv.load(DC)
    assert isinstance(scn, cv.Scenario) and scn.in_code and not ref.in_code
    assert scn.config.model_dump_json() == ref.config.model_dump_json()
    assert scn.fmu_path == ref.fmu_path and scn.state_vars == ref.state_vars and scn.model.Y == ref.model.Y
    a, b = cv.run(scn, {"duration": 0.5}), cv.run(ref, ["duration=0.5"])
    assert a.settings.overrides == b.settings.overrides == ["duration=0.5"]
    for key in ("x", "u", "Wc", "Wa", "theta"):
        assert np.array_equal(a.series[key], b.series[key]), key
    assert [(g.name, g.value) for g in a.gates] == [(g.name, g.value) for g in b.gates]


@pytest.mark.parametrize("key, value", [("gains.eta_c2", -1.0), ("duration", 0), ("gainz", {"eta": 1}),
                                        ("system.basis", ["x1^2", "__import__('os')"]),
                                        ("plant.fmu", "no_such.fmu"), ("system.Q", [[1, 0], [0, 1]]),
                                        ("plant.kind", "XX")])
def test_code_and_toml_give_the_same_one_line_error(key, value, tmp_path):
    """The same bad value refused with the same message and key from a TOML file (written
    by tomli-w) and from the dict; the dict's error names the scenario built in code
    instead of the file, and no line."""
    import tomli_w

    from cladp_verify.errors import InputError
    from cladp_verify.scenario import IN_CODE
    data = _dc_data()
    data["plant"]["fmu"] = str((DC.parent / data["plant"]["fmu"]).resolve())
    node = data
    *parents, last = key.split(".")
    for p in parents:
        node = node[p]
    node[last] = value
    (tmp_path / "bad.toml").write_text(tomli_w.dumps(data))
    with pytest.raises(InputError) as in_code:
        cv.Scenario.from_dict(data, base_dir=tmp_path)
    with pytest.raises(InputError) as in_file:
        cv.load(tmp_path / "bad.toml")
    assert in_code.value.file == IN_CODE and in_file.value.file == str(tmp_path / "bad.toml")
    assert in_code.value.key == in_file.value.key and in_code.value.message == in_file.value.message
    assert in_code.value.line is None and "\n" not in str(in_code.value)
    assert str(in_code.value).startswith(f"{IN_CODE} [{in_code.value.key}]: ")


@pytest.mark.parametrize("value, said", [(None, "None has no TOML form"), (object(), "a object has no TOML form"),
                                         ({1: 2}, "a key must be a string")])
def test_values_toml_cannot_hold_are_refused_naming_the_key(value, said):
    from cladp_verify.errors import InputError
    data = _dc_data()
    data["gains"]["beta"] = value
    with pytest.raises(InputError) as e:
        cv.Scenario.from_dict(data, base_dir=DC.parent)
    assert e.value.key == "gains.beta" and said in e.value.message
    with pytest.raises(InputError, match="a list of 'KEY=VALUE' items or a dict"):
        cv.load(DC, "duration=1")                              # a string would be iterated as its letters


def test_replace_merges_tables_validates_and_leaves_the_original():
    from cladp_verify.errors import InputError
    scn = cv.load(DC)
    new = scn.replace(duration=1, gains={"eta_c2": 3}, initial={"theta": [1, 1, 1, 1]})
    assert (new.config.duration, new.config.gains.eta_c2, new.config.gains.eta_c1) == (1.0, 3.0, 0.1)
    assert new.config.initial.Wc == scn.config.initial.Wc and new.config.initial.theta == [1, 1, 1, 1]
    assert (scn.config.duration, scn.config.gains.eta_c2) == (20.0, 2.0)   # unchanged
    assert new.gains.eta_c2 == 3.0                              # built again, not only the config
    with pytest.raises(InputError, match=r"\[gains.eta_c3\]: unknown key 'eta_c3' \(did you mean 'eta_c2'\?\)"):
        scn.replace(gains={"eta_c3": 1})
    assert cv.run(new, {"duration": 0.2}).settings.overrides == ["duration=0.2"]


def test_dict_overrides_are_the_set_items():
    """A dict of dotted keys is recorded as the --set items that give the same scenario."""
    a = cv.load(DC, {"duration": 1, "gains.eta_c2": 2.5, "plant.x0": np.array([1.0, 0.0, 0.5]),
                     "plant.parameters": {"p[1]": 0.02, "p[2]": 0.1, "p[3]": 0.01, "p[4]": 1.0, "p[5]": 0.5}})
    assert a.overrides[:3] == ["duration=1", "gains.eta_c2=2.5", "plant.x0=[1.0, 0.0, 0.5]"]
    b = cv.load(DC, a.overrides)
    assert a.config.model_dump_json() == b.config.model_dump_json() and b.config.plant.parameters["p[1]"] == 0.02


def test_to_toml_round_trips(tmp_path):
    """A scenario built in code written by to_toml loads (cv.load) as the same config, and
    its hash is the file's."""
    data = _dc_data()
    data["plant"]["fmu"] = str((DC.parent / data["plant"]["fmu"]).resolve())
    scn = cv.Scenario.from_dict(data).replace(duration=3, gains={"nu": 0.004})
    text = scn.to_toml(tmp_path / "s.toml")
    back = cv.load(tmp_path / "s.toml")
    assert back.config.model_dump_json() == scn.config.model_dump_json()
    assert back.sha256 == scn.sha256 and (tmp_path / "s.toml").read_text() == text
    assert cv.load(DC).to_toml() == cv.Scenario.from_dict(_dc_data(), DC.parent).to_toml()


def test_verbose_prints_each_phase_and_its_time(tmp_path, capsys, monkeypatch):
    """run -v prints the phases of the run as they end, in the order the data flows, each
    with its seconds (the simulation's at least the wall time the results record for it);
    without -v, none."""
    import re

    from cladp_verify import cli
    monkeypatch.setitem(cli.OPTIONS, "verbose", False)
    main(["run", str(DC), "--set", "duration=0.5", "--out", str(tmp_path / "v"), "--no-isolate", "-v"])
    err = capsys.readouterr().err
    phases = re.findall(r"(?:^|\r)dc_motor_lqr: ([a-z ]+) ([0-9.e+-]+) s\n", err, flags=re.M)      # after the bar, cleared by \r
    assert [p for p, _ in phases] == ["load", "reference", "simulation", "verification", "gates", "maps", "save"]
    seconds = dict((p, float(s)) for p, s in phases)
    saved = results.load(tmp_path / "v")
    assert seconds["simulation"] >= saved.wall_time * 0.999 and all(s >= 0 for s in seconds.values())
    main(["run", str(DC), "--set", "duration=0.5", "--set", "verification.enabled=false", "--out", str(tmp_path / "q"),
          "--no-isolate"])
    assert "dc_motor_lqr: simulation" not in capsys.readouterr().err


def test_the_api_names_work_in_a_fresh_process():
    """cv.Scenario, cv.Results and cv.results.load (the user guide's way back from a folder)
    before anything else imported their modules."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-c", "import cladp_verify as cv; "
                           "print(cv.results.load.__name__, cv.Scenario.__name__, cv.Results.__name__)"],
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.stdout.split() == ["load", "Scenario", "Results"], done.stderr


def test_a_run_of_a_scenario_built_in_code_exports_once_its_file_is_written(tmp_path):
    """A run records a scenario built in code by its path (base_dir / "<name>.toml"), the
    hash of its TOML and the run's overrides, as it records a file; export_policy loads that
    file again, so it refuses until scn.to_toml(scn.path) writes it, then exports."""
    import shutil
    import tomllib

    from fmpy.validation import validate_fmu

    from cladp_verify.errors import InputError
    shutil.copy(FMUS / "mass_spring_damper.fmu", tmp_path)
    data = tomllib.loads((SCENARIOS / "mass_spring_damper_lqr.toml").read_text())
    data["plant"]["fmu"], data["name"] = "mass_spring_damper.fmu", "msd_code"
    scn = cv.Scenario.from_dict(data, base_dir=tmp_path)
    res = cv.run(scn, {"duration": 2}, verification=False)
    assert res.scenario.path == str(tmp_path / "msd_code.toml") and res.scenario.sha256 == scn.sha256
    assert res.settings.overrides == ["duration=2"] and res.final.time == pytest.approx(2.0)
    res.save(tmp_path / "run")
    with pytest.raises(InputError, match="the run's scenario file is not there any more"):
        cv.export_policy(tmp_path / "run", tmp_path / "p.fmu")
    scn.to_toml(scn.path)
    assert validate_fmu(str(cv.export_policy(tmp_path / "run", tmp_path / "p.fmu"))) == []
