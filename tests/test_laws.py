"""The update laws against independent oracles (issue: the controller of the paper)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from shipped import SCENARIOS

from cladp_verify import actor, critic, identifier, reference, scenario
from cladp_verify.extrapolation import PointTerms, ball, box, grid
from cladp_verify.identifier import HistoryStack, SavitzkyGolay, min_eig


def bellman_errors(scn, W, theta, X):
    """delta = omega'W + x'Qx + u'Ru at the rows of X with Wc = Wa = W (eq:deltai1)."""
    P = PointTerms.build(scn.model, X, scn.Q, np.linalg.inv(scn.R))
    u = actor.policy_at(np.linalg.inv(scn.R), P.Bg, W)
    omega = P.c + P.A @ theta + np.einsum("ilm,im->il", P.Bg, u)
    uRu = np.einsum("im,mk,ik->i", u, scn.R, u)
    return critic.bellman_error_at(omega, W, P.xQx, uRu)


def test_bellman_error_is_zero_at_the_optimum_of_the_two_state_system():
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    X = np.vstack([grid([-2, -2], [2, 2], 9), box([-3, -3], [3, 3], 500, seed=1)])
    d = bellman_errors(scn, np.array([0.5, 0.0, 1.0]), np.array([-1, 1, -0.5, -0.5]), X)
    assert np.max(np.abs(d)) < 1e-12
    # and it is not zero away from the optimum (the check can fail)
    d_off = bellman_errors(scn, np.array([0.6, 0.0, 1.0]), np.array([-1, 1, -0.5, -0.5]), X)
    assert np.max(np.abs(d_off)) > 1e-2


def test_trajectory_bellman_error_matches_points_version():
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    W, th, x = np.array([0.3, 0.2, 0.9]), np.array([-0.8, 1.1, -0.4, -0.6]), np.array([0.7, -0.4])
    t = scn.model.terms(x)
    u = actor.policy(np.linalg.inv(scn.R), t.g, t.dsigma, W)
    omega = critic.regressor(t.dsigma, t.f0 + t.Y @ th, t.g, u)
    d = critic.bellman_error(omega, W, x @ scn.Q @ x, u @ scn.R @ u)
    assert d == pytest.approx(bellman_errors(scn, W, th, x[None])[0], abs=1e-14)
    # hand-computed: u = -(cos(2 x1) + 2) (0.1 x1 + 0.9 x2)
    c = np.cos(2 * x[0]) + 2
    assert u[0] == pytest.approx(-0.5 * c * (0.2 * x[0] + 1.8 * x[1]))


@pytest.mark.parametrize("name", ["mass_spring_damper_lqr", "dc_motor_lqr"])
def test_lqr_weights_are_the_are_solution_and_zero_the_bellman_error(name):
    scn = scenario.load(SCENARIOS / f"{name}.toml")
    ref = reference.resolve(scn)
    A, B = np.array(ref.detail["A"]), np.array(ref.detail["B"])
    P = scipy.linalg.solve_continuous_are(A, B, scn.Q, scn.R)      # independent of python-control
    n = len(A)
    expected = [P[i, i] if i == j else 2 * P[i, j] for i in range(n) for j in range(i, n)]
    np.testing.assert_allclose(ref.critic_weights, expected, rtol=1e-8, atol=1e-10)
    assert ref.detail["are_residual"] < 1e-8 and ref.detail["representable"]
    X = box(-np.ones(n), np.ones(n), 300, seed=2)
    d = bellman_errors(scn, ref.critic_weights, np.asarray(scn.config.reference.theta), X)
    assert np.max(np.abs(d)) < 1e-6


def test_lqr_reference_of_two_state_matches_quadratic_part_of_v_star():
    """The linearization's ARE solution is diag(0.5, 1), the quadratic form of V*."""
    scn = scenario.load(SCENARIOS / "paper_two_state.toml", ['reference.source="lqr"'])
    ref = reference.resolve(scn)
    np.testing.assert_allclose(ref.critic_weights, [0.5, 0.0, 1.0], atol=1e-7)


def test_analytic_reference_is_projected_onto_the_basis():
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    ref = reference.resolve(scn)
    np.testing.assert_allclose(ref.critic_weights, [0.5, 0, 1], atol=1e-12)
    assert ref.detail["representable"]


