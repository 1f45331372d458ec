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
    positions: np.ndarray, config: MappingConfig, num_classes: int, num_frames: int | None = None
) -> tuple[float, np.ndarray]:
    """Upper estimate of the voxel memory [bytes] and the mapped region's extent [m] (3,).

    ``positions`` (N, 3) are the camera centres; the region is their bounding box grown by the
    longest integrated ray on every side, rounded out to whole blocks. With ``num_frames`` the
    volume is also capped by that many full view spheres (a short sequence in a large box).
    """
    reach = config.max_ray_length
    if config.depth_source == "stereo":
        reach = min(reach, config.stereo_max_depth)
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    lo = p.min(axis=0) - reach if len(p) else np.full(3, -reach)
    hi = p.max(axis=0) + reach if len(p) else np.full(3, reach)
    block = config.voxel_size * config.block_size
    extent = np.ceil((hi - lo) / block) * block
    volume = float(np.prod(extent))
    if num_frames is not None:
        volume = min(volume, num_frames * 4.0 / 3.0 * np.pi * (reach + block) ** 3)
    voxels = volume / config.voxel_size**3
    return voxels * bytes_per_voxel(num_classes), extent


def check_map_budget(
    positions: np.ndarray, config: MappingConfig, num_classes: int, num_frames: int | None = None
) -> float:
    """Raise ConfigError when the estimate exceeds ``mapping.max_map_memory_mb``; → MB needed."""
    need, extent = estimate_map_bytes(positions, config, num_classes, num_frames)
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
