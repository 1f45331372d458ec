"""The frontend's work is bounded whatever the texture (counted, not timed), and the shortcuts
that make it cheap give the results of the long way."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from chimera.vio import frontend as frontend_module
from chimera.vio.camera import StereoRig
from chimera.vio.config import FrontendConfig
from chimera.vio.feature_tracking import KltTracker, _clear_disks, detect_features
from chimera.vio.frontend import FRONTEND_STEPS, StereoFrontend
from chimera.vio.ransac import _samples
from test_stereo_matching import _texture, _u8

H, W = 480, 752
K = np.array([[458.0, 0.0, 376.0], [0.0, 458.0, 240.0], [0.0, 0.0, 1.0]])


def _shift(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    M = np.array([[1, 0, dx], [0, 1, dy]], np.float32)
    size = (img.shape[1], img.shape[0])
    return cv2.warpAffine(img, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_huge_texture_frames_keep_every_step_within_max_features(monkeypatch) -> None:
    """Uniform noise at EuRoC size offers thousands of corners a frame; the tracks, the points
    KLT tracks, the corners asked of the detector and the points stereo-matched stay within
    ``max_features`` on every frame."""
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (H + 40, W + 40), dtype=np.uint8)
    rig = StereoRig.pinhole(K, W, H, baseline=0.11)
    cfg = FrontendConfig(max_features=120, min_keyframe_interval_s=0.0)
    work: dict[str, list[int]] = {"klt": [], "detect": [], "stereo": []}
    real_track, real_detect = KltTracker.track, frontend_module.detect_features
    real_match = frontend_module.match_stereo

    def track(self, a, b, pts, guess, *box):
        work["klt"].append(len(pts))
        return real_track(self, a, b, pts, guess, *box)

    def detect(image, existing, n_target, **kw):
        work["detect"].append(n_target)
        return real_detect(image, existing, n_target, **kw)

    def match(left, right, pts, **kw):
        work["stereo"].append(len(pts))
        return real_match(left, right, pts, **kw)

    monkeypatch.setattr(KltTracker, "track", track)
    monkeypatch.setattr(frontend_module, "detect_features", detect)
    monkeypatch.setattr(frontend_module, "match_stereo", match)
    fe = StereoFrontend(rig, cfg)
    everything = cv2.goodFeaturesToTrack(noise[:H, :W], 0, 0.001, 3)
    assert len(everything) > 3000
    for k in range(8):
        left = np.ascontiguousarray(noise[20 : 20 + H, 20 + k : 20 + k + W])
        right = np.ascontiguousarray(noise[20 : 20 + H, 26 + k : 26 + k + W])  # 6 px disparity
        out = fe.process(k * 50_000_000, left, right, np.eye(3))
        assert len(out.landmark_ids) <= cfg.max_features
        assert out.n_tracked <= cfg.max_features
    assert len(work["klt"]) == 7 and max(work["klt"]) <= cfg.max_features
    assert min(work["klt"]) >= 0.8 * cfg.max_features  # the noise does track (1 px a frame)
    assert work["detect"] and max(work["detect"]) <= cfg.max_features
    assert work["stereo"] and max(work["stereo"]) <= cfg.max_features
    assert set(fe.clock.ms) == set(FRONTEND_STEPS) and all(v >= 0 for v in fe.clock.ms.values())
    assert fe.clock.ms["klt"] > 0 and fe.clock.ms["stereo"] > 0


def test_box_mean_cache_and_short_backward_pyramid_keep_the_tracks() -> None:
    """The exposure check reuses the previous image's box means; the backward pass searches
    only the correction of the prediction. Against a fresh tracker per frame with the full
    backward pyramid: the same positions bit for bit, the same tracks kept."""
    base = _u8(_texture((H, W), seed=21))
    frames = [_shift(base, 1.7 * k, -0.6 * k) for k in range(6)]
    pts = detect_features(frames[0], np.zeros((0, 2)), 250, min_distance=15.0)
    cached = KltTracker()  # two backward levels
    p_c = p_f = pts
    off = np.array([1.7 + 3.0, -0.6 - 2.0])  # the prediction is a few pixels off
    for k in range(1, len(frames)):
        guess_c, guess_f = p_c + off, p_f + off
        new_c, ok_c = cached.track(frames[k - 1], frames[k], p_c, guess_c)
        new_f, ok_f = KltTracker(fb_max_level=3).track(frames[k - 1], frames[k], p_f, guess_f)
        assert new_c.tobytes() == new_f.tobytes()
        assert np.array_equal(ok_c, ok_f) and ok_c.mean() > 0.9
        p_c, p_f = new_c[ok_c], new_f[ok_f]


def test_exposure_jump_is_still_divided_out_with_the_cache() -> None:
    """The cached box means are the previous *raw* image's, not the gain-corrected one."""
    base = _u8(_texture((H, W), seed=22))
    bright = cv2.convertScaleAbs(_shift(base, 1.0, 0.0), alpha=1.5)
    pts = detect_features(base, np.zeros((0, 2)), 200, min_distance=15.0)
    tracker = KltTracker()
    tracker.track(_shift(base, -1.0, 0.0), base, pts, pts)  # base's box means now cached
    guess = pts + np.array([1.0, 0.0])
    _, ok = tracker.track(base, bright, pts, guess)
    _, ok_fresh = KltTracker().track(base, bright, pts, guess)
    assert np.array_equal(ok, ok_fresh) and ok.mean() > 0.8


def test_track_mask_disks_are_the_circles_opencv_draws() -> None:
    rng = np.random.default_rng(3)
    for radius in (1, 7, 20):
        centres = np.rint(rng.uniform([-15, -15], [W + 15, H + 15], (150, 2))).astype(np.int64)
        ours = np.full((H, W), 255, np.uint8)
        _clear_disks(ours, centres, radius)
        ref = np.full((H, W), 255, np.uint8)
        for x, y in centres:
            cv2.circle(ref, (int(x), int(y)), radius, 0, -1)
        assert np.array_equal(ours, ref)


@pytest.mark.parametrize("k", [2, 3, 5])
def test_minimal_samples_are_distinct_and_uniform(k: int) -> None:
    n, iters = 8, 60_000
    s = _samples(np.random.default_rng(0), n, k, iters)
    assert s.shape == (iters, k) and s.min() >= 0 and s.max() < n
    assert all(len(set(row)) == k for row in s[:5000].tolist())
    counts = np.bincount(s.ravel(), minlength=n)
    assert np.allclose(counts / counts.mean(), 1.0, atol=0.03)  # every index as often
    pairs = np.bincount(np.sort(s[:, :2], axis=1) @ [n, 1], minlength=n * n)
    upper = pairs.reshape(n, n)[np.triu_indices(n, 1)]
    assert np.allclose(upper / upper.mean(), 1.0, atol=0.1)  # and every pair
