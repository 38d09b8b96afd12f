"""Bad scenarios, faulty FMUs, divergence, crashes, atomic writes, determinism
(issue: robustness and security)."""
from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from foreign import edit_model_description, rewrite
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shipped import FMUS, SCENARIOS

from cladp_verify import scenario
from cladp_verify.cli import main
from cladp_verify.errors import InputError
from cladp_verify.expressions import parse
from cladp_verify.fmu import build

BASE = (SCENARIOS / "paper_two_state.toml").read_text().replace(
    'fmu = "../fmus/two_state.fmu"', f'fmu = "{FMUS / "two_state.fmu"}"')


def sub(old: str, new: str):
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new, 1)
    return edit


# (id, edit of the flagship scenario text, --set overrides, expected key in the message, expected words)
CORPUS = [
    ("toml-syntax", sub("duration = 10.0", "duration = = 10.0"), [], None, "TOML syntax error"),
    ("toml-unclosed", sub('basis = ["x1^2", "x1*x2", "x2^2"]', 'basis = ["x1^2", "x1*x2"'), [], None, "TOML syntax error"),
    ("unknown-top-key", sub("duration = 10.0", "duration = 10.0\ndurationn = 3"), [], "durationn", "did you mean 'duration'"),
    ("unknown-gain", sub("eta_c2 = 0.5", "eta_c22 = 0.5"), [], "gains.eta_c22", "did you mean 'eta_c2'"),
    ("unknown-table", sub("[history]", "[histroy]"), [], "histroy", "did you mean 'history'"),
    ("missing-duration", sub("duration = 10.0\n", ""), [], "duration", "required key is missing"),
    ("missing-gains", sub("eta_a1 = 10.0\n", ""), [], "gains.eta_a1", "required key is missing"),
    ("wrong-type", sub("duration = 10.0", 'duration = "ten"'), [], "duration", "number"),
    ("wrong-type-list", sub("x0 = [-1.0, -1.0]", 'x0 = "origin"'), [], "plant.x0", "list"),
    ("Y-rows", sub('Y = [["x1", "x2", 0, 0],\n     [0, 0, "x1", "x2*(1 - c^2)"]]', 'Y = [["x1", "x2", 0, 0]]'), [], "system.Y", "2x4"),
    ("Y-cols", sub('[0, 0, "x1", "x2*(1 - c^2)"]]', '[0, 0, "x1"]]'), [], "system.Y", "2x4"),
    ("g-shape", sub('g = [[0], ["c"]]', 'g = [[0, 1], ["c", 0]]'), [], "system.g", "2x1"),
    ("Q-shape", sub("Q = [[1, 0], [0, 1]]", "Q = [[1]]"), [], "system.Q", "2x2"),
    ("Q-not-symmetric", sub("Q = [[1, 0], [0, 1]]", "Q = [[1, 0.5], [0, 1]]"), [], "system.Q", "symmetric"),
    ("R-not-pd", sub("R = [[1]]", "R = [[-1]]"), [], "system.R", "positive definite"),
    ("Wc-length", sub("Wc = [1, 1, 1]", "Wc = [1, 1]"), [], "initial.Wc", "3 values"),
    ("theta-length", sub("theta = [1, 1, 1, 1]", "theta = [1, 1]"), [], "initial.theta", "4 values"),
    ("x0-length", sub("x0 = [-1.0, -1.0]", "x0 = [-1.0]"), [], "plant.x0", "2 values"),
    ("Gamma0-shape", sub("Gamma0 = 100.0", "Gamma0 = [[1, 0], [0, 1]]"), [], "gains.Gamma0", "3x3"),
    ("negative-gain", sub("eta_c1 = 0.1", "eta_c1 = -0.1"), [], "gains.eta_c1", "greater than 0"),
    ("zero-eta_a2-full-actor", sub("eta_a2 = 0.1", "eta_a2 = 0.0"), [], "gains.eta_a2", "positive"),
    ("Gamma0-above-bar", sub("Gamma_bar = 1e5", "Gamma_bar = 10"), [], "gains.Gamma0", "Gamma_bar"),
    ("unknown-symbol", sub('"x2*(1 - c^2)"', '"x3*(1 - c^2)"'), [], "system.Y.1.3", "unknown symbol 'x3'"),
    ("unknown-function", sub('c = "cos(2*x1) + 2"', 'c = "coss(2*x1) + 2"'), [], "system.definitions.c", "did you mean 'cos'"),
    ("expression-syntax", sub('"x1*x2"', '"x1*"'), [], "system.basis.1", "syntax error"),
    ("expression-import", sub('"x1*x2"', '"__import__(\'os\').system(\'touch /tmp/pwned\')"'), [], "system.basis.1", "only calls of plain function names"),
    ("expression-attribute", sub('"x1*x2"', '"x1.real"'), [], "system.basis.1", "Attribute is not allowed"),
    ("expression-lambda", sub('"x1*x2"', '"(lambda: 1)()"'), [], "system.basis.1", "only calls of plain function names"),
    ("expression-comprehension", sub('"x1*x2"', '"[x for x in x1]"'), [], "system.basis.1", "not allowed"),
    ("expression-too-long", sub('"x1*x2"', '"' + "+".join(["x1"] * 1200) + '"'), [], "system.basis.1", "longer than"),
    ("expression-too-deep", sub('"x1*x2"', '"' + "sin(" * 60 + "x1" + ")" * 60 + '"'), [], "system.basis.1", "nesting"),
    ("expression-huge-power", sub('"x1*x2"', '"x1*2^2^2^2^2^2"'), [], "system.basis.1", "exponent"),
    ("missing-fmu", sub(str(FMUS / "two_state.fmu"), str(FMUS / "nope.fmu")), [], "plant.fmu", "FMU not found"),
    ("fmu-lacks-variable", sub("x0 = [-1.0, -1.0]", 'x0 = [-1.0, -1.0]\nvariables = { x1 = "x9" }'), [], "plant.variables.x1", "no variable 'x9'"),
    ("fmu-lacks-parameter", sub("x0 = [-1.0, -1.0]", "x0 = [-1.0, -1.0]\nparameters = { theta9 = 1.0 }"), [], "plant.parameters.theta9", "no variable 'theta9' (did you mean"),
    ("set-unknown-key", None, ["gains.eta_c3=1"], "gains.eta_c3", "unknown key"),
    ("set-no-equals", None, ["gains.eta_c2"], "--set", "KEY=VALUE"),
    ("set-bad-value", None, ["duration=-1"], "duration", "greater than 0"),
    ("exact-needs-ME", sub('laws = "paper"', 'laws = "paper"\nderivatives = "exact"').__call__ if False else
     sub('derivatives = "savitzky-golay"', 'derivatives = "exact"'), ['plant.kind="CS"'], "controller.derivatives", "Model Exchange"),
    ("extrapolation-missing-key", sub("per_axis = 5\n", ""), [], "extrapolation.per_axis", "needs per_axis"),
    ("analytic-needs-value", sub('value = "0.5*x1^2 + x2^2"\n', ""), [], "reference.value", "needs reference.value"),
    ("gate-needs-tol", sub("kind = \"critic_weights\"\ntol = 0.02", "kind = \"critic_weights\""), [], "gates.0.tol", "needs tol"),
    ("gate-unknown-kind", sub('kind = "critic_weights"', 'kind = "critic"'), [], "gates.0.kind", "critic_weights"),
]


