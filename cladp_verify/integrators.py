"""Integrators of the co-simulation master: one step of ``y' = fun(t, y)`` over a master
step ``dt``, given ``k1 = fun(t, y)`` already evaluated (the master needs it anyway for
recording and sampling, so no integrator evaluates it twice).

Each integrator is a small object that declares what it is (as scipy's ``OdeSolver`` and
diffrax's solvers do): its ``order``, whether it is ``explicit``, whether it is
``adaptive`` (error-controlled substeps inside the master step), and whether it needs the
Jacobian of the stiff parameter block. The names of :data:`INTEGRATORS` are the values of
``plant.integrator``; they are written nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass(frozen=True)
class Stiff:
    """The block of ``y`` taken implicitly by ``imex`` (the parameter estimates) and its
    Jacobian ``J = d theta_dot / d theta_hat`` (`eq:ThetaUpdate`: ``-k_theta Gamma_theta S``)."""

    block: slice
    J: np.ndarray


class Integrator:
    """One master step. Subclasses set the class data and implement :meth:`step`."""

    name: ClassVar[str]
    summary: ClassVar[str]                           # one line, for the scenario reference
    order: ClassVar[int]
    explicit: ClassVar[bool]
    adaptive: ClassVar[bool] = False
    needs_jacobian: ClassVar[bool] = False
    implicit_block: ClassVar[str | None] = None      # the one block taken implicitly, if any

    def step(self, fun, t: float, y: np.ndarray, dt: float, k1: np.ndarray, stiff: Stiff | None = None) -> np.ndarray:
        raise NotImplementedError

    @classmethod
    def explicit_in(cls, block: str) -> bool:
        """Whether the step is explicit in the named block of the controller's state
        (``Wa``, ``Wc``, ``theta``, ...): an explicit step is stable on a mode of rate
        ``lambda`` only for ``lambda dt`` below the method's bound."""
        return cls.explicit or (cls.implicit_block is not None and block != cls.implicit_block)


class Euler(Integrator):
    """Explicit Euler, ``y + dt k1``: the published code's integrator."""

    name, order, explicit = "euler", 1, True
    summary = "explicit Euler, as the published code"

    def step(self, fun, t, y, dt, k1, stiff=None):
        return y + dt * k1


class Imex(Integrator):
    """Explicit Euler except the parameter block, which takes a linearly implicit Euler
    step with its own Jacobian: ``y_b <- y_b + dt (I - dt J)^-1 k1_b``. For
    ``J = -k_theta Gamma_theta S`` this is stable for every step size, where explicit Euler
    needs ``dt * lambda_max < 2``."""

    name, order, explicit, needs_jacobian, implicit_block = "imex", 1, False, True, "theta"
    summary = "explicit Euler with a linearly implicit step on the parameter estimates, for a stiff identifier"

    def step(self, fun, t, y, dt, k1, stiff=None):
        out = y + dt * k1
        b, J = stiff.block, stiff.J
        out[b] = y[b] + dt * np.linalg.solve(np.eye(len(J)) - dt * J, k1[b])
        return out


class RK4(Integrator):
    """The classical fourth-order Runge-Kutta method at the fixed master step."""

    name, order, explicit = "rk4", 4, True
    summary = "classical Runge-Kutta 4 at the master step"

    def step(self, fun, t, y, dt, k1, stiff=None):
        k2 = fun(t + dt / 2, y + dt / 2 * k1)
        k3 = fun(t + dt / 2, y + dt / 2 * k2)
        k4 = fun(t + dt, y + dt * k3)
        return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class _SciPy(Integrator):
    """scipy's ``solve_ivp`` over each master step, with the scenario's ``rtol``/``atol``."""

    method: ClassVar[str]
    adaptive = True

    def __init__(self, rtol: float = 1e-8, atol: float = 1e-10):
        self.rtol, self.atol = rtol, atol

    def step(self, fun, t, y, dt, k1, stiff=None):
        from scipy.integrate import solve_ivp
        sol = solve_ivp(fun, (t, t + dt), y, method=self.method, rtol=self.rtol, atol=self.atol)
        if not sol.success:
            raise FloatingPointError(f"scipy solver ({self.method}) failed: {sol.message}")
        return sol.y[:, -1]


class RK45(_SciPy):
    """Dormand-Prince 5(4), explicit, error-controlled."""

    name, order, explicit, method = "scipy", 5, True, "RK45"
    summary = "scipy's adaptive RK45 over each master step"


class Radau(_SciPy):
    """Radau IIA of order 5, implicit: for stiff gains (large ``eta_c2``, ``eta_a2`` or
    ``k_theta``, as the sufficient conditions of `eq:conditions1` often demand)."""

    name, order, explicit, method = "radau", 5, False, "Radau"
    summary = "scipy's implicit Radau IIA over each master step, for stiff gains"


class BDF(_SciPy):
    """Variable-order (1 to 5) backward differentiation formulas, implicit."""

    name, order, explicit, method = "bdf", 1, False, "BDF"
    summary = "scipy's implicit variable-order BDF over each master step, for stiff gains"


INTEGRATORS: dict[str, type[Integrator]] = {c.name: c for c in (Euler, Imex, RK4, RK45, Radau, BDF)}
NAMES = tuple(INTEGRATORS)


def make(name: str, rtol: float = 1e-8, atol: float = 1e-10) -> Integrator:
    """The integrator named ``name`` (one of :data:`NAMES`)."""
    cls = INTEGRATORS[name]
    return cls(rtol, atol) if issubclass(cls, _SciPy) else cls()
