"""Map memory budget: refuse, before integrating anything, a map that cannot fit in memory.

A TSDF allocates every block a ray passes through (carving allocates free space too), so the
mapped volume is bounded by the camera positions' bounding box grown by the longest ray. At
1 mm voxels that box holds ~10^12 voxels: the integrator would grow until the kernel kills it.
"""

from __future__ import annotations

import numpy as np

from chimera.errors import ConfigError
from chimera.semantics.config import MappingConfig

#: float32 fields per voxel besides the label probabilities: tsdf, weight, intensity, its
#: weight, label count (see ``VoxelGrid._fields``).
FLOAT_FIELDS_PER_VOXEL = 5


def bytes_per_voxel(num_classes: int) -> int:
    return 4 * (FLOAT_FIELDS_PER_VOXEL + max(num_classes, 0))


def estimate_map_bytes(
    positions: np.ndarray, config: MappingConfig, num_classes: int
) -> tuple[float, np.ndarray]:
    """Upper estimate of the voxel memory [bytes] and the mapped region's extent [m] (3,).

    ``positions`` (N, 3) are the camera centres. Every integrated point lies within the longest
    ray of a camera, so the mapped volume is bounded by the positions' bounding box grown by
    that reach (rounded out to whole blocks) and, tighter for long trajectories, by the cells of
    size reach around the cells the cameras visit.
    """
    reach = config.max_ray_length
    if config.depth_source == "stereo":
        reach = min(reach, config.stereo_max_depth)
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if not len(p):
        p = np.zeros((1, 3))
    block = config.voxel_size * config.block_size
    extent = np.ceil((p.max(axis=0) - p.min(axis=0) + 2.0 * reach) / block) * block
    cell = reach + block
    visited = np.unique(np.floor(p / cell).astype(np.int64), axis=0)
    offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    near = np.unique((visited[:, None, :] + offsets[None]).reshape(-1, 3), axis=0)
    volume = min(float(np.prod(extent)), len(near) * cell**3)
    voxels = volume / config.voxel_size**3
    return voxels * bytes_per_voxel(num_classes), extent


def check_map_budget(positions: np.ndarray, config: MappingConfig, num_classes: int) -> float:
    """Raise ConfigError when the estimate exceeds ``mapping.max_map_memory_mb``; → MB needed."""
    need, extent = estimate_map_bytes(positions, config, num_classes)
    need_mb = need / 2**20
    if need_mb > config.max_map_memory_mb:
        size = " x ".join(f"{e:.3g}" for e in extent)
        raise ConfigError(
            f"map memory budget exceeded: voxel_size {config.voxel_size:g} m over a {size} m "
            f"region needs ~{need_mb:.3g} MB, more than mapping.max_map_memory_mb = "
            f"{config.max_map_memory_mb:g}; use a larger --voxel-size (mapping.voxel_size), "
            "a shorter mapping.max_ray_length, or raise mapping.max_map_memory_mb"
        )
    return need_mb
