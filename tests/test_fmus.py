"""The shipped plant FMUs and the plant contract (issue: FMU plants)."""
from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp
from shipped import FMUS, PLANTS

from cladp_verify.cli import main
from cladp_verify.errors import BuildError, FMUCallError, FMUError, InputError
from cladp_verify.fmu import build, source
from cladp_verify.fmu.linearize import linearize
from cladp_verify.fmu.plant import Plant


def input_signal(t, m):
    """Smooth test input, one column per input."""
    return np.stack([0.5 * np.sin(2 * t + k) for k in range(m)], axis=-1)


@pytest.mark.parametrize("name", PLANTS)
def test_shipped_fmu_matches_its_source_folder(name):
    """The committed .fmu is exactly what fmus/src generates (no stale archive)."""
    import zipfile
    files = source.render(FMUS / "src" / name)
    with zipfile.ZipFile(FMUS / PLANTS[name][0]) as z:
        assert sorted(z.namelist()) == sorted(files)
        for member, content in files.items():
            assert z.read(member) == content, member


@pytest.mark.parametrize("name", PLANTS)
def test_shipped_fmu_validates(name):
    folder, _ = build.prepare(FMUS / PLANTS[name][0])
    assert validate_fmu(str(FMUS / PLANTS[name][0])) == []
    assert validate_fmu(str(folder)) == []


@pytest.mark.parametrize("kind", ["ModelExchange", "CoSimulation"])
@pytest.mark.parametrize("name", PLANTS)
def test_fmpy_simulate_fmu_matches_independent_solution(name, kind):
    """fmpy's own simulate_fmu, ME (CVode) and CS, against solve_ivp on the Python equations.

    CS: fmpy applies the input at each communication point and holds it over the step, so
    the reference holds it likewise. ME: fmpy also applies the input only between CVode
    calls, but CVode integrates past each output point and interpolates back, so a
    time-varying input makes fmpy's ME result differ from any exact ZOH solution; ME is
    therefore checked with a constant non-zero input, which tests the FMU's derivatives.
    """
    fmu, f, states, inputs, x0 = PLANTS[name]
    folder, _ = build.prepare(FMUS / fmu)
    h, T = 0.01, 3.0
    tgrid = np.linspace(0, T, int(round(T / h)) + 1)
    ugrid = input_signal(tgrid, len(inputs))
    if kind == "ModelExchange":
        ugrid = np.broadcast_to(0.3 + 0.2 * np.arange(len(inputs)), ugrid.shape)
    sig = np.zeros(len(tgrid), dtype=[("time", float)] + [(u, float) for u in inputs])
    sig["time"] = tgrid
    for k, u in enumerate(inputs):
        sig[u] = ugrid[:, k]
    res = simulate_fmu(str(folder), fmi_type=kind, stop_time=T, output_interval=h, input=sig,
                       output=states, relative_tolerance=1e-9 if kind == "ModelExchange" else None)
    x, ref = np.array(x0, float), [np.array(x0, float)]
    for k in range(len(tgrid) - 1):
        x = solve_ivp(lambda t, xx, uk=ugrid[k]: f(xx, uk), (tgrid[k], tgrid[k + 1]), x, rtol=1e-12, atol=1e-12,
                      method="DOP853").y[:, -1]
        ref.append(x)
    got = np.stack([res[s] for s in states], axis=1)
    np.testing.assert_allclose(res["time"], tgrid, atol=1e-12)
    assert np.max(np.abs(got - np.array(ref))) < 1e-6


@pytest.mark.parametrize("kind", ["ME", "CS"])
def test_plant_contract_steps_like_the_equations(kind):
    """The toolkit's own adapter, ME (RK4 on its derivatives) and CS (doStep), against solve_ivp."""
    fmu, f, states, inputs, x0 = PLANTS["two_state"]
    h = 1e-3
    with Plant(FMUS / fmu, kind) as plant:
        plant.setup()
        xs, us = plant.select(states), plant.select(inputs)
        x = plant.get(xs)
        for k in range(1000):
            t = k * h
            u = input_signal(np.array(t), 1)
            plant.set(us, u)
            if kind == "ME":
                def d(xx):
                    plant.set_states(xx)
                    return plant.derivatives()
                k1 = d(x); k2 = d(x + h / 2 * k1); k3 = d(x + h / 2 * k2); k4 = d(x + h * k3)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                plant.set_states(x, t + h)
                plant.completed_step()
            else:
                plant.advance(h, t)
            x = plant.get(xs)
    ref = np.array(x0, float)
    for k in range(1000):
        u = input_signal(np.array(k * h), 1)
        ref = solve_ivp(lambda t, xx, u=u: f(xx, u), (k * h, (k + 1) * h), ref, rtol=1e-12, atol=1e-12).y[:, -1]
    assert np.max(np.abs(x - ref)) < 1e-9


