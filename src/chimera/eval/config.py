"""Configuration of the end-of-run evaluation (importable without SciPy)."""

from __future__ import annotations

from pydantic import Field

from chimera.config import Section


class EvalConfig(Section):
    """End-of-run scores against the ground truth (``chimera run``; ``--no-eval`` skips them)."""

    gt_resolution: float = Field(
        0.04,
        ge=0,
        description="Completeness and semantic scores use one ground-truth point per voxel of this "
        "size [m] (0: every point): their cost follows the surface area, not the ground "
        "truth's density.",
    )
    map_threshold: float = Field(
        0.05, gt=0, description="Distance [m] within which a surface counts as reconstructed."
    )
