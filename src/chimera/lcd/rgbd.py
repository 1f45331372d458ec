"""Loop closure on RGB-D frames: the stereo detector with depth-backed 3D points.

The detector verifies a loop with stereo points (5-point RANSAC on bearings, then 3D-3D Arun
RANSAC weighted by each point's stereo covariance). An RGB-D camera gives the 3D points directly:
each ORB keypoint's depth (median of a 5x5 window, refused at depth edges) becomes the right-image
column of a *virtual* rectified stereo pair, ``uR = uL - fx b / z``. Retrieval, consistency and
both RANSAC stages then run unchanged; the virtual baseline ``b`` sets the depth uncertainty
(1 px of disparity is ``z^2 / (fx b)`` of depth), chosen so that it matches a structured-light
sensor's (Kinect v1: ~2.85e-3 z^2 m at fx = 585, twice the published random error to cover the
unregistered colour and depth cameras of 7-Scenes).

Also the reader of 7-Scenes-style folders (``frame-XXXXXX.{color.jpg,depth.png,pose.txt}``,
``camera-intrinsics.txt``; depth in millimetres, 0 and 65535 meaning none; poses camera to world).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from chimera.errors import DataError
from chimera.io.limits import LIMITS
from chimera.io.safe_open import png_size, read_bytes, read_text
from chimera.lcd.config import LoopClosureConfig
from chimera.lcd.detector import LoopClosure, LoopClosureDetector, _KeyframeEntry
from chimera.lcd.vocabulary import Vocabulary
from chimera.vio.camera import StereoRig

VIRTUAL_BASELINE_M = 0.6
FRAME_RATE_HZ = 30.0  # 7-Scenes was recorded at 30 Hz; frame numbers count those frames
_FRAME = re.compile(r"frame-(\d{6})\.color\.(?:jpg|png)$")


def depth_at(depth_m: np.ndarray, pts: np.ndarray, radius: int = 2) -> np.ndarray:
    """Depth at each (u, v) keypoint: the median of the valid depths of a window around it;
    NaN without depth or across a depth edge (window spread > 3 % + 2 cm)."""
    h, w = depth_m.shape
    u = np.clip(np.rint(pts[:, 0]).astype(np.int64), radius, w - 1 - radius)
    v = np.clip(np.rint(pts[:, 1]).astype(np.int64), radius, h - 1 - radius)
    offsets = np.arange(-radius, radius + 1)
    win = depth_m[
        v[:, None, None] + offsets[None, :, None], u[:, None, None] + offsets[None, None, :]
    ]
    win = win.reshape(len(pts), -1)
    valid = np.isfinite(win) & (win > 0)
    win = np.where(valid, win, np.nan)
    out = np.full(len(pts), np.nan)
    enough = valid.sum(axis=1) > win.shape[1] // 2
    if enough.any():
        w_ok = win[enough]
        z = np.nanmedian(w_ok, axis=1)
        spread = np.nanmax(w_ok, axis=1) - np.nanmin(w_ok, axis=1)
        out[enough] = np.where(spread < 0.03 * z + 0.02, z, np.nan)
    return out


class RgbdLoopDetector(LoopClosureDetector):
    """:class:`LoopClosureDetector` fed RGB-D keyframes with :meth:`add_rgbd_keyframe`."""

    def __init__(
        self,
        K: np.ndarray,
        width: int,
        height: int,
        vocabulary: Vocabulary | None = None,
        config: LoopClosureConfig | None = None,
        baseline: float = VIRTUAL_BASELINE_M,
    ):
        super().__init__(StereoRig.pinhole(K, width, height, baseline), vocabulary, config)
        self._depth: np.ndarray | None = None

    def add_rgbd_keyframe(
        self, kf_id: int, stamp: float, gray: np.ndarray, depth_m: np.ndarray
    ) -> LoopClosure | None:
        """``gray`` uint8 and ``depth_m`` (metres, 0 or NaN: none) of one registered frame."""
        self._depth = depth_m
        try:
            return self.add_keyframe(kf_id, stamp, gray, None)
        finally:
            self._depth = None

    def _describe(
        self, kf_id: int, stamp: float, left: np.ndarray, right: np.ndarray | None
    ) -> _KeyframeEntry:
        entry = super()._describe(kf_id, stamp, left, None)
        if self._depth is not None and len(entry.keypoints):
            c = self.config
            z = depth_at(self._depth, entry.keypoints.astype(np.float64))
            ok = np.isfinite(z) & (z >= c.min_depth_m) & (z <= c.max_depth_m)
            uR = entry.keypoints[:, 0] - self.rig.fx_baseline / np.where(ok, z, 1.0)
            entry.uR = np.where(ok, uR, np.nan).astype(np.float32)
        return entry


@dataclass(frozen=True)
class RgbdFrame:
    number: int  # the sensor's frame number (stamp = number / FRAME_RATE_HZ)
    color: Path
    depth: Path
    T_world_cam: np.ndarray

    @property
    def stamp(self) -> float:
        return self.number / FRAME_RATE_HZ


@dataclass(frozen=True)
class RgbdFolder:
    """A 7-Scenes-style folder of registered colour + depth frames with poses."""

    path: Path
    K: np.ndarray
    frames: list[RgbdFrame]

    @classmethod
    def open(cls, path: str | Path) -> RgbdFolder:
        path = Path(path)
        K = _read_matrix(path / "camera-intrinsics.txt", (3, 3))
        frames = []
        for color in sorted(path.glob("frame-*.color.*")):
            m = _FRAME.search(color.name)
            if m is None:
                continue
            stem = color.name.split(".color.")[0]
            depth = path / f"{stem}.depth.png"
            T = _read_matrix(path / f"{stem}.pose.txt", (4, 4))
            frames.append(
                RgbdFrame(int(m.group(1)), color, depth, _rigid(T, path / f"{stem}.pose.txt"))
            )
        if not frames:
            raise DataError("no frame-XXXXXX.color.jpg frames", path)
        return cls(path, K, frames)

    def gray(self, i: int) -> np.ndarray:
        return _decode(self.frames[i].color, cv2.IMREAD_GRAYSCALE)

    def depth_m(self, i: int) -> np.ndarray:
        """Depth in metres, NaN where the sensor gave none."""
        raw = _decode(self.frames[i].depth, cv2.IMREAD_UNCHANGED)
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise DataError("depth is not a 16-bit single-channel PNG", self.frames[i].depth)
        z = raw.astype(np.float64) / 1000.0
        z[(raw == 0) | (raw == 65535)] = np.nan
        return z


def _rigid(T: np.ndarray, path: Path) -> np.ndarray:
    """The nearest rotation (7-Scenes poses are orthonormal to ~1e-4 only), or DataError."""
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-2):
        raise DataError("pose is not a rigid 4x4 transform", path)
    U, _, Vt = np.linalg.svd(R)
    out = T.copy()
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return out


def _read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    text = read_text(path, max_bytes=1 << 16)
    try:
        values = np.array(text.split(), dtype=np.float64)
    except ValueError:
        raise DataError(f"expected {shape[0]}x{shape[1]} numbers", path) from None
    if values.size != shape[0] * shape[1] or not np.isfinite(values).all():
        raise DataError(f"expected {shape[0]}x{shape[1]} finite numbers", path)
    return values.reshape(shape)


def _decode(path: Path, flags: int) -> np.ndarray:
    data = read_bytes(path, max_bytes=64 << 20)
    size = png_size(data)
    if size is not None and size[0] * size[1] > LIMITS.max_image_pixels:
        raise DataError(f"image is {size[0]}x{size[1]}, more than the pixel limit", path)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise DataError("unreadable image", path)
    return img
