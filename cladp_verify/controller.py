"""The concurrent-learning actor-critic controller: its state, gains and right-hand side.

:class:`ControllerState` is the controller's whole state as one structured object, packed
into one vector for integration. :meth:`Controller.rates` composes the pure update laws of
:mod:`identifier`, :mod:`critic` and :mod:`actor` into the controller's ODE; the history
stack (changed only at sampling instants) is read, never written, here.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import actor, critic, identifier, layout
from . import laws as registry
from .extrapolation import PointTerms
from .model import ControlAffineModel, Terms

LAWS = registry.variant_names("laws")
ACTOR_LAWS = registry.variant_names("actor")


@dataclass(frozen=True)
class Gains:
    """Gains of `eq:observer`, `eq:ThetaUpdate`, `eq:criticupdate` and `eq:actorupdate`."""

    eta_c1: float
    eta_c2: float
    eta_a1: float
    eta_a2: float
    beta: float
    nu: float
    Gamma_bar: float
    k_theta: float
    k_x: np.ndarray          # (n, n)
    Gamma_theta: np.ndarray  # (p, p)


@dataclass
class ControllerState:
    """``x_hat`` (n), ``theta`` (p), ``Wc`` (L), ``Wa`` (L), ``Gamma`` (L, L)."""

    x_hat: np.ndarray
    theta: np.ndarray
    Wc: np.ndarray
    Wa: np.ndarray
    Gamma: np.ndarray

    def pack(self) -> np.ndarray:
        """The packed vector, in the order of :data:`layout.CONTROLLER_STATE`."""
        return np.concatenate([np.ravel(getattr(self, name)) for name in layout.CONTROLLER_STATE.names])


class Evaluation(NamedTuple):
    """Every per-step quantity of :meth:`Controller.evaluate`, at the measured state and
    at the N extrapolation points (arrays with a leading axis N end in ``_i``)."""

    s: ControllerState        # the unpacked controller state
    t: Terms                  # model terms at the measured state
    u: np.ndarray             # applied control (probing included)
    u_policy: np.ndarray      # the actor's policy `eq:Vu`
    f_hat: np.ndarray         # f0 + Y theta_hat
    sgu_policy: np.ndarray    # sigma' g u_policy
    omega: np.ndarray         # regressor of `eq:delta3`
    rho: float                # normalization 1 + nu omega' Gamma omega
    delta: float              # Bellman error `eq:delta3`
    omega_i: np.ndarray       # (N, L)
    rho_i: np.ndarray         # (N,)
    delta_i: np.ndarray       # (N,) `eq:deltai1`
    sgu_i: np.ndarray         # (N, L) sigma'_i g_i u_i


class Point(NamedTuple):
    """Where the rates were evaluated, for a :class:`Controller` that keeps no
    :class:`Evaluation` (the compiled kernel): :meth:`Controller.diagnostics` evaluates there again."""

    x: np.ndarray
    z: np.ndarray
    t: float


class Diagnostics(NamedTuple):
    """What the recorder keeps of a step besides the states."""

    bellman_error: float
    bellman_error_points_rms: float
    history_lambda_min: float
    Gamma: np.ndarray
    excitation_matrix: np.ndarray


class Layout:
    """Slices of the packed controller vector (:data:`layout.CONTROLLER_STATE`)."""

    def __init__(self, n: int, p: int, L: int):
        self.n, self.p, self.L = n, p, L
        self.placed = placed = layout.CONTROLLER_STATE.at(n=n, p=p, L=L)
        self.size = placed.size
        self.x_hat, self.theta, self.Wc, self.Wa, self.Gamma = (
            placed.slice(name) for name in ("x_hat", "theta", "Wc", "Wa", "Gamma"))

    def unpack(self, z: np.ndarray) -> ControllerState:
        """Views of ``z``, each block in its shape."""
        sh = self.placed.shapes
        return ControllerState(**{name: z[self.placed.slice(name)].reshape(sh[name]) for name in sh})


class Controller:
    """Right-hand side of the controller's ODE for given model, cost, gains and points.

    Parameters
    ----------
    model : ControlAffineModel
    Q, R : ndarray
        Cost ``r = x'Qx + u'Ru``.
    gains : Gains
    points : PointTerms
        Precomputed terms at the extrapolation points.
    history : identifier.HistoryStack
    laws : {"paper", "published-code"}
        The paper's identifier and gain laws, or the published code's variant.
    actor_law : {"full", "reduced"}
        `eq:actorupdate`, or the reduced ``Wa_dot = eta_a1 (Wc - Wa)``.
    probe : callable, optional
        A probing signal ``(t, m) -> added control`` (:class:`~cladp_verify.baseline.Probing`).
    learning : bool
        False: a frozen policy (``controller.learning``), every rate zero.
    """

    history: identifier.Stack                 # the compiled controller puts the kernel's in its place

    def __init__(self, model: ControlAffineModel, Q, R, gains: Gains, points: PointTerms,
                 history: identifier.HistoryStack, laws: str = "paper", actor_law: str = "full", *,
                 probe: Callable[[float, int], np.ndarray] | None = None, learning: bool = True):
        if laws not in LAWS or actor_law not in ACTOR_LAWS:
            raise ValueError(f"laws must be in {LAWS} and actor_law in {ACTOR_LAWS}")
        self.model, self.Q, self.R = model, np.asarray(Q, float), np.asarray(R, float)
        self.Rinv = np.linalg.inv(self.R)
        self.gains, self.points, self.history = gains, points, history
        self.laws, self.actor_law = laws, actor_law
        self.probe, self.learning = probe, learning
        self.layout = Layout(model.n, model.p, model.L)

    def evaluate(self, x: np.ndarray, z: np.ndarray, time: float = 0.0) -> Evaluation:
        """Every per-step quantity at measured state ``x`` and controller vector ``z``:
        the control (with the probing signal at ``time``, when there is one), the Bellman
        errors on the trajectory and at the points, and the rates."""
        s = self.layout.unpack(z)
        k, P = self.gains, self.points
        t = self.model.terms(x)
        u_policy = actor.policy(self.Rinv, t.g, t.dsigma, s.Wa)
        u = u_policy + self.probe(time, len(u_policy)) if self.probe is not None else u_policy
        f_hat = t.f0 + t.Y @ s.theta
        # The critic evaluates the policy being learned: the trajectory Bellman error
        # (eq:delta3) takes the policy u_policy, so it is zero at W*, theta* also while a
        # probing signal moves the state (it would be p'Rp with the probed input).
        sgu_policy = t.dsigma @ (t.g @ u_policy)              # sigma' g u (policy part)
        omega = t.dsigma @ f_hat + sgu_policy                 # critic.regressor, reusing sigma' g u
        rho = critic.normalization(omega, s.Gamma, k.nu)
        delta = critic.bellman_error(omega, s.Wc, x @ self.Q @ x, u_policy @ self.R @ u_policy)
        # extrapolation points: u_i, omega_i, rho_i, delta_i (`eq:deltai1`)
        N, L = P.c.shape
        u_i = actor.policy_at(self.Rinv, P.Bg, s.Wa, P.BgT_flat)
        sgu_i = P.Bg_cols[0] * u_i[:, :1]                    # Bg_i u_i, one input at a time
        for j in range(1, u_i.shape[1]):
            sgu_i += P.Bg_cols[j] * u_i[:, j:j + 1]
        omega_i = P.c + (P.A_flat @ s.theta).reshape(N, L) + sgu_i
        rho_i = critic.normalization_at(omega_i, s.Gamma, k.nu)
        delta_i = critic.bellman_error_at(omega_i, s.Wc, P.xQx, np.einsum("im,im->i", u_i @ self.R, u_i))
        return Evaluation(s, t, u, u_policy, f_hat, sgu_policy, omega, rho, delta, omega_i, rho_i, delta_i, sgu_i)

    def identifier_rates(self, x: np.ndarray, e: Evaluation) -> tuple[np.ndarray, np.ndarray]:
        """``(x_hat_dot, theta_dot)``: `eq:observer` and `eq:ThetaUpdate` (or the published
        code's parameter law)."""
        s, t, k, H = e.s, e.t, self.gains, self.history
        x_tilde = x - s.x_hat
        x_hat_dot = identifier.observer_rate(e.f_hat + t.g @ e.u, k.k_x, x_tilde)
        if self.laws == "paper":
            return x_hat_dot, identifier.parameter_rate(t.Y, x_tilde, s.theta, H.S, H.b, k.Gamma_theta, k.k_theta)
        return x_hat_dot, identifier.parameter_rate_published(s.theta, H.S, H.b, H.count, k.Gamma_theta, k.k_theta)

    def rates(self, x: np.ndarray, z: np.ndarray, time: float = 0.0) -> tuple[np.ndarray, np.ndarray, Evaluation | Point]:
        """``(z_dot, u, e)``: the controller's ODE at measured state ``x``; ``e`` holds the
        evaluated quantities (or the point) for :meth:`diagnostics`."""
        e = self.evaluate(x, z, time)
        s, k = e.s, self.gains
        x_hat_dot, theta_dot = self.identifier_rates(x, e)
        gamma_norm = critic.gamma_norm(s.Gamma, k.Gamma_bar)
        if self.laws == "paper":
            Gamma_dot = critic.gamma_rate(s.Gamma, e.omega, e.rho, k.beta, k.eta_c1, k.Gamma_bar, gamma_norm)
        else:
            Gamma_dot = critic.gamma_rate_published(s.Gamma, e.omega, e.rho, k.beta, k.Gamma_bar, gamma_norm)
        Wc_dot = critic.critic_rate(s.Gamma, e.omega, e.rho, e.delta, e.omega_i, e.rho_i, e.delta_i,
                                    k.eta_c1, k.eta_c2)
        if self.actor_law == "full":
            Wa_dot = actor.actor_rate(s.Wa, s.Wc, k.eta_a1, k.eta_a2, k.eta_c1, k.eta_c2,
                                      actor.g_sigma_wa(e.sgu_policy), e.omega, e.rho,
                                      actor.g_sigma_wa(e.sgu_i), e.omega_i, e.rho_i)
        else:
            Wa_dot = actor.actor_rate_reduced(s.Wa, s.Wc, k.eta_a1)
        z_dot = np.concatenate([x_hat_dot, theta_dot, Wc_dot, Wa_dot, Gamma_dot.ravel()])
        if not self.learning:                      # a frozen policy: nothing adapts
            z_dot[:] = 0.0
        return z_dot, e.u, e

    def parameter_jacobian(self) -> np.ndarray:
        """``d theta_dot / d theta_hat`` of `eq:ThetaUpdate` (read off its form
        `eq:ThetaHatDotAlt` in ``theta~``): ``-k_theta Gamma_theta S`` with
        ``S = sum_j Y_j' Y_j`` (divided by M in the published variant). It is the stiff part
        of the controller far from the origin, where ``S`` is large; the ``"imex"``
        integrator takes it implicitly."""
        k, H = self.gains, self.history
        if self.laws == "paper":
            return -k.k_theta * (k.Gamma_theta @ H.S)
        return -(k.k_theta / H.count) * (k.Gamma_theta @ H.S) if H.count else np.zeros((self.model.p, self.model.p))

    def diagnostics(self, e: Evaluation | Point) -> Diagnostics:
        """Recorded quantities from an evaluation ``e`` of :meth:`rates`: Bellman errors, the
        history stack's rank condition (`eq:RankCond`), and the matrices Gamma and
        ``sum_i w_i w_i'/rho_i / N`` (`eq:PEFreeCond`), whose eigenvalues the recorder takes
        in one batched call at the end of the run."""
        if isinstance(e, Point):
            e = self.evaluate(e.x, e.z, e.t)
        d = e.delta_i
        return Diagnostics(e.delta, float(np.sqrt(np.mean(d ** 2))) if len(d) else 0.0, self.history.lambda_min,
                           e.s.Gamma, critic.excitation_matrix(e.omega_i, e.rho_i))
