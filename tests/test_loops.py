"""One ME loop and one CS loop, and one layout for Python and C (issue 24): the master
loops of the package are exactly two, every run (NumPy, compiled, open loop) goes
through them, and the controller vector, the recorder's row and the kernel's context are
laid out once, in cladp_verify/layout.py, for the Python views and the compiled C alike."""
from __future__ import annotations

import ast
import dataclasses
import re

import numpy as np
import pytest
from shipped import FMUS, ROOT, SCENARIOS

from cladp_verify import controllers, kernel, layout, scenario, simulation, stepper
from cladp_verify.controller import ControllerState, Diagnostics
from cladp_verify.results import SERIES

FLAGSHIP = SCENARIOS / "paper_two_state.toml"


def _master_loops() -> list[tuple[str, str]]:
    """(file, function) of every ``for`` over ``range(n_steps + 1)``, the master step count."""
    found = []
    for path in (ROOT / "cladp_verify").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.For) and isinstance(node.iter, ast.Call) and \
                        ast.unparse(node.iter).replace(" ", "") in ("range(n_steps+1)", "range(run.n_steps+1)"):
                    found.append((path.name, fn.name))
    return found


def test_there_is_one_me_loop_and_one_cs_loop():
    assert sorted(_master_loops()) == [("simulation.py", "_run_cs"), ("simulation.py", "_run_me")]
    assert simulation._LOOPS == {"ME": simulation._run_me, "CS": simulation._run_cs}


@pytest.mark.parametrize("kind", ["ME", "CS"])
def test_every_run_goes_through_the_one_loop_of_its_kind(kind, monkeypatch):
    """The compiled fast path, the compiled controller with a generic integrator, the NumPy
    controller and the open loop all run the same loop function."""
    calls = []
    inner = simulation._LOOPS[kind]

    def counted(run, *a):
        calls.append(type(run.stepper).__name__)
        return inner(run, *a)
    monkeypatch.setitem(simulation._LOOPS, kind, counted)
    runs = {}
    for name, sets in (("fast", []), ("rk4", ['plant.integrator="rk4"']), ("numpy", ['controller.kernel="numpy"'])):
        runs[name] = simulation.simulate(scenario.load(FLAGSHIP, [f'plant.kind="{kind}"', "duration=0.5", *sets]))
        assert runs[name].status == "completed"
    simulation.open_loop(FMUS / "two_state.fmu", kind, 0.1, 1e-3)
    assert calls == ["KernelStepper", "KernelStepper", "NumpyStepper", "OpenLoop"]
    assert runs["fast"].settings.fast_loop and not runs["rk4"].settings.fast_loop
    assert not runs["numpy"].settings.fast_loop


def _defines(source: str) -> dict[str, int]:
    return {k: int(v) for k, v in re.findall(r"^#define (CV_(?:Z|ROW)_\w+) (\d+)$", source, flags=re.M)}


@pytest.mark.parametrize("name", ["paper_two_state", "two_link_robot"])
def test_python_views_and_c_defines_come_from_the_one_layout(name):
    """The slices of the controller vector and the recorder's columns in Python are the
    offsets the generated C defines; the ctypes Context is cv_ctx as compiled (sizeof and
    every member's offset, from the kernel itself)."""
    scn = scenario.load(SCENARIOS / f"{name}.toml")
    model = scn.model
    ctrl, z0 = controllers.build(scn)
    assert isinstance(ctrl, kernel.CompiledController)
    defines = _defines(kernel.terms_source(model))
    lay = ctrl.layout
    for block in layout.CONTROLLER_STATE.names:
        s = getattr(lay, block)
        assert (defines[f"CV_Z_{block.upper()}"], defines[f"CV_Z_{block.upper()}_SIZE"]) == (s.start, s.stop - s.start)
    assert defines["CV_Z_SIZE"] == lay.size == len(z0)
    rec = simulation.Recorder(layout.RECORDER_ROW.at(n=model.n, p=model.p, m=model.m, L=model.L), 10, 1)
    for col, view in rec.data.items():
        offset = (view.ctypes.data - rec.flat.ctypes.data) // 8
        assert defines[f"CV_ROW_{col.upper()}"] == offset, col
        assert defines[f"CV_ROW_{col.upper()}_SIZE"] == int(np.prod(view.shape[1:])), col
    assert defines["CV_ROW_SIZE"] == rec.width == ctrl.row_width
    assert [f[0] for f in kernel.Context._fields_] == [m.name for m in layout.KERNEL_CONTEXT]
    assert kernel.compiled_layout(ctrl.lib) == kernel.python_layout()


