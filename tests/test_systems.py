"""Plants made of several FMUs (issue 30): an SSP 1.0 system or components connected in
the scenario, run as one plant. Oracles: the monolithic FMU of the same model (OpenModelica's
MassSpringSystem against its two subsystems; the flagship's plant against the same
equations split into two FMUs), the LQR of the composite's linearization, and a
Gauss-Seidel master written here on fmpy's own FMU2Slave."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from foreign import edit_model_description, gemseo_fmu_file, own
from shipped import FMUS, SCENARIOS
from systems import MASS_SPRING, MASS_SPRING_VALUES, SPLIT, split_scenario, write_ssp

from cladp_verify import pipeline, scenario, simulation
from cladp_verify.cli import main
from cladp_verify.fmu.system import from_scenario, read_ssp
from cladp_verify.reference import FROM_FMU

MS_STATES = ["x1", "v1", "x2", "v2"]
MS_SYSTEM = {"x1": "sub1.x1", "v1": "sub1.v1", "x2": "sub2.x2", "v2": "sub2.v2"}


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("systems")
    fmus = {n: gemseo_fmu_file(n, out) for n in ("MassSpringSubSystem1", "MassSpringSubSystem2", "MassSpringSystem")}
    fmus["a"], fmus["b"] = own("two_state_x1", out), own("two_state_x2", out)
    subs = {"sub1": fmus["MassSpringSubSystem1"], "sub2": fmus["MassSpringSubSystem2"]}
    fmus["mass_spring.ssp"] = write_ssp(out / "mass_spring.ssp", subs, MASS_SPRING, MASS_SPRING_VALUES)
    fmus["cascade.ssp"] = write_ssp(out / "cascade.ssp", subs, MASS_SPRING[:1])
    fmus["out"] = out
    return fmus


# ---- 1. Model Exchange: the subsystems against the monolithic FMU ------------------------------

@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_the_ssp_of_two_subsystems_runs_as_the_monolithic_fmu(made, integrator):
    """OpenModelica's MassSpringSubSystem1 and 2 wired in an SSP (x1 one way, x2 the other;
    their parameters, inputs of theirs, bound by the SSP's SSV file) give MassSpringSystem's
    open loop with the same parameters to 1e-8 in Model Exchange (10 s, 1 ms)."""
    names = [MS_SYSTEM[s] for s in MS_STATES]
    system = simulation.open_loop(made["mass_spring.ssp"], "ME", 10.0, 1e-3, integrator=integrator, record=names)
    values = {k.split(".")[1]: v for k, v in MASS_SPRING_VALUES.items()}
    mono = simulation.open_loop(made["MassSpringSystem"], "ME", 10.0, 1e-3, integrator=integrator, record=MS_STATES,
                                parameters=values)
    for s in MS_STATES:
        assert np.max(np.abs(system[MS_SYSTEM[s]] - mono[s])) <= 1e-8, s
    assert np.ptp(mono["x2"]) > 1.0                          # the masses moved


def test_components_in_the_scenario_are_the_same_system_as_the_ssp(made):
    spec = from_scenario([("sub1", str(made["MassSpringSubSystem1"])), ("sub2", str(made["MassSpringSubSystem2"]))],
                         MASS_SPRING, made["out"])
    spec.parameters = dict(MASS_SPRING_VALUES)
    names = [MS_SYSTEM[s] for s in MS_STATES]
    a = simulation.open_loop(spec, "ME", 2.0, 1e-3, record=names)
    b = simulation.open_loop(made["mass_spring.ssp"], "ME", 2.0, 1e-3, record=names)
    assert all(np.array_equal(a[n], b[n]) for n in names)
    assert [str(c) for c in read_ssp(made["mass_spring.ssp"]).connections] == ["sub1.x1 -> sub2.x1",
                                                                              "sub2.x2 -> sub1.x2"]


CASCADE = """
name = "mass_spring_cascade"
duration = 30.0
dt = 0.001

