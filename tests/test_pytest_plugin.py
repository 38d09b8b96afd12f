"""The pytest plugin (``cladp_verify/pytest_plugin.py``, entry point ``pytest11``): scenario
files collected as test files, run once each, the run and every gate a test item; checked
with pytester on a short copy of a shipped scenario, against the gates of the same run made
through the Python API."""
from __future__ import annotations

import importlib.metadata as md
import re
import tomllib
import xml.etree.ElementTree as ET

import pytest
from shipped import FMUS, ROOT, SCENARIOS

import cladp_verify as cv
from cladp_verify import results
from cladp_verify.pytest_plugin import is_scenario

pytest_plugins = ["pytester"]

SOURCE = SCENARIOS / "first_order_conditions.toml"
SHORT = ["--cladp-set", "duration=0.2"]         # critic_weights and parameters fail, the rank gates cannot be judged


def _loaded() -> list[str]:
    """``-p`` for the plugin unless the installed distribution's entry point loads it already."""
    names = {e.value for e in md.entry_points(group="pytest11")}
    return [] if "cladp_verify.pytest_plugin" in names else ["-p", "cladp_verify.pytest_plugin"]


TEXT = SOURCE.read_text().replace('fmu = "../fmus/first_order.fmu"', f'fmu = "{FMUS / "first_order.fmu"}"')
FAILING = ["duration=1", "initial.Wa=[-50]"]      # the actor far off: the run diverges


@pytest.fixture(scope="module")
def api_runs(tmp_path_factory):
    """The runs the items are compared with, made through the Python API. Module-scoped, so that they
    (and the modules they import, fmpy's FMI classes among them) come before pytester's per-test
    snapshot of ``sys.modules``, which would drop modules first imported inside a test."""
    path = tmp_path_factory.mktemp("api") / "first_order.toml"
    path.write_text(TEXT)
    return {"short": cv.run(cv.load(path, ["duration=0.2"])), "failed": cv.run(cv.load(path, FAILING))}


@pytest.fixture
def scenarios(api_runs, pytester):
    """A folder with the scenario (its FMU by absolute path), a TOML file that is no scenario, and a
    conftest that counts the runs."""
    pytester.makefile(".toml", first_order=TEXT, settings='[tool.other]\nvalue = 1\n')
    pytester.makeconftest('''
import cladp_verify.pipeline as pipeline
RUNS = []
_run = pipeline.run
def counted(scn, **kw):
    RUNS.append(scn.name)
    return _run(scn, **kw)
pipeline.run = counted
def pytest_sessionfinish(session):
    open("runs.txt", "w").write(str(len(RUNS)))
''')
    return pytester


def _run(pytester, *args):
    return pytester.runpytest_subprocess(*_loaded(), "-p", "no:cacheprovider", *args)


def test_each_gate_is_an_item_run_once_per_file_with_value_and_limit_in_the_failure(scenarios, api_runs):
    result = _run(scenarios, *SHORT, "-rA")
    expected = api_runs["short"]
    gates = {g.name: g for g in expected.gates}
    assert {"critic_weights", "parameters"} <= {n for n, g in gates.items() if g.evaluated and not g.passed}
    result.assert_outcomes(passed=1, failed=2, skipped=3)                 # run; 2 failed; 2 ranks, decay rate
    out = result.stdout.str()
    for name in ("critic_weights", "parameters"):
        g = gates[name]
        assert f"{name}: value {g.value:.6g}, limit <= {g.limit:.6g} ({g.detail})" in out, name
    assert "Traceback" not in out and "pytest_plugin.py" not in out.split("short test summary")[0].split("FAILURES")[1]
    assert (scenarios.path / "runs.txt").read_text() == "1"               # one run for the file's six items
    assert "settings.toml" not in out                                   # a TOML file that is no scenario


def test_k_x_and_junitxml(scenarios):
    result = _run(scenarios, *SHORT, "-k", "parameters or run")
    result.assert_outcomes(passed=1, failed=1, deselected=4)
    result = _run(scenarios, *SHORT, "-x")
    result.assert_outcomes(passed=1, failed=1)                          # stopped at critic_weights
    junit = scenarios.path / "gates.xml"
    result = _run(scenarios, *SHORT, f"--junitxml={junit}", "-m", "cladp_verify")
    result.assert_outcomes(passed=1, failed=2, skipped=3)
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    assert set(cases) == {"run", "critic_weights", "parameters", "history_rank", "extrapolation_rank", "decay_rate"}
    assert all(c.get("classname") == "first_order.toml" for c in cases.values())
    message = cases["critic_weights"].find("failure").get("message")
    assert re.fullmatch(r"critic_weights: value [0-9.e+-]+, limit <= 0\.02 \(.+\)", message), message
    assert float(message.split("value ")[1].split(",")[0]) > 0.02
    assert cases["history_rank"].find("skipped") is not None and cases["run"].find("failure") is None


def test_a_passing_run_passes_every_item_and_is_saved_with_cladp_out(scenarios):
    out = scenarios.path / "saved"
    result = _run(scenarios, "--cladp-set", "duration=1", f"--cladp-out={out}")
    result.assert_outcomes(passed=5, skipped=1)                         # decay_rate: no verification in 1 s
    saved = results.load(out / "first_order_conditions")
    assert saved.passed is False and saved.settings.duration == 1.0      # decay_rate not evaluated: no pass
    assert [g.name for g in saved.gates if g.evaluated and not g.passed] == []
    assert (out / "first_order_conditions" / "report.html").is_file()


def test_a_run_that_fails_fails_its_run_item_and_skips_its_gates(scenarios, api_runs):
    """A diverging run (the actor's weights far off): the ``run`` item fails with the reason, as the
    results record it; the gates could not be judged and are skipped, as gate's JUnit has them."""
    expected = api_runs["failed"]
    assert expected.status == "failed" and expected.failure.reason == "diverged", expected.failure
    result = _run(scenarios, *[a for o in FAILING for a in ("--cladp-set", o)])
    result.assert_outcomes(failed=1, skipped=5)
    assert f"the run did not complete (diverged): {expected.failure.message}" in result.stdout.str()


def test_a_scenario_that_does_not_load_is_a_collection_error_with_its_one_line(scenarios):
    text = (scenarios.path / "first_order.toml").read_text().replace("dt = 0.001", 'dt = "fast"')
    (scenarios.path / "first_order.toml").write_text(text)
    result = _run(scenarios)
    result.assert_outcomes(errors=1)
    out = result.stdout.str()
    line = next(ln for ln in out.splitlines() if "first_order.toml:" in ln and "[dt]" in ln)
    assert line.startswith(str(scenarios.path / "first_order.toml") + ":") and "Traceback" not in out
    assert "ERROR collecting first_order.toml" in out


def test_the_projects_own_suite_collects_no_scenario():
    """``python -m pytest`` here collects tests/ only (testpaths), and no TOML file there is a scenario;
    every shipped scenario is one, and the plugin is declared as the entry point."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["tool"]["pytest"]["ini_options"]["testpaths"] == ["tests"]
    assert project["project"]["entry-points"]["pytest11"] == {"cladp_verify": "cladp_verify.pytest_plugin"}
    assert [p for p in (ROOT / "tests").rglob("*.toml") if is_scenario(p)] == []
    assert all(is_scenario(p) for p in SCENARIOS.glob("*.toml")) and not is_scenario(ROOT / "pyproject.toml")
