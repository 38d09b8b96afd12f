"""The co-simulation master: the controller steps alongside the FMU plant.

One loop per FMI kind. Model Exchange (:func:`_run_me`): the plant's derivatives are
integrated jointly with the controller's states, by one of :mod:`cladp_verify.integrators`
with the FMU's events handled inside each step (:func:`me_step`), or, with the compiled
kernel and ``euler`` or ``imex`` and no event indicators, updated in place in the kernel.
Co-Simulation (:func:`_run_cs`): the FMU advances itself over each communication step with
the input held, while the controller advances its own states over the same step with the
measured state held. Both loops reach the plant through the calls of
:meth:`Plant.exchange` (bound to buffers fixed for the run) and the controller through a
:class:`~cladp_verify.stepper.Stepper` (NumPy, compiled kernel, or none for
:func:`open_loop`), so the generic path and the allocation-free one are the same code;
time is ``k*dt`` from the integer step count.
"""
from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from . import __version__, controllers, integrators, layout
from .controller import Controller
from .errors import FMUCallError, InputError, Terminated
from .fmu.plant import Plant, Selection
from .fmu.system import open_plant
from .identifier import Stack
from .integrators import Stiff
from .kernel import CompiledController
from .recorder import MAX_RECORDS, Recorder
from .results import Failure, Final, HistoryStackSummary, Results, ScenarioInfo, Settings
from .scenario import Scenario
from .stepper import KernelStepper, NumpyStepper, OpenLoop, Sampler, Stepper
from .timeseries import Names

__all__ = ["MAX_RECORDS", "Recorder", "Sampler", "Diverged", "me_step", "simulate", "open_loop"]


class Diverged(Exception):
    """The run blew up; ``quantity`` names what (state, theta, Wc, Wa, x_hat, Gamma)."""

    def __init__(self, quantity: str, message: str):
        super().__init__(message)
        self.quantity = quantity


@dataclass
class _Run:
    """What a loop steps: the controller's side (a :class:`Stepper`, which holds the
    integrator and the recorder), the step and their number, and the time reached."""

    stepper: Stepper
    dt: float
    n_steps: int
    state_vars: list[str]
    exact: bool = False              # the history stack takes the plant's derivatives (ME)
    progress: Callable[[int, int], object] | None = None
    t: float = 0.0
    fast: bool = False

    def tick(self, k: int) -> None:
        if self.progress is not None and k % BLOCK == 0:
            self.progress(k, self.n_steps)


BLOCK = 1000               # Co-Simulation steps per call into C (the progress is told every BLOCK steps)
EVENT_TOL = 1e-10          # state events are located to this fraction of the master step
MAX_EVENTS_PER_STEP = 100


def _crossed(z0: np.ndarray, z1: np.ndarray) -> bool:
    """Whether an event indicator changed domain (FMI: an event is triggered when the
    domain ``z > 0`` changes to ``z <= 0`` or back)."""
    return bool(np.any((z0 > 0) != (z1 > 0)))


def me_step(plant: Plant, integrator: integrators.Integrator, fun, t: float, y: np.ndarray, dt: float,
            k1: np.ndarray, stiff: Stiff | None = None) -> np.ndarray:
    """One master step of the joint ODE ``y = [plant states, ...]`` in Model Exchange, from
    ``t`` to ``t + dt``, with the FMU's events handled inside it: a time event is stepped
    to exactly; a state event (an event indicator changing sign) is located by bisection to
    ``EVENT_TOL * dt``; a step event comes from ``completedIntegratorStep``. At each event
    the FMU runs its event iteration and may reset its states; the rest of ``y`` (the
    controller's states) integrates across it. Without events this is one integrator
    step and ``completedIntegratorStep``."""
    nf, t_end, h_rest = plant.n_states, t + dt, dt
    z0 = plant.event_indicators()
    for _ in range(MAX_EVENTS_PER_STEP):
        h, timed = h_rest, False
        te = plant.next_event_time
        if te is not None and t < te <= t_end + EVENT_TOL * dt:
            h, timed = te - t, True
        y1 = integrator.step(fun, t, y, h, k1, stiff)
        plant.set_states(y1[:nf], t + h)
        located = len(z0) and _crossed(z0, plant.event_indicators())
        if located:
            h, y1 = _locate(plant, integrator, fun, t, y, h, k1, stiff, z0)
            plant.set_states(y1[:nf], t + h)
        t, h_rest = (t_end, 0.0) if h == h_rest else (t + h, t_end - (t + h))
        if plant.completed_step() or located or timed:
            fun(t, y1)                                # inputs and states at the event
            if plant.handle_event():
                y1 = y1.copy()
                y1[:nf] = plant.get_states()
        if h_rest <= EVENT_TOL * dt:
            return y1
        y, k1 = y1, fun(t, y1)
        z0 = plant.event_indicators()
    raise FMUCallError(plant.info.file_name, "event handling", t,
                       f"more than {MAX_EVENTS_PER_STEP} events in one master step of {dt:g} s (chattering?); "
                       "reduce dt or check the model's event indicators")


