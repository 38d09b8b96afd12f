"""The compiled controller kernel against the NumPy controller, its reference: every shipped
scenario both ways, every loop (ME and CS, the allocation-free path and the generic one),
the failures it hands back to the reference, and its compile cache."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from shipped import FMUS, ROOT, SCENARIOS

from cladp_verify import controllers, kernel, scenario, simulation
from cladp_verify.identifier import HistoryStack

CL_SCENARIOS = sorted(p.stem for p in SCENARIOS.glob("*.toml")
                      if scenario.load(p).config.controller.algorithm == "cl")


def _both(path, sets=()):
    return [simulation.simulate(scenario.load(path, [*sets, f'controller.kernel="{k}"'])) for k in ("c", "numpy")]


def _rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def _assert_same(c, ref, tol=1e-10):
    assert c.settings.kernel == "c" and ref.settings.kernel == "numpy"
    assert c.status == ref.status, (c.failure, ref.failure)
    if ref.status == "failed":                       # diagnosed alike, at the same step
        assert (c.failure.reason, c.failure.quantity, c.failure.time, c.failure.message) == \
               (ref.failure.reason, ref.failure.quantity, ref.failure.time, ref.failure.message)
    for key in ("critic_weights", "actor_weights", "parameters", "state"):
        assert _rel(getattr(c.final, key), getattr(ref.final, key)) < tol, key
    hc, hr = c.final.history_stack, ref.final.history_stack
    assert (hc.count, hc.replacements) == (hr.count, hr.replacements)
    assert abs(hc.lambda_min - hr.lambda_min) <= 1e-9 * max(abs(hr.lambda_min), 1.0)
    for key in ("Wc", "theta", "x", "bellman_error", "bellman_error_points_rms", "excitation"):
        a, b = c.series[key], ref.series[key]
        assert a.shape == b.shape
        assert np.allclose(a, b, rtol=1e-8, atol=1e-10), key


@pytest.mark.slow
@pytest.mark.parametrize("name", CL_SCENARIOS)
def test_every_shipped_scenario_runs_the_same_with_the_kernel_and_numpy(name):
    """Final Wc, Wa, theta and x within 1e-10 relative and the same history-stack
    replacements, on every shipped scenario of the paper's controller. The two-link robot
    is compared over its first 12 s: at t = 12.8 s its stack reaches a choice decided by
    rounding (S has condition number 5e9, lambda_min = 1.2e-8 with lambda_max = 61, and
    the best candidate raises lambda_min by 2.1e-7 relative, inside LAPACK's own error of
    about 1e-6 relative there), which the next test measures."""
    sets = ["duration=12"] if name == "two_link_robot" else []
    c, ref = _both(SCENARIOS / f"{name}.toml", sets)
    assert c.settings.fast_loop
    _assert_same(c, ref)


@pytest.mark.slow
def test_the_robots_whole_run_differs_only_by_choices_within_rounding():
    c, ref = _both(SCENARIOS / "two_link_robot.toml")
    assert c.status == ref.status == "completed"
    for key in ("critic_weights", "actor_weights", "parameters"):
        assert _rel(getattr(c.final, key), getattr(ref.final, key)) < 1e-7, key
    assert abs(c.final.history_stack.replacements - ref.final.history_stack.replacements) <= 2
    assert [g.passed for g in c.gates] == [g.passed for g in ref.gates]


@pytest.mark.parametrize("sets", [
    ['plant.kind="CS"'],
    ['plant.integrator="imex"'],
    ['plant.kind="CS"', 'plant.integrator="imex"'],
    ['plant.integrator="rk4"'],                      # the generic loop with the compiled controller
    ['plant.kind="CS"', 'plant.integrator="rk4"'],
    ['controller.derivatives="exact"'],
    ['controller.laws="published-code"', "gains.k_theta=30"],
    ['controller.actor="reduced"', "gains.eta_a2=0"],
])
def test_each_loop_and_law_variant_matches_numpy(sets):
    c, ref = _both(SCENARIOS / "paper_two_state.toml", [*sets, "duration=3"])
    assert c.settings.fast_loop == ('plant.integrator="rk4"' not in sets)
    _assert_same(c, ref)


@pytest.mark.parametrize("expr, x0", [("x2*sin(x1)/x1", "[0.0, 1.0]"), ("x1^(4/3)", "[-1.0, 1.0]"),
                                      ("log(x1 + 1.2)", "[-1.0, 1.0]")])
def test_a_value_the_kernel_cannot_compute_is_diagnosed_as_without_it(expr, x0, tmp_path):
    """The kernel hands a non-finite value to the NumPy reference, so the failure (reason,
    time, message naming the term and the point) is the one a NumPy run reports."""
    text = (SCENARIOS / "paper_two_state.toml").read_text().replace(
        'fmu = "../fmus/two_state.fmu"', f'fmu = "{FMUS / "two_state.fmu"}"').replace(
        'basis = ["x1^2", "x1*x2", "x2^2"]', f'basis = ["x1^2", "x1*x2", "{expr}"]')
    path = tmp_path / "s.toml"
    path.write_text(text)
    c, ref = _both(path, [f"plant.x0={x0}", "duration=3"])
    assert c.status == ref.status
    if ref.status == "failed":
        assert (c.failure.reason, c.failure.time, c.failure.message) == \
               (ref.failure.reason, ref.failure.time, ref.failure.message)
    assert len(c.series.get("t", [])) == len(ref.series.get("t", []))


def test_divergence_is_diagnosed_as_without_the_kernel():
    c, ref = _both(SCENARIOS / "paper_two_state.toml", ["gains.k_theta=200", "duration=2"])
    assert ref.status == "failed" and ref.failure.reason == "diverged"
    assert (c.failure.reason, c.failure.quantity, c.failure.time, c.failure.message) == \
           (ref.failure.reason, ref.failure.quantity, ref.failure.time, ref.failure.message)


def test_the_kernels_history_stack_matches_numpys_offer_by_offer():
    """The pruned candidate test (Rayleigh bounds from S's eigenpairs, then Jacobi on the
    survivors) makes the same choices as the batched eigvalsh of every candidate."""
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    ctrl, _ = controllers.build(scn)
    assert isinstance(ctrl, kernel.CompiledController)
    ref = HistoryStack(scn.config.history.size, scn.model.n, scn.model.p)
    rng = np.random.default_rng(7)
    for i in range(3000):
        scale = np.exp(-i / 600)                       # shrinking samples, as a converging run offers
        Yc, dc = rng.normal(size=(2, 4)) * scale, rng.normal(size=2)
        assert ctrl.history.offer(Yc, dc) == ref.offer(Yc, dc), i
    assert ctrl.history.replacements == ref.replacements > 20
    np.testing.assert_allclose(ctrl.history.S, ref.S, rtol=1e-12, atol=1e-14)
    assert abs(ctrl.history.lambda_min - ref.lambda_min) < 1e-12 * np.trace(ref.S)
    assert ctrl.eigen_solves < 0.5 * 30 * (3000 - 30)          # the bounds spared most of the eigenproblems


def test_without_a_compiler_or_a_kernel_the_run_is_numpy_and_says_so(monkeypatch):
    from cladp_verify.errors import BuildError
    monkeypatch.setattr(kernel, "available", lambda: False)
    res = simulation.simulate(scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=0.2"]))
    assert res.status == "completed" and res.settings.kernel == "numpy"
    assert any("no C compiler" in w for w in res.warnings)
    monkeypatch.setattr(kernel, "available", lambda: True)

    def broken(model):
        raise BuildError("compilation of the controller kernel failed: cc ...")
    monkeypatch.setattr(kernel, "load", broken)
    res = simulation.simulate(scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=0.2"]))
    assert res.status == "completed" and res.settings.kernel == "numpy"
    assert any("could not be built" in w for w in res.warnings)


def test_a_law_without_a_compiled_kernel_runs_numpy_and_says_so_when_the_kernel_was_asked_for():
    """The PE baseline declares no compiled kernel (laws.BUILTIN): with the default
    controller.kernel = "c" the run says that the NumPy controller ran; asked for numpy, it
    says nothing."""
    path = SCENARIOS / "pe_comparison_pe_probing.toml"
    res = simulation.simulate(scenario.load(path, ["duration=0.2"]))
    notes = [w for w in res.warnings if "kernel" in w]
    assert res.settings.kernel == "numpy" and len(notes) == 1 and "'pe-actor-critic-simplified'" in notes[0]
    res = simulation.simulate(scenario.load(path, ["duration=0.2", 'controller.kernel="numpy"']))
    assert res.settings.kernel == "numpy" and not any("kernel" in w for w in res.warnings)


def test_kernels_compiled_at_once_by_several_processes_are_all_complete(tmp_path):
    """Four processes build the same kernel into an empty cache at the same moment (as
    sweep workers do): every one loads a complete library, and one library is cached."""
    code = textwrap.dedent(f"""
        import sys; sys.path.insert(0, {str(ROOT)!r})
        from cladp_verify import scenario, kernel, controllers
        scn = scenario.load({str(SCENARIOS / "paper_two_state.toml")!r})
        ctrl, z = controllers.build(scn)
        assert isinstance(ctrl, kernel.CompiledController)
        zd, u, _ = ctrl.rates([0.5, -0.5], z)
        print(float(u[0]))
    """)
    env = {**os.environ, "CLADP_VERIFY_CACHE": str(tmp_path / "cache")}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(4)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-500:] for o in outs]
    assert len({o[0] for o in outs}) == 1
    libs = list((tmp_path / "cache" / "kernels").glob("kernel-*.so"))
    assert len(libs) == 1 and not [p for p in (tmp_path / "cache" / "kernels").iterdir() if p.is_dir()]


def test_the_generated_terms_equal_the_expression_trees():
    """cv_terms (C from SymPy's CSE) against ControlAffineModel.terms at random states, for
    every shipped model (trigonometric, rational, hyperbolic)."""
    for name in CL_SCENARIOS:
        scn = scenario.load(SCENARIOS / f"{name}.toml")
        lib = kernel.load(scn.model)
        rng = np.random.default_rng(1)
        for _ in range(20):
            x = rng.uniform(-2, 2, scn.model.n)
            t = scn.model.terms(x)
            flat = np.concatenate([a.ravel() for a in t])
            out = np.empty_like(flat)
            lib.cv_terms_at(x.ctypes.data, out.ctypes.data)
            np.testing.assert_allclose(out, flat, rtol=1e-13, atol=1e-15, err_msg=name)