def test_history_stack_replacement_raises_the_minimum_eigenvalue():
    rng = np.random.default_rng(5)
    stack = HistoryStack(size=6, n=2, p=4)
    offered = accepted = 0
    for _ in range(300):
        Yc, dc = rng.normal(size=(2, 4)) * rng.uniform(0.01, 1), rng.normal(size=2)
        full = stack.count == stack.size
        before = stack.lambda_min
        if full:   # brute force: the best single replacement
            S = sum(Y.T @ Y for Y in stack.Y)
            best = max(min_eig(S - Y.T @ Y + Yc.T @ Yc) for Y in stack.Y)
        took = stack.offer(Yc, dc)
        if full:
            offered += 1
            assert took == (best > before * (1 + 1e-12))
            if took:
                accepted += 1
                assert stack.lambda_min == pytest.approx(best) and stack.lambda_min > before
            else:
                assert stack.lambda_min == before
        np.testing.assert_allclose(stack.S, sum(Y.T @ Y for Y in stack.Y[:stack.count]), atol=1e-12)
        np.testing.assert_allclose(stack.b, sum(Y.T @ d for Y, d in zip(stack.Y[:stack.count], stack.d[:stack.count])), atol=1e-12)
    assert 0 < accepted < offered


def test_savitzky_golay_derivative_is_exact_for_quintics():
    dt = 1e-3
    sg = SavitzkyGolay(9, 5, dt, 1)
    t = np.arange(20) * dt
    f = lambda t: 3 * t ** 5 - 2 * t ** 3 + t + 1
    df = lambda t: 15 * t ** 4 - 6 * t ** 2 + 1
    out = [sg.push(np.array([f(tk)])) for tk in t]
    assert out[7] is None and out[8] is not None          # needs 4 samples after the instant
    for k in range(8, 20):
        assert out[k][0] == pytest.approx(df(t[k - 4]), rel=1e-7)


@pytest.mark.parametrize("window, order, dt", [(9, 5, 1e-3), (7, 3, 1e-3), (11, 4, 5e-4), (21, 6, 1e-2), (5, 2, 2e-3)])
def test_savitzky_golay_weights_equal_scipys_and_differentiate_polynomials_exactly(window, order, dt):
    """The weights equal scipy.signal.savgol_coeffs(..., deriv=1, use="dot") bit for bit (an
    independent implementation), and they differentiate every monomial s^k, k <= order,
    exactly at the centre (1/dt for k = 1, 0 otherwise: the closed form)."""
    from scipy.signal import savgol_coeffs

    from cladp_verify.identifier import savgol_derivative_coeffs
    c = savgol_derivative_coeffs(window, order, dt)
    assert np.array_equal(c, savgol_coeffs(window, order, deriv=1, delta=dt, use="dot"))
    s = np.arange(window) - (window - 1) / 2
    for k in range(order + 1):
        assert c @ s ** k == pytest.approx(1 / dt if k == 1 else 0.0, abs=1e-9 / dt)


def test_parameter_update_laws():
    rng = np.random.default_rng(0)
    Y = [rng.normal(size=(2, 3)) for _ in range(5)]
    theta_star = np.array([1.0, -2.0, 0.5])
    d = [Yj @ theta_star for Yj in Y]                 # exact derivatives: d_j = Y_j theta*
    S, b = sum(Yj.T @ Yj for Yj in Y), sum(Yj.T @ dj for Yj, dj in zip(Y, d))
    Gth, th = np.diag([2.0, 3.0, 4.0]), np.zeros(3)
    x_tilde, Ynow = np.array([0.1, -0.2]), rng.normal(size=(2, 3))
    # eq:ThetaHatDotAlt: Gamma_theta Y' x_tilde + Gamma_theta k_theta (sum Yj'Yj) theta_tilde
    expected = Gth @ Ynow.T @ x_tilde + 1.5 * Gth @ S @ (theta_star - th)
    np.testing.assert_allclose(identifier.parameter_rate(Ynow, x_tilde, th, S, b, Gth, 1.5), expected, rtol=1e-12)
    np.testing.assert_allclose(identifier.parameter_rate_published(th, S, b, 5, Gth, 30.0),
                               30.0 / 5 * Gth @ S @ theta_star, rtol=1e-12)
    assert np.all(identifier.parameter_rate(Ynow, 0 * x_tilde, theta_star, S, b, Gth, 1.5) == pytest.approx(0, abs=1e-12))


def test_gamma_laws_and_saturation():
    G = np.diag([2.0, 1.0])
    w = np.array([1.0, 2.0])
    rho = critic.normalization(w, G, 0.5)
    assert rho == pytest.approx(1 + 0.5 * (2 + 4))
    Gw = G @ w
    np.testing.assert_allclose(critic.gamma_rate(G, w, rho, 3.0, 0.1, 10.0, 2.0), 3 * G - 0.1 * np.outer(Gw, Gw) / rho)
    np.testing.assert_allclose(critic.gamma_rate_published(G, w, rho, 3.0, 10.0, 2.0), 3 * G - np.outer(Gw, Gw) / rho ** 2)
    assert not critic.gamma_rate(G, w, rho, 3.0, 0.1, 1.5, 2.0).any()       # ||Gamma|| = 2 > 1.5
    assert critic.gamma_norm(G, 100.0) >= 2.0 and critic.gamma_norm(G, 1.0) == pytest.approx(2.0)


