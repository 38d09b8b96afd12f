"""`cladp-verify export --ssp` on a plant made of several FMUs (issue 30): the exported SSP
holds every component FMU, the system's own connections, the controller wired to the
components' states and inputs, and the parameter bindings, and runs in masters the toolkit
did not write. Oracles: plain loops over fmpy's FMU2Slave on the SSP's own FMUs
(``tests/masters.py``'s :func:`system_loop`), one on each master's schedule and one on the
toolkit's, which must give ``cladp-verify run``'s Co-Simulation run with the ``jacobi``
schedule; libcosim (libcosimpy), ecos (ecospy) and fmpy's ``simulate_ssp`` must give the
loop on their schedule. On the split flagship (two_state_x1, two_state_x2) with the
learning controller, and on OpenModelica's MassSpringSubSystem1 and 2 in cascade with the
policy of a run."""
from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
import tomli_w
from fmpy import extract
from foreign import gemseo_fmu_file, own
from masters import system_ecos_run, system_libcosim_run, system_loop
from shipped import SCENARIOS
from systems import MASS_SPRING, split_scenario, write_ssp
from test_systems import CASCADE

from cladp_verify import export, pipeline, results, scenario, simulation
from cladp_verify.cli import main

X0 = [-1.2, -0.7]                     # not the FMUs' start values (-1, -1): a master that ignores x0 fails
NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription"}
MASTERS = ["libcosim", "libcosim-osp", "ecos", "fmpy"]


def _parts(ssp, tmp_path, controller: str):
    """The exported SSP unzipped: its folder, every component's FMU extracted, the plant
    components' start values (their own bindings, resources/components/<name>.ssv) and
    the wires as ``(from, to)`` pairs of ``(component, variable)``."""
    from fmpy.ssp.ssd import read_ssv
    folder = tmp_path / "ssp"
    zipfile.ZipFile(ssp).extractall(folder)
    root = ET.parse(folder / "SystemStructure.ssd").getroot()
    wires = [((c.get("startElement"), c.get("startConnector")), (c.get("endElement"), c.get("endConnector")))
             for c in root.iterfind(".//ssd:Connection", NS)]
    names = [c.get("name") for c in root.iterfind(".//ssd:Component", NS)]
    dirs = {n: extract(str(folder / "resources" / f"{n}.fmu"), str(tmp_path / "x" / n)) for n in names}
    start = {n: {p.name: float(p.value) for p in read_ssv(str(folder / "resources" / "components" / f"{n}.ssv")).parameters}
             for n in names if n != controller}
    return folder, dirs, start, wires


def _in_master(master: str, ssp, folder, dirs, start, wires, controller, record, observed, dt, steps):
    """The SSP in ``master`` and the plain loop on that master's schedule, both as
    ``(states at the points 1..steps, observed at the end)``."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv
    schedule = "fmpy" if master == "fmpy" else "master"
    loop, loop_obs = system_loop(dirs, start, wires, controller, record, observed, dt, steps, schedule)
    if master == "fmpy":
        r = simulate_ssp(str(ssp), stop_time=steps * dt - dt / 2, step_size=dt,
                         parameter_set=read_ssv(str(folder / "resources" / "run.ssv")))
        theirs = np.column_stack([r[f"{c}.{v}"] for c, v in record])
        their_obs = np.array([r[f"{controller}.{v}"][-1] for v in observed])
    elif master == "ecos":
        theirs, their_obs = system_ecos_run(ssp, dt, steps, record, observed, controller)
        assert np.array_equal(theirs[0], loop[0])                  # it starts where the bindings say
        theirs = theirs[1:]
    else:                                          # libcosim's observer has no value before the first step
        theirs, their_obs = system_libcosim_run(ssp, dt, steps, record, observed, controller, start,
                                                osp=folder if master == "libcosim-osp" else None)
    return (theirs, their_obs), (loop[1:], loop_obs)


# ---- the split flagship with its learning controller ---------------------------------------------

@pytest.fixture(scope="module")
def split_learning(tmp_path_factory):
    """The flagship on its plant split in two FMUs, Co-Simulation with the jacobi schedule,
    from x(0) = X0, its learning controller exported with the system's SSP (10 s at 1 ms;
    history.start = dt keeps fmpy's x = 0 before the first exchange out of the stack)."""
    tmp = tmp_path_factory.mktemp("split-export")
    base = tomllib.loads((SCENARIOS / "paper_two_state.toml").read_text())
    data = split_scenario(base, own("two_state_x1", tmp), own("two_state_x2", tmp), kind="CS", schedule="jacobi",
                          x0=X0)
    data["history"] = {**data.get("history", {}), "start": 0.001}
    path = tmp / "split.toml"
    path.write_text(tomli_w.dumps(data))
    assert main(["export", str(path), "--learning", "-o", str(tmp / "controller.fmu"), "--ssp",
                 str(tmp / "split.ssp")]) == 0
    return scenario.load(path), tmp / "split.ssp"


