"""Timestamped run folders: ``DIR/<UTC timestamp>/`` per run and a ``DIR/latest`` link to it.

A run never overwrites an earlier one; ``latest`` is switched atomically (a new symlink renamed
over the old one), so a reader following it sees either the previous run or this one.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from chimera.errors import ChimeraError

LATEST = "latest"


def create_run_folder(base: str | Path, now: float | None = None) -> Path:
    """Make ``base/<YYYYmmdd-HHMMSS>`` (``-2``, ``-3``... if taken); point ``base/latest`` at it."""
    base = Path(base)
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ChimeraError(f"{base}: cannot create the output folder: {e.strerror}") from None
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now is None else now))
    for n in range(1, 1000):
        run = base / (stamp if n == 1 else f"{stamp}-{n}")
        try:
            run.mkdir()
        except FileExistsError:
            continue
        except OSError as e:
            raise ChimeraError(f"{run}: cannot create the run folder: {e.strerror}") from None
        point_latest(base, run)
        return run
    raise ChimeraError(f"{base}: too many runs started at {stamp}")


def point_latest(base: Path, run: Path) -> None:
    """Atomically make ``base/latest`` a relative symlink to ``run``."""
    link = base / LATEST
    if link.exists() and not link.is_symlink():
        raise ChimeraError(f"{link} exists and is not a symlink: remove it or pick another DIR")
    tmp = base / f".{LATEST}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    os.symlink(run.name, tmp)
    os.replace(tmp, link)
