"""The controller as the master loops step it: one interface, three implementations.

The ME and CS loops of :mod:`cladp_verify.simulation` reach the controller only through a
:class:`Stepper`, over buffers fixed for the run (:meth:`Stepper.bind`): ``x`` the measured
state, ``u`` the input, ``y`` the vector the master integrates and ``dy`` its rate. In
Model Exchange ``y`` starts with the plant's ``offset`` continuous states; the controller's
packed state is ``z = y[offset:]`` (:data:`~cladp_verify.layout.CONTROLLER_STATE`).

- :class:`NumpyStepper`: the NumPy :class:`~cladp_verify.controller.Controller` (any law)
  with any integrator, the history stack fed by :class:`Sampler`.
- :class:`KernelStepper`: the compiled :class:`~cladp_verify.kernel.CompiledController`;
  its rates, recorder row, sampler and, with ``euler`` or ``imex``, its update run in the
  kernel on the fixed buffers (:attr:`Stepper.in_place`: nothing allocated per step), and
  a Co-Simulation master step is one C call (``cv_master_cs`` of ``templates/master.c``:
  the FMU's own calls around the kernel's ``cv_step_cs``), the CS loop itself a C call per
  block of steps (:class:`Blocks`, ``cv_run_cs``).
- :class:`OpenLoop`: no controller: the inputs held, the measured variables recorded.

A step's order is written once, in :meth:`Stepper.step` and :meth:`Stepper.cs_step`
(Co-Simulation; the kernel's fused forms follow it) and in the ME loop:
the divergence check and the rates at ``(t, x, z)``, the recorder's row, then the
Jacobian of ``imex``, the history stack's sample and the update.
"""
from __future__ import annotations

import ctypes
from collections.abc import Callable

import numpy as np

from .controller import Controller, ControllerState, Diagnostics
from .controllers import sample_window
from .fmu.plant import Exchange
from .identifier import SavitzkyGolay, Stack
from .integrators import Integrator, Stiff
from .kernel import CompiledController, PlantCalls
from .layout import Status
from .recorder import Recorder
from .scenario import Scenario

Check = Callable[[np.ndarray, np.ndarray, float], None]     # (x, z, t): raises Diverged
_FMI_ROLES = {Status.FMI_GET: "get", Status.FMI_SET: "set", Status.FMI_DO_STEP: "do_step"}   # Exchange's roles


def _row(t: float, x: np.ndarray, u: np.ndarray, s: ControllerState, d: Diagnostics) -> dict[str, object]:
    """The recorder's row by name (:data:`~cladp_verify.layout.RECORDER_ROW`)."""
    return {"t": t, "x": x, "u": u, **vars(s), **d._asdict()}


