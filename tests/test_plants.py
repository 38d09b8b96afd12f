"""Plants from any FMI tool (issue: plants from any FMI tool): FMUs written for each feature
(FMI 3.0 structural parameters and array states, calculated initial states, state and time
events, Co-Simulation only, binary only) and FMUs made by generators on the package registry
(qfmu, pythonfmu, an OpenModelica export), each run open loop against fmpy's own
``simulate_fmu`` and closed loop to its LQR ground truth."""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from fmpy import simulate_fmu
from foreign import binary_only, openmodelica_mass_damper, own, pythonfmu_oscillator, qfmu_statespace, strip_sources
from shipped import FMUS, SCENARIOS

from cladp_verify import pipeline, scenario, simulation
from cladp_verify.cli import main
from cladp_verify.errors import FMUCallError, InputError
from cladp_verify.fmu import build
from cladp_verify.reference import FROM_MODEL
from cladp_verify.simulation import open_loop

# the mass-spring-damper every test plant is (m = 1, c = 0.5, k = 2): its true parameters
MSD_THETA = [2.0, 0.5]
STATESPACE_N2 = {"A[1]": 0.0, "A[2]": 1.0, "A[3]": -2.0, "A[4]": -0.5, "B[1]": 0.0, "B[2]": 1.0}
OM_PARAMETERS = {"mass.m": 1.0, "spring.c": 2.0, "damper.d": 0.5, "spring.s_rel0": 0.0}


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("foreign-fmus")
    made = {name: own(name, out) for name in ("bouncing_ball", "events_msd", "calculated_msd", "cs_only_msd",
                                              "statespace3")}
    made["msd_binary"] = binary_only(FMUS / "mass_spring_damper.fmu", out / "msd_binary.fmu")
    made["qfmu"] = qfmu_statespace(out)
    made["pythonfmu"] = pythonfmu_oscillator(out)
    made["openmodelica"] = openmodelica_mass_damper(out)
    made["openmodelica_binary"] = strip_sources(made["openmodelica"], out / "Mass_Damper_binary.fmu")
    return made


def msd_scenario(tmp_path: Path, fmu: Path, name: str, plant: dict, g=1.0, **top) -> Path:
    """The shipped mass-spring-damper scenario on another FMU: ``plant`` replaces the
    ``[plant]`` keys it names (``None`` removes one), ``g`` is the input's gain."""
    data = tomllib.loads((SCENARIOS / "mass_spring_damper_lqr.toml").read_text())
    data["name"] = name
    data["plant"]["fmu"] = str(fmu)
    for key, value in plant.items():
        if value is None:
            data["plant"].pop(key, None)
        else:
            data["plant"][key] = value
    data["system"]["g"] = [[0], [g]]
    data.update(top)
    path = tmp_path / f"{name}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def _critic_error(res) -> float:
    W = res.reference.critic_weights
    return float(np.linalg.norm(res.final.critic_weights - W) / np.linalg.norm(W))


# ---- fmu inspect ---------------------------------------------------------------------

def test_inspect_shows_structural_parameters_and_the_sizes_they_set(fmus, capsys):
    assert main(["fmu", "inspect", str(fmus["statespace3"])]) == 0
    out = capsys.readouterr().out
    assert "structural parameters (plant.structural" in out and "n              = 3" in out
    assert "A[n, n] (9 elements)" in out and "x[3]" in out and "u[m] (1 elements)" in out
    assert main(["fmu", "inspect", str(fmus["statespace3"]), "--structural", "n=2"]) == 0
    out = capsys.readouterr().out
    assert "A[n, n] (4 elements)" in out and "x[2]" in out and "x[3]" not in out


