"""Evaluate a trajectory the way the commands and the pipeline share, and write the results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from chimera.core.trajectory import Trajectory
from chimera.eval.plots import plot_trajectory_errors
from chimera.eval.trajectory_metrics import Align, DeltaUnit, TrajectoryErrors, ate, rpe
from chimera.io.atomic import atomic_write_json


def save_trajectory_result(
    result: TrajectoryErrors,
    out_dir: str | Path,
    stem: str | None = None,
    extra: dict[str, Any] | None = None,
    title: str = "",
) -> tuple[Path, Path]:
    """``OUT/<stem>.json`` (summary plus ``extra``, e.g. the input paths) and ``OUT/<stem>.png``."""
    out_dir = Path(out_dir)
    stem = stem or result.kind
    json_path, png_path = out_dir / f"{stem}.json", out_dir / f"{stem}.png"
    atomic_write_json(json_path, {**result.summary(), **(extra or {})})
    plot_trajectory_errors(result, png_path, title)
    return json_path, png_path


def evaluate_trajectory(
    gt: Trajectory,
    est: Trajectory,
    align: Align = "se3",
    rpe_delta: float = 1.0,
    rpe_delta_unit: DeltaUnit = "m",
) -> dict[str, TrajectoryErrors]:
    """``{"ate": ..., "rpe": ...}`` of ``est``: the trajectory part of a run's evaluation.

    RPE is blind to a rigid alignment, so it is aligned only when ``align`` is ``sim3`` (to
    fix the scale of a monocular estimate).
    """
    rpe_align: Align = "sim3" if align == "sim3" else "none"
    return {
        "ate": ate(gt, est, align=align),
        "rpe": rpe(gt, est, delta=rpe_delta, delta_unit=rpe_delta_unit, align=rpe_align),
    }