def _locate(plant, integrator, fun, t, y, h, k1, stiff, z0):
    """The earliest sign change of an indicator within ``(0, h]``, by bisection on the step."""
    nf, lo, hi = plant.n_states, 0.0, h
    y_hi = None
    while hi - lo > EVENT_TOL * max(h, 1e-300):
        mid = 0.5 * (lo + hi)
        ym = integrator.step(fun, t, y, mid, k1, stiff)
        plant.set_states(ym[:nf], t + mid)
        if _crossed(z0, plant.event_indicators()):
            hi, y_hi = mid, ym
        else:
            lo = mid
    return hi, (y_hi if y_hi is not None else integrator.step(fun, t, y, hi, k1, stiff))


def _run_me(run: _Run, plant: Plant, xsel: Selection, usel: Selection) -> None:
    """Model Exchange: one ODE for the plant's continuous states and the controller's.

    Each step: the measured state, the controller's check and rates (and the recorder's
    row), the input, the plant's derivatives; then either the kernel's in-place update
    (:attr:`Stepper.in_place`, no event indicators, no time event in the step), or the
    sample and :func:`me_step` with the run's integrator. The plant's states are set at
    the step's time ``k*dt`` unless the in-place update just set them at ``t + dt``."""
    c, rec, dt, n_steps, nf = run.stepper, run.stepper.rec, run.dt, run.n_steps, plant.n_states
    y = np.concatenate([plant.get_states(), c.z0])
    dy = np.zeros_like(y)
    io = plant.exchange(xsel, usel, np.zeros(len(xsel)), np.zeros(len(usel)), y[:nf], dy[:nf])
    c.bind(io.x, io.u, y, dy, nf)
    order = plant.state_order(run.state_vars)
    xdot = np.zeros(len(order)) if run.exact and order is not None else None          # the sampler's x_dot
    in_place = c.in_place and plant.info.event_indicators == 0

    def fun(tt, yy):                                  # the integrator's stages and the events (me_step)
        plant.set_states(yy[:nf], tt)
        zd, uu = c.stage(tt, plant.get(xsel), yy[nf:])
        plant.set(usel, uu)
        return np.concatenate([plant.derivatives(), zd])

    current = False                                   # the plant's states are y[:nf] at time t
    for k in range(n_steps + 1):
        run.t = t = k * dt
        if not current:
            io.set_states(t)
        io.read_x()
        row = rec.due(k)
        c.rates(t, row)
        io.write_u()
        io.derivatives()
        if xdot is not None and order is not None:
            np.take(dy[:nf], order, out=xdot)
        if in_place and k < n_steps and plant.next_event_time is None:
            c.prepare(dt)
            if not c.advance(dt):
                raise plant.non_finite_derivatives(t)
            rec.commit(row)
            c.sample(t, xdot)                         # after the update: euler and imex read no rates again
            io.set_states(t + dt)
            current = True
            if io.completed_step():
                fun(t + dt, y)                        # inputs and states at the event
                if plant.handle_event():
                    y[:nf] = plant.get_states()
        else:
            if not np.isfinite(dy[:nf]).all():
                raise plant.non_finite_derivatives(t)
            rec.commit(row)
            if k == n_steps:
                return
            stiff = c.jacobian()
            c.sample(t, xdot)
            y[:] = me_step(plant, c.integrator, fun, t, y, dt, dy.copy(), stiff)
            current = False
        run.tick(k)


