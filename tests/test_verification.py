"""The verification engine against independent oracles (issue: verification engine)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from shipped import SCENARIOS

from cladp_verify import certificates, conditions, scenario
from cladp_verify.cli import main
from cladp_verify.reference import Reference


@pytest.mark.parametrize("A", [np.array([[-1.0, 2.0], [0.0, -3.0]]),
                               np.array([[-0.5, 10.0], [0.0, -0.7]]),
                               np.array([[0.0, 1.0], [-2.0, -0.4]])])
def test_lmi_decay_rate_matches_the_eigenvalue_closed_form(A):
    res = certificates.decay_rate(A, tol=1e-5)
    alpha_star = -np.max(np.linalg.eigvals(A).real)
    assert res["certified"]
    assert res["alpha"] <= alpha_star and res["alpha"] == pytest.approx(alpha_star, rel=2e-3)
    P = np.array(res["P"])
    M = A.T @ P + P @ A + 2 * res["alpha"] * P
    assert np.linalg.eigvalsh(M)[-1] < 0 and np.linalg.eigvalsh(P)[0] >= 1 - 1e-6


def test_the_decay_lmi_built_once_gives_each_matrix_its_own_rate_in_turn():
    """The parametrized decay LMI is one cvxpy problem per size, its numbers filled in per
    call: solved for matrices of sizes 2, 3 and 2 again in turn, each rate is its own
    closed-form eigenvalue bound (none is left from the matrix before)."""
    rng = np.random.default_rng(4)
    mats = [np.array([[-1.0, 2.0], [0.0, -3.0]]), np.diag([-0.2, -5.0, -1.0]) + np.triu(rng.normal(size=(3, 3)), 1),
            np.array([[0.0, 1.0], [-2.0, -0.4]]), np.array([[-4.0, 0.0], [1.0, -6.0]])]
    for A in mats:
        res = certificates.decay_rate(A, tol=1e-5)
        alpha_star = -np.max(np.linalg.eigvals(A).real)
        assert res["certified"] and res["alpha"] <= alpha_star
        assert res["alpha"] == pytest.approx(alpha_star, rel=2e-3)
    assert certificates._decay_lmi(2)[0] is certificates._decay_lmi(2)[0]
    # the reused problem does not carry its solver over from the solves before it: a matrix
    # in the problem's first solve and after others gets the same certificate to the bit
    A = np.array([[-0.3, 1.2], [-0.7, -1.1]])
    certificates._decay_lmi.cache_clear()
    first = certificates.decay_rate(A)
    certificates.decay_rate(mats[0])
    certificates.decay_rate(mats[3])
    assert certificates.decay_rate(A) == first


def test_the_gain_conditions_program_finds_the_grid_optimum_of_its_margins():
    """The parametrized program of eq:conditions1's margins (max r: a1 - b1 s, a2 - b2 / z,
    a4 - b4 / s - c4 z all >= r) against a dense log grid of (z, s), for three sets of
    coefficients solved one after the other in the one problem."""
    import cvxpy as cp
    grid = np.logspace(-4, 4, 1601)
    Z, S = np.meshgrid(grid, grid, indexing="ij")
    for co in ({"a1": 1.0, "b1": 0.3, "a2": 0.9, "b2": 0.05, "a4": 0.8, "b4": 0.02, "c4": 0.4},
               {"a1": 2.0, "b1": 4.0, "a2": 1.0, "b2": 0.5, "a4": 1.5, "b4": 0.1, "c4": 0.01},
               {"a1": 0.5, "b1": 0.01, "a2": 0.7, "b2": 2.0, "a4": 0.6, "b4": 1.0, "c4": 0.2}):
        prob, params, z1, s = conditions._margin_program()
        for k, v in co.items():
            params[k].value = v
        prob.solve(solver=cp.CLARABEL, warm_start=False)
        best = np.max(np.minimum(np.minimum(co["a1"] - co["b1"] * S, co["a2"] - co["b2"] / Z),
                                 co["a4"] - co["b4"] / S - co["c4"] * Z))
        assert prob.value == pytest.approx(best, abs=2e-3 * (1 + abs(best)))
        assert prob.value >= best - 1e-6


def test_exact_decay_proof_holds_below_the_rate_and_refuses_it_at_the_rate():
    """A = diag(-1, -2), P = I: A'P + PA + 2 alpha P = diag(2 alpha - 2, 2 alpha - 4), negative
    definite exactly for alpha < 1. At alpha = 1 a pivot is exactly 0 (refused, where a
    floating-point eigenvalue check sits on the boundary); an indefinite P is refused."""
    from fractions import Fraction

    from cladp_verify.arithmetic import positive_definite_exactly
    from cladp_verify.certificates import prove_decay
    A = [[Fraction(-1), Fraction(0)], [Fraction(0), Fraction(-2)]]
    assert prove_decay(A, np.eye(2), 0.999) and prove_decay(A, np.eye(2), float(np.nextafter(1.0, 0.0)))
    assert not prove_decay(A, np.eye(2), 1.0)
    assert not prove_decay(A, np.diag([1.0, -1.0]), 0.5)
    # a rotation-like A whose symmetric part is indefinite: P = I fails, the Lyapunov P succeeds
    B = [[Fraction(0), Fraction(1)], [Fraction(-1), Fraction(-1)]]
    assert not prove_decay(B, np.eye(2), 0.1)
    assert prove_decay(B, np.array([[1.5, 0.5], [0.5, 1.0]]), 0.1)
    assert positive_definite_exactly([[Fraction(2), Fraction(1)], [Fraction(1), Fraction(1)]])
    assert not positive_definite_exactly([[Fraction(1), Fraction(1)], [Fraction(1), Fraction(1)]])


def test_unstable_matrix_gets_no_certificate():
    res = certificates.decay_rate(np.array([[0.1, 0.0], [0.0, -1.0]]))
    assert not res["certified"] and res["alpha"] is None


def test_lipschitz_constants_of_a_plant_with_known_constants():
    """Mass-spring-damper: f(x) = A x, so L_f = ||A||_2; Y(x) = [[0, 0], [-x1, -x2]], so L_Y = 1."""
    scn = scenario.load(SCENARIOS / "mass_spring_damper_lqr.toml")
    X = conditions.sample_chi("ball", 2, 0, 20000, radius=1.0)
    series = {"t": np.array([0.0, 1.0]), "x": np.zeros((2, 2)), "Wc": np.zeros((2, 3)), "Wa": np.zeros((2, 3)),
              "x_hat": np.zeros((2, 2)), "theta": np.zeros((2, 2)), "gamma_min": np.ones(2),
              "history_lambda_min": np.ones(2), "excitation": np.ones(2)}
    ref = Reference(np.array([1.9, 0.47, 0.81]), "weights")
    c, _ = conditions.constants(scn, series, ref, np.array([2.0, 0.5]), X, 0.0)
    A = np.array([[0, 1], [-2, -0.5]])
    assert c.L_f <= np.linalg.norm(A, 2) + 1e-12 and c.L_f == pytest.approx(np.linalg.norm(A, 2), rel=1e-4)
    assert c.L_Y == pytest.approx(1.0, rel=1e-12)
    assert c.samples == 20000


def test_rank_summary_reports_infimum_and_first_positive_time():
    t = np.linspace(0, 5, 501)
    v = np.where(t < 0.7, 0.0, 1.0 + t)
    r = conditions.rank_summary(t, v, warmup=1.0)
    assert r["first_positive_time"] == pytest.approx(0.7) and r["infimum_after_warmup"] == pytest.approx(2.0)


@pytest.mark.slow
def test_flagship_verification(tmp_path):
    out = tmp_path / "v"
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    v = res["verification"]
    rc = v["rank_conditions"]
    assert rc["history"]["infimum_after_warmup"] > 0 and rc["extrapolation"]["infimum_after_warmup"] > 0
    assert rc["history"]["first_positive_time"] is not None and rc["history"]["first_positive_time"] < 1.0
    gc = v["gain_conditions"]
    assert set(gc["margins"]) == {"eta_a2", "k_theta", "q", "eta_c2"} and isinstance(gc["feasible"], bool)
    # the published gains are far from the sufficient conditions: said plainly, with the numbers
    assert not gc["feasible"] and gc["margins"]["eta_c2"]["bound"] > 100 * gc["margins"]["eta_c2"]["value"]
    d = v["decay_rate"]
    assert d["learned"]["certified"] and abs(d["ratio_to_lqr"] - 1) < 0.05
    # proven on the model's exact linearization; the optimal policy's closed loop there is
    # [[-1, 1], [-0.5, 4 - 9]] (B = [0, 3], P = diag(0.5, 1)): decay rate 3 - sqrt(3.5)
    proof = d["proof"]
    assert proof["alpha"] == pytest.approx(3 - 3.5 ** 0.5, rel=0.01) and "exact rational" in proof["how"]
    assert "decay rate, learned policy, on the model&#39;s exact linearization" in (out / "report.html").read_text()
    assert v["region_of_attraction"]["x0_inside"]
    assert v["optimality"]["sup_policy_error_relative"] < 0.05
    assert v["constants"]["eps_prime"] < 1e-10                       # V* lies in the basis
    html = (out / "report.html").read_text()
    assert "verification-conditions" in html and "not satisfied" in html
    kinds = v["constants"]["kinds"]
    assert {kinds[k]["kind"] for k in ("L_f", "L_Y", "sup_dsigma", "sup_G_sigma")} == {"proven"}
    assert kinds["Z_bar"]["kind"] == "estimated" and kinds["c_lower"]["kind"] == "computed"
    assert all(kinds[k]["sampled"] <= v["constants"][k] for k in ("L_f", "L_Y", "sup_dsigma", "sup_G_sigma"))
    assert gc["verdict"]["kind"] == "estimated" and "Z_bar" in gc["verdict"]["estimated"]
    assert v["chi"]["contains_points"] and v["chi"]["large_enough"]      # the grid's corners at 2.83 < 2.9
    cert = v["region_of_attraction"]["certificate"]
    assert cert["certified"] and cert["x0_inside"] and cert["level"] <= v["region_of_attraction"]["level"] * 1.001
    for words in ("proven", "estimated", "computed", "certified"):
        assert words in html, words


@pytest.mark.slow
def test_tune_round_trip_passes_on_a_plant_where_the_conditions_are_attainable(tmp_path, capsys):
    """first_order_conditions starts with eta_c2 below its bound; tune raises it, re-runs,
    and the re-run's own constants satisfy eq:conditions1 (checked again from its results)."""
    out = tmp_path / "t"
    code = main(["tune", str(SCENARIOS / "first_order_conditions.toml"), "--out", str(out)])
    text = capsys.readouterr().out
    first = json.loads((out / "results.json").read_text())["verification"]["gain_conditions"]
    assert not first["feasible"] and first["margins"]["eta_c2"]["margin"] < 0
    assert code == 0 and "a re-run with these gains passes eq:conditions1" in text
    rerun = json.loads((out / "tune" / "round-1" / "results.json").read_text())
    assert rerun["status"] == "completed" and rerun["verification"]["gain_conditions"]["feasible"]
    assert all(m["margin"] > 0 for m in rerun["verification"]["gain_conditions"]["margins"].values())
    line = text.strip().splitlines()[-1]
    eta_c2 = float(line.split("gains.eta_c2=")[1].split("'")[0])
    assert eta_c2 > first["margins"]["eta_c2"]["bound"]
    assert rerun["settings"]["overrides"] == [o.strip("'") for o in line.replace("--set ", "").split()]
    summary = json.loads((out / "tune" / "tune.json").read_text())
    assert summary["passed"] and summary["set"] == rerun["settings"]["overrides"]
    assert summary["rounds"][0]["proposal"]["actor_bias"]["stabilizing"]       # the self-consistent equilibrium
    # the tuned run still learns: the critic within 2 % of the ARE weight sqrt(2) - 1
    assert abs(rerun["final"]["critic_weights"][0] - (np.sqrt(2) - 1)) < 0.02 * (np.sqrt(2) - 1)