def test_actor_rate_against_hand_computation():
    """eq:actorupdate with one point, written out term by term."""
    Wa, Wc = np.array([1.0, 2.0]), np.array([0.5, -1.0])
    Gs = np.array([[2.0, 1.0], [1.0, 3.0]])
    Gi = np.array([[[1.0, 0.0], [0.0, 2.0]]])
    w, wi = np.array([1.0, 1.0]), np.array([[2.0, 0.0]])
    rho, rhoi = 2.0, np.array([4.0])
    got = actor.actor_rate(Wa, Wc, 10.0, 0.1, 0.1, 0.5, Gs @ Wa, w, rho, np.einsum("ilk,k->il", Gi, Wa), wi, rhoi)
    own = 0.1 * (Gs @ Wa) * (w @ Wc) / (4 * rho)             # (Gs Wa w' / 4 rho) Wc
    pts = 0.5 * (Gi[0] @ Wa) * (wi[0] @ Wc) / (4 * 1 * rhoi[0])
    np.testing.assert_allclose(got, -10 * (Wa - Wc) - 0.1 * Wa + own + pts, rtol=1e-14)
    np.testing.assert_allclose(actor.actor_rate_reduced(Wa, Wc, 0.1), 0.1 * (Wc - Wa))


def test_g_sigma_times_wa_is_minus_two_sigma_g_u():
    """The identity the actor law's vectorization rests on, at random points of the robot."""
    scn = scenario.load(SCENARIOS / "two_link_robot.toml")
    X = box([-1] * 4, [1] * 4, 50, seed=3)
    Wa = np.random.default_rng(1).normal(size=10)
    P = PointTerms.build(scn.model, X, scn.Q, np.linalg.inv(scn.R))
    u = actor.policy_at(np.linalg.inv(scn.R), P.Bg, Wa, P.BgT_flat)
    np.testing.assert_allclose(actor.g_sigma_wa(np.einsum("ilm,im->il", P.Bg, u)),
                               np.einsum("ilk,k->il", P.G, Wa), rtol=1e-12, atol=1e-12)


def test_extrapolation_point_sets_are_seeded_and_shaped():
    g = grid([-2, -2], [2, 2], 5)
    assert g.shape == (25, 2) and {tuple(p) for p in g} >= {(-2.0, -2.0), (0.0, 0.0), (2.0, 2.0)}
    np.testing.assert_array_equal(box([-1] * 3, [1] * 3, 10, 7), box([-1] * 3, [1] * 3, 10, 7))
    b = ball([1.0, 0.0], 0.5, 200, 3)
    assert np.all(np.linalg.norm(b - [1.0, 0.0], axis=1) <= 0.5 + 1e-12)


def test_imex_step_is_the_linearly_implicit_euler_step_on_the_parameter_block():
    """theta_dot = -a (theta - theta*) with the rest explicit: the step is
    theta + dt * (-a (theta - theta*)) / (1 + dt a) (hand-computed), and it contracts for
    any dt * a, where explicit Euler needs dt * a < 2."""
    from cladp_verify.integrators import Imex, Stiff

    def imex_step(y, k1, dt, block, J):
        return Imex().step(None, 0.0, y, dt, k1, Stiff(block, J))
    a, theta_star, dt = 5000.0, 0.7, 1e-3
    y = np.array([3.0, 2.0, -1.0])                       # [other, theta, other]
    k1 = np.array([1.0, -a * (2.0 - theta_star), 4.0])
    out = imex_step(y, k1, dt, slice(1, 2), np.array([[-a]]))
    assert out[1] == pytest.approx(2.0 + dt * (-a * (2.0 - theta_star)) / (1 + dt * a), rel=1e-14)
    assert out[0] == 3.0 + dt * 1.0 and out[2] == -1.0 + dt * 4.0
    th = 2.0
    for _ in range(20):
        th = imex_step(np.array([th]), np.array([-a * (th - theta_star)]), dt, slice(0, 1), np.array([[-a]]))[0]
    assert abs(th - theta_star) < (1 / (1 + dt * a)) ** 19 * abs(2.0 - theta_star)


def test_recorded_eigenvalues_are_batched_exactly():
    """The recorder's batched eigenvalues equal per-matrix eigvalsh, with NaN for a
    non-finite matrix and an empty result for an empty record."""
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 3, 3))
    M = A @ A.transpose(0, 2, 1)
    M[2, 0, 1] = np.nan
    out = critic.eigenvalue_range(M)
    for k in (0, 1, 3, 4, 5):
        e = np.linalg.eigvalsh(M[k])
        assert out[k, 0] == pytest.approx(e[0], rel=1e-12) and out[k, 1] == pytest.approx(e[-1], rel=1e-12)
    assert np.isnan(out[2]).all()
    assert critic.eigenvalue_range(np.zeros((0, 3, 3))).shape == (0, 2)
