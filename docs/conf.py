"""Sphinx configuration of the torchrl_shac documentation site.

Build (warnings are errors), from the repository root::

    python -m sphinx -W --keep-going -b html docs docs/_build/html
    python -m sphinx -W --keep-going -b doctest docs docs/_build/doctest

or ``bash docs/build.sh``. Needs ``pip install -e ".[docs]"``.

Pages are Markdown (MyST); the API reference is generated from the Google-style docstrings by
``sphinx.ext.autodoc`` + ``sphinx.ext.napoleon``. The tutorials' code blocks are
``{testcode}``/``{doctest}`` directives that the ``doctest`` builder runs. Any other top-level
``docs/*.md`` page (benchmarks, results, ...) is added to the "Project notes" toctree of the
landing page automatically, and any public subpackage of ``torchrl_shac`` that has no page under
``docs/api/`` gets an automatic section in the API index, so new work shows up without editing here.
"""

from __future__ import annotations

import os
import pkgutil
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
# the tutorials' example modules (e.g. damped_pendulum.py) are imported by their code blocks
sys.path.insert(0, str(DOCS / "tutorials"))
os.environ.setdefault("TORCHRL_SHAC_WARP_VERBOSE", "")

import torchrl_shac  # noqa: E402

project = "torchrl_shac"
author = "torchrl_shac developers"
copyright = "torchrl_shac developers"
release = torchrl_shac.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.doctest",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "**/__pycache__", "README.md", "build.sh", "data/**"]  # data/: raw results, not pages
templates_path: list[str] = []

# ------------------------------------------------------------------ MyST
myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3

# ------------------------------------------------------------------ autodoc / napoleon
autodoc_default_options = {
    "show-inheritance": True,
    "member-order": "bysource",
}
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented_params"
autodoc_class_signature = "separated"
autodoc_preserve_defaults = True
autodoc_inherit_docstrings = False
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = True

# ------------------------------------------------------------------ doctest
# Docstring examples (``>>>`` blocks pulled in by autodoc) are already run by
# ``pytest --doctest-modules``; the doctest builder runs the pages' own {doctest}/{testcode} blocks.
doctest_test_doctest_blocks = ""
doctest_global_setup = """
import os
import warnings
import torch
torch.manual_seed(0)
RUN_SLOW_DOCS = bool(os.environ.get("TORCHRL_SHAC_DOCS_SLOW"))
"""

# ------------------------------------------------------------------ HTML
html_theme = "furo"
html_title = f"torchrl_shac {release}"
html_static_path: list[str] = []

# Every warning fails the build except two kinds: MyST's heading-level remark, which the project-notes
# pages (GitHub Markdown) may trigger, and "more than one target found" for short cross-reference
# names such as ``device`` or ``seed`` in docstrings (Sphinx then links the first target).
suppress_warnings = ["myst.header", "ref.python"]

# ------------------------------------------------------------------ generated parts
#: Pages of the user guide, tutorials and API: not "project notes".
_OWN_TOP_LEVEL = {"index", "installation", "quickstart", "concepts", "solvers", "gymnasium"}


def _project_notes() -> list[str]:
    """Top-level Markdown pages written by the project (benchmarks.md, results.md, ...)."""
    return sorted(p.stem for p in DOCS.glob("*.md") if p.stem not in _OWN_TOP_LEVEL and not p.stem.startswith("_"))


def _undocumented_subpackages() -> list[str]:
    pages = {p.stem for p in (DOCS / "api").glob("*.md")}
    names = [m.name for m in pkgutil.iter_modules(torchrl_shac.__path__) if not m.name.startswith("_")]
    return [n for n in names if n not in pages]


def _on_source_read(app, docname: str, source: list[str]) -> None:
    if docname == "index":
        notes = _project_notes()
        if notes:
            entries = "\n".join(notes)
            source[0] += f"\n\n```{{toctree}}\n:maxdepth: 1\n:caption: Project notes\n\n{entries}\n```\n"
    elif docname == "api/index":
        extra = _undocumented_subpackages()
        for name in extra:
            source[0] += (
                f"\n\n## `torchrl_shac.{name}`\n\n```{{eval-rst}}\n.. automodule:: torchrl_shac.{name}\n"
                "   :members:\n   :imported-members:\n```\n"
            )


_ABS_BARS = re.compile(r"(?<![\\`|\w])\|([A-Za-z_][\w.]*)\|(?![`_|\w])")


def _on_docstring(app, what, name, obj, options, lines: list[str]) -> None:
    # ``|theta|`` (a norm) in a docstring would be read as an undefined RST substitution: escape it
    for i, line in enumerate(lines):
        if "|" in line and "``" not in line:
            lines[i] = _ABS_BARS.sub(r"\\|\1\\|", line)


def setup(app) -> dict[str, object]:
    app.connect("source-read", _on_source_read)
    app.connect("autodoc-process-docstring", _on_docstring)
    return {"parallel_read_safe": True}
