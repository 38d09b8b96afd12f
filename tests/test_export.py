"""The learned policy exported as an FMU (`cladp-verify export`), run in masters the
toolkit did not write: fmpy's `simulate_fmu`, and a plain loop over fmpy's FMU classes
driving the plant FMU."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from masters import learning_loop, slave
from shipped import FMUS, SCENARIOS

from cladp_verify import actor, export, pipeline, results, scenario
from cladp_verify.cli import main
from cladp_verify.fmu import build
from cladp_verify.fmu.plant import Plant


@pytest.fixture(scope="module")
def run_and_policy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("export")
    _, out = pipeline.run_file(SCENARIOS / "paper_two_state.toml", ["duration=3"], out=tmp / "run")
    return out, export.policy_fmu(out, tmp / "policy.fmu")


@pytest.fixture(scope="module")
def policy3(run_and_policy, tmp_path_factory):
    out, _ = run_and_policy
    return export.policy_fmu(out, tmp_path_factory.mktemp("export3") / "policy3.fmu", fmi=3)


@pytest.mark.parametrize("fmi", [2, 3])
def test_the_policy_fmu_validates_and_carries_the_run(run_and_policy, policy3, fmi):
    from fmpy.validation import validate_fmu
    out, fmu = run_and_policy
    fmu = fmu if fmi == 2 else policy3
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu), validate=True)             # fmpy's schema validation
    res = json.loads((out / "results.json").read_text())
    assert res["scenario"]["sha256"] in md.description and "verdict" in md.description
    assert md.fmiVersion == f"{fmi}.0"
    assert [v.name for v in md.modelVariables if v.causality == "input"] == ["x1", "x2"]
    assert [v.name for v in md.modelVariables if v.causality == "output"] == ["u"]
    Wa = [float(v.start) for v in md.modelVariables if v.name.startswith("Wa_")]
    assert Wa == res["final"]["actor_weights"]
    assert md.modelExchange is not None and md.coSimulation is not None


@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
@pytest.mark.parametrize("fmi", [2, 3])
def test_fmpy_simulate_fmu_computes_the_policy_of_eq_Vu(run_and_policy, policy3, kind, fmi):
    out, fmu = run_and_policy
    fmu = fmu if fmi == 2 else policy3
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=3"])
    Wa = results.load(out).final.actor_weights
    for x in ([0.5, -0.3], [-1.2, 0.8], [0.0, 0.0]):
        r = simulate_fmu(str(fmu), fmi_type=kind, stop_time=0.002, output_interval=0.001,
                         start_values={"x1": x[0], "x2": x[1]})
        t = scn.model.terms(np.array(x))
        u = actor.policy(np.linalg.inv(scn.R), t.g, t.dsigma, Wa)
        assert abs(r["u"][-1] - u[0]) <= 1e-12 * max(1.0, abs(u[0]))


@pytest.mark.parametrize("fmi", [2, 3])
def test_the_policy_fmu_drives_the_plant_fmu_in_a_plain_fmpy_loop_as_the_toolkit_does(run_and_policy, policy3, fmi,
                                                                                        tmp_path):
    """Both FMUs in Co-Simulation, stepped by a loop over fmpy's FMU2Slave (no cladp-verify
    code in the loop), against two oracles: a toolkit run with the same frozen policy
    (controller.learning = false, initial.Wa = the run's final Wa, plant.kind = "CS",
    every step recorded), and the same policy computed from the model's expression trees
    with actor.policy, driving the plant through the toolkit's Plant. The trajectories
    agree to 1e-9 over 3 s at 1 ms, for the FMI 2.0 and the FMI 3.0 policy (the plant FMU
    is FMI 2.0 in both)."""
    out, fmu = run_and_policy
    fmu = fmu if fmi == 2 else policy3
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=3"])
    Wa = results.load(out).final.actor_weights
    Rinv = np.linalg.inv(scn.R)
    plant_dir, _ = build.prepare(FMUS / "two_state.fmu")
    policy_dir = extract(str(fmu), str(tmp_path / "policy"))
    pmd, qmd = read_model_description(str(plant_dir)), read_model_description(policy_dir)
    vr = lambda md, names: [next(v.valueReference for v in md.modelVariables if v.name == n) for n in names]
    plant = slave(plant_dir, pmd, "plant", {"x1": -1.0, "x2": -1.0})      # x(0) of the scenario
    policy = slave(policy_dir, qmd, "policy")
    x_vr, u_vr = vr(pmd, ["x1", "x2"]), vr(pmd, ["u"])
    in_vr, out_vr = vr(qmd, ["x1", "x2"]), vr(qmd, ["u"])
    dt, steps = 1e-3, 3000
    theirs = np.empty((steps + 1, 2))
    for k in range(steps + 1):
        x = plant.getReal(x_vr)
        theirs[k] = x
        if k == steps:
            break
        policy.setReal(in_vr, x)
        plant.setReal(u_vr, policy.getReal(out_vr))
        plant.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        policy.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
    for f in (plant, policy):
        f.terminate()
        f.freeInstance()

    frozen = pipeline.run_file(SCENARIOS / "paper_two_state.toml",
                               ["duration=3", 'plant.kind="CS"', "controller.learning=false", "output.record_every=1",
                                f"initial.Wa=[{', '.join(repr(float(w)) for w in Wa)}]"], out=tmp_path / "frozen")[0]
    assert frozen.status == "completed" and frozen.settings.learning is False
    assert np.array_equal(frozen.final.actor_weights, Wa)                 # nothing adapted
    assert frozen.series["x"].shape == theirs.shape
    assert np.max(np.abs(theirs - frozen.series["x"])) <= 1e-9

    ours = np.empty_like(theirs)
    with Plant(FMUS / "two_state.fmu", "CS") as p:
        p.setup({"x1": -1.0, "x2": -1.0})
        xs, us = p.select(["x1", "x2"]), p.select(["u"])
        for k in range(steps + 1):
            x = p.get(xs)
            ours[k] = x
            if k == steps:
                break
            t = scn.model.terms(x)
            p.set(us, actor.policy(Rinv, t.g, t.dsigma, Wa))
            p.advance(dt, k * dt)
    assert np.max(np.abs(theirs[0] - [-1.0, -1.0])) == 0
    assert np.max(np.abs(theirs - ours)) <= 1e-9
    assert np.linalg.norm(theirs[-1]) < 0.2 * np.linalg.norm(theirs[0])      # the policy regulates


def test_export_refuses_a_changed_scenario_and_a_bad_output(run_and_policy, tmp_path, capsys):
    out, _ = run_and_policy
    assert main(["export", str(out), "-o", str(tmp_path / "p.fmu")]) == 0
    assert main(["fmu", "inspect", str(tmp_path / "p.fmu")]) == 0
    assert "Wa_1" in capsys.readouterr().out
    assert main(["export", str(out), "-o", str(tmp_path / "p.zip")]) == 2
    copy = tmp_path / "run"
    shutil.copytree(out, copy)
    data = json.loads((copy / "results.json").read_text())
    data["scenario"]["sha256"] = "0" * 64
    (copy / "results.json").write_text(json.dumps(data))
    assert main(["export", str(copy), "-o", str(tmp_path / "q.fmu")]) == 2
    assert "scenario changed" in capsys.readouterr().err
    assert not (tmp_path / "q.fmu").exists()


def test_the_closed_loop_ssp_runs_in_fmpys_ssp_master(run_and_policy, tmp_path):
    """`export --ssp`: fmpy reads the SSD (with schema validation) and simulates it. Its
    master is a Jacobi one (all components step, then the connections are applied, every
    connector starting at 0), so the plant gets the policy of the state one step back; the
    oracle is that same schedule on the toolkit's Plant with actor.policy, to 1e-9."""
    import zipfile

    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd, read_ssv
    out, _ = run_and_policy
    ssp = tmp_path / "loop.ssp"
    assert main(["export", str(out), "-o", str(tmp_path / "p.fmu"), "--ssp", str(ssp)]) == 0
    assert read_ssd(str(ssp)).name == "paper_two_state_closed_loop"
    zipfile.ZipFile(ssp).extractall(tmp_path / "x")
    params = read_ssv(str(tmp_path / "x" / "resources" / "run.ssv"))
    dt, steps = 1e-3, 3000
    r = simulate_ssp(str(ssp), stop_time=steps * dt - dt / 2, step_size=dt, parameter_set=params)
    theirs = np.column_stack([r["plant.x1"], r["plant.x2"]])

    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=3"])
    Wa, Rinv = results.load(out).final.actor_weights, np.linalg.inv(scn.R)
    ours = np.empty((steps, 2))
    with Plant(FMUS / "two_state.fmu", "CS") as p:
        p.setup({"x1": -1.0, "x2": -1.0})
        xs, us = p.select(["x1", "x2"]), p.select(["u"])
        u, x_conn = np.zeros(1), np.zeros(2)
        for k in range(steps):
            p.set(us, u)
            p.advance(dt, k * dt)
            x_new = p.get(xs)
            t = scn.model.terms(x_conn)
            u, x_conn = actor.policy(Rinv, t.g, t.dsigma, Wa), x_new
            ours[k] = x_new
    assert theirs.shape == ours.shape
    assert np.max(np.abs(theirs - ours)) <= 1e-9
    assert np.linalg.norm(theirs[-1]) < 0.2 * np.linalg.norm([-1.0, -1.0])


