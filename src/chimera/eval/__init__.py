"""Evaluation against ground truth: trajectory error (ATE/RPE, evo as the engine), map accuracy,
completeness and semantic scores, and the figures that show them."""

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
