"""Configuration of loop-closure detection (importable without OpenCV)."""

from __future__ import annotations

from typing import Literal

from chimera.config import Section


class LoopClosureConfig(Section):
    """Place recognition (bag of words) and the geometric verification of loops."""

    """Defaults favour precision: a false loop costs far more than a missed one."""

    vocabulary: Literal["shipped", "incremental"] = "shipped"
    incremental_rebuild_every: int = 25  # keyframes between vocabulary rebuilds (incremental)
    # budgets: what one keyframe may cost, whatever the scene's texture or loopiness
    orb_features: int = 800  # ORB keypoints described per keyframe (ORB keeps the strongest)
    max_candidates: int = 30  # best-scoring database entries grouped into islands per query
    orb_fast_threshold: int = 12
    exclude_recent_s: float = 10.0
    min_nss: float = 0.02  # previous-keyframe similarity below this: the view is unusable
    min_normalized_score: float = 0.3
    max_island_gap: int = 3
    temporal_consistency: int = 2  # consecutive consistent queries needed
    max_query_gap: int = 2  # keyframes between "consecutive" queries
    lowe_ratio: float = 0.8
    mono_threshold_px: float = 1.0
    min_mono_inliers: int = 20
    stereo_threshold: float = 7.8  # chi2(3) at 95 %
    min_stereo_inliers: int = 20
    max_rotation_disagreement_deg: float = 3.0
    # a loop located worse than this (1-sigma, largest axis) is not worth the risk: the few
    # distant stereo points that pass the tests can leave it off by several sigma
    max_translation_sigma_m: float = 0.2
    pixel_sigma: float = 1.0
    min_depth_m: float = 0.3  # depth-backed keypoints (RGB-D) nearer than this are not used
    # the nearest depth the stereo search of the ORB keypoints reaches (its cost grows with
    # fx*b / stereo_min_depth_m): 0.5 m searches 96 px at full size where 0.3 m searched 160,
    # for half the cost; on the tuning sequences (room 9151, warehouse 9152) 0.01 % of the
    # keypoints matched with the wider range were nearer
    stereo_min_depth_m: float = 0.5
    max_depth_m: float = 12.0
    # a keyframe that closed a verified loop to a view this near is not stored: its place is
    # in the database already, so the database grows with the space explored, not with time
    skip_revisited: bool = True
    revisit_max_distance_m: float = 0.75
    revisit_max_angle_deg: float = 15.0