# ---- the learning controller (export --learning) ------------------------------------

def _relative(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


LEARNING_CASES = [
    ("paper_two_state", [], "ME", 2),                         # the flagship run as shipped: ME, Euler, 10 s
    ("dc_motor_lqr", [], "ME", 2),                            # linear, an FMI 3.0 plant, as shipped
    ("mass_spring_damper_lqr", [], "CS", 2),                  # linear, CS as shipped, 20 s
    ("paper_two_state", [], "CS", 2),
    ("paper_two_state", ["duration=2", 'plant.integrator="imex"'], "ME", 2),
    ("paper_two_state", ["duration=2", 'plant.integrator="imex"'], "CS", 2),
    ("paper_two_state", ["duration=2", 'plant.integrator="rk4"'], "CS", 2),
    ("paper_two_state_published_code", ["duration=2", 'controller.actor="reduced"'], "ME", 2),
    ("paper_two_state", ["duration=2", "history.start=0.5"], "CS", 2),
    ("two_link_robot", ["duration=20"], "ME", 2),             # 4 states, 10 basis terms, 8 398 replacements
    ("paper_two_state", ["duration=3", "probing.amplitudes=[0.3, 0.2]", "probing.frequencies=[1.0, 2.3]",
                         "probing.phases=[0.1, 0.5]", "probing.decay=2.0", "probing.off_time=2.5"], "CS", 2),
    ("paper_two_state", [], "ME", 3),                         # the same controller as an FMI 3.0 FMU
    ("mass_spring_damper_lqr", [], "CS", 3),
    ("paper_two_state", ["duration=2", 'plant.integrator="rk4"'], "CS", 3),
    ("paper_two_state", ["duration=2", 'controller.identifier="integral"'], "ME", 2),   # the integral form
    ("paper_two_state", ["duration=2", 'controller.identifier="integral"', "history.integral_window=0.05"], "CS", 2),
]


@pytest.mark.parametrize("name,overrides,kind,fmi", LEARNING_CASES)
def test_the_learning_fmu_in_a_plain_fmpy_loop_reproduces_the_toolkits_learning_run(name, overrides, kind, fmi,
                                                                                     tmp_path):
    """The Done-when of export --learning: final Wc, Wa and theta within 1e-8 relative of
    the toolkit's own run at the same step, with the state and the history stack. The loop
    is fmpy's FMU classes only: in CS the plant FMU steps itself (the toolkit's run with
    plant.kind = "CS"); in ME the loop steps the plant FMU by explicit Euler at dt, which
    is the toolkit's Model Exchange run with euler or imex, the shipped runs as they are."""
    from fmpy.validation import validate_fmu

    from cladp_verify import simulation
    scn = scenario.load(SCENARIOS / f"{name}.toml", [*overrides, f'plant.kind="{kind}"'])
    fmu = export.learning_fmu(scn, tmp_path / "controller.fmu", fmi=fmi)
    assert validate_fmu(str(fmu)) == []
    ours = simulation.simulate(scn)
    assert ours.status == "completed"
    theirs, _, _ = learning_loop(scn, fmu, tmp_path, plant_kind=kind)
    f = ours.final
    assert _relative(theirs["Wc"], f.critic_weights) <= 1e-8
    assert _relative(theirs["Wa"], f.actor_weights) <= 1e-8
    assert _relative(theirs["theta"], f.parameters) <= 1e-8
    assert _relative(theirs["x"], f.state) <= 1e-8
    assert theirs["history"] == [f.history_stack.count, f.history_stack.replacements]
    assert f.history_stack.replacements > 0                   # the stack did work


@pytest.mark.parametrize("fmi", [2, 3])
def test_the_learning_fmu_learns_the_analytic_optimum_and_passes_fmpys_checks(tmp_path, fmi):
    """Independent of the toolkit's run: on paper_two_state (V* = x1^2/2 + x2^2, so
    W* = [0.5, 0, 1]) the learning FMU, driven by fmpy, ends within 1 % of W*; the true
    drift parameters are [-1, 1, -0.5, -0.5]. fmpy's validate_fmu finds no problem, the
    FMU state can be saved and restored, and a wrong step is refused."""
    from fmpy.validation import validate_fmu
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ['plant.kind="CS"'])
    fmu = export.learning_fmu(scn, tmp_path / "controller.fmu", fmi=fmi)
    assert validate_fmu(str(fmu)) == []
    theirs, ctrl, cmd = learning_loop(scn, fmu, tmp_path / "a")
    W = np.array([0.5, 0.0, 1.0])
    assert np.linalg.norm(theirs["Wc"] - W) <= 0.01 * np.linalg.norm(W)
    assert np.max(np.abs(theirs["theta"] - [-1, 1, -0.5, -0.5])) <= 0.01
    vr = {v.name: v.valueReference for v in cmd.modelVariables}
    state = ctrl.getFMUstate()                                # saved at t = 10 s
    before = ctrl.getReal([vr["Wc_1"], vr["Wa_1"], vr["theta_1"]])
    ctrl.setReal([vr["x1"], vr["x2"]], [0.3, -0.2])
    ctrl.getReal([vr["u"]])
    ctrl.doStep(currentCommunicationPoint=10.0, communicationStepSize=scn.config.dt)
    moved = ctrl.getReal([vr["Wc_1"], vr["Wa_1"], vr["theta_1"]])
    assert moved != before
    ctrl.setFMUstate(state)
    assert ctrl.getReal([vr["Wc_1"], vr["Wa_1"], vr["theta_1"]]) == before
    saved = ctrl.serializeFMUstate(state)                     # and through bytes, into a new state
    ctrl.doStep(currentCommunicationPoint=10.0, communicationStepSize=scn.config.dt)
    ctrl.setFMUstate(ctrl.deSerializeFMUstate(saved))
    assert ctrl.getReal([vr["Wc_1"], vr["Wa_1"], vr["theta_1"]]) == before
    from fmpy.fmi1 import FMICallException
    with pytest.raises(FMICallException):
        ctrl.doStep(currentCommunicationPoint=10.0, communicationStepSize=2 * scn.config.dt)
    ctrl.freeInstance()


