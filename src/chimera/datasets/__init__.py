"""Synthetic visual-inertial worlds: labelled textured scenes, drone motion, IMU, EuRoC output.

``generate(out_dir, scene, duration, seed)`` writes a complete EuRoC-format dataset. The same
building blocks are public so that tests of later stages can render single frames or sample the
exact motion: ``make_scene`` → ``make_trajectory`` → ``render`` / ``simulate_imu``. Semi-real
sequences follow a ``RecordedMotion`` with its real IMU; ``ImpairmentConfig`` degrades a dataset
the way real sensors and segmenters do.
"""

from chimera.datasets.camera_model import EUROC_CAM0, EUROC_CAM1, EUROC_IMU, CameraModel, ImuModel
from chimera.datasets.generate import GenerationReport, generate
from chimera.datasets.impairments import PRESETS, ImpairmentConfig, load_impairments
from chimera.datasets.imu import GRAVITY, ImuSamples, simulate_imu
from chimera.datasets.recorded import RecordedMotion
from chimera.datasets.renderer import render
from chimera.datasets.scene import (
    LABEL_ID,
    LABELS,
    SCENES,
    Scene,
    make_scene,
    scene_around_path,
    scene_from_boxes,
)
from chimera.datasets.trajectory import MotionState, PatrolTrajectory, make_trajectory

__all__ = [
    "EUROC_CAM0",
    "EUROC_CAM1",
    "EUROC_IMU",
    "GRAVITY",
    "LABELS",
    "LABEL_ID",
    "PRESETS",
    "SCENES",
    "CameraModel",
    "GenerationReport",
    "ImpairmentConfig",
    "ImuModel",
    "ImuSamples",
    "MotionState",
    "PatrolTrajectory",
    "RecordedMotion",
    "Scene",
    "generate",
    "load_impairments",
    "make_scene",
    "make_trajectory",
    "render",
    "scene_around_path",
    "scene_from_boxes",
    "simulate_imu",
]
