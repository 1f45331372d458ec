"""Stereo visual-inertial odometry in the Kimera-VIO design: OpenCV frontend, GTSAM fixed-lag
smoother backend with structureless (smart) stereo factors, automatic initialization."""

from chimera.vio.backend import BackendConfig, KeyframeMeasurements, NavEstimate, VioBackend
from chimera.vio.camera import StereoRig
from chimera.vio.config import PipelineConfig, VioConfig
from chimera.vio.frontend import FrontendOutput, StereoFrontend, TrackingStatus
from chimera.vio.frontend_config import FrontendConfig
from chimera.vio.imu import ImuBuffer, ImuConfig, ImuNoise
from chimera.vio.initialization import InitConfig, VisualInertialAligner, static_initialization
from chimera.vio.pipeline import KeyframeJob, Pipeline, PipelineReport, State, Status
from chimera.vio.runner import VioResult, run_vio

__all__ = [
    "BackendConfig",
    "FrontendConfig",
    "FrontendOutput",
    "ImuBuffer",
    "ImuConfig",
    "ImuNoise",
    "InitConfig",
    "KeyframeJob",
    "KeyframeMeasurements",
    "NavEstimate",
    "Pipeline",
    "PipelineConfig",
    "PipelineReport",
    "State",
    "Status",
    "StereoFrontend",
    "StereoRig",
    "TrackingStatus",
    "VioBackend",
    "VioConfig",
    "VioResult",
    "VisualInertialAligner",
    "run_vio",
    "static_initialization",
]
