"""Stereo visual-inertial odometry in the Kimera-VIO design: OpenCV frontend, GTSAM fixed-lag
smoother backend with structureless (smart) stereo factors, automatic initialization.

Names load on first use (PEP 562), so ``import chimera.vio.config`` (the CLI's ``--help``, the
root configuration) imports neither GTSAM nor OpenCV nor numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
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
    from chimera.vio.estimation import EstimationStep
    from chimera.vio.frontend import FrontendOutput, StereoFrontend, TrackingStatus
    from chimera.vio.imu import ImuBuffer, ImuNoise
    from chimera.vio.initialization import VisualInertialAligner, static_initialization
    from chimera.vio.state import KeyframeJob, State, Status
    from chimera.vio.stereo_vio import StereoVio, VioReport
    from chimera.vio.tracking import TrackingStep

#: public name → the module defining it
_MODULES = {
    "KeyframeMeasurements": "backend",
    "NavEstimate": "backend",
    "VioBackend": "backend",
    "StereoRig": "camera",
    "BackendConfig": "config",
    "FrontendConfig": "config",
    "ImuConfig": "config",
    "IncidentConfig": "config",
    "InitConfig": "config",
    "VioConfig": "config",
    "EstimationStep": "estimation",
    "FrontendOutput": "frontend",
    "StereoFrontend": "frontend",
    "TrackingStatus": "frontend",
    "ImuBuffer": "imu",
    "ImuNoise": "imu",
    "VisualInertialAligner": "initialization",
    "static_initialization": "initialization",
    "KeyframeJob": "state",
    "State": "state",
    "Status": "state",
    "StereoVio": "stereo_vio",
    "VioReport": "stereo_vio",
    "TrackingStep": "tracking",
}

__all__ = [
    "BackendConfig",
    "EstimationStep",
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
    "TrackingStep",
    "VioBackend",
    "VioConfig",
    "VioReport",
    "VisualInertialAligner",
    "static_initialization",
]

__getattr__, __dir__ = lazy_exports(__name__, _MODULES)
