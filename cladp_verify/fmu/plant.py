"""The plant contract: one small interface over FMI 2.0 and 3.0, Model Exchange and
Co-Simulation.

The co-simulation master uses only :class:`Plant`. The FMI version is handled by the two
small adapters :class:`_Fmi2` and :class:`_Fmi3` (raw calls on fmpy's ``FMU2Model``,
``FMU2Slave``, ``FMU3Model``, ``FMU3Slave``), the kind by which of ME's or CS's calls the
master makes. Variable names are resolved to value references once, into a
:class:`Selection`; FMI 3.0 array elements are addressed as ``name[k]`` (1-based, as in
Modelica). Every failing FMI call becomes a :class:`~cladp_verify.errors.FMUCallError`
naming the FMU, the call and the simulation time.
"""
from __future__ import annotations

from collections.abc import Callable
from ctypes import POINTER, addressof, byref, c_bool, c_double, c_int, c_size_t, c_uint, c_void_p, cast
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi1 import FMICallException

from ..errors import FMUCallError, FMUError, InputError
from ..text import printable
from . import build
from .info import FMUInfo, read_info

KINDS = ("ME", "CS")
MAX_EVENT_ITERATIONS = 100


@dataclass(frozen=True, eq=False)
class Selection:
    """Variables resolved once for repeated batched reads and writes.

    ``vrs`` are the value references read in one call, ``n_values`` the number of values
    that call returns (arrays count all their elements), and ``take`` the positions of the
    requested elements in that flat result.
    """

    names: tuple[str, ...]
    vrs: tuple[int, ...]
    n_values: int
    take: np.ndarray
    vr_array: Any = field(repr=False, default=None)      # ctypes array of vrs, built once

    def __len__(self) -> int:
        return len(self.names)


def _fmi_errors(method):
    """Turn fmpy's FMICallException into FMUCallError with FMU name, call and time."""
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except FMICallException as e:
            raise FMUCallError(self.info.file_name, e.function, self.time,
                               self._fmi.last_message or f"status {e.status}") from None
    wrapper.__name__, wrapper.__doc__ = method.__name__, method.__doc__
    return wrapper


