"""The controller factory: the controller of a scenario, built from its law.

:func:`build` reads the scenario's :class:`~cladp_verify.laws.Law` and constructs its
implementation in one call, every option a constructor argument: the compiled kernel
(:class:`~cladp_verify.kernel.CompiledController`) when the law has one and the scenario
asks for it (``controller.kernel = "c"``), else the law's NumPy class; why the kernel was
not used goes into the run's notes. The simulation and the learning-FMU export build
their controllers here.
"""
from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from . import kernel, laws
from .baseline import Probing
from .controller import Controller, ControllerState
from .errors import BuildError, InputError
from .extrapolation import PointTerms
from .identifier import HistoryStack, Hold, SavitzkyGolay, Window, integral_coeffs, window
from .scenario import Scenario


def build(scn: Scenario, controller_class: type[Controller] | None = None, notes: list[str] | None = None, *,
          compiled: bool = True) -> tuple[Controller, np.ndarray]:
    """The controller of ``scn`` and its packed initial state. ``controller_class``
    replaces the law's NumPy class (the benchmarks' per-point reference); ``compiled=False``
    builds the NumPy controller whatever ``controller.kernel`` says. Why a requested
    compiled kernel was not used goes into ``notes``."""
    model, cfg = scn.model, scn.config
    law = laws.get(cfg.controller.algorithm)
    points = PointTerms.build(model, scn.points, scn.Q, np.linalg.inv(scn.R))
    stack = HistoryStack(cfg.history.size, model.n, model.p)
    args = (model, scn.Q, scn.R, scn.gains, points, stack, cfg.controller.laws, cfg.controller.actor)
    options = {"probe": probe(scn), "learning": cfg.controller.learning, **law.options,
               **{g: getattr(cfg.gains, g) for g in law.gains}}
    ctrl: Controller | None = None
    if controller_class is None and compiled and cfg.controller.kernel == "c":
        ctrl = _compiled(scn, law, args, options, notes if notes is not None else [])
    if ctrl is None:
        ctrl = (controller_class or implementation(law, scn.file))(*args, **options)
    return ctrl, initial_state(scn)


def hold(kind: str, integrator: str) -> Hold:
    """What the loops of :mod:`cladp_verify.simulation` hold over a master step
    (:data:`~cladp_verify.identifier.Hold`): in Co-Simulation the input (the FMU integrates
    itself with ``u`` held); in Model Exchange with ``euler`` or ``imex`` the plant's whole
    rate (its states take explicit Euler steps); with another integrator nothing (its
    stages evaluate the controller inside the step)."""
    if kind == "CS":
        return "input"
    return "rate" if integrator in ("euler", "imex") else "none"


def integral_steps(scn: Scenario) -> int:
    """The integral identifier's window ``history.integral_window`` in master steps."""
    cfg = scn.config
    return max(1, int(round(cfg.history.integral_window / cfg.dt)))


def sample_window(scn: Scenario) -> Window | None:
    """How the history stack's samples of ``scn`` are made (:func:`~cladp_verify.identifier.window`):
    None with the FMU's exact derivatives; the integral form with ``controller.identifier =
    "integral"``; else the Savitzky-Golay derivative, paired with the state and input of its
    instant as the loop applies them (:func:`hold`), or at the window's centre where that is
    the same instant (a multi-stage Model Exchange integrator) or the laws' variant says so
    (the published code's)."""
    cfg = scn.config
    dt, kind = cfg.dt, cfg.plant.kind
    held = hold(kind, cfg.plant.integrator)
    if cfg.controller.identifier == "integral":
        return window(integral_coeffs(integral_steps(scn), dt), dt, held)
    if cfg.controller.derivatives == "exact":
        return None
    h = cfg.history
    c = SavitzkyGolay(h.savgol_window, h.savgol_order, dt, scn.model.n).coeffs
    return window(c, dt, held, centred=held == "none" or laws.VARIANTS["laws"][cfg.controller.laws].centred)


def sampling(scn: Scenario) -> dict[str, Any]:
    """How the history stack's samples of ``scn`` are made, for the run's settings:
    ``source`` (``exact``: the FMU's derivatives; ``savitzky-golay``; ``integral``), and for
    a window its ``samples``, the ``hold`` of :func:`hold` and the ``pairing``
    (``centre``: the estimate with x and u at the window's centre; ``filtered``: with the
    model terms filtered by :func:`~cladp_verify.identifier.window`)."""
    cfg, win = scn.config, sample_window(scn)
    if win is None:
        return {"source": "exact"}
    return {"source": "integral" if cfg.controller.identifier == "integral" else "savitzky-golay",
            "samples": win.size, "hold": hold(cfg.plant.kind, cfg.plant.integrator),
            "pairing": "centre" if win.centred else "filtered"}


def probe(scn: Scenario) -> Probing | None:
    """The probing signal of ``[probing]``, or None."""
    p = scn.config.probing
    if p is None:
        return None
    return Probing(tuple(p.amplitudes), tuple(p.frequencies), tuple(p.phases or ()), p.decay, p.off_time)


def initial_state(scn: Scenario) -> np.ndarray:
    """The packed initial controller state of ``[initial]`` and ``gains.Gamma0``."""
    ini, n = scn.config.initial, scn.model.n
    s0 = ControllerState(np.asarray(ini.x_hat if ini.x_hat is not None else np.zeros(n), float),
                         np.asarray(ini.theta, float), np.asarray(ini.Wc, float),
                         np.asarray(ini.Wa, float), scn.Gamma0.copy())
    return s0.pack()


def implementation(law: laws.Law, file: str | None = None) -> type[Controller]:
    """The NumPy class ``law.controller`` names (``"module:Class"``), imported now; an
    import that fails or a class that is not a :class:`Controller` is an
    :class:`InputError` on ``controller.algorithm``, in one line."""
    module, _, attr = law.controller.partition(":")
    where = f"the law {law.name!r} (from {law.origin}): its controller {law.controller!r}"
    try:
        cls = getattr(importlib.import_module(module), attr)
    except Exception as e:  # noqa: BLE001 - any fault of the law's module, said in one line
        raise InputError(f"{where} cannot be imported: {type(e).__name__}: {laws.one_line(e)}", file=file,
                         key=laws.KEY) from None
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise InputError(f"{where} is not a subclass of cladp_verify.controller.Controller", file=file, key=laws.KEY)
    return cls


def _compiled(scn: Scenario, law: laws.Law, args: tuple, options: dict[str, Any], notes: list[str]
              ) -> kernel.CompiledController | None:
    """The :class:`~cladp_verify.kernel.CompiledController`, or None (with the reason in
    ``notes``) when the law has no compiled kernel, there is no C compiler or the kernel
    cannot be built."""
    cfg = scn.config
    if law.kernel is None:
        notes.append(f'controller.kernel = "c" but the law {law.name!r} has no compiled kernel; the NumPy controller '
                     'ran')
        return None
    if not kernel.available():
        notes.append('controller.kernel = "c" but no C compiler was found (set CC); the NumPy controller ran')
        return None
    try:
        return kernel.CompiledController(*args, limits=(cfg.plant.divergence_limit, cfg.controller.divergence_limit),
                                         window=sample_window(scn), sample_from=cfg.history.start, **options)
    except (BuildError, OSError) as e:          # OSError: the kernel's C file or the cache cannot be read or written
        notes.append(f"the compiled controller kernel could not be built; the NumPy controller ran ({e})")
        return None
