"""Trajectory interpolation at camera stamps (SE(3) geodesic)."""

from __future__ import annotations

import numpy as np

from chimera.core.geometry import make_pose, so3_exp
from chimera.core.trajectory import Trajectory
from chimera.semantics import interpolate_poses


def test_interpolation_follows_a_constant_screw_motion() -> None:
    # a body turning at 1 rad/s about z while moving forward along its own x axis at 1 m/s:
    # the SE(3) geodesic between samples 0.5 s apart is exactly this circular path
    t = np.arange(0.0, 3.01, 0.5)
    poses = np.array(
        [
            make_pose(so3_exp(np.array([0, 0, s])), np.array([np.sin(s), 1 - np.cos(s), 0]))
            for s in t
        ]
    )
    traj = Trajectory.from_poses(t + 100.0, poses)
    q = np.array([100.0, 100.25, 101.1, 102.95, 103.0, 99.0, 104.0])
    out, ok = interpolate_poses(traj, q)
    np.testing.assert_array_equal(ok, [True, True, True, True, True, False, False])
    for s, T in zip(q[ok] - 100.0, out[ok], strict=True):
        expected = make_pose(so3_exp(np.array([0, 0, s])), np.array([np.sin(s), 1 - np.cos(s), 0]))
        np.testing.assert_allclose(T, expected, atol=1e-12)
    np.testing.assert_array_equal(out[~ok], np.tile(np.eye(4), (2, 1, 1)))


def test_stamps_within_tolerance_of_the_ends_take_the_end_pose() -> None:
    poses = np.array([np.eye(4), make_pose(np.eye(3), np.array([1.0, 0, 0]))])
    traj = Trajectory.from_poses(np.array([0.0, 1.0]), poses)
    out, ok = interpolate_poses(traj, np.array([-5e-4, 1.0 + 5e-4, 1.01]))
    np.testing.assert_array_equal(ok, [True, True, False])
    np.testing.assert_allclose(out[1][:3, 3], [1.0, 0, 0])