class Plant:
    """An FMU plant, as the co-simulation master sees it.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` archive or unzipped FMU folder. Source-only FMUs are compiled once and
        cached (see :mod:`cladp_verify.fmu.build`).
    kind : {"ME", "CS"}
        Model Exchange (the master integrates the plant's derivatives) or Co-Simulation
        (the FMU advances itself between communication points).
    """

    def __init__(self, path: str | Path, kind: str = "ME", instance_name: str = "plant",
                 structural: dict[str, int] | None = None):
        if kind not in KINDS:
            raise InputError(f"kind must be one of {KINDS}, not {kind!r}", key="plant.kind")
        self.path = Path(path)
        self.kind = kind
        self.structural = dict(structural or {})
        folder, self.compiled = build.prepare(self.path)
        self.info: FMUInfo = read_info(folder, self.path, self.structural)
        if kind not in self.info.kinds:
            raise FMUError(f"the FMU offers {', '.join(self.info.kinds)} but not {kind}",
                           file=str(self.path))
        adapter = _Fmi2 if self.info.fmi_version.startswith("2") else _Fmi3
        self._fmi = adapter(self.info, folder, kind, instance_name)
        self.time = 0.0
        self._x = np.zeros(self.info.n_states)
        self._dx = np.zeros(self.info.n_states)
        self._xp = self._x.ctypes.data_as(POINTER(c_double))
        self._dxp = self._dx.ctypes.data_as(POINTER(c_double))
        self._initialized = False
        self.events = 0                       # events handled (time, state and step events)
        self.next_event_time: float | None = None
        self._z = np.zeros(self.info.event_indicators)
        self._zp = self._z.ctypes.data_as(POINTER(c_double))

    # ---- variables -------------------------------------------------------

    def select(self, names: list[str] | tuple[str, ...], key: str | None = None) -> Selection:
        """Resolve variable names (``"x1"``, ``"y[2]"``) once for :meth:`get` / :meth:`set`."""
        vrs: list[int] = []
        sizes: list[int] = []
        take: list[int] = []
        for name in names:
            var, element = self.info.resolve(name, key)
            if var.vr not in vrs:
                vrs.append(var.vr)
                sizes.append(var.size)
            start = sum(sizes[:vrs.index(var.vr)])
            take.append(start + (element - 1 if element else 0))
        return Selection(tuple(names), tuple(vrs), sum(sizes), np.asarray(take, dtype=int),
                         (c_uint * len(vrs))(*vrs))

    @_fmi_errors
    def get(self, sel: Selection) -> np.ndarray:
        """Current values of the selected variables."""
        return self._fmi.get_float(sel)[sel.take]

    @_fmi_errors
    def set(self, sel: Selection, values) -> None:
        """Set the selected variables (inputs at any time; parameters and start values before
        :meth:`setup` finishes initialization)."""
        values = np.asarray(values, dtype=float).reshape(-1)
        if sel.n_values == len(sel):
            flat = np.empty(sel.n_values)
        else:  # array elements: read the whole arrays, patch the named elements, write back
            flat = self._fmi.get_float(sel)
        flat[sel.take] = values
        self._fmi.set_float(sel, flat)

    # ---- life cycle --------------------------------------------------------

    @_fmi_errors
    def setup(self, values: dict[str, float] | None = None, start_time: float = 0.0) -> None:
        """Instantiate, set parameters and start values, and initialize.

        Model Exchange runs the FMI event iteration after initialization and enters
        continuous-time mode; Co-Simulation enters step mode.
        """
        self.time = start_time
        self._fmi.instantiate()
        if self.structural:
            self._fmi.configure({self.info.structural[k].vr: int(v) for k, v in self.structural.items()})
        for name, value in (values or {}).items():
            self.set(self.select([name], key=name), [value])
        self._fmi.initialize(start_time)
        if self.kind == "ME":
            self._event_iteration()
            self._fmi.enter_continuous()
        self._initialized = True

    def _event_iteration(self) -> bool:
        """The FMI event iteration; records the next time event. Returns whether the
        FMU changed its continuous states."""
        changed, self.next_event_time = self._fmi.event_iteration()
        return changed

    @_fmi_errors
    def reset(self) -> None:
        """Return to the state right after instantiation (call :meth:`setup` again)."""
        self._fmi.reset()
        self._initialized = False

    def close(self) -> None:
        """Terminate and free the instance; safe to call more than once. fmpy's object for
        the binary is kept for the next plant of this FMU (:meth:`_Adapter.release`)."""
        self._fmi.close(self._initialized)
        self._fmi.release()
        self._initialized = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- Model Exchange ----------------------------------------------------

    @property
    def n_states(self) -> int:
        return self.info.n_states

    @_fmi_errors
    def get_states(self) -> np.ndarray:
        """The continuous state vector, in the FMU's order (:attr:`FMUInfo.states`)."""
        self._fmi.get_states(self._xp, self.n_states)
        return self._x.copy()

    @_fmi_errors
    def set_states(self, x, time: float | None = None) -> None:
        """Set the continuous states (and the time, where given)."""
        if time is not None:
            self.time = time
            self._fmi.set_time(time)
        self._x[:] = x
        self._fmi.set_states(self._xp, self.n_states)

    @_fmi_errors
    def derivatives(self) -> np.ndarray:
        """State derivatives at the current time, states and inputs."""
        self._fmi.derivatives(self._dxp, self.n_states)
        if not np.all(np.isfinite(self._dx)):
            raise self.non_finite_derivatives()
        return self._dx.copy()

    def non_finite_derivatives(self, time: float | None = None) -> FMUCallError:
        """The error of derivatives that are not finite (at ``time``, default the plant's)."""
        return FMUCallError(self.info.file_name, self._fmi.names["derivatives"], self.time if time is None else time,
                            "derivatives are not finite")

    def state_order(self, names: list[str]) -> np.ndarray | None:
        """Positions of the named variables in the FMU's continuous-state vector, or None
        when one of them is not a continuous state."""
        order = list(self.info.states)
        return np.array([order.index(v) for v in names]) if all(v in order for v in names) else None

    def rates_at(self, order: np.ndarray, inputs: Selection, x, u) -> np.ndarray:
        """State derivatives at state ``x`` (in the controller's order; ``order`` from
        :meth:`state_order` must cover every FMU state) and input ``u``, in that order."""
        if len(order) != self.n_states:
            raise FMUError(f"the FMU has {self.n_states} continuous states and {len(order)} are mapped; "
                           "its derivatives at a given state need all of them", file=str(self.path))
        full = np.empty(self.n_states)
        full[order] = x
        self.set_states(full)
        self.set(inputs, u)
        return self.derivatives()[order]

    def rates_many(self, order: np.ndarray, inputs: Selection, X: np.ndarray, U: np.ndarray,
                   rows: Callable | None = None) -> np.ndarray:
        """:meth:`rates_at` at every row of ``X`` and ``U``, through an :class:`Exchange` (one
        FMI call each for the states, the input and the derivatives; ``rows`` makes that
        loop in C, :meth:`Exchange.derivatives_many`)."""
        if len(order) != self.n_states:
            return np.array([self.rates_at(order, inputs, x, u) for x, u in zip(X, U)])
        y, dy, u = np.zeros(self.n_states), np.zeros(self.n_states), np.zeros(len(inputs))
        io = self.exchange(self.select([]), inputs, np.zeros(0), u, y, dy)
        if inputs.n_values == len(inputs) and np.array_equal(inputs.take, np.arange(len(inputs))):
            full = np.empty((len(X), self.n_states))
            full[:, order] = X
            io.set_states(self.time)
            out = io.derivatives_many(full, np.asarray(U, float).reshape(len(X), -1), rows)[:, order]
        else:                                         # array-element inputs: patched per row
            out = np.empty((len(X), self.n_states))
            for i, (x, ui) in enumerate(zip(X, U)):
                y[order] = x
                u[:] = ui
                io.set_states(self.time)
                io.write_u()
                io.derivatives()
                out[i] = dy[order]
        if not np.all(np.isfinite(out)):
            raise self.non_finite_derivatives()
        return out

    def exchange(self, xsel: Selection, usel: Selection, x: np.ndarray, u: np.ndarray,
                 states: np.ndarray | None = None, ders: np.ndarray | None = None) -> Exchange:
        """The calls of a master step bound to these buffers (:class:`Exchange`)."""
        return Exchange(self, xsel, usel, x, u, states, ders)

    @_fmi_errors
    def completed_step(self) -> bool:
        """Tell the FMU an integrator step is complete; returns whether it asks for an
        event (a step event, to be handled with :meth:`handle_event`)."""
        enter_event, terminate = self._fmi.completed_step()
        if terminate:
            raise FMUCallError(self.info.file_name, self._fmi.names["completed"], self.time,
                               "the FMU requested termination")
        return bool(enter_event)

    @_fmi_errors
    def event_indicators(self) -> np.ndarray:
        """The event indicators at the current time, states and inputs (empty when the FMU
        has none)."""
        if not len(self._z):
            return self._z
        self._fmi.event_indicators(self._zp, len(self._z))
        return self._z.copy()

    @_fmi_errors
    def handle_event(self) -> bool:
        """Event mode at the current time: the event iteration, then continuous-time mode
        again. Returns whether the FMU changed its continuous states (read them with
        :meth:`get_states`)."""
        self._fmi.enter_event()
        changed = self._event_iteration()
        self._fmi.enter_continuous()
        self.events += 1
        return changed

    # ---- Co-Simulation -----------------------------------------------------

    @_fmi_errors
    def advance(self, h: float, t: float | None = None) -> None:
        """Advance the FMU by one communication step ``h`` with the inputs held."""
        t = self.time if t is None else t
        self._fmi.do_step(t, h)
        self.time = t + h


