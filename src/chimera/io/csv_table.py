"""Strict, fast reader for EuRoC-style CSV files (``#`` header, nanosecond stamp first).

Lines are checked in Python (column count, numbers, finite, stamp order) so that every problem
names the file and line; the bulk conversion is numpy's, run only on validated text.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chimera.errors import DataError
from chimera.io.limits import LIMITS, MAX_ABS_VALUE, shorten
from chimera.io.safe_open import read_text
from chimera.io.tokens import data_lines, to_float


@dataclass(frozen=True)
class CsvTable:
    """Rows of a CSV file: integer stamps, the remaining columns, and each row's line number."""

    path: Path
    stamps_ns: np.ndarray  # (N,) int64
    columns: np.ndarray  # (N, C) float64 or str, without the stamp column
    line_numbers: np.ndarray  # (N,) int, 1-based line in the file

    def __len__(self) -> int:
        return len(self.stamps_ns)


#: whitespace other than a line break: without any, no field needs stripping
_INNER_SPACE = re.compile(r"[^\S\n]")


def _split_rows(path: Path, ncols: tuple[int, ...], what: str) -> tuple[list[list[str]], list[int]]:
    rows: list[list[str]] = []
    line_numbers: list[int] = []
    text = read_text(path)
    strip = _INNER_SPACE.search(text) is not None  # EuRoC's files have none: 2x faster
    for lineno, line in data_lines(text):
        parts = line.split(",")
        if strip:
            parts = [p.strip() for p in parts]
        if not rows and not parts[0][:1].isdigit() and parts[0].lower().startswith("timestamp"):
            continue  # a header line written without the leading '#'
        if len(parts) not in ncols:
            expected = " or ".join(str(n) for n in ncols)
            raise DataError(f"expected {expected} columns ({what}), got {len(parts)}", path, lineno)
        rows.append(parts)
        line_numbers.append(lineno)
    return rows, line_numbers


def _parse_stamps(path: Path, rows: list[list[str]], line_numbers: list[int]) -> np.ndarray:
    """Integer nanoseconds; floats would silently lose precision at 1.4e18."""
    try:
        stamps = np.array([r[0] for r in rows]).astype(np.int64)
    except (ValueError, OverflowError):
        for r, lineno in zip(rows, line_numbers, strict=True):
            if not (r[0].isascii() and r[0].isdigit()) or len(r[0]) > 19 or int(r[0]) >= 2**63:
                raise DataError(
                    f"timestamp {shorten(r[0])!r} is not an integer number of nanoseconds",
                    path,
                    lineno,
                ) from None
        raise DataError("values that cannot be parsed as numbers", path) from None
    _check_increasing(path, stamps, line_numbers)
    return stamps


def _check_increasing(path: Path, stamps: np.ndarray, line_numbers: list[int]) -> None:
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        prev_line = line_numbers[i - 1]
        if stamps[i] == stamps[i - 1]:
            msg = f"duplicate timestamp {int(stamps[i])} (also on line {prev_line})"
        else:
            msg = (
                f"unsorted timestamp {int(stamps[i])} "
                f"(before {int(stamps[i - 1])} on line {prev_line})"
            )
        raise DataError(msg, path, line_numbers[i])


def read_numeric_csv(path: str | Path, ncols: int | tuple[int, ...], what: str) -> CsvTable:
    """Read a stamped numeric CSV with ``ncols`` columns (stamp included); ``what`` names them."""
    path = Path(path)
    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    rows, line_numbers = _split_rows(path, allowed, what)
    if not rows:
        raise DataError("no data rows", path)
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        first = len(rows[0])
        i = next(i for i, r in enumerate(rows) if len(r) != first)
        raise DataError(
            f"{len(rows[i])} columns, but line {line_numbers[0]} has {first}", path, line_numbers[i]
        )
    stamps = _parse_stamps(path, rows, line_numbers)
    values = to_float(path, [r[1:] for r in rows], line_numbers)
    values = values.reshape(len(rows), len(rows[0]) - 1)
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise DataError("NaN or infinite value", path, line_numbers[i])
    huge = (np.abs(values) > MAX_ABS_VALUE).any(axis=1)
    if huge.any():
        i = int(np.argmax(huge))
        raise DataError(f"value larger than {MAX_ABS_VALUE:g} in magnitude", path, line_numbers[i])
    return CsvTable(path, stamps, values, np.asarray(line_numbers))


def read_filename_csv(path: str | Path) -> CsvTable:
    """Read an image list ``#timestamp [ns],filename``; ``columns`` holds the file names."""
    path = Path(path)
    rows, line_numbers = _split_rows(path, (2,), "timestamp [ns], filename")
    if not rows:
        return CsvTable(path, np.zeros(0, np.int64), np.zeros(0, dtype=str), np.zeros(0, dtype=int))
    for r, lineno in zip(rows, line_numbers, strict=True):
        if not r[1]:
            raise DataError("empty file name", path, lineno)
        if len(r[1]) > LIMITS.max_name_chars:
            raise DataError(
                f"file name longer than {LIMITS.max_name_chars} characters", path, lineno
            )
    stamps = _parse_stamps(path, rows, line_numbers)
    names = np.array([r[1] for r in rows])
    return CsvTable(path, stamps, names, np.asarray(line_numbers))
