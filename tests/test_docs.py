"""The documentation site: it builds with warnings as errors, and the code on its pages runs.

With the ``docs`` extra installed (``pip install -e ".[docs]"``) this runs the two Sphinx builds of
``docs/build.sh`` (html, then the doctest builder, sharing one doctree cache). Without Sphinx those
are skipped (with the reason), and the pages' ``{doctest}``/``{testcode}`` blocks are run here
instead with the standard library's :mod:`doctest`, so the examples are tested either way
(``TORCHRL_SHAC_DOCS_NO_SPHINX=1`` forces that path).
"""

from __future__ import annotations

import contextlib
import doctest
import importlib.util
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# TORCHRL_SHAC_DOCS_NO_SPHINX=1 takes the no-Sphinx path even where Sphinx is installed
HAVE_SPHINX = all(importlib.util.find_spec(m) is not None for m in ("sphinx", "myst_parser", "furo")) and not (
    os.environ.get("TORCHRL_SHAC_DOCS_NO_SPHINX")
)
NO_SPHINX = 'the docs toolchain is not installed (pip install -e ".[docs]")'


def _sphinx(builder: str, out: Path, doctrees: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", builder, "-d", str(doctrees),
           str(DOCS), str(out / builder)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("docs_build")


@pytest.mark.skipif(not HAVE_SPHINX, reason=NO_SPHINX)
def test_html_build_has_no_warnings(build_dir: Path):
    res = _sphinx("html", build_dir, build_dir / "doctrees")
    assert res.returncode == 0, f"sphinx html build failed:\n{res.stdout}\n{res.stderr}"
    html = build_dir / "html"
    for page in ["index", "installation", "quickstart", "concepts", "gymnasium", "tutorials/shac_asam_ant",
                 "tutorials/robustness_transforms", "tutorials/custom_warp_env", "api/envs", "api/trainers"]:
        assert (html / f"{page}.html").is_file(), page
    # the API reference is generated from the docstrings
    api = (html / "api" / "envs.html").read_text()
    assert "set_physics_params" in api and "CartpoleSwingUpEnv" in api
    # every other top-level page of docs/ (benchmarks.md, ...) is in the site
    for md in DOCS.glob("*.md"):
        assert (html / f"{md.stem}.html").is_file(), md.name


@pytest.mark.skipif(not HAVE_SPHINX, reason=NO_SPHINX)
def test_doctest_build_runs_the_examples(build_dir: Path):
    res = _sphinx("doctest", build_dir, build_dir / "doctrees")
    output = build_dir / "doctest" / "output.txt"
    report = output.read_text() if output.exists() else ""
    assert res.returncode == 0, f"sphinx doctest build failed:\n{report}\n{res.stdout}\n{res.stderr}"
    summary = report.rpartition("Doctest summary")[2]
    tests = re.search(r"^\s*(\d+) tests", summary, re.M)
    assert tests and int(tests.group(1)) >= 100, report  # every page's examples ran
    assert re.search(r"^\s*0 failures in tests", summary, re.M), report


# ---------------------------------------------------------------------------------------------- without Sphinx
_FENCE = re.compile(r"^```\{(testsetup|doctest|testcode|testoutput)\}[^\n]*\n(.*?)^```\s*$", re.M | re.S)
_PAGES = sorted(p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md") if "_build" not in p.parts)
_GLOBAL_SETUP = (  # the doctest_global_setup of docs/conf.py
    "import os\nimport torch\ntorch.manual_seed(0)\nRUN_SLOW_DOCS = bool(os.environ.get('TORCHRL_SHAC_DOCS_SLOW'))\n"
)


def _blocks(text: str) -> list[tuple[str, dict[str, str], str, int]]:
    out = []
    for m in _FENCE.finditer(text):
        body, opts = m.group(2), {}
        lines = body.splitlines(keepends=True)
        while lines and lines[0].startswith(":"):
            key, _, value = lines.pop(0)[1:].partition(":")
            opts[key.strip()] = value.strip()
        out.append((m.group(1), opts, "".join(lines).lstrip("\n"), text.count("\n", 0, m.start()) + 1))
    return out


def _flags(opts: dict[str, str]) -> int:
    flags = 0
    for word in opts.get("options", "").split():
        if word.startswith("+"):
            flags |= doctest.OPTIONFLAGS_BY_NAME[word[1:]]
    return flags


@pytest.mark.skipif(HAVE_SPHINX, reason="run by the Sphinx doctest build (test_doctest_build_runs_the_examples)")
@pytest.mark.parametrize("page", [p for p in _PAGES if "{doctest}" in (DOCS / p).read_text()
                                  or "{testcode}" in (DOCS / p).read_text()])
def test_page_examples_without_sphinx(page: str, monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(DOCS / "tutorials"))
    monkeypatch.chdir(tmp_path)
    text = (DOCS / page).read_text()
    globs: dict[str, object] = {"__name__": "__docs__"}
    exec(_GLOBAL_SETUP, globs)
    checker, last_stdout = doctest.OutputChecker(), None
    ran = 0
    for kind, opts, code, line in _blocks(text):
        if "skipif" in opts and eval(opts["skipif"], globs):
            last_stdout = None
            continue
        where = f"{page}:{line}"
        if kind in ("testsetup", "testcode"):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                exec(compile(code, where, "exec"), globs)
            last_stdout = buf.getvalue() if kind == "testcode" else None
        elif kind == "testoutput":
            assert last_stdout is not None, f"{where}: testoutput without a testcode before it"
            flags = _flags(opts) | doctest.NORMALIZE_WHITESPACE
            assert checker.check_output(code, last_stdout, flags), f"{where}: expected\n{code}\ngot\n{last_stdout}"
            last_stdout = None
        else:
            test = doctest.DocTestParser().get_doctest(code, globs, where, str(DOCS / page), line)
            runner = doctest.DocTestRunner(optionflags=_flags(opts))
            out = io.StringIO()
            result = runner.run(test, out=out.write, clear_globs=False)
            assert result.failed == 0, out.getvalue()
            globs.update(test.globs)  # the page's later blocks see its names
        ran += 1
    assert ran > 0


def test_docs_files_are_in_place():
    """Cheap checks that need no Sphinx: config, build script, the docs extra, the tutorial module."""
    assert (DOCS / "conf.py").is_file() and os.access(DOCS / "build.sh", os.R_OK)
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^docs = \[.*"sphinx.*"myst-parser.*\]', pyproject, re.M)
    index = (DOCS / "index.md").read_text()
    for page in ["installation", "quickstart", "concepts", "gymnasium", "tutorials/shac_asam_ant",
                 "tutorials/robustness_transforms", "tutorials/custom_warp_env", "api/index"]:
        assert f"\n{page}\n" in index, f"{page} is missing from the toctrees of docs/index.md"
        assert (DOCS / f"{page}.md").is_file()
