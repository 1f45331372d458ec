"""Posed RGB-D folders in the 7-Scenes / tsdf-fusion layout, for mapping real depth data.

``camera-intrinsics.txt`` (3x3 K) and per frame ``frame-XXXXXX.depth.png`` (16-bit millimetres,
0 or 65535 = no depth), ``frame-XXXXXX.pose.txt`` (4x4 camera-to-world) and optionally
``frame-XXXXXX.color.jpg``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from chimera.errors import DataError

INVALID_MM = 65535


@dataclass(frozen=True)
class RgbdFrame:
    """Depth [m] (H, W), gray intensity (H, W) float32 or None, pose T_world_cam (4, 4)."""

    name: str
    depth: np.ndarray
    gray: np.ndarray | None
    T_world_cam: np.ndarray


def _read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    try:
        m = np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as e:
        raise DataError(f"cannot read a {shape[0]}x{shape[1]} matrix: {e}", path) from None
    if m.shape != shape or not np.isfinite(m).all():
        raise DataError(f"expected a finite {shape[0]}x{shape[1]} matrix, got {m.shape}", path)
    return m


class RgbdFolder:
    """Frames of one folder, in file-name order; images load when iterated."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.K = _read_matrix(self.root / "camera-intrinsics.txt", (3, 3))
        self.depth_paths = sorted(self.root.glob("frame-*.depth.png"))
        if not self.depth_paths:
            raise DataError("no frame-*.depth.png files", self.root)

    def __len__(self) -> int:
        return len(self.depth_paths)

    def frame(self, i: int) -> RgbdFrame:
        dpath = self.depth_paths[i]
        stem = dpath.name[: -len(".depth.png")]
        raw = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
            raise DataError("expected a 16-bit single-channel depth PNG", dpath)
        depth = raw.astype(np.float32) * 1e-3
        depth[raw == INVALID_MM] = 0.0
        T = _read_matrix(self.root / f"{stem}.pose.txt", (4, 4))
        cpath = self.root / f"{stem}.color.jpg"
        gray = None
        if cpath.exists():
            img = cv2.imread(str(cpath), cv2.IMREAD_GRAYSCALE)
            if img is not None and img.shape == depth.shape:
                gray = img.astype(np.float32)
        return RgbdFrame(stem, depth, gray, T)

    def __iter__(self) -> Iterator[RgbdFrame]:
        for i in range(len(self)):
            yield self.frame(i)
