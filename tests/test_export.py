"""The learned policy exported as an FMU (`cladp-verify export`), run in masters the
toolkit did not write: fmpy's `simulate_fmu`, and a plain loop over fmpy's FMU classes
driving the plant FMU."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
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


def _slave(folder, md, name, start=None):
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(folder), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    for var, value in (start or {}).items():
        fmu.setReal([next(v.valueReference for v in md.modelVariables if v.name == var)], [value])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


def test_the_policy_fmu_validates_and_carries_the_run(run_and_policy):
    out, fmu = run_and_policy
    md = read_model_description(str(fmu), validate=True)             # fmpy's schema validation
    res = json.loads((out / "results.json").read_text())
    assert res["scenario"]["sha256"] in md.description and "verdict" in md.description
    assert [v.name for v in md.modelVariables if v.causality == "input"] == ["x1", "x2"]
    assert [v.name for v in md.modelVariables if v.causality == "output"] == ["u"]
    Wa = [float(v.start) for v in md.modelVariables if v.name.startswith("Wa_")]
    assert Wa == res["final"]["actor_weights"]
    assert md.modelExchange is not None and md.coSimulation is not None


@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
def test_fmpy_simulate_fmu_computes_the_policy_of_eq_Vu(run_and_policy, kind):
    out, fmu = run_and_policy
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=3"])
    Wa = results.load(out).final.actor_weights
    for x in ([0.5, -0.3], [-1.2, 0.8], [0.0, 0.0]):
        r = simulate_fmu(str(fmu), fmi_type=kind, stop_time=0.002, output_interval=0.001,
                         start_values={"x1": x[0], "x2": x[1]})
        t = scn.model.terms(np.array(x))
        u = actor.policy(np.linalg.inv(scn.R), t.g, t.dsigma, Wa)
        assert abs(r["u"][-1] - u[0]) <= 1e-12 * max(1.0, abs(u[0]))


def test_the_policy_fmu_drives_the_plant_fmu_in_a_plain_fmpy_loop_as_the_toolkit_does(run_and_policy, tmp_path):
    """Both FMUs in Co-Simulation, stepped by a loop over fmpy's FMU2Slave (no cladp-verify
    code in the loop), against the same frozen policy computed by the toolkit (its model's
    expression trees and actor.policy) driving the plant through the toolkit's Plant: the
    trajectories agree to 1e-9 over 3 s at 1 ms."""
    out, fmu = run_and_policy
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=3"])
    Wa = results.load(out).final.actor_weights
    Rinv = np.linalg.inv(scn.R)
    plant_dir, _ = build.prepare(FMUS / "two_state.fmu")
    policy_dir = extract(str(fmu), str(tmp_path / "policy"))
    pmd, qmd = read_model_description(str(plant_dir)), read_model_description(policy_dir)
    vr = lambda md, names: [next(v.valueReference for v in md.modelVariables if v.name == n) for n in names]
    plant = _slave(plant_dir, pmd, "plant", {"x1": -1.0, "x2": -1.0})      # x(0) of the scenario
    policy = _slave(policy_dir, qmd, "policy")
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
