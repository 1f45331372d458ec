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


def _impaired(img: np.ndarray, gain: float, offset: float, rng, blur=1.0, noise=3.0):
    x = cv2.GaussianBlur(img.astype(np.float32) * gain + offset, (0, 0), blur)
    return np.clip(np.rint(x + rng.normal(size=x.shape) * noise), 0, 255).astype(np.uint8)


def test_exposure_mismatched_blurred_noisy_pair_still_gives_the_plane() -> None:
    """Right camera at gain 0.6 + 25, the left at 1.3 - 10, both blurred and noisy."""
    rng = np.random.default_rng(2)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (600, 800)).astype(np.uint8), (0, 0), 3.0)
    T1 = np.eye(4)
    T1[:3, 3] = [0.11, 0.0, 0.0]
    cam0, cam1 = _camera(np.eye(4)), _camera(T1)
    left = _impaired(_render_plane(cam0, texture), 1.3, -10.0, rng)
    right = _impaired(_render_plane(cam1, texture), 0.6, 25.0, rng)
    stereo = StereoDepth(cam0, cam1, MappingConfig())
    df = stereo(left, right, None)
    valid = df.depth > 0
    err = (df.rays[valid] * df.depth[valid, None])[:, 2] - PLANE_Z
    px = PLANE_Z**2 / stereo.focal_baseline  # depth error of one pixel of disparity
    assert valid.mean() > 0.5
    assert np.median(np.abs(err)) < 0.5 * px  # 2.4 cm at 2 m
    assert np.mean(np.abs(err) < px) > 0.97


def test_left_right_check_and_filters_remove_occluded_disparities() -> None:
    """A near strip (1 m) in front of a far wall (3 m): the wall beside the strip's left edge is
    seen by cam0 only; a disparity there is a guess that the LR check must drop."""
    rng = np.random.default_rng(5)
    tex_far = cv2.GaussianBlur(rng.integers(0, 256, (900, 1400)).astype(np.uint8), (0, 0), 2.0)
    tex_near = cv2.GaussianBlur(rng.integers(0, 256, (400, 400)).astype(np.uint8), (0, 0), 2.0)
    b = 0.11
    fx, _, cx, cy = INTR

    def render(ox: float) -> tuple[np.ndarray, np.ndarray]:
        u, v = np.meshgrid(np.arange(W), np.arange(H))
        dx, dy = (u - cx) / fx, (v - cy) / fx
        xn = ox + 1.0 * dx  # strip x in [-0.15, 0.15] at z = 1 m
        near = np.abs(xn) < 0.15
        xf, yf = ox + 3.0 * dx, 3.0 * dy
        far = cv2.remap(tex_far, (xf / 0.004 + 700).astype(np.float32), (yf / 0.004 + 450).astype(np.float32), cv2.INTER_LINEAR)  # fmt: skip  # noqa: E501
        nr = cv2.remap(tex_near, (xn / 0.002 + 200).astype(np.float32), (1.0 * dy / 0.002 + 200).astype(np.float32), cv2.INTER_LINEAR)  # fmt: skip  # noqa: E501
        return np.where(near, nr, far).astype(np.uint8), np.where(near, 1.0, 3.0)

    left, z_true = render(0.0)
    right, _ = render(b)
    T1 = np.eye(4)
    T1[:3, 3] = [b, 0.0, 0.0]
    cam0, cam1 = _camera(np.eye(4)), _camera(T1)
    # occluded in cam1: far-wall pixels whose 3-m point is hidden by the strip from cam1
    u = np.arange(W)
    x_far = 3.0 * (u - cx) / fx
    x_at_1m_from_cam1 = b + (x_far - b) / 3.0
    occluded_cols = (z_true[0] == 3.0) & (np.abs(x_at_1m_from_cam1) < 0.15)
    assert occluded_cols.sum() > 10

    def bad_in_occlusion(cfg: MappingConfig) -> tuple[float, int]:
        df = StereoDepth(cam0, cam1, cfg)(left, right, None)
        d = df.depth[20:-20][:, occluded_cols]
        valid = d > 0
        bad = valid & (np.abs(d - 3.0) > 0.3)
        return float(bad.sum() / d.size), int((df.depth > 0).sum())

    unfiltered = MappingConfig(
        stereo_lr_check_px=0.0, stereo_edge_jump_px=0.0, stereo_uniqueness=0, stereo_min_texture=0
    )
    bad_off, n_off = bad_in_occlusion(unfiltered)
    bad_lr, n_lr = bad_in_occlusion(unfiltered.model_copy(update={"stereo_lr_check_px": 1.0}))
    assert bad_off > 0.1  # without the check, the occluded band takes the strip's depth
    assert bad_lr < 0.5 * bad_off
    assert n_lr > 0.7 * n_off  # and it removes little else
    bad_all, _ = bad_in_occlusion(MappingConfig())
    assert bad_all < 0.02  # the default filters together
