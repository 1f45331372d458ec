"""Absolute and relative trajectory error, with evo as the engine.

evo does the timestamp association (``evo.core.sync``), the Umeyama alignment and the error
metrics (``evo.core.metrics.APE`` / ``RPE``); this module adapts :class:`chimera.io.Trajectory`
to it, turns its exceptions into :class:`~chimera.errors.ChimeraError` and keeps the per-pose
errors and aligned positions that the plots and reports need. Only ``evo.core`` is imported:
``evo.tools`` would create ``~/.evo`` on first use.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
from evo import EvoException
from evo.core import metrics, sync
from evo.core.filters import filter_pairs_by_index, filter_pairs_by_path
from evo.core.trajectory import PoseTrajectory3D

from chimera.core.geometry import quat_wxyz_to_matrix, rotation_angle
from chimera.core.trajectory import Trajectory
from chimera.errors import ChimeraError, DataError
from chimera.io.tum import read_tum

Align = Literal["se3", "sim3", "none"]
DeltaUnit = Literal["m", "s", "frames"]
M = TypeVar("M", bound=metrics.PE)
ALIGN_CHOICES: tuple[str, ...] = ("se3", "sim3", "none")
DELTA_UNITS: tuple[str, ...] = ("m", "s", "frames")


@dataclass(frozen=True)
class TrajectoryErrors:
    """Per-pose (ATE) or per-pair (RPE) errors of an estimate against ground truth.

    ``stamps`` are ground-truth times in seconds (for RPE: the first pose of each pair);
    ``errors`` are translation errors in metres and ``rotation_errors_deg`` the matching
    rotation errors. ``gt_positions`` / ``est_positions`` are the associated poses, the estimate
    already aligned, so a plot shows exactly what was scored.
    """

    kind: Literal["ate", "rpe"]
    stamps: np.ndarray
    errors: np.ndarray
    rotation_errors_deg: np.ndarray
    gt_positions: np.ndarray
    est_positions: np.ndarray
    align: Align
    scale: float
    alignment: np.ndarray
    max_time_diff: float
    delta: float | None = None
    delta_unit: DeltaUnit | None = None

    @property
    def pairs(self) -> int:
        return len(self.errors)

    @property
    def stats(self) -> dict[str, float]:
        """rmse, mean, median, std, min, max of the translation errors (metres)."""
        return error_statistics(self.errors)

    def summary(self) -> dict[str, Any]:
        """JSON-ready headline numbers (floats at full precision)."""
        out: dict[str, Any] = {"metric": self.kind, "unit": "m", **self.stats, "pairs": self.pairs}
        out["rotation_deg"] = error_statistics(self.rotation_errors_deg)
        out["align"] = self.align
        out["scale"] = float(self.scale)
        out["max_time_diff"] = float(self.max_time_diff)
        out["associated_poses"] = len(self.gt_positions)
        if self.kind == "rpe":
            out["delta"] = float(self.delta) if self.delta is not None else None
            out["delta_unit"] = self.delta_unit
        return out


def error_statistics(errors: np.ndarray) -> dict[str, float]:
    """The statistics evo reports, as plain floats (NaN for an empty array)."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        nan = float("nan")
        return {"rmse": nan, "mean": nan, "median": nan, "std": nan, "min": nan, "max": nan}
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
    }


def load_trajectory(path: str | Path) -> Trajectory:
    """A TUM file, an EuRoC ground-truth CSV, or an EuRoC dataset folder (the one holding mav0/).

    A folder needs only ``mav0/state_groundtruth_estimate0/data.csv``: ground-truth-only
    recordings (no images) are fine.
    """
    from chimera.io.euroc import read_euroc_ground_truth

    path = Path(path)
    if path.is_dir():
        csv = path / "mav0" / "state_groundtruth_estimate0" / "data.csv"
        if not csv.is_file():
            raise DataError(
                "no ground truth in this dataset (mav0/state_groundtruth_estimate0/data.csv)", path
            )
        return read_euroc_ground_truth(csv).trajectory()
    if path.suffix.lower() == ".csv":
        return read_euroc_ground_truth(path).trajectory()
    # Evaluation accepts real ground truth whose rounded stamps repeat (TUM RGB-D fr2_desk).
    return read_tum(path, skip_duplicate_stamps=True)