class Stepper:
    """The controller's side of a master step (see the module's docstring)."""

    in_place = False        # the update runs in the kernel on the fixed buffers (euler or imex)

    def __init__(self, integrator: Integrator, rec: Recorder, z0: np.ndarray):
        self.integrator, self.rec, self.z0 = integrator, rec, np.asarray(z0, float)

    def bind(self, x: np.ndarray, u: np.ndarray, y: np.ndarray, dy: np.ndarray, offset: int) -> None:
        """The run's buffers: measured state, input, integrated vector and its rate, and
        where the controller's state starts in them."""
        self.x, self.u, self.y, self.dy, self.offset = x, u, y, dy, offset
        self.z, self.zd = y[offset:], dy[offset:]

    # ---- what each implementation provides -----------------------------------------

    def rates(self, t: float, row: bool) -> None:
        """The divergence check, then ``zd`` and ``u`` at ``(t, x, z)``; with ``row`` the
        recorder's next row is written (the loop commits it)."""
        raise NotImplementedError

    def stage(self, t: float, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z_dot, u)`` at any point, in new arrays: for integrator stages and events."""
        raise NotImplementedError

    def sample(self, t: float, xdot: np.ndarray | None) -> None:
        """Offer ``(x, u)`` at ``t`` to the history stack (``xdot`` the plant's exact
        derivative, in the measured state's order, or None: the Savitzky-Golay window)."""
        raise NotImplementedError

    def jacobian(self) -> Stiff | None:
        """The stiff block of ``y`` and its Jacobian, for an integrator that takes it
        implicitly (``imex``), from the history stack the step's rates saw."""
        return None

    def prepare(self, dt: float) -> None:
        """Before the sample: what the in-place update needs from the stack the rates saw."""

    def advance(self, dt: float) -> bool:
        """The in-place update of ``y`` (only when :attr:`in_place`); False, leaving ``y``,
        when one of the plant's derivatives ``dy[:offset]`` is not finite."""
        raise NotImplementedError

    # ---- composed here, once ----------------------------------------------------------

    def hold(self, t: float, dt: float, stiff: Stiff | None) -> None:
        """Co-Simulation: ``z`` over ``dt`` with ``x`` held, by the run's integrator."""
        x = self.x.copy()
        z = self.integrator.step(lambda tt, zz: self.stage(tt, x, zz)[0], t, self.z.copy(), dt, self.zd.copy(),
                                 stiff)
        self.z[:] = z

    def stepping(self) -> Callable[[float, float, bool, bool], None]:
        """The controller's Co-Simulation step as one callable, ``(t, dt, row, last)``,
        bound to the run's buffers (after :meth:`bind`): :meth:`step` unless an
        implementation fuses it."""
        return self.step

    def cs_step(self, io: Exchange) -> Callable[[float, float, bool, bool], None]:
        """The whole Co-Simulation master step as one callable ``(t, dt, row, last)``: read
        ``x``, the controller's step, and unless ``last`` write ``u`` and the FMU's step."""
        read_x, write_u, do_step, step = io.read_x, io.write_u, io.do_step, self.stepping()

        def cs(t: float, dt: float, row: bool, last: bool) -> None:
            read_x()
            step(t, dt, row, last)
            if not last:
                write_u()
                do_step(t, dt)
        return cs

    def cs_blocks(self, io: Exchange, dt: float, n_steps: int) -> Blocks | None:
        """The Co-Simulation master loop made in C block by block (:class:`Blocks`), or None
        where the steps are made one by one (:meth:`cs_step`)."""
        return None

    def step(self, t: float, dt: float, row: bool, last: bool) -> None:
        """One Co-Simulation step of the controller: check and rates, the row, then (unless
        ``last``) the Jacobian, the sample and the update with ``x`` held."""
        self.rates(t, row)
        self.rec.commit(row)
        if last:
            return
        stiff = self.jacobian()
        self.sample(t, None)
        self.hold(t, dt, stiff)


class Sampler:
    """Feeds the NumPy history stack: the plant's exact derivative, or a sample made from a
    window of sampled states and inputs by the scenario's
    :class:`~cladp_verify.identifier.Window` (:func:`~cladp_verify.controllers.sample_window`):
    a Savitzky-Golay derivative or the integral form, available once the window is full."""

    def __init__(self, scn: Scenario, stack: Stack, dt: float):
        h = scn.config.history
        self.model, self.stack = scn.model, stack
        self.window = sample_window(scn)
        self.exact = self.window is None
        self.start = h.start
        n, m, p = scn.model.n, scn.model.m, scn.model.p
        W = self.window.size if self.window is not None else 1
        self.sg = None if self.window is None or not self.window.centred else \
            SavitzkyGolay(h.savgol_window, h.savgol_order, dt, n)
        self.u_buf = np.zeros((W, m))
        self.x_buf = np.zeros((W, n))
        self.f0_buf, self.Y_buf, self.g_buf = np.zeros((W, n)), np.zeros((W, n, p)), np.zeros((W, n, m))
        self.count = 0

    def sample(self, x: np.ndarray, u: np.ndarray, xdot: np.ndarray | None = None, t: float = np.inf) -> None:
        """Offer the measurement at time ``t`` (nothing before ``history.start``)."""
        if t < self.start:
            return
        if self.exact:
            self._offer(x, u, xdot)
            return
        self.x_buf[:-1], self.u_buf[:-1] = self.x_buf[1:], self.u_buf[1:]
        self.x_buf[-1], self.u_buf[-1] = x, u
        if self.sg is not None:                     # at the centre: the published code, or a multi-stage ME integrator
            d = self.sg.push(x)
            if d is not None:
                c = self.sg.delay
                self._offer(self.x_buf[-1 - c], self.u_buf[-1 - c], d)
            return
        self._filtered(x)

    def _offer(self, x, u, xdot):
        t = self.model.terms(x)
        self.stack.offer(t.Y, xdot - t.f0 - t.g @ u)

    def _filtered(self, x: np.ndarray) -> None:
        """:class:`~cladp_verify.identifier.Window`'s sample: the model terms at each sample
        once, when it arrives; the sample once the window is full."""
        terms = self.model.terms(x)
        for buf, value in ((self.f0_buf, terms.f0), (self.Y_buf, terms.Y), (self.g_buf, terms.g)):
            buf[:-1] = buf[1:]
            buf[-1] = value
        self.count += 1
        w = self.window
        assert w is not None
        if self.count < w.size:
            return
        v = w.now[:, None] * self.u_buf
        v[1:] += w.prev[1:, None] * self.u_buf[:-1]
        Yc = np.einsum("k,knp->np", w.b, self.Y_buf)
        self.stack.offer(Yc, (w.c @ self.x_buf - w.b @ self.f0_buf) - np.einsum("knm,km->n", self.g_buf, v))


class _Controlled(Stepper):
    """What both controller steppers share: the controller, its divergence check, its
    rates at any point and the Jacobian of its parameter block."""

    def __init__(self, ctrl: Controller, integrator: Integrator, rec: Recorder, z0: np.ndarray, check: Check):
        super().__init__(integrator, rec, z0)
        self.ctrl, self.check = ctrl, check

    def stage(self, t, x, z):
        zd, u, _ = self.ctrl.rates(x, z, t)
        return zd, u

    def jacobian(self):
        if not self.integrator.needs_jacobian:
            return None
        b = self.ctrl.layout.theta
        return Stiff(slice(b.start + self.offset, b.stop + self.offset), self.ctrl.parameter_jacobian())


class NumpyStepper(_Controlled):
    """The NumPy controller, any integrator: the reference every other path is tested against."""

    def __init__(self, ctrl: Controller, integrator: Integrator, rec: Recorder, z0: np.ndarray, check: Check,
                 sampler: Sampler):
        super().__init__(ctrl, integrator, rec, z0, check)
        self.sampler = sampler

    def rates(self, t, row):
        self.check(self.x, self.z, t)                   # before any law uses them
        zd, u, e = self.ctrl.rates(self.x, self.z, t)
        self.zd[:], self.u[:] = zd, u
        if row:
            self.rec.write(_row(t, self.x, self.u, self.ctrl.layout.unpack(self.z), self.ctrl.diagnostics(e)))

    def sample(self, t, xdot):
        self.sampler.sample(self.x, self.u, xdot, t)

class KernelStepper(_Controlled):
    """The compiled kernel on the run's buffers. A nonzero status of a kernel call is
    handed to the reference: the divergence check diagnoses a failed fast check (raising),
    and a value that is not finite goes to the NumPy controller, whose rates (or whose
    error) replace the kernel's, so that failures read as without the kernel."""

    ctrl: CompiledController
    blocks = True           # cs_blocks makes the CS loop in C (False: one C call per step, cs_step)

    def __init__(self, ctrl: CompiledController, integrator: Integrator, rec: Recorder, z0: np.ndarray,
                 check: Check):
        super().__init__(ctrl, integrator, rec, z0, check)
        self.lib, self.cp = ctrl.lib, ctrl.ctx_ptr
        self.in_place = integrator.name in ("euler", "imex")
        self.theta_at = ctrl.layout.theta.start if integrator.name == "imex" else -1

    def bind(self, x, u, y, dy, offset):
        super().bind(x, u, y, dy, offset)
        self.xp, self.up, self.zp, self.zdp = x.ctypes.data, u.ctypes.data, self.z.ctypes.data, self.zd.ctypes.data
        self.yp, self.dyp, self.size = y.ctypes.data, dy.ctypes.data, len(y)
        self.theta_y = self.theta_at + offset if self.theta_at >= 0 else -1

    def _probe(self, t: float) -> int | None:
        """The probing signal's address (kept alive until the next call), or None."""
        if self.ctrl.probe is None:
            return None
        self._probe_now = self.ctrl.probe(t, len(self.u))
        return self._probe_now.ctypes.data

    def rates(self, t, row):
        status = self.lib.cv_rates(self.cp, t, self.xp, self.zp, self._probe(t), self.zdp, self.up,
                                   self.rec.address() if row else None)
        if status:
            self._recover(t, row)

    def _recover(self, t: float, row: bool) -> None:
        """After a nonzero status of the rates (see the class's docstring)."""
        self.check(self.x, self.z, t)
        if not (np.isfinite(self.zd).all() and np.isfinite(self.u).all()):
            zd, u, e = self.ctrl.reference_rates(self.x, self.z.copy(), t)
            self.zd[:], self.u[:] = zd, u
            if row:
                self.rec.write(_row(t, self.x.copy(), self.u.copy(), self.ctrl.layout.unpack(self.z.copy()),
                                    self.ctrl.diagnostics(e)))

    def sample(self, t, xdot):
        if self.lib.cv_sample(self.cp, t, self.xp, self.up, None if xdot is None else xdot.ctypes.data) < 0:
            self.ctrl.raise_at_sample(self.x, xdot is None)

    def prepare(self, dt):
        if self.theta_at >= 0:
            self.lib.cv_imex_prepare(self.cp, dt)            # J from the stack this step's rates saw

    def advance(self, dt):
        return not self.lib.cv_advance(self.cp, self.yp, self.dyp, self.size, dt, self.theta_y, self.offset)  # CV_OK

    def stepping(self) -> Callable[[float, float, bool, bool], None]:
        """With euler or imex, :meth:`Stepper.step` as one kernel call (``cv_step_cs``),
        its arguments bound once; after a nonzero status the rest of the step is done call
        by call, in the same order (:meth:`_finish`)."""
        if not self.in_place:
            return super().stepping()
        step_cs, cp, xp, zp, zdp, up, theta_at = (self.lib.cv_step_cs, self.cp, self.xp, self.zp, self.zdp, self.up,
                                                  self.theta_at)
        address, commit, finish, probe = self.rec.address, self.rec.commit, self._finish, self._probe
        probing = self.ctrl.probe is not None

        def step(t: float, dt: float, row: bool, last: bool) -> None:
            status = step_cs(cp, t, xp, zp, probe(t) if probing else None, zdp, up, address() if row else None, dt,
                             theta_at, last)
            if status:
                finish(status, t, dt, row, last)
            elif row:
                commit(row)
        return step

    def cs_step(self, io: Exchange) -> Callable[[float, float, bool, bool], None]:
        """:meth:`Stepper.cs_step` as one call into C (``cv_master_cs``: the FMU's own
        functions for reading ``x``, writing ``u`` and its step around ``cv_step_cs``),
        with euler or imex and plain scalar variables; a nonzero status is finished here
        as :meth:`Stepper.cs_step` would (:meth:`_after_master`)."""
        calls = io.native() if self.in_place else None
        if calls is None:
            return super().cs_step(io)
        self._calls = native = PlantCalls(**calls, status=0)           # kept alive for the run
        master, cp, pp, zp, zdp, theta_at = (self.lib.cv_master_cs, self.cp, ctypes.addressof(native), self.zp,
                                             self.zdp, self.theta_at)
        address, commit, after, probe, plant = self.rec.address, self.rec.commit, self._after_master, self._probe, io.plant
        probing = self.ctrl.probe is not None

        def cs(t: float, dt: float, row: bool, last: bool) -> None:
            status = master(cp, pp, t, dt, probe(t) if probing else None, zp, zdp, address() if row else None,
                            theta_at, last)
            if status:
                after(io, status, t, dt, row, last)
                return
            if row:
                commit(row)
            if not last:
                plant.time = t + dt
        return cs

    def cs_blocks(self, io: Exchange, dt: float, n_steps: int) -> Blocks | None:
        """With euler or imex and plain scalar variables (as :meth:`cs_step` makes a step in
        one call), the whole master loop in C (``cv_run_cs``), block by block."""
        calls = io.native() if self.in_place and self.blocks else None
        return None if calls is None else Blocks(self, io, PlantCalls(**calls, status=0), dt, n_steps)

    def _after_master(self, io: Exchange, status: int, t: float, dt: float, row: bool, last: bool) -> None:
        """A failed FMI call raises (after the row, when the controller's step was done);
        a status of the controller's step is finished as in :meth:`stepping`, then the
        input and the FMU's step follow."""
        if status < 0:
            if status != Status.FMI_GET:
                self.rec.commit(row)
            io.fail(_FMI_ROLES[Status(status)], int(self._calls.status))
        self._finish(status, t, dt, row, last)
        if not last:
            io.write_u()
            io.do_step(t, dt)

    def _finish(self, status: int, t: float, dt: float, row: bool, last: bool) -> None:
        """The rest of a Co-Simulation step after ``cv_step_cs`` returned ``status`` (not OK)."""
        if status == Status.DIVERGED or status == Status.NOT_FINITE:
            self._recover(t, row)                      # the divergence check comes first
        self.rec.commit(row)
        if status == Status.SAMPLE_NOT_FINITE:          # after the row, as the sampler raises in Stepper.step
            self.ctrl.raise_at_sample(self.x, True)
        if last:
            return
        self.prepare(dt)
        self.sample(t, None)
        self.advance(dt)


class Blocks:
    """The Co-Simulation master loop of :class:`KernelStepper` in C (``cv_run_cs`` of
    ``templates/master.c``): :meth:`run` makes the steps ``k0 .. k1 - 1`` in one call, each
    step the one C call of :meth:`KernelStepper.cs_step` (``cv_master_cs``) with the same
    arguments, the recorder's rows written in place and counted, the plant's time and the
    probing signal (evaluated here, step by step, before the block) as the step-by-step
    loop has them. A step whose call returns a nonzero status is left to :meth:`finish`,
    which completes it as :meth:`KernelStepper.cs_step` does: the same failures, at the
    same step and time, with the same rows."""

    def __init__(self, stepper: KernelStepper, io: Exchange, calls: PlantCalls, dt: float, n_steps: int):
        self.stepper, self.io, self.calls, self.dt, self.n_steps = stepper, io, calls, dt, n_steps
        stepper._calls = calls                               # kept alive for the run; its status read on failure
        self._out = np.zeros(2, np.int64)                    # rows recorded, the step where a block stopped
        self._probes = np.zeros((0, len(stepper.u)))        # the probing signal of a block's steps (grown)

    def run(self, k0: int, k1: int) -> tuple[int, int]:
        """Steps ``k0 .. k1 - 1``; returns ``(stop, status)``: ``stop == k1`` when all were
        made, else the step whose call returned ``status`` (its row written, not counted)."""
        s, rec, dt, out = self.stepper, self.stepper.rec, self.dt, self._out
        probes = None
        if s.ctrl.probe is not None:
            if len(self._probes) < k1 - k0:
                self._probes = np.zeros((k1 - k0, len(s.u)))
            for i, k in enumerate(range(k0, k1)):
                self._probes[i] = s.ctrl.probe(k * dt, len(s.u))
            probes = self._probes.ctypes.data
        out[0] = before = rec.k
        status = s.lib.cv_run_cs(s.cp, ctypes.addressof(self.calls), k0, k1, self.n_steps, dt, rec.every, probes,
                                 rec.flat.ctypes.data, rec.width, len(rec.flat), out.ctypes.data, s.zp, s.zdp,
                                 s.theta_at, out[1:].ctypes.data)
        stop = int(out[1])
        for _ in range(int(out[0]) - before):
            rec.commit(True)
        done = min(stop, self.n_steps) - 1                  # the last step that made the FMU's step
        if done >= k0:
            self.io.plant.time = done * dt + dt
        return stop, status

    def finish(self, k: int, status: int) -> None:
        """Step ``k``, whose call returned ``status``, completed as the step-by-step loop
        completes it (:meth:`KernelStepper._after_master`): raising when an FMI call failed
        or the controller's reference diagnoses a failure."""
        t, last = k * self.dt, k == self.n_steps
        self.stepper._after_master(self.io, status, t, self.dt, self.stepper.rec.due(k), last)


class OpenLoop(Stepper):
    """No controller (no state): the inputs held at ``u0``, or ``signal(t)`` when given (the
    input at the step's time, written before the FMU's step or derivatives, and at each stage
    of an ME integrator); the measured variables recorded as the columns ``t`` and ``x``."""

    def __init__(self, integrator: Integrator, rec: Recorder, u0: np.ndarray,
                 signal: Callable[[float], np.ndarray] | None = None):
        super().__init__(integrator, rec, np.zeros(0))
        self.u0, self.signal = u0, signal

    def bind(self, x, u, y, dy, offset):
        super().bind(x, u, y, dy, offset)
        u[:] = self.u0 if self.signal is None else self.signal(0.0)

    def rates(self, t, row):
        if self.signal is not None:
            self.u[:] = self.signal(t)
        if row:
            self.rec.write({"t": t, "x": self.x})

    def stage(self, t, x, z):
        return np.zeros(0), (self.u.copy() if self.signal is None else self.signal(t))

    def sample(self, t, xdot):
        pass

    def hold(self, t, dt, stiff):
        pass
