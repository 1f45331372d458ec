"""Every section of the VIO's configuration, importable without GTSAM (``--help`` stays fast).

``VioConfig`` is what ``chimera vio --config`` reads; its sections configure the frontend, the
smoother backend, the IMU model, initialization and the handling of data incidents.
"""

from __future__ import annotations

from typing import Literal

from pydantic import AliasChoices, Field, model_validator

from chimera.config import Section
from chimera.mesher.config import MesherConfig, PlaneConfig

GRAVITY = 9.81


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
    # Window 15, epsilon 0.03 px and a 2-level backward pass (was 21, 0.01, 4 levels) cost 35 %
    # less KLT CPU for the same tracks and no worse keyframe ATE (tuning room 9141: 0.57 ->
    # 0.46 cm, warehouse 9142: 2.01 -> 1.59 cm, sequential, full size). Window 13 would cost
    # 21 % less KLT CPU with no worse sequential ATE (room 9102 0.347 -> 0.342 cm, warehouse
    # 9103 1.417 -> 1.335, held-out room 2.11 -> 1.86), but threaded runs of the held-out
    # room went 1.59-1.75 -> 1.78-1.79 cm, so it stays 15.
    klt_window: int = Field(15, ge=5)
    klt_max_level: int = Field(3, ge=0, description="pyramid levels above the base")
    klt_iterations: int = Field(30, ge=1)
    klt_epsilon: float = Field(0.03, gt=0, description="px: an update this small ends the search")
    klt_fb_threshold_px: float = Field(1.0, gt=0, description="forward-backward check")
    klt_fb_max_level: int = Field(
        1,
        ge=0,
        description="pyramid levels of the backward (check) pass, at most klt_max_level: it "
        "starts from the forward result, so it only has to undo the correction of the prediction",
    )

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


class RegularityConfig(Section):
    """Regular VIO: planes of the backend's own local mesh as smoother variables."""

    planes: PlaneConfig = Field(default_factory=PlaneConfig, description=PlaneConfig.__doc__)
    mesher: MesherConfig = Field(
        default_factory=MesherConfig, description="the backend's local mesh the planes come from"
    )
    min_plane_landmarks: int = Field(
        12, ge=3, description="landmarks a tracked plane needs before it becomes a variable"
    )
    min_landmark_observations: int = Field(
        3, ge=2, description="keyframes seeing a landmark before it may join a plane"
    )
    max_landmark_sigma_m: float = Field(
        1.0,
        gt=0.0,
        description="a landmark joins a plane only if its triangulation sigma along the normal "
        "is below this (6 cm: 9 of 10 room landmarks refused, worse; 1 m: a safety net)",
    )
    point_plane_sigma_m: float = Field(
        0.05, gt=0.0, description="point-on-plane residual sigma (2 cm: worse on real-IMU flights)"
    )
    max_plane_residual_sigmas: float = Field(
        1.0,
        ge=0.0,
        description="a landmark the estimate puts further than this many point-on-plane sigmas "
        "from its plane loses its point-on-plane factor (0: never; tuned on seeds 9151-9157)",
    )
    mono_observations: bool = Field(
        False,
        description="explicit landmarks keep their left-only observations (no right match: "
        "far points, the stereo edge check) as projection factors, as their smart factors do "
        "(better on 12 of 14 tuning cases, seeds 9103/9104/9107, 9301-9308, but worse on 6 "
        "of 8 fresh ones, 87000-87004: off by default)",
    )
    point_plane_huber_k: float = Field(1.345, gt=0.0, description="in sigmas")
    plane_prior_normal_sigma: float = Field(0.1, gt=0.0, description="rad, at creation")
    plane_prior_distance_sigma: float = Field(0.1, gt=0.0, description="m, at creation")


