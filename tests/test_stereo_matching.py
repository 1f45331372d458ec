"""Sparse stereo matching: exact shifts, rendered depth, and the cases Kimera gets wrong."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from chimera.vio.stereo_matching import StereoStatus, match_stereo


def _texture(shape: tuple[int, int], seed: int) -> np.ndarray:
    """Multi-scale smoothed noise in grey levels 20..235 (float32)."""
    rng = np.random.default_rng(seed)
    img = np.zeros(shape, np.float32)
    for sigma, gain in ((1.0, 1.0), (2.5, 1.0), (6.0, 0.7)):
        layer = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
        img += gain * layer / layer.std()
    img -= img.min()
    return 20 + 215 * img / img.max()


def _shift(img: np.ndarray, disparity: float) -> np.ndarray:
    """The right image of a fronto-parallel scene: right(x) = left(x + disparity)."""
    M = np.float32([[1, 0, disparity], [0, 1, 0]])
    h, w = img.shape
    return cv2.warpAffine(
        img,
        M,
        (w, h),
        flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )


def _u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _grid_points(w: int, h: int, n_cols: int = 30, n_rows: int = 30) -> np.ndarray:
    xs = np.linspace(40, w - 20, n_cols)
    ys = np.linspace(20, h - 20, n_rows)
    return np.array([(x + 0.37, y + 0.21) for y in ys for x in xs])


@pytest.mark.parametrize("disparity", [5.0, 10.0, 20.0, 13.4])
def test_shifted_texture_matches_exactly(disparity: float) -> None:
    left = _texture((240, 376), seed=1)
    L, R = _u8(left), _u8(_shift(left, disparity))
    pts = _grid_points(376, 240)
    uR, score, status = match_stereo(L, R, pts, min_disparity=1.0, max_disparity=80.0)
    valid = status == StereoStatus.VALID
    err = (pts[:, 0] - uR) - disparity
    assert valid.mean() > 0.95
    assert np.all(np.abs(err[valid]) < 0.5)
    assert np.median(np.abs(err[valid])) < 0.1
    assert np.all(score[valid] > 0.8)


def test_kimera_shift_test_on_real_euroc(euroc_micro) -> None:
    """Kimera's unit test: right = left shifted by 5/10/20 px -> nearly all matches VALID
    within 0.5 px (Kimera: 849 of 900)."""
    img = cv2.imread(str(sorted((euroc_micro / "mav0/cam0/data").glob("*.png"))[30]), 0)
    mask = np.zeros_like(img)
    mask[11:-11, 11:-11] = 255  # the 21x7 patch must fit
    pts = cv2.goodFeaturesToTrack(img, 300, 0.001, 20, mask=mask).reshape(-1, 2).astype(float)
    n_ok = 0
    for d in (5.0, 10.0, 20.0):
        right = _shift(img.astype(np.float32), d)
        uR, _, status = match_stereo(img, _u8(right), pts, min_disparity=1.0, max_disparity=160.0)
        valid = status == StereoStatus.VALID
        assert np.all(np.abs(pts[valid, 0] - uR[valid] - d) < 0.5)
        n_ok += valid.sum()
    assert n_ok >= 0.94 * 3 * len(pts)


def test_blank_image_gives_no_match() -> None:
    rng = np.random.default_rng(0)
    flat = 128 + rng.normal(0, 0.3, (120, 200))  # sensor noise only
    L, R = _u8(flat), _u8(_shift(flat, 7.0))
    pts = _grid_points(200, 120, 10, 5)
    uR, _, status = match_stereo(L, R, pts, min_disparity=1.0, max_disparity=40.0)
    assert np.all(np.isnan(uR))
    assert np.all(status == StereoStatus.LOW_TEXTURE)


def test_repetitive_texture_is_rejected_not_mismatched() -> None:
    """Vertical stripes with a 12 px period inside the search range are ambiguous: a
    matcher without a uniqueness test picks an arbitrary period."""
    h, w = 120, 300
    x = np.arange(w, dtype=np.float32)
    stripes = np.tile(128 + 80 * np.sin(2 * np.pi * x / 12.0), (h, 1))
    rng = np.random.default_rng(3)
    left = stripes + rng.normal(0, 1.0, (h, w))
    right = _shift(stripes, 20.0) + rng.normal(0, 1.0, (h, w))
    pts = _grid_points(w, h, 20, 6)
    uR, _, status = match_stereo(_u8(left), _u8(right), pts, min_disparity=1.0, max_disparity=60.0)
    valid = status == StereoStatus.VALID
    assert np.all(np.abs(pts[valid, 0] - uR[valid] - 20.0) < 0.5)  # no wrong match
    assert valid.mean() < 0.05
    assert np.mean(status == StereoStatus.AMBIGUOUS) > 0.9


def test_occluded_points_fail_the_left_right_check() -> None:
    """A near square (disparity 30) in front of a far background (disparity 5): background
    points the square hides in the right image must not be matched."""
    h, w = 200, 320
    far = _texture((h, w), seed=4)
    near = _texture((h, w), seed=5)
    left = far.copy()
    left[60:140, 150:230] = near[60:140, 150:230]
    right = _shift(far, 5.0)
    right[60:140, 120:200] = _shift(near, 30.0)[60:140, 120:200]
    # Background points whose right-image location (u - 5) falls in the square [120, 200).
    pts = np.array([(u + 0.5, v + 0.5) for v in range(75, 130, 6) for u in range(130, 148, 3)])
    uR, _, status = match_stereo(_u8(left), _u8(right), pts, min_disparity=1.0, max_disparity=60.0)
    valid = status == StereoStatus.VALID
    assert valid.mean() < 0.05
    assert np.all(np.abs(pts[valid, 0] - uR[valid] - 5.0) < 0.5)
    # Un-occluded points of the square itself match at disparity 30.
    sq = np.array([(u + 0.5, v + 0.5) for v in range(75, 130, 8) for u in range(165, 215, 8)])
    uR, _, status = match_stereo(_u8(left), _u8(right), sq, min_disparity=1.0, max_disparity=60.0)
    ok = status == StereoStatus.VALID
    assert ok.mean() > 0.9
    assert np.all(np.abs(sq[ok, 0] - uR[ok] - 30.0) < 0.5)


def test_out_of_image_and_depth_range() -> None:
    left = _texture((100, 200), seed=6)
    L, R = _u8(left), _u8(_shift(left, 30.0))
    pts = np.array([[2.0, 50.0], [100.0, 1.0], [198.0, 50.0], [100.5, 50.5]])
    uR, _, status = match_stereo(L, R, pts, min_disparity=1.0, max_disparity=20.0)
    assert list(status[:3]) == [StereoStatus.OUT_OF_IMAGE] * 3
    assert np.isnan(uR[3])  # true disparity 30 lies outside the searched 1..20 px
    assert match_stereo(L, R, np.zeros((0, 2)), min_disparity=1, max_disparity=9)[0].shape == (0,)


def test_against_rendered_depth() -> None:
    """Stereo pairs rendered by the synthetic EuRoC generator (real EuRoC intrinsics and
    distortion) vs its depth map: sub-pixel disparity, few invalid, no gross errors."""
    renderer = pytest.importorskip("chimera.datasets.renderer")
    from chimera.datasets.camera_model import EUROC_CAM0, EUROC_CAM1
    from chimera.datasets.depth_truth import rectified_depth
    from chimera.datasets.scene import make_scene
    from chimera.datasets.trajectory import make_trajectory
    from chimera.io.sensor_yaml import CameraCalibration
    from chimera.vio.camera import StereoRig

    def calib(c):
        return CameraCalibration(
            np.asarray(c.T_BS),
            np.array(c.intrinsics),
            np.array(c.distortion),
            (c.width, c.height),
            c.rate_hz,
        )

    rig = StereoRig.from_calibration(calib(EUROC_CAM0), calib(EUROC_CAM1))
    scene = make_scene("room", 0)
    T_W_B = make_trajectory(scene, 40.0, 0).pose(10.0)
    raw_l, depth, _ = renderer.render(scene, EUROC_CAM0, T_W_B @ EUROC_CAM0.T_BS, 1.0, 1)
    raw_r, _, _ = renderer.render(scene, EUROC_CAM1, T_W_B @ EUROC_CAM1.T_BS, 1.0, 2)
    L, R = rig.rectify_left(raw_l), rig.rectify_right(raw_r)
    pts = cv2.goodFeaturesToTrack(L, 300, 0.001, 20).reshape(-1, 2).astype(float)
    uR, _, status = match_stereo(
        L, R, pts, min_disparity=rig.fx_baseline / 15, max_disparity=rig.fx_baseline / 0.3
    )
    # Ground-truth disparity: rendered depth at the raw pixel, rotated into the rectified frame.
    z_rect, smooth = rectified_depth(rig, depth, pts)
    err = (pts[:, 0] - uR) - rig.fx_baseline / z_rect
    valid = status == StereoStatus.VALID
    assert valid[smooth].mean() > 0.9
    assert np.median(np.abs(err[valid & smooth])) < 0.2
    assert np.mean(np.abs(err[valid & smooth]) < 1.0) > 0.98
    # Depth in the room is plausible and matches the rendered depth.
    assert np.all(
        np.abs(
            rig.fx_baseline / (pts[valid & smooth, 0] - uR[valid & smooth]) - z_rect[valid & smooth]
        )
        < 0.15 * z_rect[valid & smooth]
    )
