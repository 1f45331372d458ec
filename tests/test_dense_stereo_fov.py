"""Dense stereo's rectification keeps the raw image's field of view (``stereo_rectify_alpha``)."""

from __future__ import annotations

import cv2
import numpy as np

from chimera.io.sensor_yaml import CameraCalibration
from chimera.semantics import MappingConfig, StereoDepth, undistorted_rays

W, H = 320, 240
INTR = np.array([200.0, 200.0, 159.5, 119.5])
DIST = np.array([-0.28, 0.07, 2e-4, 2e-5])  # EuRoC cam0's radial-tangential distortion
PLANE_Z = 2.0


def _render(cam: CameraCalibration, texture: np.ndarray) -> np.ndarray:
    """The raw (distorted) image of the textured plane z = PLANE_Z (body frame = cam0)."""
    d = undistorted_rays(cam).astype(np.float64) @ cam.T_BS[:3, :3].T
    o = cam.T_BS[:3, 3]
    t = (PLANE_Z - o[2]) / d[..., 2]
    mx = ((o[0] + t * d[..., 0]) / 0.004 + texture.shape[1] / 2).astype(np.float32)
    my = ((o[1] + t * d[..., 1]) / 0.004 + texture.shape[0] / 2).astype(np.float32)
    return cv2.remap(texture, mx, my, cv2.INTER_LINEAR)


def test_rectify_alpha_widens_the_stereo_field_of_view_on_the_same_plane() -> None:
    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (1500, 2000)).astype(np.uint8), (0, 0), 2.0)
    T1 = np.eye(4)
    T1[0, 3] = 0.11
    cam0, cam1 = (
        CameraCalibration(T, INTR.copy(), DIST.copy(), (W, H), 20.0) for T in (np.eye(4), T1)
    )
    left, right = _render(cam0, texture), _render(cam1, texture)
    raw_x = np.abs(undistorted_rays(cam0)[..., 0])  # |x / z| of every raw pixel

    def run(alpha: float) -> tuple[float, float, float]:
        cfg = MappingConfig(stereo_rectify_alpha=alpha, stereo_fill_gap_px=0)
        df = StereoDepth(cam0, cam1, cfg)(left, right, None)
        valid = df.depth > 0
        p = df.rays[valid] * df.depth[valid, None]
        x = np.abs(p[:, 0] / p[:, 2])
        # the share of the raw image's horizontal field the valid depth reaches
        reach = float(np.mean(raw_x <= np.percentile(x, 99.5)))
        return reach, float(np.median(np.abs(p[:, 2] - PLANE_Z))), float(np.mean(valid))

    reach0, err0, _ = run(0.0)
    reach5, err5, valid5 = run(0.5)
    assert reach5 > reach0 + 0.04  # the distorted corners alpha 0 crops away
    assert err0 < 0.01 and err5 < 0.01 and valid5 > 0.6  # on the plane either way
