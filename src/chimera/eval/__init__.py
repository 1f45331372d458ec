"""Evaluation against ground truth: trajectory error (ATE/RPE, evo as the engine), map accuracy,
completeness and semantic scores, and the figures that show them.

Public names load on first use, so ``chimera.eval.config`` (read by every command's root
configuration) imports neither matplotlib nor scipy: an eager import cost ``chimera vio`` 0.7 s
at start-up."""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.eval.map_metrics import MapMetrics, evaluate_map, evaluate_map_files
    from chimera.eval.perturb import perturb_trajectory
    from chimera.eval.plots import plot_timing, plot_trajectory_errors
    from chimera.eval.report import ReportFiles, write_report
    from chimera.eval.results import evaluate_trajectory, save_trajectory_result
    from chimera.eval.trajectory_metrics import (
        TrajectoryErrors,
        ate,
        error_statistics,
        load_trajectory,
        rpe,
    )

_EXPORTS = {
    "MapMetrics": "map_metrics",
    "evaluate_map": "map_metrics",
    "evaluate_map_files": "map_metrics",
    "perturb_trajectory": "perturb",
    "plot_timing": "plots",
    "plot_trajectory_errors": "plots",
    "ReportFiles": "report",
    "write_report": "report",
    "evaluate_trajectory": "results",
    "save_trajectory_result": "results",
    "TrajectoryErrors": "trajectory_metrics",
    "ate": "trajectory_metrics",
    "error_statistics": "trajectory_metrics",
    "load_trajectory": "trajectory_metrics",
    "rpe": "trajectory_metrics",
}
__all__ = [
    "MapMetrics",
    "ReportFiles",
    "TrajectoryErrors",
    "ate",
    "error_statistics",
    "evaluate_map",
    "evaluate_map_files",
    "evaluate_trajectory",
    "load_trajectory",
    "perturb_trajectory",
    "plot_timing",
    "plot_trajectory_errors",
    "rpe",
    "save_trajectory_result",
    "write_report",
]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