def test_the_record_types_are_the_tables():
    """ControllerState is the controller vector's table, and the recorder's row is t, x, u,
    the state and the Diagnostics: a recorded quantity is a row of RECORDER_ROW and a field
    of Diagnostics, computed in controller.py and in kernel.c."""
    assert tuple(f.name for f in dataclasses.fields(ControllerState)) == layout.CONTROLLER_STATE.names
    row = layout.RECORDER_ROW.names
    assert set(row) == {"t", "x", "u"} | set(layout.CONTROLLER_STATE.names) | set(Diagnostics._fields)
    assert row[-len(Diagnostics._fields):] == Diagnostics._fields
    assert set(row) - {"Gamma", "excitation_matrix"} <= set(SERIES)    # saved (Gamma as gamma_norm, gamma_min)


def test_the_kernel_writes_the_row_python_reads():
    """At random states the kernel's row, read through the Python views by name, equals the
    NumPy controller's values (time, state, input, controller state, diagnostics)."""
    scn = scenario.load(FLAGSHIP)
    fast, z0 = controllers.build(scn)
    ref, _ = controllers.build(scenario.load(FLAGSHIP, ['controller.kernel="numpy"']))
    assert isinstance(fast, kernel.CompiledController) and not isinstance(ref, kernel.CompiledController)
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = rng.uniform(-1, 1, scn.model.n)
        z = z0 + 0.1 * rng.normal(size=len(z0))
        t = float(rng.uniform(0, 10))
        fast.row_at(t, x, z)
        view = {k: v[0] for k, v in fast.row.views(fast._row[None, :]).items()}
        zd, u, e = ref.rates(x, z, t)
        expect = {"t": t, "x": x, "u": u, **vars(ref.layout.unpack(z)), **ref.diagnostics(e)._asdict()}
        for key in layout.RECORDER_ROW.names:
            np.testing.assert_allclose(view[key], expect[key], rtol=1e-10, atol=1e-12, err_msg=key)


def test_status_codes_are_named_in_c_and_python():
    src = kernel.terms_source(scenario.load(FLAGSHIP).model)
    for s in layout.Status:
        assert f"CV_{s.name} = {int(s)}" in src
    body = kernel.template("kernel.c")
    assert not re.search(r"status = [0-9]|return [23];|status == [0-9]", body)


def test_the_recorder_owns_its_counter():
    """No code outside the recorder moves its row counter."""
    for path in (ROOT / "cladp_verify").rglob("*.py"):
        if path.name != "recorder.py":
            assert not re.search(r"rec\w*\.k\s*[+-]?=", path.read_text()), path


def _failure(res):
    f = res.failure
    return f.reason, f.quantity, f.call, f.time, f.message, len(res.series["t"])


@pytest.mark.parametrize("sets", [['plant.kind="CS"'], []])
def test_a_diverging_run_fails_alike_in_every_path(sets):
    """The kernel (in CS one C call per step, cv_master_cs) and the NumPy controller: the
    same diagnosis, time and rows."""
    runs = [simulation.simulate(scenario.load(FLAGSHIP, [*sets, "gains.k_theta=200", "duration=2", k]))
            for k in ('controller.kernel="c"', 'controller.kernel="numpy"')]
    assert runs[0].failure is not None and runs[0].failure.reason == "diverged"
    assert runs[0].settings.fast_loop and not runs[1].settings.fast_loop
    assert _failure(runs[0]) == _failure(runs[1])


@pytest.mark.parametrize("kind", ["CS", "ME"])
def test_a_failing_fmi_call_mid_run_fails_alike_with_the_kernel_and_numpy(nan_after_fmu, tmp_path, kind):
    """The FMU's derivatives turn NaN at t = 0.3: its DoStep (CS) fails, named, at the same
    step, with the same rows recorded, whether the call was made from C (the kernel's CS
    step) or from Python."""
    path = tmp_path / "s.toml"
    path.write_text(FLAGSHIP.read_text().replace('fmu = "../fmus/two_state.fmu"', f'fmu = "{nan_after_fmu}"'))
    runs = [simulation.simulate(scenario.load(path, [f'plant.kind="{kind}"', "duration=1", k]))
            for k in ('controller.kernel="c"', 'controller.kernel="numpy"')]
    assert runs[0].failure is not None and runs[0].failure.reason == "fmu_error"
    assert runs[0].failure.call in (("fmi2DoStep",) if kind == "CS" else ("fmi2GetReal", "fmi2GetDerivatives"))
    assert _failure(runs[0]) == _failure(runs[1])