@pytest.mark.slow
def test_tune_says_what_the_conditions_cost_on_the_flagship(tmp_path, capsys):
    """paper_two_state: the gains satisfying eq:conditions1 force eta_a2/eta_a1 above about
    3.6e7; explicit Euler diverges on their leakage mode at once, and at the self-consistent
    equilibrium the controller would be stable but practically inert. tune says both and no
    more (it does not claim that no gains or integrator could work)."""
    code = main(["tune", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=3", "--out", str(tmp_path / "t")])
    text = capsys.readouterr().out
    assert code == 1
    assert "re-run" in text and "FAILED" in text and "euler at dt = 0.001 is unstable on it" in text
    assert "practically inert" in text and "not attainable by a stabilizing controller" not in text
    rerun = json.loads((tmp_path / "t" / "tune" / "round-1" / "results.json").read_text())
    assert rerun["status"] == "failed" and rerun["failure"]["reason"] == "diverged"
    summary = json.loads((tmp_path / "t" / "tune" / "tune.json").read_text())
    p = summary["rounds"][0]["proposal"]
    assert not summary["passed"] and summary["set"] is None
    assert p["actor_bias"]["stabilizing"] and p["actor_bias"]["alpha"] <= p["attainability"]["alpha"] < 1e-6
    assert 1 / p["attainability"]["alpha"] - 1 > 1e7


@pytest.mark.parametrize("alpha", [2.8e-8, 1e-3, 0.1, 3.5 / 9, 1.0, 1.9])
def test_self_consistent_equilibrium_against_the_closed_form(alpha):
    """The two-state linearization A = [[-1, 1], [-0.5, 4]], B = [0, 3]', Q = I, R = 1. With
    the actor at alpha times the critic, the critic's fixed point solves the ARE with
    R/(2 alpha - alpha^2); then A_cl = A - alpha B R^-1 B'P satisfies A_cl'P + P A_cl =
    -Q - alpha^2 P B R^-1 B'P (checked to 1e-7 relative), so A_cl is Hurwitz for every alpha in
    (0, 2), including the fractions below 3.5/9 for which A + alpha B K* is not. At
    alpha = 2.8e-8 the slowest eigenvalue is about -1.3e-7 and ||P|| about 1.6e7."""
    A, B = np.array([[-1.0, 1.0], [-0.5, 4.0]]), np.array([[0.0], [3.0]])
    Q, R = np.eye(2), np.eye(1)
    eq = conditions.self_consistent_equilibrium(A, B, Q, R, alpha)
    assert eq["stabilizing"] and eq["identity_residual"] < 1e-9
    import control
    s = 2 * alpha - alpha ** 2                    # P = Pi / s with Pi from the well-scaled ARE (s Q, R)
    Pi = control.care(A, B, s * Q, R)[0]
    assert eq["P_norm"] == pytest.approx(np.linalg.norm(Pi, 2) / s, rel=1e-8)
    A_cl = A - alpha * B @ B.T @ Pi / s
    lhs = (A_cl.T @ Pi + Pi @ A_cl) / s
    rhs = -Q - alpha ** 2 * (Pi / s) @ B @ B.T @ (Pi / s)
    assert np.allclose(lhs, rhs, rtol=1e-7, atol=1e-7 * np.linalg.norm(rhs))
    assert np.max(np.linalg.eigvals(A_cl).real) < 0
    if alpha == 2.8e-8:
        assert eq["slowest_eigenvalue"] == pytest.approx(-1.3e-7, rel=0.1)
        assert eq["P_norm"] == pytest.approx(1.6e7, rel=0.1)


def test_interval_bounds_on_the_flagships_chi_against_closed_forms():
    """On the ball of radius 2.5: L_Y = 8 (at x1 = 0, where 1 - c^2 = -8), sup ||sigma'|| =
    5 (sigma' = [[2x1, 0], [x2, x1], [0, 2x2]] on an axis) and sup ||G_sigma|| = 225
    (c^2 (x1^2 + 4 x2^2) with c = 3 at x1 = 0). Each proven bound is at or above the exact
    value and within 2 % of it; the sampled values stay at or below it."""
    from cladp_verify import reference
    from cladp_verify.bounds import Chi, ChiConstants
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    ref = reference.resolve(scn)
    cc = ChiConstants(scn.model, np.linalg.inv(scn.R), ref.theta)
    chi = Chi.ball(2, 2.5)
    for name, exact in (("L_Y", 8.0), ("sup_dsigma", 5.0), ("sup_G_sigma", 225.0)):
        b = getattr(cc, name)(chi)
        assert exact <= b.upper <= 1.02 * exact, (name, b)
        assert b.lower <= exact * (1 + 1e-9), (name, b)


def test_region_of_attraction_certificate_on_a_linear_plant_is_the_lqr_ellipsoid():
    """Mass-spring-damper with the LQR weights as critic and actor: dV/dt = -x'(Q + K'RK)x
    < 0 everywhere but the origin, so the certified region is the largest LQR ellipsoid
    {x'Px <= level} inside the ball chi: level = lambda_min(P) r^2 (closed form). The
    certificate reaches it (within the bisection's resolution) and never exceeds it."""
    import sympy as sp

    from cladp_verify import bounds, reference
    scn = scenario.load(SCENARIOS / "mass_spring_damper_lqr.toml")
    ref = reference.resolve(scn)
    P = np.asarray(ref.detail["P"])
    r = 1.5
    exact = float(np.linalg.eigvalsh(P)[0]) * r * r
    model, W = scn.model, sp.Matrix(ref.critic_weights.tolist())
    u = -sp.Rational(1, 2) * model.g.T * model.dsigma.T * W
    f = model.f0 + model.Y * sp.Matrix(ref.theta.tolist())
    V = (W.T * model.basis)[0]
    F = list(f + model.g * u)
    Vdot = ((model.dsigma.T * W).T * sp.Matrix(F))[0]
    chi = bounds.Chi.ball(2, r)
    cert = bounds.region_of_attraction(chi, V, F, model.symbols, 1.2 * exact, r_min=0.01, steps=14)
    assert cert.certified and 0.99 * exact <= cert.level <= exact * (1 + 1e-9)
    assert cert.core is not None and cert.r_min == 0.0          # dV/dt's Hessian is -2(Q + K'RK) < 0
    assert not bounds.certify_level(chi, bounds.LevelForms(V, Vdot, model.symbols), 1.01 * exact, 0.01).certified


def _boundary_min_of_quadratic(W, lower, upper):
    """The minimum of ``W1 x1^2 + W2 x1 x2 + W3 x2^2`` on the boundary of the box
    ``[lower, upper]``, by hand: on each face the quadratic in the free coordinate is
    minimized at its vertex when that lies on the face, else at an end."""
    a, b, c = W
    best = np.inf
    for fixed, (lo, hi) in ((0, (lower[1], upper[1])), (1, (lower[0], upper[0]))):
        for v in ((lower[0], upper[0]) if fixed == 0 else (lower[1], upper[1])):
            # q(s) = A s^2 + B s + C in the free coordinate s
            A, B, C = (c, b * v, a * v * v) if fixed == 0 else (a, b * v, c * v * v)
            cands = [lo, hi] + ([-B / (2 * A)] if A > 0 and lo <= -B / (2 * A) <= hi else [])
            best = min(best, min(A * s * s + B * s + C for s in cands))
    return best


@pytest.mark.parametrize("lower, upper", [((-2.0, -2.0), (2.0, 2.0)), ((-1.0, -3.0), (3.0, 0.5)),
                                          ((-0.3, -2.0), (0.3, 2.0)), ((-2.0, -0.05), (2.0, 0.05))])
def test_certified_level_on_a_box_chi_stays_below_v_hat_on_its_boundary(tmp_path, lower, upper):
    """Flagship with a box chi (square, off-centre, narrow in x1, narrow in x2): the
    certified region-of-attraction level is at or below the minimum of V_hat = Wc' sigma on
    chi's boundary, computed by hand from the final critic weights (the sublevel set must
    lie in chi, where dV_hat/dt was checked)."""
    out = tmp_path / "box"
    sets = ["verification.chi=box", f"verification.lower={list(lower)}", f"verification.upper={list(upper)}"]
    main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out), "-q",
          *[a for s in sets for a in ("--set", s)]])
    res = json.loads((out / "results.json").read_text())
    cert = res["verification"]["region_of_attraction"]["certificate"]
    floor = _boundary_min_of_quadratic(res["final"]["critic_weights"], lower, upper)
    assert cert["level"] <= floor, (cert, floor)
    if cert["certified"]:
        assert cert["level"] > 0


