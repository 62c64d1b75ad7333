"""The documentation site: built with warnings as errors, then looked at in a real browser.

The site is built once per session, exactly as ``CONTRIBUTING.md`` says
(``sphinx-build -W --keep-going -b html docs OUT``), in a fresh process; a warning (a broken
cross-reference, a dead internal link, a public name without a docstring, a docstring that is
not valid reStructuredText, a formula the MathML converter cannot read) fails the build.

On the built pages: the notebooks keep their committed figures; the API reference shows numpy's
``ArrayLike`` by name, lists a dataclass's fields once, has an index of every name it
documents, and links every repository path it names; no page writes maths as ASCII
``sqrt(...)``. The site is then served on loopback and opened in headless Chromium
(tests/browser_util.py) at 1280 px wide: the front page with its figure, the getting-started
page, the environments page and a generated env page, each notebook page with every table its
outputs display rendered as a table (counted from the notebook's own outputs), no code block
wider than its box on the pages with long commands, and the search page finding an API name;
no console or page error and no failed request may occur. Screenshots go to
``$TWOLINK_ARTIFACTS/docs`` (else the test's tmp folder).
"""

from __future__ import annotations

import dataclasses
import html
import json
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import twolink_gym

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
try:
    from browser_util import artifacts_dir, browser_page, free_port, server
finally:
    sys.path.remove(str(TESTS))
sys.path.insert(0, str(ROOT / "docs" / "_ext"))
try:  # a repository path as the pages write it, and the text files a source page can show
    from twolink_docs import REPO_PATH, SOURCE_LANGUAGES
finally:
    sys.path.remove(str(ROOT / "docs" / "_ext"))


NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
# the pages with the longest command lines: none may run out of its box
WIDE_CODE_PAGES = ("getting-started", "contributing", "tuning", "agents", "deploy",
                   "identify", "api/simulator")


def displayed_tables(ipynb: Path) -> int:
    """How many tables the notebook's saved outputs display: GitHub-style tables in its
    Markdown outputs, ``<table>`` elements in its HTML outputs (HTML wins where both are)."""
    from markdown_it import MarkdownIt  # noqa: PLC0415  the docs extra (myst-parser's parser)

    md = MarkdownIt("commonmark").enable("table")
    n = 0
    for cell in json.loads(ipynb.read_text(encoding="utf-8"))["cells"]:
        for out in cell.get("outputs", []):
            data = out.get("data", {})
            if "text/html" in data:
                n += "".join(data["text/html"]).count("<table")
            elif "text/markdown" in data:
                n += sum(tok.type == "table_open"
                         for tok in md.parse("".join(data["text/markdown"])))
    return n


def prose(page_html: str) -> str:
    """The text of a page's article without its code blocks, maths and signatures."""
    body = page_html[page_html.find("<article"):page_html.find("</article>")]
    for pattern in (r"<math.*?</math>", r"<pre.*?</pre>", r'<dt class="sig.*?</dt>'):
        body = re.sub(pattern, " ", body, flags=re.S)
    return html.unescape(re.sub(r"<[^>]+>", "", body))


def sphinx_build(src: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b",
                           "html", str(src), str(out)], capture_output=True, text=True,
                          cwd=ROOT, timeout=900)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site") / "html"
    t0 = time.perf_counter()
    r = sphinx_build(ROOT / "docs", out)
    wall = time.perf_counter() - t0
    print(f"docs build: {wall:.1f} s")
    assert r.returncode == 0, f"sphinx-build -W failed:\n{r.stderr[-6000:]}"
    assert "WARNING" not in r.stderr and "ERROR" not in r.stderr, r.stderr[-6000:]
    return out


def test_the_site_has_its_pages(site):
    for page in ("index", "getting-started", "paper", "envs", "tuning", "agents", "identify",
                 "robustness",
                 "deploy", "reliability", "benchmarks", "design", "api", "notebooks",
                 "generated/envs/gains", "generated/envs/residual", "generated/envs/torque",
                 "generated/notebooks/01_reproduce_paper", "benchmarks/results", "changelog",
                 "api/simulator", "api/envs", "api/tuning", "api/agents"):
        assert (site / f"{page}.html").is_file(), page
    api = "".join(p.read_text(encoding="utf-8") for p in sorted((site / "api").glob("*.html")))
    for name in ("twolink_gym.simulate", "twolink_gym.BatchSimulator", "tuning.tune",
                 "agents.evaluate", "agents.train", "agents.vec_env.make_sb3_vec_env"):
        assert f'id="{name}"' in api, f"{name} is not in the API reference"
    # the notebooks are rendered with their committed outputs, not re-executed: every figure
    # saved in a notebook is an image file on its page
    for ipynb in NOTEBOOKS:
        saved = sum("image/png" in out.get("data", {})
                    for cell in json.loads(ipynb.read_text(encoding="utf-8"))["cells"]
                    for out in cell.get("outputs", []))
        html = site / "generated" / "notebooks" / f"{ipynb.stem}.html"
        imgs = re.findall(r'<img[^>]*src="([^"]+)"', html.read_text(encoding="utf-8"))
        assert saved > 0 and len(imgs) == saved, (ipynb.name, saved, imgs)
        assert all((html.parent / src).is_file() for src in imgs), imgs