def ate(
    gt: Trajectory,
    est: Trajectory,
    align: Align = "se3",
    max_time_diff: float = 0.01,
) -> TrajectoryErrors:
    """Absolute trajectory error after associating stamps and aligning ``est`` onto ``gt``.

    ``align``: ``se3`` (rigid, for stereo/VIO), ``sim3`` (also scale, for monocular) or
    ``none`` (estimate already in the ground-truth frame).
    """
    ref, e, scored = _associated_aligned(gt, est, align, max_time_diff)
    translation = _run(metrics.APE(metrics.PoseRelation.translation_part), ref, e)
    R_ref = quat_wxyz_to_matrix(ref.orientations_quat_wxyz)
    R_est = quat_wxyz_to_matrix(e.orientations_quat_wxyz)
    return TrajectoryErrors(
        kind="ate",
        stamps=ref.timestamps.copy(),
        errors=np.asarray(translation.error, dtype=float),
        rotation_errors_deg=_angles_deg(np.swapaxes(R_est, -1, -2) @ R_ref),
        **scored,
    )


def rpe(
    gt: Trajectory,
    est: Trajectory,
    delta: float = 1.0,
    delta_unit: DeltaUnit = "m",
    align: Align = "none",
    max_time_diff: float = 0.01,
) -> TrajectoryErrors:
    """Relative pose error over consecutive, non-overlapping pairs ``delta`` apart.

    The pairs are chosen on the ground truth: every ``delta`` metres of travelled path,
    seconds, or associated frames. A rigid alignment does not change the RPE, so the default
    is ``none``; ``sim3`` corrects the scale of a monocular estimate first.
    """
    if delta_unit not in DELTA_UNITS:
        raise ChimeraError(f"unknown delta unit {delta_unit!r}: choose one of {DELTA_UNITS}")
    if not delta > 0 or (delta_unit == "frames" and float(delta) != int(delta)):
        kind = "integer" if delta_unit == "frames" else "number"
        raise ChimeraError(f"RPE delta must be a positive {kind}, got {delta}")
    ref, e, scored = _associated_aligned(gt, est, align, max_time_diff)
    ids = _chained_ids(ref, delta, delta_unit)
    if len(ids) < 2:
        raise ChimeraError(
            f"RPE with delta {delta} {delta_unit} found no pose pair: the associated ground "
            f"truth spans {ref.timestamps[-1] - ref.timestamps[0]:.3f} s and "
            f"{ref.path_length:.3f} m over {ref.num_poses} poses; use a smaller --delta"
        )
    pair_ref, pair_est = copy.deepcopy(ref), copy.deepcopy(e)
    pair_ref.reduce_to_ids(ids)
    pair_est.reduce_to_ids(ids)
    metric = metrics.RPE(
        metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames
    )
    _run(metric, pair_ref, pair_est)
    return TrajectoryErrors(
        kind="rpe",
        stamps=pair_ref.timestamps[:-1].copy(),
        errors=np.asarray(metric.error, dtype=float),
        rotation_errors_deg=_angles_deg(np.asarray(metric.E)[:, :3, :3]),
        **scored,
        delta=float(delta),
        delta_unit=delta_unit,
    )


