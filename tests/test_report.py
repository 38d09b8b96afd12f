"""HTML reports, the index, JUnit and the Markdown summary, looked at in a real browser
(issue: HTML verification reports and CI outputs)."""
from __future__ import annotations

import base64
import gzip
import json
import os
import shutil
import xml.etree.ElementTree as ET

import pytest
from shipped import ROOT, SCENARIOS

from cladp_verify.cli import main
from cladp_verify.report import PLOTLY_FILE, packed, page_figures, plotly_js, plotly_packed, plotly_version

pytestmark = pytest.mark.slow          # every test here runs scenarios first

ARTIFACTS = ROOT / "reports" / "test-artifacts"
PLOTS = ("states", "weights", "parameters", "gamma", "rank", "bellman", "value", "policy", "plane")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("reports")
    hostile = root / "hostile.toml"
    text = (SCENARIOS / "mass_spring_damper_lqr.toml").read_text()
    text = text.replace('name = "mass_spring_damper_lqr"', 'name = "hostile"')
    text = text.replace('description = "Mass-spring-damper, LQR ground truth from the FMU\'s linearization"',
                        'description = "<script>alert(1)</script><img src=x onerror=alert(2)>"')
    text = text.replace('fmu = "../fmus/mass_spring_damper.fmu"', f'fmu = "{ROOT / "fmus" / "mass_spring_damper.fmu"}"')
    hostile.write_text(text)
    code = main(["gate", str(SCENARIOS / "paper_two_state.toml"), str(hostile), "--set", "duration=4",
                 "--out-root", str(root), "--junit", str(root / "gates.xml")])
    failed = root / "failed"
    main(["run", str(SCENARIOS / "paper_two_state.toml"), "--set", "initial.Wa=[1, 1, -5]", "--set",
          "initial.Wc=[1, 1, -5]", "--set", "plant.divergence_limit=50", "--out", str(failed)])
    return code, root


def test_report_files_are_written_and_work_offline(runs, tmp_path):
    """Every report is one self-contained file: plotly.js and the figures packed inside it (gzip, base64),
    nothing loaded from beside it or from the network, no shared script written; --standalone inlines
    the plain script instead."""
    _, root = runs
    assert not list(root.rglob(PLOTLY_FILE))
    for name in ("paper_two_state", "hostile", "failed"):
        html = (root / name / "report.html").read_text()
        assert html.startswith("<!DOCTYPE html>")
        assert "<script src=" not in html and plotly_packed() in html and plotly_js()[:200] not in html
        for remote in ('src="http', "src='http", 'href="http', "<link", "@import", "url(http"):
            assert remote not in html, remote
        assert len(html.encode()) < 1024 * 1024
    assert main(["report", str(root / "failed"), "--standalone"]) == 0
    html = (root / "failed" / "report.html").read_text()
    assert plotly_js() in html and plotly_packed() not in html and 'id="figure-data"' in html
    html = (root / "hostile" / "report.html").read_text()
    assert "<script>alert(1)</script>" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html


def test_packed_text_unpacks_to_the_text():
    """The pages' packing is gzip then base64 (the browser reverses it), deterministic; the vendored
    bundle has the traces the pages draw."""
    text = '{"figures": [1.5, null, "</script>"]}'
    assert gzip.decompress(base64.b64decode(packed(text))).decode() == text and packed(text) == packed(text)
    assert plotly_version() == "4.1.1"
    for trace in ("scatter", "contour", "heatmap", "histogram"):
        assert f'moduleType:"trace",name:"{trace}"' in plotly_js(), trace


def test_report_pieces_kept_in_the_cache_are_what_they_are_made_from(runs, tmp_path):
    """Issue 28: plotly.js packed, the formulas' MathML and the compiled templates are kept in
    the toolkit's cache. Oracle: the same report rendered in fresh processes with an empty
    cache, from the cache, with a corrupted cache and with a cache that cannot be written
    (a file where its folder would be), each making everything itself, is the same page."""
    import subprocess
    import sys
    _, root = runs
    code = ("import sys; from cladp_verify import report, results; "
            "res = results.load(sys.argv[1]); sys.stdout.write(report.render_report(res))")

    def page(cache):
        env = {**os.environ, "CLADP_VERIFY_CACHE": str(cache)}
        return subprocess.run([sys.executable, "-c", code, str(root / "paper_two_state")], env=env,
                              capture_output=True, text=True, check=True).stdout
    cache = tmp_path / "cache"
    first, second = page(cache), page(cache)
    kept = {p.name.split("-")[0] for p in (cache / "report").iterdir()}
    assert kept == {"formulas", "jinja2", "plotly"}, kept
    for p in (cache / "report").iterdir():
        p.write_bytes(p.read_bytes()[:40] + b"\x00 torn")
    corrupted = page(cache)
    (tmp_path / "blocked").write_text("a file, not a folder")
    unwritable = page(tmp_path / "blocked")
    assert first == second == corrupted == unwritable and first.startswith("<!DOCTYPE html>")
    assert "<math" in first and plotly_packed() in first


