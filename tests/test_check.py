"""The independent certificate checker (``cladp-verify check``) against the prover: it
accepts what the prover certified, rebuilt from the file alone, and refuses certificates
whose claim is false or whose cover is broken."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import sympy as sp
from shipped import SCENARIOS

from cladp_verify import bounds, certificate_format, check, scenario


def _certified(chi, V, F, xs, level, r_min):
    Vdot = sum(sp.diff(V, x) * f for x, f in zip(xs, F))
    cover: list = []
    cert = bounds.certify_level(chi, bounds.LevelForms(V, Vdot, xs), level, r_min, record=cover)
    assert cert.certified
    return certificate_format.document(chi, V, F, list(xs), level, r_min, cover)


@pytest.mark.parametrize("chi", [bounds.Chi.box((-1.0, -1.0), (2.0, 2.0)), bounds.Chi.ball(2, 1.5),
                                 bounds.Chi.box((-0.1, -1.0, -1.0), (0.1, 1.0, 1.0))])
def test_checker_accepts_the_provers_certificate_and_refuses_a_false_level(chi):
    """V = |x|^2 along F = -x + (x2, -x1, ...) rotation: dV/dt = -2|x|^2. The largest true
    level is the squared distance to chi's boundary (1, 2.25, 0.01 by hand); the prover's
    certificate at 0.9 of it is accepted, the same file at 1.5 times it refused."""
    n = len(chi.lower)
    xs = sp.symbols(f"x1:{n + 1}", real=True)
    V = sum(x * x for x in xs)
    F = [-xs[i] + (xs[(i + 1) % n] if n == 2 else 0) * (1 if i == 0 else -1) for i in range(n)]
    floor = float(min(np.min(np.abs(chi.lower)), np.min(np.abs(chi.upper)))) ** 2
    doc = _certified(chi, V, F, xs, 0.9 * floor, 1e-3)
    verdict = check.check(doc)
    assert verdict.accepted, verdict
    tampered = copy.deepcopy(doc)
    tampered["level"] = certificate_format.rational(1.5 * floor)
    assert not check.check(tampered).accepted


def _flagship_document():
    from cladp_verify import reference
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    ref = reference.resolve(scn)
    model = scn.model
    W = ref.critic_weights
    V, F = certificate_format.closed_loop(model, np.linalg.inv(scn.R), W, W, ref.theta)
    chi = bounds.Chi.ball(2, 2.0)
    Vdot = (sp.Matrix([V]).jacobian(model.symbols) * sp.Matrix(F))[0]
    prog = bounds.LevelForms(V, Vdot, model.symbols)
    cover: list = []
    level = 1.9                      # V* = 0.5 x1^2 + x2^2 on the ball of radius 2: min on the sphere is 2
    assert bounds.certify_level(chi, prog, level, 0.02, record=cover).certified
    return certificate_format.document(chi, V, F, list(model.symbols), level, 0.02, cover, x0=[1.0, 1.0])


def test_checker_on_the_flagship_and_tampered_copies():
    """The flagship's optimal policy (W* = [0.5, 0, 1]) on the ball of radius 2: the
    prover's certificate at level 1.9 is accepted; raising the level beyond V* on the
    sphere (2.5 > 2), flipping F, dropping a token of the cover, or moving a split
    outside its box are each refused."""
    doc = _flagship_document()
    verdict = check.check(doc)
    assert verdict.accepted and "x0 lies in" in verdict.reason, verdict
    assert verdict.leaves == sum(1 for t in doc["cover"] if isinstance(t, str))
    cases = {"level": lambda d: d.__setitem__("level", "5/2"),
             "F": lambda d: d.__setitem__("F", [["*", ["q", "-1/1"], f] for f in d["F"]]),
             "dropped": lambda d: d["cover"].pop(len(d["cover"]) // 2),
             "split": lambda d: d["cover"].__setitem__(0, ["s", 0, "7/1"])}
    for name, edit in cases.items():
        bad = copy.deepcopy(doc)
        edit(bad)
        assert not check.check(bad).accepted, name


def test_checker_imports_nothing_of_the_prover():
    """The checker shares only the file format with the prover: its module imports no
    part of cladp_verify, nor SymPy or NumPy."""
    import ast
    from pathlib import Path
    tree = ast.parse(Path(check.__file__).read_text())
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not any(m.startswith(("cladp_verify", "sympy", "numpy", ".")) or m == "" for m in names), names


@pytest.mark.parametrize("name, sets", [("paper_two_state", []),
                                        ("mass_spring_damper_lqr", ["verification.enabled=true"])])
def test_check_command_on_a_results_folder_and_tampered_copies(tmp_path, capsys, name, sets):
    """A run with verification writes verification/region_of_attraction.json; ``cladp-verify
    check`` accepts it (exit 0), refuses a copy whose level is raised to twice the boundary's
    V_hat or whose first split is moved outside its box (exit 1), and says a file that is no
    certificate is bad input (exit 2)."""
    import json
    import shutil

    from cladp_verify.cli import main
    out = tmp_path / name
    main(["run", str(SCENARIOS / f"{name}.toml"), "--out", str(out), "-q", *[a for s in sets for a in ("--set", s)]])
    cert = json.loads((out / "results.json").read_text())["verification"]["region_of_attraction"]["certificate"]
    assert cert["certified"]
    path = out / "verification" / "region_of_attraction.json"
    doc = json.loads(path.read_text())
    assert doc["level"] == certificate_format.rational(cert["level"])
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    assert "certificate accepted" in capsys.readouterr().out
    for label, edit in (("level", lambda d: d.__setitem__("level", certificate_format.rational(50 * cert["level"]))),
                        ("box", lambda d: d["cover"].__setitem__(0, ["s", 0, "1000/1"]))):
        bad = tmp_path / f"{name}-{label}"
        shutil.copytree(out, bad)
        tampered = copy.deepcopy(doc)
        edit(tampered)
        (bad / "verification" / "region_of_attraction.json").write_text(json.dumps(tampered))
        assert main(["check", str(bad)]) == 1, label
        assert "REFUSED" in capsys.readouterr().out
    junk = tmp_path / "junk.json"
    junk.write_text('{"format": "something else"}')
    assert main(["check", str(junk)]) == 2
    assert "cladp-verify: error:" in capsys.readouterr().err


def test_values_and_jets_walk_the_tree_alike():
    """One tree with every operation, on a point box: the value equals ``evaluate``'s, and
    the Jet's gradient and Hessian enclose SymPy's derivatives (an independent oracle)."""
    from flint import arb
    x, y = sp.symbols("x y", real=True)
    tree = ["+", ["*", ["sin", ["x", 0]], ["^", ["x", 1], 3]], ["pow", ["+", ["q", "2/1"], ["x", 0]], ["x", 1]],
            ["exp", ["*", ["q", "-1/2"], ["x", 1]]], ["log", ["+", ["e"], ["x", 0]]], ["atan", ["x", 1]], ["pi"]]
    expr = (sp.sin(x) * y ** 3 + (2 + x) ** y + sp.exp(-y / 2) + sp.log(sp.E + x) + sp.atan(y) + sp.pi)
    point = {x: sp.Rational(3, 10), y: sp.Rational(7, 10)}
    box = [arb(3) / 10, arb(7) / 10]
    J = check.jet(tree, box)
    assert J.v.overlaps(check.evaluate(tree, box)) and J.v.contains(arb(str(sp.N(expr.subs(point), 30))))
    for i, a in enumerate((x, y)):
        assert J.g[i].contains(arb(str(sp.N(sp.diff(expr, a).subs(point), 30))))
        for j, b in enumerate((x, y)):
            assert J.h[i][j].contains(arb(str(sp.N(sp.diff(expr, a, b).subs(point), 30)))), (i, j)


@pytest.mark.parametrize("where, bad", [("V", 5), ("F", 5), ("F", []), ("F", ["frobnicate", ["x", 0]]),
                                         ("F", ["x", 7])])
def test_a_malformed_expression_is_a_certificate_error(where, bad):
    """A tree that is not one (a number, an empty list, an unknown operation, a variable
    that does not exist) refuses the file with a CertificateError, in V (read by value) as
    in F (read first by its Jet)."""
    doc = _flagship_document()
    if where == "V":
        doc["V"] = bad
    else:
        doc["F"] = [bad, doc["F"][1]]
    with pytest.raises(check.CertificateError):
        check.check(doc)


@pytest.mark.slow
def test_checker_re_checks_the_two_link_robots_certificate_and_refuses_tampered_copies():
    """The robot (4 states, trigonometric and rational dynamics, the paper's second example)
    under its LQR reference weights on the box chi [-1.2, 1.2]^4: the prover certifies a
    level (with a Hessian core and second-order forms), at or below V_hat's minimum on chi's
    boundary (the local minimizer the prover found; the sampled boundary gives an upper
    bound of it too), and the checker, sharing no code with it, accepts the file. Raised to
    twice the level, with one split moved outside its box, or with one box left out, the
    copy is refused."""
    from cladp_verify import reference
    scn = scenario.load(SCENARIOS / "two_link_robot.toml")
    ref = reference.resolve(scn)
    W = ref.critic_weights
    V, F = certificate_format.closed_loop(scn.model, np.linalg.inv(scn.R), W, W, ref.theta)
    xs = list(scn.model.symbols)
    chi = bounds.Chi.box([-1.2] * 4, [1.2] * 4)
    edge = bounds.boundary_minimum(chi, V, xs)
    cert = bounds.region_of_attraction(chi, V, F, xs, 10 * edge, 0.012, time_limit=120)
    assert cert.certified and cert.core is not None and 0 < cert.level < edge, cert
    rng = np.random.default_rng(3)                      # V_hat on sampled boundary points is above the level
    B = rng.uniform(-1.2, 1.2, (20000, 4))
    B[np.arange(20000), rng.integers(0, 4, 20000)] = rng.choice([-1.2, 1.2], 20000)
    v_at = sp.lambdify(xs, V, "numpy")
    assert cert.level < float(np.min(v_at(*B.T)))
    doc = certificate_format.document(chi, V, F, xs, cert.level, cert.r_min, cert.cover, core=cert.core)
    verdict = check.check(doc)
    assert verdict.accepted, verdict
    raised = copy.deepcopy(doc)
    raised["level"] = certificate_format.rational(2 * cert.level)
    assert not check.check(raised).accepted
    splits = [i for i, t in enumerate(doc["cover"]) if isinstance(t, list)]
    moved = copy.deepcopy(doc)                          # one box's split moved outside it
    moved["cover"][splits[len(splits) // 2]][2] = "3/1"
    assert not check.check(moved).accepted
    dropped = copy.deepcopy(doc)                        # one box of the cover left out
    del dropped["cover"][[i for i, t in enumerate(doc["cover"]) if t == "decreasing"][0]]
    assert not check.check(dropped).accepted


def test_a_hessian_core_is_refused_where_its_premises_fail():
    """The core's Taylor argument needs F(0) = 0 and grad V(0) = 0, and a Hessian of dV/dt
    that is negative definite on every box of the core's cover: a copy of the flagship's
    certificate whose F is shifted by a constant, whose core box is halved (the main
    cover's core leaves then lie outside it, and its own splits outside it), or whose
    first core leaf is dropped, is refused."""
    from cladp_verify import reference
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    ref = reference.resolve(scn)
    W = ref.critic_weights
    V, F = certificate_format.closed_loop(scn.model, np.linalg.inv(scn.R), W, W, ref.theta)
    chi = bounds.Chi.ball(2, 2.0)
    cert = bounds.region_of_attraction(chi, V, F, scn.model.symbols, 1.9, 0.02)
    assert cert.certified and cert.core is not None and cert.r_min == 0.0
    doc = certificate_format.document(chi, V, F, list(scn.model.symbols), cert.level, 0.0, cert.cover, core=cert.core)
    assert check.check(doc).accepted
    shifted = copy.deepcopy(doc)
    shifted["F"][0] = ["+", shifted["F"][0], ["q", "1/1000000"]]
    with pytest.raises(check.CertificateError, match="F\\(0\\)"):
        check.check(shifted)
    halved = copy.deepcopy(doc)
    for side in ("lower", "upper"):
        halved["core"][side] = [certificate_format.rational(float(cert.core.lower[0] if side == "lower" else
                                                                    cert.core.upper[0]) / 2)] * 2
    assert not check.check(halved).accepted
    dropped = copy.deepcopy(doc)
    dropped["core"]["cover"] = dropped["core"]["cover"][1:]
    assert not check.check(dropped).accepted


def test_without_a_hessian_core_the_excluded_ball_stays():
    """V = x^2, F = -x^3: dV/dt = -2 x^4 < 0 but at 0, and its Hessian -24 x^2 vanishes at
    the origin, so no box about it has a negative definite Hessian: the search keeps the
    excluded ball of radius r_min (r_min > 0, no core) and the checker accepts that claim."""
    x = sp.Symbol("x", real=True)
    chi = bounds.Chi.box([-1.0], [1.0])
    cert = bounds.region_of_attraction(chi, x * x, [-x ** 3], [x], 0.9, 0.05)
    assert cert.certified and cert.core is None and cert.r_min == 0.05, cert
    assert "not proven negative definite" in cert.reason or cert.reason == ""
    doc = certificate_format.document(chi, x * x, [-x ** 3], [x], cert.level, cert.r_min, cert.cover)
    assert "outside the ball" in doc["claim"] and check.check(doc).accepted
