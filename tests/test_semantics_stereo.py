"""Dense stereo depth (SGBM) and the raw-pixel rays of depth0, mapped back to cam0."""

from __future__ import annotations

import cv2
import numpy as np

from chimera.core.geometry import so3_exp
from chimera.io.sensor_yaml import CameraCalibration
from chimera.semantics import MappingConfig, StereoDepth, undistorted_rays

W, H = 320, 240
INTR = np.array([220.0, 220.0, 159.5, 119.5])
PLANE_Z = 2.0  # metres in front of cam0, fronto-parallel


def _camera(T_BS: np.ndarray, distortion=(0.0, 0.0, 0.0, 0.0)) -> CameraCalibration:
    return CameraCalibration(T_BS, INTR.copy(), np.array(distortion), (W, H), 20.0)


def _render_plane(cam: CameraCalibration, texture: np.ndarray) -> np.ndarray:
    """Image of a textured plane z = PLANE_Z (cam0 = body frame) seen by a pinhole camera."""
    fx, fy, cx, cy = cam.intrinsics
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones(u.shape)], -1) @ cam.T_BS[:3, :3].T
    o = cam.T_BS[:3, 3]
    t = (PLANE_Z - o[2]) / d[..., 2]
    x, y = o[0] + t * d[..., 0], o[1] + t * d[..., 1]
    # texture: 1 texel per 4 mm, bilinear
    mx = (x / 0.004 + texture.shape[1] / 2).astype(np.float32)
    my = (y / 0.004 + texture.shape[0] / 2).astype(np.float32)
    return cv2.remap(texture, mx, my, cv2.INTER_LINEAR)


def test_sgbm_depth_lies_on_the_plane_in_cam0() -> None:
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (600, 800)).astype(np.uint8), (0, 0), 3.0)
    T1 = np.eye(4)
    T1[:3, :3] = so3_exp(np.array([0.01, -0.015, 0.005]))  # not rectified: a small rotation
    T1[:3, 3] = [0.11, 0.002, -0.001]
    cam0, cam1 = _camera(np.eye(4)), _camera(T1)
    stereo = StereoDepth(cam0, cam1, MappingConfig())
    labels = np.full((H, W), 3, np.uint8)
    df = stereo(_render_plane(cam0, texture), _render_plane(cam1, texture), labels)
    valid = df.depth > 0
    assert valid.mean() > 0.6
    points = df.rays[valid] * df.depth[valid, None]
    err = points[:, 2] - PLANE_Z
    # SGBM's sub-pixel disparity is pixel-locked (biased towards integers by up to ~0.3 px):
    # allow half a pixel of disparity, i.e. z^2 / (f b) * 0.5 of depth
    px = PLANE_Z**2 / stereo.focal_baseline
    assert np.median(np.abs(err)) < 0.5 * px
    assert np.mean(np.abs(err) < px) > 0.98  # low-confidence matches were filtered
    assert set(np.unique(df.labels[valid])) == {3}


def test_raw_pixel_rays_reproject_through_the_distortion_model() -> None:
    cam = _camera(np.eye(4), distortion=(-0.28, 0.07, 2e-4, 2e-5))
    rays = undistorted_rays(cam)
    assert np.allclose(rays[..., 2], 1.0)
    # distorting the ray again must land on the pixel it came from
    img, _ = cv2.projectPoints(
        rays.reshape(-1, 3).astype(np.float64), np.zeros(3), np.zeros(3), cam.K, cam.distortion
    )
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    np.testing.assert_allclose(img.reshape(H, W, 2), np.dstack([u, v]), atol=0.01)