def test_the_systems_ssp_holds_every_component_its_connections_and_bindings(split_learning, tmp_path):
    """fmpy reads the SSD with its schema validation; it holds the components a, b and the
    controller, the system's two connections, the states to the controller, the control to
    b; each component's binding has its x(0), the system-level set the same values named
    component.variable."""
    from fmpy.ssp.ssd import read_ssd, read_ssv
    scn, ssp = split_learning
    assert read_ssd(str(ssp)).name == "paper_two_state_closed_loop"
    folder, dirs, start, wires = _parts(ssp, tmp_path, "controller")
    assert list(dirs) == ["a", "b", "controller"]
    assert wires == [(("a", "x1"), ("b", "x1")), (("b", "x2"), ("a", "x2")), (("a", "x1"), ("controller", "a.x1")),
                     (("b", "x2"), ("controller", "b.x2")), (("controller", "b.u"), ("b", "u"))]
    assert start == {"a": {"x1": X0[0]}, "b": {"x2": X0[1]}}
    system_set = {p.name: float(p.value) for p in read_ssv(str(folder / "resources" / "run.ssv")).parameters}
    assert system_set == {"a.x1": X0[0], "b.x2": X0[1]}
    osp = ET.parse(folder / "OspSystemStructure.xml").getroot()
    assert len(osp.findall(".//{*}Simulator")) == 3 and len(osp.findall(".//{*}VariableConnection")) == 5


def test_the_exported_fmus_on_the_toolkits_schedule_are_the_toolkits_jacobi_run(split_learning, tmp_path):
    """A plain loop over the SSP's three FMUs on the toolkit's schedule (states to the
    controller, its u to b, the system's connections from the step's start, every FMU
    steps) gives `cladp-verify run`'s Co-Simulation run with plant.schedule = "jacobi": the
    state at every point to 1e-12, the final Wc, Wa, theta to 1e-10 relative."""
    scn, ssp = split_learning
    ours = simulation.simulate(scn)
    assert ours.status == "completed"
    _, dirs, start, wires = _parts(ssp, tmp_path, "controller")
    L, p = scn.model.L, scn.model.p
    observed = [f"Wc_{i + 1}" for i in range(L)] + [f"Wa_{i + 1}" for i in range(L)] + [f"theta_{i + 1}" for i in range(p)]
    steps = int(round(scn.config.duration / scn.config.dt))
    trace, final = system_loop(dirs, start, wires, "controller", [("a", "x1"), ("b", "x2")], observed, scn.config.dt,
                               steps, "toolkit")
    f = ours.final
    assert np.max(np.abs(trace[-1] - f.state)) <= 1e-12
    t = np.asarray(ours.series["t"])
    rows = np.rint(t / scn.config.dt).astype(int)
    assert np.max(np.abs(trace[rows] - ours.series["x"])) <= 1e-12
    want = np.concatenate([f.critic_weights, f.actor_weights, f.parameters])
    assert np.max(np.abs(final - want)) <= 1e-10 * np.max(np.abs(want))