def test_inspect_says_which_states_take_a_start_value_and_names_start_parameters(fmus, capsys):
    assert main(["fmu", "inspect", str(fmus["qfmu"])]) == 0
    out = capsys.readouterr().out
    assert "x1               no start value (initial = calculated)" in out and "start-like parameters: x1_start" in out
    assert main(["fmu", "inspect", str(fmus["openmodelica"]), "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    by_name = {v["name"]: v for v in facts["variables"]}
    assert by_name["damper.v_rel"]["accepts_start"] and not by_name["damper.s_rel"]["accepts_start"]
    assert facts["generation_tool"].startswith("OpenModelica") and facts["has_sources"]


def test_inspect_shows_event_indicators_and_kinds(fmus, capsys):
    assert main(["fmu", "inspect", str(fmus["bouncing_ball"])]) == 0
    out = capsys.readouterr().out
    assert "event indicators 1" in out and "kinds            Model Exchange\n" in out
    assert main(["fmu", "inspect", str(fmus["pythonfmu"])]) == 0
    assert "kinds            Co-Simulation\n" in capsys.readouterr().out


# ---- open loop against fmpy ---------------------------------------------------------------

OPEN_LOOP = [("qfmu", "ME"), ("qfmu", "CS"), ("calculated_msd", "ME"), ("calculated_msd", "CS"),
             ("cs_only_msd", "CS"), ("msd_binary", "ME"), ("msd_binary", "CS"), ("pythonfmu", "CS"),
             ("openmodelica", "ME"), ("openmodelica_binary", "ME"), ("statespace3", "ME"), ("statespace3", "CS"),
             ("events_msd", "ME"), ("bouncing_ball", "ME")]


@pytest.mark.parametrize("name, kind", OPEN_LOOP)
def test_open_loop_in_the_toolkit_matches_fmpy_simulate_fmu(fmus, name, kind):
    """The toolkit's master (RK4 at 1 ms in ME, with its event handling; the FMU's own
    doStep in CS) against fmpy's simulate_fmu (CVode at rtol 1e-10 in ME, with fmpy's event
    handling; the same doStep in CS), on the same 1 ms output grid."""
    folder, _ = build.prepare(fmus[name])
    # OpenModelica's default spring (c = 1e4) is stiff for RK4 at 1 ms: the softer one of the closed loop
    pars = OM_PARAMETERS if name.startswith("openmodelica") else {}
    ours = open_loop(fmus[name], kind, 2.0, 1e-3, parameters=pars)
    names = [k for k in ours if k not in ("t", "events")]
    ref = simulate_fmu(str(folder), stop_time=2.0, output_interval=1e-3, relative_tolerance=1e-10,
                       fmi_type="ModelExchange" if kind == "ME" else "CoSimulation", start_values=pars,
                       step_size=1e-3 if kind == "CS" else None, output=[n.split("[")[0] for n in names])
    for n in names:
        base, _, idx = n.partition("[")
        column = ref[base] if not idx else ref[base][:, int(idx[:-1]) - 1]
        theirs = np.interp(ours["t"], ref["time"], column)      # fmpy repeats the rows at events
        assert np.max(np.abs(theirs - ours[n])) < (1e-7 if kind == "ME" else 1e-10), (name, kind, n)
    assert np.max(np.abs(ours[names[0]])) > 0.1                   # it moved


def test_bouncing_ball_events_are_located_at_the_closed_form_times(fmus):
    """h(0) = 1, v(0) = 0, g = 9.81, e = 0.7: bounces at t1 = sqrt(2/g) and then every
    2 e^k v1 / g; after the first the ball rises to e^2 h(0). Each bounce is two events in
    FMI's sense (an event at every change of the domain h > 0): the impact, located where
    h reaches 0, and the lift-off just after it."""
    r = open_loop(fmus["bouncing_ball"], "ME", 2.0, 1e-3)
    g, e = 9.81, 0.7
    t1, v1 = np.sqrt(2 / g), np.sqrt(2 * g)
    bounces = t1 + np.concatenate([[0.0], np.cumsum(2 * v1 * e ** np.arange(1, 8) / g)])
    assert r["events"] == 2 * int(np.sum(bounces < 2.0)) == 8
    t, h = r["t"], r["h"]
    first = (t > bounces[0]) & (t < bounces[1])
    assert abs(h[first].max() - e ** 2) < 2e-6
    assert np.all(h > -1e-9)                                     # never through the floor


def test_events_the_toolkit_cannot_handle_are_a_clear_error(fmus, tmp_path):
    """An event iteration that never settles stops the run with the FMU, the call, the time
    and the reason, never silently wrong results; in a closed-loop run it is a failed run."""
    with pytest.raises(FMUCallError, match="fmi2NewDiscreteStates failed at t = 0.*did not converge"):
        open_loop(fmus["bouncing_ball"], "ME", 1.0, 1e-3, parameters={"stuck": 1.0})


# ---- closed loop to the LQR ground truth --------------------------------------------------------

CLOSED_LOOP = {
    "qfmu_me": ("qfmu", dict(variables={"x1": "x1", "x2": "x2", "u": "u1"}, kind="ME")),
    "qfmu_cs": ("qfmu", dict(variables={"x1": "x1", "x2": "x2", "u": "u1"}, kind="CS", x0=None,
                             parameters={"x1_start": 1.0, "x2_start": 0.0})),
    "pythonfmu_cs": ("pythonfmu", dict(variables={"x1": "x1", "x2": "x2", "u": "u"}, kind="CS", x0=None)),
    "openmodelica_me": ("openmodelica", dict(variables={"x1": "damper.s_rel", "x2": "damper.v_rel", "u": "f"},
                                             kind="ME", parameters=OM_PARAMETERS)),
    "openmodelica_binary_me": ("openmodelica_binary", dict(variables={"x1": "damper.s_rel", "x2": "damper.v_rel",
                                                                      "u": "f"}, kind="ME", parameters=OM_PARAMETERS)),
    "statespace3_me": ("statespace3", dict(variables={"x1": "x[1]", "x2": "x[2]"}, kind="ME",
                                           structural={"n": 2, "m": 1}, parameters=STATESPACE_N2)),
    "statespace3_cs": ("statespace3", dict(variables={"x1": "x[1]", "x2": "x[2]"}, kind="CS", x0=None,
                                           structural={"n": 2, "m": 1},
                                           parameters={**STATESPACE_N2, "x0[1]": 1.0, "x0[2]": 0.0})),
    "calculated_me": ("calculated_msd", dict(kind="ME")),
    "cs_only": ("cs_only_msd", dict(kind="CS")),
    "binary_only_me": ("msd_binary", dict(kind="ME")),
    "events_me": ("events_msd", dict(kind="ME", integrator="rk4")),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", CLOSED_LOOP)
def test_closed_loop_reaches_the_lqr_reference(fmus, case, tmp_path):
    """The mass-spring-damper's scenario on each FMU: the critic ends within 2 % (relative
    norm) of the ARE solution mapped onto the basis, and the parameters within 0.02."""
    name, plant = CLOSED_LOOP[case]
    g = -1.0 if name.startswith("openmodelica") else 1.0         # OpenModelica's flange force points the other way
    path = msd_scenario(tmp_path, fmus[name], case, plant, g=g)
    res = pipeline.run(scenario.load(path), verification=case == "statespace3_me")
    assert res.status == "completed", res.failure
    assert _critic_error(res) < 0.02, (case, res.final.critic_weights, res.reference.critic_weights)
    assert np.max(np.abs(res.final.parameters - MSD_THETA)) < 0.02
    assert res.passed, [(g.name, g.value) for g in res.gates if not g.passed]
    if plant["kind"] == "ME" and plant.get("x0", True) is not None:
        cont = res.settings.x0_written["continuous_states"]
        assert bool(cont) == (name in ("qfmu", "openmodelica", "openmodelica_binary", "statespace3", "calculated_msd"))
    if name in ("pythonfmu", "cs_only_msd"):
        assert res.reference.detail["linearization"] == FROM_MODEL
    if case == "statespace3_me":          # array states linearize, so the decay-rate certificate is there
        cert = res.verification.decay_rate
        assert cert.learned.certified and abs(cert.ratio_to_lqr - 1) < 0.05
    if name == "events_msd":
        x1 = res.series["x"][:, 0]
        crossings = int(np.sum(np.diff(np.sign(x1 - 0.5)) != 0))
        assert res.final.events == 20 + crossings                 # a time event every second, and the crossings
        assert crossings >= 1


@pytest.mark.slow
def test_init_on_a_linear_fmu_writes_a_scenario_that_passes_its_gates_unedited(fmus, tmp_path, capsys):
    """`cladp-verify init` on qfmu's state-space FMU (states with calculated starts, inputs
    named u1): a linearization-based model, quadratic basis, grid, LQR reference; `gate`
    passes on it as written."""
    out = tmp_path / "q.toml"
    assert main(["init", str(fmus["qfmu"]), "-o", str(out)]) == 0
    text = out.read_text()
    assert 'source = "lqr"' in text and "x1*x2" in text and 'fmu = "' in text
    assert main(["gate", str(out), "--out-root", str(tmp_path / "reports")]) == 0
    res = json.loads((tmp_path / "reports" / "qfmu_msd" / "results.json").read_text())
    assert res["passed"] and res["reference"]["linearization"].startswith("the FMU")
    assert main(["init", str(fmus["qfmu"]), "-o", str(out)]) == 2            # no silent overwrite


def test_init_on_a_co_simulation_only_fmu_says_what_to_fill_in(fmus, tmp_path):
    out = tmp_path / "osc.toml"
    assert main(["init", str(fmus["pythonfmu"]), "-o", str(out)]) == 0
    text = out.read_text()
    assert "FILL IN" in text and 'kind = "CS"' in text
    with pytest.raises(InputError, match="FILL IN markers"):            # refused until the user writes the model
        scenario.load(out)


# ---- validation before anything runs --------------------------------------------------------------

BAD = [
    ("input mapped to a parameter", dict(variables={"x1": "pos", "x2": "vel", "u": "k"}),
     "plant.variables.u", "has causality 'parameter'; a control input must be an input"),
    ("state mapped to a parameter", dict(variables={"x1": "m", "x2": "vel"}),
     "plant.variables.x1", "neither a continuous state nor an output"),
    ("parameter that is a derivative", dict(parameters={"der(pos)": 1.0}),
     "plant.parameters.der(pos)", "cannot be set before initialization"),
    ("structural parameter of an FMI 2.0 FMU", dict(structural={"n": 2}),
     "plant.structural.n", "is not a structural parameter"),
    ("a kind the FMU does not offer", dict(kind="ME"), "plant.kind", "the FMU offers only Co-Simulation"),
]


@pytest.mark.parametrize("what, plant, key, words", BAD, ids=[b[0] for b in BAD])
def test_bad_plant_mappings_are_one_line_errors_before_anything_runs(fmus, tmp_path, capsys, what, plant, key, words):
    fmu = fmus["cs_only_msd"] if what.startswith("a kind") else FMUS / "mass_spring_damper.fmu"
    path = msd_scenario(tmp_path, fmu, "bad", plant)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"[{key}]" in err and words in err, err
    assert not out.exists()


def test_x0_on_a_co_simulation_fmu_with_calculated_states_names_the_start_parameters(fmus, tmp_path, capsys):
    path = msd_scenario(tmp_path, fmus["qfmu"], "q", dict(variables={"x1": "x1", "x2": "x2", "u": "u1"}, kind="CS"))
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "[plant.x0]" in err and "x1_start" in err and "Co-Simulation" in err


def test_structural_parameters_must_be_the_fmus(fmus, tmp_path, capsys):
    path = msd_scenario(tmp_path, fmus["statespace3"], "s", dict(variables={"x1": "x[1]", "x2": "x[2]"},
                                                                  structural={"k": 2}))
    assert main(["run", str(path)]) == 2
    assert "[plant.structural.k]" in capsys.readouterr().err


def test_a_run_that_fails_at_t0_still_writes_results_and_report(make_fmu, tmp_path):
    """The FMU's equations cannot be evaluated at all: initialization fails at t = 0, and
    the run is a failed run with the FMI call and the time, not a traceback."""
    fmu = make_fmu("mass_spring_damper", "broken_msd",
                   "int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx)"
                   " { (void)t; (void)x; (void)u; (void)p; (void)dx; return 1; }\n")
    path = msd_scenario(tmp_path, fmu, "broken", {})
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 1
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "failed" and res["failure"]["reason"] == "fmu_error"
    assert res["failure"]["time"] == 0 and "ExitInitializationMode" in res["failure"]["message"]
    assert (out / "report.html").exists()


KERNEL_CASES = ["qfmu_me", "qfmu_cs", "pythonfmu_cs", "openmodelica_me", "statespace3_me", "statespace3_cs",
                "events_me", "events_me_euler", "binary_only_me"]


@pytest.mark.slow
@pytest.mark.parametrize("case", KERNEL_CASES)
def test_foreign_fmus_run_the_same_with_the_compiled_kernel_and_numpy(fmus, case, tmp_path):
    """The compiled kernel's raw FMI calls (FMI 2.0 and 3.0, ME and CS, array states read
    element-wise, FMUs with events taking the generic loop) give the NumPy run's final
    weights, parameters and history stack to 1e-10 relative."""
    name, plant = CLOSED_LOOP["events_me" if case == "events_me_euler" else case]
    plant = {**plant, "integrator": "euler"} if case == "events_me_euler" else plant
    g = -1.0 if name.startswith("openmodelica") else 1.0
    path = msd_scenario(tmp_path, fmus[name], case, plant, g=g, duration=3.0)
    runs = [simulation.simulate(scenario.load(path, [f'controller.kernel="{k}"'])) for k in ("c", "numpy")]
    c, ref = runs
    assert c.status == ref.status == "completed", (c.failure, ref.failure)
    assert c.settings.kernel == "c" and c.settings.fast_loop == (name != "events_msd" and plant.get("integrator", "euler") == "euler")
    for key in ("critic_weights", "actor_weights", "parameters", "state"):
        a, b = np.asarray(getattr(c.final, key)), np.asarray(getattr(ref.final, key))
        assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b)), (case, key)
    assert c.final.history_stack == ref.final.history_stack or (
        c.final.history_stack.replacements == ref.final.history_stack.replacements)
    assert c.final.events == ref.final.events


@pytest.mark.slow
@pytest.mark.parametrize("case", ["qfmu_cs", "pythonfmu_cs", "cs_only"])
def test_the_learning_fmu_drives_foreign_plants_in_a_plain_fmpy_loop_as_the_toolkit_does(fmus, case, tmp_path):
    """`export --learning` of the mass-spring-damper scenario on plants from other
    generators (qfmu's state-space FMU, a pythonfmu FMU, a CS-only FMU), each driven by
    a plain loop over fmpy's FMU classes: the final Wc, Wa, theta and state equal the
    toolkit's own run to 1e-8 relative (the same C, the same schedule)."""
    from masters import learning_loop

    from cladp_verify import export
    name, plant = CLOSED_LOOP[case]
    scn = scenario.load(msd_scenario(tmp_path, fmus[name], case, plant, duration=3.0))
    ours = simulation.simulate(scn)
    assert ours.status == "completed", ours.failure
    fmu = export.learning_fmu(scn, tmp_path / "controller.fmu")
    theirs, _, _ = learning_loop(scn, fmu, tmp_path)
    f = ours.final
    for key, value in (("Wc", f.critic_weights), ("Wa", f.actor_weights), ("theta", f.parameters), ("x", f.state)):
        assert np.max(np.abs(theirs[key] - value)) <= 1e-8 * np.max(np.abs(value)), (case, key)
    assert theirs["history"] == [f.history_stack.count, f.history_stack.replacements]


# ---- an LQR reference that is not a ground truth is refused (issue 27) ---------------------

def test_lqr_refusal_names_the_mode_the_input_cannot_move():
    """PBH oracle by hand: A = diag(1, -2), B = [0, 1]': the unstable mode 1 is not reachable;
    A = 0 (2 x 2) with B = [0, 1]': the double eigenvalue 0 keeps rank [A, B] = 1 < 2."""
    from cladp_verify import lqr
    assert lqr.unstabilizable_modes(np.diag([1.0, -2.0]), [[0.0], [1.0]]) == [1.0]
    assert lqr.unstabilizable_modes(np.zeros((2, 2)), [[0.0], [1.0]]) == [0.0, 0.0]
    why = lqr.refusal(np.zeros((2, 2)), [[0.0], [1.0]], np.eye(2), np.eye(1), None)
    assert why is not None and "not stabilizable" in why and "PBH" in why
    # a stable mode the input cannot move is no obstacle: diag(-1, -2), B = [0, 1]'
    assert lqr.unstabilizable_modes(np.diag([-1.0, -2.0]), [[0.0], [1.0]]) == []


def test_lqr_refusal_accepts_the_closed_form_double_integrator_and_refuses_a_wrong_P():
    """Double integrator, Q = I, R = 1: P = [[sqrt 3, 1], [1, sqrt 3]] in closed form."""
    from cladp_verify import lqr
    A, B, Q, R = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1)
    sol = lqr.lqr(A, B, Q, R)
    assert np.allclose(sol.P, [[3 ** 0.5, 1.0], [1.0, 3 ** 0.5]], atol=1e-12)
    assert lqr.refusal(A, B, Q, R, sol) is None
    indefinite = lqr.LQR(sol.K, np.array([[1.0, 0.0], [0.0, -1.0]]), sol.poles)
    why = lqr.refusal(A, B, Q, R, indefinite)
    assert why is not None and "P is indefinite" in why and "ARE residual" in why
    off = lqr.LQR(sol.K, sol.P * (1 + 1e-4), sol.poles)           # residual ~1e-4 of the terms
    assert "ARE residual" in (lqr.refusal(A, B, Q, R, off) or "")
    unstable = lqr.LQR(sol.K, sol.P, np.array([0.5, -1.0]))
    assert "not stable" in (lqr.refusal(A, B, Q, R, unstable) or "")