def _functions(prefix: str, **own: str) -> dict[str, str]:
    """The FMI function of each role: ``prefix`` and the name both versions share, or the
    version's ``own`` name."""
    shared = {"get_states": "GetContinuousStates", "set_states": "SetContinuousStates", "set_time": "SetTime",
              "event_indicators": "GetEventIndicators", "completed": "CompletedIntegratorStep", "do_step": "DoStep"}
    return {role: prefix + name for role, name in (shared | own).items()}


class _Adapter:
    """What both FMI versions share: fmpy instance, captured log messages, raw I/O, the
    event iteration; a version names its FMI functions (``names``, role -> function) and
    says whether its array calls take the number of values (``sized``)."""

    names: dict[str, str]
    sized: bool
    classes: dict[str, type]                  # fmpy's instance class of each kind, set by each version

    def __init__(self, info: FMUInfo, folder: Path, kind: str, instance_name: str):
        self.info, self.kind = info, kind
        self._key = (self.classes[kind], info.guid, str(folder), info.model_identifier[kind], instance_name)
        self.fmu = self._acquire()
        self.last_message = ""
        self._instantiated = False

    def _acquire(self):
        """fmpy's object for this FMU's binary: one an earlier plant of this process
        released (:meth:`release`), else a new one (the library loaded and its FMI
        functions bound, about 4 ms: a sweep's runs open the same FMU a few times each)."""
        free = _RELEASED.get(self._key)
        if free:
            return free.pop()
        cls, guid, folder, ident, instance_name = self._key
        try:
            return cls(guid=guid, unzipDirectory=folder, modelIdentifier=ident, instanceName=instance_name)
        except Exception as e:
            raise FMUError(f"cannot load the FMU's binary: {e}", file=str(self.info.path)) from None

    def release(self) -> None:
        """Give fmpy's object back for the next plant of this FMU (its instance freed
        first); the library stays loaded. Past :data:`MAX_RELEASED` objects of one FMU the
        library is unloaded as fmpy's ``freeInstance`` would. Safe to call more than once;
        a later :meth:`instantiate` acquires an object again."""
        if self.fmu is None:
            return
        self.close(False)
        free = _RELEASED.setdefault(self._key, [])
        if len(free) < MAX_RELEASED:
            free.append(self.fmu)
        else:
            self.fmu.freeLibrary()
        self.fmu = None

    def _log(self, message: bytes | None) -> None:
        """Keep the FMU's message, its control characters escaped (:func:`printable`): it
        reaches the terminal, the reports and ``results.json`` as text, never as a control
        sequence."""
        if message:
            self.last_message = printable(message.decode("utf-8", "replace"))

    def _instantiate(self) -> None:
        """The version's instantiate call with its callbacks."""
        raise NotImplementedError

    def discrete_states(self) -> tuple:
        """The version's discrete-state update: ``(needs_update, terminate, nominals_changed,
        values_changed, next_time_defined, next_time)``."""
        raise NotImplementedError

    def raw(self, name: str, *argtypes):
        """The FMI function ``name`` of the FMU's binary as a ctypes function returning its
        status, first argument the instance (a new function object: fmpy's own keeps its
        argtypes)."""
        f = self.fmu.dll[name]
        f.argtypes, f.restype = [c_void_p, *argtypes], c_int
        return f

    def instantiate(self):
        """A new instance (the old one freed), with the version's callbacks
        (``_instantiate``)."""
        if self._instantiated:
            self.close(False)
        if self.fmu is None:
            self.fmu = self._acquire()
        try:
            self._instantiate()
        except Exception as e:
            raise FMUCallError(self.info.file_name, self.names["instantiate_" + self.kind], 0.0,
                               self.last_message or str(e)) from None
        self._instantiated = True

    def _call(self, role: str, *args):
        """The FMI function of ``role`` on this instance (fmpy checks the status)."""
        return getattr(self.fmu, self.names[role])(self.fmu.component, *args)

    def event_iteration(self):
        changed, next_time = False, None
        for _ in range(MAX_EVENT_ITERATIONS):
            needs_update, terminate, _, values_changed, next_defined, t_next = self.discrete_states()
            if terminate:
                raise FMICallException(self.names["discrete"], 3)
            changed |= bool(values_changed)
            next_time = float(t_next) if next_defined else None
            if not needs_update:
                return changed, next_time
        self.last_message = f"the event iteration did not converge in {MAX_EVENT_ITERATIONS} iterations"
        raise FMICallException(self.names["discrete"], 3)

    def event_indicators(self, ptr, n):
        self._call("event_indicators", ptr, n)

    def get_float(self, sel):
        buf = np.empty(sel.n_values)
        self._call("get", sel.vr_array, len(sel.vrs), buf.ctypes.data_as(POINTER(c_double)),
                   *((sel.n_values,) if self.sized else ()))
        return buf

    def set_float(self, sel, values):
        values = np.ascontiguousarray(values, dtype=float)
        self._call("set", sel.vr_array, len(sel.vrs), values.ctypes.data_as(POINTER(c_double)),
                   *((len(values),) if self.sized else ()))

    def get_states(self, ptr, n):
        self._call("get_states", ptr, n)

    def set_states(self, ptr, n):
        self._call("set_states", ptr, n)

    def set_time(self, t):
        self._call("set_time", t)

    def derivatives(self, ptr, n):
        self._call("derivatives", ptr, n)

    # the same fmpy method names in both versions
    def enter_continuous(self):
        self.fmu.enterContinuousTimeMode()

    def enter_event(self):
        self.fmu.enterEventMode()

    def completed_step(self):
        return self.fmu.completedIntegratorStep()

    def do_step(self, t, h):
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def reset(self):
        self.fmu.reset()

    def close(self, initialized: bool) -> None:
        if not self._instantiated:
            return
        try:
            if initialized:
                self.fmu.terminate()
        except FMICallException:
            pass
        self._free_instance()
        self.fmu.component = None
        self._instantiated = False

    def _free_instance(self) -> None:
        """The version's FMI free-instance call (fmpy's ``freeInstance`` also unloads the
        library, which :meth:`release` keeps for the next plant)."""
        raise NotImplementedError


