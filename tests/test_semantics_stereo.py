"""Dense stereo depth (SGBM) and the raw-pixel rays of depth0, mapped back to cam0."""

from __future__ import annotations

import cv2
import numpy as np

from chimera.core.geometry import so3_exp
from chimera.io.sensor_yaml import CameraCalibration
from chimera.semantics import MappingConfig, StereoDepth, undistorted_rays
from chimera.semantics.dense_stereo import near_disparity_jump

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


STRIP_BASELINE = 0.11


def _strip_pair() -> tuple[
    np.ndarray, np.ndarray, np.ndarray, CameraCalibration, CameraCalibration
]:
    """A textured strip (|x| < 0.15 m at 1 m) in front of a textured wall at 3 m: left, right,
    true cam0 depth, cam0, cam1 (rectified, baseline 0.11 m)."""
    rng = np.random.default_rng(5)
    tex_far = cv2.GaussianBlur(rng.integers(0, 256, (900, 1400)).astype(np.uint8), (0, 0), 2.0)
    tex_near = cv2.GaussianBlur(rng.integers(0, 256, (400, 400)).astype(np.uint8), (0, 0), 2.0)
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
    right, _ = render(STRIP_BASELINE)
    T1 = np.eye(4)
    T1[:3, 3] = [STRIP_BASELINE, 0.0, 0.0]
    return left, right, z_true, _camera(np.eye(4)), _camera(T1)


def test_left_right_check_and_filters_remove_occluded_disparities() -> None:
    """A near strip (1 m) in front of a far wall (3 m): the wall beside the strip's left edge is
    seen by cam0 only; a disparity there is a guess that the LR check must drop."""
    left, right, z_true, cam0, cam1 = _strip_pair()
    b = STRIP_BASELINE
    fx, _, cx, _ = INTR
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
        stereo_lr_check_px=0.0,
        stereo_edge_jump_px=0.0,
        stereo_uniqueness=0,
        stereo_min_texture=0,
        stereo_hole_margin_px=0,
        stereo_max_depth_sigma_m=0.0,
        stereo_fill_gap_px=0,
    )
    bad_off, n_off = bad_in_occlusion(unfiltered)
    assert bad_off > 0.1  # without the check, the occluded band takes the strip's depth
    # the left-right check against a second, mirrored SGBM run
    lr = {"stereo_lr_check_px": 1.0, "stereo_lr_second_pass": True}
    bad_lr, n_lr = bad_in_occlusion(unfiltered.model_copy(update=lr))
    assert bad_lr < 0.5 * bad_off
    assert n_lr > 0.7 * n_off  # and it removes little else
    # one SGBM run: its uniqueness test, the depth-error bound and edge filter clear the band
    bad_all, _ = bad_in_occlusion(MappingConfig())
    assert bad_all < 0.02  # the default filters together


def test_depth_edge_filter_keeps_the_foreground_label_off_the_background() -> None:
    """The strip's label (2) painted at wall depth, or the wall's (1) at strip depth, is label
    bleeding: SGBM's window drags the strip's disparity a few pixels onto the wall. The edge
    filter must keep it to a trace while keeping most of the image."""
    left, right, z_true, cam0, cam1 = _strip_pair()
    labels = np.where(z_true < 2.0, 2, 1).astype(np.uint8)

    def bleeding(cfg: MappingConfig) -> tuple[int, float]:
        df = StereoDepth(cam0, cam1, cfg)(left, right, labels)
        valid = df.depth > 0
        at_wall_depth = df.depth > 2.0
        wrong = valid & (at_wall_depth != (df.labels == 1))
        return int(wrong.sum()), float(valid.mean())

    wrong_off, _ = bleeding(MappingConfig(stereo_edge_jump_px=0.0))
    old = {"stereo_edge_jump_px": 0.5, "stereo_hole_margin_px": 1}
    wrong_span, _ = bleeding(MappingConfig(**old, stereo_edge_mode="span"))
    wrong_fill, _ = bleeding(MappingConfig(**old, stereo_edge_mode="fill"))
    wrong_kink, kept = bleeding(MappingConfig())
    assert wrong_off > 500  # two fattened rims, a few pixels wide, 240 rows
    # the smear into the half-occluded gap left of the strip borders a hole, not a step
    assert wrong_span > 0.1 * wrong_off
    assert wrong_fill < 0.08 * wrong_off
    assert wrong_kink < 0.02 * wrong_off  # the default: the step's second difference
    assert kept > 0.75