@pytest.mark.parametrize("b", ["0", "1e-12"])
def test_run_refuses_an_lqr_reference_of_a_plant_its_input_cannot_stabilize(tmp_path, b):
    """der(x) = x + b u with b = 0 (or too small to move x): exit 2 naming reference.source,
    with A and B, and no results folder (before: a run judged against P = 2e18, ARE
    residual 3e14, or a diverged run)."""
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "cladp_verify", "run", str(SCENARIOS / "first_order_conditions.toml"),
                        "--set", 'reference.source="lqr"', "--set", "plant.parameters.a=1",
                        "--set", f"plant.parameters.b={b}", "--out", str(out), "-q"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    line, = p.stderr.strip().splitlines()
    assert "first_order_conditions.toml" in line and "[reference.source]" in line and "not stabilizable" in line
    assert "A = [[1.0]]" in line and not out.exists()


def test_the_lqr_baseline_is_python_controls_solution_kept_bit_for_bit(tmp_path, monkeypatch):
    """Issue 28: ``lqr.lqr`` returns what ``control.lqr`` returns, computed once and read
    back from the cache bit for bit (complex poles too); an entry whose digest does not
    check is solved again; the closed-form oracle is the scalar ARE of ``x' = a x + b u``:
    ``p = (a + sqrt(a^2 + b^2 q / r)) r / b^2``."""
    import control

    from cladp_verify import lqr
    monkeypatch.setenv("CLADP_VERIFY_CACHE", str(tmp_path))
    monkeypatch.setattr(lqr, "_MEMO", {})
    A, B, Q, R = np.array([[0.0, 1.0], [-2.0, -0.3]]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1)
    first = lqr.lqr(A, B, Q, R)
    K, S, E = control.lqr(A, B, Q, R)
    entries = list((tmp_path / "lqr").glob("*.json"))
    assert len(entries) == 1
    lqr._MEMO.clear()
    again = lqr.lqr(A, B, Q, R)                    # from the file
    for got in (first, again):
        assert np.array_equal(got.K, K) and np.array_equal(got.P, S) and np.array_equal(got.poles, E)
        assert np.iscomplexobj(got.poles) and np.iscomplexobj(E)
    lqr._MEMO.clear()
    entries[0].write_text(entries[0].read_text().replace("[", "[9", 1))     # its digest no longer checks
    assert np.array_equal(lqr.lqr(A, B, Q, R).P, S)
    a, b, q, r = 0.7, 2.0, 3.0, 0.5
    p = (a + np.sqrt(a * a + b * b * q / r)) * r / b ** 2
    scalar = lqr.lqr([[a]], [[b]], [[q]], [[r]])
    assert abs(scalar.P[0, 0] - p) < 1e-12 * p and abs(scalar.K[0, 0] - b * p / r) < 1e-12 * p
    monkeypatch.setattr(lqr, "MAX_ENTRIES", 2)              # a sweep over plant errors: one baseline per run
    for q in (4.0, 5.0, 6.0):
        lqr.lqr([[a]], [[b]], [[q]], [[r]])
    assert len(list((tmp_path / "lqr").glob("*.json"))) == 2 and len(lqr._MEMO) == 2


def test_a_run_whose_lqr_baseline_is_cached_does_not_import_python_control(tmp_path):
    """Issue 28: the flagship's second run on a machine reads its LQR baseline from the cache,
    so the process never imports python-control or matplotlib (0.7 s of a 3 s command)."""
    import os
    import subprocess
    import sys
    code = ("import sys\nfrom cladp_verify.cli import main\n"
            f"main(['run', {str(SCENARIOS / 'paper_two_state.toml')!r}, '--out', {str(tmp_path / 'r')!r}, '-q', "
            "'--no-isolate'])\n"
            "print(sorted(m for m in ('control', 'matplotlib') if m in sys.modules))")
    env = {**os.environ, "CLADP_VERIFY_CACHE": str(tmp_path / "cache")}    # empty: the first run solves it
    for expected in (["control", "matplotlib"], []):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             env=env).stdout
        assert out.strip().splitlines()[-1] == repr(expected), out