@pytest.mark.parametrize("chi_box, floor", [(((-1.0, -1.0), (2.0, 2.0)), 1.0),
                                            (((-0.1, -1.0, -1.0), (0.1, 1.0, 1.0)), 0.01),
                                            (((-3.0, -0.2, -1.0), (1.0, 0.5, 2.0)), 0.04)])
def test_certify_level_refuses_a_level_whose_sublevel_set_leaves_a_box_chi(chi_box, floor):
    """``V = |x|^2`` with ``dV/dt = -|x|^2``: dV/dt < 0 everywhere but the origin, so the
    only obstacle is chi's boundary, where min V = (distance to the nearest face)^2 (by
    hand). Levels just below it are certified; levels above it are refused (the sublevel
    set leaves chi), in two and three dimensions and on narrow boxes."""
    import sympy as sp

    from cladp_verify import bounds
    xs = sp.symbols(f"x1:{len(chi_box[0]) + 1}", real=True)
    V = sum(x * x for x in xs)
    prog = bounds.LevelForms(V, -V, xs)
    chi = bounds.Chi.box(*chi_box)
    assert bounds.certify_level(chi, prog, 0.9 * floor, r_min=1e-3).certified
    assert not bounds.certify_level(chi, prog, 1.1 * floor, r_min=1e-3).certified
    assert not bounds.certify_level(chi, prog, 5 * floor, r_min=1e-3).certified