@pytest.mark.parametrize("case", CORPUS, ids=[c[0] for c in CORPUS])
def test_bad_scenario_corpus(case, tmp_path, capsys):
    name, edit, sets, key, words = case
    path = tmp_path / "scenario.toml"
    path.write_text(edit(BASE) if edit else BASE)
    args = ["run", str(path), "--out", str(tmp_path / "out")]
    for s in sets:
        args += ["--set", s]
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("cladp-verify: error: ")
    assert str(path) in err
    if key:
        assert f"[{key}]" in err, err
    assert words in err, err
    assert not (tmp_path / "out").exists()          # nothing ran, nothing written
    assert not Path("/tmp/pwned").exists()


def test_toml_errors_give_the_line(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace("eta_c2 = 0.5", "eta_c22 = 0.5"))
    main(["run", str(path)])
    line = next(i + 1 for i, l in enumerate(BASE.splitlines()) if l.startswith("eta_c2 "))
    assert f"s.toml:{line} [gains.eta_c22]" in capsys.readouterr().err


@pytest.mark.parametrize("edit, words", [
    (sub('basis = ["x1^2", "x1*x2", "x2^2"]', 'basis = ["x1^2", "x1*x2", "x2^2", "x1"]'), "nonzero gradient at the origin"),
    (sub("per_axis = 5", "per_axis = 1"), "fewer points than basis terms"),
])
def test_assumption_violations_are_warnings(edit, words, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(edit(BASE).replace("Wc = [1, 1, 1]", "Wc = [1, 1, 1, 0]").replace("Wa = [1, 1, 1]", "Wa = [1, 1, 1, 0]")
                    if "x1\"]" in edit(BASE) else edit(BASE))
    scn = scenario.load(path)
    assert any(words in w for w in scn.warnings), scn.warnings


def test_expression_parser_runs_nothing(tmp_path):
    marker = tmp_path / "ran"
    for text in (f"__import__('os').system('touch {marker}')", "().__class__.__bases__[0]",
                 "open('/etc/passwd')", "exec('1')", "globals()", "x1 if x1 else x1", "x1 @ x1", "x1 < 2"):
        with pytest.raises(InputError):
            parse(text, {"x1": __import__("sympy").Symbol("x1")}, "f.toml", "k")
    assert not marker.exists()


# ---- property-based: random and mutated scenarios ----------------------------

_DATA = tomllib.loads(BASE)
_values = st.recursive(st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True)
                       | st.text(max_size=20), lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=3),
                       max_leaves=8)


