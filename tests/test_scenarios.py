"""The shipped scenarios run from the CLI as a user would (issue: the controller of the paper)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from shipped import ROOT, SCENARIOS

from cladp_verify import scenario, simulation
from cladp_verify.cli import main

W_STAR = np.array([0.5, 0.0, 1.0])
THETA_STAR = np.array([-1.0, 1.0, -0.5, -0.5])


@pytest.fixture(scope="module")
def gate_run(tmp_path_factory):
    """`cladp-verify gate scenarios/*.toml --junit ...`, once for the module."""
    out = tmp_path_factory.mktemp("gate")
    files = sorted(str(p) for p in SCENARIOS.glob("*.toml"))
    code = main(["gate", *files, "--out-root", str(out), "--junit", str(out / "gates.xml")])
    return code, out, files


@pytest.mark.slow
def test_every_shipped_scenario_passes_its_gates(gate_run):
    code, out, files = gate_run
    assert len(files) == 9
    assert code == 0
    for f in files:
        name = scenario.load(f).name
        res = json.loads((out / name / "results.json").read_text())
        assert res["passed"] and res["status"] == "completed", name
        assert res["gates"] and all(g["passed"] for g in res["gates"])
        assert (out / name / "timeseries.npz").exists()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_two_state", "paper_two_state_published_code"])
def test_two_state_scenarios_reach_the_known_optimum(gate_run, name):
    res = json.loads((gate_run[1] / name / "results.json").read_text())
    f = res["final"]
    assert f["time"] == pytest.approx(10.0)
    assert np.max(np.abs(np.array(f["critic_weights"]) - W_STAR)) < 0.02
    assert np.max(np.abs(np.array(f["parameters"]) - THETA_STAR)) < 0.02
    assert np.linalg.norm(f["state"]) < 1e-3
    # the leakage biases the actor to eta_a1/(eta_a1 + eta_a2) = 0.990 times the critic
    ratio = np.array(f["actor_weights"])[[0, 2]] / np.array(f["critic_weights"])[[0, 2]]
    np.testing.assert_allclose(ratio, 10 / 10.1, atol=2e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mass_spring_damper_lqr", "dc_motor_lqr"])
def test_linear_scenarios_reach_the_lqr_weights(gate_run, name):
    res = json.loads((gate_run[1] / name / "results.json").read_text())
    W, ref = np.array(res["final"]["critic_weights"]), np.array(res["reference"]["critic_weights"])
    assert res["reference"]["source"] == "lqr"
    assert np.linalg.norm(W - ref) / np.linalg.norm(ref) < 0.02


@pytest.mark.slow
def test_results_json_has_the_documented_keys(gate_run):
    res = json.loads((gate_run[1] / "paper_two_state" / "results.json").read_text())
    assert set(res["scenario"]) >= {"name", "path", "sha256"}
    assert set(res["final"]) >= {"time", "state", "critic_weights", "actor_weights", "parameters"}
    assert set(res["reference"]) >= {"critic_weights", "source"}
    for g in res["gates"]:
        assert set(g) >= {"name", "passed", "value", "limit", "detail"}
    assert isinstance(res["passed"], bool)
    import hashlib
    assert res["scenario"]["sha256"] == hashlib.sha256((SCENARIOS / "paper_two_state.toml").read_bytes()).hexdigest()


@pytest.mark.slow
def test_robot_history_stack_is_poorly_excited_and_recorded(gate_run):
    """Near the origin viscous and Coulomb friction look alike; the record must show it."""
    d = np.load(gate_run[1] / "two_link_robot" / "timeseries.npz")
    lam = d["history_lambda_min"]
    assert lam[-1] > 0 and lam[-1] < 1e-3 * np.max(d["excitation"]) + 1e-4
    assert np.all(np.diff(lam[~np.isnan(lam)]) >= -1e-12)   # the replacement rule never lowers it


@pytest.mark.slow
def test_the_papers_claim_cl_converges_without_probing_pe_does_not(gate_run):
    out = gate_run[1]
    conv = {}
    for name in ("pe_comparison_cl", "pe_comparison_pe_probing", "pe_comparison_pe_no_probing"):
        res = json.loads((out / name / "results.json").read_text())
        conv[name] = next(g["value"] for g in res["gates"] if g["kind"] == "convergence_time")
    assert conv["pe_comparison_cl"] is not None and conv["pe_comparison_cl"] < 3.0
    assert conv["pe_comparison_pe_probing"] is not None and 10 * conv["pe_comparison_cl"] < conv["pe_comparison_pe_probing"] < 100
    assert conv["pe_comparison_pe_no_probing"] is None
    res = json.loads((out / "pe_comparison_pe_no_probing" / "results.json").read_text())
    assert np.max(np.abs(np.array(res["final"]["critic_weights"]) - W_STAR)) > 0.1


def test_probing_signal():
    from cladp_verify.baseline import Probing
    p = Probing((0.5, 0.2), (1.0, 3.0), off_time=2.0)
    assert p(1.0, 1)[0] == pytest.approx(0.5 * np.sin(1.0) + 0.2 * np.sin(3.0))
    assert not p(2.0, 2).any()
    d = Probing((1.0,), (2.0,), decay=4.0)
    assert d(1.0, 1)[0] == pytest.approx(np.sin(2.0) * np.exp(-0.25))


@pytest.mark.slow
def test_robot_reports_optimal_cost_value_and_realised_cost(gate_run):
    res = json.loads((gate_run[1] / "two_link_robot" / "results.json").read_text())
    rows = res["optimal_control"]["rows"]
    assert len(rows) >= 5
    for r in rows:
        assert r["mesh_converged"] and len(r["meshes"]) == 3
        assert r["J_star"] > 0 and r["J_learned"] >= r["J_star"] * (1 - 1e-3)   # nothing beats the optimum
        assert abs(r["V_hat"] - r["J_star"]) < 0.1 * r["J_star"]
    html = (gate_run[1] / "two_link_robot" / "report.html").read_text()
    assert 'id="optimal-control"' in html


@pytest.mark.slow
def test_junit_has_one_case_per_gate(gate_run):
    code, out, files = gate_run
    root = ET.parse(out / "gates.xml").getroot()
    suites = root.findall("testsuite")
    assert len(suites) == len(files)
    for s in suites:
        res = json.loads((out / s.get("name") / "results.json").read_text())
        assert len(s.findall("testcase")) == 1 + len([g for g in res["gates"] if g["kind"] != "completed"])
        assert s.get("failures") == "0"


@pytest.mark.slow
def test_model_exchange_and_co_simulation_agree():
    finals = {}
    for kind in ("ME", "CS"):
        scn = scenario.load(SCENARIOS / "paper_two_state.toml", [f'plant.kind="{kind}"'])
        finals[kind] = simulation.simulate(scn).final
    for key in ("critic_weights", "actor_weights"):
        assert np.max(np.abs(getattr(finals["ME"], key) - getattr(finals["CS"], key))) < 1e-3


@pytest.mark.slow
def test_rk4_scipy_and_exact_derivatives_options_run(tmp_path):
    for opts in (['plant.integrator="rk4"'], ['plant.integrator="scipy"', "duration=0.2"],
                 ['controller.derivatives="exact"']):
        scn = scenario.load(SCENARIOS / "paper_two_state.toml", opts + (["duration=3"] if "duration=0.2" not in opts else []))
        res = simulation.simulate(scn)
        assert res.status == "completed"
        if "duration=0.2" not in opts:
            assert np.max(np.abs(res.final.critic_weights - W_STAR)) < 0.02


@pytest.mark.slow
def test_implicit_integrators_agree_with_rk4():
    """Radau and BDF over each master step (for stiff tuned gains) give the same run, RK4
    nearly so, on the scalar plant, and the critic reaches the ARE weight sqrt(2) - 1."""
    finals = {}
    for method in ("rk4", "radau", "bdf"):
        scn = scenario.load(SCENARIOS / "first_order_conditions.toml",
                            [f'plant.integrator="{method}"', "duration=2", "dt=0.005", "gains.eta_c2=1.0"])
        res = simulation.simulate(scn)
        assert res.status == "completed" and res.settings.integrator == method
        finals[method] = res.final
    for key in ("critic_weights", "actor_weights", "parameters", "state"):
        # the two adaptive implicit methods agree closely; RK4's own step error at dt = 5 ms is ~1e-4
        np.testing.assert_allclose(getattr(finals["radau"], key), getattr(finals["bdf"], key), rtol=2e-5, atol=1e-8)
        np.testing.assert_allclose(getattr(finals["radau"], key), getattr(finals["rk4"], key), rtol=2e-3, atol=1e-6)
    assert abs(finals["rk4"].critic_weights[0] - (np.sqrt(2) - 1)) < 1e-3


@pytest.mark.slow
def test_imex_integrator_converges_from_a_far_initial_state_where_euler_diverges():
    """From x(0) = [2, 2] the history-stack term of eq:ThetaUpdate is stiff at 1 kHz
    (k_theta Gamma_theta lambda_max(S) dt >> 2): explicit Euler diverges, and the
    linearly implicit step on theta reaches W* and theta* with the same dt."""
    runs = {m: simulation.simulate(scenario.load(SCENARIOS / "paper_two_state.toml",
                                                 [f'plant.integrator="{m}"', "plant.x0=[2.0, 2.0]"]))
            for m in ("euler", "imex")}
    assert runs["euler"].status == "failed" and runs["euler"].failure.quantity == "theta"
    f = runs["imex"].final
    assert runs["imex"].status == "completed"
    assert np.max(np.abs(f.critic_weights - W_STAR)) < 0.02
    assert np.max(np.abs(f.parameters - THETA_STAR)) < 0.02
    assert np.linalg.norm(f.state) < 1e-3


def test_run_with_set_prints_summary_and_writes_csv(tmp_path, capsys):
    out = tmp_path / "r"
    code = main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "gains.eta_c2=2.0",
                 "--set", "duration=2", "--out", str(out), "--format", "csv"])
    assert code == 0
    text = capsys.readouterr().out
    assert "critic Wc" in text and "critic_weights" in text and "results.json" in text
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["time", "x.x1", "x.x2"] and "Wc.x2^2" in header
    res = json.loads((out / "results.json").read_text())
    assert res["final"]["time"] == pytest.approx(2.0)


def test_gate_exits_1_when_a_gate_fails(tmp_path):
    code = main(["gate", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=0.5",
                 "--out-root", str(tmp_path)])
    assert code == 1
    res = json.loads((tmp_path / "paper_two_state" / "results.json").read_text())
    assert not res["passed"] and any(not g["passed"] for g in res["gates"])


def _cli(*args, cwd=ROOT):
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "cladp_verify", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


@pytest.mark.slow
def test_bad_input_is_one_line_exit_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (SCENARIOS / "paper_two_state.toml").read_text().replace("eta_c2 = 0.5", "eta_c22 = 0.5")
    text = text.replace('fmu = "../fmus/two_state.fmu"', f'fmu = "{ROOT / "fmus" / "two_state.fmu"}"')
    bad.write_text(text)
    for args in (["run", str(bad)], ["gate", str(bad)],
                 ["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "gains.eta_c3=1"]):
        p = _cli(*args)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in p.stderr
    p = _cli("run", str(bad))
    assert "bad.toml" in p.stderr and "gains.eta_c22" in p.stderr and "did you mean 'eta_c2'" in p.stderr


def test_failed_run_still_writes_truthful_results(tmp_path):
    """A diverging run (a destabilizing initial critic) records the failure and exits 1."""
    out = tmp_path / "div"
    code = main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "initial.Wa=[1, 1, -5]",
                 "--set", "initial.Wc=[1, 1, -5]", "--set", "plant.divergence_limit=50", "--out", str(out)])
    res = json.loads((out / "results.json").read_text())
    assert code == 1 and res["status"] == "failed" and not res["passed"]
    assert res["failure"]["reason"] == "diverged" and res["failure"]["last_good_state"] is not None
    assert res["gates"][0]["name"] == "completed" and not res["gates"][0]["passed"]


def _broken_copies(tmp_path):
    """Two scenarios that cannot load: an FMU that is not a zip archive, and a missing FMU."""
    text = (SCENARIOS / "paper_two_state.toml").read_text()
    junk = tmp_path / "junk.fmu"
    junk.write_bytes(b"not a zip archive" * 10)
    a, b = tmp_path / "junk_fmu.toml", tmp_path / "missing_fmu.toml"
    a.write_text(text.replace('fmu = "../fmus/two_state.fmu"', f'fmu = "{junk}"').replace(
        'name = "paper_two_state"', 'name = "junk_fmu"'))
    b.write_text(text.replace('fmu = "../fmus/two_state.fmu"', f'fmu = "{tmp_path / "missing.fmu"}"').replace(
        'name = "paper_two_state"', 'name = "missing_fmu"'))
    return a, b


def test_gate_runs_every_scenario_it_can_and_reports_the_others_as_errors(tmp_path, capsys):
    """Issue 27: one scenario whose FMU cannot be read stopped the whole gate (exit 2, no
    JUnit). Now the loadable ones run, each unloadable one is a JUnit <error> naming its
    reason, and the exit code is 1."""
    import xml.etree.ElementTree as ET
    a, b = _broken_copies(tmp_path)
    junit = tmp_path / "gate.xml"
    code = main(["gate", str(a), str(SCENARIOS / "first_order_conditions.toml"), str(b), "--no-isolate",
                 "--set", "duration=0.5", "--out-root", str(tmp_path / "r"), "--junit", str(junit)])
    assert code == 1
    err = capsys.readouterr().err
    assert "junk_fmu.toml" in err and "not a valid FMU archive" in err and "FMU not found" in err
    assert (tmp_path / "r" / "first_order_conditions" / "results.json").exists()
    suites = {s.get("name"): s for s in ET.parse(junit).getroot()}
    assert set(suites) == {"junk_fmu", "missing_fmu", "first_order_conditions"}
    for name, reason in (("junk_fmu", "not a valid FMU archive"), ("missing_fmu", "FMU not found")):
        error = suites[name].find("testcase/error")
        assert error is not None and reason in (error.text or "") + error.get("message", "")


def test_gate_of_only_unloadable_scenarios_is_bad_input_one_line_each(tmp_path, capsys):
    a, b = _broken_copies(tmp_path)
    assert main(["gate", str(a), str(b), "--out-root", str(tmp_path / "r")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and "junk_fmu.toml" in lines[0] and "missing_fmu.toml" in lines[1]
    assert not (tmp_path / "r").exists()


def test_scenarios_of_one_system_share_its_model_and_another_system_gets_its_own():
    """A sweep loads one scenario with other gains and initial states: the model (SymPy trees,
    compiled programs) is built once for its [system]; a changed [system] builds a new one,
    and each scenario has its own list of warnings."""
    path = SCENARIOS / "paper_two_state.toml"
    a = scenario.load(path)
    b = scenario.load(path, ["gains.eta_c2=5", "plant.x0=[0.5, -1]"])
    c = scenario.load(path, ['system.basis=["x1**2", "x1*x2", "x2**2 + x1**4"]'])
    assert b.model is a.model and b.warnings is not a.warnings
    assert c.model is not a.model
    x = np.array([0.3, -0.7])
    assert np.allclose(c.model.sigma_at(x[None])[0], [0.09, -0.21, 0.49 + 0.0081])
    assert np.allclose(a.model.sigma_at(x[None])[0], [0.09, -0.21, 0.49])
