"""Scoring of loop closures: recall over opportunities only, view overlap from depth and poses."""

import numpy as np
import pytest

from chimera.core.geometry import make_pose, so3_exp
from chimera.lcd.evaluation import loop_scores, pose_error, view_overlap


def test_recall_counts_only_opportunities() -> None:
    # queries 1-4 have a >= 50 % revisit; 7 and 8 have only a weak one (a correct loop there is
    # still a correct detection); query 2 closed a loop twice and query 3 closed a wrong one
    detections = [(1, True), (2, True), (2, True), (3, False), (7, True), (8, True)]
    s = loop_scores(detections, opportunities={1, 2, 3, 4})
    assert (s.detections, s.correct, s.opportunities, s.recalled) == (6, 5, 4, 2)
    assert s.precision == pytest.approx(5 / 6)
    # the old definition (queries with any correct loop / opportunities) said 4 / 4 = 1.0
    assert s.recall == pytest.approx(0.5)
    # and could exceed 1: one opportunity, three correct queries -> 3.0; now 1.0 at most
    assert loop_scores([(1, True), (7, True), (8, True)], {1}).recall == 1.0
    assert np.isnan(loop_scores([], set()).precision)
    assert np.isnan(loop_scores([(1, True)], set()).recall)


K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])


def test_overlap_of_a_wall_matches_the_shared_field_of_view() -> None:
    # a fronto-parallel wall 2 m ahead; the second camera moved 1 m sideways: at 2 m the view
    # is 80 px * 2 m / 100 px = 1.6 m wide, so 0.6 / 1.6 of the first view stays in sight
    depth = np.full((60, 80), 2.0)
    T_a = np.eye(4)
    T_b = make_pose(np.eye(3), np.array([1.0, 0.0, 0.0]))
    assert view_overlap(depth, depth, K, T_a, T_a, stride=1) == 1.0
    assert view_overlap(depth, depth, K, T_a, T_b, stride=1) == pytest.approx(0.6 / 1.6, abs=0.02)
    # a wall the second camera sees 0.5 m nearer (something in front): occluded, not overlap
    assert view_overlap(depth, depth - 0.5, K, T_a, T_a) == 0.0
    # pixels without depth count in the denominator's favour only where valid
    holes = depth.copy()
    holes[:, :40] = np.nan
    assert view_overlap(holes, depth, K, T_a, T_a, stride=1) == 1.0
    # facing away: nothing seen
    T_back = make_pose(so3_exp(np.array([0.0, np.pi, 0.0])), np.zeros(3))
    assert view_overlap(depth, depth, K, T_a, T_back) == 0.0


def test_pose_error_is_translation_and_angle_of_the_difference() -> None:
    T = make_pose(so3_exp(np.array([0.1, 0.2, 0.3])), np.array([1.0, 2.0, 3.0]))
    E = make_pose(so3_exp(np.array([0.0, 0.0, np.radians(4.0)])), np.array([0.0, 0.3, 0.4]))
    dt, dr = pose_error(T, T @ E)
    assert dt == pytest.approx(0.5)
    assert dr == pytest.approx(4.0)
