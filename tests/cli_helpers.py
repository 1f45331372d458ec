"""Running the ``chimera`` CLI from tests: a child process of this interpreter, output captured."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def run_cli(
    *args: str, cwd: str | Path | None = None, timeout: float = 600
) -> subprocess.CompletedProcess[str]:
    """``python -m chimera ARGS`` in ``cwd`` with this process's environment."""
    return subprocess.run(
        [sys.executable, "-m", "chimera", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )
