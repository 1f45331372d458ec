"""Configuration of the metric-semantic map (TSDF geometry, label fusion, dense stereo)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from chimera.config import Section

#: Section names of the root configuration (``chimera.system.config.ChimeraConfig``).
ROOT_SECTIONS = {"vio", "mesher", "loop_closure", "pgo", "mapping", "system", "eval"}


class MappingConfig(Section):
    """Kimera-Semantics' geometry defaults (5 cm voxels, 5 m rays, carving on, 1/z^2 weights) with
    a 3-voxel truncation (its 4 blurs thin objects: 2.1 -> 1.6 cm RMSE on a synthetic room) and a
    normalized Bayesian label update instead of its unnormalized vote."""

    voxel_size: float = Field(
        0.05, ge=0.001, le=10.0, description="Voxel edge length [m] (1 mm .. 10 m)."
    )
    max_map_memory_mb: float = Field(
        8192.0,
        gt=0.0,
        description="Refuse a map whose estimated voxel memory exceeds this [MB] (estimated "
        "before integrating, from the camera positions, max_ray_length and voxel_size).",
    )
    block_size: int = Field(16, ge=8, le=32, description="Voxels per block side.")
    truncation_voxels: float = Field(
        3.0, ge=1.0, le=8.0, description="Truncation band [voxels] (Kimera: 4; 3 is sharper)."
    )
    min_ray_length: float = Field(0.1, ge=0.0, description="Closer depths are ignored [m].")
    max_ray_length: float = Field(
        5.0, gt=0.0, description="Farther depths only carve free space [m]."
    )
    carve_free_space: bool = Field(True, description="Update voxels between camera and surface.")
    integration: Literal["projective", "raycast", "auto"] = Field(
        "projective",
        description="projective: every voxel of the blocks in view looks up its pixel (as "
        "Open3D; 2-3x faster); raycast: Kimera's bundled ray casting, which keeps more of the "
        "surface from dense stereo's gappy depth (held-out room 8221, GT poses: 76 vs 65 % of "
        "the seen surface, mIoU 0.775 vs 0.713) but not everywhere (held-out warehouse 1622, "
        "chimera run: mIoU 0.68 vs 0.78) and costs a 40 s run 7 s; auto: raycast for "
        "depth_source stereo, projective for measured depth.",
    )

    @property
    def integration_mode(self) -> Literal["projective", "raycast"]:
        """The integrator ``integration`` resolves to for this depth source."""
        if self.integration == "auto":
            return "raycast" if self.depth_source == "stereo" else "projective"
        return self.integration

    bundle_rays: bool = Field(
        True, description="raycast: one ray per end voxel (Kimera's merged integrator)."
    )
    max_weight: float = Field(1.0e4, gt=0.0, description="Cap on a voxel's accumulated weight.")
    constant_weight: bool = Field(False, description="Weight 1 per point instead of 1/z^2.")
    label_probability: float = Field(
        0.9, gt=0.0, lt=1.0, description="Probability that a pixel's label is correct."
    )
    min_log_prob: float = Field(
        -30.0,
        lt=0.0,
        description="Floor of a normalized label log-probability (keeps it revisable).",
    )
    mesh_min_weight: float = Field(
        1.0e-4, ge=0.0, description="Voxels below this weight are unknown."
    )
    mesh_min_component_vertices: int = Field(
        15,
        ge=0,
        description="The final mesh drops pieces of fewer vertices (dense stereo's outliers fuse "
        "into small floating fragments: tuning rooms 9142 / 9144, GT poses, RMSE 3.9 / 4.0 -> "
        "3.2 / 3.2 cm; 0: keep all).",
    )
    mesh_min_label_island_vertices: int = Field(
        20,
        ge=0,
        description="The final mesh relabels a label island of fewer vertices on another "
        "class's surface to its neighbours' label (2D errors few views saw; 0: keep).",
    )
    mesh_label_island_keep_ratio: float = Field(
        0.0,
        ge=0.0,
        description="... unless the island's mean posterior is at least this times its "
        "neighbours' (a real surface the map barely rebuilt holds its label about as strongly as "
        "the surface around it, a 2D blob more weakly; 0: by size alone). Tuning rooms 9301 / "
        "9302, GT poses, vertices fixed / broken against the ground truth, size 20 alone -> 1 "
        "with size 30: depth0 60/110 -> 81/106 and 138/131 -> 159/84, stereo 421/188 -> 429/128 "
        "and 296/175 -> 272/105; fresh rooms 86200-86203 mIoU +0.000..+0.009, but on fresh "
        "warehouse 86204 (stereo) it kept a phantom ceiling island: 0.762 -> 0.653, so off.",
    )
    label_confidence_base: float = Field(
        0.65,
        ge=0.0,
        lt=1.0,
        description="The final mesh reports a labelled vertex's probability as this + (1 - this) "
        "* posterior: a calibration fitted on tuning rooms 9141/9142/9144 (the fusion's "
        "discounted evidence leaves right labels at low posteriors; 0: the posterior).",
    )
    # budgets, measured on fresh full-size sequences (room seed 1631, warehouse seed 1632, depth0
    # at GT poses): a keyframe view casts 25-30 k rays and changes 127-131 blocks; the defaults
    # are twice that, so they bound pathological frames without thinning ordinary ones
    mesh_max_blocks: int = Field(
        256,
        ge=0,
        description="Budget of a periodic global-mesh extraction: blocks re-meshed (0: every "
        "changed block); the rest wait for the next extraction, the final one meshes all.",
    )
    max_rays_per_frame: int = Field(
        60_000,
        ge=0,
        description="raycast: budget of one integrated frame: rays cast, surface bundles first, "
        "then clearing rays, evenly thinned beyond it (0: no limit).",
    )
    # projective: a 752x480 depth0 frame updates 107 blocks on average (tuning room seed 9111,
    # 200 frames, 16^3 blocks); the default bounds pathological frames only
    max_blocks_per_frame: int = Field(
        600,
        ge=0,
        description="projective: budget of one integrated frame: blocks updated (each B^3 "
        "voxels), the surface band's first, then carved ones, evenly thinned (0: no limit).",
    )
    depth_source: Literal["depth0", "stereo"] = "depth0"
    frame_stride: int = Field(1, ge=1, description="Integrate every n-th frame.")
    stereo_num_disparities: int = Field(
        64, ge=16, description="SGBM search range on the full-size image [px] (multiple of 16; "
        "scaled with stereo_scale): 64 reaches 0.75 m at EuRoC's 48 px m focal-baseline.",
    )  # fmt: skip
    stereo_block_size: int = Field(5, ge=3, description="SGBM matching window (odd).")
    stereo_min_disparity_px: float = Field(
        6.0,
        gt=0.0,
        description="Smaller disparities are dropped (a quarter-pixel error is 4 % of the depth "
        "at 6 px), unless that would end stereo nearer than stereo_min_range_m. With EuRoC's "
        "11 cm baseline: 8.4 m at full size (stereo_max_depth rules), 4.2 m at half size "
        "(demo room, GT poses: RMSE 8.4 -> 6.5 cm, mIoU 0.84 -> 0.88 against 1 px).",
    )
    stereo_min_range_m: float = Field(
        3.0, gt=0.0,
        description="The disparity floor never ends stereo nearer than this [m] (small images: "
        "at 0.3 scale 6 px would be 2.5 m, leaving a room's walls unmapped).",
    )  # fmt: skip
    stereo_uniqueness: int = Field(10, ge=0, le=50, description="SGBM uniqueness ratio [%].")
    stereo_edge_jump_px: float = Field(
        3.0, ge=0.0, description="Drop pixels near disparity jumps above this (0 = off)."
    )
    stereo_edge_radius_px: int = Field(3, ge=1, le=10, description="Edge filter radius [px].")
    stereo_max_depth: float = Field(
        5.0, gt=0.0, description="Stereo depths beyond this are dropped [m] (= max_ray_length)."
    )

    # --- label fusion (confusion-aware, non-saturating) and stereo filtering -----------------
    label_confusion: list[list[float]] | None = Field(
        None,
        description="P(2D label j | true class i), rows in label-table order without void "
        "(null: label_probability on the diagonal, the rest spread evenly).",
    )
    label_max_evidence: float = Field(
        4.0,
        gt=0.0,
        description="Log-posterior floor in independent views: this many contrary views "
        "overturn any history (replaces min_log_prob when > 0).",
    )
    label_edge_radius_px: float = Field(
        3.0, ge=0.0, description="Labels within this of a label/depth edge weigh less [px]."
    )
    label_edge_weight: float = Field(
        0.1, ge=0.0, le=1.0, description="Weight of a label on a label or depth edge."
    )
    label_view_angle_deg: float = Field(
        10.0, gt=0.0, description="Rotation that makes a frame's labels a new view [deg]."
    )
    label_view_distance: float = Field(
        0.3, gt=0.0, description="Travel that makes a frame's labels a new view [m]."
    )
    label_min_view_weight: float = Field(
        0.05, ge=0.0, le=1.0, description="Evidence weight of a frame from the same viewpoint."
    )
    # 1 is label_fusion's model (a view's bundle is one observation); on the difficult room seed
    # 9112, 2 gives label ECE 0.037 (1: 0.073; ray caster 0.035) at the same mIoU, but lets the
    # floored posterior reach 1 - 1e-7 (tests/test_semantics_fusion.py): left at 1
    label_evidence_gain: float = Field(
        1.0,
        gt=0.0,
        description="projective: scale of a view's label evidence on a voxel (the ray caster "
        "applies each bundle to every voxel its ray crosses, several a view).",
    )
    label_region_check: bool = Field(
        True,
        description="Weigh each connected region of a frame's labels by how far it agrees with "
        "what the map already knows there (region confusions and blobs contradict it).",
    )
    label_region_min_views: float = Field(
        3.0, ge=1.0, description="A voxel counts as known after labels from this many frames."
    )
    label_region_min_prob: float = Field(
        0.99,
        gt=0.0,
        lt=1.0,
        description="... and when its top class has this probability (about two agreeing views; "
        "0.9, one view, lets a mistake that reached the map reject the labels correcting it).",
    )
    label_region_min_known: int = Field(
        25,
        ge=1,
        description="A region is judged when the map knows this many of its samples (one per "
        "2 x 2 px).",
    )
    label_region_agreement: tuple[float, float] = Field(
        (0.1, 0.4),
        description="Agreement with the known map at which a region's weight is 0 and 1 (6 "
        "difficult tuning rooms 9141-9146, every 6th frame, depth0: mIoU 0.867 -> 0.909).",
    )
    label_band_voxels: float = Field(
        3.0, gt=0.0, description="Labels are fused within this of the surface [voxels]."
    )
    label_surface_band_voxels: float = Field(
        1.0,
        gt=0.0,
        description="projective: in front of the surface only this far along its normal "
        "[voxels] (a ray at incidence a: this / cos a, at most label_band_voxels): a voxel in "
        "front of a wall, at a foreground object's outline, is not the wall's (clean labels, "
        "tuning rooms 9141-9143, every 6th frame: mIoU 0.936 -> 0.946).",
    )
    stereo_mode: Literal["sgbm", "3way", "hh"] = Field(
        "sgbm", description="OpenCV SGBM variant (3way is faster, hh the full 8-path)."
    )
    stereo_match_exposure: bool = Field(
        True, description="Match the right image's gain/offset to the left before matching."
    )
    stereo_lr_check_px: float = Field(
        1.0, ge=0.0, description="Left-right consistency tolerance [px] (0 = off)."
    )
    stereo_min_texture: float = Field(
        0.0, ge=0.0, description="Drop pixels whose mean |d/dx| in the block is below this."
    )
    stereo_pad_left: bool = Field(
        True, description="Pad the pair so SGBM also matches the left numDisparities columns."
    )
    stereo_lr_second_pass: bool = Field(
        False,
        description="Left-right check against a second SGBM run on the mirrored pair (twice "
        "the cost) as well as SGBM's own check on its cost volume (disp12MaxDiff).",
    )
    stereo_edge_mode: Literal["fill", "span", "spread", "kink"] = Field(
        "kink",
        description="Depth-edge filter: the disparity's second difference over 2 px (kink: a "
        "plane passes however slanted, a step is cut: the span of fill at 0.5 px dropped 39 % of "
        "the tuning room 9121's pixels, slanted floor and walls), or the disparity span in the "
        "radius of the valid pixels with each row's gaps filled by the smaller disparity at "
        "their ends (fill: also finds the fattened foreground beside a half-occluded gap), of "
        "the valid pixels only (span), or of all of them with holes as 0 (spread: also drops "
        "every hole's rim).",
    )
    stereo_hole_margin_px: int = Field(
        0, ge=0, le=10, description="Drop pixels this close to an unmatched one [px]."
    )
    stereo_scale: float | None = Field(
        None,
        ge=0.25,
        le=1.0,
        description="Match at this image scale (0.5: a quarter of the pixels, about 3x cheaper; "
        "the sub-pixel refinement and the depth stay on the full grid). null: 0.5 for images "
        "at least 640 px wide, else 1 (tuning room 9121, GT poses: seen surface 79.8 vs 80.0 %, "
        "RMSE 4.00 vs 3.93 cm, at about half the CPU of full-size matching).",
    )
    stereo_refine_iterations: int = Field(
        2, ge=0, le=10, description="Gauss-Newton sub-pixel refinement steps after SGBM "
        "(0 = SGBM's own sub-pixel disparity; needed by stereo_max_depth_sigma_m). Tuning room "
        "9121: 2 steps give RMSE 3.72 cm, 79.8 % of the seen surface; 3 steps 4.00 cm, 79.8 %.",
    )  # fmt: skip
    stereo_refine_window: int = Field(
        13, ge=3, le=31, description="Sub-pixel refinement window [px] (on the full image)."
    )
    stereo_max_depth_sigma_m: float = Field(
        0.015, ge=0.0,
        description="With refinement: drop pixels whose depth standard error (from the "
        "refinement's residual and gradient energy) exceeds this [m] (0 = off).",
    )  # fmt: skip
    stereo_fill_gap_px: int = Field(
        64, ge=0, le=200,
        description="Fill row gaps up to this long whose ends agree (textureless patches on a "
        "plane) by linear interpolation of the disparity [px] (0 = off).",
    )  # fmt: skip
    stereo_fill_max_step_px: float = Field(
        0.5, ge=0.0, description="Largest disparity difference of a filled gap's two ends [px]."
    )
    stereo_rectify_alpha: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="cv2.stereoRectify's alpha: 0 crops the rectified image to valid pixels, "
        "1 keeps every source pixel at a shorter focal length (EuRoC cam0: 0 sees 78 % of the "
        "raw image at f 436 px, 0.5 93 % at 375 px, 1 all at 313 px, same image size). Tuning "
        "rooms 9301 / 9302, GT poses: 0 -> 0.5 seen surface 80.5 / 80.1 -> 85.6 / 81.7 %, RMSE "
        "3.34 / 3.37 -> 3.35 / 3.40 cm; 1: 9302 82.1 %, RMSE 7.15 cm (the distorted corners).",
    )
    stereo_denoise_sigma: float | None = Field(
        None, ge=0.0, description="Gaussian pre-smoothing of both images [px] (null: by noise)."
    )

    @model_validator(mode="before")
    @classmethod
    def _root_config(cls, data: Any) -> Any:
        """A whole configuration (``chimera config dump``) given where the mapping section is
        expected: take its ``mapping`` section."""
        if isinstance(data, dict) and "mapping" in data and set(data) <= ROOT_SECTIONS:
            return data["mapping"] or {}
        return data

    @model_validator(mode="after")
    def _check(self) -> MappingConfig:
        if self.stereo_num_disparities % 16:
            raise ValueError("stereo_num_disparities must be a multiple of 16")
        if self.stereo_block_size % 2 == 0:
            raise ValueError("stereo_block_size must be odd")
        if self.max_ray_length <= self.min_ray_length:
            raise ValueError("max_ray_length must exceed min_ray_length")
        return self

    @property
    def truncation(self) -> float:
        """Truncation distance [m]."""
        return self.truncation_voxels * self.voxel_size
