"""The structure the other tests rely on: the composed controller ODE against an
independent per-point implementation, each integrator's order against the matrix
exponential, typed results that load back as themselves, one pipeline for runs and sweeps,
and docs that match the code (issue: one pipeline, typed records, separate ME and CS loops)."""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from shipped import ROOT, SCENARIOS

from cladp_verify import controllers, integrators, pipeline, results, scenario

LAW_VARIANTS = [("paper", "full"), ("published-code", "full"), ("paper", "reduced"), ("published-code", "reduced")]


def _naive():
    spec = importlib.util.spec_from_file_location("naive", ROOT / "benchmarks" / "naive.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.NaiveController


@pytest.mark.parametrize("name", ["paper_two_state", "two_link_robot", "dc_motor_lqr"])
@pytest.mark.parametrize("laws, actor", LAW_VARIANTS)
def test_controller_ode_matches_the_per_point_oracle_at_random_states(name, laws, actor):
    """``Controller.rates`` (vectorized over the points, G_sigma Wa from sigma' g u) equals
    ``benchmarks/naive.py`` (every term recomputed point by point) at random states, weights,
    estimates and gains, with a filled history stack, for every law variant."""
    sets = [f'controller.laws="{laws}"', f'controller.actor="{actor}"']
    sets.append("gains.eta_a2=0" if actor == "reduced" else "gains.eta_a2=0.1")
    scn = scenario.load(SCENARIOS / f"{name}.toml", sets)
    fast, z0 = controllers.build(scn)
    slow, _ = controllers.build(scn, _naive())
    rng = np.random.default_rng(3)
    n, p, L = scn.model.n, scn.model.p, scn.model.L
    for _ in range(8):                                   # the same samples in both stacks
        Yc, dc = rng.normal(size=(n, p)), rng.normal(size=n)
        fast.history.offer(Yc, dc)
        slow.history.offer(Yc, dc)
    lay = fast.layout
    for _ in range(5):
        x = rng.uniform(-1.5, 1.5, n)
        z = z0.copy()
        z[lay.x_hat] = x + 0.1 * rng.normal(size=n)
        z[lay.theta] = rng.normal(size=p)
        z[lay.Wc] = rng.normal(size=L)
        z[lay.Wa] = rng.normal(size=L)
        S = rng.normal(size=(L, L))
        z[lay.Gamma] = (0.5 * (S @ S.T) / np.linalg.norm(S @ S.T, 2) + 0.05 * np.eye(L)).ravel()
        zd_fast, u_fast, _ = fast.rates(x, z)
        zd_slow, u_slow, _ = slow.rates(x, z)
        scale = np.maximum(np.abs(zd_slow), 1.0)
        assert np.max(np.abs(zd_fast - zd_slow) / scale) < 1e-10, (name, laws, actor)
        assert np.allclose(u_fast, u_slow, rtol=1e-12, atol=1e-12)


def _linear_problem():
    A = np.array([[-1.0, 2.0, 0.0], [-2.0, -1.0, 0.0], [0.0, 0.0, -3.0]])
    return A, np.array([1.0, 0.5, -2.0])


@pytest.mark.parametrize("name", [k for k, c in integrators.INTEGRATORS.items() if not c.adaptive])
def test_fixed_step_integrators_have_their_declared_order(name):
    """Global error at T = 1 on ``y' = A y`` against ``expm(A) y0``, halving dt three times:
    the observed order ``log2(e(dt)/e(dt/2))`` is the declared one (within 0.15)."""
    A, y0 = _linear_problem()
    exact = scipy.linalg.expm(A) @ y0
    integ = integrators.make(name)
    stiff = integrators.Stiff(slice(2, 3), A[2:, 2:]) if integ.needs_jacobian else None
    errors = []
    for dt in (0.02, 0.01, 0.005, 0.0025):
        y = y0.copy()
        for k in range(int(round(1 / dt))):
            y = integ.step(lambda t, v: A @ v, k * dt, y, dt, A @ y, stiff)
        errors.append(np.linalg.norm(y - exact))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(orders - integ.order) < 0.15), (name, orders)


@pytest.mark.parametrize("name", [k for k, c in integrators.INTEGRATORS.items() if c.adaptive])
def test_adaptive_integrators_meet_their_tolerance(name):
    A, y0 = _linear_problem()
    exact = scipy.linalg.expm(A) @ y0
    integ = integrators.make(name, rtol=1e-9, atol=1e-12)
    y = y0.copy()
    for k in range(10):
        y = integ.step(lambda t, v: A @ v, k * 0.1, y, 0.1, A @ y)
    assert np.linalg.norm(y - exact) < 1e-7


def test_every_integrator_declares_what_it_is_and_the_schema_takes_exactly_these():
    from typing import get_args

    from cladp_verify.schema import PlantConfig
    assert set(get_args(PlantConfig.model_fields["integrator"].annotation)) == set(integrators.NAMES)
    for name, c in integrators.INTEGRATORS.items():
        assert c.name == name and isinstance(c.order, int) and isinstance(c.explicit, bool)
    assert integrators.Imex.explicit_in("Wa") and not integrators.Imex.explicit_in("theta")
    assert not integrators.Radau.explicit_in("Wa") and integrators.Euler.explicit_in("theta")