def test_the_learning_loop_ssp_runs_in_fmpys_ssp_master_and_learns(tmp_path, capsys):
    """`export SCENARIO --learning --ssp`: fmpy reads the SSD (with schema validation) and
    simulates plant and learning controller with its Jacobi master (the controller sees
    the state one step late, and x = 0 at its first step, before any exchange: with
    history.start = dt that measurement stays out of the history stack). The controller's
    weights are declared as connectors, so the master records them: the critic ends
    within 2 % of W* = [0.5, 0, 1], and `fmu inspect` reads the controller FMU."""
    import zipfile

    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd, read_ssv
    ssp, fmu = tmp_path / "learning.ssp", tmp_path / "controller.fmu"
    assert main(["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "-o", str(fmu), "--ssp", str(ssp)]) == 0
    assert "history.start=0.001" in capsys.readouterr().err       # the note on Jacobi masters
    assert main(["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "-o", str(fmu), "--ssp", str(ssp),
                 "--set", "history.start=0.001"]) == 0
    assert main(["fmu", "inspect", str(fmu)]) == 0
    text = capsys.readouterr().out
    assert "Co-Simulation" in text and "Wc_1" in text and "eta_c1" in text
    assert read_ssd(str(ssp)).name == "paper_two_state_closed_loop"
    zipfile.ZipFile(ssp).extractall(tmp_path / "x")
    params = read_ssv(str(tmp_path / "x" / "resources" / "run.ssv"))
    dt = 1e-3
    r = simulate_ssp(str(ssp), stop_time=10.0 - dt / 2, step_size=dt, parameter_set=params)
    Wc = np.array([r[f"controller.Wc_{i}"][-1] for i in (1, 2, 3)])
    W = np.array([0.5, 0.0, 1.0])
    assert np.linalg.norm(Wc - W) <= 0.02 * np.linalg.norm(W)
    assert np.linalg.norm([r["plant.x1"][-1], r["plant.x2"][-1]]) < 0.01


@pytest.mark.parametrize("fmi", [2, 3])
def test_the_learning_fmu_reports_divergence_where_the_toolkits_run_diverges(tmp_path, fmi):
    """The published code's laws with the paper's k_theta diverge (theta passes the
    divergence limit at t = 1.945 s in the toolkit's run); the FMU refuses the step at the
    same communication point, with the reason in the log."""
    from fmpy.fmi1 import FMICallException

    from cladp_verify import simulation
    scn = scenario.load(SCENARIOS / "paper_two_state.toml",
                        ["duration=3", 'controller.laws="published-code"', 'plant.kind="CS"'])
    ours = simulation.simulate(scn)
    assert ours.status == "failed" and ours.failure.reason == "diverged"
    fmu = export.learning_fmu(scn, tmp_path / "controller.fmu", fmi=fmi)
    k_fail = int(round(ours.failure.time / scn.config.dt))
    learning_loop(scn, fmu, tmp_path / "a", steps=k_fail - 1)      # runs up to the step before
    with pytest.raises(FMICallException):
        learning_loop(scn, fmu, tmp_path / "b", steps=k_fail)


@pytest.mark.parametrize("overrides,key", [
    (['controller.algorithm="pe-actor-critic"'], "controller.algorithm"),
    (['plant.integrator="radau"'], "plant.integrator"),
    (['controller.derivatives="exact"'], "controller.derivatives"),
])
def test_export_learning_refuses_what_the_fmu_cannot_run(overrides, key, tmp_path, capsys):
    args = ["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "-o", str(tmp_path / "c.fmu")]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "c.fmu").exists()


def test_export_without_learning_wants_a_run(tmp_path, capsys):
    assert main(["export", str(SCENARIOS / "paper_two_state.toml"), "-o", str(tmp_path / "p.fmu")]) == 2
    assert "--learning" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:                       # argparse's own refusal, exit 2
        main(["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "--fmi", "4",
              "-o", str(tmp_path / "c.fmu")])
    assert e.value.code == 2 and "--fmi" in capsys.readouterr().err


def test_fmu_inspect_reads_the_fmi3_policy(run_and_policy, tmp_path, capsys):
    out, _ = run_and_policy
    assert main(["export", str(out), "-o", str(tmp_path / "p3.fmu"), "--fmi", "3"]) == 0
    assert "controller.learning=false" in capsys.readouterr().err        # the frozen run's command
    assert main(["fmu", "inspect", str(tmp_path / "p3.fmu")]) == 0
    text = capsys.readouterr().out
    assert "3.0" in text and "Model Exchange, Co-Simulation" in text and "Wa_1" in text


@pytest.mark.parametrize("kind,kernel", [("ME", "c"), ("ME", "numpy"), ("CS", "c"), ("CS", "numpy")])
def test_history_start_keeps_earlier_measurements_out_of_the_stack(kind, kernel):
    """history.start = 0.5 s, a run of 0.514 s at 1 ms: the window of 9 fills from step
    500, so steps 500..513 push 14 samples and offer 14 - 8 = 6, all stored while the stack
    fills (hand count). Without it the 30-sample stack is full."""
    from cladp_verify import simulation
    base = ["duration=0.514", f'plant.kind="{kind}"', f'controller.kernel="{kernel}"']
    late = simulation.simulate(scenario.load(SCENARIOS / "paper_two_state.toml", [*base, "history.start=0.5"]))
    full = simulation.simulate(scenario.load(SCENARIOS / "paper_two_state.toml", base))
    assert late.status == full.status == "completed"
    assert late.settings.kernel == kernel
    assert late.final.history_stack.count == 6
    assert full.final.history_stack.count == 30


def test_a_closed_toolkit_plant_leaves_fmpys_logging_working(tmp_path):
    """fmpy's native log proxy keeps one global pointer to the last logger it was given.
    The toolkit's Plant once gave it a logger of its own, freed with the plant, so the next
    message of any FMU in the process (here an fmpy FMU2Slave of the learning controller
    refusing a step) crashed Python. Now the message is printed by fmpy, and the toolkit's
    plants still get their own messages."""
    import gc

    from fmpy.fmi1 import FMICallException
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ['plant.kind="CS"'])
    fmu = export.learning_fmu(scn, tmp_path / "controller.fmu")
    with Plant(FMUS / "two_state.fmu", "CS") as p:
        p.setup({"x1": -1.0, "x2": -1.0})
    del p
    gc.collect()
    folder = extract(str(fmu), str(tmp_path / "c"))
    ctrl = slave(folder, read_model_description(folder), "controller")
    with pytest.raises(FMICallException):
        ctrl.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.0)
    ctrl.freeInstance()


@pytest.mark.parametrize("kind", ["ME", "CS"])
def test_a_frozen_policy_run_adapts_nothing_with_either_kernel(kind):
    """controller.learning = false: Wc, Wa, theta stay at their initial values exactly,
    with the compiled kernel and with the NumPy controller, whose trajectories agree."""
    from cladp_verify import simulation
    runs = {}
    for k in ("c", "numpy"):
        scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=2", f'plant.kind="{kind}"',
                                                                 "controller.learning=false", f'controller.kernel="{k}"',
                                                                 "initial.Wa=[0.4, 0.1, 0.9]"])
        runs[k] = r = simulation.simulate(scn)
        assert r.status == "completed" and r.settings.kernel == k and r.settings.learning is False
        assert list(r.final.actor_weights) == [0.4, 0.1, 0.9]
        assert list(r.final.critic_weights) == list(scn.config.initial.Wc)
        assert list(r.final.parameters) == list(scn.config.initial.theta)
    assert np.max(np.abs(runs["c"].series["x"] - runs["numpy"].series["x"])) <= 1e-12


