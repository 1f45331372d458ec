"""Dense stereo coverage tools: sub-pixel refinement and its depth error, planar gap filling,
the slope-invariant edge filter."""

from __future__ import annotations

import cv2
import numpy as np

from chimera.core.geometry import so3_exp
from chimera.io.sensor_yaml import CameraCalibration
from chimera.semantics import MappingConfig, StereoDepth
from chimera.semantics.dense_stereo import fill_planar_gaps, near_disparity_jump

W, H = 320, 240
INTR = np.array([220.0, 220.0, 159.5, 119.5])
PLANE_Z = 2.5  # body-frame plane z = PLANE_Z


def _slanted_pair(
    seed: int, yaw: float, flat_right: bool = False, noise: float = 2.0
) -> tuple[CameraCalibration, CameraCalibration, np.ndarray, np.ndarray]:
    """A rectified rig (11 cm baseline) yawed by ``yaw`` rad to the textured plane: its
    disparity changes along every row, where SGBM's integer bias (pixel locking) shows."""
    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (1500, 2500)).astype(np.uint8), (0, 0), 2.0)
    if flat_right:
        texture[:, texture.shape[1] // 2 :] = 128
    R = so3_exp(np.array([0.0, yaw, 0.0]))
    T0, T1 = np.eye(4), np.eye(4)
    T0[:3, :3] = T1[:3, :3] = R
    T1[:3, 3] = R @ np.array([0.11, 0.0, 0.0])
    cams = [CameraCalibration(T, INTR.copy(), np.zeros(4), (W, H), 20.0) for T in (T0, T1)]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    imgs = []
    for cam in cams:
        d = np.stack([(u - 159.5) / 220.0, (v - 119.5) / 220.0, np.ones(u.shape)], -1) @ R.T
        o = cam.T_BS[:3, 3]
        t = (PLANE_Z - o[2]) / d[..., 2]
        mx = ((o[0] + t * d[..., 0]) / 0.003 + texture.shape[1] / 2).astype(np.float32)
        my = ((o[1] + t * d[..., 1]) / 0.003 + texture.shape[0] / 2).astype(np.float32)
        img = cv2.remap(texture, mx, my, cv2.INTER_LINEAR).astype(np.float64)
        img += rng.normal(0.0, noise, img.shape)
        imgs.append(np.clip(img, 0, 255).astype(np.uint8))
    return cams[0], cams[1], imgs[0], imgs[1]


def _plane_error(cam0: CameraCalibration, df) -> np.ndarray:
    """Depth error [m] along the ray of every valid pixel against the true plane."""
    valid = df.depth > 0
    rays_b = df.rays[valid] @ cam0.T_BS[:3, :3].T
    z_true = PLANE_Z / rays_b[:, 2]  # depth along the cam0 ray (z = 1 scaling) of the plane
    return df.depth[valid] - z_true


def _disparity_errors(cam0: CameraCalibration, cfg: MappingConfig, pair) -> np.ndarray:
    """Disparity error [px] of every valid pixel: depth error * d^2 / fB."""
    df = StereoDepth(cam0, pair[1], cfg)(pair[2], pair[3], None)
    fb = 220.0 * 0.11
    return _plane_error(cam0, df) * fb / df.depth[df.depth > 0] ** 2


def test_subpixel_refinement_removes_pixel_locking() -> None:
    base = dict(stereo_refine_iterations=0, stereo_max_depth_sigma_m=0.0)
    refine = dict(stereo_refine_iterations=3, stereo_refine_window=13, stereo_max_depth_sigma_m=0.0)
    # fronto-parallel plane at 9.68 px: SGBM's parabola locks it towards 10 px
    pair = _slanted_pair(0, yaw=0.0)
    sgbm, ref = (_disparity_errors(pair[0], MappingConfig(**c), pair) for c in (base, refine))
    assert np.median(sgbm) < -0.2
    assert abs(np.median(ref)) < 0.05
    # a wall at 17 degrees: disparity changes along each row
    pair = _slanted_pair(0, yaw=0.3)
    sgbm, ref = (_disparity_errors(pair[0], MappingConfig(**c), pair) for c in (base, refine))
    assert len(ref) > 0.98 * len(sgbm)  # refinement drops nothing it should not
    m_sgbm, m_ref = np.median(np.abs(sgbm)), np.median(np.abs(ref))
    assert m_ref < 0.85 * m_sgbm, (m_sgbm, m_ref)
    assert m_ref < 0.12


def test_depth_error_bound_drops_textureless_pixels_not_textured_ones() -> None:
    cam0, cam1, left, right = _slanted_pair(1, yaw=0.0, flat_right=True)

    def run(bound: float) -> tuple[float, float, float]:
        cfg = MappingConfig(stereo_max_depth_sigma_m=bound, stereo_fill_gap_px=0)
        df = StereoDepth(cam0, cam1, cfg)(left, right, None)
        # the plane's texture ends at body x = 0: column 159.5 of cam0 (fronto-parallel rig)
        textured, flat = df.depth[20:-20, 80:140] > 0, df.depth[20:-20, 190:300] > 0
        return textured.mean(), flat.mean(), np.mean(np.abs(_plane_error(cam0, df)) < 0.05)

    textured, flat, good = run(0.0)
    assert textured > 0.99 and flat > 0.2 and good < 0.75  # SGBM guesses on the flat half
    textured, flat, good = run(0.03)
    assert textured > 0.95 and flat < 0.01 and good > 0.82


def test_gap_fill_interpolates_planar_gaps_only() -> None:
    h, w = 4, 120
    ramp = (20.0 + 0.02 * np.arange(w, dtype=np.float32))[None].repeat(h, 0)
    disp, valid = ramp.copy(), np.ones((h, w), bool)
    valid[0, 30:50] = False  # a textureless patch on the plane: filled with the plane
    valid[1, 30:50] = False
    disp[1, 50:] += 5.0  # ... unless its two ends disagree (a depth edge)
    valid[2, 10:100] = False  # longer than max_gap
    valid[3, 100:] = False  # open at the row's end
    disp[~valid] = 0.0
    out, ok = fill_planar_gaps(disp, valid, max_gap=40, max_step=0.5)
    assert ok[0].all()
    np.testing.assert_allclose(out[0], ramp[0], atol=1e-4)
    assert not ok[1, 30:50].any() and not ok[2, 10:100].any() and not ok[3, 100:].any()
    assert np.array_equal(ok[1:], valid[1:]) and np.array_equal(out[1:], disp[1:])


def test_kink_edge_filter_keeps_a_steep_slope_and_cuts_the_step() -> None:
    h, w = 60, 100
    disp = (10.0 + 0.3 * np.arange(w, dtype=np.float32))[None].repeat(h, 0)  # a steep wall
    disp[:, 60:] += 4.0
    valid = np.ones((h, w), bool)
    span = near_disparity_jump(disp, valid, jump=0.5, radius=3, fill=True)
    assert span.mean() > 0.9  # the span over 7 px of slope is 1.8 px: everything goes
    kink = near_disparity_jump(disp, valid, jump=1.0, radius=3, kink=True)
    cols = np.flatnonzero(kink[5:-5].any(axis=0))
    assert cols.min() >= 54 and cols.max() <= 65  # the step at 60, within 2 + 3 px
    assert kink[5:-5, 58:62].all()


def test_wide_images_match_at_half_size_and_refine_on_the_full_grid() -> None:
    euroc = np.array([458.0, 457.0, 367.0, 248.0])
    wide = [
        CameraCalibration(c.T_BS, euroc, np.zeros(4), (752, 480), 20.0)
        for c in _slanted_pair(2, yaw=0.0)[:2]
    ]
    st = StereoDepth(wide[0], wide[1], MappingConfig())
    assert st._scale == 0.5 and st._sgbm.getNumDisparities() == 32  # 64 px of the full image
    pair = _slanted_pair(2, yaw=0.3)
    st = StereoDepth(pair[0], pair[1], MappingConfig())
    assert st._scale == 1.0 and st._sgbm.getNumDisparities() == 64
    half = dict(stereo_scale=0.5, stereo_max_depth_sigma_m=0.0, stereo_edge_jump_px=0.0)
    coarse = _disparity_errors(pair[0], MappingConfig(**half, stereo_refine_iterations=0), pair)
    refined = _disparity_errors(pair[0], MappingConfig(**half), pair)
    assert len(refined) > 0.95 * len(coarse)
    assert np.median(np.abs(refined)) < 0.7 * np.median(np.abs(coarse))
    assert np.median(np.abs(refined)) < 0.15