[system]
states = ["x1", "v1", "x2", "v2"]
inputs = ["u"]
parameters = ["a1", "a2", "a3"]
f0 = ["v1", 0, "v2", 0]
Y = [[0, 0, 0], ["x1", 0, 0], [0, 0, 0], [0, "x1", "x2"]]
g = [[0], [1], [0], [0]]
Q = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
R = [[1]]
basis = ["x1^2", "x1*v1", "x1*x2", "x1*v2", "v1^2", "v1*x2", "v1*v2", "x2^2", "x2*v2", "v2^2"]

[plant]
ssp = "cascade.ssp"
variables = { x1 = "sub1._D_outputAlias_x1", v1 = "sub1._D_outputAlias_v1", x2 = "sub2._D_outputAlias_x2", v2 = "sub2._D_outputAlias_v2", u = "sub1.x2" }
x0 = [0.5, 0.0, 0.5, 0.0]
parameters = { "sub1.k1" = 1.0, "sub1.k2" = 1.0, "sub1.m1" = 1.0, "sub2.k2" = 1.0, "sub2.k3" = 1.0, "sub2.m2" = 1.0 }

[gains]
eta_c1 = 0.1
eta_c2 = 2.0
eta_a1 = 10.0
eta_a2 = 0.01
beta = 1.0
nu = 0.005
Gamma_bar = 1e5
Gamma0 = 100.0
k_theta = 1.0
Gamma_theta = 20.0
k_x = 10.0

[initial]
Wc = [1, 0, 0, 0, 1, 0, 0, 1, 0, 1]
Wa = [1, 0, 0, 0, 1, 0, 0, 1, 0, 1]
theta = [0, 0, 0]

[extrapolation]
kind = "grid"
lower = [-1, -1, -1, -1]
upper = [1, 1, 1, 1]
per_axis = 3

[reference]
source = "lqr"
theta = [-2, 1, -2]

