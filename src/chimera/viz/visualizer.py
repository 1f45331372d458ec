"""Live 3D visualization: a null visualizer when off, rerun-sdk logging when on.

The pipeline calls the same methods either way, so visualization never changes a result;
rerun is an optional extra and is imported only when a :class:`RerunVisualizer` is built.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from chimera.errors import MissingDependencyError


class NullVisualizer:
    """Accepts every call and does nothing (visualization off)."""

    def set_time(self, stamp: float) -> None:
        pass

    def log_frame(self, image: np.ndarray, tracks: np.ndarray | None = None) -> None:
        pass

    def log_pose(self, T_world_body: np.ndarray, keyframe: bool) -> None:
        pass

    def log_landmarks(self, points: np.ndarray) -> None:
        pass

    def log_mesh(
        self, name: str, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None
    ) -> None:
        pass

    def log_loop_closure(self, p_query: np.ndarray, p_match: np.ndarray) -> None:
        pass

    def log_trajectory(self, name: str, positions: np.ndarray) -> None:
        pass

    def log_objects(self, centers: np.ndarray, half_sizes: np.ndarray, names: list[str]) -> None:
        pass

    def close(self) -> None:
        pass


def _import_rerun() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise MissingDependencyError("rerun-sdk", "viz") from None
    return rr


class RerunVisualizer(NullVisualizer):
    """Logs to a rerun viewer (``spawn``) and/or an ``.rrd`` recording (``save_path``)."""

    def __init__(self, save_path: str | Path | None = None, spawn: bool = False) -> None:
        rr = _import_rerun()
        self._rr = rr
        self._rec = rr.RecordingStream("chimera")
        if save_path is not None:
            Path(save_path).parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(str(save_path))
        elif spawn:
            self._rec.spawn()
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._keyframes: list[np.ndarray] = []
        self._loops: list[np.ndarray] = []

    def set_time(self, stamp: float) -> None:
        self._rr.set_time("time", duration=float(stamp), recording=self._rec)

    def log_frame(self, image: np.ndarray, tracks: np.ndarray | None = None) -> None:
        rr = self._rr
        self._rec.log("camera/image", rr.Image(image))
        if tracks is not None and len(tracks):
            self._rec.log("camera/image/tracks", rr.Points2D(np.asarray(tracks)[:, :2], radii=2.0))

    def log_pose(self, T_world_body: np.ndarray, keyframe: bool) -> None:
        rr = self._rr
        T = np.asarray(T_world_body, dtype=float)
        self._rec.log("world/body", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        if keyframe:
            self._keyframes.append(T[:3, 3].copy())
            self._rec.log("world/keyframes", rr.Points3D(np.array(self._keyframes), radii=0.03))

    def log_landmarks(self, points: np.ndarray) -> None:
        if len(points):
            self._rec.log("world/landmarks", self._rr.Points3D(np.asarray(points), radii=0.02))

    def log_mesh(
        self, name: str, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None
    ) -> None:
        if len(faces) == 0:
            return
        self._rec.log(
            f"world/{name}",
            self._rr.Mesh3D(
                vertex_positions=np.asarray(vertices, dtype=np.float32),
                triangle_indices=np.asarray(faces, dtype=np.uint32),
                vertex_colors=None if colors is None else np.asarray(colors, dtype=np.uint8),
            ),
        )

    def log_loop_closure(self, p_query: np.ndarray, p_match: np.ndarray) -> None:
        self._loops.append(np.array([p_query, p_match], dtype=float))
        self._rec.log("world/loop_closures", self._rr.LineStrips3D(self._loops, radii=0.01))

    def log_trajectory(self, name: str, positions: np.ndarray) -> None:
        if len(positions) > 1:
            self._rec.log(f"world/{name}", self._rr.LineStrips3D([np.asarray(positions)]))

    def log_objects(self, centers: np.ndarray, half_sizes: np.ndarray, names: list[str]) -> None:
        if len(names):
            self._rec.log(
                "world/objects",
                self._rr.Boxes3D(centers=centers, half_sizes=half_sizes, labels=names),
            )

    def close(self) -> None:
        self._rec.flush()
        self._rec.disconnect()


def make_visualizer(enabled: bool, save_path: str | Path | None = None) -> NullVisualizer:
    """The visualizer for a run: rerun when asked for (viewer and/or recording), else null."""
    if not enabled and save_path is None:
        return NullVisualizer()
    return RerunVisualizer(save_path=save_path, spawn=enabled and save_path is None)
