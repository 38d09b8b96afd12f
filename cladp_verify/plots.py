"""Matplotlib figures of a run for notebooks and scripts (the HTML report uses Plotly):
one axis per series, legends with the scenario's names, axis labels with the FMU's units."""
from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from .timeseries import columns, label

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TITLES = {"x": "states", "u": "control inputs", "x_hat": "observer states", "theta": "parameter estimates",
          "Wc": "critic weights", "Wa": "actor weights", "gamma_norm": "||Gamma||",
          "bellman_error": "Bellman error on the trajectory", "excitation": "eq:PEFreeCond excitation",
          "history_lambda_min": "eq:RankCond lambda_min"}


def plot_results(res, keys: Sequence[str] = ("x", "u", "Wc", "theta")) -> Figure:
    """The figure: for each key, its columns against time, the reference dashed where
    there is one (weights, parameters)."""
    import matplotlib.pyplot as plt
    cols = columns(res.series, res.names)
    t = next(v for c, v, _ in cols if c == "time")
    keys = [k for k in keys if any(c == k or c.startswith(k + ".") for c, _, _ in cols)]
    fig, axes = plt.subplots(len(keys), 1, figsize=(7, 2.4 * len(keys)), sharex=True, squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        mine = [(c, v, u) for c, v, u in cols if c == key or c.startswith(key + ".")]
        shown = res.names.display(key, len(mine)) if len(mine) > 1 or "." in mine[0][0] else [key]
        for (_, v, u), name in zip(mine, shown):
            ax.plot(t, v, label=label(name, u))
        ref = _reference(res, key)
        if ref is not None:
            for value in ref:
                ax.axhline(value, color="0.4", linestyle="--", linewidth=0.8)
        units = sorted({u for _, _, u in mine if u})
        ax.set_ylabel(TITLES.get(key, key) + (f" [{', '.join(units)}]" if units else ""))
        ax.legend(loc="upper right", fontsize=8, ncol=min(len(mine), 4))
    axes[-1, 0].set_xlabel("time t [s]")
    fig.suptitle(f"{res.scenario.name} ({res.status})")
    fig.tight_layout()
    return fig


def _reference(res, key):
    if res.reference is None:
        return None
    if key in ("Wc", "Wa"):
        return list(res.reference.critic_weights)
    if key == "theta" and res.reference.theta is not None:
        return list(res.reference.theta)
    return None