def test_certificate_search_stops_at_its_time_limit_and_says_so(tmp_path):
    """A search that cannot finish in its limit returns at once with ``timed_out`` and no
    level (0 s on a 3-D problem); through the pipeline, the flagship with
    verification.time_limit = 1e-6 s says 'not certified within' and certifies nothing,
    while its default limit certifies the level."""
    import time

    import sympy as sp

    from cladp_verify import bounds
    xs = sp.symbols("x1:4", real=True)
    V = sum(x * x for x in xs)
    t = time.monotonic()
    cert = bounds.region_of_attraction(bounds.Chi.ball(3, 1.0), V, [-x for x in xs], xs, 0.9, 1e-3, time_limit=0.0)
    assert cert.timed_out and not cert.certified and cert.level == 0.0 and time.monotonic() - t < 5
    out = tmp_path / "limit"
    main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out), "-q",
          "--set", "verification.time_limit=1e-6"])
    c = json.loads((out / "results.json").read_text())["verification"]["region_of_attraction"]["certificate"]
    assert not c["certified"] and "not certified within 1e-06 s" in c["note"], c


def test_published_pe_actor_law_against_a_hand_computation():
    """Vamvoudakis and Lewis (2010): W2_dot = -a2 (F2 W2 - F1 s2_bar'W1 - 1/4 D1 W2 m'W1),
    here with L = 2: s2 = [1, 2] (s2's2 + 1 = 6), W1 = [1, -1], W2 = [2, 1], D1 W2 = [3, 0],
    F2 = 2 I, F1 = 0.5 (1, 1), a2 = 1: s2_bar'W1 = -1/6, m'W1 = -1/36, so
    W2_dot = -([4, 2] + [1/12, 1/12] + [3/144, 0])."""
    from cladp_verify.baseline import actor_rate_published, actor_rate_simplified
    s2, W1, W2, D1W2 = np.array([1.0, 2.0]), np.array([1.0, -1.0]), np.array([2.0, 1.0]), np.array([3.0, 0.0])
    got = actor_rate_published(W1, W2, s2, D1W2, a2=1.0, f1=0.5, f2=2.0)
    assert np.allclose(got, -np.array([4 + 1 / 12 + 3 / 144, 2 + 1 / 12]), rtol=1e-14)
    simplified = actor_rate_simplified(W1, W2, s2, D1W2, a2=1.0, f2=2.0)
    assert np.allclose(simplified, -np.array([2 * 1 + 3 / 144, 2 * 2]), rtol=1e-14)


