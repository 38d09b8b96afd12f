"""The co-simulation master: the controller steps alongside the FMU plant.

Model Exchange (:func:`_run_me`): the plant's derivatives are integrated jointly with the
controller's states by one of :mod:`cladp_verify.integrators`. Co-Simulation
(:func:`_run_cs`): the FMU advances itself over each communication step with the input
held, while the controller advances its own states over the same step with the measured
state held. Both loops share :class:`_Run` (the controller, its integrator, recording,
sampling for the history stack and the divergence check); time is ``k*dt`` from the
integer step count.
"""
from __future__ import annotations

import time as _time
from dataclasses import dataclass

import numpy as np

from . import __version__, controllers, critic, integrators
from .controller import Controller, ControllerState, Diagnostics
from .errors import FMUCallError
from .fmu.plant import Plant, RawCalls
from .identifier import HistoryStack, SavitzkyGolay
from .integrators import Stiff
from .kernel import CompiledController
from .results import Failure, Final, HistoryStackSummary, Names, Results, ScenarioInfo, Settings
from .scenario import Scenario

MAX_RECORDS = 5000


class Recorder:
    """Preallocated time series, one row every ``every`` steps. The rows are one flat
    array (``flat``, columns in the order of :data:`COLUMNS`) so that the compiled kernel
    writes a whole row in place; ``data`` holds a view per quantity."""

    def __init__(self, n_rows: int, n: int, m: int, p: int, L: int):
        self.k = 0
        shapes = {"t": (), "x": (n,), "u": (m,), "x_hat": (n,), "theta": (p,), "Wc": (L,), "Wa": (L,),
                  "bellman_error": (), "bellman_error_points_rms": (), "history_lambda_min": (),
                  "Gamma": (L, L), "excitation_matrix": (L, L)}
        widths = [int(np.prod(s)) for s in shapes.values()]
        self.width = sum(widths)
        self.flat = np.full((n_rows, self.width), np.nan)
        self.data, a = {}, 0
        for (key, shape), w in zip(shapes.items(), widths):
            self.data[key] = self.flat[:, a] if shape == () else self.flat[:, a:a + w].reshape((n_rows,) + shape)
            a += w

    def record(self, t: float, x, u, s: ControllerState, diag: Diagnostics) -> None:
        if self.k >= len(self.flat):
            return
        row = {"t": t, "x": x, "u": u, "x_hat": s.x_hat, "theta": s.theta, "Wc": s.Wc, "Wa": s.Wa, **diag._asdict()}
        for key, arr in self.data.items():
            arr[self.k] = row[key]
        self.k += 1

    def next_row(self) -> int | None:
        """The address of the next free row, for the kernel to write (None when full)."""
        return self.flat.ctypes.data + self.k * self.width * 8 if self.k < len(self.flat) else None

    def series(self) -> dict[str, np.ndarray]:
        """The recorded rows; ``||Gamma||``, its smallest eigenvalue and the excitation
        ``lambda_min(sum_i w_i w_i'/rho_i)/N`` come from batched eigenvalue calls here."""
        out = {key: arr[:self.k].copy() for key, arr in self.data.items()
               if key not in ("Gamma", "excitation_matrix")}
        g = critic.eigenvalue_range(self.data["Gamma"][:self.k])
        out["gamma_norm"], out["gamma_min"] = g[:, 1], g[:, 0]
        out["excitation"] = critic.eigenvalue_range(self.data["excitation_matrix"][:self.k])[:, 0]
        return out


class Sampler:
    """Feeds the history stack: Savitzky-Golay derivatives of the sampled states (available
    ``delay`` samples after the recorded instant), or the plant's exact derivative."""

    def __init__(self, scn: Scenario, stack: HistoryStack, dt: float):
        h = scn.config.history
        self.model, self.stack = scn.model, stack
        self.exact = scn.config.controller.derivatives == "exact"
        self.start = h.start
        n, m = scn.model.n, scn.model.m
        self.sg = None if self.exact else SavitzkyGolay(h.savgol_window, h.savgol_order, dt, n)
        self.u_buf = np.zeros((h.savgol_window, m))
        self.x_buf = np.zeros((h.savgol_window, n))

    kernel = None     # a CompiledController, which keeps the window and the stack in C

    def sample(self, x: np.ndarray, u: np.ndarray, xdot: np.ndarray | None = None, t: float = np.inf) -> None:
        """Offer the measurement at time ``t`` (nothing before ``history.start``; the
        compiled kernel applies that rule itself)."""
        if self.kernel is not None and (xdot is not None or not self.exact):
            self.kernel.sample(x, u, xdot, t)
            return
        if t < self.start:
            return
        if self.exact:
            self._offer(x, u, xdot)
            return
        self.x_buf[:-1], self.u_buf[:-1] = self.x_buf[1:], self.u_buf[1:]
        self.x_buf[-1], self.u_buf[-1] = x, u
        d = self.sg.push(x)
        if d is not None:
            c = self.sg.delay
            self._offer(self.x_buf[-1 - c], self.u_buf[-1 - c], d)

    def _offer(self, x, u, xdot):
        t = self.model.terms(x)
        self.stack.offer(t.Y, xdot - t.f0 - t.g @ u)