def test_edge_filter_drops_steps_not_slopes_or_hole_rims() -> None:
    """A floor-like slope (0.07 px of disparity per row) with a 5 px step and a hole: ``span``
    marks the step's neighbourhood only; ``spread`` (holes as 0) also marks the hole's rim."""
    h, w = 80, 100
    disp = np.tile((20.0 + 0.07 * np.arange(h, dtype=np.float32))[:, None], (1, w))
    disp[:, 60:] += 5.0  # depth edge at column 60
    valid = np.ones((h, w), bool)
    valid[30:40, 10:20] = False  # unmatched region
    disp[~valid] = 0.0
    span = near_disparity_jump(disp, valid, jump=0.5, radius=3)
    cols = np.flatnonzero(span.any(axis=0))
    assert cols.min() == 57 and cols.max() == 62  # 3 px either side of the step
    assert span[:, 57:63].all()
    spread = near_disparity_jump(disp, valid, jump=0.5, radius=3, holes=True)
    assert spread[27:43, 7:23][valid[27:43, 7:23]].all()  # the hole's 3 px rim
    assert not span[:, :50].any()  # the slope and the hole's rim stay
    # a half-occluded gap (cols 40-49) between background (10 px) and foreground (20 px):
    # only ``fill`` sees the step hidden by the gap, on the foreground side
    gap = np.where(np.arange(w) < 45, 10.0, 20.0).astype(np.float32)[None].repeat(h, 0)
    gap_valid = np.ones((h, w), bool)
    gap_valid[:, 40:50] = False
    gap[~gap_valid] = 0.0
    assert not near_disparity_jump(gap, gap_valid, jump=0.5, radius=3).any()
    fill = near_disparity_jump(gap, gap_valid, jump=0.5, radius=3, fill=True)
    assert np.array_equal(np.flatnonzero(fill.any(axis=0)), [50, 51, 52])
    assert fill[:, 50:53].all()


def _rectified_plane_pair(
    seed: int,
) -> tuple[CameraCalibration, CameraCalibration, np.ndarray, np.ndarray]:
    """An ideal rectified rig (11 cm baseline) and its images of the textured plane."""
    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (600, 800)).astype(np.uint8), (0, 0), 3.0)
    T1 = np.eye(4)
    T1[:3, 3] = [0.11, 0.0, 0.0]
    cam0, cam1 = _camera(np.eye(4)), _camera(T1)
    left, right = _render_plane(cam0, texture), _render_plane(cam1, texture)
    return cam0, cam1, left, right


def test_padding_matches_the_columns_sgbm_leaves_empty() -> None:
    cam0, cam1, left, right = _rectified_plane_pair(0)
    d_plane = 220.0 * 0.11 / PLANE_Z  # 12.1 px: columns u >= 13 have their match in the image
    n = MappingConfig().stereo_num_disparities
    unpadded = StereoDepth(cam0, cam1, MappingConfig(stereo_pad_left=False))(left, right, None)
    padded = StereoDepth(cam0, cam1, MappingConfig())(left, right, None)
    assert not (unpadded.depth[:, :n] > 0).any()
    strip = padded.depth[10:-10, int(d_plane) + 4 : n]
    assert (strip > 0).mean() > 0.9
    px = PLANE_Z**2 / (220.0 * 0.11)
    assert np.median(np.abs(strip[strip > 0] - PLANE_Z)) < 0.5 * px


def test_half_scale_matching_gives_the_plane_on_the_full_grid() -> None:
    cam0, cam1, left, right = _rectified_plane_pair(1)
    cfg = MappingConfig(stereo_scale=0.5, stereo_num_disparities=32)
    df = StereoDepth(cam0, cam1, cfg)(left, right, None)
    assert df.depth.shape == (H, W)
    valid = df.depth > 0
    assert valid.mean() > 0.6
    px = PLANE_Z**2 / (220.0 * 0.11)  # one full-scale pixel of disparity in depth
    assert np.median(np.abs(df.depth[valid] - PLANE_Z)) < px  # half a half-scale pixel


def test_disparity_floor_drops_far_depth_but_never_nearer_than_the_min_range() -> None:
    cam0, cam1, left, right = _rectified_plane_pair(3)
    plane_disp = StereoDepth(cam0, cam1, MappingConfig()).focal_baseline / PLANE_Z
    floor = plane_disp + 2.0  # above the plane's disparity: it would be dropped
    kept = StereoDepth(
        cam0, cam1, MappingConfig(stereo_min_disparity_px=floor, stereo_min_range_m=2 * PLANE_Z)
    )(left, right, None)
    dropped = StereoDepth(
        cam0, cam1, MappingConfig(stereo_min_disparity_px=floor, stereo_min_range_m=PLANE_Z / 2)
    )(left, right, None)
    assert (kept.depth > 0).mean() > 0.6  # the range floor (2 Z) keeps the plane at Z
    assert (dropped.depth > 0).mean() < 0.01