def _associated_aligned(
    gt: Trajectory, est: Trajectory, align: Align, max_time_diff: float
) -> tuple[PoseTrajectory3D, PoseTrajectory3D, dict[str, Any]]:
    """The associated pair, the estimate aligned, and the fields of :class:`TrajectoryErrors`
    that describe what was scored."""
    ref, e = _associate(gt, est, max_time_diff)
    scale, alignment = _align(ref, e, align)
    scored = {
        "gt_positions": ref.positions_xyz.copy(),
        "est_positions": e.positions_xyz.copy(),
        "align": align,
        "scale": scale,
        "alignment": alignment,
        "max_time_diff": max_time_diff,
    }
    return ref, e, scored


def _to_evo(traj: Trajectory, name: str) -> PoseTrajectory3D:
    return PoseTrajectory3D(
        positions_xyz=np.asarray(traj.positions, dtype=float),
        orientations_quat_wxyz=np.asarray(traj.quats_wxyz, dtype=float),
        timestamps=np.asarray(traj.stamps, dtype=float),
        name=name,
    )


def _associate(
    gt: Trajectory, est: Trajectory, max_time_diff: float
) -> tuple[PoseTrajectory3D, PoseTrajectory3D]:
    if len(gt) == 0 or len(est) == 0:
        raise ChimeraError(
            f"cannot evaluate an empty trajectory (gt: {len(gt)} poses, estimate: {len(est)})"
        )
    try:
        return sync.associate_trajectories(
            _to_evo(gt, "ground truth"), _to_evo(est, "estimate"), max_diff=max_time_diff
        )
    except sync.SyncException:
        raise ChimeraError(
            f"no timestamps of the estimate ({est.stamps[0]:.6f}–{est.stamps[-1]:.6f} s) match "
            f"the ground truth ({gt.stamps[0]:.6f}–{gt.stamps[-1]:.6f} s) within the max time "
            f"diff {max_time_diff} s: are both in seconds and on the same clock?"
        ) from None


def _align(ref: PoseTrajectory3D, est: PoseTrajectory3D, align: Align) -> tuple[float, np.ndarray]:
    """Align ``est`` in place; returns the scale and the 4x4 similarity applied to it."""
    if align not in ALIGN_CHOICES:
        raise ChimeraError(f"unknown alignment {align!r}: choose one of {ALIGN_CHOICES}")
    if align == "none":
        return 1.0, np.eye(4)
    if ref.num_poses < 3:
        raise ChimeraError(
            f"{align} alignment needs at least 3 associated poses, got {ref.num_poses}"
        )
    try:
        R, t, s = est.align(ref, correct_scale=align == "sim3")
    except EvoException as e:
        raise ChimeraError(
            f"{align} alignment failed ({e}): the trajectory is degenerate (a point or a line); "
            "use --align none"
        ) from None
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    return float(s), T


def _chained_ids(ref: PoseTrajectory3D, delta: float, unit: DeltaUnit) -> list[int]:
    """Indices of poses that are ``delta`` apart along the ground truth, each pair sharing ends."""
    if unit == "frames":
        pairs = filter_pairs_by_index(ref.poses_se3, int(delta))
    elif unit == "m":
        pairs = filter_pairs_by_path(ref.poses_se3, delta)
    else:
        ids = [0]
        for i, t in enumerate(ref.timestamps):
            if t - ref.timestamps[ids[-1]] >= delta - 1e-9:
                ids.append(i)
        return ids if len(ids) > 1 else []
    return [pairs[0][0], *(j for _, j in pairs)] if pairs else []


def _run(metric: M, ref: PoseTrajectory3D, est: PoseTrajectory3D) -> M:
    try:
        metric.process_data((ref, est))
    except EvoException as e:
        raise ChimeraError(f"trajectory metric failed: {e}") from None
    return metric


def _angles_deg(R: np.ndarray) -> np.ndarray:
    """Geodesic angles of (N,3,3) error rotations: evo's ``rotation_angle_deg`` relation,
    batched (evo's per-pose loop takes seconds on a 30k-pose ground truth)."""
    return np.degrees(rotation_angle(R.reshape(-1, 3, 3)))
