"""Mixed systems (issue 30): a plant of several FMUs run in Co-Simulation with some
components in Model Exchange (``kind`` of ``[[plant.components]]``, ``plant.kinds`` for an
SSP), whose states the system integrates inside each master step with the plant's
integrator, holding the stepped components' outputs. Oracles: a master written here on
fmpy's FMU2Model and FMU2Slave doing the same schedule, and the analytic optimum of the
flagship (the LQR of its linearization)."""
from __future__ import annotations

import tomllib
from ctypes import POINTER, c_double

import numpy as np
import pytest
import tomli_w
from foreign import gemseo_fmu_file, own
from shipped import SCENARIOS
from systems import MASS_SPRING, SPLIT, split_scenario, write_ssp
from test_systems import CASCADE

from cladp_verify import pipeline, scenario, simulation
from cladp_verify.cli import main
from cladp_verify.fmu import build
from cladp_verify.fmu.system import from_scenario
from cladp_verify.reference import FROM_FMU


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    out = tmp_path_factory.mktemp("mixed")
    return out, own("two_state_x1", out), own("two_state_x2", out)


class _HeldModel:
    """two_state_x1 in Model Exchange through fmpy's FMU2Model, integrated over a master
    step with its input held (explicit Euler or classical RK4, written here)."""

    def __init__(self, fmu):
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Model
        folder, _ = build.prepare(fmu)
        md = read_model_description(str(folder))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.fmu = FMU2Model(guid=md.guid, unzipDirectory=str(folder), modelIdentifier=md.modelExchange.modelIdentifier,
                             instanceName="a")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        while self.fmu.newDiscreteStates()[0]:
            pass
        self.fmu.enterContinuousTimeMode()
        self.x, self.dx = np.zeros(1), np.zeros(1)
        self.fmu.getContinuousStates(self.x.ctypes.data_as(POINTER(c_double)), 1)

    def f(self, t, x):
        self.fmu.setTime(t)
        self.fmu.setContinuousStates(np.ascontiguousarray(x).ctypes.data_as(POINTER(c_double)), 1)
        self.fmu.getDerivatives(self.dx.ctypes.data_as(POINTER(c_double)), 1)
        return self.dx.copy()

    def step(self, t, h, method):
        x = self.x.copy()
        k1 = self.f(t, x)
        if method == "euler":
            x1 = x + h * k1
        else:
            k2 = self.f(t + h / 2, x + h / 2 * k1)
            k3 = self.f(t + h / 2, x + h / 2 * k2)
            k4 = self.f(t + h, x + h * k3)
            x1 = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.f(t + h, x1)
        self.fmu.completedIntegratorStep()
        self.x = x1


def _mixed_master(b_fmu, a_fmu, dt: float, n: int, u, schedule: str, method: str) -> np.ndarray:
    """a (x1) in Model Exchange, b (x2) in Co-Simulation, by fmpy only: Gauss-Seidel (a
    first, as declared: a integrated with b's x2 of the step's start, then b stepped with
    a's x1 at its end) or Jacobi (both from the start)."""
    from fmpy import instantiate_fmu, read_model_description
    a = _HeldModel(a_fmu)
    folder, _ = build.prepare(b_fmu)
    md = read_model_description(str(folder))
    vb = {v.name: v.valueReference for v in md.modelVariables}
    b = instantiate_fmu(str(folder), md, fmi_type="CoSimulation")
    b.setupExperiment(startTime=0.0)
    b.enterInitializationMode()
    b.exitInitializationMode()
    out = np.empty((n + 1, 2))
    for k in range(n + 1):
        t = k * dt
        out[k] = a.x[0], b.getReal([vb["x2"]])[0]
        if k == n:
            break
        x1, x2 = out[k]
        a.fmu.setReal([a.vr["x2"]], [x2])
        a.step(t, dt, method)
        b.setReal([vb["x1"], vb["u"]], [x1 if schedule == "jacobi" else a.x[0], u(t)])
        b.doStep(t, dt)
    b.terminate()
    b.freeInstance()
    a.fmu.terminate()
    a.fmu.freeInstance()
    return out


