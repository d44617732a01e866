"""The CI script runs the README's test command, and installs torch first (pinned, CPU build)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_block_after(heading: str) -> str:
    text = (ROOT / "README.md").read_text()
    after = text[text.index(heading):]
    return re.search(r"```bash\n(.*?)\n```", after, re.S).group(1).strip()


def test_ci_runs_the_readme_test_command():
    command = _readme_block_after("Run the tests:")
    lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert command in lines, f"the README's test command {command!r} is not a line of .ci/run"


def test_ci_installs_pinned_torch_before_the_package_and_pyproject_keeps_a_range():
    ci = (ROOT / ".ci" / "run").read_text()
    assert ci.index("pip install -q torch==2.13.0") < ci.index('-e ".[dev,docs]"')
    # (no tomllib: Python 3.10 is supported) the dependency line '"torch>=...,<...",'
    (torch_req,) = re.findall(r'^\s*"(torch[<>=!~ ].*?)",?\s*$', (ROOT / "pyproject.toml").read_text(), re.M)
    assert ">=" in torch_req and "<" in torch_req, torch_req
    quick = _readme_block_after("## Quick start")
    assert quick.startswith("pip install torch==2.13.0 && "), quick


def test_console_script_points_at_the_wrapper_that_exits_zero():
    """``torchrl-shac-eval`` must not be ``main`` itself: the script wrapper ``sys.exit``s its return
    value, and ``main`` returns the results dict (exit status 1)."""
    (target,) = re.findall(r'^torchrl-shac-eval = "(.*)"$', (ROOT / "pyproject.toml").read_text(), re.M)
    assert target == "torchrl_shac.evaluation.__main__:console_main", target