def test_the_fast_fmi_calls_live_in_the_plant_and_are_named():
    """Only the FMI adapter of fmu/plant.py reaches into the FMU's binary; no call is known
    by its position."""
    for path in (ROOT / "cladp_verify").rglob("*.py"):
        text = path.read_text()
        assert "_fns" not in text, path
        if path.name != "plant.py":
            assert ".dll[" not in text and "_fmi." not in text, path
    assert (ROOT / "cladp_verify" / "fmu" / "plant.py").read_text().count(".dll[") == 1


# ---- the Co-Simulation loop in C (issue 28) ---------------------------------------------

def _blocks_seen(monkeypatch) -> list[tuple[int, int]]:
    """The ``(k0, k1)`` of every block the CS loop makes in C (``stepper.Blocks.run``)."""
    seen: list[tuple[int, int]] = []
    run = stepper.Blocks.run

    def spied(self, k0, k1):
        seen.append((k0, k1))
        return run(self, k0, k1)
    monkeypatch.setattr(stepper.Blocks, "run", spied)
    return seen


def _cs_both(path, sets, monkeypatch):
    """The run with the CS loop in C, then with one C call per step (``cv_master_cs``, the
    loop before issue 28's), each with the progress it told; and the blocks of the first."""
    seen = _blocks_seen(monkeypatch)
    runs, told = [], []
    for blocks in (True, False):
        monkeypatch.setattr(stepper.KernelStepper, "blocks", blocks)
        progress: list[tuple[int, int]] = []
        runs.append(simulation.simulate(scenario.load(path, ['plant.kind="CS"', *sets]),
                                        progress=lambda k, n, progress=progress: progress.append((k, n))))
        told.append(progress)
        if blocks:
            made = list(seen)
    assert len(seen) == len(made)                        # the step-by-step run made no block
    return runs, told, made


def _assert_identical(a, b):
    """Every recorded column, the final record, the history stack and the failure equal, to 0."""
    assert a.series.keys() == b.series.keys()
    for key, col in b.series.items():
        np.testing.assert_array_equal(a.series[key], col, err_msg=key)
    fa, fb = dataclasses.asdict(a.final), dataclasses.asdict(b.final)
    assert fa.keys() == fb.keys()
    for key in fb:
        np.testing.assert_array_equal(np.asarray(fa[key], dtype=object), np.asarray(fb[key], dtype=object), err_msg=key)
    assert a.status == b.status and a.failure == b.failure


CS_LOOPS = {
    "fmi2 euler, blocks cut by the step count and rows every 7": (
        FLAGSHIP, ["duration=2.5", "dt=0.0007", "output.record_every=7"]),
    "fmi2 imex": (FLAGSHIP, ['plant.integrator="imex"', "duration=2"]),
    "fmi2 probing": (FLAGSHIP, ["probing.amplitudes=[0.2, 0.1]", "probing.frequencies=[7.0, 3.0]", "probing.decay=1.5",
                                "duration=2"]),
    "fmi3 dc motor": (SCENARIOS / "dc_motor_lqr.toml", ["duration=2"]),
    "fmi2 mass-spring-damper (shipped CS)": (SCENARIOS / "mass_spring_damper_lqr.toml", ["duration=2"]),
}


