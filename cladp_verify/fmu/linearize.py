"""Linearization of an FMU plant at an operating point, from the FMU itself.

``A = d f / d x`` and ``B = d f / d u`` by central differences of the Model Exchange
derivatives. The step for variable ``z`` is ``h = REL_STEP * max(|z0|, |nominal|, 1)``;
with ``REL_STEP = 6e-6`` (about the cube root of machine epsilon) truncation and roundoff
errors balance at roughly 1e-10 relative for smooth models.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FMUError
from .system import SystemSpec, open_plant

REL_STEP = 6e-6


@dataclass(frozen=True)
class Linearization:
    """``xdot ~= A (x - x0) + B (u - u0)``, rows and columns named by ``states``/``inputs``."""

    A: np.ndarray
    B: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    x0: np.ndarray
    u0: np.ndarray
    f0: np.ndarray          # the derivatives at (x0, u0): zero at an equilibrium


def linearize(path: str | Path | SystemSpec, inputs: list[str], values: dict[str, float] | None = None,
              x0=None, u0=None, states: list[str] | None = None,
              structural: dict[str, int] | None = None) -> Linearization:
    """Linearize the FMU at ``path`` about ``(x0, u0)`` (default: the origin).

    Parameters
    ----------
    path : str or Path or SystemSpec
        The FMU, or a system of FMUs (:mod:`.system`). Its Model Exchange side is used whatever kind a run uses; a
        Co-Simulation-only FMU cannot be linearized and raises :class:`FMUError`.
    inputs : list of str
        Input variables, the columns of ``B``.
    values : dict, optional
        Parameters set before initialization (the true plant of the run).
    x0, u0 : array_like, optional
        Operating point, in the order of ``states`` and ``inputs``.
    states : list of str, optional
        The FMU state variables in the order wanted for the rows and columns of ``A``
        (default: the FMU's own order); array elements as ``x[k]``.
    structural : dict, optional
        FMI 3.0 structural parameters, set in Configuration Mode.
    """
    try:
        plant = open_plant(path, "ME", instance_name="linearization", structural=structural,
                           driven=(*inputs, *(values or {})))
    except FMUError as e:
        if "but not ME" in e.message:
            raise FMUError("linearization needs Model Exchange derivatives; this FMU offers "
                           "only Co-Simulation", file=str(path)) from None
        raise
    with plant:
        plant.setup(values)
        names = list(states) if states is not None else list(plant.info.states)
        perm = plant.state_order(names)
        if perm is None:
            missing = [s for s in names if s not in plant.info.states]
            raise FMUError(f"{', '.join(missing)} are not continuous states of the FMU "
                           f"(states: {', '.join(plant.info.states)})", file=str(path))
        n, m = len(names), len(inputs)
        x0 = np.zeros(n) if x0 is None else np.asarray(x0, float)
        u0 = np.zeros(m) if u0 is None else np.asarray(u0, float)
        usel = plant.select(list(inputs), key="inputs")
        f = lambda x, u: plant.rates_at(perm, usel, x, u)

        def step(name, z):
            nominal = plant.info.element(name).nominal or 1.0
            return REL_STEP * max(abs(z), abs(nominal), 1.0)

        A = np.empty((n, n))
        for j in range(n):
            h = step(names[j], x0[j])
            dx = np.zeros(n); dx[j] = h
            A[:, j] = (f(x0 + dx, u0) - f(x0 - dx, u0)) / (2 * h)
        B = np.empty((n, m))
        for j in range(m):
            h = step(inputs[j], u0[j])
            du = np.zeros(m); du[j] = h
            B[:, j] = (f(x0, u0 + du) - f(x0, u0 - du)) / (2 * h)
        f0 = f(x0, u0)
    return Linearization(A, B, tuple(names), tuple(inputs), x0, u0, f0)
