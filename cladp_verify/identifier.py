"""System identifier: state observer and concurrent-learning parameter update.

The update laws are pure functions on arrays. The history stack keeps the recorded
samples ``(Y_j, xdot_j - f0_j - g_j u_j)`` and their sums; the Savitzky-Golay
differentiator supplies ``xdot_j`` from sampled states, and :class:`Window` says how a
sample is made from a window of sampled states and inputs: the derivative estimate with
the model terms filtered as the plant saw them (:func:`window`), or the integral form of
Parikh, Kamalapurkar and Dixon (:func:`integral_coeffs`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np


def observer_rate(x_hat_model_rate: np.ndarray, k_x: np.ndarray, x_tilde: np.ndarray) -> np.ndarray:
    """`eq:observer`: ``x_hat_dot = f_hat + g u + k_x x_tilde``, so that the error obeys
    `eq:xtildedot`, ``x_tilde_dot = Y theta~ - k_x x_tilde``.

    ``x_hat_model_rate`` is ``f0(x) + Y(x) theta_hat + g(x) u`` at the measured state.
    """
    return x_hat_model_rate + k_x @ x_tilde


def parameter_rate(Y: np.ndarray, x_tilde: np.ndarray, theta: np.ndarray, S: np.ndarray,
                   b: np.ndarray, Gamma_theta: np.ndarray, k_theta: float) -> np.ndarray:
    """`eq:ThetaUpdate` (paper's law):
    ``theta_dot = Gamma_theta Y' x_tilde + Gamma_theta k_theta sum_j Y_j'(xdot_j - g_j u_j - Y_j theta)``.

    ``S = sum_j Y_j' Y_j`` and ``b = sum_j Y_j' (xdot_j - f0_j - g_j u_j)`` come from the
    history stack, so the sum costs O(p^2) whatever M is.
    """
    return Gamma_theta @ (Y.T @ x_tilde) + k_theta * (Gamma_theta @ (b - S @ theta))


def parameter_rate_published(theta: np.ndarray, S: np.ndarray, b: np.ndarray, M: int,
                             Gamma_theta: np.ndarray, k_theta: float) -> np.ndarray:
    """Published-code variant of `eq:ThetaUpdate`: observer term off, sum averaged over M:
    ``theta_dot = k_theta Gamma_theta (1/M) sum_j Y_j'(xdot_j - f0_j - g_j u_j - Y_j theta)``."""
    if M == 0:
        return np.zeros_like(theta)
    return (k_theta / M) * (Gamma_theta @ (b - S @ theta))


def min_eig(S: np.ndarray) -> float:
    """Smallest eigenvalue of a symmetric matrix (the quantity of `eq:RankCond`)."""
    return float(np.linalg.eigvalsh(S)[0]) if S.size else 0.0


class Stack(Protocol):
    """A history stack of `eq:RankCond` as the controller, the sampler and the results read
    it: :class:`HistoryStack`, or the compiled kernel's
    :class:`~cladp_verify.kernel.KernelStack` over the same arrays."""

    size: int
    Y: np.ndarray
    d: np.ndarray
    S: np.ndarray
    b: np.ndarray

    @property
    def count(self) -> int: ...
    @property
    def replacements(self) -> int: ...
    @property
    def lambda_min(self) -> float: ...
    def offer(self, Yc: np.ndarray, dc: np.ndarray) -> bool: ...


@dataclass
class HistoryStack:
    """The history stack of `eq:RankCond`: at most ``size`` recorded samples.

    A candidate is appended while the stack is not full; afterwards it replaces the stored
    sample whose replacement gives the largest ``lambda_min(sum_j Y_j' Y_j)``, and only if
    that is larger than the current one. All M replacements are tested in one batched
    eigenvalue call.
    """

    size: int
    n: int
    p: int
    Y: np.ndarray = field(init=False)
    d: np.ndarray = field(init=False)
    count: int = 0
    replacements: int = 0

    def __post_init__(self):
        self.Y = np.zeros((self.size, self.n, self.p))
        self.d = np.zeros((self.size, self.n))
        self._YtY = np.zeros((self.size, self.p, self.p))
        self.S = np.zeros((self.p, self.p))
        self.b = np.zeros(self.p)
        self.lambda_min = 0.0

    def offer(self, Yc: np.ndarray, dc: np.ndarray) -> bool:
        """Offer sample ``(Y_c, d_c)`` with ``d_c = xdot_c - f0_c - g_c u_c``; True if stored."""
        YtYc = Yc.T @ Yc
        if self.count < self.size:
            j = self.count
            self.count += 1
        else:
            trial = self.S[None] - self._YtY + YtYc[None]
            lam = np.linalg.eigvalsh(trial)[:, 0]
            j = int(np.argmax(lam))
            if lam[j] <= self.lambda_min * (1 + 1e-12):
                return False
            self.replacements += 1
        self.Y[j], self.d[j], self._YtY[j] = Yc, dc, YtYc
        self._recompute()
        return True

    def _recompute(self):
        k = self.count
        self.S = self._YtY[:k].sum(axis=0)
        self.b = np.einsum("jnp,jn->p", self.Y[:k], self.d[:k])
        self.lambda_min = min_eig(self.S)


def savgol_derivative_coeffs(window: int, order: int, dt: float) -> np.ndarray:
    """The weights of the centred Savitzky-Golay first derivative: fit a polynomial of
    ``order`` by least squares to ``window`` samples ``dt`` apart and differentiate it at the
    centre sample, ``x'(t_c) ~ sum_j c_j x(t_j)`` (oldest sample first). The weights are the
    minimum-norm solution of ``A c = e_1 / dt`` with the Vandermonde ``A_kj = s_j^k``,
    ``s_j = j - (window - 1)/2`` (what ``scipy.signal.savgol_coeffs(window, order, deriv=1,
    delta=dt, use="dot")`` computes, bit for bit, without importing ``scipy.signal``, which
    took about 1 s of every process's start-up)."""
    half = window // 2
    s = np.arange(-half, window - half, dtype=float)
    A = s ** np.arange(order + 1).reshape(-1, 1)
    rhs = np.zeros(order + 1)
    rhs[1] = 1.0 / dt
    return np.linalg.lstsq(A, rhs, rcond=None)[0]


class SavitzkyGolay:
    """Derivative of sampled states by a Savitzky-Golay filter (:func:`savgol_derivative_coeffs`).

    The derivative at a sample is available ``(window - 1) / 2`` samples later, because the
    filter is centred: it uses samples before and after the recorded instant.
    """

    def __init__(self, window: int, order: int, dt: float, n: int):
        if window % 2 == 0 or window <= order:
            raise ValueError("the window must be odd and longer than the polynomial order")
        self.window, self.delay = window, (window - 1) // 2
        # coefficients for the centre sample, in the order oldest -> newest
        self.coeffs = savgol_derivative_coeffs(window, order, dt)
        self.buf = np.zeros((window, n))
        self.count = 0

    def push(self, x: np.ndarray) -> np.ndarray | None:
        """Add the newest sample; return the derivative at the sample ``delay`` steps back,
        once the window is full, else None."""
        self.buf[:-1] = self.buf[1:]
        self.buf[-1] = x
        self.count += 1
        if self.count < self.window:
            return None
        return self.coeffs @ self.buf


def integral_coeffs(steps: int, dt: float) -> np.ndarray:
    """The weights on the ``steps + 1`` sampled states of a window ``Delta = steps dt`` long
    that give ``(x(t) - x(t - Delta)) / Delta`` (oldest sample first): integral concurrent
    learning (Parikh, Kamalapurkar and Dixon, "Integral concurrent learning: adaptive control
    with parameter convergence using finite excitation", 2019: the dynamics integrated over
    the window, ``x(t) - x(t - Delta) = int f0 + (int Y) theta + int g u``, in place of
    `eq:ThetaUpdate`'s ``xdot_j``), divided by ``Delta`` so that a sample is a window mean
    and the gains keep their meaning (their ``k_CL`` is ``k_theta / Delta^2``)."""
    if steps < 1:
        raise ValueError("the integral window must be at least one step long")
    c = np.zeros(steps + 1)
    c[0], c[-1] = -1.0 / (steps * dt), 1.0 / (steps * dt)
    return c


#: How the master holds what the plant integrates over a step (:func:`window`): ``rate``
#: the plant's whole rate (a Model Exchange plant stepped by explicit Euler), ``input`` the
#: input only (Co-Simulation: the FMU integrates itself with ``u`` held), ``none`` nothing
#: (a multi-stage integrator evaluates the input inside the step).
Hold = Literal["rate", "input", "none"]
HOLDS: tuple[str, ...] = ("rate", "input", "none")


@dataclass(frozen=True)
class Window:
    """How one sample ``(Y_c, d_c)`` of the history stack (`eq:RankCond`) is made from the
    last ``W`` sampled states ``x_k``, inputs ``u_k`` and model terms ``f0_k``, ``Y_k``,
    ``g_k`` (oldest first):

    ``Y_c = sum_k b_k Y_k``, ``d_c = sum_k c_k x_k - sum_k b_k f0_k - sum_k g_k (now_k u_k + prev_k u_(k-1))``.

    ``centred``: the published code's pairing instead, ``Y_c = Y(x_m)``,
    ``d_c = sum_k c_k x_k - f0(x_m) - g(x_m) u_m`` at the window's centre ``m``.
    """

    c: np.ndarray
    b: np.ndarray
    now: np.ndarray
    prev: np.ndarray
    centred: bool = False

    @property
    def size(self) -> int:
        return len(self.c)


def window(c: np.ndarray, dt: float, hold: Hold, centred: bool = False) -> Window:
    """The :class:`Window` of the weights ``c`` on sampled states (``sum_k c_k x_k``
    estimates a state derivative or, for :func:`integral_coeffs`, a window mean of it).

    Pairing each derivative estimate with the same instant (`eq:ThetaUpdate`'s
    ``xdot_j - f0_j - g_j u_j = Y_j theta``): since ``sum_k c_k = 0``,
    ``sum_k c_k x_k = sum_i a_i (1/dt) int_(t_i)^(t_(i+1)) xdot`` with ``a_i = dt sum_(j>i) c_j``,
    so ``sum_k c_k x_k = sum_i a_i (mean over step i of f0 + Y theta + g u)`` exactly, and
    every model term is filtered by those ``a_i`` over what the plant integrated in each
    step. With ``hold = "rate"`` (explicit Euler: the rate at ``t_i`` is the step's rate) the
    step means are the values at ``t_i`` and the sample is exact; with ``"input"`` (``u_i``
    held, the state continuous) the means of ``f0``, ``Y`` and ``g`` are trapezoids and ``u``
    is ``u_i``; with ``"none"`` every mean is a trapezoid. The trapezoids err by O(dt^2).
    Pairing the centred estimate with ``u`` at the centre instead errs by
    ``g (u_m - u_(m-1)) / 2``, O(dt) (:attr:`Window.centred`, the published code's); with
    ``hold = "none"`` and a Savitzky-Golay ``c`` it is exact to the filter's order, and the
    caller chooses it."""
    c = np.asarray(c, float)
    W = len(c)
    if centred:
        e = np.zeros(W)
        e[(W - 1) // 2] = 1.0
        return Window(c, e, e, np.zeros(W), True)
    a = np.zeros(W)
    a[:-1] = dt * np.cumsum(c[::-1])[::-1][1:]          # a_i = dt sum_(j>i) c_j; a_(W-1) = 0
    before = np.concatenate([[0.0], a[:-1]])            # a_(k-1), a_(-1) = 0
    if hold == "rate":
        return Window(c, a, a, np.zeros(W))
    trapezoid = 0.5 * (a + before)
    if hold == "input":
        return Window(c, trapezoid, 0.5 * a, 0.5 * before)
    if hold == "none":
        return Window(c, trapezoid, trapezoid, np.zeros(W))
    raise ValueError(f"unknown hold {hold!r}; the holds are {', '.join(HOLDS)}")
