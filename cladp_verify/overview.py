"""The pages of results folders: a folder's ``report.html``, the index of several runs
with their history, the Markdown summary, and a sweep's page.

Reads only what a run saved (``results.json``, ``timeseries.npz``, ``maps.npz``), so
``cladp-verify report DIR`` rebuilds a report without re-running. One run's HTML is
rendered by :mod:`cladp_verify.report`.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import results as results_mod
from .files import write_text
from .gatekinds import verdict
from .report import PLOTLY_FILE as PLOTLY_FILE  # the file older versions shared; cli still claims it as the toolkit's
from .report import _env, _finite, _layout, _template, page_scripts, render_report, versions
from .text import printable


def write_report(out_dir: str | Path, standalone: bool = False, shared: str | Path | None = None,
                 res=None) -> Path:
    """Write ``report.html`` for the results folder ``out_dir``, one self-contained file (plotly.js and the
    figures inlined, packed: :func:`~cladp_verify.report.page_scripts`; plain with ``standalone``). ``shared``
    is accepted for the callers of versions that wrote one ``plotly.min.js`` beside several reports; nothing
    is shared now, so a report moved alone keeps its plots. ``res`` is the Results just saved there
    (default: read from the folder)."""
    del shared
    out_dir = Path(out_dir)
    res = res if res is not None else results_mod.load(out_dir)
    return write_text(out_dir / "report.html", render_report(res, standalone))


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
    from .files import read_input
    path = Path(root) / HISTORY
    if path.exists():
        for line in read_input(path, what=HISTORY, limit=2 ** 30).decode("utf-8", "replace").splitlines():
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
    return write_text(out, _template("index.html.j2").render(
        rows=rows, versions=versions(), spark_w=SPARK_W, spark_h=SPARK_H))


def _md(text) -> str:
    """Text safe in a Markdown table cell: one line, no HTML, pipes escaped, no control
    characters (:func:`printable`)."""
    import html
    return html.escape(printable(" ".join(str(text).split()))).replace("|", "\\|")


def markdown_summary(run_dirs: list[Path]) -> str:
    """A short Markdown table of verdicts and gates (for CI step summaries); every text from
    a scenario is made one line and escaped for Markdown and HTML."""
    lines = ["| scenario | verdict | gates |", "|---|---|---|"]
    for d in run_dirs:
        res = results_mod.load(d)
        gates = "; ".join(f"{_md(g.name)} {verdict(g)} ({_env.filters['num'](g.value)})"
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
    html = _template("sweep.html.j2").render(s=summary, rows=rows, versions=versions(), **page_scripts(figs))
    return write_text(Path(out_dir) / "sweep.html", html)
