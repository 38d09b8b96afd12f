"""Work done in a child process that the caller can always stop: a run of an FMU.

An FMU is native code: it can crash the process (a segfault, ``abort``), end it (``exit``),
hang inside C where no Python check runs, or close the process's standard streams. Run in
a supervised child (:func:`call`), any of these ends only the child, and the parent, which
never loads the FMU, says what happened: the child's return value, its exception, or an
:class:`Ended` (``crash`` with the exit code or signal, or ``timeout`` after it was killed
at the time limit).

The child is always reaped: killed at the time limit, killed when the parent is
interrupted (after :data:`GRACE` seconds in which it may save what it has), and, on
Linux, killed by the kernel when its parent dies (``PR_SET_PDEATHSIG``), even by ``kill
-9``. Where ``fork`` is available the child is forked (a few milliseconds: it inherits the
imported toolkit); elsewhere it is spawned.

A :class:`Server` is such a child kept for many calls, one after the other (a sweep's
runs in a worker): each call is supervised as :func:`call`'s, and a child that crashed or
was killed at a call's time limit is replaced by a fresh one for the next call.
"""
from __future__ import annotations

import contextlib
import gc
import multiprocessing
import os
import signal
import sys
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .errors import Terminated

# the BLAS libraries' thread counts for a process of the toolkit (a command's own, a sweep's
# workers), set before NumPy loads: the toolkit's matrices are small, so more threads gain
# nothing, and on a loaded machine their hand-offs cost several times the work
ONE_BLAS_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Seconds an interrupted parent waits for its child to stop and save before killing it.
GRACE = 5.0


@dataclass(frozen=True)
class Ended:
    """A child that did not return: ``reason`` is ``crash`` (it died or exited, ``how``
    says by which signal or exit code) or ``timeout`` (it was killed at the limit)."""

    reason: str
    how: str


@dataclass(frozen=True)
class Raised:
    """A child whose work raised ``error``; ``trace`` is its formatted traceback."""

    error: BaseException
    trace: str


def _context():
    """``fork`` where the platform has it (Linux), ``spawn`` elsewhere."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods and sys.platform.startswith("linux") else "spawn")


def forks() -> bool:
    """Whether :func:`call`'s child is forked (it then gets its arguments as they are in
    memory, unpickled: a loaded scenario is not loaded again)."""
    return _context().get_start_method() == "fork"


def _die_with_parent(parent: int) -> None:
    """Linux: the kernel kills this process when its parent dies (any way, ``kill -9`` too)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:                                          # it died before prctl took effect
        os._exit(1)


def _interrupt_once(signum, frame):
    """In the child: the first SIGINT or SIGTERM raises :class:`KeyboardInterrupt` (the
    run stops and saves what it has), later ones are ignored, so the parent's forwarded
    signal and the terminal's Ctrl-C do not interrupt that saving."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


def _settle(parent: int, interruptible: bool) -> None:
    """A supervised child's set-up, first thing after it starts."""
    gc.freeze()           # what the fork inherited is never collected here: the collector would touch, and so
    _die_with_parent(parent)  # copy, every page of the parent's heap (a sweep run took 0.37 s instead of 0.11 s)
    try:
        signal.set_wakeup_fd(-1)                 # a forked event loop's wakeup pipe is the parent's
    except (ValueError, OSError):
        pass
    import faulthandler
    faulthandler.disable()   # a crash of the FMU here is the parent's to report (as "crash"), not a dump of
    handler = _interrupt_once if interruptible else signal.SIG_IGN   # the Python stacks (pytest enables it)
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _answer(conn, func: Callable[..., Any], args: tuple) -> None:
    """Do ``func(*args)`` and send the parent its value or what it raised."""
    try:
        message: Any = ("value", func(*args))
    except BaseException as e:  # noqa: BLE001 - everything the work raised goes to the parent
        message = ("raised", e, traceback.format_exc())
    try:
        conn.send(message)
    except Exception as e:  # noqa: BLE001 - an exception that does not pickle goes as text
        conn.send(("raised", RuntimeError(f"{type(message[1]).__name__}: {message[1]}"), str(e)))


def _child(conn, parent: int, func: Callable[..., Any], args: tuple, interruptible: bool) -> None:
    _settle(parent, interruptible)
    _answer(conn, func, args)
    conn.close()


def _serve(conn, parent: int, interruptible: bool) -> None:
    """A :class:`Server`'s child: the calls its parent sends, one after the other, until
    the parent sends None or closes its end."""
    _settle(parent, interruptible)
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            break
        if request is None:
            break
        _answer(conn, *request)
    conn.close()