class Diverged(Exception):
    """The run blew up; ``quantity`` names what (state, theta, Wc, Wa, x_hat, Gamma)."""

    def __init__(self, quantity: str, message: str):
        super().__init__(message)
        self.quantity = quantity


@dataclass
class _Run:
    """What the ME and CS loops share: the controller and its integrator, the recorder,
    the sampler of the history stack, and the limits of the divergence check."""

    scn: Scenario
    ctrl: Controller
    z0: np.ndarray
    integrator: integrators.Integrator
    rec: Recorder
    sampler: Sampler
    n_steps: int
    every: int
    progress: object = None
    t: float = 0.0
    fast: bool = False

    @property
    def dt(self) -> float:
        return self.scn.config.dt

    def check(self, x, z) -> None:
        cfg = self.scn.config
        _check(x, z, self.ctrl.layout, cfg.system.states, (cfg.plant.divergence_limit,
                                                            cfg.controller.divergence_limit), self.t)

    def record(self, k: int, x, u, z, e) -> None:
        if k % self.every == 0 or k == self.n_steps:
            self.rec.record(self.t, x, u, self.ctrl.layout.unpack(z), self.ctrl.diagnostics(e))

    def stiff(self, offset: int) -> Stiff | None:
        """The parameter block and its Jacobian, for integrators that take it implicitly
        (evaluated with the history stack the step's first stage saw)."""
        if not self.integrator.needs_jacobian:
            return None
        b = self.ctrl.layout.theta
        return Stiff(slice(b.start + offset, b.stop + offset), self.ctrl.parameter_jacobian())

    def tick(self, k: int) -> None:
        if self.progress is not None and k % 1000 == 0:
            self.progress(k, self.n_steps)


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


def _run_me(run: _Run, plant: Plant, xsel, usel) -> None:
    """Model Exchange: one ODE for the plant's continuous states and the controller's."""
    ctrl, nf, dt = run.ctrl, plant.n_states, run.dt
    order = plant.state_order(run.scn.state_vars)
    exact = run.sampler.exact and order is not None

    def rhs(tt, y):
        plant.set_states(y[:nf], tt)
        xm = plant.get(xsel)
        zd, u, e = ctrl.rates(xm, y[nf:], tt)
        plant.set(usel, u)
        return np.concatenate([plant.derivatives(), zd]), xm, u, e

    fun = lambda tt, yy: rhs(tt, yy)[0]
    y = np.concatenate([plant.get_states(), run.z0])
    for k in range(run.n_steps + 1):
        run.t = t = k * dt
        dy, x, u, e = rhs(t, y)
        run.check(x, y[nf:])
        run.record(k, x, u, y[nf:], e)
        if k == run.n_steps:
            return
        stiff = run.stiff(nf)
        run.sampler.sample(x, u, dy[:nf][order] if exact else None, t)
        y = me_step(plant, run.integrator, fun, t, y, dt, dy, stiff)
        run.tick(k)


def _run_cs(run: _Run, plant: Plant, xsel, usel) -> None:
    """Co-Simulation: the FMU steps itself; the controller's ODE with ``x`` held."""
    ctrl, dt, z = run.ctrl, run.dt, run.z0
    for k in range(run.n_steps + 1):
        run.t = t = k * dt
        x = plant.get(xsel)
        run.check(x, z)                                  # before any law uses them
        zd, u, e = ctrl.rates(x, z, t)
        run.record(k, x, u, z, e)
        if k == run.n_steps:
            return
        stiff = run.stiff(0)
        run.sampler.sample(x, u, None, t)
        plant.set(usel, u)
        z = run.integrator.step(lambda tt, zz, x=x: ctrl.rates(x, zz, tt)[0], t, z, dt, zd, stiff)
        plant.advance(dt, t)
        run.tick(k)


# ---- the compiled path: kernel and raw FMI calls, nothing allocated per step ----------