def test_the_api_reference_reads_well(site):
    pages = {p.stem: p.read_text(encoding="utf-8") for p in sorted((site / "api").glob("*.html"))}
    api = "".join(pages.values())
    # numpy's ArrayLike by its name, not the union it stands for
    assert "ArrayLike" in api and "_SupportsArray" not in api
    # a dataclass's fields once: its own as attributes (not again as the constructor's
    # parameters), inherited ones (autodoc shows no attribute for them) as parameters
    dataclasses_shown = 0
    for name in twolink_gym.__all__:
        obj = getattr(twolink_gym, name)
        start = api.find(f'id="twolink_gym.{name}"')
        if not (isinstance(obj, type) and dataclasses.is_dataclass(obj)) or start < 0:
            continue
        own_fields = set(vars(obj).get("__annotations__", {}))
        head = api[start:api.find(f'id="twolink_gym.{name}.', start)]  # before its members
        for field in (f.name for f in dataclasses.fields(obj) if not f.name.startswith("_")):
            attribute = f'id="twolink_gym.{name}.{field}"' in api
            parameter = f"<strong>{field}</strong>" in head
            assert attribute != parameter and attribute == (field in own_fields), (
                f"{name}.{field}: shown as attribute {attribute}, as parameter {parameter}")
        dataclasses_shown += 1
    assert dataclasses_shown >= 5
    # the index: one row per name the API pages document, each a link with a summary
    index = (site / "api.html").read_text(encoding="utf-8")
    index = index[index.find("<article"):index.find("</article>")]
    rows = re.findall(r"<tr[^>]*>\s*<td>(.*?)</td>\s*<td>(.*?)</td>", index, re.S)
    linked = {m.group(1).split("#")[1] for cell, _ in rows
              for m in [re.search(r'href="([^"]+#[^"]+)"', cell)] if m}
    assert all(re.sub(r"<[^>]+>", "", summary).strip() for _, summary in rows)
    modules = {m for text in pages.values() for m in re.findall(r'id="module-([\w.]+)"', text)}
    documented = {i for text in pages.values() for i in re.findall(
        r'<dl class="py (?:function|class|data|exception)">\s*<dt class="sig sig-object py" '
        r'id="([\w.]+)"', text) if i.rsplit(".", 1)[0] in modules}
    assert len(documented) > 100 and linked == documented, (
        sorted(documented - linked)[:10], sorted(linked - documented)[:10])
    # every repository path an API page names is a link to the page that shows the file (a
    # binary file, a model's weights, has no page)
    for stem, text in pages.items():
        unlinked = [m.group(1) for m in REPO_PATH.finditer(prose(re.sub(
            r"<a [^>]*>.*?</a>", " ", text, flags=re.S)))
            if (ROOT / m.group(1)).is_file()
            and Path(m.group(1)).suffix in {*SOURCE_LANGUAGES, ".ipynb"}]
        assert not unlinked, f"api/{stem}: repository paths as plain text: {unlinked}"
    links = re.findall(r'<a class="repo-path[^"]*" href="([^"#]+)', pages["simulator"])
    assert len(links) >= 10 and all((site / "api" / h).is_file() for h in links), links


def test_the_pages_write_maths_as_maths(site):
    """Formulas are MathML (``$...$`` on the pages, ``:math:`` in docstrings), not ASCII."""
    for page in sorted(site.rglob("*.html")):
        rel = page.relative_to(site).as_posix()
        if rel.startswith(("_modules/", "generated/source/", "_static/")):
            continue
        text = prose(page.read_text(encoding="utf-8"))
        assert "sqrt(" not in text, f"{rel}: {text[text.find('sqrt(') - 60:][:120]!r}"
    for md in sorted((ROOT / "docs").glob("*.md")):
        page = site / f"{md.stem}.html"
        text = prose(page.read_text(encoding="utf-8"))
        carets = re.findall(r"\S*\^\S*", text)
        assert not carets, f"{md.name}: ASCII powers {carets[:5]}"
    assert "<math" in (site / "design.html").read_text(encoding="utf-8")


