"""The documentation site renders as written (issue 29): ``mkdocs build --strict`` passes,
and no code block of the Markdown sources became prose. ``--strict`` catches broken links
and anchors but not a block whose indentation Markdown did not take as code: its lines run
on inside a paragraph (the user guide's command-line block did). In the built pages, such a
block is a paragraph or list item of the page's content holding a line still indented by
four spaces or more; the check looks for those, and is itself checked on a block that
breaks and one that does not."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import markdown
import pytest
import yaml
from shipped import ROOT

PROSE = {"p", "li", "td", "th", "dd"}        # text that is not code; <pre> inside one of them is code
RUN_ON = re.compile(r"^(?: {4,}|\t)\S")


class _Prose(HTMLParser):
    """The text of the page's prose elements, outside every <pre>, one string per element."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.open: list[str] = []
        self.texts: list[list[str]] = []
        self.pre = 0

    def handle_starttag(self, tag: str, attrs: list) -> None:
        if tag == "pre":
            self.pre += 1
        if tag in PROSE:
            self.open.append(tag)
            self.texts.append([])

    def handle_endtag(self, tag: str) -> None:
        if tag == "pre":
            self.pre -= 1
        if tag in PROSE and self.open:
            self.open.pop()

    def handle_data(self, data: str) -> None:
        if self.open and not self.pre:
            self.texts[-1].append(data)


def run_on_lines(html: str) -> list[str]:
    """Lines of prose in ``html`` (the page's article, when it is a built page: not the
    theme's navigation) that are a code block Markdown did not take as code."""
    article = re.search(r"<article\b.*?</article>", html, flags=re.S)
    parser = _Prose()
    parser.feed(article.group(0) if article else html)
    return [line.strip() for text in parser.texts for line in "".join(text).splitlines() if RUN_ON.match(line)]


def _extensions() -> list:
    """The Markdown extensions of mkdocs.yml (those a plain Markdown object can load)."""
    conf = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)    # no !!python tags run
    return [e if isinstance(e, str) else next(iter(e)) for e in conf["markdown_extensions"]]


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out),
                           "--config-file", str(ROOT / "mkdocs.yml")], capture_output=True, text=True,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"}, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return out


def _pages(site: Path) -> dict[str, str]:
    conf = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)
    pages = [next(iter(item.values())) for item in conf["nav"]]
    out = {}
    for md in pages:
        built = site / ("index.html" if md == "index.md" else f"{md[:-3]}/index.html")
        assert built.is_file(), f"{md} was not built"
        out[md] = built.read_text(encoding="utf-8")
    return out


def test_every_page_builds_with_warnings_as_errors(site):
    pages = _pages(site)
    assert len(pages) == len(list((ROOT / "docs").glob("*.md")))     # every page is in the nav
    assert all("<article" in html for html in pages.values())


def test_no_code_block_of_the_docs_became_prose(site):
    found = {name: lines for name, html in _pages(site).items() if (lines := run_on_lines(html))}
    assert found == {}


def test_the_python_api_renders_as_code(site):
    """The user guide's API section (cv.load, cv.run, Scenario.from_dict) is code on the page."""
    html = _pages(site)["user-guide.md"]
    blocks = re.findall(r"<pre.*?</pre>", html, flags=re.S)
    for call in ("cv.load(", "cv.run(", "cv.Scenario.from_dict(", "res.to_pandas()", "cv.results.load("):
        assert any(call in b for b in blocks), call


BROKEN = """## From the command line


cladp-verify run scenarios/a.toml --out reports/a
    cladp-verify gate scenarios/*.toml --junit reports/gates.xml
"""
FIXED = """## From the command line

    cladp-verify run scenarios/a.toml --out reports/a
    cladp-verify gate scenarios/*.toml --junit reports/gates.xml

- An item, then code in the item:

        cladp-verify verify a.toml

- An item
  continued on an indented line.
"""


def test_the_check_finds_a_block_that_became_prose():
    broken = markdown.markdown(BROKEN, extensions=_extensions())
    assert run_on_lines(broken) == ["cladp-verify gate scenarios/*.toml --junit reports/gates.xml"]
    fixed = markdown.markdown(FIXED, extensions=_extensions())
    assert run_on_lines(fixed) == [] and fixed.count("<pre>") == 2
