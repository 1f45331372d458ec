"""Atomic file writes: an interrupted run never leaves a half-written output behind."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from chimera.errors import DataError

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    check_output_file(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:
        raise DataError(f"cannot write output: {e.strerror}", path) from None
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; outputs are for other tools too
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _nearest_existing(path: Path) -> Path:
    for p in (path, *path.parents):
        if os.path.lexists(p):
            return p
    return Path(".")


def check_output_dir(path: str | Path) -> None:
    """Fail now, before any work, if ``path`` cannot become a writable output folder."""
    path = Path(path)
    base = _nearest_existing(path.absolute())
    if not base.is_dir():
        what = "output folder" if base == path.absolute() else f"output folder's parent {base}"
        raise DataError(f"cannot write outputs: the {what} is an existing file", path)
    if not os.access(base, os.W_OK | os.X_OK):
        raise DataError(f"cannot write outputs: {base} is not writable", path)


def check_output_file(path: str | Path) -> None:
    """Fail now, before any work, if ``path`` cannot be written (a folder, or an unwritable one)."""
    path = Path(path)
    if path.is_dir():
        raise DataError("cannot write output: it is an existing folder", path)
    if os.path.lexists(path) and not path.is_file():
        raise DataError("cannot write output: it exists and is not a regular file", path)
    check_output_dir(path.parent)


def atomic_write_text(path: str | Path, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def atomic_write_json(path: str | Path, data: Any) -> None:
    """JSON with floats at full precision (Python's repr is the shortest round-tripping form)."""
    atomic_write_text(path, json.dumps(data, indent=2, allow_nan=True) + "\n")
