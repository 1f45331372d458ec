"""Write evaluation results the way the commands and the pipeline share: JSON + PNG side by side."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from chimera.eval.plots import plot_trajectory_errors
from chimera.eval.trajectory_metrics import Align, DeltaUnit, TrajectoryErrors, ate, rpe
from chimera.io.atomic import atomic_write_json
from chimera.io.trajectory import Trajectory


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


def save_trajectory_evaluation(
    gt: Trajectory,
    est: Trajectory,
    out_dir: str | Path,
    align: Align = "se3",
    rpe_delta: float = 1.0,
    rpe_delta_unit: DeltaUnit = "m",
    extra: dict[str, Any] | None = None,
    label: str = "the estimate",
) -> dict[str, TrajectoryErrors]:
    """ATE and RPE of ``est``, each written as JSON + PNG, plus ``metrics.json`` with both.

    This is the trajectory part of a run's evaluation (demo and pipeline alike). RPE is blind
    to a rigid alignment, so it is aligned only when ``align`` is ``sim3`` (to fix the scale).
    """
    out_dir = Path(out_dir)
    rpe_align: Align = "sim3" if align == "sim3" else "none"
    results = {
        "ate": ate(gt, est, align=align),
        "rpe": rpe(gt, est, delta=rpe_delta, delta_unit=rpe_delta_unit, align=rpe_align),
    }
    for name, result in results.items():
        save_trajectory_result(result, out_dir, name, extra, title=f"{name.upper()} of {label}")
    atomic_write_json(
        out_dir / "metrics.json", {**{k: r.summary() for k, r in results.items()}, **(extra or {})}
    )
    return results
