"""The time series of a run, preallocated: one row every ``every`` master steps.

The rows are one flat array whose columns follow a :class:`~cladp_verify.layout.Placed`
table (:data:`~cladp_verify.layout.RECORDER_ROW` for a closed loop), so that the compiled
kernel writes a whole row in place (at :meth:`Recorder.address`) and the NumPy controller
writes the same row by name (:meth:`Recorder.write`). Either way the row counts once the
loop :meth:`Recorder.commit` s it, after the step has passed its checks: a step that
fails leaves no row, so the last row is the last good state.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from . import critic
from .layout import Placed

MAX_RECORDS = 5000


class Recorder:
    """Rows of ``placed`` for a run of ``n_steps`` steps, recording every ``every`` steps
    and at the last one; ``data`` holds a view per column, ``k`` counts the committed rows."""

    def __init__(self, placed: Placed, n_steps: int, every: int):
        self.k = 0
        self.placed, self.n_steps, self.every = placed, n_steps, every
        self.width = placed.size
        self.flat = np.full((n_steps // every + 2, self.width), np.nan)
        self.data = placed.views(self.flat)

    def due(self, k: int) -> bool:
        """Whether step ``k`` is recorded."""
        return k % self.every == 0 or k == self.n_steps

    def address(self) -> int | None:
        """The address of the next free row, for the kernel to write (None when full)."""
        return self.flat.ctypes.data + self.k * self.width * 8 if self.k < len(self.flat) else None

    def write(self, values: Mapping[str, object]) -> None:
        """The next free row from ``values`` (a value for every column, by name); not yet
        counted (see :meth:`commit`)."""
        if self.k < len(self.flat):
            for key, arr in self.data.items():
                arr[self.k] = values[key]

    def commit(self, row: bool) -> None:
        """Count the row just written, if the step was a recorded one (``row``)."""
        if row and self.k < len(self.flat):
            self.k += 1

    def columns(self) -> dict[str, np.ndarray]:
        """The committed rows, a copy per column."""
        return {key: arr[:self.k].copy() for key, arr in self.data.items()}

    def series(self) -> dict[str, np.ndarray]:
        """The recorded rows of a closed loop; ``||Gamma||``, its smallest eigenvalue and the
        excitation ``lambda_min(sum_i w_i w_i'/rho_i)/N`` come from batched eigenvalue
        calls here."""
        out = {key: arr[:self.k].copy() for key, arr in self.data.items() if key not in ("Gamma", "excitation_matrix")}
        g = critic.eigenvalue_range(self.data["Gamma"][:self.k])
        out["gamma_norm"], out["gamma_min"] = g[:, 1], g[:, 0]
        out["excitation"] = critic.eigenvalue_range(self.data["excitation_matrix"][:self.k])[:, 0]
        return out