def _compiled_loop(run: _Run, plant: Plant) -> bool:
    """Whether the loop can run allocation-free: a compiled controller, a fixed-step
    explicit update (``euler`` or ``imex``) and, in Model Exchange, no event indicators
    (time and step events are still handled, through :func:`me_step`)."""
    return (isinstance(run.ctrl, CompiledController) and run.integrator.name in ("euler", "imex")
            and (plant.kind == "CS" or plant.info.event_indicators == 0))


class _Kernel:
    """The kernel calls of one run with their arguments fixed: the compiled controller's
    context, and the buffers of the measured state, input and controller state."""

    def __init__(self, run: _Run, x: np.ndarray, u: np.ndarray, z: np.ndarray, zd: np.ndarray):
        ctrl = run.ctrl
        self.run, self.ctrl, self.lib = run, ctrl, ctrl.lib
        self.x, self.u, self.z, self.zd = x, u, z, zd
        self.cp, self.xp, self.up = ctrl.ctx_ptr, x.ctypes.data, u.ctypes.data
        self.zp, self.zdp = z.ctypes.data, zd.ctypes.data
        self.theta_at = ctrl.layout.theta.start if run.integrator.name == "imex" else -1
        self.m = ctrl.model.m

    def rates(self, k: int, t: float) -> int | None:
        """The controller's rates into ``zd`` and ``u`` (and the recorder's row on a
        recording step); returns that row's address or None. A failed fast check is
        diagnosed by :func:`_check` (raising), a non-finite output by the NumPy reference."""
        run, ctrl = self.run, self.ctrl
        probe = ctrl.probe(t, self.m) if ctrl.probe is not None else None
        row = run.rec.next_row() if k % run.every == 0 or k == run.n_steps else None
        status = self.lib.cv_rates(self.cp, t, self.xp, self.zp, None if probe is None else probe.ctypes.data,
                                   self.zdp, self.up, row)
        if status:
            self.recover(t, row)
        return row

    def recover(self, t: float, row) -> None:
        """After a nonzero status: :func:`_check` diagnoses a failed divergence check (it
        raises); a value that is not finite goes to the NumPy controller, whose rates (or
        whose error) replace the kernel's, and whose diagnostics fill the recorder's row."""
        run, ctrl = self.run, self.ctrl
        run.check(self.x, self.z)
        if not (np.isfinite(self.zd).all() and np.isfinite(self.u).all()):
            zd, u, e = ctrl.reference_rates(self.x, self.z.copy(), t)
            self.zd[:], self.u[:] = zd, u
            if row is not None:
                run.rec.record(t, self.x.copy(), self.u.copy(), ctrl.layout.unpack(self.z.copy()), ctrl.diagnostics(e))
                run.rec.k -= 1                   # committed by the loop, as a kernel-written row

    def sample(self, t: float, xdot_address=None) -> None:
        if self.lib.cv_sample(self.cp, t, self.xp, self.up, xdot_address) < 0:
            self.ctrl.raise_at_sample(self.x, xdot_address is None)


def _run_me_compiled(run: _Run, plant: Plant, xsel, usel) -> None:
    """:func:`_run_me` with the compiled kernel and raw FMI calls into fixed buffers."""
    ctrl, nf, dt = run.ctrl, plant.n_states, run.dt
    y = np.concatenate([plant.get_states(), run.z0])
    dy = np.zeros_like(y)
    x, u = np.zeros(len(xsel)), np.zeros(ctrl.model.m)
    io = RawCalls(plant, xsel, usel, x, u, y, dy)
    K = _Kernel(run, x, u, y[nf:], dy[nf:])
    order = plant.state_order(run.scn.state_vars)
    exact = run.sampler.exact and order is not None
    xdot = np.zeros(len(order)) if exact else None
    theta_at = nf + K.theta_at if K.theta_at >= 0 else -1
    lib, cp, yp, dyp, size = K.lib, K.cp, y.ctypes.data, dy.ctypes.data, len(y)

    def fun(tt, yy):                                  # for steps with a time event (me_step)
        plant.set_states(yy[:nf], tt)
        zd, uu, _ = ctrl.rates(plant.get(xsel), yy[nf:], tt)
        plant.set(usel, uu)
        return np.concatenate([plant.derivatives(), zd])

    for k in range(run.n_steps + 1):
        run.t = t = k * dt
        io.read_x()
        row = K.rates(k, t)
        io.write_u()
        io.derivatives()
        if k == run.n_steps or plant.next_event_time is not None:
            if not np.isfinite(dy[:nf]).all():
                raise plant.non_finite_derivatives(t)
            if row is not None:
                run.rec.k += 1
            if k == run.n_steps:
                return
            stiff = run.stiff(nf)
            K.sample(t, np.take(dy[:nf], order, out=xdot).ctypes.data if exact else None)
            y[:] = me_step(plant, run.integrator, fun, t, y, dt, dy.copy(), stiff)
            run.tick(k)
            continue
        if theta_at >= 0:
            lib.cv_imex_prepare(cp, dt)               # J from the stack this step's rates saw
        if lib.cv_advance(cp, yp, dyp, size, dt, theta_at, nf):
            raise plant.non_finite_derivatives(t)
        if row is not None:
            run.rec.k += 1
        K.sample(t, np.take(dy[:nf], order, out=xdot).ctypes.data if exact else None)
        io.set_states(t + dt)
        if io.completed_step():
            fun(t + dt, y)                            # inputs and states at the event
            if plant.handle_event():
                y[:nf] = plant.get_states()
        run.tick(k)