def test_a_saved_runs_report_imports_neither_sympy_nor_cvxpy_nor_python_control(runs):
    """Issue 28: `cladp-verify report FOLDER` reads results and renders them; in a fresh
    process that does so, SymPy (0.4 to 0.7 s), cvxpy (1.3 s) and python-control (2 s)
    are never imported."""
    import subprocess
    import sys
    _, root = runs
    code = ("import sys; from cladp_verify.cli import main; main(['report', sys.argv[1], '-q']); "
            "print(sorted(m for m in ('sympy', 'cvxpy', 'control', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, str(root / "paper_two_state")], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip().splitlines()[-1] == "[]", out


def test_index_junit_and_markdown_summary(runs, tmp_path, monkeypatch):
    code, root = runs
    assert code == 1      # the 4 s runs do not all meet the gates: exercised on purpose
    index = (root / "index.html").read_text()
    assert "paper_two_state" in index and "hostile" in index and "&lt;script&gt;" not in index.split("<table", 1)[0]
    for link in ("paper_two_state/report.html", "hostile/report.html"):
        assert f'href="{link}"' in index and (root / link).exists()
    tree = ET.parse(root / "gates.xml").getroot()
    assert tree.tag == "testsuites" and len(tree.findall("testsuite")) == 2
    for suite in tree.findall("testsuite"):
        res = json.loads((root / suite.get("name") / "results.json").read_text())
        cases = suite.findall("testcase")
        assert len(cases) == 1 + len([g for g in res["gates"] if g["kind"] != "completed"])   # the run, each gate
        assert int(suite.get("failures")) == sum(c.find("failure") is not None for c in cases)
    md = (root / "summary.md").read_text()
    assert md.startswith("| scenario | verdict | gates |") and "paper_two_state" in md
    step = tmp_path / "step.md"
    monkeypatch.setenv("GITHUB_STEP_SUMMARY", str(step))
    assert main(["gate", str(SCENARIOS / "paper_two_state.toml"), "--set", "duration=0.2",
                 "--out-root", str(tmp_path / "r")]) == 1
    text = step.read_text()
    assert "## cladp-verify" in text and "paper_two_state" in text and len(text.encode()) < 1024 * 1024


def test_report_command_rebuilds_from_saved_results(runs):
    _, root = runs
    path = root / "paper_two_state" / "report.html"
    path.unlink()
    assert main(["report", str(root / "paper_two_state"), "--index", str(root / "index2.html")]) == 0
    assert path.exists() and (root / "index2.html").exists()
    assert main(["report", str(root)]) == 2          # no results.json there: input error


def _browser():
    from playwright.sync_api import sync_playwright
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.fail("Debian's chromium is required for the browser test (.ci/run installs it)")
    pw = sync_playwright().start()
    return pw, pw.chromium.launch(executable_path=exe, args=CHROMIUM_FLAGS)


def _watched_page(browser):
    """A page and the list every problem lands in: JS errors, console errors, failed or
    network requests, dialogs."""
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    problems = []
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
    page.on("dialog", lambda d: (problems.append(f"dialog opened: {d.message}"), d.dismiss()))
    page.on("request", lambda r: problems.append(f"network request: {r.url}")
            if not r.url.startswith(("file:", "data:", "blob:")) else None)
    return page, problems


@pytest.mark.browser
@pytest.mark.parametrize("name", ["paper_two_state", "hostile", "failed"])
def test_report_renders_in_chromium_without_errors(runs, name):
    _, root = runs
    pw, browser = _browser()
    try:
        page, problems = _watched_page(browser)
        page.goto((root / name / "report.html").as_uri())
        page.wait_for_load_state("load")
        expected = PLOTS if name != "failed" else PLOTS[:6]
        for plot in expected:
            page.wait_for_selector(f"#plot-{plot} .main-svg", timeout=20000)
            n_traces = page.evaluate(f"document.getElementById('plot-{plot}')._fullData.length")
            assert n_traces > 0, plot
        assert page.locator("#gates tr").count() >= 2
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)
        assert problems == []
    finally:
        browser.close()
        pw.stop()


