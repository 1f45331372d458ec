"""PNG figures of evaluation results, drawn with matplotlib's Agg canvas.

The figures are built with the object API (``Figure``, saved through the Agg renderer) rather than
``pyplot``, so no global backend or window state is touched: it runs headless, in threads and
inside notebooks alike.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from chimera.eval.trajectory_metrics import TrajectoryErrors
from chimera.io.atomic import atomic_open

GT_COLOR = "#222222"
EST_COLOR = "#d62728"
ERROR_COLOR = "#1f77b4"


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Render ``fig`` to a PNG atomically."""
    path = Path(path)
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi)
    return path


def plot_trajectory_errors(result: TrajectoryErrors, path: str | Path, title: str = "") -> Path:
    """Top view of ground truth and aligned estimate, beside the error over time."""
    # fixed margins: a constrained layout measures every label twice, half the figure's cost
    fig = Figure(figsize=(11, 4.6))
    fig.subplots_adjust(left=0.065, right=0.985, bottom=0.11, top=0.86, wspace=0.2)
    top, err = fig.subplots(1, 2, width_ratios=[1, 1.3])
    draw_top_view(top, result.gt_positions, result.est_positions, result.align)
    draw_error_over_time(err, result)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def draw_top_view(ax, gt_xyz: np.ndarray, est_xyz: np.ndarray, align: str) -> None:
    ax.plot(gt_xyz[:, 0], gt_xyz[:, 1], color=GT_COLOR, lw=1.6, label="ground truth")
    label = "estimate" if align == "none" else f"estimate ({align}-aligned)"
    ax.plot(est_xyz[:, 0], est_xyz[:, 1], color=EST_COLOR, lw=1.1, ls="--", label=label)
    ax.plot(*gt_xyz[0, :2], "o", color=GT_COLOR, ms=5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("top view", y=1.0)  # a fixed y: no search for tick labels above the axes
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")


def draw_error_over_time(ax, result: TrajectoryErrors) -> None:
    t = result.stamps - result.stamps[0] if result.pairs else result.stamps
    stats = result.stats
    if result.kind == "ate":
        ax.plot(t, result.errors, color=ERROR_COLOR, lw=1.0, label="ATE")
        ax.set_title(f"absolute trajectory error (RMSE {stats['rmse']:.4f} m)", y=1.0)
    else:
        ax.plot(t, result.errors, "o-", color=ERROR_COLOR, ms=3, lw=0.8, label="RPE")
        ax.set_title(
            f"relative pose error per {result.delta:g} {result.delta_unit} "
            f"(RMSE {stats['rmse']:.4f} m)",
            y=1.0,
        )
    ax.axhline(stats["rmse"], color=EST_COLOR, lw=0.9, ls=":", label="RMSE")
    ax.axhline(stats["median"], color=GT_COLOR, lw=0.9, ls="-.", label="median")
    ax.set_xlabel("time since first pose [s]")
    ax.set_ylabel("translation error [m]")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")


def plot_timing(timing: Mapping[str, float], path: str | Path, title: str = "") -> Path:
    """Horizontal bar chart of per-stage seconds (e.g. a run's ``timing.json``)."""
    names = list(timing)
    secs = np.array([float(timing[n]) for n in names])
    height = 0.45 * len(names) + 1.4
    fig = Figure(figsize=(7, height))
    # margins from the longest stage name (about 0.075 in a character at the default size)
    left = min(0.6, (0.075 * max(map(len, names), default=0) + 0.25) / 7)
    fig.subplots_adjust(left=left, right=0.97, bottom=0.6 / height, top=1 - 0.45 / height)
    ax = fig.subplots()
    bars = ax.barh(names, secs, color=ERROR_COLOR)
    ax.bar_label(bars, labels=[f"{s:.3g} s" for s in secs], padding=3, fontsize="small")
    ax.invert_yaxis()
    ax.set_xlabel("time [s]")
    ax.set_title(title or "time per stage", y=1.0)
    ax.set_xlim(0, max(float(secs.max(initial=0.0)) * 1.2, 1e-3))
    ax.grid(axis="x", alpha=0.3)
    return save_figure(fig, path)
