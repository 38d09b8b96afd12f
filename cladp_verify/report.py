"""The HTML report of one run, and its summary for a notebook's rich display.

Renders a run's records (:meth:`Results.as_dict`), series and maps; it imports nothing
about how runs are made or stored, so :class:`~cladp_verify.results.Results` can present
itself through it. The folder-level pages (a results folder's ``report.html``, the index of
several runs, the Markdown summary, the sweep page) are :mod:`cladp_verify.overview`. Plots are Plotly figures
(zoom, hover) drawn by plotly.js's cartesian bundle (``vendor/plotly-cartesian.min.js``: the traces the pages use,
scatter, contour, heatmap and histogram, in 1.5 MB instead of the full bundle's 4.8 MB). Every page carries the
script and its figures gzip-compressed and base64-encoded, unpacked by the browser (``DecompressionStream``), so
a report is one self-contained file of under 1 MB that works offline and keeps its plots when moved alone.
Every string from a user file or an FMU has its control characters escaped and goes
through jinja2's autoescaping, and the figure data is embedded with ``tojson``.
"""
from __future__ import annotations

import base64
import functools
import gzip
import hashlib
import importlib.metadata as md
import json
import re
from pathlib import Path

import jinja2
import numpy as np
from markupsafe import Markup

from .findings import describe
from .gatekinds import REGISTRY, verdict
from .records import from_json
from .text import printable
from .timeseries import Names, label

MAX_POINTS = 1500          # display decimation per series; results are not changed


def _shown(value):
    """Every ``{{ }}`` of the HTML pages: a string has its control characters escaped
    (:func:`printable`) before jinja2 escapes it for HTML; markup the templates build
    (``tojson``, whose JSON escapes them itself) is left as it is."""
    return printable(value, keep_newlines=True) if isinstance(value, str) and not isinstance(value, Markup) else value


_env = jinja2.Environment(loader=jinja2.PackageLoader("cladp_verify", "templates"),
                          autoescape=True, trim_blocks=True, lstrip_blocks=True, finalize=_shown)
_env.filters["verdict"] = verdict
_env.filters["verdict_class"] = lambda g: {"pass": "pass", "FAIL": "fail"}.get(verdict(g), "skip")
_env.filters["num"] = lambda v: ("n/a" if v is None else f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool)
                                 else ("[" + ", ".join(f"{x:.4g}" for x in v) + "]" if isinstance(v, list)
                                       and all(isinstance(x, (int, float)) for x in v) else str(v)))


PLOTLY_BUNDLE = Path(__file__).parent / "vendor" / "plotly-cartesian.min.js"


@functools.cache
def plotly_js() -> str:
    """The vendored plotly.js cartesian bundle (npm ``plotly.js-cartesian-dist-min``; MIT, its licence beside it)."""
    return PLOTLY_BUNDLE.read_text(encoding="utf-8")


def plotly_version() -> str:
    """The bundle's version, from its licence header (``plotly.js (cartesian - minified) v4.1.1``)."""
    found = re.search(r"plotly\.js \(cartesian[^)]*\) v(\S+)", plotly_js()[:300])
    return found.group(1) if found else "unknown"


def packed(text: str) -> str:
    """``text`` as the pages carry it: gzip (level 9, no timestamp, so equal inputs give equal pages), then
    base64; the page's ``unpack`` reverses it."""
    return base64.b64encode(gzip.compress(text.encode("utf-8"), compresslevel=9, mtime=0)).decode("ascii")


def _cache_folder() -> Path:
    """The toolkit's cache (``$CLADP_VERIFY_CACHE`` or ``~/.cache/cladp-verify``), ``report/``:
    what every report draws the same (plotly.js packed, the formulas' MathML, the compiled
    templates), made once per machine instead of once per process."""
    from .fmu.build import cache_root
    return cache_root() / "report"


def _cached(name: str, key: str, make) -> str:
    """``make()``, kept in :func:`_cache_folder` as ``name`` under the content ``key`` (a
    hash of what it is made from): read back while the key matches and the text's own
    SHA-256 (its first line) checks, else made and written atomically. A cache that cannot
    be read or written is only slower."""
    from .errors import InputError
    from .files import atomic_path

    def digest(text: str) -> str:
        return hashlib.sha256(text.encode("utf-8")).hexdigest()
    path = _cache_folder() / f"{name}-{digest(key)[:32]}.txt"
    try:
        check, _, text = path.read_text("utf-8").partition("\n")
        if check == digest(text):
            return text
    except (OSError, UnicodeDecodeError):
        pass
    text = make()
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(f"{digest(text)}\n{text}", "utf-8")
    except (OSError, InputError):               # InputError: not a folder where the cache would be
        pass
    return text


