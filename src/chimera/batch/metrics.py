"""A job's metrics, read back from the files its command wrote (``timing.json``, ``status.json``,
``metrics.json``, ``report.json``) and computed with :mod:`chimera.eval` where the command does
not score itself (``chimera vio`` writes no ATE, ``chimera map`` no accuracy)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from chimera.batch.jobs import Job

RPE_DELTA_S = 1.0  # as `chimera run`'s metrics.json


def _json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def collect_metrics(job: Job, job_dir: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metrics, performance): flat ``{name: number}`` maps for the summary table."""
    if job.command == "pgo":
        return _pgo(job, job_dir), {}
    if job.command == "run":
        return _run(job, job_dir)
    if job.command == "vio":
        return _vio(job, job_dir / "output")
    return _map(job, job_dir / "output"), {}


def _trajectory(job: Job, traj_path: Path, prefix: str) -> dict[str, Any]:
    from chimera.errors import ChimeraError
    from chimera.eval import evaluate_trajectory, load_trajectory
    from chimera.io.euroc import EurocDataset

    want = {"ate", "rpe"} & set(job.evaluate)
    if not want or not traj_path.exists():
        return {}
    ds = EurocDataset.open(job.dataset)
    if ds.ground_truth is None:
        return {}
    try:
        res = evaluate_trajectory(
            ds.ground_truth.trajectory(), load_trajectory(traj_path), "se3", RPE_DELTA_S, "s"
        )
    except ChimeraError as e:
        return {f"{prefix}error": str(e)}
    return {f"{prefix}{k}_rmse_m": float(res[k].stats["rmse"]) for k in sorted(want)}


def _vio(job: Job, out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    timing, status = _json(out / "timing.json"), _json(out / "status.json")
    m = _trajectory(job, out / "trajectory.tum", "")
    if "keyframes" in status:
        m["keyframes"] = status["keyframes"]
    return m, {"rtf": timing.get("real_time_factor")}


def _run(job: Job, job_dir: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    run_dir = (job_dir / "latest").resolve()
    timing, scores = _json(run_dir / "timing.json"), _json(run_dir / "metrics.json")
    m: dict[str, Any] = {}
    if not scores:  # no ground truth for run's own evaluation: score what we can
        m.update(_trajectory(job, run_dir / "trajectory.tum", ""))
        m.update(_trajectory(job, run_dir / "trajectory_pgo.tum", "pgo_"))
    for name, prefix in (("vio", ""), ("pgo", "pgo_")):
        for kind in ("ate", "rpe"):
            if kind in job.evaluate and "rmse" in scores.get(name, {}).get(kind, {}):
                m[f"{prefix}{kind}_rmse_m"] = scores[name][kind]["rmse"]
    if "map" in job.evaluate:
        m.update(_map_fields(scores.get("map", {})))
    if "loops" in job.evaluate and "loop_closure" in scores:
        m["loops_detected"] = scores["loop_closure"]["detected"]
        m["loops_accepted"] = scores["loop_closure"]["accepted"]
    perf = {
        "rtf": timing.get("real_time_factor"),
        "peak_rss_mb": timing.get("memory", {}).get("peak_rss_mb"),
    }
    return m, perf


def _map_fields(summary: dict[str, Any]) -> dict[str, Any]:
    return {
        f"map_{k}": summary[k]
        for k in ("accuracy_rmse", "completeness", "miou")
        if summary.get(k) is not None
    }


def _map(job: Job, out: Path) -> dict[str, Any]:
    from chimera.eval import evaluate_map_files

    stats = _json(out / "map_stats.json")
    m: dict[str, Any] = {}
    if "ms_per_frame_mean" in stats:
        m["ms_per_frame"] = stats["ms_per_frame_mean"]
    gt = Path(job.dataset) / "semantics" / "gt_labeled_points.npz"
    mesh = out / "semantic_mesh.ply"
    if "map" in job.evaluate and gt.exists() and mesh.exists():
        labels = out / "labels.csv"
        res = evaluate_map_files(mesh, gt, labels if labels.exists() else None)
        m.update(_map_fields(res.summary()))
    return m


def _pgo(job: Job, job_dir: Path) -> dict[str, Any]:
    r = _json(job_dir / "report.json")
    if not r:
        return {}
    m: dict[str, Any] = {
        k: r[k] for k in ("objective", "certified", "iterations", "time_total_s") if k in r
    }
    if "loops" in job.evaluate and "loop_closures" in r:
        m["loops_accepted"] = len(r["loop_closures"])
        m["loops_rejected"] = len(r.get("rejected", []))
    return m
