"""The documentation site: built with warnings as errors, then looked at in a real browser.

The site is built once per session, exactly as ``CONTRIBUTING.md`` says
(``sphinx-build -W --keep-going -b html docs OUT``), in a fresh process; a warning (a broken
cross-reference, a dead internal link, a public name without a docstring, a docstring that is
not valid reStructuredText) fails the build. It is then served on loopback and opened in
headless Chromium (tests/browser_util.py): the front page with its figure, the
getting-started page, the environments page and a generated env page, and the search page
finding an API name; no console or page error and no failed request may occur. Screenshots go
to ``$TWOLINK_ARTIFACTS/docs`` (else the test's tmp folder).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
try:
    from browser_util import artifacts_dir, browser_page, free_port, server
finally:
    sys.path.remove(str(TESTS))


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
    for ipynb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        saved = sum("image/png" in out.get("data", {})
                    for cell in json.loads(ipynb.read_text(encoding="utf-8"))["cells"]
                    for out in cell.get("outputs", []))
        html = site / "generated" / "notebooks" / f"{ipynb.stem}.html"
        imgs = re.findall(r'<img[^>]*src="([^"]+)"', html.read_text(encoding="utf-8"))
        assert saved > 0 and len(imgs) == saved, (ipynb.name, saved, imgs)
        assert all((html.parent / src).is_file() for src in imgs), imgs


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
    with server(cmd, f"{base}/index.html", tmp_path / "http.log"), browser_page() as b:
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
