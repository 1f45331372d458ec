"""Shared harness of the coverage-guided fuzz targets (``make fuzz``; one target per reader).

Readers take paths, so each input is written to one temporary file and read back. Any exception
other than :class:`chimera.errors.ChimeraError` is a finding (libFuzzer saves the input as
``crash-*``); ``-rss_limit_mb`` and ``-timeout`` (set by the Makefile) turn unbounded memory or
time into findings too.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import atheris

with atheris.instrument_imports(include=["chimera"]):
    from chimera.errors import ChimeraError


def fuzz(reader: Callable[[Path], object], suffix: str) -> None:
    """Run libFuzzer on ``reader`` with the command-line arguments (corpus folder, options)."""
    fd, name = tempfile.mkstemp(suffix=suffix, prefix="chimera-fuzz-")
    os.close(fd)
    path = Path(name)

    def one_input(data: bytes) -> None:
        path.write_bytes(data)
        try:
            reader(path)
        except ChimeraError as e:
            if len(str(e)) > 2000:
                raise AssertionError(f"error message of {len(str(e))} characters") from None

    atheris.Setup(sys.argv, one_input)
    try:
        atheris.Fuzz()
    finally:
        path.unlink(missing_ok=True)