def test_a_frozen_policy_needs_the_cl_controller(tmp_path, capsys):
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "controller.learning=false", "--set",
                 'controller.algorithm="pe-actor-critic"', "--out", str(tmp_path / "r")]) == 2
    assert "controller.learning" in capsys.readouterr().err


@pytest.mark.parametrize("which", ["learning", "policy"])
@pytest.mark.parametrize("fmi", [2, 3])
def test_the_exported_fmus_refuse_calls_out_of_order_and_survive_a_second_free(run_and_policy, policy3, which, fmi,
                                                                                 tmp_path):
    """The one state machine of the exported FMUs' FMI layers (templates/fmi2.c, fmi3.c):
    a master that steps before initializing, leaves initialization mode it never entered,
    initializes twice or steps after terminating gets an error status and the FMU's
    message naming the call and the state in its log; after a reset the instance works;
    the FMU state restores an input set after it was saved (the policy FMU's too); freeing
    an instance twice and then calling it neither crashes the host (the master runs in a
    subprocess, so a crash fails this test instead of ending the run) nor is accepted."""
    import subprocess
    import sys
    from pathlib import Path
    if which == "learning":
        scn = scenario.load(SCENARIOS / "paper_two_state.toml", ['plant.kind="CS"'])
        fmu = export.learning_fmu(scn, tmp_path / "controller.fmu", fmi=fmi)
    else:
        fmu = run_and_policy[1] if fmi == 2 else policy3
    folder = extract(str(fmu), str(tmp_path / "fmu"))
    r = subprocess.run([sys.executable, "-c", f"import masters; masters.out_of_order({str(folder)!r})"],
                       cwd=Path(__file__).parent, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    fn = f"fmi{fmi}"
    assert r.stdout.splitlines() == [
        f"[ERROR] {fn}DoStep: not allowed in the current state (instantiated)",
        "refused: doStep before initialization",
        f"[ERROR] {fn}ExitInitializationMode: not allowed in the current state (instantiated)",
        "refused: exitInitializationMode before enterInitializationMode",
        "stepped",
        f"[ERROR] {fn}EnterInitializationMode: not allowed in the current state (step mode)",
        "refused: enterInitializationMode after initialization",
        "restored 0.0",
        f"[ERROR] {fn}DoStep: not allowed in the current state (terminated)",
        "refused: doStep after terminate",
        "freed twice",
        "refused: doStep on a freed instance"]


@pytest.mark.parametrize("fmi", [2, 3])
def test_the_exported_fmus_value_references_come_from_their_model_description_rows(fmi):
    """The C of both exported FMUs reads its value references from #defines generated from
    the rows that render its model description (export.archive.c_value_references), so a
    value reference is written in one place. Oracle: a hand count for paper_two_state
    (n = 2, p = 4, m = 1, L = 3, so z has 2 + 4 + 3 + 3 + 9 = 21 entries and the learning
    FMU 9 + 4 + 16 + 21 = 50 parameters), and the value references in the rendered model
    description. The rows of a block must be consecutive."""
    import re
    import xml.etree.ElementTree as ET

    from cladp_verify.export import archive, learning, policy
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ['plant.kind="CS"'])
    ints = 1 if fmi == 2 else 77                                 # FMI 3.0: unique across types
    cases = [(learning.variables(scn, np.zeros(21)),
              dict(VR_X=1, VR_U=3, VR_Z=4, VR_DELTA=25, VR_LAMBDA=26, VR_PAR=27, VR_HINT=ints, N_FLOAT=77, N_INT=2,
                   VR_INT0=ints)),
             (policy._variables(scn, np.zeros(3), np.eye(1)),
              dict(VR_X=1, VR_U=3, VR_WA=4, VR_R=7, N_FLOAT=8, N_INT=0, VR_INT0=1 if fmi == 2 else 8))]
    for rows, expected in cases:
        defines = {k: int(v) for k, v in re.findall(r"#define (\w+) (\d+)", archive.c_value_references(fmi, rows))}
        assert defines == expected
        xml = archive.model_description(fmi, rows, identifier="x", model_name="x", token="{0}", description="",
                                        tag="Run", annotation={}, me=False)
        vr = {e.get("name"): int(e.get("valueReference")) for e in ET.fromstring(xml).iter()
              if e.get("valueReference") is not None and e.get("name")}
        firsts = {}
        for r in rows:
            firsts.setdefault(r.block, r.name)
        assert {f"VR_{b.upper()}": vr[name] for b, name in firsts.items()} == {
            k: v for k, v in expected.items() if k.startswith("VR_") and k != "VR_INT0"}
    apart = [archive.Variable("a", "input", "continuous", block="x"), archive.Variable("b", "output", "continuous", block="u"),
             archive.Variable("c", "input", "continuous", block="x")]
    with pytest.raises(ValueError, match="not consecutive"):
        archive.c_value_references(fmi, apart)