class BackendConfig(Section):
    """Smoother, vision-factor and recovery settings (defaults follow Kimera's EuRoC values)."""

    mode: Literal["structureless", "projection"] = "structureless"
    lag_keyframes: int = Field(
        15, ge=2, description="smoother horizon in keyframes (Kimera: 25; 15 measured better)"
    )
    relinearize_threshold: float = Field(0.01, gt=0.0)
    relinearize_skip: int = Field(1, ge=1)
    extra_iterations: int = Field(0, ge=0, description="extra smoother.update() calls per KF")
    convergence_iterations: int = Field(
        3, ge=0, description="at most this many more updates while the newest state moves"
    )
    convergence_step_m: float = Field(
        0.02,
        gt=0.0,
        description="newest-position change per update below which it counts as converged",
    )
    # vision
    smart_noise_sigma_px: float = Field(
        1.0, gt=0.0, description="isotropic (uL, uR, v) sigma (was 2: worse on real-IMU flights)"
    )
    projection_noise_sigma_px: float = Field(1.5, gt=0.0, description="projection-mode sigma")
    stereo_edge_check: bool = Field(
        True,
        description="drop the right-image measurement of observations whose stereo patch "
        "straddles a depth edge (its halves matched apart, chimera.vio.stereo_edges): such "
        "matches land nearer than the track's motion says and shrank every warehouse 0.4-1.6 % "
        "(tuning warehouse 9310: 2.40 -> 1.21 cm, scale error 0.83 -> 0.27 %)",
    )
    stereo_edge_jump_px: float = Field(
        0.3, gt=0.0, description="halves preferring disparities further apart mark an edge"
    )
    stereo_edge_jump_rel: float = Field(
        0.0,
        ge=0.0,
        description="... and further apart than this fraction of the disparity (0: off; 0.03 "
        "spares near edges: tuning room 9314 0.82 -> 0.73 cm, but fresh semi-real 86102 "
        "1.43 -> 1.93 cm)",
    )
    stereo_edge_search_px: int = Field(
        2, ge=1, description="disparity offsets searched per half around the match (+-px)"
    )
    stereo_edge_min_ncc: float = Field(
        0.7, gt=-1.0, lt=1.0, description="a textured half matching below this marks an edge"
    )
    stereo_edge_min_std: float = Field(
        3.0, ge=0.0, description="grey-level std below which a half is too flat to judge"
    )
    projection_huber_k: float = Field(1.345, gt=0.0)
    min_track_length: int = Field(2, ge=2, description="keyframes seeing a landmark to add it")
    rank_tolerance: float = Field(1.0, gt=0.0)
    landmark_distance_threshold_m: float = Field(25.0, gt=0.0)
    dynamic_outlier_threshold_px: float = Field(
        8.0,
        gt=0.0,
        description="GTSAM's own rejection: a track whose triangulation leaves any observation "
        "this far off adds nothing until it is triangulated again (4, with "
        "reupdate_after_rejection: ATE -13 % in sum over 19 tuning sequences, but fresh "
        "semi-real 87101 1.94 -> 2.57 cm)",
    )
    retriangulation_threshold: float = Field(1e-3, gt=0.0)
    max_reprojection_error_px: float = Field(
        4.0, gt=0.0, description="our check after each update: observations above are dropped"
    )
    reupdate_after_rejection: bool = Field(
        False,
        description="after the outlier check rejects observations, update the smoother once "
        "more without them before publishing the keyframe's estimate (off: see "
        "dynamic_outlier_threshold_px; with the 8 px gate a pulled first estimate can make it "
        "reject good observations in cascade)",
    )
    min_disparity_px: float = Field(0.5, ge=0.0, description="projection mode: nearer points only")
    # stationary periods (frontend LOW_DISPARITY)
    zero_velocity_sigma: float = Field(0.03, gt=0.0)
    no_motion_rotation_sigma: float = Field(0.01, gt=0.0)
    no_motion_position_sigma: float = Field(0.03, gt=0.0)
    # priors at initialization (world frame: roll/pitch loose, yaw and position fix the gauge)
    prior_roll_pitch_sigma: float = Field(0.1745, gt=0.0)
    prior_yaw_sigma: float = Field(0.001745, gt=0.0)
    prior_position_sigma: float = Field(1e-5, gt=0.0)
    prior_velocity_sigma: float = Field(1e-3, gt=0.0)
    prior_acc_bias_sigma: float = Field(0.1, gt=0.0)
    prior_gyro_bias_sigma: float = Field(0.01, gt=0.0)
    # recovery (priors at the last good estimate)
    recovery_rotation_sigma: float = Field(1e-3, gt=0.0)
    recovery_position_sigma: float = Field(1e-3, gt=0.0)
    recovery_velocity_sigma: float = Field(0.05, gt=0.0)
    max_speed: float = Field(30.0, gt=0.0, description="faster estimates count as divergence")
    max_acc_bias: float = Field(2.0, gt=0.0)
    max_gyro_bias: float = Field(0.3, gt=0.0)
    # Regular VIO (structureless mode only)
    regularities: bool = Field(
        False, description="planes of the local mesh constrain the landmarks on them"
    )
    regularity: RegularityConfig = Field(
        default_factory=RegularityConfig, description=RegularityConfig.__doc__
    )

    @model_validator(mode="after")
    def _check_regularities(self) -> BackendConfig:
        if self.regularities and self.mode != "structureless":
            raise ValueError("regularities need mode 'structureless'")
        return self


