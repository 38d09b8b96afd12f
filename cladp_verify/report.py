"""Self-contained HTML reports, the index of several runs, and the Markdown summary.

Reads only what a run saved (``results.json``, ``timeseries.npz``, ``maps.npz``), so
``cladp-verify report DIR`` rebuilds a report without re-running. Plots are Plotly figures
(zoom, hover); plotly.js from the plotly package is inlined so the page works offline.
Every string from a user file goes through jinja2's autoescaping, and the figure data is
embedded with ``tojson``.
"""
from __future__ import annotations

import importlib.metadata as md
import os
from pathlib import Path

import jinja2
import numpy as np

from . import results as results_mod
from .gates import REGISTRY

MAX_POINTS = 1500          # display decimation per series; results are not changed
_env = jinja2.Environment(loader=jinja2.PackageLoader("cladp_verify", "templates"),
                          autoescape=True, trim_blocks=True, lstrip_blocks=True)
_env.filters["num"] = lambda v: (f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool)
                                 else ("[" + ", ".join(f"{x:.4g}" for x in v) + "]" if isinstance(v, list)
                                       and all(isinstance(x, (int, float)) for x in v) else str(v)))


def plotly_js() -> str:
    import plotly
    return (Path(plotly.__file__).parent / "package_data" / "plotly.min.js").read_text(encoding="utf-8")


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("cladp-verify", "fmpy", "control", "numpy", "scipy", "sympy", "cvxpy", "pydantic", "jinja2", "plotly"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _decimate(t: np.ndarray) -> np.ndarray:
    step = max(1, -(-len(t) // MAX_POINTS))
    idx = np.arange(0, len(t), step)
    if len(t) and idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    return idx


def _lines(t, Y, names, dash=None, group=None, yaxis=None):
    Y = np.asarray(Y)
    Y = Y.reshape(len(Y), -1)
    traces = []
    for k in range(Y.shape[1]):
        tr = {"type": "scatter", "mode": "lines", "x": _finite(t), "y": _finite(Y[:, k]), "name": names[k],
              "line": {"width": 1.5, **({"dash": dash} if dash else {})}}
        if group:
            tr["legendgroup"] = group
        if yaxis:
            tr["yaxis"] = yaxis
        traces.append(tr)
    return traces


def _hlines(t, values, names):
    return [{"type": "scatter", "mode": "lines", "x": [float(t[0]), float(t[-1])], "y": [float(v), float(v)],
             "name": name, "line": {"dash": "dash", "width": 1.2, "color": "#444"}}
            for v, name in zip(values, names)]


def _finite(a) -> list:
    """Display values: 6 significant digits, non-finite as gaps."""
    return [float(f"{v:.6g}") if np.isfinite(v) else None for v in np.asarray(a, float)]


def _layout(title, xlabel, ylabel, log=False, **kw):
    lay = {"title": {"text": title, "x": 0.01, "xanchor": "left", "y": 0.98, "font": {"size": 13}},
           "margin": {"l": 70, "r": 70, "t": 60, "b": 90}, "height": 420,
           "xaxis": {"title": {"text": xlabel}}, "yaxis": {"title": {"text": ylabel}, **({"type": "log"} if log else {})},
           "legend": {"orientation": "h", "y": -0.3, "yanchor": "top"}}
    lay.update(kw)
    return lay


def figures(summary: dict, series: dict, maps: dict | None) -> list[dict]:
    """The report's plots as Plotly figure dicts (``id``, ``data``, ``layout``)."""
    if not series or not len(series.get("t", [])):
        return []
    idx = _decimate(series["t"])
    t = series["t"][idx]
    S = {k: np.asarray(v)[idx] for k, v in series.items()}
    n, m = S["x"].shape[1], S["u"].shape[1]
    L, p = S["Wc"].shape[1], S["theta"].shape[1]
    ref = summary.get("reference") or {}
    figs = []
    figs.append({"id": "states", "data": _lines(t, S["x"], [f"x{k + 1}" for k in range(n)]) +
                 _lines(t, S["u"], [f"u{k + 1}" for k in range(m)], dash="dot", yaxis="y2"),
                 "layout": _layout("States and control", "time t [s]", "state x",
                                   yaxis2={"title": {"text": "control u"}, "overlaying": "y", "side": "right"})})
    wdata = _lines(t, S["Wc"], [f"Wc{k + 1}" for k in range(L)], group="c") + \
        _lines(t, S["Wa"], [f"Wa{k + 1}" for k in range(L)], dash="dot", group="a")
    if ref.get("critic_weights"):
        wdata += _hlines(t, ref["critic_weights"], [f"W*{k + 1} ({ref.get('source')})" for k in range(L)])
    wlay = _layout("Critic (solid) and actor (dotted) weights; reference dashed", "time t [s]", "weight")
    if L > 4:   # many weights: a scrollable legend beside the plot keeps the plot readable
        wlay["legend"] = {"orientation": "v", "x": 1.02, "y": 1.0, "font": {"size": 10}}
        wlay["margin"]["r"] = 140
    figs.append({"id": "weights", "data": wdata, "layout": wlay})
    tdata = _lines(t, S["theta"], [f"theta_hat{k + 1}" for k in range(p)])
    if ref.get("parameters"):
        tdata += _hlines(t, ref["parameters"], [f"theta*{k + 1}" for k in range(p)])
    figs.append({"id": "parameters", "data": tdata,
                 "layout": _layout("Parameter estimates; true values dashed", "time t [s]", "theta")})
    figs.append({"id": "gamma", "data": _lines(t, S["gamma_norm"], ["||Gamma||"]),
                 "layout": _layout("Least-squares gain ||Gamma|| (eq:criticupdate)", "time t [s]", "||Gamma||", log=True)})
    pos = lambda a: np.where(np.asarray(a) > 0, a, np.nan)
    figs.append({"id": "rank", "data": _lines(t, pos(S["history_lambda_min"]), ["lambda_min(sum_j Yj'Yj)  (eq:RankCond)"]) +
                 _lines(t, pos(S["excitation"]), ["lambda_min(sum_i w_i w_i'/rho_i)/N  (eq:PEFreeCond)"]),
                 "layout": _layout("Rank conditions", "time t [s]", "minimum eigenvalue", log=True)})
    figs.append({"id": "bellman", "data": _lines(t, pos(np.abs(S["bellman_error"])), ["|delta| on the trajectory (eq:delta3)"]) +
                 _lines(t, pos(S["bellman_error_points_rms"]), ["RMS delta_i over the points (eq:deltai1)"]),
                 "layout": _layout("Bellman error", "time t [s]", "|delta|", log=True)})
    oc = summary.get("optimal_control")
    if oc and oc.get("rows"):
        idx_x = list(range(1, len(oc["rows"]) + 1))
        figs.append({"id": "optimal", "data": [
            {"type": "scatter", "mode": "markers+lines", "x": idx_x, "y": [r["J_star"] for r in oc["rows"]], "name": "J*(x0)"},
            {"type": "scatter", "mode": "markers+lines", "x": idx_x, "y": [r["V_hat"] for r in oc["rows"]], "name": "V_hat(x0)",
             "line": {"dash": "dot"}},
            {"type": "scatter", "mode": "markers+lines", "x": idx_x, "y": [r["J_learned"] for r in oc["rows"]],
             "name": "realised cost, learned policy", "line": {"dash": "dash"}}],
            "layout": _layout("Optimal cost, learned value and realised cost per initial state", "initial state #", "cost")})
    if maps:
        a1, a2 = _finite(maps["axis1"]), _finite(maps["axis2"])
        grid = lambda z: [_finite(row) for row in np.asarray(z)]
        figs.append({"id": "value", "data": [
            {"type": "contour", "x": a1, "y": a2, "z": grid(maps["V_hat"]), "name": "V_hat",
             "contours": {"coloring": "lines", "showlabels": True}, "line": {"width": 2}, "colorscale": "Blues",
             "showscale": False},
            {"type": "contour", "x": a1, "y": a2, "z": grid(maps["V_ref"]), "name": "V reference",
             "contours": {"coloring": "lines"}, "line": {"dash": "dash", "width": 1.5}, "colorscale": "Reds",
             "showscale": False}],
            "layout": _layout("Learned value V_hat (blue) and reference (red, dashed), x3.. = 0", "x1", "x2")})
        figs.append({"id": "policy", "data": [
            {"type": "heatmap", "x": a1, "y": a2, "z": grid(maps["policy_error"]), "colorscale": "Viridis",
             "colorbar": {"title": {"text": "|u_hat - u_ref|"}}}],
            "layout": _layout("Policy error |u_hat - u_ref|, x3.. = 0", "x1", "x2")})
        P = np.asarray(maps["points"])
        figs.append({"id": "plane", "data": [
            {"type": "scatter", "mode": "markers", "x": P[:, 0].tolist(), "y": (P[:, 1] if P.shape[1] > 1 else 0 * P[:, 0]).tolist(),
             "name": "extrapolation points", "marker": {"symbol": "x", "size": 7, "color": "#888"}},
            {"type": "scatter", "mode": "lines", "x": _finite(S["x"][:, 0]),
             "y": _finite(S["x"][:, 1] if n > 1 else 0 * S["x"][:, 0]), "name": "trajectory x(t)",
             "line": {"width": 2}}],
            "layout": _layout("Extrapolation points and trajectory", "x1", "x2")})
    return figs


def write_report(out_dir: str | Path) -> Path:
    """Write ``report.html`` for the results folder ``out_dir``."""
    out_dir = Path(out_dir)
    res = results_mod.load(out_dir)
    summary = res.as_dict()
    html = _env.get_template("report.html.j2").render(
        s=summary, figures=figures(summary, res.series, res.maps), versions=versions(), plotly_js=plotly_js(),
        gate_kinds={k: g.description for k, g in REGISTRY.items()})
    return results_mod.write_text(out_dir / "report.html", html)


def write_index(run_dirs: list[Path], out: str | Path) -> Path:
    """``index.html``: one row per scenario, verdict, key errors, link to its report."""
    out = Path(out)
    rows = []
    for d in run_dirs:
        s = results_mod.load(d).as_dict()
        rows.append({"name": s["scenario"]["name"], "passed": s["passed"], "status": s["status"],
                     "link": os.path.relpath(Path(d) / "report.html", out.parent),
                     "gates": s["gates"], "failure": s.get("failure")})
    return results_mod.write_text(out, _env.get_template("index.html.j2").render(rows=rows, versions=versions()))


def markdown_summary(run_dirs: list[Path]) -> str:
    """A short Markdown table of verdicts and gates (for CI step summaries)."""
    lines = ["| scenario | verdict | gates |", "|---|---|---|"]
    for d in run_dirs:
        res = results_mod.load(d)
        gates = "; ".join(f"{g.name} {'pass' if g.passed else 'FAIL'} ({_env.filters['num'](g.value)})"
                          for g in res.gates)
        name = res.scenario.name.replace("|", "\\|")
        lines.append(f"| {name} | {'PASS' if res.passed else 'FAIL'} | {gates.replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def _outcome_by_initial_state(rows: list[dict]) -> dict | None:
    """Where the runs of a sweep over ``x0`` started, by outcome (first two state components;
    the run number and the failure are in the hover text). None when x0 was not varied."""
    runs = [r for r in rows if isinstance(r.get("values"), dict) and r["values"].get("x0")]
    if not runs:
        return None
    groups = {("all gates passed", "#2ca02c"): [r for r in runs if r.get("passed")],
              ("completed, a gate failed", "#ff7f0e"): [r for r in runs if r.get("status") == "completed" and not r.get("passed")],
              ("failed (diverged, FMU error, crash)", "#d62728"): [r for r in runs if r.get("status") != "completed"]}
    data = []
    for (name, color), rs in groups.items():
        x0 = [r["values"]["x0"] for r in rs]
        data.append({"type": "scatter", "mode": "markers", "name": f"{name} ({len(rs)})",
                     "x": [float(v[0]) for v in x0], "y": [float(v[1]) if len(v) > 1 else 0.0 for v in x0],
                     "text": [f"run {r['run']}: {r.get('detail') or r.get('status')}" for r in rs],
                     "marker": {"size": 7, "color": color}})
    return {"id": "outcome_by_x0", "data": data,
            "layout": _layout("Outcome by initial state", "x0[0]", "x0[1]")}


def write_sweep_report(out_dir: Path, summary: dict, rows: list[dict]) -> Path:
    """``sweep.html``: success rates with confidence intervals, error and convergence-time
    distributions, failure reasons and the worst runs with the command that re-runs each."""
    def hist(key, title, xlabel, log=False):
        vals = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
        if log:
            vals = [np.log10(max(v, 1e-300)) for v in vals]
        return {"id": key, "data": [{"type": "histogram", "x": _finite(vals), "nbinsx": 30, "name": key}],
                "layout": _layout(title, xlabel, "runs")}
    figs = [hist("critic_error", "Final critic weight error (log10 of max |Wc - W*|)", "log10 error", log=True),
            hist("parameter_error", "Final parameter error (max |theta_hat - theta*|)", "error"),
            hist("convergence_time", "Time for the critic to stay within 2 % of W*", "time t [s]")]
    outcome = _outcome_by_initial_state(rows)
    if outcome is not None:
        figs.append(outcome)
    html = _env.get_template("sweep.html.j2").render(s=summary, rows=rows, figures=figs, versions=versions(),
                                                     plotly_js=plotly_js())
    return results_mod.write_text(Path(out_dir) / "sweep.html", html)
