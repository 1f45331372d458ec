"""Timestamped run folders: ``DIR/<UTC timestamp>/`` per run and a ``DIR/latest`` link to the
newest run that completed.

A run never reuses or overwrites a folder (each is created exclusively); ``latest`` moves only
when a run succeeded, and atomically (a new symlink renamed over the old one), so a reader
following it always finds a complete run. A failed or interrupted run stays in its own folder
(its status.json says ``finished: false``, and ``interrupted: true`` after Ctrl-C).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

from chimera.errors import ChimeraError
from chimera.io.atomic import check_output_dir
from chimera.system.output_folder import deferred_interrupts, keep_on_failure, started

LATEST = "latest"


def check_run_base(base: str | Path) -> None:
    """Fail now, before any work, if runs cannot be written under ``base`` or ``latest`` set."""
    base = Path(base)
    check_output_dir(base)
    link = base / LATEST
    if os.path.lexists(link) and not link.is_symlink():
        raise ChimeraError(f"{link} exists and is not a symlink: remove it or pick another DIR")


def create_run_folder(base: str | Path, now: float | None = None) -> Path:
    """Make a new ``base/<YYYYmmdd-HHMMSS>`` (``-2``, ``-3``... if taken); ``latest`` is left
    alone until :func:`completed_run` moves it."""
    base = Path(base)
    check_run_base(base)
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
        return run
    raise ChimeraError(f"{base}: too many runs started at {stamp}")


@contextlib.contextmanager
def completed_run(run: Path) -> Iterator[Path]:
    """Run a block writing ``run``; ``latest`` points at it only if the block succeeds.

    On failure the folder stays as it is (removed if the run never started) and the command
    line says where it is (:func:`chimera.system.output_folder.keep_on_failure`).
    """

    def keep(interrupted: bool) -> Path | None:
        if started(run):
            return run
        shutil.rmtree(run, ignore_errors=True)
        return None

    with keep_on_failure(keep):
        yield run
    with deferred_interrupts():
        point_latest(run.parent, run)


def point_latest(base: Path, run: Path) -> None:
    """Atomically make ``base/latest`` a relative symlink to ``run``."""
    link = base / LATEST
    if link.exists() and not link.is_symlink():
        raise ChimeraError(f"{link} exists and is not a symlink: remove it or pick another DIR")
    tmp = base / f".{LATEST}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    os.symlink(run.name, tmp)
    os.replace(tmp, link)
