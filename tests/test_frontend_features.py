"""Corner detection with grid binning, KLT with forward-backward check, rotation prediction."""

from __future__ import annotations

import cv2
import numpy as np

from chimera.core.geometry import so3_exp
from chimera.vio.feature_tracking import KltTracker, detect_features, predict_with_rotation
from test_stereo_matching import _texture, _u8


def _translate(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """cur(x) = prev(x - d): content moves by +d."""
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    h, w = img.shape
    return cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def test_detection_spreads_over_the_grid_and_respects_existing_tracks() -> None:
    img = _u8(_texture((480, 752), seed=11))
    existing = np.array([[100.0, 100.0], [400.0, 300.0], [700.0, 50.0]])
    pts = detect_features(img, existing, 300, min_distance=20.0, grid_cols=7, grid_rows=5)
    assert 250 <= len(pts) <= 300
    d_existing = np.linalg.norm(pts[:, None] - existing[None], axis=2)
    assert d_existing.min() >= 19.0
    d_new = np.linalg.norm(pts[:, None] - pts[None], axis=2) + 1e9 * np.eye(len(pts))
    assert d_new.min() >= 19.0  # cornerSubPix may move a corner by a fraction of a pixel
    cells = np.minimum((pts[:, 1] * 5 / 480).astype(int), 4) * 7 + np.minimum(
        (pts[:, 0] * 7 / 752).astype(int), 6
    )
    counts = np.bincount(cells, minlength=35)
    assert counts.min() >= 4  # every cell is covered on an evenly textured image
    assert counts.max() <= 2 * 300 / 35


def test_detection_fills_from_textured_cells_and_handles_blank_images() -> None:
    img = np.full((480, 752), 128, np.uint8)
    img[:, :200] = _u8(_texture((480, 200), seed=12))  # texture on the left only
    pts = detect_features(img, np.zeros((0, 2)), 100, min_distance=15.0)
    assert len(pts) == 100  # quota of empty cells goes to the textured ones
    assert np.all(pts[:, 0] < 210)
    assert len(detect_features(np.full((480, 752), 90, np.uint8), np.zeros((0, 2)), 300)) == 0
    assert len(detect_features(img, np.zeros((0, 2)), 0)) == 0


def test_klt_tracks_sub_pixel_motion_and_drops_changed_content() -> None:
    prev = _texture((240, 376), seed=13)
    cur = _translate(prev, 3.3, -2.1)
    cur[100:160, 200:280] = _texture((60, 80), seed=14)  # content replaced: no true match
    prev8, cur8 = _u8(prev), _u8(cur)
    pts = detect_features(prev8, np.zeros((0, 2)), 200, min_distance=10.0)
    tracker = KltTracker(window=15, max_level=2)
    new, ok = tracker.track(prev8, cur8, pts, pts)
    changed = (pts[:, 0] > 190) & (pts[:, 0] < 290) & (pts[:, 1] > 90) & (pts[:, 1] < 170)
    inner = (pts[:, 0] > 210) & (pts[:, 0] < 270) & (pts[:, 1] > 110) & (pts[:, 1] < 150)
    err = np.linalg.norm(new - pts - [3.3, -2.1], axis=1)
    assert ok[~changed].mean() > 0.95
    assert np.median(err[ok & ~changed]) < 0.1
    assert not ok[inner].any()


def test_klt_needs_the_prediction_for_large_motion() -> None:
    prev = _texture((240, 376), seed=15)
    cur = _translate(prev, 60.0, 0.0)
    prev8, cur8 = _u8(prev), _u8(cur)
    pts = detect_features(prev8, np.zeros((0, 2)), 150, min_distance=10.0)
    pts = pts[(pts[:, 0] > 20) & (pts[:, 0] < 290)]
    tracker = KltTracker(window=15, max_level=1)  # pyramid too shallow for 60 px alone
    _, ok_blind = tracker.track(prev8, cur8, pts, pts)
    new, ok = tracker.track(prev8, cur8, pts, pts + np.array([59.0, 0.5]))
    assert ok.mean() > 0.95
    assert np.abs(new[ok] - pts[ok] - [60.0, 0.0]).max() < 0.1
    assert ok_blind.mean() < 0.5


def test_rotation_prediction_is_the_pure_rotation_homography() -> None:
    K = np.array([[436.0, 0, 364.0], [0, 436.0, 257.0], [0, 0, 1]])
    rng = np.random.default_rng(0)
    X_prev = np.column_stack(
        [rng.uniform(-2, 2, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(2, 6, 50)]
    )
    R_prev_cur = so3_exp(np.array([0.01, -0.03, 0.02]))
    X_cur = X_prev @ R_prev_cur  # X_prev = R X_cur, camera only rotates
    u_prev = (X_prev / X_prev[:, 2:]) @ K.T
    u_cur = (X_cur / X_cur[:, 2:]) @ K.T
    pred = predict_with_rotation(u_prev[:, :2], K, R_prev_cur, 752, 480)
    inside = (u_cur[:, 0] >= 0) & (u_cur[:, 0] < 751) & (u_cur[:, 1] >= 0) & (u_cur[:, 1] < 479)
    assert np.allclose(pred[inside], u_cur[inside, :2], atol=1e-9)
    assert np.array_equal(pred[~inside], u_prev[~inside, :2])  # left the image: keep old
    assert np.array_equal(predict_with_rotation(u_prev[:, :2], K, None, 752, 480), u_prev[:, :2])