class ImuConfig(Section):
    """IMU noise model, scaled from the dataset's sensor.yaml densities."""

    gravity: float = Field(GRAVITY, gt=0.0, description="magnitude of gravity (m/s^2)")
    gyro_noise_scale: float = Field(1.0, gt=0.0, description="multiplies the gyro noise density")
    acc_noise_scale: float = Field(1.0, gt=0.0, description="multiplies the acc noise density")
    gyro_random_walk_scale: float = Field(1.0, gt=0.0)
    acc_random_walk_scale: float = Field(
        10.0, gt=0.0, description="Kimera inflates the acc random walk 10x on EuRoC"
    )
    integration_sigma: float = Field(1e-8, gt=0.0, description="position integration noise")
    noise_from_static_start: bool = Field(
        True,
        description="at a static start, raise the noise densities to the IMU's measured noise "
        "when it exceeds them (rotor vibration) by noise_inflation_threshold",
    )
    noise_inflation_threshold: float = Field(
        2.0, ge=1.0, description="measured / model noise density above which it is used"
    )
    max_noise_inflation: float = Field(50.0, ge=1.0, description="cap on that inflation")
    interval_noise_weight: float = Field(
        0.5,
        ge=0.0,
        description="per keyframe interval, this times the noise measured on the interval's own "
        "samples (rotor vibration grows in flight) where it exceeds the model by "
        "noise_inflation_threshold; 0 keeps one model",
    )
    centred_samples: bool = Field(
        True,
        description="hold each IMU sample over the half periods around its stamp (a sample is "
        "the motion at its stamp) instead of the period after it",
    )
    estimate_time_offset: bool = Field(
        False,
        description="estimate the camera-IMU time offset online (gyro vs stereo-VO rotations "
        "between keyframes) and shift the IMU stamps by it",
    )
    max_time_offset_s: float = Field(0.03, gt=0.0, description="offsets searched: +-this")
    time_offset_step_s: float = Field(0.001, gt=0.0, description="grid of the search")
    time_offset_min_intervals: int = Field(
        30, ge=3, description="keyframe intervals scored before an offset is used"
    )
    time_offset_max_std_s: float = Field(
        0.001, gt=0.0, description="an offset is used once its standard error is below this"
    )
    time_offset_residual_cap_rad: float = Field(
        0.02, gt=0.0, description="robust cap on one interval's gyro-vs-VO rotation residual"
    )
    interval_noise_per_axis: bool = Field(
        True, description="the interval model inflates each axis by its own measured noise"
    )
    max_gap_s: float = Field(
        0.05, gt=0.0, description="a larger gap between IMU samples is recorded as an IMU gap"
    )
    gap_noise_inflation: float = Field(
        100.0, ge=1.0, description="IMU noise sigmas are multiplied by this across an IMU gap"
    )


class InitConfig(Section):
    """How the first state is found."""

    method: Literal["auto", "ground-truth"] = "auto"
    static_window_s: float = Field(0.5, gt=0.0, description="IMU span tested for stillness")
    still_chunk_s: float = Field(0.1, gt=0.0, description="IMU is averaged over such chunks")
    max_acc_std: float = Field(0.15, gt=0.0, description="spread of chunk means, m/s^2 per axis")
    max_gyro_std: float = Field(0.01, gt=0.0, description="spread of chunk means, rad/s per axis")
    alignment_keyframes: int = Field(8, ge=4, description="keyframes of stereo VO to align")
    max_alignment_gravity_error: float = Field(
        0.8, gt=0.0, description="accept the unconstrained |g| within this of 9.81 (m/s^2)"
    )
    max_alignment_gyro_residual: float = Field(0.05, gt=0.0, description="rad, per interval")


class IncidentConfig(Section):
    """Data incidents: what counts as a blank frame or a drop, when to give up on initialization."""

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
    # was ``pipeline`` before 0.2; the old key is still read
    incidents: IncidentConfig = Field(
        default_factory=IncidentConfig, validation_alias=AliasChoices("incidents", "pipeline")
    )
