"""The VIO's trajectory outputs as its states arrive: keyframe, frame and IMU rate.

Shared by ``chimera vio`` and the full pipeline; compact storage (see
:class:`~chimera.core.trajectory.TrajectoryRecorder`) keeps a long run's memory to 64 bytes a pose.
"""

from __future__ import annotations

from chimera.core.trajectory import TrajectoryRecorder
from chimera.vio.state import State


class StateRecorder:
    """Record every state in stream order; snapshots may be taken from another thread."""

    def __init__(self) -> None:
        self.keyframes = TrajectoryRecorder()
        self.frames = TrajectoryRecorder()
        self.imu = TrajectoryRecorder(capacity=16384)
        self.first_stamp: int | None = None
        self.last_stamp: int | None = None

    def add(self, state: State) -> None:
        if self.first_stamp is None:
            self.first_stamp = state.stamp_ns
        self.last_stamp = state.stamp_ns
        if not state.initialized:
            return
        self.frames.add(state.stamp_ns, state.pose)
        if state.is_keyframe:
            self.keyframes.add(state.stamp_ns, state.pose)
        if len(state.imu_stamps_ns):
            self.imu.add(state.imu_stamps_ns, state.imu_poses)

    @property
    def duration_s(self) -> float:
        """Sequence time covered so far (first to last frame seen)."""
        if self.first_stamp is None or self.last_stamp is None:
            return 0.0
        return (self.last_stamp - self.first_stamp) * 1e-9