def test_results_load_back_as_the_same_typed_records(tmp_path):
    """What ``Results.save`` writes, ``results.load`` returns as the same types and values."""
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ["duration=1.5"])
    res = pipeline.run(scn)
    pipeline.save(res, tmp_path / "r")
    back = results.load(tmp_path / "r")
    assert isinstance(back, results.Results) and isinstance(back.final, results.Final)
    assert isinstance(back.gates[0], results.GateResult) and isinstance(back.verification, results.Verification)
    assert isinstance(back.final.history_stack, results.HistoryStackSummary)
    assert back.as_dict() == res.as_dict()
    assert np.array_equal(back.final.critic_weights, res.final.critic_weights)
    for key, arr in res.series.items():
        assert np.array_equal(back.series[key], arr, equal_nan=True)
    assert set(back.maps) == set(res.maps)
    pipeline.save(res, tmp_path / "c", fmt="csv")          # the other series format reads back too
    csv_back = results.load(tmp_path / "c")
    assert not (tmp_path / "c" / "timeseries.npz").exists()
    assert np.allclose(csv_back.series["Wc"], res.series["Wc"]) and csv_back.series["t"].ndim == 1


@pytest.mark.slow
def test_a_sweep_run_judges_every_gate_as_a_plain_run(tmp_path):
    """The robot's gates include the optimal-control gap: a sweep's run goes through the same
    pipeline as ``run``, so each gate has the same verdict (it used to fail in every sweep)."""
    from cladp_verify import sweep
    path = SCENARIOS / "two_link_robot.toml"
    sets = ["duration=20", "optimal_control.horizon=5",
            "optimal_control.initial_states=[[1, 1, 0, 0], [0.5, -0.5, 0, 0]]"]
    plain = pipeline.run(scenario.load(path, sets))
    assert any(g.kind == "optimality_gap" for g in plain.gates)
    _, out, summary = sweep.run(str(path), sets, [], runs=1, seed=0, out=tmp_path / "sw", workers=1,
                                progress=False)
    (row,) = sweep.read_rows(out / "runs.csv")
    assert row["gates"] == {g.name: g.passed for g in plain.gates}
    assert row["passed"] == plain.passed


def test_scenario_reference_in_the_docs_is_generated_from_the_schema():
    from cladp_verify.schema import reference_markdown
    page = (ROOT / "docs" / "scenario-reference.md").read_text()
    assert page == reference_markdown(), "regenerate with: python -m cladp_verify.schema > docs/scenario-reference.md"


# The equation labels of the paper (its \label{eq:...}), copied from the LaTeX source.
PAPER_EQUATIONS = (
    "eq:Gammabound eq:HJB eq:Lipschitz eq:PEFreeCond eq:RankCond eq:RegBound eq:ThetaHatDotAlt eq:ThetaUpdate "
    "eq:V*NN eq:V*def eq:V0bound eq:V0dot1 eq:V0dot2 eq:V0dot3 eq:V0 eq:VLBound eq:VLdot eq:VL eq:Vu "
    "eq:actorupdate eq:cbar eq:conditions1 eq:conditions2 eq:criticupdate eq:delta1 eq:delta2 eq:delta3 eq:delta4 "
    "eq:deltai1 eq:deltai2 eq:dynamics eq:observer eq:u*NN eq:u*def eq:xtildedot").split()


def test_architecture_names_one_module_for_every_equation_of_the_paper():
    """docs/architecture.md has a row per equation label naming one module of the package,
    and every label the code cites is in that module's source or another's docstring."""
    page = (ROOT / "docs" / "architecture.md").read_text()
    rows = dict(re.findall(r"^\| `(eq:[^`]+)` \| `cladp_verify\.([a-z_.]+)` \|", page, flags=re.M))
    assert sorted(rows) == sorted(PAPER_EQUATIONS)
    for label, module in rows.items():
        assert (ROOT / "cladp_verify" / (module.replace(".", "/") + ".py")).is_file(), (label, module)
    cited = set(re.findall(r"eq:[A-Za-z0-9*]+", "".join(
        p.read_text() for p in (ROOT / "cladp_verify").rglob("*.py"))))
    assert cited <= set(PAPER_EQUATIONS), cited - set(PAPER_EQUATIONS)
    for label in cited:
        src = (ROOT / "cladp_verify" / (rows[label].replace(".", "/") + ".py")).read_text()
        assert label in src, f"{label}: docs name cladp_verify.{rows[label]}, which does not cite it"


def test_version_is_written_once():
    import cladp_verify
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in pyproject and "version =" not in pyproject.split("[tool.setuptools.dynamic]")[0]
    assert re.fullmatch(r"\d+\.\d+\.\d+", cladp_verify.__version__)
    import importlib.metadata
    assert importlib.metadata.version("cladp-verify") == cladp_verify.__version__


def test_every_file_the_package_reads_at_run_time_is_in_its_package_data():
    """CI installs the package editable, where every file is found; a wheel holds only what
    `[tool.setuptools.package-data]` names. Every template (the report's, the FMUs', the
    kernel's C file) must match one of its patterns."""
    import fnmatch
    import tomllib
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for package, folder in (("cladp_verify", ROOT / "cladp_verify" / "templates"),
                            ("cladp_verify.fmu", ROOT / "cladp_verify" / "fmu" / "templates")):
        base = ROOT / Path(*package.split("."))
        for f in folder.iterdir():
            rel = f.relative_to(base).as_posix()
            assert any(fnmatch.fnmatch(rel, pat) for pat in data[package]), f"{rel} is not in package-data of {package}"
