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
from .timeseries import label

MAX_POINTS = 1500          # display decimation per series; results are not changed
_env = jinja2.Environment(loader=jinja2.PackageLoader("cladp_verify", "templates"),
                          autoescape=True, trim_blocks=True, lstrip_blocks=True)
_env.filters["num"] = lambda v: ("n/a" if v is None else f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool)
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
    nm = results_mod.from_json(results_mod.Names, summary.get("names") or {})
    x_names = [label(a, u) for a, u in zip(nm.display("x", n), nm.units("x", n))]
    u_names = [label(a, u) for a, u in zip(nm.display("u", m), nm.units("u", m))]
    x_units = sorted({u for u in nm.units("x", n) if u})
    u_units = sorted({u for u in nm.units("u", m) if u})
    basis = nm.elements("Wc", L)
    figs = []
    figs.append({"id": "states", "data": _lines(t, S["x"], x_names) + _lines(t, S["u"], u_names, dash="dot", yaxis="y2"),
                 "layout": _layout("States and control", "time t [s]",
                                   "state" + (f" [{', '.join(x_units)}]" if x_units else ""),
                                   yaxis2={"title": {"text": "control" + (f" [{', '.join(u_units)}]" if u_units else "")},
                                           "overlaying": "y", "side": "right"})})
    wdata = _lines(t, S["Wc"], [f"Wc {b}" for b in basis], group="c") + \
        _lines(t, S["Wa"], [f"Wa {b}" for b in basis], dash="dot", group="a")
    if ref.get("critic_weights"):
        wdata += _hlines(t, ref["critic_weights"], [f"W* {b} ({ref.get('source')})" for b in basis])
    wlay = _layout("Critic (solid) and actor (dotted) weights; reference dashed", "time t [s]", "weight")
    if L > 4:   # many weights: a scrollable legend beside the plot keeps the plot readable
        wlay["legend"] = {"orientation": "v", "x": 1.02, "y": 1.0, "font": {"size": 10}}
        wlay["margin"]["r"] = 140
    figs.append({"id": "weights", "data": wdata, "layout": wlay})
    pnames = nm.elements("theta", p)
    tdata = _lines(t, S["theta"], [f"{a} estimate" for a in pnames])
    if ref.get("parameters"):
        tdata += _hlines(t, ref["parameters"], [f"{a} true" for a in pnames])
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


PLOTLY_FILE = "plotly.min.js"

# the update laws the report shows, rendered to MathML (no script, works offline)
FORMULAS = [
    ("Bellman error on the trajectory (eq:delta3)",
     r"\hat{\delta} = \omega^{T}\hat{W}_{c} + x^{T}Qx + \hat{u}^{T}R\hat{u},\quad "
     r"\omega = \sigma'(x)\left(f_{0}(x) + Y(x)\hat{\theta} + g(x)\hat{u}\right)"),
    ("Policy (eq:Vu)", r"\hat{u}(x) = -\frac{1}{2}R^{-1}g(x)^{T}\sigma'(x)^{T}\hat{W}_{a}"),
    ("Critic (eq:criticupdate)",
     r"\dot{\hat{W}}_{c} = -\eta_{c1}\Gamma\frac{\omega}{\rho}\hat{\delta}"
     r" - \frac{\eta_{c2}}{N}\Gamma\sum_{i=1}^{N}\frac{\omega_{i}}{\rho_{i}}\hat{\delta}_{i},\quad "
     r"\rho = 1 + \nu\omega^{T}\Gamma\omega"),
    ("Sufficient gain conditions (eq:conditions1)",
     r"\underline{q} > \vartheta_{1},\quad \eta_{a2} > -\frac{\eta_{a1}}{2} + \vartheta_{7}\overline{W}"
     r"\frac{2\zeta_{2}+1}{2\zeta_{2}},\quad k_{\theta} > \frac{\vartheta_{2}}{\underline{y}\zeta_{1}}"
     r" + \frac{\vartheta_{3}\overline{Z}}{\underline{y}}"),
]


def formulas() -> list[tuple[str, str]]:
    """``(title, MathML)`` of :data:`FORMULAS` (latex2mathml)."""
    from latex2mathml.converter import convert
    return [(title, convert(tex)) for title, tex in FORMULAS]


def render_report(res, standalone: bool = True, plotly_src: str = PLOTLY_FILE) -> str:
    """The HTML report of ``res``: plotly.js inlined (``standalone``) or loaded from
    ``plotly_src``, a file beside it."""
    summary = res.as_dict()
    return _env.get_template("report.html.j2").render(
        s=summary, figures=figures(summary, res.series, res.maps), versions=versions(),
        plotly_js=plotly_js() if standalone else None, plotly_src=plotly_src, formulas=formulas(),
        gate_kinds={k: g.description for k, g in REGISTRY.items()})


def write_plotly(folder: Path) -> Path:
    """``plotly.min.js`` in ``folder``, written once (the reports there share it)."""
    target = Path(folder) / PLOTLY_FILE
    if not target.exists() or target.stat().st_size != len(plotly_js().encode()):
        results_mod.write_text(target, plotly_js())
    return target


def write_report(out_dir: str | Path, standalone: bool = False, shared: str | Path | None = None,
                 res=None) -> Path:
    """Write ``report.html`` for the results folder ``out_dir``: self-contained with
    ``standalone``, else loading ``plotly.min.js`` from ``shared`` (a folder, default
    ``out_dir``), where it is written once. ``res`` is the Results just saved there
    (default: read from the folder)."""
    out_dir = Path(out_dir)
    res = res if res is not None else results_mod.load(out_dir)
    src = PLOTLY_FILE
    if not standalone:
        folder = Path(shared) if shared is not None else out_dir
        write_plotly(folder)
        src = os.path.relpath(folder / PLOTLY_FILE, out_dir)
    return results_mod.write_text(out_dir / "report.html", render_report(res, standalone, src))


