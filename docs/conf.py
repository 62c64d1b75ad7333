"""Sphinx configuration of the twolink-gym documentation site.

Build: ``sphinx-build -W --keep-going -b html docs docs/_build/html`` (``.ci/run`` and
``tests/test_docs_site.py`` build it with warnings as errors). The pages are Markdown (MyST);
the API reference comes from the docstrings (autodoc); the environment pages are generated from
the env classes' docstrings and the notebooks are rendered from their committed outputs, never
re-executed (``docs/_ext/twolink_docs.py``).
"""

from __future__ import annotations

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))

import twolink_gym  # noqa: E402

project = "twolink-gym"
author = "the twolink-gym developers"
copyright = "2026, the twolink-gym developers"
release = twolink_gym.__version__
version = release

extensions = [
    "myst_nb",                # Markdown pages (MyST) and notebooks from their saved outputs
    "sphinx.ext.autodoc",
    "sphinx.ext.viewcode",
    "twolink_docs",           # env pages, notebooks, the docstring check, maths as MathML
]

source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
# results/metrics_*.md are pieces of tables (quoted on the paper page); intervals.md files are
# untitled tables that the evaluation pages beside them already carry
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "results/*.md", "agents/**/intervals.md",
                    "robustness/*.md"]  # robustness.md includes its leaderboard

# Markdown: $...$ maths, ::: fences, heading anchors for the #links between pages.
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 4
# The notebooks are shown with the outputs they were committed with (.ci/run executes them).
nb_execution_mode = "off"
nb_merge_streams = True
# A notebook's Markdown outputs (its metrics tables) are parsed as MyST, as the pages are:
# CommonMark, myst-nb's default for outputs, has no tables and shows them as raw text.
nb_render_markdown_format = "myst"

# undoc-members: a public name without a docstring is listed, so twolink_docs can fail on it
autodoc_default_options = {"members": True, "undoc-members": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
# numpy's ArrayLike as its name, not the union it stands for (the modules annotate lazily)
autodoc_type_aliases = {"ArrayLike": "ArrayLike"}

# maths rendered to MathML at build time (twolink_docs): no MathJax from a CDN, works offline
math_renderer = "mathml"
html_favicon = "_static/favicon.png"
html_theme = "furo"
html_title = f"twolink-gym {release}"
html_static_path = ["_static"]
html_css_files = ["twolink.css"]   # code blocks wrap instead of running off the page
html_theme_options = {"navigation_with_keys": True}
html_show_sourcelink = False