def _launch(proc) -> None:
    """Start the supervised child ``proc``: stdout and stderr flushed first (a forked child
    would print the parent's buffered text again), allowed from a daemonic process."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    with _may_have_children(), warnings.catch_warnings():
        # Python 3.12+ warns on fork in a threaded process (a Dask worker): the child runs one run
        # (numpy, the FMU) and exits, touching none of the worker's own machinery; one stuck anyway
        # would be killed at the time limit like a hung FMU
        warnings.filterwarnings("ignore", message=r".*use of fork\(\) may lead to deadlocks", category=DeprecationWarning)
        proc.start()


def _pass_on(e: KeyboardInterrupt, proc, conn, exits: bool) -> None:
    """Pass the parent's interrupt ``e`` on to the child (SIGTERM for :class:`Terminated`,
    else SIGINT) and give it :data:`GRACE` seconds to stop and save what it has."""
    if proc.is_alive() and proc.pid is not None:
        os.kill(proc.pid, signal.SIGTERM if isinstance(e, Terminated) else signal.SIGINT)
        _wait(proc, conn, time.monotonic() + GRACE, exits=exits)


def call(func: Callable[..., Any], args: tuple = (), time_limit: float | None = None,
         interruptible: bool = True) -> Any:
    """``func(*args)`` in a supervised child process: its return value, a :class:`Raised`
    when it raised, or an :class:`Ended` when it crashed, exited or passed ``time_limit``
    seconds. With ``interruptible`` the child stops on SIGINT and SIGTERM as a run does
    (records what it has), else it ignores them and only the parent decides. A
    :class:`KeyboardInterrupt` (or :class:`Terminated`) in the parent is passed on to the
    child as SIGINT (SIGTERM), which gets :data:`GRACE` seconds to stop and save what it
    has before it is killed; the interrupt then goes on in the parent."""
    ctx = _context()
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(send, os.getpid(), func, args, interruptible), daemon=True)
    _launch(proc)
    send.close()
    try:
        return _wait(proc, receive, None if time_limit is None else time.monotonic() + time_limit)
    except KeyboardInterrupt as e:
        _pass_on(e, proc, receive, exits=True)
        raise
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join()
        receive.close()


@contextlib.contextmanager
def _may_have_children():
    """Let a daemonic process (a Dask worker started by ``dask worker``) start the child:
    multiprocessing refuses children to daemons so that none outlive them, which
    ``PR_SET_PDEATHSIG`` and the reaping in :func:`call` already ensure."""
    config = multiprocessing.current_process()._config         # type: ignore[attr-defined]
    daemon = config.get("daemon")
    config["daemon"] = False
    try:
        yield
    finally:
        if daemon is not None:
            config["daemon"] = daemon
        else:
            config.pop("daemon", None)


def _wait(proc, receive, deadline: float | None, exits: bool = True) -> Any:
    """What the child sends, or how it ended; it is killed at ``deadline``. A child that
    ``exits`` after it sent its answer is joined."""
    from multiprocessing.connection import wait
    while True:
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        ready = wait([receive, proc.sentinel], left)
        if receive in ready:
            try:
                message = receive.recv()
            except EOFError:                          # it died after closing its end: see how below
                ready = [proc.sentinel]
            else:
                if exits:
                    proc.join(GRACE)                  # it is exiting; one stuck in its exit is killed by call()
                return message[1] if message[0] == "value" else Raised(message[1], message[2])
        if proc.sentinel in ready:
            proc.join()
            code = proc.exitcode
            assert code is not None
            return Ended("crash", f"signal {-code}" if code < 0 else f"exit code {code}")
        if deadline is not None and time.monotonic() >= deadline:
            proc.kill()
            proc.join()
            return Ended("timeout", "killed at the time limit")


class Server:
    """A supervised child that does many calls one after the other, as :func:`call` does
    one: each :meth:`call` returns the value, a :class:`Raised` or an :class:`Ended`. The
    child lives on between calls, so what a call leaves in it (imported modules, loaded
    libraries, caches) serves the next: a sweep's runs of one scenario in a worker. A
    child that crashed, exited or passed its time limit (killed) ends only that call; the
    next call forks a new child. After ``max_calls`` calls the child is replaced by a
    fresh one, so that whatever the calls leak (an FMU's native memory) stays bounded.
    :meth:`close` ends the child (a child also dies with its parent, as :func:`call`'s)."""

    def __init__(self, interruptible: bool = False, max_calls: int | None = 1000):
        self.interruptible, self.max_calls = interruptible, max_calls
        self._proc: Any = None
        self._conn: Any = None
        self.calls = 0                        # calls answered by the current child
        self.started = 0                      # children started

    def _start(self) -> None:
        self.close()
        ctx = _context()
        mine, theirs = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_serve, args=(theirs, os.getpid(), self.interruptible), daemon=True)
        _launch(proc)
        theirs.close()
        self._proc, self._conn, self.calls = proc, mine, 0
        self.started += 1

    def alive(self) -> bool:
        """Whether the next call goes to the child that answered the last one."""
        return (self._proc is not None and self._proc.is_alive()
                and not (self.max_calls and self.calls >= self.max_calls))

    def call(self, func: Callable[..., Any], args: tuple = (), time_limit: float | None = None) -> Any:
        """``func(*args)`` in the child, as :func:`call` (``func`` and ``args`` pickle)."""
        if not self.alive():
            self._start()
        proc, conn = self._proc, self._conn
        try:
            conn.send((func, args))
        except (BrokenPipeError, ConnectionResetError, EOFError):   # it died between calls: a fresh one
            self._start()
            proc, conn = self._proc, self._conn
            conn.send((func, args))
        try:
            outcome = _wait(proc, conn, None if time_limit is None else time.monotonic() + time_limit, exits=False)
        except KeyboardInterrupt as e:
            _pass_on(e, proc, conn, exits=False)
            self.close()
            raise
        self.calls += 1
        if isinstance(outcome, Ended):
            self.close()
        return outcome

    def close(self) -> None:
        """End the child (asked to stop, killed after :data:`GRACE` seconds)."""
        proc, conn, self._proc, self._conn = self._proc, self._conn, None, None
        if proc is None:
            return
        if proc.is_alive():
            try:
                conn.send(None)
            except (OSError, ValueError):
                pass
            proc.join(GRACE)
        if proc.is_alive():
            proc.kill()
        proc.join()
        conn.close()