@pytest.mark.parametrize("kind", ["ME", "CS"])
def test_fmi3_array_elements_read_and_set(kind):
    with Plant(FMUS / "dc_motor.fmu", kind) as plant:
        assert plant.info.fmi_version == "3.0"
        plant.setup({"p[2]": 0.2, "speed": 1.5, "current": -0.5})
        sel = plant.select(["y[1]", "y[2]", "y[3]", "p[1]", "p[2]", "p[5]"])
        np.testing.assert_array_equal(plant.get(sel), [1.0, 1.5, -0.5, 0.01, 0.2, 0.5])
        plant.set(plant.select(["u"]), [1.0])
        if kind == "ME":
            # der(speed) = (-b*speed + K*current)/J with b = p[2] = 0.2 as set
            expected = dc_motor_rates([1.0, 1.5, -0.5], [1.0], b=0.2)
            np.testing.assert_allclose(plant.derivatives(), expected, rtol=1e-14)
        with pytest.raises(InputError, match="out of range"):
            plant.select(["y[4]"])
        with pytest.raises(InputError, match="is an array of 3"):
            plant.select(["y"])


def dc_motor_rates(x, u, **kw):
    from shipped import dc_motor
    return dc_motor(np.asarray(x, float), u, **kw)


def test_source_fmu_compiled_once_then_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("CLADP_VERIFY_CACHE", str(tmp_path / "cache"))
    fmu = FMUS / "mass_spring_damper.fmu"
    folder1, compiled1 = build.prepare(fmu)
    lib = next((folder1 / "binaries").rglob("*.so"))
    mtime = lib.stat().st_mtime_ns
    calls = []
    monkeypatch.setattr(build, "compile_binaries", lambda *a, **k: calls.append(a))
    folder2, compiled2 = build.prepare(fmu)
    assert (compiled1, compiled2) == (True, False)
    assert folder1 == folder2 and calls == []
    assert lib.stat().st_mtime_ns == mtime
    with Plant(fmu, "CS") as plant:                  # the cached binary loads and runs
        assert plant.compiled is False
        plant.setup()
        plant.advance(0.1, 0.0)


def test_fmu_build_writes_binary_fmu(tmp_path):
    out = tmp_path / "msd.fmu"
    assert main(["fmu", "build", str(FMUS / "mass_spring_damper.fmu"), "-o", str(out)]) == 0
    import zipfile
    names = zipfile.ZipFile(out).namelist()
    assert any(n.startswith("binaries/") and n.endswith(".so") for n in names)
    assert validate_fmu(str(out)) == []


def test_linearization_of_two_state_fmu_at_origin():
    lin = linearize(FMUS / "two_state.fmu", ["u"])
    np.testing.assert_allclose(lin.A, [[-1, 1], [-0.5, 4]], atol=1e-6)
    np.testing.assert_allclose(lin.B, [[0], [3]], atol=1e-6)


def test_linearization_of_fmi3_dc_motor_and_state_order():
    lin = linearize(FMUS / "dc_motor.fmu", ["u"], states=["speed", "angle", "current"])
    J, b, K, Ra, La = 0.01, 0.1, 0.01, 1.0, 0.5
    A = np.array([[0, 1, 0], [0, -b / J, K / J], [0, -K / La, -Ra / La]])
    perm = [1, 0, 2]
    np.testing.assert_allclose(lin.A, A[np.ix_(perm, perm)], atol=1e-6)
    np.testing.assert_allclose(lin.B, np.array([[0], [0], [1 / La]])[perm], atol=1e-6)


@pytest.mark.parametrize("name", PLANTS)
def test_fmu_inspect_prints_the_facts(name, capsys):
    assert main(["fmu", "inspect", str(FMUS / PLANTS[name][0])]) == 0
    out = capsys.readouterr().out
    version = "3.0" if name == "dc_motor" else "2.0"
    for fact in (f"FMI version      {version}", "Model Exchange, Co-Simulation", "generation tool  cladp-verify",
                 "GUID / token     {", *PLANTS[name][2], *PLANTS[name][3]):
        assert fact in out, fact
    if name == "two_link_robot":
        assert "p1             = 3.473 kg.m2" in out and "fs2            = 2.35 N.m" in out
    if name == "dc_motor":
        assert "p[5]           = 0.01 0.1 0.01 1.0 0.5" in out and "y[3]" in out


