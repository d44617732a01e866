"""Run a command the way the tests need it: its output captured, and shown when it fails."""

from __future__ import annotations

import subprocess
from collections.abc import Sequence


def run_ok(cmd: Sequence[str], *, timeout: float, **kwargs) -> subprocess.CompletedProcess:
    """Run ``cmd`` (text output captured) and fail the test with the ends of its stdout and stderr if it exits
    non-zero; ``subprocess.run(..., check=True, capture_output=True)`` shows neither, which left a CI failure
    with nothing to read."""
    done = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout, **kwargs)
    assert done.returncode == 0, (f"{' '.join(map(str, cmd))}\nexited with {done.returncode}\n--- stdout (end) ---\n"
                                  f"{done.stdout[-4000:]}\n--- stderr (end) ---\n{done.stderr[-8000:]}")
    return done