def test_probing_leaves_the_trajectory_bellman_error_zero_at_the_optimum():
    """The critic evaluates the policy it learns: with a probing signal on, the trajectory
    Bellman error eq:delta3 at W*, theta* is still zero (with the probed input it would be
    p'Rp)."""
    from cladp_verify import controllers
    sets = ['probing.amplitudes=[0.5]', 'probing.frequencies=[3.0]', 'initial.Wc=[0.5, 0, 1]',
            'initial.Wa=[0.5, 0, 1]', 'initial.theta=[-1, 1, -0.5, -0.5]']
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", sets)
    ctrl, z = controllers.build(scn)
    rng = np.random.default_rng(0)
    for t in (0.3, 1.1, 2.7):
        x = rng.uniform(-1.5, 1.5, 2)
        e = ctrl.evaluate(x, z, t)
        assert abs(e.delta) < 1e-12 and np.linalg.norm(e.u - e.u_policy) > 1e-3


def test_largest_actor_fraction_bounds_every_feasible_gain_set():
    """Gain sets built to satisfy eq:conditions1 (checked by gain_conditions) never have an
    actor fraction above the bound, and the bound is approached as eta_a1 grows."""
    c = conditions.Constants(L_f=1, L_Y=1, sup_dsigma=1, sup_G_sigma=1, eps_bar=0, eps_prime=0, W_bar=1.2,
                             Gamma_lower=1, nu=1, y_lower=2.0, c_lower=0.1, q_lower=1, Z_bar=2.0, samples=1, notes=[])
    a7, b7, b2, v1, v3 = 0.05, 0.1, 0.2, 0.0, 0.01

    def v_at(eta_c2):
        return conditions.Varthetas(v1, b2 * eta_c2, v3, 0, 0, 0, a7 + b7 * eta_c2)

    bound = conditions.largest_actor_fraction(c, v_at)["alpha"]
    k = b7 * c.W_bar
    from scipy.optimize import minimize_scalar
    X = minimize_scalar(lambda z: k * (1 + 1 / (2 * z)) / (2 * c.c_lower - z * k), bounds=(1e-9, 2 * c.c_lower / k - 1e-9),
                        method="bounded", options={"xatol": 1e-12}).fun
    assert bound == pytest.approx(1 / (0.5 + X), rel=1e-6)
    rng = np.random.default_rng(3)
    best = 0.0
    for _ in range(60):
        a1, z1, z2 = 10 ** rng.uniform(-2, 4), 10 ** rng.uniform(-4, 0), 10 ** rng.uniform(-1.5, 0.2)
        den = 2 * c.c_lower - z2 * k - 2 * z1 * b2
        if den <= 0:
            continue
        eta_c2 = 1.001 * (z2 * a7 * c.W_bar + a1 + 2 * (v1 + v3 * c.Z_bar)) / den
        eta_a2 = max(1.001 * (-a1 / 2 + v_at(eta_c2).v7 * c.W_bar * (2 * z2 + 1) / (2 * z2)), 1e-9)
        k_theta = 1.001 * (v_at(eta_c2).v2 + z1 * v3 * c.Z_bar) / (c.y_lower * z1)
        gc = conditions.gain_conditions(c, v_at(eta_c2), a1, eta_a2, eta_c2, k_theta)
        assert gc["feasible"]
        alpha = a1 / (a1 + eta_a2)
        assert alpha < bound
        best = max(best, alpha)
    assert best > 0.5 * bound