_HAND_LAYOUT = [
    (r"\[[^\]\[]*\b(?!0\]|1\])\d+\b[^\]\[]*\]", "an index or size written as a number"),
    (r"(==|!=)\s*-?[1-9]\d*\b", "a status or code compared with a bare number"),
    (r"^\s*(#define|enum)\s*\{?\s*(?!DIM\b|MODEL_STATE_SIZE\b|HM\b)(\w+)", "a size or offset defined by hand"),
]


def _hand_written_layout(c: str) -> list[str]:
    """The places in the C text ``c`` (comments dropped) where a layout is written by hand:
    a number inside ``[...]`` other than ``[0]`` or ``[1]`` (a one-element array), a
    comparison with a nonzero number (status codes, integrator codes), a ``#define`` or
    ``enum`` other than the C file's own DIM, MODEL_STATE_SIZE and HM/WN (the buffers'
    sizes). The compile-time check of the generated value references (``typedef char
    ..._check[(VR_X == 1 && ...) ? 1 : -1]``) is where the blocks' order is asserted, and
    is not scanned."""
    import re
    code = re.sub(r"/\*.*?\*/|typedef char \w+_check\[.*?\? 1 : -1\];", "", c, flags=re.S)
    return [f"{why}: {m.group(0).strip()}" for pattern, why in _HAND_LAYOUT
            for m in re.finditer(pattern, code, flags=re.M)]


