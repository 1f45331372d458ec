"""Ground truth for stereo matching from a rendered depth map: depth at matched points.

Tests and the frontend benchmark score matches against the renderer's depth; only points on
smooth depth are trusted, since interpolated depth across an occlusion edge is meaningless.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from chimera.vio.camera import StereoRig


def smooth_depth(depth: np.ndarray, px: np.ndarray, rel_spread: float) -> np.ndarray:
    """True at raw pixels whose 3x3 depth neighbourhood is all hit and spreads by less than
    ``rel_spread`` of its mean (away from depth discontinuities and the image border)."""
    xi = np.clip(np.rint(px).astype(int), 1, [depth.shape[1] - 2, depth.shape[0] - 2])
    nb = np.stack([depth[xi[:, 1] + dy, xi[:, 0] + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    return (nb.min(0) > 0) & (np.ptp(nb, axis=0) < rel_spread * nb.mean(0))


def depth_at(depth: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinearly interpolated depth at (N, 2) raw pixel coordinates."""
    return cv2.remap(
        depth,
        px[:, 0].astype(np.float32)[None],
        px[:, 1].astype(np.float32)[None],
        cv2.INTER_LINEAR,
    )[0]


def rectified_depth(
    rig: StereoRig, depth: np.ndarray, pts_rect: np.ndarray, rel_spread: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Depth along the rectified optical axis at rectified-left points (the true disparity is
    ``rig.fx_baseline / depth``), and which points lie on smooth depth (:func:`smooth_depth`).

    ``depth`` is the raw (distorted) left image's depth map, as :func:`~chimera.datasets.render`
    returns it."""
    raw = rig.unrectify_points_left(pts_rect)
    rays = cv2.undistortPoints(raw.reshape(-1, 1, 2), rig.K_left, rig.dist_left).reshape(-1, 2)
    z_rect = (np.column_stack([rays, np.ones(len(rays))]) * depth_at(depth, raw)[:, None]) @ rig.R1[
        2
    ]
    return z_rect, smooth_depth(depth, raw, rel_spread)
