"""`cladp-verify init` on FMUs made by generators the toolkit did not write (qfmu,
OpenModelica 1.19, 1.20 and 1.21 exports and a PythonFMU3 FMU from the gemseo-fmu wheel,
pythonfmu): each scenario init writes either passes its gates unedited (`gate` exits 0,
judged against the LQR of the FMU's own linearization) or is refused with exit 2 in one
line, by init itself (no input, no state, no input that can be the control) or by `run`
naming each FILL IN that is left (issue 27)."""
from __future__ import annotations

import json
import re
import tomllib

import numpy as np
import pytest
from foreign import gemseo_fmu_file, pythonfmu_oscillator, qfmu_statespace

from cladp_verify import scaffold
from cladp_verify.cli import main


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("init-foreign")
    return {"qfmu": lambda: qfmu_statespace(out),
            # x1' = x1 with no input acting on it: its linearization has no LQR reference
            "qfmu_unstabilizable": lambda: qfmu_statespace(out, [[1.0, 0.0], [0.0, -1.0]], [[0.0], [1.0]],
                                                           "qfmu_unstabilizable"),
            "pythonfmu": lambda: pythonfmu_oscillator(out),
            **{n: (lambda n=n: gemseo_fmu_file(n, out)) for n in ("Mass_Damper", "MassSpringSystem",
                                                                  "MassSpringSubSystem1", "MassSpringSubSystem2",
                                                                  "add", "ramp", "FMU3Model")}}


def _one_line_refusal(code: int, err: str, *words: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("cladp-verify: error: "), err
    assert "Traceback" not in err and all(w in err for w in words), err


# (FMU, init's extra arguments, outcome, words of the refusal or the scenario)
CASES = [
    ("qfmu", [], "passes", ['source = "lqr"']),                                     # qfmu 0.2.9, linear ME
    ("MassSpringSubSystem2", [], "passes", ["k2 = 1.0", "m2 = 1.0"]),                # OM 1.21: control x1 (start 0)
    ("MassSpringSubSystem1", ["--control", "x2"], "passes", ["m1 = 1.0"]),          # OM 1.21: x2 named the control
    ("MassSpringSubSystem1", [], "init refuses", ["every input of the FMU has a nonzero start value", "x2 = 1", "--control"]),
    ("MassSpringSystem", [], "init refuses", ["every input of the FMU has a nonzero start value", "m1 = 1"]),  # all are parameters
    ("add", [], "init refuses", ["no continuous state"]),                           # OM 1.20, an algebraic block
    ("ramp", [], "init refuses", ["no input"]),                                     # OM 1.20, a source block
    ("qfmu_unstabilizable", [], "run refuses", ["reference.source (line"]),        # qfmu: x1' = x1, no input
    ("Mass_Damper", [], "run refuses", ["reference.source (line"]),                 # OM 1.19: origin off equilibrium
    ("FMU3Model", [], "run refuses", ["system.parameters (line", "system.Y (line", "reference.theta (line"]),
    ("pythonfmu", [], "run refuses", ["system.parameters (line", "system.Y (line", "reference.theta (line"]),
]


@pytest.mark.parametrize("fmu, extra, outcome, words", [
    pytest.param(*c, id=f"{c[0]}{'-' + c[1][1] if c[1] else ''}",
                 marks=[pytest.mark.slow] if c[2] == "passes" else []) for c in CASES])   # slow: a whole run
def test_init_on_a_foreign_fmu_passes_its_gates_unedited_or_is_refused_naming_what_to_fill_in(made, fmu, extra,
                                                                                            outcome, words,
                                                                                            tmp_path, capsys):
    path = tmp_path / "s.toml"
    code = main(["init", str(made[fmu]()), "-o", str(path), *extra])
    said = capsys.readouterr()
    if outcome == "init refuses":
        _one_line_refusal(code, said.err, *words)
        assert not path.exists()
        return
    assert code == 0, said.err
    text = path.read_text()
    if outcome == "passes":
        assert "run it with" in said.out and "FILL IN" not in text and all(w in text for w in words), text
        assert main(["gate", str(path), "--out-root", str(tmp_path / "reports"), "-q"]) == 0
        res = json.loads(next((tmp_path / "reports").glob("*/results.json")).read_text())
        assert res["passed"] and all(g["passed"] and g["evaluated"] for g in res["gates"]), res["gates"]
        return
    assert "still to fill in" in said.out and all(w in said.out for w in words), said.out
    why = {"qfmu_unstabilizable": "not stabilizable", "Mass_Damper": "origin is not an equilibrium"}.get(fmu)
    assert why is None or why in text, text
    out = tmp_path / "out"
    _one_line_refusal(main(["run", str(path), "--out", str(out)]), capsys.readouterr().err, str(path), "FILL IN",
                      *words)
    assert not out.exists()
    if "system.Y (line" in words:            # the placeholders unmarked: their LQR reference is refused too
        bare = tmp_path / "unmarked.toml"
        bare.write_text(re.sub(r"#\s*FILL IN.*$", "", text, flags=re.M))
        _one_line_refusal(main(["run", str(bare), "--out", str(out), "--set", "duration=0.1"]),
                          capsys.readouterr().err, "reference.source", "not stabilizable")
        assert not out.exists()


def test_the_held_inputs_are_where_init_linearized_the_plant(made, tmp_path):
    # MassSpringSubSystem2: v2' = (k2 (x1 - x2) - k3 x2) / m2 with k2 = k3 = m2 = 1 held, x1 the control
    text = scaffold.scenario_text(made["MassSpringSubSystem2"](), tmp_path / "s.toml")
    scn = tomllib.loads(text)
    assert scn["system"]["inputs"] == ["x1"] and scn["plant"]["parameters"] == {"k2": 1.0, "k3": 1.0, "m2": 1.0}
    # OpenModelica's states _D_outputAlias_v2, _D_outputAlias_x2 take their outputs' names
    assert scn["system"]["states"] == ["v2", "x2"] and scn["plant"]["variables"]["x2"] == "_D_outputAlias_x2"
    assert sorted(scn["reference"]["theta"]) == [-2.0, 1.0] and "origin is not an equilibrium" not in text


@pytest.mark.parametrize("n, points", [(1, 5), (3, 125), (4, 81), (5, 100), (12, 312)])
def test_many_states_get_a_seeded_point_set_within_the_limit_not_a_full_grid(n, points):
    from cladp_verify.schema import MAX_POINTS, ExtrapolationConfig
    p = n * (n + 1) // 2
    design = scaffold.point_design(n, p)
    cfg = ExtrapolationConfig(lower=[-1.0] * n, upper=[1.0] * n, **design)
    cfg.check(n, "extrapolation")
    assert cfg.size() == points <= MAX_POINTS and (design["kind"] == "grid") == (n <= 4)


def test_an_unstabilizable_linearization_gets_a_fill_in_on_the_reference_not_an_lqr_run_accepts():
    A = np.array([[1.0, 0.0], [0.0, -1.0]])            # the unstable mode x1 has no input
    assert "not stabilizable" in scaffold._no_lqr_reference(A, np.array([[0.0], [1.0]]))
    assert scaffold._no_lqr_reference(A, np.array([[1.0], [0.0]])) is None
