"""Opening untrusted input files: regular files only, size and line length capped before reading.

Every reader goes through here, so a FIFO (which would block forever), a device or a symlink to
``/dev/zero`` (which would read without bound) and oversized files are one-line errors.
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

from chimera.errors import DataError
from chimera.io.limits import LIMITS


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


@contextlib.contextmanager
def open_regular(path: str | Path, max_bytes: int | None = None) -> Iterator[BinaryIO]:
    """Open ``path`` for binary reading if it is a regular file of at most ``max_bytes``.

    ``O_NONBLOCK`` keeps the open of a FIFO from blocking; the type is checked on the opened
    descriptor (``fstat``), so a file swapped after the check cannot slip through.
    """
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise DataError("file not found", path) from None
    except IsADirectoryError:
        raise DataError("is a directory, not a file", path) from None
    except OSError as e:
        raise DataError(f"cannot open: {e.strerror}", path) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise DataError(f"is {_kind(st.st_mode)}, not a regular file (refused)", path)
        if max_bytes is not None and st.st_size > max_bytes:
            raise DataError(
                f"file is {st.st_size} bytes, more than the limit of {max_bytes} "
                "(see 'Bad input' in the README to raise it)",
                path,
            )
        os.set_blocking(fd, True)
        f = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with f:
        yield f


def check_regular(path: str | Path, max_bytes: int | None = None) -> None:
    """Raise DataError unless ``path`` is a readable regular file (for readers given a path)."""
    with open_regular(path, max_bytes):
        pass


def read_bytes(path: str | Path, max_bytes: int) -> bytes:
    """The whole regular file, refused when larger than ``max_bytes`` (checked before reading)."""
    with open_regular(path, max_bytes) as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as e:
            raise DataError(f"cannot read: {e.strerror}", path) from None
    if len(data) > max_bytes:  # grew while being read
        raise DataError(f"file is larger than the limit of {max_bytes} bytes", path)
    return data


def check_line_lengths(path: str | Path, data: bytes, max_chars: int | None = None) -> None:
    """Refuse a line longer than ``max_chars`` bytes, naming its number (vectorized scan)."""
    limit = LIMITS.max_line_chars if max_chars is None else max_chars
    if len(data) <= limit:
        return
    a = np.frombuffer(data, np.uint8)
    breaks = np.flatnonzero((a == 10) | (a == 13))
    edges = np.concatenate([[-1], breaks, [len(a)]])
    lengths = np.diff(edges) - 1
    long = np.flatnonzero(lengths > limit)
    if long.size:
        i = int(long[0])
        line = int(np.count_nonzero(a[: edges[i] + 1] == 10)) + 1
        raise DataError(
            f"line is {int(lengths[i])} characters long, more than the limit of {limit}", path, line
        )


def read_text(path: str | Path, max_bytes: int | None = None) -> str:
    """A regular text file as str (UTF-8, BOM dropped), with size and line-length limits."""
    data = read_bytes(path, LIMITS.max_text_bytes if max_bytes is None else max_bytes)
    check_line_lengths(path, data)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise DataError(f"not a text file (not UTF-8 on line {line}: {e.reason})", path) from None


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, or None when ``data`` is not a PNG."""
    if len(data) < 24 or not data.startswith(PNG_SIGNATURE) or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