def test_the_learning_fmus_c_reads_every_layout_from_the_generated_names():
    """controller.c finds delta, z, the parameters, the stack's counters and the status
    codes through the generated names only (CV_ROW_*, CV_Z_*, CV_PAR_*, CV_HINT_*, the
    enum cv_status, CV_EULER/CV_IMEX/CV_RK4), so that a change of a layout cannot leave it
    reading the wrong slot. The scan fails on the hand-written forms it used to have."""
    from cladp_verify import kernel
    assert _hand_written_layout(kernel.template("controller.c")) == []
    old = ["double row[1 + 2 * CV_N + CV_M + CV_P + 2 * CV_L + 3];", ": vr == VR_DELTA ? s->row[1 + 2 * n + m + p + 2 * L]",
           'if (status == 1) return "diverged";', "if (cv_rates(c, t, x, y, NULL, k2, u, NULL) == 2) return x;",
           "#define NZ (n + p + 2 * L + L * L)", "enum { ROW = 1 + 2 * CV_N };", "k->beta = g[4];",
           "if (CV_INTEGRATOR == 1) cv_imex_prepare(&c->ctx, CV_DT);", "int64_t Hint[4];"]
    assert all(_hand_written_layout(line) for line in old)


@pytest.mark.parametrize("fmi", [2, 3])
def test_the_learning_fmus_parameter_offsets_name_the_model_descriptions_rows(fmi):
    """The two generations of the parameter vector agree: for every field of
    export.learning.PARAMETERS, VR_PAR + CV_PAR_<FIELD> is the value reference of the
    model description's variable of that name (its first entry), and the start values
    are the scenario's gains; the Integer outputs read the stack's counters by name."""
    import re

    from cladp_verify.export import archive, learning
    scn = scenario.load(SCENARIOS / "two_link_robot.toml")
    files = learning._files(scn, fmi)
    source = files["sources/controller.c"].decode()
    defines = {k: int(v) for k, v in re.findall(r"#define (CV_PAR_\w+|VR_PAR) (\d+)", source)}
    first = {"z0": "x_hat0_x1"}
    rows = {r["name"]: r for r in archive.numbered(fmi, learning.variables(scn, np.zeros(defines["CV_PAR_Z0_SIZE"])))}
    for f in learning.PARAMETERS.fields:
        name = first.get(f.name, f.name if not f.shape else f.name + "_1" * len(f.shape))
        assert defines["VR_PAR"] + defines[f"CV_PAR_{f.name.upper()}"] == rows[name]["vr"]
    assert rows["k_x_1_1"]["start"] == scn.gains.k_x[0, 0] and rows["nu"]["start"] == scn.gains.nu
    assert "static const int cv_int_outputs[] = {CV_HINT_COUNT, CV_HINT_REPLACEMENTS};" in source


def test_export_learning_refuses_a_law_without_a_compiled_kernel(tmp_path, capsys, monkeypatch):
    """The learning FMU is the kernel's C, so a law the registry declares without a kernel
    (the PE baseline, or the test package's cl-spectral registered through the entry point)
    is refused in one line naming controller.algorithm and the law, exit 2, no FMU."""
    from pathlib import Path
    monkeypatch.syspath_prepend(str(Path(__file__).parent / "lawpkg"))
    for law in ("pe-actor-critic", "cl-spectral"):
        assert main(["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "-o", str(tmp_path / "c.fmu"),
                     "--set", f'controller.algorithm="{law}"']) == 2
        err = capsys.readouterr().err
        assert "[controller.algorithm]" in err and f"{law!r} has no compiled kernel" in err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "c.fmu").exists()


def test_export_works_from_another_folder_than_the_run_s(tmp_path, monkeypatch, capsys):
    """Issue 27: a run made with a relative scenario path and a relative --out, exported
    from another working folder, used to fail with 'the run's scenario file is not there
    any more'. Paths are resolved once at start, so the results folder names them whole."""
    project = tmp_path / "project"
    shutil.copytree(SCENARIOS, project / "scenarios")
    shutil.copytree(FMUS, project / "fmus", ignore=shutil.ignore_patterns("src"))
    monkeypatch.chdir(project)
    assert main(["run", "scenarios/paper_two_state.toml", "--set", "duration=1", "--set", "verification.enabled=false",
                 "--set", "gates=[]", "--out", "runs/flagship", "-q"]) == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    capsys.readouterr()
    assert main(["export", str(project / "runs" / "flagship"), "-o", "policy.fmu"]) == 0, capsys.readouterr().err
    md = read_model_description(str(elsewhere / "policy.fmu"))
    Wa = [float(v.start) for v in md.modelVariables if v.name.startswith("Wa_")]
    assert Wa == results.load(project / "runs" / "flagship").final.actor_weights.tolist()


# ---- the SSPs in libcosim and ecos (issue 27) -------------------------------------------

X0 = [-1.2, -0.7]                     # not the FMU's start values (-1, -1): a master that ignores x0 fails


