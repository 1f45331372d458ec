"""A timestamped trajectory of body poses in a world frame, shared by every stage."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from chimera.core.geometry import make_pose, matrix_to_quat_wxyz, quat_wxyz_to_matrix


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


class TrajectoryRecorder:
    """Poses as they arrive, for a trajectory output that grows all run long (IMU rate: 200 per
    second): kept as stamp + position + quaternion rows in arrays that double when full, 64 bytes
    a pose and no Python object per pose. Poses that are not finite or not later than the last
    one are dropped (a TUM file needs strictly increasing stamps). One thread may record while
    another takes a snapshot."""

    def __init__(self, capacity: int = 1024):
        self._stamps = np.empty(capacity, np.int64)
        self._rows = np.empty((capacity, 7))  # x y z qw qx qy qz
        self._n = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self._n

    def add(self, stamps_ns: np.ndarray | int, poses: np.ndarray) -> None:
        """Record (n,) stamps [ns] with (n, 4, 4) poses (or one stamp with one pose)."""
        stamps = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        P = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        keep = np.isfinite(P.reshape(len(P), -1)).all(axis=1)
        last = self._stamps[self._n - 1] if self._n else np.iinfo(np.int64).min
        keep &= stamps > np.maximum.accumulate(np.r_[last, stamps[:-1]])
        if not keep.any():
            return
        stamps, P = stamps[keep], P[keep]
        rows = np.column_stack([P[:, :3, 3], matrix_to_quat_wxyz(P[:, :3, :3])])
        with self._lock:
            n, m = self._n, len(stamps)
            if n + m > len(self._stamps):  # untouched capacity costs no resident memory
                cap = max(2 * len(self._stamps), n + m)
                stamps_new, rows_new = np.empty(cap, np.int64), np.empty((cap, 7))
                stamps_new[:n], rows_new[:n] = self._stamps[:n], self._rows[:n]
                self._stamps, self._rows = stamps_new, rows_new
            self._stamps[n : n + m] = stamps
            self._rows[n : n + m] = rows
            self._n = n + m

    def stamps_ns(self) -> np.ndarray:
        with self._lock:
            return self._stamps[: self._n].copy()

    def trajectory(self) -> Trajectory | None:
        """A snapshot of what was recorded (None before the first pose)."""
        with self._lock:
            n = self._n
            stamps, rows = self._stamps[:n].copy(), self._rows[:n].copy()
        if n == 0:
            return None
        return Trajectory(stamps * 1e-9, rows[:, :3], rows[:, 3:])
