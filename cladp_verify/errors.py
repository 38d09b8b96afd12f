"""The toolkit's own error types.

Every error a user can cause is an :class:`InputError` (exit code 2, one line naming the
file and the key). Failures of an FMU at run time are :class:`FMUCallError`; they end a run
but the run's results are still written.
"""
from __future__ import annotations


class CladpError(Exception):
    """Base class of every error raised on purpose by cladp-verify."""


class InputError(CladpError):
    """Bad user input: a scenario, a command-line option or an FMU file.

    Parameters
    ----------
    message : str
        What is wrong and what was expected.
    file : str, optional
        The file the problem is in.
    key : str, optional
        The dotted key (``gains.eta_c2``) or variable name concerned.
    line : int, optional
        The line in ``file``, where known.
    """

    def __init__(self, message: str, file: str | None = None, key: str | None = None,
                 line: int | None = None):
        self.message, self.file, self.key, self.line = message, file, key, line
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = self.file or ""
        if self.line is not None:
            where += f":{self.line}"
        if self.key:
            where += f" [{self.key}]" if where else f"[{self.key}]"
        return f"{where}: {self.message}" if where else self.message


class FMUError(InputError):
    """An FMU that cannot be used: unreadable, invalid, or without a usable binary."""


class BuildError(FMUError):
    """Compiling a source-code FMU failed; the message carries the command and its output."""


class FMUCallError(CladpError):
    """An FMI function returned an error status or produced non-finite values.

    Parameters
    ----------
    fmu : str
        The FMU's file name.
    call : str
        The FMI function, e.g. ``fmi2DoStep``.
    time : float
        Simulation time of the failing call.
    detail : str
        What the FMU or the toolkit reported.
    """

    def __init__(self, fmu: str, call: str, time: float, detail: str = ""):
        self.fmu, self.call, self.time, self.detail = fmu, call, time, detail
        text = f"{fmu}: {call} failed at t = {time:.6g}"
        super().__init__(f"{text}: {detail}" if detail else text)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as an interrupt (the command line installs the handler) so that it
    stops a run as Ctrl-C does: what finished is kept, every ``finally`` runs (a supervised
    child is ended, a half-written folder removed), and the exit code is 143."""