def _ssp_parts(ssp, tmp_path):
    """The plant and controller FMUs of an exported SSP, extracted; its plant start values
    (resources/plant.ssv); its wires as (from, to) pairs of (component, variable)."""
    import xml.etree.ElementTree as ET
    import zipfile

    from fmpy.ssp.ssd import read_ssv
    folder = tmp_path / "ssp"
    zipfile.ZipFile(ssp).extractall(folder)
    ssd = ET.parse(folder / "SystemStructure.ssd").getroot()
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription"}
    comp = lambda c: "plant" if c == "plant" else "ctrl"
    wires = [((comp(c.get("startElement")), c.get("startConnector")), (comp(c.get("endElement")), c.get("endConnector")))
             for c in ssd.iterfind(".//ssd:Connection", ns)]
    ctrl = next(c.get("name") for c in ssd.iterfind(".//ssd:Component", ns) if c.get("name") != "plant")
    dirs = {k: extract(str(folder / "resources" / f"{name}.fmu"), str(tmp_path / k))
            for k, name in (("plant", "plant"), ("ctrl", ctrl))}
    start = {p.name: float(p.value) for p in read_ssv(str(folder / "resources" / "plant.ssv")).parameters}
    return dirs, start, wires, ctrl


def _jacobi_policy(scn, Wa, x0, dt, steps):
    """The oracle of the policy SSP in libcosim and ecos, no exported FMU in it: the
    toolkit's Plant (CS) with actor.policy (`eq:Vu`) on the Jacobi schedule those masters
    run: u(x(0)) set after initialization, then each step the plant steps and u(x) of the
    state before the step is applied (the policy FMU's output is read before its input
    is updated)."""
    Rinv = np.linalg.inv(scn.R)
    pol = lambda x: (lambda t: actor.policy(Rinv, t.g, t.dsigma, Wa))(scn.model.terms(np.asarray(x)))
    xs = np.empty((steps + 1, len(x0)))
    with Plant(scn.fmu_path, "CS") as p:
        p.setup(dict(zip(scn.state_vars, x0)))
        sx, su = p.select(scn.state_vars), p.select(scn.input_vars)
        xs[0] = p.get(sx)
        seen = xs[0]
        p.set(su, pol(seen))
        for k in range(steps):
            p.advance(dt, k * dt)
            xs[k + 1] = p.get(sx)
            p.set(su, pol(seen))
            seen = xs[k + 1]
    return xs


@pytest.fixture(scope="module")
def policy_ssp_from_x0(tmp_path_factory):
    """The flagship's policy SSP of a 3 s run from x(0) = X0 (the FMU starts at -1, -1)."""
    tmp = tmp_path_factory.mktemp("x0")
    res, out = pipeline.run_file(SCENARIOS / "paper_two_state.toml",
                                 ["duration=3", f"plant.x0={X0}", "verification.enabled=false", "gates=[]"],
                                 out=tmp / "run")
    assert res.status == "completed"
    assert main(["export", str(out), "-o", str(tmp / "p.fmu"), "--ssp", str(tmp / "loop.ssp")]) == 0
    return out, tmp / "loop.ssp"


@pytest.mark.parametrize("master", ["libcosim", "libcosim-osp", "ecos"])
def test_the_policy_ssp_runs_from_the_runs_x0_in_libcosim_and_ecos_as_the_jacobi_oracle(policy_ssp_from_x0, master,
                                                                                         tmp_path):
    """libcosim (libcosimpy) and ecos (ecospy) load the exported SSP, start the plant at
    the run's x(0) (ecos from the plant component's parameter binding; libcosim, whose SSP
    loader binds parameters and inputs only, through its initial-value call with the
    values of resources/plant.ssv; or from the SSP's OspSystemStructure.xml, whose initial
    values it applies to outputs too) and run the closed loop as the Jacobi oracle (the
    toolkit's Plant and actor.policy, no exported FMU) and a plain fmpy loop over the
    SSP's two FMUs on that schedule do, to 1e-9 over 3 s at 1 ms."""
    from masters import ecos_run, jacobi_loop, libcosim_run
    out, ssp = policy_ssp_from_x0
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=3", f"plant.x0={X0}"])
    Wa = results.load(out).final.actor_weights
    dt, steps = 1e-3, 3000
    dirs, start, wires, _ = _ssp_parts(ssp, tmp_path)
    assert start == dict(zip(scn.state_vars, X0))
    oracle = _jacobi_policy(scn, Wa, X0, dt, steps)
    loop, _ = jacobi_loop(dirs["plant"], dirs["ctrl"], start, wires, scn.state_vars, [], dt, steps)
    assert np.max(np.abs(loop - oracle)) <= 1e-9
    if master.startswith("libcosim"):            # its observer has no value before the first step
        osp = tmp_path / "ssp" if master == "libcosim-osp" else None
        theirs, _ = libcosim_run(ssp, dt, steps, scn.state_vars, [], start, osp=osp)
        oracle = oracle[1:]
    else:
        theirs, _ = ecos_run(ssp, dt, steps, scn.state_vars, [], "policy")
        assert np.array_equal(theirs[0], X0)
    assert np.max(np.abs(theirs - oracle)) <= 1e-9
    assert np.linalg.norm(theirs[-1]) < 0.2 * np.linalg.norm(X0)             # the policy regulates


@pytest.fixture(scope="module")
def learning_ssp_from_x0(tmp_path_factory):
    """The flagship's learning-controller SSP (10 s at 1 ms) from x(0) = X0."""
    tmp = tmp_path_factory.mktemp("learning-x0")
    assert main(["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "-o", str(tmp / "c.fmu"),
                 "--ssp", str(tmp / "learning.ssp"), "--set", f"plant.x0={X0}"]) == 0
    return tmp / "learning.ssp"


