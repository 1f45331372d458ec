"""Body poses at camera stamps: interpolation of a trajectory on SE(3)."""

from __future__ import annotations

import numpy as np

from chimera.core.geometry import so3_exp, so3_log
from chimera.core.trajectory import Trajectory


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian V(w), batched (N, 3) -> (N, 3, 3): the translation part of SE(3) exp."""
    theta = np.linalg.norm(w, axis=1)[:, None, None]
    W = np.zeros((len(w), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W[:, 1, 0], W[:, 2, 0], W[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0, (th - np.sin(th)) / th**3)
    return np.eye(3) + a * W + b * (W @ W)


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
    T0, T1 = poses[i], poses[i + 1]
    R0, R1 = T0[:, :3, :3], T1[:, :3, :3]
    R_rel = np.swapaxes(R0, 1, 2) @ R1
    t_rel = np.einsum("nji,nj->ni", R0, T1[:, :3, 3] - T0[:, :3, 3])
    w = so3_log(R_rel)
    rho = np.linalg.solve(_left_jacobian(w), t_rel[..., None])[..., 0]
    wa = a[:, None] * w
    R_a = so3_exp(wa)
    t_a = (_left_jacobian(wa) @ (a[:, None] * rho)[..., None])[..., 0]
    res = np.tile(np.eye(4), (len(s), 1, 1))
    res[:, :3, :3] = R0 @ R_a
    res[:, :3, 3] = T0[:, :3, 3] + np.einsum("nij,nj->ni", R0, t_a)
    out[inside] = res
    return out, inside