def _run_cs_compiled(run: _Run, plant: Plant, xsel, usel) -> None:
    """:func:`_run_cs` with the compiled kernel and raw FMI calls into fixed buffers: per
    step, one kernel call (``cv_step_cs``: rates, sampler, update) between reading the
    state and stepping the FMU. A nonzero status is handled as in :meth:`_Kernel.rates`,
    and the rest of that step is then done call by call."""
    dt, ctrl, rec = run.dt, run.ctrl, run.rec
    z = np.array(run.z0, dtype=float)
    zd = np.zeros_like(z)
    x, u = np.zeros(len(xsel)), np.zeros(ctrl.model.m)
    io = RawCalls(plant, xsel, usel, x, u)
    K = _Kernel(run, x, u, z, zd)
    lib, cp, size, theta_at = K.lib, K.cp, len(z), K.theta_at
    step, xp, zp, zdp, up = lib.cv_step_cs, K.xp, K.zp, K.zdp, K.up
    read_x, write_u, do_step, every, n_steps = io.read_x, io.write_u, io.do_step, run.every, run.n_steps
    probe = ctrl.probe
    for k in range(n_steps + 1):
        run.t = t = k * dt
        read_x()
        row = rec.next_row() if k % every == 0 or k == n_steps else None
        pr = probe(t, K.m) if probe is not None else None
        status = step(cp, t, xp, zp, None if pr is None else pr.ctypes.data, zdp, up, row, dt, theta_at,
                      k == n_steps)
        if status in (1, 2):                          # the divergence check comes first, as in _run_cs
            K.recover(t, row)
        if row is not None:
            rec.k += 1
        if status == 3:                               # after the row, as the sampler raises in _run_cs
            ctrl.raise_at_sample(x, True)
        if k == n_steps:
            return
        if status:
            if theta_at >= 0:
                lib.cv_imex_prepare(cp, dt)
            K.sample(t)
            lib.cv_advance(cp, zp, zdp, size, dt, theta_at, 0)
        write_u()
        do_step(t, dt)
        if k % 1000 == 0:
            run.tick(k)


