"""Seeded, odometry-like corruption of a trajectory: a stand-in estimate with realistic errors.

The errors mimic visual-inertial odometry rather than i.i.d. noise: the heading drifts as a
random walk about gravity (VIO's unobservable yaw), the motion increments are re-accumulated
under that heading so position errors grow with distance, a random-walk translation drift is
added on top, and small white noise jitters every pose. That makes ATE grow over time and
RPE depend on the pair distance, so both metrics are exercised the way a real estimate would.
"""

from __future__ import annotations

import numpy as np

from chimera.core.geometry import make_pose, so3_exp
from chimera.core.trajectory import Trajectory


def perturb_trajectory(
    traj: Trajectory,
    *,
    seed: int = 0,
    position_walk: float = 0.02,
    yaw_walk_deg: float = 0.3,
    position_noise: float = 0.005,
    rotation_noise_deg: float = 0.1,
) -> Trajectory:
    """A drifting copy of ``traj`` (same stamps); deterministic for a seed.

    ``position_walk`` [m/√s] and ``yaw_walk_deg`` [°/√s] are random-walk densities;
    ``position_noise`` [m] and ``rotation_noise_deg`` [°] are per-pose white-noise sigmas.
    """
    rng = np.random.default_rng(seed)
    n = len(traj)
    dt = np.diff(traj.stamps, prepend=traj.stamps[:1])
    yaw = np.cumsum(rng.normal(0.0, 1.0, n) * np.radians(yaw_walk_deg) * np.sqrt(dt))
    walk = np.cumsum(rng.normal(0.0, 1.0, (n, 3)) * position_walk * np.sqrt(dt)[:, None], axis=0)
    R_yaw = so3_exp(np.outer(yaw, [0.0, 0.0, 1.0]))

    steps = np.diff(traj.positions, axis=0, prepend=traj.positions[:1])
    positions = traj.positions[0] + np.cumsum(np.einsum("nij,nj->ni", R_yaw, steps), axis=0)
    positions += walk + rng.normal(0.0, position_noise, (n, 3))
    jitter = so3_exp(rng.normal(0.0, np.radians(rotation_noise_deg), (n, 3)))
    rotations = R_yaw @ traj.rotations @ jitter
    return Trajectory.from_poses(traj.stamps.copy(), make_pose(rotations, positions))