@pytest.mark.slow
@pytest.mark.parametrize("master", ["libcosim", "libcosim-osp", "ecos"])
def test_the_learning_ssp_runs_from_x0_in_libcosim_and_ecos_as_a_plain_jacobi_loop_does(learning_ssp_from_x0, master,
                                                                                        tmp_path):
    """The learning controller's SSP in libcosim and ecos: from the run's x(0), on their
    Jacobi schedule (which initializes the connections, so the controller's first step
    sees x(0), not 0), the critic's final Wc equals that of a plain fmpy loop over the
    SSP's two FMUs on the same schedule to 1e-6 and the state to 1e-9; and the critic
    learns the analytic optimum W* = [0.5, 0, 1] (V* = x1^2/2 + x2^2) to 2 %."""
    from masters import ecos_run, jacobi_loop, libcosim_run
    ssp = learning_ssp_from_x0
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", [f"plant.x0={X0}"])
    dt, steps = scn.config.dt, int(round(scn.config.duration / scn.config.dt))
    dirs, start, wires, ctrl = _ssp_parts(ssp, tmp_path)
    assert start == dict(zip(scn.state_vars, X0))
    Wc = [f"Wc_{i + 1}" for i in range(scn.model.L)]
    loop, loop_Wc = jacobi_loop(dirs["plant"], dirs["ctrl"], start, wires, scn.state_vars, Wc, dt, steps)
    if master.startswith("libcosim"):
        osp = tmp_path / "ssp" if master == "libcosim-osp" else None
        theirs, their_Wc = libcosim_run(ssp, dt, steps, scn.state_vars, Wc, start, osp=osp)
        loop = loop[1:]
    else:
        theirs, their_Wc = ecos_run(ssp, dt, steps, scn.state_vars, Wc, ctrl)
        assert np.array_equal(theirs[0], X0)
    assert np.max(np.abs(theirs - loop)) <= 1e-9
    assert np.max(np.abs(their_Wc - loop_Wc)) <= 1e-6
    W = np.array([0.5, 0.0, 1.0])
    assert np.linalg.norm(their_Wc - W) <= 0.02 * np.linalg.norm(W)


@pytest.mark.slow
def test_an_ssp_with_an_openmodelica_plant_is_accepted_by_libcosim_and_ecos_and_starts_at_x0(tmp_path, capsys):
    """An OpenModelica 1.21 plant (MassSpringSubSystem2 of the gemseo-fmu wheel) whose
    states are local (_D_outputAlias_v2, _D_outputAlias_x2), each copied to an output
    (v2, x2): libcosim refused the SSP that wired the local states ("Only variables with
    causality 'output' ... may be used as source variables"). The SSP wires the outputs
    now; libcosim (both ways of giving it x0) and ecos load it and run the policy from the
    run's x(0), as a plain fmpy loop over the SSP's FMUs on their schedule does (to 1e-9
    over 1 s)."""
    from foreign import gemseo_fmu_file
    from masters import ecos_run, jacobi_loop, libcosim_run

    from cladp_verify.export.ssp import plant_outputs
    fmu = gemseo_fmu_file("MassSpringSubSystem2", tmp_path)
    path = tmp_path / "s.toml"
    assert main(["init", str(fmu), "-o", str(path)]) == 0
    x0 = [0.5, -0.4]
    sets = ["duration=1", f"plant.x0={x0}", "verification.enabled=false", "gates=[]"]
    res, out = pipeline.run_file(path, sets, out=tmp_path / "run")
    assert res.status == "completed"
    ssp = tmp_path / "loop.ssp"
    capsys.readouterr()
    assert main(["export", str(out), "-o", str(tmp_path / "p.fmu"), "--ssp", str(ssp)]) == 0
    scn = scenario.load(path, sets)
    outputs = plant_outputs(scn)
    assert scn.state_vars == ["_D_outputAlias_v2", "_D_outputAlias_x2"] and outputs == ["v2", "x2"]
    dirs, start, wires, _ = _ssp_parts(ssp, tmp_path)
    assert {w[0][1] for w in wires if w[0][0] == "plant"} == {"v2", "x2"}
    assert {k: start[k] for k in scn.state_vars} == dict(zip(scn.state_vars, x0))
    dt, steps = scn.config.dt, 1000
    loop, _ = jacobi_loop(dirs["plant"], dirs["ctrl"], start, wires, outputs, [], dt, steps)
    assert np.max(np.abs(loop[0] - x0)) <= 1e-12                         # the local states took x0
    for osp in (None, tmp_path / "ssp"):        # x0 by libcosim's initial-value call, or from the OSP file
        theirs, _ = libcosim_run(ssp, dt, steps, outputs, [], start, osp=osp)
        assert np.max(np.abs(theirs - loop[1:])) <= 1e-9
    assert np.max(np.abs(theirs[-1])) < np.max(np.abs(x0))                 # the policy regulates
    theirs, _ = ecos_run(ssp, dt, steps, outputs, [], "policy")
    assert np.array_equal(theirs[0], x0) and np.max(np.abs(theirs - loop)) <= 1e-9


def test_export_ssp_refuses_a_plant_state_that_no_output_carries(tmp_path, capsys):
    """The flagship's plant with x1 made a local variable (a continuous state, no output
    of it): export --ssp says in one line, exit 2, that the SSP needs an output of it,
    naming plant.variables.x1; neither the FMU nor the SSP is written."""
    from foreign import edit_model_description
    local = edit_model_description(FMUS / "two_state.fmu", tmp_path / "local.fmu",
                                   b'name="x1" valueReference="1" description="first state" causality="output"',
                                   b'name="x1" valueReference="1" description="first state" causality="local"')
    local = edit_model_description(local, tmp_path / "local2.fmu", b'<Outputs><Unknown index="1"/><Unknown index="2"/>',
                                   b'<Outputs><Unknown index="2"/>')
    ssp = tmp_path / "l.ssp"
    code = main(["export", str(SCENARIOS / "paper_two_state.toml"), "--learning", "-o", str(tmp_path / "c.fmu"),
                 "--ssp", str(ssp), "--set", f'plant.fmu="{local}"', "--set", "history.start=0.001"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "plant.variables.x1" in err and "no output carries it" in err and "outputs: x2" in err, err
    assert not ssp.exists() and not (tmp_path / "c.fmu").exists()