@functools.cache
def plotly_packed() -> str:
    """:func:`plotly_js` :func:`packed` (about 0.66 MB): gzip at level 9 takes 60 ms, so
    it is made once per machine (:func:`_cached`, keyed by the bundle's content)."""
    return _cached("plotly-packed", plotly_js(), lambda: packed(plotly_js()))


def packed_figures(figs: list[dict]) -> str:
    """The figure dicts as JSON, :func:`packed` (the page parses what it unpacks)."""
    return packed(json.dumps(figs, separators=(",", ":"), allow_nan=False))


def page_figures(html: str) -> list[dict]:
    """The figure dicts a page written by this module draws, unpacked as its browser does (packed or
    plain ``standalone``); for reading a report's plotted data back."""
    found = re.search(r'<script type="text/plain" id="figure-packed">([^<]*)</script>', html)
    if found:
        return json.loads(gzip.decompress(base64.b64decode(found.group(1))))
    found = re.search(r'<script type="application/json" id="figure-data">(.*?)</script>', html, re.S)
    return json.loads(found.group(1)) if found else []


def versions() -> dict[str, str]:
    out = {}
    for pkg in ("cladp-verify", "fmpy", "control", "numpy", "scipy", "sympy", "cvxpy", "pydantic", "jinja2"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    out["plotly.js"] = plotly_version()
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
    traces, x = [], _finite(t)          # one list for every trace's x (json writes it out for each)
    for k in range(Y.shape[1]):
        tr = {"type": "scatter", "mode": "lines", "x": x, "y": _finite(Y[:, k]), "name": names[k],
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
    """Display values: 6 significant digits, non-finite as gaps (Python floats formatted, the
    finiteness tested once for the array: NumPy scalars one by one cost 5x more)."""
    a = np.asarray(a, float)
    return [float(f"{v:.6g}") if ok else None for v, ok in zip(a.tolist(), np.isfinite(a).tolist())]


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
    nm = from_json(Names, summary.get("names") or {})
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


PLOTLY_FILE = "plotly.min.js"   # the shared script versions before 0.2 wrote beside reports; still the toolkit's file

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


@functools.cache
def formulas() -> list[tuple[str, str]]:
    """``(title, MathML)`` of :data:`FORMULAS` (latex2mathml: 80 ms with its import, so
    made once per machine, :func:`_cached`, keyed by the formulas and its version)."""
    def make() -> str:
        from latex2mathml.converter import convert
        return json.dumps([(title, convert(tex)) for title, tex in FORMULAS])
    try:
        version = md.version("latex2mathml")
    except md.PackageNotFoundError:
        version = "unknown"
    return [(title, mathml) for title, mathml in json.loads(_cached("formulas", json.dumps([version, FORMULAS]), make))]


class _Bytecode(jinja2.FileSystemBytecodeCache):
    """jinja2's bytecode cache, with a file it cannot read (truncated: jinja2 3.1 raises on
    it) compiled anew instead."""

    def load_bytecode(self, bucket) -> None:
        try:
            super().load_bytecode(bucket)
        except Exception:  # noqa: BLE001 - any unreadable cache file: the template is compiled again
            bucket.reset()


def _template(name: str) -> jinja2.Template:
    """The page template ``name``, its compiled code kept in :func:`_cache_folder` (jinja2's
    bytecode cache, written atomically; compiling the pages takes 0.13 s per process)."""
    if _env.bytecode_cache is None:
        try:
            folder = _cache_folder()
            folder.mkdir(parents=True, exist_ok=True)
            _env.bytecode_cache = _Bytecode(str(folder), f"jinja2-{jinja2.__version__}-%s.cache")
        except OSError:
            pass
    return _env.get_template(name)


def page_scripts(figs: list[dict], standalone: bool = False) -> dict:
    """What a page's template needs to draw ``figs`` (``_plots.html.j2``): plotly.js and the figures packed
    (:func:`packed`), or with ``standalone`` as plain script and JSON (1.5 MB more, for a browser without
    ``DecompressionStream``: Chrome before 80, Firefox before 113, Safari before 16.4)."""
    if standalone:
        return {"figures": figs, "standalone": True, "plotly_js": plotly_js()}
    return {"figures": figs, "standalone": False, "figures_packed": packed_figures(figs), "plotly_packed": plotly_packed()}


def render_report(res, standalone: bool = False) -> str:
    """The HTML report of ``res``, one self-contained file: plotly.js and the figures inlined, packed
    (:func:`page_scripts`; plain script with ``standalone``)."""
    summary = res.as_dict()
    return _template("report.html.j2").render(
        s=summary, versions=versions(), **page_scripts(figures(summary, res.series, res.maps), standalone),
        formulas=formulas(),
        gate_kinds={k: g.description for k, g in REGISTRY.items()}, verification=describe(res.verification))


def summary_html(res) -> str:
    """The verdict and gate table of a run, for a notebook's rich display."""
    return _template("summary.html.j2").render(s=res.as_dict())
