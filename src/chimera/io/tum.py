"""TUM trajectory files: ``timestamp tx ty tz qx qy qz qw`` per line, seconds, '#' comments."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from chimera.core.trajectory import Trajectory
from chimera.errors import DataError
from chimera.io.atomic import atomic_open
from chimera.io.limits import MAX_ABS_VALUE, shorten
from chimera.io.safe_open import read_text
from chimera.io.tokens import data_lines


def read_tum(path: str | Path, skip_duplicate_stamps: bool = False) -> Trajectory:
    """Read and validate a TUM file; every problem names the file and line.

    Real ground-truth files printed at 4 decimals can repeat a timestamp (TUM RGB-D fr2_desk);
    ``skip_duplicate_stamps`` keeps the first pose of each repeated stamp instead of failing.
    """
    path = Path(path)
    rows: list[list[float]] = []
    lines: list[int] = []
    for lineno, line in data_lines(read_text(path)):
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise DataError(
                f"expected 8 values (timestamp tx ty tz qx qy qz qw), got {len(parts)}",
                path,
                lineno,
            )
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise DataError(f"not a number in {shorten(line)!r}", path, lineno) from None
        if not all(math.isfinite(v) for v in vals):
            raise DataError("NaN or infinite value", path, lineno)
        if any(abs(v) > MAX_ABS_VALUE for v in vals):
            raise DataError(f"value larger than {MAX_ABS_VALUE:g} in magnitude", path, lineno)
        norm = math.hypot(*vals[4:])
        if not 1e-6 < norm < 1e6:
            raise DataError(
                f"quaternion norm {norm:.3g} cannot be normalized (zero quaternion or overflow)",
                path,
                lineno,
            )
        if rows and vals[0] == rows[-1][0] and skip_duplicate_stamps:
            continue
        if rows and vals[0] <= rows[-1][0]:
            what = "duplicate" if vals[0] == rows[-1][0] else "unsorted"
            raise DataError(
                f"{what} timestamp {parts[0]} (previous {rows[-1][0]!r} at line {lines[-1]})",
                path,
                lineno,
            )
        rows.append(vals)
        lines.append(lineno)
    if not rows:
        raise DataError("no poses in file", path)
    a = np.asarray(rows)
    q = a[:, [7, 4, 5, 6]]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Trajectory(a[:, 0].copy(), a[:, 1:4].copy(), q)


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write atomically at full float precision."""
    # one array of Python floats, then repr per value in C (map): the IMU-rate trajectory of a
    # 40 s run is 8 000 rows, rewritten at every checkpoint
    q = traj.quats_wxyz
    rows = np.column_stack([traj.stamps, traj.positions, q[:, 1:], q[:, :1]]).tolist()
    with atomic_open(path) as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        f.writelines(" ".join(map(repr, r)) + "\n" for r in rows)