MAX_RELEASED = 4
"""fmpy objects kept per FMU binary and instance name for reuse (:meth:`_Adapter.release`)."""
_RELEASED: dict[tuple, list[Any]] = {}


class _LogTargets:
    """Which adapter an FMI 2.0 log message is for, by the ``componentEnvironment`` its
    instance was given (a key into weak references)."""

    def __init__(self):
        import itertools
        import weakref
        self._next = itertools.count(1)
        self._targets: weakref.WeakValueDictionary[int, _Adapter] = weakref.WeakValueDictionary()

    def add(self, adapter) -> int:
        key = next(self._next)
        self._targets[key] = adapter
        return key

    def get(self, key):
        return self._targets.get(key) if key else None


_LOG_TARGETS = _LogTargets()
_LOGGER: list[Any] = []                       # fmpy's ctypes callback, kept alive


def _fmi2_logger():
    """The one FMI 2.0 logger of this process, made once and never freed. fmpy's native
    proxy (``fmpy.logging.addLoggerProxy``, which formats the variadic arguments) keeps a
    single global pointer to the last logger it was given, for every FMU of the process:
    a logger per plant would leave that pointer dangling once its plant is gone, and the
    next message of any FMU, the toolkit's or a user's own fmpy one, would crash the
    process. This logger hands each message to the plant its instance belongs to, and
    any other to fmpy's own printer."""
    if not _LOGGER:
        from fmpy.fmi1 import printLogMessage
        from fmpy.fmi2 import fmi2CallbackLoggerTYPE

        def log(env, name, status, category, message):
            target = _LOG_TARGETS.get(env)
            if target is not None:
                target._log(message)
            else:
                printLogMessage(env, name, status, category, message)
        _LOGGER.append(fmi2CallbackLoggerTYPE(log))
    return _LOGGER[0]


