"""Matplotlib figures of a run for notebooks and scripts (the HTML report uses Plotly):
one axis per series, legends with the scenario's names, axis labels with the FMU's units."""
from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .timeseries import Names, columns, label

if TYPE_CHECKING:
    from matplotlib.figure import Figure

Columns = list[tuple[str, np.ndarray, str | None]]     # timeseries.columns: name, values, unit

TITLES = {"x": "states", "u": "control inputs", "x_hat": "observer states", "theta": "parameter estimates",
          "Wc": "critic weights", "Wa": "actor weights", "gamma_norm": "||Gamma||",
          "bellman_error": "Bellman error on the trajectory", "excitation": "eq:PEFreeCond excitation",
          "history_lambda_min": "eq:RankCond lambda_min"}


DEFAULT_KEYS = ("x", "u", "Wc", "theta")


def plot_results(res: Any, keys: Sequence[str] | str | None = None) -> Figure:
    """The figure: for each key, its columns against time, the reference dashed where
    there is one (weights, parameters). ``res`` is a :class:`~cladp_verify.results.Results`
    (of the layer above, so not imported here); ``keys`` None: those of
    :data:`DEFAULT_KEYS` the run recorded; otherwise each must be a recorded quantity or
    one of its columns (:func:`plot_keys`)."""
    import matplotlib.pyplot as plt
    cols = columns(res.series, res.names)
    keys = plot_keys(cols, keys)
    t = next(v for c, v, _ in cols if c == "time")
    fig, axes = plt.subplots(len(keys), 1, figsize=(7, 2.4 * len(keys)), sharex=True, squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        mine = [(c, v, u) for c, v, u in cols if c == key or c.startswith(key + ".")]
        shown = _shown(res.names, cols, key, mine)
        for (_, v, u), name in zip(mine, shown):
            ax.plot(t, v, label=label(name, u))
        ref = _reference(res, key)
        if ref is not None:
            for value in ref:
                ax.axhline(value, color="0.4", linestyle="--", linewidth=0.8)
        units = list(dict.fromkeys(u for _, _, u in mine if u))      # in the order of the columns
        ax.set_ylabel(TITLES.get(key.split(".")[0], key) + (f" [{', '.join(units)}]" if units else ""))
        ax.legend(loc="upper right", fontsize=8, ncol=min(len(mine), 4))
    axes[-1, 0].set_xlabel("time t [s]")
    fig.suptitle(f"{res.scenario.name} ({res.status})")
    fig.tight_layout()
    return fig


def plot_keys(cols: Columns, keys: Sequence[str] | str | None) -> list[str]:
    """The quantities to plot: ``keys`` checked against the recorded columns ``cols``
    (a quantity such as ``x`` or ``Wc``, or one column such as ``x.x1``; a single string
    is one key), or with ``keys`` None those of :data:`DEFAULT_KEYS` that were recorded.
    A key that names nothing recorded is a ``ValueError`` naming it and the known ones."""
    known = list(dict.fromkeys(c.split(".")[0] for c, _, _ in cols if c != "time"))
    if not known or not any(c == "time" for c, _, _ in cols):
        raise ValueError("plot: this run recorded no time series")
    if keys is None:
        return [k for k in DEFAULT_KEYS if k in known] or known[:1]
    keys = [keys] if isinstance(keys, str) else list(keys)
    names = {c for c, _, _ in cols if c != "time"} | set(known)
    unknown = [k for k in keys if not isinstance(k, str) or k not in names]
    if unknown or not keys:
        what = (f"unknown quantit{'y' if len(unknown) == 1 else 'ies'} {', '.join(map(repr, unknown))}" if unknown
                else "no quantity given")
        raise ValueError(f"plot: {what}; this run recorded {', '.join(known) or 'nothing'} "
                         "(or one of their columns, such as x.x1)")
    return keys


def _shown(names: Names, cols: Columns, key: str, mine: Columns) -> list[str]:
    """The legend names of ``mine``, the columns of ``key``: the scenario's names of a
    quantity's elements, or of the one element a column key (``x.x1``) names."""
    if "." not in key:
        return names.display(key, len(mine)) if len(mine) > 1 or "." in mine[0][0] else [key]
    base = key.split(".")[0]
    every = [c for c, _, _ in cols if c.startswith(base + ".")]
    return [names.display(base, len(every))[every.index(key)]]


def _reference(res: Any, key: str) -> list[float] | None:
    if res.reference is None:
        return None
    if key in ("Wc", "Wa"):
        return list(res.reference.critic_weights)
    if key == "theta" and res.reference.theta is not None:
        return list(res.reference.theta)
    return None
