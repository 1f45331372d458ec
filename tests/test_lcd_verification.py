"""Geometric verification of loop candidates on real EuRoC V1_01 frames (skipped without data)."""

import numpy as np
import pytest

from chimera.core.geometry import invert_pose
from chimera.lcd import LoopClosureConfig, LoopClosureDetector, Vocabulary
from chimera.lcd.vocabulary import orb_descriptors
from pose_checks import assert_pose_close


@pytest.fixture(scope="module")
def micro(euroc_micro):
    from chimera.io.euroc import EurocDataset
    from chimera.vio.camera import StereoRig

    ds = EurocDataset.open(euroc_micro)
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    return ds, rig


def _gt_pose(ds, stamp: float) -> np.ndarray:
    gt = ds.ground_truth.trajectory()
    return gt.poses[int(np.argmin(np.abs(gt.stamps - stamp)))]


def test_verified_relative_pose_matches_ground_truth(micro) -> None:
    ds, rig = micro
    fa, fb = ds.frame(40), ds.frame(90)
    imgs = [(rig.rectify_left(f.left), rig.rectify_right(f.right)) for f in (fa, fb)]
    voc = Vocabulary.train(orb_descriptors([i[0] for i in imgs]), branching=8, depth=2)
    det = LoopClosureDetector(rig, voc)
    ea = det._describe(0, fa.t, *imgs[0])
    eb = det._describe(1, fb.t, *imgs[1])
    loop = det._verify(eb, ea, score=1.0)
    assert loop is not None
    T_gt = invert_pose(_gt_pose(ds, fa.t)) @ _gt_pose(ds, fb.t)
    assert_pose_close(loop.T_match_query, T_gt, max_deg=0.5, max_m=0.02)
    assert loop.stereo_inliers >= 100
    sigma = np.sqrt(np.diag(loop.covariance))
    assert np.all(sigma > 0) and np.all(sigma[3:] < 0.02)


def test_a_loop_located_worse_than_the_bound_is_rejected(micro) -> None:
    ds, rig = micro
    fa, fb = ds.frame(40), ds.frame(90)
    imgs = [(rig.rectify_left(f.left), rig.rectify_right(f.right)) for f in (fa, fb)]
    voc = Vocabulary.train(orb_descriptors([i[0] for i in imgs]), branching=8, depth=2)

    def verify(config: LoopClosureConfig) -> tuple[object, int]:
        det = LoopClosureDetector(rig, voc, config)
        ea = det._describe(0, fa.t, *imgs[0])
        eb = det._describe(1, fb.t, *imgs[1])
        return det._verify(eb, ea, score=1.0), det.stats.rejected_uncertain

    loop, rejected = verify(LoopClosureConfig())
    assert loop is not None and rejected == 0
    sigma = float(np.sqrt(np.linalg.eigvalsh(loop.covariance[3:, 3:]).max()))
    assert verify(LoopClosureConfig(max_translation_sigma_m=0.5 * sigma)) == (None, 1)


def test_unrelated_views_are_rejected(micro) -> None:
    ds, rig = micro
    fa = ds.frame(40)
    left, right = rig.rectify_left(fa.left), rig.rectify_right(fa.right)
    rng = np.random.default_rng(0)
    # A view of another place: the same image content scrambled block-wise.
    blocks = left.reshape(6, 80, 8, 94).transpose(0, 2, 1, 3).reshape(48, 80, 94)
    scrambled = blocks[rng.permutation(48)].reshape(6, 8, 80, 94).transpose(0, 2, 1, 3)
    scrambled = np.ascontiguousarray(scrambled.reshape(480, 752))
    voc = Vocabulary.train(orb_descriptors([left, scrambled]), branching=8, depth=2)
    det = LoopClosureDetector(rig, voc)
    ea = det._describe(0, 0.0, left, right)
    eb = det._describe(1, 20.0, scrambled, scrambled)
    assert det._verify(eb, ea, score=1.0) is None
