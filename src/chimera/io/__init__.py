"""File formats with strict validation: EuRoC ASL datasets, TUM and g2o files, PLY meshes."""

from chimera.core.pose_graph import PoseGraph
from chimera.core.trajectory import Trajectory
from chimera.io.euroc import (
    EurocDataset,
    GroundTruth,
    LabelTable,
    StereoFrame,
    read_euroc_ground_truth,
    read_euroc_imu,
    read_labels_csv,
)
from chimera.io.g2o import read_g2o, write_g2o
from chimera.io.ply import PlyData, read_ply, write_ply
from chimera.io.sensor_yaml import (
    CameraCalibration,
    ImuCalibration,
    read_camera_yaml,
    read_imu_yaml,
)
from chimera.io.tum import read_tum, write_tum

__all__ = [
    "CameraCalibration",
    "EurocDataset",
    "GroundTruth",
    "ImuCalibration",
    "LabelTable",
    "PlyData",
    "PoseGraph",
    "StereoFrame",
    "Trajectory",
    "read_camera_yaml",
    "read_euroc_ground_truth",
    "read_euroc_imu",
    "read_g2o",
    "read_imu_yaml",
    "read_labels_csv",
    "read_ply",
    "read_tum",
    "write_g2o",
    "write_ply",
    "write_tum",
]
