"""Stereo visual-inertial odometry in the Kimera-VIO design: OpenCV frontend, GTSAM fixed-lag
smoother backend with structureless (smart) stereo factors, automatic initialization."""

from chimera.vio.backend import KeyframeMeasurements, NavEstimate, VioBackend
from chimera.vio.camera import StereoRig
from chimera.vio.config import (
    BackendConfig,
    FrontendConfig,
    ImuConfig,
    IncidentConfig,
    InitConfig,
    VioConfig,
)
from chimera.vio.frontend import FrontendOutput, StereoFrontend, TrackingStatus
from chimera.vio.imu import ImuBuffer, ImuNoise
from chimera.vio.initialization import VisualInertialAligner, static_initialization
from chimera.vio.stereo_vio import KeyframeJob, State, Status, StereoVio, VioReport

__all__ = [
    "BackendConfig",
    "FrontendConfig",
    "FrontendOutput",
    "ImuBuffer",
    "ImuConfig",
    "ImuNoise",
    "IncidentConfig",
    "InitConfig",
    "KeyframeJob",
    "KeyframeMeasurements",
    "NavEstimate",
    "State",
    "Status",
    "StereoFrontend",
    "StereoRig",
    "StereoVio",
    "TrackingStatus",
    "VioBackend",
    "VioConfig",
    "VioReport",
    "VisualInertialAligner",
    "static_initialization",
]