@pytest.mark.parametrize("master", MASTERS)
def test_the_systems_learning_ssp_runs_in_libcosim_ecos_and_fmpy_as_a_plain_loop_and_learns(split_learning, master,
                                                                                             tmp_path):
    """libcosim (from its SSP loader with the start values by its initial-value call, or
    from the SSP's OspSystemStructure.xml), ecos (the components' bindings, set "run") and
    fmpy's simulate_ssp (the system-level set) run the three-FMU SSP as the plain loop on
    their schedule does: states to 1e-9, the final Wc to 1e-6; the critic learns W* =
    [0.5, 0, 1] to 2 % (relative norm)."""
    scn, ssp = split_learning
    folder, dirs, start, wires = _parts(ssp, tmp_path, "controller")
    Wc = [f"Wc_{i + 1}" for i in range(scn.model.L)]
    steps = int(round(scn.config.duration / scn.config.dt))
    (theirs, their_Wc), (loop, loop_Wc) = _in_master(master, ssp, folder, dirs, start, wires, "controller",
                                                     [("a", "x1"), ("b", "x2")], Wc, scn.config.dt, steps)
    assert theirs.shape == loop.shape
    assert np.max(np.abs(theirs - loop)) <= 1e-9
    assert np.max(np.abs(their_Wc - loop_Wc)) <= 1e-6
    W = np.array([0.5, 0.0, 1.0])
    assert np.linalg.norm(their_Wc - W) <= 0.02 * np.linalg.norm(W)


# ---- OpenModelica's subsystems in cascade, the policy of a run ------------------------------------

OM_RECORD = [("sub1", "x1"), ("sub1", "v1"), ("sub2", "x2"), ("sub2", "v2")]


@pytest.fixture(scope="module")
def cascade_policy(tmp_path_factory):
    """The cascade of test_systems (four states, control sub1.x2, the subsystems'
    parameter inputs given in plant.parameters) run in Co-Simulation with the jacobi
    schedule, 30 s; its policy exported with the system's SSP."""
    tmp = tmp_path_factory.mktemp("cascade-export")
    subs = {n: gemseo_fmu_file(f, tmp) for n, f in (("sub1", "MassSpringSubSystem1"), ("sub2", "MassSpringSubSystem2"))}
    write_ssp(tmp / "cascade.ssp", subs, MASS_SPRING[:1])
    data = tomllib.loads(CASCADE)
    data["plant"].update(kind="CS", schedule="jacobi")
    data["verification"] = {"enabled": False}
    path = tmp / "cascade.toml"
    path.write_text(tomli_w.dumps(data))
    res, out = pipeline.run_file(path, [], out=tmp / "run")
    assert res.status == "completed", res.failure
    assert main(["export", str(out), "-o", str(tmp / "policy.fmu"), "--ssp", str(tmp / "policy.ssp")]) == 0
    return path, res, out, tmp / "policy.ssp"


@pytest.mark.slow
def test_the_cascade_learns_its_lqr_in_co_simulation_and_its_ssp_holds_the_om_parameters(cascade_policy, tmp_path):
    """The run (OpenModelica's own Co-Simulation steps, jacobi) reaches the LQR of the
    composite's linearization (critic within 2 %, relative norm); the SSP's component
    bindings carry the parameters OpenModelica exports as inputs and x(0) on the local
    states, and its connections wire the outputs that carry them (x1, v1, x2, v2)."""
    _, res, _, ssp = cascade_policy
    W = res.reference.critic_weights
    assert np.linalg.norm(res.final.critic_weights - W) / np.linalg.norm(W) < 0.02
    _, _, start, wires = _parts(ssp, tmp_path, "policy")
    assert start["sub1"] == {"k1": 1.0, "k2": 1.0, "m1": 1.0, "_D_outputAlias_x1": 0.5, "_D_outputAlias_v1": 0.0}
    assert start["sub2"]["m2"] == 1.0 and start["sub2"]["_D_outputAlias_x2"] == 0.5
    assert (("sub1", "x1"), ("sub2", "x1")) in wires and (("policy", "sub1.x2"), ("sub1", "x2")) in wires
    assert {w[0] for w in wires if w[1][0] == "policy"} == set(OM_RECORD)


