"""Metric-semantic mapping of an EuRoC-format sequence: frames -> TSDF + labels -> meshes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chimera.errors import DataError
from chimera.io.atomic import atomic_open, atomic_write_json
from chimera.io.euroc import EurocDataset, LabelTable
from chimera.io.ply import write_ply
from chimera.semantics.budget import check_map_budget
from chimera.semantics.config import MappingConfig
from chimera.semantics.dense_stereo import RawDepth, StereoDepth
from chimera.semantics.integrator import FrameStats, TsdfIntegrator
from chimera.semantics.marching_cubes import Mesh, extract_mesh


@dataclass
class MapResult:
    """The fused map, its mesh and the per-frame integration record."""

    integrator: TsdfIntegrator
    mesh: Mesh
    frames: list[FrameStats]
    skipped_frames: int

    def stats(self) -> dict[str, Any]:
        """Figures for ``map_stats.json``: size, memory, speed, surface."""
        g = self.integrator.grid
        ms = np.array([f.seconds * 1e3 for f in self.frames]) if self.frames else np.zeros(1)
        cpu = np.array([f.cpu_seconds * 1e3 for f in self.frames]) if self.frames else np.zeros(1)
        area = self.mesh.area()
        mem_mb = g.memory_bytes() / 1e6
        return {
            "frames": len(self.frames),
            "skipped_frames": self.skipped_frames,
            "voxel_size_m": g.voxel_size,
            "block_size": g.block_size,
            "blocks": g.num_blocks,
            "voxels": g.num_voxels,
            "observed_voxels": g.observed_voxels(self.integrator.config.mesh_min_weight),
            "classes": self.integrator.num_classes,
            "memory_mb": mem_mb,
            "ms_per_frame_mean": float(ms.mean()),
            "ms_per_frame_p95": float(np.percentile(ms, 95)),
            "cpu_ms_per_frame_mean": float(cpu.mean()),
            "cpu_ms_per_frame_p95": float(np.percentile(cpu, 95)),
            "mesh_vertices": len(self.mesh.vertices),
            "mesh_faces": len(self.mesh.faces),
            "surface_area_m2": area,
            "mb_per_m2": mem_mb / area if area > 0 else None,
        }


def build_map(
    dataset: EurocDataset,
    T_world_body: np.ndarray,
    have_pose: np.ndarray,
    config: MappingConfig,
    on_frame: Callable[[int, FrameStats | None], None] | None = None,
) -> MapResult:
    """Integrate every ``frame_stride``-th posed frame; ``T_world_body`` is (len(dataset), 4, 4)."""
    if config.depth_source == "depth0" and not dataset.has_depth:
        raise DataError("dataset has no depth0 (use --depth stereo)", dataset.root / "mav0")
    label_ids = dataset.labels.ids if dataset.labels is not None else np.zeros(0, np.int64)
    T_bs = dataset.cam0.T_BS
    used = np.flatnonzero(have_pose[:: config.frame_stride]) * config.frame_stride
    cams = (T_world_body[used] @ T_bs)[:, :3, 3] if len(used) else np.zeros((0, 3))
    check_map_budget(cams, config, len(label_ids))
    integrator = TsdfIntegrator(config, label_ids)
    if config.depth_source == "stereo":
        stereo = StereoDepth(dataset.cam0, dataset.cam1, config)
    else:
        raw = RawDepth(dataset.cam0)
    frames: list[FrameStats] = []
    skipped = 0
    for k in range(0, len(dataset), config.frame_stride):
        if not have_pose[k]:
            skipped += 1
            if on_frame is not None:
                on_frame(k, None)
            continue
        f = dataset.frame(k)
        labels = f.semantic if dataset.has_semantics else None
        if config.depth_source == "stereo":
            df = stereo(f.left, f.right, labels)
        else:
            depth = f.depth
            if depth is None:
                skipped += 1
                if on_frame is not None:
                    on_frame(k, None)
                continue
            df = raw(depth, labels, f.left)
        st = integrator.integrate(
            df.depth, T_world_body[k] @ T_bs, rays=df.rays, labels=df.labels,
            intensity=df.intensity,
        )  # fmt: skip
        frames.append(st)
        if on_frame is not None:
            on_frame(k, st)
    mesh = extract_mesh(integrator.grid, integrator.class_ids, config.mesh_min_weight)
    return MapResult(integrator, mesh, frames, skipped)


def write_map(
    out_dir: Path, result: MapResult, labels: LabelTable | None, labels_csv: Path | None
) -> dict[str, Any]:
    """Write ``semantic_mesh.ply``, ``mesh.ply``, ``labels.csv`` and ``map_stats.json``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    m = result.mesh
    grey = np.clip(np.rint(m.intensity), 0, 255).astype(np.uint8)
    write_ply(out_dir / "mesh.ply", m.vertices, m.faces, np.repeat(grey[:, None], 3, axis=1))
    colors = (
        labels.color_lut()[m.labels]
        if labels is not None
        else np.full((len(m.labels), 3), 128, np.uint8)
    )
    write_ply(
        out_dir / "semantic_mesh.ply", m.vertices, m.faces, colors,
        {"label": m.labels, "label_prob": m.label_prob},
    )  # fmt: skip
    if labels_csv is not None and labels_csv.is_file():
        with atomic_open(out_dir / "labels.csv", "wb") as f:
            f.write(labels_csv.read_bytes())
    stats = result.stats()
    atomic_write_json(out_dir / "map_stats.json", stats)
    return stats
