"""Metric-semantic mapping: sparse TSDF with bundled raycasting, Bayesian label fusion, meshes."""

from chimera.semantics.config import MappingConfig
from chimera.semantics.dense_stereo import DepthFrame, RawDepth, StereoDepth, undistorted_rays
from chimera.semantics.integrator import FrameStats, TsdfIntegrator, pinhole_rays
from chimera.semantics.label_fusion import class_index_table, measurement_gain, posterior
from chimera.semantics.mapper import MapResult, build_map, write_map
from chimera.semantics.marching_cubes import Mesh, MeshExtractor, extract_mesh
from chimera.semantics.poses import interpolate_poses
from chimera.semantics.rgbd_folder import RgbdFolder, RgbdFrame
from chimera.semantics.voxel_grid import VoxelGrid

__all__ = [
    "DepthFrame",
    "FrameStats",
    "MapResult",
    "MappingConfig",
    "Mesh",
    "MeshExtractor",
    "RawDepth",
    "RgbdFolder",
    "RgbdFrame",
    "StereoDepth",
    "TsdfIntegrator",
    "VoxelGrid",
    "build_map",
    "class_index_table",
    "extract_mesh",
    "interpolate_poses",
    "measurement_gain",
    "pinhole_rays",
    "posterior",
    "undistorted_rays",
    "write_map",
]