_LOOPS = {"ME": _run_me, "CS": _run_cs}
_COMPILED_LOOPS = {"ME": _run_me_compiled, "CS": _run_cs_compiled}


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
    run = _Run(scn, ctrl, z, integrators.make(cfg.plant.integrator, cfg.plant.rtol, cfg.plant.atol),
               Recorder(n_steps // every + 2, model.n, model.m, model.p, model.L),
               Sampler(scn, ctrl.history, cfg.dt), n_steps, every, progress)
    compiled = isinstance(ctrl, CompiledController)
    if compiled:
        run.sampler.kernel = ctrl
    failure = None
    wall = _time.perf_counter()
    plant = Plant(scn.fmu_path, cfg.plant.kind, structural=cfg.plant.structural)
    try:
        start, later = _initial_values(scn, plant)
        plant.setup(start)
        if later:                                   # states without a start value (initial = calculated)
            x = plant.get_states()
            x[list(later)] = list(later.values())
            plant.set_states(x)
        xsel, usel = plant.select(scn.state_vars, "plant.variables"), plant.select(scn.input_vars, "plant.variables")
        run.fast = _compiled_loop(run, plant)
        (_COMPILED_LOOPS if run.fast else _LOOPS)[cfg.plant.kind](run, plant, xsel, usel)
    except FMUCallError as err:
        failure = Failure("fmu_error", str(err), err.time, _last(run.rec, "x"), call=err.call)
    except Diverged as err:
        failure = Failure("diverged", str(err), run.t, _last(run.rec, "x"), quantity=err.quantity)
    except (ArithmeticError, np.linalg.LinAlgError, ValueError, TypeError) as err:
        # e.g. x2*sin(x1)/x1 at x1 = 0, or x1^(4/3) at x1 < 0 (complex): named with the point and the time
        failure = Failure("numerical", f"at t = {run.t:.6g}: {err}" if isinstance(err, ArithmeticError) and
                          "at x =" in str(err) else f"the model's expressions or the update laws could not be "
                          f"evaluated at t = {run.t:.6g} near x = {_last(run.rec, 'x')}: {type(err).__name__}: {err}",
                          run.t, _last(run.rec, "x"))
    except KeyboardInterrupt:
        failure = Failure("interrupted", f"interrupted (Ctrl-C) at t = {run.t:.6g}; the results so far are kept",
                          run.t, _last(run.rec, "x"))
    finally:
        plant.close()
    wall = _time.perf_counter() - wall
    settings = _settings(scn, run)
    modes = _x0_modes(scn, plant)
    settings.x0_written = {"start_values": [v for v, ok in modes if ok],
                           "continuous_states": [v for v, ok in modes if not ok]}
    settings.kernel, settings.fast_loop = ("c" if compiled else "numpy"), run.fast
    final = _final(series := run.rec.series(), ctrl.history)
    final.events = plant.events
    return Results(scenario=ScenarioInfo(**scn.describe()), status="completed" if failure is None else "failed",
                   series=series, final=final,
                   settings=settings, fmu={**plant.info.as_dict(), "kind_used": cfg.plant.kind},
                   failure=failure, wall_time=wall, warnings=list(scn.warnings) + notes, names=names(scn, plant.info))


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


def _final(series: dict, stack: HistoryStack) -> Final:
    last = {key: (arr[-1] if len(arr) else None) for key, arr in series.items()}
    return Final(time=last["t"], state=last["x"], critic_weights=last["Wc"], actor_weights=last["Wa"],
                 parameters=last["theta"], observer_state=last["x_hat"], gamma_norm=last["gamma_norm"],
                 excitation=last["excitation"],
                 history_stack=HistoryStackSummary(stack.count, stack.size, stack.replacements, stack.lambda_min))


def _settings(scn: Scenario, run: _Run) -> Settings:
    cfg = scn.config
    name = cfg.plant.integrator
    return Settings(dt=cfg.dt, duration=cfg.duration, steps=run.n_steps, record_every=run.every, kind=cfg.plant.kind,
                    integrator=name if cfg.plant.kind == "ME" else f"fmu internal + controller {name}",
                    laws=cfg.controller.laws, actor=cfg.controller.actor, derivatives=cfg.controller.derivatives,
                    learning=cfg.controller.learning, algorithm=cfg.controller.algorithm,
                    extrapolation_points=len(scn.points), point_design=scn.design, toolkit_version=__version__)


def _last(rec: Recorder, key: str):
    return rec.data[key][rec.k - 1].tolist() if rec.k else None


def _check(x, z, lay, names, limits, t):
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
              record: list[str] | None = None) -> dict[str, np.ndarray]:
    """The FMU alone, with constant ``inputs``: the same plant contract and, in Model
    Exchange, the same event-aware master step (:func:`me_step`) as a closed-loop run.
    Returns ``t``, the recorded variables (default: the continuous states in ME, the
    outputs in CS) at every master step, and ``events``, the number of events handled."""
    plant = Plant(path, kind, instance_name="open-loop", structural=structural)
    integ = integrators.make(integrator)
    n_steps = int(round(duration / dt))
    with plant:
        plant.setup(dict(parameters or {}))
        names = record or (list(plant.info.states) if kind == "ME" else plant.info.expanded(plant.info.outputs))
        sel = plant.select(names)
        usel = plant.select(list(inputs or {}))
        u = np.array(list((inputs or {}).values()), float)
        if len(u):
            plant.set(usel, u)
        out = np.empty((n_steps + 1, len(names)))
        nf = plant.n_states

        def fun(tt, y):
            plant.set_states(y, tt)
            return plant.derivatives()
        y = plant.get_states() if kind == "ME" else None
        for k in range(n_steps + 1):
            t = k * dt
            if kind == "ME":
                plant.set_states(y[:nf], t)
            out[k] = plant.get(sel)
            if k == n_steps:
                break
            if kind == "ME":
                y = me_step(plant, integ, fun, t, y, dt, fun(t, y))
            else:
                plant.advance(dt, t)
        return {"t": np.arange(n_steps + 1) * dt, **{n: out[:, j] for j, n in enumerate(names)},
                "events": plant.events}