def summary_html(res) -> str:
    """The verdict and gate table of a run, for a notebook's rich display."""
    return _env.get_template("summary.html.j2").render(s=res.as_dict())


HISTORY = "history.jsonl"
SPARK_W, SPARK_H = 160, 32


def critic_error(res) -> np.ndarray:
    """``||Wc(t) - W*|| / ||W*||`` over the recorded rows (empty without a reference)."""
    if res.reference is None or "Wc" not in res.series or not len(res.series["Wc"]):
        return np.zeros(0)
    W = np.asarray(res.reference.critic_weights, float)
    return np.linalg.norm(res.series["Wc"] - W, axis=1) / max(np.linalg.norm(W), 1e-300)


def sparkline(values, log: bool = True) -> str:
    """SVG polyline coordinates of ``values`` in a ``SPARK_W`` x ``SPARK_H`` box (log scale)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return ""
    if log:
        v = np.log10(np.maximum(v, 1e-16))
    v = v[np.linspace(0, len(v) - 1, min(len(v), 120)).astype(int)]
    lo, hi = float(v.min()), float(v.max())
    y = (SPARK_H - 2) * (1 - (v - lo) / (hi - lo if hi > lo else 1.0)) + 1
    x = np.linspace(1, SPARK_W - 1, len(v))
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y))


def append_history(root: Path, run_dirs: list[Path]) -> None:
    """One line per run in ``root/history.jsonl``: when, which scenario (and file hash), the
    verdict and the final critic error, for the index's trend across runs."""
    import json
    import time
    lines = []
    for d in run_dirs:
        res = results_mod.load(d)
        err = critic_error(res)
        lines.append(json.dumps({"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "name": res.scenario.name,
                                 "sha256": res.scenario.sha256, "passed": res.passed, "status": res.status,
                                 "critic_error": float(err[-1]) if len(err) and np.isfinite(err[-1]) else None}))
    with (Path(root) / HISTORY).open("a", encoding="utf-8") as f:
        f.write("".join(line + "\n" for line in lines))


def _history(root: Path) -> dict[str, list[dict]]:
    import json
    out: dict[str, list[dict]] = {}
    path = Path(root) / HISTORY
    if path.exists():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                h = json.loads(line)
            except ValueError:
                continue                              # a line cut by a kill: skip it
            out.setdefault(h.get("name"), []).append(h)
    return out


def write_index(run_dirs: list[Path], out: str | Path) -> Path:
    """``index.html``: one row per scenario with its verdict, key values, a sparkline of
    the critic's error over the run, the trend of the final error and the verdicts over the
    runs recorded in ``history.jsonl`` beside it, and a link to its report."""
    out = Path(out)
    history = _history(out.parent)
    rows = []
    for d in run_dirs:
        res = results_mod.load(d)
        s = res.as_dict()
        past = history.get(s["scenario"]["name"], [])[-30:]
        trend = [h["critic_error"] for h in past if h.get("critic_error") is not None]
        rows.append({"name": s["scenario"]["name"], "passed": s["passed"], "status": s["status"],
                     "link": os.path.relpath(Path(d) / "report.html", out.parent),
                     "gates": s["gates"], "failure": s.get("failure"), "spark": sparkline(critic_error(res)),
                     "trend": sparkline(trend) if len(trend) > 1 else "", "runs": len(past),
                     "passes": sum(bool(h.get("passed")) for h in past)})
    return results_mod.write_text(out, _env.get_template("index.html.j2").render(
        rows=rows, versions=versions(), spark_w=SPARK_W, spark_h=SPARK_H))


def _md(text) -> str:
    """Text safe in a Markdown table cell: one line, no HTML, pipes escaped."""
    import html
    return html.escape(" ".join(str(text).split())).replace("|", "\\|")


def markdown_summary(run_dirs: list[Path]) -> str:
    """A short Markdown table of verdicts and gates (for CI step summaries); every text from
    a scenario is made one line and escaped for Markdown and HTML."""
    lines = ["| scenario | verdict | gates |", "|---|---|---|"]
    for d in run_dirs:
        res = results_mod.load(d)
        gates = "; ".join(f"{_md(g.name)} {'pass' if g.passed else 'FAIL'} ({_env.filters['num'](g.value)})"
                          for g in res.gates)
        lines.append(f"| {_md(res.scenario.name)} | {'PASS' if res.passed else 'FAIL'} | {gates} |")
    return "\n".join(lines) + "\n"


def _outcome_by_initial_state(rows: list[dict], state_names: list[str] | None = None) -> dict | None:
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
            "layout": _layout("Outcome by initial state", *[f"initial {s}" for s in
                                                              ((state_names or []) + ["x1", "x2"])[:2]])}


def write_sweep_report(out_dir: Path, summary: dict, rows: list[dict], state_names: list[str] | None = None) -> Path:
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
    outcome = _outcome_by_initial_state(rows, state_names)
    if outcome is not None:
        figs.append(outcome)
    html = _env.get_template("sweep.html.j2").render(s=summary, rows=rows, figures=figs, versions=versions(),
                                                     plotly_js=plotly_js())
    return results_mod.write_text(Path(out_dir) / "sweep.html", html)
