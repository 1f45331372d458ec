"""Scores of a finished run against the dataset's ground truth: ``metrics.json`` and the report.

Trajectories: ATE (SE(3)-aligned) and RPE (1 s pairs) of the VIO keyframes and of the PGO
trajectory; map: accuracy / completeness of the global mesh and, when the ground-truth points
are labelled, semantic accuracy and mIoU. A metric that cannot be computed (too short a run,
an empty mesh) is recorded with its reason instead of failing the run. The map metrics thin the
ground truth to ``eval.gt_resolution`` (see :mod:`chimera.eval.map_metrics`), so the evaluation
stays short beside the run: the runner has them read and thinned while it writes the last
outputs (:mod:`chimera.system.ground_truth`). ``chimera run --no-eval`` skips the metrics and
writes the report without them (:func:`write_run_report`).
"""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chimera.core.trajectory import Trajectory
from chimera.errors import ChimeraError
from chimera.eval import evaluate_trajectory, write_report
from chimera.eval.map_metrics import GroundTruth, score_map
from chimera.eval.report import Figures, render_figures
from chimera.eval.trajectory_metrics import TrajectoryErrors
from chimera.io.atomic import atomic_write_json
from chimera.system.ground_truth import prefetch_ground_truth
from chimera.system.outputs import RunTrajectories, trajectories
from chimera.system.system import SlamSystem

RPE_DELTA_S = 1.0


@dataclass
class _Trajectories:
    """Trajectory metrics by name and the (name, error) pairs the report tabulates and plots."""

    metrics: dict[str, Any]
    plotted: list[tuple[str, TrajectoryErrors]]
    alignment: np.ndarray | None  # the PGO trajectory's SE(3) alignment to the ground truth


@dataclass
class PendingEvaluation:
    """The part of the evaluation started as soon as the run's last step is done
    (:func:`start_evaluation`), in a thread, while the outputs are written and the map is
    scored: trajectory metrics, then the report's figures (their drawing is the longest step
    of the evaluation; the writers and the map metrics' KD-tree queries and kernels leave it
    the GIL much of the time)."""

    trajectories: Future[_Trajectories]
    figures: Future[Figures]


def start_evaluation(
    run_dir: Path, system: SlamSystem, timing_info: dict[str, Any]
) -> PendingEvaluation | None:
    """Start :class:`PendingEvaluation` (None without ground truth)."""
    ds = system.dataset
    if ds.ground_truth is None:
        return None
    pending = PendingEvaluation(Future(), Future())
    gt = ds.ground_truth.trajectory()

    def run() -> None:
        try:
            tr = _trajectory_metrics(gt, trajectories(system))
        except BaseException as e:  # re-raised where the results are awaited
            pending.trajectories.set_exception(e)
            pending.figures.set_exception(e)
            return
        pending.trajectories.set_result(tr)
        try:
            figures = render_figures(run_dir, tr.plotted, timing_info["stage_seconds"])
        except BaseException as e:
            pending.figures.set_exception(e)
            return
        pending.figures.set_result(figures)

    threading.Thread(target=run, name="chimera-evaluation", daemon=True).start()
    return pending


def _trajectory_metrics(gt: Trajectory, trajs: RunTrajectories) -> _Trajectories:
    metrics: dict[str, Any] = {}
    plotted: list[tuple[str, TrajectoryErrors]] = []
    ate_of: dict[str, TrajectoryErrors] = {}
    for name, est in (("vio", trajs.vio), ("pgo", trajs.pgo)):
        if est is None:
            metrics[name] = {"error": "no trajectory (VIO never initialized)"}
            continue
        try:
            res = evaluate_trajectory(
                gt, est, align="se3", rpe_delta=RPE_DELTA_S, rpe_delta_unit="s"
            )
        except ChimeraError as e:
            metrics[name] = {"error": str(e)}
            continue
        metrics[name] = {kind: r.summary() for kind, r in res.items()}
        plotted += [(name, res["ate"]), (name, res["rpe"])]
        ate_of[name] = res["ate"]
    # the map was fused at PGO-corrected poses: the PGO alignment carries it to the GT frame
    alignment = ate_of["pgo"].alignment if "pgo" in ate_of else None
    return _Trajectories(metrics, plotted, alignment)