@pytest.mark.parametrize("schedule", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_a_mixed_system_follows_its_schedule_with_its_me_part_integrated_inside_the_step(split, schedule, integrator):
    """The split flagship with a (x1) in Model Exchange and b (x2) in Co-Simulation, open
    loop under a varying input for 5 s at 1 ms: the system equals the master written here
    on fmpy's FMU2Model and FMU2Slave, same schedule and integrator, to 1e-12."""
    out, a, b = split
    spec = from_scenario([("a", str(a)), ("b", str(b))], SPLIT, out, schedule)
    spec.kinds, spec.integrator = {"a": "ME"}, integrator
    u = lambda t: np.array([np.sin(3 * t)])
    run = simulation.open_loop(spec, "CS", 5.0, 1e-3, inputs={"b.u": 0.0}, signal=u, record=["a.x1", "b.x2"])
    ref = _mixed_master(b, a, 1e-3, 5000, lambda t: float(u(t)[0]), schedule, integrator)
    assert np.max(np.abs(np.column_stack([run["a.x1"], run["b.x2"]]) - ref)) <= 1e-12
    assert np.ptp(ref[:, 1]) > 0.5


def _flagship_mixed(split, tmp_path, **plant) -> dict:
    out, a, b = split
    data = split_scenario(tomllib.loads((SCENARIOS / "paper_two_state.toml").read_text()), a, b, kind="CS", **plant)
    data["plant"]["components"][0]["kind"] = "ME"
    return data


def _write(tmp_path, data: dict):
    path = tmp_path / "mixed.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("schedule", ["gauss-seidel", "jacobi"])
def test_the_mixed_split_flagship_learns_its_optimum(split, tmp_path, schedule):
    """The flagship on a (ME, integrated inside the step with rk4) and b (CS), closed loop
    10 s at 1 ms: the critic ends within 2 % (relative norm) of the reference (the analytic
    V* = x1^2/2 + x2^2, W* = [0.5, 0, 1], which the LQR of the linearization equals), the
    parameters found; results.json records the kinds."""
    path = _write(tmp_path, _flagship_mixed(split, tmp_path, schedule=schedule, integrator="rk4"))
    res = pipeline.run(scenario.load(path))
    assert res.status == "completed", res.failure
    W = res.reference.critic_weights
    assert np.allclose(W, [0.5, 0, 1], atol=1e-6)
    assert np.linalg.norm(res.final.critic_weights - W) / np.linalg.norm(W) < 0.02
    assert np.max(np.abs(res.final.parameters - [-1, 1, -0.5, -0.5])) < 0.02
    assert res.fmu["schedule"].endswith("; integrated in Model Exchange inside each step: a")
    assert res.fmu["kind_used"] == "CS"


def _refused(tmp_path, capsys, data: dict) -> str:
    path = _write(tmp_path, data)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    return err


def test_a_component_that_does_not_offer_its_kind_is_refused_naming_it(split, tmp_path, capsys):
    """The cs_only mass-spring-damper FMU as a component asked to run in ME."""
    out, a, b = split
    data = _flagship_mixed(split, tmp_path)
    data["plant"]["components"][0]["fmu"] = str(own("cs_only_msd", out))
    err = _refused(tmp_path, capsys, data)
    assert "component 'a' offers CS, not ME" in err and "[plant.components.0.kind]" in err, err


def test_a_cs_component_in_a_model_exchange_system_is_refused(split, tmp_path, capsys):
    data = _flagship_mixed(split, tmp_path)
    data["plant"]["kind"] = "ME"
    data["plant"]["components"][0]["kind"] = None
    data["plant"]["components"][0].pop("kind")
    data["plant"]["components"][1]["kind"] = "CS"
    err = _refused(tmp_path, capsys, data)
    assert "component 'b' runs in CS" in err and 'set plant.kind = "CS"' in err, err
    assert "[plant.components.1.kind]" in err, err


def test_plant_kinds_belongs_to_an_ssp_and_names_its_components(split, tmp_path, capsys):
    data = _flagship_mixed(split, tmp_path)
    data["plant"]["kinds"] = {"a": "ME"}
    assert "plant.kinds names an SSP's components" in _refused(tmp_path, capsys, data)
    data = tomllib.loads(CASCADE)
    out = tmp_path / "ssp"
    out.mkdir()
    subs = {n: gemseo_fmu_file(f, out) for n, f in (("sub1", "MassSpringSubSystem1"), ("sub2", "MassSpringSubSystem2"))}
    write_ssp(tmp_path / "cascade.ssp", subs, MASS_SPRING[:1])
    data["plant"].update(kind="CS", kinds={"sub3": "ME"})
    err = _refused(tmp_path, capsys, data)
    assert "no component 'sub3' (components: sub1, sub2)" in err and "[plant.kinds.sub3]" in err, err


def test_a_component_with_event_indicators_is_refused_in_me_inside_a_mixed_system(split):
    """No event is located inside a mixed step: the bouncing ball in ME there is refused."""
    out, _, b = split
    spec = from_scenario([("ball", str(own("bouncing_ball", out))), ("b", str(b))], [], out)
    spec.kinds = {"ball": "ME"}
    from cladp_verify.errors import InputError
    with pytest.raises(InputError, match="component 'ball' has event indicators; in a mixed system"):
        simulation.open_loop(spec, "CS", 0.1, 1e-3, inputs={"ball.f": 0.0, "b.x1": 0.0, "b.u": 0.0}, record=["ball.h"])


@pytest.mark.slow
def test_the_openmodelica_cascade_mixed_reaches_the_lqr_of_its_linearization(tmp_path):
    """OpenModelica's cascade (an SSP) with sub1 in ME inside the step (plant.kinds) and
    sub2 stepped by its own Co-Simulation solver: the critic within 2 % of the LQR of the
    composite's linearization (relative norm), which opens every component in ME."""
    subs = {n: gemseo_fmu_file(f, tmp_path) for n, f in (("sub1", "MassSpringSubSystem1"),
                                                         ("sub2", "MassSpringSubSystem2"))}
    write_ssp(tmp_path / "cascade.ssp", subs, MASS_SPRING[:1])
    data = tomllib.loads(CASCADE)
    data["plant"].update(kind="CS", kinds={"sub1": "ME"})
    res = pipeline.run(scenario.load(_write(tmp_path, data)))
    assert res.status == "completed", res.failure
    W = res.reference.critic_weights
    assert np.linalg.norm(res.final.critic_weights - W) / np.linalg.norm(W) < 0.02
    assert "inside each step: sub1" in res.fmu["schedule"]
    assert res.reference.detail["linearization"] == FROM_FMU        # the composite, every component in ME
