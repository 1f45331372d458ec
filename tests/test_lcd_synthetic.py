"""Loop closures on a synthetic patrol that revisits its path: every accepted loop is correct."""

import numpy as np
import pytest

from chimera.core.geometry import invert_pose, rotation_angle, so3_log
from chimera.lcd.evaluation import pose_error
from pose_checks import assert_pose_close


@pytest.fixture(scope="module")
def patrol():
    from chimera.datasets import EUROC_CAM0, EUROC_CAM1, make_scene, make_trajectory, render
    from chimera.vio.camera import StereoRig

    scale = 0.5
    cam0, cam1 = EUROC_CAM0.scaled(scale), EUROC_CAM1.scaled(scale)
    scene = make_scene("room", 5)
    traj = make_trajectory(scene, 45.0, 5)
    stamps = np.arange(1.0, 45.0, 0.4)
    body = traj.state(stamps).poses
    rig = StereoRig.from_calibration(cam0, cam1)
    views = []
    for T in body:
        left, _, _ = render(scene, cam0, T @ cam0.T_BS, noise_sigma=1.0)
        right, _, _ = render(scene, cam1, T @ cam1.T_BS, noise_sigma=1.0)
        views.append((rig.rectify_left(left), rig.rectify_right(right)))
    return rig, stamps, body, views


def detect(patrol, **config):
    from chimera.lcd import LoopClosureConfig, LoopClosureDetector

    rig, stamps, _, views = patrol
    det = LoopClosureDetector(rig, config=LoopClosureConfig(orb_features=500, **config))
    loops = []
    for k, (left, right) in enumerate(views):
        loop = det.add_keyframe(k, float(stamps[k]), left, right)
        if loop is not None:
            loops.append(loop)
    return det, loops


@pytest.mark.slow
def test_every_accepted_loop_is_geometrically_correct(patrol) -> None:
    _, stamps, body, views = patrol
    det, loops = detect(patrol)
    assert len(loops) >= 10
    # keyframes that closed a loop to a view from about their own pose were not stored, and
    # no loop matches one of them
    c = det.config
    revisits = {
        lp.query_id
        for lp in loops
        if np.linalg.norm(lp.T_match_query[:3, 3]) <= c.revisit_max_distance_m
        and np.degrees(rotation_angle(lp.T_match_query[:3, :3])) <= c.revisit_max_angle_deg
    }
    assert det.stats.places == len(views) - len(revisits) < 0.7 * len(views)
    assert not {lp.match_id for lp in loops} & revisits
    # storing every keyframe finds about the same loops (here 52 vs 51 with the dead-leaves
    # vocabulary; the same on the four benchmark sequences of seed 611)
    _, all_loops = detect(patrol, skip_revisited=False)
    assert len(loops) >= 0.95 * len(all_loops)
    # every loop agrees with the truth within its own covariance (chi2, 6 dof, 99 %) and
    # within 0.35 m / 4 degrees; nine in ten within 0.15 m / 2 degrees (with the dead-leaves
    # vocabulary two loops of query 49-51 to keyframe 3 are 0.3 m / 3 degrees off, reported
    # with 0.18-0.19 m sigma: chi2 5.0)
    precise = 0
    for lp in loops:
        assert stamps[lp.query_id] - stamps[lp.match_id] >= 10.0
        T_true = invert_pose(body[lp.match_id]) @ body[lp.query_id]
        assert_pose_close(lp.T_match_query, T_true, max_deg=4.0, max_m=0.35)
        E = invert_pose(lp.T_match_query) @ T_true
        xi = np.concatenate([so3_log(E[:3, :3]), E[:3, 3]])
        assert xi @ np.linalg.solve(lp.covariance, xi) < 16.81
        dt, dr = pose_error(T_true, lp.T_match_query)
        precise += dt < 0.15 and dr < 2.0
    assert precise >= 0.9 * len(loops)


@pytest.mark.slow
def test_a_revisit_is_stereo_matched_only_where_its_verification_looks(patrol) -> None:
    from chimera.lcd import LoopClosureConfig, LoopClosureDetector

    class Eager(LoopClosureDetector):
        """Every keypoint stereo-matched as soon as it is described (the former order)."""

        def _describe(self, *args):  # type: ignore[no-untyped-def]
            entry = super()._describe(*args)
            self._stereo(entry, None)
            return entry

    rig, stamps, _, views = patrol
    lazy, loops = detect(patrol)
    eager = Eager(rig, config=LoopClosureConfig(orb_features=500))
    eager_loops = [
        lp
        for k, (left, right) in enumerate(views)
        if (lp := eager.add_keyframe(k, float(stamps[k]), left, right)) is not None
    ]
    # each keypoint is matched on its own: the same loops, to the last bit
    assert [(lp.query_id, lp.match_id) for lp in loops] == [
        (lp.query_id, lp.match_id) for lp in eager_loops
    ]
    for a, b in zip(loops, eager_loops, strict=True):
        assert np.array_equal(a.T_match_query, b.T_match_query)
        assert np.array_equal(a.covariance, b.covariance)
    assert eager.stats.stereo_matched == eager.stats.features
    # the keyframes not stored (revisits) matched their verification's inliers only
    revisits = len(views) - lazy.stats.places
    assert revisits >= 10
    saved = eager.stats.stereo_matched - lazy.stats.stereo_matched
    assert saved > 0.5 * revisits * lazy.stats.features / len(views)