@pytest.mark.parametrize("case", CS_LOOPS)
def test_the_cs_loop_in_c_is_the_step_by_step_loop_bit_for_bit(case, monkeypatch):
    """The CS master loop made in C (cv_run_cs, blocks of 1000 steps) against the loop of one
    C call per step (cv_master_cs from Python): every column of every row, the final
    state, weights and history stack identical to the last bit (each step is the same C
    call with the same arguments), FMI 2.0 and 3.0, with euler, imex and a probing
    signal; the progress told at the same steps; the blocks cover the steps once, in order."""
    path, sets = CS_LOOPS[case]
    (c, ref), told, made = _cs_both(path, sets, monkeypatch)
    assert c.status == ref.status == "completed", (c.failure, ref.failure)
    assert c.settings.fast_loop and ref.settings.fast_loop
    _assert_identical(c, ref)
    n = c.settings.steps
    assert made[0] == (0, 1) and made[-1][1] == n + 1 and all(a[1] == b[0] for a, b in zip(made, made[1:]))
    assert all(k1 - k0 <= simulation.BLOCK for k0, k1 in made)
    assert told[0] == told[1] == [(k, n) for k in range(0, n, 1000)]
    every = c.settings.record_every
    assert len(c.series["t"]) == len(range(0, n + 1, every)) + (n % every != 0)     # k % every == 0, and the last


def _nan_after_fmi3(tmp_path):
    """The nan_after plant of conftest (its sources, which that fixture left in
    ``tmp_path/src``) as an FMI 3.0 FMU."""
    import shutil

    from cladp_verify.fmu import source
    d = tmp_path / "src" / "nan_after3"
    shutil.copytree(tmp_path / "src" / "nan_after", d)
    toml = d / "model.toml"
    text = toml.read_text()
    assert 'fmi_version = "2.0"' in text
    toml.write_text(text.replace('fmi_version = "2.0"', 'fmi_version = "3.0"').replace(
        'name = "nan_after"', 'name = "nan_after3"'))
    return source.pack(d, tmp_path / "nan_after3.fmu")


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_a_failing_do_step_in_the_cs_loop_in_c_fails_as_step_by_step(nan_after_fmu, tmp_path, version, monkeypatch):
    """The plant's DoStep fails at t = 0.3 (its derivatives turn NaN) inside a block made in
    C: the run fails naming fmi2DoStep / fmi3DoStep at the plant's time of that step, with
    the rows up to it, exactly as the step-by-step loop and the NumPy controller's loop
    (which makes every call from Python) report it."""
    fmu = nan_after_fmu if version == "2.0" else _nan_after_fmi3(tmp_path)
    path = tmp_path / "s.toml"
    path.write_text(FLAGSHIP.read_text().replace('fmu = "../fmus/two_state.fmu"', f'fmu = "{fmu}"'))
    (c, ref), _, made = _cs_both(path, ["duration=1"], monkeypatch)
    numpy = simulation.simulate(scenario.load(path, ['plant.kind="CS"', "duration=1", 'controller.kernel="numpy"']))
    assert c.fmu["fmi_version"] == version
    assert c.failure is not None and c.failure.reason == "fmu_error"
    assert c.failure.call == ("fmi2DoStep" if version == "2.0" else "fmi3DoStep")
    assert 0.29 < c.failure.time <= 0.3 and made[1][0] < c.failure.time / 1e-3 < made[1][1]
    _assert_identical(c, ref)
    assert _failure(c) == _failure(numpy)


def test_a_diverging_run_in_the_cs_loop_in_c_fails_as_step_by_step(monkeypatch):
    """Divergence found by the kernel's check inside a block: finished in Python at that
    step, diagnosed as the step-by-step loop diagnoses it, the same rows."""
    (c, ref), _, made = _cs_both(FLAGSHIP, ["gains.k_theta=200", "duration=2"], monkeypatch)
    assert c.failure is not None and c.failure.reason == "diverged" and len(made) > 1
    _assert_identical(c, ref)


def test_an_interrupt_between_blocks_of_the_cs_loop_in_c_keeps_what_step_by_step_keeps(monkeypatch):
    """Ctrl-C seen when the progress is told (at step 2000, between two blocks): the run
    is failed "interrupted" at the same time, with the same rows, as the step-by-step loop."""
    def progress(k, n):
        if k >= 2000:
            raise KeyboardInterrupt
    runs = []
    for blocks in (True, False):
        monkeypatch.setattr(stepper.KernelStepper, "blocks", blocks)
        runs.append(simulation.simulate(scenario.load(FLAGSHIP, ['plant.kind="CS"', "duration=4"]), progress=progress))
    c, ref = runs
    assert c.failure is not None and c.failure.reason == "interrupted" and c.failure.time == 2.0
    assert c.final.time == 2.0
    _assert_identical(c, ref)
