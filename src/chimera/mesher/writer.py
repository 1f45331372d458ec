"""Mesh VIO keyframes and write the local mesh as it evolves (``chimera vio --mesh``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from chimera.io.atomic import atomic_write_json
from chimera.io.ply import write_ply
from chimera.mesher.config import MesherConfig
from chimera.mesher.mesher import Mesh3D, Mesher

if TYPE_CHECKING:
    from chimera.vio import State, StereoVio


def _stats(ms: list[float]) -> dict[str, float]:
    if not ms:
        return {}
    a = np.asarray(ms)
    return {
        "mean_ms": float(a.mean()),
        "median_ms": float(np.median(a)),
        "p95_ms": float(np.percentile(a, 95)),
        "max_ms": float(a.max()),
    }


class KeyframeMeshWriter:
    """Feed it every VIO state; on keyframes it updates the mesh and rewrites
    ``mesh_local.ply`` (and ``meshes/mesh_<stamp_ns>.ply`` when ``per_keyframe``)."""

    def __init__(
        self, output_dir: str | Path, per_keyframe: bool = False, config: MesherConfig | None = None
    ):
        self.output_dir = Path(output_dir)
        self.per_keyframe = per_keyframe
        self.mesher = Mesher(config or MesherConfig())
        self.mesh = Mesh3D.empty()
        self.keyframes = 0

    def __call__(self, state: State, pipeline: StereoVio) -> None:
        out = state.frontend
        if not (state.is_keyframe and state.initialized) or out is None:
            return
        T_world_cam = state.pose @ pipeline.rig.T_B_Lrect
        self.mesh = self.mesher.update(
            np.asarray(out.stereo_meas, dtype=float)[:, [0, 2]],
            np.asarray(out.landmark_ids, dtype=np.int64),
            pipeline.backend.landmarks(self.mesher.config.min_observations),
            T_world_cam,
        )
        self.keyframes += 1
        self._write(self.output_dir / "mesh_local.ply")
        if self.per_keyframe:
            self._write(self.output_dir / "meshes" / f"mesh_{state.stamp_ns}.ply")

    def _write(self, path: Path) -> None:
        grey = np.full((len(self.mesh.vertices), 3), 200, np.uint8)
        write_ply(path, self.mesh.vertices, self.mesh.faces, grey)

    def summary(self) -> dict[str, Any]:
        """Mesher timing per keyframe and the size of the latest local mesh."""
        return {
            "keyframes": self.keyframes,
            "vertices": len(self.mesh.vertices),
            "faces": len(self.mesh.faces),
            "mesher_per_keyframe": _stats(self.mesher.timing_ms),
        }

    def write_summary(self) -> None:
        atomic_write_json(self.output_dir / "mesh_stats.json", self.summary())