[[gates]]
kind = "critic_weights"
metric = "rel_norm"
tol = 0.02
"""


@pytest.mark.slow
def test_a_closed_loop_on_a_system_reaches_the_lqr_of_its_linearization(made):
    """The subsystems in cascade (sub1.x1 drives sub2, the control is sub1's input x2):
    four states from two FMUs, the LQR reference from the composite's own linearization,
    the critic within 2 % (relative norm) and the parameters found."""
    path = made["out"] / "cascade.toml"
    path.write_text(CASCADE)
    res = pipeline.run(scenario.load(path))
    assert res.status == "completed", res.failure
    W = res.reference.critic_weights
    assert np.linalg.norm(res.final.critic_weights - W) / np.linalg.norm(W) < 0.02
    assert res.reference.detail["linearization"] == FROM_FMU
    assert np.max(np.abs(res.final.parameters - [-2, 1, -2])) < 0.02
    assert res.passed


# ---- 2. the flagship's plant as two FMUs -------------------------------------------------------

def _flagship() -> dict:
    return tomllib.loads((SCENARIOS / "paper_two_state.toml").read_text())


def _pair(made, tmp_path, kind: str, integrator: str, **plant):
    base = _flagship()
    base["plant"].update(kind=kind, integrator=integrator, fmu=str(FMUS / "two_state.fmu"))
    mono = {**base, "verification": {"enabled": False}}
    mono["gates"] = split_scenario(base, made["a"], made["b"])["gates"]
    paths = []
    for name, data in (("mono", mono), ("split", split_scenario(base, made["a"], made["b"], **plant))):
        paths.append(tmp_path / f"{name}.toml")
        paths[-1].write_text(tomli_w.dumps(data))
    return [simulation.simulate(scenario.load(p)) for p in paths]


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_the_flagship_split_in_two_fmus_is_the_same_run_in_model_exchange(made, tmp_path, integrator):
    """The whole flagship run (10 s, the compiled kernel's fast loop with euler, me_step
    with rk4) on the two connected FMUs equals the run on the one FMU to 1e-12."""
    mono, split = _pair(made, tmp_path, "ME", integrator)
    assert mono.status == split.status == "completed"
    assert split.settings.fast_loop == (integrator == "euler")
    for key in ("x", "u", "Wc", "Wa", "theta"):
        assert np.max(np.abs(mono.series[key] - split.series[key])) <= 1e-12, key
    assert split.fmu["model_name"] == "split" and split.names.state_variables == ["a.x1", "b.x2"]
    assert [c["model_name"] for c in split.fmu["components"]] == ["two_state_x1", "two_state_x2"]
    assert split.fmu["connections"] == ["a.x1 -> b.x1", "b.x2 -> a.x2"] and split.fmu["schedule"] == "gauss-seidel: a, b"


def _gauss_seidel_fmpy(made, dt: float, n: int, u, jacobi: bool = False) -> np.ndarray:
    """The two FMUs stepped by fmpy's FMU2Slave, a master written here: a, then b with a's
    output at the end of the step (Gauss-Seidel; ``jacobi``: both from the start)."""
    from fmpy import instantiate_fmu, read_model_description

    from cladp_verify.fmu import build
    fmus = {}
    for name in ("a", "b"):
        md = read_model_description(str(made[name]))
        folder, _ = build.prepare(made[name])                 # the source FMU compiled, as fmpy cannot
        fmu = instantiate_fmu(str(folder), md, fmi_type="CoSimulation")
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmus[name] = (fmu, {v.name: v.valueReference for v in md.modelVariables})
    (a, va), (b, vb) = fmus["a"], fmus["b"]
    get = lambda f, vr, name: f.getReal([vr[name]])[0]
    out = np.empty((n + 1, 2))
    for k in range(n + 1):
        t = k * dt
        out[k] = get(a, va, "x1"), get(b, vb, "x2")
        if k == n:
            break
        x1, x2 = out[k]
        a.setReal([va["x2"]], [x2])
        a.doStep(t, dt)
        b.setReal([vb["x1"], vb["u"]], [x1 if jacobi else get(a, va, "x1"), u(t)])
        b.doStep(t, dt)
    for f, _ in fmus.values():
        f.terminate()
        f.freeInstance()
    return out


@pytest.mark.parametrize("schedule", ["gauss-seidel", "jacobi"])
def test_co_simulation_of_the_split_plant_follows_its_stated_schedule(made, schedule):
    """In Co-Simulation the system steps its components in the stated schedule: the open
    loop under a varying input equals a Gauss-Seidel (or Jacobi) master written on fmpy to
    1e-12."""
    spec = from_scenario([("a", str(made["a"])), ("b", str(made["b"]))], SPLIT, made["out"], schedule)
    u = lambda t: np.array([np.sin(3 * t)])
    run = simulation.open_loop(spec, "CS", 5.0, 1e-3, inputs={"b.u": 0.0}, signal=u, record=["a.x1", "b.x2"])
    ref = _gauss_seidel_fmpy(made, 1e-3, 5000, lambda t: float(u(t)[0]), jacobi=schedule == "jacobi")
    assert np.max(np.abs(np.column_stack([run["a.x1"], run["b.x2"]]) - ref)) <= 1e-12
    assert np.ptp(ref[:, 1]) > 0.5


def test_the_split_plants_closed_loop_in_co_simulation_is_within_its_coupling_error(made, tmp_path):
    """Co-Simulation of two FMUs holds each one's inputs over the master step, so the split
    plant's CS run is not the one FMU's (whose RK4 substeps see both states move): the
    difference is first order in dt, 3.3e-4 in x at dt = 1 ms, and the run still learns."""
    mono, split = _pair(made, tmp_path, "CS", "euler")
    assert mono.status == split.status == "completed"
    err = np.max(np.abs(mono.series["x"] - split.series["x"]))
    assert 1e-5 < err < 1e-3, err
    assert np.max(np.abs(split.final.critic_weights - [0.5, 0, 1])) < 0.02


@pytest.mark.parametrize("schedule", ["gauss-seidel", "jacobi"])
def test_the_split_plants_co_simulation_error_against_the_one_fmu_is_first_order_in_dt(made, schedule):
    """Why the split plant's Co-Simulation cannot equal the one FMU's to 1e-12 (issue 30):
    each FMU holds its inputs over the master step while the one FMU's RK4 substeps see
    both states move, so the difference is the coupling error of a first-order method in
    dt, whatever the schedule: halving dt halves it (ratio 2.00 measured, at 4, 2, 1 and
    0.5 ms) and no schedule of black-box CS FMUs removes it. Open loop under u = sin(3 t)."""
    spec = from_scenario([("a", str(made["a"])), ("b", str(made["b"]))], SPLIT, made["out"], schedule)
    u = lambda t: np.array([np.sin(3 * t)])
    errors = []
    for dt in (2e-3, 1e-3):
        split = simulation.open_loop(spec, "CS", 1.0, dt, inputs={"b.u": 0.0}, signal=u, record=["a.x1", "b.x2"])
        one = simulation.open_loop(str(FMUS / "two_state.fmu"), "CS", 1.0, dt, inputs={"u": 0.0}, signal=u,
                                   record=["x1", "x2"])
        errors.append(np.max(np.abs(np.column_stack([split["a.x1"], split["b.x2"]])
                                    - np.column_stack([one["x1"], one["x2"]]))))
    assert errors[1] > 1e-5 and 1.9 < errors[0] / errors[1] < 2.1, errors


# ---- 3. validation --------------------------------------------------------------------------------

def _refused(tmp_path, capsys, data: dict) -> str:
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()
    return err


def test_an_algebraic_loop_is_refused_with_the_cycle_named(made, tmp_path, capsys):
    """The subsystems with outputs that depend directly on their inputs (their model
    structure edited: sub1.x1 on sub1.x2, sub2.x2 on sub2.x1), wired in a ring."""
    s1 = edit_model_description(made["MassSpringSubSystem1"], tmp_path / "S1.fmu",
                                b'<Unknown index="9" dependencies="2" dependenciesKind="dependent" />',
                                b'<Unknown index="9" dependencies="2 10" dependenciesKind="dependent dependent" />')
    s2 = edit_model_description(made["MassSpringSubSystem2"], tmp_path / "S2.fmu",
                                b'<Unknown index="10" dependencies="2" dependenciesKind="dependent" />',
                                b'<Unknown index="10" dependencies="2 9" dependenciesKind="dependent dependent" />')
    write_ssp(tmp_path / "cascade.ssp", {"sub1": s1, "sub2": s2}, MASS_SPRING)
    data = tomllib.loads(CASCADE)
    data["plant"]["variables"]["u"] = "sub1.k1"          # the ring's inputs are all connected
    err = _refused(tmp_path, capsys, data)
    assert "algebraic loop" in err and "sub2.x1" in err and "sub1.x2" in err and "[plant.ssp]" in err, err


def test_a_unit_mismatch_is_refused_naming_both_ends(made, tmp_path, capsys):
    old = (b'<ScalarVariable name="x1" valueReference="1" description="first state" causality="output" '
           b'variability="continuous" initial="exact"><Real start="-1.0"/>')
    a = edit_model_description(made["a"], tmp_path / "a_1.fmu", old, old.replace(b"<Real ", b'<Real unit="m" '))
    a = edit_model_description(a, tmp_path / "a_m.fmu", b"  <DefaultExperiment",
                               b'  <UnitDefinitions><Unit name="m"/></UnitDefinitions>\n  <DefaultExperiment')
    err = _refused(tmp_path, capsys, split_scenario(_flagship(), a, made["b"]))
    assert "unit mismatch" in err and "a.x1 in m" in err and "b.x1 in no unit" in err, err


def test_an_unconnected_input_is_refused(made, tmp_path, capsys):
    """The split flagship with b.x2 -> a.x2 left out: a.x2 would sit at its start value."""
    data = split_scenario(_flagship(), made["a"], made["b"])
    data["plant"]["connections"] = [["a.x1", "b.x1"]]
    err = _refused(tmp_path, capsys, data)
    assert "input a.x2 of component 'a' is not connected, not a control input and not given a value" in err, err
    assert "[plant.connections]" in err


def test_the_parameters_exported_as_inputs_must_be_given(made, tmp_path, capsys):
    data = tomllib.loads(CASCADE)
    data["plant"]["parameters"].pop("sub2.m2")
    write_ssp(tmp_path / "cascade.ssp", {"sub1": made["MassSpringSubSystem1"], "sub2": made["MassSpringSubSystem2"]},
              MASS_SPRING[:1])
    assert "input sub2.m2 of component 'sub2'" in _refused(tmp_path, capsys, data)


def test_events_of_any_component_are_handled_as_for_one_fmu(made):
    """The bouncing ball (state events that reset its velocity) beside the events
    mass-spring-damper (a state event and a time event every second) in one system: every
    event of either is located and handled, the ball bounces as alone (its apex after the
    first bounce at e^2 h(0)), the mass moves as alone."""
    ball, msd = own("bouncing_ball", made["out"]), own("events_msd", made["out"])
    spec = from_scenario([("ball", str(ball)), ("msd", str(msd))], [], made["out"])
    both = simulation.open_loop(spec, "ME", 2.0, 1e-3, inputs={"ball.f": 0.0, "msd.u": 0.0},
                                record=["ball.h", "msd.pos"])
    alone = {n: simulation.open_loop(p, "ME", 2.0, 1e-3, inputs={u: 0.0}, record=[x])
             for n, p, u, x in (("ball", ball, "f", "h"), ("msd", msd, "u", "pos"))}
    assert both["events"] == alone["ball"]["events"] + alone["msd"]["events"]
    assert alone["ball"]["events"] == 8 and alone["msd"]["events"] >= 3
    assert np.max(np.abs(both["ball.h"] - alone["ball"]["h"])) < 1e-12
    assert np.max(np.abs(both["msd.pos"] - alone["msd"]["pos"])) < 1e-12


def test_fmu_inspect_on_an_ssp_lists_components_connections_and_the_inputs_to_drive(made, capsys):
    assert main(["fmu", "inspect", str(made["cascade.ssp"])]) == 0
    out = capsys.readouterr().out
    assert "sub1: MassSpringSubSystem1 (FMI 2.0, ME, CS, 2 states)" in out and "  sub1.x1 -> sub2.x1" in out
    assert "inputs to drive (a control input of the scenario, or a value in plant.parameters): sub1.k1" in out
    assert "sub1._D_outputAlias_x1" in out                   # the system's states, as one FMU's




def _archive(path: Path, members: dict[str, bytes]) -> Path:
    import zipfile
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


BAD_SSPS = {
    "no ssd": ({"resources/x.txt": b"x"}, "no SystemStructure.ssd in the SSP"),
    "not xml": ({"SystemStructure.ssd": b"<ssd:"}, "SystemStructure.ssd is not XML"),
    "a member outside": ({"../evil.ssd": b"x", "SystemStructure.ssd": b"x"}, "would be written outside"),
    "a component outside": ({"SystemStructure.ssd": (
        b'<ssd:SystemStructureDescription xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
        b'version="1.0" name="s"><ssd:System name="s"><ssd:Elements><ssd:Component name="a" source="../../etc/x.fmu"/>'
        b'</ssd:Elements></ssd:System></ssd:SystemStructureDescription>')}, "is not an FMU inside the SSP"),
}


@pytest.mark.parametrize("case", BAD_SSPS)
def test_a_broken_or_hostile_ssp_is_one_line(made, tmp_path, capsys, case):
    members, words = BAD_SSPS[case]
    data = tomllib.loads(CASCADE)
    data["plant"]["ssp"] = str(_archive(tmp_path / "bad.ssp", members))
    err = _refused(tmp_path, capsys, data)
    assert words in err and "[plant.ssp]" in err, err
    assert not (tmp_path.parent / "evil.ssd").exists()


def test_a_connection_to_a_missing_variable_names_it(made, tmp_path, capsys):
    data = split_scenario(_flagship(), made["a"], made["b"])
    data["plant"]["connections"] = [["a.x1", "b.x1"], ["b.x2", "a.y"]]
    assert "component 'a' has no real variable 'y'" in _refused(tmp_path, capsys, data)
    data["plant"]["connections"] = [["a.x1", "b.x1"], ["a.x1", "a.x2"], ["b.x2", "a.x2"]]
    assert "input a.x2 is connected twice" in _refused(tmp_path, capsys, data)


@pytest.mark.slow
def test_init_on_an_ssp_writes_a_scenario_that_passes_its_gates_unedited(made, tmp_path, capsys):
    """`init` on the cascade's SSP with the control named: the inputs nobody drives but the
    control held at their start values in plant.parameters (component.variable), the
    composite linearized, `ssp = ...` in [plant]; `gate` passes on it as written."""
    out = tmp_path / "cascade.toml"
    assert main(["init", str(made["cascade.ssp"]), "-o", str(out), "--control", "sub1.x2"]) == 0
    text = out.read_text()
    assert 'ssp = "' in text and '"sub2.m2" = 1.0' in text and 'sub1_x2 = "sub1.x2"' in text
    assert main(["gate", str(out), "--out-root", str(tmp_path / "reports")]) == 0
    assert "critic_weights" in capsys.readouterr().out


def test_a_sweep_ships_an_ssp_plant_to_its_workers(made, tmp_path, capsys):
    """The SSP is one file with its components inside: a sweep's workers get its bytes and
    run the system from them (two short runs from drawn initial states)."""
    import json
    (tmp_path / "cascade.ssp").write_bytes(made["cascade.ssp"].read_bytes())
    path = tmp_path / "cascade.toml"
    path.write_text(CASCADE.replace("duration = 30.0", "duration = 1.0"))
    assert main(["sweep", str(path), "--runs", "2", "--vary", "x0=uniform(-0.5,0.5)", "--workers", "1",
                 "--out", str(tmp_path / "sw")]) in (0, 1)
    summary = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert "2 runs, 0 failed" in capsys.readouterr().out, summary


def test_verification_of_the_split_flagship_samples_the_system_and_certifies_the_same_level(made, tmp_path):
    """Verification on a system takes the true plant's derivatives from the system's own
    Model Exchange side (not the scenario's model), and certifies the level the one FMU's
    run certifies (the same learned weights, the same model)."""
    base = _flagship()
    base["plant"].update(kind="ME", fmu=str(FMUS / "two_state.fmu"))
    mono_path, split_path = tmp_path / "mono.toml", tmp_path / "split.toml"
    mono_path.write_text(tomli_w.dumps(base))
    split = split_scenario(base, made["a"], made["b"])
    split["verification"] = base["verification"]
    split_path.write_text(tomli_w.dumps(split))
    mono, split = (pipeline.run(scenario.load(p)) for p in (mono_path, split_path))
    for res in (mono, split):
        assert res.status == "completed", res.failure
        assert res.verification.region_of_attraction.dynamics == "FMU (Model Exchange derivatives)"
    a, b = mono.verification.region_of_attraction, split.verification.region_of_attraction
    assert a.certificate.certified and a.certificate.level == b.certificate.level
    assert a.level == b.level