def test_optimal_control_reference_converges_to_the_lqr_cost_under_mesh_refinement():
    """Mass-spring-damper: the continuous optimum from x0 is x0'Px (ARE); the direct
    method's J* approaches it as the mesh is refined, at first order."""
    import scipy.linalg

    from cladp_verify.optimal import reference_table
    scn = scenario.load(SCENARIOS / "mass_spring_damper_lqr.toml")
    A, B = np.array([[0, 1], [-2, -0.5]]), np.array([[0], [1]])
    P = scipy.linalg.solve_continuous_are(A, B, scn.Q, scn.R)
    x0 = np.array([1.0, -0.5])
    out = reference_table(scn, [P[0, 0], 2 * P[0, 1], P[1, 1]], [P[0, 0], 2 * P[0, 1], P[1, 1]], [2.0, 0.5],
                          [x0], horizon=20.0, h=0.02, refinements=2)
    row = out["rows"][0]
    errs = [abs(m["J"] - x0 @ P @ x0) for m in row["meshes"]]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-2 * (x0 @ P @ x0)
    assert errs[1] / errs[2] == pytest.approx(2.0, rel=0.2)            # first order in h
    assert row["mesh_converged"]
    assert row["V_hat"] == pytest.approx(x0 @ P @ x0, rel=1e-9)
    assert abs(row["J_learned"] - row["J_star"]) < 1e-2 * row["J_star"]   # the LQR policy is optimal


