"""A timestamped trajectory of body poses in a world frame, shared by every stage."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chimera.geometry import make_pose, matrix_to_quat_wxyz, quat_wxyz_to_matrix


@dataclass(frozen=True)
class Trajectory:
    """Poses ``T_world_body`` at ``stamps`` (seconds, strictly increasing).

    ``positions`` is (N, 3); ``quats_wxyz`` is (N, 4), w first, unit norm.
    """

    stamps: np.ndarray
    positions: np.ndarray
    quats_wxyz: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.stamps)
        if self.positions.shape != (n, 3) or self.quats_wxyz.shape != (n, 4):
            raise ValueError(
                f"trajectory arrays disagree: {n} stamps, positions {self.positions.shape}, "
                f"quaternions {self.quats_wxyz.shape}"
            )

    def __len__(self) -> int:
        return len(self.stamps)

    @classmethod
    def from_poses(cls, stamps: np.ndarray, poses: np.ndarray) -> Trajectory:
        """Build from (N, 4, 4) homogeneous poses."""
        poses = np.asarray(poses, dtype=float)
        return cls(
            np.asarray(stamps, dtype=float),
            poses[:, :3, 3].copy(),
            matrix_to_quat_wxyz(poses[:, :3, :3]),
        )

    @property
    def rotations(self) -> np.ndarray:
        return quat_wxyz_to_matrix(self.quats_wxyz)

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) homogeneous poses."""
        return make_pose(self.rotations, self.positions)

    @property
    def duration(self) -> float:
        return float(self.stamps[-1] - self.stamps[0]) if len(self) else 0.0
