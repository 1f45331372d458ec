"""Root VIO configuration: one section per stage, saved resolved next to every run's output."""

from __future__ import annotations

from pydantic import Field

from chimera.config import Section
from chimera.vio.backend import BackendConfig
from chimera.vio.frontend_config import FrontendConfig
from chimera.vio.imu import ImuConfig
from chimera.vio.initialization import InitConfig


class PipelineConfig(Section):
    """Per-frame glue: what counts as a blank frame, when to give up on initialization."""

    blank_image_std: float = Field(
        2.0, ge=0.0, description="a left image with less grey-level spread is a blank frame"
    )
    dropped_frame_factor: float = Field(
        1.5, gt=1.0, description="a frame gap above this times the nominal period = drops"
    )
    max_init_wait_s: float = Field(
        4.0, gt=0.0, description="then initialize from gravity alone, assuming slow motion"
    )
    reinit_imu_gap_s: float = Field(
        2.0, gt=0.0, description="an IMU gap this long restarts the smoother at the last state"
    )


class VioConfig(Section):
    """Everything ``chimera vio`` reads from ``--config``."""

    frontend: FrontendConfig = Field(default_factory=FrontendConfig)
    backend: BackendConfig = Field(default_factory=BackendConfig)
    imu: ImuConfig = Field(default_factory=ImuConfig)
    init: InitConfig = Field(default_factory=InitConfig)
    pipeline: PipelineConfig = Field(default_factory=PipelineConfig)
