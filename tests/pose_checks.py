"""``assert_pose_close``: the pose-error check every geometry test makes, in one place."""

from __future__ import annotations

import numpy as np

from chimera.core.geometry import invert_pose, rotation_angle


def assert_pose_close(T: np.ndarray, T_true: np.ndarray, max_deg: float, max_m: float) -> None:
    """Pass when each pose of ``T`` (..., 4, 4) is within ``max_deg`` degrees (geodesic angle of
    the error rotation) and ``max_m`` metres (distance between positions) of ``T_true``."""
    E = invert_pose(np.asarray(T_true, float)) @ np.asarray(T, float)
    deg = np.degrees(rotation_angle(E[..., :3, :3]))
    m = np.linalg.norm(E[..., :3, 3], axis=-1)  # = |t - t_true|: E's rotation preserves norms
    assert np.all(deg < max_deg) and np.all(m < max_m), (
        f"pose error up to {np.max(deg):.4g} deg (limit {max_deg:g}), "
        f"{np.max(m):.4g} m (limit {max_m:g})"
    )