def test_e_optimal_design_finds_the_enumeration_optimum():
    """Random information matrices: the design's lambda_min equals the best over all
    C(10, 3) subsets, and never exceeds the relaxation bound."""
    from itertools import combinations

    from cladp_verify.design import e_optimal
    rng = np.random.default_rng(7)
    for _ in range(3):
        W = rng.normal(size=(10, 3)) * rng.uniform(0.2, 2.0, size=(10, 1))
        M = np.einsum("il,ik->ilk", W, W)
        best = max(np.linalg.eigvalsh(M[list(c)].sum(axis=0))[0] for c in combinations(range(10), 3))
        res = e_optimal(M, 3)
        assert res["lambda_min"] == pytest.approx(best, rel=1e-9)
        assert res["lambda_min"] <= res["relaxation_bound"] * (1 + 1e-6) + 1e-9


def test_e_optimal_points_in_a_scenario_beat_the_grid():
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", [
        'extrapolation.kind="e-optimal"', "extrapolation.count=9",
        'extrapolation.candidates={kind="grid", lower=[-2, -2], upper=[2, 2], per_axis=9}'])
    d = scn.design
    assert len(scn.points) == 9 and d["candidates"] == 81 and d["grid_points"] == 9
    assert d["lambda_min"] >= d["grid_lambda_min"] and d["lambda_min"] <= d["relaxation_bound"] * (1 + 1e-6)


@pytest.mark.parametrize("args, key", [(["--rounds", "0"], "--rounds"), (["--margin", "0.5"], "--margin")])
def test_tune_rejects_bad_options_with_exit_2(tmp_path, capsys, args, key):
    code = main(["tune", str(SCENARIOS / "first_order_conditions.toml"), "--out", str(tmp_path / "t"), *args])
    err = capsys.readouterr().err
    assert code == 2 and key in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t").exists()                        # nothing run, nothing written


@pytest.mark.parametrize("name, key", [("two_link_robot", "controller.actor"),
                                       ("pe_comparison_pe_probing", "controller.algorithm")])
