"""Configuration of the stereo frontend (Kimera-VIO EuRoC defaults where they make sense)."""

from __future__ import annotations

from pydantic import Field, model_validator

from chimera.config import Section


class FrontendConfig(Section):
    """Detection, tracking, stereo matching, RANSAC and keyframe policy."""

    # Detection (keyframes only): GFTT + grid binning + cornerSubPix.
    max_features: int = Field(300, ge=1, description="live tracks targeted after detection")
    quality_level: float = Field(0.001, gt=0, lt=1)
    min_distance_px: float = Field(20.0, gt=0, description="corner spacing and track mask radius")
    block_size: int = Field(3, ge=3)
    grid_cols: int = Field(7, ge=1)
    grid_rows: int = Field(5, ge=1)
    subpix_half_window: int = Field(5, ge=0, description="0 disables cornerSubPix")
    max_track_age_keyframes: int = Field(
        25, ge=2, description="tracks older than this many keyframes are dropped (refresh)"
    )
    max_expired_tracks_per_keyframe: int = Field(
        30, ge=1, description="age-expired tracks dropped per keyframe, oldest first"
    )

    # KLT tracking on the rectified left image.
    klt_window: int = Field(21, ge=5)
    klt_max_level: int = Field(3, ge=0, description="pyramid levels above the base")
    klt_iterations: int = Field(30, ge=1)
    klt_epsilon: float = Field(0.01, gt=0)
    klt_fb_threshold_px: float = Field(1.0, gt=0, description="forward-backward check")

    # Sparse stereo matching (ZNCC along rectified rows).
    min_depth_m: float = Field(0.3, gt=0)
    max_depth_m: float = Field(15.0, gt=0)
    stereo_patch_half_width: int = Field(10, ge=1)
    stereo_patch_half_height: int = Field(3, ge=0)
    stereo_min_ncc: float = Field(0.85, gt=-1, lt=1)
    stereo_uniqueness_margin: float = Field(
        0.05, ge=0, description="second ZNCC peak must be this much below the best"
    )
    stereo_left_right_check: bool = True
    stereo_lr_tolerance_px: float = Field(1.0, ge=0)
    stereo_min_texture_std: float = Field(2.0, ge=0, description="grey levels")

    # Outlier rejection (keyframe to keyframe).
    mono_ransac_threshold_px: float = Field(1.0, gt=0)
    mono_ransac_iterations: int = Field(100, ge=1)
    min_mono_inliers: int = Field(10, ge=2)
    mono_imu_check_inlier_ratio: float = Field(
        0.7, ge=0, le=1, description="below this 2-point inlier ratio 5-point is tried as well"
    )
    stereo_ransac_pixel_sigma: float = Field(1.0, gt=0)
    stereo_ransac_threshold: float = Field(
        1.0, gt=0, description="squared Mahalanobis compatibility (Kimera's 1-point voting)"
    )
    stereo_ransac_chi2: float = Field(
        7.8, gt=0, description="final inlier test on a point's residual (chi2, 3 dof)"
    )
    stereo_ransac_iterations: int = Field(100, ge=1)
    min_stereo_inliers: int = Field(5, ge=3)
    ransac_seed: int = 0

    # Keyframe policy.
    min_keyframe_interval_s: float = Field(0.2, ge=0)
    max_keyframe_interval_s: float = Field(5.0, gt=0)
    low_disparity_px: float = Field(
        0.5, ge=0, description="median track displacement below which the camera is static"
    )
    min_tracks_for_keyframe: int = Field(
        50, ge=0, description="a keyframe is made as soon as live tracks drop below this"
    )

    @model_validator(mode="after")
    def _check_ranges(self) -> FrontendConfig:
        if self.max_depth_m <= self.min_depth_m:
            raise ValueError(
                f"max_depth_m ({self.max_depth_m}) must exceed min_depth_m ({self.min_depth_m})"
            )
        if self.max_keyframe_interval_s < self.min_keyframe_interval_s:
            raise ValueError("max_keyframe_interval_s must be >= min_keyframe_interval_s")
        return self