def test_missing_variable_names_it_and_lists_the_fmu_variables():
    with Plant(FMUS / "two_state.fmu", "ME") as plant:
        with pytest.raises(InputError) as e:
            plant.select(["x3"])
    assert "'x3'" in str(e.value) and "x1, x2" in str(e.value)


def test_failing_fmu_call_names_fmu_call_and_time(make_fmu):
    fmu = make_fmu("mass_spring_damper", "faulty", """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    dx[0] = x[1];
    dx[1] = log(0.5 - t);   /* NaN after t = 0.5 */
    return 0;
}""")
    for kind, call in (("ME", "fmi2GetDerivatives"), ("CS", "fmi2DoStep")):
        with Plant(fmu, kind) as plant:
            plant.setup()
            with pytest.raises(FMUCallError) as e:
                for k in range(100):
                    if kind == "ME":
                        plant.set_states(plant.get_states(), k * 0.01)
                        plant.derivatives()
                    else:
                        plant.advance(0.01, k * 0.01)
        err = e.value
        assert err.fmu == "faulty.fmu" and err.call == call and 0.49 <= err.time <= 0.51
        assert "not finite" in str(err)


def test_failed_compile_shows_command_and_compiler_output(make_fmu):
    fmu = make_fmu("mass_spring_damper", "broken", "int model_derivatives(double t { syntax error")
    with pytest.raises(BuildError) as e:
        build.prepare(fmu)
    msg = str(e.value)
    assert "compilation failed:" in msg and "-shared" in msg and "model.c" in msg and "error" in msg


def test_co_simulation_only_fmu_cannot_be_linearized(tmp_path):
    import zipfile
    src = FMUS / "two_state.fmu"
    out = tmp_path / "cs_only.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                a = text.index("<ModelExchange")
                b = text.index("</ModelExchange>") + len("</ModelExchange>")
                data = (text[:a] + text[b:]).encode()
            zout.writestr(item, data)
    with pytest.raises(FMUError, match="only Co-Simulation"):
        linearize(out, ["u"])


@pytest.mark.parametrize("kind", ["ME", "CS"])
def test_a_reopened_plant_reuses_the_loaded_binary_and_steps_as_a_fresh_one(kind):
    """A plant closed gives fmpy's object (the loaded library) to the next plant of that FMU;
    that plant steps bit for bit as the first one did, and two plants open at once never
    share an object: each steps from its own initial state."""
    fmu, _, states, inputs, _ = PLANTS["two_state"]

    def steps(plant, x0):
        plant.setup()
        xs, us = plant.select(states), plant.select(inputs)
        plant.set_states(np.asarray(x0, float)) if kind == "ME" else None
        out = []
        for k in range(200):
            plant.set(us, input_signal(np.array(k * 1e-3), 1))
            if kind == "ME":
                x = plant.get(xs) + 1e-3 * plant.derivatives()
                plant.set_states(x, (k + 1) * 1e-3)
                plant.completed_step()
            else:
                plant.advance(1e-3, k * 1e-3)
            out.append(plant.get(xs))
        return np.array(out)
    first = Plant(FMUS / fmu, kind)
    loaded = first._fmi.fmu
    a = steps(first, [1.0, 1.0])
    first.close()
    with Plant(FMUS / fmu, kind) as second:
        assert second._fmi.fmu is loaded                     # reused, not loaded again
        assert np.array_equal(steps(second, [1.0, 1.0]), a)
        with Plant(FMUS / fmu, kind) as third:               # open beside it: an object of its own
            assert third._fmi.fmu is not second._fmi.fmu
            if kind == "ME":
                c = steps(third, [-1.0, 0.5])
                assert not np.array_equal(c, a)
            assert np.array_equal(steps(second, [1.0, 1.0]), a)


def test_the_model_description_is_read_again_when_the_fmu_changes(tmp_path):
    """read_info keeps a description per process, but an FMU rewritten in place is read again."""
    import os
    import shutil
    import zipfile

    from cladp_verify.fmu.info import read_info
    fmu = tmp_path / "plant.fmu"
    shutil.copy(FMUS / PLANTS["two_state"][0], fmu)
    before = read_info(fmu, fmu)
    assert read_info(fmu, fmu) is before                     # kept
    with zipfile.ZipFile(fmu) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["modelDescription.xml"] = members["modelDescription.xml"].replace(
        f'modelName="{before.model_name}"'.encode(), b'modelName="renamed"')
    with zipfile.ZipFile(fmu, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    os.utime(fmu, ns=(1, 1))                                 # even with an older time: the size or inode moved
    after = read_info(fmu, fmu)
    assert before.model_name != "renamed" and after.model_name == "renamed"
