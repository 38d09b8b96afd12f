"""The layers of docs/architecture.md, kept by the code's own import statements (issue 24:
layering that a test keeps): no import runs back up, in-function and TYPE_CHECKING ones
included; the import-linter contract states the same layers; the picture in the docs is the
one the code gives now; loading a scenario and reading results load nothing about runs."""
from __future__ import annotations

import subprocess
import sys
import tomllib

import layers
from shipped import ROOT, SCENARIOS


def test_no_import_runs_back_up():
    bad = layers.upward_imports()
    rank = layers.layer_of()
    assert not bad, "imports into a layer above:\n" + "\n".join(
        f"  cladp_verify/{i.source} (layer {layers.LAYERS[rank[i.source]][0]}) line {i.line} imports {i.target} "
        f"(layer {layers.LAYERS[rank[i.target]][0]})" + (" inside a function" if i.local else "") for i in bad)


def test_every_module_is_in_exactly_one_layer():
    named = [m for _, mods in layers.LAYERS for m in mods]
    assert len(named) == len(set(named))
    assert layers.unplaced() == []
    have = {layers.module_of(p) for p in layers.PACKAGE.rglob("*.py")}
    assert set(named) - have == set(), "LAYERS names modules that do not exist"


def test_the_walker_sees_imports_inside_functions_and_under_type_checking():
    """The check would be blind without these: Results.plot imports plots inside the method,
    and verify imports Scenario only for its annotations."""
    found = {(i.source, i.target, i.local) for i in layers.imports()}
    assert ("results", "plots", True) in found
    assert ("verify", "scenario", False) in found
    assert ("fmu", "errors", False) in found                     # a subpackage's relative imports


def test_the_import_linter_contract_states_the_same_layers():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = [c for c in cfg["contracts"] if c["type"] == "layers"]
    stated = [tuple(m.strip() for m in layer.split(":")) for layer in contract["layers"]]
    ours = [tuple(m for m in mods if m != "__init__") for _, mods in reversed(layers.LAYERS)]
    assert stated == ours
    assert contract["containers"] == ["cladp_verify"] and contract["exhaustive"]


def test_the_picture_in_architecture_md_is_generated_from_the_code():
    assert layers.committed() == layers.section(), "run: python tests/layers.py"


def _loaded(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint(' '.join(m for m in sys.modules "
                          "if m.startswith('cladp_verify.')))"], capture_output=True, text=True, check=True, cwd=ROOT)
    return {m.split(".")[1] for m in out.stdout.split()}


RUNS = {"simulation", "results", "reference", "findings", "gates", "verify", "conditions", "pipeline", "report",
        "overview", "sweep", "tuning"}


def test_loading_a_scenario_loads_nothing_about_runs():
    loaded = _loaded(f"from cladp_verify import scenario\nscenario.load({str(SCENARIOS / 'first_order_conditions.toml')!r})")
    assert "scenario" in loaded and "gatekinds" in loaded
    assert not loaded & RUNS, loaded & RUNS


def test_results_as_a_record_loads_nothing_that_makes_or_judges_runs():
    loaded = _loaded("from cladp_verify import results")
    assert not loaded & {"simulation", "gates", "verify", "pipeline", "overview", "report", "plots", "scenario"}


def test_every_declared_gate_kind_has_an_evaluator():
    from cladp_verify import gatekinds, gates
    assert set(gates.EVALUATORS) == set(gatekinds.REGISTRY)


NEW_GATE_KIND = '''
REGISTRY["run_length"] = GateKind("<=", "the last recorded time of the run against the limit, s", ("tol",))
'''
NEW_GATE_EVALUATOR = '''

def _run_length(gate, res):
    t = float(res.series["t"][-1])
    return t, gate.tol, t <= gate.tol, "last recorded time"


EVALUATORS["run_length"] = _run_length
'''


def test_a_new_gate_kind_touches_gatekinds_gates_and_the_generated_reference(tmp_path):
    """What docs/architecture.md states: a copy of the package with a gate kind added to
    gatekinds.py and its evaluator to gates.py, and nothing else, validates a scenario that
    uses it, evaluates it in the pipeline and shows it in the report; the scenario reference
    generated from the schema is then the one more file that changes."""
    import shutil
    pkg = tmp_path / "cladp_verify"
    shutil.copytree(layers.PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "gatekinds.py").write_text((pkg / "gatekinds.py").read_text().replace(
        "\n\nclass GateConfig(BaseModel):", NEW_GATE_KIND + "\n\nclass GateConfig(BaseModel):"))
    (pkg / "gates.py").write_text((pkg / "gates.py").read_text() + NEW_GATE_EVALUATOR)
    text = (SCENARIOS / "first_order_conditions.toml").read_text()
    text = text.replace('fmu = "../fmus/first_order.fmu"', f"fmu = {str(ROOT / 'fmus' / 'first_order.fmu')!r}")
    scn = tmp_path / "s.toml"
    scn.write_text(text + '\n[[gates]]\nkind = "run_length"\ntol = 1.0\n')
    code = f"""
from cladp_verify import pipeline, report, scenario, schema
res = pipeline.run(scenario.load({str(scn)!r}, ["duration=0.5"]))
(g,) = [g for g in res.gates if g.kind == "run_length"]
assert g.passed and abs(g.value - 0.5) < 1e-9, g
assert "the last recorded time of the run" in report.render_report(res)
print(schema.reference_markdown() == open({str(ROOT / 'docs' / 'scenario-reference.md')!r}).read())
"""
    import os
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "False"                    # docs/scenario-reference.md is regenerated