@pytest.mark.slow
def test_the_cascades_frozen_policy_on_the_toolkits_schedule_is_the_toolkits_run(cascade_policy, tmp_path):
    """The SSP's three FMUs (two OpenModelica binaries and the policy) in a plain loop on
    the toolkit's schedule give `cladp-verify run` of the same scenario with the policy
    frozen at the run's Wa (controller.learning = false), CS, jacobi: to 1e-9 over 5 s."""
    path, _, out, ssp = cascade_policy
    Wa = results.load(out).final.actor_weights
    frozen = scenario.load(path, ["controller.learning=false", f"initial.Wa={[float(w) for w in Wa]}", "duration=5"])
    ours = simulation.simulate(frozen)
    assert ours.status == "completed"
    _, dirs, start, wires = _parts(ssp, tmp_path, "policy")
    trace, _ = system_loop(dirs, start, wires, "policy", OM_RECORD, [], frozen.config.dt, 5000, "toolkit")
    rows = np.rint(np.asarray(ours.series["t"]) / frozen.config.dt).astype(int)
    assert np.max(np.abs(trace[rows] - ours.series["x"])) <= 1e-9
    assert np.linalg.norm(trace[-1]) < 0.5 * np.linalg.norm(trace[0])        # the policy regulates


@pytest.mark.slow
@pytest.mark.parametrize("master", MASTERS)
def test_the_cascades_policy_ssp_runs_in_libcosim_ecos_and_fmpy_as_a_plain_loop(cascade_policy, master, tmp_path):
    """The policy SSP of the OpenModelica cascade in each master, from x(0), as the plain
    loop on its schedule: to 1e-9 over 5 s at 1 ms."""
    _, _, _, ssp = cascade_policy
    folder, dirs, start, wires = _parts(ssp, tmp_path, "policy")
    (theirs, _), (loop, _) = _in_master(master, ssp, folder, dirs, start, wires, "policy", OM_RECORD, [], 1e-3, 5000)
    assert np.max(np.abs(theirs - loop)) <= 1e-9
    assert np.linalg.norm(loop[-1]) < 0.5 * np.linalg.norm([0.5, 0, 0.5, 0])


def test_the_controller_takes_another_name_when_a_component_has_its_name(tmp_path):
    """A component named `controller`: the learning controller's component is `controller_`."""
    base = tomllib.loads((SCENARIOS / "paper_two_state.toml").read_text())
    data = split_scenario(base, own("two_state_x1", tmp_path), own("two_state_x2", tmp_path), kind="CS")
    data["plant"]["components"][0]["name"] = "controller"
    data["plant"]["connections"] = [["controller.x1", "b.x1"], ["b.x2", "controller.x2"]]
    data["plant"]["variables"] = {**data["plant"]["variables"], "x1": "controller.x1"}
    data["duration"] = 0.1
    path = tmp_path / "named.toml"
    path.write_text(tomli_w.dumps(data))
    ssp = export.learning_ssp(scenario.load(path), tmp_path / "named.ssp")
    _, dirs, _, wires = _parts(ssp, tmp_path, "controller_")
    assert list(dirs) == ["controller", "b", "controller_"]
    assert (("controller", "x1"), ("controller_", "controller.x1")) in wires


def test_export_ssp_refuses_a_component_without_co_simulation(tmp_path, capsys):
    """events_msd offers Model Exchange only: in a mixed system it can run (in ME inside
    the step), but the SSP's masters step every component in CS, so export --ssp refuses
    it in one line naming the component, before anything is written."""
    base = tomllib.loads((SCENARIOS / "paper_two_state.toml").read_text())
    data = split_scenario(base, own("two_state_x1", tmp_path), own("two_state_x2", tmp_path), kind="CS")
    data["plant"]["components"].append({"name": "m", "fmu": str(own("events_msd", tmp_path)), "kind": "ME"})
    data["plant"]["parameters"] = {"m.u": 0.0}
    path = tmp_path / "three.toml"
    path.write_text(tomli_w.dumps(data))
    ssp = tmp_path / "three.ssp"
    code = main(["export", str(path), "--learning", "-o", str(tmp_path / "c.fmu"), "--ssp", str(ssp)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "Traceback" not in err, err
    assert "component 'm' offers only Model Exchange" in err and "[plant.components.2.fmu]" in err, err
    assert not ssp.exists() and not (tmp_path / "c.fmu").exists()