class _Fmi2(_Adapter):
    from fmpy.fmi2 import FMU2Model, FMU2Slave
    classes = {"ME": FMU2Model, "CS": FMU2Slave}
    names = _functions("fmi2", get="GetReal", set="SetReal", derivatives="GetDerivatives",
                       discrete="NewDiscreteStates", instantiate_ME="Instantiate", instantiate_CS="Instantiate")
    sized = False

    def _instantiate(self):
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
        )
        from fmpy.logging import addLoggerProxy
        cb = fmi2CallbackFunctions()
        cb.logger = _fmi2_logger()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        cb.componentEnvironment = _LOG_TARGETS.add(self)
        addLoggerProxy(byref(cb))
        self._callbacks = cb            # keep alive
        self.fmu.instantiate(callbacks=cb)

    def _free_instance(self):
        self.fmu.fmi2FreeInstance(self.fmu.component)

    def initialize(self, t0):
        self.fmu.setupExperiment(startTime=t0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def discrete_states(self):
        return self.fmu.newDiscreteStates()

    def configure(self, values: dict[int, int]):
        raise FMUError("FMI 2.0 has no structural parameters", file=str(self.info.path))


class _Fmi3(_Adapter):
    from fmpy.fmi3 import FMU3Model, FMU3Slave
    classes = {"ME": FMU3Model, "CS": FMU3Slave}
    names = _functions("fmi3", get="GetFloat64", set="SetFloat64", derivatives="GetContinuousStateDerivatives",
                       discrete="UpdateDiscreteStates", instantiate_ME="InstantiateModelExchange",
                       instantiate_CS="InstantiateCoSimulation")
    sized = True

    def _instantiate(self):
        self.fmu.instantiate(logMessage=lambda env, status, cat, msg: self._log(msg))

    def _free_instance(self):
        self.fmu.fmi3FreeInstance(self.fmu.component)

    def initialize(self, t0):
        self.fmu.enterInitializationMode(startTime=t0)
        self.fmu.exitInitializationMode()

    def discrete_states(self):
        return self.fmu.updateDiscreteStates()

    def configure(self, values: dict[int, int]):
        """Structural parameters, in Configuration Mode (before initialization)."""
        from ctypes import c_uint64
        self.fmu.enterConfigurationMode()
        vrs = list(values)
        self.fmu.fmi3SetUInt64(self.fmu.component, (c_uint * len(vrs))(*vrs), len(vrs),
                               (c_uint64 * len(vrs))(*values.values()), len(vrs))
        self.fmu.exitConfigurationMode()


class Exchange:
    """The FMI calls of one master step, bound to buffers fixed for the run (made by
    :meth:`Plant.exchange`).

    :class:`Plant` stays the contract for set-up, events, tear-down and errors; an exchange
    binds the handful of calls a step makes (set time and states, read the measured state,
    write the input, read the derivatives, complete the step, do a communication step) to
    fixed buffers, with their ctypes arguments built once, so that a step allocates
    nothing. Each call's status is still checked: anything above Warning becomes the same
    :class:`~cladp_verify.errors.FMUCallError` the :class:`Plant` methods raise, naming the
    FMI function.

    Parameters
    ----------
    plant : Plant
        Set up (instantiated and initialized).
    xsel, usel : Selection
        The measured state and the inputs.
    x, u : ndarray
        Buffers the measured state is read into and the input is written from.
    states, ders : ndarray or None
        Model Exchange: the buffers of the FMU's continuous states and their derivatives.
    """

    _native: dict[str, int | None]            # what :meth:`native` gives a step made in C

    def __init__(self, plant: Plant, xsel: Selection, usel: Selection, x: np.ndarray, u: np.ndarray,
                 states: np.ndarray | None = None, ders: np.ndarray | None = None):
        fmi, v3 = plant._fmi, plant.info.fmi_version.startswith("3")
        comp = fmi.fmu.component
        self.plant, self.x, self.u, self.states, self.ders = plant, x, u, states, ders
        self.calls: dict[str, str] = {}               # role -> FMI function, for the errors

        def raw(role: str, *argtypes):
            self.calls[role] = fmi.names[role]
            return fmi.raw(self.calls[role], *argtypes)
        self._xsel, self._usel = xsel, usel
        self._xdirect = xsel.n_values == len(xsel) and np.array_equal(xsel.take, np.arange(len(xsel)))
        self._xtmp = x if self._xdirect else np.empty(xsel.n_values)
        self._udirect = usel.n_values == len(usel) and np.array_equal(usel.take, np.arange(len(usel)))
        sizes = (c_size_t,) if v3 else ()
        get = raw("get", c_void_p, c_size_t, c_void_p, *sizes)
        put = raw("set", c_void_p, c_size_t, c_void_p, *sizes)
        xa, xn, xv, xnv = addressof(xsel.vr_array), len(xsel.vrs), self._xtmp.ctypes.data, xsel.n_values
        ua, un, uv, unv = addressof(usel.vr_array), len(usel.vrs), u.ctypes.data, usel.n_values
        self._native = {"component": comp.value if isinstance(comp, c_void_p) else comp, "fmi3": int(v3),
                        "get": cast(get, c_void_p).value, "set": cast(put, c_void_p).value, "xvr": xa, "nxvr": xn,
                        "nx": xnv, "x": xv, "uvr": ua, "nuvr": un, "nu": unv, "u": uv}
        self._get_x = (lambda: get(comp, xa, xn, xv, xnv)) if v3 else (lambda: get(comp, xa, xn, xv))
        self._put_u = (lambda: put(comp, ua, un, uv, unv)) if v3 else (lambda: put(comp, ua, un, uv))
        if not len(xsel):                             # nothing to read or write: no call
            self._get_x = lambda: 0
        if not len(usel):
            self._put_u = lambda: 0
        if plant.kind == "ME":
            assert states is not None and ders is not None
            nx = plant.n_states
            set_time = raw("set_time", c_double)
            set_states = raw("set_states", c_void_p, c_size_t)
            get_ders = raw("derivatives", c_void_p, c_size_t)
            flag = c_bool if v3 else c_int
            completed = raw("completed", flag, c_void_p, c_void_p)
            self._enter, self._term = flag(), flag()
            ep, tp = addressof(self._enter), addressof(self._term)
            sp, dp = states.ctypes.data, ders.ctypes.data
            self._set_time = lambda t: set_time(comp, t)
            self._set_states = lambda: set_states(comp, sp, nx)
            self._ders = lambda: get_ders(comp, dp, nx)
            self._rows = (comp, set_states, get_ders, put, ua, un, unv, v3)
            self._rows_native = {"component": self._native["component"], "fmi3": int(v3),
                                 "set_states": cast(set_states, c_void_p).value, "set": cast(put, c_void_p).value,
                                 "derivatives": cast(get_ders, c_void_p).value, "uvr": ua, "nuvr": un, "nu": unv}
            self._completed = lambda: completed(comp, 1, ep, tp)
        elif v3:
            do_step3 = raw("do_step", c_double, c_double, c_bool, c_void_p, c_void_p, c_void_p, c_void_p)
            self._flags = (c_bool(), c_bool(), c_bool(), c_double())
            a = [addressof(f) for f in self._flags]
            self._do_step = lambda t, h: do_step3(comp, t, h, True, a[0], a[1], a[2], a[3])
            self._native["do_step"] = cast(do_step3, c_void_p).value
        else:
            do_step2 = raw("do_step", c_double, c_double, c_int)
            self._do_step = lambda t, h: do_step2(comp, t, h, 1)
            self._native["do_step"] = cast(do_step2, c_void_p).value

    def derivatives_many(self, states: np.ndarray, inputs: np.ndarray, rows: Callable | None = None) -> np.ndarray:
        """Model Exchange: the derivatives at each row of ``states`` (every continuous
        state, the FMU's order) with the input values of the same row of ``inputs``: three
        FMI calls per row (set the states, set the inputs, get the derivatives), made at the
        rows' own memory, so that a row costs no copy (the time stays as it is). The input
        selection must be direct (no array elements: :meth:`write_u` patches those).
        ``rows`` makes the same loop in C (:func:`cladp_verify.kernel.rows_me`): called with
        the functions and buffers, the rows of states, inputs and derivatives, it returns
        ``(failed, status, row)``, ``failed`` 0 or the call that failed (1, 2, 3 in the
        order above)."""
        comp, set_states, get_ders, put, ua, un, unv, v3 = self._rows
        X = np.ascontiguousarray(states, dtype=float)
        U = np.ascontiguousarray(inputs, dtype=float)
        out = np.empty_like(X)
        nx = X.shape[1]
        if rows is not None and len(X):
            failed, status, _ = rows(self._rows_native, X, U, out)
            if failed:
                self.fail(("set_states", "set", "derivatives")[failed - 1], status)
            return out
        xs, us, ds = X.ctypes.data, U.ctypes.data, out.ctypes.data
        sx, su = X.strides[0], U.strides[0]                # C-contiguous rows (out is laid out as X)
        for i in range(len(X)):
            s = set_states(comp, xs + i * sx, nx)
            if s > 1:
                self.fail("set_states", s)
            if un:
                s = put(comp, ua, un, us + i * su, unv) if v3 else put(comp, ua, un, us + i * su)
                if s > 1:
                    self.fail("set", s)
            s = get_ders(comp, ds + i * sx, nx)
            if s > 1:
                self.fail("derivatives", s)
        return out

    def native(self) -> dict[str, int | None] | None:
        """Co-Simulation: the FMU's functions, instance and buffers of a step, for a step
        made in C (:data:`cladp_verify.layout.PLANT_CALLS`; the functions stay alive with
        this exchange); None when the measured state or the input are array elements, which
        are read and patched here, or nothing is measured."""
        if self.plant.kind != "CS" or not (self._xdirect and self._udirect and len(self._xsel)):
            return None
        return dict(self._native)

    def fail(self, role: str, status: int, message: str | None = None):
        """Raise the :class:`FMUCallError` of the call ``role`` (``get``, ``set``,
        ``set_time``, ``set_states``, ``derivatives``, ``completed``, ``do_step``)."""
        p = self.plant
        raise FMUCallError(p.info.file_name, self.calls[role], p.time,
                           message or p._fmi.last_message or f"status {status}")

    def read_x(self) -> np.ndarray:
        """The measured state into ``x``."""
        s = self._get_x()
        if s > 1:
            self.fail("get", s)
        if not self._xdirect:
            np.take(self._xtmp, self._xsel.take, out=self.x)
        return self.x

    def write_u(self) -> None:
        """The input from ``u``."""
        if not self._udirect:                       # array elements: Plant.set patches the arrays
            self.plant.set(self._usel, self.u)
            return
        s = self._put_u()
        if s > 1:
            self.fail("set", s)

    def set_states(self, t: float) -> None:
        """Time ``t`` and the continuous states from ``states``."""
        self.plant.time = t
        s = self._set_time(t)
        if s > 1:
            self.fail("set_time", s)
        s = self._set_states()
        if s > 1:
            self.fail("set_states", s)

    def derivatives(self) -> None:
        """The state derivatives into ``ders`` (their finiteness is the caller's to check,
        raising :meth:`Plant.non_finite_derivatives`)."""
        s = self._ders()
        if s > 1:
            self.fail("derivatives", s)

    def completed_step(self) -> bool:
        """``CompletedIntegratorStep``; True when the FMU asks for an event."""
        s = self._completed()
        if s > 1:
            self.fail("completed", s)
        if self._term.value:
            self.fail("completed", s, "the FMU requested termination")
        return bool(self._enter.value)

    def do_step(self, t: float, h: float) -> None:
        """One communication step of the FMU from ``t``."""
        s = self._do_step(t, h)
        if s > 1:
            self.fail("do_step", s)
        self.plant.time = t + h