def test_a_public_name_without_a_docstring_fails_the_build(tmp_path):
    """The docstring check is real: a module whose public function has no docstring breaks
    the ``-W`` build, and the same module with one builds."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "mod_undoc.py").write_text('"""A module."""\n__all__ = ["f"]\n\n\ndef f():\n'
                                      '    return 1\n')
    (pkg / "mod_doc.py").write_text('"""A module."""\n__all__ = ["f"]\n\n\ndef f():\n'
                                    '    """One."""\n    return 1\n')
    for mod, ok in (("mod_undoc", False), ("mod_doc", True)):
        src = tmp_path / f"src_{mod}"
        src.mkdir()
        (src / "conf.py").write_text(textwrap.dedent(f"""
            import sys
            sys.path[:0] = [{str(pkg)!r}, {str(ROOT / 'docs' / '_ext')!r}]
            extensions = ["sphinx.ext.autodoc", "twolink_docs"]
            twolink_generate_pages = False
            autodoc_default_options = {{"members": True, "undoc-members": True}}
        """))
        (src / "index.rst").write_text(f"T\n=\n\n.. automodule:: {mod}\n   :members:\n")
        r = sphinx_build(src, tmp_path / f"out_{mod}")
        assert (r.returncode == 0) is ok, r.stderr
        if not ok:
            assert "public function mod_undoc.f has no docstring" in r.stderr, r.stderr


def test_the_site_renders_in_a_browser(site, tmp_path):
    shots = artifacts_dir(tmp_path, "docs")
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1",
           "--directory", str(site)]
    with server(cmd, f"{base}/index.html", tmp_path / "http.log"), \
            browser_page(width=1280, height=900) as b:
        page = b.page
        page.goto(f"{base}/index.html", wait_until="networkidle")
        assert "twolink-gym" in page.title()
        fig = page.locator("article img").first
        assert fig.evaluate("img => img.complete && img.naturalWidth > 0"), "figure not loaded"
        page.screenshot(path=str(shots / "index.png"), full_page=False)

        page.goto(f"{base}/getting-started.html", wait_until="networkidle")
        assert page.title().startswith("Getting started")
        assert page.locator("h1").first.inner_text().startswith("Getting started")
        assert page.locator("div.highlight-python").count() >= 4
        page.screenshot(path=str(shots / "getting-started.png"), full_page=True)

        page.goto(f"{base}/envs.html", wait_until="networkidle")
        assert page.title().startswith("The Gymnasium environments")
        page.get_by_role("link", name="Residual-v0").first.click()
        page.wait_for_load_state("networkidle")
        assert page.url.endswith("generated/envs/residual.html")
        assert page.locator("h2", has_text="Action Space").count() == 1
        assert page.locator("table").count() >= 2
        page.screenshot(path=str(shots / "residual-v0.png"), full_page=True)

        # every table a notebook's outputs display is a table on its page, not raw text
        for ipynb in NOTEBOOKS:
            page.goto(f"{base}/generated/notebooks/{ipynb.stem}.html", wait_until="networkidle")
            tables = page.locator("div.cell_output table")
            expected = displayed_tables(ipynb)
            assert tables.count() == expected, (ipynb.name, tables.count(), expected)
            raw = page.locator("div.cell_output p", has_text=re.compile(r"\|\s*-{3}"))
            assert raw.count() == 0, (ipynb.name, raw.first.inner_text()[:200])
            if expected:
                tables.first.scroll_into_view_if_needed()
                assert tables.first.is_visible()
                page.screenshot(path=str(shots / f"{ipynb.stem}-table.png"), full_page=False)

        # no code block runs out of its box at 1280 px (a cut-off command looks complete)
        for name in WIDE_CODE_PAGES:
            page.goto(f"{base}/{name}.html", wait_until="networkidle")
            wide = page.evaluate("""() => [...document.querySelectorAll("article pre")]
                .filter(p => p.scrollWidth > p.clientWidth + 1)
                .map(p => p.innerText.split("\\n")[0].slice(0, 80))""")
            assert page.locator("article pre").count() > 0, name
            assert wide == [], f"{name}: code blocks wider than their box: {wide}"
        page.goto(f"{base}/getting-started.html#install", wait_until="networkidle")
        page.screenshot(path=str(shots / "getting-started-install.png"), full_page=False)

        # the search box of the API reference: Sphinx's search index, in the browser
        page.goto(f"{base}/api.html", wait_until="networkidle")
        page.locator("input[name=q]").first.fill("BatchSimulator")
        page.locator("input[name=q]").first.press("Enter")
        page.wait_for_url("**/search.html?q=BatchSimulator*")
        hits = page.locator("#search-results ul.search li")
        hits.first.wait_for(timeout=15000)
        assert any("api/simulator.html" in (hits.nth(i).locator("a").first.get_attribute("href")
                                            or "") for i in range(hits.count()))
        page.screenshot(path=str(shots / "search.png"), full_page=False)
        assert b.errors == [], b.errors
        assert b.failed_requests == [], b.failed_requests
    print(f"screenshots: {shots}")