@pytest.mark.browser
def test_flagship_run_folder_is_small_and_its_report_moved_alone_keeps_its_plots(tmp_path):
    """One run folder of the flagship is at most 1.5 MB (it was 6.0 MB with plotly.js copied into it), and its
    report.html copied alone to another folder still draws every plot offline."""
    out = tmp_path / "flagship"
    assert main(["run", str(SCENARIOS / "paper_two_state.toml"), "--out", str(out)]) == 0
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    assert size <= 1_500_000, size
    alone = tmp_path / "elsewhere" / "report.html"
    alone.parent.mkdir()
    shutil.copy(out / "report.html", alone)
    pw, browser = _browser()
    try:
        page, problems = _watched_page(browser)
        page.goto(alone.as_uri())
        for plot in PLOTS:
            page.wait_for_selector(f"#plot-{plot} .main-svg", timeout=20000)
            assert page.evaluate(f"document.getElementById('plot-{plot}')._fullData.length") > 0, plot
        assert problems == []
    finally:
        browser.close()
        pw.stop()


@pytest.mark.browser
def test_report_accessibility_and_print_layout(runs):
    """The checks axe-core makes that apply here: a main landmark, the page language, a
    viewport meta, no empty header cell, a text alternative for every plot and image; and
    printed on A4 (print media, 794 px wide) no plot runs past the right edge."""
    _, root = runs
    pw, browser = _browser()
    try:
        page, problems = _watched_page(browser)
        page.goto((root / "paper_two_state" / "report.html").as_uri())
        page.wait_for_selector("#plot-weights .main-svg", timeout=20000)
        assert page.locator("main").count() == 1 and page.evaluate("document.documentElement.lang") == "en"
        assert page.locator("meta[name=viewport]").count() == 1
        empty_th = page.evaluate("[...document.querySelectorAll('th')].filter(t => !t.textContent.trim()).length")
        assert empty_th == 0
        unlabelled = page.evaluate("[...document.querySelectorAll('.plot')].filter(p => p.getAttribute('role') "
                                   "!== 'img' || !(p.getAttribute('aria-label') || '').trim()).length")
        assert unlabelled == 0 and page.evaluate("[...document.images].filter(i => !i.alt).length") == 0
        page.set_viewport_size({"width": 794, "height": 1123})
        page.emulate_media(media="print")
        page.evaluate("window.dispatchEvent(new Event('beforeprint'))")
        page.wait_for_timeout(1500)
        overflow = page.evaluate("[...document.querySelectorAll('.plot .main-svg')].map(s => "
                                 "s.getBoundingClientRect().right).filter(r => r > document.documentElement.clientWidth "
                                 "+ 1).length")
        assert overflow == 0
        pdf = ARTIFACTS / "paper_two_state.pdf"
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.pdf(path=str(pdf), format="A4")
        assert pdf.stat().st_size > 10000
        assert problems == []
    finally:
        browser.close()
        pw.stop()


@pytest.mark.browser
def test_index_renders_in_chromium(runs):
    _, root = runs
    pw, browser = _browser()
    try:
        page = browser.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto((root / "index.html").as_uri())
        assert page.locator("#index tr").count() == 3
        page.screenshot(path=str(ARTIFACTS / "index.png"), full_page=True)
        assert errors == []
    finally:
        browser.close()
        pw.stop()


@pytest.mark.browser
def test_sweep_page_renders_in_chromium(tmp_path):
    """sweep.html of a small sweep over x0: every plot (the histograms and the outcome map
    by initial state) renders, with no errors and no network requests."""
    out = tmp_path / "sweep"
    assert main(["sweep", str(SCENARIOS / "paper_two_state_published_code.toml"), "--runs", "4",
                 "--vary", "x0=uniform(-1.5,1.5)", "--set", "duration=0.3", "--workers", "1", "--out", str(out),
                 "--no-progress"]) == 0
    pw, browser = _browser()
    try:
        page, problems = _watched_page(browser)
        figs = {f["id"]: f for f in page_figures((out / "sweep.html").read_text())}
        assert figs["outcome_by_x0"]["layout"]["xaxis"]["title"]["text"] == "initial x1"   # the scenario's state names
        page.goto((out / "sweep.html").as_uri())
        page.wait_for_load_state("load")
        for plot in ("critic_error", "parameter_error", "convergence_time", "outcome_by_x0"):
            page.wait_for_selector(f"#plot-{plot} .main-svg", timeout=20000)
        points = page.evaluate("document.getElementById('plot-outcome_by_x0')._fullData.map(t => t.x.length)")
        assert sum(points) == 4
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "sweep.png"), full_page=True)
        assert problems == []
    finally:
        browser.close()
        pw.stop()
