"""Scoring loop closures against ground truth: view overlap from depth and poses, precision and
recall over one well-defined set of opportunities.

A query is a *loop opportunity* when some older view (outside the exclusion window) overlaps it
by at least ``opportunity_overlap``. Recall counts only opportunities: the opportunities with a
correct loop over all opportunities, so it is a fraction of what it claims to measure and can
never exceed 1 (a correct loop from a query that is no opportunity helps precision, not
recall). Precision counts every detection.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from chimera.core.geometry import invert_pose, rotation_angle


@dataclass(frozen=True)
class LoopScores:
    detections: int
    correct: int
    opportunities: int
    recalled: int  # opportunities with at least one correct loop

    @property
    def precision(self) -> float:
        return self.correct / self.detections if self.detections else float("nan")

    @property
    def recall(self) -> float:
        return self.recalled / self.opportunities if self.opportunities else float("nan")


def loop_scores(detections: Iterable[tuple[int, bool]], opportunities: Iterable[int]) -> LoopScores:
    """Scores of ``(query id, correct)`` detections against the set of opportunity queries."""
    dets = list(detections)
    opp = set(opportunities)
    recalled = {q for q, ok in dets if ok and q in opp}
    return LoopScores(len(dets), sum(ok for _, ok in dets), len(opp), len(recalled))


def view_overlap(
    depth_q: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    T_w_q: np.ndarray,
    T_w_m: np.ndarray,
    stride: int = 8,
    rel_tol: float = 0.05,
    abs_tol: float = 0.05,
) -> float:
    """Fraction of the query's valid depth pixels (a ``stride`` grid) that land inside the match
    view with a depth consistent with the match's own depth there (not occluded).

    Pinhole cameras with intrinsics ``K``, depth in metres (0 or non-finite: no depth), poses
    camera-to-world. The depth test is ``|z_m - z| < rel_tol z_m + abs_tol``.
    """
    h, w = depth_q.shape
    v, u = np.mgrid[stride // 2 : h : stride, stride // 2 : w : stride]
    z = depth_q[v, u]
    ok = np.isfinite(z) & (z > 0)
    if not ok.any():
        return 0.0
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    zq = z[ok]
    P = np.column_stack([(u[ok] - cx) * zq / fx, (v[ok] - cy) * zq / fy, zq])
    T = invert_pose(T_w_m) @ T_w_q
    Pm = P @ T[:3, :3].T + T[:3, 3]
    front = Pm[:, 2] > 0.1
    Pf = Pm[front]
    ui = np.rint(fx * Pf[:, 0] / Pf[:, 2] + cx).astype(np.int64)
    vi = np.rint(fy * Pf[:, 1] / Pf[:, 2] + cy).astype(np.int64)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    zm = depth_m[vi[inside], ui[inside]]
    consistent = np.isfinite(zm) & (np.abs(zm - Pf[inside, 2]) < rel_tol * zm + abs_tol)
    return float(consistent.sum() / len(P))


def pose_error(T_true: np.ndarray, T_est: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (degrees) of ``T_true^-1 T_est``."""
    E = invert_pose(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(rotation_angle(E[:3, :3])))
