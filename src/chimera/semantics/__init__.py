"""Metric-semantic mapping: sparse TSDF with bundled raycasting, Bayesian label fusion, meshes
(names load on first use)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.semantics.config import MappingConfig
    from chimera.semantics.dense_stereo import DepthFrame, RawDepth, StereoDepth, undistorted_rays
    from chimera.semantics.integrator import FrameStats, TsdfIntegrator, pinhole_rays
    from chimera.semantics.label_fusion import class_index_table, measurement_gain, posterior
    from chimera.semantics.marching_cubes import Mesh, MeshExtractor, extract_mesh
    from chimera.semantics.poses import interpolate_poses
    from chimera.semantics.rgbd_folder import RgbdFolder, RgbdFrame
    from chimera.semantics.voxel_grid import VoxelGrid

_WHERE = {
    "DepthFrame": "dense_stereo",
    "FrameStats": "integrator",
    "MappingConfig": "config",
    "Mesh": "marching_cubes",
    "MeshExtractor": "marching_cubes",
    "RawDepth": "dense_stereo",
    "RgbdFolder": "rgbd_folder",
    "RgbdFrame": "rgbd_folder",
    "StereoDepth": "dense_stereo",
    "TsdfIntegrator": "integrator",
    "VoxelGrid": "voxel_grid",
    "class_index_table": "label_fusion",
    "extract_mesh": "marching_cubes",
    "interpolate_poses": "poses",
    "measurement_gain": "label_fusion",
    "pinhole_rays": "integrator",
    "posterior": "label_fusion",
    "undistorted_rays": "dense_stereo",
}

__all__ = [
    "DepthFrame",
    "FrameStats",
    "MappingConfig",
    "Mesh",
    "MeshExtractor",
    "RawDepth",
    "RgbdFolder",
    "RgbdFrame",
    "StereoDepth",
    "TsdfIntegrator",
    "VoxelGrid",
    "class_index_table",
    "extract_mesh",
    "interpolate_poses",
    "measurement_gain",
    "pinhole_rays",
    "posterior",
    "undistorted_rays",
]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
