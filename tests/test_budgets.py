"""Per-frame and per-keyframe work stays within the configured budgets on a huge-texture frame
(uniform noise at EuRoC size: thousands of corners), counted, not timed."""

from __future__ import annotations

import numpy as np
import pytest

from chimera.vio.feature_tracking import detect_features

H, W = 480, 752


def noise_image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W), dtype=np.uint8)


def test_noise_frame_offers_thousands_of_corners_but_detection_keeps_its_budget() -> None:
    cv2 = pytest.importorskip("cv2")
    img = noise_image(0)
    everything = cv2.goodFeaturesToTrack(img, maxCorners=0, qualityLevel=0.001, minDistance=3)
    assert len(everything) > 3000  # the scene is as textured as it gets
    for budget in (50, 300):
        pts = detect_features(img, np.zeros((0, 2)), budget, min_distance=20.0)
        assert 0.8 * budget <= len(pts) <= budget


def test_loop_closure_work_per_keyframe_is_bounded_on_noise_keyframes() -> None:
    pytest.importorskip("cv2")
    from chimera.datasets.camera_model import EUROC_CAM0, EUROC_CAM1
    from chimera.lcd import LoopClosureConfig, LoopClosureDetector, Vocabulary
    from chimera.lcd.vocabulary import orb_descriptors
    from chimera.vio.camera import StereoRig

    rig = StereoRig.from_calibration(EUROC_CAM0, EUROC_CAM1)
    base = noise_image(1)
    # one place seen again and again: every stored keyframe is a strong candidate
    frames = [np.roll(base, 2 * k, axis=1) for k in range(24)]
    others = [noise_image(s) for s in range(10, 16)]
    voc = Vocabulary.train(orb_descriptors(others + frames[:1], 400), branching=8, depth=2)
    config = LoopClosureConfig(
        orb_features=400,
        max_candidates=5,
        exclude_recent_s=1.0,
        temporal_consistency=1,
        skip_revisited=False,  # store every keyframe: the database grows with each
    )
    det = LoopClosureDetector(rig, voc, config)
    for k, img in enumerate(frames):
        det.add_keyframe(k, float(k), img, np.roll(img, -8, axis=1))
    st = det.stats
    assert st.features_max == 400  # ORB found more and kept the budget
    assert st.features <= 400 * len(frames)
    assert st.queries >= 20
    assert st.candidates_max == 5  # more entries scored; only the best five were grouped
    assert st.verifications <= st.queries  # at most one verification per keyframe
    assert st.verifications >= 1
    # every stored keyframe's keypoints stereo-matched once, and no more
    assert st.stereo_matched == st.features