def _paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


_ALL_PATHS = list(_paths(_DATA))


@st.composite
def mutated(draw):
    import copy
    data = copy.deepcopy(_DATA)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(_ALL_PATHS))
        node = data
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
            if not isinstance(node, dict):
                break
        if not isinstance(node, dict):
            continue
        action = draw(st.sampled_from(["delete", "replace", "add"]))
        if action == "delete":
            node.pop(path[-1], None)
        elif action == "replace":
            node[path[-1]] = draw(_values)
        else:
            node[draw(st.text(min_size=1, max_size=8))] = draw(_values)
    return data


def _loads_or_input_error(text: str, tmp: Path):
    path = tmp / "m.toml"
    path.write_text(text)
    try:
        assert isinstance(scenario.load(path), scenario.Scenario)
    except InputError:
        pass


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=mutated())
def test_loader_on_mutated_scenarios_only_returns_or_raises_input_error(data, tmp_path):
    try:
        text = tomli_w.dumps(_strip_none(data))
    except (TypeError, ValueError):
        return
    _loads_or_input_error(text, tmp_path)


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pos=st.integers(0, len(BASE) - 1), junk=st.text(max_size=6), cut=st.booleans())
def test_loader_on_corrupted_text_only_returns_or_raises_input_error(pos, junk, cut, tmp_path):
    text = BASE[:pos] + ("" if cut else junk) + BASE[pos + (len(junk) if cut else 0):]
    _loads_or_input_error(text, tmp_path)


def _strip_none(v):
    if isinstance(v, dict):
        return {k: _strip_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list):
        return [_strip_none(x) for x in v if x is not None]
    return v


# ---- faulty FMUs ---------------------------------------------------------------

def _with_fmu(tmp_path, fmu: Path) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(str(FMUS / "two_state.fmu"), str(fmu)))
    return path


