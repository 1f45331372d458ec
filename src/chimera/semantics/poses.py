"""Body poses at camera stamps: interpolation of a trajectory on SE(3)."""

from __future__ import annotations

import numpy as np

from chimera.core.geometry import invert_pose, se3_exp, se_log
from chimera.core.trajectory import Trajectory


def interpolate_poses(
    traj: Trajectory, stamps: np.ndarray, tolerance: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Poses (M, 4, 4) at ``stamps`` [s] and a mask of those inside the trajectory's time span.

    Between two samples the pose follows the SE(3) geodesic ``T0 exp(a log(T0^-1 T1))`` (screw
    motion). Stamps up to ``tolerance`` outside the span (float rounding of TUM stamps) take the
    end pose; farther ones get the identity and ``False``.
    """
    stamps = np.asarray(stamps, dtype=float)
    out = np.tile(np.eye(4), (len(stamps), 1, 1))
    if len(traj) == 0:
        return out, np.zeros(len(stamps), bool)
    inside = (stamps >= traj.stamps[0] - tolerance) & (stamps <= traj.stamps[-1] + tolerance)
    if not inside.any():
        return out, inside
    poses = traj.poses
    s = stamps[inside]
    i = np.clip(np.searchsorted(traj.stamps, s, side="right") - 1, 0, max(len(traj) - 2, 0))
    if len(traj) == 1:
        out[inside] = poses[0]
        return out, inside
    t0, t1 = traj.stamps[i], traj.stamps[i + 1]
    a = np.clip((s - t0) / (t1 - t0), 0.0, 1.0)
    T0 = poses[i]
    res = T0 @ se3_exp(a[:, None] * se_log(invert_pose(T0) @ poses[i + 1]))
    out[inside] = res
    return out, inside