def _run_cs(run: _Run, plant: Plant, xsel: Selection, usel: Selection) -> None:
    """Co-Simulation: the FMU steps itself. Each step (:meth:`Stepper.cs_step`): read the
    state, the controller's step (:meth:`Stepper.step`: check, rates, row, sample, update
    with ``x`` held), write the input, the FMU's step. With the kernel's fast loop the
    steps are made in C, a block of :data:`BLOCK` steps per call (:class:`~cladp_verify.stepper.Blocks`;
    between blocks the progress is told and an interrupt is seen), a step that stops a
    block finished in Python; otherwise one call per step."""
    c, rec, dt, n_steps = run.stepper, run.stepper.rec, run.dt, run.n_steps
    z = np.array(c.z0, dtype=float)
    io = plant.exchange(xsel, usel, np.zeros(len(xsel)), np.zeros(len(usel)))
    c.bind(io.x, io.u, z, np.zeros_like(z), 0)
    blocks = c.cs_blocks(io, dt, n_steps)
    if blocks is not None:
        k = 0
        while k <= n_steps:
            end = min(n_steps + 1, (k + BLOCK - 1) // BLOCK * BLOCK + 1)     # up to and with a step k % BLOCK == 0
            run.t = k * dt
            k, status = blocks.run(k, end)
            if k < end:                                # the step k stopped the block: finished here
                run.t = k * dt
                blocks.finish(k, status)
                k += 1
            run.t = (k - 1) * dt
            if k == end and (k - 1) % BLOCK == 0 and k - 1 < n_steps:
                run.tick(k - 1)
        return
    step, every = c.cs_step(io), rec.every
    for k in range(n_steps + 1):
        run.t = t = k * dt
        step(t, dt, k % every == 0 or k == n_steps, k == n_steps)
        if k % BLOCK == 0 and k < n_steps:
            run.tick(k)


_LOOPS = {"ME": _run_me, "CS": _run_cs}


def simulate(scn: Scenario, progress=None, controller_class=None) -> Results:
    """Run scenario ``scn`` and return its :class:`Results` (status ``failed`` with the
    reason, time and last good state when the FMU fails or the run diverges). Gates,
    reference and verification are not part of a simulation (:mod:`cladp_verify.pipeline`
    adds them). ``controller_class`` exists for the benchmarks' straightforward reference."""
    cfg = scn.config
    n_steps = int(round(cfg.duration / cfg.dt))
    every = cfg.output.record_every or max(1, -(-n_steps // MAX_RECORDS))
    notes: list[str] = []
    try:
        ctrl, z = controllers.build(scn, controller_class, notes)
    except ArithmeticError as err:          # a model term that is not finite at an extrapolation point
        return _not_started(scn, Failure("numerical", f"at t = 0, before the first step: {err}", 0.0))
    model = scn.model
    rec = Recorder(layout.RECORDER_ROW.at(n=model.n, p=model.p, m=model.m, L=model.L), n_steps, every)
    run = _Run(_stepper(scn, ctrl, z, rec), cfg.dt, n_steps, list(scn.state_vars),
               cfg.controller.derivatives == "exact", progress)
    compiled = isinstance(ctrl, CompiledController)
    failure = None
    ignored: list[str] = []
    wall = _time.perf_counter()
    plant = open_plant(scn.plant_source, cfg.plant.kind, structural=cfg.plant.structural)
    try:
        start, later = _initial_values(scn, plant)
        plant.setup(start)
        if later:                                   # states without a start value (initial = calculated)
            x = plant.get_states()
            x[list(later)] = list(later.values())
            plant.set_states(x)
        xsel, usel = plant.select(scn.state_vars, "plant.variables"), plant.select(scn.input_vars, "plant.variables")
        ignored = _settle_x0(scn, plant, xsel)
        run.fast = run.stepper.in_place and (plant.kind == "CS" or plant.info.event_indicators == 0)
        _LOOPS[cfg.plant.kind](run, plant, xsel, usel)
    except FMUCallError as err:
        failure = Failure("fmu_error", str(err), err.time, _last(rec, "x"), call=err.call)
    except Diverged as err:
        failure = Failure("diverged", str(err), run.t, _last(rec, "x"), quantity=err.quantity)
    except (ArithmeticError, np.linalg.LinAlgError, ValueError, TypeError) as err:
        # e.g. x2*sin(x1)/x1 at x1 = 0, or x1^(4/3) at x1 < 0 (complex): named with the point and the time
        failure = Failure("numerical", f"at t = {run.t:.6g}: {err}" if isinstance(err, ArithmeticError) and
                          "at x =" in str(err) else f"the model's expressions or the update laws could not be "
                          f"evaluated at t = {run.t:.6g} near x = {_last(rec, 'x')}: {type(err).__name__}: {err}",
                          run.t, _last(rec, "x"))
    except KeyboardInterrupt as err:
        how = "SIGTERM" if isinstance(err, Terminated) else "Ctrl-C"
        failure = Failure("interrupted", f"interrupted ({how}) at t = {run.t:.6g}; the results so far are kept",
                          run.t, _last(rec, "x"))
    finally:
        plant.close()
    wall = _time.perf_counter() - wall
    settings = _settings(scn, run)
    modes = _x0_modes(scn, plant)
    settings.x0_written = {"start_values": [v for v, ok in modes if ok and v not in ignored],
                           "continuous_states": [v for v, ok in modes if not ok or v in ignored],
                           "start_values_ignored": ignored}
    settings.kernel, settings.fast_loop = ("c" if compiled else "numpy"), run.fast
    final = _final(series := rec.series(), ctrl.history)
    final.events = plant.events
    return Results(scenario=ScenarioInfo(**scn.describe()), status="completed" if failure is None else "failed",
                   series=series, final=final,
                   settings=settings, fmu={**plant.info.as_dict(), "kind_used": cfg.plant.kind},
                   failure=failure, wall_time=wall, warnings=list(scn.warnings) + notes, names=names(scn, plant.info))


def _stepper(scn: Scenario, ctrl: Controller, z0: np.ndarray, rec: Recorder) -> Stepper:
    """The controller's side of the loops: the compiled kernel's, or the NumPy controller's."""
    cfg = scn.config
    integ = integrators.make(cfg.plant.integrator, cfg.plant.rtol, cfg.plant.atol)
    check = partial(_check, lay=ctrl.layout, names=cfg.system.states,
                    limits=(cfg.plant.divergence_limit, cfg.controller.divergence_limit))
    if isinstance(ctrl, CompiledController):
        return KernelStepper(ctrl, integ, rec, z0, check)
    return NumpyStepper(ctrl, integ, rec, z0, check, Sampler(scn, ctrl.history, cfg.dt))


def _not_started(scn: Scenario, failure: Failure) -> Results:
    """The results of a run that failed before its first step."""
    return Results(scenario=ScenarioInfo(**scn.describe()), status="failed", series={}, final=Final(),
                   settings=Settings(dt=scn.config.dt, duration=scn.config.duration, toolkit_version=__version__),
                   fmu={"path": str(scn.fmu_path)}, failure=failure, warnings=list(scn.warnings))


def names(scn: Scenario, info) -> Names:
    """The names and FMU units of the run's columns."""
    unit = lambda v: info.element(v).unit if v in info.variables or "[" in v else None
    s = scn.config.system
    return Names(states=list(s.states), inputs=list(s.inputs), parameters=list(s.parameters),
                 basis=[str(b) for b in s.basis], state_variables=list(scn.state_vars),
                 input_variables=list(scn.input_vars), state_units=[unit(v) for v in scn.state_vars],
                 input_units=[unit(v) for v in scn.input_vars])


def _x0_modes(scn: Scenario, plant: Plant) -> list[tuple[str, bool]]:
    """Each state variable ``plant.x0`` is written to, and whether it takes a start value
    (else it is set with SetContinuousStates after initialization)."""
    if scn.config.plant.x0 is None:
        return []
    return [(v, plant.info.resolve(v)[0].accepts_start) for v in scn.state_vars]


def _settle_x0(scn: Scenario, plant: Plant, xsel: Selection) -> list[str]:
    """After initialization, the state variables read back against ``plant.x0`` (a start
    value the FMU ignored: issue 27). In Model Exchange a continuous state that did not
    take it is set with SetContinuousStates and read again; in Co-Simulation, or where
    that does not take either, :class:`InputError` on ``plant.x0`` names the variable, its
    ``causality`` and ``initial``, the value it started at and the parameters that look like
    start values. Returns the variables whose start value was ignored (and then set)."""
    x0 = scn.config.plant.x0
    if x0 is None:
        return []
    want = np.asarray(x0, float)
    # 1e-6: a Float32 variable of FMI 3.0 reads back rounded; a start value that was ignored is off by far more
    off = lambda got: [i for i in range(len(want)) if not abs(got[i] - want[i]) <= 1e-6 * max(1.0, abs(want[i]))]
    got = plant.get(xsel)
    bad = off(got)
    if not bad:
        return []
    states = list(plant.info.states)
    names = [scn.state_vars[i] for i in bad]
    if plant.kind == "ME" and all(v in states for v in names):
        x = plant.get_states()
        for i in bad:
            x[states.index(scn.state_vars[i])] = want[i]
        plant.set_states(x)
        got = plant.get(xsel)
        if not off(got):
            return names
        bad = off(got)
    i = bad[0]
    var = scn.state_vars[i]
    v = plant.info.element(var)
    like = plant.info.start_like_parameters(var)
    hint = (f"; the FMU's parameters {', '.join(like)} look like start values: set them in plant.parameters instead"
            if like else "")
    how = ("and a Co-Simulation FMU's states cannot be set" if plant.kind == "CS" else
           "and SetContinuousStates did not set it either" if var in states else "and it is not a continuous state")
    raise InputError(f"the FMU ignored plant.x0 for {var!r} (causality = {v.causality}, initial = "
                     f"{v.initial or 'unspecified'}): it starts at {got[i]:.10g} after initialization, not at "
                     f"{want[i]:.10g}, {how}{hint}; or leave plant.x0 out", file=scn.file, key="plant.x0")


def _initial_values(scn: Scenario, plant: Plant) -> tuple[dict, dict]:
    """The start values set before initialization (parameters, and ``x0`` where the
    variables take one), and ``{position in the state vector: value}`` for the states of
    ``x0`` that are set after it."""
    cfg = scn.config
    start, later = dict(cfg.plant.parameters), {}
    for (var, takes_start), value in zip(_x0_modes(scn, plant), cfg.plant.x0 or []):
        if takes_start:
            start[var] = value
        else:
            later[plant.info.states.index(var)] = value
    return start, later


def _final(series: dict, stack: Stack) -> Final:
    last = {key: (arr[-1] if len(arr) else None) for key, arr in series.items()}
    return Final(time=last["t"], state=last["x"], critic_weights=last["Wc"], actor_weights=last["Wa"],
                 parameters=last["theta"], observer_state=last["x_hat"], gamma_norm=last["gamma_norm"],
                 excitation=last["excitation"],
                 history_stack=HistoryStackSummary(stack.count, stack.size, stack.replacements, stack.lambda_min))


def requested_settings(scn: Scenario, **run) -> Settings:
    """The settings a run of ``scn`` is made with, as the scenario asks for them; ``run``
    adds what only a run knows (steps, recording). A run that ended before it could say
    (a supervised child that crashed) records these."""
    cfg = scn.config
    name = cfg.plant.integrator
    return Settings(dt=cfg.dt, duration=cfg.duration, kind=cfg.plant.kind,
                    integrator=name if cfg.plant.kind == "ME" else f"fmu internal + controller {name}",
                    laws=cfg.controller.laws, actor=cfg.controller.actor, derivatives=cfg.controller.derivatives,
                    identifier=cfg.controller.identifier, sampling=controllers.sampling(scn),
                    learning=cfg.controller.learning, algorithm=cfg.controller.algorithm,
                    extrapolation_points=len(scn.points), point_design=scn.design, toolkit_version=__version__,
                    **run)


def _settings(scn: Scenario, run: _Run) -> Settings:
    return requested_settings(scn, steps=run.n_steps, record_every=run.stepper.rec.every)


def _last(rec: Recorder, key: str):
    return rec.data[key][rec.k - 1].tolist() if rec.k else None


def _check(x, z, t, lay, names, limits):
    """Stop with a diagnosis naming the quantity when the measured state or any part of the
    controller's state is non-finite or beyond its scenario limit."""
    x_limit, w_limit = limits
    if (np.isfinite(x).all() and x @ x <= x_limit * x_limit and np.isfinite(z).all()
            and np.abs(z[:lay.Gamma.start]).max(initial=0.0) <= w_limit):
        return                                        # the common case, checked in one pass
    bad = ~np.isfinite(x)
    if bad.any():
        k = int(np.argmax(bad))
        raise Diverged("state", f"state {names[k]!r} read from the FMU is {x[k]} at t = {t:.6g}")
    nx = float(np.linalg.norm(x))
    if nx > x_limit:
        raise Diverged("state", f"||x|| = {nx:.3g} exceeded plant.divergence_limit = {x_limit:.3g} at t = {t:.6g}")
    s = lay.unpack(z)
    for label, value in (("parameter estimates theta", s.theta), ("critic weights Wc", s.Wc),
                         ("actor weights Wa", s.Wa), ("observer state x_hat", s.x_hat), ("gain Gamma", s.Gamma)):
        if not np.all(np.isfinite(value)):
            raise Diverged(label.split()[-1], f"{label} became non-finite at t = {t:.6g}")
        big = float(np.max(np.abs(value))) if value.size else 0.0
        if label != "gain Gamma" and big > w_limit:
            raise Diverged(label.split()[-1], f"{label} reached {big:.3g}, beyond controller.divergence_limit = "
                                              f"{w_limit:.3g}, at t = {t:.6g}")


def open_loop(path, kind: str, duration: float, dt: float, parameters: dict | None = None,
              structural: dict | None = None, inputs: dict | None = None, integrator: str = "rk4",
              record: list[str] | None = None, signal: Callable[[float], np.ndarray] | None = None,
              every: int = 1) -> dict[str, np.ndarray | int]:
    """The FMU alone, with constant ``inputs`` (``name -> value``) or, when ``signal`` is given,
    the inputs named by ``inputs``'s keys set to ``signal(t)`` at every step (and every stage
    of the ME integrator): the same plant contract and the same loops as a closed-loop run
    (:func:`_run_me`, :func:`_run_cs`), with a stepper that has no state
    (:class:`~cladp_verify.stepper.OpenLoop`). ``parameters`` are start values set before
    initialization. Returns ``t``, the recorded variables (default: the continuous states in
    ME, the outputs in CS) at every ``every``-th master step and the last, and ``events``,
    the number of events handled."""
    plant = open_plant(path, kind, instance_name="open-loop", structural=structural,
                       driven=(*(inputs or {}), *(parameters or {})))
    n_steps = int(round(duration / dt))
    with plant:
        plant.setup(dict(parameters or {}))
        names = record or (list(plant.info.states) if kind == "ME" else plant.info.expanded(plant.info.outputs))
        sel, usel = plant.select(names), plant.select(list(inputs or {}))
        rows = layout.Table("OPEN", (layout.Field("t", (), "time"), layout.Field("x", ("k",), "recorded"))).at(
            k=len(names))
        rec = Recorder(rows, n_steps, every)
        u = np.array(list((inputs or {}).values()), float)
        run = _Run(OpenLoop(integrators.make(integrator), rec, u, signal), dt, n_steps, names)
        _LOOPS[kind](run, plant, sel, usel)
        cols = rec.columns()
        return {"t": cols["t"], **{n: cols["x"][:, j] for j, n in enumerate(names)}, "events": plant.events}