@pytest.mark.parametrize("fault, words", [
    ("corrupt", "not a valid FMU archive"),
    ("truncated", "not a valid FMU archive"),
    ("no-model-description", "no modelDescription.xml"),
    ("fmi-1.0", "FMI version 1.0 is not supported"),
    ("invalid-xml", "invalid model description"),
    ("no-binary-no-sources", "neither a binary for this platform nor C sources"),
])
def test_faulty_fmus_are_clear_input_errors(fault, words, tmp_path, capsys):
    src = FMUS / "two_state.fmu"
    bad = tmp_path / "bad.fmu"
    if fault == "corrupt":
        bad.write_bytes(b"PK\x03\x04 this is not a zip" * 10)
    elif fault == "truncated":
        bad.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    elif fault == "no-model-description":
        rewrite(src, bad, lambda n, d: None if n == "modelDescription.xml" else d)
    elif fault == "fmi-1.0":
        edit_model_description(src, bad, b'fmiVersion="2.0"', b'fmiVersion="1.0"')
    elif fault == "invalid-xml":
        edit_model_description(src, bad, b'valueReference="1"', b'valueReference="x"')
    else:
        rewrite(src, bad, lambda n, d: None if n.startswith("sources/") else d.replace(b"<SourceFiles><File name=\"fmi2.c\"/><File name=\"model.c\"/></SourceFiles>", b""))
    scenario_file = _with_fmu(tmp_path, bad)
    before = set(os.listdir(tmp_path))
    code = main(["run", str(scenario_file), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and words in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 or fault == "no-binary-no-sources"
    assert set(os.listdir(tmp_path)) - before == set()


def test_zip_slip_archive_is_refused_and_writes_nothing_outside(tmp_path):
    src = FMUS / "two_state.fmu"
    bad = tmp_path / "inner" / "slip.fmu"
    bad.parent.mkdir()
    rewrite(src, bad, add={"../../escaped.txt": "gotcha"})
    with pytest.raises(InputError, match="outside the extraction folder"):
        build.prepare(bad)
    assert not list(tmp_path.rglob("escaped.txt"))
    assert not list(build.cache_root().parent.rglob("escaped.txt"))


def test_fmu_error_status_mid_run_is_recorded_and_reported(nan_after_fmu, tmp_path):
    for kind in ("ME", "CS"):
        out = tmp_path / f"out-{kind}"
        code = main(["run", str(_with_fmu(tmp_path, nan_after_fmu)), "--set", f'plant.kind="{kind}"', "--set",
                     'reference.source="weights"', "--set", "reference.weights=[0.5, 0, 1]", "--out", str(out)])
        res = json.loads((out / "results.json").read_text())
        assert code == 1 and res["status"] == "failed" and res["failure"]["reason"] == "fmu_error"
        assert 0.29 <= res["failure"]["time"] <= 0.31, res["failure"]
        assert res["failure"]["call"] in ("fmi2GetReal", "fmi2GetDerivatives", "fmi2DoStep")
        assert len(res["failure"]["last_good_state"]) == 2
        assert (out / "report.html").exists() and "nan_after.fmu" in (out / "report.html").read_text()


@pytest.mark.slow
def test_native_crash_is_contained_with_isolate(make_fmu, tmp_path, capsys):
    fmu = make_fmu("two_state", "crasher", """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    dx[0] = x[1]; dx[1] = -x[0] + u[0];
    if (t > 0.2) abort();
    return 0;
}""")
    out = tmp_path / "out"
    code = main(["run", str(_with_fmu(tmp_path, fmu)), "--isolate", "--set", 'reference.source="weights"',
                 "--set", "reference.weights=[0.5, 0, 1]", "--out", str(out)])
    res = json.loads((out / "results.json").read_text())
    assert code == 1 and res["status"] == "failed" and res["failure"]["reason"] == "crash"
    assert "signal" in res["failure"]["message"]
    assert (out / "report.html").exists()
    assert "FAILED" in capsys.readouterr().out


@pytest.mark.parametrize("sets, quantity", [
    (["initial.Wa=[1, 1, -5]", "initial.Wc=[1, 1, -5]", "plant.divergence_limit=50"], "theta"),
    (["plant.divergence_limit=1.2"], "state"),
    (["initial.Wc=[50, 0, 1]", "controller.divergence_limit=40"], "Wc"),
])
def test_divergence_names_the_quantity_and_fails_the_gates(sets, quantity, tmp_path):
    out = tmp_path / "out"
    args = ["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out), "--set", "duration=3"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 1
    res = json.loads((out / "results.json").read_text())
    f = res["failure"]
    assert f["reason"] == "diverged" and f["quantity"] == quantity and "t = " in f["message"]
    assert all(not g["passed"] for g in res["gates"]) and res["gates"][0]["kind"] == "completed"


def test_writes_are_atomic(tmp_path, monkeypatch):
    """A failure while writing leaves the previous file intact and no temporary behind."""
    from cladp_verify import results as results_mod
    target = tmp_path / "results.json"
    target.write_text('{"old": true}')
    with pytest.raises(RuntimeError):
        with results_mod.atomic_path(target) as tmp:
            tmp.write_text('{"half": ')
            raise RuntimeError("killed")
    assert target.read_text() == '{"old": true}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]
    results_mod.write_text(target, "{}")
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask      # an ordinary file, not mkstemp's 0600


@pytest.mark.slow
def test_same_scenario_gives_identical_results(tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=1.5", "--set",
                     'extrapolation.kind="box"', "--set", "extrapolation.count=30", "--out", str(out)]) == 0
        res = json.loads((out / "results.json").read_text())
        res.pop("wall_time")
        assert len(res["settings"].pop("run_id")) == 32        # an identifier of the run, not a result
        outs.append(res)
        np.load(out / "timeseries.npz")
    assert outs[0] == outs[1]
    a, b = (dict(np.load(tmp_path / f"r{k}" / "timeseries.npz")) for k in range(2))
    assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
