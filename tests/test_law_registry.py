"""The law registry (cladp_verify.laws): a law defined outside the package, registered by
the test package tests/lawpkg through the entry point group ``cladp_verify.laws``, runs
end to end (NumPy fallback said so, verification, gates) and its critic reaches the
flagship's known W*; bad entry points and unmet needs are refused in one line, exit 2."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from shipped import SCENARIOS

from cladp_verify import controllers, laws, pipeline, scenario, schema, simulation, verify
from cladp_verify.cli import main

LAWPKG = Path(__file__).parent / "lawpkg"
FLAGSHIP = SCENARIOS / "paper_two_state.toml"
W_STAR = np.array([0.5, 0.0, 1.0])          # V* = 0.5 x1^2 + x2^2 on the basis x1^2, x1 x2, x2^2
SPECTRAL = 'controller.algorithm="cl-spectral"'


@pytest.fixture
def lawpkg(monkeypatch):
    """tests/lawpkg on sys.path, as if the package were installed."""
    monkeypatch.syspath_prepend(str(LAWPKG))
    return LAWPKG


def _dist(tmp_path: Path, monkeypatch, entry_points: str, modules: dict[str, str] | None = None) -> None:
    """A distribution on sys.path whose entry points of cladp_verify.laws are ``entry_points``."""
    root = tmp_path / "site"
    info = root / "badlaws-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: badlaws\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[cladp_verify.laws]\n" + textwrap.dedent(entry_points))
    for name, code in (modules or {}).items():
        (root / f"{name}.py").write_text(textwrap.dedent(code))
    monkeypatch.syspath_prepend(str(root))


def test_the_schema_and_the_docs_read_the_laws_from_the_registry():
    """The built-in laws are the schema's documented choices and each has a row in the
    laws' table of the scenario reference; their implementations are Controllers."""
    page = schema.reference_markdown()
    for name, law in laws.BUILTIN.items():
        assert f'`"{name}"`' in page and f"| `{name}` |" in page
        assert issubclass(controllers.implementation(law), controllers.Controller)
    assert laws.names()[:len(laws.BUILTIN)] == tuple(laws.BUILTIN)


@pytest.mark.slow
def test_a_law_registered_by_a_package_runs_end_to_end_and_its_critic_reaches_w_star(lawpkg):
    """cl-spectral (rho = 1 + nu ||Gamma|| omega'omega) on the flagship, through the
    pipeline: no compiled kernel, so NumPy with a note; the critic within 0.02 of the known
    W*, on another path than the paper's law; verification run and every gate passed."""
    assert "cl-spectral" in laws.names()
    scn = scenario.load(FLAGSHIP, [SPECTRAL])
    res = pipeline.run(scn)
    assert res.status == "completed" and res.settings.kernel == "numpy"
    assert res.settings.algorithm == "cl-spectral"
    assert any("'cl-spectral' has no compiled kernel" in w for w in res.warnings)
    assert np.max(np.abs(res.final.critic_weights - W_STAR)) < 0.02
    assert np.max(np.abs(res.final.actor_weights - W_STAR)) < 0.02
    paper = simulation.simulate(scenario.load(FLAGSHIP))
    # really another law: both end within 1e-4 of W* (their final weights differ by 4e-6), on other paths
    assert np.max(np.abs(paper.series["Wc"] - res.series["Wc"])) > 1e-2
    assert res.verification is not None and not res.verification.skipped
    assert any("'cl-spectral'" in n for n in verify.law_notes(scn))        # conditions derived for cl only
    assert res.gates and all(g.passed for g in res.gates), [(g.kind, g.value) for g in res.gates]


def test_a_registered_law_is_built_by_its_constructor_with_the_scenarios_options(lawpkg):
    """The factory builds the package's class with the probe and the learning flag as
    constructor arguments, and its normalization is the one it declares."""
    scn = scenario.load(FLAGSHIP, [SPECTRAL, "probing.amplitudes=[0.2]", "probing.frequencies=[2.0]"])
    notes: list[str] = []
    ctrl, z = controllers.build(scn, notes=notes)
    assert type(ctrl).__name__ == "SpectralNormalization" and ctrl.probe is not None and ctrl.learning
    assert len(notes) == 1 and "no compiled kernel" in notes[0]
    x = np.array([0.3, -0.7])
    e = ctrl.evaluate(x, z, 0.4)
    Gamma = scn.Gamma0
    assert e.rho == pytest.approx(1 + scn.gains.nu * np.linalg.norm(Gamma, 2) * (e.omega @ e.omega), rel=1e-14)
    assert np.allclose(e.u - e.u_policy, ctrl.probe(0.4, 1))


@pytest.mark.parametrize("entry, modules, words", [
    ("broken = no_such_module_for_cladp:LAW\n", {}, "cannot be loaded: ModuleNotFoundError"),
    ("broken = json:dumps\n", {}, "is a function, not a cladp_verify.laws.Law"),
    ("broken = badlaw_named:LAW\n", {"badlaw_named": """
        from cladp_verify.laws import Law
        LAW = Law("other-name", "s", (), "badlaw_impl", needs=("sunshine",))
     """}, "refused: its name is 'other-name'; its controller 'badlaw_impl' is not 'module:Class'; it needs 'sunshine'"),
    ("broken = badlaw_needs:LAW\n", {"badlaw_needs": """
        from cladp_verify.laws import Law
        LAW = Law("broken", "s", (), "cladp_verify.controller:Controller", needs=("probing",))
     """}, "the law 'broken' needs a probing signal"),
    ("broken = badlaw_kernel:LAW\n", {"badlaw_kernel": """
        from cladp_verify.laws import Law
        LAW = Law("broken", "s", (), "cladp_verify.controller:Controller", kernel="cl")
     """}, "names the compiled kernel 'cl', which computes the built-in laws (cl), not its class"),
    ("broken = badlaw_class:LAW\n", {"badlaw_class": """
        from cladp_verify.laws import Law
        LAW = Law("broken", "s", (), "json:JSONDecoder")
     """}, "is not a subclass of cladp_verify.controller.Controller"),
])
def test_a_bad_law_entry_point_is_refused_in_one_line(tmp_path, monkeypatch, capsys, entry, modules, words):
    _dist(tmp_path, monkeypatch, entry, modules)
    code = main(["run", str(FLAGSHIP), "--set", 'controller.algorithm="broken"', "--set", "duration=0.01",
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "[controller.algorithm]" in err and words in err, err


def test_an_unknown_law_names_the_choices_and_a_builtin_name_cannot_be_taken(tmp_path, monkeypatch, capsys):
    _dist(tmp_path, monkeypatch, "cl = no_such_module_for_cladp:LAW\nother = no_such_module_for_cladp:LAW\n")
    assert laws.get("cl") is laws.BUILTIN["cl"] and "other" in laws.names()
    args = ["run", str(FLAGSHIP), "--set", 'controller.algorithm="pe-actor-critc"', "--out", str(tmp_path / "out")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "paper_two_state.toml [controller.algorithm]: unknown law 'pe-actor-critc' (did you mean " \
           "'pe-actor-critic'?)" in err and "'cl'" in err and "'other'" in err
