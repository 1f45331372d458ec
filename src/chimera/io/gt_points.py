"""``semantics/gt_labeled_points.npz``: ground-truth surface points and their label ids.

The one reader of that file (the dataset and ``eval map`` both use it). npz is a zip of ``.npy``
members: each member's header (shape, dtype) is read and checked against the limits and its
declared size before anything is decoded, so a zip bomb or a lying header is one error line.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from chimera.errors import DataError
from chimera.io.limits import LIMITS, MAX_ABS_VALUE
from chimera.io.safe_open import open_regular

GT_POINTS_ARRAYS = ("points", "labels")


def _read_member(zf: zipfile.ZipFile, name: str, path: Path) -> np.ndarray:
    try:
        info = zf.getinfo(f"{name}.npy")
    except KeyError:
        raise DataError(f"missing array '{name}' (need 'points' and 'labels')", path) from None
    limit = LIMITS.max_npz_member_bytes
    if info.file_size > limit:
        raise DataError(
            f"array '{name}' is {info.file_size} bytes uncompressed, more than the limit of "
            f"{limit}",
            path,
        )
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy version {version}")
        if dtype.hasobject or dtype.kind not in "biuf":
            raise DataError(f"array '{name}' has dtype {dtype}, expected numbers", path)
        count = int(np.prod(shape, dtype=object))
        if count * dtype.itemsize > info.file_size:
            raise DataError(
                f"array '{name}' header claims shape {shape}, larger than its data", path
            )
        data = f.read(count * dtype.itemsize)
    if len(data) != count * dtype.itemsize:
        raise DataError(f"array '{name}' is truncated", path)
    arr = np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C")
    return arr


def read_gt_points(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Points (N,3) float64 and label ids (N,) int64 (validated to be integers in 0..255)."""
    path = Path(path)
    with open_regular(path) as fh:
        try:
            with zipfile.ZipFile(fh) as zf:
                points, labels = (_read_member(zf, n, path) for n in GT_POINTS_ARRAYS)
        except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError) as e:
            raise DataError(f"unreadable npz file ({str(e)[:200]})", path) from None
        except NotImplementedError as e:  # an unsupported zip compression method
            raise DataError(f"unreadable npz file ({str(e)[:200]})", path) from None
    if points.ndim != 2 or points.shape[1] != 3 or labels.shape != (len(points),):
        raise DataError(
            f"'points' must be (N,3) and 'labels' (N,), got {points.shape} and {labels.shape}",
            path,
        )
    points = points.astype(np.float64)
    if not np.isfinite(points).all() or (np.abs(points) > MAX_ABS_VALUE).any():
        raise DataError("'points' contains NaN, infinite or huge values", path)
    if labels.dtype.kind == "f" and labels.size and not (labels == np.round(labels)).all():
        raise DataError("'labels' must be integers", path)
    if labels.size and not ((labels >= 0) & (labels <= 255)).all():
        raise DataError("'labels' must be in 0..255", path)
    return points, labels.astype(np.int64)