def evaluate_run(
    run_dir: Path,
    system: SlamSystem,
    timing_info: dict[str, Any],
    truth: Future[GroundTruth | None] | None = None,
    pending: PendingEvaluation | None = None,
) -> dict[str, Any] | None:
    """Write ``metrics.json``, ``report.md``/``.html`` and plots; None without ground truth.
    ``truth``: the ground-truth points from :func:`prefetch_ground_truth` (else read here);
    ``pending``: the evaluation :func:`start_evaluation` began (else begun here)."""
    t0 = time.perf_counter()
    if pending is None:
        pending = start_evaluation(run_dir, system, timing_info)
    if pending is None:
        return None
    tr = pending.trajectories.result()
    metrics: dict[str, Any] = dict(tr.metrics)
    try:
        metrics["map"] = _map_metrics(system, tr.alignment, truth)
    finally:
        figures = pending.figures.result()
    if system.mapping is not None:
        depth = system.mapping.depth
        metrics["map"] = {"depth_source": depth.name, "depth": depth.description, **metrics["map"]}
    lc, graph = system.loop_closure, system.pose_graph
    metrics["loop_closure"] = {
        "detected": 0 if lc is None else len(lc.loops),
        "accepted": 0 if graph is None else len(graph.accepted),
    }
    metrics["performance"] = {
        "real_time_factor": timing_info["real_time_factor"],
        "real_time_factor_cpu": timing_info["real_time_factor_cpu"],
        "peak_rss_mb": timing_info["memory"]["peak_rss_mb"],
        "rss_growth_after_warmup_mb": timing_info["memory"]["rss_growth_after_warmup_mb"],
        "sequence_duration_s": timing_info["sequence_duration_s"],
        "total_wall_s": timing_info["total_wall_s"],
        "evaluation_wall_s": time.perf_counter() - t0,
    }
    atomic_write_json(run_dir / "metrics.json", metrics)
    headline = {k: v for k, v in metrics.items() if k not in ("vio", "pgo")}
    headline["map"] = {k: v for k, v in headline["map"].items() if k != "class_iou"}
    write_run_report(run_dir, system, timing_info, headline, tr.plotted, figures)
    return metrics


def write_run_report(
    run_dir: Path,
    system: SlamSystem,
    timing_info: dict[str, Any],
    headline: dict[str, Any] | None = None,
    plotted: list[tuple[str, TrajectoryErrors]] | None = None,
    figures: Figures | None = None,
) -> None:
    """``report.md``/``.html``: the run's facts, stage times and output lags, with the metrics
    when they were computed (``headline`` None: the report says they were skipped);
    ``figures``: the PNGs of ``plotted`` and the stage times, drawn already."""
    ds = system.dataset
    sections: dict[str, Any] = dict(headline or {})
    if headline is None:
        sections["evaluation"] = {"metrics": "skipped (--no-eval)"}
    lags = timing_info.get("output_lag_s")
    if lags:
        sections["output lag behind the data clock [s]"] = lags
    objects = _objects_section(run_dir / "objects.json")
    if objects:
        sections["objects (objects.json)"] = objects
    write_report(
        run_dir, sections, plotted or [], timing_info["stage_seconds"], "Chimera run report",
        {
            "dataset": str(ds.root),
            "mode": timing_info["mode"],
            "frames": system.frames_done,
            "keyframes": system.keyframes,
            "real_time_factor": timing_info["real_time_factor"],
            "map depth": "–" if system.mapping is None else system.mapping.depth.description,
        },
        figures,
    )  # fmt: skip


def _objects_section(path: Path) -> dict[str, str]:
    """One line per object instance the run wrote: its size and where it stands."""
    if not path.is_file():
        return {}
    rows = {}
    for o in json.loads(path.read_text())["objects"]:
        lo, hi, c = (np.asarray(o[k]) for k in ("bbox_min", "bbox_max", "centroid"))
        size = " x ".join(f"{v:.2f}" for v in hi - lo)
        at = ", ".join(f"{v:.2f}" for v in c)
        rows[f"{o['name']} {o['id']}"] = f"{o['vertex_count']} vertices, {size} m at ({at})"
    return rows


def _map_metrics(
    system: SlamSystem, alignment: np.ndarray | None, truth: Future[GroundTruth | None] | None
) -> dict[str, Any]:
    """Mesh vs ground-truth points, the mesh moved into the ground-truth frame by the
    trajectory's SE(3) alignment (the map lives in the estimate's world frame)."""
    mp = system.mapping
    if alignment is None:
        return {"error": "no trajectory to align the map with the ground truth"}
    if mp is None:
        return {"error": "mapping disabled"}
    gt = (truth if truth is not None else prefetch_ground_truth(system)).result()
    if gt is None:
        return {"error": "the dataset has no semantics/gt_labeled_points.npz"}
    if mp.latest is None or len(mp.latest.vertices) == 0:
        return {"error": "the global mesh is empty"}
    table = system.dataset.labels
    names = dict(zip(table.ids.tolist(), table.names, strict=True)) if table is not None else {}
    semantic = system.dataset.has_semantics
    V = mp.latest.vertices @ alignment[:3, :3].T + alignment[:3, 3]
    m = score_map(
        V, mp.latest.labels if semantic else None, gt, system.config.eval.map_threshold, names
    )
    return m.summary()