def test_tune_refuses_laws_the_conditions_are_not_derived_for(tmp_path, capsys, name, key):
    """eq:conditions1 are for the concurrent-learning laws with eq:actorupdate; the robot's
    reduced actor has no eta_a2 at all, so tuning it would be meaningless."""
    code = main(["tune", str(SCENARIOS / f"{name}.toml"), "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err
    assert code == 2 and key in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t").exists()


def test_class_k_bounds_of_a_quadratic_value_function_are_its_proven_eigenvalues():
    """V* = x1^2/2 + x2^2 on the flagship: V*/||x||^2 lies in [1/2, 1] exactly (closed
    form); the bracket contains it and is tight to 1e-9, on all of R^2 rather than on samples.
    [[2, 1], [1, 2]] has eigenvalues 1 and 3. An irrational coefficient ((sqrt 2 - 1) x^2)
    is no exact quadratic form: the sampled estimate stays, labelled so."""
    from fractions import Fraction

    from cladp_verify import conditions, reference
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    ref = reference.resolve(scn)
    P = conditions.quadratic_form(scn, ref)
    assert P == [[Fraction(1, 2), 0], [0, 1]]
    lo, hi = conditions.eigenvalue_bracket(P)
    assert lo <= 0.5 <= lo + 1e-9 and hi - 1e-9 <= 1.0 <= hi
    lo, hi = conditions.eigenvalue_bracket([[Fraction(2), Fraction(1)], [Fraction(1), Fraction(2)]])
    assert lo <= 1 <= lo + 1e-9 and hi - 1e-9 <= 3 <= hi
    fo = scenario.load(SCENARIOS / "first_order_conditions.toml")
    assert conditions.quadratic_form(fo, reference.resolve(fo)) is None
    from cladp_verify.findings import CONSTANT_NAMES, Constants
    c = Constants(**{k: 1.0 for k in CONSTANT_NAMES}, samples=0, notes=[])
    _, info = conditions.class_k_ratio(scn, c, ref, np.zeros((1, 2)))
    assert info["kind"] == "computed" and info["V_star_over_x2"][0] == pytest.approx(0.5, abs=1e-9)
    _, info = conditions.class_k_ratio(fo, c, reference.resolve(fo), np.array([[0.5], [1.0]]))
    assert info["kind"] == "estimated"


def test_varthetas_4_to_6_from_proven_suprema_bound_their_sampled_values():
    """On the flagship (analytic V*, so eps' is proven), vartheta_4 .. vartheta_6 come from
    proven suprema (sup ||g R^-1 g'||, eps', sigma', G_sigma) and are at least the maxima of
    their terms over the samples of chi; the verdict no longer lists them as sampled."""
    import copy

    from cladp_verify import pipeline, reference
    from cladp_verify.findings import ConstantKind
    from cladp_verify.verify import chi_samples
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    res = pipeline.run(scn, verification=False)
    ref = reference.resolve(scn)
    X, _, chi = chi_samples(scn, res.series)
    c, extra = conditions.constants(scn, res.series, ref, np.asarray(ref.theta, float), X,
                                    scn.config.verification.warmup, chi)
    assert c.kinds["sup_G"].kind == "proven" and conditions.eps_terms_proven(c)
    assert c.sup_G >= 9.0 >= c.kinds["sup_G"].sampled - 1e-9       # ||g||^2 = (cos(2 x1) + 2)^2 <= 9, at x1 = 0
    proven = conditions.varthetas(scn, c, ref.critic_weights, extra)
    sampled_c = copy.deepcopy(c)
    sampled_c.kinds["sup_G"] = ConstantKind("estimated", "as sampled")
    sampled = conditions.varthetas(scn, sampled_c, ref.critic_weights, extra)
    for k in ("v4", "v5", "v6"):
        assert getattr(proven, k) >= getattr(sampled, k), k
    assert (proven.v1, proven.v2, proven.v3, proven.v7) == (sampled.v1, sampled.v2, sampled.v3, sampled.v7)
    assert not any("sampled terms" in e for e in conditions.verdict({"feasible": False}, c)["estimated"])
    assert any("sampled terms" in e for e in conditions.verdict({"feasible": False}, sampled_c)["estimated"])


def test_chi_that_misses_the_extrapolation_points_is_called_too_small():
    """The theorem bounds the Bellman error at the extrapolation points by suprema over chi,
    so chi must hold them: the flagship's 5 x 5 grid on [-2, 2]^2 has its corners at
    2 sqrt(2) = 2.83, outside the ball of radius 2.5 and inside the one of 2.9 (the
    flagship's); a box chi of [-2, 2]^2 holds them exactly, [-1.9, 1.9]^2 does not."""
    from cladp_verify.verify import _chi_check
    g = np.linspace(-2, 2, 5)
    points = np.array([(a, b) for a in g for b in g])
    series = {"x": np.array([[1.0, 1.0], [0.0, 0.0]])}
    small = _chi_check({"kind": "ball", "radius": 2.5}, series, points, 1.0)
    assert not small["contains_points"] and small["contains_trajectory"] and small["contains_Z_bar_ball"]
    assert small["verdict"] == "chi is too small for the theorem: it must contain the extrapolation points"
    assert _chi_check({"kind": "ball", "radius": 2.9}, series, points, 1.0)["large_enough"]
    assert _chi_check({"kind": "box", "lower": [-2, -2], "upper": [2, 2]}, series, points, 1.0)["large_enough"]
    narrow = _chi_check({"kind": "box", "lower": [-1.9, -1.9], "upper": [1.9, 1.9]}, series, points, 1.0)
    assert not narrow["contains_points"] and "extrapolation points" in narrow["verdict"]
    assert "ball of radius Z_bar" in _chi_check({"kind": "ball", "radius": 2.9}, series, points, 3.0)["verdict"]
